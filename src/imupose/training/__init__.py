"""Training the network: the YAML config (:func:`load_config`) and the datasets it builds."""

from imupose.training.config import TrainConfig, load_config
from imupose.training.data import build_datasets

__all__ = ["TrainConfig", "build_datasets", "load_config"]
