"""Choose the demo's ORPSM orientation weight for the *shipped network* on the training clips.

``benchmarks/psm_tune.py`` fits ``PSMConfig.orientation_weight`` (kappa = 40) to simulated
heatmaps (:mod:`imupose.synthetic.heatmap_sim`). The demo's heatmaps come from the shipped small
network instead, whose elbows and wrists fail differently, so this script refits kappa for
it: the :data:`imupose.synthetic.splits.TRAIN_CLIPS` (never a test clip) rendered exactly as the
demo renders its clips (``SceneConfig(rig='h36m:S9', render_images=True)`` at the model's
input size), the shipped network (SN), the ORN fusion with the demo's settings, then PSM and
ORPSM for a sweep of kappa, both orientation modes and a smaller weight on the upper-arm
IMUs only. It prints MPJPE (mm) per joint group for SN and ORN heatmaps.

Measured (26 clips x 5 frames, seed 1): ORN + ORPSM 20.50 mm at kappa 40 and 20.46 at 20
(a tie), SN + ORPSM best at 40, the "paper" mode no better, dropping the upper-arm IMU term
worse (24.1 mm); so the demo keeps ``PSMConfig``'s kappa = 40. The network's training-clip
elbows are far better than its test-clip ones (SN + PSM elbow 53 vs 112 mm), which is why a
training-clip fit cannot see the test clips' shoulder loss (see the demo's Table 2).
It also runs ``PSMConfig.evidence_weight`` (``--evidence-weights``, ``docs/orpsm.md``
section 6; with ``--per-clip 3``, 78 frames: ORN + ORPSM 20.2 -> 19.7 mm at 2) and
``PSMConfig.chain_root_weight`` with and without ``chain_root_agree_mm`` (``--chain-roots``,
sections 7-9; 78 frames: 20.2 -> 19.4 at 3, 19.2 at 3 gated at 20 mm; ``--per-clip 5
--seed 2``, 130 other frames, gated at 20 mm: 21.8 (off) -> 21.0 at 3, 20.7 at 5, the
shipped default). The kappa and evidence sweeps run without the chain-root boost (the
paper's ORPSM, ``chain_root_weight=1``), as they were measured.

    python benchmarks/psm_tune_network.py [--per-clip 5] [--seed 1] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np
import torch

from imupose.metrics import joint_errors
from imupose.pipelines import (
    LIMB_LENGTHS_FILE,
    DemoConfig,
    asset_path,
    estimate_psm,
    fusion_options,
    network_heatmaps,
    shipped_model_path,
)
from imupose.psm import PSMConfig, load_limb_lengths
from imupose.synthetic import TRAIN_CLIPS, SceneConfig, build_synthetic_dataset
from imupose.tables import joint_group_table

HERE = os.path.dirname(os.path.abspath(__file__))
UPPER_ARMS = (("lshoulder", "lelbow"), ("rshoulder", "relbow"))


def training_bundle(per_clip: int, seed: int, mocap_dir: str | None, clips=TRAIN_CLIPS):
    """The training clips rendered as the demo renders its clips, with SN / ORN heatmaps.

    Returns:
        ``(bundle, {"SN": (N, V, J, h, w), "ORN": (N, V, J, h, w)})``; the bundle carries
        the SN heatmaps and the training limb-length prior, as in the demo.
    """
    from imupose.models import load_model
    from imupose.pipelines import orn_fuser

    model = load_model(shipped_model_path(), device="cpu")
    step = max(1, 84 // per_clip)  # the demo's spacing of frames within a clip
    scene = SceneConfig(clips=tuple(clips), mocap_dir=mocap_dir, rig="h36m:S9", step=step,
                        max_frames=per_clip, image_size=tuple(model.config.image_size),
                        heatmap_size=tuple(model.config.heatmap_size),
                        render_images=True, seed=seed)
    ds = build_synthetic_dataset(scene, progress=False)
    prior = load_limb_lengths(asset_path(LIMB_LENGTHS_FILE), ds.bundle.skeleton)
    sn = network_heatmaps(model, ds.images, progress=False)
    bundle = replace(ds.bundle, heatmaps=sn, limb_lengths_mm=prior)
    opts = fusion_options(model, DemoConfig())
    orn = orn_fuser(bundle, **{**opts, "mode": "cross"}, progress=False)
    return bundle, {"SN": sn, "ORN": orn}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--per-clip", type=int, default=5)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--mocap-dir", default=None,
                        help="folder of the CMU clips (default: $IMUPOSE_MOCAP_DIR, "
                        "else data/mocap/cmu)")
    parser.add_argument("--weights", default="5,10,20,40,80")
    parser.add_argument("--paper-weights", default="2,5,10")
    parser.add_argument("--evidence-weights", default="2",
                        help="PSMConfig.evidence_weight values to run (empty: none)")
    parser.add_argument("--chain-roots", default="1:0,3:0,3:20,5:20",
                        help="ORPSM PSMConfig.chain_root_weight:chain_root_agree_mm pairs "
                        "to run (empty: none)")
    parser.add_argument("--quick", action="store_true", help="3 training clips x 1 frame, one "
                        "weight of each kind: a check that it runs (CI), not a measurement")
    args = parser.parse_args()
    clips = TRAIN_CLIPS[:3] if args.quick else TRAIN_CLIPS
    if args.quick:
        args.per_clip, args.weights, args.paper_weights = 1, "40", "5"
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    bundle, heatmaps = training_bundle(args.per_clip, args.seed, args.mocap_dir, clips)
    print(f"train scene: {len(clips)} clips, {bundle.num_frames} frames, rendered "
          f"{bundle.num_views} views, shipped network ({time.perf_counter() - start:.0f} s)")
    sk = bundle.skeleton
    imu = [tuple(sk.joint_names[i] for i in limb) for limb in bundle.imu_limb_indices]
    upper = np.ones((bundle.num_frames, len(imu)))  # (N, L)
    upper[:, [imu.index(limb) for limb in UPPER_ARMS]] = 0.0

    # The kappa and evidence sweeps run the paper's ORPSM (no chain-root boost), as they
    # were measured; the chain-root runs below set it themselves.
    paper = PSMConfig(chain_root_weight=1.0)
    runs: list[tuple[str, bool, PSMConfig, np.ndarray | None]] = [
        ("PSM", False, paper, None)]
    for w in (float(x) for x in args.weights.split(",")):
        runs.append((f"ORPSM cosine k={w:g}", True, replace(paper, orientation_weight=w), None))
    for w in (float(x) for x in args.paper_weights.split(",")):
        runs.append((f"ORPSM paper k={w:g}", True,
                     replace(paper, orientation_weight=w, orientation_mode="paper"), None))
    runs.append(("ORPSM k=40, no upper-arm IMU", True, paper, upper))
    # The per-joint evidence weight (psm.evidence, docs/orpsm.md section 6), PSM and ORPSM.
    for g in (float(x) for x in args.evidence_weights.split(",") if x):
        runs.append((f"PSM evidence_weight={g:g}", False, replace(paper, evidence_weight=g),
                     None))
        runs.append((f"ORPSM k=40 evidence_weight={g:g}", True,
                     replace(paper, evidence_weight=g), None))
    # The IMU chains' torso ends, boosted everywhere (agree 0) or where their views agree
    # (docs/orpsm.md sections 7-8).
    for pair in (x for x in args.chain_roots.split(",") if x):
        w, agree = (float(v) for v in pair.split(":"))
        runs.append((f"ORPSM k=40 chain_root_weight={w:g} agree={agree:g}", True,
                     PSMConfig(chain_root_weight=w, chain_root_agree_mm=agree), None))
    for label, hm in heatmaps.items():
        errors = {}
        for name, orient, cfg, weights in runs:
            est = estimate_psm(bundle, orient, cfg, heatmaps=hm, limb_weights=weights)
            errors[name] = joint_errors(est, bundle.joints_3d)  # (N, J) mm
        print("\n" + joint_group_table(f"{label} heatmaps: MPJPE", errors, sk,
                                       decimals=2).render(), flush=True)
    print(f"\n{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
