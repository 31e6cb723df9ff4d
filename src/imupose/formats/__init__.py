"""Files: the bundle, the estimate file, BVH motion, pose export (calibration and IMU
recordings: :mod:`imupose.formats.calibration`, :mod:`imupose.formats.imu`)."""

from imupose.formats.bundle import Bundle, load_bundle, save_bundle
from imupose.formats.bvh import SkeletonMotion, load_motion
from imupose.formats.estimate_file import Estimate, load_estimate, save_estimate
from imupose.formats.poses import export_poses

__all__ = [
    "Bundle",
    "Estimate",
    "SkeletonMotion",
    "export_poses",
    "load_bundle",
    "load_estimate",
    "load_motion",
    "save_bundle",
    "save_estimate",
]
