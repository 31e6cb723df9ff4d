r"""Per-sensor, per-frame reliability of IMU limb directions from the vision evidence.

The paper's future work: "a reliability indicator for each sensor to guide the fusion".
A sensor is trusted where it agrees with what the cameras see::

    theta(t, l)  = angle(o_l(t), v_l(t))           IMU direction o, vision direction v
                                                   (triangulated or PSM limb), degrees
    theta_f      = robust temporal filter of theta  (centred running median over
                   ``window`` frames, NaN-aware; or a zero-phase exponential filter)
    theta_n      = centred running median of theta over ``noise_window`` frames, pooled
                   over all sensors (``noise_pooling="suit"``: one suit, one noise level,
                   estimated from L times more samples; samples with theta_f above
                   ``threshold_deg``, failures, left out) or per sensor
    sigma^2      = max(theta_n^2 - theta_v^2, 0)     IMU share of the disagreement:
                   theta_v (``noise_vision_deg``) is what vision error alone produces
    w(t, l)      = S(theta_f; threshold, softness)                       failure detector
                   * sigma_0^2 / (sigma_0^2 + sigma^2)                   noise weight
                   * S(theta_n; noise_threshold, noise_softness)         noise gate
    S(x; T, s)   = g(x) / g(0),  g(x) = 1 / (1 + exp((x - T) / s))

The first factor is the failure detector: ~1 for an IMU that agrees with vision, 0.5 at
``threshold_deg`` and ~0 for a stuck or flipped sensor, within a few frames. The other two
act on the sensor's typical disagreement over a long window. The orientation term
``kappa cos`` is a von Mises-Fisher log-likelihood whose right concentration is inversely
proportional to the sensor's angular noise variance; ORPSM's ``kappa`` is set for good
sensors, so the noise weight scales it by ``sigma_0^2 / (sigma_0^2 + sigma^2)`` (1 for a
perfect IMU, ~1/sigma^2 for a noisy one; the disagreement variances of independent IMU and
vision errors add, approximately also for medians). The noise gate additionally cuts off
sensors far noisier than vision (~20 deg white noise), which only hurt at any weight. The
medians let a good sensor keep its weight through the isolated frames where vision itself
fails (exactly the frames where the IMU helps). ``noise_vision_deg`` and
``noise_scale_deg`` come from ``python benchmarks/imu_beyond.py --tune`` on the synthetic
*training* clips with PSM poses (4 views) as the vision evidence: ``theta_v`` is the
pooled median disagreement of noise-free IMUs with those poses, ``sigma_0`` the best of a
sweep. Other vision evidence (fewer views, triangulation, a worse detector) needs its own
``noise_vision_deg`` (measure the median disagreement of trusted sensors);
``noise_scale_deg=None`` and ``noise_threshold_deg=None`` disable the two factors. Windows
never cross segment boundaries (clips). Missing IMU readings get weight 0 (their term is
absent anyway); frames whose window holds no vision evidence get ``no_vision_weight``.

The weights scale the IMU terms: the ``weights`` of the
:class:`~imupose.imu.directions.LimbDirections` that :func:`imupose.psm.psm_poses` takes,
and ``limb_weights`` of :class:`imupose.fusion.OrientationFusion`. Over a bundle (the
vision-only pass, then these weights): :func:`imupose.pipelines.reliability.bundle_reliability`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from imupose.errors import ImuposeError, ShapeError
from imupose.imu.calibration_from_video import limb_dirs_from_poses, vector_angle_deg

FILTERS = ("median", "ema")
# Measured by ``python benchmarks/imu_beyond.py --tune`` (training clips, PSM vision).
NOISE_VISION_DEG = 3.5
NOISE_QUANTILE = 0.25
# sigma_0 = 3 deg and the gate's 13 / 1.5 deg were tuned on the pooled median; a q-quantile
# of a Rayleigh-distributed angle is sqrt(-2 ln(1 - q)) sigma, so the same weights at the
# 0.25-quantile need them x q25 / q50 = 0.644.
_TO_QUANTILE = float(np.sqrt(-2 * np.log(1 - NOISE_QUANTILE)) / np.sqrt(2 * np.log(2)))
NOISE_SCALE_DEG = round(3.0 * _TO_QUANTILE, 2)
NOISE_THRESHOLD_DEG = round(13.0 * _TO_QUANTILE, 2)
NOISE_SOFTNESS_DEG = round(1.5 * _TO_QUANTILE, 2)
SPREAD_GAIN = 8.0


@dataclass(frozen=True)
class ReliabilityConfig:
    """Settings of :func:`reliability_weights`.

    Attributes:
        threshold_deg: filtered angle at which the weight is 0.5.
        softness_deg: width of the logistic soft threshold.
        filter: ``"median"`` (centred running median) or ``"ema"`` (zero-phase
            exponential filter, the mean of a forward and a backward pass).
        window: frames of the running median (odd is centred).
        ema_alpha: smoothing factor of the exponential filter (0 < alpha <= 1).
        no_vision_weight: weight where the window has no vision direction.
        noise_threshold_deg: long-window median disagreement at which the noise gate is
            0.5 (None: no gate).
        noise_softness_deg: width of the noise gate.
        noise_window: frames of the long running median.
        noise_pooling: ``"suit"`` (pool the sensors) or ``"sensor"``.
        noise_vision_deg: long-window median disagreement of a noise-free IMU with the
            vision evidence (``theta_v``).
        noise_scale_deg: IMU noise (``sigma_0``) at which the noise weight is 0.5 (None:
            no noise weight).
    """

    threshold_deg: float = 30.0
    softness_deg: float = 4.0
    filter: str = "median"
    window: int = 9
    ema_alpha: float = 0.3
    no_vision_weight: float = 1.0
    noise_threshold_deg: float | None = NOISE_THRESHOLD_DEG
    noise_softness_deg: float = NOISE_SOFTNESS_DEG
    noise_window: int = 61
    noise_pooling: str = "suit"
    noise_quantile: float = NOISE_QUANTILE
    noise_sample_max_deg: float | None = 30.0
    noise_vision_deg: float = NOISE_VISION_DEG
    noise_scale_deg: float | None = NOISE_SCALE_DEG
    spread_gain: float = SPREAD_GAIN
    spread_window: int = 41
    stuck_window: int = 15
    stuck_speed_deg: float | None = 0.01
    stuck_threshold_deg: float = 15.0

    def __post_init__(self) -> None:
        if self.noise_pooling not in ("suit", "sensor"):
            raise ImuposeError("ReliabilityConfig.noise_pooling: 'suit' or 'sensor'")
        if self.filter not in FILTERS:
            raise ImuposeError(f"ReliabilityConfig.filter: one of {FILTERS}, got {self.filter!r}")
        if not (self.threshold_deg > 0 and self.softness_deg > 0 and self.window >= 1
                and 0 < self.ema_alpha <= 1 and 0 <= self.no_vision_weight <= 1
                and self.noise_softness_deg > 0 and self.noise_window >= 1
                and (self.noise_threshold_deg is None or self.noise_threshold_deg > 0)
                and self.noise_vision_deg >= 0
                and (self.noise_scale_deg is None or self.noise_scale_deg > 0)
                and 0 < self.noise_quantile < 1
                and self.spread_gain >= 0 and self.spread_window >= 1
                and self.stuck_window >= 1
                and (self.stuck_speed_deg is None or self.stuck_speed_deg >= 0)
                and self.stuck_threshold_deg > 0):
            raise ImuposeError("ReliabilityConfig: threshold_deg, softness_deg > 0, window >= 1, "
                               "0 < ema_alpha <= 1, 0 <= no_vision_weight <= 1, "
                               "noise_* > 0 (noise_vision_deg >= 0), 0 < noise_quantile < 1, "
                               "spread_gain >= 0, "
                               "spread_window, stuck_window >= 1, stuck_speed_deg >= 0, "
                               "stuck_threshold_deg > 0 required")


def segment_starts(segments: np.ndarray | None, N: int) -> np.ndarray:
    """Indices where a new segment begins (``(S,)``, always starting with 0)."""
    if segments is None:
        return np.array([0])
    seg = np.asarray(segments).reshape(-1)
    if len(seg) != N:
        raise ShapeError(f"segments: expected ({N},), got {seg.shape}")
    return np.r_[0, np.flatnonzero(seg[1:] != seg[:-1]) + 1]


def segments_from_frame_ids(frame_ids: np.ndarray | None, N: int) -> np.ndarray | None:
    """Segment labels ``(N,)`` from frame ids: a new segment where the ids go backwards or
    jump by more than 5x their median step (another clip); None without ids."""
    if frame_ids is None or N < 2:
        return None
    ids = np.asarray(frame_ids, dtype=np.float64).reshape(-1)
    step = np.diff(ids)
    typical = np.median(step[step > 0]) if (step > 0).any() else 1.0
    return np.r_[0, np.cumsum((step <= 0) | (step > 5 * typical))]


def _running_nanmedian(x: np.ndarray, window: int) -> np.ndarray:
    """Centred running median over axis 0 of ``(T, L)``, NaN-aware, shrinking at the ends."""
    T = len(x)
    half_lo, half_hi = (window - 1) // 2, window // 2
    padded = np.concatenate((np.full((half_lo,) + x.shape[1:], np.nan), x,
                             np.full((half_hi,) + x.shape[1:], np.nan)))
    win = np.lib.stride_tricks.sliding_window_view(padded, window, axis=0)  # (T, L, window)
    with warnings.catch_warnings():  # all-NaN windows are NaN on purpose
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(win[:T], axis=-1)


def _ema_zero_phase(x: np.ndarray, alpha: float) -> np.ndarray:
    """Mean of forward and backward exponential filters over axis 0; NaN samples skipped."""
    def one_way(y):
        out = np.full_like(y, np.nan)
        state = np.full(y.shape[1:], np.nan)
        for i in range(len(y)):
            ok = np.isfinite(y[i])
            state = np.where(ok & np.isnan(state), y[i], state)
            state = np.where(ok, (1 - alpha) * state + alpha * y[i], state)
            out[i] = state
        return out

    fwd, bwd = one_way(x), one_way(x[::-1])[::-1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(np.stack((fwd, bwd)), axis=0)


def filter_angles(angles_deg: np.ndarray, config: ReliabilityConfig | None = None,
                  segments: np.ndarray | None = None) -> np.ndarray:
    """Robust temporal filter of ``(N, L)`` angles within each segment (NaN = no evidence)."""
    config = config or ReliabilityConfig()
    a = np.asarray(angles_deg, dtype=np.float64)
    if a.ndim != 2:
        raise ShapeError(f"angles_deg: expected (N, L), got {a.shape}")
    starts = np.r_[segment_starts(segments, len(a)), len(a)]
    out = np.empty_like(a)
    for s, e in zip(starts[:-1], starts[1:]):
        if config.filter == "median":
            out[s:e] = _running_nanmedian(a[s:e], config.window)
        else:
            out[s:e] = _ema_zero_phase(a[s:e], config.ema_alpha)
    return out


def _pooled_running_median(angles: np.ndarray, window: int,
                           segments: np.ndarray | None, q: float = 0.5) -> np.ndarray:
    """``(N, L)``: the running ``q``-quantile (0.5: median) over ``window`` frames of all
    sensors together."""
    N, L = angles.shape
    starts = np.r_[segment_starts(segments, N), N]
    out = np.empty((N, 1))
    for s, e in zip(starts[:-1], starts[1:]):
        lo, hi = (window - 1) // 2, window // 2
        seg = angles[s:e]
        pad = np.concatenate((np.full((lo, L), np.nan), seg, np.full((hi, L), np.nan)))
        win = np.lib.stride_tricks.sliding_window_view(pad, window, axis=0)[: e - s]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out[s:e, 0] = np.nanquantile(win.reshape(e - s, -1), q, axis=-1)  # (T, L * window)
    return np.repeat(out, L, axis=1)


def soft_threshold(angle_deg: np.ndarray, threshold_deg: float, softness_deg: float):
    """``s(x) / s(0)`` with the logistic ``s`` of the module docstring, clipped to [0, 1]."""
    def s(x):
        return 1.0 / (1.0 + np.exp((x - threshold_deg) / softness_deg))
    return np.clip(s(np.asarray(angle_deg, dtype=np.float64)) / s(0.0), 0.0, 1.0)


def soft_threshold_at(angle_deg: np.ndarray, threshold_deg: np.ndarray, softness_deg: float):
    """:func:`soft_threshold` with a per-element threshold ``threshold_deg`` (broadcast)."""
    x = np.asarray(angle_deg, dtype=np.float64)
    T = np.asarray(threshold_deg, dtype=np.float64)
    g = 1.0 / (1.0 + np.exp(np.clip((x - T) / softness_deg, -700, 700)))
    g0 = 1.0 / (1.0 + np.exp(-T / softness_deg))
    return np.clip(g / g0, 0.0, 1.0)


def noise_weight(angle_deg: np.ndarray, vision_deg: float, scale_deg: float) -> np.ndarray:
    """``sigma_0^2 / (sigma_0^2 + sigma^2)``, ``sigma^2 = max(x^2 - theta_v^2, 0)`` (module
    docstring) of long-window disagreements ``angle_deg`` (any shape, degrees)."""
    x = np.asarray(angle_deg, dtype=np.float64)
    excess = np.maximum(x ** 2 - vision_deg ** 2, 0.0)
    return scale_deg ** 2 / (scale_deg ** 2 + excess)


def _same_segment(segments: np.ndarray | None, N: int) -> np.ndarray:
    """``(N,)`` segment labels (one label without ``segments``)."""
    if segments is None:
        return np.zeros(N, dtype=np.int64)
    seg = np.asarray(segments).reshape(-1)
    if len(seg) != N:
        raise ShapeError(f"segments: expected ({N},), got {seg.shape}")
    return seg


def step_deg(dirs: np.ndarray, segments: np.ndarray | None = None) -> np.ndarray:
    """``(N, L)`` degrees: the angle each direction turned since the previous frame (the
    first frame of a segment takes its next step; NaN next to missing directions)."""
    d = np.asarray(dirs, dtype=np.float64)
    N = len(d)
    seg = _same_segment(segments, N)
    out = np.full(d.shape[:2], np.nan)
    if N < 2:
        return out
    step = np.where((seg[1:] == seg[:-1])[:, None], vector_angle_deg(d[1:], d[:-1]), np.nan)
    out[1:] = step
    first = np.r_[True, seg[1:] != seg[:-1]][:-1] & (seg[1:] == seg[:-1])  # (N-1,)
    out[:-1][first] = step[first]
    return out


def _side_deviation(x: np.ndarray, W: int, chunk: int = 2048) -> tuple[np.ndarray, ...]:
    """``(trailing, leading, centred)`` ``(n, L)``: median over the window of ``|x_u - x_t|``
    for the ``W`` frames up to ``t``, from ``t`` on, and centred on ``t`` (windows cut at the
    ends; the one-sided ones NaN with fewer than half a window of values). Frames in
    chunks, so memory does not grow with ``n``."""
    n = len(x)
    pad = np.full((W - 1,) + x.shape[1:], np.nan)
    padded = np.concatenate((pad, x, pad))  # padded[i] = x[i - W + 1]
    h = (W - 1) // 2
    out = [np.full(x.shape, np.nan) for _ in range(3)]
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        # start of each window in padded coordinates: trailing t, leading t + W - 1,
        # centred t + h (window i covers x[i - W + 1 .. i])
        for k, first in enumerate((s, s + W - 1, s + h)):
            win = np.lib.stride_tricks.sliding_window_view(
                padded[first:first + (e - s) + W - 1], W, axis=0)  # (e - s, L, W)
            dev = np.abs(win - x[s:e, ..., None])
            with warnings.catch_warnings():  # all-NaN windows are NaN on purpose
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(dev, axis=-1)
            if k < 2:
                med[np.isfinite(win).sum(-1) < (W + 1) // 2] = np.nan
            out[k][s:e] = med
    return tuple(out)


def disagreement_spread_deg(theta_f: np.ndarray, config: ReliabilityConfig | None = None,
                            segments: np.ndarray | None = None) -> np.ndarray:
    """``(N, L)`` degrees: how far the filtered disagreement ``(N, L)`` strays from its
    value at ``t`` around ``t`` (``s_theta`` of the module docstring): ``1.4826 x`` the
    median of ``|theta_f(u) - theta_f(t)|`` over the ``spread_window`` frames up to ``t``
    and over those from ``t`` on, the lesser of the two (a fault lasts: it stays at its
    level on at least one side); a side counts with at least half a window of values,
    where neither does (short segments) the centred window. Inside each segment; 0 where
    unknown."""
    config = config or ReliabilityConfig()
    a = np.asarray(theta_f, dtype=np.float64)
    if a.ndim != 2:
        raise ShapeError(f"theta_f: expected (N, L), got {a.shape}")
    starts = np.r_[segment_starts(segments, len(a)), len(a)]
    out = np.zeros_like(a)
    for s, e in zip(starts[:-1], starts[1:]):
        trailing, leading, centred = _side_deviation(a[s:e], config.spread_window)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            one_sided = np.fmin(trailing, leading)
        out[s:e] = 1.4826 * np.nan_to_num(np.where(np.isfinite(one_sided), one_sided, centred))
    return out


def frozen_sensor(imu_dirs: np.ndarray, config: ReliabilityConfig | None = None,
                  segments: np.ndarray | None = None) -> np.ndarray:
    """``(N, L)`` bool: the IMU reading stood still (running median of its frame-to-frame
    turn over ``stuck_window`` frames at most ``stuck_speed_deg``): a stuck sensor's
    signature, the IMU's alone (a worn sensor's noise moves it even at rest)."""
    config = config or ReliabilityConfig()
    o = np.asarray(imu_dirs, dtype=np.float64)
    if config.stuck_speed_deg is None:
        return np.zeros(o.shape[:2], dtype=bool)
    win = replace(config, filter="median", window=config.stuck_window)
    speed = filter_angles(step_deg(o, segments), win, segments)
    return np.isfinite(speed) & (speed <= config.stuck_speed_deg)


def reliability_weights(
    imu_dirs: np.ndarray,
    vision_dirs: np.ndarray,
    config: ReliabilityConfig | None = None,
    segments: np.ndarray | None = None,
) -> np.ndarray:
    """Weights ``(N, L)`` in ``[0, 1]`` of IMU limb directions against vision ones.

    Args:
        imu_dirs: ``(N, L, 3)`` IMU world limb directions (NaN = missing reading), any
            float dtype.
        vision_dirs: ``(N, L, 3)`` vision limb directions of the same limbs (NaN = none).
        segments: optional ``(N,)`` labels; filter windows stay inside a label's run.
    """
    config = config or ReliabilityConfig()
    o = np.asarray(imu_dirs, dtype=np.float64)
    v = np.asarray(vision_dirs, dtype=np.float64)
    if o.ndim != 3 or o.shape[-1] != 3 or v.shape != o.shape:
        raise ShapeError(f"imu_dirs, vision_dirs: expected equal (N, L, 3), got {o.shape}, "
                         f"{v.shape}")
    _same_segment(segments, len(o))
    theta = vector_angle_deg(o, v)  # (N, L), NaN where either is missing
    theta_f = filter_angles(theta, config, segments)
    # A disagreement that comes and goes is vision's; an IMU fault's is steady.
    sigma_v = (config.spread_gain * disagreement_spread_deg(theta_f, config, segments)
               if config.spread_gain > 0 else np.zeros_like(theta))
    threshold = np.sqrt(config.threshold_deg ** 2 + sigma_v ** 2)
    w = soft_threshold_at(theta_f, threshold, config.softness_deg)
    frozen = frozen_sensor(o, config, segments)
    # A frozen reading that vision sees elsewhere: stuck, whatever vision's jitter.
    w = np.where(frozen, w * soft_threshold(theta_f, config.stuck_threshold_deg,
                                            config.softness_deg), w)
    if config.noise_threshold_deg is not None or config.noise_scale_deg is not None:
        long = replace(config, filter="median", window=config.noise_window)
        if config.noise_pooling == "suit":
            # Samples the failure detector rejects say nothing about the suit's noise: a
            # flipped sensor would otherwise raise the pooled median of all the others.
            # Nor do the vision failures the steadiness threshold forgave (above T), nor
            # the single frames of one (a 9-frame median hides a short one).
            below = theta_f <= config.threshold_deg
            if config.noise_sample_max_deg is not None:
                below &= ~(theta > config.noise_sample_max_deg)
            healthy = np.where(below & ~frozen, theta, np.nan)
            theta_n = _pooled_running_median(healthy, config.noise_window, segments,
                                             config.noise_quantile)
        else:
            theta_n = filter_angles(theta, long, segments)
        factor = np.ones_like(w)
        if config.noise_scale_deg is not None:
            factor = factor * noise_weight(theta_n, config.noise_vision_deg,
                                           config.noise_scale_deg)
        if config.noise_threshold_deg is not None:
            factor = factor * soft_threshold(theta_n, config.noise_threshold_deg,
                                             config.noise_softness_deg)
        # No healthy sample in the window: the failure detector has already decided.
        w = w * np.where(np.isfinite(theta_n), factor, 1.0)
    w = np.where(np.isfinite(theta_f), w, config.no_vision_weight)
    return np.where(np.isfinite(o).all(-1), w, 0.0)


def reliability_from_poses(
    imu_dirs: np.ndarray,
    poses: np.ndarray,
    imu_limbs: np.ndarray,
    config: ReliabilityConfig | None = None,
    segments: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`reliability_weights` with vision directions from ``(N, J, 3)`` poses.

    Args:
        imu_limbs: ``(L, 2)`` ``(parent, child)`` joint indices of ``imu_dirs``.
    """
    return reliability_weights(imu_dirs, limb_dirs_from_poses(poses, imu_limbs), config,
                               segments)
