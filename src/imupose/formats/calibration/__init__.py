"""Calibration files of every rig format imupose reads and writes (:func:`read_calibration`)."""

from imupose.formats.calibration.readers import (
    detect_format,
    load_rig,
    read_calibration,
    read_cameras,
    save_rig,
)

__all__ = ["detect_format", "load_rig", "read_calibration", "read_cameras", "save_rig"]
