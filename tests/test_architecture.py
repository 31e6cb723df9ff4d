"""The layers of docs/design.md ("Architecture") hold: import-linter's contracts in pyproject.

``lint-imports`` reads the same contracts from ``[tool.importlinter]``; this test runs them
on the source tree of this checkout, so a new import that climbs a layer fails CI.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("importlinter")


def test_import_contracts_are_kept():
    # A subprocess: grimp must see src/ of this checkout, whatever imupose is installed.
    code = ("import sys; from importlinter.cli import lint_imports; "
            "sys.exit(lint_imports(config_filename='pyproject.toml', no_cache=True, "
            "no_logo=True))")
    env_path = str(ROOT / "src")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"},
                         timeout=300)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


def test_contracts_name_every_top_level_package():
    """Every package and top-level module of imupose sits on a layer (none escapes it)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in config["contracts"] if c["type"] == "layers")["layers"]
    named = {m.strip().removeprefix("imupose.") for layer in layers
             for m in layer.replace("|", ":").split(":")}
    pkg = ROOT / "src" / "imupose"
    present = {p.stem for p in pkg.glob("*.py") if p.stem != "__init__"}
    present |= {p.name for p in pkg.iterdir() if (p / "__init__.py").is_file()}
    assert present - named == set(), f"modules on no layer: {sorted(present - named)}"
