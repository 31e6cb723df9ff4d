"""``imupose estimate BUNDLE --method M [--fuse] -o OUT.npz``: 3D poses from a bundle.

Writes the estimate file (:mod:`imupose.formats.estimate_file`): ``poses_3d`` ``(N, J, 3)``
mm, ``skeleton``, ``method``, the decoded 2D detections ``joints_2d`` ``(N, V, J, 2)`` /
``confidence_2d`` ``(N, V, J)``, ``drop_reason``, ``frame_ids`` and, with ``--fuse``,
``fused_heatmaps`` ``(N, V, J, H, W)``. Method options go as ``-O KEY=VALUE``
(e.g. ``-O ransac=true -O threshold_px=15``), fusion options as ``--fuse-option``; both
are typed against the method's / fuser's parameters (:mod:`imupose.options`), so
``-O num_bins=2.5`` or an unknown key is one clear error before any work starts.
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


def summary_suffix(result, bundle) -> str:
    """``"; IMU reliability ...; 16 joints NaN (no signal 16; 1 whole frames)"`` or ""."""
    from imupose.dropped import describe_drops

    parts = []
    weights = result.limb_weights
    if weights is not None and weights.size:
        low = weights < 0.5
        parts.append(f"IMU reliability weighting on ({int(low.sum())} of {weights.size} "
                     "sensor readings down-weighted below 0.5)")
    method = result.method
    if bundle.limb_dirs is not None and ("+fuse" in method or method.startswith("orpsm")):
        missing = np.isnan(bundle.limb_dirs).any(-1)
        if missing.any():
            parts.append(f"{int(missing.sum())} IMU readings missing (their terms dropped)")
    behind = result.views_behind
    drops = describe_drops(result.drop_reason, int(behind.sum()) if behind is not None
                           else 0)
    if drops:
        parts.append(drops)
    return "".join("; " + p for p in parts)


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
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run(args: argparse.Namespace) -> int:
    from imupose.metrics import mpjpe
    from imupose.pipelines.session import estimate_file, timings_line
    from imupose.threads import summary

    options = method_options(args.method, args.option)
    if args.fuse_option and not args.fuse:
        raise ImuposeError("--fuse-option: expected --fuse as well (the options of the "
                           "heatmap fusion), got no --fuse")
    fuse_options = fuser_options(args.fuse_option)
    done = estimate_file(args.bundle, args.output, args.method, fuse=args.fuse,
                         fuse_options=fuse_options, progress=not args.no_progress,
                         reliability=not getattr(args, "no_reliability", False),
                         options=options)
    result, bundle = done.result, done.bundle
    poses = result.poses_3d
    line = f"wrote {args.output}: poses_3d {poses.shape} mm by {result.method}"
    if bundle.joints_3d is not None:
        err = mpjpe(poses, bundle.joints_3d)
        line += (f"; MPJPE against the bundle's joints_3d {err:.2f} mm" if np.isfinite(err)
                 else "; no joint estimated to compare with the bundle's joints_3d")
    line += summary_suffix(result, bundle)
    print(line, file=sys.stdout)
    chosen = fuse_options.get("backend", "auto") if args.fuse else "auto"
    backend = f" (fusion backend {chosen}, as --fuse-option asked)" if chosen != "auto" else ""
    print(f"{timings_line(done.timings, bundle.num_frames)}; {summary()}{backend}",
          file=sys.stdout)
    return 0
