r"""How far each joint's image evidence may hold it: per-joint, per-frame unary weights.

ORPSM's unary ``U_j(x) = log(mean_v H_j^v(proj_v x) + eps)`` has the same *shape* for
every joint: a heatmap blob is a few pixels wide whatever the detector's accuracy, so in
3D every unary is about as flat as the blob (~100 mm at the demo's 32 x 32 maps), while
the joints' real errors differ several-fold (training clips, shipped network: hips ~10
mm, elbows ~30 mm, wrong elbows 100+ mm). With an IMU limb the tree places both ends of
the limb together (the direction pinned), half way between what the two unaries say: a
clearly seen hip or shoulder then follows a badly seen knee or elbow (``docs/orpsm.md``,
section 5).

The views themselves say how well a joint is seen: if the views' peaks come from one 3D
point, their rays meet; if one view is wrong, they miss each other. The weight reads that
from the decoded peaks (the heatmaps the unary reads, nothing else)::

    r_j   = RMS over the views with a peak of the distance (mm, at the point's depth)
            between the view's peak and the projection of the views' weighted DLT point
            (unknown below three views with a peak: two rays always nearly meet)
    m     = median over the frame's joints of r_j          (the frame's typical joint)
    w_j   = clip(( (tau^2 + m^2) / (tau^2 + r_j^2) ) ** gamma, 1, w_max)   (1: r_j unknown)

``(tau^2 + m^2) / (tau^2 + r_j^2)`` is the precision of joint ``j`` relative to the
frame's typical joint, if a joint's error has variance ``~ tau^2 + r_j^2`` (``tau`` the
part of it the views' disagreement cannot show: shared bias, the blob's width);
``gamma`` sharpens it. A joint seen better than the frame's typical one holds against
the pull of a worse-seen neighbour through the IMU direction (the max-sum no longer
splits the difference between them); a joint seen worse keeps the paper's unary (weight
1), not less: along its limb (the length shell is ``+- epsilon_mm`` wide) nothing but its
own unary places it. ``w_max`` bounds how far one joint may overrule the soft
limb-length term of the refinement. Tuned on the training clips (``docs/orpsm.md``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch

from imupose.errors import ImuposeError, ShapeError
from imupose.geometry.rig import Rig
from imupose.geometry.triangulate import reprojection_error
from imupose.heatmaps import decode_heatmaps, heatmap_to_image


def view_disagreement_mm(heatmaps: np.ndarray, rig: Rig,
                         heatmap_from_image: np.ndarray) -> np.ndarray:
    """``r_j`` of the module doc: how far the views' peaks of each joint miss one point.

    Args:
        heatmaps: ``(N, V, J, H, W)`` non-negative.
        rig: the ``V`` cameras.
        heatmap_from_image: ``(N, V, 2, 3)`` image -> heatmap affines.
    Returns:
        ``(N, J)`` float64 mm; NaN where fewer than two views have a peak or the point
        cannot be triangulated.
    """
    heatmaps = np.asarray(heatmaps)
    if heatmaps.ndim != 5 or heatmaps.shape[1] != rig.num_views:
        raise ShapeError(f"heatmaps: expected (N, {rig.num_views}, J, H, W), "
                         f"got {heatmaps.shape}")
    coords, conf = decode_heatmaps(torch.as_tensor(heatmaps))  # (N, V, J, 2), (N, V, J)
    A = torch.as_tensor(np.asarray(heatmap_from_image, dtype=np.float64))
    px = heatmap_to_image(coords.double(), A)  # (N, V, J, 2) image px
    seen = conf > 0  # (N, V, J)
    # Two rays always nearly meet: a disagreement needs a third view to show.
    enough = seen.sum(dim=1) >= 3  # (N, J)
    px = torch.where(seen.unsqueeze(-1), px, torch.full_like(px, float("nan")))
    weight = torch.where(seen, conf.double(), torch.zeros_like(conf, dtype=torch.float64))
    K, dist, R, t = rig.to_tensors(torch.float64)
    X = rig.triangulate(px, confidence=weight)  # (N, J, 3), NaN below two views
    err = reprojection_error(X, px, K, dist, R, t)  # (N, V, J) px, NaN where unseen
    depth = torch.einsum("vab,njb->nvj", R, X) + t[None, :, None, 2]  # (N, V, J) z (mm)
    focal = 0.5 * (K[:, 0, 0] + K[:, 1, 1])  # (V,)
    mm = err * depth / focal[None, :, None]  # (N, V, J)
    mm = torch.where(seen & torch.isfinite(mm), mm, torch.full_like(mm, float("nan")))
    r = torch.nanmean(mm ** 2, dim=1).sqrt()  # (N, J)
    return torch.where(enough, r, torch.full_like(r, float("nan"))).numpy()


def evidence_weights(disagreement_mm: np.ndarray, floor_mm: float,
                     power: float, max_weight: float = math.inf) -> np.ndarray:
    """``w_j`` of the module doc from ``r_j``.

    Args:
        disagreement_mm: ``(N, J)`` :func:`view_disagreement_mm` (NaN: unknown).
        floor_mm: ``tau`` (> 0).
        power: ``gamma`` (>= 0; 0 gives all ones).
        max_weight: the largest weight (>= 1).
    Returns:
        ``(N, J)`` float32 weights in ``[1, max_weight]``, 1 where ``r_j`` is unknown.
    """
    r2 = np.asarray(disagreement_mm, dtype=np.float64) ** 2  # (N, J)
    if r2.ndim != 2:
        raise ShapeError(f"disagreement_mm: expected (N, J), got {r2.shape}")
    known = np.isfinite(r2)
    with warnings.catch_warnings():  # a frame with no known joint: its weights are all 1
        warnings.simplefilter("ignore", RuntimeWarning)
        typical = np.nanmedian(np.where(known, r2, np.nan), axis=1)  # (N,)
    typical = np.where(np.isfinite(typical), typical, 0.0)
    tau2 = float(floor_mm) ** 2
    w = ((tau2 + typical[:, None]) / (tau2 + np.where(known, r2, 0.0))) ** float(power)
    # Never below 1: a joint seen worse than the frame's typical one keeps the paper's
    # unary, since along its limb (the length shell is +-epsilon_mm wide) nothing but its
    # own unary places it (measured without this floor: wrists 30.6 -> 37.5 mm).
    w = np.clip(w, 1.0, max(float(max_weight), 1.0))
    return np.where(known, w, 1.0).astype(np.float32)


def agreement_factor(disagreement_mm: np.ndarray, scale_mm: float) -> np.ndarray:
    """How far a joint's views agree, in ``[0, 1]``: ``s^2 / (s^2 + r^2)``.

    1 where every view's peak lies on one point, 1/2 at ``r = s``, toward 0 where some
    views see the joint elsewhere (a left/right swap in one of four views puts ``r`` at
    about half the shoulders' or hips' width). Unknown ``r`` (below three views with a
    peak) gives 1: two views cannot show a swap either way, and there the boost stays
    what it was (measured on the training clips' ``missing`` detectors: withholding it
    there brings the shoulders' ORPSM / PSM ratio back from 0.95 to 1.09-1.11,
    ``docs/orpsm.md`` section 8).

    Args:
        disagreement_mm: ``(N, J)`` :func:`view_disagreement_mm` (NaN: unknown).
        scale_mm: ``s`` (> 0).
    Returns:
        ``(N, J)`` float64.
    """
    r = np.asarray(disagreement_mm, dtype=np.float64)
    if r.ndim != 2:
        raise ShapeError(f"disagreement_mm: expected (N, J), got {r.shape}")
    s2 = float(scale_mm) ** 2
    if not s2 > 0:
        raise ImuposeError(f"agreement_factor: scale_mm must be > 0, got {scale_mm!r}")
    a = s2 / (s2 + np.where(np.isfinite(r), r, 0.0) ** 2)
    return np.where(np.isfinite(r), a, 1.0)


def chain_root_weights(is_root: np.ndarray, weight: float,
                       agreement: np.ndarray | None = None) -> np.ndarray:
    """The unary factor of the IMU chains' torso ends (``PSMConfig.chain_root_weight``).

    ``1 + (weight - 1) * a`` on a chain root, 1 elsewhere, ``a`` the root's
    :func:`agreement_factor` (None: 1, the boost on every root).

    Args:
        is_root: ``(N, J)`` bool (:func:`imupose.psm.api.chain_roots`).
        weight: the chain roots' weight where their views agree (> 0).
        agreement: ``(N, J)`` in ``[0, 1]`` or None.
    Returns:
        ``(N, J)`` float32.
    """
    is_root = np.asarray(is_root, dtype=bool)
    if is_root.ndim != 2:
        raise ShapeError(f"is_root: expected (N, J), got {is_root.shape}")
    a = np.ones(is_root.shape) if agreement is None else np.asarray(agreement, np.float64)
    if a.shape != is_root.shape:
        raise ShapeError(f"agreement: expected {is_root.shape}, got {a.shape}")
    return np.where(is_root, 1.0 + (float(weight) - 1.0) * a, 1.0).astype(np.float32)
