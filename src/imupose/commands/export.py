"""``imupose export OUT.npz --format bvh|trc|json|npz -o FILE``: estimated poses for other
tools (BVH for animation, TRC for OpenSim, JSON/NPZ with the skeleton; see
:mod:`imupose.formats.poses` for the frames and conventions)."""

from __future__ import annotations

import argparse

HELP = "export estimated poses as BVH, TRC (OpenSim), JSON or NPZ"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from imupose.formats.poses import FORMATS

    parser.add_argument("estimate", metavar="OUT.npz", help="output of imupose estimate")
    parser.add_argument("--format", choices=FORMATS, default=None,
                        help="output format (default: from the -o extension)")
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help="file to write")
    parser.add_argument("--fps", type=float, default=None,
                        help="frame rate (default: the estimate's 'fps', else 60)")
    parser.add_argument("--up", choices=("z", "y"), default="z",
                        help="up axis of the estimate's world; written Y-up (default z)")


def run(args: argparse.Namespace) -> int:
    from imupose.formats.estimate_file import load_estimate
    from imupose.formats.poses import check_fps, export_poses
    from imupose.io_safety import check_output, command_inputs

    with command_inputs(args.estimate):
        check_output(args.output)  # before reading: `-o` may not be the estimate itself
        est = load_estimate(args.estimate)
        fps = (check_fps(args.fps, "--fps") if args.fps is not None
               else est.fps or 60.0)  # load_estimate checked the file's 'fps'
        path = export_poses(args.output, est.poses_3d, est.skeleton, args.format,
                            fps=fps, frame_ids=est.frame_ids, method=est.method, up=args.up)
    print(f"wrote {path} ({est.num_frames} frames, {est.skeleton.name}, {fps:g} fps)")
    return 0
