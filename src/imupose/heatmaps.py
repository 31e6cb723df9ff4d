r"""Gaussian heatmap targets and heatmap decoding (argmax + sub-pixel refinement).

Conventions: heatmap pixels ``(x, y)`` = (column, row) with pixel centres at integer
coordinates; heatmap arrays are ``(..., J, H, W)`` and ``H != W`` is fine. A joint at
``(px, py)`` renders as the unnormalised Gaussian (peak 1)::

    h(x, y) = exp(-((x - px)^2 + (y - py)^2) / (2 sigma^2))

Decoding takes the argmax ``(x0, y0)`` and refines each axis by fitting a parabola to the
*log* heatmap at ``x0 - 1, x0, x0 + 1`` (the second-order Taylor step of DARK, Zhang et
al. 2020, without the cross term)::

    dx = (L(x0+1) - L(x0-1)) / (2 (2 L(x0) - L(x0+1) - L(x0-1))),   L = log h

The log of a Gaussian is exactly quadratic, so this recovers a Gaussian's centre to
floating-point accuracy; the SimpleBaseline "quarter offset" (``dx = sign(h(x0+1) -
h(x0-1)) / 4``) is kept as ``refine="quarter"`` for comparison (errors up to 0.25 px).
Confidence is the peak value. Heatmap pixels map back to image pixels through the inverse
of the crop affine (``heatmap_from_image``, image -> heatmap).
"""

from __future__ import annotations

import numpy as np
import torch

from imupose._batch import flatten_batch, unflatten_batch
from imupose.errors import ShapeError, check_shape
from imupose.geometry.camera import apply_affine, invert_affine, numpy_compatible

REFINEMENTS = ("taylor", "quarter", "none")


@numpy_compatible
def gaussian_heatmaps(
    points: torch.Tensor,
    size: tuple[int, int],
    sigma: float,
    visible: torch.Tensor | None = None,
) -> torch.Tensor:
    """Render one Gaussian (peak 1) per joint.

    Args:
        points: ``(..., J, 2)`` heatmap pixels ``(x, y)``; NaN rows give an all-zero map.
        size: ``(W, H)`` of the heatmaps.
        sigma: Gaussian standard deviation, heatmap pixels (> 0).
        visible: optional ``(..., J)`` bool; ``False`` gives an all-zero map.
    Returns:
        ``(..., J, H, W)`` heatmaps, dtype and device of ``points``.
    """
    check_shape("points", points, (..., 2))
    W, H = int(size[0]), int(size[1])
    if W < 1 or H < 1 or not sigma > 0:
        raise ShapeError(f"gaussian_heatmaps: need size >= 1 and sigma > 0, got {size}, {sigma}")
    if not points.is_floating_point():
        points = points.double()
    xs = torch.arange(W, dtype=points.dtype, device=points.device)
    ys = torch.arange(H, dtype=points.dtype, device=points.device)
    valid = torch.isfinite(points).all(-1)  # (..., J)
    if visible is not None:
        check_shape("visible", visible, tuple(points.shape[:-1]))
        valid = valid & visible.to(torch.bool)
    p = torch.where(valid.unsqueeze(-1), points, torch.zeros_like(points))
    # Separable: h = g_y(y) g_x(x); one (..., J, W) and one (..., J, H) factor.
    gx = torch.exp(-((xs - p[..., 0:1]) ** 2) / (2 * sigma**2))  # (..., J, W)
    gy = torch.exp(-((ys - p[..., 1:2]) ** 2) / (2 * sigma**2))  # (..., J, H)
    gy = gy * valid.unsqueeze(-1).to(gy.dtype)
    return gy.unsqueeze(-1) * gx.unsqueeze(-2)  # (..., J, H, W)


def _axis_offset(left, centre, right, refine: str, has_both: torch.Tensor) -> torch.Tensor:
    """Sub-pixel offset along one axis from the three samples around the argmax."""
    if refine == "quarter":
        off = 0.25 * torch.sign(right - left)
    else:
        # Log domain, relative to the peak so the clamp is scale-free.
        tiny = torch.finfo(centre.dtype).tiny
        lc = torch.zeros_like(centre)
        ll = torch.log(torch.clamp(left / centre.clamp_min(tiny), min=1e-30))
        lr = torch.log(torch.clamp(right / centre.clamp_min(tiny), min=1e-30))
        curvature = 2 * lc - ll - lr  # >= 0 because centre is the maximum
        ok = curvature > 1e-12
        off = torch.where(ok, 0.5 * (lr - ll) / torch.where(ok, curvature, 1.0), 0.0)
        # The vertex of a parabola through a maximum sample lies within half a pixel.
        off = off.clamp(-0.5, 0.5)
    return torch.where(has_both, off, torch.zeros_like(off))


@numpy_compatible
def decode_heatmaps(
    heatmaps: torch.Tensor, refine: str = "taylor"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Argmax with sub-pixel refinement.

    Args:
        heatmaps: ``(..., J, H, W)`` non-negative heatmaps.
        refine: ``"taylor"`` (log-parabola, exact for Gaussians), ``"quarter"``
            (SimpleBaseline) or ``"none"`` (integer argmax).
    Returns:
        ``coords`` ``(..., J, 2)`` heatmap pixels ``(x, y)`` (NaN where the map has no
        positive value) and ``confidence`` ``(..., J)`` = the peak value.
    """
    if refine not in REFINEMENTS:
        raise ShapeError(f"decode_heatmaps: refine must be one of {REFINEMENTS}, got {refine!r}")
    check_shape("heatmaps", heatmaps, (..., "J", "H", "W"))
    if not heatmaps.is_floating_point():
        heatmaps = heatmaps.double()
    H, W = heatmaps.shape[-2:]
    flat, batch = flatten_batch(heatmaps, 2)  # (B, H, W)
    B = flat.shape[0]
    peak, index = flat.reshape(B, H * W).max(dim=1)  # (B,), (B,)
    iy, ix = index // W, index % W
    rows = torch.arange(B, device=flat.device)

    def at(y, x):
        return flat[rows, y.clamp(0, H - 1), x.clamp(0, W - 1)]

    x = ix.to(flat.dtype)
    y = iy.to(flat.dtype)
    if refine != "none":
        x = x + _axis_offset(at(iy, ix - 1), peak, at(iy, ix + 1), refine, (ix > 0) & (ix < W - 1))
        y = y + _axis_offset(at(iy - 1, ix), peak, at(iy + 1, ix), refine, (iy > 0) & (iy < H - 1))
    coords = torch.stack((x, y), dim=-1)  # (B, 2)
    found = (peak > 0) & torch.isfinite(peak)
    coords = torch.where(found.unsqueeze(-1), coords, torch.full_like(coords, float("nan")))
    return unflatten_batch(coords, batch), unflatten_batch(peak, batch)


@numpy_compatible
def heatmap_to_image(coords: torch.Tensor, heatmap_from_image: torch.Tensor) -> torch.Tensor:
    """Heatmap pixels ``(..., J, 2)`` -> image pixels, through the inverse of the
    ``(..., 2, 3)`` image -> heatmap affine (NaN stays NaN)."""
    check_shape("coords", coords, (..., 2))
    check_shape("heatmap_from_image", heatmap_from_image, (..., 2, 3))
    return apply_affine(coords, invert_affine(heatmap_from_image))


@numpy_compatible
def image_to_heatmap(pixels: torch.Tensor, heatmap_from_image: torch.Tensor) -> torch.Tensor:
    """Image pixels ``(..., J, 2)`` -> heatmap pixels through the ``(..., 2, 3)`` affine."""
    check_shape("pixels", pixels, (..., 2))
    check_shape("heatmap_from_image", heatmap_from_image, (..., 2, 3))
    return apply_affine(pixels, heatmap_from_image)

def decode_to_image(
    heatmaps: np.ndarray, heatmap_from_image: np.ndarray, refine: str = "taylor",
    batch_frames: int = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """Decode ``(N, V, J, H, W)`` heatmaps to image pixels ``(N, V, J, 2)`` and peak
    confidences ``(N, V, J)``, ``batch_frames`` frames at a time (bounded memory)."""
    coords, conf = [], []
    for s in range(0, len(heatmaps), batch_frames):
        h = torch.from_numpy(np.ascontiguousarray(heatmaps[s:s + batch_frames]))
        c, p = decode_heatmaps(h, refine=refine)  # (n, V, J, 2), (n, V, J)
        A = torch.from_numpy(heatmap_from_image[s:s + batch_frames]).to(c.dtype)
        coords.append(heatmap_to_image(c.double(), A.double()).numpy())
        conf.append(p.double().numpy())
    return np.concatenate(coords), np.concatenate(conf)
