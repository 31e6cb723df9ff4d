r"""The person's size and the floor: scale priors, limb lengths, a Z-up floor frame.

See :mod:`imupose.calibrate.person` (steps 5 and 6) for how they are used.
"""

from __future__ import annotations

import numpy as np

from imupose.calibrate.errors import CalibrationError
from imupose.skeleton import Skeleton

# Limb length as a fraction of body height (Drillis & Contini 1966; Winter's Fig. 4.1),
# keyed by (parent joint type, child joint type).
HEIGHT_FRACTIONS: dict[tuple[str, str], float] = {
    ("hip", "knee"): 0.245,
    ("knee", "ankle"): 0.246,
    ("shoulder", "elbow"): 0.186,
    ("elbow", "wrist"): 0.146,
}


def limb_lengths(points_3d: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``(J,)`` median over frames of the length of the limb ending at each joint (root NaN)."""
    out = np.full(skeleton.num_joints, np.nan)
    for p, c in skeleton.limbs:
        d = np.linalg.norm(points_3d[:, c] - points_3d[:, p], axis=-1)
        d = d[np.isfinite(d)]
        if d.size:
            out[c] = float(np.median(d))
    return out


def height_prior(skeleton: Skeleton, height_mm: float) -> dict[str, float]:
    """``{child joint name: mm}`` for the skeleton's limbs in :data:`HEIGHT_FRACTIONS`."""
    prior = {}
    for p, c in skeleton.limbs:
        key = (skeleton.joint_type(p), skeleton.joint_type(c))
        if key in HEIGHT_FRACTIONS:
            prior[skeleton.joint_names[c]] = HEIGHT_FRACTIONS[key] * float(height_mm)
    if not prior:
        raise CalibrationError(
            f"height_mm: skeleton {skeleton.name!r} has none of the limbs a height prior "
            "covers (hip-knee, knee-ankle, shoulder-elbow, elbow-wrist); give limb_lengths_mm")
    return prior


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _mean_of(points_3d, skeleton, names) -> np.ndarray | None:
    """``(T, 3)`` mean over the named joints that exist and are triangulated (NaN if none)."""
    idx = [skeleton.index(n) for n in names if n in skeleton.joint_names]
    if not idx:
        return None
    p = points_3d[:, idx]  # (T, n, 3)
    ok = np.isfinite(p).all(-1, keepdims=True)
    n = ok.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(ok, p, 0.0).sum(1) / n, np.nan)


def world_frame(points_3d, R, skeleton, ankle_height_mm, floor_spread_mm):
    """``(A (3, 3), o (3,), up_source)``: new coordinates ``A (x - o)``.

    See :mod:`imupose.calibrate.person`, step 6.
    """
    root = _mean_of(points_3d, skeleton, ("root", "lhip", "rhip"))
    top = _mean_of(points_3d, skeleton, ("neck", "lshoulder", "rshoulder", "head"))
    if root is None or top is None:
        raise CalibrationError(
            f"skeleton {skeleton.name!r}: needs a hip or root joint and a neck, shoulder or "
            "head joint to tell up from down")
    trunk = top - root
    trunk = trunk[np.isfinite(trunk).all(-1)]
    if not len(trunk):
        raise CalibrationError("no frame with both the hips and the shoulders "
                                     "triangulated: cannot tell up from down")
    body_up = _unit((trunk / np.linalg.norm(trunk, axis=-1, keepdims=True)).mean(0))
    # A floor direction may differ from the trunk's horizontal by the body's lean, no more.
    max_tilt = np.sin(np.radians(15.0))
    stance = []
    for name in ("lankle", "rankle"):
        a = points_3d[:, skeleton.index(name)]  # (T, 3)
        speed = np.full(len(a), np.nan)
        if len(a) >= 3:
            speed[1:-1] = np.linalg.norm(a[2:] - a[:-2], axis=-1) / 2
        ok = np.isfinite(speed)
        if ok.sum() >= 3:
            # planted feet: the slowest frames among the lower half of the ankle's track
            h = a @ body_up
            low = ok & (h <= np.median(h[ok]))
            if low.sum() >= 3:
                stance.append(a[low & (speed <= np.percentile(speed[low], 50))])
    stance = np.concatenate(stance) if stance else np.zeros((0, 3))
    up, source = body_up, "trunk"
    if len(stance) >= 3:
        c = stance - stance.mean(0)
        _, s, Vt = np.linalg.svd(c, full_matrices=False)
        spread = s / np.sqrt(len(c))
        floor_dirs = [Vt[i] for i in range(2) if spread[i] >= floor_spread_mm
                      and abs(Vt[i] @ body_up) < max_tilt]
        if len(floor_dirs) == 2:
            up, source = _unit(np.cross(floor_dirs[0], floor_dirs[1])), "ankle plane"
            up = up if up @ body_up > 0 else -up
        elif len(floor_dirs) == 1:
            d = floor_dirs[0]
            up, source = _unit(body_up - (body_up @ d) * d), "trunk + 1 floor direction"
    heights = (stance if len(stance) else points_3d[:, [skeleton.index("lankle"),
                                                        skeleton.index("rankle")]].reshape(-1, 3))
    heights = heights[np.isfinite(heights).all(-1)] @ up
    if not heights.size:
        raise CalibrationError("no ankle was triangulated: cannot place the floor")
    floor = float(np.median(heights)) - ankle_height_mm
    centre = np.nanmean(root, axis=0)
    origin = centre - (centre @ up - floor) * up
    view = R[0][2]  # first camera's optical axis in the world
    fwd = view - (view @ up) * up
    if np.linalg.norm(fwd) < 1e-6:  # camera looking straight down: use its x axis
        fwd = R[0][0] - (R[0][0] @ up) * up
    y = _unit(fwd)
    x = np.cross(y, up)
    return np.stack((x, y, up)), origin, source
