"""SN/ORN x PSM/ORPSM under independent detector failure models, on several rigs.

The paper's ordering (SN + PSM > ORN + PSM ~ SN + ORPSM > ORN + ORPSM, Table 2) should
hold whatever the way a 2D detector fails. This benchmark draws the failures one model at
a time on real CMU motion (the synthetic split's TEST clips, or ``--split train`` for any
tuning) and prints the four-cell table per (failure model, rig), then the per-joint-type
rows of every case.

Scene per rig: :func:`imupose.synthetic.scene.build_synthetic_dataset` (realistic IMU
noise: 1.5 deg white noise, bias walk, heading drift, 1 % dropouts; ground-truth limb
lengths, the per-clip median of the true limbs, in the bundle). Its own simulated
heatmaps are replaced here: every joint in every view gets a clean detection (a sigma =
2 px Gaussian at the true joint with 0.7 px jitter, amplitude 0.8-1.0, 0.5-0.9 when
occluded), and then, with probability ``rate x type factor`` (x3 when occluded), the
failure of the model (``sn``: instead, the scene's own simulated heatmaps,
:mod:`imupose.synthetic.heatmap_sim` with the paper's SimpleBaseline statistics: the
setting of the issue):

- ``far``: a confident false peak (0.7-1.0) anywhere >= 16 px from the truth, the true
  peak weakened to 0.15-0.45 (a distractor, another person, background);
- ``near``: the peak moved 50-150 mm (at the crop's scale) in a random direction;
- ``swap``: the peak on the mirrored joint (left <-> right), a weak one at the truth;
- ``blur``: a wide (sigma 4-8 px), weak (0.2-0.5), 2 px-jittered blob;
- ``missing``: no peak at all (a whole view of a frame with probability ``rate``/2 too);
- ``occluder``: per view and frame, with probability ``rate x 4``, a 12-24 px box over a
  random joint; every joint inside loses its peak and gets a weak (0.3-0.6) one on the
  box's nearest edge (detectors answer at the occluder's boundary).

Rigs: ``h36m:S9``, ``h36m:S11`` (the real Human3.6M rigs), ``ring:4``, ``ring:6``,
``ring:8`` (4.5 m rings), ``far6`` (``ring:6`` with camera 0 moved back to 3x its
distance, 13.5 m: beyond the fusion's default 8 m depth range, its detections 3x as
jittered since it sees the person at a third of the resolution).

Each cell runs through :func:`imupose.pipelines.estimate.estimate`'s methods and fuser
(``psm``, ``orpsm``, the ``orn`` fuser; ``orpsm`` gets the detector maps as ``fused_from``
as ``estimate(..., fuse=True)`` passes them), the shipped ``PSMConfig``, no reliability
weights. ``-O chain_root_weight=1`` gives the ORPSM without the chain-root boost (the
paper's unary), with ``-O orientation_grid=false`` too the ORPSM of before issue 19;
``-O fused_unary=detector`` the ORPSM that reads the detector maps on the IMU limbs
(``docs/orpsm.md``).

    python benchmarks/failure_models.py [--quick] [--split test|train]
        [--rigs h36m:S9,ring:4,...] [--models far,near,...] [--frames 10] [--step 12]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch
from tqdm import tqdm

from imupose.geometry import crop_affine, project_points, root_box, scale_affine
from imupose.heatmaps import gaussian_heatmaps
from imupose.pipelines import FUSERS, METHODS, bundle_reliability
from imupose.synthetic import (
    TEST_CLIPS,
    TRAIN_CLIPS,
    HeatmapSimConfig,
    SceneConfig,
    build_synthetic_dataset,
    simulate_heatmaps,
)
from imupose.tables import JOINT_TYPE_COLUMNS, joint_group_table, joint_group_values

MODELS = ("sn", "far", "near", "swap", "blur", "missing", "occluder")
RIGS = ("h36m:S9", "h36m:S11", "ring:4", "ring:6", "ring:8", "far6")
CELLS = ("SN + PSM", "SN + ORPSM", "ORN + PSM", "ORN + ORPSM")
# Failure odds per joint type (wrists fail most, the torso least), times --rate.
TYPE_FACTOR = {"wrist": 1.5, "elbow": 1.2, "ankle": 1.0, "knee": 0.8, "shoulder": 0.8,
               "hip": 0.6}
OTHER_FACTOR = 0.5
FAR_FACTOR = 3.0  # camera 0 of far6: distance multiplier


# ------------------------------------------------------------------ scenes


def _far_camera(bundle, factor: float):
    """``bundle`` with camera 0 moved back along its line of sight to the scene centre by
    ``factor``; projections, crops recomputed (visibility kept: same viewing direction)."""
    R, t = bundle.R.copy(), bundle.t.copy()
    C = -R[0].T @ t[0]
    target = np.nanmean(bundle.joints_3d[:, bundle.skeleton.root], axis=0)
    t[0] = -R[0] @ (target + factor * (C - target))
    tt = torch.from_numpy
    joints_2d = project_points(tt(bundle.joints_3d[:, None]), tt(bundle.K), tt(bundle.dist),
                               tt(R), tt(t)).numpy()
    root = bundle.joints_3d[:, None, bundle.skeleton.root]
    centre, box = root_box(tt(root), tt(bundle.K), tt(R), tt(t), 2000.0)
    crop = crop_affine(centre, box, (256, 256))
    hfi = scale_affine(crop, (256, 256), bundle.heatmap_size).numpy()
    return dataclasses.replace(bundle, R=R, t=t, joints_2d=joints_2d, heatmap_from_image=hfi)


def build_rig(rig: str, clips, frames: int, step: int, seed: int):
    """(dataset, bundles per clip, jitter factor per view ``(V,)``)."""
    spec = "ring:6" if rig == "far6" else rig
    config = SceneConfig(clips=tuple(clips), rig=spec, step=step, max_frames=frames,
                         seed=seed, heatmaps=HeatmapSimConfig(failure_scale=0.0))
    data = build_synthetic_dataset(config, progress=False)
    bundles = []
    for clip in data.clips:
        b = data.clip_bundle(clip)
        if rig == "far6":
            b = _far_camera(b, FAR_FACTOR)
        sk = b.skeleton
        parent = np.clip(np.asarray(sk.parents), 0, None)
        true_len = np.linalg.norm(b.joints_3d - b.joints_3d[:, parent], axis=-1)
        lengths = np.nanmedian(true_len, axis=0)[[j for j in range(sk.num_joints)
                                                  if j != sk.root]]
        bundles.append(dataclasses.replace(b, limb_lengths_mm=lengths))
    jitter = np.ones(bundles[0].num_views)
    if rig == "far6":
        jitter[0] = FAR_FACTOR
    return data, bundles, jitter


# ------------------------------------------------------------------ failures


def _hm_points(b) -> np.ndarray:
    """``(N, V, J, 2)`` true joints in heatmap pixels."""
    A = b.heatmap_from_image
    return np.einsum("nvab,nvjb->nvja", A[..., :2], b.joints_2d) + A[:, :, None, :, 2]


def _px_per_mm(b) -> np.ndarray:
    """``(N, V, J)`` heatmap pixels per mm at each joint's depth (as the scene builder)."""
    z = np.einsum("vab,njb->nvja", b.R, b.joints_3d)[..., 2] + b.t[None, :, None, 2]
    focal = 0.5 * (b.K[:, 0, 0] + b.K[:, 1, 1])
    A = b.heatmap_from_image
    scale = np.hypot(A[..., 0, 0], A[..., 1, 0])  # (N, V)
    out = scale[..., None] * focal[None, :, None] / np.where(z > 0, z, np.nan)
    return np.where(np.isfinite(out), out, scale[..., None] * 1e-3)


def simulate_failures(b, model: str, rate: float, jitter_view: np.ndarray,
                      rng: np.random.Generator) -> np.ndarray:
    """``(N, V, J, H, W)`` float32 heatmaps of ``b`` under one failure ``model``."""
    sk = b.skeleton
    W, H = b.heatmap_size
    truth = _hm_points(b)  # (N, V, J, 2)
    N, V, J, _ = truth.shape
    vis = b.visibility
    if model == "sn":
        return simulate_heatmaps(truth, vis, _px_per_mm(b), skeleton=sk, size=(W, H),
                                 rng=rng)
    factor = np.array([TYPE_FACTOR.get(sk.joint_type(j), OTHER_FACTOR) for j in range(J)])
    p = np.clip(rate * factor[None, None] * np.where(vis, 1.0, 3.0), 0, 0.9)  # (N, V, J)
    fail = rng.random((N, V, J)) < p
    px_per_mm = W / 2000.0
    peak = truth + rng.normal(0, 0.7, truth.shape) * jitter_view[None, :, None, None]
    amp = np.where(vis, rng.uniform(0.8, 1.0, p.shape), rng.uniform(0.5, 0.9, p.shape))
    sigma = np.full(p.shape, 2.0)
    weak_at = np.full(truth.shape, np.nan)  # a second, weak peak (NaN: none)
    weak_amp = np.zeros(p.shape)
    if model == "far":
        false = rng.uniform(0, 1, truth.shape) * np.array([W - 1, H - 1])
        for _ in range(20):  # redraw the ones closer than 16 px to the truth
            near = np.linalg.norm(false - truth, axis=-1) < 16
            cand = rng.uniform(0, 1, truth.shape) * np.array([W - 1, H - 1])
            false = np.where(near[..., None], cand, false)
        weak_at = np.where(fail[..., None], peak, np.nan)
        weak_amp = np.where(fail, rng.uniform(0.15, 0.45, p.shape), 0.0)
        peak = np.where(fail[..., None], false, peak)
        amp = np.where(fail, rng.uniform(0.7, 1.0, p.shape), amp)
    elif model == "near":
        ang = rng.uniform(0, 2 * np.pi, p.shape)
        length = rng.uniform(50, 150, p.shape) * px_per_mm
        shift = np.stack((np.cos(ang), np.sin(ang)), -1) * length[..., None]
        peak = np.where(fail[..., None], peak + shift, peak)
    elif model == "swap":
        mirror = sk.mirror()
        swappable = fail & (mirror != np.arange(J))[None, None]
        weak_at = np.where(swappable[..., None], peak, np.nan)
        weak_amp = np.where(swappable, rng.uniform(0.15, 0.45, p.shape), 0.0)
        peak = np.where(swappable[..., None], peak[:, :, mirror], peak)
        amp = np.where(swappable, rng.uniform(0.7, 1.0, p.shape), amp)
    elif model == "blur":
        sigma = np.where(fail, rng.uniform(4, 8, p.shape), sigma)
        amp = np.where(fail, rng.uniform(0.2, 0.5, p.shape), amp)
        peak = np.where(fail[..., None], peak + rng.normal(0, 2, truth.shape), peak)
    elif model == "missing":
        view_gone = rng.random((N, V, 1)) < rate / 2
        amp = np.where(fail | view_gone, 0.0, amp)
    elif model == "occluder":
        has = rng.random((N, V)) < min(4 * rate, 0.9)
        who = rng.integers(0, J, (N, V))
        centre = np.take_along_axis(truth, who[:, :, None, None], axis=2)[:, :, 0]  # (N,V,2)
        centre = centre + rng.uniform(-4, 4, centre.shape)
        half = rng.uniform(6, 12, (N, V, 2))
        lo, hi = centre - half, centre + half
        inside = has[..., None] & np.all((truth >= lo[:, :, None]) & (truth <= hi[:, :, None]),
                                         -1)  # (N, V, J)
        # the nearest edge of the box, along the axis of least travel
        to_lo, to_hi = truth - lo[:, :, None], hi[:, :, None] - truth  # (N, V, J, 2)
        d = np.minimum(to_lo, to_hi)
        axis = d.argmin(-1)  # (N, V, J)
        edge = truth.copy()
        for a in (0, 1):
            pick = axis == a
            go_lo = to_lo[..., a] < to_hi[..., a]
            val = np.where(go_lo, lo[:, :, None, a], hi[:, :, None, a])
            edge[..., a] = np.where(pick, val, truth[..., a])
        peak = np.where(inside[..., None], edge, peak)
        amp = np.where(inside, rng.uniform(0.3, 0.6, p.shape), amp)
    elif model != "none":
        raise ValueError(f"unknown failure model {model!r}; expected one of {MODELS}")
    peak = np.where(np.isfinite(truth), peak, np.nan)
    out = np.zeros((N, V, J, H, W), dtype=np.float32)
    for s in np.unique(sigma):  # render per distinct sigma (2 px for most)
        sel = sigma == s
        g = gaussian_heatmaps(torch.from_numpy(np.where(sel[..., None], peak, np.nan)),
                              (W, H), float(s)).numpy()
        out = np.maximum(out, g * (amp * sel)[..., None, None])
    if np.isfinite(weak_at).any():
        g = gaussian_heatmaps(torch.from_numpy(weak_at), (W, H), 2.0).numpy()
        out = np.maximum(out, g * weak_amp[..., None, None])
    return out.astype(np.float32)


# ------------------------------------------------------------------ cells


def run_cells(b, psm_options: dict, fuse_options: dict,
              reliability: bool = False) -> dict[str, np.ndarray]:
    """``{cell: (N, J, 3)}`` poses of the four cells on one clip bundle; with
    ``reliability`` the IMU terms weighted as ``imupose estimate`` does by default."""
    weights = {}
    if reliability:
        weights["limb_weights"] = bundle_reliability(b, "psm")
    fused = FUSERS["orn"](b, **fuse_options, **weights)
    out = {}
    for name, hm, source in (("SN", b.heatmaps, None), ("ORN", fused, b.heatmaps)):
        out[f"{name} + PSM"] = METHODS["psm"](b, hm, **psm_options)["poses_3d"]
        # fused_from: what estimate(..., fuse=True) passes (the detector maps)
        out[f"{name} + ORPSM"] = METHODS["orpsm"](b, hm, fused_from=source, **weights,
                                                  **psm_options)["poses_3d"]
    return out


def case_errors(bundles, model, rate, jitter, seed, psm_options, fuse_options,
                reliability=False):
    """``{cell: (N, J)}`` joint errors (mm) over the clips of one (rig, model) case."""
    rng = np.random.default_rng(seed)
    errs = {c: [] for c in CELLS}
    for b in bundles:
        hb = dataclasses.replace(b, heatmaps=simulate_failures(b, model, rate, jitter, rng))
        poses = run_cells(hb, psm_options, fuse_options, reliability)
        for c in CELLS:
            errs[c].append(np.linalg.norm(poses[c] - b.joints_3d, axis=-1))
    return {c: np.concatenate(v) for c, v in errs.items()}


def summary_line(rig, model, errors) -> tuple[str, dict]:
    means = {c: float(np.nanmean(errors[c])) for c in CELLS}
    best = min(means.values())
    ok_order = means["ORN + ORPSM"] <= best + 0.2
    return (f"| {model} | {rig} | " + " | ".join(f"{means[c]:.1f}" for c in CELLS)
            + f" | {'yes' if ok_order else 'NO'} |"), {"means": means, "ok": ok_order}


def trade_check(errors, skeleton) -> tuple[str, bool]:
    """Worst joint type ratio ORPSM / PSM (SN and ORN), and whether all are <= 1.10."""
    worst, where = 0.0, ""
    for fuse in ("SN", "ORN"):
        a = joint_group_values(errors[f"{fuse} + PSM"], skeleton)[:6]
        b = joint_group_values(errors[f"{fuse} + ORPSM"], skeleton)[:6]
        for col, x, y in zip(JOINT_TYPE_COLUMNS[:6], a, b, strict=True):
            if y / x > worst:
                worst, where = y / x, f"{col} ({fuse}: {x:.1f} -> {y:.1f})"
    return f"{worst:.2f} {where}", worst <= 1.10


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true",
                        help="1 rig, 2 models, 1 clip x 3 frames: a check that it runs (CI)")
    parser.add_argument("--split", choices=("test", "train"), default="test",
                        help="test: held-out clips (the tables); train: for tuning")
    parser.add_argument("--rigs", default=",".join(RIGS))
    parser.add_argument("--models", default=",".join(MODELS))
    parser.add_argument("--clips", type=int, default=8, help="clips of the split")
    parser.add_argument("--frames", type=int, default=10, help="frames per clip")
    parser.add_argument("--step", type=int, default=12)
    parser.add_argument("--rate", type=float, default=0.12, help="base failure rate")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-bins", type=int, default=16)
    parser.add_argument("-O", dest="options", action="append", default=[],
                        help="extra PSM option key=value (float), e.g. -O orientation_weight=20")
    parser.add_argument("--reliability", action="store_true",
                        help="weight the IMU terms by sensor reliability (imupose estimate's "
                             "default)")
    parser.add_argument("--per-joint", action="store_true",
                        help="print the per-joint-type rows of every case")
    args = parser.parse_args()
    torch.set_num_threads(1)
    split = TEST_CLIPS if args.split == "test" else TRAIN_CLIPS
    clips = split[: args.clips]
    rigs, models = args.rigs.split(","), args.models.split(",")
    if args.quick:
        clips, rigs, models, args.frames = clips[:1], rigs[:1], models[:2], 3
    psm_options = {"num_bins": args.num_bins}
    for kv in args.options:
        k, _, v = kv.partition("=")
        psm_options[k] = {"true": True, "false": False}.get(v.lower(), v) if not _num(v) \
            else float(v)
    start = time.perf_counter()
    lines, tables, trades, all_ok = [], [], [], True
    cases = [(r, m) for r in rigs for m in models]
    built = {}
    for rig, model in tqdm(cases, desc="cases", unit="case"):
        if rig not in built:
            built[rig] = build_rig(rig, clips, args.frames, args.step, args.seed)
        _, bundles, jitter = built[rig]
        errors = case_errors(bundles, model, args.rate, jitter, args.seed + MODELS.index(model),
                             psm_options, {}, args.reliability)
        line, info = summary_line(rig, model, errors)
        trade, trade_ok = trade_check(errors, bundles[0].skeleton)
        all_ok &= info["ok"] and trade_ok
        lines.append(line + f" {trade} |")
        tqdm.write(lines[-1])
        if args.per_joint:
            tables.append(joint_group_table(f"{model} on {rig}: MPJPE (mm) by joint type",
                                            errors, bundles[0].skeleton).render())
        trades.append(trade_ok)
    n = sum(b.num_frames for b in built[rigs[0]][1])
    print(f"clips ({args.split}): {', '.join(clips)}; {n} frames per case (step "
          f"{args.step}); base failure rate {args.rate}; PSM options {psm_options}; "
          f"reliability {args.reliability}; "
          f"{time.perf_counter() - start:.0f} s")
    print("| failure | rig | " + " | ".join(CELLS) + " | ORN + ORPSM best (0.2 mm) "
          "| worst joint type ORPSM / PSM |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(lines))
    for t in tables:
        print()
        print(t)
    print(f"\nall goals met: {all_ok}")


def _num(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


if __name__ == "__main__":
    main()
