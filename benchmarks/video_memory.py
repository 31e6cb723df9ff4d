"""Peak memory of ``imupose video`` against the number of frames: in memory vs in chunks.

One command::

    python benchmarks/video_memory.py [--quick] [--sizes 100 1000 10000]
        [--backends truth imupose] [--before-src /path/to/old/src] [--chunk-frames 64]

1. Renders a short synthetic capture session once (``imupose synth --session``: 4 ring
   cameras, 320x240, clip 005_03), then makes videos of each size by playing that clip
   forwards and backwards (continuous motion) through OpenCV's ``VideoWriter``, frame by
   frame -- nothing holds a whole video.
2. Runs the pipeline in a child process per (backend, size, code) and reads the child's
   peak resident memory (``os.wait4``'s ``ru_maxrss``) and wall time:

   - backend ``imupose``: the real command, ``python -m imupose --threads 1 video CALIB
     VIDEOS -o OUT --backend imupose --checkpoint <the shipped orn_small.pt>
     --overlay-height 240`` (ResNet-18 crops 128x128, heatmaps 16 x 32 x 32);
   - backend ``truth``: :func:`imupose.video.run_video` with a 2D backend that draws
     Gaussians (16 x 32 x 32) at the projected true joints, so the detector costs nothing
     and the pipeline's own memory shows (triangulation, overlay, poses.npz/json).

   "before" is ``--chunk-frames 0`` (everything in memory) of this tree, or the code under
   ``--before-src`` (e.g. the main checkout's ``src``, run as it is); "after" is
   ``--chunk-frames N`` of this tree. Both write every output (overlay included).
3. Prints a table (frames, wall s, instants/s, peak RSS MiB) and, when both ran, the
   largest difference between their ``poses_3d`` (must be 0 up to float rounding).

``--smooth``: every run of this tree with the temporal stage (``--smooth``, default
options); not with ``--before-src``.

``--quick`` (tests): a 12-frame render, sizes 40 and 120, the truth backend, chunks of 16.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
CHECKPOINT = SRC / "imupose" / "assets" / "models" / "orn_small.pt"
HEATMAP = 32  # heatmap side of the truth backend (that of orn_small)


def pingpong(i: int, n: int) -> int:
    """Index into a clip of ``n`` frames played forwards then backwards, forever."""
    if n < 2:
        return 0
    p = i % (2 * n - 2)
    return p if p < n else 2 * n - 2 - p


def render_session(folder: Path, frames: int) -> Path:
    session = folder / "session"
    if not (session / "truth.npz").exists():
        cmd = [sys.executable, "-m", "imupose", "--threads", "1", "synth", "--session",
               str(session), "--rig", "ring:4", "--clips", "005_03", "--frames", str(frames)]
        subprocess.run(cmd, check=True, env={**os.environ, "PYTHONPATH": str(SRC)},
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return session


def looped_videos(session: Path, folder: Path, num_frames: int) -> list[str]:
    """``num_frames``-frame mp4v videos of the session's clip, played to and fro."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for src in sorted((session / "videos").glob("*.mp4")):
        path = folder / src.name
        out.append(str(path))
        if path.exists():
            continue
        cap = cv2.VideoCapture(str(src))
        clip = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            clip.append(frame)
        cap.release()
        fps = 60.0
        h, w = clip[0].shape[:2]
        tmp = folder / f".partial.{src.name}"
        wr = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        for i in range(num_frames):
            wr.write(clip[pingpong(i, len(clip))])
        wr.release()
        os.replace(tmp, path)
    return out


CHILD = '''
import json, resource, sys, time
sys.path.insert(0, SRC_DIR)
import numpy as np
from imupose import read_calibration
from imupose.detect import Backend, Detection, box_affine, points_box
from imupose.geometry import apply_affine
from imupose.heatmaps import gaussian_heatmaps
from imupose.skeleton import TOTALCAPTURE16
from imupose.video import VideoConfig, run_video

spec = json.loads(SPEC)
rig = read_calibration(spec["calibration"])
truth = np.load(spec["truth"])["joints_3d"]  # (F, J, 3) mm
clips = [c.project(truth) for c in rig.cameras()]  # per view (F, J, 2)


class TruthBackend(Backend):
    name = "truth"

    def __init__(self, x):
        self.skeleton, self.heatmap_size, self.x, self.i = TOTALCAPTURE16, (HM, HM), x, 0

    def detect(self, image):
        H, W = image.shape[:2]
        n = len(self.x)
        p = self.i % (2 * n - 2)
        x = self.x[p if p < n else 2 * n - 2 - p]
        self.i += 1
        box = points_box(x)
        A = box_affine(box, self.heatmap_size, 1.25, (W, H))
        hm = gaussian_heatmaps(apply_affine(x, A), self.heatmap_size, 1.5)
        return Detection(np.asarray(hm), A, box)

    def reset(self):
        self.i = 0


made = []


def factory():
    made.append(TruthBackend(clips[len(made) % len(clips)]))
    return made[-1]


kw = dict(method="triangulate", overlay_height=240, progress=False)
if spec["chunk_frames"] is not None:
    kw["chunk_frames"] = spec["chunk_frames"]
if spec.get("smooth"):
    from imupose.temporal import TemporalConfig
    kw["smooth"] = TemporalConfig()
tic = time.perf_counter()
res = run_video(spec["calibration"], spec["videos"], VideoConfig(**kw),
                backend_factory=factory, out_dir=spec["out"])
print(json.dumps({"wall_s": time.perf_counter() - tic, "instants": len(res.frames),
                  "self_maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
'''


def run_child(cmd: list[str], env: dict, log: Path) -> tuple[float, int, int]:
    """``(wall s, peak RSS kB, return code)`` of one child process."""
    tic = time.perf_counter()
    with open(log, "w") as f:
        p = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    return time.perf_counter() - tic, int(usage.ru_maxrss), p.returncode


def measure(backend: str, session: Path, videos: list[str], out: Path, src: Path,
            chunk: int | None, smooth: bool = False) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": "1",
           "NUMBA_NUM_THREADS": "1"}
    calib = str(session / "calibration.json")
    if backend == "imupose":
        cmd = [sys.executable, "-m", "imupose", "--threads", "1", "video", calib, *videos,
               "-o", str(out), "--backend", "imupose", "--checkpoint", str(CHECKPOINT),
               "--no-progress", "--overlay-height", "240"]
        if chunk is not None:
            cmd += ["--chunk-frames", str(chunk)]
        if smooth:
            cmd.append("--smooth")
    else:
        spec = {"calibration": calib, "videos": videos, "truth": str(session / "truth.npz"),
                "out": str(out), "chunk_frames": chunk, "smooth": smooth}
        code = (CHILD.replace("SRC_DIR", repr(str(src))).replace("SPEC", repr(json.dumps(spec)))
                .replace("(HM, HM)", f"({HEATMAP}, {HEATMAP})"))
        cmd = [sys.executable, "-c", code]
    wall, rss, rc = run_child(cmd, env, out / "run.log")
    if rc != 0:
        raise SystemExit(f"{backend} run failed ({rc}); see {out / 'run.log'}:\n"
                         + (out / "run.log").read_text()[-2000:])
    with np.load(out / "poses.npz", allow_pickle=False) as z:
        n = len(z["poses_3d"])
    return {"wall_s": wall, "rss_mib": rss / 1024, "instants": n}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sizes", type=int, nargs="+", default=None)
    ap.add_argument("--backends", nargs="+", choices=("truth", "imupose"), default=None)
    ap.add_argument("--before-src", type=Path, default=None,
                    help="the 'before' code (default: this tree with --chunk-frames 0)")
    ap.add_argument("--after-src", type=Path, default=SRC,
                    help="the 'after' code (default: this tree's src; e.g. a frozen copy)")
    ap.add_argument("--before-max", type=int, default=None,
                    help="skip 'before' above this many frames (it holds every heatmap)")
    ap.add_argument("--chunk-frames", type=int, default=None,
                    help="the after run's chunk (default 64; 16 with --quick)")
    ap.add_argument("--render-frames", type=int, default=None)
    ap.add_argument("--work", type=Path, default=None, help="keep the videos here")
    ap.add_argument("--smooth", action="store_true", help="every run with --smooth")
    args = ap.parse_args(argv)
    if args.smooth and args.before_src:
        ap.error("--smooth runs this tree: no --before-src")
    sizes = args.sizes or ([40, 120] if args.quick else [100, 1000, 10000])
    backends = args.backends or (["truth"] if args.quick else ["truth", "imupose"])
    render = args.render_frames or (12 if args.quick else 48)
    if args.chunk_frames is None:
        args.chunk_frames = 16 if args.quick else 64
    work = args.work or Path(tempfile.mkdtemp(prefix="imupose-video-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    need = sum(sizes) * 4 * (16 * HEATMAP * HEATMAP * 4 + 30_000)  # spill + videos + outputs
    free = shutil.disk_usage(work).free
    print(f"work folder {work}: {free / 2**30:.1f} GiB free, about {need / 2**30:.1f} GiB "
          "needed")
    if free < 1.2 * need:
        raise SystemExit("not enough disk for these sizes")
    before_label = (f"before ({args.before_src})" if args.before_src
                    else "before (--chunk-frames 0)")
    session = render_session(work, render)
    rows = []
    try:
        for n in sizes:
            videos = looped_videos(session, work / f"videos{n}", n)
            for backend in backends:
                runs = {}
                if args.before_max is None or n <= args.before_max:
                    src = args.before_src or SRC
                    chunk = None if args.before_src else 0
                    runs["before"] = measure(backend, session, videos,
                                             work / f"out-{backend}-{n}-before", src, chunk,
                                             args.smooth)
                runs["after"] = measure(backend, session, videos,
                                        work / f"out-{backend}-{n}-after", args.after_src,
                                        args.chunk_frames, args.smooth)
                diff = float("nan")
                if "before" in runs:
                    with np.load(work / f"out-{backend}-{n}-before" / "poses.npz",
                                 allow_pickle=False) as a, \
                            np.load(work / f"out-{backend}-{n}-after" / "poses.npz",
                                    allow_pickle=False) as b:
                        d = np.abs(a["poses_3d"] - b["poses_3d"])
                        diff = float(np.nanmax(d)) if np.isfinite(d).any() else 0.0
                for which, r in runs.items():
                    label = before_label if which == "before" else \
                        f"after (--chunk-frames {args.chunk_frames})"
                    rows.append({"backend": backend, "frames": n, "code": label,
                                 "wall_s": r["wall_s"], "instants/s": r["instants"] / r["wall_s"],
                                 "peak_rss_mib": r["rss_mib"], "max |dpose| mm": diff})
                    print(f"{backend:8s} {n:6d} {label:34s} wall {r['wall_s']:8.1f} s  "
                          f"{r['instants'] / r['wall_s']:7.1f} instants/s  peak RSS "
                          f"{r['rss_mib']:8.1f} MiB", flush=True)
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    if args.smooth:
        print("\nevery run with --smooth (the temporal stage)")
    print("\n| backend | frames | code | wall s | instants/s | peak RSS MiB | "
          "max abs pose diff before/after mm |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['backend']} | {r['frames']} | {r['code']} | {r['wall_s']:.1f} | "
              f"{r['instants/s']:.1f} | {r['peak_rss_mib']:.0f} | {r['max |dpose| mm']:.2g} |")
    for backend in backends:
        after = [r for r in rows if r["backend"] == backend and r["code"].startswith("after")]
        if len(after) >= 2:
            a, b = after[0], after[-1]
            slope = (b["peak_rss_mib"] - a["peak_rss_mib"]) * 1024 / (b["frames"] - a["frames"])
            print(f"{backend}: after, peak RSS {a['peak_rss_mib']:.0f} MiB at {a['frames']} "
                  f"frames -> {b['peak_rss_mib']:.0f} MiB at {b['frames']} frames "
                  f"({slope:+.2f} kB per frame)")
        before = [r for r in rows if r["backend"] == backend and r["code"].startswith("before")]
        if len(before) >= 2:
            a, b = before[0], before[-1]
            slope = (b["peak_rss_mib"] - a["peak_rss_mib"]) * 1024 / (b["frames"] - a["frames"])
            print(f"{backend}: before, peak RSS {a['peak_rss_mib']:.0f} MiB at {a['frames']} "
                  f"frames -> {b['peak_rss_mib']:.0f} MiB at {b['frames']} frames "
                  f"({slope:+.2f} kB per frame)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
