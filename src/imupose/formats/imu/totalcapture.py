r"""Total Capture Xsens files: ``*_Xsens.sensors`` and ``*_calib_imu_{ref,bone}.txt``.

The one parser of them: the dataset adapter (``imupose.datasets.totalcapture``) uses it.

Formats (checked against the TotalCapture-Toolbox readers ``parse_sensor_6axis`` and
``parse_calib_imu_*`` and two MATLAB readers of the release)::

    s1_acting1_Xsens.sensors
        13<TAB>4452                         number of sensors, number of frames
        1                                   frame index (1-based in the release)
        Head<TAB>qw qx qy qz ax ay az       one line per sensor: orientation (w, x, y, z)
        Sternum<TAB>...                     sensor -> IMU-inertial, then acceleration
        ...                                 (``*_Xsens_AuxFields.sensors`` adds gyroscope
                                            and magnetometer: 13 values per sensor line)
    s1_acting1_calib_imu_ref.txt / _bone.txt
        13                                  number of sensors
        Head qx qy qz qw                    stored x y z w (scalar LAST, unlike .sensors)

Quaternions here are scalar-first ``(w, x, y, z)`` once read; the ref and bone files are
reordered on reading. Non-finite orientations (a dropped reading) are kept as NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError, ShapeError
from imupose.io_safety import atomic_output
from imupose.jsonio import read_text

from ._common import check_quats
from .recording import ImuRecording

# The 13 sensor names of the release (``*_Xsens.sensors``, ``*_calib_imu_*.txt``).
XSENS_SENSORS: tuple[str, ...] = (
    "Head", "Sternum", "Pelvis", "L_UpArm", "R_UpArm", "L_LowArm", "R_LowArm",
    "L_UpLeg", "R_UpLeg", "L_LowLeg", "R_LowLeg", "L_Foot", "R_Foot",
)
RATE_HZ = 60.0  # Total Capture's Xsens stream (the paper and the toolbox); not in the file


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` -> unit quaternions (NaN stays NaN)."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)

# --------------------------------------------------------------------------- readers


@dataclass
class XsensRecording:
    """One ``*_Xsens.sensors`` file.

    Attributes:
        path: the file read.
        sensor_names: ``S`` names in the order of the first frame.
        frame_index: ``(F,)`` the file's frame numbers (1-based, consecutive when intact).
        quat_wxyz: ``(F, S, 4)`` sensor -> IMU-inertial orientation, unit, scalar first.
        acc: ``(F, S, 3)`` accelerometer (sensor frame) as stored.
        aux: ``(F, S, 6)`` gyroscope and magnetometer of AuxFields files, else ``None``.
        header_frames: the frame count the header announced.
    """

    path: str
    sensor_names: tuple[str, ...]
    frame_index: np.ndarray
    quat_wxyz: np.ndarray
    acc: np.ndarray
    aux: np.ndarray | None
    header_frames: int

    @property
    def num_frames(self) -> int:
        return int(self.quat_wxyz.shape[0])

    def sensor(self, name: str) -> int:
        if name not in self.sensor_names:
            raise InputFileError(self.path, "sensor names", f"a sensor {name!r}",
                                 self.sensor_names)
        return self.sensor_names.index(name)


def _ints(path: Path, lineno: int, line: str, count: int, what: str) -> list[int]:
    words = line.split()
    try:
        values = [int(w) for w in words]
    except ValueError:
        values = []
    if len(values) != count:
        raise InputFileError(path, f"line {lineno}", what, line.strip()[:60] or "an empty line")
    return values


def read_xsens_sensors(path: str | PathLike) -> XsensRecording:
    """Read ``*_Xsens.sensors`` into an :class:`XsensRecording` (see :func:`_read_sensors`)."""
    path, names, index, data, num_frames, width = _read_sensors(path)
    return XsensRecording(
        path=str(path), sensor_names=tuple(names), frame_index=index,
        quat_wxyz=quat_normalize(data[..., 0:4]), acc=data[..., 4:7].copy(),
        aux=data[..., 7:13].copy() if width == 13 else None, header_frames=num_frames,
    )


def _read_sensors(path: str | PathLike):
    """Read ``*_Xsens.sensors`` (7 values per sensor) or ``*_Xsens_AuxFields.sensors`` (13).

    Raises:
        InputFileError: naming the line, for a bad header, a missing frame-index line, a
            sensor line with the wrong column count or an unknown name, a frame whose
            sensors differ from the first frame's, or a file that ends before the
            announced number of frames (truncated).
    """
    path = Path(path)
    lines = read_text(path, "Xsens .sensors file").splitlines()
    if not lines:
        raise InputFileError(path, "line 1", "'<num sensors> <num frames>'", "an empty file")
    num_sensors, num_frames = _ints(path, 1, lines[0], 2, "'<num sensors> <num frames>'")
    if num_sensors < 1:
        raise InputFileError(path, "line 1", "a positive number of sensors", num_sensors)
    names: list[str] = []
    index = np.zeros(num_frames, dtype=np.int64)
    values: list[np.ndarray] = []
    width = None
    k = 1  # next line (0-based)
    for f in range(num_frames):
        if k >= len(lines) or not lines[k].strip():
            raise InputFileError(path, f"line {k + 1}",
                                 f"frame {f + 1} of {num_frames} announced on line 1",
                                 "end of file (truncated)")
        (index[f],) = _ints(path, k + 1, lines[k], 1, "a frame-index line (one integer)")
        k += 1
        frame_names = []
        for s in range(num_sensors):
            if k >= len(lines):
                raise InputFileError(path, f"line {k + 1}",
                                     f"sensor {s + 1} of {num_sensors} of frame {index[f]}",
                                     "end of file (truncated)")
            words = lines[k].split()
            if not words or words[0] not in XSENS_SENSORS:
                raise InputFileError(path, f"line {k + 1}",
                                     f"a sensor line '<name> qw qx qy qz ax ay az' with a name "
                                     f"in {XSENS_SENSORS}", lines[k].strip()[:60])
            if width is None:
                width = len(words) - 1
                if width not in (7, 13):
                    raise InputFileError(path, f"line {k + 1}",
                                         "7 values (quaternion w x y z, acceleration) or 13 "
                                         "(AuxFields: + gyroscope, magnetometer)", width)
            if len(words) - 1 != width:
                raise InputFileError(path, f"line {k + 1}",
                                     f"{width} values after the sensor name", len(words) - 1)
            try:
                values.append(np.array(words[1:], dtype=np.float64))
            except ValueError:
                raise InputFileError(path, f"line {k + 1}", "numbers after the sensor name",
                                     lines[k].strip()[:60]) from None
            frame_names.append(words[0])
            k += 1
        if f == 0:
            names = frame_names
            if len(set(names)) != len(names):
                raise InputFileError(path, "frame 1", "each sensor once", names)
        elif frame_names != names:
            raise InputFileError(path, f"frame {index[f]} (line {k - num_sensors + 1})",
                                 f"the sensors of the first frame in order {names}",
                                 frame_names)
    trailing = [j for j in range(k, len(lines)) if lines[j].strip()]
    if trailing:
        raise InputFileError(path, f"line {trailing[0] + 1}",
                             f"end of file after the {num_frames} frames announced on line 1",
                             lines[trailing[0]].strip()[:60])
    if num_frames == 0:
        raise InputFileError(path, "line 1", "at least one frame", "0 frames")
    data = np.stack(values).reshape(num_frames, num_sensors, width)  # (F, S, 7|13)
    return path, names, index, data, num_frames, width


def read_imu_calibration(path: str | PathLike) -> dict[str, np.ndarray]:
    """Read ``*_calib_imu_ref.txt`` or ``*_calib_imu_bone.txt``.

    Returns:
        sensor name -> ``(4,)`` unit quaternion, scalar first (the file's ``x y z w``
        reordered to ``w x y z``).
    Raises:
        InputFileError: a bad count line, a line without ``name x y z w``, an unknown or
            repeated sensor name, or fewer lines than the count (truncated).
    """
    path = Path(path)
    lines = read_text(path, "IMU calibration file").splitlines()
    if not lines:
        raise InputFileError(path, "line 1", "the number of sensors", "an empty file")
    (count,) = _ints(path, 1, lines[0], 1, "the number of sensors (one integer)")
    out: dict[str, np.ndarray] = {}
    for i in range(count):
        k = i + 1
        if k >= len(lines) or not lines[k].strip():
            raise InputFileError(path, f"line {k + 1}", f"sensor {i + 1} of {count}",
                                 "end of file (truncated)")
        words = lines[k].split()
        if len(words) != 5:
            raise InputFileError(path, f"line {k + 1}", "'<sensor> x y z w' (5 columns)",
                                 f"{len(words)} columns")
        name = words[0]
        if name not in XSENS_SENSORS or name in out:
            raise InputFileError(path, f"line {k + 1}", f"a new sensor name in {XSENS_SENSORS}",
                                 name)
        try:
            x, y, z, w = (float(v) for v in words[1:])
        except ValueError:
            raise InputFileError(path, f"line {k + 1}", "numbers x y z w",
                                 lines[k].strip()[:60]) from None
        q = np.array([w, x, y, z])
        if not np.isfinite(q).all() or np.linalg.norm(q) < 0.5:
            raise InputFileError(path, f"line {k + 1}", "a unit quaternion x y z w", words[1:])
        out[name] = quat_normalize(q)
    extra = [j for j in range(count + 1, len(lines)) if lines[j].strip()]
    if extra:
        raise InputFileError(path, f"line {extra[0] + 1}",
                             f"end of file after the {count} sensors announced on line 1",
                             lines[extra[0]].strip()[:60])
    return out


def read_totalcapture(path: str | PathLike) -> ImuRecording:
    """A Total Capture ``*_Xsens.sensors`` file as an :class:`ImuRecording` (the same
    parser as :func:`read_xsens_sensors`): frame ``i`` (1-based) at ``(i - 1) / 60`` s.

    Raises:
        InputFileError: as :func:`read_xsens_sensors`, and for frame indices that do not
            increase or a partly non-finite or non-unit quaternion (line named).
    """
    path, names, index, data, num_frames, width = _read_sensors(path)
    S = len(names)
    line_of_frame = [2 + f * (S + 1) for f in range(num_frames)]
    bad = np.diff(index) <= 0
    if bad.any():
        f = int(np.argmax(bad)) + 1
        raise InputFileError(path, f"line {line_of_frame[f]}", "frame indices that increase",
                             f"{index[f - 1]} then {index[f]}")
    q = check_quats(path, "qw qx qy qz", data[..., 0:4].reshape(-1, 4),
                    lambda i: f"line {line_of_frame[i // S] + 1 + i % S}")
    return ImuRecording(times_s=(index - 1) / RATE_HZ, sensors=tuple(names),
                        quat_wxyz=q.reshape(num_frames, S, 4), rate_hz=RATE_HZ,
                        frame="unknown", source=str(path), format="totalcapture",
                        metadata={"rate": "60 Hz (Total Capture's Xsens rate; the file "
                                          "does not say)",
                                  "clock": "frame index / 60 Hz"})


def write_totalcapture(path: str | PathLike, recording: ImuRecording,
                       acc: np.ndarray | None = None) -> None:
    """Write ``*_Xsens.sensors`` (atomic): frame indices ``round(t * 60) + 1`` (times
    must lie on the 60 Hz grid from 0, as the format has no clock of its own), per sensor
    ``qw qx qy qz ax ay az`` (``acc`` ``(T, S, 3)``, zeros if None). Names must be the
    release's (:data:`XSENS_SENSORS`), as its reader checks them."""
    index = np.round(recording.times_s * RATE_HZ).astype(np.int64) + 1
    if index.min() < 1 or np.abs((index - 1) / RATE_HZ - recording.times_s).max() > 1e-6:
        raise ShapeError("times_s: a .sensors file holds frames of the 60 Hz grid from 0 s")
    unknown = [n for n in recording.sensors if n not in XSENS_SENSORS]
    if unknown:
        raise ShapeError(f"sensors {unknown}: expected Total Capture names {XSENS_SENSORS}")
    T, S = recording.quat_wxyz.shape[:2]
    acc = np.zeros((T, S, 3)) if acc is None else np.asarray(acc, dtype=np.float64)
    if acc.shape != (T, S, 3):
        raise ShapeError(f"acc: expected {(T, S, 3)}, got {acc.shape}")
    with atomic_output(path, "w") as f:
        f.write(f"{S}\t{T}\n")
        for k in range(T):
            f.write(f"{index[k]}\n")
            for s, name in enumerate(recording.sensors):
                vals = [*recording.quat_wxyz[k, s].tolist(), *acc[k, s].tolist()]
                f.write(name + "\t" + " ".join(map(repr, vals)) + "\n")
