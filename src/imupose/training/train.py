"""Train SN or ORN (end to end) from one YAML config; single process or torchrun DDP.

Reads top to bottom like nanoGPT's train.py: config -> distributed setup -> data ->
model -> optimiser -> (resume) -> loop of {batch, loss, step, log, validate, checkpoint}.

    imupose train configs/orn_small.yaml                      # one process
    torchrun --nproc_per_node=4 -m imupose train CONFIG       # DDP: nccl on GPU, gloo on CPU
    imupose train CONFIG --resume                             # continue RUN_DIR/last.pt

``batch_size`` is per process. Only rank 0 writes (CSV logs, checkpoints, tables).
Checkpoints are written to a temporary file and ``os.replace``'d onto ``last.pt``, so a
kill at any instant leaves the previous checkpoint intact. SIGTERM/SIGINT finish the
current step, write a checkpoint and stop (a cluster's preemption signal); during the
first run's rendering of the frame cache they stop after the current frame, keeping the
frames rendered so far for the next run. Either way :func:`train` then raises
:class:`TrainingInterrupted` (the command line: one line, exit status 130), never a
DataLoader traceback: worker processes ignore the signals and leave stopping to the main
process.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import random
import signal
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, DistributedSampler, Subset
from tqdm import tqdm

from imupose.io_safety import atomic_output, check_output, ensure_output_dir
from imupose.models.checkpoint import (
    build_model,
    model_config_of,
    read_checkpoint,
    save_checkpoint,
    trained_on,
)
from imupose.models.orn import Geometry, pose_loss
from imupose.training.config import TrainConfig, check_compatible, to_dict
from imupose.training.data import (
    RenderInterrupted,
    build_datasets,
    ignore_stop_signals,
    stop_signals_deferred,
)
from imupose.training.validation import evaluate, format_tables


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped on SIGTERM/SIGINT after writing its checkpoint (or during the
    cache rendering, keeping the frames rendered so far). A KeyboardInterrupt, so that
    ``except Exception`` does not swallow it and the CLI ends with its one-line message."""


CSV_FIELDS = ("step", "epoch", "lr", "loss", "loss_2d", "loss_fused", "images_per_s", "time_s")


class ResumableSampler(DistributedSampler):
    """``DistributedSampler`` that can start mid-epoch and tells workers the epoch.

    It yields ``epoch * N + i`` for dataset index ``i`` (``N = len(dataset)``): the dataset
    splits the key back (``divmod``) and seeds its augmentation with ``(seed, epoch, i)``,
    so persistent worker processes need no ``set_epoch`` and a resumed run draws exactly
    the augmentations the interrupted one would have.
    """

    def __init__(self, dataset, num_replicas: int, rank: int, seed: int) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=True,
                         seed=seed, drop_last=True)
        self.start = 0

    def set_position(self, epoch: int, start: int) -> None:
        self.set_epoch(epoch)
        self.start = start

    def __iter__(self):
        n = len(self.dataset)
        return iter([self.epoch * n + i for i in list(super().__iter__())[self.start:]])

    def __len__(self) -> int:
        return self.num_samples - self.start


def validation_loader(val_set, cfg: TrainConfig) -> DataLoader:
    """All validation samples, or ``val_batches`` batches of evenly spaced ones."""
    if cfg.val_batches is not None and cfg.val_batches * cfg.batch_size < len(val_set):
        n = cfg.val_batches * cfg.batch_size
        val_set = Subset(val_set, np.linspace(0, len(val_set) - 1, n).round().astype(int))
    return DataLoader(val_set, batch_size=cfg.batch_size, shuffle=False,
                      num_workers=min(cfg.workers, 1), worker_init_fn=ignore_stop_signals)


def evaluate_checkpoint(cfg: TrainConfig, checkpoint: str, quiet: bool = False) -> dict:
    """Validation tables of ``checkpoint`` on ``cfg``'s validation data (fusion rows on)."""
    from imupose.models.checkpoint import load_model

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    read_checkpoint(checkpoint)  # a bad file fails now, before the data are built
    data = build_datasets(cfg)
    model = load_model(checkpoint)
    # The checkpoint's network (SN or ORN), scored with this config's fusion rows.
    scored = dataclasses.replace(cfg, fusion=dataclasses.replace(
        cfg.fusion, enabled=model.config.fused, validate=True))
    tables = evaluate(model, validation_loader(data.val, cfg), data.skeleton, scored,
                      torch.device("cpu"), quiet=quiet)
    return tables


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def master(self) -> bool:
        return self.rank == 0


def setup_distributed(device: str) -> Dist:
    """Join the torchrun process group if ``RANK`` is set (nccl on CUDA, gloo on CPU)."""
    want_cuda = device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())
    if "RANK" not in os.environ:
        dev = torch.device(device if device not in ("auto",) else ("cuda" if want_cuda else "cpu"))
        return Dist(device=dev)
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local = int(os.environ.get("LOCAL_RANK", rank))
    if want_cuda:
        torch.cuda.set_device(local)
        dist.init_process_group("nccl")
        dev = torch.device("cuda", local)
    else:
        dist.init_process_group("gloo")
        dev = torch.device("cpu")
    return Dist(rank, world, local, dev)


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state() -> dict:
    """The global RNG states as plain containers and tensors (a checkpoint loads with
    ``torch.load(weights_only=True)``): numpy's MT19937 state as a dict, keys a tensor."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    return {"python": random.getstate(),
            "numpy": {"bit_generator": str(name), "keys": torch.from_numpy(keys.astype(np.int64)),
                      "pos": int(pos), "has_gauss": int(has_gauss),
                      "cached_gaussian": float(gauss)},
            "torch": torch.get_rng_state()}


def set_rng_state(state: dict) -> None:
    """Inverse of :func:`rng_state` (also the tuple layout of older checkpoints)."""
    random.setstate(_tuples(state["python"]))
    numpy_state = state["numpy"]
    if isinstance(numpy_state, dict):
        numpy_state = (numpy_state["bit_generator"],
                       numpy_state["keys"].numpy().astype(np.uint32), numpy_state["pos"],
                       numpy_state["has_gauss"], numpy_state["cached_gaussian"])
    np.random.set_state(numpy_state)
    torch.set_rng_state(state["torch"])


def _tuples(x):
    """Python's ``random`` state is nested tuples; keep them so (lists -> tuples)."""
    return tuple(_tuples(v) for v in x) if isinstance(x, list | tuple) else x


def to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def geometry_of(batch: dict) -> Geometry:
    return Geometry(batch["K"], batch["dist"], batch["R"], batch["t"],
                    batch["heatmap_from_image"], batch["limb_dirs"], batch["limb_lengths"])


class CsvLog:
    """Append-only CSV (a resumed run appends to the same file)."""

    def __init__(self, path: str, fields: tuple[str, ...]) -> None:
        self.path, self.fields = path, fields
        check_output(path)  # appended to, so not atomic; but never a device, FIFO or folder
        if not os.path.exists(path):
            with open(path, "w", newline="") as f:
                csv.writer(f).writerow(fields)

    def write(self, row: dict) -> None:
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.fields])


def _tensorboard(run_dir: str):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard is optional: CSV is always written
        return None
    return SummaryWriter(os.path.join(run_dir, "tb"))


def train(cfg: TrainConfig, resume: bool = False, config_path: str | None = None,
          quiet: bool = False) -> torch.nn.Module:
    """Run the training described by ``cfg``; returns the trained (unwrapped) model."""
    # ------------------------------------------------------------------ setup
    env = setup_distributed(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    set_seed(cfg.seed)  # same on every rank: identical initial weights (DDP also broadcasts)
    run_dir = cfg.run_dir
    ckpt_path = os.path.join(run_dir, "last.pt")
    # Read (and so check) the checkpoints this run will load before any work: a malformed
    # or hostile file is one clear error now, not after building the data.
    if cfg.model.init_from and not resume:
        read_checkpoint(cfg.model.init_from)
    if resume and os.path.exists(ckpt_path):
        read_checkpoint(ckpt_path)
    if env.master:
        ensure_output_dir(run_dir)
    stop = {"flag": False}

    def request_stop(signum, frame):
        stop["flag"] = True
        stop["signal"] = signal.Signals(signum).name

    old_handlers = {s: signal.signal(s, request_stop) for s in (signal.SIGTERM, signal.SIGINT)}

    def interrupted(what: str) -> TrainingInterrupted:
        for s, h in old_handlers.items():
            signal.signal(s, h)
        message = f"{stop.get('signal', 'stop request')}: {what}"
        if env.master:
            print(f"imupose train: {message}", file=sys.stderr, flush=True)
        return TrainingInterrupted(message)

    # ------------------------------------------------------------------ data
    try:
        data = build_datasets(cfg, env.rank, should_stop=lambda: stop["flag"], quiet=quiet)
    except RenderInterrupted as e:
        raise interrupted(str(e)) from None
    if stop["flag"]:  # the signal came after the last frame was rendered
        raise interrupted("stopped before the first step (the frame cache is complete)")
    sampler = ResumableSampler(data.train, env.world, env.rank, cfg.seed)
    loader_kw = dict(num_workers=cfg.workers, pin_memory=env.device.type == "cuda",
                     persistent_workers=cfg.workers > 0, worker_init_fn=ignore_stop_signals)
    train_loader = DataLoader(data.train, batch_size=cfg.batch_size, sampler=sampler,
                              drop_last=True, **loader_kw)
    val_loader = validation_loader(data.val, cfg)
    if len(train_loader) == 0:
        raise ValueError(f"{len(data.train)} training samples < batch_size x processes")

    # ------------------------------------------------------------------ model, optimiser
    set_seed(cfg.seed)  # again: building the data may have drawn from the global RNGs
    model = build_model(cfg.model_config(), data.skeleton).to(env.device)
    model.limb_lengths = data.limb_lengths  # the fusion prior travels with the model
    if cfg.model.pretrained and not resume:
        from imupose.models.resnet import load_backbone_weights

        load_backbone_weights(model.backbone, cfg.model.pretrained)
    if cfg.model.init_from and not resume:
        from imupose.models.checkpoint import load_model

        init = load_model(cfg.model.init_from, fusion=cfg.fusion.enabled)
        check_compatible(init.config, cfg, cfg.model.init_from, purpose="init_from")
        model.load_state_dict(init.state_dict())
        if env.master and not quiet:
            print(f"initialised the weights from {cfg.model.init_from}")
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.optim.lr,
                                 weight_decay=cfg.optim.weight_decay)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, cfg.optim.milestones,
                                                     cfg.optim.gamma)
    step, epoch, batch_in_epoch = 0, 0, 0

    # ------------------------------------------------------------------ resume
    if resume and os.path.exists(ckpt_path):
        ck = read_checkpoint(ckpt_path)
        check_compatible(model_config_of(ck, ckpt_path), cfg, ckpt_path, purpose="resume")
        model.load_state_dict(ck["model"])
        optimizer.load_state_dict(ck["optimizer"])
        scheduler.load_state_dict(ck["scheduler"])
        step, epoch, batch_in_epoch = ck["step"], ck["epoch"], ck["batch_in_epoch"]
        set_rng_state(ck["rng"])
        if env.master and not quiet:
            print(f"resumed from {ckpt_path} at step {step} (epoch {epoch}, "
                  f"batch {batch_in_epoch})")
    elif resume and env.master and not quiet:
        print(f"no checkpoint at {ckpt_path}: starting from scratch")
    ddp_model = (DistributedDataParallel(model, device_ids=[env.local_rank]
                                         if env.device.type == "cuda" else None)
                 if env.world > 1 else model)

    def checkpoint() -> None:
        if env.master:
            save_training_checkpoint(ckpt_path, model, cfg, data.limb_lengths,
                                     optimizer=optimizer, scheduler=scheduler, step=step,
                                     epoch=epoch, batch_in_epoch=batch_in_epoch,
                                     rng=rng_state())
            if cfg.keep_every and step % cfg.keep_every == 0:
                save_training_checkpoint(os.path.join(run_dir, f"step_{step:06d}.pt"), model,
                                         cfg, data.limb_lengths, step=step)

    log = CsvLog(os.path.join(run_dir, "log.csv"), CSV_FIELDS) if env.master else None
    val_log = (CsvLog(os.path.join(run_dir, "val.csv"),
                      ("step", "method", "group", "pckh@1/2", "pckh@1/6", "pckh@1/12"))
               if env.master else None)
    tb = _tensorboard(run_dir) if env.master else None
    if env.master and config_path is not None and not quiet:
        print(f"config {config_path} -> run dir {run_dir}; {len(data.train)} train / "
              f"{len(data.val)} val samples of {data.num_views} views; {env.world} process(es) "
              f"on {env.device}")
    with atomic_output(os.path.join(run_dir, "config.yaml"), "w") if env.master \
            else nullcontext() as f:
        if f is not None:
            import yaml

            yaml.safe_dump(to_dict(cfg), f, sort_keys=False)

    # ------------------------------------------------------------------ loop
    fusion_on = cfg.fusion.enabled
    kill_at = int(os.environ.get("IMUPOSE_TRAIN_KILL_AT_STEP", "-1"))  # tests: SIGKILL self
    bar = tqdm(total=cfg.steps, initial=step, disable=not env.master or quiet,
               desc="train", dynamic_ncols=True)
    t_last, n_images = time.perf_counter(), 0
    t_start = time.perf_counter()
    while step < cfg.steps and not stop["flag"]:
        sampler.set_position(epoch, batch_in_epoch * cfg.batch_size)
        with stop_signals_deferred():  # workers start with the signals blocked
            batches = iter(train_loader)
        for batch in batches:
            model.train()
            batch = to_device(batch, env.device)
            heatmaps, fused = ddp_model(batch["images"], geometry_of(batch))
            loss, terms = pose_loss(heatmaps, fused if fusion_on else None, batch["target"],
                                    batch["weight"], cfg.fusion.background_threshold,
                                    cfg.fusion.fused_loss_weight)
            if not math.isfinite(float(loss.detach())):
                raise FloatingPointError(f"loss is {float(loss)} at step {step}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.optim.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            batch_in_epoch += 1
            n_images += batch["images"].shape[0] * batch["images"].shape[1] * env.world
            bar.update(1)
            if step == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)

            if env.master and (step % cfg.log_every == 0 or step == cfg.steps):
                now = time.perf_counter()
                row = {"step": step, "epoch": epoch, "lr": scheduler.get_last_lr()[0],
                       "loss": float(loss.detach()), "loss_2d": terms["loss_2d"],
                       "loss_fused": terms.get("loss_fused", ""),
                       "images_per_s": round(n_images / max(now - t_last, 1e-9), 2),
                       "time_s": round(now - t_start, 1)}
                log.write(row)
                if tb is not None:
                    for k in ("loss", "loss_2d", "images_per_s", "lr"):
                        tb.add_scalar(f"train/{k}", row[k], step)
                bar.set_postfix(loss=f"{float(loss.detach()):.2e}", ips=row["images_per_s"])
                t_last, n_images = now, 0

            if step % cfg.val_every == 0 or step == cfg.steps:
                if env.master:
                    with stop_signals_deferred():  # its loader's workers: as above
                        tables = evaluate(model, val_loader, data.skeleton, cfg, env.device,
                                          quiet=quiet)
                    for method, groups in tables.items():
                        for group, vals in groups.items():
                            val_log.write({"step": step, "method": method, "group": group,
                                           **{f"pckh@{k}": round(v, 2) for k, v in vals.items()}})
                    if not quiet:
                        tqdm.write(f"validation at step {step}:\n" + format_tables(tables,
                                                                                    data.skeleton))
                if env.world > 1:
                    dist.barrier()
            # Stop requests must be agreed by all ranks, or DDP would hang.
            stop_now = stop["flag"]
            if env.world > 1:
                flag = torch.tensor([float(stop_now)], device=env.device)
                dist.all_reduce(flag)
                stop_now = bool(flag.item() > 0)
                stop["flag"] = stop_now
            keep = bool(cfg.keep_every) and step % cfg.keep_every == 0
            if step % cfg.checkpoint_every == 0 or step == cfg.steps or stop_now or keep:
                checkpoint()
            if step >= cfg.steps or stop_now:
                break
        else:
            epoch, batch_in_epoch = epoch + 1, 0
            continue
        break
    bar.close()
    for s, h in old_handlers.items():
        signal.signal(s, h)
    stopped = stop["flag"] and step < cfg.steps
    if env.world > 1:
        # DDP syncs BatchNorm statistics at the start of each forward, so after the last
        # step every rank holds its own; rank 0's (the checkpointed ones) become everyone's.
        for buf in model.buffers():
            dist.broadcast(buf, 0)
        dist.barrier()
        dist.destroy_process_group()
    if tb is not None:
        tb.close()
    if stopped:
        raise interrupted(f"stopped at step {step} of {cfg.steps}; checkpoint {ckpt_path} "
                          "(continue with --resume)")
    return model


def export_model(model: torch.nn.Module, cfg: TrainConfig, path: str) -> None:
    """Write ``model`` alone: float16 weights, its model config, the limb-length prior and
    what it was trained on (no training state, no training config)."""
    save_checkpoint(path, model, cfg.model_config(), model.limb_lengths, half=True,
                    trained_on=trained_on(cfg.data.source))


def save_training_checkpoint(path, model: torch.nn.Module, cfg: TrainConfig,
                             limb_lengths: np.ndarray, **training_state) -> None:
    """A checkpoint of the run: the model part (:func:`imupose.models.checkpoint.
    save_checkpoint`) plus the whole training config and ``training_state`` (optimizer,
    scheduler, counters, RNG) for ``--resume``."""
    save_checkpoint(path, model, cfg.model_config(), limb_lengths,
                    trained_on=trained_on(cfg.data.source), train_config=to_dict(cfg),
                    **training_state)
