"""benchmarks/gpu.py, the prepared CUDA benchmark: its logic on the CPU (``--device cpu
--quick``: every stage runs on the device it is given, the JSON holds every figure) and
its clear exit where no CUDA device exists."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "benchmarks" / "gpu.py"


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=900)


def test_cpu_quick_runs_every_stage_and_writes_the_figures(tmp_path):
    out = tmp_path / "figures" / "gpu.json"
    r = _run("--device", "cpu", "--quick", "--json", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    data = json.loads(out.read_text())
    assert data["device"] == "cpu" and data["quick"] is True
    stages = [(row["stage"], row["batch"]) for row in data["rows"]]
    assert stages == [("ORN fusion", 1), ("ORN fusion", 2), ("ORPSM", 1), ("ORPSM", 2),
                      ("training SN", 4), ("training ORN", 4)]
    for row in data["rows"]:
        rate = row.get("frames_per_s", row.get("images_per_s"))
        assert rate > 0 and math.isfinite(rate) and row["seconds"] > 0
    assert all(row["finite"] for row in data["rows"] if row["stage"] == "ORN fusion")
    # noise-free toy heatmaps: ORPSM must land near the truth, batched or not
    assert all(row["mpjpe_mm"] < 30.0 for row in data["rows"] if row["stage"] == "ORPSM")
    assert "ORN fusion" in r.stdout and "wrote" in r.stdout


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_without_cuda_it_says_so_and_exits_0(tmp_path):
    r = _run("--json", str(tmp_path / "gpu.json"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("no CUDA device")
    assert not (tmp_path / "gpu.json").exists()
