"""Calibration readers: real files where the repository ships one, exact-format fixtures
otherwise, and several corruptions per format, each of which must name file and field."""

import json
import pickle
import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from imupose.errors import ImuposeError, InputFileError
from imupose.formats.calibration.h36m import H36M_CAMERA_IDS
from imupose.formats.calibration.readers import detect_format, load_rig, read_cameras, save_rig
from imupose.formats.calibration.totalcapture import write_totalcapture_cal
from imupose.geometry.camera import Camera, cameras_to_arrays
from imupose.synthetic.camera_rigs import h36m_cameras, ring_rig

ASSETS = Path(str(resources.files("imupose") / "assets"))
H36M_JSON = ASSETS / "cameras" / "h36m-camera-parameters.json"
QCA = ASSETS / "calibration" / "pose2sim-demo.qca.txt"
SUBJECTS = ["S1", "S2", "S3", "S4", "S5", "S6", "S7", "S8", "S9", "S10", "S11"]


def assert_error(fn, path, field_pattern):
    """``fn()`` raises one InputFileError naming ``path`` and matching ``field_pattern``."""
    with pytest.raises(InputFileError) as info:
        fn()
    msg = str(info.value)
    assert Path(path).name in msg, msg
    assert re.search(field_pattern, msg), msg
    assert "expected" in msg and "\n" not in msg, msg


def same_cameras(a: list[Camera], b: list[Camera], atol=1e-9):
    assert [c.name for c in a] == [c.name for c in b]
    for ca, cb in zip(a, b):
        assert ca.image_size == cb.image_size
        for k in ("K", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(ca, k), getattr(cb, k), atol=atol, err_msg=k)


# --------------------------------------------------------------------------- Human3.6M JSON


def test_h36m_json_all_subjects_real_file():
    raw = json.loads(H36M_JSON.read_text())
    for subject in SUBJECTS:
        cams = read_cameras(H36M_JSON, subject=subject)
        assert [c.name for c in cams] == list(H36M_CAMERA_IDS)
        for c in cams:
            e = raw["extrinsics"][subject][c.name]
            np.testing.assert_array_equal(c.t, np.asarray(e["t"]).reshape(3))
            np.testing.assert_array_equal(c.R, e["R"])
            np.testing.assert_array_equal(c.K, raw["intrinsics"][c.name]["calibration_matrix"])
            # Cameras stand 3-7 m from the capture area centre, 0.5-3 m high (z up), and
            # see the area in front of them.
            assert 3000 < np.linalg.norm(c.center[:2]) < 7000
            assert 500 < c.center[2] < 3000
            assert (c.R @ np.array([0, 0, 1000.0]) + c.t)[2] > 0
    sizes = {c.name: c.image_size for c in h36m_cameras("S9")}
    assert sizes == {"54138969": (1000, 1002), "55011271": (1000, 1000),
                     "58860488": (1000, 1000), "60457274": (1000, 1002)}
    same_cameras(h36m_cameras("S9"), read_cameras(H36M_JSON, subject=9))
    only = read_cameras(H36M_JSON, subject="S5", cameras=["60457274", "54138969"])
    assert [c.name for c in only] == ["60457274", "54138969"]


def corrupt_json(tmp_path, doc, name="cams.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.pop("intrinsics"), r"intrinsics: expected this key"),
        (lambda d: d["extrinsics"].pop("S9"), r"extrinsics: expected subject 'S9'"),
        (lambda d: d["intrinsics"]["55011271"].update(calibration_matrix=[[1, 0], [0, 1]]),
         r"intrinsics\.55011271\.calibration_matrix: expected shape \(3, 3\)"),
        (lambda d: d["intrinsics"]["58860488"].update(distortion=[0.1, 0.2, 0.0, 0.0]),
         r"intrinsics\.58860488\.distortion: expected shape \(5,\)"),
        (lambda d: d["extrinsics"]["S9"]["54138969"].update(R=np.eye(3)[::-1].tolist()),
         r"extrinsics\.S9\.54138969: expected a valid camera .*R is not a rotation"),
        (lambda d: d["extrinsics"]["S9"]["60457274"].update(t=[[1.0], [float("nan")], [3.0]]),
         r"extrinsics\.S9\.60457274\.t: expected finite"),
        (lambda d: d["extrinsics"]["S9"]["60457274"].pop("t"),
         r"extrinsics\.S9\.60457274\.t: expected this key"),
        (lambda d: d["extrinsics"]["S9"].pop("55011271"),
         r"extrinsics\.S9\.55011271: expected this key"),
    ],
)
def test_h36m_json_corruptions(tmp_path, mutate, field):
    doc = json.loads(H36M_JSON.read_text())
    mutate(doc)
    path = corrupt_json(tmp_path, doc)
    assert_error(lambda: read_cameras(path, format="h36m-json", subject="S9"), path, field)


def test_h36m_json_syntax_error_names_line(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"intrinsics": {\n  "54138969": [1, 2,\n}')
    assert_error(lambda: read_cameras(path, format="h36m-json"), path, r"line 3 column 1")


# --------------------------------------------------------------------------- H36M-Toolbox pkl


def toolbox_pickle(tmp_path, tuple_form=False, mutate=None):
    """A ``camera_data.pkl`` exactly as H36M-Toolbox stores it, from the real JSON."""
    raw = json.loads(H36M_JSON.read_text())
    data = {}
    for s in (1, 9, 11):
        for idx, cid in enumerate(H36M_CAMERA_IDS, start=1):
            intr, extr = raw["intrinsics"][cid], raw["extrinsics"][f"S{s}"][cid]
            R = np.asarray(extr["R"])
            T = -R.T @ np.asarray(extr["t"])  # (3, 1) camera centre, mm
            K = np.asarray(intr["calibration_matrix"])
            k1, k2, p1, p2, k3 = intr["distortion"]
            k = np.array([[k1], [k2], [k3]])
            p = np.array([[p1], [p2]])
            if tuple_form:
                f = np.array([[K[0, 0]], [K[1, 1]]])
                c = np.array([[K[0, 2]], [K[1, 2]]])
                data[(s, idx)] = (R, T, f, c, k, p, cid)
            else:
                data[(s, idx)] = {"R": R, "T": T, "fx": K[0, 0], "fy": K[1, 1],
                                  "cx": K[0, 2], "cy": K[1, 2], "k": k, "p": p, "name": cid}
    if mutate:
        mutate(data)
    path = tmp_path / "camera_data.pkl"
    path.write_bytes(pickle.dumps(data))
    return path


@pytest.mark.parametrize("tuple_form", [False, True])
def test_h36m_toolbox_pickle_matches_json(tmp_path, tuple_form):
    path = toolbox_pickle(tmp_path, tuple_form)
    assert detect_format(path) == "h36m-pkl"
    for s in (1, 9, 11):
        same_cameras(read_cameras(path, subject=s), h36m_cameras(f"S{s}"), atol=1e-8)
    same_cameras(read_cameras(path, subject="S9"), h36m_cameras("S9"), atol=1e-8)


class _Exploit:
    def __reduce__(self):
        return (print, ("this must never run",))


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d[(9, 2)].update(T=np.zeros((2, 1))), r"\[9, 2\]\.T: expected 3"),
        (lambda d: d[(9, 1)].pop("fx"), r"\[9, 1\]\.fx: expected this key"),
        (lambda d: d[(9, 3)].update(R=2 * np.eye(3)), r"\[9, 3\]: expected a valid camera"),
        (lambda d: d[(9, 4)].update(k=np.array([[np.nan], [0], [0]])),
         r"\[9, 4\]\.k: expected finite"),
        (lambda d: d.update({(9, 1): "camera"}), r"\[9, 1\]: expected a dict"),
        (lambda d: [d.pop(k) for k in list(d) if k[0] == 9], r"keys: expected .*subject 9"),
        (lambda d: d.update({(9, 1): _Exploit()}), r"file: expected a pickle of numpy arrays"),
    ],
)
def test_h36m_toolbox_pickle_corruptions(tmp_path, mutate, field, capsys):
    path = toolbox_pickle(tmp_path, mutate=mutate)
    assert_error(lambda: read_cameras(path, subject=9), path, field)
    assert "never run" not in capsys.readouterr().out


def test_h36m_pickle_not_a_pickle(tmp_path):
    path = tmp_path / "camera_data.pkl"
    path.write_bytes(b"\x00garbage, not a pickle")
    assert_error(lambda: read_cameras(path), path, r"file: expected a pickle")


# --------------------------------------------------------------------------- Total Capture

# Two cameras in the exact calibration.cal layout (t in metres), numbers of the kind the
# dataset has: 1920x1080 images, one radial coefficient.
TC_TEXT = """2 1
0 1079 0 1919
1081.81 1079.47 960.16 536.93
-0.2758
0.999979 0.003466 -0.005370
-0.005370 0.000000 -0.999986
-0.003466 0.999994 0.000019
-0.0154 1.4876 3.9562
0 1079 0 1919
1079.94 1077.27 966.63 528.71
-0.2755
0.000000 1.000000 0.000000
0.000000 0.000000 -1.000000
-1.000000 0.000000 0.000000
0.0210 1.5108 4.2016
"""


def test_totalcapture_fixture_exact_layout(tmp_path):
    path = tmp_path / "calibration.cal"
    path.write_text(TC_TEXT)
    assert detect_format(path) == "totalcapture"
    cams = read_cameras(path)
    assert [c.name for c in cams] == ["cam1", "cam2"]
    c = cams[0]
    assert c.image_size == (1920, 1080)
    np.testing.assert_allclose(c.K, [[1081.81, 0, 960.16], [0, 1079.47, 536.93], [0, 0, 1]])
    np.testing.assert_allclose(c.dist, [-0.2758, 0, 0, 0, 0])
    np.testing.assert_allclose(c.t, [-15.4, 1487.6, 3956.2])  # metres -> mm
    np.testing.assert_allclose(cams[1].R, [[0, 1, 0], [0, 0, -1], [-1, 0, 0]])
    # x_cam = R x + t: camera 2 looks along world -x from x = +4.2 m, so the world
    # origin lies in front of it, 4.2 m deep.
    np.testing.assert_allclose((cams[1].R @ np.zeros(3) + cams[1].t)[2], 4201.6)


def test_totalcapture_writer_round_trip(tmp_path):
    cams = ring_rig(8, image_size=(1920, 1080), dist=np.array([-0.27, 0, 0, 0, 0]))
    path = tmp_path / "rig.cal"
    write_totalcapture_cal(path, cams)
    back = read_cameras(path)
    for a, b in zip(cams, back):
        np.testing.assert_allclose(b.t, a.t, atol=1e-9)
        np.testing.assert_array_equal(b.R, a.R)
        assert b.image_size == a.image_size


def _tc_replace(line_no, text):
    lines = TC_TEXT.splitlines()
    lines[line_no - 1] = text
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    "text, field",
    [
        ("", r"line 1: expected header"),
        (_tc_replace(1, "2 one"), r"line 1: expected header"),
        (_tc_replace(1, "3 1"), r"after line 15: expected 21 lines for 3 cameras"),
        (_tc_replace(1, "2 0"), r"line 1: expected distortion order 1, 2 or 3"),
        (_tc_replace(3, "1081.81 1079.47 960.16"), r"line 3 \(fx fy cx cy\): expected 4 numbers"),
        (_tc_replace(4, "-0.27x"), r"line 4 \(1 radial .*\): expected 1 numbers"),
        (_tc_replace(6, "0.1 0.2"), r"line 6 \(rotation row 2\): expected 3 numbers"),
        (_tc_replace(13, "1 1 0"), r"camera 2 \(lines 9-15\): expected a valid camera"),
        (_tc_replace(9, "1079 0 0 1919"), r"line 9: expected max_row >= min_row"),
        (_tc_replace(15, "0.0210 nan 4.2016"), r"line 15 \(translation .*\): expected 3 finite"),
        (TC_TEXT + "0 1079 0 1919\n", r"line 16: expected end of file after 2 cameras"),
        ("\n".join(TC_TEXT.splitlines()[:-3]), r"after line 12: expected 14 lines"),
    ],
)
def test_totalcapture_corruptions(tmp_path, text, field):
    path = tmp_path / "calibration.cal"
    path.write_text(text)
    assert_error(lambda: read_cameras(path), path, field)


# --------------------------------------------------------------------------- Qualisys


def test_qualisys_real_file_cameras_see_the_origin():
    cams = read_cameras(QCA)
    assert [c.name for c in cams] == ["cam01", "cam02", "cam03", "cam04"]
    for c in cams:
        assert c.image_size == (1088, 1920)
        depth = (c.R @ np.zeros(3) + c.t)[2]
        assert depth > 1000, (c.name, depth)  # in front, metres away
        uv = c.project(np.zeros((1, 3)))[0]
        W, H = c.image_size
        assert 0 <= uv[0] <= W - 1 and 0 <= uv[1] <= H - 1, (c.name, uv)
        # A point 1 m above the origin appears above it in the image (y down, z up).
        assert c.project(np.array([[0, 0, 1000.0]]))[0, 1] < uv[1]
    # Hand conversion of cam01 (README: sensor units / 64 minus fov_video left/top).
    c = cams[0]
    np.testing.assert_allclose(c.K[0, 0], 107599.671875 / 64)
    np.testing.assert_allclose(c.K[1, 2], 60680.792969 / 64 - 0)
    np.testing.assert_allclose(c.dist, [-0.046183, 0.139983, 0.000608, 0.00069, 0.0])
    M = np.array([[0.5536380477336265, 0.8046719867383512, 0.2144479094331626],
                  [-0.4345300743838753, 0.05946489349975602, 0.8986921279821063],
                  [0.7104002579937896, -0.5907342212870501, 0.3825762057979294]])
    np.testing.assert_allclose(c.R, np.diag([1, -1, -1]) @ M)
    np.testing.assert_allclose(c.center, [1460.2323709212087, -1909.1590482454608,
                                          1896.5058524092062], atol=1e-9)


def test_qualisys_fov_offset_resolution_and_inactive(tmp_path):
    text = QCA.read_text()
    text = text.replace('serial="cam02"', 'serial="cam02" video_resolution="540p"', 1)
    text = text.replace('active="1" avg-residual="0.450323"', 'active="0" avg-residual="0.45"')
    first_fov = '<fov_video bottom="1919" left="0" right="1087" top="0"/>'
    text = text.replace(first_fov, '<fov_video bottom="1819" left="8" right="1087" top="100"/>', 1)
    path = tmp_path / "cropped.qca.txt"
    path.write_text(text)
    full = {c.name: c for c in read_cameras(QCA)}
    cams = {c.name: c for c in read_cameras(path)}
    assert sorted(cams) == ["cam01", "cam02", "cam04"]
    assert len(read_cameras(path, active_only=False)) == 4
    a, b = cams["cam01"], full["cam01"]
    assert a.image_size == (1080, 1720)
    np.testing.assert_allclose(a.K[:2, 2], b.K[:2, 2] - [8, 100])
    h = cams["cam02"]
    assert h.image_size == (544, 960)
    np.testing.assert_allclose(h.K[:2], full["cam02"].K[:2] / 2)


@pytest.mark.parametrize(
    "old, new, field",
    [
        ('focalLengthU="107599.671875" ', "", r"cam01.*<intrinsic> attribute 'focalLengthU': "
         r"expected a number, got missing"),
        ('r22="-0.02153908797812718"', 'r22="-0.02x"', r"cam02.*<transform> attribute 'r22'"),
        ('r11="0.2586331447643361"', 'r11="1.2586331447643361"',
         r"cam04.*<transform>: expected a valid camera"),
        ('<fov_video bottom="1919" left="0" right="1087" top="0"/>', "",
         r"cam01.*<fov_video>: expected this element"),
        ("<calibration ", "<calib ", r"line 38 column 2: expected well-formed XML, got mismatched"),
        ("</cameras>", "", r"expected well-formed XML"),
        ('x="2582.0136248568124"', 'x="inf"', r"cam02.*attribute 'x': expected a finite"),
        ('serial="cam03" viewrotation="0"', 'serial="cam03" viewrotation="0" '
         'video_resolution="hd"', r"cam03.*'video_resolution': expected '<rows>p'"),
    ],
)
def test_qualisys_corruptions(tmp_path, old, new, field):
    text = QCA.read_text()
    assert old in text
    path = tmp_path / "Calib.qca.txt"
    path.write_text(text.replace(old, new, 1))
    assert_error(lambda: read_cameras(path), path, field)


def test_qualisys_structure_errors(tmp_path):
    path = tmp_path / "empty.qca.txt"
    path.write_text("<calibration><cameras></cameras></calibration>")
    assert_error(lambda: read_cameras(path), path, r"<cameras>: expected at least one")
    path.write_text("<settings/>")
    assert_error(lambda: read_cameras(path), path, r"root element: expected <calibration>")


# --------------------------------------------------------------------------- CMU Panoptic


def panoptic_doc():
    """Three cameras as ``calibration_<seq>.json`` stores them (t in cm, 3x1)."""
    cams = ring_rig(3, dist=np.array([-0.3, 0.1, 1e-4, -2e-4, 0.02]))
    types = ["hd", "vga", "kinect-color"]
    names = ["00_00", "01_01", "50_01"]
    res = [[1920, 1080], [640, 480], [1920, 1080]]
    return {
        "calibDataSource": "160422_ultimatum1",
        "cameras": [
            {"name": n, "type": ty, "resolution": r, "panel": i, "node": i,
             "K": c.K.tolist(), "distCoef": c.dist.tolist(), "R": c.R.tolist(),
             "t": (c.t[:, None] / 10.0).tolist()}
            for i, (c, ty, n, r) in enumerate(zip(cams, types, names, res))
        ],
    }, cams


def test_panoptic_fixture(tmp_path):
    doc, cams = panoptic_doc()
    path = corrupt_json(tmp_path, doc, "calibration_160422_ultimatum1.json")
    assert detect_format(path) == "panoptic"
    got = read_cameras(path)
    assert [c.name for c in got] == ["00_00", "01_01", "50_01"]
    assert got[1].image_size == (640, 480)
    for a, b in zip(got, cams):
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)  # cm -> mm
        np.testing.assert_array_equal(a.dist, b.dist)
    assert [c.name for c in read_cameras(path, camera_types="hd")] == ["00_00"]
    assert [c.name for c in read_cameras(path, camera_types="kinect")] == ["50_01"]
    assert [c.name for c in read_cameras(path, camera_types=("vga", "hd"))] == [
        "00_00", "01_01"]
    assert [c.name for c in read_cameras(path, names=["50_01", "00_00"])] == [
        "50_01", "00_00"]


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.pop("cameras"), r"top level: expected an imupose rig"),
        (lambda d: d.update(cameras=[]), r"cameras: expected a non-empty list"),
        (lambda d: d["cameras"][1].pop("K"), r"cameras\[1\]\.K: expected this key"),
        (lambda d: d["cameras"][0].update(distCoef=[0.1, 0.2, 0.3]),
         r"cameras\[0\]\.distCoef: expected 5 distortion"),
        (lambda d: d["cameras"][2].update(t=[[1.0], [2.0]]), r"cameras\[2\]\.t: expected 3"),
        (lambda d: d["cameras"][1].update(resolution=[640]), r"cameras\[1\]\.resolution"),
        (lambda d: d["cameras"][0].update(R=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
         r"cameras\[0\]: expected a valid camera"),
        (lambda d: d["cameras"][0].update(K=[[-1, 0, 5], [0, 1, 5], [0, 0, 1]]),
         r"cameras\[0\]: expected a valid camera .*positive focal"),
    ],
)
def test_panoptic_corruptions(tmp_path, mutate, field):
    doc, _ = panoptic_doc()
    mutate(doc)
    path = corrupt_json(tmp_path, doc, "calibration_x.json")
    assert_error(lambda: read_cameras(path), path, field)


def test_panoptic_filters_that_match_nothing(tmp_path):
    doc, _ = panoptic_doc()
    path = corrupt_json(tmp_path, doc, "calibration_x.json")
    assert_error(lambda: read_cameras(path, camera_types="depth"), path,
                 r"cameras: expected at least one camera of type")
    assert_error(lambda: read_cameras(path, names=["99_99"]), path, r"99_99")


# --------------------------------------------------------------------------- imupose rig


def test_rig_json_round_trip_is_exact(tmp_path):
    cams = h36m_cameras("S11") + ring_rig(3, dist=np.array([0.1, -0.01, 1e-3, 2e-3, 1e-4]))
    path = tmp_path / "rig.json"
    save_rig(path, cams)
    assert detect_format(path) == "imupose-rig"
    back = load_rig(path)
    same_cameras(back, cams, atol=0)
    same_cameras(read_cameras(path), cams, atol=0)
    arrays = cameras_to_arrays(back)
    assert arrays["K"].shape == (7, 3, 3) and arrays["t"].shape == (7, 3)


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.update(format="other-rig"), r"format: expected 'imupose-rig'"),
        (lambda d: d.update(version=2), r"version: expected 1, got 2"),
        (lambda d: d["cameras"][0].pop("R"), r"cameras\[0\]\.R: expected this key"),
        (lambda d: d["cameras"][1].update(dist=[0, 0, 0]), r"cameras\[1\]\.dist: expected shape"),
        (lambda d: d["cameras"][1].update(image_size=[1000, 0]),
         r"cameras\[1\]\.image_size: expected positive"),
        (lambda d: d["cameras"][0].update(t=[0, 0, "far"]), r"cameras\[0\]\.t: expected"),
    ],
)
def test_rig_json_corruptions(tmp_path, mutate, field):
    path = tmp_path / "rig.json"
    save_rig(path, ring_rig(2))
    doc = json.loads(path.read_text())
    mutate(doc)
    path.write_text(json.dumps(doc))
    assert_error(lambda: read_cameras(path), path, field)
    assert_error(lambda: load_rig(path), path, field)


# --------------------------------------------------------------------------- dispatch


def test_detection_by_content_and_dispatch_errors(tmp_path):
    odd = tmp_path / "cameras.txt"
    odd.write_text(TC_TEXT)
    assert detect_format(odd) == "totalcapture"
    odd.write_text(QCA.read_text())
    assert detect_format(odd) == "qualisys"
    odd.write_text(json.dumps(panoptic_doc()[0]))
    assert detect_format(odd) == "panoptic"
    odd.write_text("hello world\n")
    assert_error(lambda: read_cameras(odd), odd, r"format: expected a calibration")
    missing = tmp_path / "nope.cal"
    assert_error(lambda: read_cameras(missing), missing, r"file: expected an existing")
    with pytest.raises(ImuposeError, match="takes options"):
        read_cameras(QCA, subject="S9")
    with pytest.raises(ImuposeError, match="expected one of"):
        read_cameras(QCA, format="vicon")
