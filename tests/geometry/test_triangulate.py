"""DLT, weighted DLT and RANSAC triangulation on synthetic scenes with known answers."""

import cv2
import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from imupose.errors import ShapeError
from imupose.geometry.camera import cameras_to_arrays, project_points
from imupose.geometry.triangulate import (
    _triangulate_naive,
    reprojection_error,
    triangulate,
    triangulate_ransac,
)
from imupose.synthetic.camera_rigs import h36m_cameras, ring_rig

H36M_DIST = np.array([-0.207, 0.248, -0.0014, -0.001, -0.003])


def rig(n_views: int, distorted: bool = True) -> dict:
    cams = ring_rig(n_views, radius_mm=4500, dist=H36M_DIST if distorted else None)
    return cameras_to_arrays(cams)


def scene(rng, shape=(3, 17)) -> np.ndarray:
    """``(*shape, 3)`` points in a 2 m box around a standing person's centre."""
    return rng.uniform(-1000, 1000, size=shape + (3,)) + np.array([0.0, 0.0, 1000.0])


def views(points, cams) -> np.ndarray:
    """``(..., P, 3)`` -> ``(..., V, P, 2)`` pixels."""
    return project_points(points[..., None, :, :], cams["K"], cams["dist"], cams["R"], cams["t"])


def rig_args(cams):
    return cams["K"], cams["dist"], cams["R"], cams["t"]


@pytest.mark.parametrize("n_views", [2, 4, 31])
def test_noise_free_dlt_is_exact(n_views):
    rng = np.random.default_rng(n_views)
    cams = rig(n_views)
    X = scene(rng)
    uv = views(X, cams)
    assert np.isfinite(uv).all()
    err = np.abs(triangulate(uv, *rig_args(cams)) - X).max()
    assert err < 1e-6, err


def test_real_h36m_rig_is_exact_and_matches_naive_oracle():
    rng = np.random.default_rng(1)
    cams = cameras_to_arrays(h36m_cameras("S11"))
    X = scene(rng, (4, 17)) * np.array([1.0, 1.0, 0.9])
    uv = views(X, cams)
    fast = triangulate(uv, *rig_args(cams))
    assert np.abs(fast - X).max() < 1e-6
    noisy = uv + rng.normal(scale=2.0, size=uv.shape)
    conf = rng.uniform(0.1, 1.0, size=uv.shape[:-1])
    fast = triangulate(noisy, *rig_args(cams), confidence=conf)
    for n in range(len(X)):
        naive = _triangulate_naive(noisy[n], *rig_args(cams), confidence=conf[n])
        np.testing.assert_allclose(fast[n], naive, atol=1e-6)


def test_confidence_weights_pull_towards_trusted_views():
    rng = np.random.default_rng(2)
    cams = rig(4)
    X = scene(rng, (1, 50))
    uv = views(X, cams)
    uv[:, 0] += rng.normal(scale=15.0, size=uv[:, 0].shape)  # view 0 is unreliable
    conf = np.ones(uv.shape[:-1])
    plain = np.linalg.norm(triangulate(uv, *rig_args(cams)) - X, axis=-1).mean()
    conf[:, 0] = 1e-3
    weighted = np.linalg.norm(triangulate(uv, *rig_args(cams), confidence=conf) - X, axis=-1)
    assert weighted.mean() < 0.05 * plain
    # Weights are relative: scaling every confidence by one factor changes nothing.
    scaled = triangulate(uv, *rig_args(cams), confidence=conf * 1e4)
    np.testing.assert_allclose(scaled, triangulate(uv, *rig_args(cams), confidence=conf), atol=1e-8)


def test_nan_and_zero_confidence_views_are_ignored():
    rng = np.random.default_rng(3)
    cams = rig(4)
    X = scene(rng, (2, 10))
    uv = views(X, cams)
    uv[0, 1, :5] = np.nan  # missing view
    uv[1, 2, :] = 1e5  # garbage pixel with zero confidence
    conf = np.ones(uv.shape[:-1])
    conf[1, 2, :] = 0.0
    conf[0, 3, 7] = np.nan  # NaN confidence = missing
    out = triangulate(uv, *rig_args(cams), confidence=conf)
    assert np.abs(out - X).max() < 1e-6


def test_fewer_than_two_views_gives_nan():
    rng = np.random.default_rng(4)
    cams = rig(3)
    X = scene(rng, (1, 6))
    uv = views(X, cams)
    uv[0, :2, 0] = np.nan  # point 0: one view left
    uv[0, :, 1] = np.nan  # point 1: none left
    conf = np.ones(uv.shape[:-1])
    conf[0, 1:, 2] = 0.0  # point 2: one view by confidence
    out = triangulate(uv, *rig_args(cams), confidence=conf)
    assert np.isnan(out[0, :3]).all()
    assert np.abs(out[0, 3:] - X[0, 3:]).max() < 1e-6
    # Two copies of one camera (zero baseline) cannot triangulate either.
    twin = {k: np.stack((v[0], v[0])) for k, v in cams.items()}
    assert np.isnan(triangulate(views(X, twin), *rig_args(twin))).all()
    # A single-view rig triangulates nothing.
    one = {k: v[:1] for k, v in cams.items()}
    assert np.isnan(triangulate(uv[:, :1], *rig_args(one))).all()


def test_batched_leading_dims_and_per_frame_rigs():
    rng = np.random.default_rng(5)
    cams = rig(4)
    X = scene(rng, (2, 3, 5))
    uv = views(X, cams)  # (2, 3, V, 5, 2)
    out = triangulate(uv, *rig_args(cams))
    assert out.shape == (2, 3, 5, 3)
    flat = triangulate(uv.reshape(6, 4, 5, 2), *rig_args(cams)).reshape(2, 3, 5, 3)
    np.testing.assert_allclose(out, flat, atol=1e-9)
    # A rig that differs per frame broadcasts against the frame dims.
    per_frame = {k: np.broadcast_to(v, (2, 3) + v.shape).copy() for k, v in cams.items()}
    np.testing.assert_allclose(triangulate(uv, *rig_args(per_frame)), out, atol=1e-9)
    # Unbatched input: (V, P, 2) -> (P, 3).
    np.testing.assert_allclose(triangulate(uv[0, 0], *rig_args(cams)), out[0, 0], atol=1e-9)


def test_torch_dtypes_devices_and_numpy_agree():
    rng = np.random.default_rng(6)
    cams = rig(4)
    X = scene(rng, (2, 8))
    uv = views(X, cams)
    ref = triangulate(uv, *rig_args(cams))
    assert isinstance(ref, np.ndarray) and ref.dtype == np.float64
    cams_t = [torch.from_numpy(a) for a in rig_args(cams)]
    out64 = triangulate(torch.from_numpy(uv), *cams_t)
    assert out64.dtype == torch.float64
    np.testing.assert_allclose(out64.numpy(), ref, atol=1e-9)
    out32 = triangulate(torch.from_numpy(uv).float(), *[c.float() for c in cams_t])
    assert out32.dtype == torch.float32
    # float32 pixels carry ~1e-4 px of rounding: the solve itself runs in float64.
    assert np.abs(out32.double().numpy() - X).max() < 0.05


def test_ransac_recovers_point_with_one_outlier_view_of_four():
    rng = np.random.default_rng(7)
    cams = rig(4)
    X = scene(rng, (2, 17))
    uv = views(X, cams)
    bad = rng.integers(0, 4, size=(2, 17))  # a different outlier view per point
    offset = rng.uniform(60, 300, size=(2, 17, 2)) * rng.choice([-1, 1], size=(2, 17, 2))
    n_idx, p_idx = np.meshgrid(np.arange(2), np.arange(17), indexing="ij")
    uv[n_idx, bad, p_idx] += offset
    plain = np.abs(triangulate(uv, *rig_args(cams)) - X).max()
    assert plain > 10.0  # the outlier does hurt plain DLT
    out, inliers = triangulate_ransac(uv, *rig_args(cams), threshold_px=5.0, return_inliers=True)
    assert np.abs(out - X).max() < 1e-6
    expected = np.ones((2, 4, 17), dtype=bool)
    expected[n_idx, bad, p_idx] = False
    np.testing.assert_array_equal(inliers, expected)


def test_ransac_many_views_capped_subsets_triples_and_missing_views():
    rng = np.random.default_rng(8)
    cams = rig(31)
    X = scene(rng, (1, 6))
    uv = views(X, cams)
    uv[0, :5] += 200.0  # five outlier views
    uv[0, 5:8, 0] = np.nan  # three missing views
    for subset_size in (2, 3):
        out = triangulate_ransac(
            uv, *rig_args(cams), threshold_px=4.0, subset_size=subset_size, max_subsets=40
        )
        assert np.abs(out - X).max() < 1e-6
    # Only one view left for a point -> NaN.
    uv[0, 1:, 1] = np.nan
    assert np.isnan(triangulate_ransac(uv, *rig_args(cams))[0, 1]).all()


def test_ransac_without_outliers_equals_weighted_dlt():
    rng = np.random.default_rng(9)
    cams = rig(4)
    X = scene(rng, (3, 5))
    uv = views(X, cams) + rng.normal(scale=0.5, size=(3, 4, 5, 2))
    conf = rng.uniform(0.5, 1.0, size=(3, 4, 5))
    ransac = triangulate_ransac(uv, *rig_args(cams), confidence=conf, threshold_px=20.0)
    dlt = triangulate(uv, *rig_args(cams), confidence=conf)
    np.testing.assert_allclose(ransac, dlt, atol=1e-9)


def test_reprojection_error():
    rng = np.random.default_rng(10)
    cams = rig(4)
    X = scene(rng, (2, 5))
    uv = views(X, cams)
    assert np.abs(reprojection_error(X, uv, *rig_args(cams))).max() < 1e-9
    shifted = uv.copy()
    shifted[:, 2, :, 0] += 3.0
    err = reprojection_error(X, shifted, *rig_args(cams))
    assert err.shape == (2, 4, 5)
    np.testing.assert_allclose(err[:, 2], 3.0, atol=1e-9)
    shifted[0, 1, 0] = np.nan
    assert np.isnan(reprojection_error(X, shifted, *rig_args(cams))[0, 1, 0])


def test_shape_errors():
    cams = rig(3)
    uv = np.zeros((3, 5, 2))
    with pytest.raises(ShapeError, match="K"):
        triangulate(uv, cams["K"][:2], cams["dist"], cams["R"], cams["t"])
    with pytest.raises(ShapeError, match="points_2d"):
        triangulate(np.zeros((3, 5, 3)), *rig_args(cams))
    with pytest.raises(ShapeError, match="confidence"):
        triangulate(uv, *rig_args(cams), confidence=np.ones((3, 4)))
    with pytest.raises(ShapeError, match="subset_size"):
        triangulate_ransac(uv, *rig_args(cams), subset_size=1)


@settings(max_examples=15, deadline=None)
@given(
    axis=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    angle=st.floats(-np.pi, np.pi),
    shift=st.lists(st.floats(-5000, 5000), min_size=3, max_size=3),
    scale=st.floats(0.01, 100.0),
    seed=st.integers(0, 2**16),
)
def test_noisy_solution_does_not_depend_on_the_world_frame(axis, angle, shift, scale, seed):
    """Linear least squares is similarity-invariant: moving and rescaling the world (and
    the rig with it) moves the noisy estimate the same way."""
    axis = np.asarray(axis)
    assume(np.linalg.norm(axis) > 1e-3)
    rng = np.random.default_rng(seed)
    cams = rig(5)
    X = scene(rng, (2, 6))
    uv = views(X, cams) + rng.normal(scale=3.0, size=(2, 5, 6, 2))
    conf = rng.uniform(0.2, 1.0, size=(2, 5, 6))
    est = triangulate(uv, *rig_args(cams), confidence=conf)
    Q = cv2.Rodrigues(axis / np.linalg.norm(axis) * angle)[0]
    d = np.asarray(shift)
    # X' = scale (Q X + d)  =>  x_cam' = scale x_cam with R' = R Q^T, t' = scale (t - R' d).
    R2 = cams["R"] @ Q.T
    t2 = scale * (cams["t"] - (R2 @ d))
    est2 = triangulate(uv, cams["K"], cams["dist"], R2, t2, confidence=conf)
    np.testing.assert_allclose(est2, scale * (est @ Q.T + d), atol=1e-6 * max(scale, 1.0))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    rng = np.random.default_rng(11)
    cams = rig(6)
    X = scene(rng, (4, 17))
    uv = views(X, cams) + rng.normal(scale=1.0, size=(4, 6, 17, 2))
    uv[:, 0] += 80.0
    cpu = [torch.from_numpy(a) for a in (uv, *rig_args(cams))]
    gpu = [a.cuda() for a in cpu]
    for fn in (triangulate, triangulate_ransac):
        out = fn(*gpu)
        assert out.is_cuda
        np.testing.assert_allclose(out.cpu().numpy(), fn(*cpu).numpy(), atol=1e-6)
