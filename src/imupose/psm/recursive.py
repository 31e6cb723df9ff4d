r"""Recursive refinement of a PSM estimate on shrinking local grids (Qiu et al. 2019).

Each joint gets its own small cube of ``n^3`` candidates around its current estimate;
the tree model (unary + limb length + orientation) is solved exactly on these candidate
lists (:func:`~imupose.psm.solver.max_sum_dense`), the estimate moves to the MAP, and the
cube shrinks. With first-level spacing ``h0``::

    level 1:    spacing h_1 = 2 h0 / n     (the local cube spans 2 h0: the estimate's bin
                                            and half of each neighbour, as Qiu et al.'s
                                            2x2x2 grid at +-h0/2 does)
    level k+1:  spacing h_{k+1} = h_k / 2  until h_k < min_bin_mm (that level included)

The local grids are no longer shared between joints, so the hard shell would leave some
candidate pairs with no feasible partner; refinement therefore uses the soft length
penalty (``potentials.limb_length_log_potential`` with ``soft_weight``), which is 0
inside the same ``epsilon`` shell and decreases linearly outside it.
"""

from __future__ import annotations

import functools

import torch

from imupose.psm.grid import bin_offsets
from imupose.psm.potentials import (
    grid_orientation_weight,
    length_log_potential_from_norm,
    orientation_log_potential_from_dot,
    unary_log_potentials,
)
from imupose.psm.solver import max_sum_dense
from imupose.skeleton import Skeleton


def refinement_spacings(first_spacing: float, local_bins: int, min_bin_mm: float,
                        max_levels: int) -> list[float]:
    """The spacing of each refinement level (see the module docstring)."""
    out: list[float] = []
    h = 2.0 * first_spacing / local_bins
    while len(out) < max_levels:
        out.append(h)
        if h < min_bin_mm:
            break
        h /= 2.0
    return out


def refine_poses(
    poses: torch.Tensor,
    heatmaps: torch.Tensor,
    rig: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    heatmap_from_image: torch.Tensor,
    skeleton: Skeleton,
    lengths: torch.Tensor,
    spacings: list[float],
    local_bins: int,
    epsilon_mm: float,
    length_weight: float,
    directions: torch.Tensor | None = None,
    orientation_weight: float = 0.0,
    orientation_mode: str = "cosine",
    unary_eps: float = 1e-3,
    interpolation: str = "bicubic",
    direction_weights: torch.Tensor | None = None,
    grid_weighting: bool = False,
    unary_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Refine ``poses`` level by level on local grids.

    Args:
        poses: ``(B, J, 3)`` float64 world mm, the first-level MAP.
        heatmaps: ``(B, V, J, H, W)``.
        rig: ``(K (V,3,3), dist (V,5), R (V,3,3), t (V,3))``.
        heatmap_from_image: ``(B, V, 2, 3)``.
        lengths: ``(J,)`` float64 prior length of each joint's limb to its parent
            (the root's entry is unused).
        spacings: per-level spacing (:func:`refinement_spacings`).
        directions: optional ``(B, J, 3)`` IMU direction of each joint's limb
            (parent -> child), NaN where none or missing.
        direction_weights: optional ``(B, J)`` factor on each joint's orientation term.
        grid_weighting: each level's ``kappa`` per limb from its spacing and the limb's
            length (:func:`~imupose.psm.potentials.grid_orientation_weight`).
        unary_weights: optional ``(B, J)`` factor on each joint's unary (the first level's
            :func:`~imupose.psm.potentials.evidence_weights`).
    Returns:
        ``(B, J, 3)`` float64 refined poses.
    """
    K, dist, R, t = rig
    B, J, _ = poses.shape
    dev = poses.device
    # All limbs at once: at batch 1 the per-op cost, not the arithmetic, is the time.
    limbs = torch.tensor(skeleton.limbs, dtype=torch.int64, device=dev).reshape(-1, 2)
    par, chi = limbs[:, 0], limbs[:, 1]  # (L,) each
    L = len(chi)
    # 0-dim float64 lengths entered float32 arithmetic as float32 scalars; same values.
    limb_lengths = lengths.index_select(0, chi).float().reshape(1, L, 1, 1)  # (1, L, 1, 1)
    use_dirs = directions is not None and orientation_weight > 0
    if use_dirs:
        missing = ~torch.isfinite(directions).all(-1)  # (B, J)
        o = torch.where(missing.unsqueeze(-1), torch.zeros_like(directions), directions)
        o = o / o.norm(dim=-1, keepdim=True).clamp_min(1e-12)  # (B, J, 3)
        limb_o = o.index_select(1, chi).float()  # (B, L, 3)
        limb_missing = missing.index_select(1, chi)[:, :, None, None]  # (B, L, 1, 1)
        limb_dw = None
        if direction_weights is not None:
            limb_dw = direction_weights.index_select(1, chi)[:, :, None, None]  # (B, L, 1, 1)
    for h in spacings:
        local, local32, delta_sq = _local_grid(local_bins, h, poses.dtype, dev)
        cand = poses.unsqueeze(2) + local  # (B, J, M, 3)
        unary = unary_log_potentials(cand, heatmaps, K, dist, R, t, heatmap_from_image,
                                     unary_eps, interpolation)  # (B, J, M) float32
        if unary_weights is not None:
            unary = unary * unary_weights.unsqueeze(-1).to(unary.dtype)
        # Limb vector of candidate pair (a of parent, b of child): D + off_b - off_a with
        # D = X_c - X_p, so norms and dots split into (B, L) / (M,) / (M, M) pieces and no
        # (B, L, M, M, 3) tensor is built.
        # Relative quantities are small, so float32 is exact enough (< 1e-4 mm).
        D = (poses.index_select(1, chi) - poses.index_select(1, par)).float()  # (B, L, 3)
        Doff = D @ local32.T  # (B, L, M)
        norm_sq = ((D * D).sum(-1)[..., None, None]
                   + 2 * (Doff[..., None, :] - Doff[..., :, None]) + delta_sq)  # (B, L, Ma, Mb)
        norm = norm_sq.clamp_min(0).sqrt()
        pairwise = length_log_potential_from_norm(norm, limb_lengths, epsilon_mm, length_weight)
        if use_dirs:
            kappa = (grid_orientation_weight(orientation_weight, h, limb_lengths)
                     if grid_weighting else orientation_weight)  # (1, L, 1, 1) or float
            ooff = limb_o @ local32.T  # (B, L, M)
            dot = ((D * limb_o).sum(-1)[..., None, None] + ooff[..., None, :]
                   - ooff[..., :, None])  # (B, L, M_a, M_b)
            o_pot = orientation_log_potential_from_dot(
                dot, norm, limb_missing, kappa, orientation_mode
            )
            if limb_dw is not None:
                o_pot = o_pot * limb_dw.to(o_pot.dtype)
            pairwise = pairwise + o_pot
        index, _ = max_sum_dense(unary, skeleton, pairwise)  # (B, J)
        poses = cand.gather(2, index[:, :, None, None].expand(B, J, 1, 3)).squeeze(2)
    return poses


@functools.lru_cache(maxsize=64)
def _local_grid(n: int, h: float, dtype: torch.dtype, device: torch.device):
    """Constants of one level's local grid, cached (read-only to callers).

    Returns:
        ``local`` ``(M, 3)`` offsets in ``dtype``, the same in float32, and ``delta_sq``
        ``(M_a, M_b)`` float32 ``||off_b - off_a||^2``.
    """
    local = bin_offsets(n, h, dtype=dtype, device=device)  # (M, 3)
    local32 = local.float()
    delta = local32.unsqueeze(0) - local32.unsqueeze(1)  # (M_a, M_b, 3)
    return local, local32, (delta * delta).sum(-1)
