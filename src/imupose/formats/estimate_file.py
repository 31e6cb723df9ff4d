r"""The estimate file: what ``imupose estimate`` / ``video`` / ``demo`` write and
``imupose evaluate`` / ``export`` read, as one value object, one writer and one reader.

An estimate ``.npz`` holds (``N`` frames, ``V`` views, ``J`` joints, ``L`` IMU limbs)::

    poses_3d        float (N, J, 3)        world mm; NaN marks a joint not estimated
    skeleton        str ()                 preset name ("totalcapture16", "h36m17")
    method          str ()                 what produced it ("orpsm+fuse", "SN + PSM", ...)
    joint_names     str (J,)               the preset's names (written; checked on read)
    parents         int (J,)               the preset's parents (written; checked on read)
  optional:
    joints_2d       float (N, V, J, 2)     2D detections the method used, image pixels
    confidence_2d   float (N, V, J)        their heatmap peak values
    drop_reason     int8 (N, J)            why a joint is NaN (:mod:`imupose.dropped` codes)
    limb_weights    float (N, L)           IMU reliability weights, when they were used
    views_behind    bool (N, V, J)         view detections excluded for cheirality
    fused_heatmaps  float32 (N, V, J, h, w) heatmaps after fusion (``--fuse``)
    frame_ids       int (N,)               unique frame ids (matched to a bundle's)
    fps             float ()               frame rate, finite and > 0
    any other key   a plain array, kept in :attr:`Estimate.extras` (``imupose video``'s
                    offsets, sync lags, reprojection errors, ...)

A coordinate that is infinite or beyond :data:`MAX_COORDINATE` (mm or px) is not an
estimate and is refused, as are repeated frame ids. :func:`save_estimate` writes through
:mod:`imupose.io_safety` (atomic, never over an input of the command);
:func:`load_estimate` reads with ``allow_pickle=False`` and turns every malformed key into
one :class:`~imupose.errors.InputFileError` naming the file, the key and what was
expected. Both go through the same checks (:class:`Estimate`'s constructor).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError
from imupose.io_safety import atomic_output
from imupose.skeleton import SKELETONS, Skeleton, get_skeleton

# Larger coordinates (mm for poses_3d, pixels for joints_2d) are broken values, not
# estimates: squared in the errors they overflow to inf.
MAX_COORDINATE = 1e8
# Keys of the file that are not fields of Estimate (the skeleton's description).
_SKELETON_KEYS = ("joint_names", "parents")


@dataclass
class Estimate:
    """3D poses of ``N`` frames and what the method knew about them (module doc).

    Construction checks every field (shapes against ``poses_3d`` and the skeleton, finite
    coordinates, unique frame ids) and normalises dtypes; a bad field raises one
    :class:`InputFileError` naming ``path`` (None for an estimate made in memory).

    Read-only mapping access (``est["poses_3d"]``, ``est.get("limb_weights")``,
    ``"joints_2d" in est``) mirrors the file's keys, for code written against the
    dictionaries that ``estimate()`` used to return; new code uses the attributes.
    """

    poses_3d: np.ndarray
    skeleton: Skeleton
    method: str = "estimate"
    joints_2d: np.ndarray | None = None
    confidence_2d: np.ndarray | None = None
    drop_reason: np.ndarray | None = None
    limb_weights: np.ndarray | None = None
    views_behind: np.ndarray | None = None
    fused_heatmaps: np.ndarray | None = None
    frame_ids: np.ndarray | None = None
    fps: float | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    path: str | None = None

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def num_frames(self) -> int:
        return int(self.poses_3d.shape[0])

    @property
    def num_views(self) -> int | None:
        for a in (self.joints_2d, self.confidence_2d, self.views_behind, self.fused_heatmaps):
            if a is not None:
                return int(a.shape[1])
        return None

    # ------------------------------------------------------------- file keys

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays of the file (module doc), ``None`` fields left out."""
        sk = self.skeleton
        out = {"poses_3d": self.poses_3d, "skeleton": np.array(sk.name),
               "method": np.array(self.method), "joint_names": np.array(sk.joint_names),
               "parents": np.array(sk.parents, dtype=np.int64)}
        for name in _ARRAY_FIELDS:
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        if self.fps is not None:
            out["fps"] = np.array(self.fps)
        out.update(self.extras)
        return out

    def __getitem__(self, key: str):
        if key in self.extras:
            return self.extras[key]
        if key in _FIELD_NAMES and key not in ("extras", "path"):
            value = getattr(self, key)
            if value is not None:
                return value
        raise KeyError(key)

    def get(self, key: str, default=None):
        try:
            return self[key]
        except KeyError:
            return default

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and self.get(key) is not None

    def keys(self) -> list[str]:
        return [k for k in self.to_arrays() if k not in _SKELETON_KEYS]

    def __iter__(self):
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())


_ARRAY_FIELDS = ("joints_2d", "confidence_2d", "drop_reason", "limb_weights", "views_behind",
                 "fused_heatmaps", "frame_ids")
_FIELD_NAMES = frozenset(f.name for f in fields(Estimate))


def _fail(est: Estimate, key: str, expected: str, got) -> None:
    raise InputFileError(est.path, f"key {key!r}", expected, got)


def _check_coordinates(est: Estimate, key: str, values: np.ndarray, unit: str) -> None:
    with np.errstate(invalid="ignore"):
        bad = np.abs(values) > MAX_COORDINATE  # NaN compares False: missing is fine
    if bad.any():
        where = np.argwhere(bad)[0]
        _fail(est, key, f"finite coordinates within +-{MAX_COORDINATE:g} {unit} (NaN for a "
              "missing joint)", f"{values[tuple(where)]} at index "
              f"{tuple(int(i) for i in where)} ({int(bad.sum())} such values)")


def check_unique_ids(path, key: str, ids) -> None:
    """:class:`InputFileError` (naming ``path``, ``key``) if ``ids`` repeat a frame id."""
    values, counts = np.unique(np.asarray(ids), return_counts=True)
    if (counts > 1).any():
        rep = values[counts > 1]
        raise InputFileError(path, f"key {key!r}", "unique frame ids (one estimate per frame)",
                             f"{len(rep)} repeated, e.g. {rep[:3].tolist()} "
                             f"({int(counts.max())} times)")


def _numeric(est: Estimate, key: str, value, kinds: str, shape: tuple, expected: str):
    """``value`` as an array of a dtype kind in ``kinds`` and ``shape`` (None = any size)."""
    a = np.asarray(value)
    ok = a.dtype.kind in kinds and a.ndim == len(shape) and all(
        s is None or s == d for s, d in zip(shape, a.shape))
    if not ok:
        _fail(est, key, expected, f"{a.dtype} {a.shape}")
    return a


def _validate(est: Estimate) -> None:
    sk = est.skeleton
    if isinstance(sk, str):
        if sk not in SKELETONS:
            _fail(est, "skeleton", f"one of {sorted(SKELETONS)}", repr(sk))
        sk = est.skeleton = get_skeleton(sk)
    if not isinstance(sk, Skeleton):
        _fail(est, "skeleton", "a Skeleton or a preset name", type(sk).__name__)
    J = sk.num_joints
    poses = _numeric(est, "poses_3d", est.poses_3d, "fiu", (None, J, 3), f"float (N, {J}, 3) mm")
    est.poses_3d = poses.astype(np.float64, copy=False)
    _check_coordinates(est, "poses_3d", est.poses_3d, "mm")
    N = len(poses)
    est.method = str(est.method)
    views = None

    def per_view(key, kinds, tail, dtype, expected):
        nonlocal views
        value = getattr(est, key)
        if value is None:
            return
        a = _numeric(est, key, value, kinds, (N, views, *tail),
                     expected.format(N=N, V="V" if views is None else f"V={views}", J=J))
        views = a.shape[1]
        setattr(est, key, a.astype(dtype, copy=False))

    per_view("joints_2d", "fiu", (J, 2), np.float64, "float (N={N}, {V}, {J}, 2) px")
    if est.joints_2d is not None:
        _check_coordinates(est, "joints_2d", est.joints_2d, "px")
    per_view("confidence_2d", "fiu", (J,), np.float64, "float (N={N}, {V}, {J})")
    per_view("views_behind", "b", (J,), bool, "bool (N={N}, {V}, {J})")
    per_view("fused_heatmaps", "f", (J, None, None), np.float32,
             "float (N={N}, {V}, {J}, h, w) heatmaps")
    if est.drop_reason is not None:
        est.drop_reason = _numeric(est, "drop_reason", est.drop_reason, "iu", (N, J),
                                   f"int (N={N}, {J}) drop codes").astype(np.int8, copy=False)
    if est.limb_weights is not None:
        est.limb_weights = _numeric(est, "limb_weights", est.limb_weights, "fiu", (N, None),
                                    f"float (N={N}, L) weights").astype(np.float64, copy=False)
    if est.frame_ids is not None:
        ids = _numeric(est, "frame_ids", est.frame_ids, "iu", (N,), f"int (N={N},)")
        check_unique_ids(est.path, "frame_ids", ids)
        est.frame_ids = ids.astype(np.int64, copy=False)
    if est.fps is not None:
        fps = np.asarray(est.fps)
        value = float(fps) if fps.shape == () and fps.dtype.kind in "fiu" else None
        if value is None or not (math.isfinite(value) and value > 0):
            _fail(est, "fps", "a finite frame rate > 0 (scalar)",
                  repr(fps.tolist()) if fps.size < 5 else fps.shape)
        est.fps = value
    for key, value in est.extras.items():
        a = np.asarray(value)
        if key in _FIELD_NAMES or key in _SKELETON_KEYS or a.dtype.kind == "O":
            _fail(est, key, "an extra key holding a plain array (not a field name)",
                  f"{a.dtype} {a.shape}")
        est.extras[key] = a


# --------------------------------------------------------------------------- file I/O


def save_estimate(path: str | os.PathLike, estimate: Estimate, compress: bool = False) -> Path:
    """Write ``estimate`` to ``path`` atomically (:mod:`imupose.io_safety`: temp file +
    ``os.replace``, never over an input of the running command, a folder or a device).

    The file is written exactly at ``path`` (numpy's ``.npz`` suffix is not added);
    ``compress`` uses ``np.savez_compressed``. Returns ``path``.
    """
    _validate(estimate)  # fields may have been reassigned since construction
    with atomic_output(path, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **estimate.to_arrays())
    return Path(path)


def load_estimate(path: str | os.PathLike, fused_heatmaps: bool = False) -> Estimate:
    """Read and validate an estimate ``.npz`` (module doc).

    Args:
        fused_heatmaps: also load ``fused_heatmaps`` (large; left out by default, scoring
            does not need them).
    Raises:
        InputFileError: naming the file, the key and what was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file", "an existing .npz estimate", "no such file")
    try:
        archive = np.load(path, allow_pickle=False)
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise ValueError("not an npz")
        with archive:
            names = [k for k in archive.files if fused_heatmaps or k != "fused_heatmaps"]
            data = {}
            for k in names:
                try:
                    data[k] = archive[k]
                except ValueError:  # an object array: would need pickle
                    raise InputFileError(path, f"key {k!r}", "a plain (non-object) array",
                                         "an object array") from None
    except InputFileError:
        raise
    except Exception as e:
        raise InputFileError(path, "file", "a .npz estimate written by imupose estimate",
                             f"unreadable ({type(e).__name__})") from None
    for key in ("poses_3d", "skeleton"):
        if key not in data:
            raise InputFileError(path, f"key {key!r}", "present", f"keys {sorted(data)}")
    name = data.pop("skeleton")
    if name.ndim != 0 or name.dtype.kind != "U" or str(name) not in SKELETONS:
        raise InputFileError(path, "key 'skeleton'", f"one of {sorted(SKELETONS)}", repr(name))
    skeleton = get_skeleton(str(name))
    _check_skeleton_keys(path, data, skeleton)
    method = data.pop("method", np.array(path.stem))
    if method.ndim != 0 or method.dtype.kind != "U":
        raise InputFileError(path, "key 'method'", "a string", f"{method.dtype} {method.shape}")
    known = {k: data.pop(k) for k in (*_ARRAY_FIELDS, "fps", "poses_3d") if k in data}
    return Estimate(skeleton=skeleton, method=str(method), extras=data, path=str(path),
                    **known)


def _check_skeleton_keys(path: Path, data: dict, skeleton: Skeleton) -> None:
    """``joint_names`` / ``parents``, when present, must be the preset's (then dropped)."""
    expected = {"joint_names": np.array(skeleton.joint_names),
                "parents": np.array(skeleton.parents, dtype=np.int64)}
    for key, want in expected.items():
        if key not in data:
            continue
        got = data.pop(key)
        if got.shape != want.shape or got.dtype.kind != want.dtype.kind or not np.array_equal(
                got, want):
            raise InputFileError(path, f"key {key!r}",
                                 f"the {key.replace('_', ' ')} of skeleton {skeleton.name!r}",
                                 f"{got.dtype} {got.shape}")
