"""Accuracy and speed of the camera model and triangulation (prints its figures).

    python benchmarks/geometry_accuracy.py [--quick]

1. ``project_points`` vs ``cv2.projectPoints`` on all 44 real Human3.6M cameras
   (11 subjects x 4), 20,000 in-image points each, with distortion.
2. pixel -> ray -> projection round trip over EVERY pixel of all 44 cameras.
3. Noise-free triangulation error for 2, 4, 8, 31 views (ring rigs with H36M distortion,
   and the real H36M rig); RANSAC with 1 outlier view of 4.
4. Triangulation with 1 px pixel noise on the real H36M rig: DLT vs RANSAC.
5. Wall time of triangulate / triangulate_ransac for N frames x 17 joints.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch

from imupose.geometry import (
    cameras_to_arrays,
    pixel_to_normalized,
    project_points,
    triangulate,
    triangulate_ransac,
)
from imupose.synthetic import h36m_cameras, ring_rig

SUBJECTS = [f"S{i}" for i in range(1, 12)]
H36M_DIST = np.array([-0.207, 0.248, -0.0014, -0.001, -0.003])


def in_view_points(cam, rng, n):
    W, H = cam.image_size
    uv = rng.uniform([0, 0], [W - 1, H - 1], size=(n, 2))
    xy = pixel_to_normalized(uv, cam.K, cam.dist)
    z = rng.uniform(1500, 9000, size=(n, 1))
    return (np.concatenate((xy * z, z), 1) - cam.t) @ cam.R


def views(X, a):
    return project_points(X[..., None, :, :], a["K"], a["dist"], a["R"], a["t"])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true",
                        help="1 camera and every 8th pixel for the pixel grid (CI)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    cams = [c for s in SUBJECTS for c in h36m_cameras(s)]

    worst = 0.0
    for cam in cams:
        X = in_view_points(cam, rng, 20000)
        ref = cv2.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(cam.R)[0], cam.t, cam.K,
                                cam.dist)[0].reshape(-1, 2)
        worst = max(worst, np.abs(cam.project(X) - ref).max())
    print(f"1. max |project_points - cv2.projectPoints|, 44 H36M cameras x 20000 pts: "
          f"{worst:.3e} px")

    grid_cams = cams[32:33] if args.quick else cams
    stride = 8 if args.quick else 1
    worst, t0 = 0.0, time.perf_counter()
    for cam in grid_cams:
        W, H = cam.image_size
        u, v = np.meshgrid(np.arange(0, W, stride, dtype=np.float64),
                           np.arange(0, H, stride, dtype=np.float64))
        uv = np.stack((u.ravel(), v.ravel()), -1)
        o, d = cam.pixel_to_ray(uv)
        for depth in (1500.0, 8000.0):
            worst = max(worst, np.abs(cam.project(o + depth * d) - uv).max())
    print(f"2. max pixel->ray->pixel round trip, every {'8th ' if args.quick else ''}pixel of "
          f"{len(grid_cams)} cameras, "
          f"depths 1.5 m and 8 m: {worst:.3e} px  ({time.perf_counter() - t0:.1f} s)")

    print("3. noise-free triangulation, max |X_hat - X| over 200 frames x 17 points:")
    print("   | rig                | views | DLT (mm)  | RANSAC, 1 outlier view (mm) |")
    rigs = [("ring, H36M dist", n,
             cameras_to_arrays(ring_rig(n, radius_mm=4500, dist=H36M_DIST)))
            for n in (2, 4, 8, 31)]
    rigs.append(("real H36M S9", 4, cameras_to_arrays(h36m_cameras("S9"))))
    for name, n, a in rigs:
        X = rng.uniform(-1000, 1000, size=(200, 17, 3)) + [0, 0, 1000]
        uv = views(X, a)
        dlt = np.abs(triangulate(uv, a["K"], a["dist"], a["R"], a["t"]) - X).max()
        if n >= 3:
            bad = uv.copy()
            bad[:, 0] += rng.uniform(50, 200, size=bad[:, 0].shape)
            rs = triangulate_ransac(bad, a["K"], a["dist"], a["R"], a["t"], threshold_px=5.0)
            rs = f"{np.abs(rs - X).max():.2e}"
        else:
            rs = "n/a"
        print(f"   | {name:18s} | {n:5d} | {dlt:.2e}  | {rs:27s} |")

    a = cameras_to_arrays(h36m_cameras("S9"))
    X = rng.uniform(-800, 800, size=(500, 17, 3)) + [0, 0, 900]
    uv = views(X, a)
    noisy = uv + rng.normal(scale=1.0, size=uv.shape)
    e_dlt = np.linalg.norm(triangulate(noisy, a["K"], a["dist"], a["R"], a["t"]) - X, axis=-1)
    noisy[:, 1] += rng.normal(scale=60.0, size=noisy[:, 1].shape) * (rng.random(
        noisy[:, 1].shape[:-1]) < 0.2)[..., None]
    e_dlt_o = np.linalg.norm(triangulate(noisy, a["K"], a["dist"], a["R"], a["t"]) - X, axis=-1)
    e_rs_o = np.linalg.norm(
        triangulate_ransac(noisy, a["K"], a["dist"], a["R"], a["t"], threshold_px=5.0) - X,
        axis=-1)

    def stats(e):
        q = (e.mean(), np.median(e), np.percentile(e, 99), e.max())
        return "{:6.2f} / {:6.2f} / {:6.1f} / {:6.1f}".format(*q)

    print("4. real H36M S9 rig, 1 px Gaussian pixel noise, 500 x 17 points, error in mm")
    print("   | case                                      | mean / median / p99 / max    |")
    print(f"   | DLT, no outliers                          | {stats(e_dlt)} |")
    print(f"   | DLT, 20% of view-1 points ~N(0, 60 px) off | {stats(e_dlt_o)} |")
    print(f"   | RANSAC 5 px, same                         | {stats(e_rs_o)} |")

    print("5. wall time (torch, 1 thread), 17 joints:")
    print("   | views | frames | triangulate (ms) | triangulate_ransac (ms) |")
    for n, N in ((4, 1000), (8, 1000), (31, 200)):
        a = cameras_to_arrays(ring_rig(n, dist=H36M_DIST))
        X = rng.uniform(-800, 800, size=(N, 17, 3)) + [0, 0, 1000]
        uv = torch.from_numpy(views(X, a))
        conf = torch.rand(uv.shape[:-1], dtype=torch.float64)
        rig = [torch.from_numpy(a[k]) for k in ("K", "dist", "R", "t")]
        t0 = time.perf_counter()
        triangulate(uv, *rig, confidence=conf)
        t1 = time.perf_counter()
        triangulate_ransac(uv, *rig, confidence=conf)
        t2 = time.perf_counter()
        print(f"   | {n:5d} | {N:6d} | {1000 * (t1 - t0):16.1f} | {1000 * (t2 - t1):23.1f} |")


if __name__ == "__main__":
    main()
