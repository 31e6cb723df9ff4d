"""Orientation conversions the IMU file formats need (numpy only, scalar-first quaternions).

The formats layer sits below :mod:`imupose.imu` (import-linter layers), so the few
conversions a file format stores are here: rotation matrix <-> quaternion and the Xsens
Euler angles (roll, pitch, yaw in degrees, ``R = Rz(yaw) Ry(pitch) Rx(roll)``, the MT
Manager and Movella DOT convention, checked on the MT Manager export that has all three
outputs side by side, ``MT2022_ACC_GYRO_ROT_ALL_TAB_NAN``).
"""

from __future__ import annotations

import numpy as np

# A file stores 6 decimals; anything farther from unit norm than this is not a rotation.
UNIT_TOLERANCE = 1e-2


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` unit quaternions ``w, x, y, z`` -> ``(..., 3, 3)`` rotation matrices."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return np.stack([np.stack(r, -1) for r in rows], -2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations -> ``(..., 4)`` unit quaternions, ``w >= 0``.

    Of the four ways to read a quaternion off a matrix, the one dividing by the largest
    of ``|w|, |x|, |y|, |z|`` is used, so that 180-degree rotations stay exact too.
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    d21 = R[..., 2, 1] - R[..., 1, 2]
    d02 = R[..., 0, 2] - R[..., 2, 0]
    d10 = R[..., 1, 0] - R[..., 0, 1]
    s01 = R[..., 0, 1] + R[..., 1, 0]
    s02 = R[..., 0, 2] + R[..., 2, 0]
    s12 = R[..., 1, 2] + R[..., 2, 1]
    four_sq = np.stack((1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                        1 - m00 + m11 - m22, 1 - m00 - m11 + m22), -1)  # 4 q_k^2
    cand = np.stack((np.stack((four_sq[..., 0], d21, d02, d10), -1),
                     np.stack((d21, four_sq[..., 1], s01, s02), -1),
                     np.stack((d02, s01, four_sq[..., 2], s12), -1),
                     np.stack((d10, s02, s12, four_sq[..., 3]), -1)), -2)  # row k = 4 q_k q
    best = np.argmax(np.nan_to_num(four_sq, nan=0.0), axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def euler_deg_to_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Xsens Euler angles (degrees) -> ``(..., 4)`` quaternions, ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    hr, hp, hy = (np.radians(np.asarray(a, dtype=np.float64)) / 2 for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
    return np.stack((cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                     cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr), -1)


def quat_to_euler_deg(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` unit quaternions -> ``(..., 3)`` roll, pitch, yaw degrees (inverse of
    :func:`euler_deg_to_quat`; pitch in [-90, 90])."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(np.stack((roll, pitch, yaw), -1))


def matrix_problem(R: np.ndarray) -> str | None:
    """Why the ``(3, 3)`` ``R`` is not a rotation (None if it is one to the file's precision)."""
    if not np.isfinite(R).all():
        return "finite numbers"
    if np.abs(R @ R.T - np.eye(3)).max() > UNIT_TOLERANCE or np.linalg.det(R) < 0:
        return "a rotation matrix (orthonormal, det +1)"
    return None
