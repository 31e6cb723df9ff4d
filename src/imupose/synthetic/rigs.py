"""Camera rigs for synthetic scenes, chosen by a short spec string.

``"h36m:S9"`` is the real Human3.6M 4-camera rig of subject S9 (world Z up, mm, floor at
z = 0: the camera centres are 1.48-1.59 m above it); ``"ring:V"`` is ``V`` cameras evenly on
a circle (:class:`RingConfig`), also Z up with the floor at z = 0. Every rig of this module
shares that world convention, so the synthetic motion is placed the same way on all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imupose.errors import ImuposeError
from imupose.geometry.camera import Camera
from imupose.synthetic.camera_rigs import h36m_cameras, ring_rig

WORLD_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class RingConfig:
    """A generated ring of cameras looking at the capture volume.

    Attributes:
        radius_mm: horizontal distance of every camera from the ring's centre.
        height_mm: camera height above the floor.
        target_height_mm: height of the point all cameras look at (above the ring centre).
        focal_px: focal length in pixels (square pixels, principal point at the centre).
        image_size: ``(width, height)`` of the full images.
    """

    radius_mm: float = 4500.0
    height_mm: float = 1600.0
    target_height_mm: float = 900.0
    focal_px: float = 1150.0
    image_size: tuple[int, int] = (1000, 1000)


def make_rig(spec: str, ring: RingConfig = RingConfig()) -> list[Camera]:
    """Cameras for ``spec``: ``"h36m:S1"`` ... ``"h36m:S11"`` or ``"ring:V"`` (V >= 2)."""
    kind, _, arg = spec.partition(":")
    kind = kind.strip().lower()
    if kind == "h36m":
        subject = arg.strip() or "S9"
        try:
            return h36m_cameras(subject)
        except (KeyError, ValueError) as e:
            raise ImuposeError(
                f"rig {spec!r}: unknown Human3.6M subject {subject!r} ({e})"
            ) from None
    if kind == "ring":
        try:
            V = int(arg)
        except ValueError:
            raise ImuposeError(f"rig {spec!r}: expected 'ring:V' with an integer V") from None
        if V < 2:
            raise ImuposeError(f"rig {spec!r}: a ring needs at least 2 cameras")
        return ring_rig(
            V, radius_mm=ring.radius_mm, height_mm=ring.height_mm,
            target=(0.0, 0.0, ring.target_height_mm), image_size=ring.image_size,
            focal_px=ring.focal_px, up=WORLD_UP,
        )
    raise ImuposeError(f"rig {spec!r}: expected 'h36m:SUBJECT' or 'ring:V'")


def capture_center(cameras: list[Camera]) -> np.ndarray:
    """``(3,)`` floor point (z = 0) below the point closest to all optical axes, mm.

    The least-squares point ``argmin_x sum_v |P_v (x - C_v)|^2`` with ``P_v = I - d_v d_v^T``
    (``d_v`` the optical axis, ``C_v`` the centre) is where the cameras look; its floor
    projection is where the synthetic person is centred. For Human3.6M S9 it is
    (52, 372, 0): the cameras look at roughly the world origin.
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in cameras:
        d = cam.R[2]  # optical axis in the world (third row of R)
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.center
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    return x - WORLD_UP * (x @ WORLD_UP)
