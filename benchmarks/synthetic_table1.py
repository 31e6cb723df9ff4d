"""Table 1 rows on the simulated test bundle: triangulation of simulated heatmaps.

Builds the synthetic test set (the test-split clips of the shared CMU data on the real
Human3.6M S9 rig, heatmaps from the failure simulator with its default SimpleBaseline
statistics, realistic IMUs), triangulates the decoded heatmaps (``imupose estimate``'s
``triangulate`` method) and prints MPJPE / PA-MPJPE and PCKh@1/2, @1/6, @1/12 per joint
type as the paper's Table 1 rows (``imupose evaluate``).

    python benchmarks/synthetic_table1.py [--mocap-dir DIR] [--step 8] [--frames 30]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from imupose import estimate
from imupose.evaluation import MaskPolicy, evaluate
from imupose.synthetic import (
    SN_PCKH_HALF,
    SN_PCKH_SIXTH,
    TEST_CLIPS,
    SceneConfig,
    build_synthetic_dataset,
)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--mocap-dir", default=None,
                        help="folder of the CMU clips (default: $IMUPOSE_MOCAP_DIR, "
                        "else data/mocap/cmu)")
    parser.add_argument("--rig", default="h36m:S9")
    parser.add_argument("--step", type=int, default=8, help="keep every S-th frame (8)")
    parser.add_argument("--frames", type=int, default=30, help="frames per clip (30)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true",
                        help="2 frames per clip, a check that it runs (CI), not a measurement")
    args = parser.parse_args()
    if args.quick:
        args.frames = 2

    start = time.perf_counter()
    config = SceneConfig(clips=TEST_CLIPS, mocap_dir=args.mocap_dir, rig=args.rig,
                         step=args.step, max_frames=args.frames, seed=args.seed)
    data = build_synthetic_dataset(config)
    bundle = data.bundle
    built = time.perf_counter() - start
    result = estimate(bundle, "triangulate")
    est = replace(result, method="triangulate (simulated SimpleBaseline)")
    tables = evaluate([est], bundle, policy=MaskPolicy("visible"))
    # The paper's Total Capture PCKh counts every joint (no visibility labels there): the
    # same table with every joint of known ground truth.
    all_joints = evaluate([est], bundle, policy=MaskPolicy("known"))[-1]
    all_joints.title = "PCKh of the 2D detections, all joints (as the paper's Table 1)"
    tables[-1].title = "PCKh of the 2D detections, visible joints only"
    print(f"synthetic test bundle: clips {', '.join(data.clips)}; rig {args.rig}; "
          f"{bundle.num_frames} frames (step {args.step}, <= {args.frames} per clip), "
          f"{bundle.num_views} views, heatmaps {bundle.heatmap_size[0]}x"
          f"{bundle.heatmap_size[1]}; {bundle.visibility.mean():.1%} of joints visible; "
          f"built in {built:.0f} s\n")
    print("\n\n".join(t.render() for t in tables + [all_joints]))
    types = ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")
    print("\nheatmap_sim targets (paper Table 1, SimpleBaseline on Total Capture), %:")
    for name, table in (("@1/2", SN_PCKH_HALF), ("@1/6", SN_PCKH_SIXTH)):
        print(f"  {name:5s} " + "  ".join(f"{t} {100 * table[t]:.1f}" for t in types)
              + f"  others {100 * table['others']:.1f}")


if __name__ == "__main__":
    main()
