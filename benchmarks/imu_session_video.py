"""Raw IMU sessions through the real commands: rendered videos -> ``imupose video --imu-raw``.

Where ``benchmarks/imu_session.py`` feeds the IMU stages simulated heatmaps, this one runs
what a user runs, as subprocesses:

1. ``imupose synth --session DIR/<clip>/sessions/<format>`` (held-out test clips,
   ``--clips``: ``002_07`` by default, ``test`` for all eight; a ring of 4
   cameras at 320x240 px, focal 370 px, 4.5 m: the person's 2000 mm training box is about
   160 px, more than the network's 128 px input; IMU at 100 Hz with offset 2.345 s and
   drift +80 ppm, unknown mountings and per-sensor headings, the realistic noise model)
   renders the videos once; the other formats are the same session (same seed) written
   with ``--no-render`` and the first session's videos copied in (their truth is checked
   equal);
2. ``imupose video DIR/calibration.json DIR/videos/*.mp4 --backend imupose --imu-raw ...
   --imu-map DIR/sensor_map.yaml --truth DIR/truth.npz --imu-calibration OUT/suit.json
   --sync none --keep-swaps`` (the rendered views are synchronous, as a hardware-
   synchronised rig's; the left/right swap fixer, fed this network's poor arm detections,
   made the vision pass worse: 111.9 against 94.4 mm MPJPE on a 120-frame session), with
   reliability (the default) and again with ``--no-reliability``;
3. from ``OUT/imu.npz``, ``OUT/suit.json``, ``OUT/poses.npz`` and ``DIR/truth.npz``: the
   clock offset error (ms; goal a quarter frame, 4.2 ms at 60 fps), the drift error, the
   largest clock error over the clip, the IMU-global-to-world heading error (median over
   the instants of the tracked heading) and the limb-axis-in-sensor error (the observable
   part of the sensor-to-bone rotation) per sensor (deg; goal <= 3 at 500 frames), and the
   MPJPE (mm) of the vision-only pass (PSM), ORPSM and ORPSM + reliability.

    python benchmarks/imu_session_video.py [--quick] [--frames 500] [--formats csv,mvnx,sto]
        [--clips 002_07|test|C1,C2] [--loop] [--faulty] [--cache DIR] [--jobs 2]

``--loop`` plays clips shorter than ``--frames`` forward and back (seven of the eight test
clips are 1.4-5 s long); ``--faulty`` adds, per clip, the same videos with a csv recording
in which L_UpArm is flipped, R_LowLeg stuck and 20 % of the samples dropped. A run that
``imupose video`` refuses (exit 2: e.g. a motion that repeats exactly has no clock) is a
row saying so, not a failure of the benchmark.

``--quick`` (16 frames, csv, the clock given with ``--imu-offset``: 16 frames do not fix
it) checks that the path runs.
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
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from imupose.imu import rotation_angle_deg, vector_angle_deg
from imupose.metrics import mpjpe

REPO = Path(__file__).resolve().parents[1]
CHECKPOINT = REPO / "src" / "imupose" / "assets" / "models" / "orn_small.pt"
OFFSET_S, DRIFT_PPM = 2.345, 80.0


def run_imupose(args: list[str], log: Path) -> tuple[int, float]:
    """Run ``python -m imupose ARGS`` with this checkout's sources, its output into ``log``;
    its exit status and the seconds taken (``benchmarks/pose2sim_imu.py`` uses it too)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO / "src")] + ([os.environ["PYTHONPATH"]] if "PYTHONPATH" in os.environ
                               else [])))
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        r = subprocess.run([sys.executable, "-m", "imupose", *args], stdout=fh,
                           stderr=subprocess.STDOUT, env=env, cwd=REPO)
    return r.returncode, time.perf_counter() - t0


def _imupose(args: list[str], log: Path) -> float:
    """:func:`run_imupose` that stops the benchmark when the command fails; seconds taken."""
    rc, secs = run_imupose(args, log)
    if rc != 0:
        raise SystemExit(f"imupose {' '.join(args[:2])} failed (exit {rc}); its "
                         f"output: {log}\n" + log.read_text()[-2000:])
    return secs


def make_sessions(root: Path, formats: list[str], frames: int, seed: int, logs: Path,
                  clip: str = "002_07", loop: bool = False) -> dict[str, Path]:
    """One rendered session written in each of ``formats`` (module doc, step 1)."""
    sessions = {}
    common = ["--clips", clip, "--frames", str(frames), "--imu-offset", str(OFFSET_S),
              "--imu-drift-ppm", str(DRIFT_PPM), "--seed", str(seed)] + (
                  ["--loop"] if loop else [])
    for i, fmt in enumerate(formats):
        d = root / fmt
        sessions[fmt] = d
        if (d / "truth.npz").exists() and (d / "videos").exists():
            continue  # cached
        if d.exists():
            shutil.rmtree(d)
        extra = [] if i == 0 else ["--no-render"]
        secs = _imupose(["synth", "--session", str(d), "--imu-format", fmt, *common, *extra],
                        logs / f"synth_{fmt}.log")
        print(f"synth --session {fmt}: {secs:.0f} s" + (" (rendered)" if i == 0 else ""),
              flush=True)
        if i > 0:
            shutil.copytree(sessions[formats[0]] / "videos", d / "videos")
            _check_same_truth(sessions[formats[0]] / "truth.npz", d / "truth.npz")
    return sessions


FAULTS = ["--imu-flip", "L_UpArm", "--imu-stuck", "R_LowLeg", "--imu-dropout", "0.2"]


def make_faulty_session(root: Path, first: Path, frames: int, seed: int, logs: Path,
                        clip: str, loop: bool) -> Path:
    """The first session's videos with an IMU recording (csv) in which L_UpArm is flipped,
    R_LowLeg stuck from 40 % of the video on and 20 % of the samples dropped."""
    d = root / "csv-faulty"
    if (d / "truth.npz").exists() and (d / "videos").exists():
        return d
    if d.exists():
        shutil.rmtree(d)
    args = ["synth", "--session", str(d), "--imu-format", "csv", "--clips", clip, "--frames",
            str(frames), "--imu-offset", str(OFFSET_S), "--imu-drift-ppm", str(DRIFT_PPM),
            "--seed", str(seed), "--no-render", *FAULTS] + (["--loop"] if loop else [])
    secs = _imupose(args, logs / "synth_csv-faulty.log")
    print(f"synth --session csv (faulty): {secs:.0f} s", flush=True)
    shutil.copytree(first / "videos", d / "videos")
    with np.load(first / "truth.npz", allow_pickle=False) as za, \
            np.load(d / "truth.npz", allow_pickle=False) as zb:
        if not np.array_equal(za["joints_3d"], zb["joints_3d"]):
            raise SystemExit(f"{d}: joints_3d differs from {first}: not the same motion")
    return d


def _check_same_truth(a: Path, b: Path) -> None:
    with np.load(a, allow_pickle=False) as za, np.load(b, allow_pickle=False) as zb:
        for k in za.files:
            if not np.array_equal(za[k], zb[k]):
                raise SystemExit(f"{b}: {k} differs from {a}: not the same session")


def _imu_files(session: Path) -> list[str]:
    files = sorted(p for p in (session / "imu").iterdir() if p.is_file())
    return [str(p) for p in files]


def video_args(session: Path, out: Path, reliability: bool, offset: float | None,
               threads: int) -> list[str]:
    """The ``imupose video ... --imu-raw`` arguments for ``session`` (module doc, step 2)."""
    videos = sorted(str(p) for p in (session / "videos").glob("*.mp4"))
    args = ["video", str(session / "calibration.json"), *videos, "--backend", "imupose",
            "--checkpoint", str(CHECKPOINT), "--imu-raw", *_imu_files(session),
            "--imu-map", str(session / "sensor_map.yaml"), "--truth",
            str(session / "truth.npz"), "--imu-calibration", str(out / "suit.json"),
            "--sync", "none", "--keep-swaps", "--no-overlay", "--no-progress",
            "--threads", str(threads), "-o", str(out)]
    if not reliability:
        args.append("--no-reliability")
    if offset is not None:
        args += ["--imu-offset", str(offset)]
    return args


def scores(session: Path, out: Path) -> dict:
    """The figures of one run against the truth (module doc, step 3)."""
    with np.load(session / "truth.npz", allow_pickle=False) as z:
        truth = {k: z[k] for k in z.files}
    with np.load(out / "imu.npz", allow_pickle=False) as z:
        imu = {k: z[k] for k in z.files}
    with np.load(out / "poses.npz", allow_pickle=False) as z:
        poses, frames = z["poses_3d"], z["frames"][:, 0]
    suit = json.loads((out / "suit.json").read_text())
    names = [str(s) for s in truth["sensors"]]
    healthy = [i for i, m in enumerate(truth["failure_mode"]) if not str(m)]
    sensors = [str(s) for s in imu["sensors"]]  # per IMU limb ("" = none)
    axes = {e["name"]: np.asarray(e["limb_axis_in_sensor"]) for e in suit["sensors"]}
    heading, axis, direction = [], [], []
    joint = {str(n): j for j, n in enumerate(truth["joint_names"])}
    parents, children = (np.array([joint[str(p)] for p, _ in truth["imu_limbs"]]),
                         np.array([joint[str(c)] for _, c in truth["imu_limbs"]]))
    true_dirs = truth["joints_3d"][frames][:, children] - truth["joints_3d"][frames][:, parents]
    for i in healthy:
        L = sensors.index(names[i])
        # each frame's true rotation (heading drift and bias walk) where the truth has it
        true_g = (truth["world_from_global_t"][frames, i] if "world_from_global_t" in truth
                  else truth["world_from_global"][i][None])
        heading.append(np.nanmedian(rotation_angle_deg(imu["world_from_global"][:, L], true_g)))
        axis.append(float(vector_angle_deg(axes[names[i]], truth["limb_axis_in_sensor"][i])))
        # what the calibration is for: the IMU's limb direction against the true limb
        direction.append(float(np.nanmedian(vector_angle_deg(imu["limb_dirs"][:, L],
                                                             true_dirs[:, i]))))
    t = imu["frame_times_s"]
    true_tau = float(truth["imu_offset_s"]) + (1 + float(truth["imu_drift"])) * t
    tau = float(imu["offset_s"]) + (1 + float(imu["drift"])) * t
    joints = truth["joints_3d"][frames]
    return {
        "offset_ms": 1e3 * (float(imu["offset_s"]) - float(truth["imu_offset_s"])),
        "drift_ppm": 1e6 * (float(imu["drift"]) - float(truth["imu_drift"])),
        "clock_max_ms": float(1e3 * np.max(np.abs(tau - true_tau))),
        "estimated": bool(imu["clock_estimated"]),
        "heading": np.array(heading), "axis": np.array(axis),
        "direction": np.array(direction),
        "psm": mpjpe(imu["vision_poses_3d"], joints), "result": mpjpe(poses, joints),
        "frame_ms": 1e3 / float(truth["fps"]), "frames": len(frames),
    }


class Refused(Exception):
    """``imupose video`` stopped with a one-line error (e.g. no clock): a result, not a crash."""


def run_video_or_refusal(session: Path, out: Path, reliability: bool, offset: float | None,
                         logs: Path, threads: int, calibration: Path | None = None) -> float:
    """``imupose video`` with :func:`video_args`, raising :class:`Refused` with its error
    line when it exits 2 (an input or evidence error: said in one line, nothing written).
    ``calibration``: an IMU calibration file to reuse (copied to ``OUT/suit.json``, which
    the command then reads instead of calibrating)."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    if calibration is not None:
        shutil.copy(calibration, out / "suit.json")
    args = video_args(session, out, reliability, offset, threads)
    log = logs / f"video_{session.name}_{out.name}.log"
    rc, secs = run_imupose(args, log)
    if rc == 2:
        lines = [ln for ln in log.read_text().splitlines() if ln.strip()]
        raise Refused(lines[-1] if lines else "exit 2")
    if rc != 0:
        raise SystemExit(f"imupose video failed (exit {rc}); its output: {log}\n"
                         + log.read_text()[-2000:])
    return secs


def run_clip(clip: str, root: Path, args, formats: list[str], frames: int,
             offset: float | None) -> dict:
    """Sessions of one clip (every format, the faulty one), the runs, their scores:
    ``{(format, reliability): scores}``, or ``{"refused": line}``."""
    logs = root / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    sessions = make_sessions(root / "sessions", formats, frames, args.seed, logs, clip,
                             args.loop)
    norel = formats if args.norel_formats is None else args.norel_formats.split(",")
    jobs = [(fmt, True) for fmt in formats] + [(fmt, False) for fmt in formats if fmt in norel]
    if args.faulty:
        sessions["csv-faulty"] = make_faulty_session(
            root / "sessions", sessions[formats[0]], frames, args.seed, logs, clip, args.loop)
        jobs += [("csv-faulty", True), ("csv-faulty", False)]
    reuse = None
    if args.reuse_calibration and clip != args.reuse_calibration:
        # the same suit (same seed: mountings and headings) calibrated on another take
        reuse = root.parent / args.reuse_calibration / "out" / formats[0] / "rel" / "suit.json"
        if not reuse.exists():
            raise SystemExit(f"--reuse-calibration: {reuse} does not exist (run that clip "
                             "first: put it first in --clips)")
        sessions["csv-reuse"] = sessions[formats[0]]
        jobs += [("csv-reuse", True), ("csv-reuse", False)]

    def one(job):
        fmt, rel = job
        out = root / "out" / fmt / ("rel" if rel else "norel")
        if args.keep_outputs and (out / "imu.npz").exists() and (out / "poses.npz").exists():
            return job, scores(sessions[fmt], out)  # a finished run of an earlier call
        try:
            secs = run_video_or_refusal(sessions[fmt], out, rel, offset, logs, args.threads,
                                        reuse if fmt == "csv-reuse" else None)
        except Refused as e:
            return job, {"refused": str(e)}
        print(f"{clip}: imupose video --imu-raw ({fmt}, "
              f"{'reliability' if rel else 'no reliability'}): {secs:.0f} s", flush=True)
        return job, scores(sessions[fmt], out)

    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        results = dict(pool.map(one, jobs))
    refused = [r["refused"] for r in results.values() if "refused" in r]
    return {"refused": refused[0]} if refused else results


HEADER = ("{:<10} offset ms drift ppm clock max ms global deg med/max axis deg med/max    PSM "
          " ORPSM ORPSM+rel")


def _row(label: str, results: dict, fmt: str) -> str:
    """One line of the tables: ``fmt``'s run with reliability (ORPSM without, if run)."""
    r = results[(fmt, True)]
    orpsm = f"{results[(fmt, False)]['result']:6.1f}" if (fmt, False) in results else \
        f"{'-':>6}"
    return (f"{label:<10} {r['offset_ms']:+9.2f} {r['drift_ppm']:+9.1f} "
            f"{r['clock_max_ms']:12.2f} {np.median(r['heading']):8.2f} / "
            f"{np.max(r['heading']):6.2f} {np.median(r['axis']):7.2f} / "
            f"{np.max(r['axis']):5.2f} {r['psm']:6.1f} {orpsm} {r['result']:9.1f}")


def print_clip(clip: str, results: dict, formats: list[str], args, offset) -> None:
    """The table of one clip (every format; the faulty session when run)."""
    looped = " (looped)" if args.loop else ""
    if "refused" in results:
        print(f"\nsession: clip {clip}{looped}: imupose video refused: {results['refused']}")
        return
    r0 = results[(formats[0], True)]
    print(f"\nsession: clip {clip}{looped}, {r0['frames']} frames at "
          f"{1e3 / r0['frame_ms']:.0f} fps (a quarter frame is {r0['frame_ms'] / 4:.1f} ms), "
          f"4 rendered views 320x240, IMU 100 Hz, offset {OFFSET_S} s, drift "
          f"{DRIFT_PPM:+g} ppm; backend imupose (shipped orn_small.pt)"
          + ("; clock GIVEN (--imu-offset)" if offset else ""))
    print(HEADER.format("format"))
    for fmt in formats + [f for f in ("csv-faulty", "csv-reuse") if (f, True) in results]:
        print(_row(fmt, results, fmt))
    print("per sensor (first format): global deg", np.round(r0["heading"], 1).tolist(),
          "axis deg", np.round(r0["axis"], 1).tolist(), "IMU limb direction vs true limb "
          "deg (median over frames)", np.round(r0["direction"], 1).tolist())
    beat = all(results[(f, True)]["result"] < results[(f, True)]["psm"] for f in formats)
    print(f"ORPSM + reliability beats PSM in every format: {'yes' if beat else 'NO'}")
    if args.faulty:
        r = results[("csv-faulty", True)]
        print(f"faulty (L_UpArm flipped, R_LowLeg stuck, 20 % dropped; healthy sensors "
              f"scored): ORPSM + reliability {r['result']:.1f} mm vs vision-only (PSM) "
              f"{r['psm']:.1f} mm: {r['result'] - r['psm']:+.1f} mm (goal <= +1), without "
              f"reliability {results[('csv-faulty', False)]['result']:.1f} mm")


def print_summary(all_results: dict, fmt: str) -> None:
    """One row per clip (format ``fmt``, reliability on): the figures side by side."""
    print(f"\nall clips ({fmt}, ORPSM + reliability; heading and axis: median / max over "
          "the healthy sensors)")
    print(HEADER.format("clip"))
    for clip, results in all_results.items():
        if "refused" in results:
            # the reason is the error's last clauses (the first ones list the sensors)
            print(f"{clip:<10} refused: " + "; ".join(results["refused"].split("; ")[-2:]))
        else:
            print(_row(clip, results, fmt))


def main() -> None:
    from imupose.synthetic import TEST_CLIPS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="16 frames, csv, clock given")
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--formats", default="csv,mvnx,sto")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--clips", default="002_07", help="held-out test clips, comma "
                    "separated, or 'test' for all eight")
    ap.add_argument("--loop", action="store_true", help="play a clip forward and back "
                    "until --frames (clips shorter than the session)")
    ap.add_argument("--cache", default=None, help="keep the sessions and outputs here "
                    "(sessions reused when present)")
    ap.add_argument("--jobs", type=int, default=1, help="imupose video runs at once")
    ap.add_argument("--keep-outputs", action="store_true", help="with --cache: score the "
                    "outputs of runs that finished in an earlier call instead of rerunning "
                    "them (only when the code has not changed since)")
    ap.add_argument("--clock-given", action="store_true", help="give the true offset "
                    "(--imu-offset) instead of estimating it")
    ap.add_argument("--norel-formats", default=None, help="formats also run with "
                    "--no-reliability (default: all; the ORPSM column is '-' for the others)")
    ap.add_argument("--threads", type=int, default=1, help="--threads of each run")
    ap.add_argument("--reuse-calibration", default=None, metavar="CLIP",
                    help="also run every other clip with the IMU calibration file written "
                    "for CLIP (the same suit, another take; CLIP must come first in --clips)")
    ap.add_argument("--faulty", action="store_true", help="also the same videos with a "
                    "csv recording in which L_UpArm is flipped, R_LowLeg stuck and 20 %% of "
                    "the samples dropped (with and without reliability)")
    args = ap.parse_args()
    frames = 16 if args.quick else args.frames
    formats = ["csv"] if args.quick else args.formats.split(",")
    offset = OFFSET_S if args.quick or args.clock_given else None
    clips = list(TEST_CLIPS) if args.clips == "test" else args.clips.split(",")
    unknown = [c for c in clips if c not in TEST_CLIPS]
    if unknown:
        raise SystemExit(f"--clips: {unknown} are not held-out test clips {list(TEST_CLIPS)}")
    tmp = None
    if args.cache:
        root = Path(args.cache)
        root.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory()
        root = Path(tmp.name)
    t0 = time.perf_counter()
    all_results = {}
    for clip in clips:
        all_results[clip] = run_clip(clip, root / clip, args, formats, frames, offset)
        print_clip(clip, all_results[clip], formats, args, offset)
    if len(clips) > 1:
        print_summary(all_results, formats[0])
        if args.reuse_calibration:
            print(f"\nthe calibration file of {args.reuse_calibration} reused (heading tracked "
                  "on each clip, limb axes from the file):")
            print_summary({c: r for c, r in all_results.items()
                           if "refused" in r or ("csv-reuse", True) in r}, "csv-reuse")
    print(f"total {time.perf_counter() - t0:.0f} s")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
