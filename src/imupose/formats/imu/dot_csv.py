r"""Movella (Xsens) DOT CSV exports: one file per sensor, one recording from several.

Layout (the DOT app / SDK logger)::

    sep=,                                   optional header lines 'Key:,value,,,'
    DeviceTag:,LeftShank,,,,
    OutputRate:,60Hz,,,,
    Measurement Mode:,Complete (Quaternion),,,
    StartTime:,2021-05-01 10:00:00.000 +0200,,,
                                            (blank)
    PacketCounter,SampleTimeFine,Quat_W,Quat_X,Quat_Y,Quat_Z,FreeAcc_X,...   labels
    1,123456789,0.99,0.01,...               rows

``SampleTimeFine``: microseconds of the sensor's clock, 32-bit (wraps every 71.6 min;
unwrapped here). Orientation (sensor to global, ENU for DOT): ``Quat_W..Z``, else
``Euler_X, Euler_Y, Euler_Z`` (roll, pitch, yaw degrees, ``Rz Ry Rx``); none -> all NaN.
Sensor name: ``DeviceTag``, else the file stem. Synchronised sensors share one clock,
so the files merge on ``SampleTimeFine`` (a sensor without a sample near an instant
reads NaN there).
"""

from __future__ import annotations

import re
from os import PathLike
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError, ShapeError
from imupose.io_safety import atomic_output, ensure_output_dir

from ._common import check_regular_file, files_of, merge_streams, unwrap_counter
from ._rotations import quat_to_euler_deg
from ._table import QUAT_DOT, orientation_columns, read_table, table_quats
from .recording import ImuRecording

WHAT = "Movella DOT CSV export"
US_PER_S = 1_000_000.0
_RATE = re.compile(r"^\s*([0-9.]+)\s*hz\s*$", re.I)


def _is_labels(cells: list[str]) -> bool:
    return "SampleTimeFine" in cells and cells[0] in ("PacketCounter", "SampleTimeFine")


def _choose(columns: list[str]) -> list[str]:
    kind, labels = orientation_columns(columns)
    return ["SampleTimeFine", *labels]


def _header_info(lines: list[str]) -> dict[str, str]:
    info: dict[str, str] = {}
    for line in lines:
        cells = [c.strip() for c in line.split(",")]
        if len(cells) >= 2 and cells[0].endswith(":") and cells[1]:
            info[cells[0][:-1].strip()] = cells[1]
    return info


def read_dot_csv(paths) -> ImuRecording:
    """Read DOT exports (a file, several, or a folder of ``.csv``) as one recording.

    Raises:
        InputFileError: naming file, line and column: no labels with ``SampleTimeFine``,
            wrong cell counts, bad numbers, time stamps that go back (other than the 32-bit
            wrap), bad quaternions, two files of one sensor, different declared rates.
    """
    files = files_of(paths, (".csv",), WHAT)
    names, times, quats, infos, kinds = [], [], [], [], []
    for p in files:
        p = check_regular_file(p, WHAT)
        table = read_table(p, WHAT, _is_labels, _choose, delimiter=",")
        info = _header_info(table.header)
        kind, labels = orientation_columns(table.columns)
        stf = table.col("SampleTimeFine")
        if np.isnan(stf).any():
            i = int(np.argmax(np.isnan(stf)))
            raise InputFileError(p, f"{table.where(i)}, column 'SampleTimeFine'",
                                 "a time stamp in microseconds", "an empty cell")
        t = unwrap_counter(p, stf, 32, "SampleTimeFine", table.where) / US_PER_S
        name = info.get("DeviceTag") or p.stem
        if name in names:
            raise InputFileError(p, "DeviceTag", f"one file per sensor ({name!r} is also "
                                 f"{files[names.index(name)]})", name)
        names.append(name)
        times.append(t)
        quats.append(table_quats(p, table, kind, labels))
        infos.append(info)
        kinds.append(kind)
    # Files started in different 71.6-minute laps of the 32-bit clock: bring them together.
    lap = 2.0 ** 32 / US_PER_S
    for s in range(1, len(times)):
        times[s] = times[s] - lap * np.round((times[s][0] - times[0][0]) / lap)
    rate = _rate(files, infos, times)
    t_all, q_all = merge_streams(files[0] if len(files) == 1 else files[0].parent, names,
                                 times, quats, rate)
    meta = {"clock": "SampleTimeFine (microseconds)", "files": str(len(files)),
            "orientation": ", ".join(sorted(set(kinds))),
            "frame": "ENU from the Movella DOT documentation (the file does not say)"}
    for key in ("FirmwareVersion", "AppVersion", "SyncStatus", "FilterProfile",
                "Measurement Mode", "StartTime"):
        if key in infos[0]:
            meta[key] = infos[0][key]
    source = str(files[0]) if len(files) == 1 else str(Path(files[0]).parent)
    return ImuRecording(times_s=t_all, sensors=tuple(names), quat_wxyz=q_all, rate_hz=rate,
                        frame="ENU", source=source, format="dot-csv", metadata=meta)


def _rate(files, infos, times) -> float:
    declared = []
    for p, info in zip(files, infos):
        if "OutputRate" in info:
            m = _RATE.match(info["OutputRate"])
            if not m or not float(m.group(1)) > 0:
                raise InputFileError(p, "header 'OutputRate'", "a rate like '60Hz'",
                                     info["OutputRate"])
            declared.append((p, float(m.group(1))))
    if declared:
        for p, r in declared:
            if abs(r - declared[0][1]) > 1e-6 * declared[0][1]:
                raise InputFileError(p, "header 'OutputRate'",
                                     f"the rate of {declared[0][0]}, {declared[0][1]:g} Hz", r)
        return declared[0][1]
    steps = np.concatenate([np.diff(t) for t in times])
    if not len(steps):
        raise InputFileError(files[0], "header 'OutputRate'",
                             "a declared rate for a one-sample recording", "none")
    return float(1.0 / np.median(steps))


def write_dot_csv(folder: str | PathLike, recording: ImuRecording,
                  orientation: str = "quat") -> list[Path]:
    """Write one DOT-style export per sensor, ``folder/<sensor>.csv`` (atomic each).

    ``SampleTimeFine`` holds the times in whole microseconds, modulo 2**32 as a sensor's
    clock wraps (times must be >= 0). ``orientation``: ``"quat"`` or ``"euler"``.
    """
    if orientation not in ("quat", "euler"):
        raise ShapeError(f"orientation: expected quat or euler, got {orientation!r}")
    us = np.round(recording.times_s * US_PER_S)
    if us.min() < 0:
        raise ShapeError("times_s: a DOT export's SampleTimeFine cannot hold negative times")
    us = np.mod(us, 2.0 ** 32).astype(np.int64)
    for name in recording.sensors:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
            raise ShapeError(f"sensor name {name!r}: expected letters, digits, '_', '.' or '-' "
                             "(it becomes a file name)")
    labels = list(QUAT_DOT) if orientation == "quat" else ["Euler_X", "Euler_Y", "Euler_Z"]
    mode = "Orientation (Quaternion)" if orientation == "quat" else "Orientation (Euler)"
    d = ensure_output_dir(folder)
    out = []
    for s, name in enumerate(recording.sensors):
        q = recording.quat_wxyz[:, s]
        vals = q if orientation == "quat" else quat_to_euler_deg(q)
        path = d / f"{name}.csv"
        with atomic_output(path, "w") as f:
            f.write(f"sep=,\nDeviceTag:,{name}\nOutputRate:,{recording.rate_hz!r}Hz\n"
                    f"Measurement Mode:,{mode}\nWritten by:,imupose (formats.imu.dot_csv)\n\n")
            f.write(",".join(["PacketCounter", "SampleTimeFine", *labels]) + "\n")
            for k in range(recording.num_samples):
                cells = [str(k % 65536), str(int(us[k]))]
                cells += ["NaN" if np.isnan(v) else repr(float(v)) for v in vals[k]]
                f.write(",".join(cells) + "\n")
        out.append(path)
    return out
