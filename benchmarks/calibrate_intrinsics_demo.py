"""Intrinsics of the four Pose2Sim demo cameras from their checkerboard photos, against the
Qualisys calibration of the same cameras; and which distortion set the photos support.

    python benchmarks/calibrate_intrinsics_demo.py [--data DIR] [--out DIR]

DIR is the Pose2Sim demo folder (default ../shared/data/real/pose2sim-demo: seven photos
per camera of a 4x7-corner, 60 mm checkerboard under calibration/intrinsics/, and
Calib.qca.txt). Prints, per camera:

* our fx, fy, cx, cy and theirs (Qualisys, read by imupose.geometry.read_calibration), the
  differences in px and %, both distortion vectors, our RMS reprojection error;
* the RMS reprojection error of the detected corners with the intrinsics *fixed* (each
  photo's board pose fitted alone) for: the qca's own distortion, the qca's distortion
  divided by 64 (what Pose2Sim's Calib_qualisys.toml holds), no distortion, and ours.

Writes the coverage figures and a JSON of the numbers under --out (default
/tmp/calibrate_intrinsics_demo).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from imupose.calibrate.board import detect_board, parse_board  # noqa: E402
from imupose.calibrate.intrinsics import (  # noqa: E402
    calibrate_intrinsics,
    rms_with_fixed_distortion,
    rms_with_fixed_intrinsics,
)
from imupose.geometry.camera import distort  # noqa: E402
from imupose.geometry.readers import read_calibration  # noqa: E402
from imupose.viz.calibration import intrinsics_figure  # noqa: E402


def demo_dir() -> Path:
    """../shared/data/real/pose2sim-demo next to the repository (or a worktree's parent's)."""
    for base in (ROOT.parent, ROOT.parent.parent):
        if (base / "shared").is_dir():
            return base / "shared" / "data" / "real" / "pose2sim-demo"
    return ROOT.parent / "shared" / "data" / "real" / "pose2sim-demo"


def distortion_gap_px(dist_a, dist_b, K, size) -> float:
    """Max over a grid on the image of |distorted pixel with dist_a - with dist_b| (px)."""
    W, H = size
    u, v = np.meshgrid(np.linspace(0, W - 1, 23), np.linspace(0, H - 1, 41))
    xy = np.stack(((u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1]), 1)
    a = distort(xy, np.asarray(dist_a, float)) * [K[0, 0], K[1, 1]]
    b = distort(xy, np.asarray(dist_b, float)) * [K[0, 0], K[1, 1]]
    return float(np.max(np.linalg.norm(a - b, axis=1)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(demo_dir()))
    ap.add_argument("--out", default="/tmp/calibrate_intrinsics_demo")
    args = ap.parse_args()
    data, out = Path(args.data), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    board = parse_board("checkerboard:4x7:60")
    qualisys = {c.name: c for c in read_calibration(data / "Calib.qca.txt")}
    rows, fixed_rows, doc = [], [], {}
    for cam_dir in sorted((data / "calibration" / "intrinsics").glob("int_cam*_img")):
        name = cam_dir.name.split("_")[1]  # int_cam01_img -> cam01
        files = sorted(cam_dir.glob("*.jpg"))
        t0 = time.perf_counter()
        images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
        dets = [detect_board(im, board) for im in images]
        t_detect = time.perf_counter() - t0
        size = (images[0].shape[1], images[0].shape[0])
        res = calibrate_intrinsics(board, dets, size, [f.name for f in files], name=name)
        (out / f"{name}_coverage.png").write_bytes(intrinsics_figure(res, board))
        q = qualisys[name]
        ours = [res.K[0, 0], res.K[1, 1], res.K[0, 2], res.K[1, 2]]
        ref = [q.K[0, 0], q.K[1, 1], q.K[0, 2], q.K[1, 2]]
        diff = np.subtract(ours, ref)
        rows.append((name, int(res.used.sum()), len(files), ours, ref, diff,
                     100 * diff / np.array(ref), res.dist, q.dist, res.rms_px, t_detect,
                     res.std_px))
        sets = {"qca": q.dist, "qca/64 (toml)": q.dist / 64 * np.array([1, 1, 1, 1, 0]),
                "none": np.zeros(5)}
        fixed = {k: rms_with_fixed_intrinsics(board, dets, q.K, d)[0] for k, d in sets.items()}
        fixed["ours"] = rms_with_fixed_intrinsics(board, dets, res.K, res.dist)[0]
        free_k = {k: rms_with_fixed_distortion(board, dets, size, d, q.K)[0]
                  for k, d in sets.items()}
        free_k["ours"] = res.rms_px
        shift = {k: distortion_gap_px(d, res.dist, res.K, size) for k, d in sets.items()}
        fixed_rows.append((name, fixed, free_k, shift))
        doc[name] = {"ours": res.to_dict(), "qualisys_K": q.K.tolist(),
                     "qualisys_dist": q.dist.tolist(), "fixed_intrinsics_rms_px": fixed,
                     "fixed_distortion_free_K_rms_px": free_k,
                     "distortion_gap_to_ours_px": shift,
                     "detect_s": t_detect}
    print("Intrinsics from the checkerboard photos (ours) vs the Qualisys calibration\n")
    print(f"{'cam':5} {'views':>5}  {'':9} {'fx':>8} {'fy':>8} {'cx':>7} {'cy':>7}  "
          f"{'RMS px':>6}")
    for name, n_used, n, ours, ref, diff, pct, *_rest in rows:
        rms = _rest[2]
        print(f"{name:5} {n_used:>2}/{n:<2}  {'ours':9} " + " ".join(
            f"{x:8.1f}" if j < 2 else f"{x:7.1f}" for j, x in enumerate(ours)) + f"  {rms:6.3f}")
        print(f"{'':5} {'':5}  {'Qualisys':9} " + " ".join(
            f"{x:8.1f}" if j < 2 else f"{x:7.1f}" for j, x in enumerate(ref)))
        print(f"{'':5} {'':5}  {'diff px':9} " + " ".join(
            f"{x:+8.1f}" if j < 2 else f"{x:+7.1f}" for j, x in enumerate(diff)))
        print(f"{'':5} {'':5}  {'diff %':9} " + " ".join(
            f"{x:+8.2f}" if j < 2 else f"{x:+7.2f}" for j, x in enumerate(pct)))
    print("\nDistortion k1 k2 p1 p2 k3")
    for name, *_x, dist, qdist, _rms, _t, _std in rows:
        print(f"{name:5} ours     [{', '.join(f'{v:+.5f}' for v in dist)}]")
        print(f"{'':5} qca      [{', '.join(f'{v:+.5f}' for v in qdist)}]")
        print(f"{'':5} qca/64   [{', '.join(f'{v:+.6f}' for v in qdist / 64)}]")
    print("\nRMS reprojection (px) of the detected corners, intrinsics fixed, each photo's "
          "board pose fitted alone")
    keys = list(fixed_rows[0][1])
    print(f"{'cam':5} " + " ".join(f"{k:>14}" for k in keys))
    for name, fixed, _, _ in fixed_rows:
        print(f"{name:5} " + " ".join(f"{fixed[k]:14.3f}" for k in keys))
    print("\nRMS reprojection (px), distortion fixed to each set, fx fy cx cy and poses fitted")
    print(f"{'cam':5} " + " ".join(f"{k:>14}" for k in keys))
    for name, _, free_k, _ in fixed_rows:
        print(f"{name:5} " + " ".join(f"{free_k[k]:14.3f}" for k in keys))
    print("\nLargest difference (px) over the image between each distortion set and ours "
          "(same K: ours)")
    print(f"{'cam':5} " + " ".join(f"{k:>14}" for k in keys[:-1]))
    for name, _, _, shift in fixed_rows:
        print(f"{name:5} " + " ".join(f"{shift[k]:14.2f}" for k in keys[:-1]))
    print("\n1-sigma uncertainty of our fx fy cx cy (px, OpenCV): " + "; ".join(
        f"{r[0]} " + " ".join(f"{s:.1f}" for s in r[11]) for r in rows))
    print("\ndetection time per camera (7 photos): "
          + ", ".join(f"{r[0]} {r[10]:.1f} s" for r in rows))
    (out / "intrinsics_demo.json").write_text(json.dumps(doc, indent=1))
    print(f"figures and numbers in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
