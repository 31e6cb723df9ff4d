"""Calibration files of every rig format imupose reads and writes (:func:`read_calibration`)."""

from imupose.formats.calibration.anipose_toml import write_calib_toml
from imupose.formats.calibration.readers import (
    detect_format,
    load_rig,
    read_calibration,
    read_cameras,
    save_rig,
)
from imupose.formats.calibration.totalcapture import write_totalcapture_cal

__all__ = [
    "detect_format",
    "load_rig",
    "read_calibration",
    "read_cameras",
    "save_rig",
    "write_calib_toml",
    "write_totalcapture_cal",
]
