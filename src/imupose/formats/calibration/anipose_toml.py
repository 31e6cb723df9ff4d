r"""The ``calibration.toml`` layout shared by anipose (aniposelib), Pose2Sim and FreeMoCap.

One table per camera, then an optional ``[metadata]`` table::

    [cam_01]
    name = "cam01"
    size = [1088, 1920]                          # width, height (pixels)
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]           # Pose2Sim writes 4 (no k3)
    rotation = [rx, ry, rz]                      # Rodrigues vector, world -> camera
    translation = [tx, ty, tz]                   # world -> camera: x_cam = R x + t
    fisheye = false

    [metadata]
    units = "m"                                  # imupose's own key (others ignore it)

What differs between the tools is the unit of ``translation``: Pose2Sim writes and reads
**metres**; aniposelib and FreeMoCap write the unit of the board's square length (usually
millimetres, the camera 0 often at the origin). imupose works in millimetres, so the reader
takes ``units="m" | "mm" | "auto"``. ``auto`` uses ``[metadata] units`` when present, else
the rig's size: if every camera centre lies within 50 units of the origin the file is in
metres (no real rig in millimetres has all its cameras within 5 cm of the world origin).
The assumed unit is kept in ``Camera.extra["toml_units"]``.

Tables named ``metadata``, ``capture_volume``, ``charuco`` and ``checkerboard`` (FreeMoCap)
and non-table values are not cameras; every other table must be one. Cameras are returned in
file order. The writer zero-pads the table names (``cam_01``, ...) so that aniposelib,
which sorts the names as strings, reads them in the same order.
"""

from __future__ import annotations

import json
import math
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from imupose.errors import InputFileError
from imupose.formats.calibration._checks import as_array, make_camera, read_text
from imupose.geometry.camera import Camera
from imupose.io_safety import write_text

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10 installs tomli (pyproject)
    import tomli as tomllib

NOT_CAMERAS = ("metadata", "capture_volume", "charuco", "checkerboard")
UNITS = {"m": 1000.0, "mm": 1.0}
_METRES_IF_CENTRES_WITHIN = 50.0


def parse_calib_toml(path: str | PathLike) -> dict:
    """The TOML document of ``path`` as a dict, or one InputFileError with line and column."""
    text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputFileError(path, "TOML syntax", "valid TOML", str(e)) from None


def looks_like_calib_toml(text: str) -> bool:
    """True if ``text`` parses as TOML with at least one table holding a ``matrix``."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return False
    return any(isinstance(v, dict) and "matrix" in v for v in doc.values())


def _camera_tables(doc: dict, path) -> list[tuple[str, dict]]:
    tables = [(k, v) for k, v in doc.items() if k not in NOT_CAMERAS and isinstance(v, dict)]
    if not tables:
        raise InputFileError(path, "top level", "at least one camera table such as [cam_1]",
                             f"tables {sorted(doc)[:6]}")
    return tables


def _field(table: dict, key: str, path, where: str):
    if key not in table:
        raise InputFileError(path, f"[{where}].{key}", "this key to be present", "missing")
    return table[key]


def _distortion(value, path, where: str) -> np.ndarray:
    d = as_array(value, (-1,), path, where, "distortion coefficients")
    if d.size in (4, 5):
        return np.concatenate((d, np.zeros(5 - d.size)))
    if d.size in (8, 12, 14) and not np.any(d[5:]):  # OpenCV's longer models, unused terms
        return d[:5]
    raise InputFileError(path, where, "4 (k1 k2 p1 p2) or 5 (k1 k2 p1 p2 k3) coefficients",
                         f"{d.size} values")


def _raw_camera(table: dict, path, key: str) -> dict:
    """One camera table -> K, dist, R, t (file units), size, name."""
    if table.get("fisheye", False) is True:
        raise InputFileError(path, f"[{key}].fisheye", "false (imupose's camera model is the "
                             "OpenCV pinhole with k1 k2 p1 p2 k3)", "true")
    name = table.get("name", key)
    if not isinstance(name, str | int):
        raise InputFileError(path, f"[{key}].name", "a string", repr(name)[:40])
    size = as_array(_field(table, "size", path, key), (2,), path, f"[{key}].size",
                    "pixels [width, height]")
    if np.any(size < 1) or np.any(size != np.round(size)):
        raise InputFileError(path, f"[{key}].size", "positive whole numbers [width, height]",
                             size.tolist())
    K = as_array(_field(table, "matrix", path, key), (3, 3), path, f"[{key}].matrix")
    rotation = _field(table, "rotation", path, key)
    if np.ndim(rotation) != 1:
        raise InputFileError(path, f"[{key}].rotation", "one Rodrigues vector [rx, ry, rz] "
                             "(moving cameras are not supported)", f"shape {np.shape(rotation)}")
    rvec = as_array(rotation, (3,), path, f"[{key}].rotation", "Rodrigues vector")
    t = as_array(_field(table, "translation", path, key), (3,), path, f"[{key}].translation")
    dist = _distortion(_field(table, "distortions", path, key), path, f"[{key}].distortions")
    return {"K": K, "dist": dist, "R": cv2.Rodrigues(rvec)[0], "t": t,
            "image_size": (int(size[0]), int(size[1])), "name": str(name)}


def _file_units(doc: dict, raws: list[dict], path, units: str) -> str:
    if units not in ("auto", *UNITS):
        raise InputFileError(path, "units option", "'m', 'mm' or 'auto'", repr(units))
    meta = doc.get("metadata")
    declared = meta.get("units") if isinstance(meta, dict) else None
    if declared is not None and declared not in UNITS:
        raise InputFileError(path, "[metadata].units", "'m' or 'mm'", repr(declared))
    if units != "auto":
        return units
    if declared is not None:
        return declared
    centres = [np.linalg.norm(r["R"].T @ r["t"]) for r in raws]
    return "m" if max(centres) < _METRES_IF_CENTRES_WITHIN else "mm"


def read_calib_toml(path: str | PathLike, units: str = "auto") -> list[Camera]:
    """Cameras of an anipose / Pose2Sim / FreeMoCap ``calibration.toml`` (mm, file order).

    Args:
        units: unit of ``translation`` in the file: ``"m"`` (Pose2Sim), ``"mm"`` (anipose
            and FreeMoCap with a board measured in mm) or ``"auto"`` (module docstring).
    Raises:
        InputFileError: bad TOML, a missing or malformed field (named ``[table].key``), a
            fisheye camera or a rotation that is not one Rodrigues vector.
    """
    doc = parse_calib_toml(path)
    raws = [_raw_camera(table, path, key) for key, table in _camera_tables(doc, path)]
    file_units = _file_units(doc, raws, path, units)
    scale = UNITS[file_units]
    cameras = []
    for (key, _), raw in zip(_camera_tables(doc, path), raws):
        cam = make_camera(path, f"[{key}]", K=raw["K"], dist=raw["dist"], R=raw["R"],
                          t=raw["t"] * scale, image_size=raw["image_size"], name=raw["name"])
        cam.extra["toml_units"] = file_units
        cameras.append(cam)
    return cameras


# --------------------------------------------------------------------------- writer


def _toml_float(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write non-finite value {x} to a calibration TOML")
    return repr(x)  # shortest round-trip repr: '1e-06', '1681.2', valid TOML floats


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return _toml_float(v)
    if isinstance(v, str):
        # JSON's escapes are TOML's basic-string escapes; TOML also wants DEL escaped.
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list | tuple | np.ndarray):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def calib_toml_text(cameras: list[Camera], units: str = "m",
                    metadata: dict | None = None) -> str:
    """The TOML text :func:`write_calib_toml` writes (translation in ``units``)."""
    if units not in UNITS:
        raise ValueError(f"units: expected 'm' or 'mm', got {units!r}")
    width = max(2, len(str(len(cameras))))
    lines: list[str] = []
    for i, cam in enumerate(cameras, start=1):
        rvec = cv2.Rodrigues(np.asarray(cam.R, dtype=np.float64))[0].reshape(3)
        lines += [
            f"[cam_{i:0{width}d}]",
            f"name = {_toml_value(cam.name or f'cam_{i:0{width}d}')}",
            f"size = {_toml_value([int(cam.image_size[0]), int(cam.image_size[1])])}",
            f"matrix = {_toml_value(np.asarray(cam.K, dtype=float).tolist())}",
            f"distortions = {_toml_value(np.asarray(cam.dist, dtype=float).tolist())}",
            f"rotation = {_toml_value(rvec.tolist())}",
            f"translation = {_toml_value((np.asarray(cam.t) / UNITS[units]).tolist())}",
            "fisheye = false",
            "",
        ]
    meta = {"units": units, "written_by": "imupose", **(metadata or {})}
    lines.append("[metadata]")
    for key, value in meta.items():
        if not key.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"metadata key {key!r}: expected letters, digits, _ or -")
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def write_calib_toml(path: str | PathLike, cameras: list[Camera], units: str = "m",
                     metadata: dict | None = None) -> Path:
    """Write ``cameras`` as a ``calibration.toml`` (atomically: temporary file + rename).

    Args:
        units: unit of ``translation``: ``"m"`` (default; what Pose2Sim expects, and
            aniposelib does not care) or ``"mm"``. Recorded as ``[metadata] units``.
        metadata: extra ``[metadata]`` entries (numbers, strings, booleans, lists).
    """
    return write_text(path, calib_toml_text(cameras, units, metadata))
