"""Files: the bundle (whole, or streamed by frame chunks), the estimate file, streamed
``.npz`` writing, BVH motion, pose export (calibration and IMU
recordings: :mod:`imupose.formats.calibration`, :mod:`imupose.formats.imu`).

Every name loads on first use: importing one format does not import the others.
"""

from imupose._lazy import lazy_face

# name -> its module, imported on first use (PEP 562): importing one module of the
# package does not import them all.
_LAZY: dict[str, str] = {
    "Bundle": "imupose.formats.bundle",
    "BundleReader": "imupose.formats.bundle_stream",
    "FrameArraysWriter": "imupose.formats.npz_stream",
    "NpzStreamWriter": "imupose.formats.npz_stream",
    "open_bundle": "imupose.formats.bundle_stream",
    "Estimate": "imupose.formats.estimate_file",
    "SkeletonMotion": "imupose.formats.bvh",
    "export_poses": "imupose.formats.poses",
    "load_bundle": "imupose.formats.bundle",
    "load_estimate": "imupose.formats.estimate_file",
    "load_motion": "imupose.formats.bvh",
    "save_bundle": "imupose.formats.bundle",
    "save_estimate": "imupose.formats.estimate_file",
}

__all__ = [
    "Bundle",
    "BundleReader",
    "Estimate",
    "FrameArraysWriter",
    "NpzStreamWriter",
    "SkeletonMotion",
    "export_poses",
    "load_bundle",
    "load_estimate",
    "load_motion",
    "open_bundle",
    "save_bundle",
    "save_estimate",
]


__getattr__, __dir__ = lazy_face(__name__, _LAZY, globals())
