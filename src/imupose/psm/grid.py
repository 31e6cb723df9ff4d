r"""Regular 3D grids of candidate joint positions and the limb-length stencils on them.

Convention, stated once: a cube of side ``size`` centred on ``c`` is cut into ``n`` bins
per axis of spacing ``h = size / n``; bin ``(i, j, k)`` (each in ``0..n-1``) sits at::

    x = c + h * ((i, j, k) - (n - 1) / 2)        flat index = (i * n + j) * n + k

so the bins are the centres of ``n^3`` cells tiling the cube. Volumes over a grid are
``(..., n, n, n)`` tensors indexed ``[..., i, j, k]`` (x, y, z in world axes).

On a regular grid the child bins within the limb-length shell of a parent bin are the
parent bin plus a fixed set of integer offsets (the *stencil*), independent of the parent
bin: ``{d in Z^3 : | h ||d|| - l | <= eps}``. A message from child to parent is then a max
over shifted copies of the child's score volume, never a dense ``n^3 x n^3`` matrix.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch

from imupose.errors import ImuposeError


def bin_offsets(n: int, spacing: float | torch.Tensor, *, dtype=torch.float64, device=None):
    """Positions of the ``n^3`` bins relative to the cube centre.

    Args:
        n: bins per axis.
        spacing: bin spacing ``h`` (mm), a float or a ``(B,)`` tensor (one per frame).
    Returns:
        ``(n^3, 3)`` offsets (mm) in flat-index order, or ``(B, n^3, 3)`` for tensor spacing.
    """
    ijk = _centred_bins(n, dtype, torch.device(device) if device is not None else None)
    if isinstance(spacing, torch.Tensor):
        return ijk * spacing.to(dtype).reshape(-1, 1, 1)  # (B, n^3, 3)
    return ijk * float(spacing)


def cube_grid(center: torch.Tensor, size: float, n: int) -> torch.Tensor:
    """Bin centres of the cube of side ``size`` (mm) around ``center``.

    Args:
        center: ``(B, 3)`` cube centres, world mm.
    Returns:
        ``(B, n^3, 3)`` world positions in flat-index order (dtype/device of ``center``).
    """
    off = bin_offsets(n, size / n, dtype=center.dtype, device=center.device)
    return center.unsqueeze(-2) + off  # (B, n^3, 3)


def limb_stencil(length_mm: float, epsilon_mm: float, spacing_mm: float) -> np.ndarray:
    """Integer offsets ``d`` with ``| spacing * ||d|| - length | <= epsilon``.

    The offset is child bin minus parent bin, so ``spacing * d`` is the hypothesised limb
    vector (child - parent). ``d = 0`` is excluded: a zero-length limb has no direction.

    Returns:
        ``(K, 3)`` int64 offsets, sorted lexicographically.
    """
    if not (length_mm >= 0 and epsilon_mm >= 0 and spacing_mm > 0):
        raise ImuposeError(
            f"limb stencil: need length >= 0, epsilon >= 0, spacing > 0; got "
            f"{length_mm}, {epsilon_mm}, {spacing_mm}"
        )
    R = int(math.floor((length_mm + epsilon_mm) / spacing_mm)) + 1
    r = np.arange(-R, R + 1)
    d = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)  # ((2R+1)^3, 3)
    norm = spacing_mm * np.sqrt((d.astype(np.float64) ** 2).sum(-1))
    keep = (np.abs(norm - length_mm) <= epsilon_mm) & (norm > 0)
    return d[keep].astype(np.int64)


def nearest_offset_gap(length_mm: float, spacing_mm: float) -> float:
    """``min over integer d != 0 of | spacing * ||d|| - length |`` (mm): the smallest
    ``epsilon`` for which :func:`limb_stencil` is not empty.

    ``||d||^2`` runs over the sums of three squares, i.e. every ``k >= 1`` not of the
    form ``4^a (8 b + 7)`` (Legendre), so no stencil is built.
    """
    top = int(math.ceil((length_mm / spacing_mm + 2.0) ** 2))
    k = np.arange(1, top + 1)
    m = k.copy()
    while True:  # strip factors of 4
        four = m % 4 == 0
        if not four.any():
            break
        m = np.where(four, m // 4, m)
    k = k[m % 8 != 7]
    return float(np.abs(spacing_mm * np.sqrt(k) - length_mm).min())


@functools.lru_cache(maxsize=32)
def _centred_bins(n: int, dtype: torch.dtype, device: torch.device | None) -> torch.Tensor:
    """``(n^3, 3)`` bin coordinates ``(i, j, k) - (n - 1) / 2`` in flat-index order (a cached
    constant: callers only read it)."""
    r = torch.arange(n, dtype=dtype, device=device) - (n - 1) / 2
    return torch.stack(torch.meshgrid(r, r, r, indexing="ij"), dim=-1).reshape(-1, 3)  # (n^3, 3)
