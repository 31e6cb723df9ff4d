r"""Per-sensor, per-frame reliability of IMU limb directions from the vision evidence.

The paper's future work: "a reliability indicator for each sensor to guide the fusion".
A sensor is trusted where it agrees with what the cameras see -- unless the way it
disagrees says the cameras are the ones failing::

    theta(t, l)  = angle(o_l(t), v_l(t))           IMU direction o, vision direction v
                                                   (triangulated or PSM limb), degrees
    theta_f      = robust temporal filter of theta  (centred running median over
                   ``window`` frames, NaN-aware; or a zero-phase exponential filter)
    s_theta(t)   = 1.4826 min(med_{u in [t-W+1, t]} |theta_f(u) - theta_f(t)|,
                              med_{u in [t, t+W-1]} |theta_f(u) - theta_f(t)|)
                   steadiness of the disagreement, W = ``spread_window`` (a side counts
                   with >= W/2 values; where neither does, the centred window)
    T(t, l)      = sqrt(T_0^2 + (g s_theta)^2)      T_0 = ``threshold_deg``,
                                                   g = ``spread_gain``
    F(t, l)      = frozen IMU reading: running median over ``stuck_window`` frames of
                   angle(o(t), o(t-1)) <= ``stuck_speed_deg``
    theta_n      = running ``noise_quantile`` of theta over ``noise_window`` frames,
                   pooled over all sensors (``noise_pooling="suit"``: one suit, one noise
                   level; samples with theta_f > T_0, theta > ``noise_sample_max_deg`` or
                   F left out) or the running median per sensor
    sigma^2      = max(theta_n^2 - theta_v^2, 0)     IMU share of the disagreement:
                   theta_v (``noise_vision_deg``) is what vision error alone produces
    w(t, l)      = S(theta_f; T(t, l), softness)                         failure detector
                   * [F: S(theta_f; ``stuck_threshold_deg``, softness)]  frozen gate
                   * sigma_0^2 / (sigma_0^2 + sigma^2)                   noise weight
                   * S(theta_n; noise_threshold, noise_softness)         noise gate
    S(x; T, s)   = g(x) / g(0),  g(x) = 1 / (1 + exp((x - T) / s))

**Telling an IMU fault from a vision failure.** Both raise theta; what differs is how the
disagreement lives in time. An IMU fault lasts: a flipped or mis-mounted sensor is off
by a constant rotation in its own frame, so its angle to the limb is constant
(``angle(R(t) C a, R(t) a) = angle(C a, a)``); a heading drift grows slowly; a stuck
sensor stops. Each *starts* (or ends) once, so theta_f is steady on at least one side of
every frame: ``s_theta`` ~ vision's jitter after the median, a few degrees, and the
threshold stays ~T_0 -- such a sensor gets ~0 within 3 frames of the onset (tests).
A detector failure comes and goes: a confused joint, a swapped side, a network that
places the elbow 20-80 deg off for some frames and right for others; theta_f then
strays from its current value on both sides, ``s_theta`` is large and the threshold
rises with it, so an unsure vision cannot veto an IMU: the evidence that would blame the
sensor is exactly the evidence that the vision is unstable there. ``g`` sets how many
"vision spreads" a disagreement must exceed; it is tuned (below). A stuck sensor has an
IMU-only signature besides: its reading stands still (a worn sensor's noise moves it
even at rest), and a frozen reading that vision sees more than ``stuck_threshold_deg``
away is dropped whatever vision's spread. The two together keep the failure detector's
old job (stuck, flipped, mis-mounted: weight ~0) without blaming good sensors for the
demo's persistent but unsteady elbow failures.

**Noise.** The last two factors act on the sensor's typical disagreement over a long
window. The orientation term ``kappa cos`` is a von Mises-Fisher log-likelihood whose
right concentration is inversely proportional to the sensor's angular noise variance;
ORPSM's ``kappa`` is set for good sensors, so the noise weight scales it by
``sigma_0^2 / (sigma_0^2 + sigma^2)`` (1 for a perfect IMU, ~1/sigma^2 for a noisy one;
the disagreement variances of independent IMU and vision errors add: for isotropic
Gaussian errors the angle is Rayleigh, and every quantile of a Rayleigh scales with its
sigma, so ``q(theta)^2 = q(vision)^2 + q(IMU)^2`` for any quantile q). The suit's level
is a low quantile (0.25) of the pooled disagreement: limbs that vision sees badly (the
arms of a weak detector) then do not pass for noisy sensors, and the samples the failure
detector rejects or forgave are left out. ``sigma_0`` and the gate (13 / 1.5 deg, tuned
on the median) are rescaled by ``q25 / q50 = 0.644`` of the Rayleigh. The noise gate
cuts off sensors far noisier than vision (~20 deg white noise), which only hurt at any
weight. ``noise_vision_deg`` (theta_v, the pooled 0.25-quantile of the disagreement of
noise-free IMUs with PSM) and ``spread_gain`` come from
``python benchmarks/imu_beyond.py --tune`` on the synthetic *training* clips with PSM poses
(4 views) as the vision evidence, with the SN-like simulated detector and one failing
2.5x as often. Other vision evidence (fewer views, triangulation, a worse detector)
needs its own ``noise_vision_deg`` (measure the 0.25-quantile disagreement of trusted
sensors); ``noise_scale_deg=None`` and ``noise_threshold_deg=None`` disable the two
factors, ``spread_gain=0`` and ``stuck_speed_deg=None`` the steadiness threshold and the
frozen gate. Windows never cross segment boundaries (clips). Missing IMU readings get
weight 0 (their term is absent anyway); frames whose window holds no vision evidence get
``no_vision_weight``.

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
NOISE_VISION_DEG = 3.2
NOISE_QUANTILE = 0.25
# sigma_0 = 3 deg and the gate's 13 / 1.5 deg were tuned on the pooled median; a q-quantile
# of a Rayleigh-distributed angle is sqrt(-2 ln(1 - q)) sigma, so the same weights at the
# 0.25-quantile need them x q25 / q50 = 0.644.
_TO_QUANTILE = float(np.sqrt(-2 * np.log(1 - NOISE_QUANTILE)) / np.sqrt(2 * np.log(2)))
NOISE_SCALE_DEG = round(3.0 * _TO_QUANTILE, 2)
NOISE_THRESHOLD_DEG = round(13.0 * _TO_QUANTILE, 2)
NOISE_SOFTNESS_DEG = round(1.5 * _TO_QUANTILE, 2)
SPREAD_GAIN = 12.0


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
        noise_threshold_deg: long-window disagreement (``theta_n``) at which the noise
            gate is 0.5 (None: no gate).
        noise_softness_deg: width of the noise gate.
        noise_window: frames of the long running quantile.
        noise_pooling: ``"suit"`` (pool the sensors) or ``"sensor"``.
        noise_quantile: the quantile ``theta_n`` is (0.5: the median).
        noise_sample_max_deg: samples disagreeing more than this are left out of the
            suit pool (None: all whose ``theta_f`` is at most ``threshold_deg``).
        noise_vision_deg: the same quantile of the disagreement of a noise-free IMU with
            the vision evidence (``theta_v``).
        noise_scale_deg: IMU share of ``theta_n`` (``sigma_0``) at which the noise weight
            is 0.5 (None: no noise weight).
        spread_gain: ``g``, how many spreads of the disagreement raise the failure
            threshold (0: a fixed ``threshold_deg``, the method before).
        spread_window: frames of each one-sided window of the steadiness ``s_theta``.
        stuck_window: frames of the running median of the IMU's frame-to-frame turn.
        stuck_speed_deg: that median at or below which the reading is frozen (None: no
            frozen gate).
        stuck_threshold_deg: ``theta_f`` at which a frozen sensor's weight is 0.5.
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


def segment_spans(segments: np.ndarray | None, N: int) -> list[tuple[int, int]]:
    """``(start, end)`` of each segment of ``N`` frames (:func:`segment_starts`)."""
    starts = np.r_[segment_starts(segments, N), N]
    return [(int(s), int(e)) for s, e in zip(starts[:-1], starts[1:])]


def segments_from_frame_ids(frame_ids: np.ndarray | None, N: int) -> np.ndarray | None:
    """Segment labels ``(N,)`` from frame ids: a new segment where the ids go backwards or
    jump by more than 5x their median step (another clip); None without ids."""
    if frame_ids is None or N < 2:
        return None
    ids = np.asarray(frame_ids, dtype=np.float64).reshape(-1)
    step = np.diff(ids)
    typical = np.median(step[step > 0]) if (step > 0).any() else 1.0
    return np.r_[0, np.cumsum((step <= 0) | (step > 5 * typical))]


# Rows per block of the running medians: ``np.nanmedian`` copies its windows, (rows, L,
# window) values, so whole-recording windows grew with the recording (~50 MB a minute
# for the pooled median of 8 sensors); blocks keep them at a few MB.
MEDIAN_BLOCK_ROWS = 2048


def _blockwise_window_median(x: np.ndarray, window: int, pooled: bool,
                             block: int = MEDIAN_BLOCK_ROWS, q: float = 0.5) -> np.ndarray:
    """Centred running NaN-median over axis 0 of ``(T, L)`` (windows shrink at the ends):
    ``(T, L)`` per column, or ``(T,)`` the ``q``-quantile over all columns together
    (``pooled``), computed ``block`` rows at a time (each row's window is its own: the
    blocks change nothing)."""
    T = len(x)
    half_lo, half_hi = (window - 1) // 2, window // 2
    padded = np.concatenate((np.full((half_lo,) + x.shape[1:], np.nan), x,
                             np.full((half_hi,) + x.shape[1:], np.nan)))
    out = np.empty((T,) if pooled else x.shape)
    with warnings.catch_warnings():  # all-NaN windows are NaN on purpose
        warnings.simplefilter("ignore", RuntimeWarning)
        for b0 in range(0, T, block):
            b1 = min(b0 + block, T)
            win = np.lib.stride_tricks.sliding_window_view(
                padded[b0:b1 + window - 1], window, axis=0)  # (b1 - b0, L, window)
            if pooled and q != 0.5:
                out[b0:b1] = _nanquantile_last(win.reshape(b1 - b0, -1), q)
            elif pooled:
                out[b0:b1] = np.nanmedian(win.reshape(b1 - b0, -1), axis=-1)
            else:
                out[b0:b1] = np.nanmedian(win, axis=-1)
    return out


def _running_nanmedian(x: np.ndarray, window: int) -> np.ndarray:
    """Centred running median over axis 0 of ``(T, L)``, NaN-aware, shrinking at the ends."""
    return _blockwise_window_median(x, window, pooled=False)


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
    out = np.empty_like(a)
    for s, e in segment_spans(segments, len(a)):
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
    out = np.empty((N, 1))
    for s, e in segment_spans(segments, N):
        out[s:e, 0] = _blockwise_window_median(angles[s:e], window, pooled=True, q=q)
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


def _nanquantile_last(a: np.ndarray, q: float) -> np.ndarray:
    """``np.nanquantile(a, q, axis=-1)`` (linear interpolation) by one sort: NaN sort last,
    so the ``k`` finite values of a row are its first ``k``; all-NaN rows are NaN. (numpy's
    own falls back to a Python loop over rows once any NaN is present.)"""
    srt = np.sort(a, axis=-1)
    k = np.isfinite(a).sum(-1)
    pos = q * np.maximum(k - 1, 0)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(k - 1, 0))
    v_lo = np.take_along_axis(srt, lo[..., None], -1)[..., 0]
    v_hi = np.take_along_axis(srt, hi[..., None], -1)[..., 0]
    out = v_lo + (pos - lo) * (v_hi - v_lo)
    return np.where(k > 0, out, np.nan)


def _nanmedian_last(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=-1)``, with the plain (much faster) median where a row has no
    NaN; all-NaN rows are NaN."""
    flat = a.reshape(-1, a.shape[-1])
    out = np.empty(len(flat))
    holes = np.isnan(flat).any(-1)
    out[~holes] = np.median(flat[~holes], axis=-1)
    if holes.any():
        with warnings.catch_warnings():  # all-NaN windows are NaN on purpose
            warnings.simplefilter("ignore", RuntimeWarning)
            out[holes] = np.nanmedian(flat[holes], axis=-1)
    return out.reshape(a.shape[:-1])


def _side_deviation(x: np.ndarray, W: int, chunk: int = 2048) -> np.ndarray:
    """``(n, L)``: ``min`` of the median over the window of ``|x_u - x_t|`` for the ``W``
    frames up to ``t`` and for those from ``t`` on (a side with fewer than half a window
    of values does not count); where neither counts, over the window centred on ``t``
    (windows cut at the ends). Frames in chunks, so memory does not grow with ``n``."""
    n = len(x)
    pad = np.full((W - 1,) + x.shape[1:], np.nan)
    padded = np.concatenate((pad, x, pad))  # padded[i] = x[i - W + 1]
    h = (W - 1) // 2
    out = np.full(x.shape, np.nan)

    def deviation(first: int, s: int, e: int, one_sided: bool) -> np.ndarray:
        # window i of padded covers x[i - W + 1 .. i]; rows s..e-1 start at padded[first]
        win = np.lib.stride_tricks.sliding_window_view(
            padded[first:first + (e - s) + W - 1], W, axis=0)  # (e - s, L, W)
        med = _nanmedian_last(np.abs(win - x[s:e, ..., None]))
        if one_sided:
            med[np.isfinite(win).sum(-1) < (W + 1) // 2] = np.nan
        return med

    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            best = np.fmin(deviation(s, s, e, True), deviation(s + W - 1, s, e, True))
        rows = np.flatnonzero(np.isnan(best).any(-1))
        for r in rows:  # neither side counts (short segments): the centred window
            t = s + r
            best[r] = np.where(np.isnan(best[r]), deviation(t + h, t, t + 1, False)[0], best[r])
        out[s:e] = best
    return out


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
    out = np.zeros_like(a)
    for s, e in segment_spans(segments, len(a)):
        out[s:e] = 1.4826 * np.nan_to_num(_side_deviation(a[s:e], config.spread_window))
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
            theta_n = np.concatenate([_pooled_running_median(
                theta[:, li:li + 1], config.noise_window, segments, config.noise_quantile)
                for li in range(theta.shape[1])], axis=1)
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
