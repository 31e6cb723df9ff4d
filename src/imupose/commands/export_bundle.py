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
(:mod:`imupose.datasets.protocols`). Heatmaps come from ``--model CHECKPOINT`` (a trained
network) or ``--oracle-heatmaps`` (Gaussians at the ground-truth projections, jittered by
``--oracle-noise-px``: an oracle detector for testing the 3D stage). One bundle per
sequence is written to ``--out`` with an ``index.json``; run ``imupose estimate`` and
``imupose evaluate`` on them as on any bundle.
"""

from __future__ import annotations

import argparse

import numpy as np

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


def load_frames(dataset: str, source: str, images, split: str, cameras, step: int,
                args: argparse.Namespace, with_images: bool, progress: bool):
    """The protocol split of a dataset as multi-view frames."""
    from imupose.datasets.protocols import H36M, TOTALCAPTURE

    if dataset == "totalcapture":
        from imupose.datasets.totalcapture import read_toolbox_frames

        cams = cameras or TOTALCAPTURE.cameras
        keep = {(s, a, i) for s, a, i in TOTALCAPTURE.sequences(split)}
        frames = read_toolbox_frames(source, images if with_images else None,
                                     tuple(c - 1 for c in cams), progress=progress)
        from imupose.datasets.totalcapture.names import ACTION_NAMES

        frames = [f for f in frames if (f.subject, ACTION_NAMES[f.action], f.subaction) in keep
                  and (args.subjects is None or f.subject in args.subjects)]
        return frames[::step]
    if dataset == "totalcapture-raw":
        from imupose.datasets.totalcapture import load_rig, load_sequence

        cams = cameras or TOTALCAPTURE.cameras
        rig = load_rig(source, cams)
        frames = []
        for s, a, i in TOTALCAPTURE.sequences(split):
            if args.subjects is not None and s not in args.subjects:
                continue
            seq = load_sequence(source, s, a, i, cams, on_mismatch=args.on_mismatch,
                                limb_axes=args.limb_axes)
            frames += seq.frames(rig, cams, step=step, images_dir=images)
        return frames
    from imupose.datasets.h36m import read_h36m_frames
    from imupose.imu.simulate import ImuNoiseConfig

    cams = cameras or H36M.cameras
    noise = ImuNoiseConfig(white_noise_deg=args.imu_noise_deg) if args.imu_noise_deg else None
    return read_h36m_frames(source, images if with_images else None, tuple(c - 1 for c in cams),
                            subjects=tuple(s for s in H36M.subjects(split)
                                           if args.subjects is None or s in args.subjects),
                            step=step,
                            camera_data=args.camera_data, imu_noise=noise, seed=args.seed,
                            progress=progress)


def check_release(args: argparse.Namespace) -> int:
    """Print, per sequence of the split, the streams' frame counts and the median angle
    between IMU and Vicon limb directions; exit status 1 if any sequence has a problem."""
    import warnings

    from imupose.datasets.protocols import TOTALCAPTURE
    from imupose.datasets.totalcapture import load_sequence
    from imupose.errors import ImuposeError
    from imupose.skeleton import TOTALCAPTURE16

    if args.dataset != "totalcapture-raw":
        raise ImuposeError("--check applies to --dataset totalcapture-raw")
    cams = args.cameras or TOTALCAPTURE.cameras
    limbs = "  ".join(f"{b[:1]}{b[1:4]}" for _, b in TOTALCAPTURE16.imu_limbs)
    print(f"{'sequence':<16} {'frames (vicon xsens cams)':<34} IMU-Vicon median deg: {limbs}")
    bad = 0
    for s, a, i in TOTALCAPTURE.sequences(args.split):
        if args.subjects is not None and s not in args.subjects:
            continue
        name = f"s{s}/{a}{i}"
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                seq = load_sequence(args.source, s, a, i, cams, on_mismatch="truncate",
                                    limb_axes=args.limb_axes)
        except ImuposeError as e:
            print(f"{name:<16} ERROR {e}")
            bad += 1
            continue
        rep = seq.alignment
        counts = " ".join(str(v) for v in rep.counts.values())
        flag = "" if rep.aligned else "  MISALIGNED"
        agree = "  ".join(f"{v:5.1f}" for v in seq.imu_agreement_deg)
        if not rep.aligned or np.any(seq.imu_agreement_deg > 25.0):
            bad += 1
        print(f"{name:<16} {counts:<34} {agree}{flag}")
        del seq
    print(f"{bad} sequence(s) with problems")
    return 1 if bad else 0


def bundle_name(dataset: str):
    from imupose.datasets.protocols import H36M_ACTION_NAMES
    from imupose.datasets.totalcapture.names import ACTION_NAMES

    def name(key):
        s, a, i = key
        if dataset == "h36m":
            act = f"{H36M_ACTION_NAMES.get(a, f'act{a}')}-{i}"
        else:
            act = f"{ACTION_NAMES[a]}{i}"
        return f"s{s}_{act}", f"S{s}", act

    return name


def run(args: argparse.Namespace) -> int:
    from imupose.errors import ImuposeError
    from imupose.io_safety import check_output_dir, command_inputs

    if args.step < 1:
        raise ImuposeError(f"--step: expected >= 1, got {args.step}")
    if args.check:
        return check_release(args)
    check_output_dir(args.out, ["index.json"])
    # No bundle or index may replace a file this command reads.
    with command_inputs(args.source, args.images, args.model, args.camera_data,
                        args.train_source):
        return _export(args)


def _export(args: argparse.Namespace) -> int:
    from imupose.datasets.export import (
        ModelHeatmaps,
        OracleHeatmaps,
        export_bundles,
        limb_lengths_from_frames,
    )
    from imupose.errors import ImuposeError

    progress = not args.no_progress
    if args.model:
        from imupose.options import check_device

        source = ModelHeatmaps.from_checkpoint(args.model,
                                               device=check_device(args.device, "--device"))
        crop = source.crop_size
    else:
        source = OracleHeatmaps(args.crop_size, args.heatmap_size, args.sigma,
                                args.oracle_noise_px, args.seed)
        crop = args.crop_size
    if args.dataset != "totalcapture-raw" and source.needs_images and args.images is None:
        raise ImuposeError("--model needs --images (the folder or zip of the toolbox images)")
    frames = load_frames(args.dataset, args.source, args.images, args.split, args.cameras,
                         args.step, args, source.needs_images, progress)
    if not frames:
        raise ImuposeError(f"{args.source}: no frames of the {args.split} split")
    skeleton = frames[0].skeleton
    if args.model and source.skeleton.name != skeleton.name:
        raise ImuposeError(f"--model predicts {source.skeleton.name!r} joints, the dataset "
                           f"has {skeleton.name!r}")
    lengths = None
    if args.train_source:
        train = load_frames(args.dataset, args.train_source, None, "train", args.cameras, 1,
                            args, False, progress)
        if not train:
            raise ImuposeError(f"{args.train_source}: no frames of the train split")
        lengths = limb_lengths_from_frames(train, skeleton)
    index = export_bundles(frames, args.out, source, crop, bundle_name(args.dataset),
                           limb_lengths_mm=lengths, compress=args.compress, progress=progress)
    total = sum(e["frames"] for e in index)
    print(f"wrote {len(index)} bundles ({total} frames, {frames[0].num_views} views) "
          f"to {args.out}")
    return 0
