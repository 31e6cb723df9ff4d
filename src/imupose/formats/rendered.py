r"""Where videos came from: the manifest that ``imupose synth --session`` leaves beside its
renders.

A network trained only on synthetic renders is out of its domain on real footage, and the
video pipeline warns about it; on imupose's own renders it is in its domain, and the warning
would be false. Nothing in an mp4 says who made it, so the session writer declares it::

    DIR/videos/rendered.json   {"format": "imupose-rendered-videos", "version": 1,
                                "renderer": "imupose.synthetic.render",
                                "videos": ["ring00.mp4", ...]}

:func:`rendered_videos` says which of the given video paths such a manifest (in the video's
own folder) names. A manifest that is absent, unreadable or of another format names none:
real footage keeps its warning (the manifest can only lift it, for files it names).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

RENDERED_MANIFEST = "rendered.json"
RENDERED_FORMAT = "imupose-rendered-videos"


def write_rendered_manifest(folder: str | os.PathLike, videos: list[str | os.PathLike],
                            renderer: str = "imupose.synthetic.render") -> Path:
    """Write ``folder/rendered.json`` naming ``videos`` (file names in ``folder``),
    atomically (:mod:`imupose.io_safety`)."""
    from imupose.io_safety import write_text

    doc = {"format": RENDERED_FORMAT, "version": 1, "renderer": renderer,
           "videos": sorted(Path(v).name for v in videos)}
    return write_text(Path(folder) / RENDERED_MANIFEST, json.dumps(doc, indent=1) + "\n")


def rendered_videos(videos: list[str | os.PathLike]) -> list[bool]:
    """Per path of ``videos``: does a manifest in its folder name it (module doc)?"""
    named: dict[Path, set[str]] = {}
    out = []
    for v in videos:
        path = Path(v)
        folder = path.parent
        if folder not in named:
            named[folder] = _names(folder / RENDERED_MANIFEST)
        out.append(path.name in named[folder])
    return out


def _names(manifest: Path) -> set[str]:
    try:
        with open(manifest, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError):
        return set()
    if not isinstance(doc, dict) or doc.get("format") != RENDERED_FORMAT \
            or doc.get("version") != 1 or not isinstance(doc.get("videos"), list):
        return set()
    return {v for v in doc["videos"] if isinstance(v, str)}
