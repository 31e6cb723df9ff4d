"""Write docs/figures/fusion_example.png, a figure like the paper's Fig. 4.

A toy pose in the shipped Human3.6M rig with clean Gaussian heatmaps (64x64); the left
wrist's heatmap in one view is replaced by a wrong peak elsewhere plus a weak true peak
(a typical SimpleBaseline failure). Cross-view ORN fusion with the true IMU direction and
the prior forearm length draws one line per view through the true wrist and moves the
argmax back to it.

    python benchmarks/fusion_figure.py [-o docs/figures/fusion_example.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from imupose.fusion import FusionConfig, OrientationFusion, imu_limb_lengths
from imupose.geometry import apply_affine
from imupose.heatmaps import gaussian_heatmaps
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses
from imupose.viz import per_view_responses, plot_fusion_example


def main() -> None:
    here = Path(__file__).resolve().parents[1]
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("-o", "--output", default=str(here / "docs/figures/fusion_example.png"))
    p.add_argument("--view", type=int, default=1)
    p.add_argument("--joint", default="lwrist")
    args = p.parse_args()
    cams = h36m_cameras()
    b = clean_bundle(SK, toy_poses(SK, 1, seed=4), cams, (64, 64), sigma=2.0)
    truth = apply_affine(b.joints_2d, b.heatmap_from_image)[0]  # (V, J, 2) heatmap px
    j, v = SK.index(args.joint), args.view
    wrong = truth[v, j] + np.array([14.0, 9.0])
    g = gaussian_heatmaps(np.stack((wrong, truth[v, j])), (64, 64), 2.0)
    heat = torch.from_numpy(b.heatmaps.copy())
    heat[0, v, j] = torch.from_numpy((g[0] + 0.35 * g[1]).astype(np.float32))
    lengths = imu_limb_lengths(SK, SK.imu_limb_indices)  # training priors, not the truth
    layer = OrientationFusion(FusionConfig(), SK)
    geo = (b.K, b.dist, b.R, b.t, b.heatmap_from_image, b.limb_dirs, lengths)
    fused = layer(heat, *geo)[0, v, j].numpy()
    responses = per_view_responses(layer, heat, *geo, view=v, joint=j)
    fig = plot_fusion_example(heat[0, v, j].numpy(), fused, responses, truth[v, j],
                              joint_name=args.joint, source_view=v,
                              view_names=[c.name or f"view {i}" for i, c in enumerate(cams)])
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=110)

    def am(h):
        y, x = np.unravel_index(int(np.argmax(h)), h.shape)
        return np.array([x, y])

    print(f"wrote {args.output}: {args.joint} in view {v}; truth {np.round(truth[v, j], 1)}, "
          f"argmax before {am(heat[0, v, j].numpy())}, after {am(fused)}")


if __name__ == "__main__":
    main()
