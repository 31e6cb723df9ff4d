r"""Orientations of an IMU recording resampled onto other instants (slerp), gaps as NaN.

For each query instant ``t`` (seconds on the recording's clock) and sensor, the two valid
readings around it, ``q_a`` at ``t_a <= t`` and ``q_b`` at ``t_b >= t``, give::

    q(t) = slerp(q_a, q_b, (t - t_a) / (t_b - t_a))        if  t_b - t_a <= max_gap_s

and NaN (no reading) otherwise: where the sensor dropped more than a few samples in a
row, or outside the span of its valid readings. Slerp is exact for a constant angular
velocity between the two readings, the best guess a rotation sample allows.
"""

from __future__ import annotations

import numpy as np

from imupose.errors import ImuposeError, check_shape
from imupose.imu.quaternion import quat_slerp

DEFAULT_MAX_MISSING = 3


def default_max_gap_s(times_s: np.ndarray, max_missing: int = DEFAULT_MAX_MISSING) -> float:
    """The widest bridged interval: ``max_missing`` dropped samples at the median step."""
    times_s = np.asarray(times_s, dtype=np.float64)
    step = float(np.median(np.diff(times_s))) if len(times_s) > 1 else 0.0
    # Half a step of slack: real time stamps jitter around the nominal step.
    return (max_missing + 1.5) * step


def resample_quats(
    times_s: np.ndarray,
    quat_wxyz: np.ndarray,
    query_s: np.ndarray,
    max_gap_s: float | None = None,
) -> np.ndarray:
    """Slerp ``(T, S, 4)`` readings at ``(T,)`` instants onto ``(Q,)`` query instants.

    Args:
        times_s: ``(T,)`` strictly increasing seconds. quat_wxyz: ``(T, S, 4)``, NaN rows
            are missing readings. query_s: ``(Q,)`` seconds on the same clock (any order,
            NaN allowed: it gives NaN).
        max_gap_s: the longest interval between two valid readings that is interpolated
            (default :func:`default_max_gap_s`: three missing samples).
    Returns:
        ``(Q, S, 4)`` unit quaternions, NaN where no reading can be supported.
    """
    times_s = np.asarray(times_s, dtype=np.float64)
    q = np.asarray(quat_wxyz, dtype=np.float64)
    check_shape("times_s", times_s, ("T",))
    check_shape("quat_wxyz", q, (len(times_s), "S", 4))
    query = np.asarray(query_s, dtype=np.float64)
    check_shape("query_s", query, ("Q",))
    if len(times_s) > 1 and np.any(np.diff(times_s) <= 0):
        raise ImuposeError("resample_quats: times_s must be strictly increasing")
    gap = default_max_gap_s(times_s) if max_gap_s is None else float(max_gap_s)
    S = q.shape[1]
    out = np.full((len(query), S, 4), np.nan)
    finite_q = np.isfinite(query)
    for s in range(S):
        ok = np.flatnonzero(np.isfinite(q[:, s]).all(-1))
        if len(ok) == 0:
            continue
        t_ok = times_s[ok]
        # b: first valid reading at or after t; a: the one before it (or t itself).
        b = np.searchsorted(t_ok, np.where(finite_q, query, -np.inf), side="left")
        inside = finite_q & (query >= t_ok[0]) & (query <= t_ok[-1])
        b = np.clip(b, 0, len(ok) - 1)
        exact = inside & (t_ok[b] == query)
        a = np.clip(b - 1, 0, len(ok) - 1)
        ta, tb = t_ok[a], t_ok[b]
        bridged = inside & ~exact & (tb - ta <= gap) & (b > 0)
        sel = np.flatnonzero(bridged)
        if len(sel):
            u = (query[sel] - ta[sel]) / (tb[sel] - ta[sel])
            out[sel, s] = quat_slerp(q[ok[a[sel]], s], q[ok[b[sel]], s], u)
        hit = np.flatnonzero(exact)
        out[hit, s] = q[ok[b[hit]], s] / np.linalg.norm(q[ok[b[hit]], s], axis=-1, keepdims=True)
    return out
