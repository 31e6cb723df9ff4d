"""``imupose evaluate``: paper-style tables as text, JSON and CSV; bad inputs are one line."""

import json

import numpy as np
import pytest

from imupose.cli import main
from imupose.formats.bundle import write_npz


@pytest.fixture(scope="module")
def estimate_path(clean_bundle_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("est") / "tri.npz"
    assert main(["estimate", str(clean_bundle_path), "-o", str(out), "--no-progress"]) == 0
    return out


def test_text_tables(estimate_path, clean_bundle_path, capsys):
    assert main(["evaluate", str(estimate_path), "--gt", str(clean_bundle_path)]) == 0
    text = capsys.readouterr().out
    for title in ("MPJPE (mm)", "PA-MPJPE (mm)", "PCKh of the 2D detections (%)"):
        assert title in text
    assert "Mean (six)" in text and "triangulate @1/12" in text


def test_json_rows_per_estimate(estimate_path, clean_bundle_path, tmp_path, capsys):
    with np.load(estimate_path) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["poses_3d"] = arrays["poses_3d"] + np.array([30.0, 0.0, 40.0])  # 50 mm off
    arrays["method"] = np.array("shifted")
    shifted = tmp_path / "shifted.npz"
    write_npz(shifted, arrays)
    assert main(["evaluate", str(estimate_path), str(shifted), "--gt",
                 str(clean_bundle_path), "--json"]) == 0
    tables = json.loads(capsys.readouterr().out)["tables"]
    mpjpe = {r["method"]: r["values"] for r in tables[0]["rows"]}
    assert mpjpe["triangulate"]["Mean (all)"] < 0.05
    assert mpjpe["shifted"]["Mean (all)"] == pytest.approx(50.0, abs=0.1)
    pa = {r["method"]: r["values"] for r in tables[1]["rows"]}
    assert pa["shifted"]["Mean (all)"] < 0.05  # a translation is aligned away
    pck = {r["method"]: r["values"] for r in tables[2]["rows"]}
    assert pck["triangulate @1/12"]["Mean (all)"] == 100.0


def test_csv(estimate_path, clean_bundle_path, capsys):
    assert main(["evaluate", str(estimate_path), "--gt", str(clean_bundle_path), "--csv"]) == 0
    out = capsys.readouterr().out
    assert "method,Hip,Knee,Ankle,Shoulder,Elbow,Wrist,Mean (six),Others,Mean (all)" in out


def test_mismatched_inputs(estimate_path, clean_bundle_path, tmp_path, capsys):
    with np.load(estimate_path) as f:
        arrays = {k: f[k] for k in f.files}
    short = tmp_path / "short.npz"
    write_npz(short, {**arrays, "poses_3d": arrays["poses_3d"][:, :5]})
    assert main(["evaluate", str(short), "--gt", str(clean_bundle_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'poses_3d'" in err
    unknown = tmp_path / "unknown.npz"
    write_npz(unknown, {**arrays, "frame_ids": arrays["frame_ids"] + 100})
    assert main(["evaluate", str(unknown), "--gt", str(clean_bundle_path)]) == 2
    assert "frame_ids" in capsys.readouterr().err


def test_pckh_mask_policy_options(estimate_path, clean_bundle_path, capsys):
    from imupose.commands.evaluate import PCKH_JOINTS, PCKH_MISSING
    from imupose.evaluation import MissingPrediction, PCKhJoints

    assert PCKH_JOINTS == tuple(p.value for p in PCKhJoints)
    assert PCKH_MISSING == tuple(m.value for m in MissingPrediction)
    assert main(["evaluate", str(estimate_path), "--gt", str(clean_bundle_path)]) == 0
    assert "every joint inside the image, occluded or not." in capsys.readouterr().out
    assert main(["evaluate", str(estimate_path), "--gt", str(clean_bundle_path),
                 "--pckh-joints", "visible", "--pckh-missing", "left-out"]) == 0
    out = capsys.readouterr().out
    assert "only the joints visible" in out and "Missing (NaN) detections left out." in out
    with pytest.raises(SystemExit):
        main(["evaluate", str(estimate_path), "--gt", str(clean_bundle_path),
              "--pckh-joints", "all"])
