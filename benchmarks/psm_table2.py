"""The paper's Table 2 on the synthetic test bundle: triangulation, PSM and ORPSM, each
without and with ORN fusion, MPJPE (mm) per joint type.

Scene: ``psm_scene.build_scene`` (test-split CMU clips, real H36M S9 rig, simulated
SimpleBaseline heatmaps, realistic IMUs). Every clip is one subject: limb lengths are the
median of its triangulated limbs (a vision-only first pass; no ground truth), the grid is
centred on the triangulated root. Fusion: the registered ``--fuse`` fuser of
:mod:`imupose.pipelines.estimate` if any, else :class:`imupose.fusion.OrientationFusion` called
directly with the same sequence limb lengths; the rows are skipped if neither exists.

    python benchmarks/psm_table2.py [--step 8] [--frames 30] [--weight 10]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch
from psm_scene import build_scene, heatmap_source

from imupose import estimate
from imupose.pipelines import FUSERS, estimate_psm
from imupose.psm import PSMConfig, estimate_limb_lengths, triangulate_heatmaps
from imupose.synthetic import TEST_CLIPS
from imupose.tables import joint_group_table


def fuse(bundle, lengths):
    """Fused heatmaps ``(N, V, J, H, W)`` or None when no fusion is available."""
    if FUSERS:
        return estimate(bundle, "triangulate", fuse=True)["fused_heatmaps"], "estimate fuser"
    try:
        from imupose.fusion import OrientationFusion
    except ImportError:
        return None, "none"
    sk = bundle.skeleton
    limbs = bundle.imu_limb_indices
    per_child = {c: lengths[i] for i, (_, c) in enumerate(sk.limbs)}
    imu_len = torch.tensor([per_child[c] for _, c in limbs], dtype=torch.float64)
    layer = OrientationFusion(imu_limbs=limbs)
    out = []
    with torch.no_grad():
        for s in range(0, bundle.num_frames, 16):
            e = min(s + 16, bundle.num_frames)
            out.append(layer(
                torch.from_numpy(bundle.heatmaps[s:e]), torch.from_numpy(bundle.K),
                torch.from_numpy(bundle.dist), torch.from_numpy(bundle.R),
                torch.from_numpy(bundle.t), torch.from_numpy(bundle.heatmap_from_image[s:e]),
                torch.from_numpy(bundle.limb_dirs[s:e]), imu_len,
            ).numpy())
    return np.concatenate(out).astype(np.float32), "OrientationFusion"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--step", type=int, default=8)
    parser.add_argument("--frames", type=int, default=30, help="frames per clip")
    parser.add_argument("--weight", type=float, default=PSMConfig().orientation_weight)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-fusion", action="store_true")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (1: fastest on a shared 2-core machine)")
    parser.add_argument("--quick", action="store_true",
                        help="2 clips x 2 frames, a check that it runs (CI), not a measurement")
    args = parser.parse_args()
    if args.quick:
        args.frames = 2
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    clips = TEST_CLIPS[:2] if args.quick else TEST_CLIPS
    data = build_scene(clips, step=args.step, frames=args.frames, seed=args.seed)
    full = data.bundle
    sk = full.skeleton
    cfg = PSMConfig(orientation_weight=args.weight)
    rows = {k: [] for k in ("Triangulation", "PSM", "ORPSM", "Triangulation + ORN",
                            "PSM + ORN", "ORPSM + ORN")}
    gts, fusion_name = [], "none"
    for clip in data.clips:
        b = data.clip_bundle(clip)
        gts.append(b.joints_3d)
        passes = [("", b.heatmaps)]
        tri = triangulate_heatmaps(b.heatmaps, b.rig, b.heatmap_from_image)
        lengths = estimate_limb_lengths(tri, sk)
        if not args.no_fusion:
            fused, fusion_name = fuse(b, lengths)
            if fused is not None:
                passes.append((" + ORN", fused))
        for suffix, hm in passes:
            hb = dataclasses.replace(b, heatmaps=hm)
            rows["Triangulation" + suffix].append(estimate(hb, "triangulate")["poses_3d"])
            rows["PSM" + suffix].append(estimate_psm(b, False, cfg, heatmaps=hm))
            rows["ORPSM" + suffix].append(estimate_psm(b, True, cfg, heatmaps=hm))
    gt = np.concatenate(gts)
    errors = {k: np.linalg.norm(np.concatenate(v) - gt, axis=-1) for k, v in rows.items() if v}
    table = joint_group_table("Table 2 (synthetic): 3D MPJPE by joint type", errors, sk)
    missing = {k: int(np.isnan(v).sum()) for k, v in errors.items() if np.isnan(v).any()}
    print(f"scene: clips {', '.join(data.clips)}; {full.num_frames} frames, {full.num_views} "
          f"views (H36M S9), heatmaps {full.heatmap_size}: {heatmap_source()}; IMU limb "
          f"directions with {np.isnan(full.limb_dirs).mean():.1%} missing; fusion: "
          f"{fusion_name}; PSM: {cfg.num_bins}^3 bins, eps {cfg.epsilon_mm} mm, kappa "
          f"{cfg.orientation_weight}, {cfg.local_bins}^3 local bins to < {cfg.min_bin_mm} mm; "
          f"{time.perf_counter() - start:.0f} s")
    if missing:
        print(f"NaN joint estimates (excluded from means): {missing}")
    print(table.render())


if __name__ == "__main__":
    main()
