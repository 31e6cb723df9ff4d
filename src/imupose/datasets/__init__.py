"""Public datasets in their real formats (Total Capture: :mod:`imupose.datasets.totalcapture`)
and their evaluation protocols."""

from imupose.datasets.h36m import read_h36m_frames
from imupose.datasets.protocols import H36M, TOTALCAPTURE

__all__ = ["H36M", "TOTALCAPTURE", "read_h36m_frames"]
