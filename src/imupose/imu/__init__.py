"""Inertial sensors: quaternion maths, calibration to limb directions, simulation.

An IMU limb direction is a unit vector parent -> child in the world frame (DESIGN.md);
quaternions are scalar-first ``(w, x, y, z)``.
"""

from imupose.imu.calibration import (
    ImuCalibration,
    limb_dirs_from_sensor_quats,
    sensor_quats_from_bones,
)
from imupose.imu.directions import LimbDirections
from imupose.imu.quaternion import (
    axis_angle_to_quat_wxyz,
    matrix_to_quat_wxyz,
    quat_angle_between,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_slerp,
    quat_wxyz_to_matrix,
    quat_wxyz_to_rotvec,
    rotvec_to_quat_wxyz,
)
from imupose.imu.simulate import REALISTIC_NOISE, ImuNoiseConfig, ImuReadings, simulate_imus

__all__ = [
    "ImuCalibration", "LimbDirections", "limb_dirs_from_sensor_quats", "sensor_quats_from_bones",
    "axis_angle_to_quat_wxyz", "matrix_to_quat_wxyz", "quat_angle_between", "quat_conjugate",
    "quat_multiply", "quat_normalize", "quat_rotate", "quat_slerp", "quat_wxyz_to_matrix",
    "quat_wxyz_to_rotvec", "rotvec_to_quat_wxyz",
    "REALISTIC_NOISE", "ImuNoiseConfig", "ImuReadings", "simulate_imus",
]
