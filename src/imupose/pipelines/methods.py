"""The methods and the fuser of :func:`imupose.pipelines.estimate.estimate`, over a bundle.

A *method* turns heatmaps into poses, ``fn(bundle, heatmaps, **options)`` with heatmaps
``(N, V, J, H, W)`` float32 (the bundle's, or fused ones), returning ``poses_3d``
``(N, J, 3)`` mm and optionally ``drop_reason`` ``(N, J)`` int8 (:mod:`imupose.dropped`)
and ``views_behind`` ``(N, V, J)`` bool. A *fuser* (``--fuse``: ORN's orientation-
regularised fusion) turns the bundle's heatmaps and IMU limb directions into fused heatmaps
of the same shape, ``fn(bundle, **options) -> (N, V, J, H, W)``. Both tables are plain
dicts, :data:`METHODS` and :data:`FUSERS`: this module is the one place where a bundle
meets the array-level algorithms of :mod:`imupose.geometry`, :mod:`imupose.psm` and
:mod:`imupose.fusion`.

``psm`` / ``orpsm`` options (all optional keywords): ``config`` (a :class:`PSMConfig`),
``limb_lengths`` (``(J-1,)`` mm), ``limb_lengths_file`` (JSON, see
:func:`~imupose.psm.api.load_limb_lengths`), ``device``, and any :class:`PSMConfig` field
by name (e.g. ``num_bins=8``). With ``reliability=true`` ``orpsm`` scales each IMU limb's
orientation term by its per-frame agreement with a vision-only pass
(:func:`imupose.pipelines.reliability.bundle_reliability`), or by explicit ``limb_weights``
``(N, L)``.

The ``orn`` fuser fuses frame batch by frame batch with the bundle's rig, crops and IMU
limb directions. Its options are ``config`` (a :class:`FusionConfig`, whose defaults are
the fuser's), any :class:`FusionConfig` field by name (e.g. ``lam=0.3``, typed against
the dataclass on the command line: ``--fuse-option lam=0.3``), ``batch_frames``,
``reliability`` and ``limb_weights``. Limb lengths come from the bundle's
``limb_lengths_mm`` or the training-statistics defaults (:mod:`imupose.fusion.priors`).
With ``root_band_mm`` the depth hypotheses are narrowed around the root depth
*triangulated from the heatmaps* (ground truth never enters inference).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from imupose.dropped import NO_SIGNAL
from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle
from imupose.fusion.config import FusionConfig, fusion_config
from imupose.fusion.layer import OrientationFusion
from imupose.fusion.priors import imu_limb_lengths
from imupose.geometry.triangulate import MIN_RAY_ANGLE_DEG
from imupose.heatmaps import decode_to_image
from imupose.pipelines.psm import estimate_psm
from imupose.pipelines.reliability import bundle_reliability
from imupose.psm.api import PSMConfig
from imupose.psm.potentials import tree_unary_heatmaps

__all__ = ["FUSERS", "METHODS", "estimate_psm", "orn_fuser", "orpsm_method", "psm_method",
           "triangulate_method", "triangulated_root_depth"]


def triangulate_method(
    bundle: Bundle,
    heatmaps: np.ndarray,
    min_confidence: float = 0.0,
    ransac: bool = False,
    threshold_px: float = 10.0,
    refine: str = "taylor",
    batch_frames: int = 256,
    min_ray_angle_deg: float = MIN_RAY_ANGLE_DEG,
    progress: bool = False,
) -> dict[str, np.ndarray]:
    """Decode heatmaps, map to image pixels and triangulate each joint over views.

    Each view is weighted by its heatmap peak (confidence-weighted DLT); views whose
    peak is below ``min_confidence`` are dropped. ``ransac=True`` uses RANSAC over views
    (inlier threshold ``threshold_px`` image pixels) instead. Views that see the point
    behind them are excluded, and rays closer than ``min_ray_angle_deg`` give NaN
    (:mod:`imupose.geometry.triangulate`).

    Returns:
        ``poses_3d`` ``(N, J, 3)`` world joints, mm (NaN for joints seen by fewer than
        two usable views), ``drop_reason`` ``(N, J)`` and ``views_behind`` ``(N, V, J)``.
    """
    rig = bundle.rig
    robust = {"threshold_px": threshold_px} if ransac else {}
    out, reasons, behind = [], [], []
    starts = range(0, len(heatmaps), batch_frames)
    for s in tqdm(starts, desc="triangulate", unit="batch", disable=not progress):
        pixels, conf = decode_to_image(heatmaps[s:s + batch_frames],
                                       bundle.heatmap_from_image[s:s + batch_frames], refine)
        no_signal = (conf <= 0).all(axis=1)  # (n, J)
        conf = np.where(conf >= min_confidence, conf, 0.0)  # (n, V, J)
        pixels_t, conf_t = torch.from_numpy(pixels), torch.from_numpy(conf)
        X, why, back = rig.triangulate(pixels_t, conf_t, ransac=ransac,
                                       min_ray_angle_deg=min_ray_angle_deg,
                                       return_diagnostics=True, **robust)
        why = why.numpy().copy()
        why[no_signal] = NO_SIGNAL
        out.append(X.numpy())  # (n, J, 3)
        reasons.append(why)
        behind.append(back.numpy())
    return {"poses_3d": np.concatenate(out), "drop_reason": np.concatenate(reasons),
            "views_behind": np.concatenate(behind)}


_FIELDS = {f.name for f in dataclasses.fields(PSMConfig)}


def _run(bundle, heatmaps, use_orientation, config, limb_lengths, limb_lengths_file, device,
         progress, fields, limb_weights=None, fused_from=None) -> dict:
    unknown = sorted(set(fields) - _FIELDS)
    if unknown:
        raise ImuposeError(f"psm: unknown option(s) {unknown}; options: {sorted(_FIELDS)}")
    config = dataclasses.replace(config or PSMConfig(), **fields)
    if use_orientation and bundle.limb_dirs is None:
        raise ImuposeError("orpsm needs IMU limb directions: the bundle has no 'limb_dirs' "
                           "(use --method psm)")
    if use_orientation and fused_from is not None and config.fused_unary == "detector":
        # The orientation term carries the IMU limbs the fusion used: count them once.
        heatmaps = tree_unary_heatmaps(heatmaps, fused_from, bundle.imu_limb_indices,
                                       bundle.limb_dirs, limb_weights)
    poses, reasons = estimate_psm(bundle, use_orientation, config, limb_lengths,
                                  limb_lengths_file, device, heatmaps=heatmaps,
                                  progress=progress, limb_weights=limb_weights,
                                  return_reasons=True)
    return {"poses_3d": poses, "drop_reason": reasons}


def psm_method(bundle, heatmaps, config=None, limb_lengths=None, limb_lengths_file=None,
               device=None, progress=False, **fields) -> dict:
    """Pictorial structure model with limb-length priors + recursive refinement."""
    return _run(bundle, heatmaps, False, config, limb_lengths, limb_lengths_file, device,
                progress, fields)


def orpsm_method(bundle, heatmaps, config=None, limb_lengths=None, limb_lengths_file=None,
                 device=None, progress=False, reliability=False, reliability_source="psm",
                 limb_weights=None, fused_from=None, **fields) -> dict:
    """PSM plus the IMU orientation pairwise term on the IMU limbs (ORPSM).

    ``fused_from`` ``(N, V, J, H, W)``: the detector heatmaps ``heatmaps`` were ORN-fused
    from (:func:`~imupose.pipelines.estimate.estimate` passes them with ``fuse``); with
    ``fused_unary="detector"`` the unary reads them on the joints of the IMU limbs.
    """
    if reliability and limb_weights is None and bundle.limb_dirs is not None:
        base = dataclasses.replace(config or PSMConfig(),
                                   **{k: v for k, v in fields.items() if k in _FIELDS})
        # Vision evidence from the bundle's own heatmaps: fused ones already carry the IMUs.
        limb_weights = bundle_reliability(bundle, reliability_source, psm_config=base,
                                          device=device, progress=progress)
    return _run(bundle, heatmaps, True, config, limb_lengths, limb_lengths_file, device,
                progress, fields, limb_weights, fused_from)


# Every PSMConfig field is an option of both methods: `imupose estimate -O` types them
# against its annotations (imupose.options.callable_schema).
psm_method.options_dataclass = PSMConfig
orpsm_method.options_dataclass = PSMConfig


def triangulated_root_depth(bundle: Bundle, frames: slice) -> np.ndarray:
    """``(n, V)`` camera-frame depth (mm) of the root triangulated from the heatmaps."""
    root = bundle.skeleton.root
    heat = bundle.heatmaps[frames][:, :, root : root + 1]
    pixels, conf = decode_to_image(heat, bundle.heatmap_from_image[frames])  # (n, V, 1, 2)
    rig = bundle.rig
    X = rig.triangulate(torch.from_numpy(pixels), torch.from_numpy(conf))
    X = X.numpy()[:, 0]  # (n, 3) world mm, NaN where fewer than 2 views
    return np.einsum("vij,nj->nvi", rig.R, X)[..., 2] + rig.t[None, :, 2]


def orn_fuser(
    bundle: Bundle,
    config: FusionConfig | None = None,
    batch_frames: int = 4,
    reliability: bool = False,
    limb_weights: np.ndarray | None = None,
    progress: bool = False,
    **fields,
) -> np.ndarray:
    """Fuse the bundle's heatmaps (Eq. 3 by default); returns ``(N, V, J, H, W)`` float32.

    ``config`` (default :class:`FusionConfig`'s defaults) with any of its ``fields``
    replaced by name (``lam=0.3``). ``limb_weights`` ``(N, L)`` in ``[0, 1]`` scale each
    IMU limb's fused term (see :class:`~imupose.fusion.OrientationFusion`); without them
    and with ``reliability`` they are computed from the bundle (module doc).
    """
    if isinstance(batch_frames, bool) or not isinstance(batch_frames, int) or batch_frames < 1:
        raise ImuposeError(f"orn fuser: batch_frames must be an integer >= 1, got "
                           f"{batch_frames!r}")
    cfg = fusion_config(config, **fields)
    if limb_weights is None and reliability and bundle.limb_dirs is not None:
        limb_weights = bundle_reliability(bundle, "psm", progress=progress)
    limbs = bundle.imu_limb_indices  # (L, 2)
    lengths = imu_limb_lengths(bundle.skeleton, limbs, bundle.limb_lengths_mm)  # (L,)
    layer = OrientationFusion(cfg, limbs)
    cameras = bundle.rig.to_tensors()  # (K, dist, R, t) float64
    out = np.empty_like(bundle.heatmaps, dtype=np.float32)
    starts = range(0, bundle.num_frames, batch_frames)
    for s in tqdm(starts, desc="ORN fusion", unit="batch", disable=not progress):
        sl = slice(s, s + batch_frames)
        root_depth = triangulated_root_depth(bundle, sl) if cfg.root_band_mm else None
        with torch.no_grad():
            fused = layer(
                torch.from_numpy(np.ascontiguousarray(bundle.heatmaps[sl], dtype=np.float32)),
                *cameras, bundle.heatmap_from_image[sl],
                bundle.limb_dirs[sl], lengths, root_depth=root_depth,
                limb_weights=None if limb_weights is None else limb_weights[sl],
            )
        out[sl] = fused.numpy()
    return out


# Every FusionConfig field is an option of the fuser, typed like the PSM methods' options.
orn_fuser.options_dataclass = FusionConfig


METHODS: dict[str, Callable[..., dict]] = {
    "triangulate": triangulate_method,
    "psm": psm_method,
    "orpsm": orpsm_method,
}
FUSERS: dict[str, Callable[..., np.ndarray]] = {"orn": orn_fuser}
