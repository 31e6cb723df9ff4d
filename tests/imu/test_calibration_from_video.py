"""Calibration from a vision-only pass: exact recovery, robustness, drift, hinge axes."""

import numpy as np
import pytest

from imupose.errors import ImuposeError, ShapeError
from imupose.imu.calibration_from_video import (
    VideoCalibrationConfig,
    calibrate_from_video,
    calibrate_with_heading_drift,
    calibration_errors,
    estimate_hinge_axes,
    hinge_dirs_from_poses,
    limb_dirs_from_poses,
    rotation_about,
    rotation_angle_deg,
    track_heading,
    vector_angle_deg,
)
from imupose.imu.quaternion import matrix_to_quat_wxyz, quat_wxyz_to_matrix, rotvec_to_quat_wxyz
from imupose.imu.simulate import random_rotations

UP = np.array([0.0, 0.0, 1.0])
DOWN_BONE = np.array([0.0, 0.0, -1.0])


def _scene(F=150, L=4, shared=True, dof="full", seed=0):
    """Random smooth bone motion, mounting and global frames; returns readings and truth."""
    rng = np.random.default_rng(seed)
    rv = np.cumsum(rng.normal(0, 0.08, (F, L, 3)), 0)
    bone = quat_wxyz_to_matrix(rotvec_to_quat_wxyz(rv))  # (F, L, 3, 3) world <- bone
    mount = quat_wxyz_to_matrix(random_rotations(L, rng))  # bone <- sensor
    n = 1 if shared else L
    if dof == "heading":
        G = rotation_about(UP, rng.uniform(-np.pi, np.pi, n)) * np.ones((L, 1, 1))
    else:
        G = quat_wxyz_to_matrix(random_rotations(n, rng)) * np.ones((L, 1, 1))
    Rs = np.swapaxes(G, -1, -2)[None] @ bone @ mount[None]  # global <- sensor
    dirs = bone @ DOWN_BONE  # (F, L, 3)
    axis = np.einsum("lji,j->li", mount, DOWN_BONE)  # sensor-frame limb axis
    return matrix_to_quat_wxyz(Rs), dirs, G, axis, rng


@pytest.mark.parametrize("shared,dof", [(True, "full"), (False, "full"), (True, "heading"),
                                        (False, "heading")])
def test_noise_free_recovery_within_0p1_deg(shared, dof):
    q, d, G, axis, _ = _scene(shared=shared, dof=dof, seed=1)
    cal = calibrate_from_video(q, d, VideoCalibrationConfig(shared_global=shared, global_dof=dof))
    err = calibration_errors(cal, G, axis)
    assert err["global_deg"].max() < 0.1
    assert err["limb_axis_deg"].max() < 0.1
    np.testing.assert_allclose(cal.limb_dirs(q), d, atol=1e-6)
    assert np.nanmax(cal.residual_deg) < 0.1


@pytest.mark.parametrize("shared", [True, False])
def test_noise_and_outlier_frames(shared):
    q, d, G, axis, rng = _scene(F=200, L=6, shared=shared, seed=2)
    d = d + rng.normal(0, 0.04, d.shape)  # ~3 deg direction noise
    outlier = rng.random(d.shape[:2]) < 0.2
    d[outlier] = rng.normal(size=(outlier.sum(), 3))  # vision failures: random directions
    q[rng.random(q.shape[:2]) < 0.05] = np.nan  # dropped readings
    robust = calibrate_from_video(q, d, VideoCalibrationConfig(shared_global=shared))
    plain = calibrate_from_video(q, d, VideoCalibrationConfig(shared_global=shared,
                                                               robust="none"))
    err = calibration_errors(robust, G, axis)
    err_plain = calibration_errors(plain, G, axis)
    assert err["global_deg"].max() < 2.5 and err["limb_axis_deg"].max() < 2.5
    assert err["limb_axis_deg"].mean() < err_plain["limb_axis_deg"].mean()
    # The IRLS weights single out the outlier frames.
    valid = np.isfinite(robust.residual_deg)
    assert robust.weight[outlier & valid].mean() < 0.2 < robust.weight[~outlier & valid].mean()


def test_track_heading_follows_drift():
    q, d, G, axis, _ = _scene(F=300, L=4, shared=False, dof="heading", seed=3)
    drift = np.radians(np.linspace(0, 20, 300))[:, None] * np.array([1, -1, 0.5, 0])  # (F, L)
    Rs = quat_wxyz_to_matrix(q)
    q_drift = matrix_to_quat_wxyz(rotation_about(UP, drift) @ Rs)  # drift in the global frame
    cfg = VideoCalibrationConfig(shared_global=False, global_dof="heading")
    fixed_cal = calibrate_from_video(q_drift, d, cfg)
    G_fixed = track_heading(fixed_cal, q_drift, d, window=31, config=cfg)
    cal, G_t = calibrate_with_heading_drift(q_drift, d, window=31, config=cfg)  # (F, L, 3, 3)
    truth = G[None] @ np.swapaxes(rotation_about(UP, drift), -1, -2)
    assert rotation_angle_deg(G_t, truth).max() < 0.5
    assert rotation_angle_deg(G_fixed, truth).max() > 1.0  # one tracking pass is biased
    fixed = vector_angle_deg(fixed_cal.limb_dirs(q_drift), d)
    tracked = vector_angle_deg(cal.limb_dirs(q_drift, G_t), d)
    assert tracked.max() < 0.5 < fixed.max()


def test_track_heading_smoothing_follows_drift():
    from imupose.imu.heading_smoother import HeadingSmoothing

    q, d, G, axis, _ = _scene(F=300, L=4, shared=False, dof="heading", seed=3)
    # 20 deg over 300 s (frames 1 s apart): 4 deg/min, a plausible heading drift.
    drift = np.radians(np.linspace(0, 20, 300))[:, None] * np.array([1, -1, 0.5, 0])  # (F, L)
    q_drift = matrix_to_quat_wxyz(rotation_about(UP, drift) @ quat_wxyz_to_matrix(q))
    cfg = VideoCalibrationConfig(shared_global=False, global_dof="heading")
    cal, G_t = calibrate_with_heading_drift(q_drift, d, config=cfg,
                                            smoothing=HeadingSmoothing(), frame_time_s=1.0)
    truth = G[None] @ np.swapaxes(rotation_about(UP, drift), -1, -2)
    assert rotation_angle_deg(G_t, truth).max() < 0.5
    with pytest.raises(ImuposeError, match="frame_time_s"):
        track_heading(cal, q_drift, d, config=cfg, smoothing=HeadingSmoothing())


def test_track_heading_smoothing_shared_global_drifts_as_one():
    from imupose.imu.heading_smoother import HeadingSmoothing

    q, d, G, axis, _ = _scene(F=240, L=4, shared=True, dof="heading", seed=5)
    drift = np.radians(np.linspace(0, 12, 240))[:, None] * np.ones(4)  # one suit, one drift
    q_drift = matrix_to_quat_wxyz(rotation_about(UP, drift) @ quat_wxyz_to_matrix(q))
    cfg = VideoCalibrationConfig(shared_global=True, global_dof="heading")
    _, G_t = calibrate_with_heading_drift(q_drift, d, config=cfg, smoothing=HeadingSmoothing(),
                                          frame_time_s=1.0)
    truth = G[None] @ np.swapaxes(rotation_about(UP, drift), -1, -2)
    assert rotation_angle_deg(G_t, truth).max() < 0.5
    np.testing.assert_allclose(G_t[:, 1:], np.broadcast_to(G_t[:, :1], G_t[:, 1:].shape),
                               atol=1e-12)


def test_smoothing_keeps_a_near_vertical_limb_heading_where_a_window_chases_noise():
    from imupose.imu.heading_smoother import HeadingSmoothing

    rng = np.random.default_rng(7)
    F, L = 600, 2
    # Limbs that hang within ~5 deg of vertical: their heading is barely observable.
    rv = np.cumsum(rng.normal(0, 0.02, (F, L, 3)), 0)
    rv[..., :2] = 0.08 * np.sin(np.arange(F)[:, None, None] / 25 + rng.uniform(0, 6, (L, 2)))
    bone = quat_wxyz_to_matrix(rotvec_to_quat_wxyz(rv))
    mount = quat_wxyz_to_matrix(random_rotations(L, rng))
    G = rotation_about(UP, rng.uniform(-np.pi, np.pi, L))
    Rs = np.swapaxes(G, -1, -2)[None] @ bone @ mount[None]
    d = bone @ DOWN_BONE + rng.normal(0, 0.05, (F, L, 3))  # ~3 deg direction noise
    q = matrix_to_quat_wxyz(Rs)
    cfg = VideoCalibrationConfig(shared_global=False, global_dof="heading")
    _, G_win = calibrate_with_heading_drift(q, d, window=61, config=cfg)
    _, G_smooth = calibrate_with_heading_drift(q, d, config=cfg, smoothing=HeadingSmoothing(),
                                               frame_time_s=1 / 60)
    err_win = np.median(rotation_angle_deg(G_win, G[None]), 0)
    err_smooth = np.median(rotation_angle_deg(G_smooth, G[None]), 0)
    assert (err_smooth < err_win).all()


def test_hinge_axis_and_full_sensor_to_bone():
    rng = np.random.default_rng(4)
    F = 200
    rv = np.cumsum(rng.normal(0, 0.08, (F, 3)), 0)
    upper = quat_wxyz_to_matrix(rotvec_to_quat_wxyz(rv))  # (F, 3, 3)
    bend = np.radians(30 + 50 * (1 + np.sin(np.arange(F) / 9)) / 2)
    lower = upper @ rotation_about(np.array([1.0, 0, 0]), bend)  # hinge about bone x
    poses = np.zeros((F, 3, 3))
    poses[:, 1] = 400 * (upper @ DOWN_BONE)
    poses[:, 2] = poses[:, 1] + 350 * (lower @ DOWN_BONE)
    limbs, parents = np.array([[0, 1], [1, 2]]), (-1, 0, 1)
    bone = np.stack((upper, lower), 1)  # (F, 2, 3, 3)
    mount = quat_wxyz_to_matrix(random_rotations(2, rng))
    G = quat_wxyz_to_matrix(random_rotations(1, rng)) * np.ones((2, 1, 1))
    q = matrix_to_quat_wxyz(np.swapaxes(G, -1, -2)[None] @ bone @ mount[None])
    d = limb_dirs_from_poses(poses, limbs)
    cal = calibrate_from_video(q, d)
    hinge = estimate_hinge_axes(cal, q, hinge_dirs_from_poses(poses, limbs, parents))
    true_hinge = np.einsum("lji,j->li", mount, [1.0, 0, 0])
    err = calibration_errors(cal, G, np.einsum("lji,j->li", mount, DOWN_BONE), hinge,
                             true_hinge)
    assert err["sensor_to_bone_deg"].max() < 0.1


def test_rejects_bad_inputs():
    q, d, *_ = _scene(F=20, L=2)
    with pytest.raises(ShapeError):
        calibrate_from_video(q, d[:, :1])
    d[:, 1] = np.nan
    with pytest.raises(ImuposeError, match="sensors \\[1\\]"):
        calibrate_from_video(q, d)
    with pytest.raises(ImuposeError):
        VideoCalibrationConfig(robust="l1")
