r"""Temporal consistency: an optional, bone-length-preserving smoothing of per-frame poses.

Per-frame estimators (triangulation, PSM, ORPSM) ignore time; their errors are partly
jitter and partly isolated gross failures. :func:`smooth_poses` (off unless called;
``imupose video/estimate --smooth``):

1. outlier samples: per joint, the distance ``r(t)`` to a centred running median of the
   track (``median_window`` frames); samples with ``r > max(outlier_mm, outlier_mads *
   1.4826 * MAD(r))`` (the MAD over the whole segment) become missing, as do NaN joints;
2. gaps: a run of at most ``max_gap`` missing samples with an estimate on both sides is
   linearly interpolated; a longer run, or one at a segment's start or end, stays NaN --
   a joint that no view saw for longer than that is not invented;
3. a low-pass filter along time of every finite run of each joint: Savitzky-Golay
   (``window`` frames, ``polyorder``; the least-squares polynomial of the window, also at
   the run's ends, so a constant-velocity track is kept) or a Gaussian (``sigma`` frames,
   the run's end values repeated); runs shorter than the filter are left as they are;
4. bone lengths re-imposed along the kinematic tree, keeping the smoothed directions::

       X_c <- X_p + l_c (X~_c - X~_p) / ||X~_c - X~_p||    parents first, root kept

   with ``l_c`` the median over the segment of the input's limb lengths (or given); a
   joint whose parent is NaN keeps its smoothed position.

All steps run per segment (clip), never across a boundary.

**In chunks, exactly.** The segment-wide quantities (the outlier thresholds, the bone
lengths) are computed first (:func:`plan_smoothing`, from the ``(N, J, 3)`` input in
blocks); then every output frame depends only on input frames within
:func:`smoothing_halo` of it (running median ``median_window // 2`` + gap ``max_gap + 1``
+ filter ``window - 1`` or the Gaussian's radius), so :func:`temporal_stage` smooths a
chunk from the chunk and that halo of neighbours, and the result is the same, bit for
bit, whatever ``chunk_frames`` (every sum is taken in the same order).
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_coeffs

from imupose.errors import ImuposeError, ShapeError
from imupose.skeleton import Skeleton

SMOOTHERS = ("savgol", "gaussian")

# What the temporal stage did to each joint sample (the ``smooth_status`` key, (N, J) int8).
SMOOTHED = 0  # an estimate, smoothed
OUTLIER_REPLACED = 1  # an outlier, replaced by the interpolation of its neighbours
GAP_FILLED = 2  # missing in the input, interpolated across a gap <= max_gap
MISSING = 3  # missing in the input, left NaN (a longer gap, or at a segment's end)
OUTLIER_DROPPED = 4  # an outlier, left NaN (no interpolation allowed there)
SMOOTH_STATUS = ("smoothed", "outlier replaced", "gap filled", "missing",
                 "outlier dropped")


@dataclass(frozen=True)
class TemporalConfig:
    """Settings of :func:`smooth_poses` (``imupose ... --smooth-option KEY=VALUE``).

    Attributes:
        method: ``"savgol"`` or ``"gaussian"``.
        window: Savitzky-Golay window (frames, odd). polyorder: its polynomial degree.
        sigma: Gaussian standard deviation (frames).
        median_window: running median of the outlier test (frames).
        outlier_mm: samples farther than this from the running median may be outliers...
        outlier_mads: ...and farther than this many robust standard deviations.
        max_gap: longest run of missing samples interpolated (frames; 0: none).
        preserve_bone_lengths: re-impose the (median) bone lengths after smoothing.
    """

    method: str = "savgol"
    window: int = 7
    polyorder: int = 2
    sigma: float = 1.0
    median_window: int = 7
    outlier_mm: float = 80.0
    outlier_mads: float = 4.0
    max_gap: int = 5
    preserve_bone_lengths: bool = True

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise ImuposeError(f"TemporalConfig.{name}: expected {expected}, got "
                               f"{getattr(self, name)!r}")

        def integer(name: str) -> bool:
            v = getattr(self, name)
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

        if self.method not in SMOOTHERS:
            fail("method", f"one of {SMOOTHERS}")
        if not integer("window") or self.window < 1 or self.window % 2 == 0:
            fail("window", "an odd integer >= 1 (frames)")
        if not integer("polyorder") or not 0 <= self.polyorder < self.window:
            fail("polyorder", f"an integer in [0, window) = [0, {self.window})")
        if not integer("median_window") or self.median_window < 1:
            fail("median_window", "an integer >= 1 (frames)")
        if not integer("max_gap") or self.max_gap < 0:
            fail("max_gap", "an integer >= 0 (frames)")
        for name in ("sigma", "outlier_mm", "outlier_mads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) \
                    or v <= 0:
                fail(name, "a finite number > 0")

    def describe(self) -> str:
        """``"savgol 7 frames order 2, outliers > max(80 mm, 4 MAD), gaps <= 5 frames"``."""
        lowpass = (f"Savitzky-Golay {self.window} frames order {self.polyorder}"
                   if self.method == "savgol" else f"Gaussian sigma {self.sigma:g} frames")
        bones = ", bone lengths kept" if self.preserve_bone_lengths else ""
        return (f"{lowpass}, outliers > max({self.outlier_mm:g} mm, {self.outlier_mads:g} "
                f"MAD) of a {self.median_window}-frame median, gaps <= {self.max_gap} frames "
                f"filled{bones}")


def _gauss_radius(sigma: float) -> int:
    return int(4.0 * float(sigma) + 0.5)  # scipy.ndimage's truncate=4


def smoothing_halo(config: TemporalConfig) -> int:
    """Frames on each side of a chunk that its smoothed frames depend on (module doc)."""
    filt = config.window - 1 if config.method == "savgol" else _gauss_radius(config.sigma)
    return filt + config.max_gap + 1 + config.median_window // 2


# --------------------------------------------------------------------------- the steps


def _running_median(x: np.ndarray, window: int) -> np.ndarray:
    """Centred NaN-aware running median over axis 0 of ``(T, J, 3)``."""
    lo, hi = (window - 1) // 2, window // 2
    pad = np.concatenate((np.full((lo,) + x.shape[1:], np.nan), x,
                          np.full((hi,) + x.shape[1:], np.nan)))
    win = np.lib.stride_tricks.sliding_window_view(pad, window, axis=0)[: len(x)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(win, axis=-1)


def _residuals(x: np.ndarray, config: TemporalConfig) -> np.ndarray:
    """``(T, J)`` distance of each sample to the running median (NaN where missing)."""
    return np.linalg.norm(x - _running_median(x, config.median_window), axis=-1)


def _limits(r: np.ndarray, config: TemporalConfig) -> np.ndarray:
    """``(J,)`` outlier thresholds from a segment's ``(T, J)`` residuals."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mad = 1.4826 * np.nanmedian(np.abs(r - np.nanmedian(r, axis=0)), axis=0)  # (J,)
    return np.maximum(config.outlier_mm, config.outlier_mads * np.nan_to_num(mad))


def reject_outliers(poses: np.ndarray, config: TemporalConfig) -> np.ndarray:
    """``(T, J, 3)`` with outlier samples (module docstring, step 1) set to NaN."""
    r = _residuals(poses, config)
    out = poses.copy()
    out[~(r <= _limits(r, config))] = np.nan  # NaN residuals (missing joints) stay missing
    return out


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and stops of the runs of True in the ``(T,)`` ``mask``."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def fill_gaps(x: np.ndarray, valid: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Step 2: ``(T, J, 3)`` with the samples where ``(T, J)`` ``valid`` is False NaN, except
    runs of at most ``max_gap`` with valid samples on both sides, linearly interpolated.

    Returns:
        ``(T, J, 3)`` values and the ``(T, J)`` mask of the interpolated samples.
    """
    out = np.where(valid[..., None], x, np.nan)
    filled = np.zeros(valid.shape, dtype=bool)
    T = len(x)
    for j in range(valid.shape[1]):
        v = valid[:, j]
        if v.all() or not v.any() or max_gap < 1:
            continue
        for s, e in zip(*_runs(~v)):
            n = e - s
            if s == 0 or e == T or n > max_gap:
                continue  # an end, or too long: no evidence to interpolate from
            a, b = out[s - 1, j], out[e, j]
            f = (np.arange(1, n + 1) / (n + 1))[:, None]  # the same numbers in any chunk
            out[s:e, j] = a + (b - a) * f
            filled[s:e, j] = True
    return out, filled


def _fir(x: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """``sum_k coeffs[k] x[k : k + T - K + 1]`` over axis 0, summed in order ``k`` (so the
    result of a frame does not depend on how long ``x`` is)."""
    K = len(coeffs)
    n = len(x) - K + 1
    acc = coeffs[0] * x[0:n]
    for k in range(1, K):
        acc = acc + coeffs[k] * x[k:k + n]
    return acc


@functools.lru_cache(maxsize=32)
def _savgol_table(window: int, polyorder: int) -> np.ndarray:
    """``(window, window)``: row ``p`` evaluates the window's least-squares polynomial at
    position ``p`` (a dot product with the window's samples)."""
    return np.stack([savgol_coeffs(window, polyorder, pos=p, use="dot")
                     for p in range(window)])


def _savgol_run(x: np.ndarray, window: int, polyorder: int) -> np.ndarray:
    """One finite run ``(n, 3)``, ``n >= window``: the window's least-squares polynomial,
    at the centre inside and at each position in the first/last window."""
    h = window // 2
    table = _savgol_table(window, polyorder)
    out = np.empty_like(x)
    out[h:len(x) - h] = _fir(x, table[h])
    for p in range(h):
        out[p] = _fir(x[:window], table[p])[0]
        out[len(x) - 1 - p] = _fir(x[-window:], table[window - 1 - p])[0]
    return out


def _gauss_run(x: np.ndarray, sigma: float) -> np.ndarray:
    """One finite run ``(n, 3)``: a Gaussian, the end values repeated beyond the run."""
    r = _gauss_radius(sigma)
    k = np.arange(-r, r + 1)
    w = np.exp(-0.5 * (k / sigma) ** 2)
    w /= w.sum()
    pad = np.concatenate((np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)))
    return _fir(pad, w)


def lowpass(x: np.ndarray, config: TemporalConfig) -> np.ndarray:
    """Step 3 on ``(T, J, 3)`` (NaN where missing): every finite run of every joint."""
    out = x.copy()
    ok = np.isfinite(x).all(-1)  # (T, J)
    shortest = config.window if config.method == "savgol" else 2
    for j in range(x.shape[1]):
        for s, e in zip(*_runs(ok[:, j])):
            if e - s < shortest:
                continue
            run = x[s:e, j]
            out[s:e, j] = (_savgol_run(run, config.window, config.polyorder)
                           if config.method == "savgol" else _gauss_run(run, config.sigma))
    return out


def impose_bone_lengths(poses: np.ndarray, skeleton: Skeleton,
                        lengths: np.ndarray) -> np.ndarray:
    """Re-impose ``(J,)`` lengths (by child joint; root entry unused) on ``(T, J, 3)``; a
    joint whose parent or own position is NaN (or has a NaN length) is left as it is."""
    out = poses.copy()
    for c in skeleton.topological_order:
        p = skeleton.parents[c]
        if p < 0 or not np.isfinite(lengths[c]):
            continue
        v = poses[:, c] - poses[:, p]
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        # (a NaN child stays NaN: its direction is unknown, not zero)
        u = np.where(n > 0, v / np.where(n > 0, n, 1.0), np.where(np.isnan(n), np.nan, 0.0))
        moved = out[:, p] + lengths[c] * u
        out[:, c] = np.where(np.isfinite(moved), moved, out[:, c])
    return out


def median_bone_lengths(poses: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``(J,)`` median over frames of each joint's limb length (root: 0; NaN: never seen)."""
    lengths = np.zeros(skeleton.num_joints)
    for p, c in skeleton.limbs:
        d = np.linalg.norm(poses[:, c] - poses[:, p], axis=-1)
        lengths[c] = np.median(d[np.isfinite(d)]) if np.isfinite(d).any() else np.nan
    return lengths


# --------------------------------------------------------------------------- in chunks


@dataclass
class SmoothingPlan:
    """The segment-wide quantities (module doc): ``starts`` ``(S + 1,)`` segment bounds
    (0 first, N last), ``limits`` ``(S, J)`` outlier thresholds mm, ``lengths`` ``(S, J)``
    bone lengths mm (None: not re-imposed)."""

    starts: np.ndarray
    limits: np.ndarray
    lengths: np.ndarray | None


def _check(poses, skeleton: Skeleton, bone_lengths) -> tuple[np.ndarray, np.ndarray | None]:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (skeleton.num_joints, 3):
        raise ShapeError(f"poses: expected (N, {skeleton.num_joints}, 3), got {poses.shape}")
    if bone_lengths is not None:
        bone_lengths = np.asarray(bone_lengths, dtype=np.float64)
        if bone_lengths.shape != (skeleton.num_joints,):
            raise ShapeError(f"bone_lengths: expected ({skeleton.num_joints},), got "
                             f"{bone_lengths.shape}")
    return poses, bone_lengths


BLOCK_FRAMES = 4096  # frames of the planning pass at once (its running-median windows)


def plan_smoothing(
    poses: np.ndarray,
    skeleton: Skeleton,
    config: TemporalConfig,
    segments: np.ndarray | None = None,
    bone_lengths: np.ndarray | None = None,
) -> SmoothingPlan:
    """The outlier thresholds and bone lengths of every segment of ``(N, J, 3)`` poses
    (``segments``: optional ``(N,)`` labels, consecutive equal labels one clip)."""
    from imupose.imu.reliability import segment_starts

    poses, bone_lengths = _check(poses, skeleton, bone_lengths)
    N = len(poses)
    starts = np.r_[segment_starts(segments, N), N].astype(np.int64) if N else np.array([0, 0])
    M = config.median_window // 2
    limits, lengths = [], []
    for a, b in zip(starts[:-1], starts[1:]):
        r = np.empty((b - a, skeleton.num_joints))
        for s in range(a, b, BLOCK_FRAMES):
            e = min(b, s + BLOCK_FRAMES)
            w0, w1 = max(a, s - M), min(b, e + M)
            r[s - a:e - a] = _residuals(poses[w0:w1], config)[s - w0:e - w0]
        limits.append(_limits(r, config))
        if config.preserve_bone_lengths:
            lengths.append(median_bone_lengths(poses[a:b], skeleton) if bone_lengths is None
                           else bone_lengths)
    J = skeleton.num_joints
    return SmoothingPlan(starts, np.array(limits).reshape(-1, J),
                         np.array(lengths).reshape(-1, J) if config.preserve_bone_lengths
                         else None)


def _smooth_window(x: np.ndarray, skeleton: Skeleton, config: TemporalConfig,
                   limit: np.ndarray, lengths: np.ndarray | None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1-4 on ``(T, J, 3)`` frames of one segment: ``(T, J, 3)``, status ``(T, J)``."""
    seen = np.isfinite(x).all(-1)  # (T, J)
    valid = seen & (_residuals(x, config) <= limit)
    clean, filled = fill_gaps(x, valid, config.max_gap)
    out = lowpass(clean, config)
    if lengths is not None:
        out = impose_bone_lengths(out, skeleton, lengths)
    status = np.where(valid, SMOOTHED, np.where(
        seen, np.where(filled, OUTLIER_REPLACED, OUTLIER_DROPPED),
        np.where(filled, GAP_FILLED, MISSING))).astype(np.int8)
    return out, status


def smooth_block(poses: np.ndarray, start: int, stop: int, skeleton: Skeleton,
                 config: TemporalConfig, plan: SmoothingPlan
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``start .. stop-1`` of the smoothed ``(N, J, 3)`` ``poses``, from those frames
    and :func:`smoothing_halo` neighbours of the same segment: ``(n, J, 3)``, ``(n, J)``."""
    H = smoothing_halo(config)
    n = stop - start
    out = np.empty((n, skeleton.num_joints, 3))
    status = np.empty((n, skeleton.num_joints), dtype=np.int8)
    starts = plan.starts
    for k, (a, b) in enumerate(zip(starts[:-1], starts[1:])):
        s, e = max(a, start), min(b, stop)
        if s >= e:
            continue
        w0, w1 = max(a, s - H), min(b, e + H)
        o, st = _smooth_window(poses[w0:w1], skeleton, config, plan.limits[k],
                               None if plan.lengths is None else plan.lengths[k])
        out[s - start:e - start] = o[s - w0:e - w0]
        status[s - start:e - start] = st[s - w0:e - w0]
    return out, status


def smooth_chunks(
    poses: np.ndarray,
    skeleton: Skeleton,
    config: TemporalConfig | None = None,
    segments: np.ndarray | None = None,
    chunk_frames: int = 0,
    bone_lengths: np.ndarray | None = None,
) -> Iterator[tuple[int, int, np.ndarray, np.ndarray]]:
    """Yield ``(start, stop, smoothed (n, J, 3), status (n, J))`` per chunk of
    ``chunk_frames`` frames (0: one chunk); the same numbers for any ``chunk_frames``."""
    config = config or TemporalConfig()
    poses, bone_lengths = _check(poses, skeleton, bone_lengths)
    plan = plan_smoothing(poses, skeleton, config, segments, bone_lengths)
    N = len(poses)
    step = N if chunk_frames <= 0 else int(chunk_frames)
    for s in range(0, N, max(step, 1)):
        e = min(N, s + step)
        yield (s, e, *smooth_block(poses, s, e, skeleton, config, plan))


def smooth_poses(
    poses: np.ndarray,
    skeleton: Skeleton,
    config: TemporalConfig | None = None,
    segments: np.ndarray | None = None,
    bone_lengths: np.ndarray | None = None,
) -> np.ndarray:
    """Smooth ``(N, J, 3)`` poses over time (module docstring).

    Args:
        poses: ``(N, J, 3)`` mm, NaN where missing.
        segments: optional ``(N,)`` labels; consecutive equal labels form one clip.
        bone_lengths: optional ``(J,)`` lengths by child joint (root entry unused);
            default the median of the input's limb lengths per segment.
    Returns:
        ``(N, J, 3)`` float64 smoothed poses, NaN where the input is missing (or an
        outlier) over more than ``config.max_gap`` frames or at a segment's ends.
    """
    return temporal_stage(poses, skeleton, config, segments, 0, bone_lengths).poses


# --------------------------------------------------------------------------- the stage


def jitter_mm(poses: np.ndarray, segments: np.ndarray | None = None) -> float:
    """RMS second difference over time (mm per frame^2) of the finite samples of
    ``(N, J, 3)``: 0 for constant velocity; never across a segment boundary."""
    from imupose.imu.reliability import segment_starts

    poses = np.asarray(poses, dtype=np.float64)
    acc = poses[2:] - 2 * poses[1:-1] + poses[:-2]  # (N-2, J, 3)
    if segments is not None and len(poses) > 2:
        inner = np.ones(len(poses), dtype=bool)
        starts = segment_starts(segments, len(poses))
        inner[starts[1:] - 1] = inner[starts[1:]] = False  # a triple straddling a boundary
        acc = acc[inner[1:-1]]
    sq = np.sum(acc**2, axis=-1)
    sq = sq[np.isfinite(sq)]
    return float(np.sqrt(sq.mean())) if sq.size else float("nan")


@dataclass
class TemporalReport:
    """What the temporal stage did (the summaries' line): counts of joint samples by
    :data:`SMOOTH_STATUS`, and the jitter (:func:`jitter_mm`) before and after."""

    config: TemporalConfig
    counts: np.ndarray  # (len(SMOOTH_STATUS),) int64
    jitter_before_mm: float
    jitter_after_mm: float
    frames: int
    segments: int

    def line(self) -> str:
        c = self.counts
        return (f"temporal stage ({self.config.describe()}): {self.frames} instants in "
                f"{self.segments} segment(s); {c[OUTLIER_REPLACED]} outlier samples replaced, "
                f"{c[OUTLIER_DROPPED]} dropped; {c[GAP_FILLED]} missing joint samples filled, "
                f"{c[MISSING]} left NaN (gaps > {self.config.max_gap} frames or at an end); "
                f"jitter {self.jitter_before_mm:.2f} -> {self.jitter_after_mm:.2f} mm/frame^2")


@dataclass
class TemporalResult:
    """:func:`temporal_stage`'s output: ``poses`` ``(N, J, 3)``, ``status`` ``(N, J)`` int8
    (:data:`SMOOTH_STATUS` codes) and the report."""

    poses: np.ndarray
    status: np.ndarray
    report: TemporalReport


def temporal_stage(
    poses: np.ndarray,
    skeleton: Skeleton,
    config: TemporalConfig | None = None,
    segments: np.ndarray | None = None,
    chunk_frames: int = 0,
    bone_lengths: np.ndarray | None = None,
) -> TemporalResult:
    """:func:`smooth_chunks` gathered, with its report (the working memory is that of one
    chunk and its halo, besides the ``(N, J, 3)`` input and output)."""
    config = config or TemporalConfig()
    poses, bone_lengths = _check(poses, skeleton, bone_lengths)
    out = np.empty_like(poses)
    status = np.empty(poses.shape[:2], dtype=np.int8)
    for s, e, o, st in smooth_chunks(poses, skeleton, config, segments, chunk_frames,
                                     bone_lengths):
        out[s:e], status[s:e] = o, st
    from imupose.imu.reliability import segment_starts

    counts = np.bincount(status.reshape(-1), minlength=len(SMOOTH_STATUS)).astype(np.int64)
    report = TemporalReport(config, counts, jitter_mm(poses, segments),
                            jitter_mm(out, segments), len(poses),
                            len(segment_starts(segments, len(poses))) if len(poses) else 0)
    return TemporalResult(out, status, report)
