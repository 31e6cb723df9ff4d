"""Temporal smoothing: bone lengths kept, jitter and outliers removed, clips independent."""

import numpy as np
import pytest

from imupose.errors import ImuposeError, ShapeError
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.toy import toy_poses
from imupose.temporal import (
    GAP_FILLED,
    MISSING,
    OUTLIER_REPLACED,
    SMOOTHED,
    TemporalConfig,
    jitter_mm,
    median_bone_lengths,
    smooth_poses,
    smoothing_halo,
    temporal_stage,
)


def _track(T=60, seed=0):
    """A rigid pose moving at constant velocity (truth) and a noisy observation."""
    rng = np.random.default_rng(seed)
    base = toy_poses(SK, 1, seed=seed)[0]  # (J, 3)
    truth = base[None] + np.arange(T)[:, None, None] * np.array([12.0, -5.0, 1.0])
    noisy = truth + rng.normal(0, 10.0, truth.shape)
    return truth, noisy, rng


@pytest.mark.parametrize("method", ["savgol", "gaussian"])
def test_reduces_jitter_and_error_and_keeps_bone_lengths(method):
    truth, noisy, _ = _track()
    out = smooth_poses(noisy, SK, TemporalConfig(method=method))
    err = lambda p: np.linalg.norm(p - truth, axis=-1).mean()  # noqa: E731
    assert jitter_mm(out) < 0.4 * jitter_mm(noisy)
    assert err(out) < 0.85 * err(noisy)
    lengths = median_bone_lengths(noisy, SK)
    for p, c in SK.limbs:
        np.testing.assert_allclose(np.linalg.norm(out[:, c] - out[:, p], axis=-1),
                                   lengths[c], rtol=1e-9)


def test_constant_velocity_is_a_fixed_point():
    truth, _, _ = _track()
    out = smooth_poses(truth, SK)
    np.testing.assert_allclose(out, truth, atol=1e-6)
    assert jitter_mm(truth) < 1e-9


def test_outlier_frames_and_missing_joints():
    truth, noisy, _ = _track()
    bad = noisy.copy()
    bad[20, 5] += 400.0  # a gross failure (e.g. a left/right swap)
    bad[33, 12] = np.nan  # a missing joint
    out = smooth_poses(bad, SK)
    assert np.isfinite(out).all()
    assert np.linalg.norm(out[20, 5] - truth[20, 5]) < 30.0
    assert np.linalg.norm(out[33, 12] - truth[33, 12]) < 30.0
    plain = smooth_poses(bad, SK, TemporalConfig(outlier_mm=1e6, outlier_mads=1e6))
    assert np.linalg.norm(plain[20, 5] - truth[20, 5]) > 60.0  # without the outlier test


def test_segments_are_independent():
    a, na, _ = _track(T=30, seed=1)
    b, nb, _ = _track(T=30, seed=2)
    both = smooth_poses(np.concatenate((na, nb)), SK, segments=np.r_[[0] * 30, [1] * 30])
    np.testing.assert_allclose(both[:30], smooth_poses(na, SK))
    np.testing.assert_allclose(both[30:], smooth_poses(nb, SK))


def test_rejects_bad_inputs():
    _, noisy, _ = _track(T=10)
    with pytest.raises(ShapeError):
        smooth_poses(noisy[:, :3], SK)
    with pytest.raises(ImuposeError):
        TemporalConfig(window=4)
    with pytest.raises(ShapeError):
        smooth_poses(noisy, SK, bone_lengths=np.ones(3))


# --------------------------------------------------------------------------- the stage


def _hostile_track(T=200, seed=5):
    """Noise, random missing joints, a long gap, gross outliers, three clips."""
    truth, noisy, rng = _track(T=T, seed=seed)
    x = noisy.copy()
    x[rng.random(x.shape[:2]) < 0.05] = np.nan
    x[60:75, 4] = np.nan  # longer than any max_gap below
    x[rng.random(x.shape[:2]) < 0.01] += 400.0
    seg = np.r_[[0] * 90, [1] * 4, [2] * (T - 94)]  # one clip shorter than the window
    return x, seg


@pytest.mark.parametrize("config", [TemporalConfig(), TemporalConfig(window=11, polyorder=3,
                                                                     max_gap=2),
                                    TemporalConfig(method="gaussian", sigma=2.5, max_gap=0),
                                    TemporalConfig(preserve_bone_lengths=False,
                                                   median_window=4)])
def test_chunked_equals_unchunked_exactly(config):
    x, seg = _hostile_track()
    whole = temporal_stage(x, SK, config, seg, chunk_frames=0)
    for chunk in (1, 3, 7):
        part = temporal_stage(x, SK, config, seg, chunk_frames=chunk)
        assert np.array_equal(part.poses, whole.poses, equal_nan=True), chunk
        assert np.array_equal(part.status, whole.status), chunk
        assert part.report.counts.tolist() == whole.report.counts.tolist()
    assert smoothing_halo(config) < len(x) // 3  # the halo really cut the track


def test_gap_cap_leaves_long_gaps_nan_and_fills_short_ones():
    truth, _, _ = _track(T=80)
    x = truth.copy()
    x[10:13, 2] = np.nan  # 3 frames: filled (max_gap 5)
    x[30:40, 7] = np.nan  # 10 frames: no view saw it for too long
    x[:2, 9] = np.nan  # at the start: nothing on one side
    x[77:, 9] = np.nan  # at the end
    r = temporal_stage(x, SK, TemporalConfig(max_gap=5))
    assert np.isnan(r.poses[30:40, 7]).all() and (r.status[30:40, 7] == MISSING).all()
    assert np.isnan(r.poses[:2, 9]).all() and np.isnan(r.poses[77:, 9]).all()
    assert (r.status[10:13, 2] == GAP_FILLED).all()
    np.testing.assert_allclose(r.poses[10:13, 2], truth[10:13, 2], atol=1e-6)
    assert r.report.counts[GAP_FILLED] == 3 and r.report.counts[MISSING] == 10 + 2 + 3
    # everything else is an estimate, smoothed (and exact: constant velocity)
    ok = np.isfinite(x).all(-1)
    assert (r.status[ok] == SMOOTHED).all()
    np.testing.assert_allclose(r.poses[ok], truth[ok], atol=1e-6)
    # the same gap with max_gap=2: left NaN
    r2 = temporal_stage(x, SK, TemporalConfig(max_gap=2))
    assert np.isnan(r2.poses[10:13, 2]).all()
    line = r.report.line()
    assert "3 missing joint samples filled, 15 left NaN (gaps > 5 frames" in line
    assert "jitter" in line


def test_known_answer_constant_velocity_kept_through_outliers_and_gaps():
    """A rigid body at constant velocity: one outlier and one short gap are replaced by
    the straight line, every other sample is the truth (Savitzky-Golay is exact for a
    line, the median bone lengths are the truth's)."""
    truth, _, _ = _track(T=50)
    x = truth.copy()
    x[25, 6] += np.array([300.0, 0.0, 0.0])
    x[14:16, 11] = np.nan
    for config in (TemporalConfig(), TemporalConfig(window=9, polyorder=1)):
        r = temporal_stage(x, SK, config)
        np.testing.assert_allclose(r.poses, truth, atol=1e-6)
        assert r.status[25, 6] == OUTLIER_REPLACED and (r.status[14:16, 11] == GAP_FILLED).all()
        assert r.report.jitter_after_mm < 1e-6 < r.report.jitter_before_mm


def test_jitter_does_not_straddle_segments():
    truth, _, _ = _track(T=20)
    jumped = truth.copy()
    jumped[10:] += 1000.0  # another clip elsewhere
    assert jitter_mm(jumped) > 100
    assert jitter_mm(jumped, segments=np.r_[[0] * 10, [1] * 10]) < 1e-9


@pytest.mark.parametrize("bad", [dict(max_gap=-1), dict(max_gap=1.5), dict(window=0),
                                 dict(polyorder=7), dict(method="kalman"), dict(sigma=0.0),
                                 dict(outlier_mm=float("nan")), dict(median_window=0)])
def test_bad_config_names_the_field(bad):
    key = next(iter(bad))
    with pytest.raises(ImuposeError, match=f"TemporalConfig.{key}: expected"):
        TemporalConfig(**bad)
