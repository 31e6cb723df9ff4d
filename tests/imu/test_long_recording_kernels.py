"""The long-recording kernels of the IMU stages against their pre-change (naive) forms.

``benchmarks/imu_stages_speed.py`` found the calibration from video, the clock refinement
and the reliability's running medians slow or growing with a 10-minute recording; each
rewrite must give the numbers of the code it replaced (kept here as the ``_naive``
oracles), to rounding.
"""

import warnings

import numpy as np
import pytest

import imupose.imu._banded as banded
import imupose.imu.calibration_from_video as cfv
import imupose.imu.reliability as reliability
import imupose.imu.time_alignment as ta
from imupose.errors import ImuposeError
from imupose.imu.calibration_from_video import (
    VideoCalibration,
    VideoCalibrationConfig,
    _check_inputs,
    _heading_solve,
    _residuals,
    _robust_cost,
    _robust_weight,
    _unit,
    _wahba,
    calibrate_from_video,
    calibrate_with_heading_drift,
    rotation_about,
    rotation_angle_deg,
    track_heading,
    vector_angle_deg,
)
from imupose.imu.heading_smoother import HeadingSmoothing, smooth_headings
from imupose.imu.quaternion import matrix_to_quat_wxyz, quat_multiply, rotvec_to_quat_wxyz
from imupose.imu.simulate import random_rotations

UP = np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- naive oracles


def _alternate_naive(Rs, d, valid, G, config, up, iters, anneal_from=0):
    """The pre-change _alternate: (S, F, L, 3) arrays per iteration."""
    shared, kind = config.shared_global, config.robust
    c_final = np.radians(config.robust_scale_deg)
    w = np.broadcast_to(valid.astype(np.float64), (G.shape[0],) + valid.shape)  # (S, F, L)
    a = None
    for it in range(iters):
        # a-step: sensor-frame limb axis (G R)^T d summed over frames.
        gd = np.einsum("slkj,flk->sflj", G, d)  # (S, F, L, 3) = G^T d
        v = np.einsum("flji,sflj->sfli", Rs, gd)  # (S, F, L, 3) = R^T G^T d
        a_new = _unit(np.sum(w[..., None] * v, axis=1) + 1e-300)  # (S, L, 3)
        u = np.einsum("flij,slj->sfli", Rs, a_new)  # (S, F, L, 3)
        if config.global_dof == "full":
            B = np.einsum("sfl,fli,sflj->slij", w, d, u)  # (S, L, 3, 3)
            if shared:
                B = np.broadcast_to(B.sum(1, keepdims=True), B.shape)
            G_new = _wahba(B)
        else:
            theta = _heading_solve(d[None], u, w, up, (1, 2) if shared else (1,))
            if shared:
                theta = np.broadcast_to(theta[:, None], G.shape[:2])  # (S, L)
            G_new = rotation_about(up, theta)
        c = max(c_final, np.radians(90.0) * 0.7 ** (it + anneal_from))
        _, r, w = _residuals(Rs, d, valid, G_new, a_new, c, kind)
        converged = a is not None and max(rotation_angle_deg(G, G_new).max(),
                                          vector_angle_deg(a, a_new).max()) < config.tol_deg
        G, a = G_new, a_new
        if converged and c == c_final:
            break
    _, r, w = _residuals(Rs, d, valid, G, a, c_final, kind)
    cost = np.sum(np.where(valid[None], _robust_cost(r, c_final, kind), 0.0), axis=1)  # (S, L)
    return G, a, w, cost


def _smoothed_delta_naive(phi, h, u, d, valid, config, smoothing, frame_time_s):
    """``(F, L)`` headings of :func:`smooth_headings` per sensor (or one shared)."""
    if frame_time_s is None:
        raise ImuposeError("track_heading: frame_time_s is required with smoothing")
    r = np.radians(vector_angle_deg(u, d))  # (F, L) current residual angles
    # Direction noise per sensor: the median of a 2D isotropic error's angle is 1.177 sigma.
    sigma = np.array([np.median(r[valid[:, s], s]) / 1.1774 if valid[:, s].any() else 1.0
                      for s in range(r.shape[1])])
    W = np.where(valid, h / np.maximum(sigma, np.radians(0.1)) ** 2, 0.0)  # (F, L)
    phi = np.where(valid, phi, 0.0)
    if config.shared_global:
        tot = W.sum(1, keepdims=True)
        mean = np.sum(W * phi, 1, keepdims=True) / np.where(tot > 0, tot, 1.0)
        delta = smooth_headings(mean, tot, frame_time_s, smoothing)
        return np.repeat(delta, r.shape[1], 1)
    return smooth_headings(phi, W, frame_time_s, smoothing)


def _track_heading_naive(
    calibration: VideoCalibration,
    sensor_quats: np.ndarray,
    vision_dirs: np.ndarray,
    window: int = 61,
    config: VideoCalibrationConfig | None = None,
    iters: int = 3,
    smoothing: HeadingSmoothing | None = None,
    frame_time_s: float | None = None,
) -> np.ndarray:
    """The pre-change track_heading: (F, L, 3, 3) matrices per iteration."""
    config = config or VideoCalibrationConfig()
    if window < 1:
        raise ImuposeError("track_heading: window must be >= 1")
    Rs, d, valid = _check_inputs(sensor_quats, vision_dirs)
    F, L = valid.shape
    up = _unit(np.asarray(config.up, dtype=np.float64))
    u0 = np.einsum("lij,fljk,lk->fli", calibration.world_from_global, Rs,
                   calibration.limb_axis_in_sensor)  # (F, L, 3) world, before correction
    c_final = np.radians(config.robust_scale_deg)
    half = window // 2
    tau = np.arange(F, dtype=np.float64)[:, None] - F / 2  # (F, 1) centred frame index
    lo = np.clip(np.arange(F) - half, 0, F)
    hi = np.clip(np.arange(F) + half + 1, 0, F)

    def win(x):  # sums over each frame's window, (F, L)
        cs = np.concatenate((np.zeros((1, L)), np.cumsum(x, axis=0)))
        return cs[hi] - cs[lo]

    delta = np.zeros((F, L))
    w = valid.astype(np.float64)
    for _ in range(iters + 1):
        u = np.einsum("flij,flj->fli", rotation_about(up, delta), u0)
        s_t = np.einsum("fli,i->fl", np.cross(u, d), up)
        c_t = np.sum(u * d, -1) - (u @ up) * (d @ up)
        phi = delta + np.arctan2(s_t, c_t)  # (F, L) heading residual of each frame
        h = w * np.hypot(s_t, c_t)
        if smoothing is not None:
            delta = _smoothed_delta_naive(phi, h, u, d, valid, config, smoothing, frame_time_s)
            pred = np.einsum("flij,flj->fli", rotation_about(up, delta), u0)
            r = np.radians(vector_angle_deg(pred, d))
            w = np.where(valid, _robust_weight(r, c_final, config.robust), 0.0)
            continue
        sums = [h, h * tau, h * tau**2, h * phi, h * tau * phi]
        if config.shared_global:
            sums = [np.repeat(x.sum(1, keepdims=True), L, 1) for x in sums]
        S0, S1, S2, Y0, Y1 = (win(x) for x in sums)
        det = S0 * S2 - S1**2
        line = det > 1e-9 * np.maximum(S0 * S2, 1e-300)
        safe = np.where(line, det, 1.0)
        alpha = (S2 * Y0 - S1 * Y1) / safe
        beta = (S0 * Y1 - S1 * Y0) / safe
        mean = Y0 / np.where(S0 > 0, S0, 1.0)
        delta = np.where(line, alpha + beta * tau, mean)
        for li in np.flatnonzero(~(S0 > 0).all(0)):  # windows without evidence
            ok = S0[:, li] > 0
            if not ok.any():
                delta[:, li] = 0.0
            else:
                good = np.flatnonzero(ok)
                delta[:, li] = delta[good[np.abs(good[None, :] - np.arange(F)[:, None])
                                          .argmin(1)], li]
        pred = np.einsum("flij,flj->fli", rotation_about(up, delta), u0)
        r = np.radians(vector_angle_deg(pred, d))
        w = np.where(valid, _robust_weight(r, c_final, config.robust), 0.0)
    return np.einsum("flij,ljk->flik", rotation_about(up, delta), calibration.world_from_global)


def _pooled_running_median_naive(angles, window):
    """The pre-change pooled median: one (N, L * window) copy of the whole recording."""
    N, L = angles.shape
    lo, hi = (window - 1) // 2, window // 2
    pad = np.concatenate((np.full((lo, L), np.nan), angles, np.full((hi, L), np.nan)))
    win = np.lib.stride_tricks.sliding_window_view(pad, window, axis=0)[:N]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(win.reshape(N, -1), axis=-1)


def _running_nanmedian_naive(x, window):
    T = len(x)
    half_lo, half_hi = (window - 1) // 2, window // 2
    padded = np.concatenate((np.full((half_lo,) + x.shape[1:], np.nan), x,
                             np.full((half_hi,) + x.shape[1:], np.nan)))
    win = np.lib.stride_tricks.sliding_window_view(padded, window, axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(win[:T], axis=-1)


# --------------------------------------------------------------------------- scenes


def _scene(F=600, L=4, seed=0, noise_deg=2.0, drift_deg_per_s=0.05, drop=0.05):
    """Readings of L sensors with per-sensor headings drifting, and noisy vision dirs."""
    rng = np.random.default_rng(seed)
    t = np.arange(F) / 60.0
    # smooth bone motion: rotation vectors of slow sines
    freq = rng.uniform(0.2, 1.0, size=(1, L, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, L, 3))
    bone = rotvec_to_quat_wxyz(1.2 * np.sin(2 * np.pi * freq * t[:, None, None] + phase))
    axis = _unit(rng.normal(size=(L, 3)))  # limb axis in sensor coordinates
    mount = random_rotations(L, rng)
    q_world = quat_multiply(bone, mount[None])  # sensor -> world
    heading = rng.uniform(-np.pi, np.pi, L)[None] + drift_deg_per_s * np.radians(1) * t[:, None]
    G_true = rotation_about(UP, heading)  # (F, L, 3, 3) world_from_global
    q = quat_multiply(matrix_to_quat_wxyz(np.swapaxes(G_true, -1, -2)), q_world)  # global
    R_world = G_true @ cfv._sensor_matrices(q)
    d = np.einsum("flij,lj->fli", R_world, axis)
    d = d + np.radians(noise_deg) * rng.normal(size=d.shape) / np.sqrt(2)
    q[rng.random((F, L)) < drop] = np.nan
    d[rng.random((F, L)) < drop] = np.nan
    return q, d


HEADING = VideoCalibrationConfig(shared_global=False, global_dof="heading")
SHARED_HEADING = VideoCalibrationConfig(shared_global=True, global_dof="heading")


# --------------------------------------------------------------------------- the tests


@pytest.mark.parametrize("config", [HEADING, SHARED_HEADING,
                                    VideoCalibrationConfig(global_dof="heading",
                                                           robust="huber", shared_global=False)])
def test_alternate_heading_matches_the_naive_alternation(config):
    q, d = _scene(seed=1)
    Rs, dd, valid = _check_inputs(q, d)
    G0 = np.broadcast_to(rotation_about(UP, np.linspace(-np.pi, np.pi, 6, endpoint=False))
                         [:, None], (6, q.shape[1], 3, 3)).copy()
    for iters, anneal in ((12, 0), (40, 12)):
        G_n, a_n, _, cost_n = _alternate_naive(Rs, dd, valid, G0.copy(), config, UP, iters,
                                               anneal)
        # small chunks: the chunked sums cross many chunk boundaries
        G_f, a_f, cost_f = cfv._alternate_heading(Rs, dd, valid, cfv._heading_angles(G0, UP),
                                                  G0.copy(), config, UP, iters, anneal,
                                                  chunk=97)
        assert rotation_angle_deg(G_f, G_n).max() < 1e-7
        assert vector_angle_deg(a_f, a_n).max() < 1e-7
        np.testing.assert_allclose(cost_f, cost_n, rtol=1e-7, atol=1e-9)


def test_alternate_takes_the_full_loop_for_full_rotations_and_tilted_starts():
    q, d = _scene(seed=2)
    Rs, dd, valid = _check_inputs(q, d)
    full = VideoCalibrationConfig(shared_global=True, global_dof="full")
    G0 = cfv._initial_globals(full, np.random.default_rng(0))[:, None].repeat(q.shape[1], 1)
    G_n, a_n, _, cost_n = _alternate_naive(Rs, dd, valid, G0.copy(), full, UP, 12)
    G_f, a_f, cost_f = cfv._alternate(Rs, dd, valid, G0.copy(), full, UP, 12)
    np.testing.assert_array_equal(G_f, G_n)
    np.testing.assert_array_equal(cost_f, cost_n)
    # heading dof, but starts that are not rotations about up: the general loop, unchanged
    G_n, _, _, cost_n = _alternate_naive(Rs, dd, valid, G0.copy(), HEADING, UP, 5)
    G_f, _, cost_f = cfv._alternate(Rs, dd, valid, G0.copy(), HEADING, UP, 5)
    np.testing.assert_array_equal(G_f, G_n)


def test_heading_angles_of_rotations_about_up():
    theta = np.linspace(-3.1, 3.1, 13)
    for up in (UP, _unit(np.array([0.2, -0.3, 0.9]))):
        np.testing.assert_allclose(cfv._heading_angles(rotation_about(up, theta), up), theta,
                                   atol=1e-12)


@pytest.mark.parametrize("config", [HEADING, SHARED_HEADING])
@pytest.mark.parametrize("smoothing", [HeadingSmoothing(), None])
def test_track_heading_matches_the_naive_tracking(config, smoothing):
    q, d = _scene(seed=3)
    cal = calibrate_from_video(q, d, config)
    kw = {"smoothing": smoothing, "frame_time_s": 1 / 60}
    fast = track_heading(cal, q, d, 31, config, **kw)
    naive = _track_heading_naive(cal, q, d, 31, config, **kw)
    assert fast.shape == naive.shape == q.shape[:2] + (3, 3)
    np.testing.assert_allclose(fast, naive, atol=1e-10)


def test_calibration_with_heading_drift_matches_the_naive_stages(monkeypatch):
    q, d = _scene(F=900, seed=4)
    kw = {"smoothing": HeadingSmoothing(), "frame_time_s": 1 / 60}
    cal_f, G_f = calibrate_with_heading_drift(q, d, 61, HEADING, **kw)

    def alternate(*args, **kwargs):
        G, a, _, cost = _alternate_naive(*args, **kwargs)
        return G, a, cost

    def tracking(cal, Rs, d_, valid, window, config, iters, smoothing, frame_time_s):
        return _track_heading_naive(cal, q, d, window, config, iters, smoothing, frame_time_s)

    monkeypatch.setattr(cfv, "_alternate", alternate)
    monkeypatch.setattr(cfv, "_track_heading", tracking)
    monkeypatch.setattr(banded, "_compiled", None)  # LAPACK's solves
    cal_n, G_n = calibrate_with_heading_drift(q, d, 61, HEADING, **kw)
    assert rotation_angle_deg(G_f, G_n).max() < 1e-6
    assert vector_angle_deg(cal_f.limb_axis_in_sensor, cal_n.limb_axis_in_sensor).max() < 1e-6
    np.testing.assert_allclose(cal_f.residual_deg, cal_n.residual_deg, atol=1e-6)


def test_track_heading_still_checks_its_window():
    q, d = _scene(F=60, seed=5)
    cal = VideoCalibration(rotation_about(UP, np.zeros(4)), _unit(np.ones((4, 3))),
                           np.zeros((60, 4)), np.ones((60, 4)), 0.0)
    with pytest.raises(ImuposeError, match="window"):
        track_heading(cal, q, d, 0, HEADING)


def test_pentadiagonal_solve_matches_lapack_and_the_smoother_matches_without_numba(
        monkeypatch):
    rng = np.random.default_rng(6)
    n, G = 501, 5
    d1, d2 = rng.normal(size=n - 1), rng.normal(size=n - 2)
    diag = 6.0 + rng.random((n, G))  # diagonally dominant: positive definite
    rhs = rng.normal(size=(n, G))
    x = banded.solve_pentadiagonal(diag, d1, d2, rhs)
    np.testing.assert_allclose(x, banded._solve_naive(diag, d1, d2, rhs), rtol=1e-10,
                               atol=1e-12)
    A = np.diag(diag[:, 2]) + np.diag(d1, 1) + np.diag(d1, -1) + np.diag(d2, 2) \
        + np.diag(d2, -2)
    np.testing.assert_allclose(A @ x[:, 2], rhs[:, 2], atol=1e-10)
    phi = rng.normal(size=(800, 4))
    w = rng.random((800, 4)) * 1e3
    w[:, 1] = 0.0  # a column without evidence stays 0
    w[100:400, 2] = 0.0
    fast = smooth_headings(phi, w, 1 / 60)
    monkeypatch.setattr(banded, "_compiled", None)
    np.testing.assert_allclose(fast, smooth_headings(phi, w, 1 / 60), rtol=1e-8, atol=1e-10)
    assert (fast[:, 1] == 0).all()
    with pytest.raises(ValueError, match="shapes"):
        banded.solve_pentadiagonal(diag, d1[:-1], d2, rhs)


def test_pentadiagonal_solve_is_nan_on_a_matrix_that_is_not_positive_definite():
    x = banded.solve_pentadiagonal(np.array([[1.0], [-5.0], [1.0]]), np.zeros(2), np.zeros(1),
                                   np.ones((3, 1)))
    assert np.isnan(x).any()


@pytest.mark.parametrize("window", [1, 9, 61])
def test_blockwise_running_medians_match_the_whole_recording_ones(window):
    rng = np.random.default_rng(7)
    x = np.abs(rng.normal(3.0, 2.0, size=(1000, 5)))
    x[rng.random(x.shape) < 0.1] = np.nan
    x[200:300, 2] = np.nan  # a long gap: all-NaN windows stay NaN
    for block in (7, 64, 5000):
        np.testing.assert_array_equal(
            reliability._blockwise_window_median(x, window, pooled=False, block=block),
            _running_nanmedian_naive(x, window))
        np.testing.assert_array_equal(
            reliability._blockwise_window_median(x, window, pooled=True, block=block),
            _pooled_running_median_naive(x, window))


def test_refinement_reads_only_each_segments_window_and_finds_the_same_clock(monkeypatch):
    """The segment window changes no cost: the refined clock is the whole-recording one."""
    from imupose.imu.resample import resample_quats

    q, d = _scene(F=1800, seed=8, drop=0.02)
    t = np.arange(len(q)) / 60.0
    ti = np.arange(-60, len(q) + 60) / 60.0 + 0.5  # IMU clock: 0.5 s ahead, 1 s each side
    q_imu = resample_quats(t, q, ti - 0.5, max_gap_s=10.0)
    q_imu[np.random.default_rng(9).random(q_imu.shape[:2]) < 0.02] = np.nan
    cal, G_t = calibrate_with_heading_drift(q, d, 61, HEADING, smoothing=HeadingSmoothing(),
                                            frame_time_s=1 / 60)
    clock = ta.ClockAlignment(0.5 + 0.003, 0.0, np.full(4, 0.5), np.full(4, np.nan),
                              np.ones(4, bool), np.full((4, 3), np.nan), np.nan)
    cfg = ta.DriftConfig(segment_s=2.5)
    fast = ta.refine_clock_with_calibration(clock, t, d, ti, q_imu, G_t,
                                            cal.limb_axis_in_sensor, cfg, max_gap_s=0.08)
    monkeypatch.setattr(ta, "_imu_window", lambda ti, q, tau, margin: (ti, q))
    naive = ta.refine_clock_with_calibration(clock, t, d, ti, q_imu, G_t,
                                             cal.limb_axis_in_sensor, cfg, max_gap_s=0.08)
    assert fast.offset_s == naive.offset_s and fast.drift == naive.drift
    assert fast.drift_std == naive.drift_std or np.isnan(fast.drift_std)
    assert abs(fast.offset_s - 0.5) < 1e-3  # and it is right


def test_imu_window_keeps_every_reading_a_query_can_slerp():
    ti = np.arange(100) / 10.0
    q = np.zeros((100, 1, 4))
    w_t, w_q = ta._imu_window(ti, q, np.array([4.0, 5.0]), 0.35)
    assert w_t[0] <= 4.0 - 0.35 and w_t[-1] >= 5.0 + 0.35 and len(w_t) == len(w_q) < 100
