r"""Camera extrinsics from a person moving through the volume (no board, no clicked points).

Every camera sees the same body joints at the same instants, so each (instant, joint) is one
3D point seen by several cameras -- a point cloud of body joints plays the part of a board.
With the intrinsics known (``K``, ``dist``; fixed by default):

1. **Observations.** Keypoints with a score ``>= min_score`` inside their image are undistorted
   to normalised coordinates (:func:`~imupose.geometry.camera.pixel_to_normalized`).
2. **Relative poses.** For every camera pair, the keypoints both see give an essential matrix
   (``cv2.findEssentialMat``, RANSAC with a seeded generator, threshold ``ransac_px``) and a
   pose (``cv2.recoverPose``: the rotation and a unit translation, cheirality checked).
3. **Spanning tree.** The pair with the most inliers starts the reconstruction (its first
   camera at the origin, baseline 1); the other cameras join through the strongest pair
   that links them to the cameras already placed (Prim's maximum spanning tree). Each tree
   edge fixes the new camera's rotation; its baseline scale is the median ratio of the depths
   of the points already triangulated to those triangulated by the pair alone.
4. **Bundle adjustment** of every camera (Rodrigues rotation, translation; the first camera
   fixed as the gauge) and every 3D point, ``scipy.optimize.least_squares`` (``trf`` with a
   sparse Jacobian pattern, robust loss ``soft_l1`` of scale ``loss_scale_px``). Residuals
   are ``sqrt(score)`` times the undistorted reprojection error in pixels (normalised error
   times the focal length). After each round, observations whose error exceeds
   ``max(min_outlier_px, outlier_factor * median)`` are dropped, and the adjustment runs
   again (at most ``rounds`` rounds, fewer when nothing is dropped).
5. **Scale.** The reconstruction is only known up to scale: the person gives it. With
   ``limb_lengths_mm`` (``{child joint name: mm}``, the skeleton's limb ``parent -> child``),
   the scale is the median over those limbs of prior / measured (measured = median over the
   sequence). With ``height_mm``, the prior lengths are the classic fractions of body height
   (Drillis & Contini 1966, as tabulated in Winter, *Biomechanics and Motor Control of Human
   Movement*): thigh 0.245, shank 0.246, upper arm 0.186, forearm 0.146. Keypoint detectors
   do not place joints where anatomists do, so expect a few per cent of scale error from
   ``height_mm``; measured limb lengths are better.
6. **World frame** (the repository's: Z up, floor at z = 0, mm). Up is the mean trunk
   direction (root -> neck) made orthogonal to the floor directions that the ankles span:
   ankle positions at their slowest (stance) frames lie on a plane ``ankle_height_mm`` above
   the floor; each principal direction of them with a spread (std) of at least
   ``floor_spread_mm`` is a floor direction (two such: up is the plane's normal). The floor
   is ``ankle_height_mm`` below the stance ankles' median height; the origin is the mean
   root position dropped onto the floor; +Y is the first camera's viewing direction
   along the floor, X = Y x Z.

The camera model is the repository's (docs/video.md, DESIGN.md): ``x_cam = R x_world + t``,
mm, OpenCV distortion ``(k1, k2, p1, p2, k3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from imupose.calibrate.errors import CalibrationError
from imupose.errors import ShapeError, check_shape
from imupose.geometry.camera import pixel_to_normalized, project_points
from imupose.skeleton import Skeleton

# Limb length as a fraction of body height (Drillis & Contini 1966; Winter's Fig. 4.1),
# keyed by (parent joint type, child joint type).
HEIGHT_FRACTIONS: dict[tuple[str, str], float] = {
    ("hip", "knee"): 0.245,
    ("knee", "ankle"): 0.246,
    ("shoulder", "elbow"): 0.186,
    ("elbow", "wrist"): 0.146,
}


class PersonCalibrationError(CalibrationError):
    """The keypoints cannot calibrate the rig; ``camera`` names the camera at fault (or None)."""

    def __init__(self, message: str, camera: str | None = None) -> None:
        self.camera = camera
        super().__init__(message)


@dataclass(frozen=True)
class CameraSummary:
    """How one camera took part.

    Attributes:
        name: camera name.
        observations: keypoints of this camera with a score ``>= min_score`` in the image.
        inliers: those kept by the final bundle adjustment.
        rms_px, median_px: reprojection error (distorted pixels) over the inliers.
        tree_parent: the camera it was placed from (None for the first camera).
        pair_inliers: essential-matrix inliers of that pair (the first camera: of the
            starting pair).
    """

    name: str
    observations: int
    inliers: int
    rms_px: float
    median_px: float
    tree_parent: str | None
    pair_inliers: int


@dataclass(frozen=True)
class PersonCalibration:
    """Extrinsics from a person (see the module doc).

    Attributes:
        R: ``(V, 3, 3)`` world -> camera rotations. t: ``(V, 3)`` mm (``x_cam = R x + t``).
        points_3d: ``(T, J, 3)`` mm, the person in the new world frame; NaN where fewer
            than two inlier views saw the joint.
        rms_px: ``(V,)`` reprojection RMS (pixels) of the inlier observations per camera.
        cameras: one :class:`CameraSummary` per camera.
        mm_per_unit: the scale applied to the bundle adjustment's units.
        scale_source: ``"height"`` or ``"limb_lengths"``.
        limb_lengths_mm: ``(J,)`` median length of the limb ending at each joint (mm;
            NaN for the root and unmeasured limbs), after scaling.
        up_source: how up was found (``"ankle plane"``, ``"trunk + 1 floor direction"``,
            ``"trunk"``).
        rounds: bundle-adjustment rounds run; outliers: observations dropped.
        swaps: (camera, instant, limb group) whose left/right labels were swapped back.
    """

    R: np.ndarray
    t: np.ndarray
    points_3d: np.ndarray
    rms_px: np.ndarray
    cameras: tuple[CameraSummary, ...]
    mm_per_unit: float
    scale_source: str
    limb_lengths_mm: np.ndarray
    up_source: str
    rounds: int
    outliers: int
    swaps: int = 0

    @property
    def centers(self) -> np.ndarray:
        """``(V, 3)`` camera centres in the world, mm (``C = -R^T t``)."""
        return -np.einsum("vji,vj->vi", self.R, self.t)

    def summary(self) -> str:
        """A per-camera table and the scale / floor lines, for printing."""
        lines = ["camera  observations  inliers  rms_px  median_px  placed_from  pair_inliers"]
        for c in self.cameras:
            lines.append(f"{c.name:>6}  {c.observations:>12d}  {c.inliers:>7d}  "
                         f"{c.rms_px:>6.2f}  {c.median_px:>9.2f}  "
                         f"{c.tree_parent or '-':>11}  {c.pair_inliers:>12d}")
        lines.append(f"scale from {self.scale_source}: {self.mm_per_unit:.2f} mm per unit; "
                     f"up from {self.up_source}; {self.rounds} bundle-adjustment rounds, "
                     f"{self.outliers} observations dropped as outliers, {self.swaps} "
                     "left/right label swaps fixed")
        return "\n".join(lines)


# --------------------------------------------------------------------------- small helpers


def rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """``(N, 3)`` rotation vectors -> ``(N, 3, 3)`` matrices (angle = norm, axis = direction)."""
    rvecs = np.asarray(rvecs, dtype=np.float64)
    theta = np.linalg.norm(rvecs, axis=-1)[:, None, None]  # (N, 1, 1)
    k = rvecs / np.maximum(theta[:, :, 0], 1e-300)
    Kx = np.zeros((len(rvecs), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx = Kx - Kx.transpose(0, 2, 1)
    # Small angles: sin(x)/x and (1-cos x)/x^2 series keep the map smooth for the
    # finite-difference Jacobian near the identity.
    small = theta < 1e-8
    s = np.where(small, theta, np.sin(theta))
    c = np.where(small, theta**2 / 2, 1 - np.cos(theta))
    return np.eye(3) + s * Kx + c * (Kx @ Kx)


def rotation_to_rvec(R: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations -> ``(N, 3)`` rotation vectors (OpenCV's Rodrigues)."""
    import cv2

    return np.stack([cv2.Rodrigues(np.asarray(r, dtype=np.float64))[0][:, 0] for r in R])


def triangulate_normalized(xy: np.ndarray, w: np.ndarray, R: np.ndarray,
                           t: np.ndarray) -> np.ndarray:
    """Weighted DLT of normalised observations.

    Args:
        xy: ``(V, P, 2)`` undistorted normalised coordinates. w: ``(V, P)`` weights
            (0 = not seen). R: ``(V, 3, 3)``, t: ``(V, 3)`` (any units).
    Returns:
        ``(P, 3)``; NaN where fewer than two views have weight, or where the point falls
        behind a camera that sees it.
    """
    V, P = w.shape
    Pm = np.concatenate((R, t[:, :, None]), axis=2)  # (V, 3, 4)
    x = np.nan_to_num(xy)
    rows = np.stack((x[..., 0:1] * Pm[:, None, 2] - Pm[:, None, 0],
                     x[..., 1:2] * Pm[:, None, 2] - Pm[:, None, 1]), axis=2)  # (V, P, 2, 4)
    rows = rows * w[:, :, None, None]
    A = rows.transpose(1, 0, 2, 3).reshape(P, 2 * V, 4)
    X = np.full((P, 3), np.nan)
    ok = (w > 0).sum(0) >= 2
    if ok.any():
        _, _, Vt = np.linalg.svd(A[ok])
        h = Vt[:, -1]  # (P_ok, 4)
        with np.errstate(divide="ignore", invalid="ignore"):
            X[ok] = h[:, :3] / h[:, 3:4]
    depth = np.einsum("vij,pj->vpi", R, np.nan_to_num(X))[..., 2] + t[:, None, 2]  # (V, P)
    behind = ((depth <= 0) & (w > 0)).any(0)
    X[behind] = np.nan
    return X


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
        raise PersonCalibrationError(
            f"height_mm: skeleton {skeleton.name!r} has none of the limbs a height prior "
            "covers (hip-knee, knee-ankle, shoulder-elbow, elbow-wrist); give limb_lengths_mm")
    return prior


# --------------------------------------------------------------------------- sync


def offsets_from_essential(joints_2d: list[np.ndarray], scores: list[np.ndarray], K, dist, *,
                           max_lag: int = 10, reference: int = 0, min_score: float = 0.5,
                           ransac_px: float = 3.0, min_matches: int = 30,
                           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Time offsets without a calibration: the lag at which each view's keypoints best fit
    one rigid two-view geometry with the reference view.

    For every lag ``k`` (frame ``i`` of the reference = frame ``i + k`` of view ``v``, the
    convention of :mod:`imupose.video.sync`), an essential matrix is fitted to the matched
    keypoints (RANSAC, seeded) and scored by the median Sampson distance of *all* matches
    (pixels): a wrong lag pairs a joint with where it was a few frames earlier, which no
    epipolar geometry explains. Needs only the intrinsics.

    Args:
        joints_2d: per view ``(T_v, J, 2)`` image pixels (NaN = missing); scores per view
            ``(T_v, J)``. K: ``(V, 3, 3)``; dist ``(V, 5)``.
    Returns:
        ``offsets`` ``(V,)`` int (0 for the reference) and ``scores`` ``(V, 2 max_lag + 1)``
        median Sampson px per lag (NaN: too few matches).
    """
    import cv2

    V = len(joints_2d)
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64)
    norm = []
    for v in range(V):
        x = np.asarray(joints_2d[v], dtype=np.float64)
        c = np.nan_to_num(np.asarray(scores[v], dtype=np.float64), nan=0.0)
        ok = np.isfinite(x).all(-1) & (c >= min_score)  # (T, J)
        xy = pixel_to_normalized(np.where(ok[..., None], x, 0.0).reshape(1, -1, 2),
                                 K[v:v + 1], dist[v:v + 1]).reshape(x.shape)
        norm.append(np.where(ok[..., None], xy, np.nan))
    lags = np.arange(-int(max_lag), int(max_lag) + 1)
    table = np.full((V, len(lags)), np.nan)
    f = float(np.mean(K[:, [0, 1], [0, 1]]))
    for v in range(V):
        if v == reference:
            continue
        a, b = norm[reference], norm[v]
        for n, k in enumerate(lags):
            i = np.arange(len(a))
            i = i[(i + k >= 0) & (i + k < len(b))]
            xa, xb = a[i].reshape(-1, 2), b[i + k].reshape(-1, 2)
            ok = np.isfinite(xa).all(-1) & np.isfinite(xb).all(-1)
            if ok.sum() < max(min_matches, 8):
                continue
            xa, xb = xa[ok], xb[ok]
            cv2.setRNGSeed(int(seed))
            E, _ = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.RANSAC, prob=0.999,
                                        threshold=ransac_px / f)
            if E is None or E.shape[0] < 3:
                continue
            E = E[:3]
            ha, hb = np.c_[xa, np.ones(len(xa))], np.c_[xb, np.ones(len(xb))]
            Ea, Eb = ha @ E.T, hb @ E
            num = np.sum(hb * Ea, axis=1) ** 2
            den = Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Eb[:, 0] ** 2 + Eb[:, 1] ** 2
            table[v, n] = float(np.median(np.sqrt(num / np.maximum(den, 1e-300)))) * f
    offsets = np.zeros(V, dtype=np.int64)
    for v in range(V):
        if v != reference:
            if not np.isfinite(table[v]).any():
                raise PersonCalibrationError(
                    f"view {v}: no lag within +-{max_lag} frames has {min_matches} confident "
                    "keypoints in common with the reference view", camera=str(v))
            offsets[v] = lags[np.nanargmin(table[v])]
    return offsets, table


# --------------------------------------------------------------------------- checks


def _check_inputs(points_2d, scores, K, dist, image_sizes, skeleton, names):
    points_2d = np.asarray(points_2d, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64)
    image_sizes = np.asarray(image_sizes, dtype=np.float64)
    check_shape("points_2d", points_2d, ("V", "T", "J", 2))
    V, T, J = points_2d.shape[:3]
    check_shape("scores", scores, (V, T, J))
    check_shape("K", K, (V, 3, 3))
    check_shape("dist", dist, (V, 5))
    check_shape("image_sizes", image_sizes, (V, 2))
    if J != skeleton.num_joints:
        raise ShapeError(f"points_2d: {J} joints, but skeleton {skeleton.name!r} has "
                         f"{skeleton.num_joints}")
    if V < 2:
        raise PersonCalibrationError(f"points_2d: {V} camera(s); calibrating extrinsics needs "
                                     "at least 2")
    if not (np.isfinite(K).all() and np.isfinite(dist).all()
            and (K[:, 0, 0] > 0).all() and (K[:, 1, 1] > 0).all()):
        raise ShapeError("K, dist: expected finite intrinsics with positive focal lengths")
    if not (np.isfinite(image_sizes).all() and (image_sizes > 0).all()):
        raise ShapeError("image_sizes: expected positive (width, height) per camera")
    names = [f"cam{v}" for v in range(V)] if names is None else [str(n) for n in names]
    if len(names) != V:
        raise ShapeError(f"names: expected {V} camera names, got {len(names)}")
    return points_2d, scores, K, dist, image_sizes, names


def _observations(px, sc, K, dist, image_sizes, min_score):
    """``seen (V, P)``, undistorted normalised ``xy (V, P, 2)`` (NaN unseen), weights ``w``."""
    inside = ((px >= -0.5) & (px <= image_sizes[:, None] - 0.5)).all(-1)
    seen = np.isfinite(px).all(-1) & inside & (sc >= min_score)
    xy = pixel_to_normalized(np.where(seen[..., None], px, 0.0), K, dist)  # (V, P, 2)
    xy = np.where(seen[..., None], xy, np.nan)
    w = np.where(seen, np.clip(sc, 0.0, 1.0), 0.0)
    return seen, xy, w


def _fix_swaps(px, sc, K, dist, R, t, skeleton, T, min_score):
    """Relabel left/right swaps of the detector (:mod:`imupose.video.flips`) against the
    current rig; returns the relabelled ``px (V, P, 2)``, ``sc (V, P)`` and the number of
    (camera, instant, limb group) relabelled."""
    from imupose.video.flips import apply_swaps, find_swaps

    V, J = len(px), skeleton.num_joints
    x = px.reshape(V, T, J, 2).transpose(1, 0, 2, 3)  # (T, V, J, 2)
    c = sc.reshape(V, T, J).transpose(1, 0, 2)
    swaps = find_swaps(x, c, K, dist, R, t, skeleton, min_confidence=min_score)
    if not swaps.any():
        return px, sc, 0
    x = apply_swaps(x, swaps, skeleton).transpose(1, 0, 2, 3).reshape(V, -1, 2)
    c = apply_swaps(c, swaps, skeleton).transpose(1, 0, 2).reshape(V, -1)
    return x, c, int(swaps.sum())


def _shared_counts(seen: np.ndarray, T: int, J: int) -> tuple[np.ndarray, np.ndarray]:
    """``(V, V)`` keypoints and frames seen by both cameras of each pair."""
    both = seen[:, None] & seen[None]  # (V, V, P)
    points = both.sum(-1)
    frames = both.reshape(*both.shape[:2], T, J).any(-1).sum(-1)
    return points, frames


def _check_coverage(seen, names, T, J, min_matches, min_frames):
    """Raise naming the camera that shares too little with the others."""
    V = len(names)
    points, frames = _shared_counts(seen, T, J)
    for v in range(V):
        others = [b for b in range(V) if b != v]
        best = max(others, key=lambda b: (points[v, b], frames[v, b]))
        if points[v, best] < min_matches or frames[v, best] < min_frames:
            raise PersonCalibrationError(
                f"camera {names[v]!r}: sees the person together with another camera at only "
                f"{points[v, best]} keypoints in {frames[v, best]} frames (most with "
                f"{names[best]!r}; it has {int(seen[v].sum())} confident keypoints of its own); "
                f"person calibration needs >= {min_matches} keypoints over >= {min_frames} "
                "frames seen by this camera and one other", camera=names[v])
    linked = (points >= min_matches) & (frames >= min_frames)
    reach, frontier = {0}, [0]
    while frontier:
        a = frontier.pop()
        for b in np.flatnonzero(linked[a]):
            if int(b) not in reach:
                reach.add(int(b))
                frontier.append(int(b))
    if len(reach) < V:
        lost = [names[v] for v in range(V) if v not in reach]
        raise PersonCalibrationError(
            f"cameras {lost} never share enough views of the person with camera "
            f"{names[0]!r}'s group {[names[v] for v in sorted(reach)]}: the rig splits into "
            "groups that cannot be put in one frame", camera=lost[0])


# --------------------------------------------------------------------------- initial poses


@dataclass(frozen=True)
class _PairPose:
    R: np.ndarray  # (3, 3) camera a -> camera b
    t: np.ndarray  # (3,) unit
    inliers: int
    common: np.ndarray  # (P,) bool, inlier points seen by both


def _pair_pose(xa, xb, idx, threshold, seed) -> _PairPose | None:
    import cv2

    cv2.setRNGSeed(int(seed))
    E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.RANSAC, prob=0.9999,
                                   threshold=threshold, maxIters=2000)
    if E is None or E.shape[0] < 3:
        return None
    n, R, t, mask2 = cv2.recoverPose(E[:3], xa, xb, np.eye(3), mask=mask.copy())
    good = mask2.ravel() > 0
    if n < 8:
        return None
    common = np.zeros(idx.max() + 1, dtype=bool)
    common[idx[good]] = True
    return _PairPose(R, t[:, 0] / np.linalg.norm(t), int(n), common)


def _relative_poses(xy, seen, names, threshold, min_matches, seed):
    V, P = seen.shape
    pairs: dict[tuple[int, int], _PairPose] = {}
    for a in range(V):
        for b in range(a + 1, V):
            idx = np.flatnonzero(seen[a] & seen[b])
            if idx.size < max(min_matches, 8):
                continue
            pose = _pair_pose(xy[a, idx], xy[b, idx], idx, threshold, seed)
            if pose is not None:
                common = np.zeros(P, dtype=bool)
                common[: pose.common.size] = pose.common
                pairs[(a, b)] = _PairPose(pose.R, pose.t, pose.inliers, common)
    return pairs


def _edge(pairs, a, b) -> tuple[np.ndarray, np.ndarray, _PairPose]:
    """Pose of camera b relative to camera a: ``x_b = R x_a + t`` (unit baseline)."""
    if (a, b) in pairs:
        p = pairs[(a, b)]
        return p.R, p.t, p
    p = pairs[(b, a)]
    return p.R.T, -p.R.T @ p.t, p


def _initial_poses(xy, w, pairs, names, min_matches):
    """Chain the pair poses along a maximum spanning tree (module doc, step 3)."""
    V = w.shape[0]
    weight = np.zeros((V, V), dtype=int)
    for (a, b), p in pairs.items():
        weight[a, b] = weight[b, a] = p.inliers if p.inliers >= min_matches // 2 else 0
    a0, b0 = np.unravel_index(np.argmax(weight), weight.shape)
    a0, b0 = (int(min(a0, b0)), int(max(a0, b0)))
    if weight[a0, b0] == 0:
        raise PersonCalibrationError("no camera pair gives a reliable relative pose (too few "
                                     "essential-matrix inliers); check that the videos are "
                                     "synchronised and the keypoints match")
    R = np.tile(np.eye(3), (V, 1, 1))
    t = np.zeros((V, 3))
    Rab, tab, p0 = _edge(pairs, a0, b0)
    R[b0], t[b0] = Rab, tab
    placed = [a0, b0]
    parent: dict[int, int | None] = {a0: None, b0: a0}
    edge_inliers = {a0: p0.inliers, b0: p0.inliers}
    w_placed = np.zeros_like(w)
    w_placed[[a0, b0]] = w[[a0, b0]] * p0.common
    X = triangulate_normalized(xy, w_placed, R, t)
    while len(placed) < V:
        cand = [(weight[p, c], p, c) for p in placed for c in range(V)
                if c not in placed and weight[p, c] > 0]
        if not cand:
            lost = [names[c] for c in range(V) if c not in placed]
            raise PersonCalibrationError(
                f"cameras {lost}: no reliable relative pose to the cameras already placed "
                f"{[names[c] for c in placed]} (too few essential-matrix inliers)",
                camera=lost[0])
        _, p, c = max(cand)
        Rpc, tpc, pair = _edge(pairs, p, c)
        # Depths in camera p of the pair's own (unit-baseline) triangulation vs of the
        # points already placed give the baseline's scale.
        sel = pair.common & np.isfinite(X).all(-1)
        two = np.stack((np.eye(3), Rpc))
        Xp = triangulate_normalized(xy[[p, c]][:, sel], w[[p, c]][:, sel],
                                    two, np.stack((np.zeros(3), tpc)))
        Xw = X[sel] @ R[p].T + t[p]  # placed points in camera p
        ratio = np.linalg.norm(Xw, axis=-1) / np.linalg.norm(Xp, axis=-1)
        ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
        if ratio.size < 5:
            raise PersonCalibrationError(
                f"camera {names[c]!r}: shares only {ratio.size} triangulated keypoints with "
                f"camera {names[p]!r}, too few to fix its distance", camera=names[c])
        s = float(np.median(ratio))
        R[c], t[c] = Rpc @ R[p], Rpc @ t[p] + s * tpc
        placed.append(c)
        parent[c], edge_inliers[c] = p, pair.inliers
        w_placed[c] = w[c]
        X = triangulate_normalized(xy, w_placed, R, t)
    return R, t, parent, edge_inliers


# --------------------------------------------------------------------------- bundle adjustment


def _sparsity(obs_v, obs_p, V, n_points, fixed):
    from scipy.sparse import lil_matrix

    cam_col = np.full(V, -1)
    free = [v for v in range(V) if v != fixed]
    cam_col[free] = 6 * np.arange(len(free))
    n_cam = 6 * len(free)
    N = len(obs_v)
    A = lil_matrix((2 * N, n_cam + 3 * n_points), dtype=np.int8)
    rows = np.arange(N)
    for k in range(2):
        for i in range(3):
            A[2 * rows + k, n_cam + 3 * obs_p + i] = 1
        has = cam_col[obs_v] >= 0
        for i in range(6):
            A[2 * rows[has] + k, cam_col[obs_v[has]] + i] = 1
    return A.tocsr(), cam_col, n_cam


def _bundle_adjust(R, t, X, obs_v, obs_p, obs_xy, obs_w, f, fixed, loss, loss_scale_px,
                   max_nfev, progress, desc, ftol=1e-6):
    """Refine cameras ``R, t`` ``(V, ...)`` and points ``X`` ``(n_points, 3)`` (step 4)."""
    from scipy.optimize import least_squares

    V = len(R)
    A, cam_col, n_cam = _sparsity(obs_v, obs_p, V, len(X), fixed)
    rvec = rotation_to_rvec(R)
    free = [v for v in range(V) if v != fixed]
    x0 = np.concatenate((np.concatenate((rvec[free], t[free]), 1).ravel(), X.ravel()))
    sqrt_w = np.sqrt(obs_w)[:, None] * f[obs_v]  # (N, 2): pixels per normalised unit

    def unpack(x):
        rv, tt = rvec.copy(), t.copy()
        cams = x[:n_cam].reshape(-1, 6)
        rv[free], tt[free] = cams[:, :3], cams[:, 3:]
        return rodrigues(rv), tt, x[n_cam:].reshape(-1, 3)

    def residuals(x):
        Rs, ts, Xs = unpack(x)
        Xc = np.einsum("nij,nj->ni", Rs[obs_v], Xs[obs_p]) + ts[obs_v]
        proj = Xc[:, :2] / Xc[:, 2:3]
        return ((proj - obs_xy) * sqrt_w).ravel()

    bar = tqdm(desc=desc, unit="iter", disable=not progress, leave=False)

    def callback(intermediate_result):
        bar.update(1)
        bar.set_postfix(cost=f"{intermediate_result.fun @ intermediate_result.fun / 2:.4g}")

    try:
        res = least_squares(residuals, x0, jac_sparsity=A, method="trf", loss=loss,
                            f_scale=loss_scale_px, x_scale="jac", tr_solver="lsmr",
                            ftol=ftol, max_nfev=max_nfev, callback=callback)
    finally:
        bar.close()
    return (*unpack(res.x), res.nfev)


def _observation_errors_px(R, t, X, obs_v, obs_p, obs_xy, f):
    """``(N,)`` undistorted reprojection error, pixels (normalised error x focal length)."""
    Xc = np.einsum("nij,nj->ni", R[obs_v], X[obs_p]) + t[obs_v]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm((Xc[:, :2] / Xc[:, 2:3] - obs_xy) * f[obs_v], axis=-1)
    return np.where(Xc[:, 2] > 0, err, np.inf)


# --------------------------------------------------------------------------- world frame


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


def _world_frame(points_3d, R, skeleton, ankle_height_mm, floor_spread_mm):
    """``(A (3, 3), o (3,), up_source)``: new coordinates ``A (x - o)`` (module doc, step 6)."""
    root = _mean_of(points_3d, skeleton, ("root", "lhip", "rhip"))
    top = _mean_of(points_3d, skeleton, ("neck", "lshoulder", "rshoulder", "head"))
    if root is None or top is None:
        raise PersonCalibrationError(
            f"skeleton {skeleton.name!r}: needs a hip or root joint and a neck, shoulder or "
            "head joint to tell up from down")
    trunk = top - root
    trunk = trunk[np.isfinite(trunk).all(-1)]
    if not len(trunk):
        raise PersonCalibrationError("no frame with both the hips and the shoulders "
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
        raise PersonCalibrationError("no ankle was triangulated: cannot place the floor")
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


# --------------------------------------------------------------------------- main entry


def extrinsics_from_person(
    points_2d: np.ndarray,
    scores: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray,
    image_sizes: np.ndarray,
    *,
    skeleton: Skeleton,
    height_mm: float | None = None,
    limb_lengths_mm: dict[str, float] | None = None,
    names: list[str] | None = None,
    min_score: float = 0.5,
    ransac_px: float = 4.0,
    loss: str = "soft_l1",
    loss_scale_px: float = 3.0,
    outlier_factor: float = 4.0,
    min_outlier_px: float = 2.0,
    rounds: int = 4,
    min_matches: int = 30,
    min_frames: int = 5,
    ankle_height_mm: float = 80.0,
    floor_spread_mm: float = 250.0,
    fix_swaps: bool = True,
    max_nfev: int = 200,
    seed: int = 0,
    progress: bool = False,
) -> PersonCalibration:
    """Calibrate the cameras' extrinsics from a person's synchronised 2D keypoints.

    Args:
        points_2d: ``(V, T, J, 2)`` distorted image pixels of ``skeleton``'s joints per
            camera and synchronised instant; NaN = missing.
        scores: ``(V, T, J)`` keypoint confidences in [0, 1] (below ``min_score``: unused).
        K: ``(V, 3, 3)``; dist: ``(V, 5)`` OpenCV ``(k1, k2, p1, p2, k3)``; both fixed.
        image_sizes: ``(V, 2)`` ``(width, height)``; keypoints outside are unused.
        skeleton: the joints' skeleton (limbs for the scale, ankles for the floor).
        height_mm / limb_lengths_mm: the scale prior, exactly one of them (module doc,
            step 5): the person's height, or ``{child joint name: limb length mm}``.
        names: camera names for messages and the summary (``cam0`` ... by default).
        Other keywords: the thresholds of the module doc; ``seed`` seeds RANSAC.
    Returns:
        a :class:`PersonCalibration` in the Z-up floor frame.
    Raises:
        PersonCalibrationError naming the camera when one shares too few keypoints
        with the others, or no reliable relative pose links it to them.
    """
    if (height_mm is None) == (limb_lengths_mm is None):
        raise PersonCalibrationError(
            "give exactly one scale prior, height_mm or limb_lengths_mm: keypoints alone fix "
            "the rig only up to scale")
    points_2d, scores, K, dist, image_sizes, names = _check_inputs(
        points_2d, scores, K, dist, image_sizes, skeleton, names)
    V, T, J = points_2d.shape[:3]
    P = T * J
    if limb_lengths_mm is None:
        if not (np.isfinite(height_mm) and height_mm > 0):
            raise ShapeError(f"height_mm: expected a positive height in mm, got {height_mm}")
        prior, scale_source = height_prior(skeleton, float(height_mm)), "height"
    else:
        prior = {str(k): float(v) for k, v in limb_lengths_mm.items()}
        for k, v in prior.items():
            skeleton.index(k)  # raises naming the unknown joint
            if not (np.isfinite(v) and v > 0) or k == skeleton.joint_names[skeleton.root]:
                raise ShapeError(f"limb_lengths_mm[{k!r}]: expected a positive length in mm "
                                 f"of the limb ending at a non-root joint, got {v}")
        scale_source = "limb_lengths"

    # 1. observations
    px = points_2d.reshape(V, P, 2)
    sc = np.nan_to_num(scores.reshape(V, P), nan=0.0)
    seen, xy, w = _observations(px, sc, K, dist, image_sizes, min_score)
    _check_coverage(seen, names, T, J, min_matches, min_frames)
    f = np.stack((K[:, 0, 0], K[:, 1, 1]), -1)  # (V, 2)

    # 2-3. relative poses, spanning tree, initial rig
    threshold = ransac_px / float(f.mean())
    pairs = _relative_poses(xy, seen, names, threshold, min_matches, seed)
    R, t, parent, edge_inliers = _initial_poses(xy, w, pairs, names, min_matches)
    fixed = next(v for v, p in parent.items() if p is None)

    # 4. bundle adjustment rounds with outlier rejection (and, after the first round,
    # the detector's left/right swaps fixed against the rig found so far)
    keep = seen.copy()
    X = triangulate_normalized(xy, w * keep, R, t)
    dropped, rounds_run, swapped = 0, 0, 0
    for r in range(rounds):
        use = keep & np.isfinite(X).all(-1)[None]
        use &= use.sum(0)[None] >= 2
        pts = np.flatnonzero(use.any(0))
        local = np.full(P, -1)
        local[pts] = np.arange(pts.size)
        obs_v, obs_p = np.nonzero(use)
        R, t, Xl, _ = _bundle_adjust(R, t, X[pts], obs_v, local[obs_p], xy[obs_v, obs_p],
                                     w[obs_v, obs_p], f, fixed, loss, loss_scale_px, max_nfev,
                                     progress, f"bundle adjustment {r + 1}/{rounds}")
        rounds_run += 1
        X = np.full((P, 3), np.nan)
        X[pts] = Xl
        if r == 0 and fix_swaps:
            px, sc, swapped = _fix_swaps(px, sc, K, dist, R, t, skeleton, T, min_score)
            if swapped:
                seen, xy, w = _observations(px, sc, K, dist, image_sizes, min_score)
                keep = seen.copy()
                X = triangulate_normalized(xy, w, R, t)
                continue
        err = _observation_errors_px(R, t, Xl, obs_v, local[obs_p], xy[obs_v, obs_p], f)
        limit = max(min_outlier_px, outlier_factor * float(np.median(err[np.isfinite(err)])))
        bad = ~(err <= limit)
        if r == rounds - 1 or not bad.any():
            break
        keep[obs_v[bad], obs_p[bad]] = False
        dropped += int(bad.sum())
        # points that lost a view are re-solved from the views they have left
        lost = np.zeros(P, dtype=bool)
        lost[obs_p[bad]] = True
        X[lost] = triangulate_normalized(xy[:, lost], (w * keep)[:, lost], R, t)
    use = keep & np.isfinite(X).all(-1)[None]
    use &= use.sum(0)[None] >= 2
    X[~use.any(0)] = np.nan

    # 5. scale
    points = X.reshape(T, J, 3)
    measured = limb_lengths(points, skeleton)
    ratios = [prior[n] / measured[skeleton.index(n)] for n in prior
              if np.isfinite(measured[skeleton.index(n)]) and measured[skeleton.index(n)] > 0]
    if not ratios:
        raise PersonCalibrationError(f"none of the prior's limbs {sorted(prior)} was "
                                     "triangulated: cannot fix the scale")
    s = float(np.median(ratios))
    points, t = points * s, t * s

    # 6. world frame: new = A (old - o); cameras R' = R A^T, t' = R o + t
    A, o, up_source = _world_frame(points, R, skeleton, ankle_height_mm, floor_spread_mm)
    t = np.einsum("vij,j->vi", R, o) + t
    R = R @ A.T
    points = (points - o) @ A.T

    # summaries: distorted-pixel errors of the inliers
    uv = project_points(points.reshape(1, P, 3), K, dist, R, t)  # (V, P, 2)
    err = np.linalg.norm(uv - px, axis=-1)
    cams, rms = [], np.full(V, np.nan)
    for v in range(V):
        e = err[v][use[v]]
        e = e[np.isfinite(e)]
        rms[v] = float(np.sqrt(np.mean(e**2))) if e.size else np.nan
        med = float(np.median(e)) if e.size else np.nan
        pv = parent.get(v)
        cams.append(CameraSummary(names[v], int(seen[v].sum()), int(e.size), float(rms[v]), med,
                                  None if pv is None else names[pv], int(edge_inliers[v])))
    return PersonCalibration(
        R=R, t=t, points_3d=points, rms_px=rms, cameras=tuple(cams), mm_per_unit=s,
        scale_source=scale_source, limb_lengths_mm=limb_lengths(points, skeleton),
        up_source=up_source, rounds=rounds_run, outliers=dropped,
        swaps=swapped)
