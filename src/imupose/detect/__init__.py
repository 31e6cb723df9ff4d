"""2D detection backends (one image -> per-joint heatmaps in a person crop).

``base`` (the :class:`Backend` interface, :class:`Detection`, :func:`make_backend`),
``mediapipe_backend`` (MediaPipe Pose, optional extra ``imupose[mediapipe]``) and
``imupose_backend`` (imupose's own trained network).
"""

from imupose.detect.base import (
    BACKENDS,
    Backend,
    BackendUnavailable,
    Detection,
    box_affine,
    make_backend,
    points_box,
)
from imupose.detect.blazepose import BlazePose, compose, roi_affine
from imupose.detect.mediapipe_backend import LANDMARK_NAMES, MediaPipeBackend, landmarks_to_skeleton

__all__ = [
    "BACKENDS",
    "Backend",
    "BackendUnavailable",
    "BlazePose",
    "Detection",
    "LANDMARK_NAMES",
    "MediaPipeBackend",
    "box_affine",
    "compose",
    "landmarks_to_skeleton",
    "make_backend",
    "points_box",
    "roi_affine",
]
