"""How far a lasting vision error can move a calibration: the bound holds when refitting
under a constant vision bias, a limb that keeps one orientation is undetermined (NaN), a
limb that barely turns has a large factor, and the factor is a mean (not a sum) over frames."""

import numpy as np
import pytest

from imupose.errors import ShapeError
from imupose.imu.calibration_from_video import (
    VideoCalibrationConfig,
    calibrate_from_video,
    calibration_sensitivity,
    rotation_about,
    rotation_angle_deg,
    vector_angle_deg,
)
from imupose.imu.quaternion import matrix_to_quat_wxyz, quat_wxyz_to_matrix, rotvec_to_quat_wxyz
from imupose.imu.simulate import random_rotations

UP = np.array([0.0, 0.0, 1.0])
DOWN_BONE = np.array([0.0, 0.0, -1.0])
CONFIG = VideoCalibrationConfig(shared_global=False, global_dof="heading")


def _scene(F=300, L=4, swing=0.08, seed=0):
    """Per-sensor headings, random mountings, bone motion of ``swing`` rad per frame."""
    rng = np.random.default_rng(seed)
    rv = np.cumsum(rng.normal(0, swing, (F, L, 3)), 0) + rng.normal(0, 0.3, (1, L, 3))
    bone = quat_wxyz_to_matrix(rotvec_to_quat_wxyz(rv))  # (F, L, 3, 3) world <- bone
    mount = quat_wxyz_to_matrix(random_rotations(L, rng))  # bone <- sensor
    G = rotation_about(UP, rng.uniform(-np.pi, np.pi, L))  # (L, 3, 3)
    Rs = np.swapaxes(G, -1, -2)[None] @ bone @ mount[None]
    dirs = bone @ DOWN_BONE
    axis = np.einsum("lji,j->li", mount, DOWN_BONE)
    return matrix_to_quat_wxyz(Rs), dirs, G, axis


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_constant_vision_bias_moves_the_calibration_within_the_bound(seed):
    q, d, G, axis = _scene(seed=seed)
    g_factor, a_factor = calibration_sensitivity(q, d, G, axis, CONFIG)
    assert np.isfinite(g_factor).all() and (g_factor < 5).all() and (a_factor < 5).all()
    rng = np.random.default_rng(10 + seed)
    eps = 1.0  # degrees: the same rotation of every frame's vision direction
    for _ in range(3):
        bias = rotation_about(rng.normal(size=3), np.radians(eps))
        biased = d @ bias.T
        cal = calibrate_from_video(q, biased, CONFIG)
        moved_g = rotation_angle_deg(cal.world_from_global, G)
        moved_a = vector_angle_deg(cal.limb_axis_in_sensor, axis)
        # linearised bound, with room for the robust weights and second-order terms
        assert (moved_g <= 1.1 * g_factor * eps + 0.05).all(), (moved_g, g_factor)
        assert (moved_a <= 1.1 * a_factor * eps + 0.05).all(), (moved_a, a_factor)


def test_a_limb_that_keeps_one_orientation_is_undetermined_and_a_still_one_is_large():
    q, d, G, axis = _scene(F=200, L=3, swing=0.0)  # every sensor holds its orientation
    g_factor, a_factor = calibration_sensitivity(q, d, G, axis, CONFIG)
    assert np.isnan(g_factor).all() and np.isnan(a_factor).all()
    q, d, G, axis = _scene(F=200, L=3, swing=0.002, seed=4)  # barely turns
    g_still, _ = calibration_sensitivity(q, d, G, axis, CONFIG)
    q, d, G, axis = _scene(F=200, L=3, swing=0.08, seed=4)
    g_moving, _ = calibration_sensitivity(q, d, G, axis, CONFIG)
    assert (g_still > 6).all() and (g_moving < 5).all(), (g_still, g_moving)


def test_a_mean_over_frames_nan_readings_skipped_and_full_dof():
    q, d, G, axis = _scene(F=120)
    one = np.array(calibration_sensitivity(q, d, G, axis, CONFIG))
    twice = np.array(calibration_sensitivity(np.concatenate((q, q)), np.concatenate((d, d)),
                                             G, axis, CONFIG))
    np.testing.assert_allclose(one, twice, rtol=1e-9)  # the same motion twice: no better
    q2, d2 = q.copy(), d.copy()
    q2[::7, 0] = np.nan
    d2[3::11, 1] = np.nan
    gapped = np.array(calibration_sensitivity(q2, d2, G, axis, CONFIG))
    assert np.isfinite(gapped).all() and np.allclose(gapped, one, rtol=0.2)
    full = calibration_sensitivity(q, d, G, axis, VideoCalibrationConfig(
        shared_global=False, global_dof="full"))
    assert (full[0] >= one[0] - 1e-9).all()  # three rotation angles are harder than one


def test_shapes_are_checked():
    q, d, G, axis = _scene(F=20)
    with pytest.raises(ShapeError):
        calibration_sensitivity(q, d[:, :3], G, axis, CONFIG)
    with pytest.raises(ShapeError):
        calibration_sensitivity(q, d, G, axis[:3], CONFIG)
    with pytest.raises(ShapeError):
        calibration_sensitivity(q, d, G[:, :2], axis, CONFIG)
