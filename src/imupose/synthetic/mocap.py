"""Where CMU motion clips are read from: one rule for every consumer.

:func:`resolve_mocap_dir` is the only place that decides which folder of BVH clips is
read -- by training configs (``data.synthetic.mocap_dir``), ``imupose synth --mocap-dir``,
:class:`imupose.synthetic.scene.SceneConfig`, the scripts and the benchmarks:

1. the explicit option or config key (a folder; relative to the working directory);
2. else the environment variable ``IMUPOSE_MOCAP_DIR``, if set and not empty;
3. else the shipped copy: ``data/mocap/cmu`` of the repository, next to the package in a
   clone or an editable install (all 34 clips of :mod:`imupose.synthetic.splits`, ``.bvh.xz``;
   its README gives provenance and the CMU terms).

A folder holds ``SSS_TT.bvh`` files, or their ``.bvh.xz`` / ``.bvh.gz`` forms, which
:func:`imupose.formats.bvh.read_bvh` reads directly. The package itself holds only the demo's
four test clips (:func:`package_demo_dir`, two of them truncated); the demo names that
folder explicitly, so its numbers do not depend on where it runs.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from imupose.errors import ImuposeError

ENV_VAR = "IMUPOSE_MOCAP_DIR"
CLIP_SUFFIXES: tuple[str, ...] = (".bvh", ".bvh.xz", ".bvh.gz")
# The shipped copy, relative to the repository root (src/imupose/synthetic/mocap.py -> parents[3]).
SHIPPED_RELATIVE = Path("data") / "mocap" / "cmu"
_MARKER = "SHA256SUMS"  # present in the shipped copy: tells it from an unrelated data/ folder


def shipped_mocap_dir() -> Path | None:
    """The repository's ``data/mocap/cmu`` beside the package, or None (e.g. a wheel install)."""
    root = Path(__file__).resolve().parents[3] / SHIPPED_RELATIVE
    return root if (root / _MARKER).is_file() else None


def package_demo_dir() -> Path:
    """The demo's clips inside the package (``imupose/assets/mocap``, 4 test clips)."""
    return Path(str(resources.files("imupose") / "assets" / "mocap"))


def resolve_mocap_dir(explicit: str | os.PathLike | None = None) -> Path:
    """The folder of BVH clips to read: ``explicit``, else ``$IMUPOSE_MOCAP_DIR``, else the
    shipped copy (module docstring). Raises ImuposeError naming the source that failed."""
    if explicit is not None and str(explicit) != "":
        path, source = Path(explicit), "given as mocap_dir / --mocap-dir"
    elif os.environ.get(ENV_VAR):
        path, source = Path(os.environ[ENV_VAR]), f"from ${ENV_VAR}"
    else:
        shipped = shipped_mocap_dir()
        if shipped is None:
            raise ImuposeError(
                "no folder of CMU clips: pass mocap_dir / --mocap-dir or set "
                f"${ENV_VAR} to a folder of SSS_TT.bvh[.xz] files (a clone of the "
                f"repository ships them in {SHIPPED_RELATIVE.as_posix()}; this install has "
                f"only the demo's clips, {package_demo_dir()})")
        return shipped
    if not path.is_dir():
        raise ImuposeError(f"mocap folder {path} ({source}): not a directory")
    return path


def is_clip_file(name: str | os.PathLike) -> bool:
    """Whether ``name`` ends like a BVH clip file (``.bvh``, ``.bvh.xz``, ``.bvh.gz``)."""
    return str(name).lower().endswith(CLIP_SUFFIXES)


def clip_name(clip: str | os.PathLike) -> str:
    """``"002_03"`` for ``"002_03"``, ``"x/002_03.bvh"`` or ``"x/002_03.bvh.xz"``."""
    name = Path(clip).name
    for suffix in sorted(CLIP_SUFFIXES, key=len, reverse=True):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return str(clip)


def clip_file(clip: str | os.PathLike, mocap_dir: str | os.PathLike | None = None) -> Path:
    """The file of ``clip``: a clip id (``"002_03"``) looked up in the resolved folder, or a
    path to a clip file used as it is."""
    if is_clip_file(clip):
        path = Path(clip)
        if not path.is_file():
            raise ImuposeError(f"clip file {path} does not exist")
        return path
    directory = resolve_mocap_dir(mocap_dir)
    for suffix in CLIP_SUFFIXES:
        path = directory / f"{clip}{suffix}"
        if path.is_file():
            return path
    present = sorted(clip_files(directory))
    shown = ", ".join(present[:8]) + (" ..." if len(present) > 8 else "")
    raise ImuposeError(f"clip {clip!r}: no {clip}.bvh[.xz|.gz] in {directory} "
                       f"(it holds {len(present)} clips: {shown or 'none'})")


def clip_files(mocap_dir: str | os.PathLike | None = None) -> dict[str, Path]:
    """Every clip of the resolved folder, ``{clip id: file}`` sorted by id (a clip present
    in several forms is read from the first of :data:`CLIP_SUFFIXES`)."""
    directory = resolve_mocap_dir(mocap_dir)
    found: dict[str, Path] = {}
    for suffix in reversed(CLIP_SUFFIXES):
        for path in directory.glob(f"*{suffix}"):
            if path.is_file() and clip_name(path) + suffix == path.name:
                found[clip_name(path)] = path
    return dict(sorted(found.items()))
