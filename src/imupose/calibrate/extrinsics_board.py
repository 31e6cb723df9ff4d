r"""Camera extrinsics from one board seen by several cameras at the same instants.

Input: the intrinsics of every camera (fixed) and, per camera and frame, the board
detection (:func:`~imupose.calibrate.board.detect_board`) or ``None``. Frames are
synchronised: frame ``f`` of every camera is one instant, one board pose.

1. **Board poses.** Each detection gives the board's pose in its camera
   (``cv2.solvePnP`` + Levenberg-Marquardt); poses whose RMS error exceeds ``max_pnp_px``
   (a misdetection) are dropped.
2. **Pairwise poses.** Every frame two cameras share gives one estimate of their relative
   pose ``T_b T_a^-1``. The robust pair pose is the average of the estimates within
   ``pair_inlier_deg`` / ``pair_inlier_frac`` of their medoid (the estimate closest in
   rotation to all others); the number of inliers is the edge's weight.
3. **Pose graph.** A maximum spanning tree of the pair graph from the reference camera
   (the one sharing most frames) chains the pair poses into one pose per camera. A camera
   that shares no frame with the others stops here with a :class:`CalibrationError`
   naming it.
4. **Bundle adjustment** of all camera poses (the reference camera fixed) and all board
   poses on the corners' reprojection errors (px), ``scipy.optimize.least_squares``
   (``trf``, sparse Jacobian pattern, ``soft_l1`` loss of scale ``loss_scale_px``). One
   more round runs without the observations whose error exceeds
   ``max(outlier_factor * median, min_outlier_px)``.
5. **World frame.** ``world="board"`` (default): the board at the frame seen by most
   cameras, turned 180 deg about its x axis so that z points *out of* the printed face
   (up, for a board lying on the floor); origin at its corner 0. ``world="camera"``: the
   reference camera's frame. Millimetres (the board's), ``x_cam = R x_world + t``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from imupose.calibrate.board import Board
from imupose.calibrate.errors import CalibrationError
from imupose.calibrate.intrinsics import fit_board_pose
from imupose.errors import ShapeError
from imupose.geometry.camera import camera_to_pixel

_FLIP_X = np.diag([1.0, -1.0, -1.0])  # 180 deg about x: board z (into the face) -> out


@dataclass
class BoardExtrinsics:
    """Result of :func:`extrinsics_from_board` (V cameras, F frames).

    Attributes:
        R: ``(V, 3, 3)``, t: ``(V, 3)`` world -> camera, mm.
        board_R, board_t: ``(F, 3, 3)``, ``(F, 3)`` board -> world per frame (NaN where no
            camera used the frame).
        rms_px: ``(V,)`` RMS reprojection error of each camera's used corners.
        errors_px: per camera, the reprojection error (px) of every used corner.
        frames_used: ``(V,)`` number of frames each camera contributed.
        shared: ``(V, V)`` frames seen by both cameras (with a good pose in each).
        dropped: number of corner observations dropped as outliers.
    """

    names: list[str]
    R: np.ndarray
    t: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    rms_px: np.ndarray
    errors_px: list[np.ndarray]
    frames_used: np.ndarray
    shared: np.ndarray
    reference: int
    dropped: int = 0
    world: str = "board"
    info: dict = field(default_factory=dict)

    def summary(self) -> str:
        lines = [f"extrinsics from the board: {len(self.names)} cameras, reference "
                 f"{self.names[self.reference]}, world = {self.world}"]
        for v, n in enumerate(self.names):
            c = -self.R[v].T @ self.t[v]
            lines.append(f"  {n}: RMS {self.rms_px[v]:.3f} px over {len(self.errors_px[v])} "
                         f"corners in {self.frames_used[v]} frames; centre "
                         f"({c[0]:.0f}, {c[1]:.0f}, {c[2]:.0f}) mm")
        if self.dropped:
            lines.append(f"  {self.dropped} corner observations dropped as outliers")
        return "\n".join(lines)


def _T(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _inv(T) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return _T(R.T, -R.T @ t)


def _angle_deg(Ra, Rb) -> float:
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def _mean_rotation(Rs: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(Rs.sum(axis=0))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _pair_pose(cands: list[np.ndarray], inlier_deg: float, inlier_frac: float):
    Rs = np.stack([T[:3, :3] for T in cands])
    ts = np.stack([T[:3, 3] for T in cands])
    ang = np.array([[_angle_deg(a, b) for b in Rs] for a in Rs])
    med = int(np.argmin(ang.sum(axis=1)))
    tol_t = inlier_frac * np.linalg.norm(ts[med]) + 1e-9
    ok = (ang[med] <= inlier_deg) & (np.linalg.norm(ts - ts[med], axis=1) <= tol_t)
    return _T(_mean_rotation(Rs[ok]), ts[ok].mean(axis=0)), int(ok.sum())


def _max_spanning_tree(weights: np.ndarray, root: int) -> dict[int, int]:
    """``{child: parent}`` of Prim's maximum spanning tree over cameras reachable from root."""
    V = len(weights)
    parent: dict[int, int] = {}
    inside = {root}
    while True:
        best = None
        for a in inside:
            for b in range(V):
                if b not in inside and weights[a, b] > 0 and (
                        best is None or weights[a, b] > weights[best[0], best[1]]):
                    best = (a, b)
        if best is None:
            return parent
        parent[best[1]] = best[0]
        inside.add(best[1])


def _check_inputs(detections, K, dist, names):
    V = len(detections)
    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64)
    if V < 2:
        raise CalibrationError(f"extrinsics need at least 2 cameras, got {V}")
    if K.shape != (V, 3, 3) or dist.shape != (V, 5):
        raise ShapeError(f"K {K.shape} / dist {dist.shape}: expected ({V}, 3, 3) / ({V}, 5) "
                         "for the cameras of detections")
    F = {len(d) for d in detections}
    if len(F) != 1:
        raise ShapeError(f"detections: every camera needs the same number of frames, got "
                         f"{[len(d) for d in detections]}")
    names = list(names) if names is not None else [f"cam{v}" for v in range(V)]
    return V, F.pop(), K, dist, names


def extrinsics_from_board(
    board: Board,
    detections: list[list],
    K: np.ndarray,
    dist: np.ndarray,
    names: list[str] | None = None,
    *,
    world: str = "board",
    min_corners: int = 6,
    max_pnp_px: float = 5.0,
    pair_inlier_deg: float = 3.0,
    pair_inlier_frac: float = 0.1,
    loss_scale_px: float = 1.0,
    outlier_factor: float = 5.0,
    min_outlier_px: float = 2.0,
) -> BoardExtrinsics:
    """Extrinsics of V cameras from synchronised board detections (module doc).

    Args:
        detections: ``detections[v][f]`` = ``(ids (n,), corners (n, 2) px)`` or ``None``.
        K: ``(V, 3, 3)``, dist: ``(V, 5)`` intrinsics (fixed).
        world: ``"board"`` or ``"camera"`` (module doc, step 5).
    Raises:
        CalibrationError: a camera never sees the board, or shares no frame with the others.
    """
    V, F, K, dist, names = _check_inputs(detections, K, dist, names)
    if world not in ("board", "camera"):
        raise ShapeError(f"world: expected 'board' or 'camera', got {world!r}")
    if board.symmetric:
        raise CalibrationError(
            f"board {board.spec} looks the same turned by 180 deg, so cameras cannot agree on "
            "its corner order: use a checkerboard with one odd and one even number of inner "
            "corners (e.g. 4x7) or a ChArUco board")
    # 1. board pose in each camera and frame
    pose = np.full((V, F, 4, 4), np.nan)
    for v in range(V):
        for f, det in enumerate(detections[v]):
            if det is None or len(det[0]) < min_corners:
                continue
            rvec, tvec, res = fit_board_pose(board, det, K[v], dist[v])
            if np.sqrt(np.mean(np.sum(res ** 2, 1))) <= max_pnp_px:
                pose[v, f] = _T(cv2.Rodrigues(rvec)[0], tvec)
    seen = np.isfinite(pose[:, :, 0, 0])  # (V, F)
    for v in range(V):
        if not seen[v].any():
            raise CalibrationError(f"camera {names[v]}: the board {board.spec} was not found "
                                   f"(with >= {min_corners} corners) in any of its {F} frames")
    shared = (seen[:, None, :] & seen[None, :, :]).sum(-1)
    np.fill_diagonal(shared, 0)
    # 2. pairwise poses
    pair: dict[tuple[int, int], np.ndarray] = {}
    weights = np.zeros((V, V))
    for a in range(V):
        for b in range(a + 1, V):
            frames = np.flatnonzero(seen[a] & seen[b])
            if len(frames) == 0:
                continue
            cands = [pose[b, f] @ _inv(pose[a, f]) for f in frames]  # cam a -> cam b
            T_ab, n_in = _pair_pose(cands, pair_inlier_deg, pair_inlier_frac)
            pair[(a, b)], pair[(b, a)] = T_ab, _inv(T_ab)
            weights[a, b] = weights[b, a] = n_in
    # 3. pose graph -> initial camera poses (world = reference camera)
    ref = int(np.argmax(shared.sum(axis=1)))
    tree = _max_spanning_tree(weights, ref)
    missing = [v for v in range(V) if v != ref and v not in tree]
    if missing:
        placed = [names[v] for v in range(V) if v not in missing]
        detail = "; ".join(f"{names[v]}: board in {int(seen[v].sum())} frames, shared with "
                           + ", ".join(f"{names[u]} {int(shared[v, u])}" for u in range(V)
                                       if u != v) for v in missing)
        raise CalibrationError(
            f"camera(s) {', '.join(names[v] for v in missing)} never see the board in the same "
            f"frame as the others ({', '.join(placed)}): {detail}. Record frames where the "
            "board is visible to these cameras and at least one other at the same time")
    cam = np.zeros((V, 4, 4))
    cam[ref] = np.eye(4)
    order = [ref]
    while len(order) < V:
        for child, par in tree.items():
            if par in order and child not in order:
                cam[child] = pair[(par, child)] @ cam[par]
                order.append(child)
    # board -> world per frame: median-free choice, the camera with the most corners
    frames = np.flatnonzero(seen.any(axis=0))
    board_T = np.full((F, 4, 4), np.nan)
    for f in frames:
        v = max(np.flatnonzero(seen[:, f]), key=lambda u: len(detections[u][f][0]))
        board_T[f] = _inv(cam[v]) @ pose[v, f]
    # 4. bundle adjustment
    obs = _observations(board, detections, seen)
    cam, board_T, keep, err = _bundle_adjust(obs, cam, board_T, K, dist, ref, frames,
                                             loss_scale_px, None)
    limit = max(outlier_factor * float(np.median(err)), min_outlier_px)
    keep = err <= limit
    dropped = int((~keep).sum())
    if dropped:
        cam, board_T, keep, err = _bundle_adjust(obs, cam, board_T, K, dist, ref, frames,
                                                 loss_scale_px, keep)
    # 5. world frame
    f0 = None
    if world == "board":
        counts = seen.sum(axis=0)
        f0 = int(np.argmax(counts))  # first frame among those seen by most cameras
        W = board_T[f0] @ _T(_FLIP_X, np.zeros(3))  # new world -> old world
        cam = np.stack([c @ W for c in cam])
        Winv = _inv(W)
        board_T = np.stack([Winv @ b if np.isfinite(b).all() else b for b in board_T])
    errors = [err[(obs["cam"] == v) & keep] for v in range(V)]
    rms = np.array([np.sqrt(np.mean(e ** 2)) if len(e) else np.nan for e in errors])
    return BoardExtrinsics(names, cam[:, :3, :3].copy(), cam[:, :3, 3].copy(),
                           board_T[:, :3, :3].copy(), board_T[:, :3, 3].copy(), rms, errors,
                           seen.sum(axis=1), shared, ref, dropped, world,
                           {"world_frame": f0, "pair_inliers": weights})


def _observations(board: Board, detections, seen) -> dict:
    objp = board.object_points()
    cams, frames, obj, uv = [], [], [], []
    for v, per_cam in enumerate(detections):
        for f, det in enumerate(per_cam):
            if not seen[v, f]:
                continue
            ids, corners = det
            cams.append(np.full(len(ids), v))
            frames.append(np.full(len(ids), f))
            obj.append(objp[ids])
            uv.append(corners)
    return {"cam": np.concatenate(cams), "frame": np.concatenate(frames),
            "obj": np.concatenate(obj), "uv": np.concatenate(uv)}


def _project(params, obs, K, dist, ref, cam_slot, frame_slot, n_cam_params):
    cam_p = params[:n_cam_params].reshape(-1, 6)
    frm_p = params[n_cam_params:].reshape(-1, 6)
    V = len(K)
    Rc = np.repeat(np.eye(3)[None], V, 0)
    tc = np.zeros((V, 3))
    others = [v for v in range(V) if v != ref]
    if others:
        Rc[others] = Rotation.from_rotvec(cam_p[:, :3]).as_matrix()
        tc[others] = cam_p[:, 3:]
    Rf = Rotation.from_rotvec(frm_p[:, :3]).as_matrix()
    fi = frame_slot[obs["frame"]]
    ci = obs["cam"]
    Xw = np.einsum("nij,nj->ni", Rf[fi], obs["obj"]) + frm_p[fi, 3:]
    Xc = np.einsum("nij,nj->ni", Rc[ci], Xw) + tc[ci]
    return camera_to_pixel(Xc[:, None, :], K[ci], dist[ci])[:, 0]


def _bundle_adjust(obs, cam, board_T, K, dist, ref, frames, loss_scale_px, keep):
    V = len(cam)
    sel = np.ones(len(obs["cam"]), bool) if keep is None else keep
    sub = {k: v[sel] for k, v in obs.items()}
    others = [v for v in range(V) if v != ref]
    cam_slot = {v: i for i, v in enumerate(others)}
    frame_slot = np.full(len(board_T), -1)
    frame_slot[frames] = np.arange(len(frames))
    x0 = np.concatenate(
        [np.concatenate((Rotation.from_matrix(cam[v][:3, :3]).as_rotvec(), cam[v][:3, 3]))
         for v in others]
        + [np.concatenate((Rotation.from_matrix(board_T[f][:3, :3]).as_rotvec(),
                           board_T[f][:3, 3])) for f in frames])
    n_cam = 6 * len(others)

    def residuals(p):
        return (_project(p, sub, K, dist, ref, cam_slot, frame_slot, n_cam)
                - sub["uv"]).ravel()

    M = len(sub["cam"])
    pattern = lil_matrix((2 * M, len(x0)), dtype=np.int8)
    rows = np.arange(M)
    for k in range(6):
        fcol = n_cam + 6 * frame_slot[sub["frame"]] + k
        pattern[2 * rows, fcol] = 1
        pattern[2 * rows + 1, fcol] = 1
        has_cam = sub["cam"] != ref
        ccol = np.array([6 * cam_slot.get(int(c), 0) + k for c in sub["cam"]])
        pattern[2 * rows[has_cam], ccol[has_cam]] = 1
        pattern[2 * rows[has_cam] + 1, ccol[has_cam]] = 1
    sol = least_squares(residuals, x0, jac_sparsity=pattern, method="trf", loss="soft_l1",
                        f_scale=loss_scale_px, x_scale="jac", max_nfev=200)
    p = sol.x
    new_cam = cam.copy()
    for v in others:
        q = p[6 * cam_slot[v]: 6 * cam_slot[v] + 6]
        new_cam[v] = _T(Rotation.from_rotvec(q[:3]).as_matrix(), q[3:])
    new_board = board_T.copy()
    for i, f in enumerate(frames):
        q = p[n_cam + 6 * i: n_cam + 6 * i + 6]
        new_board[f] = _T(Rotation.from_rotvec(q[:3]).as_matrix(), q[3:])
    all_err = np.linalg.norm(_project(p, obs, K, dist, ref, cam_slot, frame_slot, n_cam)
                             - obs["uv"], axis=1)
    return new_cam, new_board, sel, all_err
