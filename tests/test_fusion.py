"""ORN fusion layer: equal to the brute-force reference, differentiable, known scenes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imupose.errors import ImuposeError, ShapeError
from imupose.fusion import FusionConfig, OrientationFusion
from imupose.fusion._naive import orientation_fusion_naive
from imupose.geometry.camera import cameras_to_arrays, crop_affine, root_box
from imupose.heatmaps import gaussian_heatmaps
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.camera_rigs import ring_rig
from imupose.synthetic.toy import clean_bundle, toy_poses

LENS = np.array([-0.21, 0.25, -0.0014, -0.001, -0.003])  # a Human3.6M camera's distortion


def _scene(V, H, W, B=1, seed=0, dist=None, num_limbs=3, jitter_affine=False):
    """Random heatmaps seen by a ring rig around toy poses; true IMU limb geometry."""
    rng = np.random.default_rng(seed)
    rig = cameras_to_arrays(ring_rig(V, dist=dist))
    joints = toy_poses(SK, B, seed=seed)  # (B, J, 3)
    centre, size = root_box(joints[:, None, 0], rig["K"][None], rig["R"][None],
                            rig["t"][None], 2000.0)
    A = crop_affine(centre, size, (W, H))  # (B, V, 2, 3)
    if jitter_affine:  # a general (rotated, sheared) crop affine
        A = A.copy()
        A[..., :2] = A[..., :2] @ (np.eye(2) + 0.1 * rng.standard_normal((B, V, 2, 2)))
    limbs = SK.imu_limb_indices[:num_limbs]
    d = joints[:, limbs[:, 1]] - joints[:, limbs[:, 0]]
    lengths = np.linalg.norm(d, axis=-1)  # (B, L)
    heat = rng.random((B, V, SK.num_joints, H, W))
    return heat, rig, A, d / lengths[..., None], lengths, limbs


def _per_sample(rig, B):
    return [np.broadcast_to(rig[k], (B,) + rig[k].shape) for k in ("K", "dist", "R", "t")]


CASES = [
    dict(V=2, H=4, W=6, mode="cross", sampling="bilinear", dist=LENS),
    dict(V=3, H=5, W=3, mode="cross", sampling="bilinear", dist=None),
    dict(V=3, H=4, W=5, mode="same", sampling="bilinear", dist=LENS),
    dict(V=2, H=3, W=5, mode="cross", sampling="nearest", dist=None, shift=1.0),
    dict(V=4, H=3, W=4, mode="cross", sampling="bilinear", dist=LENS, B=2, jitter=True),
]


BACKENDS = ["torch", "numba"]


def _need(backend):
    """Skip a numba-backend test where numba is not installed (it is an optional extra)."""
    if backend == "numba":
        pytest.importorskip("numba")


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"V{c['V']}-{c['H']}x{c['W']}-{c['mode']}"
                         f"-{c['sampling']}-{'dist' if c['dist'] is not None else 'pinhole'}")
def test_matches_naive_reference(case, backend):
    _need(backend)
    B = case.get("B", 1)
    heat, rig, A, d, lengths, limbs = _scene(
        case["V"], case["H"], case["W"], B=B, dist=case["dist"], seed=case["V"],
        jitter_affine=case.get("jitter", False),
    )
    d[0, 1] = np.nan  # a missing IMU reading
    heat -= case.get("shift", 0.2)  # network heatmaps can be negative: the 0 read by
    # hypotheses outside the heatmap then matters
    cfg = FusionConfig(num_depths=9, mode=case["mode"], sampling=case["sampling"],
                       max_chunk_samples=97,  # tiny chunks exercise the torch chunking
                       backend=backend)
    ref = orientation_fusion_naive(heat, *_per_sample(rig, B), A, d, lengths, limbs, cfg)
    layer = OrientationFusion(cfg, limbs)
    out = layer(torch.from_numpy(heat), rig["K"], rig["dist"], rig["R"], rig["t"], A, d,
                lengths)
    assert out.dtype == torch.float64
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-5, rtol=0)
    assert np.abs(ref - heat).max() > 0.01  # fusion did something


@pytest.mark.parametrize("backend", BACKENDS)
def test_matches_naive_float32_default_depths_and_root_band(backend):
    _need(backend)
    heat, rig, A, d, lengths, limbs = _scene(3, 3, 4, B=2, dist=LENS, seed=3, num_limbs=2)
    root_depth = np.array([[4200.0, np.nan, 3900.0], [4100.0, 4000.0, 4300.0]])
    for cfg in (FusionConfig(backend=backend),
                FusionConfig(num_depths=7, root_band_mm=800.0, backend=backend)):
        ref = orientation_fusion_naive(heat, *_per_sample(rig, 2), A, d, lengths, limbs, cfg,
                                       root_depth=root_depth)
        out = OrientationFusion(cfg)(
            torch.from_numpy(heat).float(), rig["K"], rig["dist"], rig["R"], rig["t"], A, d,
            lengths, imu_limbs=limbs, root_depth=root_depth,
        )
        assert out.dtype == torch.float32
        np.testing.assert_allclose(out.double().numpy(), ref, atol=1e-5, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
def test_gradcheck_float64(backend, sampling):
    _need(backend)
    heat, rig, A, d, lengths, _ = _scene(2, 3, 4, seed=5, dist=LENS, num_limbs=1)
    limbs = np.array([[0, 1]])  # a 2-joint problem keeps gradcheck small
    heat = torch.tensor(heat[:, :, :2], requires_grad=True)
    layer = OrientationFusion(FusionConfig(num_depths=6, sampling=sampling, backend=backend),
                              limbs)

    def f(h):
        return layer(h, rig["K"], rig["dist"], rig["R"], rig["t"], A, d, lengths)

    assert torch.autograd.gradcheck(f, (heat,), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("lens", [True, False], ids=["dist", "pinhole"])
@pytest.mark.parametrize("mode", ["cross", "same"])
@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
def test_numba_backend_equals_torch_backend(lens, mode, sampling):
    """Values and gradients of the two backends on a larger scene with missing IMUs."""
    pytest.importorskip("numba")
    heat, rig, A, d, lengths, limbs = _scene(3, 12, 17, B=2, dist=LENS if lens else None,
                                             seed=11, num_limbs=4)
    d[1, 2] = np.nan
    heat -= 0.3
    g = torch.from_numpy(np.random.default_rng(0).standard_normal(heat.shape))
    res = {}
    for backend in BACKENDS:
        h = torch.tensor(heat, requires_grad=True)
        cfg = FusionConfig(num_depths=40, mode=mode, sampling=sampling, backend=backend)
        out = OrientationFusion(cfg, limbs)(h, rig["K"], rig["dist"], rig["R"], rig["t"], A,
                                            d, lengths)
        (out * g).sum().backward()
        res[backend] = out.detach(), h.grad
    torch.testing.assert_close(res["numba"][0], res["torch"][0], atol=1e-9, rtol=0)
    torch.testing.assert_close(res["numba"][1], res["torch"][1], atol=1e-9, rtol=0)
    assert (res["numba"][1] != 0).any()


def test_numba_kernel_runs_equal_visible_depth_interval():
    """The kernel's in-register visible runs are geometry.visible_depth_interval's."""
    pytest.importorskip("numba")
    from imupose.fusion import _numba_kernel as nk
    from imupose.fusion.geometry import (
        depth_hypotheses,
        grid_affine,
        source_rays,
        target_boxes,
        visible_depth_interval,
    )
    from imupose.fusion.layer import _pixel_affine, _rays_in_view

    heat, rig, A, d, lengths, limbs = _scene(3, 9, 11, B=2, dist=LENS, seed=4, num_limbs=3)
    H, W = heat.shape[-2:]
    Kb, db, Rb, tb = (torch.from_numpy(np.ascontiguousarray(x)) for x in _per_sample(rig, 2))
    Ab = torch.from_numpy(A)
    centre, w = source_rays(Kb, db, Rb, tb, Ab, H, W)
    boxes = target_boxes(Kb, db, Ab, H, W, "bilinear", True)  # (B, V, 4)
    depths = depth_hypotheses(30, 500.0, 8000.0, (2, 3))  # (B, V, K)
    m_pix = _pixel_affine(grid_affine(Kb, Ab, H, W), H, W)
    b_u = torch.tensor([0, 0, 1, 1])
    delta_u = torch.from_numpy(np.random.default_rng(1).normal(0, 300, (4, 3)))
    delta_u[3] = torch.tensor([3000.0, 0.0, 0.0])  # far off: many rays miss the target
    misses = 0
    for i, v in ((0, 1), (2, 0), (1, 1)):
        a, c_b = _rays_in_view(i, v, b_u, delta_u, centre, w, Rb, tb)
        k_lo, count = visible_depth_interval(a, c_b, boxes[:, v], depths[:, i], b_u)
        images = torch.from_numpy(heat[b_u, v, 0])  # (U, H, W)
        U, P = count.shape
        out, runs = np.empty((U, P)), np.empty((U, P, 2), dtype=np.int64)
        nk.max_read_kernel(nk.frame(images.numpy()), b_u.numpy(), a.numpy(),
                           c_b.contiguous().numpy(), depths[b_u, i].contiguous().numpy(),
                           m_pix[b_u, v].contiguous().numpy(), db[b_u, v].numpy(),
                           boxes[b_u, v].contiguous().numpy(), True, False, False, out,
                           np.empty((0, 0, 2)), runs)
        np.testing.assert_array_equal(runs[..., 1], count.numpy())
        seen = count.numpy() > 0
        np.testing.assert_array_equal(runs[..., 0][seen], k_lo.numpy()[seen])
        assert seen.any() and (count < 30).any()
        misses += int((~seen).sum())
    assert misses > 0


def test_backend_selection(monkeypatch):
    from imupose.fusion import layer as layer_mod

    with pytest.raises(ImuposeError, match="backend"):
        FusionConfig(backend="cuda")
    heat, rig, A, d, lengths, limbs = _scene(2, 4, 4, num_limbs=2)
    args = (rig["K"], rig["dist"], rig["R"], rig["t"], A, d, lengths)
    h = torch.from_numpy(heat)
    torch_out = OrientationFusion(FusionConfig(num_depths=5, backend="torch"), limbs)(h, *args)
    # Without numba: "numba" says so, "auto" falls back to torch.
    monkeypatch.setattr(layer_mod, "_import_kernel", lambda: None)
    with pytest.raises(ImuposeError, match="needs numba"):
        OrientationFusion(FusionConfig(num_depths=5, backend="numba"), limbs)(h, *args)
    auto_out = OrientationFusion(FusionConfig(num_depths=5), limbs)(h, *args)
    assert torch.equal(auto_out, torch_out)
    monkeypatch.undo()
    if layer_mod._import_kernel() is not None:  # numba installed: "auto" takes it on CPU
        assert layer_mod._numba_kernel("auto", torch.device("cpu")) is not None
        assert layer_mod._numba_kernel("auto", torch.device("meta")) is None
        assert layer_mod._numba_kernel("auto", torch.device("cpu"), torch.bfloat16) is None
        with pytest.raises(ImuposeError, match="CPU tensors"):
            layer_mod._numba_kernel("numba", torch.device("meta"))


def test_joints_without_valid_limb_unchanged():
    heat, rig, A, d, lengths, limbs = _scene(2, 4, 4, B=2, seed=1, num_limbs=8)
    d[1] = np.nan  # sample 1 has no IMU at all
    d[0, 0] = np.nan  # sample 0: rhip -> rknee missing, rknee still fed by rknee -> rankle
    h = torch.from_numpy(heat)
    out = OrientationFusion(FusionConfig(num_depths=5), SK)(
        h, rig["K"], rig["dist"], rig["R"], rig["t"], A, d, lengths
    )
    others = SK.group("others")
    assert torch.equal(out[:, :, others], h[:, :, others])
    assert torch.equal(out[1], h[1])
    rhip, rknee = SK.index("rhip"), SK.index("rknee")
    assert torch.equal(out[0, :, rhip], h[0, :, rhip])
    assert not torch.equal(out[0, :, rknee], h[0, :, rknee])
    # No reading at all: the input comes back.
    d[:] = np.nan
    same = OrientationFusion(FusionConfig(num_depths=5), SK)(
        h, rig["K"], rig["dist"], rig["R"], rig["t"], A, d, lengths
    )
    assert torch.equal(same, h)


def test_batch_equals_per_sample():
    heat, rig, A, d, lengths, limbs = _scene(3, 4, 6, B=2, seed=7, dist=LENS)
    layer = OrientationFusion(FusionConfig(num_depths=8), limbs)
    args = (rig["K"], rig["dist"], rig["R"], rig["t"])
    both = layer(torch.from_numpy(heat), *args, A, d, lengths)
    for b in range(2):
        one = layer(torch.from_numpy(heat[b : b + 1]), *args, A[b : b + 1], d[b : b + 1],
                    lengths[b])
        torch.testing.assert_close(both[b : b + 1], one, atol=1e-12, rtol=0)


def _clean_scene(dtype, size=(40, 32)):
    cams = ring_rig(4, dist=LENS)
    joints = toy_poses(SK, 1, seed=2)
    bundle = clean_bundle(SK, joints, cams, heatmap_size=size, sigma=1.5)
    limbs = SK.imu_limb_indices
    lengths = np.linalg.norm(joints[0, limbs[:, 1]] - joints[0, limbs[:, 0]], axis=-1)
    heat_px = bundle.joints_2d @ bundle.heatmap_from_image[..., :2].swapaxes(-1, -2) \
        + bundle.heatmap_from_image[..., None, :, 2]  # (1, V, J, 2)
    args = (bundle.K, bundle.dist, bundle.R, bundle.t, bundle.heatmap_from_image,
            bundle.limb_dirs, lengths)
    return torch.from_numpy(bundle.heatmaps).to(dtype), args, heat_px[0]


def _argmax_xy(h: torch.Tensor) -> np.ndarray:
    """``(..., H, W)`` -> ``(..., 2)`` integer ``(x, y)`` of the maximum."""
    W = h.shape[-1]
    flat = h.flatten(-2).argmax(-1)
    return torch.stack((flat % W, flat // W), -1).numpy()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_clean_heatmaps_keep_true_argmax(dtype):
    heat, args, truth = _clean_scene(dtype)
    out = OrientationFusion(FusionConfig(), SK)(heat, *args)
    six = SK.group("six")
    inside = ((truth >= 0) & (truth <= np.array([39, 31]))).all(-1)[:, six]
    err = np.abs(_argmax_xy(out[0][:, six]) - np.rint(truth[:, six])).max(-1)
    assert (err[inside] <= 1).all()
    assert out.dtype == dtype


@pytest.mark.parametrize("mode", ["cross", "same"])
def test_fusion_recovers_a_corrupted_joint(mode):
    heat, args, truth = _clean_scene(torch.float64)
    view, joint = 1, SK.index("lelbow")
    wrong = truth[view, joint] + np.array([9.0, -7.0])
    peaks = np.stack((wrong, truth[view, joint]))  # (2, 2)
    g = gaussian_heatmaps(peaks, (40, 32), 1.5)  # (2, 32, 40)
    heat[0, view, joint] = torch.from_numpy(g[0] + 0.4 * g[1])
    before = _argmax_xy(heat[0, view, joint])
    assert np.abs(before - np.rint(wrong)).max() <= 1  # the failure is in the input
    out = OrientationFusion(FusionConfig(mode=mode), SK)(heat, *args)[0, view, joint]
    tx, ty = np.rint(truth[view, joint]).astype(int)
    wx, wy = np.rint(wrong).astype(int)
    ratio_before = heat[0, view, joint, ty, tx] / heat[0, view, joint, wy, wx]
    ratio_after = out[ty, tx] / out[wy, wx]
    assert ratio_after > ratio_before  # the true joint is strengthened
    if mode == "cross":  # and the views agree: the argmax comes back to it
        assert np.abs(_argmax_xy(out) - truth[view, joint]).max() <= 1


def test_rejects_bad_input():
    heat, rig, A, d, lengths, limbs = _scene(2, 4, 4, num_limbs=2)
    layer = OrientationFusion(FusionConfig(num_depths=3), limbs)
    h = torch.from_numpy(heat)
    with pytest.raises(ShapeError, match="heatmaps"):
        layer(h[0], rig["K"], rig["dist"], rig["R"], rig["t"], A, d, lengths)
    with pytest.raises(ShapeError, match="K"):
        layer(h, rig["K"][:1], rig["dist"], rig["R"], rig["t"], A, d, lengths)
    with pytest.raises(ShapeError, match="limb_dirs"):
        layer(h, rig["K"], rig["dist"], rig["R"], rig["t"], A, d[:, :1], lengths)
    with pytest.raises(ShapeError, match="imu_limbs"):
        layer(h, rig["K"], rig["dist"], rig["R"], rig["t"], A, d, lengths,
              imu_limbs=np.array([[0, 40], [1, 2]]))
    for bad in (dict(lam=1.5), dict(depth_min_mm=0.0), dict(mode="x"), dict(num_depths=0),
                dict(sampling="cubic"), dict(root_band_mm=-1.0)):
        with pytest.raises(ImuposeError):
            FusionConfig(**bad)


def test_no_parameters_and_device_dtype_follow_input():
    layer = OrientationFusion(FusionConfig(), SK)
    assert list(layer.parameters()) == []
    heat, args, _ = _clean_scene(torch.float32, size=(16, 12))
    out = layer(heat, *args)
    assert out.device == heat.device and out.shape == heat.shape


def test_imu_limb_lengths_from_bundle_and_priors():
    from imupose.fusion import DEFAULT_LIMB_LENGTHS_MM, imu_limb_lengths

    limbs = SK.imu_limb_indices
    per_joint = np.arange(1, SK.num_joints, dtype=float) * 10.0  # joint j's limb: 10 j mm
    np.testing.assert_array_equal(imu_limb_lengths(SK, limbs, per_joint), limbs[:, 1] * 10.0)
    prior = imu_limb_lengths(SK, limbs)
    assert prior[0] == DEFAULT_LIMB_LENGTHS_MM["rknee"] and (prior > 200).all()
    with pytest.raises(ImuposeError, match="limb_lengths_mm"):
        imu_limb_lengths(SK, limbs, per_joint[:3])


def test_estimate_fuse_stores_fused_heatmaps(tmp_path):
    from imupose.cli import main
    from imupose.formats.bundle import save_bundle
    from imupose.pipelines.estimate import estimate

    bundle = clean_bundle(SK, toy_poses(SK, 2, seed=3), ring_rig(3), (16, 12), sigma=1.2)
    result = estimate(bundle, "triangulate", fuse=True, fuse_options={"num_depths": 16})
    layer = OrientationFusion(FusionConfig(num_depths=16), SK)
    lengths = bundle.limb_lengths_mm[SK.imu_limb_indices[:, 1] - 1]  # non-root order
    direct = layer(torch.from_numpy(bundle.heatmaps), bundle.K, bundle.dist, bundle.R,
                   bundle.t, bundle.heatmap_from_image, bundle.limb_dirs, lengths)
    np.testing.assert_allclose(result["fused_heatmaps"], direct.numpy(), atol=1e-6)
    # With reliability (the CLI's default) the weights are computed once and returned.
    weighted = estimate(bundle, "triangulate", fuse=True, fuse_options={"num_depths": 16},
                        reliability=True)
    w = weighted["limb_weights"]
    assert w.shape == (2, len(SK.imu_limbs)) and np.all((w >= 0) & (w <= 1))
    direct_w = layer(torch.from_numpy(bundle.heatmaps), bundle.K, bundle.dist, bundle.R,
                     bundle.t, bundle.heatmap_from_image, bundle.limb_dirs, lengths,
                     limb_weights=w)
    np.testing.assert_allclose(weighted["fused_heatmaps"], direct_w.numpy(), atol=1e-6)
    assert result["poses_3d"].shape == (2, SK.num_joints, 3)
    path, out = tmp_path / "b.npz", tmp_path / "out.npz"
    save_bundle(path, bundle)
    assert main(["estimate", str(path), "--fuse", "--fuse-option", "num_depths=8",
                 "--fuse-option", "root_band_mm=800", "-o", str(out), "--no-progress"]) == 0
    with np.load(out) as f:
        assert f["fused_heatmaps"].shape == bundle.heatmaps.shape
        assert not np.array_equal(f["fused_heatmaps"], bundle.heatmaps)


def test_source_stride_approximates_exact():
    heat, args, _ = _clean_scene(torch.float64, size=(24, 20))
    exact = OrientationFusion(FusionConfig(), SK)(heat, *args)
    approx = OrientationFusion(FusionConfig(source_stride=2), SK)(heat, *args)
    six, others = SK.group("six"), SK.group("others")
    assert torch.equal(approx[:, :, others], heat[:, :, others])
    a, e = approx[:, :, six].flatten(), exact[:, :, six].flatten()
    assert torch.corrcoef(torch.stack((a, e)))[0, 1] > 0.9
    assert (a - e).abs().max() > 1e-6  # it is an approximation, not the exact path
