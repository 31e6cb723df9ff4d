"""ORN's parameter-free IMU-guided heatmap fusion (see :mod:`imupose.fusion.layer`).
"""

from imupose.fusion.config import FusionConfig
from imupose.fusion.layer import OrientationFusion
from imupose.fusion.priors import DEFAULT_LIMB_LENGTHS_MM, imu_limb_lengths

__all__ = ["DEFAULT_LIMB_LENGTHS_MM", "FusionConfig", "OrientationFusion", "imu_limb_lengths"]
