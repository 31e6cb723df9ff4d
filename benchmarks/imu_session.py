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
- clock: error of the recovered offset (ms) and drift (ppm, with its standard error),
  the largest clock error over the clip and the error at its last frame (ms); goal: a
  quarter of a video frame (4.2 ms at 60 fps);
- calibration: per-sensor IMU-global-to-world heading error (median over the instants of
  the tracked heading against each instant's true rotation, heading drift and bias walk
  included) and limb-axis-in-sensor error (the observable part of the sensor-to-bone
  rotation), degrees; per sensor before (61-frame sliding window) and after (the
  state-space smoother) for the healthy sessions;
- MPJPE (mm) of PSM, ORPSM and ORPSM + reliability against the truth, on every
  ``--psm-every``-th frame, with each format's IMU directions;
- a long session (``--long-frames``, the clip played forward and back: 60 s by
  default) where the drift is observable, healthy and faulty, in ``--long-formats``.
  Total Capture's ``.sensors`` holds 60 Hz frames: its recording is the 100 Hz one
  slerped onto that grid (a 60 Hz instant next to a dropped reading stays missing).

    python benchmarks/imu_session.py [--quick] [--frames 500] [--long-frames 3600]
        [--formats csv,mvnx,sto,dot-csv,mt-txt,totalcapture] [--long-formats csv]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from imupose import ImuposeError, estimate
from imupose.formats import Bundle
from imupose.formats.imu import limb_sensors, load_sensor_map, read_imu
from imupose.geometry import cameras_to_arrays, crop_affine, project_points, root_box, scale_affine
from imupose.imu import ReliabilityConfig, reliability_from_poses, vector_angle_deg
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
from imupose.video import ImuRawConfig, imu_from_raw

FORMATS = ("csv", "mvnx", "sto", "dot-csv", "mt-txt", "totalcapture")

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


def _errors(imu, truth) -> dict:
    """Clock and calibration errors of one :func:`imu_from_raw` result against the truth."""
    from imupose.imu import rotation_angle_deg

    t = truth["video_times_s"]
    tau_true = float(truth["imu_offset_s"]) + (1 + float(truth["imu_drift"])) * t
    clock_err = imu.clock.imu_time(t) - tau_true
    # Against each frame's true rotation (heading drift and bias walk included).
    g_err = np.nanmedian(rotation_angle_deg(imu.world_from_global,
                                            truth["world_from_global_t"]), 0)  # (L,)
    a_err = vector_angle_deg(imu.calibration.limb_axis_in_sensor, truth["limb_axis_in_sensor"])
    healthy = truth["failure_mode"] == ""
    return {
        "offset_err_ms": 1e3 * (imu.clock.offset_s - float(truth["imu_offset_s"])),
        "drift_err_ppm": imu.clock.drift_ppm - 1e6 * float(truth["imu_drift"]),
        "drift_std_ppm": 1e6 * imu.clock.drift_std,
        "clock_max_err_ms": 1e3 * np.max(np.abs(clock_err)),
        "clock_end_err_ms": 1e3 * clock_err[-1],
        "global_sensor_deg": g_err, "healthy": healthy,
        "global_deg": float(np.median(g_err[healthy])),
        "global_max_deg": float(np.max(g_err[healthy])),
        "axis_deg": float(np.median(a_err[healthy])),
        "axis_max_deg": float(np.max(a_err[healthy])),
        "sensors_used": int(imu.clock.used.sum()),
    }


# The reliability before the vision-jitter threshold and the frozen gate (--previous).
PREVIOUS = ReliabilityConfig(spread_gain=0.0, stuck_speed_deg=None, noise_quantile=0.5,
                             noise_vision_deg=5.6, noise_scale_deg=3.0,
                             noise_threshold_deg=13.0, noise_softness_deg=1.5,
                             noise_sample_max_deg=None)


def run_case(name: str, config: SessionConfig, formats: list[str], psm_every: int,
             device: str, cache: str | None = None, compare_window: bool = False,
             previous: bool = False) -> list[dict]:
    t0 = time.time()
    session = build_session(config, progress=False)
    bundle = simulated_bundle(session, np.random.default_rng(config.seed + 100))
    truth = session.truth
    F = len(truth["joints_3d"])
    print(f"[{name}] session {F} frames, {session.recording.num_samples} IMU samples "
          f"({time.time() - t0:.0f} s); vision-only PSM on every frame ...", flush=True)
    t0 = time.time()
    # The vision pass does not depend on the IMU: one per motion (clip, frames, seed).
    key = Path(cache or ".") / f"psm_{config.clip}_{F}_{config.seed}_{int(config.loop)}.npy"
    if cache and key.exists():
        psm = np.load(key, allow_pickle=False)
    else:
        psm = estimate(bundle, "psm", device=device)["poses_3d"]
        if cache:
            Path(cache).mkdir(parents=True, exist_ok=True)
            np.save(key, psm)
    print(f"[{name}] PSM {time.time() - t0:.0f} s", flush=True)
    limbs = bundle.skeleton.imu_limb_indices
    sub = np.arange(0, F, psm_every)
    gt = truth["joints_3d"][sub]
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
            try:
                imu = imu_from_raw(rec, cols, psm, truth["video_times_s"], limbs)
            except ImuposeError as err:  # the honest outcome on too short a session
                print(f"[{name}] {fmt}: NOT ALIGNED ({err})", flush=True)
                continue
            row = {"case": name, "format": fmt, "frames": F, **_errors(imu, truth),
                   "sensors": [rec.sensors[c] for c in cols], "notes": imu.notes}
            row["seconds"] = time.time() - t0
            if fi == 0 and compare_window:
                # The previous heading tracking (a 61-frame sliding window), same clock stages.
                old = imu_from_raw(rec, cols, psm, truth["video_times_s"], limbs,
                                   ImuRawConfig(heading_smoothing=None))
                row["global_sensor_window_deg"] = _errors(old, truth)["global_sensor_deg"]
            b = replace(bundle.subset(sub), imu_limbs=np.array(bundle.skeleton.imu_limbs),
                        limb_dirs=imu.limb_dirs[sub])
            w = reliability_from_poses(imu.limb_dirs, psm, limbs)[sub]
            row["mpjpe_psm"] = mpjpe(psm[sub], gt)
            row["mpjpe_orpsm"] = mpjpe(estimate(b, "orpsm", device=device)["poses_3d"], gt)
            row["mpjpe_orpsm_rel"] = mpjpe(estimate(
                b, "orpsm", device=device, reliability=True, limb_weights=w)["poses_3d"], gt)
            if previous:
                w = reliability_from_poses(imu.limb_dirs, psm, limbs, PREVIOUS)[sub]
                row["mpjpe_orpsm_rel_prev"] = mpjpe(estimate(
                    b, "orpsm", device=device, reliability=True, limb_weights=w)["poses_3d"], gt)
            rows.append(row)
            print(f"[{name}] {fmt}: offset {row['offset_err_ms']:+.2f} ms, drift "
                  f"{row['drift_err_ppm']:+.1f} ppm, {row['seconds']:.0f} s", flush=True)
    return rows


def print_tables(rows: list[dict], psm_every: int) -> None:
    head = (f"{'case':<22} {'format':<12} {'offset ms':>9} {'drift ppm':>9} {'+-ppm':>6} "
            f"{'clock max ms':>12} {'end ms':>7} {'global deg':>13} {'axis deg':>11} {'used':>4}")
    print(head)
    for r in rows:
        print(f"{r['case']:<22} {r['format']:<12} {r['offset_err_ms']:+9.2f} "
              f"{r['drift_err_ppm']:+9.1f} {r['drift_std_ppm']:6.1f} {r['clock_max_err_ms']:12.2f} "
              f"{r['clock_end_err_ms']:+7.2f} {r['global_deg']:5.2f} / {r['global_max_deg']:5.2f} "
              f"{r['axis_deg']:4.2f} / {r['axis_max_deg']:4.2f} {r['sensors_used']:>4}")
    print(f"\nMPJPE (mm) on every {psm_every}th frame; 'rel - PSM': ORPSM + reliability "
          "minus vision-only")
    prev = any("mpjpe_orpsm_rel_prev" in r for r in rows)
    print(f"{'case':<22} {'format':<12} {'PSM':>7} {'ORPSM':>7} {'ORPSM+rel':>9} {'rel - PSM':>9}"
          + (f" {'previous rel':>12}" if prev else ""))
    for r in rows:
        print(f"{r['case']:<22} {r['format']:<12} {r['mpjpe_psm']:7.1f} {r['mpjpe_orpsm']:7.1f} "
              f"{r['mpjpe_orpsm_rel']:9.1f} {r['mpjpe_orpsm_rel'] - r['mpjpe_psm']:+9.1f}"
              + (f" {r['mpjpe_orpsm_rel_prev']:12.1f}" if "mpjpe_orpsm_rel_prev" in r else ""))
    for r in rows:
        if "global_sensor_window_deg" not in r:
            continue
        print(f"\nheading (IMU-global-to-world) error per sensor, median over the instants, "
              f"{r['case']} ({r['frames']} frames, {r['format']}): before = 61-frame sliding "
              "window, after = state-space smoother (degrees)")
        print(f"{'sensor':<10} {'before':>7} {'after':>7}")
        for n, b, a, h in zip(r["sensors"], r["global_sensor_window_deg"],
                              r["global_sensor_deg"], r["healthy"], strict=True):
            print(f"{n:<10} {b:7.2f} {a:7.2f}" + ("" if h else "  (failing sensor)"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="150 frames, two formats, no long case")
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--long-frames", type=int, default=3600,
                    help="frames of the long session (drift; the clip plays forward and back; "
                    "0: none)")
    ap.add_argument("--formats", default=",".join(FORMATS))
    ap.add_argument("--only-long", action="store_true", help="the long sessions only")
    ap.add_argument("--long-formats", default="csv",
                    help="formats of the long session (they differ only by number precision)")
    ap.add_argument("--psm-every", type=int, default=4, help="MPJPE on every N-th frame")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--cache", help="folder keeping the vision-only PSM poses between runs")
    ap.add_argument("--previous", action="store_true", help="also ORPSM + the previous "
                    "reliability (no vision-jitter threshold, no frozen-sensor gate)")
    args = ap.parse_args()
    frames = 150 if args.quick else args.frames
    formats = ["csv", "mvnx"] if args.quick else args.formats.split(",")
    base = SessionConfig(clip="002_07", frames=frames, render=False, imu_rate_hz=100.0,
                         imu_offset_s=2.345, imu_drift_ppm=80.0, seed=args.seed)
    faulty = {"flip_sensor": 4, "stuck_sensor": 1, "dropout": 0.2}
    cases = [] if args.only_long else [
        ("healthy", base, True, formats),
        ("flip+stuck+20% drop", replace(base, **faulty), False, formats)]
    if args.long_frames and not args.quick:
        long = replace(base, frames=args.long_frames, loop=True)
        lf = args.long_formats.split(",")
        cases += [(f"long {args.long_frames} healthy", long, True, lf),
                  (f"long {args.long_frames} faulty", replace(long, **faulty), False, lf)]
    rows = []
    for name, cfg, compare, fmts in cases:
        rows += run_case(name, cfg, fmts, args.psm_every, args.device, args.cache, compare,
                         args.previous)
    fps = 60.0
    print(f"\nclip 002_07 at {fps:g} fps (quarter frame = {250 / fps:.1f} ms; the long "
          "sessions play it forward and back), IMU 100 Hz, offset 2.345 s, drift +80 ppm. "
          "'drift ppm': error of the estimate (-80 = not estimated); '+-ppm': its standard "
          "error; 'end ms': clock error at the last frame; calibration errors over the "
          "healthy sensors (median / max over sensors of the per-sensor median)")
    print_tables(rows, args.psm_every)
    for r in rows:
        drift = [n for n in r["notes"] if "drift" in n]
        if drift and r["format"] == formats[0]:
            print(f"[{r['case']}] {drift[0]}")


if __name__ == "__main__":
    main()
