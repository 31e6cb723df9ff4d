"""One entry point for every IMU format: :func:`detect_imu_format`, :func:`read_imu`,
:func:`write_imu`.

Formats (``--imu-format`` names): ``mvnx`` (Xsens MVN), ``dot-csv`` (Movella DOT, one file
per sensor), ``mt-txt`` (Xsens MT Manager, one file per sensor), ``sto`` (OpenSense
quaternion table), ``totalcapture`` (``*_Xsens.sensors``), ``csv`` (the plain
``time,sensor,w,x,y,z``). The format comes from the extension, and for ``.csv`` / ``.txt``
and folders from the first lines of the file(s).
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

from imupose.errors import InputFileError, ShapeError

from ._common import check_regular_file, files_of, iter_lines
from .dot_csv import read_dot_csv, write_dot_csv
from .mt_txt import read_mt_txt, write_mt_txt
from .mvnx import read_mvnx, write_mvnx
from .plain_csv import read_plain_csv, write_plain_csv
from .recording import ImuRecording
from .sto import read_sto, write_sto
from .totalcapture import read_totalcapture, write_totalcapture

IMU_FORMATS = ("mvnx", "dot-csv", "mt-txt", "sto", "totalcapture", "csv")
MULTI_FILE = ("dot-csv", "mt-txt")  # one file per sensor: a folder or several files
_BY_SUFFIX = {".mvnx": "mvnx", ".sto": "sto", ".sensors": "totalcapture"}


def _sniff(path: Path) -> str | None:
    """``csv`` / ``dot-csv`` / ``mt-txt`` from the first lines of a ``.csv`` or ``.txt``."""
    check_regular_file(path, "IMU recording")
    for lineno, line in iter_lines(path, "IMU recording"):
        text = line.strip()
        cells = [c.strip() for c in text.replace("\t", ",").replace(";", ",").split(",")]
        if [c.lower() for c in cells] == ["time", "sensor", "w", "x", "y", "z"]:
            return "csv"
        if text.startswith("//") or text.startswith("PacketCounter" + "\t"):
            return "mt-txt"
        if text.startswith(("sep=", "DeviceTag:")) or "SampleTimeFine" in cells:
            return "dot-csv" if path.suffix.lower() == ".csv" else "mt-txt"
        if text.startswith("PacketCounter"):
            return "mt-txt" if path.suffix.lower() == ".txt" else "dot-csv"
        if lineno >= 50:
            break
    return None


def detect_imu_format(path) -> str:
    """The format name of a file, a folder, or a list of files (all of one format).

    Raises:
        InputFileError: naming the file whose format is not recognised, or a folder of
            mixed formats.
    """
    if not isinstance(path, (str, PathLike)):
        found = {detect_imu_format(p) for p in path}
        if len(found) != 1:
            raise InputFileError(None, "inputs", "files of one IMU format", sorted(found))
        return found.pop()
    p = Path(path)
    if p.is_dir():
        files = files_of(p, (".csv", ".txt"), "IMU export")
        kinds = {_sniff(f) for f in files} - {None}
        if len(kinds) != 1 or not kinds <= set(MULTI_FILE):
            raise InputFileError(p, "folder", "Movella DOT .csv or MT Manager .txt exports, "
                                 "one per sensor", sorted(k for k in kinds if k) or "none")
        return kinds.pop()
    suffix = p.suffix.lower()
    if suffix in _BY_SUFFIX:
        return _BY_SUFFIX[suffix]
    kind = _sniff(p) if suffix in (".csv", ".txt", "") else None
    if kind is None:
        raise InputFileError(p, "format", f"an IMU recording ({', '.join(IMU_FORMATS)}; "
                             "give --imu-format to force one)", f"unrecognised {suffix or 'file'}")
    return kind


def read_imu(path, format: str | None = None, **options) -> ImuRecording:
    """Read an IMU recording of any supported format.

    Args:
        path: a file, a folder (``dot-csv``, ``mt-txt``), or a list of files (one per
            sensor for those two formats).
        format: one of :data:`IMU_FORMATS`; None detects it (:func:`detect_imu_format`).
        options: reader options (``source=`` for mvnx, ``rate_hz=`` for mt-txt).
    """
    fmt = detect_imu_format(path) if format is None else format
    if fmt not in IMU_FORMATS:
        raise ShapeError(f"IMU format: expected one of {IMU_FORMATS}, got {fmt!r}")
    many = not isinstance(path, (str, PathLike))
    if fmt in MULTI_FILE:
        return (read_dot_csv if fmt == "dot-csv" else read_mt_txt)(path, **options)
    if many:
        items = list(path)
        if len(items) != 1:
            raise InputFileError(None, "inputs", f"one {fmt} file", f"{len(items)} files")
        path = items[0]
    readers = {"mvnx": read_mvnx, "sto": read_sto, "totalcapture": read_totalcapture,
               "csv": read_plain_csv}
    return readers[fmt](path, **options)


def write_imu(path: str | PathLike, recording: ImuRecording, format: str, **options):
    """Write ``recording`` in ``format``: a file, or for ``dot-csv`` / ``mt-txt`` a folder
    of one file per sensor. Options go to the writer (``orientation=``, ``delimiter=``)."""
    writers = {"mvnx": lambda p, r, **o: write_mvnx(p, sensors=r, **o), "sto": write_sto,
               "totalcapture": write_totalcapture, "csv": write_plain_csv,
               "dot-csv": write_dot_csv, "mt-txt": write_mt_txt}
    if format not in writers:
        raise ShapeError(f"IMU format: expected one of {IMU_FORMATS}, got {format!r}")
    return writers[format](path, recording, **options)
