r"""IMU limb directions for ``imupose video --imu FILE`` (ORPSM on videos).

A ``.npz`` or ``.json`` file with

    limb_dirs   (T, L, 3) float   unit world directions parent -> child (the calibration's
                                  world frame), NaN rows = no reading
    imu_limbs   (L, 2) str        optional (parent, child) joint names; default: the
                                  skeleton's 8 IMU limbs
    frame_ids   (T,) int          optional frame numbers of the reference video (the first
                                  video) that the rows belong to; default 0 .. T-1

Rows are looked up by the reference video's frame number of each synchronised instant;
instants without a row get NaN (no reading), so ORPSM falls back to PSM there.
"""

from __future__ import annotations

import os

import numpy as np

from imupose.errors import InputFileError
from imupose.jsonio import load_json
from imupose.skeleton import Skeleton

UNIT_TOLERANCE = 1e-3


def _as_array(path: str, key: str, value, expected: str, dtype=None) -> np.ndarray:
    """A JSON value as an array, or an InputFileError (ragged lists, objects, ...)."""
    try:
        out = np.array(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError):
        raise InputFileError(path, f"key {key!r}", expected, "a ragged or non-numeric list") \
            from None
    if out.dtype == object:
        raise InputFileError(path, f"key {key!r}", expected, "a ragged or mixed list")
    return out


def load_imu_arrays(path: str | os.PathLike) -> dict:
    """The IMU file's arrays (``limb_dirs``, optional ``imu_limbs``, ``frame_ids``), read
    and type-checked without the videos: ``imupose video`` calls it before decoding any
    frame, so a malformed file fails in a second, not after the detection."""
    path = os.fspath(path)
    doc = _load(path)
    if "limb_dirs" not in doc:
        raise InputFileError(path, "key 'limb_dirs'", "present, (T, L, 3) unit vectors")
    d = _as_array(path, "limb_dirs", doc["limb_dirs"], "(T, L, 3) numbers", np.float64)
    if d.ndim != 3 or d.shape[-1] != 3 or len(d) == 0:
        raise InputFileError(path, "key 'limb_dirs'", "shape (T, L, 3) with T >= 1", d.shape)
    return doc


def _load(path: str) -> dict:
    if not os.path.isfile(path):
        raise InputFileError(path, "file", "an existing .npz or .json IMU file", "no such file")
    if path.lower().endswith(".json"):
        doc = load_json(path, "JSON IMU file")
        if not isinstance(doc, dict):
            raise InputFileError(path, "top level", "an object with 'limb_dirs'",
                                 type(doc).__name__)
        out = {}
        if doc.get("limb_dirs") is not None:
            out["limb_dirs"] = _as_array(path, "limb_dirs", doc["limb_dirs"],
                                         "(T, L, 3) numbers", float)
        if doc.get("imu_limbs") is not None:
            out["imu_limbs"] = _as_array(path, "imu_limbs", doc["imu_limbs"],
                                         "(L, 2) joint-name pairs")
        if doc.get("frame_ids") is not None:
            out["frame_ids"] = _as_array(path, "frame_ids", doc["frame_ids"],
                                         "(T,) frame numbers")
        return out
    from imupose.formats.bundle import check_declared_sizes

    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise InputFileError(path, "contents", "an .npz archive", "a single .npy array")
        with z:
            keys = [k for k in ("limb_dirs", "imu_limbs", "frame_ids") if k in z.files]
            check_declared_sizes(path, keys)  # before anything is allocated
            return {k: z[k] for k in keys}
    except InputFileError:
        raise
    except Exception as e:  # zipfile/numpy raise many types for a corrupt archive
        raise InputFileError(path, "contents", "an .npz archive",
                             f"{type(e).__name__}: {str(e)[:80]}") from None


def read_imu_file(path: str | os.PathLike, skeleton: Skeleton,
                  reference_frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Read an IMU file (module doc) for the synchronised instants.

    Args:
        reference_frames: ``(N,)`` reference-video frame number of each instant.
    Returns:
        ``imu_limbs`` ``(L, 2)`` str and ``limb_dirs`` ``(N, L, 3)`` float64.
    """
    path = os.fspath(path)
    doc = _load(path)
    if "limb_dirs" not in doc:
        raise InputFileError(path, "key 'limb_dirs'", "present, (T, L, 3) unit vectors")
    d = _as_array(path, "limb_dirs", doc["limb_dirs"], "(T, L, 3) numbers", np.float64)
    if "imu_limbs" in doc:
        limbs = np.asarray(doc["imu_limbs"])
        if limbs.dtype.kind not in "US":
            raise InputFileError(path, "key 'imu_limbs'", "(L, 2) joint-name pairs",
                                 f"dtype {limbs.dtype}")
        limbs = limbs.astype(str)
    else:
        limbs = np.array(skeleton.imu_limbs, dtype=str).reshape(-1, 2)
    if limbs.ndim != 2 or limbs.shape[1] != 2:
        raise InputFileError(path, "key 'imu_limbs'", "(L, 2) joint-name pairs", limbs.shape)
    for a, c in limbs:
        names = skeleton.joint_names
        if a not in names or c not in names or (names.index(a), names.index(c)) not in \
                skeleton.limbs:
            raise InputFileError(path, "key 'imu_limbs'", f"limbs of {skeleton.name}",
                                 f"{a!r} -> {c!r}")
    if d.ndim != 3 or d.shape[1:] != (len(limbs), 3):
        raise InputFileError(path, "key 'limb_dirs'", f"shape (T, {len(limbs)}, 3)", d.shape)
    rows = ~np.isnan(d).all(-1)
    if (np.isnan(d).any(-1) & rows).any() or np.isinf(d).any():
        raise InputFileError(path, "key 'limb_dirs'", "unit vectors or all-NaN rows",
                             "partially NaN or infinite vectors")
    norms = np.linalg.norm(d[rows], axis=-1)
    if norms.size and np.abs(norms - 1).max() > UNIT_TOLERANCE:
        raise InputFileError(path, "key 'limb_dirs'", "unit vectors",
                             f"norms in [{norms.min():.4g}, {norms.max():.4g}]")
    ids = np.asarray(doc.get("frame_ids", np.arange(len(d))))
    if ids.shape != (len(d),) or ids.dtype.kind not in "iuf":
        raise InputFileError(path, "key 'frame_ids'", f"({len(d)},) frame numbers",
                             f"shape {ids.shape} dtype {ids.dtype}")
    if ids.size and not (np.all(np.isfinite(ids)) and np.all(ids == np.round(ids))
                         and np.abs(ids).max() < 2**62):
        raise InputFileError(path, "key 'frame_ids'", "integer frame numbers",
                             "non-integral, infinite or huge values")
    if len(d) == 0 or len(reference_frames) == 0:
        raise InputFileError(path, "key 'limb_dirs'", "at least one row for the videos' frames",
                             "no rows" if len(d) == 0 else "no synchronised frames")
    ids = ids.astype(np.int64)
    lookup = {int(f): i for i, f in enumerate(ids)}
    out = np.full((len(reference_frames), len(limbs), 3), np.nan)
    for n, f in enumerate(np.asarray(reference_frames, dtype=np.int64)):
        if int(f) in lookup:
            out[n] = d[lookup[int(f)]]
    if np.isnan(out).all():
        raise InputFileError(path, "key 'frame_ids'", "rows for the synchronised frames "
                             f"{int(reference_frames[0])}..{int(reference_frames[-1])}",
                             f"frames {int(ids.min())}..{int(ids.max())}")
    return limbs, out
