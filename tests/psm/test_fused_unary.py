"""ORPSM on ORN-fused heatmaps: the unary must not count the IMU limbs twice (issue 19)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from imupose.errors import ShapeError
from imupose.pipelines.estimate import estimate
from imupose.psm.api import PSMConfig
from imupose.psm.potentials import tree_unary_heatmaps
from imupose.skeleton import TOTALCAPTURE16

LIMBS = np.array(TOTALCAPTURE16.imu_limb_indices)


def _maps(seed: int, N=2, V=2, J=16):
    return np.random.default_rng(seed).random((N, V, J, 4, 4)).astype(np.float32)


def test_full_weight_limbs_read_the_detector_others_the_fused_maps():
    fused, det = _maps(0), _maps(1)
    dirs = np.tile([0.0, 0.0, -1.0], (2, len(LIMBS), 1))
    out = tree_unary_heatmaps(fused, det, LIMBS, dirs)
    imu_joints = np.unique(LIMBS)
    others = np.setdiff1d(np.arange(16), imu_joints)
    np.testing.assert_array_equal(out[:, :, imu_joints], det[:, :, imu_joints])
    np.testing.assert_array_equal(out[:, :, others], fused[:, :, others])


def test_weights_and_missing_readings_keep_the_fused_share():
    fused, det = _maps(2), _maps(3)
    dirs = np.tile([0.0, 0.0, -1.0], (2, len(LIMBS), 1))
    w = np.ones((2, len(LIMBS)))
    p, c = LIMBS[0]  # a limb whose child ends no other IMU limb? check its share below
    w[0, 0] = 0.0  # frame 0: the tree ignores limb 0
    dirs[1, 0] = np.nan  # frame 1: limb 0 has no reading (fused nothing)
    out = tree_unary_heatmaps(fused, det, LIMBS, dirs, w)
    for j in (p, c):
        touching = [li for li, limb in enumerate(LIMBS) if j in limb]
        a0 = np.mean([w[0, li] for li in touching])
        np.testing.assert_allclose(out[0, :, j], a0 * det[0, :, j] + (1 - a0) * fused[0, :, j],
                                   rtol=1e-6)
        # frame 1: only the limbs with a reading count, all at weight 1
        expect = det[1, :, j] if len(touching) > 1 else fused[1, :, j]
        np.testing.assert_allclose(out[1, :, j], expect, rtol=1e-6)


def test_shape_mismatch_is_refused():
    with pytest.raises(ShapeError, match="same"):
        tree_unary_heatmaps(_maps(0), _maps(1, V=3), LIMBS, np.zeros((2, len(LIMBS), 3)))


def test_fused_orpsm_equals_orpsm_when_every_fused_limb_is_in_the_tree(scene):
    """All IMU limbs read: ORPSM on fused maps reads exactly the detector's, so the fused
    and unfused cells agree to the bit, and the paper's mode (fused unary, the default)
    differs."""
    b = dataclasses.replace(scene, heatmaps=_noisy(scene.heatmaps))
    cfg = PSMConfig(num_bins=8, max_levels=2, fused_unary="detector")
    plain = estimate(b, "orpsm", config=cfg)["poses_3d"]
    fused = estimate(b, "orpsm", fuse=True, config=cfg)["poses_3d"]
    np.testing.assert_array_equal(fused, plain)
    paper = estimate(b, "orpsm", fuse=True, config=dataclasses.replace(
        cfg, fused_unary="fused"))["poses_3d"]
    assert not np.array_equal(paper, plain)


def _noisy(hm):
    """A second, weaker peak somewhere else in every map: the fusion then moves mass."""
    shifted = np.roll(hm, 7, axis=-1) * 0.6
    return np.maximum(hm, shifted).astype(np.float32)


def test_config_refuses_an_unknown_mode():
    from imupose.errors import ImuposeError

    with pytest.raises(ImuposeError, match="fused_unary"):
        PSMConfig(fused_unary="both")


def test_grid_orientation_weight_adds_the_quantisation_variance():
    import torch

    from imupose.psm.potentials import grid_orientation_weight

    assert grid_orientation_weight(0.0, 125.0, 250.0) == 0.0
    # h -> 0: the IMU's own kappa; the variances add: 1/k_h - 1/k = h^2 / (3 l^2)
    assert grid_orientation_weight(40.0, 1e-6, 250.0) == pytest.approx(40.0)
    k = grid_orientation_weight(40.0, 125.0, 250.0)
    assert 1 / k - 1 / 40.0 == pytest.approx(125.0 ** 2 / (3 * 250.0 ** 2))
    ks = [grid_orientation_weight(40.0, h, 250.0) for h in (200.0, 100.0, 50.0, 25.0)]
    assert ks == sorted(ks)  # finer grids trust the IMU more
    lengths = torch.tensor([250.0, 500.0])
    kt = grid_orientation_weight(40.0, 125.0, lengths)
    assert kt[0].item() == pytest.approx(k) and kt[1] > kt[0]  # long limbs: less quantised
