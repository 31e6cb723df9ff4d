"""Total Capture Xsens files: the parser lives in :mod:`imupose.formats.imu.totalcapture`
(one code path for the dataset adapter and ``imupose imu`` / ``--imu-raw``); re-exported
here for the dataset modules."""

from imupose.formats.imu.totalcapture import (
    XsensRecording,
    read_imu_calibration,
    read_xsens_sensors,
)

__all__ = ["XsensRecording", "read_imu_calibration", "read_xsens_sensors"]
