"""IMU recordings as suits write them, read into one :class:`ImuRecording`.

:func:`read_imu` reads any supported format (:data:`IMU_FORMATS`, docs/imu_formats.md),
:func:`write_imu` writes them; :mod:`.sensor_map` ties sensors to skeleton limbs;
:func:`summarize_recording` is what ``imupose imu inspect`` prints.
"""

from imupose.formats.imu.io import IMU_FORMATS, detect_imu_format, read_imu, write_imu
from imupose.formats.imu.mvnx import MVN_SEGMENTS_23, MVN_SENSORS_17, read_mvnx, write_mvnx
from imupose.formats.imu.recording import ImuRecording
from imupose.formats.imu.sensor_map import SensorMap, limb_sensors, load_sensor_map
from imupose.formats.imu.summary import summarize_recording

__all__ = [
    "IMU_FORMATS",
    "ImuRecording",
    "MVN_SEGMENTS_23",
    "MVN_SENSORS_17",
    "SensorMap",
    "detect_imu_format",
    "limb_sensors",
    "load_sensor_map",
    "read_imu",
    "read_mvnx",
    "summarize_recording",
    "write_imu",
    "write_mvnx",
]
