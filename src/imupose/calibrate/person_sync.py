r"""Time offsets between videos of a person without a calibration (intrinsics only)."""

from __future__ import annotations

import numpy as np

from imupose.calibrate.errors import CalibrationError
from imupose.geometry.camera import pixel_to_normalized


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
                raise CalibrationError(
                    f"view {v}: no lag within +-{max_lag} frames has {min_matches} confident "
                    "keypoints in common with the reference view")
            offsets[v] = lags[np.nanargmin(table[v])]
    return offsets, table
