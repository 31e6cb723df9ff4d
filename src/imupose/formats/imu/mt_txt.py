r"""Xsens MT Manager ``.txt`` exports (MTw / Awinda; the files OpenSense reads): one file
per sensor, one recording from several.

Layout (the OpenSense example files, Apache-2.0, opensim-core)::

    // Start Time: Unknown                  '//' header lines; older firmware: 'Update
    // Update Rate: 100.0Hz                 Rate', newer MT Manager: 'DeviceId',
    // Filter Profile: human (46.1)         'Coordinate system: ENU', versions
    PacketCounter<TAB>SampleTimeFine<TAB>...<TAB>Quat_q0<TAB>...   column labels
    04097<TAB><TAB>...                      rows; empty cell or NaN = no value

Delimiters: tab, comma, semicolon or space (empty cells kept: split on each delimiter).
Orientation (sensor to global): ``Quat_q0..q3`` (w x y z), else the matrix
``Mat[i][j]`` (row i, column j of R, labels listed column-major), else ``Roll, Pitch,
Yaw`` degrees (``Rz(yaw) Ry(pitch) Rx(roll)``); a file with none (accelerations only)
reads as all NaN, said in ``metadata["orientation"]``.

Time: ``SampleTimeFine`` (10 kHz ticks, 32-bit, wraps) when every row has it, else
``PacketCounter`` (16-bit, wraps) over the rate. Rate: ``Update Rate``, else the
``SampleTimeFine`` steps, else assumed :data:`ASSUMED_RATE_HZ` (said in the metadata).
Sensor name: ``DeviceId``, else the file name's last ``_`` part (OpenSense's convention,
``MT_012005D6_009-001_00B421E6.txt`` -> ``00B421E6``). Several files merge on their time
stamps (an Awinda master stamps all sensors with one clock).
"""

from __future__ import annotations

import re
from os import PathLike
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError, ShapeError
from imupose.io_safety import atomic_output, ensure_output_dir

from ._common import check_regular_file, files_of, merge_streams, unwrap_counter
from ._rotations import quat_to_euler_deg, quat_to_matrix
from ._table import MATRIX, QUAT_MT, orientation_columns, read_table, table_quats
from .recording import ImuRecording

WHAT = "Xsens MT Manager export (.txt)"
TICKS_PER_S = 10_000.0  # SampleTimeFine of MT devices
ASSUMED_RATE_HZ = 100.0  # MTw default, used only when a file declares no rate and no clock
_RATE = re.compile(r"update rate:\s*([0-9.]+)\s*hz", re.I)


def _is_labels(cells: list[str]) -> bool:
    return bool(cells) and cells[0] in ("PacketCounter", "SampleTimeFine")


def _choose(columns: list[str]) -> list[str]:
    kind, labels = orientation_columns(columns)
    return [c for c in ("PacketCounter", "SampleTimeFine") if c in columns] + list(labels)


def _header_info(lines: list[str]) -> dict[str, str]:
    info: dict[str, str] = {}
    for line in lines:
        text = line.lstrip("/").strip()
        key, colon, value = text.partition(":")
        if colon and value.strip():
            info[key.strip()] = value.strip()
    return info


def _declared_rate(info: dict[str, str]) -> float | None:
    m = _RATE.search(f"update rate: {info['Update Rate']}") if "Update Rate" in info else None
    return float(m.group(1)) if m else None


def _read_one(path: Path):
    """One file -> (name, ticks or None, counter or None, quats, info, kind, where_of)."""
    path = check_regular_file(path, WHAT)
    table = read_table(path, WHAT, _is_labels, _choose)
    info = _header_info(table.header)
    kind, labels = orientation_columns(table.columns)
    quats = table_quats(path, table, kind, labels)
    stf = table.col("SampleTimeFine") if "SampleTimeFine" in table.wanted else None
    if stf is not None and np.isnan(stf).any():
        stf = None  # firmware that leaves it empty: the packet counter is the clock
    counter = table.col("PacketCounter") if "PacketCounter" in table.wanted else None
    if stf is None and (counter is None or np.isnan(counter).any()):
        i = 0 if counter is None else int(np.argmax(np.isnan(counter)))
        raise InputFileError(path, f"{table.where(i)}, column 'PacketCounter'",
                             "a SampleTimeFine or PacketCounter on every row", "an empty cell")
    name = info.get("DeviceId") or path.stem.rsplit("_", 1)[-1]
    return name, stf, counter, quats, info, kind, table.where, path


def read_mt_txt(paths, rate_hz: float | None = None) -> ImuRecording:
    """Read MT Manager exports (a file, several, or a folder of ``.txt``) as one recording.

    Args:
        paths: file(s) or a folder.
        rate_hz: the rate when the files declare none and carry no ``SampleTimeFine``
            (default :data:`ASSUMED_RATE_HZ`, said in the metadata).
    Raises:
        InputFileError: naming file, line and column (module doc), or two files of one
            sensor, files of different rates or clocks.
    """
    files = files_of(paths, (".txt",), WHAT)
    ones = [_read_one(p) for p in files]
    names = [o[0] for o in ones]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise InputFileError(ones[i][7], "sensor", f"one file per sensor ({n!r} is also "
                                 f"{ones[names.index(n)][7]})", n)
    declared = [_declared_rate(o[4]) for o in ones]
    use_ticks = all(o[1] is not None for o in ones)
    meta: dict[str, str] = {}
    times, quats = [], []
    for o in ones:
        name, stf, counter, q, info, kind, where, path = o
        if use_ticks:
            t = unwrap_counter(path, stf, 32, "SampleTimeFine", where) / TICKS_PER_S
        else:
            t = unwrap_counter(path, counter, 16, "PacketCounter", where)
        times.append(t)
        quats.append(q)
    rates = [d for d in declared if d is not None]
    if rates and any(abs(r - rates[0]) > 1e-6 * rates[0] for r in rates):
        bad = next(o[7] for o, d in zip(ones, declared) if d is not None and d != rates[0])
        raise InputFileError(bad, "header 'Update Rate'", f"the rate of the other files, "
                             f"{rates[0]:g} Hz", [d for d in declared])
    if rates:
        rate = rates[0]
    elif use_ticks:
        steps = np.concatenate([np.diff(t) for t in times if len(t) > 1] or [np.array([])])
        rate = float(1.0 / np.median(steps)) if len(steps) else (rate_hz or ASSUMED_RATE_HZ)
    else:
        rate = float(rate_hz or ASSUMED_RATE_HZ)
        meta["rate"] = (f"{rate:g} Hz assumed: the file declares no rate and has no "
                        "SampleTimeFine" if rate_hz is None else f"{rate:g} Hz given")
    if not use_ticks:
        times = [t / rate for t in times]
        meta["clock"] = "PacketCounter / rate (no SampleTimeFine)"
    else:
        meta["clock"] = "SampleTimeFine (10 kHz ticks)"
    t_all, q_all = merge_streams(files[0] if len(files) == 1 else files[0].parent, names,
                                 times, quats, rate)
    first = ones[0][4]
    frame = first.get("Coordinate system", "unknown")
    kinds = sorted({o[5] for o in ones})
    meta["orientation"] = ", ".join("none in the file (no Quat/Mat/Euler columns): all NaN"
                                    if k == "none" else k for k in kinds)
    for key in ("MT Manager version", "Firmware Version", "Filter Profile", "Start Time"):
        if key in first:
            meta[key] = first[key]
    meta["files"] = str(len(files))
    source = str(files[0]) if len(files) == 1 else str(Path(files[0]).parent)
    return ImuRecording(times_s=t_all, sensors=tuple(names), quat_wxyz=q_all, rate_hz=rate,
                        frame=frame, source=source, format="mt-txt", metadata=meta)


def write_mt_txt(folder: str | PathLike, recording: ImuRecording, orientation: str = "quat",
                 delimiter: str = "\t", prefix: str = "MT_imupose") -> list[Path]:
    """Write one MT Manager-style export per sensor, ``folder/<prefix>_<sensor>.txt``.

    ``SampleTimeFine`` holds the times in 10 kHz ticks (so times are rounded to 100 us,
    as a real export's are; they must be >= 0), ``PacketCounter`` the sample index.
    Args:
        orientation: ``"quat"`` (Quat_q0..q3), ``"matrix"`` (Mat[i][j]) or ``"euler"``.
        delimiter: ``"\\t"``, ``","``, ``";"`` or ``" "``.
    Returns:
        the files written (each atomically).
    """
    if orientation not in ("quat", "matrix", "euler"):
        raise ShapeError(f"orientation: expected quat, matrix or euler, got {orientation!r}")
    if delimiter not in ("\t", ",", ";", " "):
        raise ShapeError(f"delimiter: expected tab, comma, semicolon or space, got {delimiter!r}")
    ticks = np.round(recording.times_s * TICKS_PER_S)
    if ticks.min() < 0:
        raise ShapeError("times_s: an MT export's SampleTimeFine cannot hold negative times")
    ticks = np.mod(ticks, 2.0 ** 32).astype(np.int64)
    _check_names(recording.sensors)
    labels = {"quat": list(QUAT_MT), "matrix": list(MATRIX), "euler": ["Roll", "Pitch", "Yaw"]}
    d = ensure_output_dir(folder)
    out = []
    for s, name in enumerate(recording.sensors):
        q = recording.quat_wxyz[:, s]
        if orientation == "quat":
            vals = q
        elif orientation == "matrix":
            vals = quat_to_matrix(q).transpose(0, 2, 1).reshape(-1, 9)  # column-major
        else:
            vals = quat_to_euler_deg(q)
        head = [f"// Update Rate: {recording.rate_hz!r}Hz", f"//  DeviceId: {name}",
                f"// Coordinate system: {recording.frame}",
                "// Written by imupose (formats.imu.mt_txt)",
                delimiter.join(["PacketCounter", "SampleTimeFine", *labels[orientation]])]
        path = d / f"{prefix}_{name}.txt"
        with atomic_output(path, "w") as f:
            f.write("\n".join(head) + "\n")
            for k in range(recording.num_samples):
                cells = [f"{k % 65536:05d}", str(int(ticks[k]))]
                cells += ["NaN" if np.isnan(v) else repr(float(v)) for v in vals[k]]
                f.write(delimiter.join(cells) + "\n")
        out.append(path)
    return out


def _check_names(names) -> None:
    for name in names:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
            raise ShapeError(f"sensor name {name!r}: expected letters, digits, '_', '.' or '-' "
                             "(it becomes part of a file name)")
