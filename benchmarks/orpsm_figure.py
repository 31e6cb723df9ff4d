"""Write docs/figures/orpsm_double_count.png: why ORN + ORPSM lost to SN + ORPSM.

A toy pose in the shipped Human3.6M S9 rig with clean Gaussian heatmaps (64x64). The left
elbow is detected at a wrong 3D place (``--shift`` mm beside the truth) in three of the
four views, with a weak peak at the truth: a consistent detector failure. ORN fuses with
the true IMU directions and lengths. The figure shows, for the left shoulder:

- top: its detector map and its ORN-fused map in every view (the fused map carries a
  copy of the *wrong* elbow, shifted by the upper arm along the IMU direction, and the
  line-shaped mass of every view's max-over-depth);
- bottom left: the PSM log-unary ``log(mean_v H + eps)`` of the shoulder along the 3D
  segment from its true position to the position the wrong elbow implies (wrong elbow
  minus the IMU upper arm), read from the detector maps and from the fused maps;
- bottom right: the ORPSM score (shoulder + elbow unaries + kappa cos) of the two
  configurations, *true* (both joints where they are) and *IMU-consistent wrong* (elbow
  on its wrong peak, shoulder moved along the IMU arm), with each unary.

It also runs ORPSM on the frame with the fused unary (the paper's) and with the
detector unary on the IMU limbs (``PSMConfig.fused_unary="detector"``) and prints the
left shoulder and elbow errors.

    python benchmarks/orpsm_figure.py [-o docs/figures/orpsm_double_count.png] [--shift 140]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from imupose import estimate
from imupose.geometry import apply_affine, project_points
from imupose.heatmaps import gaussian_heatmaps  # noqa: E402
from imupose.psm import PSMConfig, unary_log_potentials
from imupose.skeleton import TOTALCAPTURE16 as SK  # noqa: E402
from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses


def main() -> None:
    here = Path(__file__).resolve().parents[1]
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("-o", "--output", default=str(here / "docs/figures/orpsm_double_count.png"))
    p.add_argument("--shift", type=float, default=140.0, help="wrong elbow offset, mm")
    p.add_argument("--seed", type=int, default=4)
    args = p.parse_args()
    torch.set_num_threads(1)
    cams = h36m_cameras()
    b = clean_bundle(SK, toy_poses(SK, 1, seed=args.seed), cams, (64, 64), sigma=2.0)
    sh, el = SK.index("lshoulder"), SK.index("lelbow")
    X = b.joints_3d[0]
    arm = X[el] - X[sh]
    o, length = arm / np.linalg.norm(arm), np.linalg.norm(arm)
    side = np.cross(o, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    wrong_el = X[el] + args.shift * side  # a consistent wrong 3D elbow
    implied_sh = wrong_el - length * o  # where the IMU arm puts the shoulder

    def to_hm(P):
        uv = project_points(np.asarray(P)[None, None], b.K[None], b.dist[None], b.R[None],
                            b.t[None])  # (1, V, 1, 2)
        return apply_affine(uv, b.heatmap_from_image)[0, :, 0]  # (V, 2)

    heat = b.heatmaps.copy()
    wrong_px, true_px = to_hm(wrong_el), to_hm(X[el])
    for v in range(3):  # wrong in views 0-2, right in view 3
        g = gaussian_heatmaps(np.stack((wrong_px[v], true_px[v])), (64, 64), 2.0)
        heat[0, v, el] = np.maximum(0.95 * g[0], 0.3 * g[1])
    det = dataclasses.replace(b, heatmaps=heat.astype(np.float32))
    fused = estimate(det, "triangulate", fuse=True)["fused_heatmaps"]

    # 1D unary profile along true shoulder -> implied shoulder (and a bit beyond).
    s = np.linspace(-0.25, 1.25, 121)
    line = X[sh][None] + s[:, None] * (implied_sh - X[sh])[None]  # (P, 3)
    rig = [torch.from_numpy(a) for a in (b.K, b.dist, b.R, b.t)]
    A = torch.from_numpy(b.heatmap_from_image)

    def unary(hm, pts, joint):
        u = unary_log_potentials(torch.from_numpy(pts)[None], torch.from_numpy(hm), *rig, A)
        return u[0, joint].numpy()  # (P,)

    u_det, u_fus = unary(heat, line, sh), unary(fused, line, sh)
    kappa = PSMConfig().orientation_weight

    def score(hm, x_sh, x_el):
        pts = np.stack((x_sh, x_el))
        cos = np.dot(x_el - x_sh, o) / np.linalg.norm(x_el - x_sh)
        return float(unary(hm, pts, sh)[0] + unary(hm, pts, el)[1] + kappa * cos)

    configs = {"true pose": (X[sh], X[el]), "IMU-consistent wrong": (implied_sh, wrong_el)}
    scores = {name: {k: score(h, *xs) - kappa for k, h in (("detector", heat),
                                                            ("fused", fused))}
              for name, xs in configs.items()}

    # ORPSM on this frame, both unaries.
    cfg = PSMConfig(num_bins=16)
    errs = {}
    for mode in ("fused", "detector"):
        c = dataclasses.replace(cfg, fused_unary=mode)
        poses = estimate(det, "orpsm", fuse=True, config=c)["poses_3d"][0]
        errs[mode] = (np.linalg.norm(poses[sh] - X[sh]), np.linalg.norm(poses[el] - X[el]))
    sn = estimate(det, "orpsm", config=cfg)["poses_3d"][0]
    errs["SN"] = (np.linalg.norm(sn[sh] - X[sh]), np.linalg.norm(sn[el] - X[el]))

    V = b.num_views
    fig = plt.figure(figsize=(2.3 * V, 7.6))
    grid = fig.add_gridspec(3, V, height_ratios=(1, 1, 1.25))
    tp, ip = to_hm(X[sh]), to_hm(implied_sh)
    for v in range(V):
        for r, (name, hm) in enumerate((("detector", heat), ("ORN-fused", fused))):
            ax = fig.add_subplot(grid[r, v])
            ax.imshow(hm[0, v, sh], cmap="magma", vmin=0, vmax=1)
            ax.plot(*tp[v], "+", color="lime", ms=10, mew=2)
            ax.plot(*ip[v], "x", color="cyan", ms=8, mew=2)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name}, view {v}" + (" (elbow wrong)" if v < 3 else ""),
                         fontsize=8)
    ax = fig.add_subplot(grid[2, : V // 2])
    d = s * np.linalg.norm(implied_sh - X[sh])
    ax.plot(d, u_det, label="detector maps (SN)")
    ax.plot(d, u_fus, label="ORN-fused maps")
    ax.axvline(0, color="lime", lw=1)
    ax.axvline(d[np.argmin(abs(s - 1))], color="cyan", lw=1)
    ax.set_xlabel("mm from the true shoulder towards where the wrong elbow puts it")
    ax.set_ylabel("shoulder log-unary")
    ax.legend(fontsize=7)
    ax = fig.add_subplot(grid[2, V // 2:])
    ax.axis("off")
    lines = [f"ORPSM score - kappa (kappa = {kappa:g}), shoulder + elbow:"]
    for name, sc in scores.items():
        lines.append(f"  {name:>22}: SN {sc['detector']:6.2f}   ORN {sc['fused']:6.2f}")
    lines += ["", "ORPSM on this frame, error shoulder / elbow (mm):",
              f"  SN + ORPSM               {errs['SN'][0]:5.0f} / {errs['SN'][1]:4.0f}",
              f"  ORN + ORPSM (fused unary){errs['fused'][0]:5.0f} / {errs['fused'][1]:4.0f}",
              f"  ORN + ORPSM (det. unary){errs['detector'][0]:5.0f} / "
              f"{errs['detector'][1]:4.0f}"]
    ax.text(0, 0.95, "\n".join(lines), family="monospace", fontsize=7.5, va="top")
    fig.suptitle("Left shoulder: + truth, x where the wrong elbow and the IMU arm put it",
                 fontsize=9)
    fig.tight_layout()
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output}")
    print("\n".join(lines))
    print(f"shoulder log-unary at the implied place: detector {u_det[np.argmin(abs(s - 1))]:.2f}, "
          f"fused {u_fus[np.argmin(abs(s - 1))]:.2f}; at the truth: detector "
          f"{u_det[np.argmin(abs(s))]:.2f}, fused {u_fus[np.argmin(abs(s))]:.2f}")


if __name__ == "__main__":
    main()
