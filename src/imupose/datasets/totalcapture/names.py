"""Names in the Total Capture release and their map to imupose's ``totalcapture16``.

Sources (checked against the released readers, see the package docstring):
``gt_skel_gbl_pos.txt`` has the 21 Vicon joints of :data:`VICON_JOINTS` (header row);
``*_Xsens.sensors`` and the ``*_calib_imu_{ref,bone}.txt`` files name the 13 Xsens sensors
of :data:`XSENS_SENSORS`; the TotalCapture-Toolbox keeps 16 Vicon joints in the order of
:data:`TOTALCAPTURE16_FROM_VICON` (its ``joints_filter``), which is the ``totalcapture16``
preset's order.
"""

from __future__ import annotations

# The 13 Xsens sensor names are the file format's: defined beside its parser.
from imupose.formats.imu.totalcapture import XSENS_SENSORS  # noqa: F401 (re-exported)

VICON_JOINTS: tuple[str, ...] = (
    "Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Head",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot",
)

# totalcapture16 joint -> Vicon joint (the toolbox's ``joints_filter`` order).
TOTALCAPTURE16_FROM_VICON: dict[str, str] = {
    "root": "Hips", "rhip": "RightUpLeg", "rknee": "RightLeg", "rankle": "RightFoot",
    "lhip": "LeftUpLeg", "lknee": "LeftLeg", "lankle": "LeftFoot", "belly": "Spine",
    "neck": "Neck", "head": "Head", "lshoulder": "LeftArm", "lelbow": "LeftForeArm",
    "lwrist": "LeftHand", "rshoulder": "RightArm", "relbow": "RightForeArm",
    "rwrist": "RightHand",
}


# IMU limb (parent, child) of totalcapture16 -> the Xsens sensor on that limb.
SENSOR_OF_LIMB: dict[tuple[str, str], str] = {
    ("rhip", "rknee"): "R_UpLeg", ("rknee", "rankle"): "R_LowLeg",
    ("lhip", "lknee"): "L_UpLeg", ("lknee", "lankle"): "L_LowLeg",
    ("lshoulder", "lelbow"): "L_UpArm", ("lelbow", "lwrist"): "L_LowArm",
    ("rshoulder", "relbow"): "R_UpArm", ("relbow", "rwrist"): "R_LowArm",
}

# Xsens sensor -> the BVH joint whose OFFSET is the bone vector in the bone frame
# (the toolbox's ``imu_bone_vicon_end``: the bone's child joint).
BVH_CHILD_OF_SENSOR: dict[str, str] = {
    "L_UpArm": "LeftForeArm", "R_UpArm": "RightForeArm",
    "L_LowArm": "LeftHand", "R_LowArm": "RightHand",
    "L_UpLeg": "LeftLeg", "R_UpLeg": "RightLeg",
    "L_LowLeg": "LeftFoot", "R_LowLeg": "RightFoot",
}

# Action names of the release and the toolbox's action ids (``action_map``).
ACTION_IDS: dict[str, int] = {"rom": 1, "walking": 2, "acting": 3, "running": 4, "freestyle": 5}
ACTION_NAMES: dict[int, str] = {v: k for k, v in ACTION_IDS.items()}
# The paper's column labels: walking 2 -> "W2", freestyle 3 -> "FS3", acting 3 -> "A3".
ACTION_ABBREV: dict[str, str] = {
    "rom": "ROM", "walking": "W", "acting": "A", "running": "R", "freestyle": "FS",
}

INCH_MM = 25.4
NUM_CAMERAS = 8
# Video frames are 1920 x 1080 (the toolbox's canvas is (1079, 1919) as max row, max col).
IMAGE_SIZE = (1920, 1080)
