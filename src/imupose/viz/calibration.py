"""Figures of a calibration: board coverage and per-view errors (intrinsics), per-camera
reprojection errors (extrinsics). Each returns PNG bytes."""

from __future__ import annotations

import cv2
import numpy as np

from imupose.viz.common import figure_png, plt


def intrinsics_figure(result, board, arrow_scale: float | None = None) -> bytes:
    """Left: where the board's corners fell in the image (one colour per used view, red
    crosses for rejected views) with residual arrows magnified; right: RMS per view.

    Args:
        result: an :class:`~imupose.calibrate.intrinsics.IntrinsicsResult`.
        arrow_scale: residual magnification (default: so the largest arrow is ~5 % of W).
    """
    W, H = result.image_size
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 6.2),
                                 gridspec_kw={"width_ratios": [W / H * 1.6, 1.6]})
    ax.add_patch(plt.Rectangle((-0.5, -0.5), W, H, fill=False, color="k"))
    res = [r for r in result.residuals if r is not None]
    biggest = max((float(np.max(np.linalg.norm(r, axis=1))) for r in res), default=1.0)
    scale = arrow_scale or (0.05 * W / max(biggest, 1e-6))
    cmap = plt.get_cmap("tab20")
    for i, (det, r) in enumerate(zip(result.detections, result.residuals)):
        if det is None:
            continue
        xy = det[1]
        if result.used[i]:
            hull = cv2.convexHull(xy.astype(np.float32)).reshape(-1, 2)
            ax.fill(hull[:, 0], hull[:, 1], color=cmap(i % 20), alpha=0.12, lw=0.6)
            ax.plot(xy[:, 0], xy[:, 1], ".", ms=3, color=cmap(i % 20))
        else:
            ax.plot(xy[:, 0], xy[:, 1], "x", ms=4, color="#d62728")
        if r is not None:
            ax.quiver(xy[:, 0], xy[:, 1], r[:, 0], r[:, 1], angles="xy", scale_units="xy",
                      scale=1 / scale, width=0.002, color="k", alpha=0.6)
    ax.set_xlim(-0.5 - 0.02 * W, W * 1.02)
    ax.set_ylim(H * 1.02, -0.5 - 0.02 * H)
    ax.set_aspect("equal")
    ax.set_title(f"{result.name}: board corners in the image\n(residuals x{scale:.0f}; "
                 "x = rejected view)", fontsize=9)
    names = result.view_names
    vals = np.nan_to_num(result.view_rms_px, nan=0.0)
    colours = ["#2ca02c" if s == "used" else "#d62728" if s.startswith("rejected") else
               "#bbbbbb" for s in result.status]
    bx.barh(np.arange(len(names)), vals, color=colours)
    for y, s in enumerate(result.status):
        if s == "not found":
            bx.text(0, y, " not found", va="center", fontsize=7, color="#777777")
    bx.set_yticks(np.arange(len(names)), [n[-28:] for n in names], fontsize=7)
    bx.invert_yaxis()
    bx.set_xlabel("RMS reprojection error per view (px)")
    bx.set_title(f"RMS {result.rms_px:.3f} px over {int(result.used.sum())} views\n"
                 f"fx {result.K[0, 0]:.1f} fy {result.K[1, 1]:.1f} cx {result.K[0, 2]:.1f} "
                 f"cy {result.K[1, 2]:.1f}", fontsize=9)
    fig.suptitle(f"intrinsics, board {board.spec}", fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


def extrinsics_figure(names: list[str], errors_px: list[np.ndarray], centres: np.ndarray,
                      R: np.ndarray, title: str = "extrinsics",
                      points: np.ndarray | None = None, rms_px: np.ndarray | None = None,
                      errors_label: str = "reprojection error (px)") -> bytes:
    """Left: per-camera reprojection error distributions (box plots, px); right: the rig
    from above (camera centres and viewing directions, x-y plane of the world).

    Args:
        errors_px: per camera ``(n_v,)`` reprojection errors (px).
        centres: ``(V, 3)`` camera centres (mm); R: ``(V, 3, 3)`` world -> camera.
        points: optional ``(P, 3)`` world points seen (board corners, joints).
        rms_px: ``(V,)`` RMS to print per camera (default: the RMS of ``errors_px``).
        errors_label: y label of the box plots.
    """
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.6))
    data = [np.asarray(e)[np.isfinite(e)] if len(e) else np.zeros(1) for e in errors_px]
    ax.boxplot(data, showfliers=True, flierprops={"markersize": 2})
    top = max(float(np.percentile(d, 98)) for d in data) * 1.3
    if top < max(float(d.max()) for d in data):  # a few gross outliers: keep the boxes visible
        ax.set_ylim(0, top)
        ax.text(0.99, 0.98, f"y clipped at {top:.3g} px", transform=ax.transAxes, ha="right",
                va="top", fontsize=7, color="#777777")
    ax.set_xticks(np.arange(1, len(names) + 1), names, fontsize=8)
    ax.set_ylabel(errors_label, fontsize=8)
    rms = [np.sqrt(np.mean(d ** 2)) for d in data] if rms_px is None else list(rms_px)
    ax.set_title("RMS per camera: " + ", ".join(
        f"{n} {r:.2f}" for n, r in zip(names, rms)) + " px", fontsize=8)
    if points is not None and len(points):
        p = points[np.isfinite(points).all(-1)]
        bx.plot(p[:, 0], p[:, 1], ".", ms=1, color="#999999")
    span = max(np.ptp(centres[:, :2], axis=0).max(), 1.0)
    for n, c, r in zip(names, centres, R):
        d = r[2]  # optical axis in the world
        bx.plot(c[0], c[1], "o", color="#1f77b4")
        bx.annotate("", xy=(c[0] + 0.15 * span * d[0], c[1] + 0.15 * span * d[1]),
                    xytext=(c[0], c[1]), arrowprops={"arrowstyle": "->", "color": "#1f77b4"})
        bx.text(c[0], c[1], " " + n, fontsize=8)
    bx.set_aspect("equal", adjustable="datalim")
    bx.set_xlabel("x (mm)")
    bx.set_ylabel("y (mm)")
    bx.set_title("cameras seen from above (world x-y)", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)
