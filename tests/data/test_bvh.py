"""BVH reader, forward kinematics, joint maps and malformed-file errors."""

from __future__ import annotations

import numpy as np
import pytest
from bvh_fixtures import ASF_JOINTS, ROOT_HEIGHT_CM, shipped_clip_paths, write_bvh
from scipy.spatial.transform import Rotation

from imupose.errors import InputFileError
from imupose.formats.bvh import (
    CC_BASE_MAP,
    CMU_ASF_MAP,
    clip_to_skeleton,
    detect_rig,
    load_motion,
    read_bvh,
)
from imupose.skeleton import TOTALCAPTURE16

CHAIN = """HIERARCHY
ROOT base
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT arm
  {
    OFFSET 10 0 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.01
1 2 3 0 0 0 0 0 0
1 2 3 90 0 0 0 0 90
"""


def test_chain_forward_kinematics_known_answer(tmp_path):
    p = tmp_path / "chain.bvh"
    p.write_text(CHAIN)
    clip = read_bvh(p, scale=10.0)
    assert clip.joint_names == ("base", "arm", "arm_End")
    assert clip.num_frames == 2 and clip.frame_time == pytest.approx(0.01)
    pos, rot = clip.forward_kinematics()
    np.testing.assert_allclose(pos[0], [[10, 20, 30], [110, 20, 30], [110, 70, 30]], atol=1e-9)
    # Frame 1: base turns 90 deg about Z (x -> y), arm another 90 deg about Z.
    np.testing.assert_allclose(pos[1, 1], [10, 120, 30], atol=1e-9)
    np.testing.assert_allclose(pos[1, 2], [10, 120 - 50, 30], atol=1e-9)  # (0,50,0) by 180
    np.testing.assert_allclose(rot[1, 2], Rotation.from_euler("z", 180, degrees=True).as_matrix(),
                               atol=1e-12)


@pytest.mark.parametrize("order", ["ZYX", "XYZ", "YZX", "ZXY"])
def test_channel_order_matches_intrinsic_euler(tmp_path, order):
    write_bvh(tmp_path / "a.bvh", rotation_order=order)
    clip = read_bvh(tmp_path / "a.bvh")
    motion = clip.motion
    _, rot = clip.forward_kinematics()
    # Joint lfemur's global rotation = root @ lhipjoint @ lfemur, each intrinsic in `order`.
    def local(j):
        return Rotation.from_euler(order.upper(), motion[:, 3 + 3 * j: 6 + 3 * j], degrees=True)

    expected = (local(0) * local(1) * local(2)).as_matrix()
    np.testing.assert_allclose(rot[:, clip.index("lfemur")], expected, atol=1e-9)


def test_asf_fixture_maps_to_totalcapture16(tmp_path):
    write_bvh(tmp_path / "asf.bvh")
    clip = read_bvh(tmp_path / "asf.bvh", scale=10.0)
    assert detect_rig(clip) is CMU_ASF_MAP
    m = load_motion(tmp_path / "asf.bvh")
    S = TOTALCAPTURE16
    assert m.joints.shape == (20, S.num_joints, 3) and m.bone_rotations.shape == (20, 8, 3, 3)
    pos, _ = clip.forward_kinematics()
    np.testing.assert_allclose(m.joints[:, S.index("lknee")], pos[:, clip.index("ltibia")])
    np.testing.assert_allclose(m.joints[:, S.index("root")], pos[:, clip.index("root")])
    np.testing.assert_allclose(
        m.joints[0, S.index("root")], [0, ROOT_HEIGHT_CM * 10, 0], atol=1e-9
    )
    # Limbs that are one BVH bone keep their length in every frame (the torso limbs span
    # several spine joints and bend).
    rigid = [tuple(x) for x in S.imu_limb_indices] + [(0, S.index("lhip")), (0, S.index("rhip"))]
    for p, c in rigid:
        length = np.linalg.norm(m.joints[:, c] - m.joints[:, p], axis=-1)
        assert length.std() < 1e-9, (S.joint_names[p], S.joint_names[c])
    # The bone frame carries the limb: its direction is constant in bone coordinates.
    for li, (a, b) in enumerate(S.imu_limb_indices):
        d = m.joints[:, b] - m.joints[:, a]
        local = np.einsum("fji,fj->fi", m.bone_rotations[:, li], d)
        assert np.abs(local - local[0]).max() < 1e-9


def test_scale_and_rescale_agree(tmp_path):
    write_bvh(tmp_path / "asf.bvh")
    a = read_bvh(tmp_path / "asf.bvh", scale=10.0).forward_kinematics()[0]
    b = read_bvh(tmp_path / "asf.bvh").rescaled(10.0).forward_kinematics()[0]
    c = read_bvh(tmp_path / "asf.bvh").forward_kinematics()[0]
    np.testing.assert_allclose(a, b)
    np.testing.assert_allclose(a, 10 * c)


def test_shipped_cc_base_clips():
    S = TOTALCAPTURE16
    for path in shipped_clip_paths():
        clip = read_bvh(path, scale=10.0)
        assert detect_rig(clip) is CC_BASE_MAP
        m = load_motion(path)
        assert m.joints.shape[0] == clip.num_frames - 1  # T-pose frame dropped
        for (p, c), imu in zip(S.imu_limb_indices, S.imu_limbs):
            length = np.linalg.norm(m.joints[:, c] - m.joints[:, p], axis=-1)
            assert length.std() < 0.5, (path, imu)
            assert 200 < length.mean() < 550
        for name in ("rhip", "lhip"):
            j = S.index(name)
            length = np.linalg.norm(m.joints[:, j] - m.joints[:, 0], axis=-1)
            assert length.std() < 0.5
        # Y up: the head is above the ankles in (almost) every frame.
        up = m.joints[..., 1]
        assert np.mean(up[:, S.index("head")] > up[:, S.index("lankle")]) > 0.9


def _asf_text(tmp_path) -> list[str]:
    write_bvh(tmp_path / "ok.bvh")
    return (tmp_path / "ok.bvh").read_text().splitlines()


def _line_of(lines, prefix):
    return next(i for i, s in enumerate(lines) if s.strip().startswith(prefix))


def _assert_fails(tmp_path, lines, line_no, fragment):
    p = tmp_path / "bad.bvh"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError) as e:
        read_bvh(p)
    msg = str(e.value)
    assert str(p) in msg and f"line {line_no}" in msg and fragment in msg, msg


def test_truncated_hierarchy(tmp_path):
    lines = _asf_text(tmp_path)
    cut = _line_of(lines, "JOINT ltibia") + 3
    _assert_fails(tmp_path, lines[:cut], cut, "ended early")


def test_bad_channel_count(tmp_path):
    lines = _asf_text(tmp_path)
    i = _line_of(lines, "JOINT lfemur") + 3
    lines[i] = lines[i].replace("CHANNELS 3", "CHANNELS 4")
    # The fourth "channel name" is the next line's JOINT keyword.
    _assert_fails(tmp_path, lines, i + 2, "4 channel names")
    lines[i] = lines[i].replace("CHANNELS 4", "CHANNELS three")
    _assert_fails(tmp_path, lines, i + 1, "channel count")


def test_motion_line_value_count_and_non_numeric(tmp_path):
    lines = _asf_text(tmp_path)
    first = _line_of(lines, "Frame Time") + 1
    bad = list(lines)
    bad[first + 2] = " ".join(bad[first + 2].split()[:-1])
    _assert_fails(tmp_path, bad, first + 3, "values (one per channel)")
    bad = list(lines)
    words = bad[first + 4].split()
    words[7] = "1.0e"
    bad[first + 4] = " ".join(words)
    _assert_fails(tmp_path, bad, first + 5, "numeric")
    bad = list(lines)
    _assert_fails(tmp_path, bad[:-3], len(bad) - 3, "motion lines")
    bad = list(lines)
    bad[first - 2] = "Frames: x"
    _assert_fails(tmp_path, bad, first - 1, "frame count")


def test_unknown_rig_and_missing_file(tmp_path):
    p = tmp_path / "chain.bvh"
    p.write_text(CHAIN)
    with pytest.raises(InputFileError, match="known rig"):
        load_motion(p)
    with pytest.raises(InputFileError, match="readable"):
        read_bvh(tmp_path / "nope.bvh")


def test_clip_to_skeleton_accepts_explicit_map(tmp_path):
    write_bvh(tmp_path / "asf.bvh", joints=ASF_JOINTS)
    clip = read_bvh(tmp_path / "asf.bvh", scale=10.0)
    m = clip_to_skeleton(clip, CMU_ASF_MAP)
    assert m.rig == "cmu_asf" and m.up_axis == 1
