"""Tests of the heatmap failure simulator."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imupose.errors import ShapeError
from imupose.heatmaps import decode_heatmaps, gaussian_heatmaps
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.heatmap_sim import (
    FailureRates,
    HeatmapSimConfig,
    occluded_fraction,
    rates_from_targets,
    simulate_heatmaps,
)

SIZE = (48, 40)  # W != H on purpose
SCALE = 0.05  # heatmap px per mm: a joint spacing of ~200-400 mm is 10-20 px


def _scene(N, V, rng):
    """A flat skeleton spread over the heatmap, slightly moved per frame and view."""
    base = np.array([
        [24, 20], [20, 21], [19, 28], [18, 36], [28, 21], [29, 28], [30, 36], [24, 15],
        [24, 9], [24, 4], [32, 10], [38, 15], [42, 20], [16, 10], [10, 15], [6, 20],
    ], dtype=np.float64)
    return base[None, None] + rng.normal(0, 0.7, (N, V, SK.num_joints, 2))


def test_zero_failure_rate_reproduces_clean_gaussians():
    rng = np.random.default_rng(0)
    pts = _scene(3, 2, rng)
    vis = rng.random((3, 2, SK.num_joints)) < 0.7
    cfg = HeatmapSimConfig(failure_scale=0.0, peak_visible=(1, 1), peak_occluded=(1, 1))
    hm = simulate_heatmaps(pts, vis, None, SK, SIZE, rng, cfg)
    want = gaussian_heatmaps(torch.tensor(pts, dtype=torch.float32), SIZE, cfg.sigma_px)
    assert hm.dtype == np.float32 and hm.shape == (3, 2, SK.num_joints, 40, 48)
    np.testing.assert_allclose(hm, want.numpy(), atol=1e-6)
    coords, conf = decode_heatmaps(hm)
    np.testing.assert_allclose(coords, pts, atol=1e-3)


def _outcome_rates(N, rates, rng, vis_prob=0.5, **cfg):
    pts = _scene(N, 4, rng)
    vis = rng.random((N, 4, SK.num_joints)) < vis_prob
    config = HeatmapSimConfig(rates=rates, **cfg)
    hm, info = simulate_heatmaps(pts, vis, np.full((N, 4), SCALE), SK, SIZE, rng, config,
                                 return_outcomes=True)
    return pts, vis, hm, info


def test_configured_rates_give_the_fractions_of_wrong_argmaxes_on_occluded_joints():
    rng = np.random.default_rng(1)
    rates = {"others": FailureRates(wrong_occluded=0.4, wrong_visible=0.05,
                                    displaced_occluded=0.2, displaced_visible=0.0)}
    pts, vis, hm, info = _outcome_rates(150, rates, rng)
    coords, _ = decode_heatmaps(hm)
    err_mm = np.linalg.norm(coords - pts, axis=-1) / SCALE  # (N, V, J)
    # A wrong argmax lands on another joint, >= min_wrong_mm away (when one is that far);
    # a displaced one 50-150 mm away; a normal one (no jitter here) on the joint.
    wrong = err_mm > 150 + 1
    displaced = (err_mm > 50 - 1) & (err_mm <= 150 + 1)
    occ = ~vis
    n_occ, n_vis = occ.sum(), vis.sum()
    assert n_occ > 4000 and n_vis > 4000
    tol_occ = 4 * np.sqrt(0.25 / n_occ)  # 4 standard errors
    assert wrong[occ].mean() == pytest.approx(0.4, abs=tol_occ + 0.01)
    assert displaced[occ].mean() == pytest.approx(0.2, abs=tol_occ + 0.01)
    assert wrong[vis].mean() == pytest.approx(0.05, abs=4 * np.sqrt(0.05 / n_vis) + 0.005)
    assert displaced[vis].mean() < 0.005
    # The wrong peak sits at another joint's true location (the mirror or a neighbour).
    w = np.argwhere(info["outcome"] == 1)
    n, v, j = w[:200].T
    d_other = np.linalg.norm(coords[n, v, j][:, None] - pts[n, v], axis=-1)  # (200, J)
    d_other[np.arange(len(j)), j] = np.inf
    assert (d_other.min(-1) < 1e-3).mean() > 0.99
    # Mirrored joints get most wrong peaks (mirror_share 0.7 when the mirror is far enough).
    mirror = SK.mirror()[j]
    side = mirror != j
    hit_mirror = np.linalg.norm(coords[n, v, j] - pts[n, v, mirror], axis=-1) < 1e-3
    assert 0.55 < hit_mirror[side].mean() <= 1.0


def test_wrong_outcome_keeps_a_weak_true_peak():
    rng = np.random.default_rng(2)
    rates = {"others": FailureRates(wrong_occluded=1.0)}
    pts, vis, hm, info = _outcome_rates(4, rates, rng, vis_prob=0.0)
    cfg = HeatmapSimConfig()
    n, v, j = np.argwhere(info["outcome"] == 1)[0]
    x, y = np.round(pts[n, v, j]).astype(int)
    true_val = hm[n, v, j, y, x]
    assert cfg.weak_true_peak[0] * 0.7 < true_val < cfg.weak_true_peak[1] + 1e-6
    assert hm[n, v, j].max() >= cfg.wrong_peak[0] - 1e-6


def test_jitter_matches_configured_rms_in_mm():
    rng = np.random.default_rng(3)
    rates = {"others": FailureRates(jitter_mm=30.0)}
    pts, vis, hm, _ = _outcome_rates(60, rates, rng, vis_prob=1.0)
    coords, _ = decode_heatmaps(hm)
    err = (coords - pts) / SCALE  # mm
    inside = (pts > 3).all(-1) & (pts[..., 0] < SIZE[0] - 4) & (pts[..., 1] < SIZE[1] - 4)
    assert np.std(err[inside]) == pytest.approx(30.0, rel=0.05)


def test_rates_from_targets_and_occluded_fraction():
    vis = np.ones((10, 2, SK.num_joints), dtype=bool)
    vis[:5, :, SK.index("lwrist")] = False
    occ = occluded_fraction(vis, SK)
    assert occ["wrist"] == pytest.approx(0.25) and occ["hip"] == 0.0
    cfg = HeatmapSimConfig(pckh_half={"wrist": 0.9, "others": 0.99},
                           pckh_sixth={"wrist": 0.7, "others": 0.9})
    rates = rates_from_targets(cfg, occ)
    r = rates["wrist"]
    # Mean wrong + displaced-beyond-150 rate ~ the target misses @1/2; odds honoured.
    mean_wrong = 0.25 * r.wrong_occluded + 0.75 * r.wrong_visible
    assert 0.05 < mean_wrong <= 0.1
    assert r.wrong_occluded == pytest.approx(cfg.occlusion_odds * r.wrong_visible)
    assert r.jitter_mm > 0 and rates["hip"].wrong_occluded >= rates["hip"].wrong_visible


def test_default_rates_reach_targets_on_a_toy_scene():
    """End to end on a random toy scene: decoded PCKh per group near the targets."""
    rng = np.random.default_rng(4)
    N, V = 120, 4
    pts = _scene(N, V, rng)
    vis = rng.random((N, V, SK.num_joints)) < 0.85
    cfg = HeatmapSimConfig()
    hm = simulate_heatmaps(pts, vis, np.full((N, V), SCALE), SK, SIZE, rng, cfg)
    coords, _ = decode_heatmaps(hm)
    err_mm = np.linalg.norm(coords - pts, axis=-1) / SCALE
    for jt in ("wrist", "knee"):
        idx = SK.group(jt)
        assert (err_mm[..., idx] <= 150).mean() == pytest.approx(cfg.pckh_half[jt], abs=0.03)
        assert (err_mm[..., idx] <= 50).mean() == pytest.approx(cfg.pckh_sixth[jt], abs=0.05)


def test_output_is_finite_non_negative_and_nan_joints_are_empty():
    rng = np.random.default_rng(5)
    pts = _scene(2, 3, rng)
    pts[0, 1, 4] = np.nan
    vis = np.zeros((2, 3, SK.num_joints), dtype=bool)
    hm = simulate_heatmaps(pts, vis, None, SK, SIZE, rng, HeatmapSimConfig(background_noise=0.01))
    assert hm.dtype == np.float32 and np.isfinite(hm).all() and (hm >= 0).all()
    hm0 = simulate_heatmaps(pts, vis, None, SK, SIZE, rng)
    assert hm0[0, 1, 4].max() == 0.0
    # Deterministic for a seed.
    a = simulate_heatmaps(pts, vis, None, SK, SIZE, np.random.default_rng(9))
    b = simulate_heatmaps(pts, vis, None, SK, SIZE, np.random.default_rng(9))
    assert np.array_equal(a, b)


def test_shape_errors():
    rng = np.random.default_rng(6)
    pts = _scene(2, 3, rng)
    vis = np.ones((2, 3, SK.num_joints), dtype=bool)
    with pytest.raises(ShapeError):
        simulate_heatmaps(pts[:, :, :5], vis, None, SK, SIZE, rng)
    with pytest.raises(ShapeError):
        simulate_heatmaps(pts, vis[:1], None, SK, SIZE, rng)
    with pytest.raises(ShapeError):
        simulate_heatmaps(pts, vis, np.zeros((2, 3)), SK, SIZE, rng)
    with pytest.raises(ShapeError):
        simulate_heatmaps(pts, vis, np.ones((2, 4)), SK, SIZE, rng)
