"""Temporal smoothing: bone lengths kept, jitter and outliers removed, clips independent."""

import numpy as np
import pytest

from imupose.errors import ImuposeError, ShapeError
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.toy import toy_poses
from imupose.temporal import (
    TemporalConfig,
    jitter_mm,
    median_bone_lengths,
    smooth_poses,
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
