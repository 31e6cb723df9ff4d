"""Hostile and broken inputs to 3D estimation: NaN with a reason, never an invented pose;
limits checked before any allocation (issue 17, part b; the before/after table comes from
``benchmarks/hostile_estimates.py``)."""

import dataclasses
import time
import zipfile

import numpy as np
import pytest
import torch

from imupose.dropped import (
    BEHIND_CAMERA,
    NO_POSITION,
    NO_SIGNAL,
    RAY_ANGLE,
    describe_drops,
)
from imupose.errors import ImuposeError, InputFileError
from imupose.formats.bundle import check_declared_sizes, load_bundle, save_bundle
from imupose.fusion import FusionConfig, OrientationFusion
from imupose.geometry.camera import Camera, apply_affine
from imupose.geometry.triangulate import triangulate, triangulate_ransac
from imupose.heatmaps import gaussian_heatmaps
from imupose.pipelines import bundle_reliability
from imupose.pipelines.estimate import estimate
from imupose.psm.api import PSMConfig, _normalised
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.camera_rigs import h36m_cameras
from imupose.synthetic.toy import clean_bundle, toy_poses

FAST = dict(max_levels=2)  # PSM options: fewer refinement levels, same code paths


@pytest.fixture(scope="module")
def scene():
    poses = toy_poses(SK, 3, seed=3)
    return poses, clean_bundle(SK, poses, h36m_cameras("S9"), (48, 48), 2.0)


def _err(poses, truth):
    return np.linalg.norm(poses - truth, axis=-1)


def _with(bundle, **changes):
    return dataclasses.replace(bundle, **changes)


def _turned(camera: Camera) -> Camera:
    F = np.diag([-1.0, 1.0, -1.0])  # 180 deg about the camera's y axis, same centre
    return Camera(camera.K, camera.dist, F @ camera.R, F @ camera.t, camera.image_size,
                  camera.name)


# --------------------------------------------------------------------------- no signal


@pytest.mark.parametrize("method", ["triangulate", "psm", "orpsm"])
def test_frame_without_signal_is_nan_with_reason(scene, method):
    poses, bundle = scene
    hm = bundle.heatmaps.copy()
    hm[1] = 0.0
    out = estimate(_with(bundle, heatmaps=hm), method, **({} if method == "triangulate"
                                                          else FAST))
    assert np.isnan(out["poses_3d"][1]).all()  # no made-up pose (was 1.5-1.9 m off)
    assert (out["drop_reason"][1] == NO_SIGNAL).all()
    others = out["poses_3d"][[0, 2]]
    assert np.isfinite(others).all() and _err(others, poses[[0, 2]]).mean() < 40.0
    assert (out["drop_reason"][[0, 2]] == 0).all()


def test_psm_joint_without_signal_nan_unless_an_imu_places_it(scene):
    poses, bundle = scene
    hm = bundle.heatmaps.copy()
    elbow = SK.index("lelbow")  # the lower-arm IMU ends here
    head = SK.index("head")  # no IMU limb touches it
    hm[:, :, [elbow, head]] = 0.0
    b = _with(bundle, heatmaps=hm)
    psm = estimate(b, "psm", **FAST)
    assert np.isnan(psm["poses_3d"][:, [elbow, head]]).all()
    assert (psm["drop_reason"][:, [elbow, head]] == NO_SIGNAL).all()
    orpsm = estimate(b, "orpsm", reliability=False, max_levels=4)
    assert np.isnan(orpsm["poses_3d"][:, head]).all()
    # placed by the IMU direction, within the limb-length tolerance (150 mm)
    assert _err(orpsm["poses_3d"][:, elbow], poses[:, elbow]).max() < 80.0


def test_psm_frame_without_triangulable_joint_is_not_copied_from_a_neighbour(scene):
    poses, bundle = scene
    hm = bundle.heatmaps.copy()
    hm[2, 1:] = 0.0  # one view left: no joint of frame 2 can be triangulated
    out = estimate(_with(bundle, heatmaps=hm), "psm", **FAST)
    assert np.isnan(out["poses_3d"][2]).all()
    assert (out["drop_reason"][2] == NO_POSITION).all()
    assert np.isfinite(out["poses_3d"][:2]).all()


# --------------------------------------------------------------------------- scale


def test_heatmap_scale_cannot_overflow_psm(scene):
    poses, bundle = scene
    ref = estimate(bundle, "psm", **FAST)["poses_3d"]
    # Frames peaking above 2^20 are divided by their maximum: every such scale gives one
    # answer, 1e38 (near float32's limit, whose sums overflowed: 258-626 mm) included.
    big = estimate(_with(bundle, heatmaps=bundle.heatmaps * np.float32(1e38)), "psm",
                   **FAST)["poses_3d"]
    x8 = estimate(_with(bundle, heatmaps=bundle.heatmaps * np.float32(3e6)), "psm",
                  **FAST)["poses_3d"]
    np.testing.assert_allclose(big, x8, atol=1e-3)
    assert np.abs(big - ref).max() < 5.0 and _err(big, poses).mean() < 40.0


def test_normalisation_leaves_ordinary_heatmaps_bit_for_bit(scene):
    _, bundle = scene
    hm = bundle.heatmaps * np.float32(1.3)  # a network's overshoot: peaks above 1
    out = _normalised(hm)
    assert out.dtype == np.float32 and np.array_equal(out, hm)
    scaled = _normalised(hm * np.float32(3e37))
    assert np.isfinite(scaled).all() and np.allclose(scaled.max(axis=(1, 2, 3, 4)), 1.0)


def test_fusion_is_exactly_homogeneous_and_finite_at_huge_scale(scene):
    _, bundle = scene
    layer = OrientationFusion(FusionConfig(num_depths=12), SK)
    lengths = bundle.limb_lengths_mm[SK.imu_limb_indices[:, 1] - 1]
    args = (bundle.K, bundle.dist, bundle.R, bundle.t, bundle.heatmap_from_image,
            bundle.limb_dirs, lengths)
    h = torch.from_numpy(bundle.heatmaps)
    base = layer(h, *args)
    scale = torch.tensor(2.0 ** 126)  # heatmaps up to 2^126 ~ 8.5e37: sums over views
    big = layer(h * scale, *args)  # of reads overflowed float32 before
    assert torch.isfinite(big).all()
    assert torch.equal(big, base * scale)  # power-of-two rescale: exact


# --------------------------------------------------------------------------- geometry


def test_camera_turned_away_is_excluded_with_reason(scene):
    poses, bundle = scene
    cams = bundle.cameras()
    turned = [_turned(cams[0])] + cams[1:]
    b = bundle.__class__.from_cameras(SK, bundle.heatmaps, turned, bundle.heatmap_from_image,
                                      joints_3d=poses)
    out = estimate(b, "triangulate")
    assert _err(out["poses_3d"], poses).max() < 1.0  # was 390-510 mm
    assert out["views_behind"][:, 0].all() and not out["views_behind"][:, 1:].any()
    assert "view detections excluded" in describe_drops(out["drop_reason"],
                                                        int(out["views_behind"].sum()))
    # Two views, one of them turned: a point is either in front of both or NaN.
    two = b.__class__.from_cameras(SK, bundle.heatmaps[:, :2], turned[:2],
                                   bundle.heatmap_from_image[:, :2])
    out2 = estimate(two, "triangulate")
    X = out2["poses_3d"]
    depth = np.einsum("vij,npj->nvpi", two.R, X)[..., 2] + two.t[None, :, None, 2]
    solved = np.isfinite(X).all(-1)  # (N, J)
    assert (depth.transpose(0, 2, 1)[solved] > 0).all()
    assert (~solved).sum() > 0 and (out2["drop_reason"][~solved] == BEHIND_CAMERA).all()


def test_no_point_behind_a_used_view_with_ransac():
    cams = h36m_cameras("S9")
    X = np.array([[0.0, 0.0, 1000.0], [300.0, -200.0, 1500.0]])  # (P, 3)
    turned = [_turned(cams[0])] + cams[1:]
    K = np.stack([c.K for c in turned])
    dist = np.stack([c.dist for c in turned])
    R = np.stack([c.R for c in turned])
    t = np.stack([c.t for c in turned])
    from imupose.geometry.camera import project_points
    good = np.stack([c.R for c in cams]), np.stack([c.t for c in cams])
    px = project_points(X[None], K, dist, good[0], good[1])  # (V, P, 2) of the real rig
    px[0] = [[500.0, 500.0], [400.0, 600.0]]  # view 0's pixels: anything
    out, reason, behind = triangulate_ransac(px, K, dist, R, t, return_diagnostics=True)
    np.testing.assert_allclose(out, X, atol=1e-6)
    depth = np.einsum("vij,pj->vpi", R, out)[..., 2] + t[:, None, 2]
    _, inliers = triangulate_ransac(px, K, dist, R, t, return_inliers=True)
    assert (depth[inliers] > 0).all() and not inliers[0].any()
    assert (reason == 0).all()


@pytest.mark.parametrize("baseline_mm", [1.0, 10.0, 50.0])
def test_nearly_parallel_rays_give_nan_with_reason(scene, baseline_mm):
    poses, _ = scene
    cam = h36m_cameras("S9")[0]
    near = Camera(cam.K, cam.dist, cam.R, cam.t - np.array([baseline_mm, 0.0, 0.0]),
                  cam.image_size, "near")
    pair = clean_bundle(SK, poses, [cam, near], (48, 48), 2.0)
    rng = np.random.default_rng(0)  # 0.1 heatmap px of detector noise: 2-5 m errors before
    at = apply_affine(pair.joints_2d, pair.heatmap_from_image)
    hm = gaussian_heatmaps(at + rng.normal(0, 0.1, at.shape), (48, 48), 2.0)
    out = estimate(_with(pair, heatmaps=hm.astype(np.float32)), "triangulate")
    assert np.isnan(out["poses_3d"]).all()
    assert (out["drop_reason"] == RAY_ANGLE).all()
    old = estimate(_with(pair, heatmaps=hm.astype(np.float32)), "triangulate",
                   min_ray_angle_deg=0.0)  # the condition off: the old, wild answers
    assert np.nanmax(_err(old["poses_3d"], poses)) > 200.0


def test_ray_angle_condition_keeps_wide_pairs():
    cams = h36m_cameras("S9")
    X = np.array([[0.0, 0.0, 1000.0]])
    from imupose.geometry.camera import project_points
    K, dist, R, t = (np.stack([getattr(c, k) for c in cams[:2]]) for k in ("K", "dist", "R",
                                                                          "t"))
    px = project_points(X[None], K, dist, R, t)
    out, reason, _ = triangulate(px, K, dist, R, t, return_diagnostics=True)
    np.testing.assert_allclose(out, X, atol=1e-6)
    out, reason, _ = triangulate(px, K, dist, R, t, min_ray_angle_deg=179.0,
                                 return_diagnostics=True)
    assert np.isnan(out).all() and reason[0] == RAY_ANGLE


# --------------------------------------------------------------------------- reliability


def test_flipped_imu_cannot_ruin_orpsm_by_default(scene, tmp_path, capsys):
    from imupose.cli import main

    poses, bundle = scene
    dirs = bundle.limb_dirs.copy()
    dirs[:, 0] = -dirs[:, 0]
    path = tmp_path / "flipped.npz"
    save_bundle(path, _with(bundle, limb_dirs=dirs))
    errors = {}
    for flag in ([], ["--no-reliability"]):
        out = tmp_path / f"out{len(flag)}.npz"
        assert main(["estimate", str(path), "--method", "orpsm", "-O", "max_levels=2",
                     "-o", str(out), "--no-progress", *flag]) == 0
        with np.load(out) as f:
            errors[bool(flag)] = _err(f["poses_3d"], poses).mean()
            assert ("limb_weights" in f.files) != bool(flag)
    line = capsys.readouterr().out
    assert "IMU reliability weighting on" in line
    psm = estimate(_with(bundle, limb_dirs=dirs), "psm", max_levels=2)["poses_3d"]
    # the flipped sensor is dropped: as good as ORPSM with it unflipped (the 2-level solve
    # is quantisation-bound: PSM 23.0, paper ORPSM 25.4, shipped ORPSM 29.0 mm with or
    # without the flip; at full depth 3.1 / 2.1 / 2.7)
    clean = estimate(bundle, "orpsm", max_levels=2,
                     limb_weights=bundle_reliability(bundle, "psm"))["poses_3d"]
    assert errors[False] < _err(clean, poses).mean() + 1.0
    assert errors[False] < _err(psm, poses).mean() + 10.0
    assert errors[True] > 100.0  # without reliability it pulls the pose (161-463 mm)


# --------------------------------------------------------------------------- limits


def test_grid_too_large_is_refused_before_allocation(scene):
    _, bundle = scene
    start = time.perf_counter()
    with pytest.raises(ImuposeError, match=r"num_bins = 1000 .*max_grid_cells"):
        estimate(bundle, "psm", num_bins=1000)
    with pytest.raises(ImuposeError, match=r"local_bins = 400 .*max_grid_cells"):
        estimate(bundle, "psm", local_bins=400)
    assert time.perf_counter() - start < 10.0
    # The limit is an option: raised, the same grid is accepted (checked, not run).
    from imupose.psm.api import check_limits, per_joint_lengths
    lengths = per_joint_lengths(SK, bundle.limb_lengths_mm)
    check_limits(PSMConfig(num_bins=200, max_grid_cells=3 * 200 ** 3,
                           max_stencil_offsets=10 ** 7), SK, lengths, 3)
    with pytest.raises(ImuposeError, match="max_grid_cells"):
        check_limits(PSMConfig(num_bins=200, max_stencil_offsets=10 ** 7), SK, lengths, 3)


def test_absurd_limb_length_is_refused_before_allocation(scene):
    _, bundle = scene
    lengths = bundle.limb_lengths_mm.copy()
    lengths[0] = 10_000.0  # 10 m: ran > 9 min at 6.1 GB before
    start = time.perf_counter()
    with pytest.raises(ImuposeError, match=r"limb_lengths_mm\['rhip'\].*grid_size_mm"):
        estimate(_with(bundle, limb_lengths_mm=lengths), "psm")
    assert time.perf_counter() - start < 10.0
    with pytest.raises(ImuposeError, match="max_stencil_offsets"):
        estimate(bundle, "psm", epsilon_mm=5000.0, grid_size_mm=8000.0, num_bins=64,
                 batch_size=1)


def _lying_copy(source, target, shape):
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == "heatmaps.npy":
                start = 10 + int.from_bytes(data[8:10], "little")
                text = f"{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}"
                text = text.encode().ljust(-(-(len(text) + 11) // 64) * 64 - 11) + b"\n"
                data = (b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text
                        + data[start:])
            dst.writestr(info.filename, data)


def test_npz_header_declaring_23_tib_is_refused_before_reading(scene, tmp_path):
    _, bundle = scene
    path, lie = tmp_path / "b.npz", tmp_path / "lie.npz"
    save_bundle(path, bundle)
    _lying_copy(path, lie, (100000, 4, 16, 1000, 1000))
    with pytest.raises(InputFileError, match=r"heatmaps.*25600000000000 bytes declared"):
        load_bundle(lie)


def test_bundle_read_limit_names_its_variable(scene, tmp_path, monkeypatch):
    _, bundle = scene
    path = tmp_path / "b.npz"
    save_bundle(path, bundle, compress=True)
    total = check_declared_sizes(path, ["heatmaps", "K"])
    assert total == bundle.heatmaps.nbytes + bundle.K.nbytes
    monkeypatch.setenv("IMUPOSE_MAX_BUNDLE_GB", "0.0001")
    with pytest.raises(InputFileError, match="IMUPOSE_MAX_BUNDLE_GB"):
        load_bundle(path)
    monkeypatch.setenv("IMUPOSE_MAX_BUNDLE_GB", "nope")
    with pytest.raises(ImuposeError, match="IMUPOSE_MAX_BUNDLE_GB"):
        load_bundle(path)
    monkeypatch.delenv("IMUPOSE_MAX_BUNDLE_GB")
    assert load_bundle(path).num_frames == 3


# --------------------------------------------------------------------------- summary


def test_estimate_summary_counts_drops(scene, tmp_path, capsys):
    from imupose.cli import main

    _, bundle = scene
    hm = bundle.heatmaps.copy()
    hm[0] = 0.0
    dirs = bundle.limb_dirs.copy()
    dirs[1, 2] = np.nan
    path = tmp_path / "b.npz"
    save_bundle(path, _with(bundle, heatmaps=hm, limb_dirs=dirs))
    assert main(["estimate", str(path), "-o", str(tmp_path / "o.npz"), "--no-progress"]) == 0
    line = capsys.readouterr().out
    assert f"{SK.num_joints} joints NaN (no signal {SK.num_joints}; 1 whole frames)" in line
    assert main(["estimate", str(path), "--method", "orpsm", "-O", "max_levels=1", "-o",
                 str(tmp_path / "o2.npz"), "--no-progress"]) == 0
    line = capsys.readouterr().out
    assert "1 IMU readings missing" in line and "no signal 16" in line
    with np.load(tmp_path / "o2.npz") as f:
        assert (f["drop_reason"][0] == NO_SIGNAL).all() and (f["drop_reason"][1:] == 0).all()


def test_fusion_depth_count_is_bounded_before_allocation(scene):
    _, bundle = scene
    with pytest.raises(ImuposeError, match=r"num_depths = 1000000000 .*max_num_depths"):
        estimate(bundle, "triangulate", fuse=True, reliability=False,
                 fuse_options={"num_depths": 10 ** 9})
    assert FusionConfig(num_depths=5000, max_num_depths=5000).num_depths == 5000
