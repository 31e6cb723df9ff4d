"""The IMU stages of ``imupose video --imu-raw`` on a 10-minute 17-sensor MVNX session:
seconds and peak memory per stage, at 1 and 10 minutes so that growth shows.

The session (:func:`imupose.synthetic.build_session`, clip 002_07 played forward and back
for 36,000 video frames at 60 fps, turning at random rows (``loop_vary``: a plain
ping-pong is periodic, and over 10 minutes its period made the clock's correlation pick
a peak whole periods off, 262 s), render off): the 8 sensors on the IMU limbs of
totalcapture16 with the realistic noise model (1.5 deg white, bias walk, 3 deg/min heading
drift, 1 % dropouts), unknown mountings and headings, on their own 60 Hz clock (offset
2.345 s, drift +80 ppm). They take MVN's labels (RightUpperLeg ...); MVN's 9 other sensors
(Pelvis, T8, Head, shoulders, hands, feet), on no IMU limb, carry a limb sensor's reading
turned by a fixed random mounting, and the 23 segments' ``orientation`` likewise, so the
file is what a 17-sensor suit writes (``sensorOrientation`` + ``orientation``), written by
imupose's MVNX writer. The vision pass is the truth joints plus a 3D noise model (per
axis: 14 mm low-pass, 0.15 s, plus 6 mm white; 1 % of the joints 120 mm off for 5 frames;
0.5 % missing), not PSM: PSM on 36,000 frames costs hours on a CPU
(``benchmarks/imu_session.py`` runs PSM on simulated heatmaps for 500 frames).

Each stage runs in a fresh process on the previous stage's output (written to disk
untimed), calling the functions ``imupose video --imu-raw`` calls
(:mod:`imupose.video.imu_raw`) with its settings (:class:`imupose.video.ImuRawConfig`):

- read: ``read_imu`` of the MVNX file and the sensor map ``mvn`` (``limb_sensors``);
- align: ``align_imu_clock`` (offset and drift from the limbs' swing speeds);
- resample: ``resample_quats`` onto the synchronised video instants;
- calibrate: ``calibrate_with_heading_drift`` (global + sensor-to-bone, heading tracked by
  the state-space smoother);
- refine: one round of ``refine_clock_with_calibration`` (offset and drift from the
  directions, segment by segment; the command runs 2 rounds, each followed by resample +
  calibrate);
- reliability: ``reliability_from_poses`` of the calibrated directions;
- IMU part: ``read_imu`` + ``imu_from_raw`` + ``reliability_from_poses`` together, the
  IMU part of ``run_video_imu_raw``; its clock and calibration errors against the truth
  say the long run is right.

Per stage: wall seconds, the process's peak RSS, the peak over its RSS before the stage
(``VmHWM`` reset through ``/proc/self/clear_refs``), and the size of the stage's input
and output arrays.

    python benchmarks/imu_stages_speed.py [--minutes 1 10] [--quick]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from imupose.formats.imu import MVN_SEGMENTS_23, MVN_SENSORS_17, ImuRecording, write_mvnx

FPS = 60.0
# Total Capture's sensor names (the session's) -> MVN's labels (the shipped map "mvn").
MVN_NAME = {"R_UpLeg": "RightUpperLeg", "R_LowLeg": "RightLowerLeg",
            "L_UpLeg": "LeftUpperLeg", "L_LowLeg": "LeftLowerLeg",
            "L_UpArm": "LeftUpperArm", "L_LowArm": "LeftForeArm",
            "R_UpArm": "RightUpperArm", "R_LowArm": "RightForeArm"}
STAGES = ("read", "align", "resample", "calibrate", "refine", "reliability", "imu part")


# --------------------------------------------------------------------------- the session


def _mounted(q: np.ndarray, columns: list[int], rng: np.random.Generator) -> np.ndarray:
    """``(T, len(columns), 4)``: the readings of ``columns`` turned by fixed mountings."""
    from imupose.imu import quat_multiply, random_rotations

    mount = random_rotations(len(columns), rng)
    return quat_multiply(q[:, columns], mount[None])


def suit_recordings(recording: ImuRecording, rng: np.random.Generator
                    ) -> tuple[ImuRecording, ImuRecording]:
    """The 17-sensor and 23-segment recordings of an MVN suit (module doc)."""
    names = [MVN_NAME[n] for n in recording.sensors]
    q8 = recording.quat_wxyz
    other = [n for n in MVN_SENSORS_17 if n not in names]
    q17 = np.empty((len(q8), 17, 4))
    for i, n in enumerate(MVN_SENSORS_17):
        if n in names:
            q17[:, i] = q8[:, names.index(n)]
    extra = [MVN_SENSORS_17.index(n) for n in other]
    q17[:, extra] = _mounted(q8, [i % q8.shape[1] for i in range(len(extra))], rng)
    q23 = _mounted(q17, [i % 17 for i in range(23)], rng)
    sensors = ImuRecording(recording.times_s, MVN_SENSORS_17, q17, recording.rate_hz)
    segments = ImuRecording(recording.times_s, MVN_SEGMENTS_23, q23, recording.rate_hz)
    return sensors, segments


def noisy_vision(joints: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(F, J, 3)`` a vision pass: the truth plus the 3D noise model of the module doc."""
    from scipy.signal import lfilter

    F, J, _ = joints.shape
    a = np.exp(-1.0 / (0.15 * FPS))  # one-pole low-pass, 0.15 s time constant
    slow = lfilter([1 - a], [1, -a], rng.normal(size=(F, J, 3)), axis=0)
    slow *= 14.0 * np.sqrt((1 + a) / (1 - a))  # stationary std 14 mm per axis
    out = joints + slow + rng.normal(0.0, 6.0, size=(F, J, 3))
    start = rng.random((F, J)) < 0.01 / 5  # gross errors: 5-frame bursts, 1 % of joints
    burst = np.zeros((F, J), bool)
    for k in range(5):
        burst[k:] |= start[: F - k]
    direction = rng.normal(size=(F, J, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    out += np.where(burst[..., None], 120.0 * direction, 0.0)
    out[rng.random((F, J)) < 0.005] = np.nan
    return out


def build(folder: Path, frames: int, seed: int) -> dict:
    """Write the session of ``frames`` video frames into ``folder``: ``session.mvnx`` and
    ``inputs.npz`` (vision poses, frame times, truth); returns the setup figures."""
    from imupose.metrics import mpjpe
    from imupose.synthetic import SessionConfig, build_session

    t0 = time.perf_counter()
    config = SessionConfig(clip="002_07", frames=frames, render=False, loop=True, loop_vary=True,
                           imu_rate_hz=60.0, imu_offset_s=2.345, imu_drift_ppm=80.0,
                           seed=seed)
    session = build_session(config, progress=False)
    rng = np.random.default_rng(seed + 1)
    sensors, segments = suit_recordings(session.recording, rng)
    truth = session.truth
    vision = noisy_vision(truth["joints_3d"], rng)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    write_mvnx(folder / "session.mvnx", sensors=sensors, segments=segments)
    write_s = time.perf_counter() - t0
    np.savez(folder / "inputs.npz", vision=vision, times=truth["video_times_s"],
             imu_offset_s=truth["imu_offset_s"], imu_drift=truth["imu_drift"],
             world_from_global_t=truth["world_from_global_t"],
             limb_axis_in_sensor=truth["limb_axis_in_sensor"])
    return {"build_s": build_s, "write_s": write_s, "samples": sensors.num_samples,
            "file_mb": (folder / "session.mvnx").stat().st_size / 2**20,
            "vision_mpjpe_mm": mpjpe(vision, truth["joints_3d"])}


# --------------------------------------------------------------------------- the stages


def _status_kb(key: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return float(line.split()[1])
    return float("nan")


def _reset_peak() -> bool:
    """Reset ``VmHWM`` to the current RSS (Linux >= 4.0); False where not allowed."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _mb(*arrays) -> float:
    return sum(np.asarray(a).nbytes for a in arrays) / 2**20


def _save_clock(path: Path, clock) -> None:
    np.savez(path, offset_s=clock.offset_s, drift=clock.drift,
             sensor_offset_s=clock.sensor_offset_s, sensor_corr=clock.sensor_corr,
             used=clock.used, limb_axis_in_sensor=clock.limb_axis_in_sensor,
             correlation=clock.correlation, drift_std=clock.drift_std,
             notes=np.array(clock.notes, dtype=str))


def _load_clock(path: Path):
    from imupose.imu import ClockAlignment

    with np.load(path, allow_pickle=False) as z:
        return ClockAlignment(float(z["offset_s"]), float(z["drift"]), z["sensor_offset_s"],
                              z["sensor_corr"], z["used"], z["limb_axis_in_sensor"],
                              float(z["correlation"]), [str(n) for n in z["notes"]],
                              float(z["drift_std"]))


def _load(folder: Path, name: str) -> dict:
    with np.load(folder / name, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _errors(clock, world_from_global_t, limb_axis, inputs) -> dict:
    """Clock and calibration errors against the session's truth."""
    from imupose.imu import rotation_angle_deg, vector_angle_deg

    t = inputs["times"]
    tau_true = float(inputs["imu_offset_s"]) + (1 + float(inputs["imu_drift"])) * t
    g = np.nanmedian(rotation_angle_deg(world_from_global_t, inputs["world_from_global_t"]), 0)
    return {"offset_err_ms": 1e3 * (clock.offset_s - float(inputs["imu_offset_s"])),
            "drift_err_ppm": clock.drift_ppm - 1e6 * float(inputs["imu_drift"]),
            "clock_max_err_ms": float(1e3 * np.max(np.abs(clock.imu_time(t) - tau_true))),
            "heading_max_deg": float(np.max(g)),
            "axis_max_deg": float(np.max(vector_angle_deg(limb_axis,
                                                          inputs["limb_axis_in_sensor"])))}


def _prepare(stage: str, folder: Path):
    """Load ``stage``'s inputs; returns ``(work, finish)``: ``work()`` runs the stage (the
    timed part) and returns its result, ``finish(result)`` saves it for the next stages
    and returns ``(input MB, output MB, figures)``."""
    from imupose.formats.imu import limb_sensors, load_sensor_map, read_imu
    from imupose.imu import (
        align_imu_clock,
        calibrate_with_heading_drift,
        default_max_gap_s,
        limb_dirs_from_poses,
        refine_clock_with_calibration,
        reliability_from_poses,
        resample_quats,
    )
    from imupose.skeleton import TOTALCAPTURE16 as skeleton
    from imupose.video import ImuRawConfig, imu_from_raw

    cfg = ImuRawConfig()  # the command's settings
    inputs = _load(folder, "inputs.npz")
    times, poses = inputs["times"], inputs["vision"]
    limbs = skeleton.imu_limb_indices
    path = folder / "session.mvnx"
    file_mb = path.stat().st_size / 2**20
    if stage in ("read", "imu part"):
        def read():
            rec = read_imu(path)
            cols = limb_sensors(rec, load_sensor_map("mvn"), skeleton, allow_missing=True)
            return rec, cols.index

    if stage == "read":
        def finish(res):
            rec, columns = res
            np.savez(folder / "read.npz", times_s=rec.times_s, quat_wxyz=rec.quat_wxyz,
                     columns=columns)
            return file_mb, _mb(rec.times_s, rec.quat_wxyz), {}
        return read, finish
    if stage == "imu part":
        def work():
            rec, columns = read()
            imu = imu_from_raw(rec, columns, poses, times, limbs, cfg)
            return columns, imu, reliability_from_poses(imu.limb_dirs, poses, limbs)

        def finish(res):
            columns, imu, w = res
            has = np.flatnonzero(columns >= 0)
            return file_mb, _mb(imu.world_from_global, imu.sensor_quats, imu.limb_dirs, w), \
                _errors(imu.clock, imu.world_from_global[:, has],
                        imu.calibration.limb_axis_in_sensor, inputs)
        return work, finish

    raw = _load(folder, "read.npz")
    has = np.flatnonzero(raw["columns"] >= 0)
    ti, q_raw = raw["times_s"], raw["quat_wxyz"][:, raw["columns"][has]]
    del raw
    gap = default_max_gap_s(ti, cfg.max_missing)
    vision = limb_dirs_from_poses(poses, limbs)[:, has]
    dt = float(np.median(np.diff(times)))
    offset = float(inputs["imu_offset_s"])
    if stage == "align":
        def finish(clock):
            _save_clock(folder / "align.npz", clock)
            return _mb(times, vision, ti, q_raw), 0.0, \
                {"offset_err_ms": 1e3 * (clock.offset_s - offset)}
        return lambda: align_imu_clock(times, vision, ti, q_raw, cfg.alignment), finish
    clock = _load_clock(folder / "align.npz")
    if stage == "resample":
        def finish(q):
            np.save(folder / "resample.npy", q)
            return _mb(ti, q_raw, times), _mb(q), {}
        return lambda: resample_quats(ti, q_raw, clock.imu_time(times), max_gap_s=gap), finish
    if stage == "calibrate":
        q = np.load(folder / "resample.npy", allow_pickle=False)

        def finish(res):
            cal, G_t = res
            dirs = np.full((len(times), len(limbs), 3), np.nan)
            dirs[:, has] = cal.limb_dirs(q, G_t)
            np.savez(folder / "calibrate.npz", G_t=G_t, axis=cal.limb_axis_in_sensor,
                     dirs=dirs)
            return _mb(q, vision), _mb(G_t, cal.residual_deg, cal.weight), \
                _errors(clock, G_t, cal.limb_axis_in_sensor, inputs)
        return lambda: calibrate_with_heading_drift(
            q, vision, cfg.heading_window, cfg.calibration, smoothing=cfg.heading_smoothing,
            frame_time_s=dt), finish
    c = _load(folder, "calibrate.npz")
    if stage == "refine":
        def finish(refined):
            return _mb(times, vision, ti, q_raw, c["G_t"]), 0.0, {
                "offset_err_ms": 1e3 * (refined.offset_s - offset),
                "drift_err_ppm": refined.drift_ppm - 1e6 * float(inputs["imu_drift"])}
        return lambda: refine_clock_with_calibration(
            clock, times, vision, ti, q_raw, c["G_t"], c["axis"], cfg.drift,
            max_gap_s=gap), finish
    if stage == "reliability":
        dirs = c["dirs"]

        def finish(w):
            return _mb(dirs, poses), _mb(w), {"mean_weight": float(np.mean(w[:, has]))}
        return lambda: reliability_from_poses(dirs, poses, limbs), finish
    raise SystemExit(f"unknown stage {stage!r}")


_WARM: list[bool] = []


def _warm_up() -> None:
    """Load the compiled (numba) heading-smoother kernel before the baseline: its import
    is a constant of the process (~0.1 GB RSS, seconds), not a cost of the stage."""
    from imupose.imu import VideoCalibrationConfig, calibrate_with_heading_drift

    if _WARM:
        return
    _WARM.append(True)
    from imupose.video import ImuRawConfig

    rng = np.random.default_rng(0)
    q = rng.normal(size=(64, 2, 4))
    d = rng.normal(size=(64, 2, 3))
    calibrate_with_heading_drift(q, d, config=VideoCalibrationConfig(
        shared_global=False, global_dof="heading", num_starts=2, max_iters=2), rounds=1,
        smoothing=ImuRawConfig().heading_smoothing, frame_time_s=1 / FPS)


def run_stage(stage: str, folder: Path) -> dict:
    """Run ``stage`` on ``folder``'s inputs (and the previous stages' outputs there):
    wall and CPU seconds, peak RSS, the peak over the RSS before the stage, input /
    output MB."""
    _warm_up()
    work, finish = _prepare(stage, folder)
    gc.collect()
    rss0 = _status_kb("VmRSS")
    exact = _reset_peak()
    base = rss0 if exact else _status_kb("VmHWM")
    t0, c0 = time.perf_counter(), time.process_time()
    result = work()
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = _status_kb("VmHWM")
    size_in, size_out, figures = finish(result)
    return {"stage": stage, "seconds": seconds, "cpu_s": cpu, "peak_rss_mb": peak / 1024,
            "over_mb": (peak - base) / 1024, "exact": exact, "in_mb": size_in,
            "out_mb": size_out, **figures}


# --------------------------------------------------------------------------- the table


def _child(stage: str, folder: str) -> None:
    print(json.dumps(run_stage(stage, Path(folder))))


def measure(folder: Path, stages, one_process: bool, env: dict) -> list[dict]:
    if one_process:  # --quick: here, one stage after the other
        return [run_stage(s, folder) for s in stages]
    cmd = [sys.executable, __file__]
    rows = []
    for stage in stages:
        res = subprocess.run(cmd + ["--child", stage, str(folder)], env=env,
                             capture_output=True, text=True)
        if res.returncode:
            raise SystemExit(res.stderr[-3000:])
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[1.0, 10.0])
    parser.add_argument("--quick", action="store_true",
                        help="6 s and 12 s sessions, the stages in this process: a "
                        "check that it runs (CI), not a measurement")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(*args.child)
        return
    minutes = [6 / 60, 12 / 60] if args.quick else args.minutes
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}, Python {platform.python_version()}; "
          + ("the stages in one process (--quick)" if args.quick
             else "each stage in a fresh process"), flush=True)
    results = []
    for m in minutes:
        frames = int(round(m * 60 * FPS))
        with tempfile.TemporaryDirectory() as tmp:
            setup = build(Path(tmp), frames, args.seed)
            print(f"{m:g} min: {frames} frames, {setup['samples']} IMU samples x 17 sensors "
                  f"+ 23 segments, MVNX {setup['file_mb']:.1f} MB (session {setup['build_s']:.1f}"
                  f" s, write {setup['write_s']:.1f} s), vision pass MPJPE "
                  f"{setup['vision_mpjpe_mm']:.1f} mm", flush=True)
            rows = measure(Path(tmp), STAGES, args.quick, env)
        results.append((m, frames, rows))
    print(f"\n{'':<12}" + "".join(f" | {f'{m:.3g} min ({frames} frames)':<41}"
                                   for m, frames, _ in results))
    print(f"{'stage':<12}" + f" | {'wall s':>7} {'CPU s':>6} {'peak RSS':>8} {'+MB':>6} "
          f"{'in MB':>5} {'out MB':>6}" * len(results))
    for i, stage in enumerate(STAGES):
        line = f"{stage:<12}"
        for _, _, rows in results:
            r = rows[i]
            line += (f" | {r['seconds']:7.2f} {r['cpu_s']:6.2f} {r['peak_rss_mb']:8.0f} "
                     f"{r['over_mb']:6.1f} {r['in_mb']:5.1f} {r['out_mb']:6.1f}")
        print(line)
    print("CPU s: the process's CPU time in the stage (the machine's load inflates wall s); "
          "+MB: peak RSS of the stage over the process's RSS just before it (VmHWM reset), "
          "compiled kernels loaded before; in / out MB: the stage's input and output arrays "
          "(read: the file); 'imu part' = read + imu_from_raw (align, 3 x resample + "
          "calibrate, 2 x refine) + reliability")
    print("\naccuracy (against the session's truth; goal: offset within a quarter frame, "
          f"{250 / FPS:.1f} ms)")
    for m, _, rows in results:
        by = {r["stage"]: r for r in rows}
        a, c, f = by["align"], by["refine"], by["imu part"]
        print(f"{m:g} min: speeds-only offset error {a['offset_err_ms']:+.2f} ms; after one "
              f"refinement {c['offset_err_ms']:+.2f} ms, drift error {c['drift_err_ppm']:+.1f}"
              f" ppm; IMU part (imu_from_raw): offset {f['offset_err_ms']:+.2f} ms, drift "
              f"{f['drift_err_ppm']:+.1f} ppm (true +80), clock at most "
              f"{f['clock_max_err_ms']:.2f} ms off over the clip, heading max "
              f"{f['heading_max_deg']:.2f} deg, limb axis max {f['axis_max_deg']:.2f} deg, "
              f"mean reliability {by['reliability']['mean_weight']:.2f}")
    if not all(r["exact"] for _, _, rows in results for r in rows):
        print("note: this kernel did not let the process reset its peak RSS (clear_refs): "
              "+MB is over the process's peak before the stage (a lower bound)")


if __name__ == "__main__":
    main()
