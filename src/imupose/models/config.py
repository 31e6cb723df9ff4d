"""What rebuilds a trained 2D network: the model + fusion config a checkpoint carries.

A :class:`ModelConfig` is all :func:`imupose.models.checkpoint.build_model` needs: the
backbone and head (``arch``, ``width``, ``deconv_channels``), the skeleton whose joints are
the heatmap channels, the crop and heatmap sizes the network was trained at (``[width,
height]``, heatmaps at stride 4), and -- for ORN, the network trained end to end with the
IMU fusion layer -- that layer's :class:`~imupose.fusion.config.FusionConfig`. How it was
trained (data, optimiser, schedule) is not part of it: the training configuration
(:mod:`imupose.training.config`) *produces* one (``TrainConfig.model_config()``).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Literal

from imupose.errors import ImuposeError, InputFileError
from imupose.fusion.config import FusionConfig
from imupose.options import from_mapping

HEATMAP_STRIDE = 4  # the SimpleBaseline head (imupose.models.pose_net)


@dataclass(frozen=True)
class ModelConfig:
    """The trained network's shape and inputs (module docstring).

    Attributes:
        arch: ResNet backbone, ``resnet18`` / ``resnet34`` / ``resnet50``.
        width: ResNet base channels (torchvision: 64).
        deconv_channels: output channels of the head's three deconvolutions.
        skeleton: the skeleton preset (its joints are the heatmap channels).
        image_size: ``(width, height)`` of the network's input crops, multiples of 32.
        heatmap_size: ``(width, height)`` of its heatmaps, ``image_size / 4``.
        fusion: ORN's fusion layer, or None for SN (the 2D network alone).
    """

    arch: Literal["resnet18", "resnet34", "resnet50"] = "resnet50"
    width: int = 64
    deconv_channels: tuple[int, int, int] = (256, 256, 256)
    skeleton: str = "totalcapture16"
    image_size: tuple[int, int] = (256, 256)
    heatmap_size: tuple[int, int] = (64, 64)
    fusion: FusionConfig | None = None

    def __post_init__(self) -> None:
        if self.width < 1 or min(self.deconv_channels) < 1:
            raise ImuposeError(f"ModelConfig: width and deconv_channels must be >= 1, got "
                               f"{self.width}, {list(self.deconv_channels)}")
        W, H = self.image_size
        if W < 1 or H < 1 or W % 32 or H % 32:
            raise ImuposeError(f"ModelConfig.image_size: expected positive multiples of 32, "
                               f"got {list(self.image_size)}")
        if tuple(self.heatmap_size) != (W // HEATMAP_STRIDE, H // HEATMAP_STRIDE):
            raise ImuposeError(f"ModelConfig.heatmap_size: expected image_size / "
                               f"{HEATMAP_STRIDE} = {[W // 4, H // 4]}, got "
                               f"{list(self.heatmap_size)}")

    @property
    def fused(self) -> bool:
        """True for ORN (a fusion layer follows the 2D network)."""
        return self.fusion is not None

    def with_fusion(self, fusion: FusionConfig | None) -> ModelConfig:
        """The same network with another fusion layer (None: SN)."""
        return dataclasses.replace(self, fusion=fusion)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of numbers, strings and lists (what a checkpoint stores)."""
        out = dataclasses.asdict(self)
        for key in ("deconv_channels", "image_size", "heatmap_size"):
            out[key] = list(out[key])
        return out

    @classmethod
    def from_dict(cls, raw: Any, path: str | os.PathLike | None = None,
                  where: str = "") -> ModelConfig:
        """The inverse of :meth:`to_dict`, strict: unknown keys, wrong types and values
        are an :class:`InputFileError` naming ``path`` and the key (``where`` its prefix)."""
        try:
            return from_mapping(cls, raw, path, where)
        except InputFileError:
            raise
        except ImuposeError as e:
            raise InputFileError(path, f"key {where.rstrip('.') or 'model config'!r}",
                                 "a valid model config", str(e)) from None
