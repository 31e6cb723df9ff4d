"""ORPSM: pictorial structure 3D pose with limb-length and IMU-orientation priors.

``grid`` (regular grids, limb-length stencils), ``potentials`` (log-domain terms),
``solver`` (exact max-sum on the tree), ``recursive`` (local-grid refinement), ``api``
(frames -> poses, limb lengths). Over a bundle: :mod:`imupose.pipelines.psm`.
"""

from imupose.psm.api import (
    PSMConfig,
    estimate_limb_lengths,
    fill_roots,
    load_limb_lengths,
    psm_poses,
    save_limb_lengths,
    triangulate_heatmaps,
)
from imupose.psm.potentials import unary_log_potentials

__all__ = [
    "PSMConfig",
    "estimate_limb_lengths",
    "fill_roots",
    "load_limb_lengths",
    "psm_poses",
    "save_limb_lengths",
    "triangulate_heatmaps",
    "unary_log_potentials",
]
