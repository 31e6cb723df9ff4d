"""Peak memory of ``imupose estimate`` against the recording's length: before (the whole
bundle in memory) and after (frame chunks).

Writes synthetic bundles of ``--frames`` frames (default 100, 1,000 and 10,000; 4 views of
the Human3.6M S9 rig, 16 joints, ``--heatmap`` x ``--heatmap`` heatmaps: 147 KiB of
heatmaps per frame at 24 x 24, 1.4 GiB for 10,000 frames), streaming them to disk with
:class:`imupose.formats.FrameArraysWriter` (so the generator's memory is one block), then
runs ``imupose estimate`` on each as a subprocess, as a user would, and measures its peak
resident memory (``ru_maxrss`` of that child, from ``os.wait4``; this process makes the
bundles and compares the outputs in helper subprocesses and holds no arrays itself, since
a child's ``ru_maxrss`` starts at its parent's peak) and wall time:

* ``before``: the code at ``--before-src`` (default: this tree's ``src`` with
  ``--chunk-frames 0``, the in-memory path; ``--before-src /path/to/main/src`` runs another
  checkout's ``imupose``, which has no ``--chunk-frames``);
* ``after``: this tree, the default chunk (the frames whose heatmaps fill 256 MiB);
* ``after/F``: this tree with ``--chunk-frames F`` (``--small-chunk``, default 256), where
  the flat memory already shows at 1,000 frames.

The outputs of before and after are compared array for array (``np.array_equal``). Methods:
``--methods`` on every size (default ``triangulate``), ``--slow-methods`` (default ``psm``)
only up to ``--slow-max`` frames (default 1,000: PSM runs ~10-30 frames/s on a shared
core, so 10,000 frames would take many minutes per run; the frames/s column says what
they cost), ``--fuse-methods`` (default ``orpsm``) with ``--fuse`` up to ``--fuse-max``
frames (default 100: ORN fusion runs a few frames/s). The disk is checked before each
bundle (``shutil.disk_usage``) and every file is deleted at the end. ``--quick``: 20 and 60
frames of 16 x 16 heatmaps, triangulate, ``--small-chunk 16`` (a check that it runs, not a
measurement; what tests/test_readme_commands.py runs). ``--smooth``: every run of this tree
with ``--smooth`` (the temporal stage; ``before`` is then this tree's in-memory path, and
"same output" compares every key, ``poses_3d_raw`` and ``smooth_status`` included).

    python benchmarks/estimate_memory.py [--frames 100 1000 10000] [--methods triangulate]
        [--slow-methods psm] [--fuse-methods orpsm] [--before-src SRC] [--smooth] [--quick]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
BLOCK = 500  # frames generated at once


def write_bundle(path: Path, frames: int, size: int, seed: int = 0) -> int:
    """A noise-free synthetic bundle of ``frames`` frames, written block by block;
    returns its heatmap bytes."""
    from imupose.formats import FrameArraysWriter  # (in a subprocess: see _helper)
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses

    poses = toy_poses(TOTALCAPTURE16, frames, seed=seed)  # (N, J, 3): 384 B per frame
    cameras = h36m_cameras("S9")
    frame_keys = ("heatmaps", "heatmap_from_image", "limb_dirs", "joints_3d", "joints_2d",
                  "visibility", "frame_ids")
    with FrameArraysWriter(path, frames) as w:
        for s in range(0, frames, BLOCK):
            b = clean_bundle(TOTALCAPTURE16, poses[s:s + BLOCK], cameras, (size, size), 1.5)
            arrays = b.to_arrays()
            arrays["frame_ids"] = arrays["frame_ids"] + s
            w.append(**{k: arrays[k] for k in frame_keys})
            if s == 0:
                for k, v in arrays.items():
                    if k not in frame_keys:
                        w.add(k, v)
    return frames * 4 * 16 * size * size * 4


def measure(src: Path, bundle: Path, out: Path, method: str, extra: list[str]) -> dict:
    """``run`` with the child's own ``ru_maxrss`` (``os.wait4`` before Popen reaps it)."""
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": "1",
           "NUMBA_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "imupose", "estimate", str(bundle), "--method", method,
           "-o", str(out), "--no-progress", *extra]
    with tempfile.TemporaryFile("w+") as so, tempfile.TemporaryFile("w+") as se:
        tic = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=so, stderr=se)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - tic
        proc.returncode = os.waitstatus_to_exitcode(status)
        so.seek(0)
        se.seek(0)
        stdout, stderr = so.read(), se.read()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{stderr[-2000:]}")
    return {"rss": usage.ru_maxrss / 1024, "wall": wall, "stdout": stdout}


def same_arrays(a: Path, b: Path) -> bool:
    import numpy as np

    with np.load(a, allow_pickle=False) as fa, np.load(b, allow_pickle=False) as fb:
        if sorted(fa.files) != sorted(fb.files):
            return False
        for k in fa.files:
            x, y = fa[k], fb[k]
            if x.dtype != y.dtype or x.shape != y.shape or not np.array_equal(
                    x, y, equal_nan=x.dtype.kind == "f"):
                return False
    return True


def _helper(*args: str) -> str:
    """Run this file's ``--helper`` mode in a subprocess: this process never holds arrays
    (a child's ``ru_maxrss`` starts at its parent's peak: Linux carries the high-water
    mark over fork and exec), so the children's peaks are their own."""
    env = {**os.environ, "PYTHONPATH": str(SRC), "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, __file__, "--helper", *args], env=env,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"helper {args[0]} failed:\n{r.stderr[-2000:]}")
    return r.stdout.strip()


def helper_main(args: list[str]) -> int:
    if args[0] == "write":
        print(write_bundle(Path(args[1]), int(args[2]), int(args[3])))
    elif args[0] == "same":
        print("yes" if same_arrays(Path(args[1]), Path(args[2])) else "NO")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--helper"]:
        return helper_main(argv[1:])
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, nargs="+", default=[100, 1000, 10000])
    p.add_argument("--methods", nargs="*", default=["triangulate"])
    p.add_argument("--slow-methods", nargs="*", default=["psm"])
    p.add_argument("--slow-max", type=int, default=1000)
    p.add_argument("--fuse-methods", nargs="*", default=["orpsm"],
                   help="methods also run with --fuse (ORN), on bundles of at most "
                   "--fuse-max frames")
    p.add_argument("--fuse-max", type=int, default=100)
    p.add_argument("--heatmap", type=int, default=24)
    p.add_argument("--small-chunk", type=int, default=256)
    p.add_argument("--before-src", type=Path, default=None,
                   help="src folder of the code to compare with (default: this tree, "
                   "--chunk-frames 0)")
    p.add_argument("--workdir", type=Path, default=None)
    p.add_argument("--smooth", action="store_true",
                   help="run this tree with --smooth (the temporal stage); not with "
                   "--before-src")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    if args.smooth and args.before_src:
        p.error("--smooth compares this tree with itself: no --before-src")
    if args.quick:
        args.frames, args.methods, args.slow_methods = [20, 60], ["triangulate"], []
        args.fuse_methods = []
        args.heatmap, args.small_chunk = 16, 16
    before_src = args.before_src or SRC
    before_extra = [] if args.before_src else ["--chunk-frames", "0"]
    smooth = ["--smooth"] if args.smooth else []
    before_extra += smooth
    work = Path(tempfile.mkdtemp(prefix="imupose-estimate-memory-", dir=args.workdir))
    rows = []
    try:
        for frames in args.frames:
            need = frames * 4 * 16 * args.heatmap ** 2 * 4 * 1.2 + 2 ** 28
            free = shutil.disk_usage(work).free
            if free < 2 * need:
                raise SystemExit(f"{work}: {free / 2 ** 30:.1f} GiB free, the {frames}-frame "
                                 f"bundle and outputs need about {2 * need / 2 ** 30:.1f} GiB")
            bundle = work / f"bundle{frames}.npz"
            tic = time.perf_counter()
            nbytes = int(_helper("write", str(bundle), str(frames), str(args.heatmap)))
            gen = time.perf_counter() - tic
            print(f"wrote {frames} frames ({nbytes / 2 ** 20:.0f} MiB of heatmaps, file "
                  f"{bundle.stat().st_size / 2 ** 20:.0f} MiB) in {gen:.1f} s", flush=True)
            methods = [(m, []) for m in args.methods] + [
                (m, []) for m in args.slow_methods if frames <= args.slow_max] + [
                (m, ["--fuse"]) for m in args.fuse_methods if frames <= args.fuse_max]
            for method, fuse in methods:
                runs = [("before", before_src, before_extra),
                        ("after", SRC, smooth),
                        (f"after/{args.small_chunk}", SRC,
                         ["--chunk-frames", str(args.small_chunk), *smooth])]
                outs = {}
                label_method = method + ("+fuse" if fuse else "")
                for label, src, extra in runs:
                    out = work / f"out-{frames}-{label_method}-{label.replace('/', '_')}.npz"
                    r = measure(src, bundle, out, method, [*fuse, *extra])
                    outs[label] = out
                    equal = "" if label == "before" else _helper(
                        "same", str(outs["before"]), str(out))
                    rows.append((frames, label_method, label, r["rss"], r["wall"],
                                 frames / r["wall"], equal))
                    print(f"  {frames:>6} {label_method:<12} {label:<10} peak RSS "
                          f"{r['rss']:8.0f} MiB  wall {r['wall']:7.1f} s  "
                          f"{frames / r['wall']:7.1f} frames/s  equal {equal or '-'}",
                          flush=True)
                for out in outs.values():
                    out.unlink()
            bundle.unlink()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print()
    before = (f"--before-src {args.before_src}" if args.before_src
              else "this tree --chunk-frames 0")
    print(f"imupose estimate{' --smooth' if args.smooth else ''}, {args.heatmap}x"
          f"{args.heatmap} heatmaps, 4 views, 16 joints; before = {before}")
    print(f"{'frames':>7} {'method':<12} {'run':<10} {'peak RSS MiB':>12} {'wall s':>8} "
          f"{'frames/s':>9} {'same output':>11}")
    for frames, method, label, rss, wall, fps, equal in rows:
        print(f"{frames:>7} {method:<12} {label:<10} {rss:>12.0f} {wall:>8.1f} {fps:>9.1f} "
              f"{equal or '-':>11}")
    bad = [r for r in rows if r[6] == "NO"]
    if bad:
        print(f"{len(bad)} run(s) differ from before")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
