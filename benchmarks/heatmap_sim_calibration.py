"""Calibration of the heatmap failure simulator: target vs achieved PCKh per joint type.

Real CMU motion (the clips shipped in imupose/assets, or --mocap-dir) is placed in the
Human3.6M S9 rig; visibility comes from the capsule body (joint_visibility, plus the image
bounds); heatmaps are simulated at the true joints with the default config (the paper's
SimpleBaseline statistics) and decoded with imupose.heatmaps.decode_heatmaps. PCKh@t is
measured as in imupose.metrics: error <= t * 300 mm * f / Z_root (here in heatmap pixels,
i.e. that radius times the crop scale).

    python benchmarks/heatmap_sim_calibration.py [--frames 1000] [--step 1] [--rig h36m:S9]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from imupose.formats import load_motion
from imupose.geometry import (
    apply_affine,
    cameras_to_arrays,
    crop_affine,
    project_points,
    root_box,
    scale_affine,
    world_to_camera,
)
from imupose.heatmaps import decode_heatmaps
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic import (
    HeatmapSimConfig,
    PlacementConfig,
    capture_center,
    clip_files,
    joint_visibility,
    make_rig,
    occluded_fraction,
    place_motion,
    rates_from_targets,
    simulate_heatmaps,
)

ASSETS = Path(__file__).resolve().parents[1] / "src" / "imupose" / "assets" / "mocap"
TYPES = ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")


def build_scene(clips, rig_spec, frames, step, image_size, heatmap_size, rng):
    cameras = make_rig(rig_spec)
    rig = cameras_to_arrays(cameras)
    sizes = np.array([c.image_size for c in cameras], dtype=np.float64)  # (V, 2)
    joints = []
    for clip in clips:
        placed = place_motion(load_motion(clip), capture_center(cameras), PlacementConfig(),
                              rng)
        joints.append(placed.joints[::step][:frames])
    x = np.concatenate(joints)  # (N, J, 3)
    uv = project_points(x[:, None], rig["K"], rig["dist"], rig["R"], rig["t"])  # (N, V, J, 2)
    centre, box = root_box(x[:, None, SK.root], rig["K"], rig["R"], rig["t"])
    crop = crop_affine(centre, box, image_size)
    hm_from_image = scale_affine(crop, image_size, heatmap_size)  # (N, V, 2, 3)
    hm = apply_affine(uv, hm_from_image)  # (N, V, J, 2)
    vis = joint_visibility(x, rig["K"], rig["dist"], rig["R"], rig["t"])
    vis &= np.all((uv >= -0.5) & (uv <= sizes[None, :, None] - 0.5), -1)
    z = world_to_camera(x[:, None], rig["R"], rig["t"])[..., 2]  # (N, V, J)
    f = 0.5 * (rig["K"][:, 0, 0] + rig["K"][:, 1, 1])  # (V,)
    s = hm_from_image[..., 0, 0]  # (N, V) heatmap px per image px
    px_per_mm = s[..., None] * f[None, :, None] / z  # (N, V, J) at each joint's depth
    root_px_per_mm = px_per_mm[..., SK.root]  # (N, V)
    return hm, vis, px_per_mm, root_px_per_mm


def pckh_by_type(pred, gt, root_px_per_mm, t, head_mm=300.0):
    err = np.linalg.norm(pred - gt, axis=-1)  # (N, V, J)
    ok = err <= t * head_mm * root_px_per_mm[..., None]
    out = {}
    for jt in TYPES:
        out[jt] = float(ok[..., SK.group(jt)].mean())
    out["others"] = float(ok[..., SK.group("others")].mean())
    out["mean(six)"] = float(ok[..., SK.group("six")].mean())
    out["mean(all)"] = float(ok.mean())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mocap-dir", default=str(ASSETS))
    parser.add_argument("--rig", default="h36m:S9")
    parser.add_argument("--frames", type=int, default=1000, help="frames per clip")
    parser.add_argument("--step", type=int, default=1)
    parser.add_argument("--heatmap-size", type=int, nargs=2, default=(64, 64))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    clips = list(clip_files(args.mocap_dir).values())
    hm_size = tuple(args.heatmap_size)
    gt, vis, px_per_mm, root_scale = build_scene(clips, args.rig, args.frames, args.step,
                                                 (256, 256), hm_size, rng)
    config = HeatmapSimConfig()
    occ = occluded_fraction(vis, SK)
    rates = rates_from_targets(config, occ)
    # Blocks of frames keep memory small; the rates come from the whole set's occlusion,
    # as one simulate_heatmaps call on all frames would derive them.
    fixed = replace(config, rates=rates)
    N, V = gt.shape[:2]
    pred = np.empty_like(gt)
    for start in tqdm(range(0, N, 64), desc="simulate + decode"):
        sl = slice(start, start + 64)
        heatmaps = simulate_heatmaps(gt[sl], vis[sl], px_per_mm[sl], SK, hm_size, rng, fixed)
        pred[sl] = decode_heatmaps(heatmaps)[0]
    print(f"{len(clips)} clips, {N} frames x {V} views ({args.rig}), heatmaps "
          f"{hm_size[0]}x{hm_size[1]}, sigma {config.sigma_px} px; "
          f"{root_scale.mean() * 50:.2f} heatmap px = 50 mm at the root on average")
    print("occluded fraction: " + ", ".join(f"{k} {v:.3f}" for k, v in occ.items()))
    print("derived rates (wrong occ/vis, displaced occ/vis, jitter mm):")
    for k, r in rates.items():
        print(f"  {k:9s} {r.wrong_occluded:.3f}/{r.wrong_visible:.3f}  "
              f"{r.displaced_occluded:.3f}/{r.displaced_visible:.3f}  {r.jitter_mm:.1f}")
    cols = (*TYPES, "others", "mean(six)", "mean(all)")
    print(f"\n{'PCKh':10s}" + "".join(f"{c:>10s}" for c in cols))
    for name, t, target in (("@1/2", 1 / 2, config.pckh_half), ("@1/6", 1 / 6,
                                                                  config.pckh_sixth)):
        got = pckh_by_type(pred, gt, root_scale, t)
        six = float(np.mean([target[c] for c in TYPES]))
        n_six, n_all = len(SK.group("six")), SK.num_joints
        target = {**target, "mean(six)": six,
                  "mean(all)": (n_six * six + (n_all - n_six) * target["others"]) / n_all}
        row_t = [target.get(c) for c in cols]
        print(f"{'target ' + name:10s}" + "".join(
            f"{100 * v:10.1f}" if v is not None else f"{'-':>10s}" for v in row_t))
        print(f"{'sim ' + name:10s}" + "".join(f"{100 * got[c]:10.1f}" for c in cols))
    got = pckh_by_type(pred, gt, root_scale, 1 / 12)
    print(f"{'sim @1/12':10s}" + "".join(f"{100 * got[c]:10.1f}" for c in cols))


if __name__ == "__main__":
    main()
