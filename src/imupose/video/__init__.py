"""Real cameras, real videos: decode, detect 2D, synchronise, estimate 3D, overlay.

``io`` (decoding, calibration checks), ``sync`` (time offsets), ``pipeline``
(:func:`run_video`), ``overlay`` (the reprojected skeleton video), ``stats``
(reprojection errors, limb lengths), ``imu_file`` (``--imu`` limb directions).
"""

from imupose.video.flips import apply_swaps, find_swaps
from imupose.video.fusion_frame import write_fusion_frame
from imupose.video.imu_file import read_imu_file
from imupose.video.imu_raw import ImuRawConfig, imu_from_raw
from imupose.video.io import check_videos, match_videos, probe_video, read_frames
from imupose.video.overlay import overlay_frame
from imupose.video.pipeline import (
    VideoConfig,
    VideoResult,
    ViewDetections,
    detect_video,
    estimate_from_detections,
    run_video,
    summary_text,
)
from imupose.video.stats import format_table, reprojection_errors
from imupose.video.sync import aligned_frames, estimate_offsets

__all__ = [
    "ImuRawConfig",
    "VideoConfig",
    "VideoResult",
    "ViewDetections",
    "aligned_frames",
    "apply_swaps",
    "check_videos",
    "detect_video",
    "estimate_from_detections",
    "estimate_offsets",
    "find_swaps",
    "imu_from_raw",
    "format_table",
    "match_videos",
    "overlay_frame",
    "probe_video",
    "read_frames",
    "read_imu_file",
    "reprojection_errors",
    "run_video",
    "summary_text",
    "write_fusion_frame",
]
