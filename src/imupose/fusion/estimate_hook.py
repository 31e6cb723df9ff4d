"""``imupose estimate --fuse``: ORN's fusion as a registered fuser of :mod:`imupose.estimate`.

The heatmaps of a bundle are fused frame batch by frame batch with its rig, crops and IMU
limb directions, before the 3D method runs. Limb lengths come from the bundle's
``limb_lengths_mm`` or the training-statistics defaults (:mod:`imupose.fusion.priors`).
With ``root_band_mm`` the depth hypotheses are narrowed around the root depth that is
*triangulated from the heatmaps* (ground truth never enters inference).

With ``reliability=True`` each IMU limb is weighted by its per-frame reliability
(:mod:`imupose.imu.reliability`, vision evidence: a PSM pass on the bundle's heatmaps),
or by explicit ``limb_weights`` ``(N, L)``; :func:`imupose.estimate.estimate` (whose CLI
turns reliability on) computes the weights once for the fuser and the method. The
default is the paper's unweighted fusion.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm.auto import tqdm

from imupose.data.bundle import Bundle
from imupose.errors import ImuposeError
from imupose.estimate import decode_to_image, register_fuser
from imupose.fusion.config import FusionConfig
from imupose.fusion.layer import OrientationFusion
from imupose.fusion.priors import imu_limb_lengths
from imupose.geometry.triangulate import triangulate


def triangulated_root_depth(bundle: Bundle, frames: slice) -> np.ndarray:
    """``(n, V)`` camera-frame depth (mm) of the root triangulated from the heatmaps."""
    root = bundle.skeleton.root
    heat = bundle.heatmaps[frames][:, :, root : root + 1]
    pixels, conf = decode_to_image(heat, bundle.heatmap_from_image[frames])  # (n, V, 1, 2)
    X = triangulate(torch.from_numpy(pixels), *(torch.from_numpy(a) for a in (
        bundle.K, bundle.dist, bundle.R, bundle.t)), confidence=torch.from_numpy(conf))
    X = X.numpy()[:, 0]  # (n, 3) world mm, NaN where fewer than 2 views
    return np.einsum("vij,nj->nvi", bundle.R, X)[..., 2] + bundle.t[None, :, 2]


@register_fuser("orn")
def orn_fuser(
    bundle: Bundle,
    mode: str = "cross",
    lam: float = 0.5,
    num_depths: int = 100,
    depth_min_mm: float = 500.0,
    depth_max_mm: float = 8000.0,
    root_band_mm: float | None = None,
    sampling: str = "bilinear",
    batch_frames: int = 4,
    max_num_depths: int = 4096,
    reliability: bool = False,
    limb_weights: np.ndarray | None = None,
    progress: bool = False,
) -> np.ndarray:
    """Fuse the bundle's heatmaps (Eq. 3 by default); returns ``(N, V, J, H, W)`` float32.

    ``limb_weights`` ``(N, L)`` in ``[0, 1]`` scale each IMU limb's fused term (see
    :class:`~imupose.fusion.OrientationFusion`); without them and with ``reliability``
    they are computed from the bundle (module doc).
    """
    if isinstance(batch_frames, bool) or not isinstance(batch_frames, int) or batch_frames < 1:
        raise ImuposeError(f"orn fuser: batch_frames must be an integer >= 1, got "
                           f"{batch_frames!r}")
    cfg = FusionConfig(lam=lam, depth_min_mm=depth_min_mm, depth_max_mm=depth_max_mm,
                       num_depths=int(num_depths), mode=mode, root_band_mm=root_band_mm,
                       sampling=sampling, max_num_depths=max_num_depths)
    if limb_weights is None and reliability and bundle.limb_dirs is not None:
        from imupose.imu.reliability import bundle_reliability

        limb_weights = bundle_reliability(bundle, "psm", progress=progress)
    limbs = bundle.imu_limb_indices  # (L, 2)
    lengths = imu_limb_lengths(bundle.skeleton, limbs, bundle.limb_lengths_mm)  # (L,)
    layer = OrientationFusion(cfg, limbs)
    out = np.empty_like(bundle.heatmaps, dtype=np.float32)
    starts = range(0, bundle.num_frames, batch_frames)
    for s in tqdm(starts, desc="ORN fusion", unit="batch", disable=not progress):
        sl = slice(s, s + batch_frames)
        root_depth = triangulated_root_depth(bundle, sl) if root_band_mm else None
        with torch.no_grad():
            fused = layer(
                torch.from_numpy(np.ascontiguousarray(bundle.heatmaps[sl], dtype=np.float32)),
                bundle.K, bundle.dist, bundle.R, bundle.t, bundle.heatmap_from_image[sl],
                bundle.limb_dirs[sl], lengths, root_depth=root_depth,
                limb_weights=None if limb_weights is None else limb_weights[sl],
            )
        out[sl] = fused.numpy()
    return out
