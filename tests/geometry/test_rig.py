"""Rig: round trips (cameras, subsets, files, bundles), projection and triangulation with
known answers in numpy and both torch dtypes, immutability, and hostile fields."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from imupose.errors import ShapeError
from imupose.formats.bundle import Bundle
from imupose.formats.calibration import read_calibration, save_rig
from imupose.geometry.camera import project_points
from imupose.geometry.rig import Rig
from imupose.geometry.triangulate import triangulate
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import h36m_cameras, ring_rig
from imupose.synthetic.toy import clean_bundle, toy_poses


@pytest.fixture(scope="module")
def cams():
    return h36m_cameras("S9")  # real cameras, with distortion


@pytest.fixture(scope="module")
def rig(cams):
    return Rig.from_cameras(cams)


def points(n=7, seed=0) -> np.ndarray:
    """``(n, 3)`` world points in the middle of the Human3.6M capture volume (mm)."""
    rng = np.random.default_rng(seed)
    return rng.uniform([-800, -800, 200], [800, 800, 1800], size=(n, 3))


def same_rig(a: Rig, b: Rig) -> None:
    assert a.names == b.names
    for f in ("K", "dist", "R", "t", "image_size"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


# --------------------------------------------------------------------------- round trips


def test_cameras_round_trip_is_exact(cams, rig):
    assert rig.num_views == 4 and rig.names == tuple(c.name for c in cams)
    back = rig.cameras()
    for a, b in zip(cams, back):
        assert a.name == b.name and a.image_size == b.image_size
        for f in ("K", "dist", "R", "t"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    same_rig(Rig.from_cameras(back), rig)


def test_from_arrays_names_unnamed_cameras_and_unknown_sizes():
    r = Rig.from_arrays(**Rig.from_cameras(ring_rig(3)).to_arrays())
    assert r.names == ("cam0", "cam1", "cam2") and r.image_size is None
    assert [c.image_size for c in r.cameras()] == [(1000, 1000)] * 3


def test_subset_by_indices_mask_and_names(rig):
    by_index = rig.subset([2, 0])
    assert by_index.names == (rig.names[2], rig.names[0])
    np.testing.assert_array_equal(by_index.R, rig.R[[2, 0]])
    np.testing.assert_array_equal(by_index.image_size, rig.image_size[[2, 0]])
    same_rig(rig.subset(np.array([False, True, False, True])), rig.subset([1, 3]))
    same_rig(rig.subset([rig.names[3], rig.names[1]]), rig.subset([3, 1]))
    same_rig(rig.subset([-1]), rig.subset([3]))
    same_rig(rig.subset(range(4)), rig)


@pytest.mark.parametrize("views, message", [
    (["no-such-camera"], "no camera named"),
    (np.array([True, False]), r"bool mask of shape \(4,\)"),
    ([4], r"view indices in \[0, 4\)"),
    ([], "at least one view"),
    ([0.5], "view indices"),
    (2, "a sequence of view indices"),
])
def test_subset_refuses_what_is_not_a_view(rig, views, message):
    with pytest.raises(ShapeError, match=message):
        rig.subset(views)


def test_save_and_read_calibration_give_the_same_rig_with_names(tmp_path, rig):
    path = tmp_path / "rig.json"
    save_rig(path, rig)
    back = read_calibration(path)
    assert isinstance(back, Rig)
    same_rig(back, rig)


def test_bundle_rig_names_cache_and_from_rig(rig):
    b = clean_bundle(TOTALCAPTURE16, toy_poses(TOTALCAPTURE16, 2, seed=1), rig.cameras(),
                     (16, 16), 1.0)
    same_rig(b.rig, rig)
    assert b.rig is b.rig  # built once
    assert "_rig" not in vars(b)  # vars(bundle) stays the npz keys
    moved = b.t.copy()
    moved[0, 0] += 10.0
    b.t = moved  # a reassigned field rebuilds it
    assert b.rig.t[0, 0] == rig.t[0, 0] + 10.0
    unnamed = dataclasses.replace(b, camera_names=None, image_size=None)
    assert unnamed.rig.names == ("cam0", "cam1", "cam2", "cam3")
    again = Bundle.from_rig(b.skeleton, b.heatmaps, rig, b.heatmap_from_image)
    same_rig(again.rig, rig)
    np.testing.assert_array_equal(again.camera_names, np.array(rig.names))


# --------------------------------------------------------------------------- geometry


def test_a_point_on_each_optical_axis_projects_to_its_principal_point(rig):
    # C + 3 m along the optical axis (R^T e_z): x' = y' = 0, so no distortion, pixel (cx, cy).
    on_axis = rig.centres() + 3000.0 * rig.R[:, 2, :]  # (V, 3)
    uv = rig.project(on_axis)  # (V, V, 2): every such point in every view
    np.testing.assert_allclose(np.diagonal(uv, axis1=0, axis2=1).T, rig.K[:, :2, 2],
                               atol=1e-9)


def test_centres_are_minus_r_transpose_t(cams, rig):
    np.testing.assert_allclose(rig.centres(), np.stack([c.center for c in cams]), atol=1e-12)
    ring = Rig.from_cameras(ring_rig(5, radius_mm=4000.0, height_mm=1500.0))
    np.testing.assert_allclose(np.linalg.norm(ring.centres()[:, :2], axis=1), 4000.0)


def test_project_matches_each_camera_and_keeps_batch_dims(cams, rig):
    X = points(6).reshape(2, 3, 3)  # (2, J=3, 3)
    uv = rig.project(X)
    assert uv.shape == (2, 4, 3, 2)
    for v, cam in enumerate(cams):
        np.testing.assert_array_equal(uv[:, v], cam.project(X))
    behind = rig.centres()[:1] - 1000.0 * rig.R[0, 2]  # 1 m behind camera 0
    assert np.isnan(rig.project(behind)[0]).all()
    np.testing.assert_array_equal(rig.project(X.tolist()), uv)  # lists are arrays too
    on_grid = torch.tensor([[0, 0, 1000]])  # integer tensors are computed in float64
    np.testing.assert_array_equal(rig.project(on_grid).numpy(), rig.project(on_grid.numpy()))


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-9), (torch.float32, 2e-2)])
def test_project_and_triangulate_tensors_in_their_dtype(rig, dtype, atol):
    X = torch.tensor(points(9), dtype=dtype)
    uv = rig.project(X)  # (V, P, 2)
    assert uv.dtype == dtype and uv.shape == (4, 9, 2)
    back = rig.triangulate(uv)
    assert back.dtype == dtype and back.shape == (9, 3)
    torch.testing.assert_close(back, X, atol=atol, rtol=0)
    K, dist, R, t = rig.to_tensors(dtype)
    assert K.dtype == dtype and tuple(R.shape) == (4, 3, 3) and tuple(dist.shape) == (4, 5)
    torch.testing.assert_close(project_points(X.unsqueeze(0), K, dist, R, t), uv)


def test_triangulate_numpy_round_trip_and_same_answer_as_the_function(rig):
    X = points(20, seed=3)
    uv = rig.project(X)
    conf = np.random.default_rng(1).uniform(0.2, 1.0, uv.shape[:2])
    got = rig.triangulate(uv, conf)
    assert isinstance(got, np.ndarray)
    np.testing.assert_allclose(got, X, atol=1e-6)
    np.testing.assert_array_equal(got, triangulate(uv, rig.K, rig.dist, rig.R, rig.t,
                                                   confidence=conf))


def test_ransac_drops_a_wrong_view_and_diagnostics_pass_through(rig):
    X = points(5, seed=2)
    uv = rig.project(X)
    uv[1, 2] += 60.0  # view 1 sees point 2 60 px off
    out, inliers = rig.triangulate(uv, ransac=True, threshold_px=5.0, return_inliers=True)
    np.testing.assert_allclose(out, X, atol=1e-6)
    assert not inliers[1, 2] and inliers.sum() == 4 * 5 - 1
    uv[2:, 0] = np.nan  # point 0 seen by views 0, 1 only
    _, reason, behind = rig.triangulate(uv, return_diagnostics=True)
    assert reason.shape == (5,) and behind.shape == (4, 5) and reason[0] == 0


def test_cameras_a_few_mm_apart_give_nan_not_a_guess():
    cam = ring_rig(1)[0]
    twin = Rig.from_cameras([cam, dataclasses.replace(cam, t=cam.t + [5.0, 0.0, 0.0])])
    uv = twin.project(np.array([[0.0, 0.0, 1000.0]]))
    assert np.isnan(twin.triangulate(uv)).all()  # below the 2 deg minimum ray angle
    assert np.isfinite(twin.triangulate(uv, min_ray_angle_deg=0.0)).all()


# --------------------------------------------------------------------------- value object


def test_rig_is_immutable_and_owns_its_arrays(cams):
    K = np.stack([c.K for c in cams])
    r = Rig.from_cameras(cams)
    source = r.to_arrays()
    kept = Rig(r.names, source["K"], source["dist"], source["R"], source["t"])
    source["K"][0, 0, 0] = 1.0  # the caller's array changes, the rig does not
    assert kept.K[0, 0, 0] == K[0, 0, 0]
    with pytest.raises(ValueError):
        kept.K[0, 0, 0] = 2.0  # read-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        kept.K = K
    a, b = kept.to_tensors(), kept.to_tensors()
    a[0][0, 0, 0] = 3.0  # tensors are copies
    assert b[0][0, 0, 0] == K[0, 0, 0] and kept.K[0, 0, 0] == K[0, 0, 0]
    assert "4 views" in repr(kept)


def _fields(rig: Rig) -> dict:
    return {"names": rig.names, **rig.to_arrays(), "image_size": rig.image_size}


@pytest.mark.parametrize("field, value, message", [
    ("K", np.eye(3)[None].repeat(4, 0)[:, :2], r"Rig\.K: expected shape \(V, 3, 3\)"),
    ("K", np.zeros((0, 3, 3)), r"Rig\.K: expected .*V >= 1"),
    ("K", "not numbers", r"Rig\.K: expected a float array"),
    ("K", np.full((4, 3, 3), np.nan), r"Rig\.K: expected finite values"),
    ("K", np.zeros((4, 3, 3)), r"Rig\.K: expected .*fx, fy > 0"),
    ("dist", np.zeros((4, 4)), r"Rig\.dist: expected shape \(4, 5\)"),
    ("R", 2 * np.eye(3)[None].repeat(4, 0), r"Rig\.R: expected .*rotation.*\[0, 1, 2, 3\]"),
    ("R", np.eye(3)[None].repeat(3, 0), r"Rig\.R: expected shape \(4, 3, 3\)"),
    ("t", np.zeros((4, 3, 1)), r"Rig\.t: expected shape \(4, 3\)"),
    ("t", np.array([[np.inf, 0, 0]] * 4), r"Rig\.t: expected finite values"),
    ("names", ("a", "b"), r"Rig\.names: expected shape \(4,\) str"),
    ("names", (1, 2, 3, 4), r"Rig\.names: expected shape \(4,\) str"),
    ("names", "abcd", r"Rig\.names: expected 4 strings"),
    ("image_size", np.ones((4, 3)), r"Rig\.image_size: expected shape \(4, 2\)"),
    ("image_size", -np.ones((4, 2)), r"Rig\.image_size: expected shape \(4, 2\) positive"),
    ("image_size", np.full((4, 2), 10.5), r"Rig\.image_size: expected shape \(4, 2\) positive"),
])
def test_hostile_fields_name_the_field_and_the_expected_shape(rig, field, value, message):
    with pytest.raises(ShapeError, match=message) as err:
        Rig(**{**_fields(rig), field: value})
    assert isinstance(err.value, ValueError)


def test_project_and_triangulate_refuse_wrong_shapes(rig):
    with pytest.raises(ShapeError, match=r"points: expected shape \(\.\.\., J, 3\)"):
        rig.project(np.zeros((5, 2)))
    with pytest.raises(ShapeError, match=r"pixels: expected shape \(\.\.\., 4, P, 2\)"):
        rig.triangulate(np.zeros((3, 5, 2)))


def test_read_calibration_names_the_file_when_its_cameras_cannot_form_a_rig(tmp_path, monkeypatch,
                                                                           cams):
    from imupose.errors import InputFileError
    from imupose.formats.calibration import readers

    path = tmp_path / "rig.json"
    save_rig(path, cams)
    odd = dataclasses.replace(cams[0], image_size=(0, 0))  # a Camera holds it, a Rig may not
    monkeypatch.setitem(readers.READERS, "imupose-rig", lambda p: [odd])
    with pytest.raises(InputFileError, match=r"rig\.json: cameras: expected cameras that form "
                                             r"a rig, got Rig\.image_size"):
        read_calibration(path)
