"""Cameras, projection, crops and triangulation; a calibrated rig as one value (:class:`Rig`).

Calibration files are read and written by :mod:`imupose.formats.calibration`.
"""

from imupose.geometry.camera import (
    Camera,
    apply_affine,
    camera_to_pixel,
    camera_to_world,
    cameras_from_arrays,
    cameras_to_arrays,
    crop_affine,
    distort,
    invert_affine,
    pixel_to_normalized,
    pixel_to_ray,
    project_points,
    root_box,
    scale_affine,
    undistort,
    world_to_camera,
)
from imupose.geometry.rig import Rig
from imupose.geometry.triangulate import reprojection_error, triangulate, triangulate_ransac

__all__ = [
    "Camera",
    "Rig",
    "apply_affine",
    "camera_to_pixel",
    "camera_to_world",
    "cameras_from_arrays",
    "cameras_to_arrays",
    "crop_affine",
    "distort",
    "invert_affine",
    "pixel_to_normalized",
    "pixel_to_ray",
    "project_points",
    "reprojection_error",
    "root_box",
    "scale_affine",
    "triangulate",
    "triangulate_ransac",
    "undistort",
    "world_to_camera",
]
