"""Motion placement on the rigs' floor, rigid limbs, rig specs and capture centres."""

from __future__ import annotations

import numpy as np
import pytest
from bvh_fixtures import shipped_clip_paths

from imupose.errors import ImuposeError
from imupose.formats.bvh import load_motion
from imupose.skeleton import TOTALCAPTURE16 as S
from imupose.synthetic.motion import PlacementConfig, place_motion, rigidify, up_to_z
from imupose.synthetic.rigs import (
    RigSpecError,
    RingConfig,
    capture_center,
    make_rig,
    make_rigs,
    parse_rig_spec,
)


def test_up_to_z_is_a_rotation_taking_up_to_z():
    for axis in range(3):
        M = up_to_z(axis)
        np.testing.assert_allclose(M @ np.eye(3)[axis], [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(M) == pytest.approx(1.0)


def test_h36m_rig_is_z_up_and_looks_at_the_middle():
    cams = make_rig("h36m:S9")
    assert len(cams) == 4
    heights = np.array([c.center[2] for c in cams])
    assert np.all((1400 < heights) & (heights < 1800))  # Z up, floor at 0
    c = capture_center(cams)
    assert c[2] == 0 and np.linalg.norm(c[:2]) < 600


def test_ring_rig_any_size():
    ring = RingConfig(radius_mm=3000, height_mm=2000, focal_px=800, image_size=(640, 480))
    cams = make_rig("ring:7", ring)
    assert len(cams) == 7 and cams[0].image_size == (640, 480)
    np.testing.assert_allclose([c.center[2] for c in cams], 2000, atol=1e-6)
    np.testing.assert_allclose([np.linalg.norm(c.center[:2]) for c in cams], 3000, atol=1e-6)
    np.testing.assert_allclose(capture_center(cams), 0, atol=1e-6)
    for bad in ("ring:1", "ring:x", "h36m:S99", "dome:3"):
        with pytest.raises(ImuposeError):
            make_rig(bad)


def test_rigidify_keeps_directions_and_fixes_lengths():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 300, (30, S.num_joints, 3))
    y = rigidify(x, S)
    for p, c in S.limbs:
        d0, d1 = x[:, c] - x[:, p], y[:, c] - y[:, p]
        length = np.linalg.norm(d1, axis=-1)
        assert length.std() < 1e-9
        np.testing.assert_allclose(d1 / length[:, None],
                                   d0 / np.linalg.norm(d0, axis=-1, keepdims=True), atol=1e-12)


@pytest.mark.parametrize("rigid", [True, False])
def test_shipped_clips_on_the_floor_and_standing_height(rigid):
    center = np.array([100.0, -200.0, 0.0])
    cfg = PlacementConfig(rigid_limbs=rigid)
    for path in shipped_clip_paths():
        m = load_motion(path)
        p = place_motion(m, center, cfg, np.random.default_rng(1))
        z = p.joints[..., 2]
        ankles = z[:, [S.index("lankle"), S.index("rankle")]].min(1)
        assert np.percentile(ankles, cfg.floor_percentile) == pytest.approx(80.0)
        head = np.median(z[:, S.index("head")])
        assert 1400 < head < 1900, (path, head)
        root = p.joints[:, S.root, :2]
        np.testing.assert_allclose((root.min(0) + root.max(0)) / 2, center[:2], atol=1e-6)
        lengths = np.stack([np.linalg.norm(p.joints[:, c] - p.joints[:, a], axis=-1)
                            for a, c in S.limbs], 1)
        limit = 0.5 if rigid else 50.0
        assert lengths.std(0).max() < limit
        # Bone frames rotate with the limb in the world frame too.
        local = np.einsum("flji,flj->fli", p.bone_rotations, p.limb_dirs)
        assert np.abs(local - local[:1]).max() < 1e-6


def test_yaw_turns_about_z_only():
    m = load_motion(shipped_clip_paths()[0])
    a = place_motion(m, np.zeros(3), PlacementConfig(random_yaw=False, yaw_deg=0), None)
    b = place_motion(m, np.zeros(3), PlacementConfig(random_yaw=False, yaw_deg=90), None)
    np.testing.assert_allclose(a.joints[..., 2], b.joints[..., 2], atol=1e-9)
    da = a.joints[:, 1] - a.joints[:, 0]
    db = b.joints[:, 1] - b.joints[:, 0]
    np.testing.assert_allclose(db[:, 0], -da[:, 1], atol=1e-9)
    np.testing.assert_allclose(db[:, 1], da[:, 0], atol=1e-9)


def test_one_rig_grammar_for_scenes_and_training():
    assert parse_rig_spec("h36m:S1,S5").subjects == ("S1", "S5")
    assert parse_rig_spec(" H36M : S1 , S5 ").subjects == ("S1", "S5")
    assert parse_rig_spec("h36m").subjects == ("S9",)
    assert parse_rig_spec("ring:6").views == 6
    rigs = make_rigs("h36m:S1,S9")
    assert [len(r) for r in rigs] == [4, 4]
    assert np.array_equal(rigs[1][0].R, make_rig("h36m:S9")[0].R)
    with pytest.raises(RigSpecError, match="one rig"):
        make_rig("h36m:S1,S5")
    for bad, why in (("ring:1", "V >= 2"), ("ring", "V >= 2"), ("h36m:S1,,S5", "commas"),
                     ("h36m:S99", "Human3.6M subjects"), ("dome:3", "'ring:V'")):
        with pytest.raises(RigSpecError, match=why) as e:
            make_rigs(bad)
        assert e.value.spec == bad
