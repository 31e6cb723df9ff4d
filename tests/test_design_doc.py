"""docs/design.md stays true to the code it describes: the bundle's keys, the drop-reason
codes, the estimate keys and the import-linter layers."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOC = (REPO / "docs" / "design.md").read_text(encoding="utf-8")


def _section(title: str) -> str:
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", DOC, flags=re.S | re.M)
    assert match, f"docs/design.md has no section {title!r}"
    return match.group(1)


def _table_keys(text: str) -> list[str]:
    """First-column code spans of the section's table rows (``a``, ``b`` rows give both)."""
    keys = []
    for line in text.splitlines():
        if line.startswith("| `"):
            keys += re.findall(r"`([^`]+)`", line.split("|")[1])
    return keys


def test_bundle_section_lists_every_key_and_which_are_required():
    from imupose.formats.bundle import OPTIONAL_KEYS, REQUIRED_KEYS

    text = _section("The bundle")
    assert sorted(_table_keys(text)) == sorted(REQUIRED_KEYS + OPTIONAL_KEYS)
    for line in text.splitlines():
        if line.startswith("| `"):
            keys = re.findall(r"`([^`]+)`", line.split("|")[1])
            required = line.split("|")[3].strip() == "yes"
            assert all((k in REQUIRED_KEYS) == required for k in keys), line


def test_drop_reason_codes_match_the_module():
    from imupose.dropped import DROP_REASONS

    rows = re.findall(r"^\| (\d+) \| ([a-z ]+) \|", _section("Drop reasons"), flags=re.M)
    assert [(int(c), n.strip()) for c, n in rows] == list(enumerate(DROP_REASONS))


def test_estimate_section_names_the_keys_estimate_returns():
    import numpy as np

    from imupose.pipelines.estimate import estimate
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.synthetic.camera_rigs import h36m_cameras
    from imupose.synthetic.toy import clean_bundle, toy_poses

    keys = set(_table_keys(_section("The estimate file")))
    bundle = clean_bundle(TOTALCAPTURE16, toy_poses(TOTALCAPTURE16, 2), h36m_cameras("S9"),
                          (32, 32), 1.5)
    out = estimate(bundle, "triangulate")
    assert set(out) <= keys, set(out) - keys
    assert out["poses_3d"].dtype == np.float64 and out["drop_reason"].dtype == np.int8


def test_architecture_names_every_layer_of_the_contracts():
    tomllib = pytest.importorskip("tomllib")
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in config["contracts"] if c["type"] == "layers")["layers"]
    text = _section("Architecture")
    named = set(re.findall(r"`(imupose(?:\.\w+)?)`", text))
    for layer in layers:
        for module in layer.split(":"):
            assert module.strip() in named, f"{module.strip()} missing from the Architecture"


def test_every_reference_to_the_design_is_this_repositorys():
    """The conventions are cited as docs/design.md (in the clone), never as a DESIGN.md
    that a user's clone does not have."""
    cited = []
    for folder in ("src", "tests", "benchmarks", "scripts", "docs", "configs"):
        for path in (REPO / folder).rglob("*"):
            if path.suffix in (".py", ".md", ".yaml", ".txt") and path.is_file():
                text = path.read_text(encoding="utf-8", errors="replace")
                cited += [f"{path.relative_to(REPO)}:{i + 1}"
                          for i, line in enumerate(text.splitlines()) if "DESIGN.md" in line
                          and path.name != "test_design_doc.py"]
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert "DESIGN.md" not in readme and not cited, cited
    assert (REPO / "docs" / "design.md").is_file()
