"""camera.py against OpenCV on every real Human3.6M camera, round trips, crops, dtypes."""

import cv2
import numpy as np
import pytest
import torch

from imupose.errors import ShapeError
from imupose.geometry.camera import (
    Camera,
    apply_affine,
    cameras_from_arrays,
    cameras_to_arrays,
    crop_affine,
    distort,
    invert_affine,
    pixel_to_normalized,
    pixel_to_ray,
    project_points,
    root_box,
    scale_affine,
    undistort,
    world_to_camera,
)
from imupose.synthetic.camera_rigs import h36m_cameras, look_at, ring_rig

SUBJECTS = ["S1", "S2", "S3", "S4", "S5", "S6", "S7", "S8", "S9", "S10", "S11"]
ALL_H36M = [(s, c) for s in SUBJECTS for c in h36m_cameras(s)]


def points_in_view(cam: Camera, rng, n=2000) -> np.ndarray:
    """``(n, 3)`` world points whose projections fall inside ``cam``'s image, 1.5-9 m deep."""
    W, H = cam.image_size
    uv = rng.uniform([0, 0], [W - 1, H - 1], size=(n, 2))
    xy = pixel_to_normalized(uv, cam.K, cam.dist)
    z = rng.uniform(1500, 9000, size=(n, 1))
    cam_pts = np.concatenate((xy * z, z), axis=1)
    return (cam_pts - cam.t) @ cam.R  # R^T (x_cam - t)


def test_projection_equals_cv2_for_all_real_h36m_cameras():
    rng = np.random.default_rng(0)
    worst = 0.0
    for _, cam in ALL_H36M:
        X = points_in_view(cam, rng)
        ours = cam.project(X)
        rvec = cv2.Rodrigues(cam.R)[0]
        ref = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, cam.t, cam.K, cam.dist)[0]
        worst = max(worst, np.abs(ours - ref.reshape(-1, 2)).max())
    assert len(ALL_H36M) == 44
    assert worst < 1e-6, worst


@pytest.mark.parametrize("cam_index", range(4))
def test_pixel_ray_projection_round_trip_over_the_whole_image(cam_index):
    cam = h36m_cameras("S9")[cam_index]
    W, H = cam.image_size
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    uv = np.stack((u.ravel(), v.ravel()), axis=-1)  # every pixel centre, (W*H, 2)
    origin, direction = cam.pixel_to_ray(uv)
    np.testing.assert_allclose(origin[0], cam.center, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(direction, axis=-1), 1.0, atol=1e-12)
    back = cam.project(origin + 4000.0 * direction)
    err = np.abs(back - uv).max()
    assert err < 1e-6, err


def test_undistort_inverts_distort_and_matches_cv2():
    rng = np.random.default_rng(1)
    cam = h36m_cameras("S1")[0]
    xy = rng.uniform(-0.5, 0.5, size=(500, 2))
    np.testing.assert_allclose(undistort(distort(xy, cam.dist), cam.dist), xy, atol=1e-12)
    uv = rng.uniform(0, 999, size=(500, 2))
    ref = cv2.undistortPoints(
        uv.reshape(-1, 1, 2), cam.K, cam.dist, None, None, None,
        (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-14),
    ).reshape(-1, 2)
    np.testing.assert_allclose(pixel_to_normalized(uv, cam.K, cam.dist), ref, atol=1e-9)


def test_torch_float32_float64_and_numpy_agree():
    rng = np.random.default_rng(2)
    cams = cameras_to_arrays(h36m_cameras("S5"))
    X = rng.uniform(-800, 800, size=(3, 1, 20, 3)) + [0, 0, 900]
    ref = project_points(X, cams["K"], cams["dist"], cams["R"], cams["t"])
    assert isinstance(ref, np.ndarray) and ref.shape == (3, 4, 20, 2)
    t64 = [torch.from_numpy(a) for a in (X, cams["K"], cams["dist"], cams["R"], cams["t"])]
    out64 = project_points(*t64)
    assert out64.dtype == torch.float64
    np.testing.assert_allclose(out64.numpy(), ref, atol=1e-9)
    out32 = project_points(*[a.float() for a in t64])
    assert out32.dtype == torch.float32
    np.testing.assert_allclose(out32.double().numpy(), ref, atol=2e-3)
    uv = torch.from_numpy(ref)
    o32, d32 = pixel_to_ray(uv.float(), *[a.float() for a in t64[1:]])
    o64, d64 = pixel_to_ray(uv, *t64[1:])
    np.testing.assert_allclose(d32.double().numpy(), d64.numpy(), atol=1e-5)
    np.testing.assert_allclose(o32.double().numpy(), o64.numpy(), atol=1e-2)


def test_batched_broadcasting_equals_per_view_loop_and_nan_behind():
    rng = np.random.default_rng(3)
    cams = h36m_cameras("S6")
    arr = cameras_to_arrays(cams)
    X = rng.uniform(-800, 800, size=(2, 5, 1, 7, 3)) + [0, 0, 900]
    out = project_points(X, arr["K"], arr["dist"], arr["R"], arr["t"])  # (2, 5, 4, 7, 2)
    assert out.shape == (2, 5, 4, 7, 2)
    for v, cam in enumerate(cams):
        np.testing.assert_allclose(out[:, :, v], cam.project(X[:, :, 0]), atol=1e-9)
    # Per-frame affines broadcast as well.
    A = crop_affine(np.array([500.0, 500.0]), np.array([400.0, 400.0]), (64, 48))
    with_affine = project_points(X, arr["K"], arr["dist"], arr["R"], arr["t"], A)
    np.testing.assert_allclose(with_affine, apply_affine(out, A), atol=1e-9)
    # A point behind the camera projects to NaN.
    behind = 2 * cams[0].center - np.array([0, 0, 900.0])  # mirror of the scene
    assert np.isnan(cams[0].project(behind[None])).all()


def test_projection_gradcheck_float64():
    cams = cameras_to_arrays(h36m_cameras("S9"))
    X = torch.tensor([[[100.0, -200.0, 900.0], [-300.0, 50.0, 1500.0]]], dtype=torch.float64,
                     requires_grad=True)
    K, dist, R, t = (torch.from_numpy(cams[k]) for k in ("K", "dist", "R", "t"))
    dist = dist.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x, d: project_points(x, K, d, R, t), (X, dist))


def test_crop_affine_pixel_centre_convention():
    c = np.array([412.0, 377.0])
    box = np.array([300.0, 300.0])
    A = crop_affine(c, box, (64, 64))
    # Box edges map to -0.5 and W - 0.5, the centre to (W - 1) / 2.
    edges = np.array([[c[0] - 150, c[1] - 150], [c[0] + 150, c[1] + 150], c])
    np.testing.assert_allclose(apply_affine(edges, A), [[-0.5, -0.5], [63.5, 63.5], [31.5, 31.5]])
    # A wide box is grown in height to the crop's aspect ratio (never shrunk).
    A = crop_affine(c, np.array([200.0, 100.0]), (48, 64))  # out W=48, H=64
    w_eff = max(200.0, 100.0 * 48 / 64)
    h_eff = w_eff * 64 / 48
    corners = np.array([[c[0] - w_eff / 2, c[1] - h_eff / 2], [c[0] + w_eff / 2, c[1] + h_eff / 2]])
    np.testing.assert_allclose(apply_affine(corners, A), [[-0.5, -0.5], [47.5, 63.5]])
    A = crop_affine(c, np.array([100.0, 200.0]), (48, 64))  # tall box: width grows
    corners = np.array([[c[0] - 75, c[1] - 100], [c[0] + 75, c[1] + 100]])
    np.testing.assert_allclose(apply_affine(corners, A), [[-0.5, -0.5], [47.5, 63.5]])


def test_scale_and_invert_affine_round_trips():
    rng = np.random.default_rng(4)
    c = rng.uniform(300, 700, size=(5, 2))
    box = rng.uniform(200, 600, size=(5, 2))
    # Crop to 256x192 then resize to 64x48 == crop straight to 64x48.
    A_img = crop_affine(c, box, (192, 256))
    np.testing.assert_allclose(scale_affine(A_img, (192, 256), (48, 64)),
                               crop_affine(c, box, (48, 64)), atol=1e-12)
    A = crop_affine(c, box, (64, 64))
    p = rng.uniform(0, 1000, size=(5, 9, 2))
    np.testing.assert_allclose(apply_affine(apply_affine(p, A), invert_affine(A)), p, atol=1e-9)
    np.testing.assert_allclose(invert_affine(invert_affine(A)), A, atol=1e-12)
    # Heatmap pixels map back through the affine to the same normalised coordinates.
    cam = h36m_cameras("S9")[1]
    uv = rng.uniform(0, 999, size=(9, 2))
    A1 = A[0]
    np.testing.assert_allclose(
        pixel_to_normalized(apply_affine(uv, A1), cam.K, cam.dist, A1),
        pixel_to_normalized(uv, cam.K, cam.dist), atol=1e-12,
    )


def test_root_box_matches_hand_computation():
    cam = h36m_cameras("S9")[2]
    root = np.array([150.0, -320.0, 920.0])
    X, Y, Z = cam.R @ root + cam.t
    fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
    center, size = root_box(root, cam.K, cam.R, cam.t)
    # Corners (X -/+ 1000, Y -/+ 1000, Z) projected without distortion.
    u0, u1 = fx * (X - 1000) / Z + cx, fx * (X + 1000) / Z + cx
    v0, v1 = fy * (Y - 1000) / Z + cy, fy * (Y + 1000) / Z + cy
    np.testing.assert_allclose(center, [(u0 + u1) / 2, (v0 + v1) / 2], atol=1e-9)
    np.testing.assert_allclose(size, [2000 * fx / Z, 2000 * fy / Z], atol=1e-9)
    c2, s2 = root_box(root, cam.K, cam.R, cam.t, box_mm=1000)
    np.testing.assert_allclose(s2, size / 2, atol=1e-9)


def test_camera_validation_and_array_round_trip():
    cams = h36m_cameras("S1")
    back = cameras_from_arrays(**cameras_to_arrays(cams), image_sizes=[c.image_size for c in cams],
                               names=[c.name for c in cams])
    for a, b in zip(cams, back):
        assert a.name == b.name and a.image_size == b.image_size
        np.testing.assert_array_equal(a.R, b.R)
        c = Camera.from_dict(a.to_dict())
        np.testing.assert_array_equal(c.K, a.K)
        np.testing.assert_array_equal(c.t, a.t)
    with pytest.raises(ShapeError, match="rotation"):
        Camera(np.eye(3), np.zeros(5), np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ShapeError, match="focal"):
        Camera(np.diag([0.0, 1.0, 1.0]), np.zeros(5), np.eye(3), np.zeros(3))
    # Four coefficients (k1 k2 p1 p2) are padded with k3 = 0.
    assert Camera(np.eye(3), [0.1, 0.2, 0.0, 0.0], np.eye(3), np.zeros(3)).dist.shape == (5,)


def test_look_at_and_ring_rig():
    R, t = look_at(np.array([4000.0, 0, 1500]), np.array([0.0, 0, 1000]))
    cam_target = R @ np.array([0.0, 0, 1000]) + t
    np.testing.assert_allclose(cam_target[:2], 0, atol=1e-9)  # on the optical axis
    assert cam_target[2] > 0
    up = R @ np.array([0.0, 0, 1.0])
    assert up[1] < 0  # world up points to image up (camera y is down)
    for cam in ring_rig(5, image_size=(640, 480)):
        uv = cam.project(np.array([[0.0, 0, 1000]]))[0]
        np.testing.assert_allclose(uv, [319.5, 239.5], atol=1e-9)
    with pytest.raises(ShapeError):
        look_at(np.zeros(3), np.array([0, 0, 1.0]))
    # world_to_camera of the camera centre is the camera origin.
    cam = ring_rig(3)[1]
    np.testing.assert_allclose(world_to_camera(cam.center[None], cam.R, cam.t), 0, atol=1e-9)
