r"""One IMU recording in memory, whatever file it came from: :class:`ImuRecording`.

Every IMU reader of :mod:`imupose.formats.imu` returns this object, and every later stage
(time alignment, calibration from video, reliability) reads only it. Conventions:

- ``times_s`` ``(T,)`` float64: seconds on the *IMU's own clock*, strictly increasing; the
  offset and drift to the video clock are estimated later, never assumed here.
- ``quat_wxyz`` ``(T, S, 4)`` float64: the orientation of each sensor frame in the IMU global
  frame, ``q_sensor_to_global`` with scalar first (``w, x, y, z``), so that a vector
  ``v_global = q * v_sensor * q^-1``; unit norm, or all-NaN where the sensor has no reading
  at that instant (dropped packet, sensor off, gap between files).
- ``sensors`` ``(S,)``: the names the file gives (MVN segment or sensor labels, Movella DOT
  tags, Total Capture sensor names); a sensor map (YAML) ties them to skeleton limbs.
- ``rate_hz``: the nominal sample rate the file declares (or the median of its time steps).
- ``frame``: the global frame convention the file declares (e.g. ``"ENU"``, ``"NWU"``,
  ``"NED"``, ``"unknown"``); imupose estimates the IMU-global-to-world rotation from the
  video either way, the declared frame is informative only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imupose.errors import ShapeError


@dataclass(frozen=True)
class ImuRecording:
    """Orientations of ``S`` sensors at ``T`` instants of the IMU clock (module doc).

    Attributes:
        times_s: ``(T,)`` float64 seconds, IMU clock, strictly increasing.
        sensors: ``S`` sensor names, unique.
        quat_wxyz: ``(T, S, 4)`` float64 sensor-to-IMU-global, unit or NaN (no reading).
        rate_hz: nominal sample rate, Hz (> 0).
        frame: the global frame the file declares (``"unknown"`` when it says nothing).
        source: the file (or folder) it was read from, for messages.
        format: the reader's name (``"mvnx"``, ``"dot-csv"``, ...).
        metadata: anything else worth showing (``imupose imu inspect``), str -> str.
    """

    times_s: np.ndarray
    sensors: tuple[str, ...]
    quat_wxyz: np.ndarray
    rate_hz: float
    frame: str = "unknown"
    source: str = ""
    format: str = ""
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        times = np.asarray(self.times_s, dtype=np.float64)
        quats = np.asarray(self.quat_wxyz, dtype=np.float64)
        sensors = tuple(str(s) for s in self.sensors)
        if times.ndim != 1 or len(times) < 1:
            raise ShapeError(f"ImuRecording.times_s: expected (T,) with T >= 1, got {times.shape}")
        if not np.isfinite(times).all() or (len(times) > 1 and np.any(np.diff(times) <= 0)):
            raise ShapeError("ImuRecording.times_s: expected finite, strictly increasing seconds")
        if len(set(sensors)) != len(sensors) or not sensors:
            raise ShapeError(f"ImuRecording.sensors: expected unique names, got {sensors}")
        if quats.shape != (len(times), len(sensors), 4):
            raise ShapeError(f"ImuRecording.quat_wxyz: expected {(len(times), len(sensors), 4)}"
                             f" (T, S, 4), got {quats.shape}")
        rate = float(self.rate_hz)
        if not (np.isfinite(rate) and rate > 0):
            raise ShapeError(f"ImuRecording.rate_hz: expected a rate > 0 Hz, got {self.rate_hz}")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "quat_wxyz", quats)
        object.__setattr__(self, "sensors", sensors)
        object.__setattr__(self, "rate_hz", rate)

    @property
    def num_samples(self) -> int:
        return len(self.times_s)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])

    def valid(self) -> np.ndarray:
        """``(T, S)`` bool: the sensor has a reading at that instant."""
        return np.isfinite(self.quat_wxyz).all(axis=-1)

    def sensor(self, name: str) -> np.ndarray:
        """``(T, 4)`` quaternions of one sensor; a :class:`KeyError` names the known ones."""
        try:
            return self.quat_wxyz[:, self.sensors.index(name)]
        except ValueError:
            raise KeyError(f"no sensor {name!r} in {self.source or 'the recording'}; "
                           f"sensors: {list(self.sensors)}") from None
