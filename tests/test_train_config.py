"""Strict YAML training config: unknown keys and wrong types are errors naming key and file."""

from __future__ import annotations

from pathlib import Path

import pytest

from imupose.errors import InputFileError
from imupose.training.config import TrainConfig, from_dict, load_config, to_dict

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(text)
    return p


def test_unknown_key_names_key_and_file(tmp_path):
    p = _write(tmp_path, "optim:\n  lr: 0.001\n  lr_stpes: [10]\n")
    with pytest.raises(InputFileError, match=r"cfg\.yaml.*optim\.lr_stpes.*unknown key"):
        load_config(p)
    p = _write(tmp_path, "modle: {arch: resnet18}\n")
    with pytest.raises(InputFileError, match="modle"):
        load_config(p)


def test_unknown_fusion_option_rejected(tmp_path):
    p = _write(tmp_path, "fusion: {enabled: true, options: {num_dephts: 10}}\n")
    with pytest.raises(InputFileError, match="fusion.options.num_dephts"):
        load_config(p)
    p = _write(tmp_path, "fusion: {enabled: true, options: {mode: sideways}}\n")
    with pytest.raises(InputFileError, match="fusion.options"):
        load_config(p)


@pytest.mark.parametrize("text, key", [
    ("model: {arch: resnet101}\n", "model.arch"),
    ("batch_size: 2.5\n", "batch_size"),
    ("data: {image_size: [128]}\n", "data.image_size"),
    ("data: {image_size: [100, 128], heatmap_size: [25, 32]}\n", "data.image_size"),
    ("data: {image_size: [128, 96], heatmap_size: [32, 32]}\n", "data.heatmap_size"),
    ("fusion: {enabled: yes_please}\n", "fusion.enabled"),
    ("optim: {milestones: [20, 10]}\n", "optim.milestones"),
    ("steps: 0\n", "steps"),
])
def test_bad_values_rejected(tmp_path, text, key):
    with pytest.raises(InputFileError, match=key.replace(".", r"\.")):
        load_config(_write(tmp_path, text))


def test_overrides_and_round_trip(tmp_path):
    p = _write(tmp_path, "model: {arch: resnet18, width: 16}\n")
    cfg = load_config(p, ["optim.lr=5e-4", "data.image_size=[96, 128]",
                          "data.heatmap_size=[24, 32]"])
    assert cfg.model.width == 16 and cfg.optim.lr == 5e-4
    assert cfg.data.image_size == (96, 128)
    assert from_dict(TrainConfig, to_dict(cfg), None) == cfg
    with pytest.raises(InputFileError, match="optim.lrr"):
        load_config(p, ["optim.lrr=1"])


@pytest.mark.parametrize("name", ["sn_small.yaml", "orn_small.yaml",
                                  "totalcapture_orn_resnet50.yaml"])
def test_shipped_configs_load(name):
    cfg = load_config(CONFIGS / name)
    assert cfg.fusion.enabled == ("orn" in name)


# ----------------------------------------------------------------- validated at load (#17)


@pytest.mark.parametrize("text, message", [
    ("optim: {lr: .nan}\n", r"key 'optim\.lr': expected a finite number, got nan"),
    ("optim: {lr: -1e-3}\n", r"key 'optim\.lr': expected a value in \(0\.0, inf\], got -0\.001"),
    ("threads: -3\n", r"key 'threads': expected an integer >= 1, got -3"),
    ("data: {views: [99]}\n", r"key 'data\.views': expected distinct camera indices >= 0 "
                              r"< 4 \(the rig's cameras\), got \[99\]"),
    ("data: {views: [0, 0]}\n", r"key 'data\.views'"),
    ("data: {views: []}\n", r"key 'data\.views'"),
    ("data: {views: [5], synthetic: {rig: 'ring:6', val_rig: 'ring:6'}}\n", None),
    ("data: {synthetic: {rig: 'ring:1'}}\n", r"key 'data\.synthetic\.rig': expected 'ring:V' "
                                             r"with V >= 2"),
    ("data: {synthetic: {val_rig: 'h36m:S99'}}\n", r"key 'data\.synthetic\.val_rig': expected "
                                                   r"Human3\.6M subjects"),
    ("model: {width: -8}\n", r"key 'model\.width': expected an integer >= 1, got -8"),
    ("model: {deconv_channels: [16, 0, 16]}\n", r"key 'model\.deconv_channels'"),
    ("data: {image_size: [-64, 64], heatmap_size: [-16, 16]}\n", r"key 'data\.image_size'"),
    ("data: {image_size: [65536, 256], heatmap_size: [16384, 64]}\n",
     r"key 'data\.image_size'.*MAX_IMAGE_SIDE"),
    ("data: {skeleton: nope}\n", r"key 'data\.skeleton': expected one of \['h36m17', "
                                 r"'totalcapture16'\], got 'nope'"),
    ("data: {skeleton: h36m17}\n", r"key 'data\.skeleton': expected 'totalcapture16' \(the "
                                   r"joints the synthetic source renders\)"),
    ("data: {augment: {flip_prob: 1.5}}\n", r"key 'data\.augment\.flip_prob'"),
    ("seed: -1\n", r"key 'seed'"),
    ("optim: {milestones: [0, 10]}\n", r"key 'optim\.milestones'"),
    ("optim: {grad_clip: 0}\n", r"key 'optim\.grad_clip'"),
    ("fusion: {options: {num_depths: 2.5}}\n", r"key 'fusion\.options\.num_depths': expected "
                                               r"an integer, got 2\.5"),
    ("fusion: {options: {lam: 1e1}}\n", r"key 'fusion\.options'.*lam"),
    ("device: cuda:99\n", r"key 'device': expected a device of this machine"),
    ("device: gpu\n", r"key 'device'"),
])
def test_values_validated_at_load(tmp_path, text, message):
    p = _write(tmp_path, text)
    if message is None:
        load_config(p)
        return
    with pytest.raises(InputFileError, match=r"cfg\.yaml: " + message):
        load_config(p)


def test_yaml12_numbers_in_file_and_overrides(tmp_path):
    p = _write(tmp_path, "optim: {lr: 5e-4, weight_decay: 1e-5}\nsteps: 1e3\n")
    cfg = load_config(p, ["batch_size=1e1", "optim.gamma=5e-1"])
    assert (cfg.optim.lr, cfg.optim.weight_decay, cfg.steps) == (5e-4, 1e-5, 1000)
    assert (cfg.batch_size, cfg.optim.gamma) == (10, 0.5)
    with pytest.raises(InputFileError, match=r"key 'model\.width': expected an integer, got 2\.5"):
        load_config(p, ["model.width=2.5"])
    with pytest.raises(InputFileError, match=r"key 'bogus': expected one of \['batch_size'"):
        load_config(p, ["bogus=1"])


def test_hostile_yaml_files_are_one_error(tmp_path):
    with pytest.raises(InputFileError, match="nesting too deep"):
        load_config(_write(tmp_path, "steps: " + "[" * 5000 + "]" * 5000 + "\n"))
    with pytest.raises(InputFileError, match="contents: expected valid YAML values"):
        load_config(_write(tmp_path, "steps: " + "9" * 5000 + "\n"))
    with pytest.raises(InputFileError, match="contents: expected valid YAML"):
        load_config(_write(tmp_path, "steps: !!python/object/apply:os.getcwd []\n"))
    big = _write(tmp_path, "# " + "x" * (2 << 20) + "\n")
    with pytest.raises(InputFileError, match="MAX_CONFIG_BYTES"):
        load_config(big)
    with pytest.raises(InputFileError, match="a directory"):
        load_config(tmp_path)


def test_check_compatible_names_the_field():
    from imupose.training.config import check_compatible

    trained = TrainConfig()
    same = TrainConfig()
    same.optim.lr = 5e-4  # not an architecture field
    check_compatible(to_dict(trained), same, "last.pt")
    wider = TrainConfig()
    wider.model.width = 32
    with pytest.raises(InputFileError, match=r"last\.pt: config 'model\.width': expected 64 as "
                       r"this checkpoint was trained \(resume with the same value.*got 32"):
        check_compatible(to_dict(trained), wider, "last.pt")
    other = TrainConfig()
    other.model.deconv_channels = (128, 128, 128)
    with pytest.raises(InputFileError, match="deconv_channels"):
        check_compatible(trained, other, "init.pt", purpose="init_from")


def test_resume_with_a_different_width_is_one_clear_error(tmp_path, capsys):
    from imupose.cli import main

    base = ("model: {arch: resnet18, width: 8, deconv_channels: [16, 16, 16]}\n"
            "data: {image_size: [64, 64], heatmap_size: [16, 16], sigma: 1.0, synthetic: "
            "{clips: ['002_03'], val_clips: ['002_03'], step: 200, val_step: 400, "
            "max_frames: 2, max_val_frames: 1, prerender: false}}\n"
            "fusion: {enabled: false, validate: false}\n"
            f"batch_size: 1\nsteps: 1\nworkers: 0\nval_every: 100\nthreads: 1\n"
            f"run_dir: {tmp_path / 'run'}\n")
    p = _write(tmp_path, base)
    assert main(["train", str(p), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["train", str(p), "--quiet", "--resume", "--set", "model.width=16",
                 "--set", "steps=2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "last.pt: config 'model.width': expected 8" in err[0], err
