"""The calibration TOML (anipose / Pose2Sim / FreeMoCap): round trips, the other tools'
reading conventions, the real Pose2Sim file against the Qualisys original, units, and
hostile files (each one InputFileError naming file and field)."""

import re
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest

from imupose.errors import InputFileError
from imupose.formats.calibration.anipose_toml import (
    calib_toml_text,
    read_calib_toml,
    tomllib,
    write_calib_toml,
)
from imupose.formats.calibration.readers import detect_format, read_cameras
from imupose.geometry.camera import Camera
from imupose.synthetic.camera_rigs import h36m_cameras, look_at, ring_rig

ASSETS = Path(str(resources.files("imupose") / "assets" / "calibration"))
TOML = ASSETS / "pose2sim-demo_qualisys.toml"
QCA = ASSETS / "pose2sim-demo.qca.txt"


def rig(n=11, seed=0):
    rng = np.random.default_rng(seed)
    cams = []
    for v in range(n):
        R, t = look_at(rng.uniform(-6000, 6000, 3), (0, 0, 1000))
        K = np.array([[rng.uniform(500, 2000), 0, rng.uniform(300, 700)],
                      [0, rng.uniform(500, 2000), rng.uniform(200, 500)], [0, 0, 1]])
        dist = rng.normal(0, [0.2, 0.05, 0.001, 0.001, 0.01])
        cams.append(Camera(K, dist, R, t, (int(rng.integers(100, 4000)), 1080),
                           ["cam", 'a "b"\\c', "é\t相机", "x\x7f"][v % 4] + str(v)))
    return cams


def random_points(n=300, seed=1):
    return np.random.default_rng(seed).uniform([-1500, -1500, 0], [1500, 1500, 2000], (n, 3))


@pytest.mark.parametrize("units", ["m", "mm"])
def test_round_trip(tmp_path, units):
    cams = rig()
    path = write_calib_toml(tmp_path / "calibration.toml", cams, units=units)
    back = read_cameras(path)
    X = random_points()
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(cams, back):
        assert a.image_size == b.image_size and b.extra["toml_units"] == units
        np.testing.assert_allclose(b.project(X), a.project(X), atol=1e-6, equal_nan=True)
        np.testing.assert_array_equal(b.K, a.K)
        np.testing.assert_array_equal(b.dist, a.dist)


def test_read_with_anipose_and_pose2sim_conventions(tmp_path):
    """aniposelib sorts the table names and projects with cv2.projectPoints in the file's
    unit; Pose2Sim takes the tables in file order, translation in metres."""
    cams = rig()
    for units, scale in (("m", 1000.0), ("mm", 1.0)):
        path = write_calib_toml(tmp_path / f"c_{units}.toml", cams, units=units)
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
        anipose = [doc[k] for k in sorted(k for k in doc if k != "metadata")]
        pose2sim = [doc[k] for k in doc if k != "metadata"]
        assert [d["name"] for d in anipose] == [d["name"] for d in pose2sim] == [
            c.name for c in cams]
        X = random_points()
        for cam, d in zip(cams, anipose):
            assert d["size"] == list(cam.image_size) and d["fisheye"] is False
            front = (X @ cam.R.T + cam.t)[:, 2] > 0
            uv = cv2.projectPoints(X[front], np.array(d["rotation"]),
                                   np.array(d["translation"]) * scale, np.array(d["matrix"]),
                                   np.array(d["distortions"]))[0].reshape(-1, 2)
            np.testing.assert_allclose(uv, cam.project(X[front]), atol=1e-6)


def test_pose2sim_file_matches_the_qualisys_original():
    ours = read_cameras(QCA)
    theirs = read_cameras(TOML)
    assert detect_format(TOML) == "calib-toml"
    assert [c.extra["toml_units"] for c in theirs] == ["m"] * 4
    for q, p in zip(ours, theirs):
        assert q.image_size == p.image_size == (1088, 1920)
        np.testing.assert_allclose(p.K, q.K, atol=1e-9)
        np.testing.assert_allclose(p.R, q.R, atol=1e-9)
        np.testing.assert_allclose(p.t, q.t, atol=1e-6)  # mm
        # Pose2Sim divided the distortion by 64 (a unit slip: docs/calibration.md)
        np.testing.assert_allclose(p.dist[:4] * 64, q.dist[:4], rtol=1e-6, atol=1e-12)


def test_units(tmp_path):
    cams = h36m_cameras("S9")  # cameras 4-6 m from the origin
    text = calib_toml_text(cams, units="mm").replace('units = "mm"\n', "")
    (tmp_path / "mm.toml").write_text(text)
    back = read_calib_toml(tmp_path / "mm.toml")  # no declared unit: auto -> mm
    assert back[0].extra["toml_units"] == "mm"
    np.testing.assert_allclose(back[0].t, cams[0].t, atol=1e-9)
    forced = read_calib_toml(tmp_path / "mm.toml", units="m")
    np.testing.assert_allclose(forced[0].t, cams[0].t * 1000, atol=1e-6)
    # anipose puts camera 0 at the origin: 'auto' looks at every camera, not the first
    origin = [Camera(c.K, c.dist, np.eye(3) if i == 0 else c.R, np.zeros(3) if i == 0 else c.t,
                     c.image_size, c.name) for i, c in enumerate(cams)]
    (tmp_path / "o.toml").write_text(calib_toml_text(origin, units="mm").replace(
        'units = "mm"\n', ""))
    assert read_calib_toml(tmp_path / "o.toml")[1].extra["toml_units"] == "mm"
    with pytest.raises(InputFileError, match="units option"):
        read_calib_toml(tmp_path / "mm.toml", units="cm")


def test_detect_format_by_content(tmp_path):
    path = tmp_path / "calibration_file"  # no extension
    write_calib_toml(path, ring_rig(3))
    assert detect_format(path) == "calib-toml"
    assert len(read_cameras(path)) == 3


GOOD = '''[cam_1]
name = "a"
size = [640, 480]
matrix = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
distortions = [0.1, 0.01, 0.0, 0.0]
rotation = [0.1, 0.2, 0.3]
translation = [0.1, 0.2, 3.0]
fisheye = false

[metadata]
adjusted = false
'''


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.replace("[cam_1]", "[cam_1"), r"TOML syntax: expected valid TOML"),
    (lambda s: s.replace('name = "a"\n', 'name = "a"\nname = "b"\n'), r"TOML syntax"),
    (lambda s: s.replace("size = [640, 480]\n", ""), r"\[cam_1\]\.size: expected this key"),
    (lambda s: s.replace("[640, 480]", "[640, 0]"), r"\[cam_1\]\.size: expected positive"),
    (lambda s: s.replace("[640, 480]", '"640x480"'), r"\[cam_1\]\.size"),
    (lambda s: s.replace("[0.0, 0.0, 1.0]]", "]"), r"\[cam_1\]\.matrix: expected shape"),
    (lambda s: s.replace("[0.0, 500.0, 240.0]", "[0.0, nan, 240.0]"),
     r"\[cam_1\]\.matrix: expected finite"),
    (lambda s: s.replace("[0.1, 0.01, 0.0, 0.0]", "[0.1, 0.01, 0.0]"),
     r"\[cam_1\]\.distortions: expected 4 .* or 5"),
    (lambda s: s.replace("[0.1, 0.01, 0.0, 0.0]", "[0.1, 0.01, 0.0, 0.0, 0.0, 0.2, 0, 0]"),
     r"\[cam_1\]\.distortions"),
    (lambda s: s.replace("rotation = [0.1, 0.2, 0.3]", "rotation = [[0.1, 0.2, 0.3]]"),
     r"\[cam_1\]\.rotation: expected one Rodrigues vector"),
    (lambda s: s.replace("[0.1, 0.2, 3.0]", "[0.1, 0.2]"), r"\[cam_1\]\.translation"),
    (lambda s: s.replace("fisheye = false", "fisheye = true"), r"\[cam_1\]\.fisheye: expected"),
    (lambda s: s.replace("[500.0, 0.0, 320.0]", "[-500.0, 0.0, 320.0]"),
     r"\[cam_1\]: expected a valid camera"),
    (lambda s: s.replace('name = "a"', "name = [1]"), r"\[cam_1\]\.name: expected a string"),
    (lambda s: s.split("[metadata]")[0].replace("[cam_1]", "[metadata]"),
     r"top level: expected at least one camera table"),
    (lambda s: s + 'units = "feet"\n', r"\[metadata\]\.units: expected 'm' or 'mm'"),
])
def test_hostile_files(tmp_path, edit, field):
    path = tmp_path / "calibration.toml"
    path.write_text(edit(GOOD), encoding="utf-8")
    with pytest.raises(InputFileError) as info:
        read_cameras(path)
    msg = str(info.value)
    assert "calibration.toml" in msg and re.search(field, msg), msg
    assert "\n" not in msg


def test_good_fixture_and_longer_opencv_models(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(GOOD)
    (cam,) = read_cameras(path)
    assert cam.extra["toml_units"] == "m" and cam.dist[4] == 0
    np.testing.assert_allclose(cam.t, [100, 200, 3000])
    path.write_text(GOOD.replace("[0.1, 0.01, 0.0, 0.0]", "[0.1, 0.01, 0.0, 0.0, 0.0, 0, 0, 0]"))
    assert read_cameras(path)[0].dist.tolist() == [0.1, 0.01, 0.0, 0.0, 0.0]
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe[cam]")
    with pytest.raises(InputFileError, match="UTF-8"):
        read_cameras(tmp_path / "bin.toml")


def test_writer_refuses_non_finite_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "c.toml"
    write_calib_toml(path, ring_rig(2))
    before = path.read_text()
    bad = ring_rig(2)
    bad[1].K[0, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        write_calib_toml(path, bad)
    assert path.read_text() == before
    with pytest.raises(ValueError, match="units"):
        write_calib_toml(path, ring_rig(2), units="cm")
