r"""Camera extrinsics from a person moving through the volume (no board, no clicked points).

Every camera sees the same body joints at the same instants, so each (instant, joint) is one
3D point seen by several cameras -- a point cloud of body joints plays the part of a board.
With the intrinsics known (``K``, ``dist``; kept fixed, not refined):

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
   times the focal length). After the first round the detector's left/right label swaps
   are fixed against the rig found so far (:func:`imupose.video.flips.find_swaps`, per
   camera, instant and limb group; ``fix_swaps``); after each later round, observations
   whose error exceeds ``max(min_outlier_px, outlier_factor * median)`` are dropped and
   the adjustment runs again (at most ``rounds`` rounds, fewer when nothing is dropped).
   The implementation is :mod:`imupose.calibrate.sparse_ba`.
5. **Scale.** The reconstruction is only known up to scale: the person gives it. With
   ``limb_lengths_mm`` (``{child joint name: mm}``, the skeleton's limb ``parent -> child``),
   the scale is the median over those limbs of prior / measured (measured = median over the
   sequence). With ``height_mm``, the prior lengths are the classic fractions of body height
   (Drillis & Contini 1966, as tabulated in Winter, *Biomechanics and Motor Control of Human
   Movement*): thigh 0.245, shank 0.246, upper arm 0.186, forearm 0.146. Keypoint detectors
   do not place joints where anatomists do (with the Qualisys calibration, MediaPipe's
   thighs and shanks on the Pose2Sim demo are 367-394 mm, the fractions' values for a
   1.53-1.61 m person), so ``height_mm`` fixes the scale only to ~10 %; limb lengths
   measured with the same detector do better.
6. **World frame** (the repository's: Z up, floor at z = 0, mm;
   :mod:`imupose.calibrate.person_frame`). Up is the mean trunk direction (hips -> shoulders)
   made orthogonal to the floor directions that the ankles span: ankle positions of planted
   feet (the slower half of the frames in the lower half of each ankle's track) lie on a
   plane ``ankle_height_mm`` above the floor; each principal direction of them with a spread
   (std) of at least ``floor_spread_mm`` and within 15 deg of the trunk's horizontal is a
   floor direction (two such: up is the plane's normal). A person who stands still or leans
   leaves up as the trunk's mean direction, a few degrees off vertical. The floor
   is ``ankle_height_mm`` below the stance ankles' median height; the origin is the mean
   hip centre dropped onto the floor; +Y is the first camera's viewing direction
   along the floor, X = Y x Z.

The camera model is the repository's (docs/video.md, docs/design.md): ``x_cam = R x_world + t``,
mm, OpenCV distortion ``(k1, k2, p1, p2, k3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imupose.calibrate.errors import CalibrationError
from imupose.calibrate.person_frame import height_prior, limb_lengths, world_frame
from imupose.calibrate.sparse_ba import (
    bundle_adjust,
    observation_errors_px,
    triangulate_normalized,
)
from imupose.errors import ShapeError, check_shape
from imupose.geometry.camera import pixel_to_normalized, project_points
from imupose.geometry.rig import Rig
from imupose.skeleton import Skeleton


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


def _fix_swaps(px, sc, rig: Rig, skeleton, T, min_score):
    """Relabel left/right swaps of the detector (:mod:`imupose.video.flips`) against the
    current ``rig``; returns the relabelled ``px (V, P, 2)``, ``sc (V, P)`` and the number of
    (camera, instant, limb group) relabelled."""
    from imupose.video.flips import apply_swaps, find_swaps

    V, J = len(px), skeleton.num_joints
    x = px.reshape(V, T, J, 2).transpose(1, 0, 2, 3)  # (T, V, J, 2)
    c = sc.reshape(V, T, J).transpose(1, 0, 2)
    swaps = find_swaps(x, c, rig, skeleton, min_confidence=min_score)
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
        R, t, Xl, _ = bundle_adjust(R, t, X[pts], obs_v, local[obs_p], xy[obs_v, obs_p],
                                     w[obs_v, obs_p], f, fixed, loss, loss_scale_px, max_nfev,
                                     progress, f"bundle adjustment {r + 1}/{rounds}")
        rounds_run += 1
        X = np.full((P, 3), np.nan)
        X[pts] = Xl
        if r == 0 and fix_swaps:
            px, sc, swapped = _fix_swaps(px, sc, Rig(names, K, dist, R, t), skeleton, T,
                                         min_score)
            if swapped:
                seen, xy, w = _observations(px, sc, K, dist, image_sizes, min_score)
                keep = seen.copy()
                X = triangulate_normalized(xy, w, R, t)
                continue
        err = observation_errors_px(R, t, Xl, obs_v, local[obs_p], xy[obs_v, obs_p], f)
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
    A, o, up_source = world_frame(points, R, skeleton, ankle_height_mm, floor_spread_mm)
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
