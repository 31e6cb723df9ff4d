"""Making calibrations: intrinsics from boards, extrinsics from boards or from a person."""

from imupose.calibrate.board import detect_board, parse_board
from imupose.calibrate.compare import compare_rigs
from imupose.calibrate.extrinsics_board import extrinsics_from_board
from imupose.calibrate.intrinsics import (
    calibrate_intrinsics,
    rms_with_fixed_distortion,
    rms_with_fixed_intrinsics,
)
from imupose.calibrate.person import extrinsics_from_person
from imupose.calibrate.person_frame import limb_lengths
from imupose.calibrate.person_sync import offsets_from_essential
from imupose.calibrate.synthetic_board import (
    board_centre_offset,
    random_board_poses,
    render_session,
    true_corners,
)

__all__ = [
    "board_centre_offset",
    "calibrate_intrinsics",
    "compare_rigs",
    "detect_board",
    "extrinsics_from_board",
    "extrinsics_from_person",
    "limb_lengths",
    "offsets_from_essential",
    "parse_board",
    "random_board_poses",
    "render_session",
    "rms_with_fixed_distortion",
    "rms_with_fixed_intrinsics",
    "true_corners",
]
