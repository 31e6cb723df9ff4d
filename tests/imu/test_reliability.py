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


def _measured(dirs, vision, **kw):
    """The config with ``theta_v`` as documented: the pooled ``noise_quantile`` of the
    disagreement of noise-free IMUs (the true ``dirs``) with this vision."""
    q = ReliabilityConfig().noise_quantile
    theta_v = float(np.nanquantile(vector_angle_deg(dirs, vision), q))
    return ReliabilityConfig(noise_vision_deg=theta_v, **kw)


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
    cfg = _measured(dirs, vision)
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
    cfg = _measured(dirs, vision)
    imu = simulate_imus(bone, dirs, 1 / 30, ImuNoiseConfig(white_noise_deg=3.0), rng).limb_dirs
    flipped = imu.copy()
    flipped[:, :3] *= -1  # three of eight sensors point the wrong way all along
    w, w_bad = (reliability_weights(x, vision, cfg) for x in (imu, flipped))
    assert np.median(w_bad[:, :3]) < 0.02
    # Not dragged down (the noise weight is steep here: the pooled sample moves it a bit).
    assert np.median(w_bad[:, 3:]) > np.median(w[:, 3:]) - 0.05
    np.testing.assert_allclose(np.median(w_bad[:, 3:]), np.median(w[:, 3:]), atol=0.15)


# --------------------------------------------------------------------------- IMU fault vs
# vision failure (module docstring: steadiness threshold, frozen-sensor gate)

PREVIOUS = ReliabilityConfig(spread_gain=0.0, stuck_speed_deg=None, noise_quantile=0.5,
                             noise_vision_deg=5.6, noise_scale_deg=3.0,
                             noise_threshold_deg=13.0, noise_softness_deg=1.5,
                             noise_sample_max_deg=None)


def _bursts(N, L, rng, length=12, share=0.35):
    """``(N, L)`` bool: runs of ``length`` frames covering about ``share`` of each limb."""
    bad = np.zeros((N, L), dtype=bool)
    for li in range(L):
        while bad[:, li].mean() < share:
            s = int(rng.integers(0, N - length))
            bad[s:s + length, li] = True
    return bad


def _tilted(dirs, angle_deg, rng, jitter_deg=0.0):
    """Each direction of ``(..., 3)`` turned by ``angle_deg`` about a fixed axis normal to
    it, plus ``jitter_deg`` per-frame noise."""
    axis = np.cross(dirs, np.array([0.3, 0.5, 0.8]))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    rot = quat_wxyz_to_matrix(rotvec_to_quat_wxyz(axis * np.radians(angle_deg)))
    out = np.einsum("...ij,...j->...i", rot, dirs)
    out = out + rng.normal(0, np.radians(jitter_deg), out.shape)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _detector(cfg):
    """The failure detector alone: ``cfg`` without the long-window noise factors."""
    return dataclasses.replace(cfg, noise_scale_deg=None, noise_threshold_deg=None)


@pytest.mark.parametrize("failure", ["random", "biased"])
def test_healthy_imu_keeps_its_weight_through_vision_failures(failure):
    bone, dirs, rng = _motion(F=240, L=6, seed=11)
    imu = simulate_imus(bone, dirs, 1 / 30, ImuNoiseConfig(white_noise_deg=3.0), rng).limb_dirs
    clean = _vision(dirs, rng, noise=0.05, outliers=0.0)
    vision = clean.copy()
    bad = _bursts(*dirs.shape[:2], rng)
    if failure == "random":  # a detector confusing the joint with anything, frame by frame
        wrong = rng.normal(size=(bad.sum(), 3))
    else:  # a detector placing the limb 45 deg off for a while, with its jitter
        wrong = _tilted(dirs[bad], 45.0, rng, jitter_deg=8.0)
    vision[bad] = wrong / np.linalg.norm(wrong, axis=-1, keepdims=True)
    cfg = _measured(dirs, clean)
    w = reliability_weights(imu, vision, _detector(cfg))
    assert np.mean(w > 0.9) > 0.97 and np.median(w) > 0.98
    # With the noise factors: vision's failures cost the IMU (almost) nothing.
    w, w_clean = (reliability_weights(imu, v, cfg) for v in (vision, clean))
    assert np.mean(w > w_clean - 0.1) > 0.9
    # The previous 30-deg, 9-frame detector blamed the IMU for vision's failures.
    assert np.mean(reliability_weights(imu, vision, _detector(PREVIOUS)) < 0.5) > 0.15


@pytest.mark.parametrize("mode", ["stuck", "flipped", "mounted 90"])
def test_faulty_sensor_dropped_within_frames(mode):
    """With a good vision (5 deg noise, 10 % gross outliers): a stuck sensor is ~0 within
    N = 2 frames of the limb being 25 deg away from the frozen reading; a flipped or 90-deg
    mis-mounted one within N = 3 frames of the onset (the 9-frame median's transition
    frames are not yet steady)."""
    bone, dirs, rng = _motion(F=240, L=4, seed=3)
    imu = simulate_imus(bone, dirs, 1 / 30, ImuNoiseConfig(white_noise_deg=3.0), rng).limb_dirs
    vision = _vision(dirs, rng)
    s, li = 80, 2
    bad = imu.copy()
    if mode == "stuck":
        bad[s:, li] = imu[s, li]
        away = vector_angle_deg(bad[:, li], dirs[:, li]) > 25
        # Frames whose whole 9-frame window (and 2 frames before) is 25 deg away.
        ok = np.array([away[max(t - 6, 0):t + 5].all() for t in range(len(away))])
        check = ok & (np.arange(len(away)) >= s)
    else:
        angle = 180.0 if mode == "flipped" else 90.0
        bad[s:, li] = _tilted(imu[s:, li], angle, rng)
        check = np.arange(len(imu)) >= s + 3
    assert check.sum() > 40
    cfg = _measured(dirs, vision)
    for c in (cfg, _detector(cfg)):
        w = reliability_weights(bad, vision, c)
        assert w[check, li].max() < 0.05
    healthy = np.delete(w, li, axis=1)  # the detector alone
    assert np.median(healthy) > 0.95 and np.median(w[: s - 6, li]) > 0.95


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_dtypes_and_missing_readings(dtype):
    bone, dirs, rng = _motion(F=120, L=4, seed=5)
    imu = simulate_imus(bone, dirs, 1 / 30, ImuNoiseConfig(white_noise_deg=3.0), rng).limb_dirs
    vision = _vision(dirs, rng)
    cfg = _measured(dirs, vision)
    ref = reliability_weights(imu, vision, cfg)
    w = reliability_weights(imu.astype(dtype), vision.astype(dtype), cfg)
    assert w.dtype == np.float64
    np.testing.assert_allclose(w, ref, atol=1e-3 if dtype == np.float32 else 0)
    holes_imu, holes_vis = rng.random(imu.shape[:2]) < 0.15, rng.random(imu.shape[:2]) < 0.15
    imu_n, vis_n = imu.astype(dtype), vision.astype(dtype)
    imu_n[holes_imu] = np.nan
    vis_n[holes_vis] = np.nan
    w = reliability_weights(imu_n, vis_n, cfg)
    assert np.isfinite(w).all() and np.all((w >= 0) & (w <= 1)) and np.all(w[holes_imu] == 0)
    # Holes are no failure (the noise factors' pooled quantile moves with the sample).
    w = reliability_weights(imu_n, vis_n, _detector(cfg))
    assert np.all(w[holes_imu] == 0) and np.median(w[~holes_imu]) > 0.98
    # A frozen reading needs consecutive equal readings: holes never make one.
    from imupose.imu.reliability import frozen_sensor
    assert not frozen_sensor(imu_n).any()


def _angle(a, b):
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def _spread_naive(x, seg, W):
    N, L = x.shape
    out = np.zeros((N, L))
    for t in range(N):
        same = np.flatnonzero(seg == seg[t])
        for li in range(L):
            def dev(lo, hi, one_sided, t=t, li=li, same=same):
                idx = [u for u in range(lo, hi + 1) if u in same and np.isfinite(x[u, li])]
                if one_sided and len(idx) < (W + 1) // 2 or not idx or not np.isfinite(x[t, li]):
                    return np.nan
                return np.median(np.abs(x[idx, li] - x[t, li]))
            sides = [dev(t - W + 1, t, True), dev(t, t + W - 1, True)]
            sides = [d for d in sides if np.isfinite(d)]
            h = (W - 1) // 2
            val = min(sides) if sides else dev(t - h, t + W - 1 - h, False)
            out[t, li] = 1.4826 * (val if np.isfinite(val) else 0.0)
    return out


def _step_naive(d, seg):
    N, L = d.shape[:2]
    out = np.full((N, L), np.nan)
    for t in range(N):
        u = t - 1 if t > 0 and seg[t - 1] == seg[t] else t + 1
        if u >= N or seg[u] != seg[t]:
            continue
        for li in range(L):
            c = np.dot(d[t, li], d[u, li]) / (np.linalg.norm(d[t, li]) * np.linalg.norm(d[u, li]))
            out[t, li] = np.degrees(np.arccos(np.clip(c, -1, 1)))
    return out


def test_spread_and_step_match_naive_loops():
    from imupose.imu.reliability import (
        disagreement_spread_deg,
        soft_threshold,
        soft_threshold_at,
        step_deg,
    )
    rng = np.random.default_rng(2)
    d = rng.normal(size=(30, 3, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d[7, 1] = np.nan
    seg = np.r_[[0] * 10, [1] * 1, [2] * 19]
    np.testing.assert_allclose(step_deg(d, seg), _step_naive(d, seg), atol=1e-6)
    x = rng.uniform(0, 90, (60, 2))
    x[5, 0] = x[40:44, 1] = np.nan
    seg = np.r_[[0] * 25, [1] * 35]
    cfg = ReliabilityConfig(spread_window=9)
    np.testing.assert_allclose(disagreement_spread_deg(x, cfg, seg), _spread_naive(x, seg, 9),
                               atol=1e-9)
    y = rng.uniform(0, 90, 50)
    np.testing.assert_allclose(soft_threshold_at(y, np.full(50, 30.0), 4.0),
                               soft_threshold(y, 30.0, 4.0))
    with pytest.raises(ShapeError):
        step_deg(d, seg[:-1])
    with pytest.raises(ImuposeError):
        ReliabilityConfig(spread_gain=-1.0)


def test_nanquantile_matches_numpy():
    from imupose.imu.reliability import _nanquantile_last
    x = np.random.default_rng(6).uniform(0, 90, (40, 7))
    x[x < 20] = np.nan
    x[3] = np.nan
    for q in (0.25, 0.5, 0.9):
        with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
            ref = np.nanquantile(x, q, axis=-1)
        np.testing.assert_allclose(_nanquantile_last(x, q), ref, atol=1e-12)


def test_spread_chunks_equal_one_block():
    from imupose.imu.reliability import _side_deviation
    x = np.random.default_rng(4).uniform(0, 90, (500, 3))
    x[100:103, 1] = np.nan
    np.testing.assert_array_equal(_side_deviation(x, 41, chunk=64),
                                  _side_deviation(x, 41, chunk=10_000))
