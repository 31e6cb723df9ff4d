"""Clock alignment of an IMU recording to the video: known offsets and drifts recovered."""

import numpy as np
import pytest

from imupose.errors import ImuposeError
from imupose.imu.quaternion import (
    axis_angle_to_quat_wxyz,
    quat_angle_between,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    rotvec_to_quat_wxyz,
)
from imupose.imu.time_alignment import (
    AlignmentConfig,
    align_imu_clock,
    body_rotations,
    limb_axis_from_swing,
    masked_ncc_by_lag,
    swing_from_dirs,
)

L = 5
FPS = 50.0
DIR_IN_BONE = np.array([0.0, 0.0, -1.0])


def _bones(times, seed=3, n=None):
    """``(T, n, 4)`` smooth random bone orientations (sums of sinusoids of rotvecs) of
    ``n`` limbs (None: ``L``)."""
    n = L if n is None else n
    rng = np.random.default_rng(seed)
    rv = np.zeros((len(times), n, 3))
    for _ in range(4):
        amp = rng.normal(0, 0.6, (n, 3))
        freq = rng.uniform(0.2, 1.5, n)
        phase = rng.uniform(0, 2 * np.pi, (n, 3))
        rv += amp * np.sin(2 * np.pi * freq[:, None] * times[:, None, None] + phase)
    return rotvec_to_quat_wxyz(rv)


def _session(offset, drift, rate=100.0, frames=500, noise_deg=1.0, seed=0):
    """Video limb directions and IMU readings on a clock ``tau = offset + (1+drift) t``."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    ti = np.arange(int((frames / FPS + abs(offset) + 2) * rate)) / rate - 1.0
    mount = rotvec_to_quat_wxyz(rng.normal(0, 1.5, (L, 3)))
    heading = axis_angle_to_quat_wxyz(np.broadcast_to([0, 0, 1.0], (L, 3)),
                                      rng.uniform(-3, 3, L))
    bones = _bones((ti - offset) / (1 + drift))
    q = quat_multiply(quat_conjugate(heading), quat_multiply(bones, mount))
    s = np.radians(noise_deg) / np.sqrt(3)
    q = quat_multiply(rotvec_to_quat_wxyz(rng.normal(0, s, q.shape[:-1] + (3,))), q)
    dirs = quat_rotate(_bones(t), DIR_IN_BONE) + rng.normal(0, 0.01, (frames, L, 3))
    return t, dirs, ti, q, mount


@pytest.mark.parametrize("offset,drift_ppm", [(0.0, 0.0), (1.2345, 80.0), (-0.4567, -150.0)])
def test_recovers_offset_to_a_quarter_frame(offset, drift_ppm):
    t, d, ti, q, _ = _session(offset, drift_ppm * 1e-6)
    r = align_imu_clock(t, d, ti, q)
    assert abs(r.offset_s - offset) < 0.25 / FPS
    # over 10 s a drift of 1e-4 moves the end by 1 ms: not estimated (0), and said so
    assert r.drift == 0.0 and any("drift not estimated" in n for n in r.notes)
    assert r.used.all() and r.correlation > 0.8


def test_drift_recovered_on_a_long_clip():
    t, d, ti, q, _ = _session(0.3, 500e-6, frames=3000)
    r = align_imu_clock(t, d, ti, q)
    assert abs(r.drift_ppm - 500) < 60
    assert abs(r.offset_s - 0.3) < 0.1 / FPS
    # the clock maps the last frame to within a fraction of an IMU sample
    assert abs(r.imu_time(t[-1]) - (0.3 + (1 + 500e-6) * t[-1])) < 0.003


def test_robust_to_stuck_flipped_dropped_and_missing_vision():
    rng = np.random.default_rng(7)
    t, d, ti, q, _ = _session(0.8, 0.0, seed=1)
    T = len(ti)
    q = q.copy()
    q[T // 4:, 0] = q[T // 4, 0]  # stuck
    q[T // 3:, 1] = quat_multiply(q[T // 3:, 1], np.array([0.0, 1.0, 0.0, 0.0]))  # flipped
    q[rng.random(q.shape[:2]) < 0.2] = np.nan  # 20 % dropped
    d = d.copy()
    d[rng.random(d.shape[:2]) < 0.1] = np.nan
    r = align_imu_clock(t, d, ti, q)
    assert abs(r.offset_s - 0.8) < 0.25 / FPS
    assert r.used[2:].all()


def test_no_overlap_is_one_clear_error():
    t, d, ti, q, _ = _session(0.0, 0.0)
    with pytest.raises(ImuposeError, match="overlap"):
        align_imu_clock(t, d, ti[:50], q[:50])
    with pytest.raises(ImuposeError, match="overlap"):  # an hour later, searched +-5 s
        align_imu_clock(t, d, ti + 3600.0, q, AlignmentConfig(max_offset_s=5.0))


def test_nothing_correlates_gives_nan_not_a_guess():
    t, d, ti, q, _ = _session(0.0, 0.0)
    q = np.broadcast_to(q[:1], q.shape).copy()  # every sensor stuck from the start
    r = align_imu_clock(t, d, ti, q)
    assert np.isnan(r.offset_s) and not r.used.any() and r.notes


def test_limb_axis_from_swing_recovers_the_mounted_axis():
    t, d, ti, q, mount = _session(0.0, 0.0, noise_deg=0.0)
    d = quat_rotate(_bones(t), DIR_IN_BONE)
    from imupose.imu.resample import resample_quats

    qa = resample_quats(ti, q, t)
    axes = limb_axis_from_swing(body_rotations(qa, 2), swing_from_dirs(d, 2))
    truth = quat_rotate(quat_conjugate(mount), DIR_IN_BONE)  # limb axis in sensor frame
    cos = np.abs(np.sum(axes * truth, -1))
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 2.0


def test_masked_ncc_matches_a_direct_computation():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=40), rng.normal(size=70)
    x[[3, 9]] = np.nan
    y[[5, 50]] = np.nan
    lags, ncc = masked_ncc_by_lag(x, y, min_count=10)
    for lag in (-5, 0, 7, 29, 40):
        i = np.arange(len(x))
        j = i + lag
        ok = (j >= 0) & (j < len(y))
        a, b = x[i[ok]], y[j[ok]]
        m = np.isfinite(a) & np.isfinite(b)
        want = np.corrcoef(a[m], b[m])[0, 1]
        assert ncc[lags == lag][0] == pytest.approx(want, abs=1e-9)
    # a shifted copy peaks at its shift
    z = rng.normal(size=200)
    lags, ncc = masked_ncc_by_lag(z[30:130], z, min_count=50)
    assert lags[np.nanargmax(ncc)] == 30


def test_resampled_readings_match_the_vision_clock_after_alignment():
    t, d, ti, q, mount = _session(0.55, 0.0, noise_deg=0.0)
    r = align_imu_clock(t, d, ti, q)
    from imupose.imu.resample import resample_quats

    q_video = resample_quats(ti, q, r.imu_time(t))
    q_truth = resample_quats(ti, q, 0.55 + t)
    err = np.degrees(quat_angle_between(q_video, q_truth))
    assert np.nanmax(err) < 2.0 and np.nanmedian(err) < 0.5


def test_refinement_against_a_calibration_reaches_a_small_fraction_of_a_frame():
    from dataclasses import replace

    from imupose.imu.quaternion import quat_wxyz_to_matrix
    from imupose.imu.time_alignment import refine_clock_with_calibration

    t, d, ti, q, mount = _session(0.9, 0.0, seed=3)
    # the same draws as _session(seed=3): mountings first, then headings
    rng = np.random.default_rng(3)
    rng.normal(0, 1.5, (L, 3))
    heading = axis_angle_to_quat_wxyz(np.broadcast_to([0, 0, 1.0], (L, 3)),
                                      rng.uniform(-3, 3, L))
    G = quat_wxyz_to_matrix(heading)
    a = quat_rotate(quat_conjugate(mount), DIR_IN_BONE)
    r = align_imu_clock(t, d, ti, q)
    off = replace(r, offset_s=0.9 + 1.0 / FPS)  # one frame off
    refined = refine_clock_with_calibration(off, t, d, ti, q, G, a)
    assert abs(refined.offset_s - 0.9) < 0.05 / FPS and refined.drift == 0.0


def _calibration_of(seed):
    """The true heading (as matrices) and sensor limb axes of ``_session(seed=seed)``."""
    from imupose.imu.quaternion import quat_wxyz_to_matrix

    rng = np.random.default_rng(seed)
    mount = rotvec_to_quat_wxyz(rng.normal(0, 1.5, (L, 3)))
    heading = axis_angle_to_quat_wxyz(np.broadcast_to([0, 0, 1.0], (L, 3)),
                                      rng.uniform(-3, 3, L))
    return quat_wxyz_to_matrix(heading), quat_rotate(quat_conjugate(mount), DIR_IN_BONE)


def test_segment_refinement_measures_the_drift_of_a_long_clip():
    from dataclasses import replace

    from imupose.imu.time_alignment import refine_clock_with_calibration

    offset, drift = 0.7, 150e-6
    t, d, ti, q, _ = _session(offset, drift, frames=2000, seed=3)  # 40 s
    G, a = _calibration_of(3)
    r = align_imu_clock(t, d, ti, q, AlignmentConfig(fit_drift=False))
    start = replace(r, offset_s=offset + 0.5 / FPS, drift=0.0)  # half a frame off, no drift
    refined = refine_clock_with_calibration(start, t, d, ti, q, G, a)
    assert abs(refined.drift - drift) < 10e-6
    assert np.isfinite(refined.drift_std) and refined.drift_std < 10e-6
    true_tau = offset + (1 + drift) * t
    assert np.abs(refined.imu_time(t) - true_tau).max() < 0.05 / FPS


def test_segment_refinement_keeps_an_insignificant_drift_at_zero():
    from dataclasses import replace

    from imupose.imu.time_alignment import DriftConfig, refine_clock_with_calibration

    t, d, ti, q, _ = _session(0.7, 0.0, frames=400, seed=3)  # 8 s, no drift
    G, a = _calibration_of(3)
    r = align_imu_clock(t, d, ti, q)
    refined = refine_clock_with_calibration(replace(r, drift=0.0), t, d, ti, q, G, a)
    assert refined.drift == 0.0 and any("taken as 0" in n for n in refined.notes)
    assert abs(refined.offset_s - 0.7) < 0.05 / FPS
    short = refine_clock_with_calibration(replace(r, drift=0.0), t[:100], d[:100], ti, q, G, a)
    assert any("segment" in n for n in short.notes) and np.isnan(short.drift_std)
    with pytest.raises(ImuposeError):
        DriftConfig(min_segments=2)


def test_consensus_of_two_equal_groups_is_one_of_them_not_their_median():
    from imupose.imu.time_alignment import _consensus

    own = np.array([2.34, 5.30, 2.35, 5.33, np.nan])
    peak = np.array([0.6, 0.5, 0.7, 0.5, np.nan])
    used = np.isfinite(own)
    tol = 2 / 60
    # The stronger group wins the tie of sizes; the plain median (3.8 s) is nobody's.
    assert abs(_consensus(own, peak, used, tol) - 2.345) < 1e-9
    # The larger group wins whatever the strengths.
    three = np.array([2.34, 5.30, 2.35, 5.33, 5.31])
    assert abs(_consensus(three, np.r_[peak[:4], 0.4], np.ones(5, bool), tol) - 5.31) < 1e-9
    # No two agree: the clock is unknown (NaN), not the guess of one sensor.
    lone = np.array([1.0, 2.0, 3.0])
    assert np.isnan(_consensus(lone, np.array([0.9, 0.5, 0.4]), np.ones(3, bool), tol))
    # A lone sensor is taken as it is.
    assert _consensus(lone, np.array([0.9, 0.5, 0.4]), np.array([False, True, False]),
                      tol) == 2.0


def _many_bones(times, n, seed=3):
    """``(T, n, 4)`` as :func:`_bones`, for ``n`` limbs."""
    return _bones(times, seed, n)


def _weak_session(offset, n, noise, seed, vision_seed=3, frames=500, rate=100.0):
    """``n`` sensors whose vision directions carry ``noise`` (per component, unit
    vectors): each sensor's own speed correlation is too weak to place the clock."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    ti = np.arange(int((frames / FPS + abs(offset) + 2) * rate)) / rate - 1.0
    mount = rotvec_to_quat_wxyz(rng.normal(0, 1.5, (n, 3)))
    q = quat_multiply(_many_bones(ti - offset, n), mount)
    d = quat_rotate(_many_bones(t, n, vision_seed), DIR_IN_BONE)
    return t, d + rng.normal(0, noise, d.shape), ti, q


def test_joint_clock_found_where_every_sensor_is_too_weak_alone():
    from imupose.imu.time_alignment import joint_clock

    t, d, ti, q = _weak_session(1.2345, 12, 1.2, seed=1)
    alone = align_imu_clock(t, d, ti, q, AlignmentConfig(joint_baselines_s=()))
    assert np.isnan(alone.offset_s)  # no sensor reaches min_corr on its own
    assert any("no sensor's angular speed correlates" in n for n in alone.notes)
    r = align_imu_clock(t, d, ti, q)
    # the joint curve's peak: within a quarter frame here (the grid is one frame; the
    # sub-frame step is the refinement against the calibration)
    assert abs(r.offset_s - 1.2345) < 0.25 / FPS
    assert r.drift == 0.0 and r.used.all()
    assert any("joint correlation of 12 sensors" in n for n in r.notes)
    assert not any("not used for the clock" in n for n in r.notes)  # every one is used
    off, corr, peak, runner, _, frac, _, _ = joint_clock(t, d, ti, q)
    assert off == r.offset_s and frac == 1.0 and runner < 0.75 * peak
    assert np.all(corr > 0) and corr.shape == (12,)


@pytest.mark.parametrize("seed", range(6))
def test_joint_clock_of_unrelated_motion_is_nan_not_a_guess(seed):
    from imupose.imu.time_alignment import joint_clock

    # vision of another motion: any peak is chance, and it moves with the baseline
    t, d, ti, q = _weak_session(1.2345, 8 + 4 * (seed % 2), 0.3, seed=seed,
                                vision_seed=100 + seed)
    off, corr, peak, runner, _, frac, _, _ = joint_clock(t, d, ti, q)
    assert np.isnan(off)
    assert corr.shape == (len(corr),)


def test_joint_clock_weights_and_config_are_checked():
    from imupose.imu.time_alignment import joint_clock

    t, d, ti, q = _weak_session(0.5, 4, 0.1, seed=0)
    with pytest.raises(ImuposeError, match="weights"):
        joint_clock(t, d, ti, q, weights=np.array([1.0, -1.0, 1.0, 1.0]))
    with pytest.raises(ImuposeError, match="weights"):
        joint_clock(t, d, ti, q, weights=np.ones(3))
    with pytest.raises(ImuposeError, match="weights"):
        joint_clock(t, d, ti, q, weights=np.array([1.0, np.nan, 1.0, 1.0]))
    for bad in ({"joint_margin": 0.0}, {"joint_margin": 1.0}, {"joint_agree": 1.5},
                {"joint_baselines_s": (0.1, -0.2)}, {"joint_exclusion_s": 0.0}):
        with pytest.raises(ImuposeError, match="AlignmentConfig"):
            AlignmentConfig(**bad)
    # a sensor of weight 0 does not count: the same curve as without it
    w = np.array([1.0, 1.0, 1.0, 0.0])
    a = joint_clock(t, d, ti, q, weights=w)
    b = joint_clock(t, d[:, :3], ti, q[:, :3])
    assert a[0] == pytest.approx(b[0], abs=1e-9) and a[2] == pytest.approx(b[2], abs=1e-12)


def _unrelated_take(seed):
    """The IMUs of one motion and clean vision directions of another."""
    n = 8 + 4 * (seed % 2)
    t, d, ti, q = _weak_session(1.2345, n, 0.3, seed=seed)
    return t, d, ti, q, quat_rotate(_many_bones(t, n, 100 + seed), DIR_IN_BONE)


@pytest.mark.parametrize("seed", range(20))
def test_sensors_of_an_unrelated_motion_agreeing_by_chance_give_no_clock(seed):
    """Without the joint check two to four sensors agree by chance on a wrong offset in 8
    of these 20 takes; with it the clock is NaN with the reason; the true motion's
    vision keeps its clock."""
    t, d, ti, q, unrelated = _unrelated_take(seed)
    r = align_imu_clock(t, unrelated, ti, q)
    assert np.isnan(r.offset_s) and not r.used.any()
    assert abs(align_imu_clock(t, d, ti, q).offset_s - 1.2345) < 0.25 / FPS


def test_without_the_joint_check_unrelated_sensors_do_agree_by_chance():
    """The case the check exists for (seed 2 above: sensors agree on -2.5 s)."""
    t, _, ti, q, unrelated = _unrelated_take(2)
    unchecked = align_imu_clock(t, unrelated, ti, q, AlignmentConfig(verify_joint=False))
    assert np.isfinite(unchecked.offset_s) and abs(unchecked.offset_s - 1.2345) > 1.0
    checked = align_imu_clock(t, unrelated, ti, q)
    assert np.isnan(checked.offset_s)
    assert any("not confirmed by the joint correlation" in n for n in checked.notes)


def test_a_motion_that_repeats_exactly_gives_no_clock_and_says_why():
    """Played back and forth (a loop, a treadmill), the motion correlates as well one
    period away: the clock is refused, not guessed; the same motion without the loop
    keeps its clock."""
    period, offset = 1.5, 0.8
    rng = np.random.default_rng(5)

    def tri(x):  # forward and back with period 2 * ``period``
        return period - np.abs(np.mod(x, 2 * period) - period)

    t = np.arange(500) / FPS
    ti = np.arange(int((10 + offset + 2) * 100)) / 100.0 - 1.0
    mount = rotvec_to_quat_wxyz(rng.normal(0, 1.5, (L, 3)))
    for loop, fold in ((True, tri), (False, lambda x: x)):
        bones = _bones(fold(ti - offset))
        q = quat_multiply(bones, mount)
        d = quat_rotate(_bones(fold(t)), DIR_IN_BONE) + rng.normal(0, 0.01, (len(t), L, 3))
        r = align_imu_clock(t, d, ti, q)
        if loop:
            assert np.isnan(r.offset_s) and not r.used.any()
            assert any("the motion repeats" in n and "ambiguous by" in n for n in r.notes)
        else:
            assert abs(r.offset_s - offset) < 0.25 / FPS, r.notes
    with pytest.raises(ImuposeError, match="ambiguous_ratio"):
        AlignmentConfig(ambiguous_ratio=0.0)


def test_overlap_fraction_known_answers():
    """The share of video instants whose IMU time falls inside the recording, per offset:
    the evidence of a shift counts with it (a shift that overlaps half the video is high
    by chance more easily)."""
    from imupose.imu.time_alignment import _overlap_fraction

    t = np.arange(10) / 10.0  # video 0 .. 0.9 s
    ti = np.linspace(0.0, 0.95, 20)  # recording 0 .. 0.95 s (IMU clock)
    frac = _overlap_fraction(np.array([0.0, 0.5, -0.3, 2.0, -2.0]), t, ti)
    # offset 0.5: t + 0.5 <= 0.95 for t <= 0.45 (5 of 10); -0.3: t >= 0.3 (7 of 10)
    np.testing.assert_allclose(frac, [1.0, 0.5, 0.7, 0.0, 0.0])
