"""imupose's own rig file: one JSON document holding a list of cameras.

Layout::

    {"format": "imupose-rig", "version": 1,
     "cameras": [{"name": str, "image_size": [W, H], "K": 3x3, "dist": [k1 k2 p1 p2 k3],
                  "R": 3x3 world -> camera, "t": [tx ty tz] mm}, ...]}

Floats are written with Python's shortest round-trip repr, so load(save(rig)) is exact.
"""

from __future__ import annotations

import json
from os import PathLike

import numpy as np

from imupose.errors import InputFileError
from imupose.formats.calibration._checks import as_array, get, load_json, make_camera
from imupose.geometry.camera import Camera
from imupose.geometry.rig import Rig

RIG_FORMAT = "imupose-rig"
RIG_VERSION = 1


def save_rig(path: str | PathLike, cameras: Rig | list[Camera]) -> None:
    """Write a :class:`Rig` or a list of cameras to ``path`` (atomically,
    :mod:`imupose.io_safety`)."""
    from imupose.io_safety import write_text

    if isinstance(cameras, Rig):
        cameras = cameras.cameras()
    doc = {"format": RIG_FORMAT, "version": RIG_VERSION, "cameras": [c.to_dict() for c in cameras]}
    write_text(path, json.dumps(doc, indent=1) + "\n")


def load_rig(path: str | PathLike) -> list[Camera]:
    """Read a rig written by :func:`save_rig`."""
    doc = load_json(path)
    fmt = get(doc, "format", path, "format")
    if fmt != RIG_FORMAT:
        raise InputFileError(path, "format", repr(RIG_FORMAT), repr(fmt))
    version = get(doc, "version", path, "version")
    if version != RIG_VERSION:
        raise InputFileError(path, "version", str(RIG_VERSION), repr(version))
    entries = get(doc, "cameras", path, "cameras")
    if not isinstance(entries, list) or not entries:
        raise InputFileError(path, "cameras", "a non-empty list of cameras", entries)
    cameras = []
    for i, e in enumerate(entries):
        where = f"cameras[{i}]"
        size = as_array(get(e, "image_size", path, f"{where}.image_size"), (2,), path,
                        f"{where}.image_size", "pixels [width, height]")
        if np.any(size < 1) or np.any(size != np.round(size)):
            raise InputFileError(path, f"{where}.image_size", "positive integers [W, H]",
                                 size.tolist())
        name = get(e, "name", path, f"{where}.name")
        if not isinstance(name, str):
            raise InputFileError(path, f"{where}.name", "a string", repr(name))
        cameras.append(make_camera(
            path, where,
            K=as_array(get(e, "K", path, f"{where}.K"), (3, 3), path, f"{where}.K"),
            dist=as_array(get(e, "dist", path, f"{where}.dist"), (5,), path, f"{where}.dist",
                          "distortion k1 k2 p1 p2 k3"),
            R=as_array(get(e, "R", path, f"{where}.R"), (3, 3), path, f"{where}.R"),
            t=as_array(get(e, "t", path, f"{where}.t"), (3,), path, f"{where}.t", "mm"),
            image_size=(int(size[0]), int(size[1])), name=name,
        ))
    return cameras
