"""estimate(): triangulation of clean heatmaps, missing views, the method/fuser registry."""

import numpy as np
import pytest

import imupose.pipelines.estimate as est
from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle
from imupose.metrics import mpjpe
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import h36m_cameras
from imupose.synthetic.toy import clean_bundle, toy_poses


@pytest.fixture(scope="module")
def scene():
    poses = toy_poses(TOTALCAPTURE16, 12, seed=5)
    return poses, clean_bundle(TOTALCAPTURE16, poses, h36m_cameras("S9"), (64, 64), 2.0)


def test_clean_heatmaps_triangulate_to_ground_truth(scene):
    poses, bundle = scene
    out = est.estimate(bundle, "triangulate", batch_frames=5)
    assert out["poses_3d"].shape == (12, 16, 3)
    err = mpjpe(out["poses_3d"], poses)
    assert err <= 12.0  # the bar; log-parabola decoding does far better:
    assert err < 0.05
    assert out["joints_2d"].shape == (12, 4, 16, 2)
    np.testing.assert_allclose(out["joints_2d"], bundle.joints_2d, atol=1e-2)
    assert out.method == "triangulate" and out.skeleton.name == "totalcapture16"
    # Integer argmax is ~ a heatmap pixel (31 mm) off per view: the refinement matters.
    coarse = mpjpe(est.estimate(bundle, "triangulate", refine="none")["poses_3d"], poses)
    assert coarse > 20 * err


def test_ransac_rejects_a_wrong_view(scene):
    poses, bundle = scene
    h = bundle.heatmaps.copy()
    h[:, 2, 5] = np.roll(h[:, 2, 5], 20, axis=-1)  # lknee in view 2 lands 20 px off
    bad = Bundle(**{**vars(bundle), "heatmaps": h})
    plain = mpjpe(est.estimate(bad, "triangulate")["poses_3d"][:, 5], poses[:, 5])
    robust = est.estimate(bad, "triangulate", ransac=True, threshold_px=15)["poses_3d"]
    assert mpjpe(robust[:, 5], poses[:, 5]) < 0.1 < plain


def test_empty_views_are_ignored(scene):
    poses, bundle = scene
    h = bundle.heatmaps.copy()
    h[:, 0, 3] = 0  # rankle gone from view 0: three views remain
    h[:, 1:, 9] = 0  # head only in view 0: cannot be triangulated
    out = est.estimate(Bundle(**{**vars(bundle), "heatmaps": h}), "triangulate")
    assert mpjpe(out["poses_3d"][:, 3], poses[:, 3]) < 0.05
    assert np.isnan(out["poses_3d"][:, 9]).all()
    assert np.isnan(out["joints_2d"][:, 1:, 9]).all()


def test_method_table_errors(scene, monkeypatch):
    _, bundle = scene
    assert "triangulate" in est.available_methods()
    with pytest.raises(ImuposeError, match="unknown method 'nope'"):
        est.estimate(bundle, "nope")
    with pytest.raises(ImuposeError, match="no option"):
        est.estimate(bundle, "triangulate", grid_size=16)
    monkeypatch.setattr(est, "FUSERS", {})
    with pytest.raises(ImuposeError, match="--fuse"):
        est.estimate(bundle, "triangulate", fuse=True)


def test_custom_method_and_fuser(scene, monkeypatch):
    poses, bundle = scene
    seen = {}
    monkeypatch.setattr(est, "METHODS", dict(est.METHODS))
    monkeypatch.setattr(est, "FUSERS", {})

    def oracle(b, heatmaps, offset=0.0):
        seen["heatmaps"] = heatmaps
        return b.joints_3d + offset

    def halve(b, progress=False):
        seen["progress"] = progress
        return b.heatmaps / 2

    est.METHODS["oracle"], est.FUSERS["halve"] = oracle, halve

    out = est.estimate(bundle, "oracle", fuse=True, progress=True, offset=1.0)
    np.testing.assert_allclose(out["poses_3d"], poses + 1.0)
    np.testing.assert_allclose(out["fused_heatmaps"], bundle.heatmaps / 2)
    assert seen["heatmaps"] is out["fused_heatmaps"] and seen["progress"] is True
    assert str(out["method"]) == "oracle+fuse"

    def broken(b, heatmaps):
        return np.zeros((2, 3))

    est.METHODS["broken"] = broken

    with pytest.raises(ImuposeError, match=r"returned shape \(2, 3\)"):
        est.estimate(bundle, "broken")
    no_imu = Bundle(**{**vars(bundle), "limb_dirs": None, "imu_limbs": None})
    with pytest.raises(ImuposeError, match="limb_dirs"):
        est.estimate(no_imu, "oracle", fuse=True)
