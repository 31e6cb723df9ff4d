"""Issue 17c: every JSON / text reader answers deep nesting, odd values and special files
with one InputFileError naming the file (never a RecursionError or a decode traceback)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from imupose.datasets.totalcapture.xsens import read_imu_calibration, read_xsens_sensors
from imupose.errors import InputFileError
from imupose.formats.calibration import read_calibration
from imupose.psm.api import load_limb_lengths
from imupose.skeleton import TOTALCAPTURE16
from imupose.video.imu_file import read_imu_file

DEEP = "[" * 100_000 + "]" * 100_000


@pytest.mark.parametrize("doc", [
    '{"format": "imupose-rig", "version": 1, "cameras": DEEP}',
    '{"intrinsics": DEEP, "extrinsics": {}}',
    '{"cameras": DEEP}',
    "DEEP",
])
@pytest.mark.parametrize("format", [None, "imupose-rig", "h36m-json", "panoptic"])
def test_deep_calibration_json_is_one_error(tmp_path, doc, format):
    p = tmp_path / "calib.json"
    p.write_text(doc.replace("DEEP", DEEP))
    with pytest.raises(InputFileError, match=r"calib\.json: nesting: expected JSON nested at "
                       r"most 64 levels deep .*got 10000[01] levels"):
        read_calibration(p, format=format)


def test_deep_json_without_extension_detected_by_content(tmp_path):
    p = tmp_path / "calibration"
    p.write_text('{"cameras": ' + DEEP + "}")
    with pytest.raises(InputFileError, match="nesting"):
        read_calibration(p)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_special_files_are_refused_without_blocking(tmp_path):
    fifo = tmp_path / "calib.json"
    os.mkfifo(fifo)  # reading it would block forever
    with pytest.raises(InputFileError, match="expected a regular calibration file"):
        read_calibration(fifo)


def test_non_utf8_text_readers(tmp_path):
    p = tmp_path / "s1_acting1_Xsens.sensors"
    p.write_bytes(b"13\t2\n1\nHead\t\xb1\xff\n")
    with pytest.raises(InputFileError, match="Xsens.sensors: file: expected UTF-8 text"):
        read_xsens_sensors(p)
    with pytest.raises(InputFileError, match="expected UTF-8 text"):
        read_imu_calibration(p)
    with pytest.raises(InputFileError, match="no such file"):
        read_xsens_sensors(tmp_path / "missing.sensors")
    with pytest.raises(InputFileError, match="a directory"):
        read_imu_calibration(tmp_path)


def _imu(tmp_path, doc) -> str:
    p = tmp_path / "imu.json"
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return str(p)


@pytest.mark.parametrize("doc, message", [
    ('{"limb_dirs": ' + DEEP + "}", "nesting: expected JSON nested"),
    ({"limb_dirs": [[[0, 0, 1]] * 8, [[0, 0, 1]] * 7]}, "key 'limb_dirs': expected (T, L, 3)"),
    ({"limb_dirs": [[["a", 0, 1]] * 8]}, "key 'limb_dirs'"),
    ({"limb_dirs": [[[0, 0, 1]] * 8], "frame_ids": [[0], [1, 2]]}, "key 'frame_ids'"),
    ({"limb_dirs": [[[0, 0, 1]] * 8], "frame_ids": [0.5]}, "key 'frame_ids': expected integer"),
    ({"limb_dirs": [[[0, 0, 1]] * 8], "frame_ids": [1e300]}, "key 'frame_ids'"),
    ({"limb_dirs": [[[0, 0, 1]] * 8], "imu_limbs": [[1, 2]] * 8}, "key 'imu_limbs'"),
    ({"limb_dirs": []}, "key 'limb_dirs'"),
    ([1, 2], "top level: expected an object"),
])
def test_imu_json_hostile_values(tmp_path, doc, message):
    with pytest.raises(InputFileError) as e:
        read_imu_file(_imu(tmp_path, doc), TOTALCAPTURE16, np.arange(1))
    assert "imu.json: " + message in str(e.value)


def test_imu_npz_corrupt_archive_and_object_arrays(tmp_path):
    p = tmp_path / "imu.npz"
    p.write_bytes(b"PK\x03\x04" + os.urandom(64))
    with pytest.raises(InputFileError, match=r"imu\.npz: contents: expected an \.npz archive"):
        read_imu_file(p, TOTALCAPTURE16, np.arange(1))
    np.save(tmp_path / "single.npy", np.zeros(3))
    os.replace(tmp_path / "single.npy", p)
    with pytest.raises(InputFileError, match="a single .npy array"):
        read_imu_file(p, TOTALCAPTURE16, np.arange(1))
    obj = np.empty(1, dtype=object)
    obj[0] = {"x": 1}
    np.savez(tmp_path / "obj.npz", limb_dirs=obj)
    with pytest.raises(InputFileError, match="obj.npz"):
        read_imu_file(tmp_path / "obj.npz", TOTALCAPTURE16, np.arange(1))


def test_deep_limb_lengths_json(tmp_path):
    p = tmp_path / "limbs.json"
    p.write_text('{"skeleton": "totalcapture16", "limb_lengths_mm": ' + DEEP + "}")
    with pytest.raises(InputFileError, match=r"limbs\.json: nesting"):
        load_limb_lengths(p, TOTALCAPTURE16)
