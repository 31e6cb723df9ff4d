"""What the wheel says about itself: one version, the licence file, the type marker."""

from __future__ import annotations

from pathlib import Path

import pytest

import imupose

REPO = Path(__file__).resolve().parents[1]
tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))


def test_version_is_single_sourced_from_the_package():
    project = PYPROJECT["project"]
    assert "version" not in project and "version" in project["dynamic"]
    attr = PYPROJECT["tool"]["setuptools"]["dynamic"]["version"]["attr"]
    assert attr == "imupose.__version__"
    expand = pytest.importorskip("setuptools.config.expand")
    # exactly how setuptools computes the wheel's Version (statically, without importing)
    built = expand.read_attr(attr, package_dir={"": "src"}, root_dir=REPO)
    assert built == imupose.__version__
    assert all(p.isdigit() for p in imupose.__version__.split("."))


def test_cli_prints_the_version(capsys):
    from imupose.cli import main

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out == f"imupose {imupose.__version__}\n"


def test_licence_file_matches_the_metadata():
    project = PYPROJECT["project"]
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    text = (REPO / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 the imupose authors" in text
    assert "THE SOFTWARE IS PROVIDED \"AS IS\"" in text


def test_type_marker_ships_in_the_wheel():
    assert (REPO / "src" / "imupose" / "py.typed").is_file()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"]["imupose"]
