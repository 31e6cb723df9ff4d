"""``imupose estimate --fuse --method orpsm`` per stage: the command vs its kernels alone,
and the issue-18 before/after (the default install of the issue's time vs this tree's).

1. A ``--frames``-frame 4-view bundle from ``imupose synth`` (the four shipped test clips,
   64x64 heatmaps, the Human3.6M S9 rig with its lens distortion).
2. The command, as a user runs it: ``python -m imupose [--threads N] estimate BUNDLE
   --fuse --method orpsm -o OUT --no-progress`` in a subprocess; its summary gives the
   seconds of each stage, its wall time the rest (start-up: imports, parsing).
3. The kernels alone on the same data, in this process with the same thread count: NPZ
   read (``np.load``), the reliability pass (``triangulate_heatmaps`` + ``psm_poses``
   without orientation + ``reliability_from_poses``), ORN fusion (``OrientationFusion``
   on batches of 4 frames, as the fuser), ORPSM (``triangulate_heatmaps`` + ``psm_poses``
   with the weighted IMU term), decode (``decode_to_image``), NPZ write (``np.savez``).
   The kernels' poses are compared with the command's (the same work, or the table means
   nothing).
4. Before/after (``--before-frames``, 0 to skip): 'before' = the issue's default install,
   the code of ``--main-src SRC`` (another checkout's ``src``, e.g. the commit before
   issue 18; not given: skipped) with numba
   hidden (the torch fallback) and its default threads, on the first ``--before-frames``
   frames (the torch path is slow on shared cores); 'after' = this tree's default (no
   ``--threads``) on the same prefix and on the whole bundle, run back to back.

Prints one table of seconds per frame and ratios (command / kernel) per stage, then the
before/after table. Times are wall clock on whatever the machine is doing: compare the
rows of one run, not runs.

    python benchmarks/command_vs_kernel.py [--frames 200] [--before-frames 8] [--threads N]
    python benchmarks/command_vs_kernel.py --quick   # 4 frames, 16x16, K = 8: runs only
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from imupose import PSMConfig, load_bundle, load_estimate, save_bundle
from imupose.fusion import FusionConfig, OrientationFusion, imu_limb_lengths
from imupose.heatmaps import decode_to_image
from imupose.imu import LimbDirections, reliability_from_poses, segments_from_frame_ids
from imupose.psm import estimate_limb_lengths, fill_roots, psm_poses, triangulate_heatmaps
from imupose.threads import configure, default_threads

SRC = Path(__file__).resolve().parents[1] / "src"
STAGES = ("reading", "reliability", "fusion", "method", "decode", "writing")
# The torch fallback as a user without numba gets it: numba cannot be imported.
NO_NUMBA = ("import sys; sys.modules['numba'] = None\n"
            "from imupose.cli import main; sys.exit(main(sys.argv[1:]))")
WITH_NUMBA = "import sys\nfrom imupose.cli import main; sys.exit(main(sys.argv[1:]))"


def make_bundle(folder: Path, frames: int, quick: bool) -> Path:
    """``imupose synth`` over the four test clips, ``frames / 4`` frames each."""
    size = ["--heatmap-size", "16", "16"] if quick else []
    r = subprocess.run([sys.executable, "-m", "imupose", "synth", "--frames",
                        str(max(1, frames // 4)), "--out", str(folder), *size],
                       env=_env(SRC), capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"imupose synth failed: {r.stderr[-2000:]}")
    return folder / "bundle.npz"


def _env(src: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS",
                                                           "MKL_NUM_THREADS",
                                                           "NUMBA_NUM_THREADS")}
    env["PYTHONPATH"] = str(src)
    return env


def run_command(bundle: Path, out: Path, src: Path, numba: bool, threads: int | None,
                fuse_options: list[str]) -> dict:
    """The command in a subprocess: wall seconds, the stages of its summary, its line."""
    args = ([] if threads is None else ["--threads", str(threads)]) + [
        "estimate", str(bundle), "--fuse", "--method", "orpsm", "-o", str(out),
        "--no-progress"] + [a for o in fuse_options for a in ("--fuse-option", o)]
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", WITH_NUMBA if numba else NO_NUMBA, *args],
                       env=_env(src), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"imupose estimate ({src}) failed: {r.stderr[-2000:]}")
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith("times: ")), "")
    stages = {m.group(1): float(m.group(2))
              for m in re.finditer(r"(\w+) ([\d.e+-]+) s \(", line)}
    return {"wall": wall, "stages": stages, "summary": line}


def _clock(times: dict, name: str, fn):
    t0 = time.perf_counter()
    out = fn()
    times[name] = time.perf_counter() - t0
    return out


def run_kernels(path: Path, fusion: FusionConfig, scratch: Path) -> tuple[dict, np.ndarray]:
    """The command's stages as the bare array-level calls on the same bundle: seconds per
    stage and the ORPSM poses ``(N, J, 3)``."""
    b = load_bundle(path)  # the arrays below come from the timed np.load
    sk, limbs, rig = b.skeleton, b.imu_limb_indices, b.rig
    times: dict[str, float] = {}
    arrays = _clock(times, "reading", lambda: _read_npz(path))
    heat, A, dirs = arrays["heatmaps"], arrays["heatmap_from_image"], arrays["limb_dirs"]
    prior = arrays.get("limb_lengths_mm")
    cfg = PSMConfig()

    def psm(hm, imu):
        tri = triangulate_heatmaps(hm, rig, A, cfg.ransac_threshold_px)
        lengths = prior if prior is not None else estimate_limb_lengths(tri, sk)
        c = PSMConfig(**{**cfg.__dict__, "use_orientation": imu is not None})
        return psm_poses(hm, rig, A, sk, lengths, imu, c, roots=fill_roots(tri, sk.root))

    def reliability():
        vision = psm(heat, None)
        return reliability_from_poses(dirs, vision, limbs, None,
                                      segments_from_frame_ids(b.frame_ids, len(heat)))

    weights = _clock(times, "reliability", reliability)  # (N, L)

    def fuse():
        layer = OrientationFusion(fusion, limbs)
        lengths = imu_limb_lengths(sk, limbs, prior)
        cams = rig.to_tensors()
        out = np.empty_like(heat)
        for s in range(0, len(heat), 4):
            sl = slice(s, s + 4)
            with torch.no_grad():
                out[sl] = layer(torch.from_numpy(np.ascontiguousarray(heat[sl])), *cams,
                                A[sl], dirs[sl], lengths, limb_weights=weights[sl]).numpy()
        return out

    fused = _clock(times, "fusion", fuse)
    poses = _clock(times, "method", lambda: psm(fused, LimbDirections(dirs, limbs, weights)))
    joints_2d, conf = _clock(times, "decode", lambda: decode_to_image(fused, A))
    _clock(times, "writing", lambda: np.savez(scratch / "kernel_out.npz", poses_3d=poses,
                                              joints_2d=joints_2d, confidence_2d=conf,
                                              fused_heatmaps=fused, limb_weights=weights))
    return times, poses


def _read_npz(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def stage_table(cmd: dict, kernel: dict, frames: int) -> str:
    rows = [f"{'stage':<34} {'command s/frame':>15} {'kernel s/frame':>14} {'ratio':>6}"]
    for stage in STAGES:
        c, k = cmd["stages"].get(stage), kernel.get(stage)
        if c is None and k is None:
            continue
        ratio = f"{c / k:6.2f}" if c and k else "     -"
        rows.append(f"{stage:<34} {_per(c, frames):>15} {_per(k, frames):>14} {ratio}")
    startup = cmd["wall"] - sum(cmd["stages"].values())
    rows.append(f"{'process (start-up, imports, parse)':<34} {_per(startup, frames):>15} "
                f"{'-':>14} {'-':>6}")
    total_k = sum(kernel.values())
    rows.append(f"{'total':<34} {_per(cmd['wall'], frames):>15} {_per(total_k, frames):>14} "
                f"{cmd['wall'] / total_k:6.2f}")
    return "\n".join(rows)


def _per(seconds: float | None, frames: int) -> str:
    return "-" if seconds is None else f"{seconds / frames:.4f}"


def before_after(bundle: Path, prefix: int, main_src: Path, scratch: Path,
                 fuse_options: list[str]) -> None:
    """The issue's default install (main's code, no numba, its default threads) vs this
    tree's default, back to back; per-frame seconds."""
    full = load_bundle(bundle)
    n = min(prefix, full.num_frames)
    part = scratch / f"first{n}.npz"
    save_bundle(part, full.subset(np.arange(n)))
    runs = [(f"before: {main_src} without numba, default threads", part, n, main_src, False),
            ("after: this tree, default", part, n, SRC, True),
            ("after: this tree, default", bundle, full.num_frames, SRC, True)]
    print(f"\nbefore/after, `imupose estimate --fuse --method orpsm` (default threads), "
          f"per frame; 'before' on the first {n} frames")
    head = (f"{'run':<58} {'frames':>6} {'wall s/frame':>12} {'fusion':>8} {'method':>8} "
            f"{'reliab.':>8}")
    print(head, flush=True)
    for label, path, frames, src, numba in runs:
        r = run_command(path, scratch / "ba_out.npz", src, numba, None, fuse_options)
        st = r["stages"]
        print(f"{label:<58} {frames:>6} {r['wall'] / frames:12.4f} "
              + " ".join(f"{st[k] / frames:8.4f}" if k in st else f"{'-':>8}"
                         for k in ("fusion", "method", "reliability")), flush=True)
        print(f"    {r['summary'][:300]}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--before-frames", type=int, default=8,
                    help="frames of the before/after runs' prefix (0: skip them)")
    ap.add_argument("--main-src", default=None,
                    help="the 'before' code's src folder, e.g. a checkout of the commit "
                    "before issue 18 (not given or absent: the before/after is skipped)")
    ap.add_argument("--threads", type=int, default=None,
                    help="threads of the command and the kernels (default: imupose's)")
    ap.add_argument("--backend", choices=("auto", "torch"), default="auto",
                    help="fusion backend of the command and the kernel (auto: numba)")
    ap.add_argument("--quick", action="store_true",
                    help="4 frames of 16x16 heatmaps, K = 8: runs, measures nothing")
    args = ap.parse_args()
    threads = args.threads or default_threads()
    configure(threads)
    frames = 4 if args.quick else args.frames
    fusion = FusionConfig(backend=args.backend, num_depths=8 if args.quick else 100)
    fuse_options = [f"backend={args.backend}"] + (["num_depths=8"] if args.quick else [])
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp)
        bundle = make_bundle(scratch / "synth", frames, args.quick)
        n = load_bundle(bundle).num_frames
        print(f"bundle: {n} frames x 4 views, `imupose synth` (4 test clips); {threads} "
              f"threads (load {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs); fusion "
              f"backend {args.backend}, K = {fusion.num_depths}", flush=True)
        cmd = run_command(bundle, scratch / "cmd_out.npz", SRC, True, threads, fuse_options)
        print(f"command: {cmd['summary']}", flush=True)
        kernel, poses = run_kernels(bundle, fusion, scratch)
        theirs = load_estimate(scratch / "cmd_out.npz").poses_3d
        same = np.array_equal(poses, theirs, equal_nan=True)
        diff = float(np.nanmax(np.abs(poses - theirs))) if not same else 0.0
        print(f"\n`imupose estimate --fuse --method orpsm` vs its kernels alone, {n} frames, "
              f"{threads} threads (kernel poses {'identical to' if same else 'differ from'} "
              f"the command's{'' if same else f', max {diff:.3g} mm'})")
        print(stage_table(cmd, kernel, n), flush=True)
        main_src = Path(args.main_src or "")
        if args.main_src and args.before_frames > 0 and (main_src / "imupose").is_dir():
            before_after(bundle, 2 if args.quick else args.before_frames, main_src, scratch,
                         ["num_depths=8"] if args.quick else [])
        elif args.before_frames > 0:
            print(f"\nbefore/after skipped: no imupose under --main-src {main_src}")


if __name__ == "__main__":
    main()
