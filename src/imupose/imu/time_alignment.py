r"""The IMU clock against the video clock: offset and linear drift, estimated from the data.

Clock model (seconds): a video instant ``t`` is the IMU clock's reading::

    tau(t) = offset + (1 + drift) t          drift dimensionless (drift_ppm = 1e6 drift)

Evidence: the angular *swing speed* of each IMU limb. Vision (a pass without IMUs) gives
the limb direction ``d(t)`` per video frame, which fixes only the swing of the bone, not
its twist about the limb; so the IMU side uses the same observable. With ``R(tau)`` the
sensor's orientation and ``a`` the limb axis in sensor coordinates, the limb direction in
the sensor's global frame is ``R(tau) a``, and both sides measure the same angle over a
centred baseline of ``2k`` video frames::

    s_vision(t_i) = angle(d(t_{i-k}), d(t_{i+k}))
    s_imu(t_i)    = angle(R(tau(t_{i-k})) a, R(tau(t_{i+k})) a)       (slerp, :mod:`resample`)

``a`` needs no global frame: the body-frame rotation ``w`` between the two readings has
twist ``(w . a)^2 = |w|^2 - swing^2`` (small angles), linear in ``A = a a^T``; its least
squares over the frames gives ``a`` as the top eigenvector (:func:`limb_axis_from_swing`).

Steps (:func:`align_imu_clock`):

1. coarse: per sensor, the normalised cross-correlation (NaN-masked, FFT) of the vision
   swing with the IMU's total rotation angle on a grid of the video period, over every
   shift that overlaps the video by ``min_overlap``; the mean over sensors peaks at the
   coarse offset (a sensor that is stuck has no variance and drops out);
2. the limb axes ``a`` at that offset, and the cross-correlation again with the IMU swing;
   its peak, refined by a parabola through the three best shifts, per sensor;
3. sensors whose own peak is weak (``min_corr``) or more than ``outlier_frames`` from the
   median of the others are dropped (a flipped or badly mounted sensor); the rest fit
   ``(offset, drift)`` jointly by Nelder-Mead on the sum of their correlations with the
   continuously resampled IMU swing (drift parametrised about the clip's middle, where it
   is uncorrelated with the offset).
4. when no sensor is strong enough alone, or their own peaks disagree (a vision pass
   whose arms are tens of degrees off: each sensor's correlation is 0.1-0.3 and its own
   peak lands anywhere), the *joint* correlation decides (:func:`joint_clock`): the
   per-sensor curves of the total rotation angle, averaged over the sensors and over
   several baselines (0.08-0.67 s: the longer ones see slow motion above the vision
   pass's frame-to-frame noise), have one peak that weak evidence builds together; it
   is taken only when it stands clear of every other shift by ``joint_margin``. The
   same joint curve must also confirm the offset that the sensors of step 3 agree on
   (``verify_joint``: its highest peak there, half of the baselines' too): on 20 synthetic
   takes with clean vision of an *unrelated* motion, two to four sensors agreed by
   chance in 8, the joint curve confirmed none of them, and it confirmed all 20 true
   ones (``tests/imu/test_time_alignment.py``).

Everything is arrays in, arrays out; NaN directions or readings are masked. A result
the evidence cannot support (no sensor correlates) is NaN with the reason in ``notes``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from imupose.errors import ImuposeError, check_shape
from imupose.imu.quaternion import quat_conjugate, quat_multiply, quat_rotate, quat_wxyz_to_rotvec
from imupose.imu.resample import default_max_gap_s, resample_quats

DRIFT_PRIOR = 1e-3  # cost of a drift that moves the clip's ends by one frame
# Share of the joint baselines whose own peak must confirm the sensors' agreed offset.
VERIFY_AGREE = 0.5


@dataclass(frozen=True)
class AlignmentConfig:
    """Settings of :func:`align_imu_clock`.

    Attributes:
        baseline_s: ``k`` = this many seconds of video frames (at least 1): speeds over
            ``2k`` frames (longer: less noise from vision, less detail).
        max_offset_s: search offsets within ``+-max_offset_s`` of the clocks' starts
            coinciding (None: every offset with enough overlap).
        min_overlap: the fraction of video frames that must overlap the recording.
        min_corr: a sensor whose correlation peak is lower is not used.
        outlier_frames: a sensor whose peak is further than this (video frames) from the
            median of the sensors' peaks is not used.
        fit_drift: estimate the drift (else it is 0).
        drift_min_span_s: this stage (speeds) fits a drift only on videos at least this
            long: 100 ppm moves a 30 s clip's ends by 1.5 ms, a tenth of a frame, which
            the speed correlation (peaks a frame or more wide) cannot tell from noise.
            The direction-based refinement (:func:`refine_clock_with_calibration`)
            measures the drift on shorter clips too, and keeps it when significant.
        max_drift_ppm: the drift is bounded by this.
        joint_baselines_s: baselines of the joint correlation (:func:`joint_clock`),
            the fallback when no sensor is strong enough alone or the sensors' own
            peaks disagree; empty: no fallback.
        joint_margin: the joint curve's peak counts only when every value further than
            ``joint_exclusion_s`` from it is below ``(1 - joint_margin)`` times it.
        joint_exclusion_s: half-width of the peak's own neighbourhood (a correlation
            peak of slow motion is several frames wide).
        joint_agree: and only when at least this fraction of the baselines' own mean
            curves peak within ``joint_exclusion_s`` of it. A chance peak of unrelated
            motion moves with the baseline; the true shift does not (on 60 pairs of
            unrelated synthetic motions, 8 chance peaks passed the margin alone, none
            passed both).
        verify_joint: the agreeing sensors' offset (step 3) stands only where the joint
            correlation's highest peak (``joint_baselines_s`` not empty; no margin) lies
            within ``joint_exclusion_s`` of it, as do the own peaks of half of the
            baselines: sensors of an unrelated motion agree by chance.
        ambiguous_ratio: with ``verify_joint``, the clock is refused (NaN, said why)
            when a shift further than ``joint_exclusion_s`` from the joint curve's peak
            reaches this fraction of its evidence (correlation x sqrt(overlap): a shift
            that overlaps less is high by chance more easily): the motion repeats, and
            the clock is ambiguous by its period.
    """

    baseline_s: float = 0.08
    max_offset_s: float | None = None
    min_overlap: float = 0.5
    min_corr: float = 0.3
    outlier_frames: float = 2.0
    fit_drift: bool = True
    drift_min_span_s: float = 30.0
    max_drift_ppm: float = 2000.0
    joint_baselines_s: tuple[float, ...] = (0.08, 0.17, 0.33, 0.67)
    joint_margin: float = 0.25
    joint_exclusion_s: float = 0.2
    joint_agree: float = 1.0
    verify_joint: bool = True
    ambiguous_ratio: float = 0.9

    def __post_init__(self) -> None:
        if not 0 < self.ambiguous_ratio <= 1:
            raise ImuposeError("AlignmentConfig.ambiguous_ratio must be in (0, 1]")
        if not all(b > 0 for b in self.joint_baselines_s) or not (
                0 < self.joint_margin < 1 and self.joint_exclusion_s > 0
                and 0 <= self.joint_agree <= 1):
            raise ImuposeError("AlignmentConfig: joint_baselines_s > 0, 0 < joint_margin < 1, "
                               "joint_exclusion_s > 0, 0 <= joint_agree <= 1")
        if not self.baseline_s > 0:
            raise ImuposeError("AlignmentConfig.baseline_s must be > 0")
        if not 0 < self.min_overlap <= 1:
            raise ImuposeError("AlignmentConfig.min_overlap must be in (0, 1]")
        if self.max_offset_s is not None and not self.max_offset_s >= 0:
            raise ImuposeError("AlignmentConfig.max_offset_s must be >= 0")
        if not self.max_drift_ppm >= 0 or not self.outlier_frames > 0:
            raise ImuposeError("AlignmentConfig: max_drift_ppm >= 0 and outlier_frames > 0")


@dataclass
class ClockAlignment:
    """The IMU clock against the video clock (module doc).

    Attributes:
        offset_s: IMU clock reading at video time 0 (NaN: not supported by the data).
        drift: ``tau = offset + (1 + drift) t``; ``drift_ppm`` = 1e6 drift.
        sensor_offset_s: ``(S,)`` each sensor's own coarse+parabola offset (NaN: no peak).
        sensor_corr: ``(S,)`` each sensor's correlation at the joint solution.
        used: ``(S,)`` bool, the sensor took part in the joint fit.
        limb_axis_in_sensor: ``(S, 3)`` the swing axes used (NaN where unknown).
        correlation: mean correlation of the used sensors at the solution.
        notes: what was dropped and why.
        drift_std: standard error of ``drift`` from the segment offsets'
            scatter (:func:`refine_clock_with_calibration`; NaN: not measured).
    """

    offset_s: float
    drift: float
    sensor_offset_s: np.ndarray
    sensor_corr: np.ndarray
    used: np.ndarray
    limb_axis_in_sensor: np.ndarray
    correlation: float
    notes: list[str] = field(default_factory=list)
    drift_std: float = np.nan

    @property
    def drift_ppm(self) -> float:
        return 1e6 * self.drift

    def imu_time(self, video_times_s: np.ndarray) -> np.ndarray:
        """IMU clock readings ``tau(t)`` of video instants ``(...)`` seconds."""
        return self.offset_s + (1.0 + self.drift) * np.asarray(video_times_s, dtype=np.float64)


# --------------------------------------------------------------------------- signals


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1))


def _centred_pairs(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``x[i-k], x[i+k]`` for every ``i``; the first and last ``k`` rows NaN-padded."""
    pad = np.full((k,) + x.shape[1:], np.nan)
    return np.concatenate((pad, x[:-2 * k], pad)), np.concatenate((pad, x[2 * k:], pad))


def swing_from_dirs(dirs: np.ndarray, k: int) -> np.ndarray:
    """``(F, L)`` angle (radians) between ``d[i-k]`` and ``d[i+k]`` of ``(F, L, 3)`` dirs."""
    dirs = np.asarray(dirs, dtype=np.float64)
    check_shape("dirs", dirs, ("F", "L", 3))
    if len(dirs) <= 2 * k:
        return np.full(dirs.shape[:2], np.nan)
    a, b = _centred_pairs(dirs, k)
    return _angle(a, b)


def body_rotations(quats: np.ndarray, k: int) -> np.ndarray:
    """``(F, L, 3)`` body-frame rotation vectors ``q[i-k]^* q[i+k]`` (NaN-padded ends)."""
    quats = np.asarray(quats, dtype=np.float64)
    check_shape("quats", quats, ("F", "L", 4))
    if len(quats) <= 2 * k:
        return np.full(quats.shape[:2] + (3,), np.nan)
    a, b = _centred_pairs(quats, k)
    return quat_wxyz_to_rotvec(quat_multiply(quat_conjugate(a), b))


def swing_from_quats(quats: np.ndarray, axes: np.ndarray, k: int) -> np.ndarray:
    """``(F, L)`` angle between ``R[i-k] a`` and ``R[i+k] a``; ``axes`` ``(L, 3)``."""
    quats = np.asarray(quats, dtype=np.float64)
    u = quat_rotate(quats, np.broadcast_to(axes, quats.shape[:-1] + (3,)))
    if len(quats) <= 2 * k:
        return np.full(quats.shape[:2], np.nan)
    a, b = _centred_pairs(u, k)
    return _angle(a, b)


def total_angle_from_quats(quats: np.ndarray, k: int) -> np.ndarray:
    """``(F, L)`` rotation angle of ``q[i-k]^* q[i+k]`` (swing and twist together)."""
    return np.linalg.norm(body_rotations(quats, k), axis=-1)


def limb_axis_from_swing(rotvecs: np.ndarray, swing: np.ndarray) -> np.ndarray:
    """Sensor-frame limb axes from body rotations and the vision swing angles.

    Least squares of ``w^T A w = |w|^2 - swing^2`` over symmetric ``A`` (6 unknowns), with
    one Cauchy re-weighting, then ``a`` = the top eigenvector of ``A`` (sign arbitrary:
    the swing does not see it).

    Args:
        rotvecs: ``(F, L, 3)`` body-frame rotation vectors (:func:`body_rotations`).
        swing: ``(F, L)`` vision swing angles over the same instants (radians).
    Returns:
        ``(L, 3)`` unit axes, NaN for a sensor with fewer than 12 usable frames.
    """
    rotvecs = np.asarray(rotvecs, dtype=np.float64)
    F, L = rotvecs.shape[:2]
    check_shape("swing", swing, (F, L))
    out = np.full((L, 3), np.nan)
    for s in range(L):
        w, sw = rotvecs[:, s], swing[:, s]
        ok = np.isfinite(w).all(-1) & np.isfinite(sw)
        if ok.sum() < 12:
            continue
        w, sw = w[ok], sw[ok]
        x, y, z = w.T
        M = np.stack((x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z), -1)
        rhs = np.sum(w * w, -1) - sw**2
        weight = np.ones(len(rhs))
        for _ in range(2):
            sq = np.sqrt(weight)
            p = np.linalg.lstsq(M * sq[:, None], rhs * sq, rcond=None)[0]
            r = M @ p - rhs
            scale = 2.0 * np.median(np.abs(r)) + 1e-12
            weight = 1.0 / (1.0 + (r / scale) ** 2)
        A = np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])
        vals, vecs = np.linalg.eigh(A)
        out[s] = vecs[:, -1]
    return out


# --------------------------------------------------------------------------- correlation


def masked_ncc_by_lag(x: np.ndarray, y: np.ndarray, min_count: int) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """Normalised cross-correlation of ``x (N,)`` with ``y (M,)`` for every lag.

    ``ncc[l]`` correlates ``x[i]`` with ``y[i + l]`` over the indices where both are
    finite (NaN = missing), for lags ``l = -(N-1) .. M-1``; NaN where fewer than
    ``min_count`` pairs overlap or either side is constant there.

    Returns:
        ``lags`` ``(N + M - 1,)`` int and ``ncc`` ``(N + M - 1,)``.
    """
    from scipy.signal import fftconvolve

    mx, my = np.isfinite(x), np.isfinite(y)
    x0, y0 = np.where(mx, x, 0.0), np.where(my, y, 0.0)
    mxf, myf = mx.astype(np.float64), my.astype(np.float64)

    def corr(a, b):  # c[l] = sum_i a[i] b[i + l], index l + N - 1
        return fftconvolve(b, a[::-1], mode="full")

    n = corr(mxf, myf)
    sx, sy = corr(x0, myf), corr(mxf, y0)
    sxx, syy = corr(x0 * x0, myf), corr(mxf, y0 * y0)
    sxy = corr(x0, y0)
    ok = n >= max(min_count, 3) - 0.5
    nn = np.where(ok, np.round(n), 1.0)
    vx = sxx - sx * sx / nn
    vy = syy - sy * sy / nn
    cov = sxy - sx * sy / nn
    tiny = 1e-9 * np.maximum(np.abs(sxx) + np.abs(syy), 1e-300)
    good = ok & (vx > tiny) & (vy > tiny)
    ncc = np.where(good, cov / np.sqrt(np.where(good, vx * vy, 1.0)), np.nan)
    lags = np.arange(len(n)) - (len(x) - 1)
    return lags, ncc


def _parabola_peak(c: np.ndarray, i: int) -> float:
    """Sub-sample position of the peak at ``i`` of ``c`` (parabola through 3 samples)."""
    if i <= 0 or i >= len(c) - 1 or not np.isfinite(c[i - 1:i + 2]).all():
        return float(i)
    a, b, d = c[i - 1], c[i], c[i + 1]
    den = a - 2 * b + d
    return float(i) if den >= 0 else float(i + 0.5 * (a - d) / den)


def _ncc(x: np.ndarray, y: np.ndarray) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return np.nan
    x, y = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
    den = np.sqrt(np.sum(x * x) * np.sum(y * y))
    return float(np.sum(x * y) / den) if den > 0 else np.nan


# --------------------------------------------------------------------------- alignment


def _check(video_times_s, vision_dirs, imu_times_s, imu_quats):
    t = np.asarray(video_times_s, dtype=np.float64)
    check_shape("video_times_s", t, ("F",))
    d = np.asarray(vision_dirs, dtype=np.float64)
    check_shape("vision_dirs", d, (len(t), "L", 3))
    ti = np.asarray(imu_times_s, dtype=np.float64)
    check_shape("imu_times_s", ti, ("T",))
    q = np.asarray(imu_quats, dtype=np.float64)
    check_shape("imu_quats", q, (len(ti), d.shape[1], 4))
    if len(t) < 8 or np.any(np.diff(t) <= 0) or not np.isfinite(t).all():
        raise ImuposeError("align_imu_clock: expected at least 8 strictly increasing video "
                           "instants")
    if len(ti) < 2 or np.any(np.diff(ti) <= 0) or not np.isfinite(ti).all():
        raise ImuposeError("align_imu_clock: expected at least 2 strictly increasing IMU "
                           "time stamps")
    return t, d, ti, q


def _grid_curves(t, ti, q, vis, axes, k, config):
    """Per-sensor NCC over offsets on the video-period grid: ``offsets (K,), ncc (K, L)``."""
    dt = float(np.median(np.diff(t)))
    F, L = vis.shape
    grid = np.arange(ti[0], ti[-1] + dt / 2, dt)  # IMU clock, one sample per video period
    qg = resample_quats(ti, q, grid)
    imu = (total_angle_from_quats(qg, k) if axes is None
           else swing_from_quats(qg, np.nan_to_num(axes), k))
    # A video frame i (time t[0] + i dt) meets grid sample i + lag: offset = grid[0] +
    # lag dt - t[0] (drift ignored at this stage: it moves the clip's end by < 0.1 frame).
    min_count = int(np.ceil(config.min_overlap * np.isfinite(vis).any(1).sum()))
    curves, lags = [], None
    for s in range(L):
        if axes is not None and not np.isfinite(axes[s]).all():
            lags_s, c = masked_ncc_by_lag(vis[:, s], np.full(len(grid), np.nan), min_count)
        else:
            lags_s, c = masked_ncc_by_lag(vis[:, s], imu[:, s], min_count)
        lags = lags_s
        curves.append(c)
    offsets = grid[0] + lags * dt - t[0]
    ncc = np.stack(curves, -1)
    if not (np.nanstd(imu, axis=0) > 1e-9).any():
        raise _NoMotion()
    if config.max_offset_s is not None:
        ncc = np.where((np.abs(offsets) <= config.max_offset_s)[:, None], ncc, np.nan)
    return offsets, ncc, dt


class _NoMotion(Exception):
    """No sensor's signal varies: the data cannot support any clock."""


def _peak_offsets(offsets, ncc, dt):
    """Joint peak of the mean curve and each sensor's own peak (parabola refined)."""
    L = ncc.shape[1]
    count = np.isfinite(ncc).sum(1)
    mean = np.where(count > 0, np.nansum(ncc, 1) / np.maximum(count, 1), np.nan)
    if not np.isfinite(mean).any():
        return np.nan, np.full(L, np.nan), np.full(L, np.nan)
    j = int(np.nanargmax(mean))
    joint = offsets[0] + _parabola_peak(mean, j) * dt
    own, peak = np.full(L, np.nan), np.full(L, np.nan)
    for s in range(L):
        c = ncc[:, s]
        if np.isfinite(c).any():
            i = int(np.nanargmax(c))
            own[s], peak[s] = offsets[0] + _parabola_peak(c, i) * dt, c[i]
    return joint, own, peak


def _consensus(own: np.ndarray, peak: np.ndarray, used: np.ndarray,
               tol: float) -> float:
    """The offset most sensors agree on: the median of the largest group of own peaks
    within ``tol`` of one of them; a tie goes to the group of the larger summed
    correlation. When two or more sensors are used and no two agree, NaN: the evidence
    contradicts itself, and picking one peak would be a guess (a lone sensor is taken as
    it is). A plain median falls *between* two groups of equal size (two sensors
    flipped, or fooled by a stream full of gaps), and then every sensor looks like an
    outlier."""
    idx = np.flatnonzero(used)
    o = own[idx]
    close = np.abs(o[:, None] - o[None, :]) <= tol  # (U, U)
    size = close.sum(1)
    best = np.flatnonzero(size == size.max())
    if size.max() < 2 and len(idx) >= 2:
        return float("nan")
    if len(best) > 1:
        strength = close[best] @ np.clip(np.nan_to_num(peak[idx]), 0, None)
        best = best[[int(np.argmax(strength))]]
    return float(np.median(o[close[best[0]]]))


class JointCorrelation(NamedTuple):
    """:func:`joint_clock`'s answer: the offset (NaN unless its peak stands clear), each
    sensor's ``(L,)`` mean correlation there, the peak's value, the best value further
    than ``joint_exclusion_s`` from it (the runner-up) and where that lies, the fraction
    of the baselines whose own peak agrees, and the curve itself: ``offsets (K,)`` and
    ``curve (K,)`` (mean over sensors and baselines; NaN where no shift overlaps enough)."""

    offset_s: float
    sensor_corr: np.ndarray
    peak: float
    runner: float
    runner_offset_s: float
    agree: float
    offsets: np.ndarray
    curve: np.ndarray


def _overlap_fraction(offsets: np.ndarray, t: np.ndarray, ti: np.ndarray) -> np.ndarray:
    """``(K,)`` share of the video instants ``t`` whose IMU time ``t + offset`` lies within
    the recording ``[ti[0], ti[-1]]``, per offset."""
    lo = np.searchsorted(t, ti[0] - offsets, side="left")
    hi = np.searchsorted(t, ti[-1] - offsets, side="right")
    return np.clip(hi - lo, 0, None) / len(t)


def _repeat_ratio(joint: JointCorrelation, t: np.ndarray, ti: np.ndarray,
                  exclusion_s: float) -> tuple[float, float]:
    """How close the best shift away from the peak comes to it, in evidence: each shift's
    correlation times the square root of its overlap (a correlation over half the
    samples is as likely to be high by chance as one over all of them is to be
    ``sqrt 2`` lower). The ratio of the best far one to the peak's, and its offset."""
    z = joint.curve * np.sqrt(_overlap_fraction(joint.offsets, t, ti))
    i = int(np.argmin(np.abs(joint.offsets - joint.offset_s)))
    far = np.abs(joint.offsets - joint.offset_s) > exclusion_s
    if not (np.isfinite(z[i]) and z[i] > 0 and np.isfinite(z[far]).any()):
        return 0.0, np.nan
    j = int(np.nanargmax(np.where(far, z, -np.inf)))
    return float(z[j] / z[i]), float(joint.offsets[j])


def _distinct_peak(offsets: np.ndarray, curves: np.ndarray, dt: float, exclusion_s: float,
                   margin: float, agree: float) -> tuple[float, float, float, float, float]:
    """The peak of the mean of ``curves (B, K)`` (parabola refined), its value, the best
    value further than ``exclusion_s`` from it and that value's offset, and the fraction
    of the ``B`` curves whose own peak lies within ``exclusion_s`` of it; the offset is
    NaN unless the peak is positive, that runner-up below ``(1 - margin)`` times it and
    the fraction at least ``agree``."""
    with np.errstate(all="ignore"):
        count = np.isfinite(curves).sum(0)
        curve = np.where(count > 0, np.nansum(curves, 0) / np.maximum(count, 1), np.nan)
    if not np.isfinite(curve).any():
        return np.nan, np.nan, np.nan, np.nan, 0.0
    i = int(np.nanargmax(curve))
    far = np.abs(offsets - offsets[i]) > exclusion_s
    if np.isfinite(curve[far]).any():
        j = int(np.nanargmax(np.where(far, curve, -np.inf)))
        runner, runner_off = float(curve[j]), float(offsets[j])
    else:
        runner, runner_off = -np.inf, np.nan
    peak = float(curve[i])
    own = [offsets[int(np.nanargmax(c))] for c in curves if np.isfinite(c).any()]
    frac = float(np.mean([abs(o - offsets[i]) <= exclusion_s for o in own]))
    ok = peak > 0 and runner < (1.0 - margin) * peak and frac >= agree
    off = offsets[0] + _parabola_peak(curve, i) * dt
    return (float(off) if ok else np.nan), peak, runner, runner_off, frac


def joint_clock(
    video_times_s: np.ndarray,
    vision_dirs: np.ndarray,
    imu_times_s: np.ndarray,
    imu_quats: np.ndarray,
    config: AlignmentConfig | None = None,
    weights: np.ndarray | None = None,
) -> JointCorrelation:
    """The offset of the joint cross-correlation of all sensors (module doc, step 4).

    For each baseline of ``config.joint_baselines_s`` and each sensor, the NaN-masked NCC
    of the vision swing with the IMU's total rotation angle over every shift (as step 1);
    the curves are averaged over the sensors (weighted by ``weights``, where a sensor's
    curve is finite) and over the baselines. Sensors whose curves are each too weak to
    place the clock add up: independent noise averages out, the common peak stays.

    Args:
        weights: ``(L,)`` non-negative weight of each sensor (None: equal).
        other arguments as in :func:`align_imu_clock`.
    Returns:
        a :class:`JointCorrelation`: ``offset_s`` NaN when the peak does not stand clear
        by ``joint_margin`` or the baselines disagree (``joint_agree``); ``sensor_corr``
        NaN where a sensor has no curve.
    """
    config = config or AlignmentConfig()
    t, d, ti, q = _check(video_times_s, vision_dirs, imu_times_s, imu_quats)
    L = d.shape[1]
    w = np.ones(L) if weights is None else np.asarray(weights, dtype=np.float64)
    check_shape("weights", w, (L,))
    if not (np.isfinite(w).all() and (w >= 0).all()):
        raise ImuposeError("joint_clock: weights must be finite and >= 0")
    dt = float(np.median(np.diff(t)))
    means, per = [], None
    for b in config.joint_baselines_s:
        k = max(1, int(round(b / dt)))
        try:
            offsets, ncc, _ = _grid_curves(t, ti, q, swing_from_dirs(d, k), None, k,
                                           replace(config, baseline_s=b))
        except _NoMotion:
            return JointCorrelation(np.nan, np.full(L, np.nan), np.nan, np.nan, np.nan, 0.0,
                                    np.zeros(0), np.zeros(0))
        ok = np.isfinite(ncc)
        ws = np.where(ok, w[None], 0.0)
        means.append(np.where(ws.sum(1) > 0, np.sum(np.where(ok, ncc, 0) * ws, 1)
                              / np.maximum(ws.sum(1), 1e-300), np.nan))
        per = ncc if per is None else per + ncc
    if not means:
        return JointCorrelation(np.nan, np.full(L, np.nan), np.nan, np.nan, np.nan, 0.0,
                                np.zeros(0), np.zeros(0))
    curves = np.stack(means)
    per = per / len(means)
    off, peak, runner, runner_off, frac = _distinct_peak(
        offsets, curves, dt, config.joint_exclusion_s, config.joint_margin, config.joint_agree)
    count = np.isfinite(curves).sum(0)
    mean = np.where(count > 0, np.nansum(curves, 0) / np.maximum(count, 1), np.nan)
    j = int(np.nanargmax(mean)) if np.isfinite(mean).any() else 0
    return JointCorrelation(off, per[j], peak, runner, runner_off, frac, offsets, mean)


def _joint_fallback(t, d, ti, q, config, L, own, axes, notes, why):
    """Step 4 of the module doc: the clock from the joint curve, or NaN with a note."""
    off, corr, peak, runner, _, frac, _, _ = joint_clock(t, d, ti, q, config)
    if not np.isfinite(off):
        notes.append(f"{why}; the joint correlation of all sensors does not stand clear "
                     f"either (peak {peak:.3f}, next {runner:.3f} elsewhere, {frac:.0%} of "
                     "the baselines agree): clock unknown")
        return ClockAlignment(np.nan, np.nan, own, np.full(L, np.nan), np.zeros(L, bool),
                              axes, np.nan, notes)
    used = np.isfinite(corr)
    # The per-sensor notes said "not used": here every sensor with a curve is.
    notes[:] = [n.replace("not used for the clock", "too weak alone, in the joint correlation")
                for n in notes]
    notes.append(f"{why}: clock from the joint correlation of {int(used.sum())} sensors over "
                 f"baselines {', '.join(f'{b:g}' for b in config.joint_baselines_s)} s "
                 f"(peak {peak:.3f}, next {runner:.3f} elsewhere, baselines' peaks "
                 f"{frac:.0%} within {config.joint_exclusion_s:g} s); drift 0 at this stage")
    return ClockAlignment(offset_s=off, drift=0.0, sensor_offset_s=own, sensor_corr=corr,
                          used=used, limb_axis_in_sensor=axes,
                          correlation=float(np.nanmean(corr)) if used.any() else np.nan,
                          notes=notes)


def align_imu_clock(
    video_times_s: np.ndarray,
    vision_dirs: np.ndarray,
    imu_times_s: np.ndarray,
    imu_quats: np.ndarray,
    config: AlignmentConfig | None = None,
) -> ClockAlignment:
    """Estimate the IMU clock's offset and drift against the video (module doc).

    Args:
        video_times_s: ``(F,)`` seconds of the video frames (video clock), increasing.
        vision_dirs: ``(F, L, 3)`` limb directions of a vision-only pass (NaN = missing).
        imu_times_s: ``(T,)`` IMU time stamps (IMU clock), strictly increasing.
        imu_quats: ``(T, L, 4)`` sensor orientations of the ``L`` sensors on those limbs.
    Returns:
        the :class:`ClockAlignment`; ``offset_s`` NaN when no sensor correlates.
    Raises:
        ImuposeError: the recording cannot overlap the video by ``min_overlap``.
    """
    config = config or AlignmentConfig()
    t, d, ti, q = _check(video_times_s, vision_dirs, imu_times_s, imu_quats)
    dt = float(np.median(np.diff(t)))
    k = max(1, int(round(config.baseline_s / dt)))
    F, L = d.shape[:2]
    vis = swing_from_dirs(d, k)
    notes: list[str] = []
    video_span, imu_span = t[-1] - t[0], ti[-1] - ti[0]
    if imu_span < config.min_overlap * video_span:
        raise ImuposeError(
            f"the IMU recording ({imu_span:.2f} s) cannot overlap {config.min_overlap:.0%} of "
            f"the video ({video_span:.2f} s): not the same take?")

    # 1. coarse, total rotation angle (no axis needed)
    try:
        offsets, ncc_total, dt = _grid_curves(t, ti, q, vis, None, k, config)
    except _NoMotion:
        notes.append("no sensor's orientation changes (all stuck or missing): clock unknown")
        nan = np.full(L, np.nan)
        return ClockAlignment(np.nan, np.nan, nan, nan, np.zeros(L, bool),
                              np.full((L, 3), np.nan), np.nan, notes)
    coarse, _, peak_total = _peak_offsets(offsets, ncc_total, dt)
    if not np.isfinite(coarse):
        raise ImuposeError(
            "the IMU recording does not overlap the video in time at any offset searched "
            f"(IMU {ti[0]:.2f}..{ti[-1]:.2f} s, video {t[0]:.2f}..{t[-1]:.2f} s, at least "
            f"{config.min_overlap:.0%} of the frames must overlap)")

    # 2. swing axes at the coarse offset, then the swing correlation per sensor
    q_at = resample_quats(ti, q, coarse + t)
    axes = limb_axis_from_swing(body_rotations(q_at, k), vis)
    try:
        offsets, ncc_swing, dt = _grid_curves(t, ti, q, vis, axes, k, config)
        _, _, peak_swing = _peak_offsets(offsets, ncc_swing, dt)
    except _NoMotion:  # no axis could be fitted
        ncc_swing, peak_swing = np.full_like(ncc_total, np.nan), np.full(L, np.nan)
    # A limb that turns about one axis only (a hinge) leaves its swing axis undetermined;
    # then the total rotation angle (twist included) is the better signal of the two.
    total = ~(np.nan_to_num(peak_swing, nan=-2) >= np.nan_to_num(peak_total, nan=-2))
    axes[total] = np.nan
    ncc = np.where(total[None], ncc_total, ncc_swing)
    joint, own, peak = _peak_offsets(offsets, ncc, dt)
    if not np.isfinite(joint):
        joint = coarse
    used = np.isfinite(own) & (peak >= config.min_corr)
    for s in np.flatnonzero(~used):
        notes.append(f"sensor {s}: correlation peak {peak[s]:.2f} < {config.min_corr} "
                     "(stuck, missing or not moving): not used for the clock")
    if used.any():
        centre = _consensus(own, peak, used, config.outlier_frames * dt)
        if not np.isfinite(centre):
            why = (f"the {int(used.sum())} sensors' offsets all disagree (none within "
                   f"{config.outlier_frames * dt * 1000:.0f} ms of another: "
                   + ", ".join(f"{own[s]:+.3f} s" for s in np.flatnonzero(used)) + ")")
            if config.joint_baselines_s:
                return _joint_fallback(t, d, ti, q, config, L, own, axes, notes, why)
            notes.append(why + ": clock unknown")
            return ClockAlignment(np.nan, np.nan, own, np.full(L, np.nan),
                                  np.zeros(L, bool), axes, np.nan, notes)
        far = used & (np.abs(own - centre) > config.outlier_frames * dt)
        for s in np.flatnonzero(far):
            notes.append(f"sensor {s}: its offset {own[s]:+.3f} s disagrees with the others' "
                         f"{centre:+.3f} s: not used for the clock")
        used &= ~far
    if not used.any():
        why = "no sensor's angular speed correlates with the video on its own"
        if config.joint_baselines_s:
            return _joint_fallback(t, d, ti, q, config, L, own, axes, notes, why)
        notes.append("no sensor's angular speed correlates with the video: clock unknown")
        return ClockAlignment(np.nan, np.nan, own, np.full(L, np.nan), used, axes, np.nan,
                              notes)
    start = float(np.median(own[used]))
    if config.joint_baselines_s and config.verify_joint:
        # Sensors of an unrelated motion agree by chance (two of eight within two frames
        # in 9 of 20 synthetic takes); the joint curve of all sensors over all baselines
        # never confirmed such an agreement there, and confirmed every true one.
        # No margin here: periodic motion has runners-up near the true peak (0.51 vs 0.67),
        # and on a clip of a few seconds the longest baseline may peak elsewhere; but at
        # a chance agreement at most a quarter of the baselines' own peaks lie there.
        joint = joint_clock(t, d, ti, q, replace(
            config, joint_margin=1e-9, joint_agree=min(config.joint_agree, VERIFY_AGREE)))
        off_j, peak_j, runner_j, frac_j = joint.offset_s, joint.peak, joint.runner, joint.agree
        ratio, runner_at = (_repeat_ratio(joint, t, ti, config.joint_exclusion_s)
                            if np.isfinite(off_j) else (0.0, np.nan))
        if ratio >= config.ambiguous_ratio:
            # A motion that repeats exactly (a loop, a treadmill) correlates as well one
            # period away: which period the recording started in, motion cannot tell.
            notes.append(
                f"the motion repeats: the joint correlation peaks at {off_j:+.3f} s and "
                f"about as strongly at {runner_at:+.3f} s ({ratio:.0%} of the evidence, "
                f"overlap counted): the clock is ambiguous by {abs(runner_at - off_j):.2f} "
                "s; clock unknown (a few distinct moves that do not repeat, at the start "
                "of a take, fix it)")
            return ClockAlignment(np.nan, np.nan, own, np.full(L, np.nan),
                                  np.zeros(L, bool), axes, np.nan, notes)
        if not (np.isfinite(off_j) and abs(off_j - start) <= config.joint_exclusion_s):
            notes.append(
                f"the offset {start:+.3f} s of {int(used.sum())} agreeing sensors is not "
                f"confirmed by the joint correlation of all sensors (peak {peak_j:.3f}, next "
                f"{runner_j:.3f} elsewhere, {frac_j:.0%} of the baselines' peaks there"
                + ("" if not np.isfinite(off_j) else f", at {off_j:+.3f} s")
                + "): a chance agreement or another take; clock unknown")
            return ClockAlignment(np.nan, np.nan, own, np.full(L, np.nan),
                                  np.zeros(L, bool), axes, np.nan, notes)

    # 3. joint continuous fit of (offset, drift) on the used sensors
    fit_drift = config.fit_drift and video_span >= config.drift_min_span_s
    if config.fit_drift and not fit_drift:
        notes.append(f"drift not estimated (taken as 0): the video spans {video_span:.1f} s < "
                     f"{config.drift_min_span_s:g} s")
    t_mid = 0.5 * (t[0] + t[-1])
    half = max(0.5 * video_span, dt)
    idx = np.flatnonzero(used)

    def unpack(x):  # x[0]: tau(t_mid) - t_mid in frames; x[1]: drift moving the ends by frames
        drift = x[1] * dt / half if fit_drift else 0.0
        drift = float(np.clip(drift, -1e-6 * config.max_drift_ppm, 1e-6 * config.max_drift_ppm))
        return x[0] * dt, drift

    def per_sensor(x):
        c, drift = unpack(x)
        tau = c + t_mid + (1 + drift) * (t - t_mid)
        qs = resample_quats(ti, q[:, idx], tau)
        swing = swing_from_quats(qs, np.nan_to_num(axes[idx]), k)
        imu = np.where(np.isfinite(axes[idx]).all(-1), swing, total_angle_from_quats(qs, k))
        return np.array([_ncc(vis[:, s], imu[:, j]) for j, s in enumerate(idx)])

    # Sensors weigh by the sharpness of their own peak (c^2 / (1 - c^2), a signal-to-noise
    # ratio): a limb that hardly moves correlates weakly and would pull the joint optimum.
    snr = np.clip(peak[idx], 0.0, 0.999) ** 2
    snr = snr / (1.0 - snr)
    snr = snr / snr.sum()

    def cost(x):
        c = per_sensor(x)
        # A weak prior on the drift: over a short clip it moves the ends by a fraction
        # of a frame and the correlation alone hardly sees it.
        prior = DRIFT_PRIOR * x[1] ** 2
        ok = np.isfinite(c)
        return (-np.sum(snr[ok] * c[ok]) / snr[ok].sum() if ok.any() else 1.0) + prior

    from scipy.optimize import minimize

    x0 = np.array([start / dt, 0.0])  # tau(t_mid) - t_mid in frames, zero drift
    best = minimize(cost, x0, method="Nelder-Mead",
                    options={"xatol": 1e-3, "fatol": 1e-9, "maxiter": 400,
                             "initial_simplex": x0 + np.array([[0, 0], [0.3, 0], [0, 0.05]])})
    c, drift = unpack(best.x)
    offset = c + t_mid - (1 + drift) * t_mid
    corr_all = np.full(L, np.nan)
    corr_all[idx] = per_sensor(best.x)
    return ClockAlignment(
        offset_s=float(offset), drift=float(drift), sensor_offset_s=own,
        sensor_corr=corr_all, used=used, limb_axis_in_sensor=axes,
        correlation=float(np.nanmean(corr_all[idx])), notes=notes,
    )


# --------------------------------------------------------------------------- refinement


@dataclass(frozen=True)
class DriftConfig:
    """Settings of :func:`refine_clock_with_calibration`.

    Attributes:
        segment_s: the clip is cut into segments of about this length; each gets its own
            direction-based offset.
        min_segments: the drift is fitted only with at least this many segments (the
            robust line needs points to spare: through fewer, its scatter says nothing);
            a clip shorter than ``min_segments * segment_s`` is cut into
            ``min_segments`` shorter ones, down to ``min_segment_s`` each.
        significance: the drift is kept when it is further from 0 than a normal
            variable's ``significance`` standard errors are likely to stray (two-sided),
            judged with Student's t on the line's ``segments - 2`` degrees of freedom
            (6 segments: 6.6 standard errors for 3; 40: 3.2): the scatter of a few
            segments is itself a rough estimate of the error. Otherwise the data cannot
            tell the drift from 0 and it is taken as 0.
        search_frames: each segment's offset is searched within this many video frames.
        robust_scale_deg: Cauchy scale of the direction residuals.
    """

    segment_s: float = 2.5
    min_segments: int = 6
    min_segment_s: float = 1.0
    significance: float = 3.0
    search_frames: float = 2.0
    robust_scale_deg: float = 10.0

    def __post_init__(self) -> None:
        if not (self.segment_s > 0 and self.min_segments >= 3 and self.significance >= 0
                and 0 < self.min_segment_s <= self.segment_s
                and self.search_frames > 0 and self.robust_scale_deg > 0):
            raise ImuposeError("DriftConfig: segment_s > 0, min_segments >= 3, "
                               "significance >= 0, 0 < min_segment_s <= segment_s, "
                               "search_frames > 0, robust_scale_deg > 0")


def _direction_cost(ti, q, tau, G, a, d, c, max_gap_s):
    """Mean Cauchy cost and count of the direction residuals at IMU times ``tau``."""
    qs = resample_quats(ti, q, tau, max_gap_s)
    u = quat_rotate(qs, np.broadcast_to(a, qs.shape[:-1] + (3,)))  # (F, L, 3) global
    pred = (G @ u[..., None])[..., 0]
    r = _angle(pred, d)
    ok = np.isfinite(r)
    if not ok.any():
        return np.inf, 0
    return float(np.mean(np.log1p((r[ok] / c) ** 2))), int(ok.sum())


def _imu_window(ti: np.ndarray, q: np.ndarray, tau: np.ndarray, margin: float):
    """The readings ``(ti, q)`` within ``margin`` seconds of the span of ``tau``: every
    query ``tau + delta`` with ``|delta| <= margin - max_gap_s`` slerps the same two
    readings from this window as from the whole recording (a bridged pair lies within
    ``max_gap_s`` of its query), so a segment's cost no longer reads the whole recording
    (which made the refinement quadratic in the recording's length)."""
    i0, i1 = np.searchsorted(ti, [np.nanmin(tau) - margin, np.nanmax(tau) + margin])
    return ti[max(i0 - 1, 0):i1 + 1], q[max(i0 - 1, 0):i1 + 1]


def _t_critical(sigmas: float, dof: int) -> float:
    """Student's t value with the two-sided tail of ``sigmas`` normal standard errors."""
    from scipy.stats import norm, t

    return float(t.ppf(norm.cdf(sigmas), max(dof, 1)))


def _robust_line(x: np.ndarray, y: np.ndarray, w: np.ndarray, iters: int = 10):
    """Weighted line ``y = b0 + b1 x`` with Cauchy re-weighting of the standardised
    residuals (a segment with little motion, or a local minimum, is an outlier there):
    ``beta (2,)`` and its covariance ``(2, 2)`` from the robust scale (MAD)."""
    X = np.stack((np.ones_like(x), x), -1)
    r_w = np.ones_like(y)
    for _ in range(iters):
        ww = w * r_w
        XtW = X.T * ww
        beta = np.linalg.solve(XtW @ X, XtW @ y)
        z = (y - X @ beta) * np.sqrt(w)  # residuals in units of each one's own precision
        scale = 1.4826 * np.median(np.abs(z)) + 1e-300
        r_w = 1.0 / (1.0 + (z / (2.385 * scale)) ** 2)
    ww = w * r_w
    XtW = X.T * ww
    dof = max(float(np.sum(r_w)) - 2.0, 1.0)
    # The larger of the robust scale and the re-weighted residuals' own: a line that the
    # re-weighting lets pass exactly through the remaining points has not become exact.
    s2 = max(float(np.sum(ww * (y - X @ beta) ** 2) / dof), scale**2)
    return beta, s2 * np.linalg.inv(XtW @ X)


def refine_clock_with_calibration(
    clock: ClockAlignment,
    video_times_s: np.ndarray,
    vision_dirs: np.ndarray,
    imu_times_s: np.ndarray,
    imu_quats: np.ndarray,
    world_from_global: np.ndarray,
    limb_axis_in_sensor: np.ndarray,
    config: DriftConfig | None = None,
    max_gap_s: float | None = None,
) -> ClockAlignment:
    """Offset and drift from the directions, segment by segment.

    With the calibration ``(G(t), a)`` fitted at ``clock`` (:mod:`.calibration_from_video`),
    the directions ``G(t) R(tau(t) + delta) a`` are compared with the vision ones. Speeds
    (the first stages) see only the magnitude of the motion; the directions see all of
    it, so this step is the sub-frame one; alternate it with the calibration to converge.
    The clip is cut into segments of ``segment_s``: each gets its own offset correction
    ``delta_k`` (Brent on the Cauchy cost of the angles between ``G(t) R(tau(t) + delta_k)
    a`` and the vision directions) and its weight, the cost's curvature at the minimum
    times its residual count (the inverse variance of ``delta_k`` for a locally quadratic
    cost). A weighted line ``delta_k = delta_0 + e (t_k - t_mid)`` through them corrects
    the offset (``delta_0``) and the drift (``e``), the standard error of ``e`` from the
    scatter of the segments about the line.

    Why not a fixed minimum duration: the drift shows only as the difference between the
    offsets at the two ends, ``drift x duration``, to be compared with how precisely an
    offset is measured. With a PSM vision pass a 2.5 s segment's offset scatters by a
    few ms (the vision errors persist over frames and mimic small time shifts); the
    line's slope then has a standard error ``sigma_seg sqrt(12 segment_s) / T^1.5``:
    hundreds of ppm on an 8 s clip, tens on a minute, under one on ten minutes, while
    80 ppm moves the ends of an 8 s clip by 0.65 ms and of a 10 min one by 48 ms. The
    scatter of the segments measures that precision on the data at hand, so the drift
    is kept exactly when it is ``significance`` standard errors from 0 (robust line: a
    segment with little motion is an outlier, not a vote), and its error is reported
    either way.

    Returns:
        a copy of ``clock`` with ``offset_s``, ``drift`` (kept unless significant) and
        ``drift_std``; unchanged when its offset is NaN.
    """
    from scipy.optimize import minimize_scalar

    config = config or DriftConfig()
    if not np.isfinite(clock.offset_s):
        return clock
    t, d, ti, q = _check(video_times_s, vision_dirs, imu_times_s, imu_quats)
    dt = float(np.median(np.diff(t)))
    G = np.asarray(world_from_global, dtype=np.float64)
    a = np.asarray(limb_axis_in_sensor, dtype=np.float64)
    c = np.radians(config.robust_scale_deg)
    tau0 = clock.imu_time(t)
    span = t[-1] - t[0]
    n_seg = max(1, int(span // config.segment_s),
                min(config.min_segments, int(span // config.min_segment_s)))
    edges = np.linspace(0, len(t), n_seg + 1).round().astype(int)
    mids, deltas, weights = [], [], []
    lim = config.search_frames * dt
    h = 0.25 * dt
    gap = default_max_gap_s(ti) if max_gap_s is None else float(max_gap_s)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        Gs = G[lo:hi] if G.ndim == 4 else G
        seg = _imu_window(ti, q, tau0[lo:hi], lim + h + gap)

        def cost(delta, lo=lo, hi=hi, Gs=Gs, seg=seg):
            return _direction_cost(*seg, tau0[lo:hi] + delta, Gs, a, d[lo:hi], c, gap)[0]

        best = minimize_scalar(cost, bounds=(-lim, lim), method="bounded",
                               options={"xatol": 1e-4 * dt})
        x = float(best.x)
        n = _direction_cost(*seg, tau0[lo:hi] + x, Gs, a, d[lo:hi], c, gap)[1]
        curv = (cost(x + h) - 2 * cost(x) + cost(x - h)) / h**2
        if not (np.isfinite(curv) and curv > 0 and n > 0) or abs(x) > 0.98 * lim:
            continue  # flat (no motion) or at the search's edge: no evidence here
        mids.append(0.5 * (t[lo] + t[hi - 1]))
        deltas.append(x)
        weights.append(curv * n)
    out = replace(clock, notes=list(clock.notes))
    if not deltas:
        out.notes.append("clock refinement: no segment constrains the offset")
        return out
    x_k = np.array(mids) - 0.5 * (t[0] + t[-1])
    y_k, w_k = np.array(deltas), np.array(weights)
    if len(y_k) >= config.min_segments:
        beta, cov = _robust_line(x_k, y_k, w_k)
        # tau = tau0 + delta_0 + e (t - t_mid): offset and drift of the corrected clock.
        e, e_std = float(beta[1]), float(np.sqrt(max(cov[1, 1], 0.0)))
        t_mid = 0.5 * (t[0] + t[-1])
        total = clock.drift + e
        critical = _t_critical(config.significance, len(y_k) - 2)
        if abs(total) > critical * e_std:
            out.drift = total
            out.offset_s = float(clock.offset_s + beta[0] - e * t_mid)
        else:
            # The same clock at the clip's middle, without a drift.
            out.drift = 0.0
            out.offset_s = float(clock.offset_s + clock.drift * t_mid + beta[0])
            out.notes.append(f"drift {1e6 * total:+.1f} +- {1e6 * e_std:.1f} ppm is within "
                             f"{critical:.1f} standard errors of 0 on this {span:.1f} s clip "
                             f"({len(y_k)} segments; the {config.significance:g}-sigma test "
                             "with Student's t): taken as 0")
        out.drift_std = e_std
    else:
        out.offset_s = float(clock.offset_s + np.sum(w_k * y_k) / np.sum(w_k))
        out.notes.append(f"drift not measured: {len(y_k)} segment(s) of {span / n_seg:.1f} s "
                         f"with motion, {config.min_segments} needed")
    return out
