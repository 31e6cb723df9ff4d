"""Orchestration over a bundle: the methods and fusers, PSM over a bundle, the demo.

:func:`imupose.estimate` itself is exported by :mod:`imupose` (not here: the name would
hide the module :mod:`imupose.pipelines.estimate`).
"""

from imupose.pipelines.demo import (
    LIMB_LENGTHS_FILE,
    DemoConfig,
    asset_path,
    fusion_options,
    network_heatmaps,
    run_demo,
    shipped_model_path,
)
from imupose.pipelines.methods import FUSERS, METHODS, orn_fuser
from imupose.pipelines.psm import estimate_psm
from imupose.pipelines.reliability import bundle_reliability

__all__ = [
    "FUSERS",
    "LIMB_LENGTHS_FILE",
    "METHODS",
    "DemoConfig",
    "asset_path",
    "bundle_reliability",
    "estimate_psm",
    "fusion_options",
    "network_heatmaps",
    "orn_fuser",
    "run_demo",
    "shipped_model_path",
]
