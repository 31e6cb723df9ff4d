r"""Camera intrinsics from views of a board: frame selection, calibration, outlier views.

:func:`calibrate_intrinsics` takes the board detections of one camera (one entry per image
or video frame, ``None`` where the board was not found) and

1. keeps the views with at least ``min_corners`` corners;
2. runs ``cv2.calibrateCamera`` (OpenCV model ``k1 k2 p1 p2 k3``; ``k3`` fixed at 0 unless
   ``fix_k3=False``: a few photos of a flat board do not constrain a sixth-order term);
3. drops the worst view while its RMS reprojection error exceeds
   ``max(outlier_factor * median view RMS, min_outlier_px)`` and more than ``min_views``
   views remain, recalibrating after each drop (a blurred or misdetected view pulls every
   parameter);
4. reports per-view RMS errors (with the final intrinsics; rejected views too) and the
   overall RMS over the used views.

:func:`select_views` picks, from many video frames, the subset that covers the image best
(greedy over a grid of image cells, then over board tilts), so that a long video does not
cost a calibration over thousands of near-identical frames.

:func:`rms_with_fixed_intrinsics` measures how well given intrinsics explain the
detections: each view's board pose alone is fitted (``cv2.solvePnP``, then Levenberg-
Marquardt refinement), so two distortion sets can be compared on the same corners.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from imupose.calibrate.board import Board
from imupose.calibrate.errors import CalibrationError

Detection = tuple[np.ndarray, np.ndarray] | None  # (ids (n,), corners (n, 2)) or None


@dataclass
class IntrinsicsResult:
    """One camera's intrinsics and the evidence behind them.

    Attributes:
        K: ``(3, 3)``; dist: ``(5,)`` ``k1 k2 p1 p2 k3``; image_size: ``(W, H)``.
        rms_px: RMS reprojection error over the corners of the used views.
        view_names: one name per input view (image file, ``video.mp4#frame``).
        view_rms_px: ``(n_views,)`` RMS of each view with the final intrinsics (its pose
            refitted for rejected views); NaN where the board was not found.
        used: ``(n_views,)`` bool, the views the final calibration used.
        status: per view ``"used"``, ``"not found"``, ``"rejected (x.xx px)"`` or
            ``"not selected"``.
        std_px: ``(4,)`` one-sigma uncertainty of fx, fy, cx, cy (OpenCV's estimate from
            the Jacobian and the residuals: it grows when the views cover little).
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float
    view_names: list[str]
    view_rms_px: np.ndarray
    used: np.ndarray
    status: list[str]
    std_px: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))  # fx fy cx cy 1-sigma
    detections: list = field(repr=False, default_factory=list)
    residuals: list = field(repr=False, default_factory=list)  # per view (n, 2) or None

    def summary(self) -> str:
        K, d = self.K, self.dist
        n_used, n_found = int(self.used.sum()), int(np.isfinite(self.view_rms_px).sum())
        return (f"{self.name}: fx {K[0, 0]:.1f} fy {K[1, 1]:.1f} cx {K[0, 2]:.1f} "
                f"cy {K[1, 2]:.1f} px, dist [{', '.join(f'{x:.4f}' for x in d)}], "
                f"RMS {self.rms_px:.3f} px over {n_used} views "
                f"(board found in {n_found} of {len(self.view_names)})")

    def to_dict(self) -> dict:
        return {
            "name": self.name, "image_size": list(self.image_size), "K": self.K.tolist(),
            "dist": self.dist.tolist(), "rms_px": self.rms_px,
            "std_fx_fy_cx_cy_px": [float(x) for x in self.std_px],
            "views": [{"view": n, "rms_px": None if not np.isfinite(r) else float(r),
                       "status": s}
                      for n, r, s in zip(self.view_names, self.view_rms_px, self.status)],
        }


def _view_arrays(board: Board, det) -> tuple[np.ndarray, np.ndarray]:
    ids, corners = det
    obj = board.object_points()[ids].astype(np.float32)
    return obj, corners.astype(np.float32).reshape(-1, 1, 2)


def _calibrate(obj, img, image_size, flags, K0=None, dist0=None):
    out = cv2.calibrateCameraExtended(obj, img, tuple(image_size), K0, dist0, flags=flags)
    _, K, dist, rvecs, tvecs, std_intrinsics = out[:6]
    return K, dist.reshape(-1)[:5], rvecs, tvecs, std_intrinsics.reshape(-1)[:4]


def _residuals(obj, img, K, dist, rvec, tvec) -> np.ndarray:
    proj = cv2.projectPoints(obj, rvec, tvec, K, dist)[0].reshape(-1, 2)
    return proj - img.reshape(-1, 2)


def _rms(res: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(res ** 2, axis=1))))


def fit_board_pose(board: Board, det, K, dist) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Board pose of one view with the intrinsics fixed.

    Returns:
        ``rvec`` ``(3,)``, ``tvec`` ``(3,)`` (board -> camera, mm) and the reprojection
        residuals ``(n, 2)`` px of the view's corners.
    """
    obj, img = _view_arrays(board, det)
    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE
                                  if len(obj) >= 4 else cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    return rvec.reshape(3), tvec.reshape(3), _residuals(obj, img, K, dist, rvec, tvec)


def rms_with_fixed_distortion(board: Board, detections: list[Detection], image_size,
                              dist, K0) -> tuple[float, np.ndarray]:
    """RMS (px) and ``K`` of a calibration whose distortion is held at ``dist`` (5,) while
    fx, fy, cx, cy and the board poses are fitted (from ``K0``): which distortion set the
    views support, with the rest free."""
    views = [_view_arrays(board, d) for d in detections if d is not None]
    if not views:
        raise CalibrationError("no view with the board found: nothing to measure")
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_TANGENT_DIST)
    K, _, rvecs, tvecs, _ = _calibrate([v[0] for v in views], [v[1] for v in views],
                                       image_size, flags, np.array(K0, np.float64),
                                       np.array(dist, np.float64).reshape(1, 5))
    res = np.concatenate([_residuals(o, p, K, dist, r, t)
                          for (o, p), r, t in zip(views, rvecs, tvecs)])
    return _rms(res), K


def rms_with_fixed_intrinsics(board: Board, detections: list[Detection], K, dist
                              ) -> tuple[float, np.ndarray]:
    """Overall and per-view RMS reprojection error (px) of ``K``/``dist`` on the views
    whose board was found (NaN per view elsewhere), each view's pose fitted alone."""
    per_view = np.full(len(detections), np.nan)
    sq, n = 0.0, 0
    for i, det in enumerate(detections):
        if det is None:
            continue
        res = fit_board_pose(board, det, K, dist)[2]
        per_view[i] = _rms(res)
        sq += float(np.sum(res ** 2))
        n += len(res)
    if n == 0:
        raise CalibrationError("no view with the board found: nothing to measure")
    return float(np.sqrt(sq / n)), per_view


def calibrate_intrinsics(
    board: Board,
    detections: list[Detection],
    image_size: tuple[int, int],
    view_names: list[str] | None = None,
    *,
    name: str = "camera",
    fix_k3: bool = True,
    fix_principal_point: bool = False,
    min_corners: int = 6,
    min_views: int = 3,
    outlier_factor: float = 3.0,
    min_outlier_px: float = 1.0,
) -> IntrinsicsResult:
    """Intrinsics of one camera from its board detections (module doc).

    Args:
        detections: one per view: ``(ids (n,), corners (n, 2) px)`` or ``None``.
        image_size: ``(W, H)`` of every view.
        view_names: names of the views for the report (default ``view 0`` ...).
    Raises:
        CalibrationError: fewer than ``min_views`` views with the board (names the camera).
    """
    names = list(view_names) if view_names is not None else [
        f"view {i}" for i in range(len(detections))]
    good = [i for i, d in enumerate(detections) if d is not None and len(d[0]) >= min_corners]
    if len(good) < min_views:
        raise CalibrationError(
            f"camera {name}: the board {board.spec} was found in {len(good)} of "
            f"{len(detections)} views; calibration needs at least {min_views} "
            "(show the whole board, sharp, at several angles and across the image)")
    flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | (
        cv2.CALIB_FIX_PRINCIPAL_POINT if fix_principal_point else 0)
    arrays = {i: _view_arrays(board, detections[i]) for i in good}
    used = list(good)
    rejected: dict[int, float] = {}
    while True:
        obj = [arrays[i][0] for i in used]
        img = [arrays[i][1] for i in used]
        K, dist, rvecs, tvecs, std = _calibrate(obj, img, image_size, flags)
        view_rms = np.array([_rms(_residuals(o, p, K, dist, r, t))
                             for o, p, r, t in zip(obj, img, rvecs, tvecs)])
        limit = max(outlier_factor * float(np.median(view_rms)), min_outlier_px)
        worst = int(np.argmax(view_rms))
        if view_rms[worst] <= limit or len(used) <= min_views:
            break
        rejected[used[worst]] = float(view_rms[worst])
        used.pop(worst)
    dist = np.concatenate((dist, np.zeros(5 - len(dist))))
    per_view = np.full(len(detections), np.nan)
    residuals: list = [None] * len(detections)
    status = ["not found" if d is None or len(d[0]) < min_corners else "used"
              for d in detections]
    for k, i in enumerate(used):
        residuals[i] = _residuals(*arrays[i], K, dist, rvecs[k], tvecs[k])
        per_view[i] = _rms(residuals[i])
    for i in rejected:
        residuals[i] = fit_board_pose(board, detections[i], K, dist)[2]
        per_view[i] = _rms(residuals[i])
        status[i] = f"rejected ({rejected[i]:.2f} px > limit)"
    total = np.concatenate([residuals[i] for i in used])
    mask = np.zeros(len(detections), bool)
    mask[used] = True
    return IntrinsicsResult(name, K, dist, tuple(image_size), _rms(total), names, per_view,
                            mask, status, std, list(detections), residuals)


# --------------------------------------------------------------------------- frame selection


def select_views(detections: list[Detection], image_size: tuple[int, int], max_views: int = 40,
                 grid: int = 8) -> list[int]:
    """Indices of at most ``max_views`` views that together cover the image best.

    Greedy: each step takes the view whose board (convex hull of its corners) covers the
    most grid cells (``grid x grid`` over the image) not covered yet; ties, and the steps
    after the image is covered, prefer board orientations (tilt of the board's corner grid,
    from its homography) not chosen yet.
    """
    W, H = image_size
    found = [i for i, d in enumerate(detections) if d is not None and len(d[0]) >= 4]
    if len(found) <= max_views:
        return found
    cells, tilts = {}, {}
    for i in found:
        corners = detections[i][1]
        hull = cv2.convexHull(corners.astype(np.float32))
        mask = np.zeros((grid, grid), np.uint8)
        scaled = (hull.reshape(-1, 2) * [grid / W, grid / H]).astype(np.int32)
        cv2.fillConvexPoly(mask, scaled, 1)
        cells[i] = mask.astype(bool)
        # Tilt signature: apparent aspect and in-plane angle of the corner spread.
        centred = corners - corners.mean(axis=0)
        evals, evecs = np.linalg.eigh(np.cov(centred.T))
        angle = np.degrees(np.arctan2(evecs[1, 1], evecs[0, 1])) % 180
        aspect = np.sqrt(evals[0] / max(evals[1], 1e-9))
        tilts[i] = (int(angle // 30), int(min(aspect, 0.99) * 4))
    chosen: list[int] = []
    covered = np.zeros((grid, grid), bool)
    seen_tilts: set = set()
    remaining = set(found)
    while remaining and len(chosen) < max_views:
        best = max(remaining, key=lambda i, covered=covered: (
            int((cells[i] & ~covered).sum()), tilts[i] not in seen_tilts, -i))
        chosen.append(best)
        covered |= cells[best]
        seen_tilts.add(tilts[best])
        remaining.discard(best)
    return sorted(chosen)
