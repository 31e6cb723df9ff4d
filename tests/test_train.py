"""imupose train: DDP on 2 CPU processes, kill + resume, checkpoints, load_model."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
import yaml

from imupose.errors import InputFileError
from imupose.io_safety import TEMP_PREFIX
from imupose.models.checkpoint import load_model, read_checkpoint
from imupose.models.orn import ORN, SN
from imupose.training.config import TrainConfig, from_dict  # noqa: I001

TINY = {
    "model": {"arch": "resnet18", "width": 8, "deconv_channels": [16, 16, 16]},
    "data": {"image_size": [64, 64], "heatmap_size": [16, 16], "sigma": 1.0,
             "synthetic": {"clips": ["002_03"], "val_clips": ["006_03"], "step": 20,
                           "val_step": 60, "max_val_frames": 2, "rig": "h36m:S1",
                           "val_rig": "h36m:S9"}},
    "fusion": {"enabled": True, "options": {"num_depths": 8}},
    "optim": {"lr": 1e-3, "milestones": [5]},
    "batch_size": 1, "steps": 6, "workers": 0, "val_every": 100, "log_every": 1,
    "checkpoint_every": 2, "seed": 0, "threads": 1,
}


def tiny_config(tmp_path, **changes) -> dict:
    raw = yaml.safe_load(yaml.safe_dump(TINY))
    raw["run_dir"] = str(tmp_path / "run")
    raw["data"]["synthetic"]["cache_dir"] = str(tmp_path / "cache")
    raw.update(changes)
    return raw


def write_config(tmp_path, raw: dict, name="cfg.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(raw))
    return p


def _ddp_worker(rank: int, world: int, port: int, raw: dict, out_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    from imupose.training.train import train

    model = train(from_dict(TrainConfig, raw, None), quiet=True)
    torch.save(model.state_dict(), os.path.join(out_dir, f"rank{rank}.pt"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_cpu_processes_end_with_same_weights(tmp_path):
    raw = tiny_config(tmp_path, steps=3, checkpoint_every=3)
    raw["fusion"]["enabled"] = False  # DDP mechanics; ORN's own step is tested below
    raw["data"]["synthetic"]["step"] = 10  # 9 frames: ranks see different samples
    mp.start_processes(_ddp_worker, args=(2, _free_port(), raw, str(tmp_path)), nprocs=2,
                       join=True, start_method="spawn")
    a, b = (torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1))
    init = SN(model_skeleton(), "resnet18", 8, (16, 16, 16))
    moved = False
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
        moved |= a[k].is_floating_point() and not torch.equal(a[k], init.state_dict()[k])
    assert moved
    ck = read_checkpoint(tmp_path / "run" / "last.pt")  # only rank 0 wrote it
    assert ck["step"] == 3
    assert sorted(os.listdir(tmp_path / "run")) == ["config.yaml", "last.pt", "log.csv",
                                                    "val.csv"]


def model_skeleton():
    from imupose.skeleton import TOTALCAPTURE16

    return TOTALCAPTURE16


def _run(cfg_path, *extra, kill_at=None):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if kill_at is not None:
        env["IMUPOSE_TRAIN_KILL_AT_STEP"] = str(kill_at)
    return subprocess.run([sys.executable, "-m", "imupose", "train", str(cfg_path), "--quiet",
                           *extra], env=env, capture_output=True, text=True, timeout=300)


def test_kill_mid_epoch_and_resume_matches_uninterrupted_run(tmp_path):
    raw = tiny_config(tmp_path)
    cfg = write_config(tmp_path, raw)
    # 5 training frames, batch 1: step 5 is the last of epoch 0, the kill at step 3 is
    # mid-epoch, one step after the checkpoint of step 2.
    r = _run(cfg, kill_at=3)
    assert r.returncode == -signal.SIGKILL, r.stderr
    ck = read_checkpoint(tmp_path / "run" / "last.pt")
    assert (ck["step"], ck["epoch"], ck["batch_in_epoch"]) == (2, 0, 2)
    assert not [f for f in os.listdir(tmp_path / "run") if f.startswith(TEMP_PREFIX)]
    r = _run(cfg, "--resume")
    assert r.returncode == 0, r.stderr
    resumed = read_checkpoint(tmp_path / "run" / "last.pt")
    assert resumed["step"] == 6 and resumed["epoch"] == 1
    raw2 = tiny_config(tmp_path)
    raw2["run_dir"] = str(tmp_path / "run2")
    r = _run(write_config(tmp_path, raw2, "cfg2.yaml"))
    assert r.returncode == 0, r.stderr
    straight = read_checkpoint(tmp_path / "run2" / "last.pt")
    for k, v in straight["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=1e-5, atol=1e-6)
    # The CSV log of the resumed run continues from step 3 (steps 1-2 before the kill).
    steps = [line.split(",")[0] for line in
             (tmp_path / "run" / "log.csv").read_text().splitlines()[1:]]
    assert steps == ["1", "2", "3", "3", "4", "5", "6"] or steps[-4:] == ["3", "4", "5", "6"]

    # load_model rebuilds ORN from the checkpoint, and SN around the same 2D weights.
    model = load_model(tmp_path / "run" / "last.pt")
    assert isinstance(model, ORN) and not model.training
    sn = load_model(tmp_path / "run" / "last.pt", fusion=False)
    assert type(sn) is SN
    assert model.limb_lengths.shape == (8,)


def test_load_model_rejects_corrupt_and_mismatched(tmp_path):
    from imupose.models.checkpoint import save_checkpoint

    cfg = from_dict(TrainConfig, tiny_config(tmp_path), None)
    cfg.fusion.enabled = False
    model = SN(model_skeleton(), "resnet18", 8, (16, 16, 16))
    save_checkpoint(tmp_path / "ok.pt", model, cfg.model_config(), [300.0] * 8, half=True)
    loaded = load_model(tmp_path / "ok.pt")
    for k, v in model.state_dict().items():
        if v.is_floating_point():
            torch.testing.assert_close(loaded.state_dict()[k], v, atol=2e-3, rtol=1e-3)
    (tmp_path / "junk.pt").write_bytes(b"\x00" * 100)
    with pytest.raises(InputFileError, match="junk.pt"):
        load_model(tmp_path / "junk.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(InputFileError, match="format"):
        load_model(tmp_path / "other.pt")
    obj = torch.load(tmp_path / "ok.pt", weights_only=True)  # the layout needs no pickle
    obj["model_config"]["width"] = 16  # weights of width 8, config says 16
    torch.save(obj, tmp_path / "mismatch.pt")
    with pytest.raises(InputFileError, match="shape"):
        load_model(tmp_path / "mismatch.pt")
    obj["model_config"]["widht"] = 8
    torch.save(obj, tmp_path / "badcfg.pt")
    with pytest.raises(InputFileError, match="model_config.widht"):
        load_model(tmp_path / "badcfg.pt")
    obj["model_config"] = {"image_size": [60, 64]}
    torch.save(obj, tmp_path / "badsize.pt")
    with pytest.raises(InputFileError, match="badsize.pt.*multiples of 32"):
        load_model(tmp_path / "badsize.pt")
    with pytest.raises(InputFileError, match="absent.pt"):
        load_model(tmp_path / "absent.pt")


def _start(cfg_path, *extra):
    """``imupose train`` in its own process group, as a terminal or a scheduler runs it."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "imupose", "train", str(cfg_path), *extra],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _wait_for(condition, proc, timeout=240.0):
    import time

    t0 = time.monotonic()
    while not condition():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.2)


def test_sigterm_while_rendering_the_cache_stops_cleanly_and_the_next_run_continues(tmp_path):
    from imupose.training.data import CachedSource, RenderSource, SyntheticScene

    raw = tiny_config(tmp_path, steps=2, workers=1)  # a worker process, as configured runs
    raw["data"]["synthetic"].update(step=4)  # 22 frames of 002_03 to render
    cfg = write_config(tmp_path, raw)
    proc = _start(cfg)
    cache = tmp_path / "cache"
    # Stop once a few frames are in (progress.json is written on the stop; the frames'
    # images array exists from the start).
    _wait_for(lambda: any(cache.glob("train-*/images.npy")), proc)
    os.killpg(proc.pid, signal.SIGTERM)  # the whole group: main process and its worker
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "exited unexpectedly" not in err, err
    assert "rendering the 22 training frames" in out  # said what the first stage does
    assert "SIGTERM: stopped after rendering" in err and "continues from there" in err
    (train_dir,) = cache.glob("train-*")
    assert not (train_dir / "DONE").exists()
    done = yaml.safe_load((train_dir / "progress.json").read_text())["frames_done"]
    assert 0 < done < 22
    assert not (tmp_path / "run" / "last.pt").exists()  # no step was taken

    r = _run(cfg)  # continues the rendering, then trains
    assert r.returncode == 0, r.stderr
    assert (train_dir / "DONE").exists()
    assert read_checkpoint(tmp_path / "run" / "last.pt")["step"] == 2
    # Frames rendered before and after the interruption are those of a straight render.
    scene = SyntheticScene.from_clips(["002_03"], None, "h36m:S1", 4, None, 0)
    src, cached = RenderSource(scene, (64, 64), 0), CachedSource(train_dir)
    for i in (0, done - 1, done, 21):
        np.testing.assert_array_equal(cached[i].images, src[i].images)


def test_sigterm_during_training_writes_the_checkpoint_and_resume_continues(tmp_path):
    raw = tiny_config(tmp_path, steps=100_000, checkpoint_every=100_000, log_every=1)
    raw["fusion"]["enabled"] = False
    cfg = write_config(tmp_path, raw)
    proc = _start(cfg, "--quiet")
    log = tmp_path / "run" / "log.csv"
    _wait_for(lambda: log.is_file() and len(log.read_text().splitlines()) >= 3, proc)
    os.killpg(proc.pid, signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    ck = read_checkpoint(tmp_path / "run" / "last.pt")  # intact, and of the last step
    assert f"SIGTERM: stopped at step {ck['step']} of 100000" in err
    assert ck["step"] >= 2
    assert not [f for f in os.listdir(tmp_path / "run") if ".tmp." in f]
    r = _run(cfg, "--resume", "--set", f"steps={ck['step'] + 1}")
    assert r.returncode == 0, r.stderr
    assert read_checkpoint(tmp_path / "run" / "last.pt")["step"] == ck["step"] + 1
