r"""Where the calibration commands get their images: image files, folders, videos.

A *source* is one camera's material:

* a folder: its images (``.png .jpg .jpeg .bmp .tif .tiff``), sorted by name (numbers in
  names sorted as numbers: ``img2`` before ``img10``); frame ``f`` is the ``f``-th image;
* a video file (anything else OpenCV decodes): frame ``f`` is decoded frame ``f``;
* a list of image files (the loose image arguments of one command line).

:func:`iter_frames` yields ``(frame_index, label, grey image)`` for the frames
``start, start + step, ...``, so a long video costs one decode pass and one board
detection per kept frame.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from imupose.errors import ImuposeError, InputFileError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def natural_key(name: str) -> list:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


@dataclass
class Source:
    """One camera's images: ``kind`` is ``"images"`` (``paths``) or ``"video"`` (``path``)."""

    name: str
    kind: str
    paths: list[Path]

    @property
    def path(self) -> Path:
        return self.paths[0]

    def num_frames(self) -> int:
        if self.kind == "images":
            return len(self.paths)
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise InputFileError(self.path, "contents", "a video OpenCV can decode",
                                     "unreadable")
            return int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)  # the header's count
        finally:
            cap.release()

    def image_size(self) -> tuple[int, int]:
        """``(W, H)`` of the first frame."""
        for _, _, grey in iter_frames(self, count=1):
            return grey.shape[1], grey.shape[0]
        raise InputFileError(self.path, "frames", "at least one readable image", "none")


def sources_from_args(inputs: list[str], names: list[str] | None = None) -> list[Source]:
    """One :class:`Source` per folder or video argument; loose image files form one source.

    Raises:
        InputFileError: a path that does not exist, or a folder without images.
    """
    sources: list[Source] = []
    loose: list[Path] = []
    for arg in inputs:
        p = Path(arg)
        if p.is_dir():
            files = sorted((f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS),
                           key=lambda f: natural_key(f.name))
            if not files:
                raise InputFileError(p, "folder", f"images ({', '.join(IMAGE_EXTENSIONS)})",
                                     "none")
            sources.append(Source(p.name, "images", files))
        elif p.is_file():
            if p.suffix.lower() in IMAGE_EXTENSIONS:
                loose.append(p)
            else:
                sources.append(Source(p.name.split(".")[0], "video", [p]))
        else:
            raise InputFileError(p, "file", "an existing image, folder or video", "no such path")
    if loose:
        stems = [f.stem for f in loose]
        prefix = os.path.commonprefix(stems).rstrip("_-. ") or "camera"
        sources.append(Source(prefix, "images", sorted(loose, key=lambda f: natural_key(f.name))))
    if names is not None:
        if len(names) != len(sources):
            raise ImuposeError(f"--names gives {len(names)} names for {len(sources)} cameras "
                               f"({', '.join(s.name for s in sources)})")
        for s, n in zip(sources, names):
            s.name = n
    return sources


def iter_frames(source: Source, start: int = 0, step: int = 1, count: int | None = None,
                indices: list[int] | None = None) -> Iterator[tuple[int, str, np.ndarray]]:
    """``(frame index, label, grey uint8 (H, W))`` for frames ``start, start+step, ...``
    (or exactly the frames ``indices``), at most ``count`` of them.

    A frame index past the end (or before 0) is skipped silently: offsets between videos
    leave some instants without a frame in some camera.
    """
    if step < 1:
        raise ImuposeError(f"frame step must be >= 1, got {step}")
    wanted = None if indices is None else {int(i) for i in indices if i >= 0}

    def keep(i: int) -> bool:
        if wanted is not None:
            return i in wanted
        return i >= start and (i - start) % step == 0

    n_out = 0
    if source.kind == "images":
        for i in range(len(source.paths)):
            if not keep(i):
                continue
            if count is not None and n_out >= count:
                return
            grey = cv2.imread(str(source.paths[i]), cv2.IMREAD_GRAYSCALE)
            if grey is None:
                raise InputFileError(source.paths[i], "contents", "an image OpenCV can read",
                                     "unreadable")
            n_out += 1
            yield i, source.paths[i].name, grey
        return
    cap = cv2.VideoCapture(str(source.path))
    if not cap.isOpened():
        raise InputFileError(source.path, "contents", "a video OpenCV can decode", "unreadable")
    try:
        i = 0
        last = None if wanted is None else max(wanted, default=-1)
        while (count is None or n_out < count) and (last is None or i <= last):
            if not keep(i):
                if not cap.grab():
                    return
                i += 1
                continue
            ok, frame = cap.read()
            if not ok:
                return
            n_out += 1
            yield i, f"{source.path.name}#{i}", cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            i += 1
    finally:
        cap.release()
