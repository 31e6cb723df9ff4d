"""Reliability weights: good vs failed sensors, and their effect on ORPSM and ORN fusion."""

import dataclasses

import numpy as np
import pytest
import torch

from imupose.errors import ImuposeError, ShapeError
from imupose.fusion import OrientationFusion
from imupose.imu.calibration_from_video import vector_angle_deg
from imupose.imu.directions import LimbDirections
from imupose.imu.quaternion import quat_wxyz_to_matrix, rotvec_to_quat_wxyz
from imupose.imu.reliability import (
    ReliabilityConfig,
    filter_angles,
    noise_weight,
    reliability_weights,
    segments_from_frame_ids,
)
from imupose.imu.simulate import ImuNoiseConfig, simulate_imus
from imupose.pipelines.estimate import estimate
from imupose.psm import PSMConfig, psm_poses
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import ring_rig
from imupose.synthetic.toy import clean_bundle, toy_poses

DOWN = np.array([0.0, 0.0, -1.0])


def _motion(F=200, L=4, seed=0):
    rng = np.random.default_rng(seed)
    bone = quat_wxyz_to_matrix(rotvec_to_quat_wxyz(np.cumsum(rng.normal(0, 0.08, (F, L, 3)),
                                                             0)))
    return bone, bone @ DOWN, rng


def _vision(dirs, rng, noise=0.08, outliers=0.1):
    """Vision directions: ~5 deg noise and a fraction of gross failures."""
    v = dirs + rng.normal(0, noise, dirs.shape)
    bad = rng.random(dirs.shape[:2]) < outliers
    v[bad] = rng.normal(size=(bad.sum(), 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_good_sensor_near_one_failed_sensors_near_zero():
    bone, dirs, rng = _motion()
    good = simulate_imus(bone, dirs, 1 / 30, ImuNoiseConfig(white_noise_deg=3.0), rng)
    # The failure detector alone (the long-window noise factors are tested below).
    detector = ReliabilityConfig(noise_scale_deg=None)
    w_good = reliability_weights(good.limb_dirs, _vision(dirs, rng), detector)
    assert np.median(w_good) > 0.98 and np.mean(w_good > 0.9) > 0.95
    for mode in ("flipped", "stuck"):
        bad = simulate_imus(bone, dirs, 1 / 30, ImuNoiseConfig(
            white_noise_deg=3.0, failure_prob=1.0, failure_modes=(mode,)), rng)
        angle = vector_angle_deg(bad.limb_dirs, dirs)
        # Frames well into the failure where the sensor is really off (a stuck sensor agrees
        # with the limb until the limb moves away).
        off = bad.failed & (angle > 60)
        off[:-5] &= off[5:]
        off[5:] &= off[:-5]
        assert off.sum() > 50
        w = reliability_weights(bad.limb_dirs, _vision(dirs, rng), detector)
        assert np.median(w[off]) < 0.02
        assert np.median(w[~bad.failed]) > 0.95


def test_filter_respects_segments_and_missing():
    angles = np.zeros((20, 1))
    angles[10:] = 90.0  # second clip: disagreement
    angles[3] = np.nan
    f = filter_angles(angles, ReliabilityConfig(window=9), segments=np.r_[[0] * 10, [1] * 10])
    assert np.all(f[:10] == 0) and np.all(f[10:] == 90)
    ema = filter_angles(angles, ReliabilityConfig(filter="ema"), segments=np.r_[[0] * 10,
                                                                                [1] * 10])
    assert np.all(ema[:10] == 0) and np.all(ema[10:] == 90)
    seg = segments_from_frame_ids(np.r_[np.arange(0, 40, 4), 100000 + np.arange(0, 40, 4)], 20)
    np.testing.assert_array_equal(seg, np.r_[[0] * 10, [1] * 10])


def test_missing_reading_and_missing_vision():
    _, dirs, rng = _motion(F=30, L=2)
    imu = dirs.copy()
    imu[5, 0] = np.nan
    vision = dirs.copy()
    vision[:, 1] = np.nan
    w = reliability_weights(imu, vision, ReliabilityConfig(no_vision_weight=0.7))
    assert w[5, 0] == 0 and np.all(w[:, 1] == 0.7) and np.allclose(np.delete(w[:, 0], 5), 1)
    with pytest.raises(ShapeError):
        reliability_weights(imu, vision[:, :1])
    with pytest.raises(ImuposeError):
        ReliabilityConfig(filter="mean")


@pytest.fixture(scope="module")
def scene():
    poses = toy_poses(TOTALCAPTURE16, 2, seed=3)
    return clean_bundle(TOTALCAPTURE16, poses, ring_rig(4))


def _args(b):
    return b.heatmaps, b.rig, b.heatmap_from_image, b.skeleton, b.limb_lengths_mm


def test_orpsm_weight_zero_drops_the_limb_and_ones_change_nothing(scene):
    cfg = PSMConfig(orientation_weight=30.0, max_levels=3)
    limbs = scene.imu_limb_indices
    dirs = scene.limb_dirs.copy()
    dirs[:, 1] = -dirs[:, 1]  # a flipped sensor on limb 1: ORPSM pulls that limb away
    imu = LimbDirections(dirs, limbs)
    raw = psm_poses(*_args(scene), imu, cfg)
    ones = psm_poses(*_args(scene), imu.with_weights(np.ones((2, len(limbs)))), cfg)
    np.testing.assert_array_equal(ones, raw)
    w = np.ones((2, len(limbs)))
    w[:, 1] = 0.0
    weighted = psm_poses(*_args(scene), imu.with_weights(w), cfg)
    dropped = dirs.copy()
    dropped[:, 1] = np.nan
    np.testing.assert_array_equal(weighted, psm_poses(*_args(scene),
                                                         LimbDirections(dropped, limbs), cfg))
    zero = psm_poses(*_args(scene), imu.with_weights(np.zeros_like(w)), cfg)
    psm = psm_poses(*_args(scene), None, dataclasses.replace(cfg, use_orientation=False))
    np.testing.assert_array_equal(zero, psm)
    assert not np.array_equal(raw, weighted)
    with pytest.raises(ShapeError):
        imu.with_weights(2 * w)


def test_estimate_reliability_option(scene):
    dirs = scene.limb_dirs.copy()
    dirs[:, 1] = -dirs[:, 1]
    bad = dataclasses.replace(scene, limb_dirs=dirs)
    opts = dict(orientation_weight=30.0, max_levels=3)
    raw = estimate(bad, "orpsm", reliability=False, **opts)["poses_3d"]
    rel = estimate(bad, "orpsm", reliability=True, **opts)["poses_3d"]
    default = estimate(bad, "orpsm", **opts)  # the library default: the paper's ORPSM
    np.testing.assert_array_equal(default["poses_3d"], raw)
    weighted = estimate(bad, "orpsm", reliability=True, **opts)
    assert weighted["limb_weights"][:, 1].max() < 0.5  # the flipped sensor is dropped
    psm = estimate(bad, "psm", **opts)["poses_3d"]
    err = {k: np.linalg.norm(v - scene.joints_3d, axis=-1).mean()
           for k, v in dict(raw=raw, rel=rel, psm=psm).items()}
    assert err["rel"] <= err["psm"] + 1.0 < err["raw"]


def test_fusion_limb_weights():
    poses = toy_poses(TOTALCAPTURE16, 2, seed=5)
    b = clean_bundle(TOTALCAPTURE16, poses, ring_rig(3), heatmap_size=(24, 24))
    limbs = b.imu_limb_indices
    lengths = np.linalg.norm(poses[:, limbs[:, 1]] - poses[:, limbs[:, 0]], axis=-1)
    layer = OrientationFusion(imu_limbs=limbs)
    hm = torch.from_numpy(np.random.default_rng(0).random(b.heatmaps.shape))

    def run(dirs, w=None):
        return layer(hm, b.K, b.dist, b.R, b.t, b.heatmap_from_image, dirs, lengths,
                     limb_weights=w)

    plain = run(b.limb_dirs)
    torch.testing.assert_close(run(b.limb_dirs, np.ones((2, len(limbs)))), plain)
    torch.testing.assert_close(run(b.limb_dirs, np.zeros((2, len(limbs)))), hm)
    w = np.ones((2, len(limbs)))
    w[:, 2] = 0.0
    dropped = b.limb_dirs.copy()
    dropped[:, 2] = np.nan
    torch.testing.assert_close(run(b.limb_dirs, w), run(dropped))
    # Half weight on the only limb feeding a joint: half way between input and full fusion.
    half = np.ones((2, len(limbs)))
    half[:, 0] = 0.5
    j = int(limbs[0, 0])  # rhip, fed only by rhip -> rknee
    assert np.sum(limbs == j) == 1
    torch.testing.assert_close(run(b.limb_dirs, half)[:, :, j],
                               0.5 * (hm[:, :, j] + plain[:, :, j]))
    with pytest.raises(ShapeError):
        run(b.limb_dirs, np.ones((2, 1)))


def test_noise_gate_lowers_a_noisy_sensor():
    bone, dirs, rng = _motion(F=120)
    vision = _vision(dirs, rng, noise=0.06, outliers=0.05)
    # theta_v as documented: the median disagreement of a noise-free IMU with this vision.
    cfg = ReliabilityConfig(noise_vision_deg=float(np.nanmedian(vector_angle_deg(dirs, vision))))
    w = {}
    for deg in (0.0, 3.0, 25.0):
        imu = simulate_imus(bone, dirs, 1 / 30, ImuNoiseConfig(white_noise_deg=deg), rng)
        w[deg] = reliability_weights(imu.limb_dirs, vision, cfg)
        off = reliability_weights(imu.limb_dirs, vision, dataclasses.replace(
            cfg, noise_threshold_deg=None, noise_scale_deg=None))
        assert np.median(off) > 0.9  # not a failure: the failure detector alone keeps it
    assert np.median(w[0.0]) > 0.9
    assert np.median(w[0.0]) > np.median(w[3.0]) > 0.5 > 0.02 > np.median(w[25.0])


def test_noise_weight_formula():
    x = np.array([0.0, 4.0, 5.0, np.sqrt(25.0 + 9.0), 30.0])
    w = noise_weight(x, 5.0, 3.0)
    np.testing.assert_allclose(w[:4], [1.0, 1.0, 1.0, 0.5])
    np.testing.assert_allclose(w[4], 9.0 / (9.0 + 900.0 - 25.0))
    with pytest.raises(ImuposeError):
        ReliabilityConfig(noise_scale_deg=0.0)


def test_suit_noise_pool_ignores_a_failed_sensor():
    bone, dirs, rng = _motion(F=120, L=8)
    vision = _vision(dirs, rng, noise=0.06, outliers=0.05)
    cfg = ReliabilityConfig(noise_vision_deg=float(np.nanmedian(vector_angle_deg(dirs, vision))))
    imu = simulate_imus(bone, dirs, 1 / 30, ImuNoiseConfig(white_noise_deg=3.0), rng).limb_dirs
    flipped = imu.copy()
    flipped[:, :3] *= -1  # three of eight sensors point the wrong way all along
    w, w_bad = (reliability_weights(x, vision, cfg) for x in (imu, flipped))
    assert np.median(w_bad[:, :3]) < 0.02
    np.testing.assert_allclose(np.median(w_bad[:, 3:]), np.median(w[:, 3:]), atol=0.1)
