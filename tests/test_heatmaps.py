"""Gaussian targets and decoding: sub-pixel accuracy, any H x W, NaN handling."""

import numpy as np
import pytest
import torch

from imupose.geometry.camera import crop_affine
from imupose.heatmaps import (
    decode_heatmaps,
    gaussian_heatmaps,
    heatmap_to_image,
    image_to_heatmap,
)


def _gaussian_naive(points, size, sigma):
    W, H = size
    out = np.zeros(points.shape[:-1] + (H, W))
    for idx in np.ndindex(points.shape[:-1]):
        px, py = points[idx]
        if np.isnan(px) or np.isnan(py):
            continue
        for y in range(H):
            for x in range(W):
                out[idx + (y, x)] = np.exp(-((x - px) ** 2 + (y - py) ** 2) / (2 * sigma**2))
    return out


def test_gaussian_matches_naive_non_square():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 9, size=(2, 3, 2))
    pts[1, 2] = np.nan
    fast = gaussian_heatmaps(pts, (11, 7), 1.7)
    assert fast.shape == (2, 3, 7, 11)
    np.testing.assert_allclose(fast, _gaussian_naive(pts, (11, 7), 1.7), atol=1e-12)
    assert np.all(fast[1, 2] == 0)


def test_gaussian_torch_dtype_device_and_visible():
    pts = torch.tensor([[3.0, 4.0], [1.0, 1.0]], dtype=torch.float32)
    h = gaussian_heatmaps(pts, (8, 6), 2.0, visible=torch.tensor([True, False]))
    assert h.dtype == torch.float32 and h.shape == (2, 6, 8)
    assert h[0, 4, 3] == 1.0 and torch.all(h[1] == 0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_taylor_decoding_is_sub_pixel(dtype):
    rng = np.random.default_rng(1)
    # Fractional positions away from the border, non-square 64 x 48 maps, sigma 2.
    pts = np.stack([rng.uniform(4, 59, 200), rng.uniform(4, 43, 200)], -1)
    heat = gaussian_heatmaps(torch.as_tensor(pts, dtype=dtype), (64, 48), 2.0)
    coords, conf = decode_heatmaps(heat)
    err = (coords.double() - torch.as_tensor(pts)).norm(dim=-1)
    assert coords.dtype == dtype and conf.shape == (200,)
    assert err.max() < (1e-3 if dtype == torch.float32 else 1e-8)
    assert err.max() < 0.1
    quarter, _ = decode_heatmaps(heat, refine="quarter")
    q_err = (quarter.double() - torch.as_tensor(pts)).norm(dim=-1)
    integer, _ = decode_heatmaps(heat, refine="none")
    i_err = (integer.double() - torch.as_tensor(pts)).norm(dim=-1)
    assert err.mean() < q_err.mean() < i_err.mean()
    assert q_err.max() > 0.1  # the quarter offset is not sub-0.1-px accurate


def test_decode_border_zero_and_batch_dims():
    heat = np.zeros((2, 3, 5, 6))
    heat[0, 0, 0, 5] = 2.0  # corner peak: no refinement, integer coordinates
    heat[0, 1, 2, 3] = 1.0
    heat[0, 1, 2, 4] = 1.0  # plateau: stays within half a pixel
    heat[1, 2] = gaussian_heatmaps(np.array([[2.3, 1.6]]), (6, 5), 1.0)[0]
    coords, conf = decode_heatmaps(heat)
    assert coords.shape == (2, 3, 2) and conf.shape == (2, 3)
    np.testing.assert_allclose(coords[0, 0], [5, 0])
    assert conf[0, 0] == 2.0
    assert 3 <= coords[0, 1, 0] <= 4 and coords[0, 1, 1] == 2
    assert np.isnan(coords[0, 2]).all() and conf[0, 2] == 0
    np.testing.assert_allclose(coords[1, 2], [2.3, 1.6], atol=1e-9)


def test_heatmap_image_round_trip():
    A = crop_affine(np.array([[510.0, 480.0]]), np.array([[300.0, 260.0]]), (64, 48))
    pixels = np.array([[[400.0, 390.0], [600.5, 555.25], [np.nan, np.nan]]])  # (1, 3, 2)
    heat_px = image_to_heatmap(pixels, A)
    np.testing.assert_allclose(heatmap_to_image(heat_px, A), pixels, atol=1e-9)
    # The crop box edges land on -0.5 and W - 0.5 (docs/design.md pixel convention).
    edge = image_to_heatmap(np.array([[[510.0 - 173.33333333333334, 480.0]]]), A)
    np.testing.assert_allclose(edge[0, 0, 0], -0.5, atol=1e-9)


def test_decode_rejects_bad_input():
    from imupose.errors import ShapeError

    with pytest.raises(ShapeError):
        decode_heatmaps(torch.zeros(4, 4), refine="dark")
    with pytest.raises(ShapeError):
        gaussian_heatmaps(torch.zeros(3, 3), (4, 4), 1.0)


def test_taylor_beats_quarter_on_noisy_maps():
    gen = torch.Generator().manual_seed(0)
    pts = torch.rand(500, 2, generator=gen, dtype=torch.float64) * 50 + 6
    heat = gaussian_heatmaps(pts, (64, 64), 2.0)
    noisy = (heat + 0.03 * torch.randn(heat.shape, generator=gen, dtype=heat.dtype)).clamp_min(0)
    errs = {r: (decode_heatmaps(noisy, refine=r)[0] - pts).norm(dim=-1).mean().item()
            for r in ("taylor", "quarter", "none")}
    assert errs["taylor"] < errs["quarter"] < errs["none"], errs
