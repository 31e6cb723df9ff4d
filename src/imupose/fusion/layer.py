r"""ORN's parameter-free IMU-guided fusion layer (Zhang et al., CVPR 2020, Eqs. 2-3).

For an IMU limb ``parent -> child`` with world unit direction ``o`` and length ``l``, the
*units* are its two directions: ``(src, dst, s) = (parent, child, +1)`` and
``(child, parent, -1)``. For every pixel ``p`` of joint ``src`` in view ``i``::

    P_k   = C_i + z_k w_p                         z_k: camera-i depth hypotheses (mm)
    Q_k   = P_k + s o l
    F_v(p) = max_k  H_dst^v( proj_v(Q_k) )        bilinear read, 0 outside / behind camera
    F(p)   = mean_v F_v(p)   (cross, Eq. 3)   or  F_i(p)   (same, Eq. 2)
    out_j  = lam H_j + (1 - lam) mean_{units u with src_u = j} F_u     (joints IMUs touch)

Joints that no valid unit feeds (no IMU limb, or its direction is NaN for that sample)
are returned unchanged. Gradients flow to the heatmaps; the geometry is a constant.

Speed: the sample positions depend only on the rig and the IMU directions, so they are
computed once per forward for all units, source and target views. Per ray, only the run
of hypotheses that can land inside the target heatmap is projected and read
(:func:`~imupose.fusion.geometry.visible_depth_interval`); the others read exactly 0, so
the result equals the dense formula (``_naive.py``) to rounding. Each unit's rays are
sorted by run length and read in chunks of ``(rays, Lm)`` samples (``Lm``: the chunk's
longest run); a chunk's coordinates are ``(const + slope rho^j) / (const_z + slope_z
rho^j)``, three broadcast planes and one division, read by one ``grid_sample``. In the
4-view, 64x64, 8-limb, K = 100 benchmark that is ~51 M in-run samples of the dense
105 M (~61 M with the chunks' padding).

Backends (``FusionConfig.backend``): the above is the torch one (any device). On CPU
tensors with numba installed, ``"auto"`` (default) runs the same per-ray max instead in
the compiled kernel of :mod:`imupose.fusion._numba_kernel` (reads of exactly the visible
runs, no padding; the same values to rounding and the same gradients), ~2.7x faster.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from imupose.errors import ImuposeError, ShapeError
from imupose.fusion.config import FusionConfig
from imupose.fusion.geometry import (
    depth_hypotheses,
    grid_affine,
    source_rays,
    target_boxes,
    visible_depth_interval,
)
from imupose.skeleton import Skeleton

# grid value that reads exactly 0 with zeros padding for any heatmap size
_OUTSIDE = -2.0
# samples whose heatmaps peak above this are fused rescaled (see ``forward``)
_RESCALE_ABOVE = float(2 ** 20)


def _limb_pairs(imu_limbs) -> torch.Tensor:
    """``(L, 2)`` long ``(parent, child)`` indices from a Skeleton or an index array."""
    if isinstance(imu_limbs, Skeleton):
        return torch.as_tensor(imu_limbs.imu_limb_indices, dtype=torch.long)
    pairs = torch.as_tensor(np.asarray(imu_limbs), dtype=torch.long).reshape(-1, 2)
    return pairs


def _per_view(name: str, x, B: int, V: int, trailing: tuple[int, ...], dtype, device):
    """``(V, *trailing)`` or ``(B, V, *trailing)`` -> ``(B, V, *trailing)`` tensor."""
    x = torch.as_tensor(x).to(dtype=dtype, device=device)
    if tuple(x.shape) == (V, *trailing):
        return x.unsqueeze(0).expand(B, V, *trailing)
    if tuple(x.shape) == (B, V, *trailing):
        return x
    raise ShapeError(
        f"{name}: expected shape (V, {', '.join(map(str, trailing))}) or (B, V, ...) with "
        f"B={B}, V={V}, got {tuple(x.shape)}"
    )


class OrientationFusion(nn.Module):
    """IMU-guided cross-joint (and cross-view) heatmap fusion, no learnable parameters.

    Args:
        config: :class:`FusionConfig` (defaults: the paper's).
        imu_limbs: default IMU limbs, a :class:`~imupose.skeleton.Skeleton` or an
            ``(L, 2)`` array of ``(parent, child)`` joint indices; ``forward`` may override.
    """

    def __init__(self, config: FusionConfig | None = None, imu_limbs=None) -> None:
        super().__init__()
        self.config = config or FusionConfig()
        pairs = _limb_pairs(imu_limbs) if imu_limbs is not None else torch.zeros(0, 2).long()
        self.register_buffer("imu_limbs", pairs, persistent=False)

    def forward(
        self,
        heatmaps: torch.Tensor,
        K,
        dist,
        R,
        t,
        heatmap_from_image,
        limb_dirs,
        limb_lengths_mm,
        imu_limbs=None,
        root_depth=None,
        limb_weights=None,
    ) -> torch.Tensor:
        """Fuse heatmaps.

        Args:
            heatmaps: ``(B, V, J, H, W)`` (float32 or float64, any device).
            K: ``(V, 3, 3)`` or ``(B, V, 3, 3)``; dist: ``(V, 5)``/``(B, V, 5)`` or None;
                R: ``(V, 3, 3)``/``(B, V, 3, 3)`` world -> camera; t: ``(V, 3)``/``(B, V, 3)``
                mm.
            heatmap_from_image: ``(V, 2, 3)`` or ``(B, V, 2, 3)`` image px -> heatmap px.
            limb_dirs: ``(B, L, 3)`` world unit vectors parent -> child; NaN = no reading.
            limb_lengths_mm: ``(L,)`` or ``(B, L)`` prior limb lengths.
            imu_limbs: ``(L, 2)`` joint indices or a Skeleton; default: the constructor's.
            root_depth: optional ``(B, V)`` camera-frame root depth (mm) for
                ``config.root_band_mm``.
            limb_weights: optional ``(B, L)`` reliability in ``[0, 1]`` of each IMU limb
                (:mod:`imupose.imu.reliability`). A joint's fused map becomes
                ``(1 - m) H + m F_w`` with ``m = (1 - lam) mean_u w_u`` and ``F_w`` the
                ``w``-weighted mean of its units, so weight 0 drops a limb (unchanged
                heatmaps when no other limb feeds the joint) and all-ones (or None) is
                the paper's fusion.
        Returns:
            ``(B, V, J, H, W)`` fused heatmaps, same dtype and device.
        """
        cfg = self.config
        if not isinstance(heatmaps, torch.Tensor) or heatmaps.ndim != 5:
            raise ShapeError(
                f"heatmaps: expected a (B, V, J, H, W) tensor, got "
                f"{tuple(getattr(heatmaps, 'shape', ()))}"
            )
        B, V, J, H, W = heatmaps.shape
        # The fused map is positively homogeneous in the heatmaps, but its mean over V
        # views of reads can overflow float32 for huge scales: samples peaking above
        # _RESCALE_ABOVE are fused divided by a power of two (exact) and scaled back.
        # Detector maps (peaks near 1) take no extra step and come out bit for bit.
        peak = heatmaps.detach().reshape(B, -1).amax(dim=1) if heatmaps.numel() else None
        big = None if peak is None else (peak > _RESCALE_ABOVE) & torch.isfinite(peak)
        if big is not None and bool(big.any()):
            scale = torch.where(big, torch.exp2(torch.ceil(torch.log2(peak))),
                                torch.ones_like(peak)).view(B, 1, 1, 1, 1)
            return self.forward(heatmaps / scale, K, dist, R, t, heatmap_from_image,
                                limb_dirs, limb_lengths_mm, imu_limbs, root_depth,
                                limb_weights) * scale
        dev = heatmaps.device
        f64 = torch.float64
        # .to(dev): the layer has no parameters, so callers rarely move it to the device
        pairs = (_limb_pairs(imu_limbs) if imu_limbs is not None else self.imu_limbs).to(dev)
        L = pairs.shape[0]
        if L and (pairs.min() < 0 or pairs.max() >= J):
            raise ShapeError(f"imu_limbs: joint indices must lie in [0, {J}), got {pairs.tolist()}")
        Kb = _per_view("K", K, B, V, (3, 3), f64, dev)
        db = (
            torch.zeros(B, V, 5, dtype=f64, device=dev)
            if dist is None
            else _per_view("dist", dist, B, V, (5,), f64, dev)
        )
        Rb = _per_view("R", R, B, V, (3, 3), f64, dev)
        tb = _per_view("t", t, B, V, (3,), f64, dev)
        Ab = _per_view("heatmap_from_image", heatmap_from_image, B, V, (2, 3), f64, dev)
        dirs = torch.as_tensor(limb_dirs).to(dtype=f64, device=dev)
        if tuple(dirs.shape) != (B, L, 3):
            raise ShapeError(f"limb_dirs: expected shape ({B}, {L}, 3), got {tuple(dirs.shape)}")
        lengths = torch.as_tensor(limb_lengths_mm).to(dtype=f64, device=dev)
        if tuple(lengths.shape) == (L,):
            lengths = lengths.expand(B, L)
        elif tuple(lengths.shape) != (B, L):
            raise ShapeError(
                f"limb_lengths_mm: expected shape ({L},) or ({B}, {L}), got {tuple(lengths.shape)}"
            )
        if root_depth is not None:
            root_depth = torch.as_tensor(root_depth).to(dtype=f64, device=dev)
            if tuple(root_depth.shape) != (B, V):
                raise ShapeError(
                    f"root_depth: expected shape ({B}, {V}), got {tuple(root_depth.shape)}"
                )

        weights = None
        if limb_weights is not None:
            weights = torch.as_tensor(limb_weights).to(dtype=f64, device=dev)
            if tuple(weights.shape) != (B, L) or not bool(
                ((weights >= 0) & (weights <= 1)).all()
            ):
                raise ShapeError(f"limb_weights: expected shape ({B}, {L}) with values in "
                                 f"[0, 1], got {tuple(weights.shape)}")
            # A zero-weight limb feeds nothing: drop it like a missing reading.
            dirs = torch.where((weights > 0).unsqueeze(-1), dirs, torch.nan)

        units = _units(dirs, lengths, pairs)
        if units is None:
            return heatmaps
        b_u, src_u, dst_u, delta_u = units
        U = b_u.shape[0]
        with torch.no_grad():
            depths = depth_hypotheses(
                cfg.num_depths, cfg.depth_min_mm, cfg.depth_max_mm, (B, V), root_depth,
                cfg.root_band_mm, f64, dev,
            )  # (B, V, K)
            stride = int(cfg.source_stride)
            centre, w = source_rays(Kb, db, Rb, tb, Ab, H, W, stride)  # (B,V,3), (B,V,P,3)
            has_dist = bool((db != 0).any())
            boxes = target_boxes(Kb, db, Ab, H, W, cfg.sampling, has_dist)  # (B, V, 4)
            M = grid_affine(Kb, Ab, H, W)  # (B, V, 2, 3)
        pos_dtype = f64 if heatmaps.dtype == f64 else torch.float32

        kernel = _numba_kernel(cfg.backend, dev, heatmaps.dtype)
        if kernel is not None:
            m_pix = _pixel_affine(M, H, W)  # (B, V, 2, 3)

        P = w.shape[2]  # source rays: H * W, or the strided subset
        fused_sum = heatmaps.new_zeros((U, V, P))  # (U, V_src, P)
        for i in range(V):
            targets = range(V) if cfg.mode == "cross" else (i,)
            for v in targets:
                if kernel is not None:
                    read = _compiled_read(
                        kernel, heatmaps, i, v, b_u, dst_u, delta_u, centre, w, Rb, tb, boxes,
                        depths, m_pix, db, has_dist, cfg.sampling == "nearest",
                    )
                else:
                    chunks = _sample_grids(
                        i, v, b_u, delta_u, centre, w, Rb, tb, boxes, depths, M,
                        db if has_dist else None, pos_dtype, cfg.max_chunk_samples,
                        read_masks_nonfinite=cfg.sampling == "nearest" and dev.type == "cpu",
                    )
                    read = self._read(heatmaps, v, b_u, dst_u, chunks)
                if read is not None:  # None: no ray sees view v's heatmap, all read 0
                    fused_sum[:, i] = fused_sum[:, i] + read
        fused_units = fused_sum / len(targets)  # (U, V, P)
        if stride > 1:
            fused_units = _upsample(fused_units, H, W, stride)  # (U, V, HW)

        slot = b_u * J + src_u  # (U,)
        if weights is not None:
            return _weighted_mix(heatmaps, fused_units, slot, weights, dirs, lengths, cfg.lam)
        # Average over the units that feed each (sample, joint).
        sums = heatmaps.new_zeros((B * J, V, H * W)).index_add(0, slot, fused_units)
        counts = torch.zeros(B * J, dtype=heatmaps.dtype, device=dev).index_add(
            0, slot, torch.ones(U, dtype=heatmaps.dtype, device=dev)
        )
        fed = (counts > 0).view(B, J)
        mean = (sums / counts.clamp(min=1).view(-1, 1, 1)).view(B, J, V, H, W)
        mean = mean.permute(0, 2, 1, 3, 4)  # (B, V, J, H, W)
        lam = cfg.lam
        out = lam * heatmaps + (1.0 - lam) * mean
        return torch.where(fed.view(B, 1, J, 1, 1), out, heatmaps)

    def _read(self, heatmaps, v, b_u, dst_u, chunks) -> torch.Tensor | None:
        """Max over the planned samples of the linked joints' view-v heatmaps, ``(U, HW)``."""
        images = heatmaps[b_u, v, dst_u].unsqueeze(1)  # (U, 1, H, W)
        perm, ordered = None, None
        for item in chunks:
            if item[0] == "perm":
                perm = item[1]  # (U, P) ray order of the chunks (ascending run length)
                # rays left unwritten see no hypothesis: max(0, ...) = 0
                ordered = heatmaps.new_zeros(perm.shape)  # (U, P) in sorted order
                continue
            u, q0, q1, grid, below_k = item
            vals = F.grid_sample(
                images[u : u + 1],
                grid.to(heatmaps.dtype) if grid.dtype != heatmaps.dtype else grid,
                mode=self.config.sampling, padding_mode="zeros", align_corners=False,
            )  # (1, 1, R, Lmax)
            best = vals.amax(dim=-1).squeeze(1)  # (1, R)
            # Hypotheses outside the run read exactly 0 in the dense formula.
            ordered[u : u + 1, q0:q1] = torch.where(below_k, best.clamp(min=0.0), best)
        if perm is None:
            return None
        return heatmaps.new_zeros(perm.shape).scatter(1, perm, ordered)  # back to ray order


@functools.cache
def _import_kernel():
    """The :mod:`imupose.fusion._numba_kernel` module, or None when numba does not import."""
    try:
        from imupose.fusion import _numba_kernel
    except ImportError:
        return None
    return _numba_kernel


def _numba_kernel(backend: str, device: torch.device, dtype: torch.dtype = torch.float32):
    """The compiled kernel module if ``backend`` selects it for heatmaps on ``device`` of
    ``dtype``, else None (the torch backend)."""
    if backend == "torch":
        return None
    kernel = _import_kernel()
    fits = device.type == "cpu" and dtype in (torch.float32, torch.float64)
    if backend == "numba":
        if kernel is None:
            raise ImuposeError(
                "FusionConfig.backend='numba' needs numba, which is not importable: "
                "pip install 'imupose[fast]' (numba>=0.60), or use backend='auto' or 'torch'"
            )
        if not fits:
            raise ImuposeError(
                "FusionConfig.backend='numba' runs on float32 / float64 CPU tensors, got "
                f"{dtype} heatmaps on {device}; use backend='auto' or 'torch' for these"
            )
        return kernel
    return kernel if fits else None  # "auto"


def _pixel_affine(M: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """Grid affine ``M (B, V, 2, 3)`` -> heatmap-pixel affine, ``(B, V, 2, 3)``.

    Undoes grid_sample's normalisation (``align_corners=False``): ``x = ((g + 1) W - 1) / 2``.
    """
    scale = torch.tensor([W / 2.0, H / 2.0], dtype=M.dtype, device=M.device)
    m_pix = M * scale[:, None]
    m_pix[..., :, 2] += torch.tensor([(W - 1) / 2.0, (H - 1) / 2.0], dtype=M.dtype,
                                     device=M.device)
    return m_pix


def _compiled_read(kernel, heatmaps, i, v, b_u, dst_u, delta_u, centre, w, Rb, tb, boxes,
                   depths, m_pix, dist, has_dist, nearest) -> torch.Tensor:
    """:meth:`OrientationFusion._read` by the numba kernel, ``(U, P)``.

    Geometry as :func:`_sample_grids` plus ``m_pix (B, V, 2, 3)`` (:func:`_pixel_affine`)
    and ``dist (B, V, 5)``. The kernel finds each ray's visible run itself (the formula of
    :func:`~imupose.fusion.geometry.visible_depth_interval`, per ray in registers: in
    torch that step took ~0.06 s of the benchmark's ~0.2 s frame). Differentiable in
    ``heatmaps`` through :class:`~imupose.fusion._numba_kernel.MaxRead`.
    """
    a, c_b = _rays_in_view(i, v, b_u, delta_u, centre, w, Rb, tb)
    np_ = lambda x: x.contiguous().numpy()  # noqa: E731 (the kernel wants C-contiguous)
    geometry = dict(
        group=np_(b_u), a=np_(a), c=np_(c_b), depths=np_(depths[b_u, i]),
        m_pix=np_(m_pix[b_u, v]), dist=np_(dist[b_u, v]), box=np_(boxes[b_u, v]),
        has_dist=has_dist,
    )  # (U,), (U, 3), (B, P, 3), (U, K), (U, 2, 3), (U, 5), (U, 4)
    images = heatmaps[b_u, v, dst_u]  # (U, H, W)
    return kernel.MaxRead.apply(images, geometry, nearest)


def _weighted_mix(heatmaps, fused_units, slot, weights, dirs, lengths, lam):
    """Reliability-weighted mix (see ``forward``'s ``limb_weights``), ``(B, V, J, H, W)``.

    Units come in ``_units``' order (valid (sample, limb) pairs, two directions each), so
    each unit's weight is read off the same nonzero pattern.
    """
    B, V, J, H, W = heatmaps.shape
    norm = dirs.norm(dim=-1)
    valid = (torch.isfinite(dirs / norm.unsqueeze(-1)).all(-1) & torch.isfinite(lengths)
             & (norm > 0))  # (B, L) exactly the limbs ``_units`` kept
    b, limb = torch.nonzero(valid, as_tuple=True)
    w_u = weights[b, limb].repeat_interleave(2).to(heatmaps.dtype)  # (U,)
    ones = torch.ones_like(w_u)
    sums = heatmaps.new_zeros((B * J, V, H * W)).index_add(0, slot,
                                                            fused_units * w_u[:, None, None])
    wsum = torch.zeros(B * J, dtype=heatmaps.dtype, device=heatmaps.device).index_add(0, slot,
                                                                                     w_u)
    count = torch.zeros_like(wsum).index_add(0, slot, ones)
    mean = (sums / wsum.clamp(min=1e-30).view(-1, 1, 1)).view(B, J, V, H, W)
    mean = mean.permute(0, 2, 1, 3, 4)  # (B, V, J, H, W)
    mix = ((1.0 - lam) * wsum / count.clamp(min=1)).view(B, 1, J, 1, 1)
    out = (1.0 - mix) * heatmaps + mix * mean
    return torch.where((wsum > 0).view(B, 1, J, 1, 1), out, heatmaps)


def _units(dirs: torch.Tensor, lengths: torch.Tensor, pairs: torch.Tensor):
    """Both directions of every valid (sample, IMU limb).

    Returns ``b (U,)``, ``src (U,)``, ``dst (U,)`` long and ``delta (U, 3)`` = ``s o l``
    float64, or None when no limb has a reading.
    """
    B, L = dirs.shape[:2]
    if L == 0:
        return None
    norm = dirs.norm(dim=-1, keepdim=True)
    o = dirs / norm  # (B, L, 3)
    valid = torch.isfinite(o).all(-1) & torch.isfinite(lengths) & (norm.squeeze(-1) > 0)
    b, limb = torch.nonzero(valid, as_tuple=True)  # (Uv,)
    if b.numel() == 0:
        return None
    off = o[b, limb] * lengths[b, limb].unsqueeze(-1)  # (Uv, 3) parent -> child
    b_u = torch.stack((b, b), dim=1).reshape(-1)  # (U,) units ordered (sample, limb, dir)
    src_u = torch.stack((pairs[limb, 0], pairs[limb, 1]), dim=1).reshape(-1)
    dst_u = torch.stack((pairs[limb, 1], pairs[limb, 0]), dim=1).reshape(-1)
    delta_u = torch.stack((off, -off), dim=1).reshape(-1, 3)  # (U, 3)
    return b_u, src_u, dst_u, delta_u


@torch.no_grad()
def _rays_in_view(i, v, b_u, delta_u, centre, w, Rb, tb):
    """Source view ``i``'s shifted rays in camera ``v``: ``X(z) = a_u + z c_b[b_u]``.

    Arguments as :func:`_sample_grids`. Returns ``a (U, 3)`` and ``c_b (B, HW, 3)``.
    """
    Rv, tv = Rb[b_u, v], tb[b_u, v]  # (U, 3, 3), (U, 3)
    a = ((centre[b_u, i] + delta_u).unsqueeze(-2) @ Rv.transpose(-1, -2)).squeeze(-2) + tv
    # The directions depend on the sample, not on the unit's limb offset.
    c_b = w[:, i] @ Rb[:, v].transpose(-1, -2)  # (B, HW, 3) camera-v ray directions
    return a, c_b


@torch.no_grad()
def _visible_runs(i, v, b_u, delta_u, centre, w, Rb, tb, boxes, depths):
    """Rays of source view ``i`` in camera ``v`` and their visible runs of hypotheses.

    Arguments as :func:`_sample_grids`. Returns ``a (U, 3)`` and ``c_b (B, HW, 3)``
    (:func:`_rays_in_view`) and ``k_lo``, ``count`` ``(U, HW)``.
    """
    a, c_b = _rays_in_view(i, v, b_u, delta_u, centre, w, Rb, tb)
    k_lo, count = visible_depth_interval(a, c_b, boxes[:, v], depths[:, i], b_u)  # (U, HW)
    return a, c_b, k_lo, count


@torch.no_grad()
def _sample_grids(i, v, b_u, delta_u, centre, w, Rb, tb, boxes, depths, M, dist, pos_dtype,
                  max_chunk_samples, read_masks_nonfinite=False):
    """Yield the sample grids of source view ``i`` read in target view ``v``, in chunks.

    Args: per-unit ``b_u (U,)``, ``delta_u (U, 3)``; per-view geometry from
    :mod:`~imupose.fusion.geometry` (``centre (B, V, 3)``, ``w (B, V, HW, 3)``, ``boxes
    (B, V, 4)``, ``depths (B, V, K)`` geometric, ``M (B, V, 2, 3)``); ``dist (B, V, 5)``
    or None when every view is distortion-free. ``read_masks_nonfinite``: the reader
    returns 0 for infinite coordinates, so the final clamp of the grid can be skipped.
    Yields:
        First ``("perm", perm (U, P))``: each unit's rays sorted by run length, so that a
        chunk pads little. Then ``(u, q0, q1, grid (1, R, Lmax, 2), below_k (1, R))`` for
        unit ``u``'s sorted rays ``q0:q1`` (rays not yielded see no hypothesis);
        ``below_k`` marks rays with hypotheses outside the window (those read 0).
        Nothing when no ray sees view v.
    """
    a, c_b, k_lo, count = _visible_runs(i, v, b_u, delta_u, centre, w, Rb, tb, boxes, depths)
    c = c_b[b_u]  # (U, HW, 3)
    dep = depths[b_u, i]  # (U, K)
    box = boxes[b_u, v]  # (U, 4)
    if int(count.max()) == 0:
        return
    U, P = count.shape
    K = dep.shape[1]
    counts_sorted, perm = torch.sort(count, dim=1)  # ascending, (U, P)
    yield "perm", perm
    # Per-ray coefficients in sorted order, once: a chunk then only slices them.
    if dist is None:  # M (X / X_z) = (M a + z M c) / X_z: grid coordinates directly
        Mv = M[b_u, v]  # (U, 2, 3)
        const = torch.cat(((Mv @ a.unsqueeze(-1)).squeeze(-1), a[:, 2:]), -1)  # (U, 3)
        c = torch.cat((c @ Mv.transpose(-1, -2), c[..., 2:]), -1)  # (U, HW, 3)
    else:  # X itself; (x', y') are distorted below
        const = a
    c_sorted = c.gather(1, perm.unsqueeze(-1).expand(-1, -1, 3)).transpose(1, 2)  # (U, 3, P)
    k_sorted = k_lo.gather(1, perm)  # (U, P)
    below_k = counts_sorted < K  # (U, P) rays with hypotheses outside their run
    # z_{k+j} = z_k rho^j: the window of a ray is one power table times its first depth.
    log_rho = (dep[:, -1].log() - dep[:, 0].log()) / max(K - 1, 1)  # (U,)
    j = torch.arange(K, device=c.device, dtype=torch.float64)
    powers = torch.exp(j * log_rho.unsqueeze(-1)).to(pos_dtype)  # (U, K) rho^j
    const = const.to(pos_dtype)
    Mv_pos = M[b_u, v].to(pos_dtype)  # (U, 2, 3)
    dist_v = None if dist is None else dist[b_u, v].to(pos_dtype)  # (U, 5)
    for u in range(U):  # one unit at a time: a chunk pads only to its own longest run
        q1 = P
        while q1 > 0:
            Lm = int(counts_sorted[u, q1 - 1])
            if Lm == 0:  # the remaining rays see nothing
                break
            q0 = max(0, q1 - max(1, max_chunk_samples // Lm))
            grid = _window_grid(
                u, q0, q1, Lm, k_sorted, dep, c_sorted, const, powers, box, Mv_pos, dist_v,
                pos_dtype, clamp=dist is None and not read_masks_nonfinite,
            )
            yield u, q0, q1, grid, below_k[u : u + 1, q0:q1]
            q1 = q0


def _window_grid(u, q0, q1, Lm, k_sorted, dep, c_sorted, const, powers, box, Mv, dist_v,
                 pos_dtype, clamp):
    """Grid coordinates of unit ``u``'s sorted rays ``q0:q1``, ``Lm`` hypotheses each.

    Arguments as prepared by :func:`_sample_grids` (``k_sorted (U, P)``, ``dep (U, K)``,
    ``c_sorted (U, 3, P)``, ``const (U, 3)``, ``powers (U, K)``, ``box (U, 4)``,
    ``Mv (U, 2, 3)``, ``dist_v (U, 5)`` or None). Returns a ``(1, R, Lm, 2)`` view.
    """
    K = dep.shape[1]
    s = slice(u, u + 1)
    # Window start, moved back where the run ends near the last hypothesis.
    ks = k_sorted[s, q0:q1].clamp(max=K - Lm)  # (1, R)
    zs = dep[s].gather(1, ks)  # (1, R) first depth of each window
    slope = (c_sorted[s, :, q0:q1] * zs.unsqueeze(1)).to(pos_dtype)  # (1, 3, R)
    planes = _affine_planes(slope, const[s], powers[s, :Lm])  # (1, 3, R, Lm)
    den = planes[:, 2]  # (1, R, Lm) = X_z
    behind = den <= 0 if bool(den.amin() <= 0) else None
    xy = planes[:, :2].div_(den.unsqueeze(1))  # (1, 2, R, Lm)
    if dist_v is not None:
        for d in range(2):  # undistorted (x', y'), kept inside the grown box
            lo = box[s, 2 * d, None, None].to(pos_dtype)
            hi = box[s, 2 * d + 1, None, None].to(pos_dtype)
            xy[:, d].clamp_(lo, hi)
        xd, yd = _distort_xy(xy[:, 0], xy[:, 1], dist_v[s])
        for d in range(2):  # M (x'', y'', 1)
            m = Mv[s, d, :, None, None]  # (1, 3, 1, 1)
            torch.addcmul(m[:, 2], xd, m[:, 0], out=xy[:, d]).addcmul_(yd, m[:, 1])
    if behind is not None:
        xy.masked_fill_(behind.unsqueeze(1), _OUTSIDE)
    if clamp:  # with distortion the coordinates are bounded by the box already
        xy.clamp_(-2.0, 2.0)
    return xy.permute(0, 2, 3, 1)  # (1, R, Lm, 2) view


def _affine_planes(slope: torch.Tensor, const: torch.Tensor, powers: torch.Tensor):
    """``const_d + slope_dr powers_j`` for the 3 coordinates ``d``, ``(U, 3, R, Lm)``.

    ``slope`` ``(U, 3, R)``, ``const`` ``(U, 3)``, ``powers`` ``(U, Lm)``. A broadcast
    multiply then an in-place add: two streaming passes. (A GEMM with inner size 2 is
    several times slower for the short windows, and ``baddbmm``'s bias costs a copy.)
    The planes come out contiguous, which the division and grid_sample's permuted read
    want.
    """
    U, _, R_ = slope.shape
    # An explicit contiguous output: left to itself, the broadcast picks the output
    # layout from the inputs' strides, which can transpose (R, Lm) and slow every pass.
    planes = torch.empty((U, 3, R_, powers.shape[1]), dtype=slope.dtype, device=slope.device)
    torch.mul(slope.unsqueeze(-1), powers[:, None, None, :], out=planes)
    return planes.add_(const[:, :, None, None])  # (U, 3, R, Lm)


def _upsample(coarse: torch.Tensor, H: int, W: int, stride: int) -> torch.Tensor:
    """``(U, V, H' W')`` values at every ``stride``-th pixel -> ``(U, V, H W)`` (bilinear)."""
    U, V, _ = coarse.shape
    Hc, Wc = -(-H // stride), -(-W // stride)
    img = coarse.reshape(U * V, 1, Hc, Wc)
    dt, dev = coarse.dtype, coarse.device
    # fine pixel x sits at coarse coordinate x / stride (align_corners=True convention)
    gx = torch.arange(W, dtype=dt, device=dev) / stride * (2.0 / max(Wc - 1, 1)) - 1.0
    gy = torch.arange(H, dtype=dt, device=dev) / stride * (2.0 / max(Hc - 1, 1)) - 1.0
    grid = torch.stack(torch.meshgrid(gy, gx, indexing="ij")[::-1], dim=-1)  # (H, W, 2)
    fine = F.grid_sample(img, grid.expand(U * V, H, W, 2), mode="bilinear",
                         padding_mode="border", align_corners=True)  # (U V, 1, H, W)
    return fine.reshape(U, V, H * W)


def _distort_xy(x: torch.Tensor, y: torch.Tensor, dist: torch.Tensor):
    """:func:`imupose.geometry.camera.distort`'s formula, in fused in-place steps.

    ``x``, ``y``: ``(U, ...)`` undistorted normalised coordinates (overwritten);
    ``dist``: ``(U, 5)`` ``(k1, k2, p1, p2, k3)``. Returns ``(x'', y'')``. The tests hold
    it equal to ``camera.distort`` through the naive reference.
    """
    shape = (-1,) + (1,) * (x.ndim - 1)
    k1, k2, p1, p2, k3 = (dist[:, i].reshape(shape) for i in range(5))
    r2 = torch.mul(x, x).addcmul_(y, y)
    radial = torch.addcmul(k2, r2, k3).mul_(r2).add_(k1).mul_(r2).add_(1.0)
    xy2 = torch.mul(x, y).mul_(2.0)
    # x'' = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    xd = torch.addcmul(r2, x, x, value=2.0).mul_(p2).addcmul_(xy2, p1).addcmul_(x, radial)
    # y'' = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
    yd = torch.addcmul(r2, y, y, value=2.0).mul_(p1).addcmul_(xy2, p2).addcmul_(y, radial)
    return xd, yd
