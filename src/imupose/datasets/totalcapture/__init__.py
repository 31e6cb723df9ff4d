r"""Total Capture (Trumble et al. 2017) in its real formats.

Two forms are read:

* the raw release (:mod:`.sequence`): ``calibration.cal`` (cameras, read by
  :mod:`imupose.geometry`), Vicon ``gt_skel_gbl_pos.txt`` (:mod:`.vicon`, inches -> mm),
  Xsens ``*_Xsens.sensors`` with ``*_calib_imu_ref.txt`` / ``*_calib_imu_bone.txt``
  (:mod:`.xsens`) and the BVH bone offsets, turned into unit limb directions
  (:mod:`.bones`: ``q_bone->world = q_ref ⊗ q_sensor ⊗ conj(q_bone)``), videos; frames are
  aligned by index and misaligned sequences are reported, never silently cut;
* the TotalCapture-Toolbox pickles with images in a folder or a zip (:mod:`.toolbox`).

Formats were checked against the TotalCapture-Toolbox (``gendata/gendb.py``,
``tools/data_tools.py``, ``gendata/config.yaml``), the paper's code (``lib/dataset/
totalcapture.py``, ``joints_dataset.py``) and two independent MATLAB readers of the
``.sensors`` and calibration files (gait-tech/gaittoolbox). Joint order: ``totalcapture16``.
"""

from .bones import (
    bone_orientations_world,
    direction_error_deg,
    limb_axes_from_bvh,
    limb_axes_from_vicon,
    limb_directions_world,
    limb_sensors,
)
from .names import ACTION_IDS, ACTION_NAMES, TOTALCAPTURE16_FROM_VICON, VICON_JOINTS, XSENS_SENSORS
from .sequence import (
    AlignmentReport,
    MisalignedSequenceError,
    TotalCaptureSequence,
    check_alignment,
    load_rig,
    load_sequence,
    sequence_paths,
)
from .toolbox import read_toolbox_frames
from .vicon import ViconPositions, read_vicon_positions
from .xsens import XsensRecording, read_imu_calibration, read_xsens_sensors

__all__ = [
    "ACTION_IDS", "ACTION_NAMES", "TOTALCAPTURE16_FROM_VICON", "VICON_JOINTS", "XSENS_SENSORS",
    "AlignmentReport", "MisalignedSequenceError", "TotalCaptureSequence", "ViconPositions",
    "XsensRecording", "bone_orientations_world", "check_alignment", "direction_error_deg",
    "limb_axes_from_bvh", "limb_axes_from_vicon", "limb_directions_world", "limb_sensors",
    "load_rig", "load_sequence", "read_imu_calibration", "read_toolbox_frames",
    "read_vicon_positions", "read_xsens_sensors", "sequence_paths",
]
