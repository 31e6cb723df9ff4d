"""Hostile and broken bundles through ``imupose estimate``: exit code, message, error in mm.

Builds small bundles of clean Gaussian heatmaps at the projections of known poses
(:func:`imupose.synthetic.toy.clean_bundle`, 4 Human3.6M S9 cameras, 64x64 heatmaps), breaks
each one in one way (a frame with all-zero heatmaps, heatmaps scaled by 1e38, a camera
turned 180 deg, two views 1-50 mm apart with 0.1 heatmap-pixel detection noise, a
flipped IMU, an absurd limb length, a grid of
1000^3 bins, an npz header declaring a 23 TiB array) and runs ``python -m imupose
estimate`` on it in a subprocess (address space capped at ``--max-gb``, killed after
``--timeout`` s). Prints one row per case: exit code, the last line the command printed
and the MPJPE (mm) of the joints it estimated against the bundle's ground truth (on the
frames the case breaks). ``--src`` picks the source tree (default: this one), e.g. to
compare with another checkout:

    python benchmarks/hostile_estimates.py [--src PATH/src] [--cases zero-frame,...]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

from imupose.formats import save_bundle
from imupose.geometry import Camera, apply_affine
from imupose.heatmaps import gaussian_heatmaps
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses

FRAMES = 6


def _base():
    poses = toy_poses(TOTALCAPTURE16, FRAMES, seed=3)
    return poses, clean_bundle(TOTALCAPTURE16, poses, h36m_cameras("S9"), (64, 64), 2.0)


def _turned(camera: Camera) -> Camera:
    """The same camera centre, turned 180 deg about its own y axis (looking away)."""
    F = np.diag([-1.0, 1.0, -1.0])
    return Camera(camera.K, camera.dist, F @ camera.R, F @ camera.t, camera.image_size,
                  camera.name)


def _shifted(camera: Camera, mm: float) -> Camera:
    """The camera moved ``mm`` along its own x axis (a second view next to it)."""
    return Camera(camera.K, camera.dist, camera.R, camera.t - np.array([mm, 0.0, 0.0]),
                  camera.image_size, camera.name + "_near")


def _noisy(bundle, px: float, seed: int = 0):
    """``bundle`` with its heatmaps re-rendered at the true joints plus Gaussian noise of
    ``px`` heatmap pixels (a detector's error; sigma 2)."""
    rng = np.random.default_rng(seed)
    at = apply_affine(bundle.joints_2d, bundle.heatmap_from_image)  # (N, V, J, 2)
    at = at + rng.normal(0.0, px, at.shape)
    heat = gaussian_heatmaps(at, bundle.heatmap_size, 2.0).astype(np.float32)
    return bundle.__class__(**{**bundle.to_arrays(), "heatmaps": heat})


def _write(folder: Path, name: str, bundle) -> Path:
    path = folder / f"{name}.npz"
    save_bundle(path, bundle)
    return path


def _huge_header(folder: Path, source: Path) -> Path:
    """A copy of ``source`` whose ``heatmaps`` member declares (1e5, 4, 16, 1e3, 1e3)
    float32 = 23 TiB (the data stays small)."""
    path = folder / "huge_header.npz"
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(path, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == "heatmaps.npy":
                # version 1.0 header: magic (6) + version (2) + length (2) + text
                start = 10 + int.from_bytes(data[8:10], "little")
                text = (b"{'descr': '<f4', 'fortran_order': False, "
                        b"'shape': (100000, 4, 16, 1000, 1000), }")
                text = text.ljust(-(-(len(text) + 11) // 64) * 64 - 11) + b"\n"
                data = b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text \
                    + data[start:]
            dst.writestr(info.filename, data)
    return path


def build_cases(folder: Path) -> tuple[dict, dict]:
    """``{case: (bundle path, cli args, frames scored)}`` and ``{bundle path: gt (N, J, 3)}``."""
    poses, base = _base()
    cams = base.cameras()
    gt = {}

    def add(name, bundle, truth=poses):
        path = _write(folder, name, bundle)
        gt[str(path)] = truth
        return str(path)

    clean = add("clean", base)
    hm = base.heatmaps.copy()
    hm[0] = 0.0
    zero = add("zero_frame", base.__class__(**{**base.to_arrays(), "heatmaps": hm}))
    scaled = add("scaled_1e38", base.__class__(
        **{**base.to_arrays(), "heatmaps": base.heatmaps * np.float32(1e38)}))
    turned_cams = [_turned(cams[0])] + cams[1:]
    turned = base.__class__.from_cameras(
        TOTALCAPTURE16, base.heatmaps, turned_cams, base.heatmap_from_image,
        joints_3d=poses, limb_lengths_mm=base.limb_lengths_mm)
    turned = add("camera_turned", turned)
    close = {}
    for mm in (1.0, 10.0, 50.0):
        pair = _noisy(clean_bundle(TOTALCAPTURE16, poses, [cams[0], _shifted(cams[0], mm)],
                                   (64, 64), 2.0), 0.1)
        close[mm] = add(f"close_views_{mm:g}mm", pair)
    dirs = base.limb_dirs.copy()
    dirs[:, 0] = -dirs[:, 0]
    flipped = add("flipped_imu", base.__class__(**{**base.to_arrays(), "limb_dirs": dirs}))
    lengths = base.limb_lengths_mm.copy()
    lengths[0] = 10000.0
    long_limb = add("limb_10m", base.__class__(
        **{**base.to_arrays(), "limb_lengths_mm": lengths}))
    huge = _huge_header(folder, Path(clean))
    every = list(range(FRAMES))
    cases = {
        "clean / triangulate": (clean, ["--method", "triangulate"], every),
        "clean / psm": (clean, ["--method", "psm"], every),
        "clean / orpsm": (clean, ["--method", "orpsm"], every),
        "zero frame 0 / triangulate": (zero, ["--method", "triangulate"], [0]),
        "zero frame 0 / psm": (zero, ["--method", "psm"], [0]),
        "zero frame 0 / orpsm": (zero, ["--method", "orpsm"], [0]),
        "heatmaps x 1e38 / psm": (scaled, ["--method", "psm"], every),
        "heatmaps x 1e38 / orpsm": (scaled, ["--method", "orpsm"], every),
        "camera 0 turned 180 deg / triangulate": (turned, ["--method", "triangulate"], every),
        "camera 0 turned 180 deg / psm": (turned, ["--method", "psm"], every),
        **{f"2 views {mm:g} mm apart / triangulate": (p, ["--method", "triangulate"], every)
           for mm, p in close.items()},
        "flipped IMU (1 limb) / orpsm": (flipped, ["--method", "orpsm"], every),
        "flipped IMU (1 limb) / orpsm --fuse": (flipped, ["--method", "orpsm", "--fuse"],
                                                every),
        "limb_lengths_mm 10 m / psm": (long_limb, ["--method", "psm"], every),
        "-O num_bins=1000 / psm": (clean, ["--method", "psm", "-O", "num_bins=1000"], every),
        "npz header declares 23 TiB": (str(huge), ["--method", "triangulate"], every),
    }
    gt[str(huge)] = poses
    return cases, gt


def _limit(max_gb: float):
    def apply():
        size = int(max_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (size, size))
    return apply


def run_case(src: str, bundle: str, args: list[str], out: Path, timeout: float,
             max_gb: float) -> tuple[str, str, float]:
    env = {**os.environ, "PYTHONPATH": src}
    cmd = [sys.executable, "-m", "imupose", "estimate", bundle, "-o", str(out),
           "--no-progress", *args]
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout,
                              preexec_fn=_limit(max_gb), cwd=tempfile.gettempdir())
    except subprocess.TimeoutExpired:
        return "killed", f"still running after {timeout:g} s", time.perf_counter() - start
    lines = [x for x in (proc.stdout + proc.stderr).splitlines() if x.strip()]
    tb = any(x.startswith("Traceback") for x in (proc.stdout + proc.stderr).splitlines())
    last = (lines[-1] if lines else "") + ("  [traceback]" if tb else "")
    return str(proc.returncode), last, time.perf_counter() - start


def score(out: Path, truth: np.ndarray, frames: list[int]) -> str:
    if not out.is_file():
        return "-"
    with np.load(out, allow_pickle=False) as f:
        poses = f["poses_3d"][frames]
    err = np.linalg.norm(poses - truth[frames], axis=-1)
    ok = np.isfinite(err)
    if not ok.any():
        return "all NaN"
    nan = "" if ok.all() else f" ({int((~ok).sum())}/{ok.size} NaN)"
    return f"{err[ok].mean():.1f}{nan}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", default=str(Path(__file__).resolve().parents[1] / "src"))
    parser.add_argument("--cases", default=None, help="comma-separated substrings of cases")
    parser.add_argument("--timeout", type=float, default=120.0)
    parser.add_argument("--max-gb", type=float, default=8.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cases, gt = build_cases(folder)
        wanted = None if args.cases is None else args.cases.split(",")
        print(f"source tree {args.src}")
        print("| case | exit | message (last line) | error mm | s |\n|---|---|---|---|---|")
        for i, (name, (bundle, cli, frames)) in enumerate(cases.items()):
            if wanted and not any(w in name for w in wanted):
                continue
            out = folder / f"out{i}.npz"
            code, last, dt = run_case(args.src, bundle, cli, out, args.timeout, args.max_gb)
            err = score(out, gt[bundle], frames) if code == "0" else "-"
            print(f"| {name} | {code} | {last[:300]} | {err} | {dt:.1f} |", flush=True)


if __name__ == "__main__":
    main()
