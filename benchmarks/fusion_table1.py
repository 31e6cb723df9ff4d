"""The paper's Table 1 on the synthetic test bundle: no fusion vs same-view vs cross-view ORN.

Builds the synthetic test set (test-split CMU clips on the real Human3.6M S9 rig, heatmaps
from the failure simulator at the paper's SimpleBaseline (SN) rates, realistic IMUs with
their noise and dropouts), fuses the heatmaps with ORN's layer (``imupose estimate
--fuse``, limb lengths from the training-statistics defaults, depth hypotheses over the
whole room) and prints PCKh@1/2, @1/6, @1/12 per joint type of the 2D detections (all
joints, as the paper's Table 1, and visible joints only) and triangulation MPJPE /
PA-MPJPE of each.

    python benchmarks/fusion_table1.py [--mocap-dir DIR] [--step 8] [--frames 12]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import torch

from imupose import estimate
from imupose.evaluation import MaskPolicy, evaluate
from imupose.synthetic import TEST_CLIPS, SceneConfig, build_synthetic_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mocap-dir", default=None,
                        help="folder of the CMU clips (default: $IMUPOSE_MOCAP_DIR, "
                        "else data/mocap/cmu)")
    parser.add_argument("--rig", default="h36m:S9")
    parser.add_argument("--step", type=int, default=8, help="keep every S-th frame (8)")
    parser.add_argument("--frames", type=int, default=12, help="frames per clip (12)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    parser.add_argument("--quick", action="store_true",
                        help="2 clips x 2 frames, a check that it runs (CI), not a measurement")
    args = parser.parse_args()
    if args.quick:
        args.frames = 2
    torch.set_num_threads(args.threads)

    start = time.perf_counter()
    clips = TEST_CLIPS[:2] if args.quick else TEST_CLIPS
    config = SceneConfig(clips=clips, mocap_dir=args.mocap_dir, rig=args.rig,
                         step=args.step, max_frames=args.frames, seed=args.seed)
    data = build_synthetic_dataset(config)
    bundle = replace(data.bundle, limb_lengths_mm=None)  # priors, not the test frames
    built = time.perf_counter() - start
    rows, timing = [], {}
    for label, fuse_mode in (("no fusion (SN)", None), ("ORN same-view", "same"),
                             ("ORN cross-view", "cross")):
        t0 = time.perf_counter()
        result = estimate(bundle, "triangulate", fuse=fuse_mode is not None,
                          fuse_options={"mode": fuse_mode} if fuse_mode else None,
                          progress=True)
        timing[label] = time.perf_counter() - t0
        rows.append(replace(result, method=label, fused_heatmaps=None))
    tables = evaluate(rows, bundle, policy=MaskPolicy("visible"))
    all_joints = evaluate(rows, bundle, policy=MaskPolicy("known"))[-1]
    all_joints.title = "PCKh (%) of the 2D detections, all joints (as the paper's Table 1)"
    tables[-1].title = "PCKh (%) of the 2D detections, visible joints only"
    dropped = float((~(bundle.limb_dirs == bundle.limb_dirs).all(-1)).mean())
    print(f"synthetic test bundle: clips {', '.join(data.clips)}; rig {args.rig}; "
          f"{bundle.num_frames} frames (step {args.step}, <= {args.frames} per clip), "
          f"{bundle.num_views} views, heatmaps {bundle.heatmap_size[0]}x"
          f"{bundle.heatmap_size[1]}; {bundle.visibility.mean():.1%} of joints visible; "
          f"{dropped:.1%} IMU readings missing; built in {built:.0f} s")
    print("time (fuse + triangulate): " + ", ".join(
        f"{k} {v:.0f} s ({v / bundle.num_frames:.2f} s/frame)" for k, v in timing.items()))
    print()
    print("\n\n".join(t.render() for t in [all_joints] + tables))


if __name__ == "__main__":
    main()
