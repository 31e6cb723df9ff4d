"""Issue 17c's before/after table as one command: bad option values, bad training
configs, deep JSON/YAML and crafted pickles through the real command line.

    python benchmarks/hostile_cli.py                      # this checkout
    python benchmarks/hostile_cli.py --src /path/to/other/src   # e.g. the original main

Each case runs ``python -m imupose ...`` in a scratch folder with ``PYTHONPATH=SRC`` and
prints a Markdown row: the case, the exit status and the informative stderr line (the
last line of a traceback, else the first line; ``[N lines]`` when there were more).
"""

from __future__ import annotations

import argparse
import copy
import os
import pickle
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
DEEP = "[" * 100_000 + "]" * 100_000


def write_fixtures(work: Path) -> None:
    """Bundle, configs, deep JSON/YAML and crafted pickles (all generated, nothing read)."""
    from imupose.formats import save_bundle
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.synthetic import clean_bundle, h36m_cameras, toy_poses

    poses = toy_poses(TOTALCAPTURE16, 4, seed=11)
    save_bundle(work / "b.npz", clean_bundle(TOTALCAPTURE16, poses, h36m_cameras("S9"),
                                             (64, 64), 2.0))
    (work / "deep_calib.json").write_text(
        '{"format": "imupose-rig", "version": 1, "cameras": ' + DEEP + "}")
    (work / "deep_imu.json").write_text('{"limb_dirs": ' + DEEP + "}")
    (work / "deep_limbs.json").write_text('{"skeleton": "totalcapture16", "limb_lengths_mm": '
                                          + '{"a":' * 50_000 + "1" + "}" * 50_000 + "}")
    base = {"model": {"arch": "resnet18", "width": 8, "deconv_channels": [16, 16, 16]},
            "data": {"source": "synthetic", "image_size": [64, 64], "heatmap_size": [16, 16],
                     "synthetic": {"clips": ["002_03"], "val_clips": ["002_03"], "step": 200,
                                   "val_step": 400, "max_frames": 4, "max_val_frames": 2,
                                   "prerender": False}},
            "fusion": {"enabled": False, "validate": False}, "batch_size": 1, "steps": 2,
            "workers": 0, "val_every": 1000, "checkpoint_every": 1, "run_dir": "runs/base",
            "threads": 1}

    def config(name, change):
        c = copy.deepcopy(base)
        change(c)
        (work / name).write_text(yaml.safe_dump(c))

    config("cfg_ok.yaml", lambda c: None)
    config("cfg_lr_nan.yaml", lambda c: c.setdefault("optim", {}).update(lr=float("nan")))
    config("cfg_threads.yaml", lambda c: c.update(threads=-3))
    config("cfg_views.yaml", lambda c: c["data"].update(views=[99]))
    config("cfg_width.yaml", lambda c: c["model"].update(width=-8))
    config("cfg_skel.yaml", lambda c: c["data"].update(skeleton="nope"))
    config("cfg_device.yaml", lambda c: c.update(device="cuda"))
    config("cfg_resume8.yaml", lambda c: c.update(run_dir="runs/resume"))
    config("cfg_resume16.yaml", lambda c: (c["model"].update(width=16),
                                           c.update(run_dir="runs/resume")))
    (work / "cfg_digits.yaml").write_text("steps: " + "9" * 5000 + "\n")
    (work / "cfg_deep.yaml").write_text("steps: " + "[" * 5000 + "]" * 5000 + "\n")
    # A camera_data.pkl whose BYTEARRAY8 declares 2^62 bytes (MemoryError when read).
    (work / "camera_data.pkl").write_bytes(b"\x80\x05\x96" + struct.pack("<Q", 2**62) + b"abc")
    sys.path.insert(0, str(ROOT / "tests" / "data"))
    from fixtures_h36m import h36m_entries

    entries, _ = h36m_entries(subjects=(9,), actions=(2,), num_frames=1)
    entries[0]["subject"] = "nine"
    (work / "h36m_validation.pkl").write_bytes(pickle.dumps(entries))


E = ["estimate", "b.npz", "-o", "out.npz", "--no-progress"]
V = ["video", "nocalib.json", "cam01.mp4", "-o", "vout"]
CASES = [
    ("-O epsilon_mm=1e2 (psm)", E + ["--method", "psm", "-O", "epsilon_mm=1e2"]),
    ("-O num_bins=2.5 (psm)", E + ["--method", "psm", "-O", "num_bins=2.5"]),
    ("-O device=cuda (psm, no CUDA here)", E + ["--method", "psm", "-O", "device=cuda"]),
    ("--fuse-option batch_frames=0", E + ["--fuse", "--fuse-option", "batch_frames=0"]),
    ("-O batch_frames=0 (triangulate)", E + ["-O", "batch_frames=0"]),
    ("-O ransac=maybe", E + ["-O", "ransac=maybe"]),
    ("-O bogus=1 (psm)", E + ["--method", "psm", "-O", "bogus=1"]),
    ("--fuse-option without --fuse", E + ["--fuse-option", "lam=0.5"]),
    ("-O limb_lengths_file=deep JSON (psm)",
     E + ["--method", "psm", "-O", "limb_lengths_file=deep_limbs.json"]),
    ("usage error (no arguments)", ["estimate"]),
    ("train --set steps=1e0", ["train", "cfg_ok.yaml", "--quiet", "--set", "steps=1e0"]),
    ("train --set model.width=2.5", ["train", "cfg_ok.yaml", "--quiet", "--set",
                                     "model.width=2.5"]),
    ("config lr: .nan", ["train", "cfg_lr_nan.yaml", "--quiet"]),
    ("config threads: -3", ["train", "cfg_threads.yaml", "--quiet"]),
    ("config views: [99]", ["train", "cfg_views.yaml", "--quiet"]),
    ("config model.width: -8", ["train", "cfg_width.yaml", "--quiet"]),
    ("config data.skeleton: nope", ["train", "cfg_skel.yaml", "--quiet", "--set", "steps=1"]),
    ("config device: cuda (no CUDA here)", ["train", "cfg_device.yaml", "--quiet"]),
    ("config steps: 5000-digit integer", ["train", "cfg_digits.yaml"]),
    ("config nested 5000 deep", ["train", "cfg_deep.yaml"]),
    ("resume with width 8 -> 16", None),
    ("video deep calibration JSON", ["video", "deep_calib.json", "cam01.mp4", "-o", "vout"]),
    ("video --imu deep JSON", V + ["--imu", "deep_imu.json"]),
    ("video -O num_bins=2.5", V + ["--method", "psm", "-O", "num_bins=2.5"]),
    ("video --device cuda (no CUDA here)", V + ["--backend", "imupose", "--checkpoint", "x.pt",
                                                "--device", "cuda"]),
    ("video --min-confidence nan", V + ["--min-confidence", "nan"]),
    ("video crafted camera_data.pkl", ["video", "camera_data.pkl", "cam01.mp4", "-o", "vout"]),
    ("export-bundle annotations subject 'nine'",
     ["export-bundle", "--dataset", "h36m", "--source", "h36m_validation.pkl",
      "--oracle-heatmaps", "-o", "ebout", "--no-progress"]),
]


def run(src: str, work: Path, argv: list[str]) -> tuple[int, str]:
    env = dict(os.environ, PYTHONPATH=src)
    p = subprocess.run([sys.executable, "-m", "imupose", *argv], cwd=work, env=env,
                       capture_output=True, text=True, timeout=600)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and "Warning" not in ln
             and not ln.startswith("  warnings.warn") and not ln.startswith(("W0000", "I0000"))]
    if any(ln.startswith("Traceback") for ln in lines):
        return p.returncode, "Traceback ... " + lines[-1].strip()
    more = f"[{len(lines)} lines] " if len(lines) > 1 else ""
    return p.returncode, more + (lines[0] if lines else "(no stderr)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", default=str(ROOT / "src"), help="the imupose src/ to run")
    parser.add_argument("--quick", action="store_true",
                        help="CI size: every sixth case, no training run")
    args = parser.parse_args(argv)
    cases = [c for i, c in enumerate(CASES) if not args.quick or (i % 6 == 0 and c[1])]
    with tempfile.TemporaryDirectory(prefix="imupose-hostile-cli-") as tmp:
        work = Path(tmp)
        write_fixtures(work)
        print(f"source: {args.src}")
        print("| case | exit | stderr |\n| --- | --- | --- |")
        for name, case in cases:
            if case is None:
                run(args.src, work, ["train", "cfg_resume8.yaml", "--quiet"])
                rc, msg = run(args.src, work, ["train", "cfg_resume16.yaml", "--quiet",
                                               "--resume"])
            else:
                rc, msg = run(args.src, work, case)
            print(f"| {name} | {rc} | `{msg[:200]}` |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
