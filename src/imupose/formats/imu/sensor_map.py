"""Sensor maps: which IMU sensor sits on which limb of the skeleton (YAML).

::

    skeleton: totalcapture16          # an imupose.skeleton preset
    sensors:                          # sensor name (as the recording names it) ->
      R_UpLeg: [rhip, rknee]          #   [parent joint, child joint], a limb of the skeleton

Shipped maps (``load_sensor_map("mvn")``, ``load_sensor_map("totalcapture")``): MVN segment
/ sensor labels and Total Capture's sensor names, in ``imupose/assets/imu_maps``. Files are
read with ``yaml.safe_load`` (nothing in them runs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np
import yaml

from imupose.errors import ImuposeError, InputFileError
from imupose.jsonio import read_text
from imupose.skeleton import Skeleton, get_skeleton

from .recording import ImuRecording

ASSETS = Path(__file__).resolve().parents[2] / "assets" / "imu_maps"
SHIPPED = ("mvn", "totalcapture")


@dataclass(frozen=True)
class SensorMap:
    """Attributes: skeleton (preset name), sensors (sensor -> (parent, child) joint
    names), source (the file, for messages)."""

    skeleton: str
    sensors: dict[str, tuple[str, str]]
    source: str = ""


@dataclass(frozen=True)
class LimbSensors:
    """The sensor of each IMU limb of a skeleton, in ``skeleton.imu_limbs`` order.

    Attributes:
        limbs: ``L`` (parent, child) joint names.
        names: ``L`` sensor names, None where the map gives the limb no sensor.
        index: ``(L,)`` int, the sensor's column in the recording, -1 where none.
        unused: the recording's sensors on no IMU limb (listed by ``imu inspect``).
    """

    limbs: tuple[tuple[str, str], ...]
    names: tuple[str | None, ...]
    index: np.ndarray
    unused: tuple[str, ...] = field(default=())


def load_sensor_map(path_or_name: str | PathLike) -> SensorMap:
    """Read a sensor map YAML, or a shipped one by name (:data:`SHIPPED`).

    Raises:
        InputFileError: naming the file and key: not a mapping, an unknown skeleton, a
            sensor whose value is not two joint names, a joint the skeleton does not have,
            two joints that are not a limb, two sensors on one limb.
    """
    name = str(path_or_name)
    path = ASSETS / f"{name}.yaml" if name in SHIPPED else Path(path_or_name)
    text = read_text(path, "sensor map (YAML)", max_bytes=1 << 20)
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "YAML"
        raise InputFileError(path, where, "valid YAML", str(e).splitlines()[0]) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("sensors"), dict):
        raise InputFileError(path, "sensors", "a mapping 'sensors: {name: [parent, child]}'",
                             type(doc.get("sensors") if isinstance(doc, dict) else doc).__name__)
    skel_name = doc.get("skeleton", "totalcapture16")
    try:
        skel = get_skeleton(str(skel_name))
    except ImuposeError as e:
        raise InputFileError(path, "skeleton", "an imupose skeleton preset", e) from None
    sensors: dict[str, tuple[str, str]] = {}
    taken: dict[tuple[str, str], str] = {}
    for sensor, limb in doc["sensors"].items():
        key = f"sensors.{sensor}"
        pair = isinstance(limb, list) and len(limb) == 2
        if not (pair and all(isinstance(j, str) for j in limb)):
            raise InputFileError(path, key, "[parent joint, child joint]", limb)
        unknown = [j for j in limb if j not in skel.joint_names]
        if unknown:
            raise InputFileError(path, key, f"joints of {skel.name} {list(skel.joint_names)}",
                                 unknown)
        parent, child = limb
        if skel.parents[skel.index(child)] != skel.index(parent):
            raise InputFileError(path, key, f"a limb of {skel.name} (parent, child)", limb)
        if (parent, child) in taken:
            raise InputFileError(path, key, f"one sensor per limb ({parent}->{child} is "
                                 f"also {taken[(parent, child)]!r})", sensor)
        taken[(parent, child)] = str(sensor)
        sensors[str(sensor)] = (parent, child)
    return SensorMap(skeleton=skel.name, sensors=sensors, source=str(path))


def limb_sensors(recording: ImuRecording, sensor_map: SensorMap,
                 skeleton: Skeleton | None = None, allow_missing: bool = False) -> LimbSensors:
    """Which of the recording's sensors is on each IMU limb of the skeleton.

    Args:
        skeleton: default the map's preset; its ``imu_limbs`` order the result.
        allow_missing: accept map sensors the recording lacks (their limbs get none);
            otherwise they are an error.
    Raises:
        InputFileError: naming the recording and the map: sensors of the map missing from
            the recording, or no IMU limb with a sensor.
    """
    skel = skeleton or get_skeleton(sensor_map.skeleton)
    missing = [s for s in sensor_map.sensors if s not in recording.sensors]
    if missing and not allow_missing:
        raise InputFileError(recording.source or None, "sensors",
                             f"the sensors of the map {sensor_map.source} "
                             f"(the recording has {list(recording.sensors)})",
                             f"missing {missing}")
    of_limb = {limb: s for s, limb in sensor_map.sensors.items() if s in recording.sensors}
    names = tuple(of_limb.get(tuple(limb)) for limb in skel.imu_limbs)
    if not any(n is not None for n in names):
        raise InputFileError(recording.source or None, "sensors",
                             f"a sensor on at least one IMU limb of {skel.name} by the map "
                             f"{sensor_map.source}", list(recording.sensors))
    index = np.array([-1 if n is None else recording.sensors.index(n) for n in names])
    used = {n for n in names if n is not None}
    return LimbSensors(limbs=tuple(tuple(limb) for limb in skel.imu_limbs), names=names,
                       index=index, unused=tuple(s for s in recording.sensors if s not in used))
