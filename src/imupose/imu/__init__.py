"""Inertial sensors: quaternion maths, calibration to limb directions, simulation.

An IMU limb direction is a unit vector parent -> child in the world frame (docs/design.md,
"Conventions"); quaternions are scalar-first ``(w, x, y, z)``.
"""

from imupose.imu.calibration import (
    ImuCalibration,
    limb_dirs_from_sensor_quats,
    sensor_quats_from_bones,
)
from imupose.imu.calibration_from_video import (
    VideoCalibrationConfig,
    anatomical_from_axes,
    calibrate_from_video,
    calibrate_with_heading_drift,
    estimate_hinge_axes,
    hinge_dirs_from_poses,
    limb_dirs_from_poses,
    rotation_angle_deg,
    vector_angle_deg,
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
from imupose.imu.reliability import (
    ReliabilityConfig,
    reliability_from_poses,
    segments_from_frame_ids,
)
from imupose.imu.resample import default_max_gap_s, resample_quats
from imupose.imu.simulate import (
    REALISTIC_NOISE,
    ImuNoiseConfig,
    ImuReadings,
    random_rotations,
    simulate_imus,
)
from imupose.imu.time_alignment import (
    ClockAlignment,
    align_imu_clock,
    refine_clock_with_calibration,
)

__all__ = [
    "ClockAlignment",
    "ImuCalibration",
    "ImuNoiseConfig",
    "ImuReadings",
    "LimbDirections",
    "REALISTIC_NOISE",
    "ReliabilityConfig",
    "VideoCalibrationConfig",
    "align_imu_clock",
    "anatomical_from_axes",
    "axis_angle_to_quat_wxyz",
    "calibrate_from_video",
    "calibrate_with_heading_drift",
    "default_max_gap_s",
    "estimate_hinge_axes",
    "hinge_dirs_from_poses",
    "limb_dirs_from_poses",
    "limb_dirs_from_sensor_quats",
    "matrix_to_quat_wxyz",
    "quat_angle_between",
    "quat_conjugate",
    "quat_multiply",
    "quat_normalize",
    "quat_rotate",
    "quat_slerp",
    "quat_wxyz_to_matrix",
    "quat_wxyz_to_rotvec",
    "random_rotations",
    "refine_clock_with_calibration",
    "reliability_from_poses",
    "resample_quats",
    "rotation_angle_deg",
    "rotvec_to_quat_wxyz",
    "segments_from_frame_ids",
    "sensor_quats_from_bones",
    "simulate_imus",
    "vector_angle_deg",
]
