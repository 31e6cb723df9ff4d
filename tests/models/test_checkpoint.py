"""Checkpoints carry a ModelConfig (layout 2); version-1 files (a whole training config)
still load, reading their model part only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imupose.errors import InputFileError
from imupose.fusion.config import FusionConfig
from imupose.models.checkpoint import (
    FORMAT,
    build_model,
    load_model,
    model_config_of,
    read_checkpoint,
    save_checkpoint,
    trained_on,
)
from imupose.models.config import ModelConfig
from imupose.models.orn import ORN, SN
from imupose.skeleton import TOTALCAPTURE16
from imupose.training.config import TrainConfig, to_dict

TINY = ModelConfig("resnet18", 8, (16, 8, 8), "totalcapture16", (64, 96), (16, 24),
                   FusionConfig(num_depths=8, lam=0.25))


def _weights_equal(a: torch.nn.Module, b: torch.nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]), k


def test_model_config_round_trips_through_a_checkpoint(tmp_path):
    torch.manual_seed(0)
    model = build_model(TINY)
    assert isinstance(model, ORN) and model.fusion.config == TINY.fusion
    save_checkpoint(tmp_path / "m.pt", model, TINY, np.full(8, 300.0),
                    trained_on=trained_on("h36m"))
    obj = torch.load(tmp_path / "m.pt", weights_only=True)
    # The model part only: no training config, no data paths.
    assert set(obj) == {"format", "version", "model_config", "limb_lengths", "model",
                        "trained_on"}
    assert ModelConfig.from_dict(obj["model_config"]) == TINY
    back = load_model(tmp_path / "m.pt")
    assert back.config == TINY and back.trained_on == {"source": "h36m", "domain": "real"}
    _weights_equal(model, back)
    sn = load_model(tmp_path / "m.pt", fusion=False)
    assert type(sn) is SN and sn.config == TINY.with_fusion(None)
    assert load_model(tmp_path / "m.pt", fusion=True).config == TINY  # as trained


def test_training_config_produces_the_model_config():
    cfg = TrainConfig()
    cfg.model.arch, cfg.model.width, cfg.model.deconv_channels = "resnet18", 8, [16, 8, 8]
    cfg.data.image_size, cfg.data.heatmap_size = [64, 96], [16, 24]
    cfg.fusion.enabled, cfg.fusion.options = True, {"num_depths": 8, "lam": 0.25}
    assert cfg.model_config() == TINY
    cfg.fusion.options = {}  # FusionConfig's defaults, the one place they live
    assert cfg.model_config().fusion == FusionConfig()
    cfg.fusion.enabled = False
    assert cfg.model_config().fusion is None
    assert cfg.fusion_config("same") == FusionConfig(mode="same")


def _version1(cfg: TrainConfig, model: torch.nn.Module, **extra) -> dict:
    """A checkpoint exactly as the version-1 writer laid it out (the whole training
    config, the skeleton beside it)."""
    return {"format": FORMAT, "version": 1, "config": to_dict(cfg),
            "skeleton": model.skeleton.name, "limb_lengths": [300.0] * 8,
            "model": {k: v.detach().half() for k, v in model.state_dict().items()},
            **extra}


@pytest.mark.parametrize("fused", [True, False])
def test_version_1_checkpoints_load_their_model_part(tmp_path, fused):
    cfg = TrainConfig()
    cfg.model.arch, cfg.model.width, cfg.model.deconv_channels = "resnet18", 8, (16, 8, 8)
    cfg.model.init_from = "runs/sn/step_000100.pt"  # training-only, ignored
    cfg.data.image_size, cfg.data.heatmap_size = (64, 96), (16, 24)
    cfg.data.synthetic.mocap_dir = "/somewhere/else"
    cfg.fusion.enabled, cfg.fusion.options = fused, {"num_depths": 8, "lam": 0.25}
    torch.manual_seed(1)
    model = build_model(cfg.model_config(), TOTALCAPTURE16)
    torch.save(_version1(cfg, model), tmp_path / "v1.pt")
    back = load_model(tmp_path / "v1.pt")
    assert back.config == cfg.model_config() == (TINY if fused else TINY.with_fusion(None))
    assert back.trained_on == {"source": "synthetic", "domain": "synthetic"}
    for k, v in model.state_dict().items():  # float16 on disk, float32 back
        assert torch.equal(back.state_dict()[k], v.half().to(v.dtype)), k
    # A misspelt key of the model section is still one clear error; other sections'
    # training-only keys are not read.
    bad = _version1(cfg, model)
    bad["config"]["model"]["widht"] = 8
    torch.save(bad, tmp_path / "bad.pt")
    with pytest.raises(InputFileError, match=r"bad\.pt.*config\.model\.widht"):
        load_model(tmp_path / "bad.pt")
    bad = _version1(cfg, model)
    bad["config"]["fusion"]["options"] = {"lam": 3.0}
    torch.save(bad, tmp_path / "badfusion.pt")
    if fused:
        with pytest.raises(InputFileError, match=r"badfusion\.pt.*lam"):
            load_model(tmp_path / "badfusion.pt")


def test_the_shipped_model_loads_weights_only():
    from imupose.pipelines.demo import shipped_model_path

    path = shipped_model_path()
    obj = torch.load(path, map_location="cpu", weights_only=True)
    config = model_config_of(read_checkpoint(path), path)
    assert config == ModelConfig("resnet18", 16, (128, 64, 32), "totalcapture16", (128, 128),
                                 (32, 32), FusionConfig(num_depths=16))
    model = load_model(path)
    assert isinstance(model, ORN) and model.limb_lengths.shape == (8,)
    for k, v in obj["model"].items():  # float16 weights, exactly
        assert torch.equal(model.state_dict()[k].to(v.dtype), v), k


def test_save_refuses_a_training_config_and_a_mismatched_model(tmp_path):
    model = build_model(TINY)
    with pytest.raises(TypeError, match="model_config"):
        save_checkpoint(tmp_path / "x.pt", model, TrainConfig(), [300.0] * 8)
    with pytest.raises(Exception, match="not the one its config describes"):
        save_checkpoint(tmp_path / "x.pt", model, TINY.with_fusion(None), [300.0] * 8)
    save_checkpoint(tmp_path / "u.pt", model, TINY, [300.0] * 8)  # trained_on unknown
    assert load_model(tmp_path / "u.pt").trained_on == {"source": "unknown",
                                                        "domain": "unknown"}
    save_checkpoint(tmp_path / "x.pt", model, TINY, [300.0] * 3)
    with pytest.raises(InputFileError, match=r"limb_lengths.*8 numbers"):
        load_model(tmp_path / "x.pt")
