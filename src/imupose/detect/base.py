r"""2D detection backends: one image in, per-joint heatmaps in a person crop out.

A backend is any object with the :class:`Backend` interface. It sees one BGR ``uint8``
image ``(H, W, 3)`` (OpenCV's channel order) at a time and returns a :class:`Detection`:

    heatmaps            float32 (J, h, w)  non-negative, channel j = joint j of
                                           ``backend.skeleton`` (``totalcapture16``)
    heatmap_from_image  float64 (2, 3)     image pixel -> heatmap pixel affine
    box                 float64 (4,)       person box (x0, y0, x1, y1) image px,
                                           NaN when no person was found

so that a joint decoded at heatmap pixel ``p`` lies at image pixel
``invert_affine(heatmap_from_image) @ (p, 1)`` -- the bundle convention (docs/design.md,
"Conventions"). A
backend may keep state between calls (tracking the person from the previous frame);
:meth:`Backend.reset` forgets it, and the video pipeline uses one backend per view.

Backends are created by name through :func:`make_backend` (``"mediapipe"``,
``"mediapipe-heatmaps"``, ``"imupose"``); a backend whose optional dependency is missing raises
:class:`BackendUnavailable` naming the extra to install.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from imupose.errors import ImuposeError, ShapeError
from imupose.geometry.camera import crop_affine
from imupose.skeleton import Skeleton

# name -> "module:Class"; imported lazily so a missing optional extra breaks only its entry.
BACKENDS: dict[str, str] = {
    "mediapipe": "imupose.detect.mediapipe_backend:MediaPipeBackend",
    "mediapipe-heatmaps": "imupose.detect.heatmap_backend:MediaPipeHeatmapBackend",
    "imupose": "imupose.detect.imupose_backend:ImuposeBackend",
}


class BackendUnavailable(ImuposeError):
    """A backend's optional dependency (or its model file) is not installed."""


@dataclass
class Detection:
    """What a backend found in one image (see the module doc for shapes)."""

    heatmaps: np.ndarray
    heatmap_from_image: np.ndarray
    box: np.ndarray

    def __post_init__(self) -> None:
        self.heatmaps = np.asarray(self.heatmaps, dtype=np.float32)
        self.heatmap_from_image = np.asarray(self.heatmap_from_image, dtype=np.float64)
        self.box = np.asarray(self.box, dtype=np.float64)
        if self.heatmaps.ndim != 3:
            raise ShapeError(f"Detection.heatmaps: expected (J, h, w), got {self.heatmaps.shape}")
        if self.heatmap_from_image.shape != (2, 3):
            raise ShapeError("Detection.heatmap_from_image: expected (2, 3), got "
                             f"{self.heatmap_from_image.shape}")
        if self.box.shape != (4,):
            raise ShapeError(f"Detection.box: expected (4,), got {self.box.shape}")

    @property
    def found(self) -> bool:
        return bool(np.isfinite(self.box).all())


class Backend(ABC):
    """Interface of a 2D backend (see the module doc).

    Attributes:
        name: registry name.
        skeleton: the joints of the heatmap channels.
        heatmap_size: ``(w, h)`` of the returned heatmaps.
        domain_warning: set when the backend knows it is out of its domain on real video
            (e.g. a network trained only on synthetic renders); the video pipeline prints it.
    """

    name: str = ""
    domain_warning: str | None = None
    skeleton: Skeleton
    heatmap_size: tuple[int, int]

    @abstractmethod
    def detect(self, image: np.ndarray) -> Detection:
        """Heatmaps for one BGR ``uint8`` image ``(H, W, 3)``."""

    def reset(self) -> None:  # noqa: B027 - stateless backends need no reset
        """Forget any state carried from earlier images (a new video starts)."""

    def close(self) -> None:  # noqa: B027 - backends without resources need no close
        """Release resources (graphs, sessions)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_image(image: np.ndarray) -> np.ndarray:
    """``image`` as a contiguous ``(H, W, 3)`` uint8 array, else :class:`ShapeError`."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ShapeError(f"image: expected (H, W, 3) uint8 BGR, got {image.shape} {image.dtype}")
    return np.ascontiguousarray(image)


def points_box(points: np.ndarray, weights: np.ndarray | None = None,
               min_weight: float = 0.0) -> np.ndarray:
    """Bounding box ``(x0, y0, x1, y1)`` of the finite ``(P, 2)`` points whose weight is
    above ``min_weight`` (NaN box when none)."""
    ok = np.isfinite(points).all(-1)
    if weights is not None:
        ok &= np.nan_to_num(weights, nan=0.0) > min_weight
    if not ok.any():
        return np.full(4, np.nan)
    p = points[ok]
    return np.concatenate((p.min(0), p.max(0))).astype(np.float64)


def box_affine(box: np.ndarray, out_size: tuple[int, int], margin: float,
               image_size: tuple[int, int]) -> np.ndarray:
    """Image -> ``out_size`` ``(w, h)`` affine of ``box`` grown by ``margin`` (e.g. 1.25 =
    25 % larger), kept at the crop's aspect ratio (:func:`crop_affine`). A NaN box gives
    the whole image ``image_size`` ``(W, H)``."""
    box = np.asarray(box, dtype=np.float64)
    if not np.isfinite(box).all():
        W, H = image_size
        box = np.array([-0.5, -0.5, W - 0.5, H - 0.5])
        margin = 1.0
    centre = (box[:2] + box[2:]) / 2
    size = np.maximum(box[2:] - box[:2], 1.0) * margin
    return crop_affine(centre, size, tuple(int(s) for s in out_size))


def make_backend(name: str, **options) -> Backend:
    """Create the backend called ``name`` with its keyword ``options``."""
    if name not in BACKENDS:
        raise ImuposeError(f"unknown 2D backend {name!r}; available: {sorted(BACKENDS)}")
    module, cls = BACKENDS[name].split(":")
    return getattr(importlib.import_module(module), cls)(**options)
