"""Pose export: BVH round trip through imupose's BVH reader, TRC header/columns, JSON/NPZ."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imupose.cli import main
from imupose.errors import ImuposeError, InputFileError, ShapeError
from imupose.formats.estimate_file import Estimate, load_estimate, save_estimate
from imupose.formats.poses import (
    Y_UP_FROM_Z_UP,
    bvh_motion,
    export_poses,
    read_bvh_poses,
    read_trc,
    to_output_frame,
    write_bvh,
    write_trc,
)
from imupose.skeleton import H36M17, TOTALCAPTURE16


def rigid_poses(skeleton, n=12, seed=0):
    """Forward kinematics of a fixed random rest skeleton under random joint rotations:
    constant bone lengths and rigid multi-child groups (what BVH represents exactly)."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(skeleton.num_joints, 3))
    rest *= rng.uniform(80, 450, (skeleton.num_joints, 1)) / np.linalg.norm(rest, axis=1,
                                                                            keepdims=True)
    poses = np.zeros((n, skeleton.num_joints, 3))
    glob = np.zeros((n, skeleton.num_joints, 3, 3))
    for j in skeleton.topological_order:
        local = Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix()
        p = skeleton.parents[j]
        if p < 0:
            glob[:, j] = local
            poses[:, j] = rng.normal(0, 500, (n, 3)) + [0, 0, 1000]
        else:
            glob[:, j] = glob[:, p] @ local
            poses[:, j] = poses[:, p] + glob[:, p] @ rest[j]
    return poses


@pytest.mark.parametrize("skeleton", [TOTALCAPTURE16, H36M17], ids=lambda s: s.name)
def test_bvh_round_trip_within_1mm(tmp_path, skeleton):
    poses = rigid_poses(skeleton)
    path = tmp_path / "poses.bvh"
    write_bvh(path, poses, skeleton, fps=30.0)
    back = read_bvh_poses(path, skeleton)
    assert back.shape == poses.shape
    assert np.abs(back - poses).max() < 1.0  # mm
    text = path.read_text()
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" in text
    assert text.count("CHANNELS 3 Zrotation Xrotation Yrotation") == skeleton.num_joints - 1
    assert f"Frames: {len(poses)}" in text and "Frame Time: 0.03333333" in text


def test_bvh_non_rigid_estimate_error_is_the_bone_length_change(tmp_path):
    """Directions are kept exactly; positions move by the accumulated length change."""
    sk = TOTALCAPTURE16
    poses = rigid_poses(sk, n=8, seed=1)
    wobbly = poses.copy()
    wobbly[3, sk.joint_names.index("rwrist")] += [0, 0, 5.0]  # one forearm 5 mm off
    path = tmp_path / "w.bvh"
    write_bvh(path, wobbly, sk)
    back = read_bvh_poses(path, sk)
    others = np.ones(sk.num_joints, bool)
    others[sk.joint_names.index("rwrist")] = False
    assert np.abs(back[:, others] - wobbly[:, others]).max() < 1.0
    assert np.abs(back - wobbly).max() < 5.0


def test_bvh_rest_pose_is_a_t_pose_and_missing_joints_are_interpolated(tmp_path):
    sk = TOTALCAPTURE16
    poses = to_output_frame(rigid_poses(sk, n=6, seed=2))
    offsets, local = bvh_motion(poses, sk)
    assert local.shape == (6, sk.num_joints, 3, 3)
    np.testing.assert_allclose(np.linalg.det(local), 1.0, atol=1e-9)
    down = offsets[sk.joint_names.index("lknee")]
    assert down[1] < 0 and abs(down[0]) < 1e-9  # shin hangs down (Y up)
    assert offsets[sk.joint_names.index("lwrist")][0] > 0  # left arm along +X
    assert offsets[sk.joint_names.index("rwrist")][0] < 0
    missing = rigid_poses(sk, n=6, seed=2)
    missing[2, 5] = np.nan
    write_bvh(tmp_path / "m.bvh", missing, sk)
    assert np.isfinite(read_bvh_poses(tmp_path / "m.bvh", sk)).all()
    missing[:, 5] = np.nan
    with pytest.raises(ImuposeError, match="lknee"):
        write_bvh(tmp_path / "m.bvh", missing, sk)


def test_trc_header_columns_and_round_trip(tmp_path):
    sk = TOTALCAPTURE16
    poses = rigid_poses(sk, n=5)
    poses[1, 3] = np.nan
    path = tmp_path / "poses.trc"
    write_trc(path, poses, sk, fps=50.0)
    lines = path.read_text().split("\n")
    assert lines[0].split("\t") == ["PathFileType", "4", "(X/Y/Z)", "poses.trc"]
    assert lines[1].split("\t") == ["DataRate", "CameraRate", "NumFrames", "NumMarkers",
                                    "Units", "OrigDataRate", "OrigDataStartFrame",
                                    "OrigNumFrames"]
    assert lines[2].split("\t") == ["50.00", "50.00", "5", "16", "mm", "50.00", "1", "5"]
    header = lines[3].split("\t")
    assert header[:3] == ["Frame#", "Time", "root"] and header[5] == "rhip"
    assert lines[4].split("\t")[2:5] == ["X1", "Y1", "Z1"]
    assert lines[4].split("\t")[-1] == "Z16"
    assert lines[5] == ""
    row = lines[7].split("\t")  # frame 2: rankle missing
    assert row[0] == "2" and row[1] == "0.020000" and len(row) == 2 + 48
    assert row[2 + 9:2 + 12] == ["", "", ""]
    names, fps, back = read_trc(path)
    assert names == list(sk.joint_names) and fps == 50.0
    np.testing.assert_allclose(back, poses, atol=1e-3, equal_nan=True)
    # Y up: the world's Z (height) is the TRC's second coordinate.
    first = [float(v) for v in lines[6].split("\t")[2:5]]
    np.testing.assert_allclose(first, Y_UP_FROM_Z_UP @ poses[0, 0], atol=1e-3)


def test_trc_reader_rejects_malformed(tmp_path):
    path = tmp_path / "bad.trc"
    write_trc(path, rigid_poses(TOTALCAPTURE16, n=3), TOTALCAPTURE16)
    text = path.read_text().split("\n")
    (tmp_path / "short.trc").write_text("\n".join(text[:-3]) + "\n")
    with pytest.raises(InputFileError, match="data lines"):
        read_trc(tmp_path / "short.trc")
    (tmp_path / "units.trc").write_text("\n".join([text[0], text[1],
                                                   text[2].replace("mm", "m"), *text[3:]]))
    with pytest.raises(InputFileError, match="Units"):
        read_trc(tmp_path / "units.trc")


def test_json_npz_and_cli(tmp_path):
    sk = TOTALCAPTURE16
    poses = rigid_poses(sk, n=4)
    poses[0, 0] = np.nan
    est = tmp_path / "est.npz"
    save_estimate(est, Estimate(poses, sk, "orpsm", frame_ids=np.arange(4) + 10, fps=25.0))
    back = load_estimate(est)
    np.testing.assert_array_equal(back.frame_ids, np.arange(4) + 10)
    assert main([ "export", str(est), "--format", "json", "-o", str(tmp_path / "p.json")]) == 0
    data = json.loads((tmp_path / "p.json").read_text())
    assert data["skeleton"]["joint_names"] == list(sk.joint_names)
    assert data["skeleton"]["parents"] == list(sk.parents)
    assert data["fps"] == 25.0 and data["frame_ids"] == [10, 11, 12, 13]
    assert data["poses_3d"][0][0] == [None, None, None]
    np.testing.assert_allclose(data["poses_3d"][1], poses[1], atol=0.01)
    assert main(["export", str(est), "-o", str(tmp_path / "p.bvh")]) == 0
    assert np.abs(read_bvh_poses(tmp_path / "p.bvh", sk)[1:] - poses[1:]).max() < 1.0
    assert main(["export", str(est), "-o", str(tmp_path / "p.trc"), "--fps", "10"]) == 0
    assert read_trc(tmp_path / "p.trc")[1] == 10.0
    assert main(["export", str(est), "-o", str(tmp_path / "p.xyz")]) == 2
    assert main(["export", str(est), "-o", str(tmp_path / "nope" / "p.bvh")]) == 2


def test_export_rejects_bad_shapes(tmp_path):
    with pytest.raises(ShapeError):
        export_poses(tmp_path / "x.bvh", np.zeros((3, 5, 3)), TOTALCAPTURE16)
