"""imupose video on the Pose2Sim demo: offsets, reprojection errors, limb lengths, frames.

    python benchmarks/pose2sim_demo.py [--data DIR] [--cache DETECTIONS.npz] [--figures DIR]
    python benchmarks/pose2sim_demo.py --quick    # the first 12 frames, figures in a temp dir

``--data`` defaults to the repository's ``data/real/pose2sim-demo`` (videos + calibration,
BSD-3-Clause, see its README).

Runs MediaPipe (the optional extra) once on the four real videos, then prints

- the time offsets of cam02..04 against cam01 by both estimators (epipolar, speed),
- median / 90th-percentile reprojection error per view after triangulation (without and
  with the left/right swap fix, and with RANSAC) and after PSM,
- limb lengths over the sequence (median and spread) for triangulation and PSM,

and writes overlay frames ``video_overlay_*.png`` into ``--figures`` (docs/figures).
There is no 3D ground truth for this recording.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from imupose.detect import make_backend
from imupose.formats.calibration import read_calibration
from imupose.skeleton import TOTALCAPTURE16
from imupose.video import (
    VideoConfig,
    ViewDetections,
    check_videos,
    detect_video,
    estimate_from_detections,
    estimate_offsets,
    format_table,
    match_videos,
    overlay_frame,
    probe_video,
    read_frames,
)

DEFAULT_DATA = Path(__file__).resolve().parents[1] / "data" / "real" / "pose2sim-demo"
QUICK_FRAMES = 12
FIELDS = ("heatmaps", "heatmap_from_image", "boxes", "joints_2d", "confidence")


def detections(videos, infos, cache: str | None) -> list[ViewDetections]:
    if cache and os.path.isfile(cache):
        with np.load(cache, allow_pickle=False) as z:
            return [ViewDetections(*(z[f"{f}_{v}"] for f in FIELDS)) for v in range(len(videos))]
    views = []
    t0 = time.perf_counter()
    for path, info in zip(videos, infos):
        with make_backend("mediapipe") as backend:
            views.append(detect_video(path, backend, info.num_frames, progress=True))
    n = sum(i.num_frames for i in infos)
    print(f"MediaPipe: {n} frames in {time.perf_counter() - t0:.1f} s "
          f"({n / (time.perf_counter() - t0):.1f} frames/s on this CPU)")
    if cache:
        np.savez_compressed(cache, **{f"{f}_{v}": getattr(d, f) for v, d in enumerate(views)
                                      for f in FIELDS})
    return views


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DEFAULT_DATA))
    ap.add_argument("--cache", help="reuse / write the MediaPipe detections here")
    ap.add_argument("--figures", default=str(Path(__file__).resolve().parents[1] / "docs" /
                                              "figures"))
    ap.add_argument("--frames", default="10,40,55,85", help="instants to save as PNG")
    ap.add_argument("--quick", action="store_true", help=f"the first {QUICK_FRAMES} frames of "
                    "each video, one overlay PNG into a temporary folder (CI)")
    args = ap.parse_args(argv)
    if args.quick:
        import tempfile

        args.figures = tempfile.mkdtemp(prefix="pose2sim_demo_")
        args.frames = "10"
    data = Path(args.data)
    videos = [str(p) for p in sorted((data / "videos").glob("cam*.mp4"))]
    calibrated = read_calibration(data / "Calib.qca.txt")  # a Rig
    rig = calibrated.subset(match_videos(calibrated.cameras(), videos))
    cameras = rig.cameras()
    infos = [probe_video(v) for v in videos]
    if args.quick:
        infos = [replace(i, num_frames=min(i.num_frames, QUICK_FRAMES)) for i in infos]
    check_videos(cameras, infos, max_offset=10)
    print("videos: " + ", ".join(f"{Path(i.path).name} {i.size[0]}x{i.size[1]} "
                                 f"{i.num_frames} frames {i.fps:g} fps" for i in infos))
    views = detections(videos, infos, args.cache)
    names = [c.name for c in cameras]

    print("\n## Time offsets against cam01 (frame i of cam01 = frame i + offset)")
    for method in ("epipolar", "speed"):
        r = estimate_offsets([d.joints_2d for d in views], [d.confidence for d in views],
                             cameras, 10, method)
        best = [r.scores[v][r.lags == r.offsets[v]][0] for v in range(1, len(views))]
        unit = "median epipolar px" if method == "epipolar" else "speed correlation"
        print(f"{method:9s}: " + ", ".join(f"{n} {o:+d}" for n, o in
                                           zip(names[1:], r.offsets[1:]))
              + f"   ({unit} at the optimum: " + ", ".join(f"{s:.2f}" for s in best) + "; "
              + "sub-frame: " + ", ".join(f"{f:+.2f}" for f in r.fractional_offsets[1:]) + ")")

    base = VideoConfig(progress=False, overlay=False)
    runs = {
        "triangulate, swaps kept": replace(base, fix_swaps=False),
        "triangulate": base,
        "triangulate RANSAC": replace(base, method_options={"ransac": True}),
        "psm": replace(base, method="psm"),
    }
    results = {}
    for label, cfg in runs.items():
        t0 = time.perf_counter()
        results[label] = res = estimate_from_detections(rig, videos, infos, views,
                                                        TOTALCAPTURE16, cfg)
        dt = time.perf_counter() - t0
        print(f"\n## Reprojection error per view, {label} ({len(res.frames)} instants, "
              f"{dt:.1f} s)")
        print(format_table(res.reprojection_table(), ["view", "median_px", "p90_px", "count"]))
        if label == "triangulate":
            counts = res.swaps.sum(0)
            print("left/right swaps fixed (instants, legs/arms): " + ", ".join(
                f"{n} {a}/{b}" for n, (a, b) in zip(names, counts)))
    for label in ("triangulate", "psm"):
        print(f"\n## Limb lengths over the sequence, {label} (mm)")
        print(format_table(results[label].limb_table(),
                           ["limb", "median_mm", "std_mm", "p10_mm", "p90_mm", "spread_mm"]))

    res = results["psm"]
    os.makedirs(args.figures, exist_ok=True)
    import cv2

    for n in (int(x) for x in args.frames.split(",")):
        if n >= len(res.frames):
            continue
        images = [next(read_frames(p, int(res.frames[n, v]), 1)) for v, p in enumerate(videos)]
        shown = np.where(res.confidence_2d[n, ..., None] >= 0.5, res.joints_2d[n], np.nan)
        labels = [f"{names[v]} #{int(res.frames[n, v])}" for v in range(len(videos))]
        canvas = overlay_frame(images, res.poses_3d[n], cameras, TOTALCAPTURE16, 480, shown,
                               labels)
        path = os.path.join(args.figures, f"video_overlay_{int(res.frames[n, 0]):03d}.png")
        cv2.imwrite(path, canvas)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
