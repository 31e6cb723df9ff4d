"""ORN fusion speed: ours vs the released code's dense formulation vs the 2D backbone.

One frame of the paper's setting: 4 views (the Human3.6M rig, shipped), 16 joints,
64x64 heatmaps, 8 IMU limbs, K = 100 depths in 0.5-8 m. The dense formulation is
re-implemented as the released code computes it (``lib/models/orn.py``,
``CamFusionModule``): every pixel x depth x limb-direction point of every view is
projected into every view with ``bmm`` and read by a 3D ``grid_sample`` with nearest
sampling over (joint, y, x). The released code has no lens distortion, so the rig is used
without distortion here (ours handles distortion: its timing with the real lenses is
printed too). Each method runs in its own process, so that its peak RSS is its own.

"ours (torch ...)" is the layer's torch backend (chunked ``grid_sample``), "ours (numba
...)" its compiled CPU kernel (``pip install 'imupose[fast]'``). Every method is timed
after one warm-up call; for numba that call includes importing numba and, in the first
numba process (an empty on-disk cache), compiling the kernel, so its time is printed on
its own ("first call"); the later numba processes load the compiled kernel from that
cache, as a user's second run does.

    python benchmarks/fusion_speed.py [--threads 1] [--reps 5]
    python benchmarks/fusion_speed.py --quick   # 32x32, K = 16, 1 rep: runs, measures nothing
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from imupose.fusion import FusionConfig, OrientationFusion
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses

# The measured setting; --quick shrinks it (passed on to the per-method processes).
SIZE, DEPTHS, BACKBONE = 64, 100, ("resnet50", 256)
QUICK = 32, 16, ("resnet18", 128)


def scene(lens: bool, seed: int = 0):
    """Gaussian heatmaps of a toy pose in the H36M rig plus smooth clutter, (1, 4, 16, 64, 64).

    The clutter (blurred noise, peak ~0.1) keeps maxima unique, as in network heatmaps.
    """
    cams = h36m_cameras()
    if not lens:
        for c in cams:
            c.dist = np.zeros(5)
    joints = toy_poses(SK, 1, seed=seed)
    b = clean_bundle(SK, joints, cams, (SIZE, SIZE), sigma=2.0)
    rng = np.random.default_rng(seed)
    noise = torch.from_numpy(rng.random(b.heatmaps.shape).astype(np.float32)).flatten(0, 2)
    noise = F.avg_pool2d(noise[:, None], 5, 1, 2)[:, 0].reshape(b.heatmaps.shape).numpy()
    heat = b.heatmaps + 0.2 * noise
    limbs = SK.imu_limb_indices
    lengths = np.linalg.norm(joints[0, limbs[:, 1]] - joints[0, limbs[:, 0]], axis=-1)
    return heat, b, lengths


def dense_official(heat, K, R, t, A, limb_dirs, lengths, limbs, depths, lam=0.5):
    """The released code's dense cross-view fusion (no distortion, nearest, bmm + 3D read).

    ``heat`` ``(V, J, H, W)``; ``K``, ``R`` ``(V, 3, 3)``; ``t`` ``(V, 3)``; ``A``
    ``(V, 2, 3)``; ``limb_dirs`` ``(L, 3)``; ``lengths`` ``(L,)``; ``depths`` ``(D,)``.
    """
    V, J, H, W = heat.shape
    L = len(limbs)
    ys, xs = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    uv1 = torch.stack((xs.reshape(-1), ys.reshape(-1), torch.ones(H * W, dtype=torch.long)))
    uv1 = uv1.float()  # (3, HW)
    Ah = torch.cat((A, torch.tensor([[[0.0, 0.0, 1.0]]]).expand(V, 1, 3)), 1)  # (V, 3, 3)
    C = -(R.transpose(1, 2) @ t[..., None])  # (V, 3, 1) camera centres
    # heatmap pixel -> normalised image -> all depths -> world, (V, 3, D, HW, 2L)
    ray = torch.inverse(K) @ torch.inverse(Ah) @ uv1  # (V, 3, HW)
    cam = ray[:, :, None, :] * depths[None, None, :, None]  # (V, 3, D, HW)
    world = R.transpose(1, 2) @ cam.reshape(V, 3, -1) + C  # (V, 3, D*HW)
    world = world.view(V, 3, len(depths), H * W, 1).expand(-1, -1, -1, -1, 2 * L)
    bones = torch.stack((limb_dirs * lengths[:, None], -limb_dirs * lengths[:, None]), 1)
    bones = bones.reshape(2 * L, 3).T  # (3, 2L): +o l (parent -> child), -o l
    ref = world + bones[None, :, None, None, :]  # (V, 3, D, HW, 2L)
    dst = torch.stack((limbs[:, 1], limbs[:, 0]), 1).reshape(-1)  # joint read per unit
    src = torch.stack((limbs[:, 0], limbs[:, 1]), 1).reshape(-1)  # joint fused per unit
    norm = torch.tensor([(W - 1) / 2, (H - 1) / 2, (J - 1) / 2])
    summed = torch.zeros(V, J, H * W)
    for i in range(V):
        for v in range(V):
            X = R[v] @ ref[i].reshape(3, -1) + t[v][:, None]  # (3, D*HW*2L)
            uvh = Ah[v] @ K[v] @ (X / X[2:3])
            uvh = uvh.view(3, len(depths), H * W, 2 * L).permute(3, 1, 2, 0).contiguous()
            uvh[..., 2] = dst[:, None, None].float()  # joint slice of each unit
            grid = uvh / norm - 1.0  # (2L, D, HW, 3) as (x, y, joint)
            out = F.grid_sample(heat[v][None, None], grid[None], mode="nearest", align_corners=True)
            out = out[0, 0]  # (2L, D, HW)
            per_view = out.amax(1)  # (2L, HW)
            summed[i].index_add_(0, src, per_view)
    counts = torch.zeros(J).index_add_(0, src, torch.ones(2 * L))
    fused = heat.clone().view(V, J, -1)
    fed = counts > 0
    fused[:, fed] = lam * fused[:, fed] + (1 - lam) * summed[:, fed] / V / counts[fed, None]
    return fused.view(V, J, H, W)


def run_one(method: str, reps: int, out_path: str) -> dict:
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    lens = method.endswith("_lens")
    heat, b, lengths = scene(lens)
    hm = torch.from_numpy(heat)
    cfg = FusionConfig(sampling="nearest" if method.endswith("_nearest") else "bilinear",
                       source_stride=2 if method == "ours_stride2" else 1,
                       backend="numba" if method.startswith("numba") else "torch",
                       num_depths=DEPTHS)
    if method.startswith(("ours", "numba")):
        layer = OrientationFusion(cfg, SK)
        args = (b.K, b.dist, b.R, b.t, b.heatmap_from_image, b.limb_dirs, lengths)

        def call():
            return layer(hm, *args)
    elif method == "dense":
        depths = torch.exp(torch.linspace(np.log(500.0), np.log(8000.0), DEPTHS))
        f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
        dargs = (f32(b.K), f32(b.R), f32(b.t), f32(b.heatmap_from_image[0]),
                 f32(b.limb_dirs[0]), f32(lengths), torch.as_tensor(SK.imu_limb_indices))

        def call():
            return dense_official(hm[0], *dargs, depths)[None]
    else:  # the SimpleBaseline ResNet-50 forward pass on the same 4 views
        from imupose.models import PoseNet

        net = PoseNet(SK.num_joints, BACKBONE[0]).eval()
        images = torch.rand(4, 3, BACKBONE[1], BACKBONE[1])

        def call():
            return net(images)
    with torch.no_grad():
        t0 = time.perf_counter()
        out = call()  # warm-up (numba: import, and compile or load the cached kernel)
        first = time.perf_counter() - t0
        times, cpu = [], []
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            out = call()
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    if method != "backbone":
        np.save(out_path, out.numpy())
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"method": method, "median_s": float(np.median(times)), "min_s": float(min(times)),
            "cpu_median_s": float(np.median(cpu)), "first_call_s": first,
            "peak_rss_mb": rss1 / 1024, "rss_growth_mb": (rss1 - rss0) / 1024}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads for every method (default 1: the CPU is shared)")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--only", help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    p.add_argument("--quick", action="store_true", help="32x32 heatmaps, K = 16, ResNet-18 at "
                   "128x128, 1 rep, all in one process: a check that it runs (CI), not a "
                   "measurement")
    args = p.parse_args()
    if args.quick:
        global SIZE, DEPTHS, BACKBONE
        SIZE, DEPTHS, BACKBONE = QUICK
        args.reps = 1
    torch.set_num_threads(args.threads)
    if args.only:
        print(json.dumps(run_one(args.only, args.reps, args.out)))
        return 0
    results, tmp = {}, Path(tempfile.mkdtemp())
    # A fresh numba cache: the first numba process compiles, the later ones load it.
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba_cache"))
    for method, reps in (("ours", args.reps), ("ours_nearest", args.reps),
                         ("ours_stride2", args.reps), ("ours_lens", args.reps),
                         ("numba", args.reps), ("numba_nearest", args.reps),
                         ("numba_lens", args.reps), ("dense", max(2, args.reps // 2)),
                         ("backbone", max(2, args.reps // 2))):
        if args.quick:  # one process, numba's own cache: quick, RSS and compile time shared
            results[method] = run_one(method, reps, str(tmp / f"{method}.npy"))
            continue
        cmd = [sys.executable, __file__, "--only", method, "--reps", str(reps),
               "--threads", str(args.threads), "--out", str(tmp / f"{method}.npy")]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
        results[method] = json.loads(res.stdout.strip().splitlines()[-1])
    print(f"torch {torch.__version__}, {args.threads} thread(s); 1 frame = 4 views x 16 joints x "
          f"{SIZE}x{SIZE}, 8 IMU limbs, K = {DEPTHS}" + (" (--quick)" if args.quick else ""))
    print(f"{'method':<50}{'median s':>10}{'min s':>9}{'CPU med s':>11}{'peak RSS MB':>13}"
          f"{'first call s':>14}")
    names = {
        "ours": "ours (torch, bilinear, pinhole rig)",
        "ours_nearest": "ours (torch, nearest, pinhole rig)",
        "ours_lens": "ours (torch, bilinear, real H36M lenses)",
        "ours_stride2": "ours (torch, bilinear, source_stride=2: approx.)",
        "numba": "ours (numba, bilinear, pinhole rig)",
        "numba_nearest": "ours (numba, nearest, pinhole rig)",
        "numba_lens": "ours (numba, bilinear, real H36M lenses)",
        "dense": "dense, released-code formulation (nearest)",
        "backbone": f"SimpleBaseline {BACKBONE[0]}, 4 x {BACKBONE[1]}x{BACKBONE[1]}",
    }
    for m, r in results.items():
        print(f"{names[m]:<50}{r['median_s']:>10.3f}{r['min_s']:>9.3f}{r['cpu_median_s']:>11.3f}"
              f"{r['peak_rss_mb']:>13.0f}{r['first_call_s']:>14.3f}")
    first = results["numba"]
    print(f"numba JIT compile (first numba process, empty cache): first call "
          f"{first['first_call_s']:.2f} s, i.e. ~{first['first_call_s'] - first['median_s']:.2f} s "
          f"over a warm call; later processes load the cached kernel (first call "
          f"{results['numba_nearest']['first_call_s']:.2f} s for nearest)")
    dense_t = results["dense"]["median_s"]
    back_t = results["backbone"]["median_s"]
    dense = np.load(tmp / "dense.npy", allow_pickle=False)[0]  # (V, J, H, W)
    six = SK.group("six")
    W = dense.shape[-1]
    flat = lambda a: a[:, six].reshape(len(a), len(six), -1).argmax(-1)  # noqa: E731
    verdicts = []
    for m in ("ours", "ours_nearest", "ours_stride2", "numba", "numba_nearest"):
        ours = np.load(tmp / f"{m}.npy", allow_pickle=False)[0]
        fa, fd = flat(ours), flat(dense)
        agree = (fa == fd).mean()
        near = (np.maximum(np.abs(fa % W - fd % W), np.abs(fa // W - fd // W)) <= 1).mean()
        err = np.abs(ours - dense).max()
        speedup = dense_t / results[m]["median_s"]
        share = results[m]["median_s"] / back_t
        cpu_share = results[m]["cpu_median_s"] / results["backbone"]["cpu_median_s"]
        print(f"{names[m]}: {speedup:.1f}x faster than dense, "
              f"{share:.3f} of the backbone's time (CPU time: {cpu_share:.3f}); argmax = "
              f"dense's in {100 * agree:.1f}% (within 1 px: {100 * near:.1f}%) of {fa.size} "
              f"(view, IMU joint) cases; max |fused - dense| {err:.2e}")
        cpu_speedup = results["dense"]["cpu_median_s"] / results[m]["cpu_median_s"]
        verdicts.append((names[m], speedup, share, cpu_speedup, cpu_share, agree,
                         results[m]["peak_rss_mb"]))
    exact = np.load(tmp / "ours.npy", allow_pickle=False)[0]
    approx = np.load(tmp / "ours_stride2.npy", allow_pickle=False)[0]
    print(f"source_stride=2 vs exact: argmax equal in "
          f"{100 * (flat(approx) == flat(exact)).mean():.1f}%, max |diff| "
          f"{np.abs(approx - exact).max():.2e}")
    for m, ref in (("numba", "ours"), ("numba_nearest", "ours_nearest"),
                   ("numba_lens", "ours_lens")):
        a = np.load(tmp / f"{m}.npy", allow_pickle=False)[0]
        r = np.load(tmp / f"{ref}.npy", allow_pickle=False)[0]
        print(f"{names[m]} vs torch backend: max |diff| {np.abs(a - r).max():.2e}, argmax "
              f"equal in {100 * (flat(a) == flat(r)).mean():.1f}%; "
              f"{results[ref]['median_s'] / results[m]['median_s']:.2f}x faster")
    # Wall time counts the time a process waits for a core on a shared machine; CPU time
    # (single-threaded processes) does not, so both verdicts are printed.
    print("issue 4 targets: >= 20x faster than dense, <= 0.25 of the backbone's time, "
          "argmax = dense's in >= 99%; judged on wall-clock / CPU-time medians of this run")
    mark = lambda ok: "met" if ok else "NOT met"  # noqa: E731
    for name, speedup, share, cpu_speedup, cpu_share, agree, rss in verdicts:
        print(f"  {name:<48} 20x: {mark(speedup >= 20)} / {mark(cpu_speedup >= 20)}; "
              f"quarter: {mark(share <= 0.25)} / {mark(cpu_share <= 0.25)}; "
              f"argmax: {mark(agree >= 0.99)}; peak RSS {rss:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
