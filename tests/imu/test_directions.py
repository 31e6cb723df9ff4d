"""LimbDirections: the IMU inputs of ORPSM as one checked value."""

import numpy as np
import pytest

from imupose.errors import ShapeError
from imupose.imu.directions import LimbDirections


def test_fields_are_normalised_and_weights_replaced():
    d = np.tile([0.0, 0.0, 1.0], (3, 2, 1))
    imu = LimbDirections(d.astype(np.float32), [[0, 1], [1, 2]])
    assert imu.num_frames == 3 and imu.directions.dtype == np.float64
    assert imu.limbs.dtype == np.int64 and imu.weights is None
    w = np.full((3, 2), 0.5)
    weighted = imu.with_weights(w)
    np.testing.assert_array_equal(weighted.weights, w)
    assert weighted.directions is imu.directions and imu.weights is None
    assert LimbDirections(np.zeros((3, 0, 3)), np.zeros((0, 2), np.int64)).limbs.shape == (0, 2)


@pytest.mark.parametrize("dirs, limbs, weights, message", [
    (np.zeros((3, 2, 3)), [[0, 1]], None, r"directions: expected shape \(N, 1, 3\)"),
    (np.zeros((3, 2)), [[0, 1], [1, 2]], None, r"directions: expected shape \(N, 2, 3\)"),
    (np.zeros((3, 1, 3)), [0, 1], None, r"limbs: expected int \(L, 2\)"),
    (np.zeros((3, 1, 3)), [[0.5, 1.0]], None, r"limbs: expected int \(L, 2\)"),
    (np.zeros((3, 1, 3)), [[0, 1]], np.ones((2, 1)), r"weights: expected shape \(3, 1\)"),
    (np.zeros((3, 1, 3)), [[0, 1]], np.full((3, 1), 1.5), r"weights: .*values in \[0, 1\]"),
    (np.zeros((3, 1, 3)), [[0, 1]], np.full((3, 1), np.nan), r"weights: .*values in \[0, 1\]"),
])
def test_hostile_inputs_name_the_field(dirs, limbs, weights, message):
    with pytest.raises(ShapeError, match=message):
        LimbDirections(dirs, np.asarray(limbs), weights)
