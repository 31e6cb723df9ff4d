"""Rendering throughput: frames of 4 views (Human3.6M S9 rig) per second on this CPU.

Renders consecutive frames of a real motion-capture clip with :func:`render_views`
(random backgrounds and distractors on) and, separately, the image-free
:func:`joint_visibility` used by ``imupose synth`` without ``--images``.

    python benchmarks/render_speed.py [--frames 20] [--threads N]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from imupose.formats import load_motion
from imupose.geometry import cameras_to_arrays, crop_affine, root_box
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic import (
    PlacementConfig,
    RenderConfig,
    capture_center,
    joint_visibility,
    make_rig,
    place_motion,
    render_views,
)

CLIP = Path(__file__).resolve().parents[1] / "src" / "imupose" / "assets" / "mocap" / "005_03.bvh"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--quick", action="store_true",
                        help="1 frame at 64x64 and 128x128, 1 thread: a check that it runs "
                        "(CI), not a measurement")
    args = parser.parse_args()
    sizes = ((64, 64), (128, 128)) if args.quick else ((128, 128), (256, 256))
    if args.quick:
        args.frames, args.threads = 1, 1
    torch.set_num_threads(args.threads)

    cameras = make_rig("h36m:S9")
    rig = cameras_to_arrays(cameras)
    placed = place_motion(load_motion(CLIP), capture_center(cameras),
                          PlacementConfig(random_yaw=False), None, yaw=0.0)
    joints = placed.joints[:: max(1, len(placed.joints) // args.frames)][: args.frames]
    rng = np.random.default_rng(0)
    print(f"torch threads: {args.threads}; {len(joints)} frames of {len(cameras)} views")
    print(f"{'crop':>9} {'dtype':>8} {'frames/s':>9} {'ms/frame':>9}")
    for size in sizes:
        for dtype in (torch.float32, torch.float64):
            config = RenderConfig(dtype=dtype)
            render_views(joints[0], rig["K"], rig["dist"], rig["R"], rig["t"],
                         crop_affine(*root_box(joints[0][SK.root], rig["K"], rig["R"],
                                               rig["t"]), size), size, rng, config)  # warm-up
            t0 = time.perf_counter()
            for j in joints:
                center, box = root_box(j[SK.root], rig["K"], rig["R"], rig["t"])
                render_views(j, rig["K"], rig["dist"], rig["R"], rig["t"],
                             crop_affine(center, box, size), size, rng, config)
            dt = (time.perf_counter() - t0) / len(joints)
            name = str(dtype).replace("torch.", "")
            print(f"{size[0]:>4}x{size[1]:<4} {name:>8} {1 / dt:9.2f} {1000 * dt:9.1f}")
    many = placed.joints[: 100 if args.quick else 1000]
    t0 = time.perf_counter()
    joint_visibility(many, rig["K"], rig["dist"], rig["R"], rig["t"])
    dt = time.perf_counter() - t0
    print(f"joint_visibility (no image): {len(many) / dt:.0f} frames/s "
          f"({len(many)} frames x {len(cameras)} views)")


if __name__ == "__main__":
    main()
