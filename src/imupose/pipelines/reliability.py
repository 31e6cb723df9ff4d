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

    The two steps separately (what a frame-chunked run does: the vision pass is per
    frame, the weights' temporal filters need the whole recording):
    :func:`vision_poses` per chunk, then :func:`weights_from_vision` on all frames.
    """
    if bundle.limb_dirs is None:
        raise ImuposeError("reliability needs IMU limb directions: the bundle has no "
                           "'limb_dirs'")
    poses = vision_poses(bundle, vision, psm_config, heatmaps, device, progress)
    return weights_from_vision(bundle.limb_dirs, poses, bundle.imu_limb_indices,
                               bundle.frame_ids, config)


def vision_poses(bundle: Bundle, vision: str = "psm", psm_config: PSMConfig | None = None,
                 heatmaps: np.ndarray | None = None, device=None, progress: bool = False,
                 limb_lengths: np.ndarray | None = None) -> np.ndarray:
    """``(N, J, 3)`` mm: the vision-only poses of :func:`bundle_reliability` (one pose per
    frame from that frame alone, given the PSM ``limb_lengths`` ``(J-1,)``; without
    them PSM takes the bundle's, else the median over a triangulation of these frames)."""
    hm = bundle.heatmaps if heatmaps is None else heatmaps
    if vision == "psm":
        return estimate_psm(bundle, False, psm_config or PSMConfig(), limb_lengths,
                            heatmaps=hm, device=device, progress=progress)
    if vision == "triangulate":
        return triangulate_heatmaps(hm, bundle.rig, bundle.heatmap_from_image)
    raise ImuposeError(f"reliability vision source: 'psm' or 'triangulate', got {vision!r}")


def weights_from_vision(limb_dirs: np.ndarray, poses: np.ndarray, imu_limbs: np.ndarray,
                        frame_ids: np.ndarray | None = None,
                        config: ReliabilityConfig | None = None) -> np.ndarray:
    """Reliability ``(N, L)`` of IMU ``limb_dirs`` ``(N, L, 3)`` against vision ``poses``
    ``(N, J, 3)`` on the ``(L, 2)`` joint-index ``imu_limbs``, in segments from the
    ``(N,)`` ``frame_ids``."""
    segments = segments_from_frame_ids(frame_ids, len(limb_dirs))
    return reliability_from_poses(limb_dirs, poses, imu_limbs, config, segments)
