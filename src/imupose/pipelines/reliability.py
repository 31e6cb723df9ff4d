"""IMU reliability of a :class:`~imupose.formats.bundle.Bundle`: :func:`bundle_reliability`.

The vision-only pass over the bundle (PSM, or RANSAC triangulation) that
:mod:`imupose.imu.reliability` compares the IMU limb directions against; the weights
themselves are that module's array-level :func:`~imupose.imu.reliability.reliability_from_poses`.
"""

from __future__ import annotations

import numpy as np

from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle
from imupose.imu.reliability import (
    ReliabilityConfig,
    reliability_from_poses,
    segments_from_frame_ids,
)
from imupose.pipelines.psm import estimate_psm
from imupose.psm.api import PSMConfig, triangulate_heatmaps


def bundle_reliability(bundle: Bundle, vision: str = "psm",
                       config: ReliabilityConfig | None = None,
                       psm_config: PSMConfig | None = None, heatmaps: np.ndarray | None = None,
                       device=None, progress: bool = False) -> np.ndarray:
    """Reliability ``(N, L)`` of a bundle's ``limb_dirs`` against a vision-only pass.

    ``vision="psm"`` runs PSM (no orientation term) for the vision poses; ``"triangulate"``
    uses the RANSAC triangulation of the decoded heatmaps (cheaper, noisier). Segments come
    from the bundle's ``frame_ids`` (:func:`~imupose.imu.reliability.segments_from_frame_ids`).
    ``heatmaps`` ``(N, V, J, H, W)`` replace the bundle's as the vision evidence.
    """
    if bundle.limb_dirs is None:
        raise ImuposeError("reliability needs IMU limb directions: the bundle has no "
                           "'limb_dirs'")
    hm = bundle.heatmaps if heatmaps is None else heatmaps
    if vision == "psm":
        poses = estimate_psm(bundle, False, psm_config or PSMConfig(), heatmaps=hm,
                             device=device, progress=progress)
    elif vision == "triangulate":
        poses = triangulate_heatmaps(hm, bundle.rig, bundle.heatmap_from_image)
    else:
        raise ImuposeError(f"reliability vision source: 'psm' or 'triangulate', got {vision!r}")
    segments = segments_from_frame_ids(bundle.frame_ids, bundle.num_frames)
    return reliability_from_poses(bundle.limb_dirs, poses, bundle.imu_limb_indices, config,
                                  segments)
