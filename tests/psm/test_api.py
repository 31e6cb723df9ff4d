"""End-to-end (OR)PSM on clean scenes: accuracy, IMU handling, batching, limb lengths."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from imupose.errors import ImuposeError, InputFileError
from imupose.geometry.camera import project_points
from imupose.heatmaps import gaussian_heatmaps
from imupose.imu.directions import LimbDirections
from imupose.pipelines.psm import estimate_psm
from imupose.psm import (
    PSMConfig,
    estimate_limb_lengths,
    load_limb_lengths,
    psm_poses,
    save_limb_lengths,
)
from imupose.skeleton import TOTALCAPTURE16


def mpjpe(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=-1).mean())


def _args(b):
    return b.heatmaps, b.rig, b.heatmap_from_image, b.skeleton, b.limb_lengths_mm


@pytest.mark.parametrize("use_orientation", [False, True])
def test_recursive_refinement_reaches_mm_accuracy(scene, use_orientation):
    first = estimate_psm(scene, use_orientation, PSMConfig(recursive=False))
    refined = estimate_psm(scene, use_orientation)
    assert mpjpe(first, scene.joints_3d) > 30.0  # 125 mm bins alone are coarse
    assert mpjpe(refined, scene.joints_3d) < 5.0  # measured ~2 mm


def test_ground_truth_is_not_used(scene):
    blind = dataclasses.replace(scene, joints_3d=None, joints_2d=None, visibility=None)
    np.testing.assert_array_equal(estimate_psm(blind, True), estimate_psm(scene, True))


def test_all_imu_missing_equals_psm(scene):
    cfg = PSMConfig(use_orientation=True)
    nan_dirs = np.full_like(scene.limb_dirs, np.nan)
    orpsm = psm_poses(*_args(scene), LimbDirections(nan_dirs, scene.imu_limb_indices), cfg)
    psm = psm_poses(*_args(scene), None, dataclasses.replace(cfg, use_orientation=False))
    np.testing.assert_array_equal(orpsm, psm)


def test_one_missing_reading_drops_only_its_term(scene):
    cfg = PSMConfig(orientation_weight=30.0)
    limbs = scene.imu_limb_indices
    dirs = scene.limb_dirs.copy()
    dirs[:, 2] = np.nan
    with_nan = psm_poses(*_args(scene), LimbDirections(dirs, limbs), cfg)
    keep = [i for i in range(len(limbs)) if i != 2]
    without = psm_poses(*_args(scene), LimbDirections(scene.limb_dirs[:, keep], limbs[keep]), cfg)
    np.testing.assert_array_equal(with_nan, without)


def test_batched_equals_per_frame(scene):
    cfg = PSMConfig(batch_size=3)
    imu = LimbDirections(scene.limb_dirs, scene.imu_limb_indices)
    many = psm_poses(*_args(scene), imu, cfg)
    one = psm_poses(*_args(scene), imu,
                    dataclasses.replace(cfg, batch_size=1))
    np.testing.assert_allclose(many, one, atol=1e-6)


def test_orientation_resolves_a_two_view_failure(scene):
    # lknee detected 200 mm sideways (peak 1.0) in two views, faintly right (0.8) in two.
    sk = scene.skeleton
    j = sk.index("lknee")
    wrong = scene.joints_3d[:, j] + np.array([0.0, 200.0, 0.0])
    px = project_points(wrong[:, None, None], scene.K[None], scene.dist[None], scene.R[None],
                        scene.t[None], scene.heatmap_from_image)  # (N, V, 1, 2)
    hm = scene.heatmaps.copy()
    hm[:, :2, j] = gaussian_heatmaps(px[:, :2], (64, 64), 2.0)[:, :, 0]
    hm[:, 2:, j] *= 0.8
    bad = dataclasses.replace(scene, heatmaps=hm.astype(np.float32))
    err = {o: np.linalg.norm(estimate_psm(bad, o)[:, j] - scene.joints_3d[:, j], axis=-1)
           for o in (False, True)}
    # PSM follows the stronger, wrong peak where the views tell the two apart.
    assert err[False].max() > 150.0
    # The mean-over-views unary still peaks where the wrong rays of two views cross the
    # right rays of the others, a few cm off: ORPSM removes the gross error, not that.
    assert err[True].max() < 40.0


def test_limb_lengths_estimated_when_absent(scene):
    blind = dataclasses.replace(scene, limb_lengths_mm=None)
    assert mpjpe(estimate_psm(blind, False), scene.joints_3d) < 5.0


def test_estimate_limb_lengths_is_robust():
    rng = np.random.default_rng(0)
    sk = TOTALCAPTURE16
    poses = rng.normal(size=(1, sk.num_joints, 3)) * 300 + np.zeros((21, 1, 1))
    truth = np.linalg.norm(poses[0, [c for _, c in sk.limbs]]
                           - poses[0, [p for p, _ in sk.limbs]], axis=-1)
    poses[:5] += rng.normal(size=(5, sk.num_joints, 3)) * 500  # a few wild frames
    poses[6, 3] = np.nan
    np.testing.assert_allclose(estimate_limb_lengths(poses, sk), truth, rtol=1e-9)
    with pytest.raises(ImuposeError, match="rankle"):
        estimate_limb_lengths(np.where(np.arange(16)[None, :, None] == 3, np.nan, poses), sk)


def test_limb_length_file_round_trip_and_errors(tmp_path):
    sk = TOTALCAPTURE16
    lengths = np.arange(1, sk.num_joints) * 10.0
    path = tmp_path / "limbs.json"
    save_limb_lengths(path, sk, lengths)
    np.testing.assert_array_equal(load_limb_lengths(path, sk), lengths)
    data = json.loads(path.read_text())
    cases = {
        "missing": lambda d: d["limb_lengths_mm"].pop("rknee"),
        "negative": lambda d: d["limb_lengths_mm"].update(rknee=-3.0),
        "string": lambda d: d["limb_lengths_mm"].update(rknee="450"),
        "extra": lambda d: d["limb_lengths_mm"].update(tail=3.0),
        "skeleton": lambda d: d.update(skeleton="h36m17"),
    }
    for name, edit in cases.items():
        d = json.loads(json.dumps(data))
        edit(d)
        bad = tmp_path / f"{name}.json"
        bad.write_text(json.dumps(d))
        with pytest.raises(InputFileError, match=str(bad)):
            load_limb_lengths(bad, sk)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(InputFileError, match="valid JSON"):
        load_limb_lengths(tmp_path / "junk.json", sk)
    with pytest.raises(InputFileError, match="existing"):
        load_limb_lengths(tmp_path / "nope.json", sk)


def test_config_validation():
    with pytest.raises(ImuposeError, match="num_bins"):
        PSMConfig(num_bins=1)
    with pytest.raises(ImuposeError, match="orientation_mode"):
        PSMConfig(orientation_mode="dot")
