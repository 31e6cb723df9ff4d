"""``imupose imu inspect FILE... [--imu-format F]``: check an IMU recording before using it.

::

    imupose imu inspect session/imu/recording.mvnx
    imupose imu inspect dot_exports/ --imu-format dot-csv
    imupose imu inspect MT_012005D6_009-001_*.txt --imu-map mvn

Prints the format, the sensors, the rate (declared and measured), the duration, the clock
(start, end, time steps: always strictly increasing once read, readers refuse anything
else), time gaps (count, longest in seconds and samples), the declared global frame, and
per sensor the readings, NaN fraction and longest run without reading. With ``--imu-map``
also which sensor is on which IMU limb of the skeleton. Formats: docs/imu_formats.md.
"""

from __future__ import annotations

import argparse

HELP = "inspect IMU recordings (sensors, rate, duration, gaps, clock)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from imupose.formats.imu.io import IMU_FORMATS

    sub = parser.add_subparsers(dest="imu_command", metavar="{inspect}", required=True)
    p = sub.add_parser("inspect", help="sensors, rate, duration, gaps and clock of a recording",
                       description="Read an IMU recording and print what a user checks "
                       "before processing it (docs/imu_formats.md).")
    p.add_argument("inputs", nargs="+", metavar="FILE",
                   help="the recording: a file, a folder or files of one-file-per-sensor "
                        "exports (dot-csv, mt-txt)")
    p.add_argument("--imu-format", choices=IMU_FORMATS, default=None,
                   help="force the format (default: from the extension and contents)")
    p.add_argument("--mvnx-source", choices=("auto", "sensors", "segments"), default="auto",
                   help="mvnx: sensor orientations or segment orientations (default: "
                        "sensors if present)")
    p.add_argument("--imu-map", default=None, metavar="MAP",
                   help="also show the sensor of each IMU limb: a sensor map YAML or a "
                        "shipped one (mvn, totalcapture)")


def _fmt_s(x: float) -> str:
    return "n/a" if x != x else f"{x:.4f} s"


def format_summary(s, limbs=None) -> str:
    """The text ``imu inspect`` prints for a :class:`RecordingSummary`."""
    period = 1.0 / s.declared_rate_hz
    lines = [
        f"recording   {s.source}",
        f"format      {s.format}",
        f"sensors     {len(s.sensors)}",
        f"samples     {s.samples}",
        f"rate        declared {s.declared_rate_hz:g} Hz, measured {s.measured_rate_hz:.4g} Hz"
        " (1 / median step)",
        f"duration    {s.duration_s:.3f} s",
        f"clock       IMU clock from {s.start_s:.6f} s to {s.end_s:.6f} s, strictly increasing;"
        f" steps {_fmt_s(s.min_step_s)} .. {_fmt_s(s.max_step_s)}",
        f"gaps        {s.gaps} (steps over 1.5 periods of {period:.4g} s)"
        + (f"; longest {s.longest_gap_s:.4f} s = {s.longest_gap_samples} samples missing"
           if s.gaps else ""),
        f"frame       {s.frame} (declared)",
    ]
    if s.metadata:
        lines += ["notes"] + [f"  {k}: {v}" for k, v in s.metadata.items()]
    w = max(6, *(len(x.name) for x in s.sensors))
    lines += ["", f"{'sensor':<{w}}  {'readings':>8}  {'NaN %':>6}  {'NaN runs':>8}  "
                  f"{'longest NaN run':>22}"]
    for x in s.sensors:
        run = (f"{x.longest_nan_run} samples, {x.longest_nan_run_s:.3f} s"
               if x.longest_nan_run else "-")
        lines.append(f"{x.name:<{w}}  {x.valid:>8}  {100 * x.nan_fraction:>6.2f}  "
                     f"{x.nan_runs:>8}  {run:>22}")
    if limbs is not None:
        lines += ["", "IMU limb (parent -> child)   sensor"]
        for (a, b), name in zip(limbs.limbs, limbs.names):
            lines.append(f"{a + ' -> ' + b:<28} {name or '- (none: this limb gets no IMU)'}")
        if limbs.unused:
            lines.append(f"not on an IMU limb: {', '.join(limbs.unused)}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from imupose.formats.imu import limb_sensors, load_sensor_map, read_imu, summarize_recording
    from imupose.formats.imu.io import detect_imu_format

    inputs = args.inputs[0] if len(args.inputs) == 1 else args.inputs
    fmt = args.imu_format or detect_imu_format(inputs)
    options = {"source": args.mvnx_source} if fmt == "mvnx" else {}
    rec = read_imu(inputs, format=fmt, **options)
    limbs = None
    if args.imu_map:
        limbs = limb_sensors(rec, load_sensor_map(args.imu_map), allow_missing=True)
    print(format_summary(summarize_recording(rec), limbs))
    return 0
