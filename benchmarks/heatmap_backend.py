"""BlazePose heatmaps vs MediaPipe keypoint Gaussians on the real Pose2Sim demo (+ fusion).

    python benchmarks/heatmap_backend.py [--data DIR] [--cache-dir DIR] [--figures DIR]
                                         [--synthetic-frames N] [--skip-synthetic]
    python benchmarks/heatmap_backend.py --quick   # CI: the first 10 frames, items 1-4 and 6

``--data`` defaults to the repository's ``data/real/pose2sim-demo`` (BSD-3-Clause, see its
README). Needs the optional extras ``mediapipe`` and ``heatmaps`` (docs/video.md); without
them ``--quick`` says so and exits 0. ``--quick`` measures on the first 10 frames of each
video (3 for the affine check, fusion of the heatmap backend only, one sync cut, no
synthetic world) with the detections and the figure in a temporary folder. Prints:

1. the heatmap-affine check: BlazePose's heatmap peaks against its landmark outputs on
   real frames, for the two candidate pixel conventions;
2. speed (views x frames per second) of both backends on this CPU;
3. per view, median / p90 reprojection error and the limb-length spread (p90 - p10) of
   triangulation and PSM for (a) ``mediapipe`` and (b) ``mediapipe-heatmaps``;
4. the same with ``--fuse``, the IMU directions being SIMULATED: limb directions of the
   keypoint backend's RANSAC triangulation of the same demo plus 5 deg of noise (the demo
   has no IMUs);
5. a synthetic-world session (SIMULATED: real CMU motion, Human3.6M S9 rig, capsule-body
   renders, simulated IMUs) seen by the heatmap backend: MPJPE of the IMU joints with and
   without fusion, against the known ground truth;
6. sync to a fraction of a frame: cutting k frames from the start of one view (frames
   dropped before the backend runs again) moves its offset by k;

and writes ``docs/figures/heatmaps_real_fusion.png`` (network and fused heatmaps on a real
frame). Detections are cached in ``--cache-dir`` (delete it to re-measure the speed).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import sys
import tempfile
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
    detect_video,
    estimate_from_detections,
    estimate_offsets,
    format_table,
    match_videos,
    probe_video,
    read_frames,
)

DEFAULT_DATA = Path(__file__).resolve().parents[1] / "data" / "real" / "pose2sim-demo"
QUICK_FRAMES = 10  # the offset search needs 10 frames in common
EXTRAS = {"mediapipe": "mediapipe", "heatmaps": "ai_edge_litert"}  # extra -> module
FIELDS = ("heatmaps", "heatmap_from_image", "boxes", "joints_2d", "confidence")
BACKENDS = ("mediapipe", "mediapipe-heatmaps")


def detections(backend: str, videos, infos, cache_dir: Path) -> tuple[list, float | None]:
    """Per-view detections (cached) and the views x frames per second when measured."""
    cache = cache_dir / f"{backend}.npz"
    if cache.is_file():
        with np.load(cache, allow_pickle=False) as z:
            return [ViewDetections(*(z[f"{f}_{v}"] for f in FIELDS))
                    for v in range(len(videos))], None
    views, t0 = [], time.perf_counter()
    for path, info in zip(videos, infos):
        with make_backend(backend) as b:
            views.append(detect_video(path, b, info.num_frames))
    rate = sum(len(d.heatmaps) for d in views) / (time.perf_counter() - t0)
    cache_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(cache, **{f"{f}_{v}": getattr(d, f) for v, d in enumerate(views)
                                  for f in FIELDS})
    return views, rate


def affine_check(video: str, num: int = 30) -> None:
    """Heatmap peaks (7x7 soft-argmax) vs landmark outputs, crop px, 33 landmarks."""
    import cv2

    from imupose.detect import BlazePose, roi_affine
    from imupose.geometry import apply_affine, invert_affine

    bp = BlazePose()
    diffs, roi = [], None
    for frame in read_frames(video, 0, num):
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        if roi is None:
            pts, _ = bp.detect_person(rgb)
            roi = (pts[0], pts[1])
        A = roi_affine(*roi)
        xy, _, heat, _ = bp.landmarks(rgb, A)
        img = apply_affine(xy, invert_affine(A))
        roi = (img[33], img[34])
        for k in range(33):
            h = heat[k]
            r, c = np.unravel_index(int(np.argmax(h)), h.shape)
            r0, c0 = max(r - 3, 0), max(c - 3, 0)
            w = h[r0:r + 4, c0:c + 4]
            yy, xx = np.mgrid[r0:r0 + w.shape[0], c0:c0 + w.shape[1]]
            diffs.append(((w * xx).sum() / w.sum(), (w * yy).sum() / w.sum(), *xy[k]))
    d = np.array(diffs)
    print(f"\n## Heatmap pixel convention ({num} frames of {Path(video).name} x 33 landmarks;"
          " crop px, 256 x 256 crop)")
    for label, off in (("heatmap (c, r) at crop 4 (c, r) - 0.5 (used)", -0.5),
                       ("heatmap (c, r) at crop 4 (c, r) + 1.5", 1.5)):
        e = 4 * d[:, :2] + off - d[:, 2:]
        print(f"{label}: mean offset x {e[:, 0].mean():+.2f} y {e[:, 1].mean():+.2f}, "
              f"median |error| {np.median(np.linalg.norm(e, axis=1)):.2f} px")


def speed(videos, num_frames: int, rounds: int = 2) -> None:
    """Views x frames per second of each backend (decoded frames in memory: detection
    only), the backends alternating so that both see the same machine load."""
    frames = [list(read_frames(v, 0, num_frames)) for v in videos]
    times = {b: 0.0 for b in BACKENDS}
    for _ in range(rounds):
        for b in BACKENDS:
            t0 = time.perf_counter()
            for view in frames:
                with make_backend(b) as backend:
                    for f in view:
                        backend.detect(f)
            times[b] += time.perf_counter() - t0
    n = rounds * sum(len(v) for v in frames)
    print(f"\n## Speed, detection only ({n} views x frames each, backends alternating)")
    for b in BACKENDS:
        print(f"{b:20s}: {n / times[b]:.1f} views x frames per second")


def view_table(results: dict, names: list[str]) -> str:
    """Per view: median / p90 reprojection of each labelled result, side by side."""
    rows = []
    for v, name in enumerate([*names, "all"]):
        row = {"view": name}
        for label, res in results.items():
            t = res.reprojection_table()[v]
            row[f"{label} med"] = t["median_px"]
            row[f"{label} p90"] = t["p90_px"]
        rows.append(row)
    return format_table(rows, list(rows[0]))


def limb_table(results: dict) -> str:
    rows = []
    first = next(iter(results.values()))
    for i, r in enumerate(first.limb_table()):
        row = {"limb": r["limb"]}
        for label, res in results.items():
            row[f"{label} spread"] = res.limb_table()[i]["spread_mm"]
        rows.append(row)
    row = {"limb": "median"}
    for label, res in results.items():
        row[f"{label} spread"] = float(np.nanmedian([r["spread_mm"]
                                                     for r in res.limb_table()]))
    rows.append(row)
    return format_table(rows, list(rows[0]))


def refit(result, method: str):
    """``result`` (a fused VideoResult) re-estimated with ``method`` on its fused heatmaps
    (no second fusion pass): a VideoResult with the new poses and reprojection errors."""
    from imupose import estimate
    from imupose.video import reprojection_errors

    b = replace(result.bundle, heatmaps=result.fused_heatmaps)
    est = estimate(b, method)
    reproj = reprojection_errors(est["poses_3d"], est["joints_2d"], est["confidence_2d"], b.rig,
                                 result.config.min_confidence)
    return replace(result, poses_3d=est["poses_3d"], joints_2d=est["joints_2d"],
                   confidence_2d=est["confidence_2d"], reprojection_px=reproj,
                   method=method + "+fuse")


def simulated_imu_file(result, path: str, noise_deg: float, seed: int = 0) -> None:
    """IMU limb directions from ``result``'s poses plus ``noise_deg`` of random tilt."""
    sk = result.skeleton
    limbs = np.array(sk.imu_limbs).reshape(-1, 2)
    names = sk.joint_names
    idx = np.array([(names.index(a), names.index(b)) for a, b in limbs])
    X = result.poses_3d
    d = X[:, idx[:, 1]] - X[:, idx[:, 0]]  # (N, L, 3)
    rng = np.random.default_rng(seed)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    d = d + np.tan(np.radians(noise_deg)) * rng.normal(size=d.shape) / np.sqrt(2)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    d[~np.isfinite(d).all(-1)] = np.nan
    np.savez(path, limb_dirs=d, imu_limbs=limbs, frame_ids=result.frames[:, 0])


def synthetic_fusion(num_frames: int) -> None:
    from imupose import estimate
    from imupose.detect import compose
    from imupose.synthetic import TEST_CLIPS, SceneConfig, build_synthetic_dataset

    t0 = time.perf_counter()
    ds = build_synthetic_dataset(SceneConfig(  # mocap_dir None: imupose.synthetic.mocap's rule
        clips=(TEST_CLIPS[0],), mocap_dir=None,
        max_frames=3 * num_frames, step=3, render_images=True), progress=False)
    N, V = ds.images.shape[:2]
    hms = np.zeros((N, V, 16, 64, 64), np.float32)
    A = np.zeros((N, V, 2, 3))
    for v in range(V):
        with make_backend("mediapipe-heatmaps") as b:
            for n in range(N):
                d = b.detect(np.ascontiguousarray(ds.images[n, v, ..., ::-1]))  # RGB -> BGR
                hms[n, v] = d.heatmaps
                A[n, v] = compose(d.heatmap_from_image, ds.crop_from_image[n, v])
    bundle = replace(ds.bundle, heatmaps=hms, heatmap_from_image=A)
    sk = bundle.skeleton
    imu_joints = np.unique(bundle.imu_limb_indices[:, 1])
    print(f"\n## Synthetic world (SIMULATED: CMU clip {TEST_CLIPS[0]}, {N} frames, "
          f"Human3.6M S9 rig, capsule renders, simulated IMUs; {time.perf_counter() - t0:.0f} s)"
          "\nBlazePose heatmap backend on the rendered crops; MPJPE (mm) against the known "
          "3D joints (MediaPipe's joint definitions differ from the mocap's: absolute "
          "errors include that offset)")
    t0 = time.perf_counter()
    fused = replace(bundle, heatmaps=estimate(bundle, "triangulate", fuse=True)
                    ["fused_heatmaps"])
    print(f"ORN fusion: {N} instants x {V} views in {time.perf_counter() - t0:.0f} s")
    rows = []
    for method in ("triangulate", "psm"):
        for label, b in (("", bundle), (" + fuse", fused)):
            est = estimate(b, method)
            err = np.linalg.norm(est["poses_3d"] - bundle.joints_3d, axis=-1)  # (N, J)
            rows.append({"method": method + label,
                         "IMU joints": float(np.nanmean(err[:, imu_joints])),
                         "other joints": float(np.nanmean(np.delete(err, imu_joints, 1))),
                         "all": float(np.nanmean(err))})
    print(f"IMU joints: {', '.join(sk.joint_names[j] for j in imu_joints)}")
    print(format_table(rows, list(rows[0])))


def cut_sync(videos, cameras, views, cuts=((1, 3), (2, 7), (3, 5), (2, 12)),
             max_lag: int = 15, min_overlap: int = 10) -> None:
    """Cut k frames from view v's video (frames dropped before the backend re-runs; the
    video read as far as ``views`` were detected)."""
    base = estimate_offsets([d.joints_2d for d in views], [d.confidence for d in views],
                            cameras, max_lag, min_overlap=min_overlap)
    names = [c.name for c in cameras]
    print("\n## Sync to a fraction of a frame (mediapipe-heatmaps; cut k frames from the "
          "start of one view and re-detect)")
    print("uncut: " + ", ".join(
        f"{n} {base.offsets[v]:+d} ({base.fractional[v]:+.2f}, 95 % "
        f"{base.interval[v, 0]:+.2f}..{base.interval[v, 1]:+.2f})"
        for v, n in enumerate(names) if v))
    for line in base.warnings(names):
        print("warning: " + line)
    rows = []
    tmp = tempfile.mkdtemp()
    try:
        for v, k in cuts:
            import cv2

            path = os.path.join(tmp, f"{names[v]}.avi")
            frames = list(read_frames(videos[v], 0, len(views[v].joints_2d)))[k:]
            w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"FFV1"), 60.0,
                                frames[0].shape[1::-1])
            for f in frames:
                w.write(f)
            w.release()
            with make_backend("mediapipe-heatmaps") as b:
                cut = detect_video(path, b, len(frames))
            x = [d.joints_2d for d in views]
            c = [d.confidence for d in views]
            x[v], c[v] = cut.joints_2d, cut.confidence
            r = estimate_offsets(x, c, cameras, max_lag, min_overlap=min_overlap)
            others = np.delete(np.arange(len(views)), [0, v])
            rows.append({"view": names[v], "cut k": k,
                         "integer shift": int(base.offsets[v] - r.offsets[v]),
                         "sub-frame shift": float(base.fractional[v] - r.fractional[v]),
                         "others moved": float(np.abs(base.fractional[others]
                                                      - r.fractional[others]).max())})
    finally:
        shutil.rmtree(tmp)
    print(format_table(rows, list(rows[0])))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DEFAULT_DATA))
    ap.add_argument("--cache-dir", default=os.path.join(tempfile.gettempdir(),
                                                        "imupose_heatmap_backend"))
    ap.add_argument("--figures", default=str(Path(__file__).resolve().parents[1] / "docs" /
                                              "figures"))
    ap.add_argument("--synthetic-frames", type=int, default=12)
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--speed-only", type=int, metavar="FRAMES",
                    help="only time both backends, alternating, on FRAMES frames per view")
    ap.add_argument("--quick", action="store_true", help=f"the first {QUICK_FRAMES} frames, "
                    "no synthetic world, detections and figure in a temporary folder (CI)")
    args = ap.parse_args(argv)
    missing = [e for e, m in EXTRAS.items() if importlib.util.find_spec(m) is None]
    if missing:
        print(f"heatmap_backend: skipped, needs the optional extras {', '.join(missing)} "
              f"(module {', '.join(EXTRAS[e] for e in missing)} not installed; docs/video.md)")
        return 0 if args.quick else 2
    quick_tmp = None
    if args.quick:
        quick_tmp = tempfile.mkdtemp(prefix="heatmap_backend_")
        args.cache_dir = args.figures = quick_tmp  # never reuse a full run's detections
        args.skip_synthetic = True
    try:
        return run(args)
    finally:
        if quick_tmp:
            shutil.rmtree(quick_tmp, ignore_errors=True)


def run(args) -> int:
    data = Path(args.data)
    videos = [str(p) for p in sorted((data / "videos").glob("cam*.mp4"))]
    calibrated = read_calibration(data / "Calib.qca.txt")  # a Rig
    rig = calibrated.subset(match_videos(calibrated.cameras(), videos))
    cameras = rig.cameras()
    infos = [probe_video(v) for v in videos]
    if args.quick:
        infos = [replace(i, num_frames=min(i.num_frames, QUICK_FRAMES)) for i in infos]
        print(f"--quick: the first {QUICK_FRAMES} frames of each video")
    names = [c.name for c in cameras]
    if args.speed_only:
        speed(videos, args.speed_only)
        return 0
    affine_check(videos[0], 3 if args.quick else 30)

    dets, rates = {}, {}
    for b in BACKENDS:
        dets[b], rates[b] = detections(b, videos, infos, Path(args.cache_dir))
    print("\n## Speed on this CPU (decode + detect, views x frames per second)")
    for b in BACKENDS:
        print(f"{b:20s}: " + (f"{rates[b]:.1f}" if rates[b] else "cached (delete --cache-dir"
                                                                  " to measure)"))

    # in memory (chunk_frames=0): refit() re-estimates from the result's bundle and
    # fused heatmaps
    base = VideoConfig(progress=False, overlay=False, chunk_frames=0)
    res = {}
    for b in BACKENDS:
        for m in ("triangulate", "psm"):
            res[b, m] = estimate_from_detections(rig, videos, infos, dets[b],
                                                 TOTALCAPTURE16, replace(base, method=m))
    print("\n## Offsets found (epipolar, sub-frame, 95 % interval)")
    for b in BACKENDS:
        s = res[b, "triangulate"].sync
        print(f"{b:20s}: " + ", ".join(
            f"{n} {s.offsets[v]:+d} ({s.fractional[v]:+.2f}, {s.interval[v, 0]:+.2f}.."
            f"{s.interval[v, 1]:+.2f})" for v, n in enumerate(names) if v))
    short = {"mediapipe": "kp", "mediapipe-heatmaps": "hm"}
    for m in ("triangulate", "psm"):
        sel = {f"{short[b]} {m[:4]}": res[b, m] for b in BACKENDS}
        print(f"\n## Reprojection error per view (px), {m}: kp = mediapipe (keypoint "
              "Gaussians), hm = mediapipe-heatmaps (BlazePose heatmaps); each backend with "
              "its own estimated offsets")
        print(view_table(sel, names))
        print(f"\n## Limb-length spread p90 - p10 (mm), {m}")
        print(limb_table(sel))

    # --fuse with SIMULATED IMU directions: the keypoint backend's RANSAC triangulation + 5 deg
    ransac = estimate_from_detections(rig, videos, infos, dets["mediapipe"],
                                      TOTALCAPTURE16,
                                      replace(base, method_options={"ransac": True}))
    tmp = tempfile.mkdtemp()
    imu = os.path.join(tmp, "imu_simulated.npz")
    simulated_imu_file(ransac, imu, noise_deg=5.0)
    fused = {}
    # fuse once per backend (the slow part; --quick: the heatmap backend only), then both
    # 3D methods
    for b in BACKENDS[1:] if args.quick else BACKENDS:
        t0 = time.perf_counter()
        fused[b, "triangulate"] = estimate_from_detections(
            rig, videos, infos, dets[b], TOTALCAPTURE16,
            replace(base, fuse=True, offsets=tuple(int(o) for o in res[b, "psm"].offsets)),
            imu_file=imu)
        fused[b, "psm"] = refit(fused[b, "triangulate"], "psm")
        n = len(fused[b, "psm"].frames)
        print(f"ORN fusion of {b}: {n} instants x {len(videos)} views in "
              f"{time.perf_counter() - t0:.0f} s")
    print("\n## With --fuse: IMU directions SIMULATED (limb directions of the keypoint "
          "backend's RANSAC triangulation of this demo + 5 deg noise; the demo has no IMUs)")
    for m in ("triangulate", "psm"):
        sel = {}
        for b in BACKENDS:
            sel[f"{short[b]} {m[:4]}"] = res[b, m]
            if (b, m) in fused:
                sel[f"{short[b]} {m[:4]}+f"] = fused[b, m]
        print(f"\n## Reprojection error per view (px), {m}, without / with fusion")
        print(view_table(sel, names))
        print(f"\n## Limb-length spread p90 - p10 (mm), {m}, without / with fusion")
        print(limb_table(sel))
    # IMU joints: angle between the estimated limbs and the simulated IMU directions
    sk = TOTALCAPTURE16
    with np.load(imu, allow_pickle=False) as z:
        dirs = z["limb_dirs"]
        limbs = [(sk.joint_names.index(a), sk.joint_names.index(c)) for a, c in z["imu_limbs"]]
    print("\n## IMU limbs: median angle (deg) to the simulated IMU directions")
    rows = []
    for b in BACKENDS:
        runs = [("", res[b, "psm"])]
        if (b, "psm") in fused:
            runs.append((" + fuse", fused[b, "psm"]))
        for label, r in runs:
            X = r.poses_3d
            common = np.intersect1d(r.frames[:, 0], ransac.frames[:, 0])
            ia = np.searchsorted(r.frames[:, 0], common)
            ib = np.searchsorted(ransac.frames[:, 0], common)
            d = np.stack([X[ia, c] - X[ia, p] for p, c in limbs], 1)
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            ang = np.degrees(np.arccos(np.clip((d * dirs[ib]).sum(-1), -1, 1)))
            rows.append({"run": f"{b} psm{label}", "median_deg": float(np.nanmedian(ang)),
                         "p90_deg": float(np.nanpercentile(ang, 90))})
    print(format_table(rows, list(rows[0])))

    # The figure: network vs fused heatmap on a real frame
    from imupose.video import write_fusion_frame

    os.makedirs(args.figures, exist_ok=True)
    fig = write_fusion_frame(fused["mediapipe-heatmaps", "psm"],
                             os.path.join(args.figures, "heatmaps_real_fusion.png"))
    print(f"\nwrote {fig}")
    shutil.rmtree(tmp)

    if args.quick:
        cut_sync(videos, cameras, dets["mediapipe-heatmaps"], cuts=((1, 2),), max_lag=3,
                 min_overlap=6)
    else:
        cut_sync(videos, cameras, dets["mediapipe-heatmaps"])
    if not args.skip_synthetic:
        synthetic_fusion(args.synthetic_frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
