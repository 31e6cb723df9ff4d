r"""Total Capture ``calibration.cal`` (plain text, one block of 7 lines per camera).

Layout (the dataset's file, as its MATLAB/Python toolboxes read it)::

    num_cameras distortion_order           header
    min_row max_row min_col max_col        per camera: image bounds (pixels, inclusive)
    fx fy cx cy                            intrinsics (pixels)
    k1 [k2 [k3]]                           distortion_order radial coefficients
    r11 r12 r13                            world -> camera rotation, row by row
    r21 r22 r23
    r31 r32 r33
    tx ty tz                               translation in METRES, x_cam = R x_world + t

Image size = ``(max_col - min_col + 1, max_row - min_row + 1)``; ``t`` becomes mm.
Blank lines are skipped; errors quote the 1-based line number of the file.
"""

from __future__ import annotations

from os import PathLike

import numpy as np

from imupose.errors import InputFileError
from imupose.formats.calibration._checks import make_camera, parse_floats, read_text
from imupose.geometry.camera import Camera

_LINES_PER_CAMERA = 7


def read_totalcapture_cal(path: str | PathLike) -> list[Camera]:
    """All cameras of a Total Capture ``calibration.cal``, named ``cam1`` ... ``camN``."""
    lines = [(i + 1, ln) for i, ln in enumerate(read_text(path).splitlines()) if ln.strip()]
    if not lines:
        raise InputFileError(path, "line 1", "header 'num_cameras distortion_order'", "empty")
    lineno, header = lines[0]
    parts = header.split()
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise InputFileError(path, f"line {lineno}", "header 'num_cameras distortion_order' "
                             "(two non-negative integers)", repr(header.strip()))
    n_cams, order = int(parts[0]), int(parts[1])
    if n_cams < 1:
        raise InputFileError(path, f"line {lineno}", "at least one camera", n_cams)
    if not 1 <= order <= 3:
        raise InputFileError(path, f"line {lineno}", "distortion order 1, 2 or 3", order)
    body = lines[1:]
    want = n_cams * _LINES_PER_CAMERA
    if len(body) < want:
        last = body[-1][0] if body else lineno
        raise InputFileError(
            path, f"after line {last}",
            f"{want} lines for {n_cams} cameras ({_LINES_PER_CAMERA} each)", f"{len(body)}",
        )
    if len(body) > want:
        raise InputFileError(path, f"line {body[want][0]}",
                             f"end of file after {n_cams} cameras", repr(body[want][1].strip()))

    cameras = []
    for c in range(n_cams):
        block = body[c * _LINES_PER_CAMERA : (c + 1) * _LINES_PER_CAMERA]

        def row(k, count, what, block=block):
            no, text = block[k]
            return parse_floats(text, count, path, f"line {no} ({what})")

        bounds = row(0, 4, "bounds min_row max_row min_col max_col")
        if np.any(bounds != np.round(bounds)):
            raise InputFileError(path, f"line {block[0][0]}", "integer pixel bounds", bounds)
        min_row, max_row, min_col, max_col = bounds.astype(int)
        width, height = max_col - min_col + 1, max_row - min_row + 1
        if width < 1 or height < 1:
            raise InputFileError(path, f"line {block[0][0]}",
                                 "max_row >= min_row and max_col >= min_col", bounds)
        fx, fy, cx, cy = row(1, 4, "fx fy cx cy")
        radial = row(2, order, f"{order} radial distortion coefficient(s)")
        R = np.stack([row(3 + i, 3, f"rotation row {i + 1}") for i in range(3)])
        t_m = row(6, 3, "translation tx ty tz in metres")
        k = np.zeros(3)
        k[:order] = radial
        cameras.append(make_camera(
            path, f"camera {c + 1} (lines {block[0][0]}-{block[-1][0]})",
            K=np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]),
            dist=np.array([k[0], k[1], 0.0, 0.0, k[2]]),
            R=R, t=t_m * 1000.0, image_size=(width, height), name=f"cam{c + 1}",
        ))
    return cameras


def write_totalcapture_cal(path: str | PathLike, cameras: list[Camera]) -> None:
    """Write ``cameras`` in the ``calibration.cal`` layout (distortion order 1: ``k1``).

    Only ``k1`` survives (the format has no tangential terms); used to build fixtures.
    """
    out = [f"{len(cameras)} 1"]
    for cam in cameras:
        W, H = cam.image_size
        K = cam.K
        out.append(f"0 {H - 1} 0 {W - 1}")
        out.append(" ".join(repr(float(x)) for x in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])))
        out.append(repr(float(cam.dist[0])))
        out.extend(" ".join(repr(float(x)) for x in r) for r in cam.R)
        out.append(" ".join(repr(float(x) / 1000.0) for x in cam.t))
    from imupose.io_safety import write_text

    write_text(path, "\n".join(out) + "\n")
