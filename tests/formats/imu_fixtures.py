"""Recordings with known content, written by imupose's own writers, for the IMU reader tests."""

from __future__ import annotations

import numpy as np

from imupose.formats.imu import ImuRecording, write_imu

# Per format: a sensor naming all formats accept, and a clock on the format's tick grid.
TC_NAMES = ("R_UpLeg", "L_UpLeg", "Head")


def random_recording(T: int = 40, S: int = 3, rate: float = 100.0, seed: int = 0,
                     t0: float = 0.0, names=TC_NAMES, nan_every: int = 7) -> ImuRecording:
    """Random unit quaternions, a NaN reading every ``nan_every`` samples of sensor 1."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(T, S, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    if S > 1 and nan_every:
        q[::nan_every, 1] = np.nan
    times = t0 + np.arange(T) / rate
    return ImuRecording(times_s=times, sensors=tuple(names[:S]), quat_wxyz=q, rate_hz=rate,
                        frame="ENU")


def rate_of(fmt: str) -> float:
    return 60.0 if fmt == "totalcapture" else 100.0


def target(tmp_path, fmt: str):
    """Where ``write_imu`` puts a recording of ``fmt`` (a folder for per-sensor formats)."""
    name = {"mvnx": "rec.mvnx", "sto": "rec.sto", "totalcapture": "s1_acting1_Xsens.sensors",
            "csv": "rec.csv", "dot-csv": "dot", "mt-txt": "mt"}[fmt]
    return tmp_path / name


def write_one(tmp_path, fmt: str, rec: ImuRecording):
    """Write ``rec``; returns the path to read back."""
    p = target(tmp_path, fmt)
    write_imu(p, rec, fmt)
    return p


def quat_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sign-agnostic distance between quaternions (``q`` and ``-q`` are one rotation)."""
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))
