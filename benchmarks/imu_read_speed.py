"""Reading a long Xsens MVNX file: seconds and peak memory, and that memory does not grow
with the file's length beyond the output arrays (the reader streams, frame by frame).

Writes, with imupose's own writer, 17-sensor ``sensorOrientation`` + 23-segment
``orientation`` MVNX files at 60 Hz (random orientations, 1 % readings missing) of 1 and
10 minutes, then reads each (default: the sensors) in a fresh process: wall seconds,
peak RSS over the process's RSS before the read, the tracemalloc peak of the read, and the
size of the arrays it returns.

    python benchmarks/imu_read_speed.py [--minutes 1 10] [--quick]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from imupose.formats.imu import MVN_SEGMENTS_23, MVN_SENSORS_17, ImuRecording, read_mvnx, write_mvnx

RATE = 60.0


def _recording(names, T: int, seed: int) -> ImuRecording:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(T, len(names), 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q[rng.random((T, len(names))) < 0.01] = np.nan
    return ImuRecording(np.arange(T) / RATE, names, q, RATE)


def _peak_rss_kb() -> float:
    """This process's peak RSS (kB): ``VmHWM`` (reset by exec, unlike ``ru_maxrss``, which
    Linux carries over from the parent that forked the process)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1])
    except OSError:
        pass
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def _child(path: str) -> None:
    rss0 = _peak_rss_kb()
    t0 = time.perf_counter()
    rec = read_mvnx(path)
    seconds = time.perf_counter() - t0
    rss1 = _peak_rss_kb()
    out_mb = (rec.quat_wxyz.nbytes + rec.times_s.nbytes) / 2**20
    del rec
    tracemalloc.start()
    read_mvnx(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(json.dumps({"seconds": seconds, "rss_growth_mb": (rss1 - rss0) / 1024,
                      "peak_rss_mb": rss1 / 1024, "traced_peak_mb": peak / 2**20,
                      "output_mb": out_mb}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[1.0, 10.0])
    parser.add_argument("--quick", action="store_true",
                        help="5 s and 10 s files: a check that it runs (CI), not a measurement")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(args.child)
        return
    minutes = [5 / 60, 10 / 60] if args.quick else args.minutes
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")
    print(f"{'minutes':>7} {'frames':>7} {'file MB':>8} {'write s':>8} {'read s':>7} "
          f"{'frames/s':>9} {'peak RSS MB':>11} {'RSS growth MB':>13} {'traced peak MB':>14} "
          f"{'output MB':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for m in minutes:
            T = int(round(m * 60 * RATE))
            path = Path(tmp) / f"{m:g}min.mvnx"
            t0 = time.perf_counter()
            write_mvnx(path, sensors=_recording(MVN_SENSORS_17, T, 1),
                       segments=_recording(MVN_SEGMENTS_23, T, 2))
            write_s = time.perf_counter() - t0
            gc.collect()
            res = subprocess.run([sys.executable, __file__, "--child", str(path)], env=env,
                                 capture_output=True, text=True, check=True)
            r = json.loads(res.stdout)
            print(f"{m:>7.3g} {T:>7} {path.stat().st_size / 2**20:>8.1f} {write_s:>8.1f} "
                  f"{r['seconds']:>7.2f} {T / r['seconds']:>9.0f} {r['peak_rss_mb']:>11.0f} "
                  f"{r['rss_growth_mb']:>13.1f} {r['traced_peak_mb']:>14.1f} "
                  f"{r['output_mb']:>9.1f}")
    print("RSS growth: peak RSS of the read minus the process's before it; traced peak: "
          "tracemalloc's peak during a second read; output: the arrays returned.")


if __name__ == "__main__":
    main()
