"""``imupose calibrate intrinsics | extrinsics | convert``: make a calibration, or convert one.

::

    imupose calibrate intrinsics --board checkerboard:4x7:60 cam01/ cam02/ -o intrinsics.toml
    imupose calibrate extrinsics --board charuco:5x7:80:60:4X4_50 --intrinsics intrinsics.toml \\
        cam01.mp4 cam02.mp4 cam03.mp4 -o calibration.toml
    imupose calibrate extrinsics --person --intrinsics intrinsics.toml --height-mm 1750 \\
        cam01.mp4 cam02.mp4 cam03.mp4 cam04.mp4 -o calibration.toml
    imupose calibrate convert Calib.qca.txt calibration.toml

Every run prints the per-camera reprojection errors and writes, next to the output (or in
``--report-dir``), ``<stem>_report.json`` and figures ``<stem>_*.png``. See
docs/calibration.md.
"""

from __future__ import annotations

import argparse

from imupose.io_safety import write_bytes

HELP = "calibrate cameras (intrinsics, extrinsics from a board or a person) or convert"


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}") from None


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, metavar="FILE",
                   help="calibration to write: .toml (anipose / Pose2Sim / FreeMoCap) or "
                        ".json (imupose rig)")
    p.add_argument("--units", choices=("m", "mm"), default="m",
                   help="translation unit in a .toml output (default m, as Pose2Sim reads)")
    p.add_argument("--report-dir", default=None, metavar="DIR",
                   help="folder for the report JSON and figures (default: the output's)")
    p.add_argument("--names", type=_names, default=None, metavar="N1,N2,...",
                   help="camera names, one per input (default: folder / video names)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="calibrate_command", metavar="{intrinsics,extrinsics,"
                                "convert}", required=True)
    p = sub.add_parser("intrinsics", help="intrinsics from board images or videos",
                       description="Intrinsics (K, distortion) of each camera from images or a "
                       "video of a board. Each folder or video is one camera; loose image "
                       "files together are one camera.")
    p.add_argument("inputs", nargs="+", metavar="IMAGES_OR_VIDEO")
    p.add_argument("--board", required=True, metavar="SPEC",
                   help="checkerboard:COLSxROWS:SQUARE_MM (inner corners) or "
                        "charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT")
    p.add_argument("--max-views", type=int, default=40,
                   help="at most this many views per camera, chosen for coverage (default 40)")
    p.add_argument("--step", type=int, default=None,
                   help="examine every STEP-th video frame (default: at most 200 frames)")
    p.add_argument("--free-k3", action="store_true",
                   help="also fit k3 (default: k3 = 0; few board views cannot constrain it)")
    _common(p)

    p = sub.add_parser("extrinsics", help="extrinsics from a board or from a person",
                       description="Extrinsics of synchronised cameras with known intrinsics: "
                       "from a board seen by several cameras at once (--board), or from a "
                       "person moving through the volume (--person). One folder of images or "
                       "one video per camera, matched to the intrinsics by name or order.")
    p.add_argument("inputs", nargs="+", metavar="IMAGES_OR_VIDEO")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--board", metavar="SPEC", help="board spec, as for intrinsics")
    mode.add_argument("--person", action="store_true",
                      help="calibrate from the person's 2D keypoints (videos)")
    p.add_argument("--intrinsics", required=True, metavar="FILE",
                   help="any calibration imupose reads (its K and distortion are used)")
    p.add_argument("--offsets", type=_ints, default=None, metavar="O1,O2,...",
                   help="frame f of the first input is frame f + O_v of input v (first 0); "
                        "person mode finds them from the keypoints when not given")
    p.add_argument("--step", type=int, default=None,
                   help="board mode: examine every STEP-th instant (default: at most 200)")
    p.add_argument("--world", choices=("board", "camera"), default="board",
                   help="board mode: world = the board (z out of its face) at the frame most "
                        "cameras see, or the reference camera (default board)")
    p.add_argument("--height-mm", type=float, default=None,
                   help="person mode: the person's height (scale prior)")
    p.add_argument("--limb-lengths", default=None, metavar="JSON",
                   help="person mode: JSON {child joint name: limb length mm} (scale prior)")
    p.add_argument("--backend", choices=("mediapipe", "imupose"), default="mediapipe",
                   help="person mode: 2D detection backend (default mediapipe, the optional "
                        "extra imupose[mediapipe]; imupose needs --checkpoint)")
    p.add_argument("--checkpoint", default=None, help="person mode: model of --backend imupose")
    p.add_argument("--max-frames", type=int, default=None,
                   help="person mode: use only the first N frames of each video")
    p.add_argument("--reference", default=None, metavar="FILE",
                   help="a reference calibration of the same cameras (any format): print the "
                        "camera centre (mm) and orientation (deg) differences after a "
                        "similarity alignment")
    _common(p)

    p = sub.add_parser("convert", help="convert a calibration between formats",
                       description="Read any calibration imupose reads (Qualisys .qca.txt, "
                       "Total Capture .cal, Human3.6M, Panoptic, calibration TOML, imupose "
                       "JSON) and write it as .toml or .json.")
    p.add_argument("input", metavar="IN")
    p.add_argument("output", metavar="OUT", help=".toml or .json")
    p.add_argument("--from", dest="fmt", default=None,
                   help="input format (default: detected from name and content)")
    p.add_argument("--in-units", choices=("auto", "m", "mm"), default=None,
                   help="translation unit of an input .toml (default auto)")
    p.add_argument("--subject", default=None, help="Human3.6M subject, e.g. S9")
    p.add_argument("--units", choices=("m", "mm"), default="m",
                   help="translation unit of a .toml output (default m)")


def run(args: argparse.Namespace) -> int:
    from imupose.io_safety import command_inputs

    inputs = [getattr(args, k, None) for k in ("input", "intrinsics", "reference",
                                               "limb_lengths", "checkpoint")]
    inputs += list(getattr(args, "inputs", None) or [])
    # No output (calibration, report, figures) may replace an input of the command.
    with command_inputs(*inputs):
        return {"intrinsics": _run_intrinsics, "extrinsics": _run_extrinsics,
                "convert": _run_convert}[args.calibrate_command](args)


def _run_intrinsics(args) -> int:
    from imupose.calibrate.board import parse_board
    from imupose.calibrate.pipeline import (
        intrinsics_cameras,
        report_paths,
        run_intrinsics,
        write_calibration,
        write_report,
    )
    from imupose.calibrate.sources import sources_from_args
    from imupose.viz.calibration import intrinsics_figure

    board = parse_board(args.board)
    sources = sources_from_args(args.inputs, args.names)
    results = run_intrinsics(board, sources, max_views=args.max_views, step=args.step,
                             fix_k3=not args.free_k3, progress=not args.quiet)
    cams = intrinsics_cameras(results)
    path = write_calibration(args.output, cams, args.units,
                             {"board": board.spec, "extrinsics": "none (R = I, t = 0)"})
    folder, stem = report_paths(args.output, args.report_dir)
    figures = []
    for r in results:
        fig = folder / f"{stem}_{r.name}_intrinsics.png"
        write_bytes(fig, intrinsics_figure(r, board))
        figures.append(str(fig))
    report = write_report(folder / f"{stem}_report.json",
                          {"kind": "intrinsics", "board": board.spec,
                           "cameras": [r.to_dict() for r in results], "figures": figures})
    print(f"intrinsics, board {board.spec}:")
    for r in results:
        print("  " + r.summary())
        bad = [f"{n} ({s})" for n, s in zip(r.view_names, r.status) if s.startswith("rejected")]
        if bad:
            print("    rejected views: " + ", ".join(bad))
    print(f"wrote {path}, {report} and {len(figures)} figure(s) in {folder}")
    return 0


def _run_extrinsics(args) -> int:

    import numpy as np

    from imupose.calibrate.pipeline import report_paths, write_calibration, write_report
    from imupose.formats.calibration.readers import read_calibration
    from imupose.viz.calibration import extrinsics_figure

    intrinsics = read_calibration(args.intrinsics).cameras()  # solved camera by camera
    folder, stem = report_paths(args.output, args.report_dir)
    if args.person:
        from imupose.calibrate.pipeline import run_person_extrinsics
        from imupose.errors import ImuposeError

        if (args.height_mm is None) == (args.limb_lengths is None):
            raise ImuposeError("--person needs exactly one scale prior: --height-mm or "
                               "--limb-lengths")
        limbs = None if args.limb_lengths is None else _read_limb_lengths(args.limb_lengths)
        if args.names is not None:
            intrinsics = _renamed(intrinsics, args.names)
        cams, res, info = run_person_extrinsics(
            intrinsics, args.inputs, offsets=args.offsets, backend=args.backend,
            backend_options={} if args.checkpoint is None else {"checkpoint": args.checkpoint},
            height_mm=args.height_mm, limb_lengths_mm=limbs, max_frames=args.max_frames,
            progress=not args.quiet)
        print(res.summary())
        print(f"offsets {info['offsets']} ({info['offsets_source']}), {info['instants']} "
              f"instants, 2D backend {info['backend']}")
        R = np.stack([c.R for c in cams])
        errors = info.pop("errors_px")
        rms = res.rms_px
        doc = {"kind": "extrinsics-person", **info, "summary": res.summary(),
               "cameras": [{"name": c.name, "rms_px": float(r), "centre_mm": c.center}
                           for c, r in zip(cams, rms)]}
        points = res.points_3d.reshape(-1, 3)
        title = "extrinsics from the person"
        fig_options = {"rms_px": res.rms_px, "errors_label": "error of every detection with "
                       "score >= 0.5 (px; incl. the outliers\nand left/right swaps the "
                       "calibration dropped); title: RMS of its inliers"}
    else:
        from imupose.calibrate.board import parse_board
        from imupose.calibrate.pipeline import run_board_extrinsics
        from imupose.calibrate.sources import sources_from_args

        board = parse_board(args.board)
        sources = sources_from_args(args.inputs, args.names)
        cams, res = run_board_extrinsics(board, intrinsics, sources, offsets=args.offsets,
                                         step=args.step, world=args.world,
                                         progress=not args.quiet)
        print(res.summary())
        R = res.R
        errors = res.errors_px
        doc = {"kind": "extrinsics-board", "board": board.spec, "world": res.world,
               "reference": res.names[res.reference],
               "shared_frames": {a: {b: int(res.shared[i, j]) for j, b in enumerate(res.names)}
                                 for i, a in enumerate(res.names)},
               "cameras": [{"name": c.name, "rms_px": float(r), "frames": int(n),
                            "corners": len(e), "centre_mm": c.center}
                           for c, r, n, e in zip(cams, res.rms_px, res.frames_used, errors)]}
        finite = np.isfinite(res.board_t).all(-1)
        points = (board.object_points()[None] @ np.transpose(res.board_R[finite], (0, 2, 1))
                  + res.board_t[finite][:, None]).reshape(-1, 3)
        title = f"extrinsics from the board {board.spec}"
        fig_options = {}
    if args.reference is not None:
        doc["reference"] = _compare_with_reference(cams, args.reference)
    path = write_calibration(args.output, cams, args.units)
    centres = np.stack([c.center for c in cams])
    fig = folder / f"{stem}_extrinsics.png"
    write_bytes(fig, extrinsics_figure([c.name for c in cams], errors, centres, R, title,
                                      points, **fig_options))
    doc["figures"] = [str(fig)]
    report = write_report(folder / f"{stem}_report.json", doc)
    print(f"wrote {path}, {report} and {fig}")
    return 0


def _read_limb_lengths(path) -> dict[str, float]:
    """``{child joint name: limb length mm}`` from a JSON file, or one InputFileError."""
    import json
    import math

    from imupose.errors import InputFileError
    from imupose.formats.calibration._checks import read_text

    try:
        doc = json.loads(read_text(path))
    except json.JSONDecodeError as e:
        raise InputFileError(path, f"line {e.lineno} column {e.colno}", "valid JSON",
                             e.msg) from None
    if not isinstance(doc, dict) or not doc:
        raise InputFileError(path, "top level", "an object {child joint name: length mm}",
                             type(doc).__name__)
    for k, v in doc.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not (
                math.isfinite(v) and v > 0):
            raise InputFileError(path, repr(k), "a positive limb length in mm", repr(v))
    return {str(k): float(v) for k, v in doc.items()}


def _compare_with_reference(cams, reference_path) -> dict:
    import numpy as np

    from imupose.calibrate.compare import compare_rigs
    from imupose.calibrate.pipeline import match_sources
    from imupose.calibrate.sources import Source
    from imupose.formats.calibration.readers import read_calibration

    ref = match_sources(read_calibration(reference_path).cameras(),
                        [Source(c.name, "images", []) for c in cams])
    err = compare_rigs(np.stack([c.R for c in cams]), np.stack([c.t for c in cams]),
                       np.stack([c.R for c in ref]), np.stack([c.t for c in ref]))
    print(f"against {reference_path} (similarity alignment, scale {err.scale:.4f}):")
    for c, r, d, a in zip(cams, ref, err.center_mm, err.angle_deg):
        print(f"  {c.name} (reference {r.name}): centre {d:.1f} mm, orientation {a:.2f} deg")
    return {"file": str(reference_path), "scale": err.scale,
            "cameras": [{"name": c.name, "reference": r.name, "centre_mm": float(d),
                         "orientation_deg": float(a)}
                        for c, r, d, a in zip(cams, ref, err.center_mm, err.angle_deg)]}


def _renamed(cameras, names):
    from dataclasses import replace

    from imupose.errors import ImuposeError

    if len(names) != len(cameras):
        raise ImuposeError(f"--names gives {len(names)} names for {len(cameras)} cameras")
    return [replace(c, name=n) for c, n in zip(cameras, names)]


def _run_convert(args) -> int:
    from imupose.calibrate.pipeline import write_calibration
    from imupose.formats.calibration.readers import detect_format, read_cameras

    fmt = args.fmt or detect_format(args.input)
    options = {}
    if args.in_units is not None:
        options["units"] = args.in_units
    if args.subject is not None:
        options["subject"] = args.subject
    cams = read_cameras(args.input, format=fmt, **options)  # with the reader's notes (extra)
    path = write_calibration(args.output, cams, args.units, {"converted_from": fmt})
    units = cams[0].extra.get("toml_units")
    note = f" (input translation read as {units})" if units else ""
    print(f"read {len(cams)} cameras ({', '.join(c.name for c in cams)}) from {args.input} "
          f"[{fmt}]{note}; wrote {path}")
    return 0
