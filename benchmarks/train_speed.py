"""Training throughput (images/s) of SN and ORN on this machine, forward + backward + Adam.

    python benchmarks/train_speed.py [--config configs/orn_small.yaml] [--threads N]

Times the model step on random images with the shipped config's sizes and, separately,
the data pipeline (augmentation + targets from the render cache, or rendering itself),
so the bottleneck is visible. Prints one line per measurement.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from imupose.models import Geometry, build_model, pose_loss
from imupose.skeleton import get_skeleton
from imupose.training import load_config

REPO = Path(__file__).resolve().parents[1]


def fake_batch(cfg, B: int, V: int, J: int, L: int):
    from imupose.geometry import cameras_to_arrays, crop_affine, root_box, scale_affine
    from imupose.synthetic import h36m_cameras

    arr = cameras_to_arrays(h36m_cameras("S9"))
    root = np.array([0.0, 0.0, 950.0])
    c, s = root_box(root, arr["K"], arr["R"], arr["t"])
    A = scale_affine(crop_affine(c, s, cfg.data.image_size), cfg.data.image_size,
                     cfg.data.heatmap_size)
    w, h = cfg.data.image_size
    hw, hh = cfg.data.heatmap_size
    dirs = torch.nn.functional.normalize(torch.randn(B, L, 3), dim=-1)

    def rep(a):
        return torch.as_tensor(a, dtype=torch.float32).expand(B, *a.shape).contiguous()

    geo = Geometry(rep(arr["K"]), rep(arr["dist"]), rep(arr["R"]), rep(arr["t"]), rep(A), dirs,
                   torch.full((B, L), 400.0))
    images = torch.randint(0, 256, (B, V, 3, h, w), dtype=torch.uint8)
    target = torch.rand(B, V, J, hh, hw) ** 8
    return images, geo, target, torch.ones(B, V, J)


def time_model(cfg, fusion: bool, steps: int = 5) -> float:
    cfg.fusion.enabled = fusion
    sk = get_skeleton(cfg.data.skeleton)
    model = build_model(cfg.model_config(), sk)
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    V = 4
    images, geo, target, weight = fake_batch(cfg, cfg.batch_size, V, sk.num_joints,
                                             len(sk.imu_limbs))
    times = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        hm, fused = model(images, geo)
        loss, _ = pose_loss(hm, fused if fusion else None, target, weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return cfg.batch_size * V / float(np.median(times[1:]))


def time_data(cfg, n: int = 40) -> float:
    from imupose.training import build_datasets

    data = build_datasets(cfg)
    ds = data.train
    t0 = time.perf_counter()
    for i in range(n):
        ds[i % len(ds)]
    return n * data.num_views / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(REPO / "configs" / "orn_small.yaml"))
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--data", action="store_true", help="also time the data pipeline "
                    "(renders the cache on first use)")
    ap.add_argument("--quick", action="store_true",
                    help="1 timed step each, a check that it runs (CI), not a measurement")
    args = ap.parse_args()
    steps = 1 if args.quick else 5
    cfg = load_config(args.config)
    if args.threads or cfg.threads:
        torch.set_num_threads(args.threads or cfg.threads)
    m = cfg.model
    print(f"{args.config}: {m.arch} width {m.width} deconv {list(m.deconv_channels)}, crops "
          f"{list(cfg.data.image_size)} -> heatmaps {list(cfg.data.heatmap_size)}, batch "
          f"{cfg.batch_size} x 4 views, {torch.get_num_threads()} threads")
    print(f"SN  train step: {time_model(cfg, False, steps):7.1f} images/s")
    print(f"ORN train step: {time_model(cfg, True, steps):7.1f} images/s "
          f"(fusion {cfg.fusion.options})")
    if args.data:
        print(f"data pipeline (1 process): {time_data(cfg):7.1f} images/s")


if __name__ == "__main__":
    main()
