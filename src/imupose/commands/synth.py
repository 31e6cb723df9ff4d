"""``imupose synth``: build a synthetic multi-view + IMU dataset from BVH clips.

Writes ``DIR/bundle.npz`` (a bundle, docs/design.md "The bundle": simulated heatmaps, rig,
crops, IMU limb directions, ground truth), ``DIR/imu_raw.npz`` (raw sensor quaternions and the true
calibration, see :class:`imupose.synthetic.scene.SyntheticDataset`), ``DIR/scene.json``
(the configuration) and, with ``--images``, ``DIR/images.npz`` (``images`` uint8
``(N, V, H, W, 3)`` crops with their annotations ``joints_2d`` in crop pixels,
``visibility``, ``crop_from_image``, ``frame_ids``).

``imupose synth --session DIR`` instead writes what a real capture session leaves on
disk (:mod:`imupose.synthetic.session`): ``DIR/videos/<camera>.mp4`` (rendered full
frames), ``DIR/calibration.json``, the IMU recording under ``DIR/imu/`` on its own clock
(``--imu-rate``, ``--imu-offset``, ``--imu-drift-ppm``, ``--imu-format``), the sensor map
``DIR/sensor_map.yaml`` and the truth ``DIR/truth.npz``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

HELP = "build a synthetic multi-view + IMU dataset from BVH clips"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--clips", nargs="+", default=None,
                        help="clip ids (e.g. 002_03) or .bvh[.xz] paths (default: the demo's "
                        "four test clips 002_03 002_07 005_03 006_03)")
    parser.add_argument("--split", choices=("train", "test"), default=None,
                        help="use the clips of this split")
    parser.add_argument("--mocap-dir", default=None,
                        help="folder of <clip>.bvh[.xz] files (default: $IMUPOSE_MOCAP_DIR, "
                        "else the repository's data/mocap/cmu)")
    parser.add_argument("--rig", default=None, help="h36m:SUBJECT or ring:V (h36m:S9; "
                        "ring:4 with --session)")
    parser.add_argument("--ring-radius", type=float, default=4500.0,
                        help="ring:V rigs: camera distance from the centre, mm (4500)")
    parser.add_argument("--ring-height", type=float, default=1600.0,
                        help="ring:V rigs: camera height above the floor, mm (1600)")
    parser.add_argument("--ring-focal", type=float, default=None,
                        help="ring:V rigs: focal length, pixels (1150; 370 with --session)")
    parser.add_argument("--ring-image-size", type=int, nargs="+", default=None,
                        help="ring:V rigs: full image size W [H] (1000; 320 240 with "
                        "--session)")
    parser.add_argument("--frames", type=int, default=None, help="at most N frames per clip")
    parser.add_argument("--step", type=int, default=1, help="keep every S-th frame (1)")
    parser.add_argument("--out", help="output folder (of the dataset)")
    parser.add_argument("--session", metavar="DIR", help="write a capture session (videos, "
                        "calibration, raw IMU recording, sensor map, truth) into DIR instead")
    parser.add_argument("--loop", action="store_true",
                        help="--session: play the clip forward and back until --frames "
                        "(sessions longer than the clip)")
    parser.add_argument("--imu-rate", type=float, default=100.0,
                        help="--session: IMU sample rate on its own clock, Hz (100)")
    parser.add_argument("--imu-offset", type=float, default=0.0,
                        help="--session: IMU clock reading at the first video frame, s (0)")
    parser.add_argument("--imu-drift-ppm", type=float, default=0.0,
                        help="--session: IMU clock drift, parts per million (0)")
    parser.add_argument("--imu-format", default="csv",
                        help="--session: format of the IMU recording (csv: time,sensor,w,x,y,z)")
    parser.add_argument("--imu-dropout", type=float, default=None,
                        help="--session: probability of a missing reading (noise model's)")
    parser.add_argument("--imu-flip", default=None, metavar="SENSOR",
                        help="--session: this sensor (name or index) flips 180 deg mid-way")
    parser.add_argument("--imu-stuck", default=None, metavar="SENSOR",
                        help="--session: this sensor (name or index) sticks mid-way")
    parser.add_argument("--no-render", action="store_true",
                        help="--session: no videos (only calibration, IMU and truth)")
    parser.add_argument("--images", action="store_true", help="also render the view crops")
    parser.add_argument("--image-size", type=int, nargs="+", default=[256],
                        help="crop size W [H] in pixels (256)")
    parser.add_argument("--heatmap-size", type=int, nargs="+", default=None,
                        help="heatmap size W [H] (default: image size / 4)")
    parser.add_argument("--imu-noise-deg", type=float, default=None,
                        help="white orientation noise RMS in degrees (default: realistic model)")
    parser.add_argument("--no-imu-noise", action="store_true", help="perfect IMUs")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")


def _size(values: list[int], flag: str) -> tuple[int, int]:
    from imupose.errors import ImuposeError

    if len(values) not in (1, 2) or min(values) < 2:
        raise ImuposeError(f"{flag}: expected W [H] >= 2, got {values}")
    return (values[0], values[-1])


def run(args: argparse.Namespace) -> int:
    from imupose.errors import ImuposeError
    from imupose.imu.simulate import REALISTIC_NOISE, ImuNoiseConfig
    from imupose.io_safety import check_output_dir, command_inputs
    from imupose.synthetic.rigs import RingConfig
    from imupose.synthetic.scene import SceneConfig, build_synthetic_dataset
    from imupose.synthetic.splits import SHIPPED_CLIPS, split_clips

    if args.split and args.clips:
        raise ImuposeError("give either --clips or --split, not both")
    if bool(args.session) == bool(args.out):
        raise ImuposeError("give exactly one of --out DIR (a dataset) or --session DIR")
    if args.session:
        return _run_session(args)
    args.rig = args.rig or "h36m:S9"
    clips = tuple(args.clips or (split_clips(args.split) if args.split else SHIPPED_CLIPS))
    image_size = _size(args.image_size, "--image-size")
    heatmap_size = (
        _size(args.heatmap_size, "--heatmap-size") if args.heatmap_size
        else (max(2, image_size[0] // 4), max(2, image_size[1] // 4))
    )
    if args.no_imu_noise:
        imu = ImuNoiseConfig()
    elif args.imu_noise_deg is not None:
        imu = dataclasses.replace(REALISTIC_NOISE, white_noise_deg=args.imu_noise_deg)
    else:
        imu = REALISTIC_NOISE
    config = SceneConfig(
        clips=clips, mocap_dir=args.mocap_dir, rig=args.rig, step=args.step,
        ring=RingConfig(radius_mm=args.ring_radius, height_mm=args.ring_height,
                        focal_px=args.ring_focal or RingConfig.focal_px,
                        image_size=_size(args.ring_image_size or [1000], "--ring-image-size")),
        max_frames=args.frames, image_size=image_size, heatmap_size=heatmap_size, imu=imu,
        render_images=args.images, seed=args.seed,
    )
    names = ("bundle.npz", "imu_raw.npz", "images.npz", "scene.json")
    check_output_dir(args.out, names)  # before rendering
    with command_inputs(*(c for c in clips if str(c).endswith(".bvh"))):
        _write(args, config, build_synthetic_dataset(config, progress=True))
    return 0


def _sensor_index(value: str | None, flag: str) -> int | None:
    from imupose.errors import ImuposeError
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.synthetic.session import SENSOR_NAMES

    if value is None:
        return None
    names = [SENSOR_NAMES[tuple(limb)] for limb in TOTALCAPTURE16.imu_limbs]
    if value.isdigit() and int(value) < len(names):
        return int(value)
    if value in names:
        return names.index(value)
    raise ImuposeError(f"{flag}: no sensor {value!r}; sensors: {', '.join(names)} "
                       f"(or 0..{len(names) - 1})")


def _run_session(args: argparse.Namespace) -> int:
    from imupose.errors import ImuposeError
    from imupose.imu.simulate import REALISTIC_NOISE, ImuNoiseConfig
    from imupose.io_safety import check_output_dir
    from imupose.synthetic.rigs import RingConfig
    from imupose.synthetic.session import (
        SESSION_NAMES,
        SESSION_RING,
        SessionConfig,
        build_session,
        write_session,
    )

    if args.clips and len(args.clips) != 1:
        raise ImuposeError("--session records one clip: give one --clips id")
    if args.no_imu_noise:
        noise = ImuNoiseConfig()
    elif args.imu_noise_deg is not None:
        noise = dataclasses.replace(REALISTIC_NOISE, white_noise_deg=args.imu_noise_deg)
    else:
        noise = REALISTIC_NOISE
    ring = RingConfig(radius_mm=args.ring_radius, height_mm=args.ring_height,
                      focal_px=args.ring_focal or SESSION_RING.focal_px,
                      image_size=_size(args.ring_image_size or list(SESSION_RING.image_size),
                                       "--ring-image-size"))
    config = SessionConfig(
        clip=args.clips[0] if args.clips else SessionConfig.clip, mocap_dir=args.mocap_dir,
        rig=args.rig or "ring:4", ring=ring, frames=args.frames or SessionConfig.frames,
        step=args.step, imu_rate_hz=args.imu_rate, imu_offset_s=args.imu_offset,
        imu_drift_ppm=args.imu_drift_ppm, noise=noise, dropout=args.imu_dropout,
        flip_sensor=_sensor_index(args.imu_flip, "--imu-flip"),
        stuck_sensor=_sensor_index(args.imu_stuck, "--imu-stuck"),
        render=not args.no_render, loop=args.loop, seed=args.seed,
    )
    check_output_dir(args.session, SESSION_NAMES)  # before rendering
    session = build_session(config, progress=True)
    written = write_session(args.session, session, args.imu_format)
    rec = session.recording
    F = len(session.truth["video_times_s"])
    print(f"wrote session {args.session}: {len(session.cameras)} cameras x {F} frames at "
          f"{session.fps:.2f} fps ({'rendered' if session.videos is not None else 'no videos'}"
          f"), IMU {len(rec.sensors)} sensors x {rec.num_samples} samples at "
          f"{rec.rate_hz:g} Hz ({args.imu_format}: "
          f"{', '.join(str(p) for p in written['imu'])}), clock offset {args.imu_offset:+g} s, "
          f"drift {args.imu_drift_ppm:+g} ppm")
    return 0


def _write(args: argparse.Namespace, config, data) -> None:
    from imupose.formats.bundle import save_bundle, write_npz
    from imupose.io_safety import ensure_output_dir, write_text

    out = ensure_output_dir(args.out)
    save_bundle(out / "bundle.npz", data.bundle)
    write_npz(out / "imu_raw.npz", data.imu_raw)
    if data.images is not None:
        b = data.bundle
        crop_2d = np.einsum("nvab,nvjb->nvja", data.crop_from_image[..., :2], b.joints_2d) \
            + data.crop_from_image[:, :, None, :, 2]  # (N, V, J, 2) crop px
        write_npz(out / "images.npz", {
            "images": data.images, "joints_2d": crop_2d, "visibility": b.visibility,
            "crop_from_image": data.crop_from_image, "frame_ids": b.frame_ids,
            "joint_names": np.array(b.skeleton.joint_names),
        }, compress=True)
    write_text(out / "scene.json", json.dumps(_jsonable(dataclasses.asdict(config)), indent=1))
    b = data.bundle
    print(f"wrote {out / 'bundle.npz'}: {b.num_frames} frames x {b.num_views} views x "
          f"{b.num_joints} joints, heatmaps {b.heatmap_size[0]}x{b.heatmap_size[1]}, "
          f"clips {', '.join(data.clips)}, {b.visibility.mean():.1%} joints visible")


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (int, float, str, bool)) or x is None:
        return x
    return str(x)
