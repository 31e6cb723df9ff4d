"""The ``--imu-raw`` path on REAL footage: the Pose2Sim demo videos with a SIMULATED suit.

There is no IMU recording of the Pose2Sim demo (``data/real/pose2sim-demo``: four real
60 fps videos, a Qualisys calibration, no 3D truth). To run the whole raw-IMU path on real
video the recording is made up from the video itself:

1. a vision-only pass, ``imupose video Calib.qca.txt videos/*.mp4 --backend mediapipe
   --method psm`` (a subprocess; BlazePose, the optional ``mediapipe`` extra);
2. its poses smoothed over time (Gaussian, ``--smooth-frames`` sigma), and per IMU limb a
   bone frame: x along the limb, y the body's forward direction (from the hips, or the
   shoulders for the arms, and the world up) made orthogonal to it;
3. those bones sampled on an IMU's own clock (100 Hz, offset ``--imu-offset``, no drift:
   the clip lasts 1.6 s) and turned into sensor readings by
   :func:`imupose.imu.simulate_imus` (random sensor-to-bone mountings and per-sensor
   headings, the realistic noise model: 1.5 deg white, bias walk, heading drift, 1 %
   dropouts), written by the session writer (:func:`imupose.synthetic.write_recording`) in
   each format of ``--formats`` with the sensor map;
4. the real command, ``imupose video ... --backend mediapipe --imu-raw FILE --imu-map
   MAP --imu-calibration OUT/suit.json`` (the clock estimated; and again with the offset
   given, ``--imu-offset``, when the estimate fails or to compare), per format.

Printed: the recovered clock offset and the calibration errors against what step 3 drew
(heading: median over the instants of the tracked IMU-global-to-world rotation; limb axis
in sensor coordinates), and how ORPSM (+ reliability) moves the poses from the vision-only
pass: mean joint displacement, the median reprojection error of both, the limb-length
spread of both. The IMU data are simulated FROM the vision pass, so an "error" of ORPSM
against the smoothed vision poses is circular (printed as such, not as accuracy).

    python benchmarks/pose2sim_imu.py [--quick] [--formats mvnx,csv,sto] [--cache DIR]

Needs the ``mediapipe`` extra (docs/video.md); the first run takes minutes on a CPU.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

from imupose.formats.imu import ImuRecording
from imupose.imu import (
    REALISTIC_NOISE,
    axis_angle_to_quat_wxyz,
    quat_conjugate,
    quat_rotate,
    quat_wxyz_to_matrix,
    rotation_angle_deg,
    simulate_imus,
    vector_angle_deg,
)
from imupose.skeleton import TOTALCAPTURE16 as SKELETON
from imupose.synthetic import sensor_map_yaml, write_recording

sys.path.insert(0, str(Path(__file__).resolve().parent))
from imu_session_video import run_imupose  # noqa: E402  (the one subprocess runner)

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "real" / "pose2sim-demo"
UP = np.array([0.0, 0.0, 1.0])  # Qualisys world: z up (checked on the poses below)
RATE_HZ = 100.0
# Total Capture's sensor names of the eight IMU limbs (the default sensor map's)
NAMES = {("rhip", "rknee"): "R_UpLeg", ("rknee", "rankle"): "R_LowLeg",
         ("lhip", "lknee"): "L_UpLeg", ("lknee", "lankle"): "L_LowLeg",
         ("lshoulder", "lelbow"): "L_UpArm", ("lelbow", "lwrist"): "L_LowArm",
         ("rshoulder", "relbow"): "R_UpArm", ("relbow", "rwrist"): "R_LowArm"}


VIDEOS = sorted(str(p) for p in (DATA / "videos").glob("cam*.mp4"))


def _video_args(out: Path) -> list[str]:
    return ["video", str(DATA / "Calib.qca.txt"), *VIDEOS, "--backend", "mediapipe",
            "--no-overlay", "--no-progress", "--threads", "1", "-o", str(out)]


def _first_frames(videos: list[str], n: int, folder: Path) -> list[str]:
    """The first ``n`` frames of each video, re-encoded into ``folder`` (``--quick``)."""
    import cv2

    out = []
    for v in videos:
        cap = cv2.VideoCapture(v)
        fps = cap.get(cv2.CAP_PROP_FPS)
        path = folder / Path(v).name
        writer = None
        for _ in range(n):
            ok, img = cap.read()
            if not ok:
                break
            if writer is None:
                h, w = img.shape[:2]
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
            writer.write(img)
        cap.release()
        writer.release()
        out.append(str(path))
    return out


def _fill(x: np.ndarray) -> np.ndarray:
    """``x`` ``(N, ...)`` with NaN rows linearly interpolated over time (per column)."""
    flat = x.reshape(len(x), -1).copy()
    t = np.arange(len(x))
    for c in range(flat.shape[1]):
        ok = np.isfinite(flat[:, c])
        if ok.sum() >= 2:
            flat[:, c] = np.interp(t, t[ok], flat[ok, c])
    return flat.reshape(x.shape)


def bone_frames(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bone -> world rotations ``(N, L, 3, 3)`` and limb directions ``(N, L, 3)`` of the
    IMU limbs of ``poses`` ``(N, J, 3)`` (module doc, step 2)."""
    idx = SKELETON.joint_names.index
    hips = poses[:, idx("lhip")] - poses[:, idx("rhip")]
    shoulders = poses[:, idx("lshoulder")] - poses[:, idx("rshoulder")]
    R, dirs = [], []
    for p, c in SKELETON.imu_limbs:
        x = poses[:, idx(c)] - poses[:, idx(p)]
        x /= np.linalg.norm(x, axis=-1, keepdims=True)
        across = shoulders if "shoulder" in p or "elbow" in p else hips
        fwd = np.cross(across, UP)
        fwd /= np.linalg.norm(fwd, axis=-1, keepdims=True)
        y = fwd - np.sum(fwd * x, -1, keepdims=True) * x
        y /= np.linalg.norm(y, axis=-1, keepdims=True)
        R.append(np.stack((x, y, np.cross(x, y)), axis=-1))  # columns: bone axes in world
        dirs.append(x)
    return np.stack(R, 1), np.stack(dirs, 1)


def simulate_recording(poses: np.ndarray, times: np.ndarray, offset_s: float, seed: int):
    """The suit's recording on its own clock and the truth of its clock and calibration."""
    tau = np.arange(int(np.ceil((offset_s + times[0]) * RATE_HZ)),
                    int(np.floor((offset_s + times[-1]) * RATE_HZ)) + 1) / RATE_HZ
    t = tau - offset_s  # video time of each sample
    at = np.stack([np.stack([np.interp(t, times, poses[:, j, k]) for k in range(3)], -1)
                   for j in range(poses.shape[1])], 1)  # (T, J, 3) smoothed, interpolated
    R, dirs = bone_frames(at)
    imu = simulate_imus(R, dirs, 1.0 / RATE_HZ, REALISTIC_NOISE, np.random.default_rng(seed),
                        up=UP)
    names = tuple(NAMES[tuple(limb)] for limb in SKELETON.imu_limbs)
    rec = ImuRecording(times_s=tau, sensors=names, quat_wxyz=imu.quats, rate_hz=RATE_HZ,
                       frame="ENU", source="simulated from the Pose2Sim demo's vision pass",
                       format="synthetic")
    cal = imu.calibration
    s2b = cal.sensor_to_bone
    truth = {"sensors": names, "offset_s": offset_s,
             "world_from_global": quat_wxyz_to_matrix(axis_angle_to_quat_wxyz(
                 np.broadcast_to(UP, (len(names), 3)), cal.heading)),
             "limb_axis_in_sensor": quat_rotate(quat_conjugate(s2b), cal.limb_in_bone)}
    return rec, truth


def scores(out: Path, truth: dict, smooth: np.ndarray, frames0: np.ndarray) -> dict:
    with np.load(out / "imu.npz", allow_pickle=False) as z:
        imu = {k: z[k] for k in z.files}
    with np.load(out / "poses.npz", allow_pickle=False) as z:
        poses, frames = z["poses_3d"], z["frames"][:, 0]
        reproj = z["reprojection_px"]
        lengths = z["limb_lengths_mm"]
    suit = {e["name"]: np.asarray(e["limb_axis_in_sensor"])
            for e in json.loads((out / "suit.json").read_text())["sensors"]}
    sensors = [str(s) for s in imu["sensors"]]
    heading, axis = [], []
    for i, name in enumerate(truth["sensors"]):
        L = sensors.index(name)
        heading.append(np.nanmedian(rotation_angle_deg(imu["world_from_global"][:, L],
                                                       truth["world_from_global"][i][None])))
        axis.append(float(vector_angle_deg(suit[name], truth["limb_axis_in_sensor"][i])))
    vision = imu["vision_poses_3d"]
    row = {int(f): k for k, f in enumerate(frames0)}
    keep = np.array([int(f) in row for f in frames])
    ref = smooth[[row[int(f)] for f in frames[keep]]]
    move = np.linalg.norm(poses - vision, axis=-1)  # (N, J)
    arms = [SKELETON.joint_names.index(j) for j in ("lelbow", "lwrist", "relbow", "rwrist")]
    return {
        "offset_ms": 1e3 * (float(imu["offset_s"]) - truth["offset_s"]),
        "heading": np.array(heading), "axis": np.array(axis),
        "move_mm": float(np.nanmean(move)), "move_arms_mm": float(np.nanmean(move[:, arms])),
        "reproj_px": float(np.nanmedian(reproj)),
        "spread_mm": float(np.nanmedian(np.nanstd(lengths, axis=0))),
        "vs_smooth_vision_mm": float(np.nanmean(np.linalg.norm(vision[keep] - ref, axis=-1))),
        "vs_smooth_result_mm": float(np.nanmean(np.linalg.norm(poses[keep] - ref, axis=-1))),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first 20 frames, csv, the "
                    "clock given only: checks that the path runs")
    ap.add_argument("--formats", default="mvnx,csv,sto")
    ap.add_argument("--imu-offset", type=float, default=1.234)
    ap.add_argument("--smooth-frames", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=None, help="keep the outputs here (the vision pass "
                    "is reused when present)")
    args = ap.parse_args()
    tmp = None
    if args.cache:
        root = Path(args.cache)
        root.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory()
        root = Path(tmp.name)
    t_start = time.perf_counter()
    global VIDEOS
    clocks = (("estimated", []), ("given", ["--imu-offset", str(args.imu_offset)]))
    if args.quick:
        (root / "videos").mkdir(exist_ok=True)
        VIDEOS = _first_frames(VIDEOS, 20, root / "videos")
        args.formats, clocks = "csv", clocks[1:]

    # 1. the vision-only pass on the real videos
    v0 = root / "vision"
    if not (v0 / "poses.npz").exists():
        if v0.exists():
            shutil.rmtree(v0)
        v0.mkdir(parents=True)
        rc, secs = run_imupose(_video_args(v0) + ["--method", "psm"], root / "vision.log")
        if rc != 0:
            raise SystemExit(f"the vision pass failed (needs the mediapipe extra): "
                             f"{root / 'vision.log'}\n" + (root / "vision.log").read_text()[-1500:])
        print(f"vision-only pass (mediapipe + PSM): {secs:.0f} s", flush=True)
    with np.load(v0 / "poses.npz", allow_pickle=False) as z:
        poses, frames0, fps = z["poses_3d"], z["frames"][:, 0], float(z["fps"])
    times = frames0 / fps
    up_seen = np.nanmedian(poses[:, SKELETON.joint_names.index("neck")]
                           - poses[:, SKELETON.root], axis=0)
    print(f"vision pass: {len(poses)} instants at {fps:.2f} fps ({times[-1] - times[0]:.2f} s); "
          f"root -> neck direction {np.round(up_seen / np.linalg.norm(up_seen), 2).tolist()} "
          f"(world up taken as z)")

    # 2.-3. smoothed poses -> a simulated suit on its own clock, written per format
    smooth = gaussian_filter1d(_fill(poses), args.smooth_frames, axis=0, mode="nearest")
    rec, truth = simulate_recording(smooth, times, args.imu_offset, args.seed)
    print(f"simulated suit: {len(rec.sensors)} sensors x {len(rec.times_s)} samples at "
          f"{RATE_HZ:g} Hz, clock offset {args.imu_offset} s, "
          f"{np.mean(~np.isfinite(rec.quat_wxyz[..., 0])):.1%} dropped")
    results = {}
    for fmt in args.formats.split(","):
        d = root / "suit" / fmt
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        files = [str(p) for p in write_recording(d / "imu", rec, fmt)]
        (d / "sensor_map.yaml").write_text(sensor_map_yaml(
            {n: tuple(limb) for n, limb in zip(rec.sensors, SKELETON.imu_limbs, strict=True)}))
        for how, extra in clocks:
            out = d / f"out_{how}"
            out.mkdir()
            rc, secs = run_imupose(_video_args(out) + [
                "--method", "orpsm", "--imu-raw", *files, "--imu-map", str(d / "sensor_map.yaml"),
                "--imu-calibration", str(out / "suit.json"), *extra], d / f"video_{how}.log")
            log = (d / f"video_{how}.log").read_text()
            if rc != 0:
                err = [ln for ln in log.splitlines() if "error" in ln]
                print(f"{fmt} clock {how}: imupose video exited {rc}: "
                      f"{(err or ['?'])[-1][:300]}", flush=True)
                continue
            results[(fmt, how)] = scores(out, truth, smooth, frames0)
            print(f"{fmt} clock {how}: imupose video --imu-raw ran end to end in {secs:.0f} s",
                  flush=True)

    print("\nIMU data SIMULATED from the vision pass (see the module doc); video REAL.")
    print(f"{'format':<6} {'clock':<9} {'offset err ms':>13} {'heading deg med/max':>19} "
          f"{'axis deg med/max':>16} {'moved mm (arms)':>15} {'reproj px':>9} "
          f"{'spread mm':>9} {'vs smoothed vision: PSM / ORPSM+rel (circular)':>46}")
    for (fmt, how), r in results.items():
        print(f"{fmt:<6} {how:<9} {r['offset_ms']:+13.2f} {np.median(r['heading']):9.2f} / "
              f"{np.max(r['heading']):7.2f} {np.median(r['axis']):7.2f} / {np.max(r['axis']):6.2f} "
              f"{r['move_mm']:6.1f} ({r['move_arms_mm']:5.1f}) {r['reproj_px']:9.1f} "
              f"{r['spread_mm']:9.1f} {r['vs_smooth_vision_mm']:22.1f} / "
              f"{r['vs_smooth_result_mm']:.1f}")
    with np.load(v0 / "poses.npz", allow_pickle=False) as z:
        reproj, spread = z["reprojection_px"], np.nanstd(z["limb_lengths_mm"], 0)
    print(f"vision-only pass (PSM): median reprojection {np.nanmedian(reproj):.1f} px, median "
          f"limb-length spread {np.nanmedian(spread):.1f} mm")
    print(f"total {time.perf_counter() - t_start:.0f} s")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
