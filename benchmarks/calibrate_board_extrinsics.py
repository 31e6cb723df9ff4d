"""Board extrinsics on synthetic rigs with known truth, as a function of noise.

    python benchmarks/calibrate_board_extrinsics.py [--frames 20] [--seeds 3] [--quick]

A ring of 4 cameras (3 m radius, 1280x960, f = 1100 px, 4 cm of height difference between
neighbours) and a board moved through a 1.2 x 1.2 x 0.8 m volume, its printed face turned
to random horizontal directions (most frames are seen by 2 of the 4 cameras). The board
images are rendered with OpenCV (warpPerspective of the board image into each camera, 2x
supersampled, Gaussian blur 0.7 px) and go through the real detector
(imupose.calibrate.board.detect_board) and imupose.calibrate.extrinsics_board.

Two noise sweeps:

* image noise: Gaussian grey-level noise (sigma of 255) added to the rendered images;
* corner noise: Gaussian noise (sigma px) added to the corners detected in clean images.

Errors against the truth in the calibration's own world (the board at the frame most
cameras see, z out of its face): camera centre (mm) and orientation (deg), mean and max
over the 4 cameras and the seeds; plus the corner error of the detector (px RMS against
the true projections) and the final reprojection RMS.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from imupose.calibrate import (  # noqa: E402  # noqa: E402
    board_centre_offset,
    detect_board,
    extrinsics_from_board,
    parse_board,
    random_board_poses,
    render_session,
    true_corners,
)
from imupose.geometry import Camera, cameras_to_arrays  # noqa: E402
from imupose.synthetic import look_at  # noqa: E402

FLIP_X = np.diag([1.0, -1.0, -1.0])


def make_rig() -> list[Camera]:
    K = np.array([[1100.0, 0, 639.5], [0, 1100.0, 479.5], [0, 0, 1]])
    cams = []
    for v in range(4):
        phi = np.pi / 4 + v * np.pi / 2
        eye = np.array([3000 * np.cos(phi), 3000 * np.sin(phi), 1400 + 40 * v])
        R, t = look_at(eye, (0, 0, 1100))
        cams.append(Camera(K, np.zeros(5), R, t, (1280, 960), f"cam{v + 1}"))
    return cams


def errors_vs_truth(res, cams, board_R, board_t):
    f0 = res.info["world_frame"]
    centre, angle = [], []
    for v, c in enumerate(cams):
        R_true = c.R @ board_R[f0] @ FLIP_X
        t_true = c.R @ board_t[f0] + c.t
        centre.append(np.linalg.norm(-R_true.T @ t_true + res.R[v].T @ res.t[v]))
        cos = (np.trace(R_true.T @ res.R[v]) - 1) / 2
        angle.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.array(centre), np.array(angle)


def corner_error(session, dets) -> float:
    errs = [np.linalg.norm(d[1] - true_corners(session, v, f)[d[0]], axis=1)
            for v, per in enumerate(dets) for f, d in enumerate(per) if d is not None]
    return float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--board", default="checkerboard:6x9:80")
    ap.add_argument("--quick", action="store_true", help="one seed, two noise levels")
    args = ap.parse_args()
    board = parse_board(args.board)
    cams = make_rig()
    rig = cameras_to_arrays(cams)
    names = [c.name for c in cams]
    seeds = range(1 if args.quick else args.seeds)
    image_noise = [0.0, 8.0] if args.quick else [0.0, 4.0, 8.0, 16.0]
    corner_noise = [0.5, 2.0] if args.quick else [0.25, 0.5, 1.0, 2.0]
    rows = []
    t_start = time.perf_counter()
    clean = {}
    for seed in seeds:
        rng = np.random.default_rng(seed)
        bR, bt = random_board_poses(args.frames, rng)
        bt = bt - np.einsum("fij,j->fi", bR, board_centre_offset(board))
        for sigma in image_noise:
            s = render_session(cams, board, bR, bt, noise_grey=sigma, blur_px=0.7,
                               seed=seed + 100)
            dets = [[detect_board(im, board) for im in per] for per in s.images]
            if sigma == 0.0:
                clean[seed] = (s, dets)
            res = extrinsics_from_board(board, dets, rig["K"], rig["dist"], names)
            c_err, a_err = errors_vs_truth(res, cams, bR, bt)
            n_found = sum(d is not None for per in dets for d in per)
            rows.append(("image", sigma, seed, corner_error(s, dets), c_err, a_err,
                         float(np.sqrt(np.mean(np.concatenate(res.errors_px) ** 2))), n_found))
        s, dets = clean[seed]
        for sigma in corner_noise:
            noisy = [[None if d is None else (d[0], d[1] + rng.normal(0, sigma, d[1].shape))
                      for d in per] for per in dets]
            res = extrinsics_from_board(board, noisy, rig["K"], rig["dist"], names)
            c_err, a_err = errors_vs_truth(res, cams, bR, bt)
            rows.append(("corner", sigma, seed, corner_error(s, noisy), c_err, a_err,
                         float(np.sqrt(np.mean(np.concatenate(res.errors_px) ** 2))),
                         sum(d is not None for per in noisy for d in per)))
    print(f"Board extrinsics on a synthetic 4-camera ring (3 m), board {board.spec}, "
          f"{args.frames} board poses, {len(seeds)} seed(s); errors vs truth per camera\n")
    print(f"{'noise':>20} {'views':>6} {'corner err':>10} {'centre mm':>18} "
          f"{'orient. deg':>18} {'reproj':>7}")
    print(f"{'':>20} {'found':>6} {'px RMS':>10} {'mean':>8} {'max':>9} {'mean':>8} "
          f"{'max':>9} {'px RMS':>7}")
    for kind, unit in (("image", "grey"), ("corner", "px")):
        for sigma in (image_noise if kind == "image" else corner_noise):
            sel = [r for r in rows if r[0] == kind and r[1] == sigma]
            c = np.concatenate([r[4] for r in sel])
            a = np.concatenate([r[5] for r in sel])
            print(f"{kind + ' sigma ' + f'{sigma:g} ' + unit:>20} "
                  f"{np.mean([r[7] for r in sel]):6.1f} "
                  f"{np.mean([r[3] for r in sel]):10.3f} {c.mean():8.2f} {c.max():9.2f} "
                  f"{a.mean():8.3f} {a.max():9.3f} {np.mean([r[6] for r in sel]):7.3f}")
    print(f"\n(views found: board detections out of {4 * args.frames} camera-frames; "
          f"{time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
