"""Shared checks of the calibration readers: every failure becomes one InputFileError.

Each reader names the file, the field (JSON key path, XML element/attribute or text
line) and what it expected, so ``imupose`` can print one actionable line.
"""

from __future__ import annotations

from os import PathLike

import numpy as np

from imupose import jsonio
from imupose.errors import ImuposeError, InputFileError
from imupose.geometry.camera import Camera


def read_text(path: str | PathLike) -> str:
    """The calibration file's text (missing/unreadable/oversized/non-UTF-8: one error)."""
    return jsonio.read_text(path, "calibration file")


def load_json(path: str | PathLike):
    """The calibration file parsed as JSON, nesting and size bounded (:mod:`imupose.jsonio`)."""
    return jsonio.parse_json(read_text(path), path)


def get(mapping, key, path, where: str):
    """``mapping[key]`` or an InputFileError naming ``where`` (the key path)."""
    if not isinstance(mapping, dict):
        parent = where.rsplit(".", 1)[0] if "." in where else "top level"
        raise InputFileError(path, parent, "an object", type(mapping).__name__)
    if key not in mapping:
        raise InputFileError(path, where, "this key to be present", "missing")
    return mapping[key]


def as_array(value, shape: tuple[int, ...], path, where: str, what: str = "numbers") -> np.ndarray:
    """``value`` as a finite float64 array of ``shape``; ``-1`` in ``shape`` = any length."""
    dims = ["N" if s == -1 else str(s) for s in shape]
    want = f"({dims[0]},)" if len(dims) == 1 else "(" + ", ".join(dims) + ")"
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputFileError(path, where, f"{want} {what}", repr(value)[:60]) from None
    if arr.ndim != len(shape) or any(s not in (-1, g) for s, g in zip(shape, arr.shape)):
        raise InputFileError(path, where, f"shape {want} {what}", f"shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputFileError(path, where, f"finite {what}", "NaN or infinity")
    return arr


def as_vector(value, n: int, path, where: str, what: str) -> np.ndarray:
    """``n`` finite numbers stored as ``(n,)``, ``(n, 1)`` or ``(1, n)``, as ``(n,)``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputFileError(path, where, f"{n} {what}", repr(value)[:60]) from None
    if arr.size != n or arr.ndim > 2 or (arr.ndim == 2 and 1 not in arr.shape):
        raise InputFileError(path, where, f"{n} {what} as ({n},) or ({n}, 1)",
                             f"shape {arr.shape}")
    return as_array(arr.reshape(n), (n,), path, where, what)


def parse_floats(text: str, count: int, path, where: str) -> np.ndarray:
    """Whitespace-separated numbers of one text line, exactly ``count`` of them."""
    parts = text.split()
    if len(parts) != count:
        raise InputFileError(path, where, f"{count} numbers", f"{len(parts)}: {text.strip()!r}")
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise InputFileError(path, where, f"{count} numbers", repr(text.strip())) from None
    if not np.all(np.isfinite(values)):
        raise InputFileError(path, where, f"{count} finite numbers", repr(text.strip()))
    return values


def make_camera(path, where: str, **kwargs) -> Camera:
    """Build a :class:`Camera`; its own checks (rotation R, positive focal) name ``where``."""
    try:
        return Camera(**kwargs)
    except ImuposeError as e:
        raise InputFileError(
            path, where, "a valid camera (orthonormal R with det +1, positive focal lengths)",
            str(e),
        ) from None
