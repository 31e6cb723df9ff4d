"""``imupose calibrate``: intrinsics from image folders and a video, board extrinsics from
synchronised folders, convert, the person-mode wiring (2D backend stubbed), and one-line
errors. Everything is rendered here; nothing is read from outside the repository."""

import json
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest

from imupose.calibrate.board import parse_board, render_board_view
from imupose.calibrate.synthetic_board import board_centre_offset, render_session
from imupose.cli import main
from imupose.formats.calibration.readers import read_cameras
from imupose.formats.calibration.rig_json import save_rig
from imupose.geometry.camera import Camera
from imupose.synthetic.camera_rigs import look_at

BOARD = parse_board("charuco:5x7:100:75:4X4_50")
SPEC = "charuco:5x7:100:75:4X4_50"
K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
QCA = Path(str(resources.files("imupose") / "assets" / "calibration" / "pose2sim-demo.qca.txt"))


def board_views(n, seed=0):
    """n (R, t) board -> camera poses at 1.8-2.6 m, tilted, across the image."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        R = cv2.Rodrigues(rng.uniform(-0.6, 0.6, 3) * [1, 1, 0.4])[0]
        d = rng.uniform(1800, 2600)
        target = np.array([rng.uniform(-0.2, 0.2) * d, rng.uniform(-0.15, 0.15) * d, d])
        out.append((R, target - R @ board_centre_offset(BOARD)))
    return out


@pytest.fixture(scope="module")
def intrinsics_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("calib") / "camA"
    folder.mkdir()
    for i, (R, t) in enumerate(board_views(8)):
        cv2.imwrite(str(folder / f"img{i}.png"), render_board_view(BOARD, K, R, t, (640, 480)))
    cv2.imwrite(str(folder / "img99_empty.png"), np.full((480, 640), 90, np.uint8))
    return folder


def test_intrinsics_from_a_folder(intrinsics_folder, tmp_path, capsys):
    out = tmp_path / "intr.toml"
    assert main(["calibrate", "intrinsics", "--board", SPEC, str(intrinsics_folder), "-o",
                 str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "camA: fx" in printed and "board found in 8 of 9" in printed
    (cam,) = read_cameras(out)
    assert cam.name == "camA" and cam.image_size == (640, 480)
    np.testing.assert_allclose(np.diag(cam.K)[:2], [600, 600], rtol=0.02)
    report = json.loads((tmp_path / "intr_report.json").read_text())
    views = report["cameras"][0]["views"]
    assert len(views) == 9 and views[-1]["status"] == "not found"
    assert all(v["rms_px"] < 1 for v in views if v["status"] == "used")
    png = (tmp_path / "intr_camA_intrinsics.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000


def test_intrinsics_from_a_video(tmp_path):
    video = tmp_path / "camB.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480))
    for R, t in board_views(12, seed=3):
        for _ in range(3):  # each pose held for 3 frames: near-duplicate frames
            writer.write(cv2.cvtColor(render_board_view(BOARD, K, R, t, (640, 480)),
                                      cv2.COLOR_GRAY2BGR))
    writer.release()
    out = tmp_path / "b.json"
    assert main(["calibrate", "intrinsics", "--board", SPEC, str(video), "-o", str(out),
                 "--step", "2", "--max-views", "10", "--quiet"]) == 0
    (cam,) = read_cameras(out)
    np.testing.assert_allclose(np.diag(cam.K)[:2], [600, 600], rtol=0.02)
    views = json.loads((tmp_path / "b_report.json").read_text())["cameras"][0]["views"]
    assert len(views) == 18  # frames 0, 2, ..., 34
    assert sum(v["status"] == "used" for v in views) <= 10
    assert any(v["status"] == "not selected" for v in views)


def test_extrinsics_from_the_board(tmp_path, capsys):
    cams = []
    for v, phi in enumerate(np.radians([0, 60, 120])):
        R, t = look_at([2500 * np.cos(phi), 2500 * np.sin(phi), 1300 + 60 * v], (0, 0, 1100))
        cams.append(Camera(K, np.zeros(5), R, t, (640, 480), f"cam{v + 1}"))
    rng = np.random.default_rng(2)
    bR, bt = [], []
    for _ in range(8):  # boards facing the middle camera, seen by 2-3 cameras
        az = np.radians(60 + rng.uniform(-45, 45))
        z = -np.array([np.cos(az), np.sin(az), rng.uniform(-0.2, 0.2)])
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        R = np.column_stack((x, np.cross(z, x), z))
        bR.append(R)
        bt.append(rng.uniform([-300, -300, 900], [300, 300, 1300]) - R @ board_centre_offset(BOARD))
    s = render_session(cams, BOARD, np.array(bR), np.array(bt), noise_grey=2, blur_px=0.6)
    folders = []
    for v, per in enumerate(s.images):
        folder = tmp_path / f"cam{v + 1}_frames"
        folder.mkdir()
        for f, im in enumerate(per):
            cv2.imwrite(str(folder / f"{f:03d}.png"), im)
        folders.append(str(folder))
    intr = tmp_path / "intr.json"
    save_rig(intr, [Camera(K, np.zeros(5), np.eye(3), np.zeros(3), (640, 480), c.name)
                    for c in cams])
    out = tmp_path / "calibration.toml"
    truth = tmp_path / "truth.json"
    save_rig(truth, cams)
    assert main(["calibrate", "extrinsics", "--board", SPEC, "--intrinsics", str(intr),
                 *folders[::-1], "-o", str(out), "--world", "camera", "--quiet",
                 "--reference", str(truth)]) == 0
    printed = capsys.readouterr().out
    assert "RMS" in printed and "cam1 (reference cam1): centre" in printed
    got = {c.name: c for c in read_cameras(out)}  # matched by name, order reversed
    rel_err = (got["cam3"].R @ got["cam1"].R.T) @ (cams[2].R @ cams[0].R.T).T
    assert np.degrees(np.arccos(min(1.0, (np.trace(rel_err) - 1) / 2))) < 1.0
    base_true = np.linalg.norm(cams[2].center - cams[0].center)  # 4.3 m
    assert abs(np.linalg.norm(got["cam3"].center - got["cam1"].center) - base_true) < 40
    report = json.loads((tmp_path / "calibration_report.json").read_text())
    assert {c["name"] for c in report["cameras"]} == {"cam1", "cam2", "cam3"}
    assert all(c["rms_px"] < 1 for c in report["cameras"])
    ref = report["reference"]
    assert abs(ref["scale"] - 1) < 0.01  # the board gives metric scale
    assert all(c["centre_mm"] < 40 and c["orientation_deg"] < 1 for c in ref["cameras"])
    assert (tmp_path / "calibration_extrinsics.png").stat().st_size > 10000


def test_convert_round_trip(tmp_path, capsys):
    toml, rig = tmp_path / "q.toml", tmp_path / "q.json"
    assert main(["calibrate", "convert", str(QCA), str(toml), "--units", "mm"]) == 0
    assert main(["calibrate", "convert", str(toml), str(rig)]) == 0
    assert "read as mm" in capsys.readouterr().out
    for a, b in zip(read_cameras(QCA), read_cameras(rig)):
        assert a.name == b.name
        np.testing.assert_allclose(b.K, a.K)
        np.testing.assert_allclose(b.R, a.R, atol=1e-12)
        np.testing.assert_allclose(b.t, a.t, atol=1e-9)


@pytest.mark.parametrize("args, message", [
    (["convert", "missing.qca.txt", "x.toml"], "missing.qca.txt: file: expected an existing"),
    (["convert", str(QCA), "x.yaml"], "x.yaml: expected an output ending in .toml"),
    (["intrinsics", "--board", "checkerboard:4x7", "x", "-o", "y.toml"],
     "--board 'checkerboard:4x7': expected"),
    (["intrinsics", "--board", SPEC, "nothing_here/", "-o", "y.toml"],
     "nothing_here: file: expected an existing image, folder or video"),
    (["intrinsics", "--board", SPEC, "fake.mp4", "-o", "y.toml"],
     "fake.mp4: contents: expected a video OpenCV can decode"),
])
def test_errors_are_one_line(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "fake.mp4").write_text("not a video")
    assert main(["calibrate", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize("text, message", [
    ("{not json", "line 1 column 2: expected valid JSON"),
    ("[1, 2]", "top level: expected an object"),
    ('{"knee": -3}', "'knee': expected a positive limb length"),
])
def test_bad_limb_lengths_file(tmp_path, capsys, text, message):
    limbs = tmp_path / "limbs.json"
    limbs.write_text(text)
    intr = tmp_path / "i.json"
    save_rig(intr, [Camera(K, np.zeros(5), np.eye(3), np.zeros(3), (640, 480), f"c{v}")
                    for v in range(2)])
    assert main(["calibrate", "extrinsics", "--person", "--intrinsics", str(intr), "a.mp4",
                 "b.mp4", "--limb-lengths", str(limbs), "-o", str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err
    assert "limbs.json" in err and message in err


def test_board_never_found_names_the_camera(tmp_path, capsys):
    folder = tmp_path / "cam07"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((240, 320), 100 + i, np.uint8))
    assert main(["calibrate", "intrinsics", "--board", SPEC, str(folder), "-o",
                 str(tmp_path / "x.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "camera cam07: the board" in err and "found in 0 of 3 views" in err


def test_person_mode_wiring(tmp_path, monkeypatch, capsys):
    """--person: the videos' 2D keypoints (backend stubbed with exact projections of a
    walking person, one video shifted by 2 frames) reach extrinsics_from_person aligned by
    --offsets, and the written cameras are the ones it returns."""
    import imupose.detect.base as base
    import imupose.video.io as vio
    import imupose.video.pipeline as vpipe
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.synthetic.toy import toy_poses

    poses = toy_poses(TOTALCAPTURE16, 62, seed=4)
    cams = []
    for v, phi in enumerate(np.radians([0, 90, 180, 270])):
        R, t = look_at([4000 * np.cos(phi), 4000 * np.sin(phi), 1500], (0, 0, 900))
        Kv = np.array([[1000.0, 0, 639.5], [0, 1000.0, 479.5], [0, 0, 1]])
        cams.append(Camera(Kv, np.zeros(5), R, t, (1280, 960), f"cam{v + 1}"))
    shift = [0, 2, 0, 0]  # video 2 started 2 frames early: its frame f + 2 = instant f

    class Stub:
        skeleton = TOTALCAPTURE16

        def close(self):
            pass

    def fake_detect(path, backend, num_frames=None, progress=False):
        v = int(Path(path).stem[-1]) - 1
        x = cams[v].project(poses[: 60])  # (60, J, 2)
        x = np.concatenate((np.full((shift[v], 16, 2), np.nan), x))[:60]
        return vpipe.ViewDetections(None, None, None, x, np.where(np.isnan(x[..., 0]), 0, 1.0))

    monkeypatch.setattr(base, "make_backend", lambda name, **kw: Stub())
    monkeypatch.setattr(vpipe, "detect_video", fake_detect)
    monkeypatch.setattr(vio, "probe_video",
                        lambda p: vio.VideoInfo(str(p), (1280, 960), 60, 30.0))
    videos = []
    for v in range(4):
        videos.append(str(tmp_path / f"cam{v + 1}.mp4"))
        Path(videos[-1]).write_bytes(b"")
    intr = tmp_path / "intr.toml"
    from imupose.formats.calibration.anipose_toml import write_calib_toml
    write_calib_toml(intr, [Camera(c.K, c.dist, np.eye(3), np.zeros(3), c.image_size, c.name)
                            for c in cams])
    out = tmp_path / "person.json"
    limbs = tmp_path / "limbs.json"
    skel = TOTALCAPTURE16
    true_len = {skel.joint_names[c]: float(np.linalg.norm(poses[0, c] - poses[0, p]))
                for p, c in skel.limbs}
    limbs.write_text(json.dumps(true_len))
    assert main(["calibrate", "extrinsics", "--person", "--intrinsics", str(intr), *videos,
                 "--offsets", "0,2,0,0", "--limb-lengths", str(limbs), "-o", str(out),
                 "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "offsets [0, 2, 0, 0] (given)" in printed
    got = read_cameras(out)
    for a in range(4):  # camera-to-camera distances as in the truth (scale from the limbs)
        for b in range(a + 1, 4):
            d_true = np.linalg.norm(cams[a].center - cams[b].center)
            d_got = np.linalg.norm(got[a].center - got[b].center)
            assert abs(d_got - d_true) < 0.01 * d_true, (a, b, d_got, d_true)
    report = json.loads((tmp_path / "person_report.json").read_text())
    assert report["kind"] == "extrinsics-person" and len(report["cameras"]) == 4
    assert all(c["rms_px"] < 0.5 for c in report["cameras"])
    assert (tmp_path / "person_extrinsics.png").exists()
    # without --offsets: found from the keypoints (the shift of video 2 included)
    assert main(["calibrate", "extrinsics", "--person", "--intrinsics", str(intr), *videos,
                 "--limb-lengths", str(limbs), "-o", str(tmp_path / "p2.toml"),
                 "--quiet"]) == 0
    assert "offsets [0, 2, 0, 0] (estimated from the keypoints" in capsys.readouterr().out
