"""``imupose estimate BUNDLE --method M [--fuse] -o OUT.npz``: 3D poses from a bundle.

Writes the estimate file (:mod:`imupose.formats.estimate_file`): ``poses_3d`` ``(N, J, 3)``
mm, ``skeleton``, ``method``, the decoded 2D detections ``joints_2d`` ``(N, V, J, 2)`` /
``confidence_2d`` ``(N, V, J)``, ``drop_reason``, ``frame_ids`` and, with ``--fuse``,
``fused_heatmaps`` ``(N, V, J, H, W)``. Method options go as ``-O KEY=VALUE``
(e.g. ``-O ransac=true -O threshold_px=15``), fusion options as ``--fuse-option``; both
are typed against the method's / fuser's parameters (:mod:`imupose.options`), so
``-O num_bins=2.5`` or an unknown key is one clear error before any work starts.

``--smooth`` adds the temporal stage (:mod:`imupose.temporal`; options as
``--smooth-option KEY=VALUE``, typed against :class:`~imupose.temporal.TemporalConfig`):
``poses_3d`` is then smoothed, ``poses_3d_raw`` the per-frame poses and ``smooth_status``
what happened to each joint sample; the summary prints both MPJPEs and the stage's counts.

Frames go in chunks (``--chunk-frames N``; default: the frames whose heatmaps fill 256 MiB;
``0``: all at once): memory stays that of one chunk whatever the recording's length, the
output is the same file, and a run killed part-way resumes from ``OUT.npz.partial/``
(:mod:`imupose.pipelines.chunked`); the summary says how many chunks were done before.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from imupose.errors import ImuposeError

HELP = "estimate 3D poses from a bundle"


def method_options(method: str, items: list[str], flag: str = "-O") -> dict:
    """``-O KEY=VALUE`` items typed against method ``method``'s options
    (:func:`imupose.options.parse_options`): ``["num_bins=8"]`` -> ``{"num_bins": 8}``."""
    from imupose.options import callable_schema, parse_options
    from imupose.pipelines.methods import METHODS

    if method not in METHODS:
        raise ImuposeError(f"unknown method {method!r}; available: {sorted(METHODS)}")
    schema = callable_schema(METHODS[method], skip=2)  # (bundle, heatmaps, **options)
    return parse_options(items, flag, schema, f"method {method!r}")


def fuser_options(items: list[str], flag: str = "--fuse-option") -> dict:
    """``--fuse-option KEY=VALUE`` items typed against the default fuser's options."""
    from imupose.options import callable_schema, parse_options
    from imupose.pipelines.methods import FUSERS

    if not FUSERS:
        return parse_options(items, flag)  # estimate() then says that no fuser exists
    name = next(iter(FUSERS))
    return parse_options(items, flag, callable_schema(FUSERS[name], skip=1),
                         f"fuser {name!r}")


def temporal_config(smooth: bool, items: list[str]):
    """``--smooth`` and its ``--smooth-option KEY=VALUE`` items (typed against
    :class:`imupose.temporal.TemporalConfig`) -> the config, or None without ``--smooth``."""
    import typing

    from imupose.options import parse_options
    from imupose.temporal import TemporalConfig

    if items and not smooth:
        raise ImuposeError("--smooth-option: expected --smooth as well (the options of the "
                           "temporal stage), got no --smooth")
    if not smooth:
        return None
    options = parse_options(items, "--smooth-option", typing.get_type_hints(TemporalConfig),
                            "the temporal stage")
    try:
        return TemporalConfig(**options)
    except ImuposeError as e:
        raise ImuposeError(f"--smooth-option: {e}") from None


def add_smooth_arguments(parser: argparse.ArgumentParser) -> None:
    """``--smooth`` and ``--smooth-option`` (``imupose estimate``, ``video`` and ``batch``)."""
    parser.add_argument("--smooth", action="store_true",
                        help="temporal stage after the per-frame 3D: outliers replaced, gaps "
                        "of at most max_gap frames interpolated (longer ones stay NaN), "
                        "Savitzky-Golay low pass, median bone lengths; poses_3d is then "
                        "smoothed and poses_3d_raw keeps the per-frame poses")
    parser.add_argument("--smooth-option", action="append", default=[], metavar="KEY=VALUE",
                        help="temporal stage option (repeatable): method=savgol|gaussian, "
                        "window=7, polyorder=2, sigma=1.0, median_window=7, outlier_mm=80, "
                        "outlier_mads=4, max_gap=5, preserve_bone_lengths=true")


def summary_suffix(summary) -> str:
    """``"; IMU reliability ...; 16 joints NaN (no signal 16; 1 whole frames)"`` or "",
    from a :class:`~imupose.pipelines.chunked.ChunkedSummary`."""
    from imupose.dropped import describe_drop_counts

    parts = []
    if summary.weights_size:
        parts.append(f"IMU reliability weighting on ({summary.weights_low} of "
                     f"{summary.weights_size} sensor readings down-weighted below 0.5)")
    method = summary.method
    if summary.has_imu and ("+fuse" in method or method.startswith("orpsm")):
        if summary.imu_missing:
            parts.append(f"{summary.imu_missing} IMU readings missing (their terms dropped)")
    drops = describe_drop_counts(summary.drop_counts, summary.dropped_frames,
                                 summary.views_behind)
    if drops:
        parts.append(drops)
    return "".join("; " + p for p in parts)


def chunk_frames(text: str) -> int:
    """``--chunk-frames``: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from imupose.pipelines.estimate import available_methods

    parser.add_argument("bundle",
                        help="multi-view bundle .npz (format: docs/design.md, 'The bundle')")
    parser.add_argument("--method", choices=available_methods(), default="triangulate",
                        help="3D estimation method (default: triangulate)")
    parser.add_argument("--fuse", action="store_true",
                        help="fuse heatmaps with the IMU limb directions first (ORN)")
    parser.add_argument("-o", "--output", required=True, help="output .npz")
    parser.add_argument("-O", "--option", action="append", default=[], metavar="KEY=VALUE",
                        help="method option (repeatable)")
    parser.add_argument("--fuse-option", action="append", default=[], metavar="KEY=VALUE",
                        help="fusion option (repeatable)")
    parser.add_argument("--no-reliability", action="store_true",
                        help="do not weight IMU terms by sensor reliability (the paper's "
                        "fusion and ORPSM; to compare)")
    add_smooth_arguments(parser)
    parser.add_argument("--chunk-frames", type=chunk_frames, default=None, metavar="N",
                        help="frames per chunk: memory stays that of one chunk, the run "
                        "resumes after a kill from OUTPUT.partial/ (default: the frames "
                        "whose heatmaps fill 256 MiB; 0: all frames at once, in memory)")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run(args: argparse.Namespace) -> int:
    from imupose.pipelines.session import estimate_file, timings_line
    from imupose.threads import summary as threads_summary

    options = method_options(args.method, args.option)
    if args.fuse_option and not args.fuse:
        raise ImuposeError("--fuse-option: expected --fuse as well (the options of the "
                           "heatmap fusion), got no --fuse")
    fuse_options = fuser_options(args.fuse_option)
    smooth = temporal_config(getattr(args, "smooth", False), getattr(args, "smooth_option", []))
    done = estimate_file(args.bundle, args.output, args.method, fuse=args.fuse,
                         fuse_options=fuse_options, progress=not args.no_progress,
                         reliability=not getattr(args, "no_reliability", False),
                         options=options, chunk_frames=getattr(args, "chunk_frames", None),
                         log=lambda text: print(text, file=sys.stderr), smooth=smooth)
    summary = done.summary
    line = (f"wrote {args.output}: poses_3d ({summary.num_frames}, {summary.num_joints}, 3) "
            f"mm by {summary.method}")
    if summary.chunks > 1:
        line += f" in {summary.chunks} chunks"
        if summary.chunks_resumed:
            line += f" ({summary.chunks_resumed} done before, resumed)"
    err = summary.mpjpe
    if err is not None:
        line += (f"; MPJPE against the bundle's joints_3d {err:.2f} mm" if np.isfinite(err)
                 else "; no joint estimated to compare with the bundle's joints_3d")
        raw = summary.mpjpe_raw
        if raw is not None:
            line += f" (per-frame poses_3d_raw {raw:.2f} mm)"
    line += summary_suffix(summary)
    print(line, file=sys.stdout)
    if summary.smoothing is not None:
        print(summary.smoothing.line(), file=sys.stdout)
    times = timings_line(done.timings, summary.num_frames - summary.frames_resumed)
    if summary.frames_resumed:
        times += f" (of {summary.num_frames}; the others were done before)"
    chosen = fuse_options.get("backend", "auto") if args.fuse else "auto"
    backend = f" (fusion backend {chosen}, as --fuse-option asked)" if chosen != "auto" else ""
    print(f"{times}; {threads_summary()}{backend}", file=sys.stdout)
    return 0
