"""``imupose export-bundle``: a dataset split + a 2D model -> multi-view bundles.

Sources (``--dataset``):

* ``totalcapture``: a TotalCapture-Toolbox pickle (``--source totalcapture_validation.pkl``,
  ``--images images/`` or ``images.zip``);
* ``totalcapture-raw``: the raw release root (``--source DIR`` with ``calibration.cal`` and
  ``s<k>/<action><n>/``; videos are the images);
* ``h36m``: an H36M-Toolbox pickle (``--source h36m_validation.pkl``, ``--images``,
  optional ``--camera-data camera_data.pkl``), virtual IMUs from the ground truth
  (``--imu-noise-deg`` adds white orientation noise).

The split (``--split``) and cameras follow the paper's protocols
(:mod:`imupose.datasets.protocols`); the readers, the heatmap sources and the export are
:mod:`imupose.datasets.sources`. Heatmaps come from ``--model CHECKPOINT`` (a trained
network) or ``--oracle-heatmaps`` (Gaussians at the ground-truth projections, jittered by
``--oracle-noise-px``: an oracle detector for testing the 3D stage). One bundle per
sequence is written to ``--out`` with an ``index.json``; run ``imupose estimate`` and
``imupose evaluate`` on them as on any bundle.
"""

from __future__ import annotations

import argparse

HELP = "export a dataset split + 2D model as multi-view bundles"


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}") from None


def _size(text: str) -> tuple[int, int]:
    v = _ints(text)
    if len(v) not in (1, 2) or min(v) < 2:
        raise argparse.ArgumentTypeError(f"expected W or W,H (>= 2), got {text!r}")
    return (v[0], v[-1])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # imupose.datasets.sources.DATASETS, spelt out: importing the readers (torch, cv2)
    # would make `--help` slow.
    parser.add_argument("--dataset", required=True,
                        choices=("totalcapture", "totalcapture-raw", "h36m"))
    parser.add_argument("--source", required=True,
                        help="toolbox pickle (totalcapture, h36m) or release root (raw)")
    parser.add_argument("--images", default=None,
                        help="images folder or images .zip (toolbox); raw: folder of frames "
                             "extracted as the toolbox names them (default: the videos)")
    parser.add_argument("--split", choices=("train", "test"), default="test",
                        help="protocol split to export (test)")
    parser.add_argument("--cameras", type=_ints, default=None,
                        help="1-based cameras, e.g. 1,3,5,7 (default: the protocol's)")
    parser.add_argument("--subjects", type=_ints, default=None,
                        help="only these subjects of the split, e.g. 1,4 (default: all)")
    parser.add_argument("--step", type=int, default=1, help="keep every S-th frame (1)")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", default=None, help="2D network checkpoint")
    src.add_argument("--oracle-heatmaps", action="store_true",
                     help="Gaussians at the ground-truth 2D joints (tests the 3D stage)")
    parser.add_argument("--crop-size", type=_size, default=(256, 256),
                        help="crop W,H for --oracle-heatmaps (a model uses its own) (256)")
    parser.add_argument("--heatmap-size", type=_size, default=(64, 64),
                        help="heatmap W,H for --oracle-heatmaps (64)")
    parser.add_argument("--sigma", type=float, default=2.0, help="oracle Gaussian sigma (2)")
    parser.add_argument("--oracle-noise-px", type=float, default=0.0,
                        help="oracle jitter, heatmap px (0)")
    parser.add_argument("--imu-noise-deg", type=float, default=0.0,
                        help="h36m: white noise of the virtual IMUs, RMS degrees (0)")
    parser.add_argument("--camera-data", default=None, help="h36m: camera_data.pkl")
    parser.add_argument("--limb-axes", choices=("bvh", "vicon"), default="bvh",
                        help="raw Total Capture: bone-frame limb axes from the BVH offsets (the "
                             "toolbox's) or fitted to the sequence's Vicon positions (bvh)")
    parser.add_argument("--on-mismatch", choices=("error", "truncate"), default="error",
                        help="raw Total Capture: frame counts that differ (error)")
    parser.add_argument("--train-source", default=None,
                        help="training split source for the limb-length prior (optional)")
    parser.add_argument("--device", default="cpu", help="torch device of the model (cpu)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    parser.add_argument("--check", action="store_true",
                        help="raw Total Capture: only report each sequence's frame counts and "
                             "IMU-vs-Vicon agreement, write nothing")
    parser.add_argument("--compress", action="store_true", help="compress the bundles")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.add_argument("-o", "--out", required=True, help="output folder")


def _print_check(args: argparse.Namespace) -> int:
    """Print, per sequence of the split, the streams' frame counts and the median angle
    between IMU and Vicon limb directions; exit status 1 if any sequence has a problem."""
    from imupose.datasets.sources import check_release
    from imupose.errors import ImuposeError
    from imupose.skeleton import TOTALCAPTURE16

    if args.dataset != "totalcapture-raw":
        raise ImuposeError("--check applies to --dataset totalcapture-raw")
    limbs = "  ".join(f"{b[:1]}{b[1:4]}" for _, b in TOTALCAPTURE16.imu_limbs)
    print(f"{'sequence':<16} {'frames (vicon xsens cams)':<34} IMU-Vicon median deg: {limbs}")
    bad = 0
    for seq in check_release(args.source, args.split, cameras=args.cameras,
                               subjects=args.subjects, limb_axes=args.limb_axes):
        bad += not seq.ok
        if seq.error is not None:
            print(f"{seq.name:<16} ERROR {seq.error}")
            continue
        counts = " ".join(str(v) for v in seq.counts.values())
        flag = "" if seq.aligned else "  MISALIGNED"
        agree = "  ".join(f"{v:5.1f}" for v in seq.agreement_deg)
        print(f"{seq.name:<16} {counts:<34} {agree}{flag}")
    print(f"{bad} sequence(s) with problems")
    return 1 if bad else 0


def run(args: argparse.Namespace) -> int:
    from imupose.errors import ImuposeError
    from imupose.io_safety import check_output_dir, command_inputs

    if args.step < 1:
        raise ImuposeError(f"--step: expected >= 1, got {args.step}")
    if args.check:
        return _print_check(args)
    check_output_dir(args.out, ["index.json"])
    # No bundle or index may replace a file this command reads.
    with command_inputs(args.source, args.images, args.model, args.camera_data,
                        args.train_source):
        return _export(args)


def _export(args: argparse.Namespace) -> int:
    from imupose.datasets.sources import export_split, heatmap_source
    from imupose.errors import ImuposeError
    from imupose.options import check_device

    device = check_device(args.device, "--device") if args.model else "cpu"
    source = heatmap_source(args.model, device=device,
                            crop_size=args.crop_size, heatmap_size=args.heatmap_size,
                            sigma=args.sigma, noise_px=args.oracle_noise_px, seed=args.seed)
    if args.dataset != "totalcapture-raw" and source.needs_images and args.images is None:
        raise ImuposeError("--model needs --images (the folder or zip of the toolbox images)")
    done = export_split(
        args.dataset, args.source, args.out, source, args.split,
        images=args.images, cameras=args.cameras, subjects=args.subjects, step=args.step,
        on_mismatch=args.on_mismatch, limb_axes=args.limb_axes, camera_data=args.camera_data,
        imu_noise_deg=args.imu_noise_deg, seed=args.seed, train_source=args.train_source,
        compress=args.compress, progress=not args.no_progress)
    print(f"wrote {len(done.index)} bundles ({done.num_frames} frames, {done.num_views} views) "
          f"to {args.out}")
    return 0
