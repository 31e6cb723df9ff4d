"""Offset estimation recovers known lags between synthetic 2D tracks."""

from __future__ import annotations

import numpy as np
import pytest
from _video_scene import projected, rig

from imupose.errors import ImuposeError
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.toy import toy_poses
from imupose.video.sync import aligned_frames, epipolar_distance, estimate_offsets


def _tracks(lags, num_frames=80, noise_px=0.3, seed=0):
    """View v's video starts ``lag_v`` frames earlier, so frame i of view 0 = frame
    i + lag_v of view v."""
    cams = rig(len(lags), size=(1000, 800))
    for c in cams:
        c.K[0, 0] = c.K[1, 1] = 900.0
    extra = max(lags) - min(min(lags), 0)
    T = num_frames + extra + 10
    rng = np.random.default_rng(seed)
    # Toy walking plus bursts of jerky motion: speed changes that every view sees at once.
    envelope = np.repeat(rng.random(T // 5 + 1) ** 3, 5)[:T]
    jitter = np.cumsum(rng.normal(0, 25.0, (T, 16, 3)) * envelope[:, None, None], axis=0)
    poses = toy_poses(TOTALCAPTURE16, T, seed=seed, fps=30.0) + jitter
    xs, cs = [], []
    base = 5 + max(0, -min(lags))  # world frame shown by view 0's frame 0
    for cam, lag in zip(cams, lags):
        start = base - lag
        x = projected([cam], poses[start:start + num_frames])[0]
        xs.append(x + rng.normal(0, noise_px, x.shape))
        cs.append(np.full(x.shape[:2], 0.9))
    return cams, xs, cs


@pytest.mark.parametrize("method", ["epipolar", "speed"])
def test_recovers_known_lags(method):
    lags = [0, -1, 4, -3]
    cams, xs, cs = _tracks(lags)
    r = estimate_offsets(xs, cs, cams, max_lag=8, method=method)
    assert r.offsets.tolist() == lags
    assert r.scores.shape == (4, 17) and np.isnan(r.scores[0]).all()
    frac = r.fractional_offsets
    assert frac[0] == 0 and np.abs(frac - lags).max() <= 0.5


def test_fractional_offset_of_interpolated_tracks():
    cams, xs, cs = _tracks([0, 0], num_frames=60, noise_px=0.0)
    # view 1 resampled half-way between its frames: the true offset is +0.5 frame
    half = 0.5 * (xs[1][:-1] + xs[1][1:])
    r = estimate_offsets([xs[0][:-1], half], [cs[0][:-1], cs[1][:-1]], cams, max_lag=3)
    assert r.offsets[1] in (0, -1) and abs(r.fractional_offsets[1] + 0.5) < 0.2


def test_epipolar_survives_outliers_and_missing_joints():
    lags = [0, 2, -2]
    cams, xs, cs = _tracks(lags, seed=1)
    rng = np.random.default_rng(5)
    for x, c in zip(xs, cs):
        bad = rng.random(x.shape[:2]) < 0.15  # wild detections
        x[bad] += rng.normal(0, 80, (bad.sum(), 2))
        c[rng.random(c.shape) < 0.1] = 0.0  # unsure joints are ignored
    r = estimate_offsets(xs, cs, cams, max_lag=6)
    assert r.offsets.tolist() == lags


def test_reference_view_and_errors():
    lags = [0, 3, 1]
    cams, xs, cs = _tracks(lags)
    r = estimate_offsets(xs, cs, cams, max_lag=5, reference=1)
    assert r.offsets.tolist() == [-3, 0, -2]
    with pytest.raises(ImuposeError, match="one camera per view"):
        estimate_offsets(xs, cs, None, method="epipolar")
    with pytest.raises(ImuposeError, match="sync method"):
        estimate_offsets(xs, cs, cams, method="nope")
    with pytest.raises(ImuposeError, match="two views"):
        estimate_offsets(xs[:1], cs[:1], cams[:1])


def test_epipolar_distance_zero_for_true_correspondences():
    cams, xs, _ = _tracks([0, 0])
    d = epipolar_distance(xs[0], xs[1], cams[0], cams[1])
    assert np.median(d) < 1.0
    shifted = epipolar_distance(xs[0], xs[1] + [0.0, 25.0], cams[0], cams[1])
    assert np.median(shifted) > 5.0


def test_aligned_frames():
    f = aligned_frames(np.array([0, -1, 4]), [10, 10, 12])
    # reference frames 1..7: view 1 needs i - 1 >= 0, view 2 needs i + 4 <= 11
    assert f[:, 0].tolist() == list(range(1, 8))
    assert (f[:, 1] == f[:, 0] - 1).all() and (f[:, 2] == f[:, 0] + 4).all()
    with pytest.raises(ImuposeError, match="no frame in common"):
        aligned_frames(np.array([0, 20]), [10, 10])


@pytest.mark.parametrize("view,cut", [(1, 1), (2, 3), (3, 7), (1, 5)])
def test_cutting_frames_moves_the_offset_by_exactly_that(view, cut):
    lags = [0, -1, 4, -3]
    cams, xs, cs = _tracks(lags, num_frames=90)
    base = estimate_offsets(xs, cs, cams, max_lag=12)
    xs2, cs2 = list(xs), list(cs)
    xs2[view], cs2[view] = xs[view][cut:], cs[view][cut:]
    r = estimate_offsets(xs2, cs2, cams, max_lag=12)
    assert base.offsets[view] - r.offsets[view] == cut
    assert abs(base.fractional[view] - r.fractional[view] - cut) < 0.02
    others = [v for v in range(4) if v != view]
    np.testing.assert_array_equal(base.fractional[others], r.fractional[others])


def test_subframe_interval_and_tie_warning():
    cams, xs, cs = _tracks([0, 0], num_frames=60, noise_px=0.1)
    # view 1 a quarter / half a frame late (linear interpolation of its own track): frame
    # i of view 0 = frame i - 0.25 of view 1
    quarter = 0.75 * xs[1][:-1] + 0.25 * xs[1][1:]
    r = estimate_offsets([xs[0][:-1], quarter], [cs[0][:-1], cs[1][:-1]], cams, max_lag=3)
    assert abs(r.fractional[1] + 0.25) < 0.05
    lo, hi = r.interval[1]
    assert lo <= r.fractional[1] <= hi and hi - lo < 0.2
    assert r.offsets[1] == 0 and r.warnings() == []
    half = 0.5 * (xs[1][:-1] + xs[1][1:])
    r = estimate_offsets([xs[0][:-1], half], [cs[0][:-1], cs[1][:-1]], cams, max_lag=3)
    assert abs(r.fractional[1] + 0.5) < 0.05
    warn = r.warnings(["a", "b"], margin=0.05)
    assert len(warn) == 1 and warn[0].startswith("b:") and "tie" in warn[0]
