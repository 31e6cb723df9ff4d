"""Every command the README gives a user runs from a clone as written.

:func:`readme_commands` collects the command lines of README.md (``bash`` blocks, ``$ ``
prompts and inline code starting with ``imupose``, ``python``, ``pip`` or ``torchrun``).
Each must match one entry of :data:`CHECKS`, which says how CI checks it: run here
(benchmarks in their ``--quick`` mode, the training configs on a few frames, every
subcommand's ``--help``), or by a named test that must exist. A command added to the README
without a check fails :func:`test_every_readme_command_has_a_check`. The README's Python
example runs in :func:`test_readme_python_example`.

The commands run in a subprocess from a temporary working directory outside the
repository, with ``PYTHONPATH`` at this checkout's ``src`` (as after ``pip install -e .``)
and no ``IMUPOSE_MOCAP_DIR``: nothing beside the repository is needed.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
_COMMAND = re.compile(r"^(?:imupose(?: |$)|python |pip |torchrun(?: |$))")


def readme_commands(text: str | None = None) -> list[str]:
    """The command lines of the README (``&&`` chains split, comments and prompts dropped)."""
    text = README.read_text(encoding="utf-8") if text is None else text
    lines = []
    for lang, body in re.findall(r"```(\w*)\n(.*?)```", text, flags=re.S):
        for line in body.splitlines():
            line = line.strip()
            if line.startswith("$ "):
                lines.append(line[2:])
            elif lang == "bash" and line and not line.startswith("#"):
                lines.append(line)
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    lines += [" ".join(c.split()) for c in re.findall(r"`([^`]+)`", prose)]
    commands = []
    for line in lines:
        for part in line.split("&&"):
            part = part.split(" # ")[0].strip()
            if _COMMAND.match(part) and part not in commands:
                commands.append(part)
    return commands


def _benchmarks_in_readme() -> list[str]:
    return sorted({m for c in readme_commands()
                   for m in re.findall(r"^python benchmarks/(\w+)\.py", c)})


def _run(args: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "IMUPOSE_MOCAP_DIR"}
    env.update(PYTHONPATH=str(REPO / "src"), OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _imupose(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return _run([sys.executable, "-m", "imupose", *args], cwd)


# ----------------------------------------------------------------------------- the checks
# pattern of a README command -> how CI checks it: "run: <test here>" or a test node id
# ("tests/path.py::test_name") that must exist.
CHECKS: dict[str, str] = {
    r"^pip install -e \.$": "run: test_pip_extras_named_in_the_readme_exist",
    r"^pip install -e \"\.\[(test|fast|viewer|batch)\]\"$":
        "run: test_pip_extras_named_in_the_readme_exist",
    r"^python -m pytest$": ".ci/run (CI runs exactly this)",
    r"^imupose demo$": "tests/commands/test_cmd_demo.py::test_demo_cli_with_shipped_model",
    r"^imupose demo \[": "tests/commands/test_cmd_demo.py::test_demo_cli_with_shipped_model",
    r"^imupose train configs/(sn|orn)_small\.yaml": "run: test_shipped_training_configs_run",
    r"^imupose train( |$)": "run: test_shipped_training_configs_run",
    r"^torchrun$": "tests/test_train.py::test_ddp_two_cpu_processes_end_with_same_weights",
    r"^imupose COMMAND --help$": "run: test_every_subcommand_has_help",
    r"^imupose (estimate|evaluate|synth|video|export|export-bundle)( |$)":
        "run: test_every_subcommand_has_help",
    r"^imupose calibrate ": "tests/commands/test_cmd_calibrate.py::test_intrinsics_from_a_folder",
    r"^imupose batch( |$)":
        "tests/commands/test_cmd_batch.py::test_batch_folder_fail_rerun_and_kill_rerun",
    r"^imupose imu inspect ":
        "tests/commands/test_cmd_imu.py::test_imu_inspect_reports_rate_gaps_clock_and_nan",
    r"^imupose CMD: error: ":
        "tests/commands/test_cmd_hostile.py::test_real_process_prints_one_line",
    r"^python benchmarks/report_screenshot\.py ": "run: test_report_screenshot",
    r"^python benchmarks/\w+\.py$": "run: test_benchmark_quick_mode",
    r"^python benchmarks/hostile_cli\.py \[--src OTHER/src\]$": "run: test_benchmark_quick_mode",
    r"^python benchmarks/command_vs_kernel\.py \[--main-src OLD/src\]$":
        "run: test_benchmark_quick_mode",
}


def _check_of(command: str) -> str | None:
    return next((how for pat, how in CHECKS.items() if re.search(pat, command)), None)


def test_readme_command_extraction_sees_blocks_prompts_and_inline_code():
    text = ("```bash\npip install -e . && imupose demo   # comment\n```\n"
            "```\n$ imupose demo\nnot a command\n```\n"
            "run `python benchmarks/x.py` or `imupose train a.yaml --set\nsteps=2`, "
            "not `imupose.psm` or `imupose-demo/report.html`\n")
    assert readme_commands(text) == ["pip install -e .", "imupose demo",
                                     "python benchmarks/x.py", "imupose train a.yaml --set steps=2"]


def test_every_readme_command_has_a_check():
    commands = readme_commands()
    assert len(commands) > 15  # the README was read
    missing = [c for c in commands if _check_of(c) is None]
    assert not missing, f"README commands without a check in {__name__}.CHECKS: {missing}"
    for command in commands:
        how = _check_of(command)
        if how.startswith("tests/"):
            path, name = how.split("::")
            assert f"def {name}(" in (REPO / path).read_text(), (command, how)
        elif how.startswith("run: "):
            assert how[5:] in globals(), (command, how)
        else:
            assert (REPO / how.split()[0]).is_file(), (command, how)


def test_pip_extras_named_in_the_readme_exist():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    extras = set(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
                 ["optional-dependencies"])
    named = {m for c in readme_commands() for m in re.findall(r"\.\[(\w+)\]", c)}
    assert named and named <= extras, named - extras
    assert "pytest" in (REPO / ".ci" / "run").read_text()


def test_every_subcommand_has_help(tmp_path):
    from imupose.cli import COMMANDS

    named = ({c.split()[1] for c in readme_commands() if c.startswith("imupose ")}
             - {"COMMAND", "CMD:"})
    assert named <= set(COMMANDS), named - set(COMMANDS)
    for name in COMMANDS:
        r = _imupose(name, "--help", cwd=tmp_path)
        assert r.returncode == 0 and "usage: imupose " + name in r.stdout, (name, r.stderr)


def test_shipped_training_configs_run(tmp_path):
    """The README's training commands on 8 frames: the shipped clips resolve from any
    working directory, SN's snapshot starts ORN, ``--export`` and ``--evaluate`` work."""
    small = ["--set", "steps=2", "--set", "data.synthetic.max_frames=8",
             "--set", "data.synthetic.max_val_frames=4", "--set", "val_every=2",
             "--set", "val_batches=1", "--set", "workers=0",
             "--set", f"data.synthetic.cache_dir={tmp_path / 'cache'}"]
    sn = _imupose("train", str(REPO / "configs/sn_small.yaml"), "--quiet", *small,
                  "--set", "keep_every=2", "--run-dir", str(tmp_path / "sn"), cwd=tmp_path)
    assert sn.returncode == 0, sn.stderr
    snap = tmp_path / "sn" / "step_000002.pt"
    orn = _imupose("train", str(REPO / "configs/orn_small.yaml"), "--quiet", *small,
                   "--set", f"model.init_from={snap}", "--run-dir", str(tmp_path / "orn"),
                   "--export", str(tmp_path / "orn_small.pt"), cwd=tmp_path)
    assert orn.returncode == 0, orn.stderr
    ev = _imupose("train", str(REPO / "configs/orn_small.yaml"), *small, "--set",
                  "fusion.options.num_depths=100", "--evaluate", str(tmp_path / "orn_small.pt"),
                  cwd=tmp_path)
    assert ev.returncode == 0, ev.stderr
    assert "ORN cross-view" in ev.stdout and "PCKh@1/2" in ev.stdout


# Benchmarks that need an optional extra: skipped without it.
NEEDS = {"pose2sim_demo": "mediapipe", "pose2sim_imu": "mediapipe",
         "batch_sessions": "distributed"}


@pytest.mark.parametrize("name", _benchmarks_in_readme())
def test_benchmark_quick_mode(name, tmp_path):
    if name == "report_screenshot":
        pytest.skip("takes a report: test_report_screenshot")
    if name in NEEDS and importlib.util.find_spec(NEEDS[name]) is None:
        pytest.skip(f"needs the optional {NEEDS[name]!r} extra")
    r = _run([sys.executable, str(REPO / "benchmarks" / f"{name}.py"), "--quick"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip(), "a benchmark prints what it measured"
    assert "Traceback" not in r.stderr


def readme_python_examples(text: str | None = None) -> list[str]:
    """The ``python`` code blocks of the README (each a whole script)."""
    text = README.read_text(encoding="utf-8") if text is None else text
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_python_example(tmp_path):
    """The README's Python API example runs on the bundle of ``imupose demo`` (2 frames
    here) and prints the demo's own Table 2 cell for SN + ORPSM (same bundle, same method,
    same mask: every joint of every frame)."""
    import json

    examples = readme_python_examples()
    assert len(examples) == 1, "one example, written for the demo's bundle"
    demo = _imupose("demo", "--frames", "2", "--out", "imupose-demo", "--no-progress",
                    cwd=tmp_path)
    assert demo.returncode == 0, demo.stderr
    (tmp_path / "example.py").write_text(examples[0])
    r = _run([sys.executable, "example.py"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    printed = re.fullmatch(r"ORPSM on 2 frames x 4 views: MPJPE (\d+\.\d) mm\n", r.stdout)
    assert printed, r.stdout
    tables = json.loads((tmp_path / "imupose-demo" / "tables.json").read_text())["tables"]
    table2 = next(t for t in tables if t["title"].startswith("Table 2"))
    cell = next(row["values"]["Mean (all)"] for row in table2["rows"]
                if row["method"] == "SN + ORPSM")
    assert printed.group(1) == f"{cell:.1f}"


def test_report_screenshot(tmp_path):
    if not any(shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome")):
        pytest.skip("needs Chromium (apt-get install chromium)")
    demo = _imupose("demo", "--frames", "2", "--out", str(tmp_path / "demo"), "--no-progress",
                    cwd=tmp_path)
    assert demo.returncode == 0, demo.stderr
    r = _run([sys.executable, str(REPO / "benchmarks" / "report_screenshot.py"),
              str(tmp_path / "demo" / "report.html"), "--out", str(tmp_path / "shot.png")],
             tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
