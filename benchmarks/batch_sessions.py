"""``imupose batch`` on synthetic sessions: sessions/min with 1 and 2 workers, and a kill
that a rerun recovers from by redoing only the unfinished sessions.

Makes ``--sessions`` bundles with ``imupose synth`` (``--frames`` frames of one shipped
clip each, a different seed per session), then runs the ``imupose batch`` command in a
subprocess, as a user would: once per worker count on a fresh output folder, then once
more with one worker, killed (SIGKILL to its whole process group: the command and its Dask
workers) as soon as ``--kill-after`` outputs exist, and rerun. Prints the command's
counts and sessions/min (with and without the cluster's start-up), the outputs present at
the kill, and what the rerun did. Needs the ``batch`` extra (``dask[distributed]``).

    python benchmarks/batch_sessions.py [--sessions 8] [--frames 20] [--method orpsm+fuse]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def make_sessions(folder: Path, sessions: int, frames: int) -> None:
    """``sessions`` bundles ``folder/s<i>.npz`` of ``frames`` frames (``imupose synth``)."""
    from imupose.cli import main as imupose

    folder.mkdir(parents=True, exist_ok=True)
    for i in range(sessions):
        work = folder.parent / f"synth{i}"
        rc = imupose(["synth", "--clips", "002_03", "--frames", str(frames), "--seed",
                      str(i), "--heatmap-size", "32", "32", "--out", str(work)])
        if rc != 0:
            raise SystemExit(f"imupose synth failed for session {i}")
        shutil.copy(work / "bundle.npz", folder / f"s{i}.npz")


def make_toy_sessions(folder: Path, sessions: int, frames: int) -> None:
    """``--quick``: noise-free toy bundles (16x16 heatmaps), made in no time."""
    from imupose.formats import save_bundle
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses

    folder.mkdir(parents=True, exist_ok=True)
    for i in range(sessions):
        save_bundle(folder / f"s{i}.npz", clean_bundle(
            TOTALCAPTURE16, toy_poses(TOTALCAPTURE16, frames, seed=i), h36m_cameras("S9"),
            (16, 16), 1.0))


def batch_command(bundles: Path, out: Path, workers: int, method: str) -> list[str]:
    """``method`` is ``NAME`` or ``NAME+fuse`` (ORN fusion first)."""
    name, _, fuse = method.partition("+")
    return [sys.executable, "-m", "imupose", "batch", str(bundles), "--out", str(out),
            "--workers", str(workers), "--method", name, "--no-progress"] + \
        (["--fuse"] if fuse == "fuse" else [])


def summary_of(stdout: str) -> str:
    """The command's last line (counts, seconds, sessions/min)."""
    lines = [ln for ln in stdout.splitlines() if " done, " in ln]
    return lines[-1] if lines else "(no summary line)"


def run_batch(bundles: Path, out: Path, workers: int, method: str) -> str:
    r = subprocess.run(batch_command(bundles, out, workers, method), env=_env(),
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"imupose batch failed ({r.returncode}): {r.stderr[-2000:]}")
    return summary_of(r.stdout)


def kill_and_rerun(bundles: Path, out: Path, kill_after: int, method: str,
                   sessions: int) -> None:
    """Start a 1-worker batch, SIGKILL it (and its workers) once ``kill_after`` outputs
    exist, then rerun and check that it redoes exactly the missing ones."""
    proc = subprocess.Popen(batch_command(bundles, out, 1, method), env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own process group, to kill whole
    try:
        while proc.poll() is None and len(list(out.glob("s*.npz"))) < kill_after:
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    present = sorted(p.name for p in out.glob("s*.npz"))
    print(f"killed with {len(present)} of {sessions} outputs written "
          f"({', '.join(present)}); other files in the output folder: "
          f"{sorted(p.name for p in out.iterdir() if p.name not in present)}")
    line = run_batch(bundles, out, 1, method)
    print(f"rerun: {line}")
    m = re.search(r"(\d+) done, (\d+) skipped", line)
    redone, skipped = (int(m.group(1)), int(m.group(2))) if m else (-1, -1)
    ok = skipped == len(present) and redone == sessions - len(present)
    print(f"rerun redid {redone} (expected {sessions - len(present)}), skipped {skipped} "
          f"(expected {len(present)}): {'OK' if ok else 'MISMATCH'}")
    if not ok:
        raise SystemExit(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=8)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--method", default="orpsm+fuse",
                        help="NAME or NAME+fuse: the sessions' method (default orpsm+fuse, "
                        "the whole pipeline)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--kill-after", type=int, default=3,
                        help="kill the third run once this many outputs exist")
    parser.add_argument("--quick", action="store_true",
                        help="2 toy sessions of 2 frames, 1 worker: a check that it runs "
                        "(CI), not a measurement")
    args = parser.parse_args()
    if importlib.util.find_spec("distributed") is None:
        print("batch_sessions: needs the 'batch' extra (pip install 'imupose[batch]'): "
              "skipped")
        return
    if args.quick:
        args.sessions, args.frames, args.workers, args.kill_after = 2, 2, [1], 1
        args.method = "triangulate"
    with tempfile.TemporaryDirectory(prefix="imupose-batch-") as tmp:
        bundles = Path(tmp) / "bundles"
        tic = time.perf_counter()
        (make_toy_sessions if args.quick else make_sessions)(bundles, args.sessions,
                                                              args.frames)
        made = "toy bundles" if args.quick else "imupose synth"
        print(f"{args.sessions} synthetic sessions of {args.frames} frames x 4 views "
              f"({made}, {time.perf_counter() - tic:.1f} s); method {args.method}; "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
        for workers in args.workers:
            line = run_batch(bundles, Path(tmp) / f"out{workers}", workers, args.method)
            print(f"{workers} worker(s): {line}")
        kill_and_rerun(bundles, Path(tmp) / "killed", args.kill_after, args.method,
                       args.sessions)


if __name__ == "__main__":
    main()
