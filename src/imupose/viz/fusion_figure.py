"""A figure like the paper's Fig. 4: a heatmap before ORN's fusion, the epipolar-like
lines that each view's linked-joint heatmap draws in it, and the fused heatmap.

:func:`per_view_responses` recovers each target view's term ``F_v`` of Eq. 3 from the
layer itself: with the heatmaps of every view but ``v`` set to 0 the other views read 0,
so ``fused = lam H' + (1 - lam) F_v / V`` where ``H'`` is the masked input.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from imupose.fusion import OrientationFusion  # noqa: E402

_COLOURS = ("tab:orange", "tab:cyan", "tab:pink", "tab:olive", "tab:purple", "tab:brown")


def per_view_responses(layer: OrientationFusion, heatmaps: torch.Tensor, *args, view: int,
                       joint: int, **kwargs) -> np.ndarray:
    """``F_v`` of joint ``joint`` in source view ``view`` for every target view ``v``.

    Args:
        layer: a cross-view :class:`OrientationFusion`.
        heatmaps: ``(1, V, J, H, W)``; ``*args``, ``**kwargs``: the rest of its forward.
    Returns:
        ``(V, H, W)`` max-over-depth responses, averaged over the units feeding ``joint``.
    """
    lam, V = layer.config.lam, heatmaps.shape[1]
    out = []
    with torch.no_grad():
        for v in range(V):
            masked = torch.zeros_like(heatmaps)
            masked[:, v] = heatmaps[:, v]
            fused = layer(masked, *args, **kwargs)[0, view, joint]
            out.append(((fused - lam * masked[0, view, joint]) * V / (1 - lam)).numpy())
    return np.stack(out)


def _argmax_xy(h: np.ndarray) -> tuple[int, int]:
    y, x = np.unravel_index(int(np.argmax(h)), h.shape)
    return int(x), int(y)


def plot_fusion_example(
    initial: np.ndarray,
    fused: np.ndarray,
    responses: np.ndarray,
    truth_xy: np.ndarray,
    joint_name: str = "",
    view_names: list[str] | None = None,
    source_view: int = 0,
):
    """Three panels: initial heatmap, per-view lines, fused heatmap; truth and argmax marked.

    Args:
        initial, fused: ``(H, W)`` heatmaps of the joint in the source view.
        responses: ``(V, H, W)`` :func:`per_view_responses`.
        truth_xy: ``(2,)`` ground-truth heatmap pixel ``(x, y)``.
    Returns:
        The matplotlib figure.
    """
    V = len(responses)
    view_names = view_names or [f"view {v}" for v in range(V)]
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.3), constrained_layout=True)
    H, W = initial.shape
    vmax = max(float(initial.max()), float(fused.max()))
    panels = (
        (axes[0], initial, f"initial heatmap ({joint_name}, {view_names[source_view]})"),
        (axes[2], fused, "fused heatmap (cross-view ORN)"),
    )
    for ax, h, title in panels:
        ax.imshow(h, cmap="magma", vmin=0, vmax=vmax, interpolation="nearest")
        ax.set_title(title, fontsize=10)
    ax = axes[1]
    ax.imshow(np.zeros((H, W)), cmap="gray", vmin=0, vmax=1)
    _draw_view_responses(ax, responses, view_names, None, fontsize=10)
    for ax, h in ((axes[0], initial), (axes[1], responses.mean(0)), (axes[2], fused)):
        ax.plot(*truth_xy, marker="+", color="lime", ms=14, mew=2, ls="none",
                label="ground truth")
        ax.plot(*_argmax_xy(h), marker="o", mfc="none", color="deepskyblue", ms=10, mew=1.5,
                ls="none", label="argmax")
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0].legend(loc="lower right", fontsize=8, framealpha=0.6)
    return fig


def plot_fusion_on_frame(
    crop: np.ndarray,
    initial: np.ndarray,
    fused: np.ndarray,
    responses: np.ndarray,
    joint_name: str = "",
    view_names: list[str] | None = None,
    source_view: int = 0,
    title: str = "",
):
    """Fig. 4 on a real frame: the person crop with the network heatmap over it, the
    network heatmap, the per-view lines and the fused heatmap (no ground truth exists).

    Args:
        crop: ``(s h, s w, 3)`` RGB uint8, the image region of the heatmap at ``s`` times
            its resolution (heatmap pixel ``p`` at crop pixel ``s p + (s - 1) / 2``).
        initial, fused: ``(h, w)`` heatmaps of the joint in the source view.
        responses: ``(V, h, w)`` :func:`per_view_responses`.
    Returns:
        The matplotlib figure.
    """
    V = len(responses)
    view_names = view_names or [f"view {v}" for v in range(V)]
    fig, axes = plt.subplots(1, 4, figsize=(15, 4.6), constrained_layout=True)
    H, W = initial.shape
    extent = (-0.5, W - 0.5, H - 0.5, -0.5)
    vmax = max(float(initial.max()), float(fused.max()), 1e-6)
    axes[0].imshow(crop, extent=extent)
    axes[0].imshow(initial, cmap="magma", vmin=0, vmax=vmax, alpha=0.55, extent=extent,
                   interpolation="bilinear")
    axes[0].set_title(f"real frame, {view_names[source_view]}: network heatmap of "
                      f"{joint_name}", fontsize=9)
    axes[1].imshow(initial, cmap="magma", vmin=0, vmax=vmax, extent=extent,
                   interpolation="nearest")
    axes[1].set_title("network heatmap (BlazePose, sigmoid)", fontsize=9)
    ax = axes[2]
    ax.imshow(crop.mean(-1), cmap="gray", extent=extent, alpha=0.35)
    _draw_view_responses(ax, responses, view_names, extent, fontsize=9)
    axes[3].imshow(fused, cmap="magma", vmin=0, vmax=vmax, extent=extent,
                   interpolation="nearest")
    axes[3].set_title("fused heatmap (cross-view ORN)", fontsize=9)
    for a, h in ((axes[0], initial), (axes[1], initial), (axes[3], fused)):
        a.plot(*_argmax_xy(h), marker="o", mfc="none", color="deepskyblue", ms=10, mew=1.5,
               ls="none")
    for a in axes:
        a.set_xlim(-0.5, W - 0.5)
        a.set_ylim(H - 0.5, -0.5)
        a.set_xticks([])
        a.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _draw_view_responses(ax, responses: np.ndarray, view_names: list[str], extent,
                         fontsize: int) -> None:
    """Overlay each view's ``(V, H, W)`` response on ``ax`` in its own colour, opacity by
    the response normalised to its max (views without response are left out)."""
    H, W = responses.shape[-2:]
    for v in range(len(responses)):
        r = responses[v]
        if r.max() <= 0:
            continue
        colour = matplotlib.colors.to_rgb(_COLOURS[v % len(_COLOURS)])
        rgba = np.zeros((H, W, 4))
        rgba[..., :3] = colour
        rgba[..., 3] = np.clip(r / r.max(), 0, 1) * 0.85
        ax.imshow(rgba, extent=extent, interpolation="nearest")
        ax.plot([], [], color=colour, lw=4, label=f"from {view_names[v]}")
    ax.set_title("max over depth of the linked joint, per view", fontsize=fontsize)
    ax.legend(loc="lower right", fontsize=fontsize - 2, framealpha=0.6)
