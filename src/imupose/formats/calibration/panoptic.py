r"""CMU Panoptic Studio ``calibration_<sequence>.json``.

Layout::

    {"calibDataSource": ..., "cameras": [
        {"name": "00_03", "type": "hd" | "vga" | "kinect-color" | ..., "resolution": [W, H],
         "panel": ..., "node": ..., "K": 3x3, "distCoef": [k1 k2 p1 p2 k3],
         "R": 3x3, "t": 3x1 (centimetres)}, ...]}

``x_cam = R x_world + t`` with the world in centimetres, so ``t`` is multiplied by 10 to
give imupose's millimetres (world points read from Panoptic must be scaled the same way).
"""

from __future__ import annotations

from os import PathLike

import numpy as np

from imupose.errors import InputFileError
from imupose.formats.calibration._checks import as_array, as_vector, get, load_json, make_camera
from imupose.geometry.camera import Camera

CM_TO_MM = 10.0


def _type_matches(cam_type: str, wanted: tuple[str, ...]) -> bool:
    # "kinect" selects "kinect-color" and "kinect-depth" alike.
    return any(cam_type == w or cam_type.startswith(w + "-") for w in wanted)


def read_panoptic_json(
    path: str | PathLike,
    camera_types: str | tuple[str, ...] | None = None,
    names: list[str] | None = None,
) -> list[Camera]:
    """Panoptic cameras in file order, optionally only of ``camera_types`` / ``names``.

    Args:
        camera_types: e.g. ``"hd"``, ``("hd", "vga")`` or ``"kinect"``; ``None`` = all.
        names: camera names (``"00_03"``) to keep, in that order.
    """
    data = load_json(path)
    entries = get(data, "cameras", path, "cameras")
    if not isinstance(entries, list) or not entries:
        raise InputFileError(path, "cameras", "a non-empty list of camera objects", entries)
    wanted = (camera_types,) if isinstance(camera_types, str) else camera_types
    cameras = {}
    for i, e in enumerate(entries):
        where = f"cameras[{i}]"
        name = str(get(e, "name", path, f"{where}.name"))
        cam_type = get(e, "type", path, f"{where}.type")
        if not isinstance(cam_type, str):
            raise InputFileError(path, f"{where}.type", "a string such as 'hd'", cam_type)
        if wanted is not None and not _type_matches(cam_type, tuple(wanted)):
            continue
        if names is not None and name not in names:
            continue
        res = as_array(get(e, "resolution", path, f"{where}.resolution"), (2,), path,
                       f"{where}.resolution", "pixels [width, height]")
        if np.any(res < 1) or np.any(res != np.round(res)):
            raise InputFileError(path, f"{where}.resolution", "positive integer [width, height]",
                                 res.tolist())
        K = as_array(get(e, "K", path, f"{where}.K"), (3, 3), path, f"{where}.K")
        raw = get(e, "distCoef", path, f"{where}.distCoef")
        n_dist = 4 if np.size(np.asarray(raw, dtype=object)) == 4 else 5
        dist = as_vector(raw, n_dist, path, f"{where}.distCoef", "distortion coefficients "
                         "k1 k2 p1 p2 k3")
        R = as_array(get(e, "R", path, f"{where}.R"), (3, 3), path, f"{where}.R")
        t = as_vector(get(e, "t", path, f"{where}.t"), 3, path, f"{where}.t",
                      "translation components (cm)")
        cameras[name] = make_camera(
            path, where, K=K, dist=dist, R=R, t=t * CM_TO_MM,
            image_size=(int(res[0]), int(res[1])), name=name,
        )
    if names is not None:
        missing = [n for n in names if n not in cameras]
        if missing:
            raise InputFileError(path, "cameras", f"cameras named {missing}", "not found")
        return [cameras[n] for n in names]
    if not cameras:
        raise InputFileError(path, "cameras", f"at least one camera of type {wanted}", "none")
    return list(cameras.values())
