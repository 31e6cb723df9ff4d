"""``imupose estimate``: writes poses; malformed bundles fail with one line naming the key."""

import subprocess
import sys

import numpy as np
import pytest

from imupose.cli import main
from imupose.formats.bundle import write_npz
from imupose.metrics import mpjpe


def test_estimate_clean_bundle(tmp_path, clean_bundle_path, capsys):
    out = tmp_path / "out.npz"
    rc = main(["estimate", str(clean_bundle_path), "--method", "triangulate", "-o", str(out),
               "--no-progress"])
    assert rc == 0
    with np.load(out) as f, np.load(clean_bundle_path) as gt:
        assert f["poses_3d"].shape == (8, 16, 3) and str(f["skeleton"]) == "totalcapture16"
        assert str(f["method"]) == "triangulate"
        assert mpjpe(f["poses_3d"], gt["joints_3d"]) <= 12.0
    assert "MPJPE" in capsys.readouterr().out


def test_estimate_options(tmp_path, clean_bundle_path, capsys):
    out = tmp_path / "out.npz"
    assert main(["estimate", str(clean_bundle_path), "-o", str(out), "-O", "ransac=true",
                 "-O", "threshold_px=12", "--no-progress"]) == 0
    assert main(["estimate", str(clean_bundle_path), "-o", str(out), "-O", "bogus=1"]) == 2
    assert "bogus" in capsys.readouterr().err
    assert main(["estimate", str(clean_bundle_path), "-o", str(out), "-O", "noequals"]) == 2


def _nan(h):
    h = h.copy()
    h[0, 0, 0, 0, 0] = np.nan
    return h


def _skew(R):
    R = R.copy()
    R[0, 0, 1] += 0.2
    return R


CASES = {
    "missing key": ("heatmaps", None),
    "wrong shape": ("K", lambda K: K[:, :2]),
    "NaN heatmaps": ("heatmaps", _nan),
    "non-rotation R": ("R", _skew),
    "inconsistent V": ("t", lambda t: t[:3]),
    "non-unit limb_dirs": ("limb_dirs", lambda d: d * 1.1),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_malformed_bundle_exits_with_one_line(tmp_path, clean_arrays, capsys, case):
    key, change = CASES[case]
    arrays = dict(clean_arrays)
    if change is None:
        del arrays[key]
    else:
        arrays[key] = change(arrays[key])
    bad = tmp_path / "bad.npz"
    write_npz(bad, arrays)
    out = tmp_path / "out.npz"
    assert main(["estimate", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("imupose estimate: error:") and f"'{key}'" in err
    assert "expected" in err and not out.exists()


def test_subprocess_error_is_one_line(tmp_path, clean_arrays):
    arrays = dict(clean_arrays)
    arrays["R"] = _skew(arrays["R"])
    bad = tmp_path / "bad.npz"
    write_npz(bad, arrays)
    proc = subprocess.run([sys.executable, "-m", "imupose", "estimate", str(bad), "-o",
                           str(tmp_path / "o.npz")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "'R'" in lines[0] and "rotation" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_not_a_bundle(tmp_path, capsys):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"\x00" * 100)
    assert main(["estimate", str(junk), "-o", str(tmp_path / "o.npz")]) == 2
    assert "npz" in capsys.readouterr().err
    assert main(["estimate", str(tmp_path / "absent.npz"), "-o", "o.npz"]) == 2


def test_output_directory_missing(tmp_path, clean_bundle_path, capsys):
    out = tmp_path / "no" / "such" / "out.npz"
    assert main(["estimate", str(clean_bundle_path), "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not exist" in err


@pytest.mark.parametrize("chunk", ["0", "3"])
def test_estimate_smooth_reaches_the_temporal_stage(tmp_path, clean_bundle_path, capsys, chunk):
    out = tmp_path / "out.npz"
    rc = main(["estimate", str(clean_bundle_path), "-o", str(out), "--no-progress",
               "--chunk-frames", chunk, "--smooth", "--smooth-option", "window=5",
               "--smooth-option", "max_gap=1"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "temporal stage (Savitzky-Golay 5 frames" in text and "gaps <= 1 frames" in text
    assert "per-frame poses_3d_raw" in text
    with np.load(out) as f, np.load(clean_bundle_path) as gt:
        assert f["poses_3d_raw"].shape == f["poses_3d"].shape == (8, 16, 3)
        assert f["smooth_status"].dtype == np.int8 and f["smooth_status"].shape == (8, 16)
        assert not np.array_equal(f["poses_3d"], f["poses_3d_raw"])
        assert mpjpe(f["poses_3d"], gt["joints_3d"]) <= 20.0


@pytest.mark.parametrize(("args", "words"), [
    (["--smooth", "--smooth-option", "window=4"], ["--smooth-option", "window", "odd"]),
    (["--smooth", "--smooth-option", "max_gap=-2"], ["max_gap", ">= 0"]),
    (["--smooth", "--smooth-option", "max_gap=1.5"], ["max_gap", "integer"]),
    (["--smooth", "--smooth-option", "method=kalman"], ["method", "savgol"]),
    (["--smooth", "--smooth-option", "windw=5"], ["windw", "unknown"]),
    (["--smooth-option", "window=5"], ["--smooth-option", "--smooth as well"]),
])
def test_estimate_bad_smooth_options_are_one_line(tmp_path, clean_bundle_path, capsys, args,
                                                  words):
    out = tmp_path / "out.npz"
    assert main(["estimate", str(clean_bundle_path), "-o", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err
    assert "Traceback" not in err and not out.exists()
