"""Extrinsics from a person: synthetic scenes with a known rig (imupose.calibrate.person)."""

import numpy as np
import pytest

from imupose.calibrate.compare import compare_rigs, similarity_transform
from imupose.calibrate.errors import CalibrationError
from imupose.calibrate.person import PersonCalibrationError, extrinsics_from_person
from imupose.calibrate.person_frame import height_prior, limb_lengths
from imupose.calibrate.person_sync import offsets_from_essential
from imupose.calibrate.sparse_ba import rodrigues, rotation_to_rvec
from imupose.geometry.camera import cameras_to_arrays, project_points
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.camera_rigs import ring_rig
from imupose.synthetic.toy import toy_poses

DIST = np.array([-0.12, 0.03, 0.001, -0.0008, 0.0])


def _scene(T=30, V=4, seed=1):
    cams = ring_rig(V, radius_mm=4000.0, dist=DIST)
    rig = cameras_to_arrays(cams)
    X = toy_poses(SK, T, seed=seed)  # (T, J, 3) mm, z up, ankles 80 mm above the floor
    uv = project_points(X.reshape(1, -1, 3), rig["K"], rig["dist"], rig["R"], rig["t"])
    sizes = np.array([c.image_size for c in cams])
    return rig, X, uv.reshape(V, T, SK.num_joints, 2), sizes


def _true_limbs(X):
    lengths = limb_lengths(X, SK)
    return {SK.joint_names[j]: lengths[j] for j in range(SK.num_joints) if j != SK.root}


def _calibrate(rig, X, uv, sizes, scores=None, **kw):
    scores = np.ones(uv.shape[:3]) if scores is None else scores
    return extrinsics_from_person(uv, scores, rig["K"], rig["dist"], sizes, skeleton=SK,
                                  limb_lengths_mm=_true_limbs(X), **kw)


def test_noise_free_scene_recovers_rig_scale_and_floor():
    rig, X, uv, sizes = _scene()
    res = _calibrate(rig, X, uv, sizes)
    err = compare_rigs(res.R, res.t, rig["R"], rig["t"])
    assert err.center_mm.max() < 0.5 and err.angle_deg.max() < 0.01
    assert abs(err.scale - 1) < 1e-4  # true limb lengths -> true scale
    assert res.rms_px.max() < 0.01
    # world frame: Z up (the toy's trunk is vertical), ankles 80 mm above z = 0
    Q = res.R[0].T @ rig["R"][0]  # truth world -> our world rotation
    assert np.degrees(np.arccos(np.clip((Q @ [0, 0, 1])[2], -1, 1))) < 1.0
    ankles = res.points_3d[:, [SK.index("lankle"), SK.index("rankle")], 2]
    assert abs(np.median(ankles) - 80.0) < 25.0
    # the points are the person, in mm, in the new frame
    lim = limb_lengths(res.points_3d, SK)
    np.testing.assert_allclose(lim[1:], limb_lengths(X, SK)[1:], rtol=1e-3)


def test_noise_dropouts_and_outliers():
    rig, X, uv, sizes = _scene(T=40)
    rng = np.random.default_rng(3)
    noisy = uv + rng.normal(0, 1.0, uv.shape)
    drop = rng.random(uv.shape[:3]) < 0.1
    noisy[drop] = np.nan
    wild = rng.random(uv.shape[:3]) < 0.04  # detector misfires anywhere in the image
    noisy[wild] = rng.uniform(0, 1000, (int(wild.sum()), 2))
    res = _calibrate(rig, X, noisy, sizes)
    err = compare_rigs(res.R, res.t, rig["R"], rig["t"])
    assert err.center_mm.max() < 25.0 and err.angle_deg.max() < 0.3
    assert res.outliers >= 0.5 * wild.sum()
    assert np.all(res.rms_px < 2.0)
    assert all(c.inliers <= c.observations for c in res.cameras)


def test_deterministic():
    rig, X, uv, sizes = _scene(T=20)
    noisy = uv + np.random.default_rng(0).normal(0, 2.0, uv.shape)
    a = _calibrate(rig, X, noisy, sizes)
    b = _calibrate(rig, X, noisy, sizes)
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.t, b.t)


def test_height_prior_scale():
    rig, X, uv, sizes = _scene(T=20)
    prior = height_prior(SK, 1750.0)
    assert set(prior) == {"lknee", "rknee", "lankle", "rankle", "lelbow", "relbow",
                          "lwrist", "rwrist"}
    assert prior["lknee"] == pytest.approx(0.245 * 1750.0)
    res = extrinsics_from_person(uv, np.ones(uv.shape[:3]), rig["K"], rig["dist"], sizes,
                                 skeleton=SK, height_mm=1750.0)
    got = limb_lengths(res.points_3d, SK)
    ratio = np.median([prior[n] / got[SK.index(n)] for n in prior])
    assert ratio == pytest.approx(1.0, abs=1e-6)  # the median limb matches its prior
    assert res.scale_source == "height"


def test_camera_that_never_sees_the_person_with_the_others_is_named():
    rig, X, uv, sizes = _scene(T=30)
    uv = uv.copy()
    uv[3, :15] = np.nan  # cam3 sees only the second half ...
    uv[:3, 15:] = np.nan  # ... the others only the first half
    with pytest.raises(PersonCalibrationError, match="camera 'cam3'") as e:
        _calibrate(rig, X, uv, sizes)
    assert e.value.camera == "cam3"
    assert isinstance(e.value, CalibrationError) and isinstance(e.value, ValueError)
    assert "0 keypoints" in str(e.value)


def test_too_few_frames_is_named():
    rig, X, uv, sizes = _scene(T=3)
    with pytest.raises(PersonCalibrationError, match=r"camera 'cam0'.*in 3 frames"):
        _calibrate(rig, X, uv, sizes)


def test_split_rig_is_named():
    rig, X, uv, sizes = _scene(T=30)
    uv = uv.copy()
    uv[[0, 1], 15:] = np.nan
    uv[[2, 3], :15] = np.nan
    with pytest.raises(PersonCalibrationError, match=r"\['cam2', 'cam3'\] never share"):
        _calibrate(rig, X, uv, sizes)


def test_bad_arguments():
    rig, X, uv, sizes = _scene(T=10)
    ones = np.ones(uv.shape[:3])
    with pytest.raises(PersonCalibrationError, match="exactly one scale prior"):
        extrinsics_from_person(uv, ones, rig["K"], rig["dist"], sizes, skeleton=SK)
    with pytest.raises(ValueError, match="scores"):
        extrinsics_from_person(uv, ones[:, :5], rig["K"], rig["dist"], sizes, skeleton=SK,
                               height_mm=1700)
    with pytest.raises(ValueError, match="at least 2"):
        extrinsics_from_person(uv[:1], ones[:1], rig["K"][:1], rig["dist"][:1], sizes[:1],
                               skeleton=SK, height_mm=1700)
    with pytest.raises(ValueError, match="no joint 'lfoot'"):
        extrinsics_from_person(uv, ones, rig["K"], rig["dist"], sizes, skeleton=SK,
                               limb_lengths_mm={"lfoot": 100.0})


def test_offsets_from_essential_recovers_lags():
    rig, X, uv, sizes = _scene(T=60)
    lags = [0, 3, -2, 5]
    tracks, conf = [], []
    for v, k in enumerate(lags):
        # view v's frame i + k shows reference instant i: drop / pad to keep 60 frames
        x = np.full_like(uv[v], np.nan)
        if k >= 0:
            x[k:] = uv[v, : 60 - k]
        else:
            x[:k] = uv[v, -k:]
        tracks.append(x)
        conf.append(np.isfinite(x).all(-1).astype(float))
    off, table = offsets_from_essential(tracks, conf, rig["K"], rig["dist"], max_lag=6)
    assert off.tolist() == lags
    assert np.nanmin(table[1]) < 0.05  # exact projections fit at the right lag


def test_similarity_alignment_and_rodrigues():
    rng = np.random.default_rng(0)
    rig = cameras_to_arrays(ring_rig(4))
    Q = rodrigues(np.array([[0.3, -0.2, 1.1]]))[0]
    s, T = 0.37, np.array([100.0, -40.0, 7.0])
    # the same rig in a world x' = s Q x + T: R' = R Q^T, C' = s Q C + T
    C = -np.einsum("vji,vj->vi", rig["R"], rig["t"])
    R2 = rig["R"] @ Q.T
    t2 = -np.einsum("vij,vj->vi", R2, s * C @ Q.T + T)
    err = compare_rigs(R2, t2, rig["R"], rig["t"])
    assert err.center_mm.max() < 1e-6 and err.angle_deg.max() < 1e-5
    assert err.scale == pytest.approx(1 / s)
    P = rng.normal(size=(10, 3))
    s_, Q_, T_ = similarity_transform(P, 2 * P @ Q.T + 1)
    assert s_ == pytest.approx(2) and np.allclose(Q_, Q) and np.allclose(T_, 1)
    r = rng.normal(size=(5, 3))
    np.testing.assert_allclose(rotation_to_rvec(rodrigues(r)), np.where(
        np.linalg.norm(r, axis=1, keepdims=True) <= np.pi, r, rotation_to_rvec(rodrigues(r))),
        atol=1e-9)


def test_left_right_swaps_of_the_detector_are_fixed():
    rig, X, uv, sizes = _scene(T=30)
    swapped = uv.copy()
    frames = np.arange(0, 30, 3)  # cam1 labels the legs the wrong way round in 10 frames
    for side in ("hip", "knee", "ankle"):
        a, b = SK.index("l" + side), SK.index("r" + side)
        swapped[1, frames, a], swapped[1, frames, b] = uv[1, frames, b], uv[1, frames, a]
    res = _calibrate(rig, X, swapped, sizes)
    assert res.swaps == len(frames)  # one (camera, instant, legs) group each
    err = compare_rigs(res.R, res.t, rig["R"], rig["t"])
    assert err.center_mm.max() < 0.5 and res.outliers == 0
    no_fix = _calibrate(rig, X, swapped, sizes, fix_swaps=False)
    assert no_fix.swaps == 0 and no_fix.outliers > 0
