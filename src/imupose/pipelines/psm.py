"""(OR)PSM over a :class:`~imupose.formats.bundle.Bundle`: :func:`estimate_psm`.

The bundle supplies what :func:`imupose.psm.api.psm_poses` takes as arrays: its rig, its
heatmaps and crops, its IMU limb directions (:class:`~imupose.imu.directions.LimbDirections`)
and its limb lengths. Ground truth never enters.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from imupose.formats.bundle import Bundle
from imupose.imu.directions import LimbDirections
from imupose.psm.api import (
    PSMConfig,
    estimate_limb_lengths,
    fill_roots,
    load_limb_lengths,
    psm_poses,
    triangulate_heatmaps,
)


def bundle_limb_directions(bundle: Bundle, weights: np.ndarray | None = None
                           ) -> LimbDirections | None:
    """The bundle's IMU readings (``limb_dirs`` on ``imu_limbs``) with optional reliability
    ``weights`` ``(N, L)``; None when the bundle has no IMU directions."""
    if bundle.limb_dirs is None:
        return None
    return LimbDirections(bundle.limb_dirs, bundle.imu_limb_indices, weights)


def estimate_psm(
    bundle: Bundle,
    use_orientation: bool = False,
    config: PSMConfig | None = None,
    limb_lengths: np.ndarray | None = None,
    limb_lengths_file: str | os.PathLike | None = None,
    device: str | torch.device | None = None,
    heatmaps: np.ndarray | None = None,
    progress: bool = False,
    limb_weights: np.ndarray | None = None,
    return_reasons: bool = False,
):
    """(OR)PSM on a bundle.

    Limb lengths: ``limb_lengths`` if given, else ``limb_lengths_file``, else the bundle's
    ``limb_lengths_mm``, else the median over a triangulation pass of the sequence.
    ``heatmaps`` (``(N, V, J, H, W)``) replaces the bundle's, e.g. with fused ones.
    ``PSMConfig.chain_root_agree_mm`` reads the views' agreement from the bundle's own
    (detector) heatmaps either way.
    ``limb_weights`` (``(N, L)`` in ``[0, 1]``) scales each IMU limb's orientation term
    (see :func:`~imupose.psm.api.psm_poses`).

    Returns:
        ``(N, J, 3)`` float64 world mm (and with ``return_reasons`` the ``(N, J)`` codes).
    """
    base = config or PSMConfig()
    config = PSMConfig(**{**base.__dict__, "use_orientation": bool(use_orientation)})
    hm = bundle.heatmaps if heatmaps is None else heatmaps
    sk = bundle.skeleton
    tri = triangulate_heatmaps(hm, bundle.rig, bundle.heatmap_from_image,
                               config.ransac_threshold_px)
    if limb_lengths is None:
        if limb_lengths_file is not None:
            limb_lengths = load_limb_lengths(limb_lengths_file, sk)
        elif bundle.limb_lengths_mm is not None:
            limb_lengths = bundle.limb_lengths_mm
        else:
            limb_lengths = estimate_limb_lengths(tri, sk)
    return psm_poses(
        hm, bundle.rig, bundle.heatmap_from_image, sk, limb_lengths,
        bundle_limb_directions(bundle, limb_weights), config, roots=fill_roots(tri, sk.root),
        device=device, progress=progress, return_reasons=return_reasons,
        agreement_heatmaps=bundle.heatmaps if heatmaps is not None else None,
    )
