r"""OpenSim / OpenSense orientation tables ``.sto`` (``DataType=Quaternion``).

As OpenSense writes them (``imuOrientations.sto`` of opensim-core)::

    DataType=Quaternion           header lines key=value ...
    version=3
    OpenSimVersion=4.1
    endheader
    time<TAB>torso_imu<TAB>pelvis_imu ...
    0<TAB>w,x,y,z<TAB>w,x,y,z ...  one row per instant: seconds, then one cell per sensor

Cells are scalar-first quaternions of the sensor in the table's global frame; ``nan`` cells
(all four) are no reading. ``DataRate=`` in the header, when present, is the nominal rate.
"""

from __future__ import annotations

from os import PathLike

import numpy as np

from imupose.errors import InputFileError, ShapeError
from imupose.io_safety import atomic_output

from ._common import check_increasing, check_quats, check_regular_file, iter_lines, recording_rate
from .recording import ImuRecording

WHAT = "OpenSim orientation table (.sto)"
MAX_HEADER_LINES = 1000


def read_sto(path: str | PathLike) -> ImuRecording:
    """Read an OpenSense quaternion ``.sto`` into an :class:`ImuRecording`.

    Raises:
        InputFileError: naming the line (and column): no ``endheader``, a ``DataType``
            other than ``Quaternion``, no ``time`` column, a row with the wrong number of
            cells, a cell that is not ``w,x,y,z``, time not increasing, a bad quaternion.
    """
    path = check_regular_file(path, WHAT)
    header: dict[str, str] = {}
    columns: list[str] | None = None
    in_header = True
    times: list[float] = []
    cells: list[list[float]] = []
    row_lines: list[int] = []
    for lineno, line in iter_lines(path, WHAT):
        if in_header:
            if line.strip().lower() == "endheader":
                in_header = False
            elif lineno > MAX_HEADER_LINES:
                raise InputFileError(path, f"line {lineno}",
                                     f"'endheader' within {MAX_HEADER_LINES} lines", "none")
            else:
                key, eq, value = line.partition("=")
                if eq:
                    header[key.strip()] = value.strip()
            continue
        if not line.strip():
            continue
        words = line.split("\t")
        if columns is None:
            columns = [w.strip() for w in words]
            if columns[0].lower() != "time" or len(columns) < 2:
                raise InputFileError(path, f"line {lineno}", "column labels 'time<TAB>sensor...'",
                                     repr(line[:60]))
            if len(set(columns)) != len(columns):
                raise InputFileError(path, f"line {lineno}", "distinct column labels", columns)
            continue
        if len(words) != len(columns):
            raise InputFileError(path, f"line {lineno}", f"{len(columns)} tab-separated cells "
                                 "(time + one w,x,y,z per sensor)", f"{len(words)} cells")
        try:
            t = float(words[0])
        except ValueError:
            t = float("nan")
        if not np.isfinite(t):
            raise InputFileError(path, f"line {lineno}, column 'time'", "a time in seconds",
                                 repr(words[0][:40]))
        row = []
        for label, cell in zip(columns[1:], words[1:]):
            parts = cell.split(",")
            try:
                vals = [float(v) for v in parts] if len(parts) == 4 else []
            except ValueError:
                vals = []
            if len(vals) != 4:
                raise InputFileError(path, f"line {lineno}, column {label!r}",
                                     "a quaternion cell 'w,x,y,z'", repr(cell[:60]))
            row += vals
        times.append(t)
        cells.append(row)
        row_lines.append(lineno)
    if in_header:
        raise InputFileError(path, "header", "a line 'endheader'", "end of file")
    dtype = header.get("DataType", "Quaternion")
    if dtype.lower() != "quaternion":
        raise InputFileError(path, "header 'DataType'", "Quaternion (an orientation table)",
                             dtype)
    if columns is None or not cells:
        raise InputFileError(path, "rows", "column labels and at least one row after "
                             "'endheader'", "none")
    S = len(columns) - 1
    times_a = np.array(times)
    check_increasing(path, times_a, "column 'time'", lambda i: f"line {row_lines[i]}")
    raw = np.array(cells).reshape(len(times), S, 4)
    q = check_quats(path, "quaternion w,x,y,z", raw.reshape(-1, 4),
                    lambda i: f"line {row_lines[i // S]}, column {columns[1 + i % S]!r}")
    rate = recording_rate(path, header.get("DataRate"), "header 'DataRate'", times_a,
                          "a rate for a one-row table")
    meta = {k: v for k, v in header.items() if k not in ("DataType", "DataRate")}
    return ImuRecording(times_s=times_a, sensors=tuple(columns[1:]), quat_wxyz=q.reshape(raw.shape),
                        rate_hz=rate, frame="unknown", source=str(path), format="sto",
                        metadata=meta)



def write_sto(path: str | PathLike, recording: ImuRecording) -> None:
    """Write ``recording`` as an OpenSense quaternion table (atomic, full precision)."""
    for name in recording.sensors:
        if any(c in name for c in "\t\n,") or not name.strip():
            raise ShapeError(f"sensor name {name!r}: expected no tab, comma or newline "
                             "(an .sto column label)")
    with atomic_output(path, "w") as f:
        f.write(f"DataType=Quaternion\nversion=3\nOpenSimVersion=4.1\n"
                f"DataRate={recording.rate_hz!r}\nendheader\n")
        f.write("time\t" + "\t".join(recording.sensors) + "\n")
        for t, frame in zip(recording.times_s, recording.quat_wxyz):
            f.write(repr(float(t)) + "\t"
                    + "\t".join(",".join(repr(float(v)) for v in q) for q in frame) + "\n")
