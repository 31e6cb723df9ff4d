"""Sensor maps: shipped defaults, hostile YAML, which sensor is on which IMU limb."""

from __future__ import annotations

import numpy as np
import pytest
from imu_fixtures import random_recording

from imupose.errors import InputFileError
from imupose.formats.imu import limb_sensors, load_sensor_map
from imupose.formats.imu.mvnx import MVN_SENSORS_17
from imupose.formats.imu.totalcapture import XSENS_SENSORS
from imupose.skeleton import TOTALCAPTURE16


@pytest.mark.parametrize("name,names", [("mvn", MVN_SENSORS_17), ("totalcapture", XSENS_SENSORS)])
def test_shipped_maps_cover_every_imu_limb(name, names):
    m = load_sensor_map(name)
    rec = random_recording(S=len(names), names=names, nan_every=0)
    limbs = limb_sensors(rec, m)
    assert limbs.limbs == TOTALCAPTURE16.imu_limbs
    assert all(n is not None for n in limbs.names)
    assert [rec.sensors[i] for i in limbs.index] == list(limbs.names)
    assert len(limbs.unused) == len(names) - 8


def test_totalcapture_map_is_the_dataset_table():
    from imupose.datasets.totalcapture.names import SENSOR_OF_LIMB
    m = load_sensor_map("totalcapture")
    assert {v: k for k, v in m.sensors.items()} == SENSOR_OF_LIMB


def test_missing_sensors_are_named(tmp_path):
    rec = random_recording(S=3, names=("R_UpLeg", "L_UpLeg", "Head"))
    with pytest.raises(InputFileError, match=r"sensors: expected the sensors of the map .*"
                       r"got missing \['R_LowLeg'"):
        limb_sensors(rec, load_sensor_map("totalcapture"))
    limbs = limb_sensors(rec, load_sensor_map("totalcapture"), allow_missing=True)
    assert limbs.names[0] == "R_UpLeg" and limbs.names[1] is None and limbs.index[1] == -1
    other = random_recording(S=2, names=("a", "b"))
    with pytest.raises(InputFileError, match="a sensor on at least one IMU limb"):
        limb_sensors(other, load_sensor_map("mvn"), allow_missing=True)


@pytest.mark.parametrize("text,match", [
    ("sensors: [1, 2]", "sensors: expected a mapping"),
    ("sensors:\n  A: [rhip, knee]", r"sensors\.A: expected joints of totalcapture16"),
    ("sensors:\n  A: [rhip, rankle]", r"sensors\.A: expected a limb of totalcapture16"),
    ("sensors:\n  A: [rhip, rknee]\n  B: [rhip, rknee]", r"sensors\.B: expected one sensor per"),
    ("sensors:\n  A: rhip", r"sensors\.A: expected \[parent joint, child joint\]"),
    ("skeleton: nope\nsensors: {}", "skeleton: expected an imupose skeleton preset"),
    ("sensors: {A: [rhip, rknee]\n", "line 2: expected valid YAML"),
    ("!!python/object/apply:os.system ['echo hi']", "expected valid YAML"),
])
def test_bad_sensor_maps(tmp_path, text, match):
    p = tmp_path / "map.yaml"
    p.write_text(text)
    with pytest.raises(InputFileError, match=match):
        load_sensor_map(p)


def test_a_user_map(tmp_path):
    p = tmp_path / "map.yaml"
    p.write_text("skeleton: h36m17\nsensors:\n  thigh: [lhip, lknee]\n")
    rec = random_recording(S=2, names=("thigh", "other"))
    limbs = limb_sensors(rec, load_sensor_map(p))
    assert limbs.names.count("thigh") == 1 and np.sum(limbs.index >= 0) == 1
    assert limbs.unused == ("other",)
