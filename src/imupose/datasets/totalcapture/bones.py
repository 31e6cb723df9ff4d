r"""IMU bone orientations and limb directions of Total Capture, in the Vicon world frame.

The TotalCapture-Toolbox (``gendb.py``) and the paper's code build each bone's world
orientation from the sensor reading and the two per-sequence calibrations::

    q_bone->world = q_ref ⊗ q_sensor ⊗ conj(q_bone)

``q_sensor`` (``*_Xsens.sensors``) maps the sensor frame to the IMU-inertial frame,
``q_ref`` (``*_calib_imu_ref.txt``) the IMU-inertial frame to the Vicon tracking frame, and
``q_bone`` (``*_calib_imu_bone.txt``) the bone frame to the sensor frame, so its conjugate
takes bone vectors into the sensor frame. The bone's limb axis *in its own frame* is the
BVH ``OFFSET`` of the bone's child joint in ``<action><n>_BlenderZXY_YmZ.bvh`` (the
toolbox's ``bone_info``: e.g. ``L_UpArm`` -> offset of ``LeftForeArm``), so the limb
direction is::

    o_limb = R(q_bone->world) @ offset_child / ||offset_child||     (unit, parent -> child)

Where no BVH is at hand, :func:`limb_axes_from_vicon` calibrates the same local axes from
Vicon positions of (training) frames.
"""

from __future__ import annotations

from os import PathLike

import numpy as np

from imupose.errors import ImuposeError, InputFileError
from imupose.imu.quaternion import quat_conjugate, quat_multiply, quat_wxyz_to_matrix
from imupose.skeleton import TOTALCAPTURE16, Skeleton

from .names import BVH_CHILD_OF_SENSOR, INCH_MM, SENSOR_OF_LIMB
from .xsens import XsensRecording


def limb_sensors(skeleton: Skeleton = TOTALCAPTURE16) -> tuple[str, ...]:
    """The Xsens sensor on each of ``skeleton``'s IMU limbs, in ``imu_limbs`` order."""
    try:
        return tuple(SENSOR_OF_LIMB[tuple(limb)] for limb in skeleton.imu_limbs)
    except KeyError as e:
        raise ImuposeError(f"skeleton {skeleton.name!r}: no Total Capture sensor on {e}") from None


def bone_orientations_world(
    recording: XsensRecording,
    ref: dict[str, np.ndarray],
    bone: dict[str, np.ndarray],
    sensors: tuple[str, ...],
) -> np.ndarray:
    """``(F, L, 4)`` bone -> world quaternions ``q_ref ⊗ q_sensor ⊗ conj(q_bone)``.

    Args:
        recording: the ``.sensors`` file. ref, bone: the two calibration files
            (sensor name -> ``(4,)`` wxyz). sensors: the ``L`` sensors wanted.
    """
    for name, table, what in ((s, t, w) for s in sensors
                              for t, w in ((ref, "calib_imu_ref"), (bone, "calib_imu_bone"))):
        if name not in table:
            raise ImuposeError(f"{what}: no calibration for sensor {name!r}")
    cols = [recording.sensor(s) for s in sensors]
    q_sensor = recording.quat_wxyz[:, cols]  # (F, L, 4)
    q_ref = np.stack([ref[s] for s in sensors])  # (L, 4)
    q_bone = np.stack([bone[s] for s in sensors])  # (L, 4)
    return quat_multiply(quat_multiply(q_ref, q_sensor), quat_conjugate(q_bone))


def limb_axes_from_bvh(path: str | PathLike, sensors: tuple[str, ...]) -> np.ndarray:
    """``(L, 3)`` unit limb axes in each bone's frame: the BVH offsets of the child joints."""
    from imupose.formats.bvh import read_bvh

    clip = read_bvh(path, scale=INCH_MM)
    axes = []
    for s in sensors:
        if s not in BVH_CHILD_OF_SENSOR:
            raise ImuposeError(f"no BVH child joint known for sensor {s!r}")
        child = BVH_CHILD_OF_SENSOR[s]
        if child not in clip.joint_names:
            raise InputFileError(path, "HIERARCHY", f"a joint {child!r} (child of {s})",
                                 "none")
        offset = clip.offsets[clip.index(child)]
        length = np.linalg.norm(offset)
        if not length > 1e-9:
            raise InputFileError(path, f"OFFSET of {child}", "a non-zero bone vector", offset)
        axes.append(offset / length)
    return np.stack(axes)


def limb_directions_world(q_bone_world: np.ndarray, limb_axes: np.ndarray) -> np.ndarray:
    """``(F, L, 3)`` unit limb directions ``R(q) @ axis``; NaN where a reading is missing.

    Args:
        q_bone_world: ``(F, L, 4)`` bone -> world quaternions (wxyz).
        limb_axes: ``(L, 3)`` unit limb axes in the bone frames.
    """
    R = quat_wxyz_to_matrix(q_bone_world)  # (F, L, 3, 3)
    d = np.einsum("flij,lj->fli", R, np.asarray(limb_axes, dtype=np.float64))
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def limb_axes_from_vicon(
    q_bone_world: np.ndarray, joints_3d: np.ndarray, skeleton: Skeleton = TOTALCAPTURE16
) -> np.ndarray:
    """``(L, 3)`` limb axes in the bone frames that best explain Vicon limb directions.

    For each limb, the normalised mean over frames of ``R(q)^T (child - parent)/||·||``;
    frames with a missing reading are skipped. Uses ground truth: calibrate on training
    frames, not on the frames being evaluated.

    Args:
        q_bone_world: ``(F, L, 4)``. joints_3d: ``(F, J, 3)`` mm in ``skeleton`` order.
    """
    pairs = skeleton.imu_limb_indices  # (L, 2)
    d = joints_3d[:, pairs[:, 1]] - joints_3d[:, pairs[:, 0]]  # (F, L, 3)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    R = quat_wxyz_to_matrix(q_bone_world)  # (F, L, 3, 3)
    local = np.einsum("flji,flj->fli", R, d)  # R^T d
    mean = np.nanmean(local, axis=0)  # (L, 3)
    return mean / np.linalg.norm(mean, axis=-1, keepdims=True)


def direction_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(...)`` angle in degrees between ``(..., 3)`` direction arrays (NaN propagates)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))
