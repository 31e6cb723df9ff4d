r"""The plain IMU CSV: ``time, sensor, w, x, y, z``, one row per sample and sensor.

For recordings from any other system (docs/imu_formats.md)::

    # rate_hz: 60                 optional comments first: the nominal rate,
    # frame: ENU                  the global frame the orientations are in
    time,sensor,w,x,y,z
    0.000000,Head,0.7071,0,0,0.7071
    0.000000,Pelvis,1,0,0,0
    0.016667,Head,...

``time``: seconds on the IMU clock, rows in time order (rows of one instant together, each
sensor at most once per instant). ``w, x, y, z``: the sensor-to-global orientation, scalar
first; empty cells or ``nan`` in all four = no reading. A sensor missing at an instant has
no reading there. Without ``# rate_hz`` the rate is the median time step's.
"""

from __future__ import annotations

from os import PathLike

import numpy as np

from imupose.errors import InputFileError, ShapeError
from imupose.io_safety import atomic_output

from ._common import check_quats, check_regular_file, iter_lines, parse_number, recording_rate
from .recording import ImuRecording

HEADER = ("time", "sensor", "w", "x", "y", "z")
WHAT = "plain IMU CSV (time,sensor,w,x,y,z)"


def read_plain_csv(path: str | PathLike) -> ImuRecording:
    """Read the plain CSV (module doc) into an :class:`ImuRecording`.

    Raises:
        InputFileError: naming the line and column: no header, a row without 6 cells, a
            bad number, time going back, a sensor twice at one instant, a bad quaternion.
    """
    path = check_regular_file(path, WHAT)
    meta: dict[str, str] = {}
    header_seen = False
    times: list[float] = []
    rows: list[tuple[int, int, float, float, float, float]] = []  # (instant, sensor, q)
    sensors: dict[str, int] = {}
    lines_of_rows: list[int] = []
    seen_now: set[int] = set()
    last_time = None
    for lineno, line in iter_lines(path, WHAT):
        if not line.strip():
            continue
        if not header_seen:
            if line.startswith("#"):
                key, _, value = line[1:].partition(":")
                if value.strip():
                    meta[key.strip()] = value.strip()
                continue
            cells = [c.strip().lower() for c in line.split(",")]
            if tuple(cells) != HEADER:
                raise InputFileError(path, f"line {lineno}", f"the header {','.join(HEADER)}",
                                     repr(line[:60]))
            header_seen = True
            continue
        cells = line.split(",")
        if len(cells) != 6:
            raise InputFileError(path, f"line {lineno}", "6 cells time,sensor,w,x,y,z",
                                 f"{len(cells)} cells")
        t = parse_number(path, f"line {lineno}", "time", cells[0])
        if not np.isfinite(t):
            raise InputFileError(path, f"line {lineno}, column 'time'", "a time in seconds",
                                 repr(cells[0]))
        name = cells[1].strip()
        if not name:
            raise InputFileError(path, f"line {lineno}, column 'sensor'", "a sensor name", "''")
        if last_time is None or t > last_time:
            times.append(t)
            seen_now = set()
            last_time = t
        elif t < last_time:
            raise InputFileError(path, f"line {lineno}, column 'time'",
                                 "rows in time order (time stamps that do not go back)",
                                 f"{cells[0].strip()} after {last_time!r}")
        s = sensors.setdefault(name, len(sensors))
        if s in seen_now:
            raise InputFileError(path, f"line {lineno}, column 'sensor'",
                                 "each sensor once per instant", f"{name!r} twice at {t!r}")
        seen_now.add(s)
        q = [parse_number(path, f"line {lineno}", c, v) for c, v in zip("wxyz", cells[2:])]
        rows.append((len(times) - 1, s, *q))
        lines_of_rows.append(lineno)
    if not header_seen:
        raise InputFileError(path, "header", f"the line {','.join(HEADER)}", "none")
    if not rows:
        raise InputFileError(path, "rows", "at least one sample after the header", "none")
    data = np.array(rows, dtype=np.float64)
    q = check_quats(path, "w,x,y,z", data[:, 2:6], lambda i: f"line {lines_of_rows[i]}")
    quats = np.full((len(times), len(sensors), 4), np.nan)
    quats[data[:, 0].astype(int), data[:, 1].astype(int)] = q
    times_a = np.array(times)
    rate = recording_rate(path, meta.get("rate_hz"), "comment '# rate_hz'", times_a,
                          "a declared rate for a single-instant recording")
    return ImuRecording(times_s=times_a, sensors=tuple(sensors), quat_wxyz=quats, rate_hz=rate,
                        frame=meta.get("frame", "unknown"), source=str(path), format="csv",
                        metadata={k: v for k, v in meta.items() if k not in ("rate_hz", "frame")})



def write_plain_csv(path: str | PathLike, recording: ImuRecording) -> None:
    """Write ``recording`` as the plain CSV (atomic; every instant and sensor one row,
    ``nan`` where there is no reading; numbers at full double precision)."""
    lines = [f"# rate_hz: {recording.rate_hz!r}", f"# frame: {recording.frame}",
             ",".join(HEADER)]
    for name in recording.sensors:
        if "," in name or "\n" in name:
            raise ShapeError(f"sensor name {name!r}: expected a name without commas or "
                             "newlines (the plain CSV cannot hold it)")
    with atomic_output(path, "w") as f:
        f.write("\n".join(lines) + "\n")
        for t, frame in zip(recording.times_s, recording.quat_wxyz):
            ts = repr(float(t))
            f.write("".join(f"{ts},{name},{','.join(repr(float(v)) for v in q)}\n"
                            for name, q in zip(recording.sensors, frame)))
