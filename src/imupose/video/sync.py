r"""Time offsets between unsynchronised videos (to a fraction of a frame), from 2D tracks.

Convention: ``offsets[v] = k`` means frame ``i`` of the reference view and frame
``i + k`` of view ``v`` show the same instant (``offsets[reference] = 0``). Each view is
compared with the reference over the lags ``-max_lag .. max_lag``:

- ``"epipolar"`` (default; uses the calibration): for lag ``k`` the pairs
  ``(x_ref(i, j), x_v(i + k, j))`` of confident joints must satisfy the epipolar
  constraint ``x_v^T E x_ref = 0`` (``E = [t]_x R`` of the pair, undistorted normalised
  coordinates). The score is the median symmetric epipolar distance in pixels
  (``f (|x_v^T E x_ref| / |(E x_ref)_12| + |x_v^T E x_ref| / |(E^T x_v)_12|) / 2``, ``f``
  the pair's mean focal length); the lag with the smallest median wins. The median shrugs
  off the left/right swaps and misdetections of a real 2D detector.
- ``"speed"`` (no calibration needed): joint speeds ``s(i, j) = |x(i+1, j) - x(i, j)|``
  (px per frame) are correlated between views -- the person speeds up and slows down at
  the same instants in every view, even though the projected speeds differ. Score =
  mean over joints of the Pearson correlation of ``s_ref(i, j)`` and ``s_v(i + k, j)``,
  weighted by the number of valid pairs; the largest wins.

A lag needs at least ``min_overlap`` frames in common. All integer lags are scored on the
*same* reference frames (those that have a partner at every lag), so that the scores of
two lags compare the same instants.

**Sub-frame offset** (``"epipolar"``; :func:`subframe_offset`): around the best integer
lag ``k``, the view's joint tracks are interpolated linearly in time (in undistorted
normalised coordinates) at lags ``tau`` in ``[k - 1, k + 1]`` (steps of 0.02 frame, refined
by a parabola through the three lowest). The cost is the sum over *all* confident joints
of all reference frames that have partners over the whole window of the truncated squared
epipolar distance ``min(d, cap)^2`` (``cap`` = 3 x the median distance at ``k``, at least
2 px: a misdetection counts as ``cap^2`` at every lag and so cannot move the minimum).
Its argmin is the estimate (a minimum at the window's edge moves the window there, up to
three times); the integer offset used to pair frames is its rounding. A 95 %
interval comes from a moving-block bootstrap over reference frames (blocks of 10 frames,
200 resamples: neighbouring frames are not independent). ``SyncResult.warnings`` flags
views whose interval straddles a half frame, i.e. where two integer offsets are near a
tie. Cutting ``c`` frames from the start of a view's video moves its estimate by ``c``
(up to the few frames that the cut removes from the evidence;
``tests/video/test_video_sync.py`` and ``benchmarks/heatmap_backend.py`` check it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from imupose.errors import ImuposeError, ShapeError
from imupose.geometry.camera import Camera, pixel_to_normalized

SYNC_METHODS = ("epipolar", "speed")
SUBFRAME_BLOCK = 64  # reference frames of the sub-frame cost computed at once


@dataclass(frozen=True)
class SyncResult:
    """Estimated offsets (``(V,)`` int, see module doc) and the score of every lag.

    Attributes:
        lags: ``(2 max_lag + 1,)`` the lags tried.
        scores: ``(V, len(lags))`` score per view and lag (NaN = not enough overlap; the
            reference row is NaN). Lower is better for ``"epipolar"``, higher for
            ``"speed"``.
        fractional: ``(V,)`` sub-frame offsets (module doc; ``"speed"``: the vertex of the
            parabola through the scores at the best lag and its neighbours).
        interval: ``(V, 2)`` 95 % bootstrap interval of ``fractional`` (NaN for
            ``"speed"`` and for the reference).
    """

    offsets: np.ndarray
    lags: np.ndarray
    scores: np.ndarray
    method: str
    reference: int
    fractional: np.ndarray | None = None
    interval: np.ndarray | None = None

    @property
    def fractional_offsets(self) -> np.ndarray:
        """``(V,)`` sub-frame offsets (the pipeline pairs whole frames: ``offsets``)."""
        if self.fractional is not None:
            return self.fractional
        return parabola_offsets(self.offsets, self.lags, self.scores, self.reference)

    def warnings(self, names: list[str] | None = None, margin: float = 0.0) -> list[str]:
        """One line per view whose 95 % interval (grown by ``margin`` frames) contains a
        half-integer offset: two integer offsets are near a tie there."""
        if self.interval is None:
            return []
        out = []
        for v, (lo, hi) in enumerate(self.interval):
            if v == self.reference or not np.isfinite([lo, hi]).all():
                continue
            if np.floor(lo - margin + 0.5) != np.floor(hi + margin + 0.5):
                name = names[v] if names else f"view {v}"
                k0, k1 = int(np.floor(lo - margin + 0.5)), int(np.floor(hi + margin + 0.5))
                out.append(f"{name}: sub-frame offset {self.fractional[v]:+.2f} (95 % "
                           f"interval {lo:+.2f}..{hi:+.2f}) is near a tie between integer "
                           f"offsets {k0:+d} and {k1:+d}; frames are paired at "
                           f"{int(self.offsets[v]):+d}")
        return out


def parabola_offsets(offsets, lags, scores, reference) -> np.ndarray:
    """``(V,)``: the vertex of the parabola through the scores at the best lag and its two
    neighbours (the integer offset where a neighbour is missing)."""
    out = np.asarray(offsets).astype(np.float64)
    for v in range(len(out)):
        if v == reference:
            continue
        i = int(np.flatnonzero(lags == offsets[v])[0])
        if 0 < i < len(lags) - 1:
            a, b, c = scores[v, i - 1:i + 2]
            curv = a - 2 * b + c
            if np.isfinite([a, b, c]).all() and curv != 0:
                out[v] += float(np.clip(0.5 * (a - c) / curv, -0.5, 0.5))
    return out


def _check_tracks(joints_2d, confidence):
    if len(joints_2d) != len(confidence) or len(joints_2d) < 2:
        raise ImuposeError("offset estimation needs the 2D tracks of at least two views")
    J = None
    for v, (x, c) in enumerate(zip(joints_2d, confidence)):
        x, c = np.asarray(x), np.asarray(c)
        if x.ndim != 3 or x.shape[-1] != 2 or c.shape != x.shape[:2]:
            raise ShapeError(f"view {v}: expected joints (T, J, 2) and confidence (T, J), got "
                             f"{x.shape} and {c.shape}")
        if J is not None and x.shape[1] != J:
            raise ShapeError(f"view {v}: {x.shape[1]} joints, view 0 has {J}")
        J = x.shape[1]


def _lag_pairs(T_ref: int, T_v: int, k: int) -> tuple[slice, slice]:
    """Reference frames ``i`` and view frames ``i + k`` that both exist."""
    lo, hi = max(0, -k), min(T_ref, T_v - k)
    return slice(lo, max(lo, hi)), slice(lo + k, max(lo, hi) + k)


def essential_matrix(cam_a: Camera, cam_b: Camera) -> np.ndarray:
    """``E`` with ``x_b^T E x_a = 0`` for normalised homogeneous coordinates of one point."""
    R_ab = cam_b.R @ cam_a.R.T
    t_ab = cam_b.t - R_ab @ cam_a.t
    tx = np.array([[0, -t_ab[2], t_ab[1]], [t_ab[2], 0, -t_ab[0]], [-t_ab[1], t_ab[0], 0]])
    return tx @ R_ab


def _normalized_epipolar(na: np.ndarray, nb: np.ndarray, E: np.ndarray,
                         f: float) -> np.ndarray:
    """Symmetric epipolar distance (px, ``f`` = mean focal length) of undistorted
    normalised points ``na``/``nb`` ``(..., 2)``."""
    ha = np.concatenate((na, np.ones_like(na[..., :1])), axis=-1)  # (..., 3)
    hb = np.concatenate((nb, np.ones_like(nb[..., :1])), axis=-1)
    la = ha @ E.T  # epipolar lines in b
    lb = hb @ E  # epipolar lines in a
    r = np.abs((hb * la).sum(-1))
    return 0.5 * f * (r / np.linalg.norm(la[..., :2], axis=-1)
                      + r / np.linalg.norm(lb[..., :2], axis=-1))


def _mean_focal(cam_a: Camera, cam_b: Camera) -> float:
    return 0.25 * float(cam_a.K[0, 0] + cam_a.K[1, 1] + cam_b.K[0, 0] + cam_b.K[1, 1])


def _normalized_track(x: np.ndarray, cam: Camera) -> np.ndarray:
    """``(T, J, 2)`` pixels -> undistorted normalised coordinates (NaN stays NaN)."""
    return pixel_to_normalized(x.reshape(-1, 2), cam.K, cam.dist).reshape(x.shape)


def epipolar_distance(x_a: np.ndarray, x_b: np.ndarray, cam_a: Camera,
                      cam_b: Camera) -> np.ndarray:
    """Symmetric epipolar distance (pixels) of image points ``x_a``/``x_b`` ``(..., 2)``
    (distorted pixels of ``cam_a``/``cam_b``); NaN where a point is NaN."""
    shape = x_a.shape[:-1]
    na = pixel_to_normalized(x_a.reshape(-1, 2), cam_a.K, cam_a.dist)  # (P, 2)
    nb = pixel_to_normalized(x_b.reshape(-1, 2), cam_b.K, cam_b.dist)
    d = _normalized_epipolar(na, nb, essential_matrix(cam_a, cam_b), _mean_focal(cam_a, cam_b))
    return d.reshape(shape)


def _common_frames(T_ref: int, T_v: int, lo_lag: int, hi_lag: int) -> np.ndarray:
    """Reference frames ``i`` with a view frame ``i + k`` for every ``k`` in
    ``[lo_lag, hi_lag]``."""
    return np.arange(max(0, -lo_lag), max(max(0, -lo_lag), min(T_ref, T_v - hi_lag)))


def _epipolar_scores(x_ref, c_ref, x_v, c_v, cam_ref, cam_v, lags, min_conf, min_overlap):
    scores = np.full(len(lags), np.nan)
    i = _common_frames(len(x_ref), len(x_v), int(lags[0]), int(lags[-1]))
    if len(i) < min_overlap:  # short videos: each lag on its own overlap
        pairs = [_lag_pairs(len(x_ref), len(x_v), int(k)) for k in lags]
        pairs = [(np.arange(a.start, a.stop), np.arange(b.start, b.stop)) for a, b in pairs]
    else:
        pairs = [(i, i + int(k)) for k in lags]
    for n, (a, b) in enumerate(pairs):
        if len(a) < min_overlap:
            continue
        ok = (c_ref[a] >= min_conf) & (c_v[b] >= min_conf)  # (n, J)
        if ok.sum() < min_overlap:
            continue
        d = epipolar_distance(x_ref[a][ok], x_v[b][ok], cam_ref, cam_v)
        scores[n] = np.nanmedian(d)
    return scores


def subframe_offset(x_ref, c_ref, x_v, c_v, cam_ref: Camera, cam_v: Camera, k: int,
                    min_conf: float = 0.5, step: float = 0.02, num_boot: int = 200,
                    block: int = 10, seed: int = 0) -> tuple[float, np.ndarray]:
    """Sub-frame offset of view ``v`` around integer lag ``k`` (module doc).

    Args:
        x_ref, x_v: ``(T, J, 2)`` image pixels; c_ref, c_v: ``(T, J)`` confidences.
    Returns:
        the offset (frames; NaN without evidence) and its ``(2,)`` 95 % interval.
    """
    i = _common_frames(len(x_ref), len(x_v), k - 1, k + 2)  # floor/ceil over the window
    if len(i) < 2:
        return float("nan"), np.full(2, np.nan)
    na, nv = _normalized_track(x_ref, cam_ref), _normalized_track(x_v, cam_v)
    ok_v = np.isfinite(nv).all(-1) & (c_v >= min_conf)  # (T_v, J)
    # a pair counts only where the view is confident at every frame the window reads
    ok = (c_ref[i] >= min_conf) & np.isfinite(na[i]).all(-1)
    for m in range(k - 1, k + 3):
        ok &= ok_v[i + m]
    if ok.sum() < 2:
        return float("nan"), np.full(2, np.nan)
    taus = k + np.arange(-1.0, 1.0 + step / 2, step)  # (S,)
    fl = np.floor(taus).astype(int)
    alpha_all = taus - fl  # (S,)
    E, f = essential_matrix(cam_ref, cam_v), _mean_focal(cam_ref, cam_v)

    def distances(sel: np.ndarray, which: np.ndarray) -> np.ndarray:
        """``(len(which), len(sel), J)`` distances at lags ``taus[which]`` of frames
        ``i[sel]``."""
        ii = i[sel]
        alpha = alpha_all[which][:, None, None, None]
        lo = nv[ii[None, :] + fl[which][:, None]]  # (s, n, J, 2)
        hi = nv[np.minimum(ii[None, :] + fl[which][:, None] + 1, len(nv) - 1)]
        interp = (1 - alpha) * lo + alpha * np.where(alpha > 0, hi, lo)
        return _normalized_epipolar(np.broadcast_to(na[ii], interp.shape), interp, E, f)

    # In blocks of reference frames: the (S, n, J, 2) interpolations of a whole long
    # video would take ~100 kB a frame; per_frame (S, n) is what the bootstrap needs.
    blocks = [np.arange(a, min(len(i), a + SUBFRAME_BLOCK))
              for a in range(0, len(i), SUBFRAME_BLOCK)]
    centre = int(np.argmin(np.abs(taus - k)))
    d_centre = np.concatenate([distances(b, np.array([centre]))[0] for b in blocks])  # (n, J)
    cap = max(2.0, 3.0 * float(np.median(d_centre[ok])))
    every = np.arange(len(taus))
    per_frame = np.concatenate(
        [np.where(ok[b], np.minimum(distances(b, every), cap) ** 2, 0.0).sum(-1)
         for b in blocks], axis=1)  # (S, n)

    def argmin(cost: np.ndarray) -> float:
        s = int(np.argmin(cost))
        if 0 < s < len(cost) - 1:
            a, b, c = cost[s - 1:s + 2]
            curv = a - 2 * b + c
            if curv > 0:
                return float(taus[s] + step * np.clip(0.5 * (a - c) / curv, -0.5, 0.5))
        return float(taus[s])

    best = argmin(per_frame.sum(1))
    n = per_frame.shape[1]
    rng = np.random.default_rng(seed)
    block = max(1, min(block, n))
    starts = rng.integers(0, n - block + 1, size=(num_boot, -(-n // block)))
    # one resample's (n,) frame indices at a time: (B, n) of them would take 1.6 kB a frame
    boot = np.array([argmin(per_frame[:, (s[:, None] + np.arange(block)).reshape(-1)[:n]]
                            .sum(1)) for s in starts])
    return best, np.percentile(boot, [2.5, 97.5])


def joint_speeds(joints_2d: np.ndarray, confidence: np.ndarray,
                 min_conf: float) -> np.ndarray:
    """``(T, J)`` speed ``|x(i+1) - x(i)|`` px/frame (last frame NaN; NaN if unsure)."""
    v = np.linalg.norm(np.diff(joints_2d, axis=0), axis=-1)  # (T-1, J)
    ok = (confidence[1:] >= min_conf) & (confidence[:-1] >= min_conf)
    v = np.where(ok, v, np.nan)
    return np.concatenate((v, np.full((1, v.shape[1]), np.nan)))


def _speed_scores(s_ref, s_v, lags, min_overlap):
    scores = np.full(len(lags), np.nan)
    for n, k in enumerate(lags):
        a, b = _lag_pairs(len(s_ref), len(s_v), int(k))
        total, weight = 0.0, 0
        for j in range(s_ref.shape[1]):
            p, q = s_ref[a, j], s_v[b, j]
            ok = np.isfinite(p) & np.isfinite(q)
            if ok.sum() < min_overlap:
                continue
            p, q = p[ok] - p[ok].mean(), q[ok] - q[ok].mean()
            den = np.sqrt((p * p).sum() * (q * q).sum())
            if den > 0:
                total += ok.sum() * float((p * q).sum() / den)
                weight += int(ok.sum())
        if weight:
            scores[n] = total / weight
    return scores


def estimate_offsets(
    joints_2d: list[np.ndarray],
    confidence: list[np.ndarray],
    cameras: list[Camera] | None = None,
    max_lag: int = 10,
    method: str = "epipolar",
    reference: int = 0,
    min_confidence: float = 0.5,
    min_overlap: int = 10,
) -> SyncResult:
    """Offsets of every view against ``reference`` (module doc for the convention).

    Args:
        joints_2d: per view ``(T_v, J, 2)`` image pixels (NaN = not found).
        confidence: per view ``(T_v, J)`` (e.g. heatmap peaks).
        cameras: per view, needed by ``"epipolar"``.
        max_lag: lags ``-max_lag .. max_lag`` are tried.
    """
    if method not in SYNC_METHODS:
        raise ImuposeError(f"unknown sync method {method!r}; expected one of {SYNC_METHODS}")
    _check_tracks(joints_2d, confidence)
    V = len(joints_2d)
    if not 0 <= reference < V:
        raise ImuposeError(f"reference view {reference} out of range for {V} views")
    if method == "epipolar" and (cameras is None or len(cameras) != V):
        raise ImuposeError("epipolar offset estimation needs one camera per view")
    lags = np.arange(-int(max_lag), int(max_lag) + 1)
    x = [np.asarray(a, dtype=np.float64) for a in joints_2d]
    c = [np.nan_to_num(np.asarray(a, dtype=np.float64), nan=0.0) for a in confidence]
    scores = np.full((V, len(lags)), np.nan)
    if method == "speed":
        s = [joint_speeds(a, b, min_confidence) for a, b in zip(x, c)]
    with torch.no_grad():
        for v in range(V):
            if v == reference:
                continue
            if method == "epipolar":
                scores[v] = _epipolar_scores(x[reference], c[reference], x[v], c[v],
                                             cameras[reference], cameras[v], lags,
                                             min_confidence, min_overlap)
            else:
                scores[v] = _speed_scores(s[reference], s[v], lags, min_overlap)
    offsets = np.zeros(V, dtype=np.int64)
    for v in range(V):
        if v == reference:
            continue
        if not np.isfinite(scores[v]).any():
            raise ImuposeError(f"view {v}: no lag within +-{max_lag} frames has {min_overlap} "
                               "frames of confident joints in common with the reference")
        best = np.nanargmin(scores[v]) if method == "epipolar" else np.nanargmax(scores[v])
        offsets[v] = lags[best]
    if method != "epipolar":
        return SyncResult(offsets, lags, scores, method, reference)
    fractional = offsets.astype(np.float64)
    interval = np.full((V, 2), np.nan)
    for v in range(V):
        if v == reference:
            continue
        k = int(offsets[v])
        for _ in range(3):  # a minimum at the window's edge: centre the window on it
            f, ci = subframe_offset(x[reference], c[reference], x[v], c[v],
                                    cameras[reference], cameras[v], k, min_confidence)
            if not np.isfinite(f) or abs(f - k) < 1.0 - 1e-9:
                break
            k = int(np.floor(f + 0.5))
        if np.isfinite(f) and abs(f) <= max_lag:
            fractional[v], interval[v] = f, ci
            offsets[v] = int(np.floor(f + 0.5))
    return SyncResult(offsets, lags, scores, method, reference, fractional, interval)


def aligned_frames(offsets: np.ndarray, num_frames: list[int]) -> np.ndarray:
    """``(N, V)`` frame index of each view at every instant all views have.

    Row ``n`` is reference frame ``i_n`` and view ``v``'s frame ``i_n + offsets[v]``;
    the instants run over the reference frames for which every view has that frame.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    lo = max(0, *(-offsets))
    hi = min(int(T) - int(o) for T, o in zip(num_frames, offsets))
    if hi - lo < 1:
        raise ImuposeError(f"with offsets {offsets.tolist()} the videos of {list(num_frames)} "
                           "frames have no frame in common")
    ref = np.arange(lo, hi)
    return ref[:, None] + offsets[None, :]
