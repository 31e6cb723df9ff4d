"""Raw IMU sessions: clock alignment, calibration from video, ORPSM, per IMU file format.

Held-out synthetic sessions (:mod:`imupose.synthetic.session`, test clip ``002_07``, a
ring of 4 cameras) with the IMU on its own clock (100 Hz, offset 2.345 s, drift +80 ppm,
unknown mountings and per-sensor headings, the realistic noise model: 1.5 deg white,
bias walk, 3 deg/min heading drift, 1 % dropouts), and the same session with one sensor
flipped (L_UpArm), one stuck (R_LowLeg) from 40 % of the video on and 20 % of the
readings dropped. Each recording is written in every format of ``--formats`` with the
writers of :mod:`imupose.formats.imu`, read back with ``read_imu`` and processed by the
stages of ``imupose video --imu-raw`` (:func:`imupose.video.imu_raw.imu_from_raw`):

- the vision-only pass is PSM on heatmaps simulated at the true 2D joints
  (:mod:`imupose.synthetic.heatmap_sim`, the paper's SimpleBaseline statistics) of every
  video frame; rendering and a 2D network are left out here because they cost minutes per
  hundred frames on a CPU (``imupose video --backend imupose`` on a rendered session runs
  the same stages, see docs);
- clock: error of the recovered offset (ms) and drift (ppm), and the largest clock error
  over the clip (ms); goal: a quarter of a video frame (4.2 ms at 60 fps);
- calibration: per-sensor IMU-global-to-world heading error (median over the instants of
  the tracked heading) and limb-axis-in-sensor error (the observable part of the
  sensor-to-bone rotation), degrees;
- MPJPE (mm) of PSM, ORPSM and ORPSM + reliability against the truth, on every
  ``--psm-every``-th frame (ORPSM with the first format's IMU directions: the formats
  differ only by their number precision).

    python benchmarks/imu_session.py [--quick] [--frames 500] [--formats csv,mvnx,sto,dot-csv]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from imupose import estimate
from imupose.formats import Bundle
from imupose.formats.imu import limb_sensors, load_sensor_map, read_imu
from imupose.geometry import cameras_to_arrays, crop_affine, project_points, root_box, scale_affine
from imupose.imu import reliability_from_poses, vector_angle_deg
from imupose.metrics import mpjpe
from imupose.synthetic import (
    BodyShape,
    SessionConfig,
    build_session,
    joint_visibility,
    sensor_map_yaml,
    simulate_heatmaps,
    write_recording,
)
from imupose.video import imu_from_raw

IMAGE = (256, 256)
HEATMAP = (64, 64)


def simulated_bundle(session, rng: np.random.Generator) -> Bundle:
    """The session's frames as a bundle of simulated heatmaps in root-box crops."""
    from imupose.skeleton import TOTALCAPTURE16 as skeleton

    joints = session.truth["joints_3d"]  # (F, J, 3)
    rig = cameras_to_arrays(session.cameras)
    K, dist, R, t = rig["K"], rig["dist"], rig["R"], rig["t"]
    sizes = np.array([c.image_size for c in session.cameras])
    uv = project_points(joints[:, None], K, dist, R, t)  # (F, V, J, 2)
    centre, box = root_box(joints[:, None, skeleton.root], K, R, t, 2000.0)
    hm_from_image = scale_affine(crop_affine(centre, box, IMAGE), IMAGE, HEATMAP)
    vis = joint_visibility(joints, K, dist, R, t, BodyShape(), skeleton, 10.0)
    vis &= np.all((uv >= -0.5) & (uv <= sizes[None, :, None] - 0.5), -1)
    hm_pts = np.einsum("nvab,nvjb->nvja", hm_from_image[..., :2], uv) \
        + hm_from_image[:, :, None, :, 2]
    z = np.einsum("vab,njb->nvja", R, joints)[..., 2] + t[None, :, None, 2]
    focal = 0.5 * (K[:, 0, 0] + K[:, 1, 1])
    scale = np.hypot(hm_from_image[..., 0, 0], hm_from_image[..., 1, 0])
    px_per_mm = scale[..., None] * focal[None, :, None] / z
    heatmaps = simulate_heatmaps(hm_pts, vis, px_per_mm, skeleton=skeleton, size=HEATMAP,
                                 rng=rng).astype(np.float32)
    return Bundle.from_cameras(skeleton, heatmaps, session.cameras, hm_from_image,
                               joints_3d=joints, frame_ids=np.arange(len(joints)))


def run_case(name: str, config: SessionConfig, formats: list[str], psm_every: int,
             device: str, cache: str | None = None) -> list[dict]:
    t0 = time.time()
    session = build_session(config, progress=False)
    bundle = simulated_bundle(session, np.random.default_rng(config.seed + 100))
    truth = session.truth
    F = len(truth["joints_3d"])
    print(f"[{name}] session {F} frames, {session.recording.num_samples} IMU samples "
          f"({time.time() - t0:.0f} s); vision-only PSM on every frame ...", flush=True)
    t0 = time.time()
    # The vision pass does not depend on the IMU: one per motion (clip, frames, seed).
    key = Path(cache or ".") / f"psm_{config.clip}_{F}_{config.seed}.npy"
    if cache and key.exists():
        psm = np.load(key, allow_pickle=False)
    else:
        psm = estimate(bundle, "psm", device=device)["poses_3d"]
        if cache:
            Path(cache).mkdir(parents=True, exist_ok=True)
            np.save(key, psm)
    print(f"[{name}] PSM {time.time() - t0:.0f} s", flush=True)
    limbs = bundle.skeleton.imu_limb_indices
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        map_path = Path(tmp) / "sensor_map.yaml"
        map_path.write_text(sensor_map_yaml(session.sensor_map))
        sensor_map = load_sensor_map(map_path)
        for fi, fmt in enumerate(formats):
            t0 = time.time()
            paths = write_recording(Path(tmp) / fmt, session.recording, fmt)
            rec = read_imu(paths[0] if len(paths) == 1 else paths)
            cols = limb_sensors(rec, sensor_map, bundle.skeleton).index
            imu = imu_from_raw(rec, cols, psm, truth["video_times_s"], limbs)
            tau_true = float(truth["imu_offset_s"]) + (1 + float(truth["imu_drift"])) \
                * truth["video_times_s"]
            from imupose.imu import rotation_angle_deg

            g_err = np.nanmedian(rotation_angle_deg(imu.world_from_global,
                                                    truth["world_from_global"][None]), 0)
            a_err = vector_angle_deg(imu.calibration.limb_axis_in_sensor,
                                     truth["limb_axis_in_sensor"])
            healthy = truth["failure_mode"] == ""
            row = {
                "case": name, "format": fmt,
                "offset_err_ms": 1e3 * (imu.clock.offset_s - float(truth["imu_offset_s"])),
                "drift_err_ppm": imu.clock.drift_ppm - 1e6 * float(truth["imu_drift"]),
                "clock_max_err_ms": 1e3 * np.max(np.abs(imu.clock.imu_time(
                    truth["video_times_s"]) - tau_true)),
                "global_deg": float(np.median(g_err[healthy])),
                "global_max_deg": float(np.max(g_err[healthy])),
                "axis_deg": float(np.median(a_err[healthy])),
                "axis_max_deg": float(np.max(a_err[healthy])),
                "sensors_used": int(imu.clock.used.sum()), "seconds": time.time() - t0,
            }
            if fi == 0:
                sub = np.arange(0, F, psm_every)
                b = replace(bundle.subset(sub), imu_limbs=np.array(bundle.skeleton.imu_limbs),
                            limb_dirs=imu.limb_dirs[sub])
                w = reliability_from_poses(imu.limb_dirs, psm, limbs)[sub]
                gt = truth["joints_3d"][sub]
                row["mpjpe_psm"] = mpjpe(psm[sub], gt)
                row["mpjpe_orpsm"] = mpjpe(estimate(b, "orpsm", device=device)["poses_3d"],
                                              gt)
                row["mpjpe_orpsm_rel"] = mpjpe(estimate(
                    b, "orpsm", device=device, reliability=True, limb_weights=w)["poses_3d"], gt)
            rows.append(row)
            print(f"[{name}] {fmt}: offset {row['offset_err_ms']:+.2f} ms, "
                  f"{row['seconds']:.0f} s", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="150 frames, two formats")
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--formats", default="csv,mvnx,sto,dot-csv,mt-txt")
    ap.add_argument("--psm-every", type=int, default=4, help="MPJPE on every N-th frame")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--cache", help="folder keeping the vision-only PSM poses between runs")
    args = ap.parse_args()
    frames = 150 if args.quick else args.frames
    formats = ["csv", "mvnx"] if args.quick else args.formats.split(",")
    base = SessionConfig(clip="002_07", frames=frames, render=False, imu_rate_hz=100.0,
                         imu_offset_s=2.345, imu_drift_ppm=80.0, seed=args.seed)
    cases = [("healthy", base),
             ("flip+stuck+20% drop", replace(base, flip_sensor=4, stuck_sensor=1,
                                             dropout=0.2))]
    rows = []
    for name, cfg in cases:
        rows += run_case(name, cfg, formats, args.psm_every, args.device, args.cache)
    fps = 60.0
    print(f"\nclip 002_07, {frames} frames at {fps:g} fps (quarter frame = "
          f"{250 / fps:.1f} ms), IMU 100 Hz, offset 2.345 s, drift +80 ppm; calibration "
          "errors over the healthy sensors (median / max)")
    head = (f"{'case':<20} {'format':<8} {'offset ms':>9} {'drift ppm':>9} {'clock max ms':>12} "
            f"{'global deg':>12} {'axis deg':>11} {'used':>4}")
    print(head)
    for r in rows:
        print(f"{r['case']:<20} {r['format']:<8} {r['offset_err_ms']:+9.2f} "
              f"{r['drift_err_ppm']:+9.1f} {r['clock_max_err_ms']:12.2f} "
              f"{r['global_deg']:5.2f} / {r['global_max_deg']:5.2f} "
              f"{r['axis_deg']:4.2f} / {r['axis_max_deg']:4.2f} {r['sensors_used']:>4}")
    print(f"\nMPJPE (mm) on every {args.psm_every}th frame, IMU directions from the "
          f"{formats[0]} recording")
    print(f"{'case':<20} {'PSM':>7} {'ORPSM':>7} {'ORPSM+rel':>9}")
    for r in rows:
        if "mpjpe_psm" in r:
            print(f"{r['case']:<20} {r['mpjpe_psm']:7.1f} {r['mpjpe_orpsm']:7.1f} "
                  f"{r['mpjpe_orpsm_rel']:9.1f}")


if __name__ == "__main__":
    main()
