r"""Qualisys ``.qca.txt`` calibrations (XML), e.g. Pose2Sim's demo ``Calib.qca.txt``.

Per ``<camera serial=...>``: ``<fov_video left top right bottom>`` (inclusive pixel
bounds of the video image), ``<transform r11..r33 x y z>`` (camera orientation ``M``,
row-major, and position in mm) and ``<intrinsic>`` in sensor units (64 per pixel)::

    fx = focalLengthU / 64          cx = centerPointU / 64 - fov_video.left
    fy = focalLengthV / 64          cy = centerPointV / 64 - fov_video.top
    dist = (radialDistortion1, radialDistortion2, tangentalDistortion1,
            tangentalDistortion2, radialDistortion3)          (not scaled)
    R = diag(1, -1, -1) @ M          Qualisys camera axes -> OpenCV (x right, y down)
    t = -R @ (x, y, z)               mm
    image_size = (right - left + 1, bottom - top + 1)

A ``video_resolution="540p"``-style attribute (Miqus video cameras recorded below their
1080p calibration) scales sizes, focal lengths and centre by ``res / 1080``, as Pose2Sim
does.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from os import PathLike

import numpy as np

from imupose.errors import InputFileError
from imupose.formats.calibration._checks import make_camera, read_text
from imupose.geometry.camera import Camera

_SENSOR_UNITS_PER_PIXEL = 64.0
_QUALISYS_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


def _attr(elem, name: str, path, where: str) -> float:
    raw = elem.get(name)
    if raw is None:
        raise InputFileError(path, f"{where} attribute {name!r}", "a number", "missing")
    try:
        value = float(raw)
    except ValueError:
        raise InputFileError(path, f"{where} attribute {name!r}", "a number", repr(raw)) from None
    if not np.isfinite(value):
        raise InputFileError(path, f"{where} attribute {name!r}", "a finite number", raw)
    return value


def _child(camera, tag: str, path, where: str):
    elem = camera.find(tag)
    if elem is None:
        raise InputFileError(path, f"{where}/<{tag}>", "this element", "missing")
    return elem


def _resolution_scale(camera, path, where: str) -> float:
    raw = (camera.get("video_resolution") or "").strip()
    if raw in ("", "N/A"):
        return 1.0
    m = re.fullmatch(r"(\d+)p", raw)
    if not m or int(m.group(1)) == 0:
        raise InputFileError(path, f"{where} attribute 'video_resolution'",
                             "'<rows>p' such as '1080p' or '540p'", repr(raw))
    return int(m.group(1)) / 1080.0


def read_qualisys_qca(path: str | PathLike, active_only: bool = True) -> list[Camera]:
    """Cameras of a Qualisys ``.qca.txt``, in file order, named by their ``serial``.

    Args:
        active_only: skip cameras whose ``active`` attribute is ``"0"``.
    """
    text = read_text(path)
    try:
        root = ET.fromstring(text.encode("utf-8"))
    except ET.ParseError as e:
        line, col = e.position
        raise InputFileError(path, f"line {line} column {col}", "well-formed XML",
                             str(e).split(":")[0]) from None
    if root.tag != "calibration":
        raise InputFileError(path, "root element", "<calibration>", f"<{root.tag}>")
    elems = root.findall("cameras/camera")
    if not elems:
        raise InputFileError(path, "<calibration>/<cameras>", "at least one <camera>", "none")
    cameras = []
    for i, cam in enumerate(elems):
        serial = cam.get("serial") or f"camera{i + 1}"
        where = f"<camera serial={serial!r}> (camera {i + 1})"
        if active_only and cam.get("active", "1").strip() == "0":
            continue
        scale = _resolution_scale(cam, path, where)
        fov = _child(cam, "fov_video", path, where)
        left, top, right, bottom = (
            _attr(fov, k, path, f"{where}/<fov_video>") for k in ("left", "top", "right", "bottom")
        )
        width, height = right - left + 1, bottom - top + 1
        if width < 1 or height < 1:
            raise InputFileError(path, f"{where}/<fov_video>", "right >= left and bottom >= top",
                                 (left, top, right, bottom))
        tr = _child(cam, "transform", path, where)
        w_tr = f"{where}/<transform>"
        M = np.array([[_attr(tr, f"r{r}{c}", path, w_tr) for c in (1, 2, 3)] for r in (1, 2, 3)])
        position = np.array([_attr(tr, k, path, w_tr) for k in ("x", "y", "z")])
        intr = _child(cam, "intrinsic", path, where)
        w_in = f"{where}/<intrinsic>"
        a = {k: _attr(intr, k, path, w_in) for k in (
            "focalLengthU", "focalLengthV", "centerPointU", "centerPointV",
            "radialDistortion1", "radialDistortion2", "radialDistortion3",
            "tangentalDistortion1", "tangentalDistortion2")}
        fx = a["focalLengthU"] / _SENSOR_UNITS_PER_PIXEL * scale
        fy = a["focalLengthV"] / _SENSOR_UNITS_PER_PIXEL * scale
        cx = (a["centerPointU"] / _SENSOR_UNITS_PER_PIXEL - left) * scale
        cy = (a["centerPointV"] / _SENSOR_UNITS_PER_PIXEL - top) * scale
        R = _QUALISYS_TO_OPENCV @ M
        cameras.append(make_camera(
            path, w_tr,
            K=np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]),
            dist=np.array([a["radialDistortion1"], a["radialDistortion2"],
                           a["tangentalDistortion1"], a["tangentalDistortion2"],
                           a["radialDistortion3"]]),
            R=R, t=-R @ position,
            image_size=(round(width * scale), round(height * scale)), name=serial,
        ))
    if not cameras:
        raise InputFileError(path, "<cameras>", "at least one active camera", "none active")
    return cameras
