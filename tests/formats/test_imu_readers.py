"""IMU readers on the real OpenSense files and on round trips through imupose's writers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from imu_fixtures import quat_distance, random_recording, rate_of, target, write_one

from imupose.errors import InputFileError
from imupose.formats.imu import IMU_FORMATS, ImuRecording, detect_imu_format, read_imu, write_imu
from imupose.formats.imu._rotations import (
    euler_deg_to_quat,
    matrix_to_quat,
    quat_to_euler_deg,
    quat_to_matrix,
)
from imupose.formats.imu.mvnx import read_mvnx, write_mvnx

REAL = Path(__file__).resolve().parents[1] / "data" / "imu" / "opensense"


def _same(a: ImuRecording, b: ImuRecording, tol_t: float = 1e-9, tol_q: float = 1e-9) -> None:
    """Same instants, sensors (a folder of per-sensor files has no order: by name) and
    orientations (either sign), NaN in the same places, same rate."""
    assert sorted(a.sensors) == sorted(b.sensors)
    order = [b.sensors.index(n) for n in a.sensors]
    b = ImuRecording(b.times_s, a.sensors, b.quat_wxyz[:, order], b.rate_hz)
    assert a.times_s.shape == b.times_s.shape
    assert np.abs(a.times_s - b.times_s).max() <= tol_t
    assert np.array_equal(np.isnan(a.quat_wxyz), np.isnan(b.quat_wxyz))
    ok = a.valid()
    assert quat_distance(a.quat_wxyz[ok], b.quat_wxyz[ok]).max() <= tol_q
    assert a.rate_hz == pytest.approx(b.rate_hz, rel=1e-12)


# ----------------------------------------------------------------------------- real files


@pytest.mark.parametrize("name", sorted(p.name for p in REAL.glob("*_*.txt")
                                         if not p.name.startswith("LICENSE")))
def test_every_real_mt_manager_variant_reads(name):
    rec = read_imu(REAL / name)
    assert rec.format == "mt-txt" and rec.rate_hz == 100.0
    assert rec.sensors == (name.rsplit("_", 1)[-1][:-4],)  # the device id
    q = rec.quat_wxyz[:, 0]
    if "ACC_00B42D4B" in name:  # accelerations only: no orientation, said so
        assert np.isnan(q).all() and "none in the file" in rec.metadata["orientation"]
    else:
        assert np.allclose(np.linalg.norm(q, axis=-1), 1.0)
        assert np.all(np.diff(rec.times_s) > 0)


def test_quaternion_matrix_and_euler_of_one_real_sample_agree():
    """The MT Manager export with all three outputs: our Mat[i][j] and Euler reading give
    the file's own quaternion (to its 6 decimals)."""
    from imupose.formats.imu._table import EULER_MT, MATRIX, QUAT_MT, read_table, table_quats

    p = REAL / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt"
    table = read_table(p, "t", lambda c: c[0] == "PacketCounter",
                       lambda c: [*QUAT_MT, *MATRIX, *EULER_MT])
    q = table_quats(p, table, "quat", QUAT_MT)
    for kind, labels in (("matrix", MATRIX), ("euler", EULER_MT)):
        assert quat_distance(table_quats(p, table, kind, labels), q).max() < 2e-5


def test_same_real_matrix_in_three_delimiters():
    tab = read_imu(REAL / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt")
    for name in ("MT2022_ACC_GYRO_ROT_MAT_SPACE_00B42D4B.txt",
                 "MT2022_ACC_GYRO_ROT_MAT_SEMICOLON_00B42D4B.txt"):
        other = read_imu(REAL / name)
        assert np.allclose(other.times_s, tab.times_s)
        assert quat_distance(other.quat_wxyz, tab.quat_wxyz).max() < 2e-5


def test_real_gait_folder_merges_on_the_packet_counter():
    rec = read_imu(REAL / "gait")
    assert rec.format == "mt-txt" and rec.sensors == ("00B42268", "00B42279", "00B4227C")
    assert rec.metadata["clock"].startswith("PacketCounter")
    assert rec.times_s[0] == pytest.approx(4.72)  # counter 00472 at 100 Hz
    assert np.allclose(np.diff(rec.times_s), 0.01)  # one instant per packet
    # Each file has 200 rows; a packet a sensor lost is a NaN there, not a shifted sample.
    assert (rec.valid().sum(0) == 200).all()


def test_real_opensense_sto():
    rec = read_imu(REAL / "imuOrientations.sto")
    assert rec.format == "sto" and rec.num_samples == 2 and rec.sensors[0] == "torso_imu"
    assert rec.quat_wxyz[0, 0, 0] == pytest.approx(0.01518343195907421 / np.linalg.norm(
        [0.01518343195907421, 0.7812957439677948, -0.04770728972005249, 0.622149852012617]))


# ----------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("fmt", IMU_FORMATS)
def test_round_trip_every_format(tmp_path, fmt):
    rec = random_recording(rate=rate_of(fmt))
    path = write_one(tmp_path, fmt, rec)
    assert detect_imu_format(path) == fmt
    back = read_imu(path)
    assert back.format == fmt
    _same(rec, back)


@pytest.mark.parametrize("fmt,options", [("mt-txt", {"orientation": "matrix"}),
                                         ("mt-txt", {"orientation": "euler", "delimiter": ";"}),
                                         ("mt-txt", {"orientation": "quat", "delimiter": " "}),
                                         ("dot-csv", {"orientation": "euler"})])
def test_round_trip_other_orientation_outputs(tmp_path, fmt, options):
    rec = random_recording()
    p = target(tmp_path, fmt)
    write_imu(p, rec, fmt, **options)
    _same(rec, read_imu(p, format=fmt), tol_q=1e-9)


def test_flipped_quaternion_signs_are_the_same_rotation(tmp_path):
    rec = random_recording()
    flipped = ImuRecording(rec.times_s, rec.sensors, -rec.quat_wxyz, rec.rate_hz)
    write_imu(tmp_path / "f.csv", flipped, "csv")
    _same(rec, read_imu(tmp_path / "f.csv"))


def test_clock_wraps_are_unwrapped(tmp_path):
    """DOT SampleTimeFine (us) wraps at 2**32: a recording across the wrap reads back on
    one increasing clock; so does MT's 10 kHz SampleTimeFine."""
    lap_dot = 2.0 ** 32 / 1e6
    rec = random_recording(T=300, t0=lap_dot - 1.0)
    write_imu(tmp_path / "dot", rec, "dot-csv")
    text = (tmp_path / "dot" / "R_UpLeg.csv").read_text().splitlines()
    stf = [int(line.split(",")[1]) for line in text[7:]]
    assert max(stf) > 2 ** 32 - 1e6 and min(stf) < 2e6  # it did wrap in the file
    _same(rec, read_imu(tmp_path / "dot"), tol_t=1e-6)


def test_drifting_clock_keeps_microseconds(tmp_path):
    rec = random_recording(T=200, rate=60.0 * (1 + 80e-6), t0=3.25)
    write_imu(tmp_path / "dot", rec, "dot-csv")
    back = read_imu(tmp_path / "dot")
    assert np.abs(back.times_s - rec.times_s).max() <= 0.5e-6 + 1e-12


def test_sensors_that_miss_instants_get_nan(tmp_path):
    """Two DOT files, one missing samples 5-9: merged on SampleTimeFine, NaN there."""
    rec = random_recording(T=30, S=2, nan_every=0)
    write_imu(tmp_path / "dot", rec, "dot-csv")
    f = tmp_path / "dot" / "L_UpLeg.csv"
    lines = f.read_text().splitlines()
    head = 7
    f.write_text("\n".join(lines[:head + 5] + lines[head + 10:]) + "\n")
    back = read_imu(tmp_path / "dot")
    assert back.num_samples == 30
    left = back.sensors.index("L_UpLeg")
    assert np.isnan(back.quat_wxyz[5:10, left]).all() and back.valid()[:, 1 - left].all()
    assert back.valid()[:5, left].all() and back.valid()[10:, left].all()


def test_mvnx_sensors_or_segments(tmp_path):
    sensors = random_recording(S=2, names=("Pelvis", "RightUpperLeg"), seed=1)
    segments = random_recording(S=3, names=("Pelvis", "L5", "RightUpperLeg"), seed=2)
    p = tmp_path / "both.mvnx"
    write_mvnx(p, sensors=sensors, segments=segments)
    _same(sensors, read_mvnx(p))  # default: sensors when present
    _same(segments, read_mvnx(p, source="segments"))
    assert read_mvnx(p).metadata["skipped identity frames"] == "1"
    write_mvnx(tmp_path / "seg.mvnx", segments=segments)
    _same(segments, read_mvnx(tmp_path / "seg.mvnx"))  # no sensors: segments


def test_mvnx_without_namespace_or_labels(tmp_path):
    """A frames-only export (root <frames>, no label lists, integer ms times)."""
    q = " ".join(["1 0 0 0"] * 23)
    frames = "".join(f'<frame time="{round(k * 1000 / 60)}" index="{k}" type="normal">'
                     f"<orientation>{q}</orientation></frame>" for k in range(5))
    p = tmp_path / "f.mvnx"
    p.write_text(f'<?xml version="1.0"?>\n<frames segmentCount="23">'
                 f'<frame type="tpose" time="0"><orientation>{q}</orientation></frame>'
                 f"{frames}</frames>")
    rec = read_imu(p)
    assert rec.sensors[0] == "Pelvis" and rec.sensors[-1] == "LeftToe"
    assert rec.times_s.tolist() == [0.0, 0.017, 0.033, 0.05, 0.067]


def test_rotation_helpers_invert_each_other():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    assert quat_distance(matrix_to_quat(quat_to_matrix(q)), q).max() < 1e-12
    e = quat_to_euler_deg(q)
    assert quat_distance(euler_deg_to_quat(*e.T), q).max() < 1e-9


def test_detect_refuses_an_unknown_file(tmp_path):
    p = tmp_path / "notes.txt"
    p.write_text("hello\n")
    with pytest.raises(InputFileError, match=r"notes\.txt: format: expected an IMU recording"):
        detect_imu_format(p)
