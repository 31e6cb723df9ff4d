"""The heading smoother: known drifts recovered, no evidence handled, bad input refused."""

import numpy as np
import pytest

from imupose.errors import ImuposeError, ShapeError
from imupose.imu.heading_smoother import HeadingSmoothing, smooth_headings

DT = 1.0 / 60


def test_linear_drift_recovered_through_noise_and_a_gap():
    rng = np.random.default_rng(0)
    F = 1200
    t = np.arange(F) * DT
    truth = np.radians(5.0) + np.radians(3.0 / 60) * t  # 3 deg/min from 5 deg
    sigma = np.radians(2.0)
    phi = truth + rng.normal(0, sigma, F)
    w = np.full(F, 1 / sigma**2)
    w[400:700] = 0.0  # five seconds without evidence
    phi[400:700] = 123.0  # ignored where the weight is 0
    out = smooth_headings(phi[:, None], w[:, None], DT)[:, 0]
    assert np.degrees(np.abs(out - truth)).max() < 0.5
    # Far more precise than the raw readings, and the gap is bridged by the line.
    assert np.degrees(np.abs(out - truth)).mean() < 0.1 * np.degrees(sigma)


def test_weak_evidence_gives_a_steadier_heading_than_strong():
    rng = np.random.default_rng(1)
    F = 600
    noise = rng.normal(0, np.radians(3.0), (F, 1))
    strong = smooth_headings(noise, np.full((F, 1), 1 / np.radians(3.0) ** 2), DT)
    weak = smooth_headings(noise, np.full((F, 1), 0.01 / np.radians(3.0) ** 2), DT)
    # Both follow a zero heading; the weakly observed one wanders less frame to frame.
    assert np.abs(np.diff(weak[:, 0], 2)).max() < np.abs(np.diff(strong[:, 0], 2)).max()
    assert np.degrees(np.abs(weak).max()) < 1.0 and np.degrees(np.abs(strong).max()) < 1.0


def test_follows_a_step_only_as_fast_as_the_prior_allows():
    F = 600
    phi = np.where(np.arange(F) < 300, 0.0, np.radians(10.0))[:, None]
    w = np.full((F, 1), 1 / np.radians(1.0) ** 2)
    loose = smooth_headings(phi, w, DT, HeadingSmoothing(heading_walk_deg_per_sqrt_s=10.0))
    tight = smooth_headings(phi, w, DT, HeadingSmoothing(heading_walk_deg_per_sqrt_s=0.01))
    end = np.radians(10.0)
    assert abs(loose[-1, 0] - end) < abs(tight[-1, 0] - end)


def test_columns_are_independent_and_no_evidence_is_zero():
    rng = np.random.default_rng(2)
    phi = rng.normal(0, 0.1, (200, 3))
    w = np.ones((200, 3))
    w[:, 1] = 0.0
    out = smooth_headings(phi, w, DT)
    assert (out[:, 1] == 0).all()
    np.testing.assert_allclose(out[:, 0], smooth_headings(phi[:, :1], w[:, :1], DT)[:, 0])
    phi[5, 2] = np.nan  # a NaN reading counts as no evidence
    assert np.isfinite(smooth_headings(phi, w, DT)).all()


def test_bad_input_is_refused():
    with pytest.raises(ShapeError):
        smooth_headings(np.zeros(5), np.ones(5), DT)
    with pytest.raises(ShapeError):
        smooth_headings(np.zeros((5, 2)), np.ones((5, 3)), DT)
    with pytest.raises(ImuposeError):
        smooth_headings(np.zeros((5, 1)), np.ones((5, 1)), 0.0)
    with pytest.raises(ImuposeError):
        HeadingSmoothing(heading_walk_deg_per_sqrt_s=0.0)
