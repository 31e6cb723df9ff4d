r"""Geometry of ORN's fusion: depth hypotheses, source rays, visible depth intervals.

Conventions (docs/design.md, :mod:`imupose.geometry.camera`)::

    n_p   = pixel_to_normalized(p, K_i, dist_i, A_i)        undistorted (x', y') of pixel p
    P(z)  = C_i + z w_p,   w_p = R_i^T (x', y', 1),  C_i = -R_i^T t_i
                                                         z = camera-i depth (not ray length)
    Q(z)  = P(z) + s o l                                 s = +1 parent -> child, -1 back
    X(z)  = R_v Q(z) + t_v = a + z c                     camera-v coordinates, linear in z
    g     = M (distort(X_xy / X_z), 1)                   grid_sample coordinates in view v

``M`` composes ``K_v``, the heatmap affine ``A_v`` and grid_sample's normalisation
(``align_corners=False``: ``g = (2 x + 1) / W - 1``), so ``g`` is exactly
:func:`~imupose.geometry.camera.project_points` followed by that normalisation.

Because ``X`` is linear in ``z``, "the projection lands inside the target heatmap" is an
intersection of half-lines in ``z``: :func:`visible_depth_interval` finds, per ray, the
contiguous run of hypotheses that can read a non-zero value; the others read exactly 0.
"""

from __future__ import annotations

import torch

from imupose.geometry.camera import pixel_to_normalized

# Relative growth of the undistorted target box: covers the curvature of the distorted
# box edges between the boundary points that are undistorted.
_BOX_MARGIN = 0.05
_BOUNDARY_POINTS = 32


def depth_hypotheses(
    num_depths: int,
    depth_min: float,
    depth_max: float,
    batch_shape: tuple[int, int],
    root_depth: torch.Tensor | None = None,
    band: float | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """Log-uniform camera-frame depths ``z_k``, ascending, ``(B, V, K)`` mm.

    ``z_k = exp(log lo + k (log hi - log lo) / (K - 1))``; ``K = 1`` gives ``sqrt(lo hi)``.
    With ``band`` and ``root_depth`` ``(B, V)``, ``[lo, hi] = [root - band, root + band]``
    clipped to ``[depth_min, depth_max]``; a non-finite root or an empty clip keeps the
    full range.
    """
    B, V = batch_shape
    lo = torch.full((B, V), float(depth_min), dtype=dtype, device=device)
    hi = torch.full((B, V), float(depth_max), dtype=dtype, device=device)
    if band is not None and root_depth is not None:
        r = root_depth.to(dtype=dtype, device=device).expand(B, V)
        blo = torch.clamp(r - band, min=depth_min)
        bhi = torch.clamp(r + band, max=depth_max)
        ok = torch.isfinite(r) & (blo < bhi)
        lo = torch.where(ok, blo, lo)
        hi = torch.where(ok, bhi, hi)
    if num_depths == 1:
        return torch.sqrt(lo * hi).unsqueeze(-1)
    frac = torch.linspace(0.0, 1.0, num_depths, dtype=dtype, device=device)  # (K,)
    log_lo, log_hi = lo.log().unsqueeze(-1), hi.log().unsqueeze(-1)  # (B, V, 1)
    return torch.exp(log_lo + frac * (log_hi - log_lo))  # (B, V, K)


def pixel_grid(H: int, W: int, dtype: torch.dtype, device, stride: int = 1) -> torch.Tensor:
    """``(H'*W', 2)`` heatmap pixel centres ``(x, y)`` every ``stride`` pixels, row-major."""
    ys, xs = torch.meshgrid(
        torch.arange(0, H, stride, dtype=dtype, device=device),
        torch.arange(0, W, stride, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack((xs.reshape(-1), ys.reshape(-1)), dim=-1)


def source_rays(
    K: torch.Tensor, dist: torch.Tensor, R: torch.Tensor, t: torch.Tensor, A: torch.Tensor,
    H: int, W: int, stride: int = 1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays of every heatmap pixel.

    Args:
        K ``(B, V, 3, 3)``, dist ``(B, V, 5)``, R ``(B, V, 3, 3)``, t ``(B, V, 3)``,
        A ``(B, V, 2, 3)`` image -> heatmap affine.
    Returns:
        ``centre`` ``(B, V, 3)`` camera centres (world, mm) and ``w`` ``(B, V, H*W, 3)``
        world directions scaled to unit camera depth (``R w = (x', y', 1)``), for the
        pixels of :func:`pixel_grid` with ``stride``.
    """
    pix = pixel_grid(H, W, K.dtype, K.device, stride)  # (HW, 2)
    B, V = K.shape[:2]
    xy = pixel_to_normalized(pix.expand(B, V, -1, -1), K, dist, A)  # (B, V, HW, 2)
    n = torch.cat((xy, torch.ones_like(xy[..., :1])), dim=-1)  # (B, V, HW, 3) camera frame
    w = n @ R  # (B, V, HW, 3): R^T n in row-vector form
    centre = -(t.unsqueeze(-2) @ R).squeeze(-2)  # (B, V, 3): -R^T t
    return centre, w


def grid_affine(K: torch.Tensor, A: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """``(B, V, 2, 3)`` map from distorted normalised ``(x'', y'', 1)`` to grid coords.

    Composes ``K`` (image pixels), ``A`` (heatmap pixels) and ``g = (2 x + 1) / size - 1``.
    """
    Kh = torch.zeros(K.shape, dtype=K.dtype, device=K.device)
    Kh[..., :2, :] = K[..., :2, :]  # camera_to_pixel uses only K's first two rows
    Kh[..., 2, 2] = 1.0
    Ah = torch.zeros(K.shape, dtype=K.dtype, device=K.device)
    Ah[..., :2, :] = A
    Ah[..., 2, 2] = 1.0
    N = torch.tensor(
        [[2.0 / W, 0.0, 1.0 / W - 1.0], [0.0, 2.0 / H, 1.0 / H - 1.0], [0.0, 0.0, 1.0]],
        dtype=K.dtype, device=K.device,
    )
    return (N @ Ah @ Kh)[..., :2, :]


def target_boxes(
    K: torch.Tensor, dist: torch.Tensor, A: torch.Tensor, H: int, W: int,
    sampling: str = "bilinear", distorted: bool = True,
) -> torch.Tensor:
    """Undistorted normalised box ``(xmin, xmax, ymin, ymax)`` per view, ``(B, V, 4)``.

    It contains every point whose projection reads a non-zero value: for bilinear reads,
    the open heatmap rectangle ``(-1, W) x (-1, H)``; for nearest reads (round to the
    nearest pixel), ``[-1/2, W - 1/2] x [-1/2, H - 1/2]``. The rectangle's boundary is
    undistorted; with ``distorted`` its bounding box is grown by ``_BOX_MARGIN``, which
    assumes the lens distortion is one-to-one over the crop, as physical calibrations
    are. Without distortion the map is affine, so the bounding box is exact.
    """
    e = 0.5 if sampling == "nearest" else 1.0  # how far outside a pixel centre reads it
    s = torch.linspace(0.0, 1.0, _BOUNDARY_POINTS, dtype=K.dtype, device=K.device)
    xs, ys = -e + s * (W - 1.0 + 2 * e), -e + s * (H - 1.0 + 2 * e)
    x_hi, y_hi = W - 1.0 + e, H - 1.0 + e
    edges = torch.cat(
        (
            torch.stack((xs, torch.full_like(xs, -e)), -1),
            torch.stack((xs, torch.full_like(xs, y_hi)), -1),
            torch.stack((torch.full_like(ys, -e), ys), -1),
            torch.stack((torch.full_like(ys, x_hi), ys), -1),
        )
    )  # (4 * _BOUNDARY_POINTS, 2) heatmap pixels
    B, V = K.shape[:2]
    xy = pixel_to_normalized(edges.expand(B, V, -1, -1), K, dist, A)  # (B, V, P, 2)
    lo, hi = xy.amin(dim=-2), xy.amax(dim=-2)  # (B, V, 2)
    grow = (_BOX_MARGIN if distorted else 0.0) * (hi - lo)
    lo, hi = lo - grow, hi + grow
    return torch.stack((lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]), dim=-1)


def visible_depth_interval(
    a: torch.Tensor, c: torch.Tensor, box: torch.Tensor, depths: torch.Tensor,
    group: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The run of depth hypotheses whose projection can land in the target box.

    Args:
        a: ``(U, 3)`` camera-v coordinates of each unit's shifted source centre.
        c: ``(G, P, 3)`` camera-v direction of each ray (``X(z) = a + z c``).
        box: ``(G, 4)`` undistorted target box ``(xmin, xmax, ymin, ymax)``.
        depths: ``(G, K)`` ascending hypotheses ``z_k``.
        group: ``(U,)`` row of ``c``, ``box``, ``depths`` of each unit (the rays, box and
            depths depend on the sample, not on the unit's limb offset); None: ``G = U``.
    Returns:
        ``k_lo`` ``(U, P)`` first index and ``count`` ``(U, P)`` run length (0 = none),
        with one hypothesis of margin on each side; every hypothesis outside the run
        projects outside the box or behind camera v.
    """
    cz, cx, cy = c[..., 2], c[..., 0], c[..., 1]  # (G, P)
    xmin, xmax, ymin, ymax = (box[:, i, None] for i in range(4))  # (G, 1)
    # Each constraint is alpha + beta z > 0 (the box ones multiplied by X_z > 0): z above
    # -alpha / beta where beta > 0, below it where beta < 0, any or none where beta = 0.
    beta = torch.stack((cz, cx - xmin * cz, xmax * cz - cx, cy - ymin * cz, ymax * cz - cy),
                       1)  # (G, 5, P)
    zero = beta == 0
    neg_inv = torch.where(zero, 0.0, -1.0 / beta)  # (G, 5, P)
    rise, fall = beta > 0, beta < 0
    if group is not None and c.shape[0] > 1:  # per unit; a single group broadcasts
        neg_inv, rise, fall, zero = (x[group] for x in (neg_inv, rise, fall, zero))
        box, depths = box[group], depths[group]
    az, ax, ay = a[:, 2, None], a[:, 0, None], a[:, 1, None]  # (U, 1)
    xmin, xmax, ymin, ymax = (box[:, i, None] for i in range(4))  # (U, 1)
    alpha = torch.stack((az, ax - xmin * az, xmax * az - ax, ay - ymin * az, ymax * az - ay),
                        1)  # (U, 5, 1)
    root = alpha * neg_inv  # (U, 5, P)
    inf = torch.tensor(float("inf"), dtype=root.dtype, device=root.device)
    z_lo = torch.maximum(torch.where(rise, root, -inf).amax(1), depths[:, :1])  # (U, P)
    z_hi = torch.minimum(torch.where(fall, root, inf).amin(1), depths[:, -1:])
    feasible = ~(zero & (alpha <= 0)).any(1) & (z_lo <= z_hi)
    K = depths.shape[1]
    depths = depths.expand(z_lo.shape[0], K).contiguous()
    first = torch.searchsorted(depths, z_lo.contiguous(), side="left") - 1
    last = torch.searchsorted(depths, z_hi.contiguous(), side="right")
    first = first.clamp(0, K - 1)
    last = last.clamp(0, K - 1)
    count = torch.where(feasible, last - first + 1, torch.zeros_like(first))
    return first, count
