"""Extrinsics from the person: the Pose2Sim demo against Qualisys, synthetic rigs against truth.

    python benchmarks/calibrate_person.py [--data DIR] [--cache LANDMARKS.npz]
        [--height-mm 1720] [--skip-real] [--skip-synthetic]

(1) Real: the four Pose2Sim demo videos (100 frames, 60 fps), MediaPipe Pose (the optional
    extra, run once; the 33 landmarks per frame are cached in ``--cache``) and the intrinsics
    of ``Calib.qca.txt``. :func:`imupose.calibrate.person.extrinsics_from_person` calibrates
    the extrinsics from the person, for two keypoint sets (the repository's totalcapture16
    mapping of the landmarks and MediaPipe's 33 landmarks as they come) and two sets of
    time offsets (the offsets known for the demo, -1 +4 -1, and those found without any
    calibration by :func:`~imupose.calibrate.person_sync.offsets_from_essential`). Printed: per
    camera, the centre (mm) and orientation (deg) differences from Qualisys after a
    similarity alignment of the camera centres, and the reprojection error of the person
    triangulated (left/right swaps fixed, confidence-weighted DLT) with our calibration and
    with Qualisys'.
(2) Synthetic: people from the repository's synthetic world (the shipped CMU clip 006_03,
    a forward dribble, placed in the real Human3.6M S9 rig and in a 6-camera ring, projected
    through the known cameras), pixel noise 0 / 1 / 2 / 5 px plus 10 % dropped keypoints
    and 2 % wild detections: errors against the truth after the similarity alignment, the
    scale error, and the errors of the floor frame (up direction, floor height).

BLAS threads are pinned to one (below) because the bundle adjustment's vector products
are small: on a loaded machine threaded BLAS was 5-7x slower here.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from imupose.calibrate import (  # noqa: E402
    compare_rigs,
    extrinsics_from_person,
    limb_lengths,
    offsets_from_essential,
)
from imupose.detect import LANDMARK_NAMES, landmarks_to_skeleton  # noqa: E402
from imupose.formats.calibration import read_calibration  # noqa: E402
from imupose.geometry import (  # noqa: E402
    Rig,
    cameras_to_arrays,
    project_points,
    reprojection_error,
)
from imupose.skeleton import TOTALCAPTURE16, Skeleton  # noqa: E402
from imupose.video import (  # noqa: E402
    aligned_frames,
    apply_swaps,
    find_swaps,
    format_table,
)

DEFAULT_DATA = Path(__file__).resolve().parents[1] / "data" / "real" / "pose2sim-demo"
KNOWN_OFFSETS = (0, -1, 4, -1)  # cam02..04 against cam01 (data README)

# MediaPipe's 33 landmarks as a skeleton: the limb joints get the repository's names (so the
# height prior, the floor and the left/right swap fix find them), the other landmarks hang
# off the nose / wrists / ankles (their limbs are never used for the scale).
_SHORT = {11: "lshoulder", 12: "rshoulder", 13: "lelbow", 14: "relbow", 15: "lwrist",
          16: "rwrist", 23: "lhip", 24: "rhip", 25: "lknee", 26: "rknee", 27: "lankle",
          28: "rankle"}
_PARENT = {0: -1, **{i: 0 for i in range(1, 13)}, 13: 11, 14: 12, 15: 13, 16: 14,
           17: 15, 19: 15, 21: 15, 18: 16, 20: 16, 22: 16, 23: 11, 24: 12, 25: 23, 26: 24,
           27: 25, 28: 26, 29: 27, 31: 27, 30: 28, 32: 28}
MEDIAPIPE33 = Skeleton("mediapipe33", tuple(_SHORT.get(i, n) for i, n in
                                            enumerate(LANDMARK_NAMES)),
                       tuple(_PARENT[i] for i in range(33)))


# --------------------------------------------------------------------------- real data


def mediapipe_landmarks(videos: list[Path], cache: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per video ``(T, 33, 2)`` pixels and ``(T, 33)`` visibilities (cached in ``cache``)."""
    if os.path.isfile(cache):
        with np.load(cache, allow_pickle=False) as z:
            return [(z[f"landmarks_{v}"], z[f"visibility_{v}"]) for v in range(len(videos))]
    from tqdm import tqdm

    from imupose.detect import MediaPipeBackend
    from imupose.video import probe_video, read_frames

    out, t0, n = [], time.perf_counter(), 0
    for path in videos:
        info = probe_video(path)
        backend = MediaPipeBackend()  # fresh tracking per video, raw (unsmoothed) landmarks
        xy, vis = [], []
        for frame in tqdm(read_frames(path), total=info.num_frames, desc=f"MediaPipe "
                          f"{path.name}", unit="frame"):
            a, b = backend.landmarks(frame)
            xy.append(a)
            vis.append(b)
        backend.close()
        out.append((np.stack(xy), np.stack(vis)))
        n += info.num_frames
    print(f"MediaPipe: {n} frames in {time.perf_counter() - t0:.1f} s")
    tmp = f"{cache}.tmp.npz"
    np.savez_compressed(tmp, **{f"{k}_{v}": a for v, (xy, vis) in enumerate(out)
                                for k, a in (("landmarks", xy), ("visibility", vis))})
    os.replace(tmp, cache)
    return out


def keypoint_set(landmarks, name: str):
    """``(skeleton, per-view (T, J, 2) tracks, per-view (T, J) scores)``."""
    if name == "mediapipe33":
        return MEDIAPIPE33, [xy for xy, _ in landmarks], [vis for _, vis in landmarks]
    tracks, scores = zip(*(landmarks_to_skeleton(xy, vis) for xy, vis in landmarks))
    return TOTALCAPTURE16, list(tracks), list(scores)


def synchronised(tracks, scores, offsets):
    """``(V, N, J, 2)`` and ``(V, N, J)`` at the instants every view has."""
    frames = aligned_frames(np.asarray(offsets), [len(x) for x in tracks])  # (N, V)
    pts = np.stack([x[frames[:, v]] for v, x in enumerate(tracks)])
    sc = np.stack([s[frames[:, v]] for v, s in enumerate(scores)])
    return pts, sc


def triangulated_reprojection(pts, sc, rig, skeleton, min_score=0.5):
    """Per view median / p90 reprojection px of the person triangulated with ``rig``
    (swaps fixed against it, confidence-weighted DLT of the keypoints >= ``min_score``)."""
    x = pts.transpose(1, 0, 2, 3)  # (N, V, J, 2)
    c = sc.transpose(1, 0, 2)
    swaps = find_swaps(x, c, rig, skeleton, min_confidence=min_score)
    x, c = apply_swaps(x, swaps, skeleton), apply_swaps(c, swaps, skeleton)
    w = np.where(c >= min_score, c, 0.0)
    X = rig.triangulate(x, w)  # (N, J, 3)
    err = reprojection_error(X, x, rig.K, rig.dist, rig.R, rig.t)  # (N, V, J)
    out = []
    for v in range(x.shape[1]):
        e = err[:, v][(w[:, v] > 0) & np.isfinite(err[:, v])]
        out.append((float(np.median(e)), float(np.percentile(e, 90)), int(e.size)))
    return out


def run_real(args) -> None:
    data = Path(args.data)
    videos = sorted((data / "videos").glob("cam*.mp4"))
    ref = read_calibration(data / "Calib.qca.txt")  # the Qualisys rig
    names = list(ref.names)
    if [p.stem for p in videos] != names:
        raise SystemExit(f"videos {[p.stem for p in videos]} do not match cameras {names}")
    sizes = ref.image_size
    try:
        landmarks = mediapipe_landmarks(videos, args.cache)
    except ImportError as e:  # the optional extra (docs/video.md)
        print(f"real data skipped: {e}")
        return
    print("# (1) Pose2Sim demo: extrinsics from the person vs Qualisys\n")
    print(f"intrinsics: Calib.qca.txt; scale prior: height {args.height_mm:g} mm "
          "(the subject's height is not given with the data; the similarity alignment "
          "takes the scale out and its factor is printed)\n")
    rows, reproj = [], []
    # Sync from the 16 limb and trunk joints: the 33 landmarks add face and hand points that
    # MediaPipe also places, unreliably, when they are hidden, which blurs the fit per lag.
    _, tracks, scores = keypoint_set(landmarks, "totalcapture16")
    found, table = offsets_from_essential(tracks, scores, ref.K, ref.dist, max_lag=10)
    lags = np.arange(-10, 11)
    print("offsets from the essential-matrix fit (median Sampson px; lags -10..10):")
    for v in range(1, len(names)):
        print(f"  {names[v]} {found[v]:+d} ({table[v, lags == found[v]][0]:.2f} px; at the known "
              f"{KNOWN_OFFSETS[v]:+d}: {table[v, lags == KNOWN_OFFSETS[v]][0]:.2f} px)   "
              + " ".join(f"{x:.1f}" for x in table[v]))
    for kp in ("totalcapture16", "mediapipe33"):
        skeleton, tracks, scores = keypoint_set(landmarks, kp)
        for label, offsets in (("known", KNOWN_OFFSETS), ("essential", tuple(found))):
            pts, sc = synchronised(tracks, scores, offsets)
            t0 = time.perf_counter()
            res = extrinsics_from_person(pts, sc, ref.K, ref.dist, sizes,
                                         skeleton=skeleton, height_mm=args.height_mm,
                                         names=names, progress=True)
            secs = time.perf_counter() - t0
            err = compare_rigs(res.R, res.t, ref.R, ref.t)
            ours = Rig(ref.names, ref.K, ref.dist, res.R, res.t, ref.image_size)
            tri_ours = triangulated_reprojection(pts, sc, ours, skeleton)
            tri_q = triangulated_reprojection(pts, sc, ref, skeleton)
            off = " ".join(f"{o:+d}" for o in offsets[1:])
            for v, n in enumerate(names):
                rows.append({"keypoints": kp, "offsets": f"{label} {off}", "camera": n,
                             "centre_mm": float(err.center_mm[v]),
                             "angle_deg": float(err.angle_deg[v]),
                             "scale": f"{err.scale:.3f}", "ba_median_px":
                             float(res.cameras[v].median_px), "seconds": f"{secs:.0f}"})
                reproj.append({"keypoints": kp, "offsets": f"{label} {off}", "camera": n,
                               "ours_median_px": tri_ours[v][0], "ours_p90_px": tri_ours[v][1],
                               "qualisys_median_px": tri_q[v][0],
                               "qualisys_p90_px": tri_q[v][1], "count": tri_q[v][2]})
            print(f"  {kp}, {label} offsets {off}: centre "
                  f"{err.center_mm.min():.0f}-{err.center_mm.max():.0f} mm, orientation "
                  f"{err.angle_deg.min():.2f}-{err.angle_deg.max():.2f} deg "
                  f"({secs:.0f} s)")
    print("\n## Camera centre / orientation vs Qualisys after a similarity alignment "
          "(scale: Qualisys mm per our mm)")
    print(format_table(rows, ["keypoints", "offsets", "camera", "centre_mm", "angle_deg",
                              "scale", "ba_median_px", "seconds"], "{:.2f}"))
    print("\n## Reprojection of the triangulated person (swaps fixed, weighted DLT, "
          "keypoints with score >= 0.5): our calibration vs Qualisys'")
    print(format_table(reproj, ["keypoints", "offsets", "camera", "ours_median_px",
                                "ours_p90_px", "qualisys_median_px", "qualisys_p90_px",
                                "count"], "{:.2f}"))
    print("\nanchor: Pose2Sim's calibration from clicked scene points differs from Qualisys "
          "by 54-144 mm and 0.9-2.7 deg; goal <= 50 mm and <= 1 deg\n")


# --------------------------------------------------------------------------- synthetic


def synthetic_person(rig_spec: str, frames: int, seed: int):
    """``(cameras, (T, J, 3) world mm)``: a shipped CMU clip placed in the rig."""
    from imupose.formats import load_motion
    from imupose.synthetic import PlacementConfig, capture_center, make_rig, place_motion

    cams = make_rig(rig_spec)
    clip = Path(__file__).resolve().parents[1] / "src" / "imupose" / "assets" / "mocap" / \
        "006_03.bvh"
    motion = load_motion(clip)
    placed = place_motion(motion, capture_center(cams), PlacementConfig(),
                          np.random.default_rng(seed))
    step = max(1, len(placed.joints) // frames)
    return cams, placed.joints[::step][:frames]


def run_synthetic(args) -> None:
    print("# (2) Synthetic rigs with known truth (CMU clip 006_03 'basketball - forward "
          "dribble', every k-th frame, limb-length prior = the clip's true lengths)\n")
    rows = []
    skeleton = TOTALCAPTURE16
    for rig_spec in ("h36m:S9", "ring:6"):
        cams, X = synthetic_person(rig_spec, args.frames, seed=0)
        rig = cameras_to_arrays(cams)
        sizes = np.array([c.image_size for c in cams])
        V, T, J = len(cams), len(X), skeleton.num_joints
        uv = project_points(X.reshape(1, -1, 3), rig["K"], rig["dist"], rig["R"],
                            rig["t"]).reshape(V, T, J, 2)
        lengths = limb_lengths(X, skeleton)
        prior = {skeleton.joint_names[j]: lengths[j] for j in range(J) if j != skeleton.root}
        for noise in (0.0, 1.0, 2.0, 5.0):
            rng = np.random.default_rng(int(noise * 10) + 1)
            pts = uv + rng.normal(0, noise, uv.shape)
            if noise > 0:  # dropouts and wild detections on top of the noise
                pts[rng.random(uv.shape[:3]) < 0.10] = np.nan
                wild = rng.random(uv.shape[:3]) < 0.02
                pts[wild] = rng.uniform(0, 1, (int(wild.sum()), 2)) * sizes[
                    np.nonzero(wild)[0]]
            t0 = time.perf_counter()
            res = extrinsics_from_person(pts, np.ones(uv.shape[:3]), rig["K"], rig["dist"],
                                         sizes, skeleton=skeleton, limb_lengths_mm=prior)
            secs = time.perf_counter() - t0
            err = compare_rigs(res.R, res.t, rig["R"], rig["t"])
            Q = np.mean([res.R[v].T @ rig["R"][v] for v in range(V)], axis=0)  # truth->ours
            up = Q @ np.array([0.0, 0.0, 1.0])
            up_deg = float(np.degrees(np.arccos(np.clip(up[2] / np.linalg.norm(up), -1, 1))))
            # floor: our z of the true floor's points = height error of the floor plane
            floor_mm = float(np.nanmedian(res.points_3d[..., 2] - X[..., 2]))
            rows.append({"rig": rig_spec, "views": V, "frames": T, "noise_px": noise,
                         "centre_mean_mm": float(err.center_mm.mean()),
                         "centre_max_mm": float(err.center_mm.max()),
                         "angle_mean_deg": float(err.angle_deg.mean()),
                         "angle_max_deg": float(err.angle_deg.max()),
                         "scale_err_pct": 100 * abs(1 / err.scale - 1),
                         "up_err_deg": up_deg, "floor_err_mm": floor_mm,
                         "rms_px": float(np.nanmean(res.rms_px)),
                         "outliers": res.outliers, "seconds": secs})
    print(format_table(rows, ["rig", "views", "frames", "noise_px", "centre_mean_mm",
                              "centre_max_mm", "angle_mean_deg", "angle_max_deg",
                              "scale_err_pct", "up_err_deg", "floor_err_mm", "rms_px",
                              "outliers", "seconds"], "{:.2f}"))
    print("(noise > 0 also drops 10 % of the keypoints and replaces 2 % by uniformly random "
          "pixels; floor_err_mm: median z of the reconstructed joints minus their true z)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DEFAULT_DATA))
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir())
                                           / "imupose_pose2sim_mediapipe33.npz"),
                    help="MediaPipe landmarks of the demo videos (written on the first run)")
    ap.add_argument("--height-mm", type=float, default=1720.0)
    ap.add_argument("--frames", type=int, default=100, help="synthetic frames per rig")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-synthetic", action="store_true")
    args = ap.parse_args(argv)
    if not args.skip_real:
        run_real(args)
    if not args.skip_synthetic:
        run_synthetic(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
