"""``imupose video CALIB VIDEO... [--imu FILE] -o OUT``: 3D poses from calibrated videos.

Reads the calibration (any format imupose reads), decodes the videos, runs a 2D backend
per view (``--backend mediapipe``: MediaPipe Pose keypoints as Gaussians, the optional
extra ``imupose[mediapipe]``; ``--backend mediapipe-heatmaps``: BlazePose's own heatmaps,
the extra ``imupose[heatmaps]``; ``--backend imupose --checkpoint PATH``: imupose's own
network), fuses the heatmaps with IMU directions with ``--fuse`` (ORN),
estimates the time offsets between the videos, estimates 3D per instant (``--method``)
and writes ``OUT/poses.npz``, ``OUT/poses.json``, ``OUT/summary.txt`` and
``OUT/overlay.mp4``; ``--smooth`` adds the temporal stage (docs/video.md, "Temporal stage").
See docs/video.md.
"""

from __future__ import annotations

import argparse
import os
import sys

from imupose.errors import ImuposeError
from imupose.options import arg_number

# imupose.video.chunks.DEFAULT_CHUNK_FRAMES, without importing the pipeline for --help
# (tests/video/test_video_chunks.py checks they agree)
CHUNK_FRAMES_HELP_DEFAULT = 64

HELP = "3D poses from calibrated videos (+ overlay video)"


def _offsets(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}") from None


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if min(w, h) < 2:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT of at least 2x2, got {text!r}")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("calibration", help="camera calibration (.qca.txt, .cal, .json, ...)")
    parser.add_argument("videos", nargs="+", help="one video per camera (named after the "
                        "camera, e.g. cam01.mp4, or in calibration order)")
    parser.add_argument("-o", "--output", required=True, help="output directory")
    parser.add_argument("--imu", help="IMU limb directions per frame (.npz/.json, see "
                        "docs/video.md); enables --method orpsm")
    parser.add_argument("--imu-raw", nargs="+", metavar="FILE", help="raw IMU recording(s) "
                        "(mvnx, Movella DOT csv, MT Manager txt, OpenSense sto, Total Capture "
                        ".sensors, plain csv; a folder of per-sensor files): aligned in time, "
                        "calibrated from a vision-only pass, then ORPSM (docs/video.md)")
    parser.add_argument("--imu-format", help="--imu-raw: force the format (default: detected)")
    parser.add_argument("--imu-map", help="--imu-raw: sensor map YAML, or a shipped one "
                        "(mvn, totalcapture; default totalcapture)")
    parser.add_argument("--imu-offset", type=float, metavar="SECONDS",
                        help="--imu-raw: the IMU clock reading at the first video frame, "
                        "instead of estimating it")
    parser.add_argument("--imu-calibration", metavar="FILE",
                        help="--imu-raw: IMU calibration JSON, read if it exists, else "
                        "written after calibrating from this video")
    parser.add_argument("--truth", metavar="TRUTH.npz",
                        help="--imu-raw: a synthetic session's truth: print the errors")
    parser.add_argument("--backend", choices=("mediapipe", "mediapipe-heatmaps", "imupose"),
                        default="mediapipe", help="2D detector (default: mediapipe, the "
                        "optional extra; mediapipe-heatmaps: BlazePose's real heatmaps)")
    parser.add_argument("--fuse", action="store_true", help="fuse the heatmaps with the "
                        "IMU directions of --imu (ORN) before the 3D method; writes "
                        "OUT/fusion_frame.png")
    parser.add_argument("--checkpoint", help="model file of --backend imupose (default: "
                        "the shipped model, trained on synthetic renders such as "
                        "`imupose synth --session` writes; on real footage it warns that "
                        "it is out of its domain)")
    parser.add_argument("--method", choices=("triangulate", "psm", "orpsm"),
                        default="triangulate", help="3D method (default: triangulate)")
    parser.add_argument("-O", "--option", action="append", default=[], metavar="KEY=VALUE",
                        help="3D method option, e.g. -O num_bins=12 (repeatable)")
    parser.add_argument("--sync", choices=("epipolar", "speed", "none"), default="epipolar",
                        help="time-offset estimation (default: epipolar)")
    parser.add_argument("--offsets", type=_offsets, metavar="O1,O2,...",
                        help="known offsets per video (first 0) instead of estimating them")
    parser.add_argument("--max-offset", type=arg_number(int, 0), default=10,
                        help="largest offset searched, frames (default 10)")
    parser.add_argument("--heatmap-size", type=_size, default=(48, 64), metavar="WxH",
                        help="heatmap size of the mediapipe backend (default 48x64)")
    parser.add_argument("--min-confidence", type=arg_number(float, 0.0, 1.0), default=0.5,
                        help="detections below this confidence are not used for the offsets "
                        "and statistics (default 0.5)")
    parser.add_argument("--keep-swaps", action="store_true",
                        help="do not relabel the detector's left/right swaps by multi-view "
                        "consistency")
    parser.add_argument("--no-overlay", action="store_true", help="skip the overlay video")
    parser.add_argument("--overlay-height", type=arg_number(int, 16), default=720,
                        help="height of each view in the overlay video (default 720)")
    parser.add_argument("--save-bundle", action="store_true",
                        help="also write OUT/bundle.npz (for imupose estimate)")
    parser.add_argument("--device", default="cpu", help="device of the imupose network")
    parser.add_argument("--no-reliability", action="store_true",
                        help="orpsm: do not weight the IMU terms by sensor reliability")
    from imupose.commands.estimate import add_smooth_arguments

    add_smooth_arguments(parser)
    parser.add_argument("--chunk-frames", type=arg_number(int, 0), default=None,
                        metavar="N", help="instants per chunk of the 3D stage; the heatmaps "
                        "wait in a temporary file, so memory does not grow with the video's "
                        f"length (default {CHUNK_FRAMES_HELP_DEFAULT}; 0: everything in "
                        "memory at once)")
    parser.add_argument("--tmp-dir", metavar="DIR", help="folder of the temporary heatmap "
                        "files (default: the system's temporary folder)")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run(args: argparse.Namespace) -> int:
    from imupose.commands.estimate import method_options, temporal_config
    from imupose.options import check_device
    from imupose.video.chunks import DEFAULT_CHUNK_FRAMES
    from imupose.video.pipeline import VideoConfig, run_video, summary_text

    if args.imu_raw:
        if args.imu:
            raise ImuposeError("give either --imu (limb directions) or --imu-raw, not both")
        args.method = "orpsm"
    elif any(v is not None for v in (args.imu_format, args.imu_map, args.imu_offset,
                                      args.imu_calibration, args.truth)):
        raise ImuposeError("--imu-format, --imu-map, --imu-offset, --imu-calibration and "
                           "--truth go with --imu-raw FILE...")
    if args.method == "orpsm" and not (args.imu or args.imu_raw):
        raise ImuposeError("--method orpsm needs IMU limb directions: pass --imu FILE")
    if args.fuse and not (args.imu or args.imu_raw):
        raise ImuposeError("--fuse needs IMU limb directions: pass --imu FILE")
    if args.tmp_dir is not None and not os.path.isdir(args.tmp_dir):
        raise ImuposeError(f"{args.tmp_dir}: --tmp-dir: expected an existing folder")
    if args.imu:
        from imupose.video.imu_file import load_imu_arrays

        load_imu_arrays(args.imu)  # a malformed IMU file fails now, not after decoding
    if args.backend == "mediapipe":
        backend_options = {"heatmap_size": args.heatmap_size}
    elif args.backend == "mediapipe-heatmaps":
        backend_options = {}
    else:
        from imupose.pipelines import shipped_model_path

        checkpoint = args.checkpoint or str(shipped_model_path())
        backend_options = {"checkpoint": checkpoint,
                           "device": check_device(args.device, "--device")}
    config = VideoConfig(
        backend=args.backend, backend_options=backend_options, method=args.method,
        method_options=method_options(args.method, args.option), sync=args.sync,
        offsets=args.offsets, max_offset=args.max_offset, min_confidence=args.min_confidence,
        fix_swaps=not args.keep_swaps, overlay=not args.no_overlay,
        overlay_height=args.overlay_height,
        save_bundle=args.save_bundle, fuse=args.fuse, progress=not args.no_progress,
        reliability=not args.no_reliability,
        chunk_frames=(DEFAULT_CHUNK_FRAMES if args.chunk_frames is None
                      else args.chunk_frames),
        spill_dir=args.tmp_dir,
        smooth=temporal_config(args.smooth, args.smooth_option),
    )
    from imupose.io_safety import check_output_dir, command_inputs
    from imupose.video.pipeline import OUTPUT_NAMES

    # The outputs never replace an input (calibration, videos, IMU file, checkpoint);
    # checked now, before hours of decoding, and again at each write.
    if args.imu_raw:
        from imupose.video.imu_raw import run_command

        return run_command(args, config)
    with command_inputs(args.calibration, *args.videos, args.imu, args.checkpoint):
        check_output_dir(args.output, OUTPUT_NAMES)
        result = run_video(args.calibration, args.videos, config, imu_file=args.imu,
                           out_dir=args.output)
    print(summary_text(result), file=sys.stdout)
    print("wrote " + ", ".join(result.outputs.values()), file=sys.stdout)
    return 0
