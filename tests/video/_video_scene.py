"""Tiny synthetic scenes for the video tests: a ring rig, toy motion, tiny videos."""

from __future__ import annotations

import numpy as np

from imupose.detect.base import Backend, Detection, box_affine, points_box
from imupose.geometry.camera import apply_affine, project_points
from imupose.heatmaps import gaussian_heatmaps
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import ring_rig

IMAGE_SIZE = (96, 64)  # (W, H): tiny, H != W


def write_video(path, num_frames: int, size=IMAGE_SIZE, seed: int = 0) -> str:
    """An MJPG .avi of ``num_frames`` noise frames of ``size`` (W, H)."""
    import cv2

    rng = np.random.default_rng(seed)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, tuple(size))
    assert w.isOpened()
    for _ in range(num_frames):
        w.write(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    w.release()
    return str(path)


def rig(num_views: int = 3, size=IMAGE_SIZE):
    cams = ring_rig(num_views, radius_mm=5000.0, target=(1000.0, 0.0, 900.0), image_size=size,
                    focal_px=60.0)
    for i, c in enumerate(cams):
        c.name = f"cam{i + 1:02d}"
    return cams


class TrackBackend(Backend):
    """A fake 2D backend: Gaussians at the known 2D joints of frame ``i`` of its view
    (it counts frames since :meth:`reset`; the images themselves are ignored)."""

    name = "fake"

    def __init__(self, joints_2d: np.ndarray, heatmap_size=(24, 32), sigma: float = 1.5):
        self.skeleton = TOTALCAPTURE16
        self.heatmap_size = heatmap_size
        self.joints_2d = joints_2d  # (T, J, 2) image px
        self.sigma = sigma
        self.i = 0

    def detect(self, image):
        H, W = image.shape[:2]
        x = self.joints_2d[self.i]
        self.i += 1
        box = points_box(x)
        A = box_affine(box, self.heatmap_size, 1.3, (W, H))
        hm = gaussian_heatmaps(apply_affine(x, A), self.heatmap_size, self.sigma)
        return Detection(hm, A, box)

    def reset(self):
        self.i = 0


def projected(cams, poses):
    """``(V, N, J, 2)`` pixels of ``poses`` ``(N, J, 3)`` in each camera."""
    return np.stack([project_points(poses, c.K, c.dist, c.R, c.t) for c in cams])
