"""The multi-view bundle (``.npz``): imupose's interchange format (docs/design.md, "The bundle").

Everything that estimates 3D pose reads a bundle, so heatmaps may come from any 2D
detector. Keys, shapes and dtypes (N frames, V views, J joints, L IMU limbs, H x W
heatmaps; millimetres, pixels)::

    skeleton            str ()            preset name ("totalcapture16", "h36m17")
    heatmaps            float32 (N, V, J, H, W)   non-negative, channel j = joint j
    K                   float64 (V, 3, 3)
    dist                float64 (V, 5)    (k1, k2, p1, p2, k3)
    R                   float64 (V, 3, 3) world -> camera rotation, x_cam = R x + t
    t                   float64 (V, 3)    mm
    heatmap_from_image  float64 (N, V, 2, 3)  image pixel -> heatmap pixel affine
  optional:
    imu_limbs           str (L, 2)        (parent, child) joint names, limbs of skeleton
    limb_dirs           float64 (N, L, 3) unit parent -> child world directions, NaN = no
                                          reading (needs imu_limbs)
    limb_lengths_mm     float64 (J-1,)    per non-root joint, in joint order
    joints_3d           float64 (N, J, 3) ground truth, mm (NaN = unknown)
    joints_2d           float64 (N, V, J, 2) ground truth, image pixels (NaN = unknown)
    visibility          bool (N, V, J)
    frame_ids           int64 (N,)
    subject, action     str ()
  imupose extensions (optional):
    image_size          int64 (V, 2)      (width, height) of each camera's image
    camera_names        str (V,)

Every violation -- missing key, wrong shape, sizes N/V/J/H/W that disagree between keys,
NaN or negative heatmaps, a non-rotation ``R``, non-unit limb directions, IMU limbs that
are not limbs of the skeleton, a file that is not an ``.npz`` -- raises
:class:`~imupose.errors.InputFileError` naming the file, the key and the expectation.
Unknown extra keys are ignored (forward compatibility).
"""

from __future__ import annotations

import os
import weakref
import zipfile
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from imupose.errors import ImuposeError, InputFileError
from imupose.geometry.camera import Camera, is_rotation
from imupose.geometry.rig import Rig, default_names
from imupose.io_safety import atomic_output
from imupose.skeleton import SKELETONS, Skeleton, get_skeleton

REQUIRED_KEYS = ("skeleton", "heatmaps", "K", "dist", "R", "t", "heatmap_from_image")
OPTIONAL_KEYS = (
    "imu_limbs", "limb_dirs", "limb_lengths_mm", "joints_3d", "joints_2d", "visibility",
    "frame_ids", "subject", "action", "image_size", "camera_names",
)
# Keys whose first axis is the frame axis N (what Bundle.subset slices).
FRAME_KEYS = (
    "heatmaps", "heatmap_from_image", "limb_dirs", "joints_3d", "joints_2d", "visibility",
    "frame_ids",
)
# Bundle.rig of each bundle, with the fields it was built from (kept outside the instance
# so that vars(bundle) stays the npz keys).
_RIGS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
UNIT_TOLERANCE = 1e-3  # |norm - 1| allowed for limb directions stored as float32
ROTATION_TOLERANCE = 1e-4


@dataclass(eq=False)  # arrays have no single truth value; compare to_arrays() instead
class Bundle:
    """A validated multi-view bundle; field names are the ``.npz`` keys (see module doc).

    Construction validates and normalises dtypes (``heatmaps`` float32, geometry float64),
    so a ``Bundle`` in hand is always consistent. ``skeleton`` is the :class:`Skeleton`
    object (a preset name is accepted and resolved); ``imu_limbs`` is a str ``(L, 2)``
    array, defaulting to the skeleton's IMU limbs when ``limb_dirs`` is given without it.
    """

    skeleton: Skeleton
    heatmaps: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    heatmap_from_image: np.ndarray
    imu_limbs: np.ndarray | None = None
    limb_dirs: np.ndarray | None = None
    limb_lengths_mm: np.ndarray | None = None
    joints_3d: np.ndarray | None = None
    joints_2d: np.ndarray | None = None
    visibility: np.ndarray | None = None
    frame_ids: np.ndarray | None = None
    subject: str | None = None
    action: str | None = None
    image_size: np.ndarray | None = None
    camera_names: np.ndarray | None = None

    def __post_init__(self) -> None:
        _validate(self)

    # ------------------------------------------------------------------ sizes
    @property
    def num_frames(self) -> int:
        return int(self.heatmaps.shape[0])

    @property
    def num_views(self) -> int:
        return int(self.heatmaps.shape[1])

    @property
    def num_joints(self) -> int:
        return int(self.heatmaps.shape[2])

    @property
    def heatmap_size(self) -> tuple[int, int]:
        """``(W, H)`` of the heatmaps."""
        return int(self.heatmaps.shape[4]), int(self.heatmaps.shape[3])

    @property
    def imu_limb_indices(self) -> np.ndarray:
        """``(L, 2)`` int64 ``(parent, child)`` joint indices of ``imu_limbs`` (L = 0 if none)."""
        if self.imu_limbs is None:
            return np.zeros((0, 2), dtype=np.int64)
        return np.array(
            [[self.skeleton.index(a), self.skeleton.index(b)] for a, b in self.imu_limbs],
            dtype=np.int64,
        ).reshape(-1, 2)

    # ------------------------------------------------------------------ the rig
    @property
    def rig(self) -> Rig:
        """The cameras as a :class:`~imupose.geometry.rig.Rig` (names from
        ``camera_names``, else ``cam0..``; image sizes from ``image_size`` when stored).

        Built once, and again only if one of its fields has been reassigned since."""
        parts = (self.K, self.dist, self.R, self.t, self.image_size, self.camera_names)
        cached = _RIGS.get(self)
        if cached is None or any(a is not b for a, b in zip(cached[0], parts)):
            names = (default_names(len(self.K)) if self.camera_names is None
                     else tuple(str(n) for n in self.camera_names))
            rig = Rig(names, self.K, self.dist, self.R, self.t, self.image_size)
            _RIGS[self] = cached = (parts, rig)
        return cached[1]

    @classmethod
    def from_rig(
        cls,
        skeleton: Skeleton | str,
        heatmaps: np.ndarray,
        rig: Rig,
        heatmap_from_image: np.ndarray,
        **optional,
    ) -> Bundle:
        """Build a bundle seen by ``rig`` (its names are kept in ``camera_names``, its
        image sizes, when known, in ``image_size``); ``optional`` are the optional keys
        (``joints_3d=...``, ``limb_dirs=...``)."""
        if rig.image_size is not None:
            optional.setdefault("image_size", rig.image_size.copy())
        optional.setdefault("camera_names", np.array(rig.names, dtype=str))
        return cls(skeleton=skeleton, heatmaps=heatmaps, heatmap_from_image=heatmap_from_image,
                   **rig.to_arrays(), **optional)

    @classmethod
    def from_cameras(
        cls,
        skeleton: Skeleton | str,
        heatmaps: np.ndarray,
        cameras: list[Camera],
        heatmap_from_image: np.ndarray,
        **optional,
    ) -> Bundle:
        """:meth:`from_rig` with a list of :class:`Camera` objects."""
        return cls.from_rig(skeleton, heatmaps, Rig.from_cameras(cameras), heatmap_from_image,
                            **optional)

    def cameras(self) -> list[Camera]:
        """The rig as ``V`` :class:`Camera` objects (image size 1000x1000 when not stored)."""
        return self.rig.cameras()

    def subset(self, frames) -> Bundle:
        """A new bundle with the frames selected by ``frames`` (slice, int indices or bool mask)."""
        if isinstance(frames, slice):
            index = frames
        else:
            index = np.asarray(frames)
            if index.dtype == bool:
                if index.shape != (self.num_frames,):
                    raise InputFileError(
                        None, "frames", f"a bool mask of shape ({self.num_frames},)", index.shape
                    )
                index = np.flatnonzero(index)
            index = np.atleast_1d(index).astype(np.int64)
            if index.size and (index.min() < -self.num_frames or index.max() >= self.num_frames):
                raise InputFileError(
                    None, "frames", f"indices in [0, {self.num_frames})", index.tolist()
                )
        changes = {
            k: getattr(self, k)[index] for k in FRAME_KEYS if getattr(self, k) is not None
        }
        return replace(self, **changes)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The ``.npz`` key -> array dict that :func:`save_bundle` writes."""
        out: dict[str, np.ndarray] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            if f.name == "skeleton":
                value = np.array(value.name)
            elif isinstance(value, str):
                value = np.array(value)
            out[f.name] = value
        return out


# --------------------------------------------------------------------------- validation


def _fail(key: str, expected: str, got=None):
    raise InputFileError(None, f"key {key!r}", expected, got)


def _as_float(key: str, value, dtype=np.float64) -> np.ndarray:
    try:
        a = np.asarray(value)
    except Exception as e:  # ragged lists and the like
        _fail(key, "a numeric array", type(e).__name__)
    if a.dtype == object or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ) or a.dtype == bool:
        _fail(key, "a real numeric array", f"dtype {a.dtype}")
    return a.astype(dtype, copy=False)


def _shape(key: str, a: np.ndarray, want: tuple, sizes: dict) -> None:
    """Check ``a.shape`` against ``want``: ints are exact, letters must agree across keys."""
    spelled = "(" + ", ".join(str(w) for w in want) + ("," if len(want) == 1 else "") + ")"
    if a.ndim != len(want):
        _fail(key, f"shape {spelled}", f"shape {a.shape}")
    for axis, (g, w) in enumerate(zip(a.shape, want)):
        if isinstance(w, int):
            if g != w:
                _fail(key, f"shape {spelled}", f"shape {a.shape}")
        elif w in sizes and sizes[w][0] != g:
            n, origin = sizes[w]
            _fail(key, f"shape {spelled} with {w} = {n} (from {origin})",
                  f"shape {a.shape} ({w} = {g} on axis {axis})")
        else:
            sizes[w] = (g, key)


def _finite(key: str, a: np.ndarray) -> None:
    if not np.all(np.isfinite(a)):
        _fail(key, "finite values", f"{int(np.size(a) - np.isfinite(a).sum())} NaN/inf entries")


def _as_str(key: str, value) -> str:
    a = np.asarray(value)
    if a.ndim == 1 and a.size == 1:
        a = a.reshape(())
    if a.ndim != 0 or a.dtype.kind not in "US":
        _fail(key, "a string", f"dtype {a.dtype}, shape {a.shape}")
    return str(a.item().decode() if a.dtype.kind == "S" else a.item())


def _validate(b: Bundle) -> None:
    """Validate and normalise ``b`` in place (raises InputFileError without a path)."""
    # skeleton
    if isinstance(b.skeleton, Skeleton):
        skeleton = b.skeleton
    else:
        name = _as_str("skeleton", b.skeleton)
        if name not in SKELETONS:
            _fail("skeleton", f"a preset name, one of {sorted(SKELETONS)}", repr(name))
        skeleton = get_skeleton(name)
    b.skeleton = skeleton
    J = skeleton.num_joints
    sizes: dict[str, tuple[int, str]] = {"J": (J, f"skeleton {skeleton.name!r}")}

    # heatmaps
    if b.heatmaps is None:
        _fail("heatmaps", "float32 (N, V, J, H, W)", "nothing")
    h = _as_float("heatmaps", b.heatmaps, np.float32)
    _shape("heatmaps", h, ("N", "V", "J", "H", "W"), sizes)
    if h.shape[0] == 0 or h.shape[1] == 0 or h.shape[3] < 2 or h.shape[4] < 2:
        _fail("heatmaps", "N >= 1 frames, V >= 1 views and H, W >= 2", f"shape {h.shape}")
    if not np.all(np.isfinite(h)):
        _fail("heatmaps", "finite non-negative values",
              f"{int(h.size - np.isfinite(h).sum())} NaN/inf entries")
    if h.min() < 0:
        _fail("heatmaps", "non-negative values (clip detector output at 0)",
              f"minimum {float(h.min()):.4g}")
    b.heatmaps = h

    # rig
    K = _as_float("K", b.K)
    _shape("K", K, ("V", 3, 3), sizes)
    _finite("K", K)
    if np.any(K[:, 0, 0] <= 0) or np.any(K[:, 1, 1] <= 0) or not np.allclose(
        K[:, 2], [0.0, 0.0, 1.0]
    ):
        _fail("K", "(V, 3, 3) intrinsics with fx, fy > 0 and last row (0, 0, 1)")
    b.K = K
    dist = _as_float("dist", b.dist)
    _shape("dist", dist, ("V", 5), sizes)
    _finite("dist", dist)
    b.dist = dist
    R = _as_float("R", b.R)
    _shape("R", R, ("V", 3, 3), sizes)
    bad = [v for v in range(len(R)) if not is_rotation(R[v], ROTATION_TOLERANCE)]
    if bad:
        _fail("R", "(V, 3, 3) rotation matrices (R R^T = I, det R = +1)",
              f"a non-rotation for view(s) {bad}")
    b.R = R
    t = _as_float("t", b.t)
    _shape("t", t, ("V", 3), sizes)
    _finite("t", t)
    b.t = t

    A = _as_float("heatmap_from_image", b.heatmap_from_image)
    _shape("heatmap_from_image", A, ("N", "V", 2, 3), sizes)
    _finite("heatmap_from_image", A)
    if np.any(np.abs(np.linalg.det(A[..., :2])) < 1e-12):
        _fail("heatmap_from_image", "(N, V, 2, 3) invertible affines", "a singular affine")
    b.heatmap_from_image = A

    _validate_imu(b, skeleton, sizes)
    _validate_optional(b, skeleton, sizes)


def _validate_imu(b: Bundle, skeleton: Skeleton, sizes: dict) -> None:
    if b.imu_limbs is None and b.limb_dirs is not None:
        b.imu_limbs = np.array(skeleton.imu_limbs, dtype=str).reshape(-1, 2)
    if b.imu_limbs is not None:
        limbs = np.asarray(b.imu_limbs)
        if limbs.dtype.kind == "S":
            limbs = limbs.astype(str)
        if limbs.dtype.kind != "U":
            _fail("imu_limbs", "str (L, 2) joint-name pairs", f"dtype {limbs.dtype}")
        _shape("imu_limbs", limbs, ("L", 2), sizes)
        valid = set(skeleton.limbs)
        for a, c in limbs:
            names = skeleton.joint_names
            if a not in names or c not in names or (names.index(a), names.index(c)) not in valid:
                _fail("imu_limbs", f"(parent, child) limbs of skeleton {skeleton.name!r}",
                      f"{a!r} -> {c!r}")
        b.imu_limbs = limbs
    if b.limb_dirs is not None:
        d = _as_float("limb_dirs", b.limb_dirs)
        _shape("limb_dirs", d, ("N", "L", 3), sizes)
        missing = np.isnan(d)
        partial = missing.any(-1) & ~missing.all(-1)
        if partial.any() or np.isinf(d).any():
            _fail("limb_dirs", "unit vectors or all-NaN rows (missing reading)",
                  "partially NaN or infinite vectors")
        norms = np.linalg.norm(d[~missing.all(-1)], axis=-1)
        if norms.size and np.max(np.abs(norms - 1)) > UNIT_TOLERANCE:
            _fail("limb_dirs", f"unit vectors (|norm - 1| <= {UNIT_TOLERANCE})",
                  f"norms in [{norms.min():.4g}, {norms.max():.4g}]")
        b.limb_dirs = d


def _validate_optional(b: Bundle, skeleton: Skeleton, sizes: dict) -> None:
    J = skeleton.num_joints
    if b.limb_lengths_mm is not None:
        lengths = _as_float("limb_lengths_mm", b.limb_lengths_mm)
        _shape("limb_lengths_mm", lengths, (J - 1,), sizes)
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
            _fail("limb_lengths_mm", "finite positive lengths (mm)")
        b.limb_lengths_mm = lengths
    if b.joints_3d is not None:
        j3 = _as_float("joints_3d", b.joints_3d)
        _shape("joints_3d", j3, ("N", "J", 3), sizes)
        if np.isinf(j3).any():
            _fail("joints_3d", "finite values or NaN (unknown)", "infinite entries")
        b.joints_3d = j3
    if b.joints_2d is not None:
        j2 = _as_float("joints_2d", b.joints_2d)
        _shape("joints_2d", j2, ("N", "V", "J", 2), sizes)
        if np.isinf(j2).any():
            _fail("joints_2d", "finite values or NaN (unknown)", "infinite entries")
        b.joints_2d = j2
    if b.visibility is not None:
        vis = np.asarray(b.visibility)
        if vis.dtype != bool:
            if vis.dtype.kind not in "iuf" or not np.all(np.isin(vis, (0, 1))):
                _fail("visibility", "bool (N, V, J) (or 0/1 values)", f"dtype {vis.dtype}")
            vis = vis.astype(bool)
        _shape("visibility", vis, ("N", "V", "J"), sizes)
        b.visibility = vis
    if b.frame_ids is not None:
        ids = np.asarray(b.frame_ids)
        if ids.dtype.kind not in "iu":
            _fail("frame_ids", "integer (N,)", f"dtype {ids.dtype}")
        _shape("frame_ids", ids, ("N",), sizes)
        b.frame_ids = ids.astype(np.int64)
    for key in ("subject", "action"):
        if getattr(b, key) is not None:
            setattr(b, key, _as_str(key, getattr(b, key)))
    if b.image_size is not None:
        size = np.asarray(b.image_size)
        if size.dtype.kind not in "iuf":
            _fail("image_size", "int (V, 2) (width, height)", f"dtype {size.dtype}")
        _shape("image_size", size, ("V", 2), sizes)
        if np.any(size < 1) or not np.all(size == np.round(size)):
            _fail("image_size", "positive integer (width, height) per view")
        b.image_size = size.astype(np.int64)
    if b.camera_names is not None:
        names = np.asarray(b.camera_names)
        if names.dtype.kind not in "US":
            _fail("camera_names", "str (V,)", f"dtype {names.dtype}")
        _shape("camera_names", names, ("V",), sizes)
        b.camera_names = names.astype(str)


# --------------------------------------------------------------------------- I/O


def _with_path(e: InputFileError, path) -> InputFileError:
    return InputFileError(path, e.field, e.expected, e.got)


# Largest total of a bundle's arrays read into memory (their sizes are declared in the
# file's .npy headers, checked before anything is read). Raise with IMUPOSE_MAX_BUNDLE_GB.
MAX_BUNDLE_GB = 32.0


def max_bundle_bytes() -> int:
    """The read limit: ``IMUPOSE_MAX_BUNDLE_GB`` (GiB) if set, else :data:`MAX_BUNDLE_GB`."""
    text = os.environ.get("IMUPOSE_MAX_BUNDLE_GB", "")
    try:
        gb = float(text) if text else MAX_BUNDLE_GB
    except ValueError:
        gb = float("nan")
    if not gb > 0:
        raise ImuposeError(f"IMUPOSE_MAX_BUNDLE_GB: expected a positive number of GiB, "
                           f"got {text!r}")
    return int(min(gb, 2.0 ** 60 / 2 ** 30) * 2 ** 30)


def bundle_keys(path: str | os.PathLike | None, names) -> list[str]:
    """The bundle keys among an archive's member ``names``, sorted (unknown keys are left
    out); a missing required key is an :class:`InputFileError` naming it."""
    present = set(names)
    for key in REQUIRED_KEYS:
        if key not in present:
            raise InputFileError(path, f"key {key!r}", "present (required bundle key)",
                                 f"missing; keys are {sorted(present)}")
    return sorted(present & (set(REQUIRED_KEYS) | set(OPTIONAL_KEYS)))


def check_declared_sizes(path: str | os.PathLike, keys, max_bytes: int | None = None) -> int:
    """Read the ``.npy`` header of each member ``keys`` of the ``.npz`` at ``path``
    (shape, dtype; nothing else) and refuse, before any array is allocated, a member
    whose declared size disagrees with the bytes it holds, or a total above
    ``max_bytes`` (default :func:`max_bundle_bytes`). Returns the total in bytes."""
    max_bytes = max_bundle_bytes() if max_bytes is None else int(max_bytes)
    total = 0
    try:
        with zipfile.ZipFile(path) as archive:
            for key in keys:
                info = archive.getinfo(f"{key}.npy")
                with archive.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                            else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read(f)
                    header = f.tell()
                if dtype.hasobject:
                    raise InputFileError(path, f"key {key!r}", "a plain (non-object) array",
                                         f"dtype {dtype}")
                nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
                if nbytes != info.file_size - header:
                    raise InputFileError(
                        path, f"key {key!r}", "an .npy header that matches its data",
                        f"shape {shape} {dtype} = {nbytes} bytes declared, "
                        f"{info.file_size - header} stored")
                total += nbytes
    except InputFileError:
        raise
    except (KeyError, ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise InputFileError(path, "file", "a .npz bundle (numpy.savez)",
                             f"unreadable member headers ({type(e).__name__})") from None
    if total > max_bytes:
        raise InputFileError(
            path, "file", f"arrays of at most {max_bytes / 2 ** 30:g} GiB in total (the read "
            "limit; raise it with IMUPOSE_MAX_BUNDLE_GB=...)",
            f"{total / 2 ** 30:.4g} GiB declared")
    return total


def load_bundle(path: str | os.PathLike) -> Bundle:
    """Read and validate a bundle ``.npz``; raises :class:`InputFileError` on any problem.

    The arrays' declared shapes are checked against their stored bytes and the read limit
    (:func:`check_declared_sizes`) before any of them is read.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file", "an existing .npz bundle", "no such file")
    try:
        archive = np.load(path, allow_pickle=False)
    except Exception as e:  # numpy raises OSError/ValueError/BadZipFile/EOFError here
        raise InputFileError(path, "file", "a .npz bundle (numpy.savez)",
                             f"unreadable ({type(e).__name__})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise InputFileError(path, "file", "a .npz bundle (numpy.savez)", "a single .npy array")
    with archive:
        keys = bundle_keys(path, archive.files)
        check_declared_sizes(path, keys)
        arrays = {}
        for key in keys:
            try:
                arrays[key] = archive[key]
            except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
                # allow_pickle=False: object arrays and truncated members land here.
                raise InputFileError(path, f"key {key!r}", "a plain (non-object) array",
                                     f"unreadable ({type(e).__name__})") from None
    try:
        return Bundle(**arrays)
    except InputFileError as e:
        raise _with_path(e, path) from None


def save_bundle(path: str | os.PathLike, bundle: Bundle, compress: bool = False) -> None:
    """Validate ``bundle`` and write it to ``path`` atomically (temp file + ``os.replace``).

    The file is written exactly at ``path`` (numpy's automatic ``.npz`` suffix is not
    added). ``compress=True`` uses ``np.savez_compressed`` (smaller, slower).
    """
    _validate(bundle)  # fields may have been reassigned since construction
    write_npz(path, bundle.to_arrays(), compress=compress)


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], compress: bool = False):
    """Write ``arrays`` to ``path`` atomically: a crash never leaves a half-written file.

    Through :func:`imupose.io_safety.atomic_output`: never over an input of the running
    command, never over a directory, device or FIFO; a symlink's target is replaced.
    """
    with atomic_output(path, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)
