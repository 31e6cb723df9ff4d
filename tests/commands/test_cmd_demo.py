"""``imupose demo`` end to end on the shipped model (a few frames), through the CLI."""

import json

import pytest

from imupose.cli import main
from imupose.pipelines.demo import shipped_model_path


@pytest.mark.skipif(not shipped_model_path().is_file(), reason="no shipped model in this tree")
def test_demo_cli_with_shipped_model(tmp_path, capsys):
    assert main(["demo", "--frames", "2", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    for title in ("Table 1: PCKh", "Table 2: 3D MPJPE", "3D MPJPE of triangulation",
                  "PA-MPJPE"):
        assert title in out
    assert "wall time" in out
    # every stage with its seconds per frame, then the threads and the kernel that ran
    timing = next(line for line in out.splitlines() if line.startswith("wall time"))
    for stage in ("scene", "network", "ORN fusion", "3D", "tables", "outputs"):
        assert stage in timing, stage
    assert "s/frame" in timing and "threads" in timing and "compiled kernels:" in timing
    html = (tmp_path / "report.html").read_text()
    assert html.count("<img") >= 4 and "data:image/png;base64," in html
    tables = json.loads((tmp_path / "tables.json").read_text())
    titles = [t["title"] for t in tables["tables"]]
    assert any(t.startswith("Table 2") for t in titles)
    for suffix in ("json", "bvh", "trc"):
        assert (tmp_path / f"orn_orpsm.{suffix}").stat().st_size > 0


def test_demo_cli_missing_model_is_one_line_error(tmp_path, capsys):
    assert main(["demo", "--model", str(tmp_path / "none.pt"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.pt" in err[0]
