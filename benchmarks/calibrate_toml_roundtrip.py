"""Calibration TOML round trips, and Pose2Sim's Calib_qualisys.toml against Calib.qca.txt.

    python benchmarks/calibrate_toml_roundtrip.py [--rigs 50] [--points 1000] [--quick]

``--quick`` (CI): 5 rigs, 200 points per camera.

1. Random rigs (2-12 cameras, random names, sizes, intrinsics, distortion, poses up to 10 m
   away) -> imupose's writer (translation in m and in mm) -> read back three ways:
   * with **aniposelib's conventions**, re-implemented here with tomllib + OpenCV:
     ``CameraGroup.load`` sorts the table names and skips ``metadata``; a camera projects
     with ``cv2.projectPoints(p, rotation, translation, matrix, distortions)``, in the
     file's translation unit;
   * with **Pose2Sim's** (``retrieve_calib_params``): tables in file order except
     ``metadata``, translation in metres;
   * with imupose's reader (``units="auto"``).
   Each projects the same random points in front of every camera; the largest pixel
   difference from the original cameras' projection (:meth:`Camera.project`) is reported.
2. The Pose2Sim demo's ``Calib_qualisys.toml`` (Pose2Sim's own conversion of the Qualisys
   file, shipped in imupose/assets/calibration) read by imupose against imupose's reader of
   ``Calib.qca.txt``: largest differences of K, R, t and the ratio of the distortions.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from imupose.formats.calibration import (  # noqa: E402
    read_calibration,
    read_cameras,
    write_calib_toml,
)
from imupose.geometry import Camera  # noqa: E402
from imupose.synthetic import look_at  # noqa: E402

ASSETS = ROOT / "src" / "imupose" / "assets" / "calibration"


def random_rig(rng: np.random.Generator) -> list[Camera]:
    V = int(rng.integers(2, 13))
    cams = []
    for v in range(V):
        W, H = int(rng.integers(320, 4000)), int(rng.integers(240, 4000))
        f = rng.uniform(0.5, 3.0) * max(W, H)
        K = np.array([[f * rng.uniform(0.98, 1.02), 0, W / 2 + rng.normal(0, 20)],
                      [0, f, H / 2 + rng.normal(0, 20)], [0, 0, 1]])
        dist = np.concatenate((rng.normal(0, [0.2, 0.1, 0.002, 0.002]), [rng.normal(0, 0.02)]))
        eye = rng.uniform(-10000, 10000, 3)
        R, t = look_at(eye, rng.uniform(-500, 500, 3) + [0, 0, 1000])
        name = rng.choice(["cam", "Camera ", "GoPro-", "相机", 'q"uote'])
        cams.append(Camera(K, dist, R, t, (W, H), f"{name}{v}"))
    return cams


def points_in_view(cam: Camera, rng, n: int) -> np.ndarray:
    """``n`` world points in front of ``cam`` within its image (undistorted rays)."""
    W, H = cam.image_size
    uv = rng.uniform([0.1 * W, 0.1 * H], [0.9 * W, 0.9 * H], (n, 2))
    xy = (uv - cam.K[:2, 2]) / np.diag(cam.K)[:2]
    depth = rng.uniform(500, 8000, (n, 1))
    X_cam = np.hstack((xy * depth, depth))
    return (X_cam - cam.t) @ cam.R  # R^T (x - t)


def anipose_cameras(path: Path, scale_mm: float):
    """(matrix, dist, rvec, tvec_mm, name) per camera as aniposelib's CameraGroup.load."""
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    keys = sorted(k for k in doc if k != "metadata")
    return [(np.array(doc[k]["matrix"]), np.array(doc[k]["distortions"]),
             np.array(doc[k]["rotation"]), np.array(doc[k]["translation"]) * scale_mm,
             doc[k]["name"]) for k in keys]


def pose2sim_cameras(path: Path):
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    keys = [k for k in doc if k != "metadata"]
    return [(np.array(doc[k]["matrix"]), np.array(doc[k]["distortions"]),
             np.array(doc[k]["rotation"]), np.array(doc[k]["translation"]) * 1000.0,
             doc[k]["name"]) for k in keys]


def cv_project(cam_tuple, X) -> np.ndarray:
    K, d, r, t, _ = cam_tuple
    return cv2.projectPoints(X, r, t, K, d)[0].reshape(-1, 2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rigs", type=int, default=50)
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--quick", action="store_true", help="5 rigs, 200 points (CI)")
    args = ap.parse_args()
    if args.quick:
        args.rigs, args.points = 5, 200
    rng = np.random.default_rng(0)
    worst = {"anipose (m)": 0.0, "anipose (mm)": 0.0, "Pose2Sim (m)": 0.0,
             "imupose (m)": 0.0, "imupose (mm)": 0.0}
    n_cams = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rigs):
            cams = random_rig(rng)
            n_cams += len(cams)
            paths = {}
            for units in ("m", "mm"):
                paths[units] = Path(tmp) / f"rig{i}_{units}.toml"
                write_calib_toml(paths[units], cams, units=units)
            readers = {
                "anipose (m)": anipose_cameras(paths["m"], 1000.0),
                "anipose (mm)": anipose_cameras(paths["mm"], 1.0),
                "Pose2Sim (m)": pose2sim_cameras(paths["m"]),
            }
            ours = {u: read_calibration(paths[u]).cameras() for u in ("m", "mm")}
            for v, cam in enumerate(cams):
                X = points_in_view(cam, rng, args.points)
                truth = cam.project(X)
                for key, group in readers.items():
                    assert group[v][4] == cam.name, (group[v][4], cam.name)
                    err = np.abs(cv_project(group[v], X) - truth).max()
                    worst[key] = max(worst[key], float(err))
                for u in ("m", "mm"):
                    assert ours[u][v].name == cam.name
                    err = np.abs(ours[u][v].project(X) - truth).max()
                    worst[f"imupose ({u})"] = max(worst[f"imupose ({u})"], float(err))
    print(f"1. Round trip: imupose writer -> reader, {args.rigs} random rigs ({n_cams} "
          f"cameras, {args.points} points each in view); largest projection difference "
          "from the original cameras (px)")
    for k, v in worst.items():
        print(f"   {k:14} {v:.3e}")
    toml_cams = read_cameras(ASSETS / "pose2sim-demo_qualisys.toml")  # with the assumed unit
    qca_cams = read_cameras(ASSETS / "pose2sim-demo.qca.txt")
    print("\n2. Pose2Sim's Calib_qualisys.toml (imupose reader, translation read as "
          f"{toml_cams[0].extra['toml_units']}) vs imupose's reader of Calib.qca.txt")
    print(f"   {'camera':8} {'max|dK| px':>11} {'max|dR|':>10} {'max|dt| mm':>11} "
          f"{'dist ratio qca/toml':>22}")
    for a, b in zip(toml_cams, qca_cams):
        nz = np.abs(a.dist) > 0
        ratio = b.dist[nz] / a.dist[nz]
        print(f"   {b.name:8} {np.abs(a.K - b.K).max():11.2e} {np.abs(a.R - b.R).max():10.2e} "
              f"{np.abs(a.t - b.t).max():11.2e} {ratio.min():10.4f} .. {ratio.max():.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
