"""Slerp resampling of IMU orientations: the constant-rate oracle, gaps, bounds."""

import numpy as np
import pytest

from imupose.errors import ImuposeError
from imupose.imu.quaternion import axis_angle_to_quat_wxyz, quat_angle_between
from imupose.imu.resample import resample_quats


def _spin(times, rate=2.0, axis=(0.3, -0.5, 0.8)):
    """``(T, 1, 4)`` rotation about a fixed axis at ``rate`` rad/s: slerp is exact on it."""
    axis = np.broadcast_to(np.asarray(axis) / np.linalg.norm(axis), (len(times), 3))
    return axis_angle_to_quat_wxyz(axis, rate * np.asarray(times))[:, None]


def test_slerp_is_exact_for_constant_angular_velocity():
    t = np.arange(0, 2, 0.01)
    query = np.random.default_rng(0).uniform(0.0, 1.99, 300)
    out = resample_quats(t, _spin(t), query)
    assert np.degrees(quat_angle_between(out, _spin(query))).max() < 1e-6


def test_exact_instants_return_the_reading_and_outside_is_nan():
    t = np.arange(10) * 0.1
    q = _spin(t)
    out = resample_quats(t, q, np.array([0.0, 0.3, 0.9, -0.01, 0.95]))
    np.testing.assert_allclose(np.abs(np.sum(out[:3] * q[[0, 3, 9]], -1)), 1.0, atol=1e-12)
    assert np.isnan(out[3:]).all()


def test_short_gaps_bridged_long_gaps_nan():
    t = np.arange(100) * 0.01
    q = _spin(t).copy()
    q[10:13] = np.nan  # 3 missing samples: bridged
    q[50:55] = np.nan  # 5 missing: a gap
    out = resample_quats(t, q, np.array([0.115, 0.52, 0.535]))
    assert np.degrees(quat_angle_between(out[0], _spin([0.115])[0])).max() < 1e-6
    assert np.isnan(out[1:]).all()
    # an explicit larger max_gap_s bridges the long gap too
    wide = resample_quats(t, q, np.array([0.52]), max_gap_s=0.1)
    assert np.isfinite(wide).all()


def test_sensors_independent_and_all_missing_sensor_nan():
    t = np.arange(20) * 0.05
    q = np.concatenate((_spin(t), np.full((20, 1, 4), np.nan)), axis=1)
    out = resample_quats(t, q, np.array([0.33]))
    assert np.isfinite(out[:, 0]).all() and np.isnan(out[:, 1]).all()


def test_rejects_unordered_times():
    with pytest.raises(ImuposeError):
        resample_quats(np.array([0.0, 0.2, 0.1]), _spin([0, 1, 2]), np.array([0.1]))
