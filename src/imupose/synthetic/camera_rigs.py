r"""Camera rigs: a look-at constructor, synthetic rings of cameras, the shipped H36M rig.

OpenCV camera axes: x right, y down, z forward (along the optical axis). A camera at
``eye`` looking at ``target`` with world ``up`` has rows of ``R`` (world -> camera)::

    z = (target - eye) / |target - eye|,  x = z × up / |z × up|,  y = z × x
    t = -R @ eye
"""

from __future__ import annotations

from importlib import resources

import numpy as np

from imupose.errors import ShapeError
from imupose.geometry.camera import Camera


def look_at(
    eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)
) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera ``R`` ``(3, 3)`` and ``t`` ``(3,)`` (mm) for a camera at ``eye``.

    Args:
        eye, target, up: ``(3,)`` world points / direction (mm).
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    if np.linalg.norm(z) == 0:
        raise ShapeError("look_at: eye and target coincide")
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ShapeError("look_at: viewing direction is parallel to up")
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack((x, y, z))
    return R, -R @ eye


def ring_rig(
    n_views: int,
    radius_mm: float = 4000.0,
    height_mm: float = 1500.0,
    target: np.ndarray = (0.0, 0.0, 1000.0),
    image_size: tuple[int, int] = (1000, 1000),
    focal_px: float = 1150.0,
    dist: np.ndarray | None = None,
    up: np.ndarray = (0.0, 0.0, 1.0),
) -> list[Camera]:
    """``n_views`` cameras evenly on a horizontal circle, all looking at ``target``.

    ``up`` is the world up axis (z here; H36M's world is z-up too). The principal point
    is the image centre ``((W - 1) / 2, (H - 1) / 2)`` (pixel centres at integers).
    """
    if n_views < 1:
        raise ShapeError(f"ring_rig: n_views must be >= 1, got {n_views}")
    W, H = image_size
    K = np.array([[focal_px, 0, (W - 1) / 2], [0, focal_px, (H - 1) / 2], [0, 0, 1]])
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    # Two horizontal axes orthogonal to up.
    a = np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    target = np.asarray(target, dtype=np.float64)
    base = target - up * (target @ up)
    cameras = []
    for v in range(n_views):
        phi = 2 * np.pi * v / n_views
        eye = base + radius_mm * (np.cos(phi) * a + np.sin(phi) * b) + height_mm * up
        R, t = look_at(eye, target, up)
        cameras.append(
            Camera(K, np.zeros(5) if dist is None else dist, R, t, image_size, f"ring{v:02d}")
        )
    return cameras


def h36m_cameras(subject: str = "S9") -> list[Camera]:
    """The real Human3.6M 4-camera rig of ``subject`` (``"S1"`` ... ``"S11"``).

    Read from the asset shipped in ``imupose/assets/cameras`` (karfly's MIT-licensed JSON
    of the dataset's calibration), cameras in the dataset's order 54138969, 55011271,
    58860488, 60457274.
    """
    from imupose.formats.calibration.h36m import read_h36m_json

    asset = resources.files("imupose") / "assets" / "cameras" / "h36m-camera-parameters.json"
    with resources.as_file(asset) as path:
        return read_h36m_json(path, subject=subject)
