r"""Pinhole cameras with OpenCV lens distortion: the one projection imupose uses.

ORN's fusion layer, ORPSM's unary term, triangulation, the renderer and the readers all
go through :func:`project_points`, so there is exactly one camera model in the project.

Conventions (docs/design.md), millimetres and pixels::

    x_cam = R @ x_world + t                        world -> camera
    x' = X / Z,   y' = Y / Z,   r2 = x'^2 + y'^2   perspective division
    radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3         dist = (k1, k2, p1, p2, k3)
    x'' = x' radial + 2 p1 x' y' + p2 (r2 + 2 x'^2)
    y'' = y' radial + p1 (r2 + 2 y'^2) + 2 p2 x' y'
    (u, v, 1) = K @ (x'', y'', 1)                  image pixel, (x, y) = (column, row)
    (a, b)    = A @ (u, v, 1)                      A: 2x3 affine image -> crop/heatmap

Pixel centres sit at integer coordinates; a crop of the box ``[c - s/2, c + s/2]`` onto
``W`` output pixels maps the box edges to ``-0.5`` and ``W - 0.5``.

Every function takes torch tensors with any leading batch dims (broadcast between
arguments) and keeps their device and dtype; numpy arrays are accepted too and are
computed in float64 and returned as numpy.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import torch

from imupose.errors import ShapeError, check_shape

# --------------------------------------------------------------------------- numpy in/out


def numpy_compatible(fn):
    """Let a torch function take numpy arrays: they go in as float64, come out as numpy."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        uses_numpy = any(isinstance(a, np.ndarray) for a in (*args, *kwargs.values()))
        if not uses_numpy:
            return fn(*args, **kwargs)

        def to_t(a):
            if not isinstance(a, np.ndarray):
                return a
            a = np.asarray(a, dtype=np.float64)
            # torch warns on (and may write through) read-only views, e.g. np.broadcast_to.
            return torch.from_numpy(a if a.flags.writeable else a.copy())

        out = fn(*[to_t(a) for a in args], **{k: to_t(v) for k, v in kwargs.items()})
        if isinstance(out, tuple):
            return tuple(o.numpy() if isinstance(o, torch.Tensor) else o for o in out)
        return out.numpy() if isinstance(out, torch.Tensor) else out

    return wrapper


# --------------------------------------------------------------------------- projection


@numpy_compatible
def world_to_camera(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``x_cam = R x_world + t``.

    Args:
        points: ``(..., P, 3)`` world points (mm).
        R: ``(..., 3, 3)`` world-to-camera rotation.
        t: ``(..., 3)`` translation (mm).
    Returns:
        ``(..., P, 3)`` camera-frame points.
    """
    return points @ R.transpose(-1, -2) + t.unsqueeze(-2)


@numpy_compatible
def camera_to_world(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`world_to_camera`: ``x_world = R^T (x_cam - t)``, ``(..., P, 3)``."""
    return (points - t.unsqueeze(-2)) @ R


@numpy_compatible
def distort(xy: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """Apply OpenCV distortion to normalised image coordinates.

    Args:
        xy: ``(..., P, 2)`` undistorted ``(x', y')``.
        dist: ``(..., 5)`` ``(k1, k2, p1, p2, k3)``.
    Returns:
        ``(..., P, 2)`` distorted ``(x'', y'')``.
    """
    k1, k2, p1, p2, k3 = (dist[..., i : i + 1] for i in range(5))  # each (..., 1)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return torch.stack((xd, yd), dim=-1)


@numpy_compatible
def undistort(
    xy_distorted: torch.Tensor, dist: torch.Tensor, iterations: int = 20, tol: float = 1e-10
) -> torch.Tensor:
    """Invert :func:`distort` by Gauss-Newton from the distorted point.

    Args:
        xy_distorted: ``(..., P, 2)`` distorted normalised coordinates.
        dist: ``(..., 5)``.
        iterations: at most this many Newton steps.
        tol: stop after the step at which every finite residual was below ``tol`` (at
            least 8 machine epsilons of the dtype); the step is exact Newton, so the error
            left is ~``tol**2``. ``tol=0`` always runs ``iterations`` steps.
    Returns:
        ``(..., P, 2)`` undistorted ``(x', y')`` with ``distort(result) == xy_distorted``.
    """
    k1, k2, p1, p2, k3 = (dist[..., i : i + 1] for i in range(5))
    xy = xy_distorted.clone()
    stop_at = max(tol, 8 * torch.finfo(xy.dtype).eps) if xy.is_floating_point() else tol
    for _ in range(iterations):
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        ex = xd - xy_distorted[..., 0]
        ey = yd - xy_distorted[..., 1]
        # Jacobian of (xd, yd) w.r.t. (x, y).
        a = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        b = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        d = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        det = a * d - b * b
        det = torch.where(det.abs() < 1e-12, torch.full_like(det, 1e-12), det)
        xy = xy - torch.stack(((d * ex - b * ey) / det, (a * ey - b * ex) / det), dim=-1)
        # NaN inputs (missing points) compare False and so never hold the loop open.
        if tol > 0 and not bool((torch.maximum(ex.abs(), ey.abs()) > stop_at).any()):
            break
    return xy


@numpy_compatible
def apply_affine(points: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
    """``A @ (x, y, 1)`` for ``points`` ``(..., P, 2)`` and ``A`` ``(..., 2, 3)``."""
    return points @ A[..., :, :2].transpose(-1, -2) + A[..., :, 2].unsqueeze(-2)


@numpy_compatible
def invert_affine(A: torch.Tensor) -> torch.Tensor:
    """Inverse of a ``(..., 2, 3)`` affine, as ``(..., 2, 3)``."""
    M = torch.linalg.inv(A[..., :, :2])
    return torch.cat((M, -(M @ A[..., :, 2:])), dim=-1)


@numpy_compatible
def camera_to_pixel(
    points_cam: torch.Tensor, K: torch.Tensor, dist: torch.Tensor
) -> torch.Tensor:
    """Camera-frame points ``(..., P, 3)`` -> distorted image pixels ``(..., P, 2)``.

    Points at or behind the camera (``Z <= 0``) give non-finite or meaningless pixels;
    callers that can meet them mask on ``Z`` (see :func:`project_points`).
    """
    xy = points_cam[..., :2] / points_cam[..., 2:3]
    xy = distort(xy, dist)
    return xy @ K[..., :2, :2].transpose(-1, -2) + K[..., :2, 2].unsqueeze(-2)


@numpy_compatible
def project_points(
    points: torch.Tensor,
    K: torch.Tensor,
    dist: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    affine: torch.Tensor | None = None,
) -> torch.Tensor:
    """World points -> camera -> distortion -> image pixel [-> crop/heatmap pixel].

    Args:
        points: ``(..., P, 3)`` world points, mm.
        K: ``(..., 3, 3)``, dist: ``(..., 5)``, R: ``(..., 3, 3)``, t: ``(..., 3)``.
        affine: optional ``(..., 2, 3)`` image -> heatmap affine.
    Returns:
        ``(..., P, 2)`` pixels ``(x, y)``; NaN for points with camera depth ``Z <= 0``.
    """
    cam = world_to_camera(points, R, t)
    uv = camera_to_pixel(cam, K, dist)
    if affine is not None:
        uv = apply_affine(uv, affine)
    in_front = (cam[..., 2:3] > 0).expand_as(uv)
    return torch.where(in_front, uv, torch.full_like(uv, float("nan")))


@numpy_compatible
def pixel_to_normalized(
    pixels: torch.Tensor, K: torch.Tensor, dist: torch.Tensor, affine: torch.Tensor | None = None
) -> torch.Tensor:
    """Pixels ``(..., P, 2)`` -> undistorted normalised coordinates ``(x', y')``, ``(..., P, 2)``.

    A camera-frame point at depth ``Z`` on that pixel's ray is ``Z * (x', y', 1)``.
    ``affine`` (``(..., 2, 3)``, image -> heatmap), when given, says ``pixels`` are heatmap
    pixels.
    """
    if affine is not None:
        pixels = apply_affine(pixels, invert_affine(affine))
    Kinv = torch.linalg.inv(K)
    xy_d = pixels @ Kinv[..., :2, :2].transpose(-1, -2) + Kinv[..., :2, 2].unsqueeze(-2)
    return undistort(xy_d, dist)


@numpy_compatible
def pixel_to_ray(
    pixels: torch.Tensor,
    K: torch.Tensor,
    dist: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    affine: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Back-project pixels to world rays.

    Args:
        pixels: ``(..., P, 2)`` image (or, with ``affine``, heatmap) pixels.
    Returns:
        ``origin`` ``(..., 1, 3)`` camera centre in the world, and ``direction``
        ``(..., P, 3)`` unit world-frame ray directions.
    """
    xy = pixel_to_normalized(pixels, K, dist, affine)
    d_cam = torch.cat((xy, torch.ones_like(xy[..., :1])), dim=-1)  # (..., P, 3)
    d_world = d_cam @ R  # R^T d, row-vector form
    origin = camera_to_world(torch.zeros_like(t).unsqueeze(-2), R, t)  # (..., 1, 3)
    return origin, d_world / d_world.norm(dim=-1, keepdim=True)


# --------------------------------------------------------------------------- crops


@numpy_compatible
def crop_affine(
    center: torch.Tensor, box_size: torch.Tensor, out_size: tuple[int, int]
) -> torch.Tensor:
    """Affine mapping the image box around ``center`` onto an ``out_size`` crop.

    The box is grown (never shrunk) to the crop's aspect ratio, as SimpleBaseline does.

    Args:
        center: ``(..., 2)`` box centre, image pixels.
        box_size: ``(..., 2)`` box width and height, image pixels.
        out_size: ``(W, H)`` of the crop or heatmap.
    Returns:
        ``(..., 2, 3)`` affine image pixel -> crop pixel.
    """
    W, H = out_size
    w = torch.maximum(box_size[..., 0], box_size[..., 1] * W / H)
    s = W / w  # crop pixels per image pixel, isotropic
    zero = torch.zeros_like(s)
    tx = (W / 2 - 0.5) - s * center[..., 0]
    ty = (H / 2 - 0.5) - s * center[..., 1]
    row0 = torch.stack((s, zero, tx), dim=-1)
    row1 = torch.stack((zero, s, ty), dim=-1)
    return torch.stack((row0, row1), dim=-2)


@numpy_compatible
def scale_affine(
    A: torch.Tensor, in_size: tuple[int, int], out_size: tuple[int, int]
) -> torch.Tensor:
    """Compose ``A`` (-> ``in_size`` crop) with the resize of that crop to ``out_size``.

    E.g. a 256x256 image crop to its 64x64 heatmap: ``scale_affine(A, (256, 256), (64, 64))``.
    """
    sx, sy = out_size[0] / in_size[0], out_size[1] / in_size[1]
    S = torch.tensor(
        [[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]], dtype=A.dtype, device=A.device
    )
    offset = torch.cat((torch.zeros_like(S[:, :2]), S[:, 2:]), dim=1)  # (2, 3)
    return S[:, :2] @ A + offset


@numpy_compatible
def root_box(
    root: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, box_mm: float = 2000.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """The Total Capture / H36M toolbox person box: ``box_mm`` square at the root's depth.

    The toolbox offsets the camera-frame root by ``±box_mm/2`` in X and Y and projects the
    two corners without distortion.

    Args:
        root: ``(..., 3)`` root joint, world mm. K, R: ``(..., 3, 3)``; t: ``(..., 3)``.
    Returns:
        ``center`` ``(..., 2)`` and ``size`` ``(..., 2)`` (width, height) in image pixels.
    """
    cam = world_to_camera(root.unsqueeze(-2), R, t)  # (..., 1, 3)
    offset = torch.tensor([box_mm / 2, box_mm / 2, 0.0], dtype=cam.dtype, device=cam.device)
    corners = torch.cat((cam - offset, cam + offset), dim=-2)  # (..., 2, 3)
    xy = corners[..., :2] / corners[..., 2:3]
    uv = xy @ K[..., :2, :2].transpose(-1, -2) + K[..., :2, 2].unsqueeze(-2)  # (..., 2, 2)
    return (uv[..., 0, :] + uv[..., 1, :]) / 2, (uv[..., 1, :] - uv[..., 0, :]).abs()


# --------------------------------------------------------------------------- Camera


def is_rotation(R: np.ndarray, tol: float = 1e-5) -> bool:
    """True if ``R`` ``(3, 3)`` is orthonormal with determinant +1 (within ``tol``)."""
    R = np.asarray(R, dtype=np.float64)
    return (
        R.shape == (3, 3)
        and bool(np.all(np.isfinite(R)))
        and np.allclose(R @ R.T, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1) < tol
    )


@dataclass
class Camera:
    """One calibrated camera (OpenCV model, world -> camera ``x_cam = R x + t``, mm).

    Attributes:
        K: ``(3, 3)`` intrinsics. dist: ``(5,)`` ``(k1, k2, p1, p2, k3)``.
        R: ``(3, 3)`` world -> camera rotation. t: ``(3,)`` mm.
        image_size: ``(width, height)`` in pixels.
        name: camera identifier (serial number, ``cam01`` ...).
    """

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: tuple[int, int] = (1000, 1000)
    name: str = ""
    extra: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if self.dist.size < 5:  # readers with fewer coefficients pad with zeros
            self.dist = np.concatenate((self.dist, np.zeros(5 - self.dist.size)))
        check_shape(f"camera {self.name!r} dist", self.dist, (5,))
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        if not is_rotation(self.R):
            raise ShapeError(f"camera {self.name!r}: R is not a rotation matrix")
        if not np.all(np.isfinite(self.K)) or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ShapeError(f"camera {self.name!r}: K needs finite positive focal lengths")

    @property
    def center(self) -> np.ndarray:
        """``(3,)`` camera centre in the world, ``C = -R^T t``."""
        return -self.R.T @ self.t

    def project(self, points: np.ndarray, affine: np.ndarray | None = None) -> np.ndarray:
        """``(..., P, 3)`` world points -> ``(..., P, 2)`` pixels (see :func:`project_points`)."""
        return project_points(np.asarray(points), self.K, self.dist, self.R, self.t, affine)

    def pixel_to_ray(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(..., P, 2)`` pixels -> world ray origin ``(1, 3)`` and unit directions."""
        return pixel_to_ray(np.asarray(pixels), self.K, self.dist, self.R, self.t)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "image_size": list(self.image_size),
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        return cls(
            K=d["K"], dist=d["dist"], R=d["R"], t=d["t"],
            image_size=tuple(d.get("image_size", (1000, 1000))), name=str(d.get("name", "")),
        )


def cameras_to_arrays(cameras: list[Camera]) -> dict[str, np.ndarray]:
    """Stack a rig into the bundle's arrays ``K (V,3,3), dist (V,5), R (V,3,3), t (V,3)``."""
    return {
        "K": np.stack([c.K for c in cameras]),
        "dist": np.stack([c.dist for c in cameras]),
        "R": np.stack([c.R for c in cameras]),
        "t": np.stack([c.t for c in cameras]),
    }


def cameras_from_arrays(
    K: np.ndarray,
    dist: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    image_sizes: list[tuple[int, int]] | None = None,
    names: list[str] | None = None,
) -> list[Camera]:
    """Inverse of :func:`cameras_to_arrays`."""
    V = len(K)
    image_sizes = image_sizes or [(1000, 1000)] * V
    names = names or [f"cam{v}" for v in range(V)]
    return [Camera(K[v], dist[v], R[v], t[v], image_sizes[v], names[v]) for v in range(V)]
