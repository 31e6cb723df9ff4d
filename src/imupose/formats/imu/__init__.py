"""IMU recordings as suits write them, read into one :class:`ImuRecording`."""

from imupose.formats.imu.recording import ImuRecording

__all__ = ["ImuRecording"]
