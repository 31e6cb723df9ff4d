"""Human3.6M adapter on fixtures written in the H36M-Toolbox's formats."""

from __future__ import annotations

import pickle
import zipfile

import numpy as np
import pytest
from fixtures_h36m import h36m_entries, write_camera_data, write_h36m_toolbox

from imupose.dataset_tables import action_table, joint_type_table
from imupose.datasets.h36m import limb_directions, read_h36m_frames, twist_free_bone_rotations
from imupose.datasets.protocols import H36M
from imupose.datasets.totalcapture.bones import direction_error_deg
from imupose.errors import InputFileError
from imupose.imu.simulate import ImuNoiseConfig
from imupose.skeleton import H36M17


@pytest.fixture(scope="module")
def h36m(tmp_path_factory):
    entries, truth = h36m_entries()
    out = {}
    for kind in ("folder", "zip"):
        d = tmp_path_factory.mktemp(f"h36m_{kind}")
        pkl = write_h36m_toolbox(d, entries, images=kind)
        out[kind] = (pkl, d / ("images" if kind == "folder" else "images.zip"))
    cam_pkl = tmp_path_factory.mktemp("h36m_cams") / "camera_data.pkl"
    write_camera_data(cam_pkl)
    return out, entries, truth, cam_pkl


@pytest.mark.parametrize("kind", ["folder", "zip"])
def test_round_trip_uses_the_real_skeleton(h36m, kind):
    paths, entries, truth, _ = h36m
    frames = read_h36m_frames(*paths[kind])
    assert len(frames) == len(truth) and frames[0].num_views == 4
    for fr in frames:
        gt = truth[(fr.subject, fr.action, fr.subaction, fr.frame)]
        np.testing.assert_allclose(fr.joints_3d, gt, atol=1e-9)
        np.testing.assert_allclose(fr.limb_dirs, limb_directions(gt), atol=1e-12)
        assert fr.skeleton is H36M17 and fr.images[3].read().shape == (1002, 1000, 3)
    # the universal skeleton would give other bone lengths
    fr = frames[0]
    e = next(d for d in entries if d["subject"] == fr.subject and d["image_id"] == fr.frame
             and d["action"] == fr.action and d["camera_id"] == 0)
    assert np.abs(e["joints_3d"] - e["joints_3d_camera"]).max() > 10


def test_projection_matches_h36m_joints_2d_within_a_pixel(h36m):
    paths, *_ = h36m
    for fr in read_h36m_frames(paths["folder"][0]):
        for v, cam in enumerate(fr.cameras):
            err = np.linalg.norm(cam.project(fr.joints_3d) - fr.joints_2d[v], axis=-1)
            assert err.max() < 1.0  # Human3.6M's tangential formula vs OpenCV's


def test_camera_data_pkl_gives_the_same_rig(h36m):
    paths, _, _, cam_pkl = h36m
    a = read_h36m_frames(paths["folder"][0])
    b = read_h36m_frames(paths["folder"][0], camera_data=cam_pkl)
    for fa, fb in zip(a, b):
        for ca, cb in zip(fa.cameras, fb.cameras):
            np.testing.assert_allclose(ca.R, cb.R, atol=1e-12)
            np.testing.assert_allclose(ca.t, cb.t, atol=1e-9)
            np.testing.assert_allclose(ca.K, cb.K, atol=1e-12)
            assert ca.image_size == cb.image_size


def test_protocol_split_and_step(h36m):
    paths, *_ = h36m
    assert H36M.train_subjects == (1, 5, 6, 7, 8) and H36M.test_subjects == (9, 11)
    frames = read_h36m_frames(paths["folder"][0], subjects=(11,), step=2)
    assert {f.subject for f in frames} == {11} and len(frames) == 3  # 6 instants, every 2nd


def test_virtual_imu_noise(h36m):
    paths, *_ = h36m
    clean = read_h36m_frames(paths["folder"][0])
    noisy = read_h36m_frames(paths["folder"][0],
                             imu_noise=ImuNoiseConfig(white_noise_deg=5.0), seed=1)
    err = np.concatenate([direction_error_deg(a.limb_dirs, b.limb_dirs).ravel()
                          for a, b in zip(clean, noisy)])
    # a rotation of RMS angle 5 deg moves a direction by 0..5 deg: mean ~ 5 * pi/4 * sqrt(2/3)
    assert 1.5 < err.mean() < 6.0 and err.max() < 25
    dropped = read_h36m_frames(paths["folder"][0], imu_noise=ImuNoiseConfig(dropout_prob=1.0))
    assert np.isnan(dropped[0].limb_dirs).all()


def test_twist_free_bone_rotations_carry_z_to_the_limb():
    d = np.random.default_rng(0).normal(size=(50, 3))
    d[0] = [0, 0, 1]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    R = twist_free_bone_rotations(d)
    np.testing.assert_allclose(R[..., 2], d, atol=1e-12)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_missing_real_skeleton_key(tmp_path):
    entries, _ = h36m_entries(subjects=(9,), actions=(2,), num_frames=1, with_real_key=False)
    pkl = write_h36m_toolbox(tmp_path, entries)
    with pytest.raises(InputFileError, match=r"entry 0 key 'joints_3d_camera'.*allow_universal"):
        read_h36m_frames(pkl)
    with pytest.warns(UserWarning, match="universal"):
        frames = read_h36m_frames(pkl, allow_universal=True)
    assert len(frames) == 1


def test_inconsistent_views_and_missing_image(h36m, tmp_path):
    paths, entries, _, _ = h36m
    broken = [dict(e) for e in entries]
    broken[1]["joints_3d_camera"] = broken[1]["joints_3d_camera"] + 50.0
    p = tmp_path / "h36m_validation.pkl"
    p.write_bytes(pickle.dumps(broken))
    with pytest.raises(InputFileError, match=r"entries \[1, 4, 7, 10\] key 'joints_3d_camera'"):
        read_h36m_frames(p)
    pkl, zpath = paths["zip"]
    bad = tmp_path / "images.zip"
    drop = entries[5]["image"]
    with zipfile.ZipFile(zpath) as src, zipfile.ZipFile(bad, "w") as dst:
        for n in src.namelist():
            if n != f"images/{drop}":
                dst.writestr(n, src.read(n))
    with pytest.raises(InputFileError) as e:
        read_h36m_frames(pkl, bad)
    assert str(bad) in str(e.value) and drop in str(e.value)


def test_table4_layouts():
    rng = np.random.default_rng(0)
    errors = {"A": rng.uniform(10, 20, (6, 17)), "B": rng.uniform(30, 40, (6, 17))}
    t = joint_type_table(errors, H36M17, "Table 4")
    assert list(t.columns)[:2] == ["Hip", "Knee"] and t.columns[-1] == "Mean (all)"
    hip = H36M17.group("hip")
    assert t.rows[0][1][0] == pytest.approx(errors["A"][:, hip].mean())
    assert t.rows[1][1][-1] == pytest.approx(errors["B"].mean())
    per_frame = {k: v.mean(1) for k, v in errors.items()}
    a = action_table(per_frame, np.array([2, 2, 15, 15, 15, 9]), "Table 4 by action")
    assert list(a.columns) == ["Directions", "Purchases", "Walking", "Avg"]
    assert a.rows[0][1][2] == pytest.approx(per_frame["A"][2:5].mean())
    assert "Table 4 by action (mm)" in a.render()


def test_export_bundle_h36m_end_to_end(h36m, tmp_path):
    import contextlib
    import io
    import json

    from imupose.cli import main
    from imupose.formats.bundle import load_bundle

    paths, _, truth, _ = h36m
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(["export-bundle", "--dataset", "h36m", "--source", str(paths["folder"][0]),
                   "--oracle-heatmaps", "--imu-noise-deg", "3", "-o", str(tmp_path / "b"),
                   "--no-progress"])
    assert rc == 0 and "wrote 4 bundles (12 frames, 4 views)" in out.getvalue()
    index = json.loads((tmp_path / "b" / "index.json").read_text())["bundles"]
    assert {e["file"] for e in index} == {"s9_Directions-1.npz", "s9_Walking-1.npz",
                                          "s11_Directions-1.npz", "s11_Walking-1.npz"}
    b = load_bundle(tmp_path / "b" / "s11_Walking-1.npz")
    assert b.skeleton is H36M17 and b.subject == "S11" and list(b.frame_ids) == [1, 2, 3]
    gt = np.stack([truth[(11, 15, 1, i)] for i in (1, 2, 3)])
    np.testing.assert_allclose(b.joints_3d, gt, atol=1e-9)
    err = direction_error_deg(b.limb_dirs, limb_directions(gt))
    assert 0.1 < err.mean() < 6  # noisy virtual IMUs
    assert [c.image_size for c in b.cameras()][0] == (1000, 1002)


class _Evil:
    def __reduce__(self):
        return (print, ("pwned",))


def test_pickles_with_foreign_classes_are_refused(tmp_path):
    p = tmp_path / "h36m_validation.pkl"
    p.write_bytes(pickle.dumps([{"image": "x", "payload": _Evil()}]))
    with pytest.raises(InputFileError, match=r"pickle.*builtins.print is not allowed"):
        read_h36m_frames(p)
