r"""What the TotalCapture-Toolbox and the H36M-Toolbox pickles have in common.

Both write a list of per-image dicts (``totalcapture_{train,validation}.pkl``,
``h36m_{train,validation}.pkl``) with ``image`` (a path relative to the ``images`` folder),
``subject``, ``action``, ``subaction``, ``camera_id`` (0-based), ``image_id``, ``center``,
``scale`` (box / 200 px), ``joints_2d``, ``joints_vis`` and a ``camera`` dict in the
Human3.6M form::

    camera = {R (3, 3), T (3, 1) camera centre in mm, fx, fy, cx, cy, k (3, 1), p (2, 1)}
    x_cam = R (x_world - T)          ->   imupose: R, t = -R T

Images are read from the ``images`` folder or from a zip whose members are
``images/<image>`` (the paper code's ``images.zip@/images/<image>``; members without the
``images/`` prefix are accepted too).
"""

from __future__ import annotations

import contextlib
import io
import pickle
from collections import defaultdict
from pathlib import Path

import numpy as np

from imupose.errors import ImuposeError, InputFileError
from imupose.geometry.camera import Camera, is_rotation

from .multiview_frames import ImageRef, zip_has


class _DataUnpickler(pickle.Unpickler):
    """Unpickles containers, numbers, strings and numpy arrays only: the toolbox pickles
    hold nothing else, and refusing other globals keeps a crafted file from running code."""

    _ALLOWED = {
        (m, n) for m in ("numpy.core.multiarray", "numpy._core.multiarray")
        for n in ("_reconstruct", "scalar")
    } | {("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.numeric", "_frombuffer"),
         ("numpy._core.numeric", "_frombuffer"), ("collections", "OrderedDict"),
         ("builtins", "complex"), ("builtins", "set"), ("builtins", "frozenset")}

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"global {module}.{name} is not allowed (pass "
                                     f"trusted=True to load a pickle you trust)")


def load_pickle_list(path: str | Path, trusted: bool = False) -> list[dict]:
    """The toolbox pickle as a list of dicts; a clear error for anything else.

    Args:
        trusted: allow any pickled class (plain :func:`pickle.load`); by default only
            containers and numpy arrays are unpickled.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file", "an existing toolbox annotation pickle", "none")
    try:
        # redirect: CPython prints "SystemError: deallocated bytearray ..." to sys.stderr
        # when a crafted BYTEARRAY8 cannot be allocated (the MemoryError is reported below).
        with open(path, "rb") as f, contextlib.redirect_stderr(io.StringIO()):
            db = pickle.load(f) if trusted else _DataUnpickler(f).load()
    except Exception as e:  # truncated, corrupt, oversized or disallowed: all malformed
        detail = f"{type(e).__name__}: {str(e)[:80]}" if str(e) else type(e).__name__
        raise InputFileError(path, "pickle", "a readable pickle (list of dicts)", detail) \
            from None
    if not isinstance(db, list) or not all(isinstance(d, dict) for d in db):
        raise InputFileError(path, "top level", "a list of per-image dicts", type(db).__name__)
    if not db:
        raise InputFileError(path, "top level", "at least one entry", "an empty list")
    return db


def entry_array(path, i: int, entry: dict, key: str, shape: tuple) -> np.ndarray:
    """``entry[key]`` as float64 of ``shape`` (None = any size), or an error naming both."""
    if key not in entry:
        raise InputFileError(path, f"entry {i} ({entry.get('image', '?')})", f"a key {key!r}",
                             f"keys {entry_keys(entry)}")
    try:
        a = np.asarray(entry[key], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputFileError(path, f"entry {i} key {key!r}", f"a numeric array {shape}",
                             type(entry[key]).__name__) from None
    if a.ndim != len(shape) or any(w is not None and g != w for g, w in zip(a.shape, shape)):
        raise InputFileError(path, f"entry {i} key {key!r}", f"shape {shape}", a.shape)
    return a


def camera_from_toolbox(path, i: int, entry: dict, image_size: tuple[int, int]) -> Camera:
    """The entry's ``camera`` dict as an imupose :class:`Camera` (``t = -R T``)."""
    cam = entry.get("camera")
    where = f"entry {i} key 'camera'"
    if not isinstance(cam, dict):
        raise InputFileError(path, where, "a camera dict {R, T, fx, fy, cx, cy, k, p}",
                             type(cam).__name__)
    for k in ("R", "T", "fx", "fy", "cx", "cy", "k", "p"):
        if k not in cam:
            raise InputFileError(path, f"{where}[{k!r}]", "present", f"keys {entry_keys(cam)}")
    R, T, k, p, fx, fy, cx, cy = (_camera_array(path, where, cam, n) for n in
                                  ("R", "T", "k", "p", "fx", "fy", "cx", "cy"))
    T, k, p = T.reshape(-1), k.reshape(-1), p.reshape(-1)
    if R.shape != (3, 3) or not is_rotation(R):
        raise InputFileError(path, f"{where}['R']", "a 3x3 rotation", R.shape)
    if T.shape != (3,) or k.shape != (3,) or p.shape != (2,):
        raise InputFileError(path, where, "T (3, 1), k (3, 1), p (2, 1)",
                             (T.shape, k.shape, p.shape))
    if any(v.size != 1 for v in (fx, fy, cx, cy)):
        raise InputFileError(path, where, "one number each for fx, fy, cx, cy",
                             [v.shape for v in (fx, fy, cx, cy)])
    fx, fy, cx, cy = (float(v.reshape(-1)[0]) for v in (fx, fy, cx, cy))
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    dist = np.array([k[0], k[1], p[0], p[1], k[2]])
    name = str(cam.get("name", f"cam{_entry_int(path, i, entry, 'camera_id') + 1}"
                       if "camera_id" in entry else "cam1"))
    try:
        return Camera(K=K, dist=dist, R=R, t=-R @ T, image_size=image_size, name=name)
    except ImuposeError as e:  # non-finite or non-positive values
        raise InputFileError(path, where, "a valid camera", str(e)) from None


def entry_keys(entry: dict) -> list[str]:
    """The entry's keys as sorted strings (a pickle may mix key types)."""
    return sorted(map(str, entry))


def _entry_int(path, i: int, entry: dict, key: str) -> int:
    """``entry[key]`` as an int (numpy ints too), or an error naming entry and key."""
    v = entry[key]
    if isinstance(v, bool) or not isinstance(v, (int, np.integer, float, np.floating)) or \
            not np.isfinite(v) or float(v) != int(v):
        raise InputFileError(path, f"entry {i} key {key!r}", "an integer", repr(v)[:40])
    return int(v)


def _camera_array(path, where: str, cam: dict, key: str) -> np.ndarray:
    try:
        a = np.asarray(cam[key], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputFileError(path, f"{where}[{key!r}]", "numbers", type(cam[key]).__name__) \
            from None
    if not np.all(np.isfinite(a)):
        raise InputFileError(path, f"{where}[{key!r}]", "finite numbers", "NaN or infinity")
    return a


class ImageStore:
    """Resolves a toolbox ``image`` path in an ``images`` folder or an images zip."""

    def __init__(self, images: str | Path) -> None:
        self.root = Path(images)
        self.is_zip = self.root.suffix.lower() == ".zip"
        if not self.is_zip and not self.root.is_dir():
            raise InputFileError(self.root, "images", "an images folder or an images .zip",
                                 "not found")

    def ref(self, image: str) -> ImageRef:
        if self.is_zip:
            for member in (f"images/{image}", image):
                if zip_has(str(self.root), member):
                    return ImageRef(str(self.root), member=member)
            raise InputFileError(self.root, f"member 'images/{image}'",
                                 "the annotated image in the zip", "no such member")
        return ImageRef(str(self.root / image))

    def check(self, image: str) -> None:
        """Raise unless ``image`` exists (file or zip member)."""
        ref = self.ref(image)
        if not self.is_zip and not Path(ref.path).is_file():
            raise InputFileError(ref.path, "image", "the annotated image file", "no such file")


def group_by_instant(
    path, db: list[dict], cameras: tuple[int, ...]
) -> tuple[list[tuple[tuple, list[int]]], int]:
    """Group entries by ``(subject, action, subaction, image_id)``, views in ``cameras`` order.

    Returns:
        ``[(key, [entry index per camera]), ...]`` in first-appearance order, keeping the
        instants that have every camera, and the number of instants dropped for a
        missing camera (the paper's code drops them too).
    """
    groups: dict[tuple, dict[int, int]] = defaultdict(dict)
    for i, d in enumerate(db):
        for k in ("subject", "action", "subaction", "image_id", "camera_id"):
            if k not in d:
                raise InputFileError(path, f"entry {i} ({d.get('image', '?')})",
                                     f"a key {k!r}", f"keys {entry_keys(d)}")
        key = tuple(_entry_int(path, i, d, k) for k in ("subject", "action", "subaction",
                                                        "image_id"))
        cam = _entry_int(path, i, d, "camera_id")
        if cam in groups[key]:
            raise InputFileError(path, f"entry {i} ({d.get('image', '?')})",
                                 f"one entry per camera of instant {key}",
                                 f"a second camera_id {cam}")
        groups[key][cam] = i
    out, dropped = [], 0
    for key, by_cam in groups.items():
        if all(c in by_cam for c in cameras):
            out.append((key, [by_cam[c] for c in cameras]))
        else:
            dropped += 1
    return out, dropped
