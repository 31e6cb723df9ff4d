"""Files: the bundle, the estimate file, BVH motion, pose export (calibration and IMU
recordings: :mod:`imupose.formats.calibration`, :mod:`imupose.formats.imu`).

Every name loads on first use: importing one format does not import the others.
"""

import importlib as _importlib

# name -> its module, imported on first use (PEP 562): importing one module of the
# package does not import them all.
_LAZY: dict[str, str] = {
    "Bundle": "imupose.formats.bundle",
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
    "Estimate",
    "SkeletonMotion",
    "export_poses",
    "load_bundle",
    "load_estimate",
    "load_motion",
    "save_bundle",
    "save_estimate",
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
