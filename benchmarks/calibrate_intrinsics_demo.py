"""Intrinsics of the four Pose2Sim demo cameras from their checkerboard photos, against the
Qualisys calibration of the same cameras; and which distortion set the photos support.

    python benchmarks/calibrate_intrinsics_demo.py [--data DIR] [--out DIR] [--quick]

DIR is a Pose2Sim demo folder: seven photos per camera of a 4x7-corner, 60 mm
checkerboard under calibration/intrinsics/, and Calib.qca.txt. The default is the
repository's data/real/pose2sim-demo, whose photos are a half-size grayscale copy of the
originals (its README): intrinsics found on photos smaller than the Qualisys image are
scaled back to the Qualisys resolution (fx, fy x s; cx, cy x s + (s - 1) / 2 for pixel
centres, s = 2) before the comparison, and the RMS figures are in the photos' pixels.
For the full-size figures below (docs/calibration.md) point --data at the original demo
folder. ``--quick`` (CI): the first four photos per camera. Prints, per camera:

* our fx, fy, cx, cy and theirs (Qualisys, read by imupose.formats.calibration.read_calibration),
  the
  differences in px and %, both distortion vectors, our RMS reprojection error;
* the RMS reprojection error of the detected corners with the intrinsics *fixed* (each
  photo's board pose fitted alone) for: the qca's own distortion, the qca's distortion
  divided by 64 (what Pose2Sim's Calib_qualisys.toml holds), no distortion, and ours.

Writes the coverage figures and a JSON of the numbers under --out (default
calibrate_intrinsics_demo in the temporary folder).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from imupose.calibrate import (  # noqa: E402  # noqa: E402
    calibrate_intrinsics,
    detect_board,
    parse_board,
    rms_with_fixed_distortion,
    rms_with_fixed_intrinsics,
)
from imupose.formats.calibration import read_calibration  # noqa: E402
from imupose.geometry import distort  # noqa: E402
from imupose.viz import intrinsics_figure  # noqa: E402

DEFAULT_DATA = ROOT / "data" / "real" / "pose2sim-demo"
QUICK_PHOTOS = 4


def scale_intrinsics(K: np.ndarray, s: float) -> np.ndarray:
    """``K`` of an image ``s`` times larger (pixel centres at integer coordinates)."""
    K = np.array(K, float)
    K[0, 0] *= s
    K[1, 1] *= s
    K[:2, 2] = K[:2, 2] * s + (s - 1) / 2
    return K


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
    ap.add_argument("--data", default=str(DEFAULT_DATA))
    ap.add_argument("--out", default=str(Path(tempfile.gettempdir()) /
                                         "calibrate_intrinsics_demo"))
    ap.add_argument("--quick", action="store_true",
                    help=f"the first {QUICK_PHOTOS} photos per camera (CI)")
    args = ap.parse_args()
    data, out = Path(args.data), Path(args.out)
    if not (data / "calibration" / "intrinsics").is_dir():
        print(f"error: {data / 'calibration' / 'intrinsics'}: no folder of checkerboard "
              "photos (--data: a Pose2Sim demo folder)", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    board = parse_board("checkerboard:4x7:60")
    qualisys = {c.name: c for c in read_calibration(data / "Calib.qca.txt").cameras()}
    rows, fixed_rows, doc, scales = [], [], {}, set()
    for cam_dir in sorted((data / "calibration" / "intrinsics").glob("int_cam*_img")):
        name = cam_dir.name.split("_")[1]  # int_cam01_img -> cam01
        files = sorted(cam_dir.glob("*.jpg"))[:QUICK_PHOTOS if args.quick else None]
        t0 = time.perf_counter()
        images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
        dets = [detect_board(im, board) for im in images]
        t_detect = time.perf_counter() - t0
        size = (images[0].shape[1], images[0].shape[0])
        res = calibrate_intrinsics(board, dets, size, [f.name for f in files], name=name)
        (out / f"{name}_coverage.png").write_bytes(intrinsics_figure(res, board))
        q = qualisys[name]
        # s > 1: the photos are a downscaled copy; Qualisys' K at the photos' resolution
        # for the fits below, ours at Qualisys' resolution for the table.
        s = q.image_size[0] / size[0]
        scales.add(s)
        qK = scale_intrinsics(q.K, 1 / s)
        K_up = scale_intrinsics(res.K, s)
        ours = [K_up[0, 0], K_up[1, 1], K_up[0, 2], K_up[1, 2]]
        ref = [q.K[0, 0], q.K[1, 1], q.K[0, 2], q.K[1, 2]]
        diff = np.subtract(ours, ref)
        rows.append((name, int(res.used.sum()), len(files), ours, ref, diff,
                     100 * diff / np.array(ref), res.dist, q.dist, res.rms_px, t_detect,
                     np.asarray(res.std_px) * s))
        sets = {"qca": q.dist, "qca/64 (toml)": q.dist / 64 * np.array([1, 1, 1, 1, 0]),
                "none": np.zeros(5)}
        fixed = {k: rms_with_fixed_intrinsics(board, dets, qK, d)[0] for k, d in sets.items()}
        fixed["ours"] = rms_with_fixed_intrinsics(board, dets, res.K, res.dist)[0]
        free_k = {k: rms_with_fixed_distortion(board, dets, size, d, qK)[0]
                  for k, d in sets.items()}
        free_k["ours"] = res.rms_px
        shift = {k: distortion_gap_px(d, res.dist, res.K, size) for k, d in sets.items()}
        fixed_rows.append((name, fixed, free_k, shift))
        doc[name] = {"ours": res.to_dict(), "qualisys_K": q.K.tolist(),
                     "qualisys_dist": q.dist.tolist(), "fixed_intrinsics_rms_px": fixed,
                     "fixed_distortion_free_K_rms_px": free_k,
                     "distortion_gap_to_ours_px": shift,
                     "detect_s": t_detect, "photo_scale_to_qualisys": s}
    print("Intrinsics from the checkerboard photos (ours) vs the Qualisys calibration")
    if scales != {1.0}:
        print(f"photos {size[0]}x{size[1]}, Qualisys {q.image_size[0]}x{q.image_size[1]}: our "
              f"fx fy cx cy scaled x{max(scales):g} (cx, cy + {(max(scales) - 1) / 2:g} px, pixel "
              "centres) to Qualisys' resolution; RMS figures in the photos' pixels")
    print()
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
    print(f"\ndetection time per camera ({len(files)} photos): "
          + ", ".join(f"{r[0]} {r[10]:.1f} s" for r in rows))
    (out / "intrinsics_demo.json").write_text(json.dumps(doc, indent=1))
    print(f"figures and numbers in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
