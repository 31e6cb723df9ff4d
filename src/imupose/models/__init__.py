"""The networks (torch): SimpleBaseline-style ``SN`` and ``ORN``, checkpoints."""

from imupose.models.checkpoint import build_model, load_model
from imupose.models.config import ModelConfig
from imupose.models.orn import ORN, SN, Geometry, pose_loss
from imupose.models.pose_net import PoseNet

__all__ = ["ORN", "SN", "Geometry", "ModelConfig", "PoseNet", "build_model", "load_model",
           "pose_loss"]
