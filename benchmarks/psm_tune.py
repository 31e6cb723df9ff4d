"""Choose ORPSM's orientation weight on the *training* clips (never on the test clips).

Builds the synthetic scene from ``TRAIN_CLIPS`` (``psm_scene``), runs ORPSM for a sweep
of ``kappa`` and both orientation modes, and prints the MPJPE of each (mm). The default
``PSMConfig.orientation_weight`` is the best of this sweep, rounded.

    python benchmarks/psm_tune.py [--frames 12] [--step 16]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from psm_scene import build_scene, heatmap_source

from imupose.pipelines import estimate_psm
from imupose.psm import PSMConfig
from imupose.synthetic import TRAIN_CLIPS


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--step", type=int, default=16)
    parser.add_argument("--weights", default="0,2,5,10,20,40")
    args = parser.parse_args()
    torch.set_num_threads(1)
    start = time.perf_counter()
    data = build_scene(clips=TRAIN_CLIPS, step=args.step, frames=args.frames, seed=1)
    clips = [data.clip_bundle(c) for c in data.clips]
    gt = np.concatenate([b.joints_3d for b in clips])
    print(f"train scene: {len(clips)} clips, {len(gt)} frames, {heatmap_source()}")
    print(f"{'mode':<8} {'kappa':>6} {'MPJPE mm':>9}")
    for mode in ("cosine", "paper"):
        for w in (float(x) for x in args.weights.split(",")):
            if w == 0 and mode == "paper":
                continue
            cfg = PSMConfig(orientation_weight=w, orientation_mode=mode)
            est = np.concatenate([estimate_psm(b, w > 0, cfg) for b in clips])
            err = np.linalg.norm(est - gt, axis=-1).mean()
            print(f"{mode:<8} {w:>6.1f} {err:>9.2f}", flush=True)
    print(f"{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
