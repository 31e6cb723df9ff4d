"""Accuracy and speed of heatmap decoding and triangulation on clean Gaussian heatmaps.

Prints: the sub-pixel decoding error of each refinement on Gaussians at random fractional
positions (64x64, sigma 2), and the MPJPE of ``imupose.pipelines.estimate(..., "triangulate")`` on
a bundle of clean heatmaps rendered at the projections of known poses (real Human3.6M S9
cameras, 2000 mm root crops), with the time per frame.

    python benchmarks/estimate_clean.py [--frames 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from imupose import estimate
from imupose.heatmaps import REFINEMENTS, decode_heatmaps, gaussian_heatmaps
from imupose.metrics import mpjpe, pa_mpjpe
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    points = np.stack([rng.uniform(3, 60, 10000), rng.uniform(3, 60, 10000)], -1)
    print("decoding error on 10000 Gaussians (64x64, sigma 2), heatmap px:")
    for dtype in (torch.float32, torch.float64):
        heat = gaussian_heatmaps(torch.as_tensor(points, dtype=dtype), (64, 64), 2.0)
        for refine in REFINEMENTS:
            coords, _ = decode_heatmaps(heat, refine=refine)
            err = np.linalg.norm(coords.double().numpy() - points, axis=-1)
            print(f"  {str(dtype)[6:]:8s} {refine:8s} mean {err.mean():.2e}  max {err.max():.2e}")

    poses = toy_poses(TOTALCAPTURE16, args.frames, seed=0)
    bundle = clean_bundle(TOTALCAPTURE16, poses, h36m_cameras("S9"), (64, 64), 2.0)
    print(f"\ntriangulate, {args.frames} frames x 4 H36M views x 16 joints, 64x64 sigma 2:")
    for refine in REFINEMENTS:
        start = time.perf_counter()
        out = estimate(bundle, "triangulate", refine=refine)
        dt = time.perf_counter() - start
        print(f"  {refine:8s} MPJPE {mpjpe(out['poses_3d'], poses):9.5f} mm  "
              f"PA-MPJPE {pa_mpjpe(out['poses_3d'], poses):9.5f} mm  "
              f"{1000 * dt / args.frames:.2f} ms/frame")
    start = time.perf_counter()
    out = estimate(bundle, "triangulate", ransac=True)
    dt = time.perf_counter() - start
    print(f"  ransac   MPJPE {mpjpe(out['poses_3d'], poses):9.5f} mm  "
          f"{1000 * dt / args.frames:.2f} ms/frame")


if __name__ == "__main__":
    main()
