r"""A calibrated camera rig as one value: :class:`Rig` (names, K, dist, R, t, image sizes).

In the spirit of aniposelib's ``CameraGroup``: the ``V`` cameras that watch one scene,
stacked into arrays, with the operations every algorithm needs (project, triangulate,
tensors for a network). Algorithms take a ``Rig`` where they used to take the four loose
arrays ``K, dist, R, t``; batched network code (:class:`~imupose.fusion.OrientationFusion`)
keeps per-sample tensors and gets them from :meth:`Rig.to_tensors`.

The camera model, the same for every view (that of :mod:`imupose.geometry.camera`;
millimetres, pixels, ``x`` = column, ``y`` = row)::

    x_cam = R_v x_world + t_v                      world -> camera v (R_v a rotation)
    x' = X / Z,  y' = Y / Z,  r2 = x'^2 + y'^2     pinhole
    radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3         OpenCV distortion,
    x'' = x' radial + 2 p1 x' y' + p2 (r2 + 2 x'^2)      dist_v = (k1, k2, p1, p2, k3)
    y'' = y' radial + p1 (r2 + 2 y'^2) + 2 p2 x' y'
    (u, v, 1) = K_v (x'', y'', 1)                  image pixel
    C_v = -R_v^T t_v                               camera centre in the world

Fields (all validated at construction; a wrong one raises
:class:`~imupose.errors.ShapeError` naming the field and the expected shape)::

    names       str     (V,)         camera identifiers (serial numbers, "cam0", ...)
    K           float64 (V, 3, 3)    intrinsics, fx, fy > 0, last row (0, 0, 1)
    dist        float64 (V, 5)       (k1, k2, p1, p2, k3)
    R           float64 (V, 3, 3)    world -> camera rotations
    t           float64 (V, 3)       mm
    image_size  int64   (V, 2)       (width, height) in pixels, or None (unknown)

The arrays are private read-only copies: a ``Rig`` never changes after construction.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from imupose.errors import ShapeError
from imupose.geometry.camera import Camera, project_points
from imupose.geometry.triangulate import triangulate, triangulate_ransac

# |R R^T - I| and |det R - 1| allowed (rotations stored in float32 or printed to 6 digits).
ROTATION_TOLERANCE = 1e-4

_DEFAULT_IMAGE_SIZE = (1000, 1000)  # what a Camera gets when the rig does not know


def default_names(num_views: int) -> tuple[str, ...]:
    """``("cam0", "cam1", ...)``: the names of cameras nobody named."""
    return tuple(f"cam{v}" for v in range(num_views))


def _spell(shape: tuple) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _float_field(name: str, value, shape: tuple) -> np.ndarray:
    """``value`` as a read-only float64 copy of ``shape`` (``"V"`` = the rig's size)."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ShapeError(f"Rig.{name}: expected a float array of shape {_spell(shape)}, got "
                         f"{type(value).__name__}") from None
    if a.ndim != len(shape) or any(isinstance(w, int) and g != w
                                   for g, w in zip(a.shape, shape)):
        raise ShapeError(f"Rig.{name}: expected shape {_spell(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ShapeError(f"Rig.{name}: expected finite values, got "
                         f"{int(a.size - np.isfinite(a).sum())} NaN/inf entries")
    a.setflags(write=False)
    return a


def _is_rotation(R: np.ndarray) -> np.ndarray:
    """``(V,)`` bool: which ``(V, 3, 3)`` matrices are rotations within the tolerance."""
    eye = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    return (eye < ROTATION_TOLERANCE) & (np.abs(np.linalg.det(R) - 1) < ROTATION_TOLERANCE)


@dataclass(frozen=True, eq=False, repr=False)  # arrays: compare fields with np.array_equal
class Rig:
    """``V`` calibrated cameras (module doc for the model and the fields).

    Build one from arrays (``Rig(names, K, dist, R, t, image_size)`` or
    :meth:`from_arrays`, which names unnamed cameras ``cam0..``) or from
    :class:`~imupose.geometry.camera.Camera` objects (:meth:`from_cameras`).
    """

    names: tuple[str, ...]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: np.ndarray | None = None

    def __post_init__(self) -> None:
        K = _float_field("K", self.K, ("V", 3, 3))
        V = K.shape[0]
        if V < 1:
            raise ShapeError("Rig.K: expected shape (V, 3, 3) with V >= 1 views, got (0, 3, 3)")
        if np.any(K[:, 0, 0] <= 0) or np.any(K[:, 1, 1] <= 0) or not np.allclose(
                K[:, 2], [0.0, 0.0, 1.0]):
            raise ShapeError("Rig.K: expected (V, 3, 3) intrinsics with fx, fy > 0 and last "
                             "row (0, 0, 1)")
        dist = _float_field("dist", self.dist, (V, 5))
        R = _float_field("R", self.R, (V, 3, 3))
        bad = np.flatnonzero(~_is_rotation(R)).tolist()
        if bad:
            raise ShapeError(f"Rig.R: expected (V, 3, 3) rotation matrices (R R^T = I, "
                             f"det R = +1), got a non-rotation for view(s) {bad}")
        t = _float_field("t", self.t, (V, 3))
        names = self.names
        if isinstance(names, str) or not isinstance(names, Sequence | np.ndarray):
            raise ShapeError(f"Rig.names: expected {V} strings (V,), got "
                             f"{type(names).__name__}")
        names = tuple(names)
        if len(names) != V or not all(isinstance(n, str | np.str_) for n in names):
            raise ShapeError(f"Rig.names: expected shape ({V},) str (V = {V} from K), got "
                             f"{len(names)} entries of {sorted({type(n).__name__ for n in names})}")
        size = self.image_size
        if size is not None:
            size = np.array(size)
            if size.dtype.kind not in "iuf" or size.shape != (V, 2) or not (
                    np.all(np.isfinite(size)) and np.all(size >= 1)
                    and np.all(size == np.round(size))):
                raise ShapeError(f"Rig.image_size: expected shape ({V}, 2) positive integer "
                                 f"(width, height), or None; got shape {size.shape} "
                                 f"dtype {size.dtype}")
            size = size.astype(np.int64)
            size.setflags(write=False)
        for field, value in (("names", tuple(str(n) for n in names)), ("K", K), ("dist", dist),
                             ("R", R), ("t", t), ("image_size", size)):
            object.__setattr__(self, field, value)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(cls, K, dist, R, t, image_size=None, names=None) -> Rig:
        """A rig from the four arrays (``names`` default to ``cam0..``)."""
        V = int(np.shape(K)[0]) if np.ndim(K) >= 1 else 0
        return cls(default_names(V) if names is None else names, K, dist, R, t, image_size)

    @classmethod
    def from_cameras(cls, cameras: Sequence[Camera]) -> Rig:
        """A rig from :class:`Camera` objects, keeping their names and image sizes."""
        cameras = list(cameras)
        if not cameras:
            raise ShapeError("Rig.from_cameras: expected at least one camera, got none")
        return cls(
            names=tuple(c.name for c in cameras),
            K=np.stack([c.K for c in cameras]), dist=np.stack([c.dist for c in cameras]),
            R=np.stack([c.R for c in cameras]), t=np.stack([c.t for c in cameras]),
            image_size=np.array([c.image_size for c in cameras], dtype=np.int64),
        )

    def cameras(self) -> list[Camera]:
        """The rig as ``V`` :class:`Camera` objects (1000x1000 images when not known)."""
        sizes = ([_DEFAULT_IMAGE_SIZE] * self.num_views if self.image_size is None
                 else [tuple(int(x) for x in s) for s in self.image_size])
        return [Camera(self.K[v], self.dist[v], self.R[v], self.t[v], sizes[v], self.names[v])
                for v in range(self.num_views)]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``{"K", "dist", "R", "t"}`` (the bundle's keys), as writable copies."""
        return {"K": self.K.copy(), "dist": self.dist.copy(), "R": self.R.copy(),
                "t": self.t.copy()}

    def subset(self, views) -> Rig:
        """The rig of the views selected by ``views``: int indices, a ``(V,)`` bool mask or
        camera names (in the order given)."""
        index = self.view_indices(views)
        size = None if self.image_size is None else self.image_size[index]
        return Rig(tuple(self.names[i] for i in index), self.K[index], self.dist[index],
                   self.R[index], self.t[index], size)

    def view_indices(self, views) -> np.ndarray:
        """``(V',)`` int64 view indices of ``views`` (as :meth:`subset` takes them)."""
        V = self.num_views
        if isinstance(views, str) or np.ndim(views) != 1:
            raise ShapeError(f"Rig.subset: expected a sequence of view indices, a ({V},) bool "
                             f"mask or camera names, got {views!r}"[:200])
        items = list(views) if not isinstance(views, np.ndarray) else views.tolist()
        if items and all(isinstance(v, str) for v in items):
            missing = [v for v in items if v not in self.names]
            if missing:
                raise ShapeError(f"Rig.subset: no camera named {missing}; cameras are "
                                 f"{list(self.names)}")
            ambiguous = [v for v in items if self.names.count(v) > 1]
            if ambiguous:
                raise ShapeError(f"Rig.subset: camera name(s) {ambiguous} name several views")
            return np.array([self.names.index(v) for v in items], dtype=np.int64)
        index = np.asarray(views)
        if index.dtype == bool:
            if index.shape != (V,):
                raise ShapeError(f"Rig.subset: expected a bool mask of shape ({V},), got "
                                 f"{index.shape}")
            index = np.flatnonzero(index)
        if index.ndim != 1 or (index.size and index.dtype.kind not in "iu"):
            raise ShapeError(f"Rig.subset: expected view indices (V',), a ({V},) bool mask or "
                             f"camera names, got {items!r}"[:200])
        index = index.astype(np.int64)
        if index.size == 0:
            raise ShapeError("Rig.subset: expected at least one view, got none")
        if index.min() < -V or index.max() >= V:
            raise ShapeError(f"Rig.subset: view indices in [0, {V}), got {index.tolist()}")
        return index % V

    # ------------------------------------------------------------------ properties
    @property
    def num_views(self) -> int:
        return int(self.K.shape[0])

    def centres(self) -> np.ndarray:
        """``(V, 3)`` camera centres in the world, ``C = -R^T t`` (mm)."""
        return -np.einsum("vji,vj->vi", self.R, self.t)

    def to_tensors(self, dtype: torch.dtype = torch.float64,
                   device: str | torch.device | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(K (V,3,3), dist (V,5), R (V,3,3), t (V,3))`` as new tensors of ``dtype`` on
        ``device`` (the arguments of the array-level functions and network layers)."""
        return tuple(torch.tensor(a, dtype=dtype, device=device)
                     for a in (self.K, self.dist, self.R, self.t))

    # ------------------------------------------------------------------ geometry
    def _like(self, x):
        """The four arrays in the form ``x`` is in: numpy, or tensors of its dtype/device."""
        if isinstance(x, torch.Tensor):
            return self.to_tensors(x.dtype, x.device)
        return self.K, self.dist, self.R, self.t

    def project(self, points, affine=None):
        """World points into every view (:func:`~imupose.geometry.camera.project_points`).

        Args:
            points: ``(..., J, 3)`` world mm (numpy, or a tensor: computed in its dtype
                and on its device).
            affine: optional ``(..., V, 2, 3)`` image -> heatmap/crop affines.
        Returns:
            ``(..., V, J, 2)`` pixels ``(x, y)``; NaN behind a camera.
        """
        if np.ndim(points) < 2 or np.shape(points)[-1] != 3:
            raise ShapeError(f"points: expected shape (..., J, 3), got {tuple(np.shape(points))}")
        if not isinstance(points, torch.Tensor):
            points = np.asarray(points, dtype=np.float64)
        elif not points.is_floating_point():
            points = points.double()
        # (..., 1, J, 3): broadcast over the views
        return project_points(points[..., None, :, :], *self._like(points), affine)

    def triangulate(self, pixels, confidence=None, *, ransac: bool = False, **options):
        """Triangulate ``(..., V, P, 2)`` image pixels into ``(..., P, 3)`` world mm.

        :func:`~imupose.geometry.triangulate.triangulate` (``ransac=False``: the
        confidence-weighted DLT) or :func:`~imupose.geometry.triangulate.triangulate_ransac`
        with this rig, with their semantics: NaN where fewer than two usable views, the
        cheirality and ``min_ray_angle_deg`` conditions, ``return_diagnostics`` and the
        other ``options`` of those functions. Numpy in, numpy out; tensors stay tensors.
        """
        if np.ndim(pixels) >= 3 and np.shape(pixels)[-3] != self.num_views:
            raise ShapeError(f"pixels: expected shape (..., {self.num_views}, P, 2) for this "
                             f"{self.num_views}-view rig, got {tuple(np.shape(pixels))}")
        solve = triangulate_ransac if ransac else triangulate
        if isinstance(pixels, torch.Tensor):
            return solve(pixels, *self.to_tensors(torch.float64, pixels.device),
                         confidence=confidence, **options)
        pixels = np.asarray(pixels, dtype=np.float64)
        if confidence is not None and not isinstance(confidence, torch.Tensor):
            confidence = np.asarray(confidence, dtype=np.float64)
        return solve(pixels, self.K, self.dist, self.R, self.t, confidence=confidence,
                     **options)

    def __repr__(self) -> str:
        known = "" if self.image_size is None else ", image sizes known"
        return f"Rig({self.num_views} views: {', '.join(self.names)}{known})"
