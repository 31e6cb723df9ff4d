"""No absolute or machine-specific path anywhere in the repository's text files.

A fresh clone on a machine laid out differently must work as it is: every file the
repository tracks (plus new, not yet committed ones that git does not ignore) is scanned
for home and work folders of a development machine (``/work/...``, ``/root/...``,
``/home/NAME/...``, ``/Users/NAME/...``, ``C:\\Users\\...``) and for data beside the
repository (``../shared/...``, ``shared/data/...``). Binary files (NUL bytes or not UTF-8)
are skipped.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# (what it is, pattern). The lookbehinds keep ordinary relative paths ("src/work/x") and
# URLs ("https://host/home/...") out.
_NOT_PATH = r"(?<![\w.~/:-])"
PATTERNS: tuple[tuple[str, re.Pattern], ...] = (
    ("absolute path of a development machine",
     re.compile(_NOT_PATH + r"/(?:work|root|home|Users|mnt|scratch|data|srv)/[\w.-]+")),
    ("Windows drive path",
     re.compile(r"(?<![A-Za-z0-9])[A-Za-z]:(?:\\{1,2}|/)(?:Users|Documents and Settings|"
                r"home|work|data|Projects|Program Files)\b", re.IGNORECASE)),
    ("data beside the repository", re.compile(r"(?:\.\./)+shared\b|\bshared/data\b")),
    ("home-relative path", re.compile(_NOT_PATH + r"~/(?:work|data|shared|projects)\b")),
)
SELF = Path(__file__).resolve().relative_to(REPO).as_posix()


def machine_paths(text: str) -> list[tuple[int, str, str]]:
    """``(line number, kind, match)`` of every machine-specific path in ``text``."""
    hits = []
    for n, line in enumerate(text.splitlines(), start=1):
        for kind, pattern in PATTERNS:
            hits += [(n, kind, m.group(0)) for m in pattern.finditer(line)]
    return hits


def repository_text_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                         cwd=REPO, capture_output=True, check=True).stdout
    files = []
    for name in out.decode().split("\0"):
        path = REPO / name
        if not name or name == SELF or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            continue
        files.append(path)
    return files


@pytest.mark.parametrize("text", [
    "x = '/work/shared/data/mocap/cmu'",
    "default=os.path.join(here, '../../shared/data/mocap/cmu')",
    "mocap_dir: /home/alice/cmu",
    "see /root/.cache/imupose",
    r"path = 'C:\\Users\\alice\\cmu'",
    "D:/Projects/imupose/data",
    "CMU motion from `shared/data/mocap/cmu`",
])
def test_scanner_flags_machine_paths(text):
    assert machine_paths(text), text


@pytest.mark.parametrize("text", [
    "#!/usr/bin/env bash",
    "data/mocap/cmu/002_01.bvh.xz and src/imupose/assets/mocap",
    "https://github.com/home/work/x and http://mocap.cs.cmu.edu/",
    "raise SystemExit(f'phase {name} failed:\\n{proc.stderr[-3000:]}')",
    "imupose train CONFIG --run-dir runs/work/x",
    "a shared full-3D global frame; shared/ data",
])
def test_scanner_accepts_ordinary_text(text):
    assert not machine_paths(text), machine_paths(text)


@pytest.mark.skipif(shutil.which("git") is None or not (REPO / ".git").exists(),
                    reason="needs a git checkout of the repository")
def test_no_machine_specific_path_in_the_repository():
    files = repository_text_files()
    assert len(files) > 50  # the scan saw the repository, not an empty listing
    found = [f"{p.relative_to(REPO)}:{n}: {kind}: {m}" for p in files
             for n, kind, m in machine_paths(p.read_text(encoding="utf-8"))]
    assert not found, "machine-specific paths:\n" + "\n".join(found)
