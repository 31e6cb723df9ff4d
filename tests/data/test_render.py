"""Tests of the capsule body, the ray-cast renderer and joint visibility."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imupose.errors import ShapeError
from imupose.geometry.camera import crop_affine, project_points, root_box, world_to_camera
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.body import (
    BodyShape,
    build_capsules,
    own_capsules,
    point_segment_distance,
    segment_segment_distance,
)
from imupose.synthetic.render import (
    RenderConfig,
    cast_rays,
    joint_visibility,
    ray_capsule_distance,
    raycast_view,
    render_views,
)

# A standing person, z up, left side at +x (so facing -y: forward = left x up).
STANDING = np.array([
    [0, 0, 950], [-100, 0, 930], [-110, 0, 500], [-120, 0, 80], [100, 0, 930],
    [110, 0, 500], [120, 0, 80], [0, 0, 1150], [0, 0, 1500], [0, 0, 1700],
    [180, 0, 1450], [300, 0, 1180], [380, -50, 950], [-180, 0, 1450], [-300, 0, 1180],
    [-380, -50, 950],
], dtype=np.float64)


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack((x, y, z))
    return R, -R @ eye


def rig(eyes, target=(0.0, 0.0, 1100.0), f=1000.0, size=(1000, 1000), dist=None):
    Rs, ts = zip(*(look_at(e, target) for e in eyes))
    V = len(eyes)
    K = np.tile(np.array([[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1]]),
                (V, 1, 1))
    d = np.zeros((V, 5)) if dist is None else np.tile(np.asarray(dist, float), (V, 1))
    return K, d, np.stack(Rs), np.stack(ts)


def crops(joints, K, R, t, out_size):
    c, s = root_box(joints[SK.root], K, R, t)
    return crop_affine(c, s, out_size)


def arm_behind_back():
    """The right arm reaches behind the back (+y): elbow and wrist hidden from the front."""
    j = STANDING.copy()
    j[SK.index("relbow")] = (-150, 230, 1220)
    j[SK.index("rwrist")] = (0, 240, 1080)
    return j


FRONT, BACK, SIDE_L = (0, -4000, 1100), (0, 4000, 1100), (4000, 0, 1100)


# --------------------------------------------------------------------------- geometry kernels


def _segment_distance_naive(p0, p1, q0, q1, n=401):
    s = np.linspace(0, 1, n)
    P = p0 + s[:, None] * (p1 - p0)
    Q = q0 + s[:, None] * (q1 - q0)
    return np.linalg.norm(P[:, None] - Q[None], axis=-1).min()


def test_segment_segment_distance_matches_brute_force():
    rng = np.random.default_rng(1)
    for trial in range(40):
        p0, p1, q0, q1 = rng.normal(0, 1, (4, 3))
        if trial % 4 == 1:
            q1 = q0.copy()  # a point (sphere capsule)
        if trial % 4 == 2:
            q1 = q0 + 0.7 * (p1 - p0)  # parallel
        if trial % 4 == 3:
            p1 = p0.copy()
        got = segment_segment_distance(*(torch.tensor(v) for v in (p0, p1, q0, q1))).item()
        assert got == pytest.approx(_segment_distance_naive(p0, p1, q0, q1), abs=5e-3)
        assert got <= _segment_distance_naive(p0, p1, q0, q1) + 1e-9


def _ray_capsule_naive(o, d, a, b, r, s_lo=2.0, s_hi=8.0, n=6001):
    """First sample along each ray (P rays) inside the capsule; inf if none."""
    s = np.linspace(s_lo, s_hi, n)
    pts = torch.tensor(o + s[None, :, None] * d[:, None, :])  # (P, n, 3)
    dist = point_segment_distance(pts, torch.tensor(a), torch.tensor(b)).numpy()  # (P, n)
    inside = dist <= r
    first = np.where(inside.any(1), s[np.argmax(inside, axis=1)], np.inf)
    return first


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_ray_capsule_distance_matches_ray_marching(dtype):
    rng = np.random.default_rng(2)
    o = np.array([0.0, 0.0, -5.0])
    a = np.array([[-0.5, 0.2, 0.0], [0.3, -0.3, 0.5], [0.0, 0.0, 1.0]])
    b = np.array([[0.6, -0.1, 0.3], [0.3, 0.4, 0.5], [0.0, 0.0, 1.0]])  # last: a sphere
    r = np.array([0.3, 0.2, 0.4])
    d = rng.normal(0, 0.12, (60, 3)) + [0, 0, 1]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = ray_capsule_distance(*(torch.tensor(v, dtype=dtype) for v in (o[None], d, a, b, r)))
    assert got.dtype == dtype and got.shape == (60, 3)
    for c in range(3):
        want = _ray_capsule_naive(o, d, a[c], b[c], r[c])
        hit = np.isfinite(want)
        assert hit.sum() > 5  # the test exercises hits, not only misses
        assert np.array_equal(np.isfinite(got[:, c].numpy()), hit)
        # The first inside sample lies at most one step (1e-3) past the true hit.
        err = want[hit] - got[hit, c].double().numpy()
        assert (err > -1e-4).all() and (err < 1.1e-3 + 1e-4).all()


def test_depth_of_a_sphere_is_analytic():
    """A sphere of radius r at camera depth Z: depth = Z - r at the centre, exact elsewhere."""
    K, dist, R, t = rig([(0, -3000, 1000)], target=(0, 0, 1000), f=800, size=(101, 81),
                       dist=(-0.2, 0.05, 0.001, -0.001, 0.0))
    centre = torch.tensor([[0.0, 0.0, 1000.0]])
    r = torch.tensor([250.0])
    A = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    for dtype in (torch.float32, torch.float64):
        out = raycast_view(centre, centre, r, *(torch.tensor(v) for v in (K[0], dist[0], R[0],
                                                                        t[0], A)), (101, 81),
                           dtype=dtype)
        depth = out["depth"].reshape(81, 101).numpy()
        # The principal point's ray goes through the centre (no distortion there).
        assert depth[40, 50] == pytest.approx(3000 - 250, abs=1e-2)
        # Every pixel: analytic ray-sphere intersection in the camera frame.
        from imupose.geometry.camera import pixel_to_normalized
        xx, yy = np.meshgrid(np.arange(101.0), np.arange(81.0))
        xy = pixel_to_normalized(np.stack((xx.ravel(), yy.ravel()), -1), K[0], dist[0])
        ray = np.concatenate((xy, np.ones((len(xy), 1))), 1)
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        c_cam = np.array([0.0, 0.0, 3000.0])
        bq = ray @ c_cam
        disc = bq**2 - c_cam @ c_cam + 250.0**2
        s = bq - np.sqrt(np.where(disc >= 0, disc, np.nan))
        want = np.where(disc >= 0, s * ray[:, 2], np.inf).reshape(81, 101)
        hit = np.isfinite(want)
        assert hit.sum() > 500
        assert np.array_equal(np.isfinite(depth), hit)
        np.testing.assert_allclose(depth[hit], want[hit], atol=0.05)


def test_depth_of_a_horizontal_capsule_is_analytic():
    """Capsule along the camera's x axis at depth Z: lateral depth solves y^2 + (z-Z)^2 = r^2."""
    K, dist, R, t = rig([(0, -4000, 1000)], target=(0, 0, 1000), f=600, size=(64, 48))
    a, b = torch.tensor([[-400.0, 0, 1000]]), torch.tensor([[400.0, 0, 1000]])
    r = torch.tensor([120.0])
    A = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    out = raycast_view(a, b, r, *(torch.tensor(v) for v in (K[0], dist[0], R[0], t[0], A)),
                       (64, 48))
    depth = out["depth"].reshape(48, 64).numpy()
    xx, yy = np.meshgrid(np.arange(64.0), np.arange(48.0))
    ray = np.stack(((xx - 31.5) / 600, (yy - 23.5) / 600, np.ones_like(xx)), -1)
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    dy, dz, Z = ray[..., 1], ray[..., 2], 4000.0
    # (s dy)^2 + (s dz - Z)^2 = r^2, smaller root.
    qa, qb, qc = dy**2 + dz**2, -2 * Z * dz, Z**2 - 120.0**2
    s = (-qb - np.sqrt(np.maximum(qb**2 - 4 * qa * qc, 0))) / (2 * qa)
    x_hit = s * ray[..., 0]
    lateral = (qb**2 - 4 * qa * qc >= 0) & (np.abs(x_hit) <= 400)
    assert lateral.sum() > 200
    np.testing.assert_allclose(depth[lateral], (s * dz)[lateral], atol=0.05)
    assert np.isinf(depth[0, 0]) and np.isinf(depth[-1, -1])


# --------------------------------------------------------------------------- visibility


def test_arm_behind_torso_is_occluded_from_the_front_only():
    j = arm_behind_back()
    K, dist, R, t = rig([FRONT, BACK])
    vis = joint_visibility(j[None], K, dist, R, t)[0]  # (V, J)
    for name in ("relbow", "rwrist"):
        assert not vis[0, SK.index(name)], f"{name} should be hidden from the front"
        assert vis[1, SK.index(name)], f"{name} should be visible from the back"
    # The rest of the body is visible from both sides (joints sit inside their limbs).
    others = [k for k in range(SK.num_joints) if SK.joint_names[k] not in ("relbow", "rwrist")]
    assert vis[:, others].all()


def test_far_side_is_hidden_from_the_side():
    K, dist, R, t = rig([SIDE_L])
    vis = joint_visibility(STANDING[None], K, dist, R, t)[0, 0]
    # The near arm hangs beside the belly and hides it; the midline root is seen through
    # the pelvis (own parts), the far hip behind the near one is not.
    for name in ("relbow", "rshoulder", "rwrist", "rhip", "rknee", "belly"):
        assert not vis[SK.index(name)]
    for name in ("lelbow", "lwrist", "lshoulder", "head", "root"):
        assert vis[SK.index(name)]


def test_visibility_agrees_with_depth_ordering_of_the_rendered_frame():
    """In the rendered depth map, an occluded joint's pixel lies in front of the joint and
    shows another part; a visible joint's pixel shows a capsule that contains it."""
    j = arm_behind_back()
    K, dist, R, t = rig([FRONT, BACK], size=(1000, 1000))
    A = crops(j, K, R, t, (96, 96))
    res = render_views(j, K, dist, R, t, A, (96, 96), np.random.default_rng(0))
    z = world_to_camera(j, R, t)[..., 2]  # (V, J)
    inside = own_capsules(torch.tensor(j), build_capsules(torch.tensor(j))).numpy()  # (J, C)
    for v in range(2):
        for k in (SK.index("relbow"), SK.index("rwrist")):
            x, y = np.round(res.joints_2d[v, k]).astype(int)
            part = res.part_id[v, y, x]
            if res.visibility[v, k]:
                assert inside[k, part]
            else:
                assert not inside[k, part]
                assert res.depth[v, y, x] < z[v, k] - 50


def _random_poses(n, rng):
    """Standing pose with random arm and leg swings (most occlusions come from the arms)."""
    poses = np.repeat(STANDING[None], n, 0)
    for side in ("l", "r"):
        s, e, w = (SK.index(side + p) for p in ("shoulder", "elbow", "wrist"))
        upper = rng.normal(0, 1, (n, 3))
        upper /= np.linalg.norm(upper, axis=1, keepdims=True)
        fore = rng.normal(0, 1, (n, 3))
        fore /= np.linalg.norm(fore, axis=1, keepdims=True)
        poses[:, e] = poses[:, s] + 290 * upper
        poses[:, w] = poses[:, e] + 250 * fore
        k, a = SK.index(side + "knee"), SK.index(side + "ankle")
        swing = rng.uniform(-0.6, 0.6, n)
        poses[:, k, 1] = poses[:, k, 1] + 430 * np.sin(swing)
        poses[:, a, 1] = poses[:, k, 1] + 420 * np.sin(swing * 0.5)
    return poses


def _visibility_naive(joints, centres, shape, margin, n=400):
    """Oracle: sample points along camera->joint; hidden if one lies inside a capsule,
    shrunk by the margin, that is not the joint's own."""
    x = torch.tensor(joints)
    caps = build_capsules(x, shape)
    N, J = joints.shape[:2]
    out = np.ones((N, len(centres), J), bool)
    s = torch.linspace(0, 1, n, dtype=torch.float64)
    for i in range(N):
        own = own_capsules(x[i], build_capsules(x[i], shape))  # (J, C)
        for v, c in enumerate(centres):
            c = torch.tensor(c, dtype=torch.float64)
            pts = c + s[:, None, None] * (x[i][None] - c)  # (n, J, 3)
            d = point_segment_distance(pts[..., None, :], caps.a[i], caps.b[i])  # (n, J, C)
            deep = (d < caps.radius - margin).any(0) & ~own  # (J, C)
            out[i, v] = ~deep.any(-1)
    return out


def test_joint_visibility_matches_naive_oracle():
    rng = np.random.default_rng(3)
    poses = _random_poses(8, rng)
    eyes = [FRONT, BACK, SIDE_L, (-3000, -3000, 2500)]
    K, dist, R, t = rig(eyes)
    fast = joint_visibility(poses, K, dist, R, t, chunk=5)
    slow = _visibility_naive(poses, np.array(eyes, float), BodyShape(), 10.0)
    # The oracle samples the segment, so it can miss a cut shallower than its step.
    assert (fast == slow).mean() > 0.995
    assert 0.02 < 1 - fast.mean() < 0.5  # the random poses do produce occlusions


def test_joint_visibility_dtypes_shapes_and_errors():
    rng = np.random.default_rng(4)
    poses = _random_poses(6, rng)
    K, dist, R, t = rig([FRONT, SIDE_L, BACK])
    v64 = joint_visibility(poses, K, dist, R, t)
    v32 = joint_visibility(torch.tensor(poses, dtype=torch.float32), K, dist, R, t)
    assert v64.shape == (6, 3, SK.num_joints) and v64.dtype == bool
    assert (v64 == v32).mean() > 0.99
    # Outside the image: a camera looking away sees nothing.
    K2, d2, R2, t2 = rig([(0, -4000, 1100)], target=(0, -8000, 1100))
    assert not joint_visibility(poses, K2, d2, R2, t2, image_size=(1000, 1000)).any()
    with pytest.raises(ShapeError):
        joint_visibility(poses[:, :5], K, dist, R, t)
    with pytest.raises(ShapeError):
        joint_visibility(poses, K[:2], dist, R, t)


def test_rendered_depth_ordering_agrees_with_visibility_on_random_poses():
    """At each joint's pixel of the rendered frame: a visible joint shows one of its own
    parts; an occluded one shows a surface in front of the joint by more than the joint's
    own depth below its capsules' surface (max over containing capsules of r - distance to
    the axis). Statistical, because pixel centres are not exactly on the joint's ray and
    overlapping capsules make the first-hit part ambiguous within the trunk."""
    rng = np.random.default_rng(5)
    poses = _random_poses(4, rng)
    K, dist, R, t = rig([FRONT, SIDE_L, (-3000, 3000, 2000)])
    counts = {True: [0, 0], False: [0, 0]}
    for j in poses:
        A = crops(j, K, R, t, (80, 80))
        res = render_views(j, K, dist, R, t, A, (80, 80), rng,
                           RenderConfig(background=False, noise_std=0))
        x = torch.tensor(j)
        caps = build_capsules(x)
        own = own_capsules(x, caps).numpy()  # (J, C)
        local_depth = (caps.radius - point_segment_distance(x[:, None], caps.a[None],
                                                            caps.b[None])).amax(-1).numpy()
        z = world_to_camera(j, R, t)[..., 2]  # (V, J)
        for v in range(3):
            for k in range(SK.num_joints):
                px, py = np.round(res.joints_2d[v, k]).astype(int)
                part, depth = res.part_id[v, py, px], res.depth[v, py, px]
                visible = bool(res.visibility[v, k])
                ok = own[k, part] if visible else z[v, k] - depth > local_depth[k]
                counts[visible][0] += int(ok)
                counts[visible][1] += 1
    assert counts[False][1] >= 10 and counts[True][1] >= 100
    assert counts[True][0] / counts[True][1] > 0.95
    assert counts[False][0] / counts[False][1] > 0.9


# --------------------------------------------------------------------------- rendering


def _frame(out_size=(64, 48), seed=0, config=None):
    K, dist, R, t = rig([FRONT, SIDE_L, BACK, (-3000, -3000, 2500)],
                        dist=(-0.1, 0.02, 0.0005, 0.0005, 0.0))
    A = crops(STANDING, K, R, t, out_size)
    return render_views(STANDING, K, dist, R, t, A, out_size, np.random.default_rng(seed),
                        config), (K, dist, R, t, A)


def test_render_shapes_dtypes_and_non_square_crops():
    res, (K, dist, R, t, A) = _frame((64, 48))
    assert res.images.shape == (4, 48, 64, 3) and res.images.dtype == np.uint8
    assert res.depth.shape == (4, 48, 64) and res.depth.dtype == np.float32
    assert res.part_id.shape == (4, 48, 64) and res.visibility.shape == (4, SK.num_joints)
    body = np.isfinite(res.depth)
    assert np.array_equal(body, res.part_id >= 0)
    assert 0.03 < body.mean() < 0.6
    # The root's pixel (x = column, y = row) shows the trunk at a depth within the trunk's
    # half-width in front of the root: catches transposed images.
    z_root = world_to_camera(STANDING[:1], R, t)[:, 0, 2]
    for v in range(4):
        x, y = np.round(res.joints_2d[v, SK.root]).astype(int)
        assert res.part_names[res.part_id[v, y, x]] in ("torso", "pelvis", "lflank", "rflank")
        assert z_root[v] - 250 < res.depth[v, y, x] < z_root[v]
    # The crops follow the projection: the projected joints fall on the body.
    uv = project_points(STANDING, K, dist, R, t, A)  # (V, J, 2)
    np.testing.assert_allclose(uv, res.joints_2d)
    on_body = [body[v, int(round(y)), int(round(x))] for v in range(4) for x, y in uv[v]]
    assert np.mean(on_body) > 0.95


def test_render_is_deterministic_for_a_seed():
    a, _ = _frame(seed=7)
    b, _ = _frame(seed=7)
    c, _ = _frame(seed=8)
    assert np.array_equal(a.images, b.images) and np.array_equal(a.depth, b.depth)
    assert not np.array_equal(a.images, c.images)
    assert np.array_equal(a.depth, c.depth)  # geometry does not depend on the seed


def test_render_float32_matches_float64():
    a, _ = _frame(config=RenderConfig(dtype=torch.float32))
    b, _ = _frame(config=RenderConfig(dtype=torch.float64))
    both = np.isfinite(a.depth) & np.isfinite(b.depth)
    assert (a.part_id == b.part_id).mean() > 0.998
    np.testing.assert_allclose(a.depth[both], b.depth[both], atol=0.5)


def test_shading_shows_depth_and_sides_have_colours():
    res, _ = _frame((96, 96), config=RenderConfig(background=False, noise_std=0,
                                                  texture_contrast=0))
    img = res.images[0].astype(float)
    names = res.part_names
    left = np.isin(res.part_id[0], [names.index(n) for n in ("lthigh", "lcalf")])
    right = np.isin(res.part_id[0], [names.index(n) for n in ("rthigh", "rcalf")])
    # Left parts blue-ish, right parts red-ish.
    assert img[left][:, 2].mean() > img[left][:, 0].mean() + 30
    assert img[right][:, 0].mean() > img[right][:, 2].mean() + 30
    # Lambert: the thigh is darker at its silhouette than on its axis.
    thigh = res.part_id[0] == names.index("lthigh")
    brightness = img.sum(-1)
    row = np.flatnonzero(thigh.any(1))[len(np.flatnonzero(thigh.any(1))) // 2]
    cols = np.flatnonzero(thigh[row])
    assert brightness[row, cols].max() > brightness[row, cols[[0, -1]]].min() + 20


def test_body_shape_sampling_and_capsules():
    s = BodyShape.sample(np.random.default_rng(0))
    assert s != BodyShape() and 30 < s.thigh < 150
    caps = build_capsules(torch.tensor(np.stack([STANDING, STANDING + 100])), s)
    assert caps.a.shape == (2, caps.num, 3) and caps.radius.shape == (caps.num,)
    assert caps.radius[caps.names.index("lthigh")].item() == pytest.approx(s.thigh)
    # Every joint is inside at least one capsule (the premise of joint_visibility).
    d = point_segment_distance(torch.tensor(STANDING)[:, None], caps.a[0][None], caps.b[0][None])
    assert ((d <= caps.radius).any(-1)).all()
    with pytest.raises(ShapeError):
        build_capsules(torch.zeros(5, 3))


def test_cast_rays_reports_background():
    o = torch.zeros(2, 3)
    d = torch.tensor([[0.0, 0, 1], [0, 1.0, 0]])
    s, idx = cast_rays(o, d, torch.tensor([[0.0, 0, 5]]), torch.tensor([[0.0, 0, 5]]),
                       torch.tensor([1.0]))
    assert idx.tolist() == [0, -1] and s[0].item() == pytest.approx(4.0)


def test_tile_culling_loses_no_hit():
    """Culled ray casting equals casting every ray against every capsule."""
    from imupose.synthetic.render import crop_rays

    rng = np.random.default_rng(6)
    j = _random_poses(1, rng)[0]
    K, dist, R, t = rig([(-3000, -3000, 2500)], dist=(-0.2, 0.05, 0.001, 0.0, 0.0))
    A = crops(j, K, R, t, (72, 56))
    caps = build_capsules(torch.tensor(j))
    rig_t = [torch.tensor(v[0]) for v in (K, dist, R, t, A)]
    out = raycast_view(caps.a, caps.b, caps.radius, *rig_t, (72, 56), dtype=torch.float64)
    origin, direction = crop_rays(*rig_t, (72, 56))
    everything = torch.ones(direction.shape[0], caps.num, dtype=torch.bool)
    s, idx = cast_rays(origin, direction, caps.a, caps.b, caps.radius, everything)
    assert (idx >= 0).sum() > 300
    assert torch.equal(out["part"], idx)
    z = s * (direction @ torch.tensor(R[0][2]))
    hit = idx >= 0
    torch.testing.assert_close(out["depth"][hit], z[hit], atol=1e-6, rtol=0)
