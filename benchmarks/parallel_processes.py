"""Two ``imupose estimate`` processes at once vs one alone: does each slow the other down
more than sharing the cores explains (thread oversubscription, issue 18)?

On one bundle (``imupose synth``, ``--frames`` frames of the four test clips, 4 views,
64x64), ``imupose estimate --fuse --method orpsm`` runs alone, then twice at the same
time, for each thread setting of ``--settings``: ``default`` (imupose's default: the
CPUs other work leaves idle), or a fixed count ``N`` (``--threads N``; the default of
the issue's time was the CPU count). Prints each process's wall and CPU seconds; with
perfect sharing of C cores two processes take ``max(1, 2 threads / C)`` times as long as
one.

    python benchmarks/parallel_processes.py [--frames 16] [--settings default 1 2]
    python benchmarks/parallel_processes.py --quick   # 4 frames, 16x16, K = 8, default only
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _env() -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}
    env["PYTHONPATH"] = str(SRC)
    return env


def command(bundle: Path, out: Path, setting: str, quick: bool) -> list[str]:
    threads = [] if setting == "default" else ["--threads", setting]
    return [sys.executable, "-m", "imupose", *threads, "estimate", str(bundle), "--fuse",
            "--method", "orpsm", "-o", str(out), "--no-progress"] + (
        ["--fuse-option", "num_depths=8"] if quick else [])


def run_together(cmds: list[list[str]]) -> list[tuple[float, str]]:
    """Start every command at once; per command its wall seconds and its threads line."""
    t0 = time.perf_counter()
    procs = [subprocess.Popen(c, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for c in cmds]
    done = []
    for p in procs:
        out, err = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"imupose estimate failed: {err[-2000:]}")
        line = next((ln for ln in out.splitlines() if ln.startswith("times: ")), "")
        chose = re.search(r"\d+ threads \([^)]*\)", line)
        done.append((time.perf_counter() - t0, chose.group(0) if chose else ""))
    return done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--settings", nargs="+", default=["default", "1", "2"])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    frames = 4 if args.quick else args.frames
    settings = ["default"] if args.quick else args.settings
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        r = subprocess.run([sys.executable, "-m", "imupose", "synth", "--frames",
                            str(max(1, frames // 4)), "--out", str(tmp / "s")]
                           + (["--heatmap-size", "16", "16"] if args.quick else []),
                           env=_env(), capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"imupose synth failed: {r.stderr[-2000:]}")
        bundle = tmp / "s" / "bundle.npz"
        print(f"{frames} frames, `imupose estimate --fuse --method orpsm`; {os.cpu_count()} "
              f"CPUs, load {os.getloadavg()[0]:.1f} at the start")
        print(f"{'threads':<9} {'run':<10} {'wall s (each)':>22} {'CPU s (all)':>12}  chose")
        for setting in settings:
            for n in (1, 2):
                cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                res = run_together([command(bundle, tmp / f"o{i}.npz", setting, args.quick)
                                    for i in range(n)])
                cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
                walls = ", ".join(f"{w:.1f}" for w, _ in res)
                print(f"{setting:<9} {'alone' if n == 1 else 'two at once':<10} {walls:>22} "
                      f"{cpu:12.1f}  {' | '.join(c for _, c in res)}", flush=True)


if __name__ == "__main__":
    main()
