"""The IMU stages at a glance (``imupose video --imu-raw``: ``OUT/imu_stages.png``).

One panel per sensor: the angle between the calibrated IMU limb direction and the
vision-only pass's limb direction at every instant, its median (the summary's ``resid
deg``) and, when reliability is on, the reliability weight of the reading (right axis,
0-1). A sensor that agrees with vision lies flat near the vision noise; a flipped or
mis-mounted one stays high throughout; a vision failure is a spike that the weight
follows down only where the disagreement does not last (:mod:`imupose.imu.reliability`).
A last panel shows the clock: the IMU time of each instant against the video time
(offset and drift), so a user sees at once what the command aligned.
"""

from __future__ import annotations

import numpy as np

from imupose.errors import ShapeError
from imupose.viz.common import figure_png, plt


def imu_stages_figure(times_s: np.ndarray, residual_deg: np.ndarray,
                      weights: np.ndarray | None, names: list[str], limbs: list[str],
                      imu_times_s: np.ndarray, title: str) -> bytes:
    """PNG bytes of the figure (module doc).

    Args:
        times_s: ``(N,)`` video-clock seconds of the instants.
        residual_deg: ``(N, S)`` angle between IMU and vision limb directions per
            instant and sensor (NaN: no reading or no vision).
        weights: ``(N, S)`` reliability weights, or None (reliability off).
        names: ``S`` sensor names. limbs: ``S`` limb labels (``"lshoulder-lelbow"``).
        imu_times_s: ``(N,)`` the IMU clock's reading at each instant.
        title: the figure's title (the clock and calibration in words).
    """
    t = np.asarray(times_s, dtype=np.float64)
    r = np.asarray(residual_deg, dtype=np.float64)
    N = len(t)
    if r.ndim != 2 or r.shape[0] != N or len(names) != r.shape[1] or len(limbs) != r.shape[1]:
        raise ShapeError(f"imu_stages_figure: residual_deg (N={N}, S={len(names)}), got "
                         f"{r.shape}")
    if weights is not None and np.shape(weights) != r.shape:
        raise ShapeError(f"imu_stages_figure: weights {r.shape}, got {np.shape(weights)}")
    if np.shape(imu_times_s) != (N,):
        raise ShapeError(f"imu_stages_figure: imu_times_s ({N},), got {np.shape(imu_times_s)}")
    S = r.shape[1]
    cols = 2 if S > 1 else 1
    rows = (S + 1 + cols - 1) // cols  # the sensors and the clock panel
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 1.9 * rows + 0.6),
                             squeeze=False, sharex=True)
    top = np.nanpercentile(r, 99) if np.isfinite(r).any() else 10.0
    top = float(min(max(10.0, 1.15 * top), 180.0))
    for s in range(S):
        ax = axes.flat[s]
        ax.plot(t, r[:, s], lw=0.8, color="#1f77b4")
        med = np.nanmedian(r[:, s]) if np.isfinite(r[:, s]).any() else np.nan
        if np.isfinite(med):
            ax.axhline(med, color="#1f77b4", lw=0.8, ls="--")
        missing = ~np.isfinite(r[:, s])
        if missing.any():
            ax.plot(t[missing], np.zeros(int(missing.sum())), "|", color="#7f7f7f", ms=6)
        ax.set_ylim(0, top)
        ax.set_ylabel("deg")
        ax.set_title(f"{names[s]} ({limbs[s]}): " + (
            f"median {med:.1f} deg" + (f", {int(missing.sum())} of {N} instants without"
                                       if missing.any() else "")
            if np.isfinite(med) else "no reading compared"), fontsize=9, loc="left")
        if weights is not None:
            bx = ax.twinx()
            bx.plot(t, np.asarray(weights)[:, s], lw=0.8, color="#ff7f0e")
            bx.set_ylim(0, 1.05)
            bx.set_ylabel("weight", color="#ff7f0e", fontsize=8)
            bx.tick_params(axis="y", labelsize=7, colors="#ff7f0e")
        ax.tick_params(labelsize=7)
    ax = axes.flat[S]
    lag = np.asarray(imu_times_s, dtype=np.float64) - t  # offset + drift x t (s)
    rel = (lag - lag[0]) * 1e3 if N else lag
    ax.plot(t, rel, color="#2ca02c", lw=1.0)
    # at least a quarter frame up and down: a drift-free clock is a flat line, not noise
    frame_ms = 1e3 * float(np.median(np.diff(t))) if N > 1 else 1.0
    span = max(0.25 * frame_ms, 1.1 * float(np.nanmax(np.abs(rel))) if N else 0.0)
    ax.set_ylim(-span, span)
    ax.set_title(f"clock: IMU time - video time = {lag[0]:+.4f} s at the start, "
                 f"then (ms)" if N else "clock", fontsize=9, loc="left")
    ax.set_ylabel("ms")
    ax.tick_params(labelsize=7)
    for extra in list(axes.flat)[S + 1:]:
        extra.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("video time (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)
