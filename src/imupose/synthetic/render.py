r"""Ray-cast renderer of the capsule body (:mod:`imupose.synthetic.body`) and joint visibility.

Every crop pixel is back-projected through the one camera model
(:func:`imupose.geometry.camera.pixel_to_ray` with the image -> crop affine, distortion
included) and intersected analytically with every capsule, vectorised over pixels x
capsules (culled per 8x8 tile of pixels against each capsule's bounding sphere). For a
ray ``x(s) = o + s d`` (``|d| = 1``) and a capsule ``a -> b`` of radius
``r``, axis ``u = (b - a) / L``, ``w = o - a``::

    lateral surface:  (1 - (d.u)^2) s^2 + 2 (w.d - (w.u)(d.u)) s + |w|^2 - (w.u)^2 - r^2 = 0,
                      kept where 0 <= w.u + s d.u <= L
    end caps:         s^2 + 2 (w.d) s + |w|^2 - r^2 = 0   (and the same about b)

The capsule's first hit is the smallest positive root of the three; a pixel shows the
capsule with the smallest first hit. Depth is camera-frame ``z = s (R d)_z`` (mm), ``inf``
on the background. Shading is Lambertian with the normal ``n = unit(x - closest point on
the axis)``, lit from the camera plus a key light, so depth shows in the image.

Visibility (:func:`joint_visibility`): joint ``j`` is occluded in a view when the segment
camera centre -> joint passes through a capsule that is not one of the joint's own, deeper
than ``margin_mm`` (distance between the segment and the capsule's axis
``< r - margin_mm``). A joint lies inside its own limbs' capsules (and possibly the
torso's), so those never occlude it: one sees their surface over the joint, which is
where an annotator would click (:func:`imupose.synthetic.body.own_capsules` has the rule).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from imupose.errors import ShapeError, check_shape
from imupose.geometry.camera import pixel_to_ray, project_points, world_to_camera
from imupose.skeleton import TOTALCAPTURE16, Skeleton
from imupose.synthetic.body import (
    CENTRE,
    LEFT,
    BodyShape,
    Capsules,
    build_capsules,
    own_capsules,
    segment_segment_distance,
)

# Rays start this far (mm) before their closest approach to the root: it keeps the
# quadratics well conditioned in float32 and bounds the body (arms up reach < 1.5 m).
_BODY_REACH_MM = 2500.0


@dataclass(frozen=True)
class RenderConfig:
    """How :func:`render_views` draws a frame.

    Attributes:
        shape: the body's radii (sample one per clip with :meth:`BodyShape.sample`).
        background: random backgrounds (gradient, noise, shapes); ``False`` gives flat grey.
        num_shapes: (min, max) random background shapes (discs, boxes).
        num_distractors: (min, max) limb-like shaded bars in body colours.
        noise_std: Gaussian pixel noise, in 0..255 grey levels.
        ambient: ambient light fraction; the rest is Lambertian.
        texture_contrast: amplitude of the stripes/checks on the body, 0..1.
        colour_jitter: standard deviation of the random change of body colours.
        occlusion_margin_mm: see :func:`joint_visibility`.
        dtype: torch dtype of the ray-capsule arithmetic.
    """

    shape: BodyShape = field(default_factory=BodyShape)
    background: bool = True
    num_shapes: tuple[int, int] = (3, 8)
    num_distractors: tuple[int, int] = (1, 4)
    noise_std: float = 3.0
    ambient: float = 0.3
    texture_contrast: float = 0.25
    colour_jitter: float = 0.08
    occlusion_margin_mm: float = 10.0
    dtype: torch.dtype = torch.float32


@dataclass
class RenderResult:
    """Output of :func:`render_views` for one frame.

    Attributes:
        images: ``(V, H, W, 3)`` uint8 RGB crops.
        depth: ``(V, H, W)`` float32 camera-frame z, mm; ``inf`` on the background.
        part_id: ``(V, H, W)`` int32 capsule index into ``part_names``, ``-1`` background.
        visibility: ``(V, J)`` bool: not occluded by the body (:func:`joint_visibility`
            with the config's shape and margin; image bounds are not checked).
        joints_2d: ``(V, J, 2)`` float64 joints projected to crop pixels ``(x, y)``.
        part_names: the capsules' names.
    """

    images: np.ndarray
    depth: np.ndarray
    part_id: np.ndarray
    visibility: np.ndarray
    joints_2d: np.ndarray
    part_names: tuple[str, ...]


# --------------------------------------------------------------------------- ray casting


def _ray_capsule_pairs(
    o: torch.Tensor, d: torch.Tensor, a: torch.Tensor, b: torch.Tensor, r: torch.Tensor
) -> torch.Tensor:
    """First-hit ray parameter for ``M`` (ray, capsule) pairs: ``(M, 3)`` x4, ``(M,)``."""
    inf = torch.full((), math.inf, dtype=o.dtype, device=o.device)
    ab = b - a
    length = ab.norm(dim=-1)  # (M,)
    u = ab / length.clamp_min(1e-9).unsqueeze(-1)  # (M, 3); zero for spheres
    r2 = r * r
    w = o - a  # (M, 3)
    wd = (w * d).sum(-1)
    ww = (w * w).sum(-1)
    du = (d * u).sum(-1)
    wu = (w * u).sum(-1)
    qa = 1 - du * du
    qb = wd - wu * du
    disc = qb * qb - qa * (ww - wu * wu - r2)
    s_cyl = (-qb - disc.clamp_min(0).sqrt()) / qa.clamp_min(1e-12)
    axial = wu + s_cyl * du
    ok = (disc >= 0) & (qa > 1e-9) & (axial >= 0) & (axial <= length) & (s_cyl > 0)
    best = torch.where(ok, s_cyl, inf)
    # End caps: the sphere about a (w = o - a) and about b (o - b = w - ab).
    wb = w - ab
    for e_d, e_e in ((wd, ww), ((wb * d).sum(-1), (wb * wb).sum(-1))):
        disc_e = e_d * e_d - e_e + r2
        s_e = -e_d - disc_e.clamp_min(0).sqrt()
        best = torch.minimum(best, torch.where((disc_e >= 0) & (s_e > 0), s_e, inf))
    return best


def ray_capsule_distance(
    origin: torch.Tensor, direction: torch.Tensor, a: torch.Tensor, b: torch.Tensor,
    radius: torch.Tensor, candidate: torch.Tensor | None = None,
) -> torch.Tensor:
    """Distance along each ray to its first hit with each capsule.

    Rays are first culled against each capsule's bounding sphere (centre ``(a + b) / 2``,
    radius ``|b - a| / 2 + r``); only the surviving (ray, capsule) pairs are solved.

    Args:
        origin: ``(P, 3)`` (or ``(1, 3)``) ray origins, outside the capsules.
        direction: ``(P, 3)`` unit directions.
        a, b: ``(C, 3)`` capsule axis end points (``a == b``: a sphere).
        radius: ``(C,)``.
        candidate: optional ``(P, C)`` bool superset of the pairs that can hit (e.g. from
            :func:`_tile_candidates`); replaces the per-ray bounding-sphere cull.
    Returns:
        ``(P, C)`` ray parameter ``s > 0`` of the first hit, ``inf`` where the ray misses.
    """
    P, C = direction.shape[0], a.shape[0]
    origin = origin.expand(P, 3)
    if candidate is None:
        mid = (a + b) / 2  # (C, 3)
        bound = (b - a).norm(dim=-1) / 2 + radius  # (C,)
        # Squared distance from each bounding-sphere centre to each ray, by matmuls.
        od = (origin * direction).sum(-1, keepdim=True)  # (P, 1)
        md = od - direction @ mid.T  # (P, C) (o - m).d
        mm = (origin * origin).sum(-1, keepdim=True) - 2 * origin @ mid.T + (mid * mid).sum(-1)
        candidate = (mm - md * md <= bound * bound) & (md < bound)  # (P, C)
    p_idx, c_idx = candidate.nonzero(as_tuple=True)  # (M,), (M,)
    out = torch.full((P, C), math.inf, dtype=direction.dtype, device=direction.device)
    if p_idx.numel():
        out[p_idx, c_idx] = _ray_capsule_pairs(
            origin[p_idx], direction[p_idx], a[c_idx], b[c_idx], radius[c_idx]
        )
    return out


def cast_rays(
    origin: torch.Tensor, direction: torch.Tensor, capsules_a: torch.Tensor,
    capsules_b: torch.Tensor, radius: torch.Tensor, candidate: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """First capsule hit by each ray: ``(P,)`` distance (``inf``: none) and index (``-1``)."""
    s = ray_capsule_distance(origin, direction, capsules_a, capsules_b, radius,
                             candidate)  # (P, C)
    s_min, idx = s.min(dim=-1)
    return s_min, torch.where(torch.isfinite(s_min), idx, torch.full_like(idx, -1))


_TILE = 8  # pixels per side of the culling tiles


def _tile_candidates(
    apex: torch.Tensor, direction: torch.Tensor, out_size: tuple[int, int],
    a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor,
) -> torch.Tensor:
    """``(P, C)`` bool: pixels whose ``_TILE`` x ``_TILE`` tile's ray cone meets a capsule's
    bounding sphere (conservative, so no hit is lost).

    The cone of a tile has its apex at the camera centre, the normalised mean of the
    tile's ray directions as axis and the largest angle to a member ray as half-angle
    ``alpha``; a sphere (centre ``c``, radius ``R``) can touch it only if, with ``v = c -
    apex``, ``t = v.axis`` and ``p = |v - t axis|``: ``p <= t tan(alpha) + R / cos(alpha)``.

    Args:
        apex: ``(1, 3)`` camera centre; direction: ``(H*W, 3)`` unit rays, row-major.
        a, b, radius: capsules ``(C, 3)``, ``(C, 3)``, ``(C,)`` in the apex's frame.
    """
    W, H = out_size
    rows = torch.arange(H, device=direction.device) // _TILE
    cols = torch.arange(W, device=direction.device) // _TILE
    ntx = (W + _TILE - 1) // _TILE
    tile = (rows[:, None] * ntx + cols[None, :]).reshape(-1)  # (P,) tile of each pixel
    T = int(tile.max()) + 1
    axis = torch.zeros(T, 3, dtype=direction.dtype, device=direction.device)
    axis.index_add_(0, tile, direction)
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)  # (T, 3)
    cos_member = (direction * axis[tile]).sum(-1)  # (P,)
    cos_a = torch.full((T,), 1.0, dtype=direction.dtype, device=direction.device)
    cos_a = cos_a.scatter_reduce(0, tile, cos_member, reduce="amin").clamp(1e-3, 1.0)
    tan_a = (1 - cos_a * cos_a).clamp_min(0).sqrt() / cos_a  # (T,)
    centre = (a + b) / 2 - apex  # (C, 3)
    bound = (b - a).norm(dim=-1) / 2 + radius + 1.0  # (C,) with 1 mm slack
    t = axis @ centre.T  # (T, C)
    perp = ((centre * centre).sum(-1) - t * t).clamp_min(0).sqrt()  # (T, C)
    hit = (perp <= t * tan_a[:, None] + bound / cos_a[:, None]) & (t > -bound)
    return hit[tile]  # (P, C)


def crop_rays(
    K: torch.Tensor, dist: torch.Tensor, R: torch.Tensor, t: torch.Tensor,
    affine: torch.Tensor, out_size: tuple[int, int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """World rays of every crop pixel of one view, distortion included.

    Args:
        K ``(3, 3)``, dist ``(5,)``, R ``(3, 3)``, t ``(3,)``, affine ``(2, 3)`` image -> crop.
        out_size: crop ``(W, H)``.
    Returns:
        ``origin`` ``(1, 3)`` and unit ``direction`` ``(H*W, 3)``, row-major pixels
        (pixel ``(x, y)`` is row ``y * W + x``), in ``K``'s dtype.
    """
    W, H = out_size
    cols, rows = torch.meshgrid(
        torch.arange(W, dtype=K.dtype), torch.arange(H, dtype=K.dtype), indexing="xy"
    )
    pixels = torch.stack((cols.reshape(-1), rows.reshape(-1)), dim=-1)  # (H*W, 2) (x, y)
    return pixel_to_ray(pixels, K, dist, R, t, affine=affine)


def raycast_view(
    capsules_a: torch.Tensor, capsules_b: torch.Tensor, radius: torch.Tensor,
    K: torch.Tensor, dist: torch.Tensor, R: torch.Tensor, t: torch.Tensor,
    affine: torch.Tensor, out_size: tuple[int, int], centre: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float32,
) -> dict[str, torch.Tensor]:
    """Cast every crop pixel of one view against capsules (float64 rig, ``dtype`` maths).

    Args:
        capsules_a, capsules_b: ``(C, 3)`` world mm; radius ``(C,)``.
        K, dist, R, t, affine: one view (see :func:`crop_rays`).
        out_size: ``(W, H)``.
        centre: ``(3,)`` a point near the capsules (default: their mean) that rays are
            re-based on for float32 accuracy.
    Returns:
        dict of ``(H*W,)`` ``depth`` (float64 camera z, ``inf`` background), ``part``
        (int64, ``-1`` background), and for the ``hit`` mask's pixels: ``points``
        ``(h, 3)`` centre-relative hit points and ``direction`` ``(h, 3)``, in ``dtype``.
    """
    a64, b64 = capsules_a.double(), capsules_b.double()
    if centre is None:
        centre = (a64 + b64).mean(0) / 2
    centre = centre.double()
    a = (a64 - centre).to(dtype)
    b = (b64 - centre).to(dtype)
    origin, direction = crop_rays(K, dist, R, t, affine, out_size)
    o_rel = origin - centre  # (1, 3)
    s0 = (-(o_rel * direction).sum(-1) - _BODY_REACH_MM).clamp_min(0)  # (P,)
    o_near = (o_rel + s0.unsqueeze(-1) * direction).to(dtype)  # (P, 3)
    d = direction.to(dtype)
    candidate = _tile_candidates(o_rel.to(dtype), d, out_size, a, b, radius.to(dtype))
    s_hit, idx = cast_rays(o_near, d, a, b, radius.to(dtype), candidate)  # (P,), (P,)
    hit = idx >= 0
    z_dir = direction @ R[2]  # (P,) camera z per unit length along the ray
    depth = torch.where(hit, (s0 + s_hit.double()) * z_dir, math.inf)
    points = o_near[hit] + s_hit[hit].unsqueeze(-1) * d[hit]  # (h, 3)
    return {"depth": depth, "part": idx, "hit": hit, "points": points, "direction": d[hit]}


# --------------------------------------------------------------------------- visibility


def _as_tensor(x, dtype=None) -> torch.Tensor:
    t = torch.as_tensor(x)
    if not t.is_floating_point():
        t = t.double()
    return t if dtype is None else t.to(dtype)


def joint_visibility(
    joints_3d: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
    dist: torch.Tensor | np.ndarray,
    R: torch.Tensor | np.ndarray,
    t: torch.Tensor | np.ndarray,
    shape: BodyShape | None = None,
    skeleton: Skeleton = TOTALCAPTURE16,
    margin_mm: float = 10.0,
    image_size: tuple[int, int] | None = None,
    chunk: int = 256,
) -> np.ndarray:
    """Is each joint seen by each camera, or hidden by another part of the body?

    A joint is not visible when it is behind the camera, when the segment from the camera
    centre to it passes deeper than ``margin_mm`` through a capsule that does not contain
    it, or (only with ``image_size``) when it projects outside the image. No image is
    rendered; the test is vectorised over frames, views, joints and capsules.

    Args:
        joints_3d: ``(N, J, 3)`` world mm.
        K: ``(V, 3, 3)``; dist: ``(V, 5)``; R: ``(V, 3, 3)``; t: ``(V, 3)`` mm.
        shape: the body (must match the one rendered; default :class:`BodyShape`).
        skeleton: joint order of ``joints_3d``.
        margin_mm: how deep a ray must cut a capsule to count as occluded (grazing rays
            and pixel quantisation do not flip visibility).
        image_size: optional ``(width, height)``: also require the joint in the image.
        chunk: frames per vectorised block (bounds memory).
    Returns:
        ``(N, V, J)`` bool.
    """
    shape = BodyShape() if shape is None else shape
    x = _as_tensor(joints_3d)
    J = skeleton.num_joints
    check_shape("joints_3d", x, ("N", J, 3))
    R_ = _as_tensor(R, x.dtype)
    t_ = _as_tensor(t, x.dtype)
    check_shape("R", R_, ("V", 3, 3))
    V = R_.shape[0]
    check_shape("t", t_, (V, 3))
    check_shape("K", torch.as_tensor(K), (V, 3, 3))
    check_shape("dist", torch.as_tensor(dist), (V, 5))
    centres = -(R_.transpose(-1, -2) @ t_.unsqueeze(-1)).squeeze(-1)  # (V, 3)

    out = []
    for start in range(0, x.shape[0], chunk):
        xc = x[start:start + chunk]  # (n, J, 3)
        caps = build_capsules(xc, shape, skeleton)
        a, b, r = caps.a, caps.b, caps.radius  # (n, C, 3), (n, C, 3), (C,)
        own = own_capsules(xc, caps, skeleton)  # (n, J, C)
        gap = segment_segment_distance(
            centres[None, :, None, None, :],  # (1, V, 1, 1, 3)
            xc[:, None, :, None, :],  # (n, 1, J, 1, 3)
            a[:, None, None, :, :],  # (n, 1, 1, C, 3)
            b[:, None, None, :, :],
        )  # (n, V, J, C)
        blocked = (gap < r - margin_mm) & ~own.unsqueeze(1)
        cam = world_to_camera(xc.unsqueeze(1), R_, t_)  # (n, V, J, 3)
        vis = ~blocked.any(-1) & (cam[..., 2] > 0)
        out.append(vis)
    vis = torch.cat(out, 0) if out else torch.zeros((0, V, J), dtype=torch.bool)
    if image_size is not None:
        W, H = image_size
        uv = project_points(
            x.unsqueeze(1), _as_tensor(K, x.dtype), _as_tensor(dist, x.dtype), R_, t_
        )  # (N, V, J, 2)
        inside_img = (
            (uv[..., 0] >= -0.5) & (uv[..., 0] <= W - 0.5)
            & (uv[..., 1] >= -0.5) & (uv[..., 1] <= H - 0.5)
        )
        vis = vis & inside_img
    return vis.cpu().numpy()


# --------------------------------------------------------------------------- appearance


def _hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    i = int(h * 6) % 6
    f = h * 6 - math.floor(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])


def _body_colours(side: np.ndarray, rng: np.random.Generator, jitter: float) -> np.ndarray:
    """``(C, 3)`` RGB in [0, 1]: left parts blue-ish, right parts red-ish, centre neutral."""
    hues = {LEFT: 0.60, -LEFT: 0.02, CENTRE: 0.30}
    out = np.empty((len(side), 3))
    base = {k: (h + rng.normal(0, jitter) * 0.3) % 1.0 for k, h in hues.items()}
    for c, sd in enumerate(side):
        sat = 0.25 if sd == CENTRE else 0.75
        val = 0.75 + rng.normal(0, jitter)
        out[c] = _hsv_to_rgb(base[int(sd)], np.clip(sat + rng.normal(0, jitter), 0, 1),
                             float(np.clip(val, 0.3, 1.0)))
    return out


def _window(cx: float, cy: float, reach: float, W: int, H: int):
    """Row/column slices of the pixels within ``reach`` of ``(cx, cy)`` and their grids."""
    x0, x1 = max(int(cx - reach), 0), min(int(cx + reach) + 2, W)
    y0, y1 = max(int(cy - reach), 0), min(int(cy + reach) + 2, H)
    yy, xx = np.mgrid[y0:max(y1, y0), x0:max(x1, x0)].astype(np.float32)
    return (slice(y0, max(y1, y0)), slice(x0, max(x1, x0))), xx - cx, yy - cy


def _background(
    W: int, H: int, rng: np.random.Generator, config: RenderConfig, body_rgb: np.ndarray
) -> np.ndarray:
    """``(H, W, 3)`` float RGB in [0, 1]: gradient + smooth noise + shapes + distractors."""
    if not config.background:
        return np.full((H, W, 3), 0.5, dtype=np.float32)
    xs = (np.arange(W, dtype=np.float32) / max(W - 1, 1) - 0.5)[None, :]
    ys = (np.arange(H, dtype=np.float32) / max(H - 1, 1) - 0.5)[:, None]
    angle = rng.uniform(0, 2 * np.pi)
    ramp = np.cos(angle) * xs + np.sin(angle) * ys + 0.5  # (H, W)
    c0, c1 = rng.uniform(0.1, 0.9, 3), rng.uniform(0.1, 0.9, 3)
    img = (c0 + ramp[..., None] * (c1 - c0)).astype(np.float32)  # (H, W, 3)
    # Smooth noise: a coarse random grid upsampled bilinearly.
    g = int(rng.integers(3, 9))
    coarse = torch.from_numpy(rng.normal(0, 0.08, (1, 3, g, g)).astype(np.float32))
    noise = torch.nn.functional.interpolate(coarse, size=(H, W), mode="bilinear",
                                            align_corners=True)[0].permute(1, 2, 0).numpy()
    img += noise + rng.normal(0, 0.02, (H, W, 3)).astype(np.float32)
    size = min(W, H)
    for _ in range(int(rng.integers(config.num_shapes[0], config.num_shapes[1] + 1))):
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        colour = rng.uniform(0, 1, 3).astype(np.float32)
        if rng.random() < 0.5:
            rad = rng.uniform(0.05, 0.25) * size
            win, dx, dy = _window(cx, cy, rad, W, H)
            mask = dx**2 + dy**2 <= rad * rad
        else:
            th = rng.uniform(0, np.pi)
            hw, hh = rng.uniform(0.05, 0.3, 2) * size
            win, dx, dy = _window(cx, cy, float(np.hypot(hw, hh)), W, H)
            lx = dx * np.cos(th) + dy * np.sin(th)
            ly = -dx * np.sin(th) + dy * np.cos(th)
            mask = (np.abs(lx) <= hw) & (np.abs(ly) <= hh)
        sub = img[win]
        sub[mask] = 0.3 * sub[mask] + 0.7 * colour
    # Distractors: shaded bars in the body's colours, a cheap stand-in for other limbs.
    for _ in range(int(rng.integers(config.num_distractors[0], config.num_distractors[1] + 1))):
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        th = rng.uniform(0, np.pi)
        half_len = rng.uniform(0.08, 0.25) * size
        half_w = rng.uniform(0.02, 0.05) * size
        win, dx, dy = _window(cx, cy, float(np.hypot(half_len, half_w)), W, H)
        lx = dx * np.cos(th) + dy * np.sin(th)
        ly = -dx * np.sin(th) + dy * np.cos(th)
        across = np.clip(1 - (ly / half_w) ** 2, 0, 1)
        mask = (np.abs(lx) <= half_len) & (across > 0)
        colour = body_rgb[rng.integers(len(body_rgb))]
        sub = img[win]
        sub[mask] = colour * (config.ambient + (1 - config.ambient) * np.sqrt(across[mask]))[
            :, None
        ]
    return np.clip(img, 0, 1)


def _perpendicular_basis(u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit vectors ``(C, 3)`` perpendicular to the axes ``u`` ``(C, 3)`` (any for 0)."""
    ref = torch.zeros_like(u)
    use_x = u[:, 0].abs() < 0.9
    ref[use_x, 0] = 1.0
    ref[~use_x, 1] = 1.0
    e1 = torch.cross(u, ref, dim=-1)
    e1 = e1 / e1.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    e1 = torch.where(u.norm(dim=-1, keepdim=True) < 0.5, ref, e1)
    return e1, torch.cross(u, e1, dim=-1)


# --------------------------------------------------------------------------- rendering


def _check_rig(K, dist, R, t, affine) -> int:
    V = K.shape[0]
    check_shape("K", K, (V, 3, 3))
    check_shape("dist", dist, (V, 5))
    check_shape("R", R, (V, 3, 3))
    check_shape("t", t, (V, 3))
    check_shape("affine", affine, (V, 2, 3))
    return V


def render_views(
    joints_3d: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
    dist: torch.Tensor | np.ndarray,
    R: torch.Tensor | np.ndarray,
    t: torch.Tensor | np.ndarray,
    affine: torch.Tensor | np.ndarray,
    out_size: tuple[int, int],
    rng: np.random.Generator,
    config: RenderConfig | None = None,
    skeleton: Skeleton = TOTALCAPTURE16,
) -> RenderResult:
    """Render one frame of the capsule body into every view's crop.

    Args:
        joints_3d: ``(J, 3)`` world mm, in ``skeleton``'s order.
        K: ``(V, 3, 3)``; dist: ``(V, 5)``; R: ``(V, 3, 3)``; t: ``(V, 3)`` mm.
        affine: ``(V, 2, 3)`` image pixel -> crop pixel (e.g. from
            :func:`imupose.geometry.camera.crop_affine` around :func:`root_box`).
        out_size: crop ``(W, H)``.
        rng: the only source of randomness (colours, textures, backgrounds, noise).
        config: see :class:`RenderConfig` (default: its defaults).
    Returns:
        :class:`RenderResult`.
    """
    config = RenderConfig() if config is None else config
    W, H = int(out_size[0]), int(out_size[1])
    if W < 1 or H < 1:
        raise ShapeError(f"out_size: expected positive (W, H), got {out_size}")
    x = _as_tensor(joints_3d, torch.float64)
    check_shape("joints_3d", x, (skeleton.num_joints, 3))
    if not torch.isfinite(x).all():
        raise ShapeError("joints_3d: expected finite coordinates")
    K_, dist_, R_, t_, A_ = (_as_tensor(v, torch.float64) for v in (K, dist, R, t, affine))
    V = _check_rig(K_, dist_, R_, t_, A_)
    dtype = config.dtype

    root = x[skeleton.root]
    caps: Capsules = build_capsules(x, config.shape, skeleton)
    a = (caps.a - root).to(dtype)  # (C, 3), root-relative for float32 conditioning
    b = (caps.b - root).to(dtype)
    ab = b - a
    u = ab / ab.norm(dim=-1, keepdim=True).clamp_min(1e-9)  # (C, 3)
    e1, e2 = _perpendicular_basis(u)

    C = caps.num
    body_rgb = _body_colours(caps.side, rng, config.colour_jitter)  # (C, 3)
    stripe_period = rng.uniform(30.0, 110.0, C)  # mm along the axis
    stripe_phase = rng.uniform(0, 2 * np.pi, C)
    checks = rng.integers(0, 7, C)  # 0: plain stripes; k: k checks around the axis
    contrast = config.texture_contrast * rng.uniform(0.3, 1.0, C)
    tex = torch.as_tensor(np.stack((stripe_period, stripe_phase, checks, contrast), 1), dtype=dtype)
    rgb_t = torch.as_tensor(body_rgb, dtype=dtype)

    images = np.empty((V, H, W, 3), dtype=np.uint8)
    depth = np.empty((V, H, W), dtype=np.float32)
    part_id = np.empty((V, H, W), dtype=np.int32)
    for v in range(V):
        cast = raycast_view(caps.a, caps.b, caps.radius, K_[v], dist_[v], R_[v], t_[v], A_[v],
                            (W, H), centre=root, dtype=dtype)
        idx, hit, z = cast["part"], cast["hit"], cast["depth"]
        shade = torch.zeros(W * H, 3, dtype=dtype)
        if hit.any():
            k = idx[hit]
            p, dh = cast["points"], cast["direction"]  # (h, 3) root-relative hits, rays
            ak, uk = a[k], u[k]
            axial = ((p - ak) * uk).sum(-1)  # (h,) mm along the axis
            length_k = ab[k].norm(dim=-1)
            foot = ak + axial.clamp(min=0).minimum(length_k).unsqueeze(-1) * uk
            n = p - foot
            n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            # Lights: a headlight plus a key light from the camera's upper left.
            key = R_[v].T @ torch.tensor([-0.5, -0.7, -0.5], dtype=torch.float64)
            key = (key / key.norm()).to(dtype)
            lam = 0.6 * (n * -dh).sum(-1).clamp_min(0) + 0.4 * (n @ key).clamp_min(0)
            period, phase, nchecks, amp = tex[k].unbind(-1)
            around = torch.atan2((n * e2[k]).sum(-1), (n * e1[k]).sum(-1))
            pattern = torch.sin(2 * math.pi * axial / period + phase)
            pattern = torch.where(nchecks > 0, pattern * torch.sign(torch.sin(nchecks * around)),
                                  pattern)
            albedo = rgb_t[k] * (1 + amp * pattern).unsqueeze(-1)
            shade[hit] = albedo * (config.ambient + (1 - config.ambient) * lam).unsqueeze(-1)

        bg = _background(W, H, rng, config, body_rgb).reshape(-1, 3)  # (P, 3)
        img = np.where(hit.numpy()[:, None], shade.double().numpy(), bg)
        if config.noise_std > 0:
            img = img + rng.normal(0, config.noise_std / 255.0, img.shape)
        images[v] = np.clip(np.round(img * 255), 0, 255).astype(np.uint8).reshape(H, W, 3)
        depth[v] = z.numpy().astype(np.float32).reshape(H, W)  # (H, W)
        part_id[v] = idx.numpy().astype(np.int32).reshape(H, W)

    visibility = joint_visibility(
        x[None], K_, dist_, R_, t_, config.shape, skeleton, config.occlusion_margin_mm
    )[0]
    joints_2d = project_points(x, K_, dist_, R_, t_, A_).numpy()  # (V, J, 2)
    return RenderResult(images, depth, part_id, visibility, joints_2d, caps.names)
