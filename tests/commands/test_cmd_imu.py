"""``imupose imu inspect``: the table on real and written recordings, one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from imupose.cli import main
from imupose.formats.imu import ImuRecording, write_imu

REAL = Path(__file__).resolve().parents[1] / "data" / "imu" / "opensense"


def test_imu_inspect_reports_rate_gaps_clock_and_nan(tmp_path, capsys):
    times = np.concatenate([np.arange(50), np.arange(60, 100)]) / 60.0  # 10 samples lost
    q = np.tile([1.0, 0, 0, 0], (len(times), 2, 1))
    q[10:14, 1] = np.nan
    rec = ImuRecording(times, ("RightUpperLeg", "Pelvis"), q, 60.0)
    write_imu(tmp_path / "r.mvnx", rec, "mvnx")
    assert main(["imu", "inspect", str(tmp_path / "r.mvnx"), "--imu-map", "mvn"]) == 0
    out = capsys.readouterr().out
    assert "format      mvnx" in out and "declared 60 Hz, measured 60 Hz" in out
    assert "gaps        1 " in out and "longest 0.1833 s = 10 samples missing" in out
    assert "strictly increasing" in out and "frame       NWU" in out
    pelvis = next(line for line in out.splitlines() if line.startswith("Pelvis "))
    assert pelvis.split()[1:4] == ["86", "4.44", "1"] and "4 samples" in pelvis
    assert "rhip -> rknee" in out and "RightUpperLeg" in out


def test_imu_inspect_real_gait_folder(capsys):
    assert main(["imu", "inspect", str(REAL / "gait")]) == 0
    out = capsys.readouterr().out
    assert "mt-txt" in out and "00B42268" in out and "declared 100 Hz" in out


def test_imu_inspect_bad_file_is_one_line(tmp_path, capsys):
    p = tmp_path / "x.sto"
    p.write_text("DataType=Quaternion\nendheader\ntime\ta\n0\t1,0,0\n")
    assert main(["imu", "inspect", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert err.startswith("imupose imu: error:") and "x.sto: line 4, column 'a'" in err
