r"""ORPSM's log-potentials: heatmap unary, limb-length and IMU-orientation pairwise terms.

Everything is in the log domain (max-sum), so nothing underflows and no sign flips::

    unary      U_j(x)    = log( mean_v H_j^v( A_v proj_v(x) ) + eps )
    length     L(p, c)   = 0                       if | ||c - p|| - l | <= eps_l
                         = -inf                    otherwise ("hard", Eq. 5)
                         = -w (| ||c-p|| - l | - eps_l) / eps_l   ("soft", refinement)
    orientation O(p, c)  = kappa * cos(theta)                      ("cosine", default)
                         = kappa * log(max(cos(theta), floor))     ("paper": log of Eq. 6)
    cos(theta) = (c - p) . o / ||c - p||,  o the IMU direction parent -> child.

``proj_v`` is :func:`imupose.geometry.camera.project_points` with distortion and the
heatmap affine (the projection ORN uses), ``H`` is sampled bilinearly with pixel centres
at integer coordinates, and points projecting outside the heatmap (or behind the camera)
read 0. A NaN IMU direction contributes 0: a missing reading drops only its own term.
The paper's product ``1[length] * cos`` becomes negative for cos < 0 and flips the max;
the "paper" mode keeps Eq. 6's shape but floors the cosine, so it stays a valid log.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from imupose.errors import ShapeError
from imupose.geometry.camera import project_points

ORIENTATION_MODES = ("cosine", "paper")


def sample_heatmaps(
    heatmaps: torch.Tensor, pixels: torch.Tensor, mode: str = "bilinear"
) -> torch.Tensor:
    """Interpolated heatmap values at heatmap pixels; 0 outside the map or for NaN pixels.

    ``mode="bilinear"`` is the paper's; a bilinear interpolant peaks at a pixel centre, so
    it cannot place a joint between pixels. ``"bicubic"`` (clamped at 0) follows a smooth
    peak to a small fraction of a pixel, which the fine refinement levels need.

    Args:
        heatmaps: ``(B, V, J, H, W)``.
        pixels: ``(B, V, J, P, 2)`` heatmap pixels ``(x, y)`` per joint, or
            ``(B, V, 1, P, 2)`` shared by all joints.
    Returns:
        ``(B, V, J, P)`` values, dtype of ``heatmaps``.
    """
    B, V, J, H, W = heatmaps.shape
    P = pixels.shape[-2]
    scale = torch.tensor([2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1)], dtype=pixels.dtype,
                         device=pixels.device)
    g = pixels * scale - 1.0  # align_corners=True: pixel 0 -> -1, W-1 -> +1
    g = torch.where(torch.isfinite(g), g, torch.full_like(g, -4.0)).to(heatmaps.dtype)
    if pixels.shape[2] == 1:
        out = F.grid_sample(
            heatmaps.reshape(B * V, J, H, W), g.reshape(B * V, 1, P, 2),  # (BV, 1, P, 2)
            mode=mode, padding_mode="zeros", align_corners=True,
        )  # (BV, J, 1, P)
    else:
        out = F.grid_sample(
            heatmaps.reshape(B * V * J, 1, H, W), g.reshape(B * V * J, 1, P, 2),
            mode=mode, padding_mode="zeros", align_corners=True,
        )  # (BVJ, 1, 1, P)
    out = out.reshape(B, V, J, P)
    return out.clamp_min(0) if mode != "bilinear" else out


def unary_log_potentials(
    points: torch.Tensor,
    heatmaps: torch.Tensor,
    K: torch.Tensor,
    dist: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    heatmap_from_image: torch.Tensor,
    eps: float = 1e-3,
    mode: str = "bilinear",
    projection_dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """``log(mean over views of the heatmap at each point's projection + eps)``.

    Args:
        points: ``(B, P, 3)`` world mm shared by all joints, or ``(B, J, P, 3)`` per joint.
        heatmaps: ``(B, V, J, H, W)``.
        K: ``(V, 3, 3)``; dist: ``(V, 5)``; R: ``(V, 3, 3)``; t: ``(V, 3)`` (the rig).
        heatmap_from_image: ``(B, V, 2, 3)`` image -> heatmap affines.
        mode: interpolation, ``"bilinear"`` or ``"bicubic"`` (:func:`sample_heatmaps`).
        projection_dtype: dtype of the projection arithmetic.
    Returns:
        ``(B, J, P)`` float32 log-potentials (dtype of ``heatmaps``).
    """
    B, V, J = heatmaps.shape[:3]
    shared = points.ndim == 3
    P = points.shape[-2]
    pts = points.reshape(B, 1, -1, 3)  # (B, 1, J*P or P, 3)
    # float32 positions of a 10 m room are exact to ~1e-3 mm, far below the finest bin.
    pts = pts.to(projection_dtype)
    px = project_points(
        pts, K.to(pts).unsqueeze(0), dist.to(pts).unsqueeze(0), R.to(pts).unsqueeze(0),
        t.to(pts).unsqueeze(0), heatmap_from_image.to(pts),
    )  # (B, V, J*P or P, 2)
    px = px.reshape(B, V, 1 if shared else J, P, 2)
    values = sample_heatmaps(heatmaps, px, mode)  # (B, V, J, P)
    return torch.log(values.mean(dim=1) + eps)  # (B, J, P)


def limb_length_log_potential(
    vectors: torch.Tensor, length: torch.Tensor | float, epsilon: float,
    soft_weight: float | None = None,
) -> torch.Tensor:
    """Limb-length log-potential of hypothesised limb vectors (child - parent).

    Args:
        vectors: ``(..., 3)`` mm.
        length: prior length (mm), a float or a tensor broadcasting with ``vectors[..., 0]``.
        epsilon: tolerance (mm), > 0.
        soft_weight: ``None`` for the hard 0 / -inf constraint; else the slope of the
            linear penalty per ``epsilon`` of excess outside the tolerance.
    Returns:
        ``(...)`` log-potentials (0 inside the shell).
    """
    return length_log_potential_from_norm(vectors.norm(dim=-1), length, epsilon, soft_weight)


def length_log_potential_from_norm(
    norm: torch.Tensor, length: torch.Tensor | float, epsilon: float,
    soft_weight: float | None = None,
) -> torch.Tensor:
    """:func:`limb_length_log_potential` from limb lengths ``norm`` ``(...)`` (mm)."""
    excess = (norm - length).abs() - epsilon
    if soft_weight is None:
        return torch.where(excess <= 0, 0.0, -math.inf).to(norm.dtype)
    return -soft_weight * excess.clamp_min(0) / epsilon


def grid_orientation_weight(
    weight: float | torch.Tensor, spacing_mm: float, length_mm: float | torch.Tensor
) -> float | torch.Tensor:
    r"""``kappa`` of a limb on a grid of ``spacing_mm`` bins (``docs/orpsm.md``).

    ``kappa cos(theta)`` is a von Mises-Fisher log-likelihood with angular variance
    ``~ 1 / kappa``. On a grid the hypothesised limb vector is the true one plus the
    quantisation of both ends, each axis uniform over a bin (variance ``h^2 / 12`` per end);
    its component across the limb (two axes, two ends) has variance ``h^2 / 3``, an angle
    variance ``h^2 / (3 l^2)``. The two errors are independent, so the variances add::

        kappa_h = 1 / (1 / kappa + h^2 / (3 l^2))

    At the first level (125 mm bins, a 252 mm upper arm) ``kappa = 40`` becomes 9.3: the
    coarse grid lets a clear detection hold its joint instead of moving it a whole bin to
    match the IMU, and each refinement level (halving ``h``) gives the IMU back its weight
    (36.7 at 21 mm). ``weight = 0`` stays 0.

    Args:
        weight: ``kappa`` >= 0.
        spacing_mm: the grid's bin spacing ``h``.
        length_mm: the limb's prior length ``l`` (> 0), a float or a tensor.
    """
    if isinstance(weight, (int, float)) and weight <= 0:
        return 0.0
    quant = spacing_mm ** 2 / (3.0 * length_mm ** 2)
    return 1.0 / (1.0 / weight + quant)


def orientation_log_potential(
    vectors: torch.Tensor, direction: torch.Tensor, weight: float,
    mode: str = "cosine", floor: float = 1e-3,
) -> torch.Tensor:
    """Orientation log-potential of limb vectors given the IMU direction (Eq. 6, log form).

    Args:
        vectors: ``(..., 3)`` hypothesised limb vectors child - parent (mm).
        direction: ``(..., 3)`` IMU unit direction parent -> child (broadcasts with
            ``vectors``); NaN rows give 0 (missing reading).
        weight: ``kappa`` >= 0.
        mode: ``"cosine"`` (``kappa cos``) or ``"paper"`` (``kappa log max(cos, floor)``).
    Returns:
        ``(...)`` log-potentials; 0 for zero-length vectors.
    """
    if mode not in ORIENTATION_MODES:
        raise ValueError(f"orientation mode must be one of {ORIENTATION_MODES}, got {mode!r}")
    direction = direction.to(vectors.dtype)
    missing = ~torch.isfinite(direction).all(dim=-1)  # (...)
    o = torch.where(missing.unsqueeze(-1), torch.zeros_like(direction), direction)
    o = o / o.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    norm = vectors.norm(dim=-1)
    return orientation_log_potential_from_dot((vectors * o).sum(-1), norm, missing, weight,
                                              mode, floor)


def orientation_log_potential_from_dot(
    dot: torch.Tensor, norm: torch.Tensor, missing: torch.Tensor, weight: float,
    mode: str = "cosine", floor: float = 1e-3,
) -> torch.Tensor:
    """:func:`orientation_log_potential` from ``dot = v . o`` and ``norm = ||v||`` ``(...)``;
    ``missing`` (broadcasting bool) marks absent readings (their term is 0)."""
    cos = (dot / norm.clamp_min(1e-12)).clamp(-1.0, 1.0)
    pot = weight * cos if mode == "cosine" else weight * torch.log(cos.clamp_min(floor))
    return torch.where(missing | (norm == 0), torch.zeros_like(pot), pot)


def tree_unary_heatmaps(
    fused: np.ndarray,
    detector: np.ndarray,
    imu_limbs: np.ndarray,
    limb_dirs: np.ndarray,
    limb_weights: np.ndarray | None = None,
) -> np.ndarray:
    r"""The heatmaps ORPSM's unary reads with ``fused_unary="detector"`` (count the IMU once).

    ORN's fused map of joint ``j`` is ``lam H_j + (1 - lam) F_j``, ``F_j`` the neighbour's
    heatmap carried along the IMU direction (a 2D, max-over-depth version of the message
    ``max_{x_k} U_k(x_k) + O(x_k - x_j)`` that ORPSM's tree computes in 3D over the same
    limb). Reading the fused map in the unary counts that message a second time and,
    through the neighbour's own fused map, returns ``j``'s evidence to ``j``. This
    function removes the second count: on every joint fed by limbs of the tree's
    orientation term the unary reads the detector's map::

        a_j   = mean over the limbs l touching j with a reading of w_l  (1 if no weights)
        out_j = a_j H_j + (1 - a_j) fused_j

    ``a_j = 1`` (all its limbs in the tree at full weight) is exactly the detector map;
    a limb the tree ignores (weight 0) keeps the fused evidence, which nothing else
    carries. Joints no limb with a reading touches were not fused and stay as given.
    Measured (``docs/orpsm.md``): on the simulated detectors the second count *helps*
    (ORN + ORPSM below SN + ORPSM), so the paper's fused unary stays the default and this
    is the option that isolates the effect.

    Args:
        fused, detector: ``(N, V, J, H, W)`` heatmaps, same shape.
        imu_limbs: ``(L, 2)`` ``(parent, child)`` joint indices.
        limb_dirs: ``(N, L, 3)`` IMU directions (NaN = no reading: that limb fused nothing).
        limb_weights: optional ``(N, L)`` in ``[0, 1]``, the weights of the orientation term.
    Returns:
        ``(N, V, J, H, W)`` float32.
    """
    fused = np.asarray(fused)
    detector = np.asarray(detector)
    if fused.shape != detector.shape or fused.ndim != 5:
        raise ShapeError(f"fused and detector heatmaps: expected the same (N, V, J, H, W) "
                         f"shape, got {fused.shape} and {detector.shape}")
    N, J = fused.shape[0], fused.shape[2]
    limbs = np.asarray(imu_limbs, dtype=np.int64).reshape(-1, 2)
    reading = np.isfinite(np.asarray(limb_dirs, dtype=np.float64)).all(-1)  # (N, L)
    w = np.ones(reading.shape) if limb_weights is None else np.asarray(limb_weights, float)
    wsum, count = np.zeros((N, J)), np.zeros((N, J))
    for li, (p, c) in enumerate(limbs):
        for j in (p, c):  # both ends of a limb were fused along it
            wsum[:, j] += np.where(reading[:, li], w[:, li], 0.0)
            count[:, j] += reading[:, li]
    a = np.where(count > 0, wsum / np.maximum(count, 1), 0.0)[:, None, :, None, None]
    out = a * detector.astype(np.float32) + (1.0 - a) * fused.astype(np.float32)
    return out.astype(np.float32)
