"""Total Capture adapters on fixtures written in the release's and the toolbox's formats."""

from __future__ import annotations

import re
import warnings
import zipfile

import cv2
import numpy as np
import pytest
from fixtures_totalcapture import (
    LIMB_SENSORS,
    ring_rig,
    tc16_from_vicon,
    toolbox_entries,
    vicon_poses,
    write_imu_calibration,
    write_release,
    write_toolbox,
    write_vicon_positions,
    write_video,
    write_xsens_sensors,
)

from imupose.dataset_tables import totalcapture_table3
from imupose.datasets.multiview_frames import box_affine
from imupose.datasets.protocols import TOTALCAPTURE
from imupose.datasets.totalcapture import (
    MisalignedSequenceError,
    check_alignment,
    direction_error_deg,
    limb_axes_from_vicon,
    load_rig,
    load_sequence,
    read_imu_calibration,
    read_toolbox_frames,
    read_vicon_positions,
    read_xsens_sensors,
)
from imupose.datasets.totalcapture.names import VICON_JOINTS, XSENS_SENSORS
from imupose.errors import InputFileError
from imupose.skeleton import TOTALCAPTURE16
from imupose.tables import Table


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    root = tmp_path_factory.mktemp("tc_release")
    rig, truths = write_release(root, [(1, "walking", 2), (4, "acting", 3)], num_frames=6)
    return root, rig, truths


# --------------------------------------------------------------------------- round trips


def test_vicon_round_trip_inches_to_mm(tmp_path):
    pos = vicon_poses(4, np.random.default_rng(1))
    write_vicon_positions(tmp_path / "gt_skel_gbl_pos.txt", pos, digits=6)
    v = read_vicon_positions(tmp_path / "gt_skel_gbl_pos.txt")
    assert v.joint_names == VICON_JOINTS and v.positions_mm.shape == (4, 21, 3)
    # 6 decimals of an inch = 2.54e-5 mm of rounding
    np.testing.assert_allclose(v.positions_mm, pos, atol=2e-5)
    np.testing.assert_allclose(v.to_skeleton(), tc16_from_vicon(pos), atol=2e-5)
    # joint map: root = Hips, lshoulder = LeftArm, rwrist = RightHand
    tc = v.to_skeleton()
    assert np.allclose(tc[:, TOTALCAPTURE16.index("lshoulder")],
                       v.positions_mm[:, VICON_JOINTS.index("LeftArm")])
    assert np.allclose(tc[:, TOTALCAPTURE16.index("rwrist")],
                       v.positions_mm[:, VICON_JOINTS.index("RightHand")])


@pytest.mark.parametrize("aux", [False, True])
def test_xsens_round_trip(tmp_path, aux):
    rng = np.random.default_rng(2)
    q = rng.normal(size=(3, 13, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    acc = rng.normal(size=(3, 13, 3))
    extra = rng.normal(size=(3, 13, 6)) if aux else None
    write_xsens_sensors(tmp_path / "s1_acting1_Xsens.sensors", q, acc, aux=extra)
    rec = read_xsens_sensors(tmp_path / "s1_acting1_Xsens.sensors")
    assert rec.sensor_names == XSENS_SENSORS
    assert rec.frame_index.tolist() == [1, 2, 3]
    np.testing.assert_allclose(rec.quat_wxyz, q, atol=1e-11)
    np.testing.assert_allclose(rec.acc, acc, atol=1e-11)
    if aux:
        np.testing.assert_allclose(rec.aux, extra, atol=1e-11)
    else:
        assert rec.aux is None


def test_imu_calibration_is_stored_xyzw(tmp_path):
    q = {"Head": np.array([0.5, 0.5, -0.5, 0.5]), "L_UpArm": np.array([0.0, 1.0, 0.0, 0.0])}
    write_imu_calibration(tmp_path / "c.txt", q)
    text = (tmp_path / "c.txt").read_text().splitlines()
    assert text[0] == "2" and text[2].split()[1:] == ["1.000000000000", "0.000000000000",
                                                      "0.000000000000", "0.000000000000"]
    back = read_imu_calibration(tmp_path / "c.txt")
    np.testing.assert_allclose(back["Head"], q["Head"], atol=1e-12)
    np.testing.assert_allclose(back["L_UpArm"], q["L_UpArm"], atol=1e-12)


def test_calibration_round_trip_through_load_rig(release):
    root, rig, _ = release
    back = load_rig(root, cameras=(1, 3, 5, 7))
    assert sorted(back) == list(range(1, 9))
    for c, cam in back.items():
        ref = rig[c - 1]
        np.testing.assert_allclose(cam.K, ref.K, atol=1e-9)
        np.testing.assert_allclose(cam.R, ref.R, atol=1e-12)
        np.testing.assert_allclose(cam.t, ref.t, atol=1e-9)
        np.testing.assert_allclose(cam.dist, ref.dist, atol=1e-10)
        assert cam.image_size == ref.image_size


# --------------------------------------------------------------------------- bone vectors


def test_bone_vectors_from_raw_imu_files_equal_ground_truth(release):
    root, _, truths = release
    for t in truths:
        seq = load_sequence(root, t.subject, t.action, t.subaction)
        assert seq.alignment.aligned
        err = np.abs(seq.limb_dirs - t.limb_dirs).max()
        assert err < 1e-6, err
        ang = direction_error_deg(seq.limb_dirs, t.limb_dirs).max()
        assert ang < 1e-4
        # the bone orientations themselves (up to the quaternion sign)
        dots = np.abs(np.sum(seq.q_bone_world * t.q_bone_world, axis=-1))
        assert np.all(dots > 1 - 1e-9)
        np.testing.assert_allclose(seq.joints_3d, t.joints_tc16, atol=2e-5)


def test_formula_order_matters(release):
    """A wrong composition order (e.g. q_sensor ⊗ q_ref) must not reproduce the truth."""
    from imupose.imu.quaternion import quat_conjugate, quat_multiply

    root, _, truths = release
    t = truths[0]
    seq_dir = root / "s1" / "walking2"
    rec = read_xsens_sensors(seq_dir / "s1_walking2_Xsens.sensors")
    ref = read_imu_calibration(seq_dir / "s1_walking2_calib_imu_ref.txt")
    bone = read_imu_calibration(seq_dir / "s1_walking2_calib_imu_bone.txt")
    s = rec.sensor(LIMB_SENSORS[0])
    wrong = quat_multiply(quat_multiply(rec.quat_wxyz[:, s], ref[LIMB_SENSORS[0]]),
                          quat_conjugate(bone[LIMB_SENSORS[0]]))
    assert np.abs(np.abs(np.sum(wrong * t.q_bone_world[:, 0], -1)) - 1).max() > 1e-3


def test_limb_axes_from_vicon_recover_bvh_axes(release):
    root, _, truths = release
    t = truths[0]
    seq = load_sequence(root, t.subject, t.action, t.subaction)
    axes = limb_axes_from_vicon(seq.q_bone_world, seq.joints_3d)
    np.testing.assert_allclose(axes, t.limb_axes, atol=1e-6)


# --------------------------------------------------------------------------- alignment


def test_misaligned_sequence_is_reported_not_truncated(tmp_path):
    rig, truths = write_release(tmp_path, [(2, "freestyle", 3)], num_frames=5)
    write_video(tmp_path / "s2" / "freestyle3" / "TC_S2_freestyle3_cam5.mp4", 4)
    with pytest.raises(MisalignedSequenceError) as e:
        load_sequence(tmp_path, 2, "freestyle", 3)
    msg = str(e.value)
    assert "s2/freestyle3" in msg and "vicon 5" in msg and "xsens 5" in msg and "cam5 4" in msg
    assert e.value.report.counts["cam5"] == 4 and not e.value.report.aligned
    with pytest.warns(UserWarning, match="keeping the first 4 frames"):
        seq = load_sequence(tmp_path, 2, "freestyle", 3, on_mismatch="truncate")
    assert seq.num_frames == 4 and seq.limb_dirs.shape == (4, 8, 3)
    np.testing.assert_allclose(seq.limb_dirs, truths[0].limb_dirs[:4], atol=1e-6)
    reports = check_alignment(tmp_path, [(2, "freestyle", 3)])
    assert not reports[0].aligned and reports[0].common_frames == 4


def test_xsens_frame_index_jump_is_reported(tmp_path):
    write_release(tmp_path, [(3, "acting", 3)], num_frames=4)
    p = tmp_path / "s3" / "acting3" / "s3_acting3_Xsens.sensors"
    lines = p.read_text().splitlines()
    lines[1 + 2 * 14] = "7"  # the third frame's index line
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(MisalignedSequenceError, match="xsens frame index jumps from 2 to 7"):
        load_sequence(tmp_path, 3, "acting", 3)


def test_frames_project_and_box_like_the_toolbox(release):
    root, _, truths = release
    rig = load_rig(root)
    t = truths[0]
    seq = load_sequence(root, t.subject, t.action, t.subaction)
    frames = seq.frames(rig, cameras=TOTALCAPTURE.cameras)
    assert len(frames) == 6 and frames[0].num_views == 4 and frames[0].camera_ids == (0, 2, 4, 6)
    for fr in frames:
        for v, c in enumerate(TOTALCAPTURE.cameras):
            uv, center, scale = _gendb_reference(fr.joints_3d, rig[c])
            np.testing.assert_allclose(fr.joints_2d[v], uv, atol=1e-6)
            np.testing.assert_allclose(fr.center[v], center, atol=1e-6)
            np.testing.assert_allclose(fr.scale[v], scale, atol=1e-8)
        assert fr.images[2].frame == fr.frame and fr.images[2].path.endswith("cam5.mp4")
    img = frames[3].images[1].read()
    assert img.shape == (108, 192, 3)
    ext = seq.frames(rig, cameras=(3,), images_dir="extracted/images")
    assert ext[4].images[0].path == "extracted/images/s_01_act_02_subact_02_ca_03/000004.jpg"


def _gendb_reference(joints_mm, cam):
    """The toolbox's own arithmetic (gendb.py): metres, extrinsics, 1 + k r^2, intrinsics."""
    K, k1 = cam.K, cam.dist[0]
    ext = np.concatenate([cam.R, cam.t[:, None] / 1000.0], axis=1)

    def to_uv(xyz):  # (3, n) camera frame
        xy1 = xyz / xyz[2]
        r2 = xy1[0] ** 2 + xy1[1] ** 2
        xy1 = xy1 * np.array([1 + k1 * r2, 1 + k1 * r2, np.ones_like(r2)])
        return (K @ xy1)[:2]

    pts = np.vstack([joints_mm.T / 1000.0, np.ones(len(joints_mm))])
    uv = to_uv(ext @ pts).T
    root = ext @ np.append(joints_mm[0] / 1000.0, 1.0)
    tl, br = root.copy(), root.copy()
    tl[:2] -= (1.0, 0.9)
    br[:2] += (1.0, 1.1)
    box = to_uv(np.stack([root, tl, br], axis=1))
    return uv, box[:, 0], (box[:, 2] - box[:, 1]) / 200.0


def test_box_affine_conventions():
    rng = np.random.default_rng(3)
    center, scale = rng.uniform(50, 900, 2), rng.uniform(0.5, 3, 2)
    A = box_affine(center, scale, (256, 192), "toolbox")
    # the toolboxes' get_affine_transform (rotation 0) from its three points
    src_w = scale[0] * 200
    src = np.float32([center, center + [0, -src_w / 2], center + [-src_w / 2, -src_w / 2]])
    dst = np.float32([[128, 96], [128, 96 - 128], [0, 96 - 128]])
    np.testing.assert_allclose(A, cv2.getAffineTransform(src, dst), atol=1e-3)
    B = box_affine(center, scale, (256, 192))
    # imupose: box edges -> -0.5 and W - 0.5 along the (grown) width
    w = max(src_w, scale[1] * 200 * 256 / 192)
    left = B @ np.array([center[0] - w / 2, center[1], 1.0])
    right = B @ np.array([center[0] + w / 2, center[1], 1.0])
    np.testing.assert_allclose([left[0], right[0]], [-0.5, 255.5], atol=1e-9)


# --------------------------------------------------------------------------- toolbox form


@pytest.fixture(scope="module")
def toolbox(release, tmp_path_factory):
    _, rig, truths = release
    entries = [e for t in truths for e in toolbox_entries(t, rig)]
    out = {}
    for kind in ("folder", "zip"):
        d = tmp_path_factory.mktemp(f"tc_toolbox_{kind}")
        pkl = write_toolbox(d, entries, images=kind)
        out[kind] = (pkl, d / ("images" if kind == "folder" else "images.zip"))
    return out, truths, entries


@pytest.mark.parametrize("kind", ["folder", "zip"])
def test_toolbox_round_trip(toolbox, kind):
    paths, truths, _ = toolbox
    pkl, images = paths[kind]
    frames = read_toolbox_frames(pkl, images, cameras=(0, 2, 4, 6))
    assert len(frames) == sum(t.joints_tc16.shape[0] for t in truths)
    by_key = {(t.subject, t.subaction): t for t in truths}
    rig = ring_rig()
    for fr in frames:
        t = by_key[(fr.subject, fr.subaction)]
        np.testing.assert_allclose(fr.joints_3d, t.joints_tc16[fr.frame], atol=1e-9)
        np.testing.assert_allclose(fr.limb_dirs, t.limb_dirs[fr.frame], atol=1e-9)
        for v, c in enumerate((0, 2, 4, 6)):
            np.testing.assert_allclose(fr.cameras[v].R, rig[c].R, atol=1e-12)
            np.testing.assert_allclose(fr.cameras[v].t, rig[c].t, atol=1e-9)
            np.testing.assert_allclose(fr.joints_2d[v], rig[c].project(fr.joints_3d), atol=1e-9)
    img = frames[0].images[0].read()
    assert img.shape == (108, 192, 3) and img.dtype == np.uint8
    crops = frames[0].crops((64, 48))
    assert crops.shape == (4, 48, 64, 3)


def test_toolbox_zip_and_folder_decode_the_same(toolbox):
    paths, _, _ = toolbox
    a = read_toolbox_frames(*paths["folder"])[5].images[1].read()
    b = read_toolbox_frames(*paths["zip"])[5].images[1].read()
    np.testing.assert_array_equal(a, b)


def test_toolbox_image_missing_from_zip(toolbox, tmp_path):
    paths, _, entries = toolbox
    pkl, zpath = paths["zip"]
    bad = tmp_path / "images.zip"
    with zipfile.ZipFile(zpath) as src, zipfile.ZipFile(bad, "w") as dst:
        for n in src.namelist():
            if not n.endswith("ca_05/000003.jpg") or "act_02" not in n:
                dst.writestr(n, src.read(n))
    with pytest.raises(InputFileError) as e:
        read_toolbox_frames(pkl, bad)
    msg = str(e.value)
    assert str(bad) in msg and "images/s_01_act_02_subact_02_ca_05/000003.jpg" in msg


def test_toolbox_missing_key_and_bad_shape(toolbox, tmp_path):
    import pickle

    _, _, entries = toolbox
    broken = [dict(e) for e in entries]
    del broken[7]["joints_gt"]
    p = tmp_path / "totalcapture_validation.pkl"
    p.write_bytes(pickle.dumps(broken))
    # entry 7 is frame 1 of camera 1: its group's first view is camera 0 (entry 1), so
    # select camera 1 first to read entry 7's ground truth
    with pytest.raises(InputFileError, match=r"entry 7 .*'joints_gt'"):
        read_toolbox_frames(p, None, cameras=(1, 2))
    broken = [dict(e) for e in entries]
    broken[3]["joints_2d"] = np.zeros((15, 2))
    p.write_bytes(pickle.dumps(broken))
    with pytest.raises(InputFileError, match=r"entry 3 key 'joints_2d': expected shape \(16, 2\)"):
        read_toolbox_frames(p, None)
    p.write_bytes(b"not a pickle")
    with pytest.raises(InputFileError, match="pickle"):
        read_toolbox_frames(p, None)


# --------------------------------------------------------------------------- corrupted


def _copy_release(release, tmp_path):
    import shutil

    root, _, _ = release
    dst = tmp_path / "rel"
    shutil.copytree(root, dst)
    return dst


def test_truncated_sensors_file(release, tmp_path):
    root = _copy_release(release, tmp_path)
    p = root / "s1" / "walking2" / "s1_walking2_Xsens.sensors"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-5]) + "\n")
    with pytest.raises(InputFileError) as e:
        load_sequence(root, 1, "walking", 2)
    msg = str(e.value)
    assert str(p) in msg and f"line {len(lines) - 4}" in msg and "truncated" in msg


def test_wrong_column_counts(release, tmp_path):
    root = _copy_release(release, tmp_path)
    d = root / "s1" / "walking2"
    vicon = d / "gt_skel_gbl_pos.txt"
    lines = vicon.read_text().splitlines()
    lines[3] = lines[3].rsplit("\t", 2)[0]  # drop the last joint of frame 3
    vicon.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=r"gt_skel_gbl_pos.txt: line 4: expected 63 values"):
        read_vicon_positions(vicon)
    sensors = d / "s1_walking2_Xsens.sensors"
    lines = sensors.read_text().splitlines()
    lines[5] = lines[5].rsplit("\t", 1)[0]
    sensors.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=r"Xsens.sensors: line 6: expected 7 values"):
        read_xsens_sensors(sensors)
    calib = d / "s1_walking2_calib_imu_bone.txt"
    lines = calib.read_text().splitlines()
    lines[2] = lines[2] + " 0.5"
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError,
                       match=r"calib_imu_bone.txt: line 3: expected '<sensor> x y z w'"):
        read_imu_calibration(calib)


def test_truncated_calibration_and_vicon_header(release, tmp_path):
    root = _copy_release(release, tmp_path)
    d = root / "s4" / "acting3"
    ref = d / "s4_acting3_calib_imu_ref.txt"
    ref.write_text("\n".join(ref.read_text().splitlines()[:9]) + "\n")
    with pytest.raises(InputFileError,
                       match=r"calib_imu_ref.txt: line 10: expected sensor 9 of 13"):
        read_imu_calibration(ref)
    vicon = d / "gt_skel_gbl_pos.txt"
    lines = vicon.read_text().splitlines()
    lines[0] = lines[0].replace("LeftForeArm", "LeftElbow")
    vicon.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=r"line 1 \(header\).*LeftForeArm"):
        read_vicon_positions(vicon)


def test_camera_missing_from_calibration(release, tmp_path):
    root = _copy_release(release, tmp_path)
    cal = root / "calibration.cal"
    lines = cal.read_text().splitlines()
    cal.write_text("\n".join(["6 1"] + lines[1:1 + 6 * 7]) + "\n")
    with pytest.raises(InputFileError) as e:
        load_rig(root, cameras=TOTALCAPTURE.cameras)
    assert str(cal) in str(e.value) and "camera 7" in str(e.value)
    rig = load_rig(root)
    seq = load_sequence(root, 1, "walking", 2, cameras=(1, 7))
    with pytest.raises(InputFileError, match="camera 7"):
        seq.frames(rig)


# --------------------------------------------------------------------------- protocol, table


def test_protocol_of_the_paper():
    train, test = TOTALCAPTURE.sequences("train"), TOTALCAPTURE.sequences("test")
    assert len(train) == 27 and len(test) == 15
    assert {s for s, _, _ in train} == {1, 2, 3} and {s for s, _, _ in test} == {1, 2, 3, 4, 5}
    assert (1, "walking", 2) not in train and (2, "walking", 3) in train
    assert {(a, i) for _, a, i in test} == {("walking", 2), ("freestyle", 3), ("acting", 3)}
    assert not set(train) & set(test)
    assert TOTALCAPTURE.cameras == (1, 3, 5, 7) and TOTALCAPTURE.camera_ids == (0, 2, 4, 6)


def test_table3_cells_are_frame_means():
    subjects = np.array([1, 1, 2, 4, 5, 5, 3])
    actions = np.array([2, 2, 5, 3, 2, 2, 3])  # toolbox ids: walking, freestyle, acting
    subactions = np.array([2, 2, 3, 3, 2, 2, 3])
    errors = {"A": np.array([10.0, 20, 30, 40, 50, 70, 60])}
    t = totalcapture_table3(errors, subjects, actions, subactions)
    assert isinstance(t, Table)
    assert list(t.columns) == [f"{g} {c}" for g in ("seen", "unseen")
                               for c in ("W2", "FS3", "A3", "Mean")]
    np.testing.assert_allclose(t.rows[0][1], [15, 30, 60, 30, 60, np.nan, 40, 160 / 3])
    text = t.render()
    assert "seen subjects S1,2,3 | unseen subjects S4,5" in text and " - " in text
    # a frame of another sequence (walking 1) is in no column
    t2 = totalcapture_table3({"A": np.array([1.0, 1000])}, [1, 1], ["walking", "walking"],
                             [2, 1])
    assert t2.rows[0][1][0] == 1.0 and t2.rows[0][1][3] == 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        totalcapture_table3({"B": np.full(7, np.nan)}, subjects, actions, subactions)


# --------------------------------------------------------------------------- export-bundle


def _cli(*argv):
    import contextlib
    import io

    from imupose.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(list(argv))
    assert rc == 0, argv
    return out.getvalue()


def test_export_bundle_raw_end_to_end(tmp_path):
    import json

    from imupose.formats.bundle import load_bundle
    from imupose.formats.estimate_file import load_estimate
    from imupose.heatmaps import decode_heatmaps, heatmap_to_image
    from imupose.metrics import joint_errors

    seqs = [s for s in TOTALCAPTURE.sequences("test") if s[0] in (1, 4)]
    _, truths = write_release(tmp_path / "tc", seqs, num_frames=2)
    text = _cli("export-bundle", "--dataset", "totalcapture-raw", "--source",
                str(tmp_path / "tc"), "--subjects", "1,4", "--oracle-heatmaps",
                "-o", str(tmp_path / "b"), "--no-progress")
    assert "wrote 6 bundles (12 frames, 4 views)" in text
    index = json.loads((tmp_path / "b" / "index.json").read_text())["bundles"]
    assert [e["file"] for e in index][:3] == ["s1_walking2.npz", "s1_acting3.npz",
                                              "s1_freestyle3.npz"]
    truth = {(t.subject, t.action, t.subaction): t for t in truths}
    subjects, actions, subactions, errors = [], [], [], []
    for e in index:
        b = load_bundle(tmp_path / "b" / e["file"])
        t = truth[(e["subject"], e["action_name"][:-1], e["subaction"])]
        assert b.subject == f"S{e['subject']}" and b.action == e["action_name"]
        assert b.heatmaps.shape == (2, 4, 16, 64, 64)
        np.testing.assert_allclose(b.limb_dirs, t.limb_dirs, atol=1e-6)
        np.testing.assert_allclose(b.joints_3d, t.joints_tc16, atol=2e-5)
        # decoding the heatmaps and mapping back through heatmap_from_image gives joints_2d
        xy, conf = decode_heatmaps(b.heatmaps.astype(np.float64))
        back = heatmap_to_image(xy, b.heatmap_from_image)
        from imupose.geometry.camera import apply_affine

        hm_xy = apply_affine(b.joints_2d, b.heatmap_from_image)  # (N, V, J, 2) heatmap px
        inside = np.all((hm_xy >= 1) & (hm_xy <= 62), axis=-1)  # peak not on the border
        ok = b.visibility & inside & (conf > 0.5)
        assert ok.mean() > 0.5
        assert np.abs(back - b.joints_2d)[ok].max() < 0.05
        out = tmp_path / f"{e['file']}.est.npz"
        _cli("estimate", str(tmp_path / "b" / e["file"]), "--method", "triangulate",
             "-o", str(out), "--no-progress")
        err = joint_errors(load_estimate(out).poses_3d, b.joints_3d).mean(1)
        subjects += [e["subject"]] * 2
        actions += [e["action"]] * 2
        subactions += [e["subaction"]] * 2
        errors.append(err)
    errors = np.concatenate(errors)
    assert errors.max() < 5.0  # exact oracle heatmaps, decoded to ~0.01 px
    table = totalcapture_table3({"triangulate": errors}, subjects, actions, subactions)
    values = np.array(table.rows[0][1])
    assert np.isfinite(values).all()
    text = _cli("evaluate", str(tmp_path / "s1_walking2.npz.est.npz"), "--gt",
                str(tmp_path / "b" / "s1_walking2.npz"))
    assert "MPJPE (mm)" in text and "triangulate" in text


def test_export_bundle_toolbox_feeds_crops_to_the_model(toolbox, tmp_path):
    import torch

    from imupose.datasets.export import ModelHeatmaps, export_bundles

    paths, _, _ = toolbox
    pkl, images = paths["zip"]
    frames = read_toolbox_frames(pkl, images)[:3]
    seen = []

    def predict(x: torch.Tensor) -> torch.Tensor:  # (B, 3, H, W) uint8 RGB -> (B, J, h, w)
        seen.append(x.clone())
        pooled = torch.nn.functional.avg_pool2d(x.float(), 4)  # (B, 3, 12, 16)
        return pooled.mean(1, keepdim=True).repeat(1, 16, 1, 1) / 255.0

    source = ModelHeatmaps(predict, crop_size=(64, 48), batch_size=5)
    index = export_bundles(frames, tmp_path / "b", source, (64, 48),
                           lambda k: (f"s{k[0]}", f"S{k[0]}", "walking2"), progress=False)
    assert index[0]["frames"] == 3
    got = torch.cat(seen).numpy().transpose(0, 2, 3, 1)  # (N*V, H, W, 3)
    want = np.concatenate([f.crops((64, 48))[..., ::-1] for f in frames])
    np.testing.assert_array_equal(got, want)


def test_training_frame_source_feeds_the_multiview_dataset(toolbox):
    from imupose.training.data import AdapterSource
    from imupose.training.samples import MultiViewDataset, check_frame

    paths, _, _ = toolbox
    frames = read_toolbox_frames(*paths["folder"])[:2]
    source = AdapterSource(frames, (64, 64))
    f0 = source[0]
    check_frame(f0, 16)
    np.testing.assert_array_equal(f0.images, frames[0].crops((64, 64))[..., ::-1])
    ds = MultiViewDataset(source, (16, 16), 1.0, limb_lengths=np.full(8, 300.0))
    sample = ds[1]
    assert sample["images"].shape == (4, 3, 64, 64) and sample["target"].shape == (4, 16, 16, 16)
    np.testing.assert_allclose(sample["limb_dirs"].numpy(), frames[1].limb_dirs, atol=1e-6)


def test_wrong_limb_axes_are_flagged_and_vicon_axes_fix_them(tmp_path):
    _, truths = write_release(tmp_path, [(2, "walking", 2)], num_frames=6)
    bvh = tmp_path / "s2" / "walking2" / "walking2_BlenderZXY_YmZ.bvh"
    lines = bvh.read_text().splitlines()
    for k, ln in enumerate(lines):  # a wrong axis convention: offsets (x, y, z) -> (y, z, x)
        m = re.match(r"(\s*)OFFSET (\S+) (\S+) (\S+)", ln)
        if m:
            pad, x, y, z = m.groups()
            lines[k] = f"{pad}OFFSET {y} {z} {x}"
    bvh.write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning, match="IMU limb directions disagree with Vicon"):
        load_sequence(tmp_path, 2, "walking", 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        seq = load_sequence(tmp_path, 2, "walking", 2, limb_axes="vicon")
    np.testing.assert_allclose(seq.limb_dirs, truths[0].limb_dirs, atol=1e-6)


def test_download_layout(tmp_path):
    import shutil

    _, truths = write_release(tmp_path / "flat", [(5, "acting", 3)], num_frames=3)
    src = tmp_path / "flat" / "s5" / "acting3"
    dst = tmp_path / "dl"
    for sub in ("imu", "gyro_mag", "vicon/acting3", "video/acting3"):
        (dst / "S5" / sub).mkdir(parents=True)
    shutil.copy(tmp_path / "flat" / "calibration.cal", dst)
    for f in src.iterdir():
        if f.name.startswith("TC_"):
            shutil.copy(f, dst / "S5" / "video" / "acting3")
        elif f.name.endswith((".txt", ".bvh")) and "calib" not in f.name:
            shutil.copy(f, dst / "S5" / "vicon" / "acting3")
        elif "calib" in f.name:
            shutil.copy(f, dst / "S5" / "imu")
    # only the AuxFields file, capitalised as in the release
    rec = read_xsens_sensors(src / "s5_acting3_Xsens.sensors")
    write_xsens_sensors(dst / "S5" / "gyro_mag" / "Acting3_Xsens_AuxFields.sensors",
                        rec.quat_wxyz, rec.acc, aux=np.zeros(rec.acc.shape[:2] + (6,)))
    seq = load_sequence(dst, 5, "acting", 3)
    np.testing.assert_allclose(seq.limb_dirs, truths[0].limb_dirs, atol=1e-6)
    assert seq.paths.sensors.name == "Acting3_Xsens_AuxFields.sensors"


def test_export_bundle_with_a_checkpoint(toolbox, tmp_path):
    """``--model CHECKPOINT``: a tiny untrained network, only the plumbing is checked."""
    from imupose.formats.bundle import load_bundle
    from imupose.models.checkpoint import build_model, save_checkpoint
    from imupose.training.config import TrainConfig

    cfg = TrainConfig()
    cfg.model.arch, cfg.model.width, cfg.model.deconv_channels = "resnet18", 8, (16, 16, 16)
    cfg.data.image_size, cfg.data.heatmap_size = (64, 64), (16, 16)
    ckpt = tmp_path / "model.pt"
    mc = cfg.model_config()
    save_checkpoint(ckpt, build_model(mc, TOTALCAPTURE16), mc, np.full(8, 300.0))
    paths, _, _ = toolbox
    pkl, images = paths["zip"]
    _cli("export-bundle", "--dataset", "totalcapture", "--source", str(pkl), "--images",
         str(images), "--model", str(ckpt), "--subjects", "1", "-o", str(tmp_path / "b"),
         "--no-progress")
    b = load_bundle(tmp_path / "b" / "s1_walking2.npz")
    assert b.heatmaps.shape == (6, 4, 16, 16, 16) and np.all(b.heatmaps >= 0)
    from imupose.geometry.camera import scale_affine

    fr = next(f for f in read_toolbox_frames(pkl, images) if f.subject == 1 and f.frame == 0)
    want = scale_affine(box_affine(fr.center, fr.scale, (64, 64)), (64, 64), (16, 16))
    np.testing.assert_allclose(b.heatmap_from_image[0], want, atol=1e-9)


def test_export_in_chunks_equals_one_pass(toolbox, tmp_path):
    from imupose.datasets.export import OracleHeatmaps, export_bundles
    from imupose.formats.bundle import load_bundle

    paths, _, _ = toolbox
    frames = [f for f in read_toolbox_frames(paths["folder"][0]) if f.subject == 4]

    def name(k):
        return f"s{k[0]}", f"S{k[0]}", "acting3"

    for chunk, out in ((64, "a"), (4, "b")):
        export_bundles(frames, tmp_path / out, OracleHeatmaps(noise_px=0.5, seed=3),
                       (256, 256), name, progress=False, chunk=chunk)
    a, b = load_bundle(tmp_path / "a" / "s4.npz"), load_bundle(tmp_path / "b" / "s4.npz")
    assert a.num_frames == b.num_frames == 6
    for key in ("heatmaps", "heatmap_from_image", "limb_dirs", "joints_3d", "joints_2d",
                "frame_ids"):  # the jitter is drawn in frame order either way
        np.testing.assert_allclose(getattr(a, key), getattr(b, key), atol=1e-6)
    # a sequence of 6 frames read by a step-1 video reader: the capture cache stays bounded
    from imupose.datasets import multiview_frames as mvf

    assert len(mvf._CAPTURES) <= mvf._MAX_CAPTURES


def test_truncated_calibration_vicon_and_pickle(release, toolbox, tmp_path):
    root = _copy_release(release, tmp_path)
    cal = root / "calibration.cal"
    cal.write_text("\n".join(cal.read_text().splitlines()[:30]) + "\n")
    with pytest.raises(InputFileError) as e:
        load_rig(root)
    assert str(cal) in str(e.value) and "after line 30" in str(e.value)
    vicon = root / "s1" / "walking2" / "gt_skel_gbl_pos.txt"
    text = vicon.read_text()
    vicon.write_text(text[: len(text) * 2 // 3])  # cut in the middle of a frame line
    with pytest.raises(InputFileError, match=r"gt_skel_gbl_pos.txt: line \d+: expected 63 values"):
        read_vicon_positions(vicon)
    paths, _, _ = toolbox
    data = paths["folder"][0].read_bytes()
    cut = tmp_path / "totalcapture_validation.pkl"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputFileError, match=r"totalcapture_validation.pkl: pickle"):
        read_toolbox_frames(cut, None)


def test_export_bundle_check_reports_each_sequence(tmp_path):
    import contextlib
    import io

    from imupose.cli import main

    seqs = [s for s in TOTALCAPTURE.sequences("test") if s[0] == 3]
    write_release(tmp_path, seqs, num_frames=3)
    write_video(tmp_path / "s3" / "acting3" / "TC_S3_acting3_cam7.mp4", 5)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(["export-bundle", "--dataset", "totalcapture-raw", "--source", str(tmp_path),
                   "--subjects", "3", "--check", "--oracle-heatmaps", "-o", str(tmp_path / "x")])
    text = out.getvalue()
    assert rc == 1 and "1 sequence(s) with problems" in text
    lines = {ln.split()[0]: ln for ln in text.splitlines()[1:-1]}
    assert "MISALIGNED" in lines["s3/acting3"] and "3 3 3 3 3 5" in lines["s3/acting3"]
    assert "MISALIGNED" not in lines["s3/walking2"]
    agree = [float(v) for v in lines["s3/walking2"].split()[-8:]]
    assert max(agree) < 1e-3 and not (tmp_path / "x").exists()
