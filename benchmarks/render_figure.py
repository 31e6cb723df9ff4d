"""Figure: one real motion-capture frame rendered in the four Human3.6M S9 views.

Top row: the rendered crops (2000 mm root box, 256x256) with the projected skeleton,
left limbs blue, right limbs red, midline green; joints hidden by the body (per
:func:`imupose.synthetic.render.joint_visibility`) are hollow circles. Bottom row: depth maps.

    python benchmarks/render_figure.py [--clip PATH.bvh] [--frame F] [--out PNG]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from imupose.formats import load_motion  # noqa: E402
from imupose.geometry import cameras_to_arrays, crop_affine, root_box  # noqa: E402
from imupose.skeleton import TOTALCAPTURE16 as SK  # noqa: E402
from imupose.synthetic import (  # noqa: E402  # noqa: E402  # noqa: E402
    PlacementConfig,
    RenderConfig,
    capture_center,
    make_rig,
    place_motion,
    render_views,
)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CLIP = REPO / "src" / "imupose" / "assets" / "mocap" / "005_03.bvh"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clip", default=str(DEFAULT_CLIP))
    parser.add_argument("--frame", type=int, default=120)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--yaw-deg", type=float, default=30.0)
    parser.add_argument("--out", default=str(REPO / "docs" / "figures" / "render_views.png"))
    parser.add_argument("--quick", action="store_true",
                        help="64x64 crops into a temporary folder (CI): the figure is not kept")
    args = parser.parse_args()
    if args.quick:
        import tempfile

        args.size, args.out = 64, str(Path(tempfile.mkdtemp()) / "render_views.png")

    cameras = make_rig("h36m:S9")
    rig = cameras_to_arrays(cameras)
    motion = load_motion(args.clip)
    placed = place_motion(motion, capture_center(cameras), PlacementConfig(random_yaw=False),
                          None, yaw=np.deg2rad(args.yaw_deg))
    frame = min(args.frame, len(placed.joints) - 1)
    joints = placed.joints[frame]  # (J, 3) world mm
    size = (args.size, args.size)
    center, box = root_box(joints[SK.root], rig["K"], rig["R"], rig["t"])
    affine = crop_affine(center, box, size)  # (V, 2, 3)
    res = render_views(joints, rig["K"], rig["dist"], rig["R"], rig["t"], affine, size,
                       np.random.default_rng(0), RenderConfig())

    V = len(cameras)
    fig, axes = plt.subplots(2, V, figsize=(3.2 * V, 6.6))
    colour = {True: "tab:blue", False: "tab:red"}
    for v in range(V):
        ax = axes[0, v]
        ax.imshow(res.images[v])
        uv = res.joints_2d[v]
        for p, c in SK.limbs:
            side = SK.joint_names[c][:1]
            col = colour[side == "l"] if side in ("l", "r") and SK.joint_names[c][1:] in (
                "hip", "knee", "ankle", "shoulder", "elbow", "wrist") else "tab:green"
            ax.plot(uv[[p, c], 0], uv[[p, c], 1], "-", color=col, lw=2)
        vis = res.visibility[v]
        ax.scatter(uv[vis, 0], uv[vis, 1], s=18, c="yellow", edgecolors="k", zorder=3)
        ax.scatter(uv[~vis, 0], uv[~vis, 1], s=40, facecolors="none", edgecolors="white",
                   linewidths=1.5, zorder=3)
        ax.set_title(f"{cameras[v].name}: {int((~vis).sum())} joints hidden", fontsize=9)
        ax.set_xlim(-0.5, size[0] - 0.5)
        ax.set_ylim(size[1] - 0.5, -0.5)
        ax.axis("off")
        d = np.where(np.isfinite(res.depth[v]), res.depth[v], np.nan)
        axes[1, v].imshow(d, cmap="viridis")
        axes[1, v].set_title(f"depth {np.nanmin(d):.0f}-{np.nanmax(d):.0f} mm", fontsize=9)
        axes[1, v].axis("off")
    fig.suptitle(f"{Path(args.clip).name} frame {frame}, Human3.6M S9 rig, "
                 "capsule body (hollow = occluded)", fontsize=10)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    print(f"wrote {out}; hidden joints per view: {(~res.visibility).sum(1).tolist()}")


if __name__ == "__main__":
    main()
