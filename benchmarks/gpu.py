"""GPU figures in one run: ORN fusion and batched ORPSM at batch 1 and 64, training speed.

Prepared for a CUDA machine (issue 18, item 4): one command, a table on stdout and the
figures as JSON. Measures, on ``--device`` (default ``cuda``):

- ORN fusion (:class:`imupose.OrientationFusion`, torch backend: the one that runs on
  CUDA), the paper's setting: 4 views (the Human3.6M S9 rig, with its lens distortion),
  16 joints, 64x64 heatmaps, 8 IMU limbs, K = 100 depths; frames/s at batch 1 and 64;
- batched ORPSM (:func:`imupose.psm.psm_poses`, 16^3 bins + recursion, the default
  :class:`imupose.PSMConfig` with ``batch_size`` = the batch); frames/s at batch 1 and
  64 (the issue's goal: >= 1000 frames/s at batch 64), and its MPJPE against the truth
  as a check that the device computed the same poses;
- training throughput (images/s, forward + backward + Adam) of SN and ORN with the
  shipped ``configs/orn_small.yaml`` sizes on random images, as ``benchmarks/
  train_speed.py`` does on the CPU.

The scene: noise-free Gaussian heatmaps of a walking toy pose (``imupose.synthetic``)
plus smooth clutter, so that maxima are unique as in network heatmaps. Every timing is
taken after one warm-up call and a ``torch.cuda.synchronize()``.

    python benchmarks/gpu.py [--device cuda] [--json gpu.json] [--reps 3]
    python benchmarks/gpu.py --device cpu --quick   # the script's logic on the CPU, small
                                                    # sizes: runs, measures nothing

Without a CUDA device, ``--device cuda`` prints ``no CUDA device: ...`` and exits with
status 0 (nothing measured, no JSON written), so a CPU-only CI run of the script passes.
The full run takes ~2-4 minutes on one H100-class GPU (the fusion at batch 64 dominates).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from imupose import PSMConfig
from imupose.fusion import FusionConfig, OrientationFusion
from imupose.imu import LimbDirections
from imupose.psm import estimate_limb_lengths, psm_poses
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses
from imupose.threads import configure

REPO = Path(__file__).resolve().parents[1]
NO_CUDA_EXIT = 0  # documented above: no device is not a failure of the script


def scene(frames: int, size: int, seed: int = 0):
    """A ``frames``-frame bundle of the toy walk in the S9 rig, heatmaps with clutter."""
    joints = toy_poses(SK, frames, seed=seed)
    b = clean_bundle(SK, joints, h36m_cameras("S9"), (size, size), sigma=2.0)
    rng = np.random.default_rng(seed)
    noise = torch.from_numpy(rng.random(b.heatmaps.shape).astype(np.float32)).flatten(0, 2)
    noise = F.avg_pool2d(noise[:, None], 5, 1, 2)[:, 0].reshape(b.heatmaps.shape).numpy()
    heat = (b.heatmaps + 0.2 * noise).astype(np.float32)  # (N, V, J, H, W)
    return b, heat, joints


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn, device: torch.device, reps: int) -> float:
    """Median seconds of ``fn()`` over ``reps`` calls, after one warm-up call."""
    fn()
    _sync(device)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def fusion_rate(b, heat, batch: int, depths: int, device: torch.device, reps: int) -> dict:
    """ORN fusion frames/s on ``batch`` frames at once (all tensors on ``device``)."""
    layer = OrientationFusion(FusionConfig(num_depths=depths, backend="torch"), SK).to(device)
    sel = slice(0, batch)
    lengths = np.nanmean(np.linalg.norm(
        b.joints_3d[:, SK.imu_limb_indices[:, 1]] - b.joints_3d[:, SK.imu_limb_indices[:, 0]],
        axis=-1), axis=0)  # (L,) mm
    dev = lambda a: torch.as_tensor(np.asarray(a), device=device)  # noqa: E731
    hm = dev(heat[sel])  # (B, V, J, H, W) float32
    args = (dev(b.K), dev(b.dist), dev(b.R), dev(b.t), dev(b.heatmap_from_image[sel]),
            dev(b.limb_dirs[sel]), dev(lengths))
    with torch.no_grad():
        out = layer(hm, *args)
        assert out.device.type == device.type and out.shape == hm.shape
        finite = bool(torch.isfinite(out).all())
        seconds = _timed(lambda: layer(hm, *args), device, reps)
    return {"stage": "ORN fusion", "batch": batch, "seconds": seconds,
            "frames_per_s": batch / seconds, "finite": finite}


def orpsm_rate(b, heat, joints, batch: int, frames: int, device: torch.device,
               reps: int) -> dict:
    """Batched ORPSM frames/s: ``frames`` frames solved ``batch`` at a time."""
    cfg = PSMConfig(use_orientation=True, batch_size=batch)
    lengths = estimate_limb_lengths(joints, SK)  # (J-1,) the truth's medians
    roots = joints[:, SK.root]  # (N, 3) grid centres

    def run(n=frames):
        imu = LimbDirections(b.limb_dirs[:n], b.imu_limb_indices)
        return psm_poses(heat[:n], b.rig, b.heatmap_from_image[:n], SK, lengths, imu, cfg,
                         roots=roots[:n], device=device)

    seconds = _timed(run, device, reps)
    err = float(np.nanmean(np.linalg.norm(run() - joints[:frames], axis=-1)))
    return {"stage": "ORPSM", "batch": batch, "seconds": seconds,
            "frames_per_s": frames / seconds, "mpjpe_mm": err}


def training_rate(device: torch.device, fusion: bool, quick: bool, reps: int) -> dict:
    """Images/s of a training step (forward + backward + Adam) with orn_small's sizes."""
    from imupose.geometry import cameras_to_arrays, crop_affine, root_box, scale_affine
    from imupose.models import Geometry, build_model, pose_loss
    from imupose.training import load_config

    cfg = load_config(REPO / "configs" / "orn_small.yaml")
    cfg.fusion.enabled = fusion
    B = 1 if quick else cfg.batch_size
    V, J, L = 4, SK.num_joints, len(SK.imu_limbs)
    model = build_model(cfg.model_config(), SK).to(device)
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    arr = cameras_to_arrays(h36m_cameras("S9"))
    c, s = root_box(np.array([0.0, 0.0, 950.0]), arr["K"], arr["R"], arr["t"])
    A = scale_affine(crop_affine(c, s, cfg.data.image_size), cfg.data.image_size,
                     cfg.data.heatmap_size)

    def rep(a):
        return torch.as_tensor(a, dtype=torch.float32).expand(B, *a.shape).contiguous()

    geo = Geometry(rep(arr["K"]), rep(arr["dist"]), rep(arr["R"]), rep(arr["t"]), rep(A),
                   F.normalize(torch.randn(B, L, 3), dim=-1),
                   torch.full((B, L), 400.0)).to(device)
    w, h = cfg.data.image_size
    hw, hh = cfg.data.heatmap_size
    images = torch.randint(0, 256, (B, V, 3, h, w), dtype=torch.uint8, device=device)
    target = torch.rand(B, V, J, hh, hw, device=device) ** 8
    weight = torch.ones(B, V, J, device=device)

    def step():
        hm, fused = model(images, geo)
        loss, _ = pose_loss(hm, fused if fusion else None, target, weight)
        opt.zero_grad()
        loss.backward()
        opt.step()

    seconds = _timed(step, device, reps)
    return {"stage": f"training {'ORN' if fusion else 'SN'}", "batch": B * V,
            "seconds": seconds, "images_per_s": B * V / seconds}


def table(rows: list[dict]) -> str:
    lines = [f"{'stage':<14} {'batch':>5} {'s/call':>9} {'rate':>16}  check"]
    for r in rows:
        if "frames_per_s" in r:
            rate = f"{r['frames_per_s']:9.1f} frames/s"
        else:
            rate = f"{r['images_per_s']:9.1f} images/s"
        check = (f"MPJPE {r['mpjpe_mm']:.1f} mm" if "mpjpe_mm" in r
                 else ("finite" if r.get("finite") else ("NOT finite" if "finite" in r
                                                        else "")))
        lines.append(f"{r['stage']:<14} {r['batch']:>5} {r['seconds']:9.4f} {rate:>16}  "
                     f"{check}")
    return "\n".join(lines)


def write_json(path: Path, data: dict) -> None:
    """Atomically: a temporary file in the same folder, then a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda", help="cuda, cuda:N or cpu (default cuda)")
    ap.add_argument("--json", default="gpu_benchmark.json", help="where to write the figures")
    ap.add_argument("--reps", type=int, default=3, help="timed calls per figure (median)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    ap.add_argument("--threads", type=int, default=None,
                    help="CPU threads (default: imupose's, the idle CPUs)")
    ap.add_argument("--quick", action="store_true",
                    help="small sizes (16x16 heatmaps, K = 4, batches 1 and 2, 1 rep): a check "
                    "that it runs, not a measurement")
    args = ap.parse_args(argv)
    configure(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(f"no CUDA device: torch {torch.__version__} sees none (torch.cuda.is_available() "
              "is False); nothing measured, no JSON written. Run this on a CUDA machine, or "
              "--device cpu --quick to check the script.")
        return NO_CUDA_EXIT
    size, depths = (16, 4) if args.quick else (64, 100)
    batches = [1, 2] if args.quick else args.batches
    reps = 1 if args.quick else args.reps
    frames = max(batches) * (1 if args.quick else 2)  # ORPSM: two batches of the largest
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"device {device} ({name}), torch {torch.__version__}, "
          f"{torch.get_num_threads()} CPU threads; heatmaps {size}x{size}, K = {depths}, "
          f"{reps} rep(s){'; --quick: measures nothing' if args.quick else ''}", flush=True)
    b, heat, joints = scene(frames, size)
    rows = []
    for batch in batches:
        rows.append(fusion_rate(b, heat, batch, depths, device, reps))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    for batch in batches:
        n = batch if batch == 1 else frames
        rows.append(orpsm_rate(b, heat, joints, batch, n, device, reps))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    for fusion in (False, True):
        rows.append(training_rate(device, fusion, args.quick, reps))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    goal = [r for r in rows if r["stage"] == "ORPSM" and r["batch"] == 64]
    if goal:
        fps = goal[0]["frames_per_s"]
        print(f"ORPSM at batch 64: {fps:.0f} frames/s, goal >= 1000: "
              f"{'met' if fps >= 1000 else 'NOT met'}")
    write_json(Path(args.json), {"device": str(device), "device_name": name,
                                 "torch": torch.__version__, "quick": args.quick,
                                 "heatmap_size": size, "num_depths": depths, "rows": rows})
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
