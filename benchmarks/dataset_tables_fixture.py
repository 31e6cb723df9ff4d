"""The paper's Table 3 (Total Capture) and Table 4 (Human3.6M) layouts from fixture runs.

End to end through the command line (``imupose export-bundle``, ``estimate``, ``evaluate``,
called in-process through :func:`imupose.cli.main`) on fixtures written in the datasets'
real formats: the raw Total Capture release (``calibration.cal``, Vicon, Xsens, BVH,
videos) for every test sequence of the paper's protocol, and H36M-Toolbox pickles for S9
and S11. Heatmaps are the oracle detector (Gaussians at the ground-truth projections
jittered by ``--noise-px`` heatmap pixels): the figures measure the 3D stage on synthetic
poses, NOT the paper's numbers (the datasets are not here).

    python benchmarks/dataset_tables_fixture.py [--frames 2] [--noise-px 1.0]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "data"))

from fixtures_h36m import h36m_entries, write_h36m_toolbox  # noqa: E402
from fixtures_totalcapture import write_release  # noqa: E402

from imupose.cli import main as cli  # noqa: E402
from imupose.dataset_tables import (  # noqa: E402
    action_table,
    joint_type_table,
    totalcapture_table3,
)
from imupose.datasets import TOTALCAPTURE  # noqa: E402
from imupose.formats import (  # noqa: E402
    load_bundle,
    load_estimate,
)
from imupose.metrics import joint_errors, pa_joint_errors  # noqa: E402
from imupose.pipelines import FUSERS  # noqa: E402
from imupose.skeleton import H36M17  # noqa: E402


def call(*argv: str, quiet: bool = True) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli(list(argv))
    if rc != 0:
        raise SystemExit(f"imupose {' '.join(argv)} failed with {rc}")
    if not quiet:
        print(out.getvalue(), end="")
    return out.getvalue()


def methods() -> list[tuple[str, list[str]]]:
    rows = [("Triangulate", ["--method", "triangulate"]), ("PSM", ["--method", "psm"]),
            ("ORPSM", ["--method", "orpsm"])]
    if FUSERS:
        rows.append(("ORN + ORPSM", ["--method", "orpsm", "--fuse"]))
    return rows


def run_bundles(bundle_dir: Path, est_dir: Path) -> dict:
    """Estimate every bundle with every method; per-frame errors with their metadata."""
    index = json.loads((bundle_dir / "index.json").read_text())["bundles"]
    est_dir.mkdir(parents=True, exist_ok=True)
    per = {"subject": [], "action": [], "subaction": [], "mpjpe": {}, "pa": {}, "joint": {}}
    timing = {}
    for entry in index:
        path = bundle_dir / entry["file"]
        gt = load_bundle(path)
        n = gt.num_frames
        per["subject"] += [entry["subject"]] * n
        per["action"] += [entry["action"]] * n
        per["subaction"] += [entry["subaction"]] * n
        for name, opts in methods():
            out = est_dir / f"{path.stem}_{name.replace(' ', '').replace('+', '_')}.npz"
            t0 = time.perf_counter()
            call("estimate", str(path), *opts, "-o", str(out), "--no-progress")
            timing[name] = timing.get(name, 0.0) + time.perf_counter() - t0
            est = load_estimate(out)
            e = joint_errors(est.poses_3d, gt.joints_3d)  # (N, J)
            pa = pa_joint_errors(est.poses_3d, gt.joints_3d)
            per["joint"].setdefault(name, []).append(e)
            per["mpjpe"].setdefault(name, []).append(np.nanmean(e, axis=1))
            per["pa"].setdefault(name, []).append(np.nanmean(pa, axis=1))
    for key in ("joint", "mpjpe", "pa"):
        per[key] = {m: np.concatenate(v) for m, v in per[key].items()}
    per["timing"] = timing
    return per


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2, help="frames per sequence (2)")
    ap.add_argument("--noise-px", type=float, default=1.0, help="oracle jitter (1.0)")
    ap.add_argument("--imu-noise-deg", type=float, default=5.0,
                    help="H36M virtual IMU noise for the noisy rows (5)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (1: measured ~15x faster than the default on the "
                         "shared 2-core machine)")
    ap.add_argument("--quick", action="store_true",
                    help="1 frame per sequence, a check that it runs (CI)")
    args = ap.parse_args()
    if args.quick:
        args.frames = 1
    import torch

    torch.set_num_threads(args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="imupose_tables_"))
    t_start = time.perf_counter()

    # ------------------------------------------------------------ Total Capture (raw)
    seqs = TOTALCAPTURE.sequences("test") + TOTALCAPTURE.sequences("train")
    write_release(tmp / "tc", seqs, num_frames=args.frames)
    t0 = time.perf_counter()
    call("export-bundle", "--dataset", "totalcapture-raw", "--source", str(tmp / "tc"),
         "--split", "test", "--oracle-heatmaps", "--oracle-noise-px", str(args.noise_px),
         "--train-source", str(tmp / "tc"), "-o", str(tmp / "tc_bundles"), "--no-progress",
         quiet=False)
    t_export = time.perf_counter() - t0
    print("\n# imupose evaluate on one bundle (s1_walking2), all methods:")
    tc = run_bundles(tmp / "tc_bundles", tmp / "tc_est")
    ests = sorted((tmp / "tc_est").glob("s1_walking2_*.npz"))
    call("evaluate", *map(str, ests), "--gt", str(tmp / "tc_bundles" / "s1_walking2.npz"),
         quiet=False)
    meta = (np.array(tc["subject"]), np.array(tc["action"]), np.array(tc["subaction"]))
    print()
    print(totalcapture_table3(tc["mpjpe"], *meta,
                              title="Table 3 (fixture): MPJPE on Total Capture").render())
    print()
    print(totalcapture_table3(tc["pa"], *meta,
                              title="Table 3 aligned (fixture): PA-MPJPE on Total Capture"
                              ).render())
    print(f"\nTotal Capture: {len(meta[0])} frames x 4 views; export-bundle {t_export:.1f} s; "
          + ", ".join(f"{m} {t:.1f} s" for m, t in tc["timing"].items()))

    # ------------------------------------------------------------ Human3.6M (toolbox)
    entries, _ = h36m_entries(subjects=(9, 11), actions=(2, 4, 9, 15), num_frames=args.frames)
    pkl = write_h36m_toolbox(tmp / "h36m", entries)
    train_entries, _ = h36m_entries(subjects=(1, 5), actions=(2, 15), num_frames=args.frames,
                                    seed=1)
    train_pkl = write_h36m_toolbox(tmp / "h36m_train", train_entries, split="train")
    rows = {}
    for label, noise in (("exact IMUs", 0.0), (f"IMU noise {args.imu_noise_deg:g} deg",
                                                 args.imu_noise_deg)):
        out = tmp / f"h36m_bundles_{noise:g}"
        call("export-bundle", "--dataset", "h36m", "--source", str(pkl), "--split", "test",
             "--oracle-heatmaps", "--oracle-noise-px", str(args.noise_px),
             "--imu-noise-deg", str(noise), "--train-source", str(train_pkl), "-o", str(out),
             "--no-progress", quiet=False)
        res = run_bundles(out, tmp / f"h36m_est_{noise:g}")
        actions = np.array(res["action"])
        for m in res["joint"]:
            uses_imu = m.startswith(("ORPSM", "ORN"))
            if noise == 0.0 or uses_imu:  # vision-only rows do not depend on the IMUs
                key = f"{m} ({label})" if uses_imu else m
                rows[key] = (res["joint"][m], res["mpjpe"][m])
    print()
    print(joint_type_table({k: v[0] for k, v in rows.items()}, H36M17,
                           "Table 4 (fixture): MPJPE on Human3.6M by joint type").render())
    print()
    print(action_table({k: v[1] for k, v in rows.items()}, actions,
                       "Table 4 (fixture): MPJPE on Human3.6M by action").render())
    print(f"\nall done in {time.perf_counter() - t_start:.1f} s (files in {tmp})")


if __name__ == "__main__":
    main()
