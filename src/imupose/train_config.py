"""The training configuration: a tree of dataclasses read from YAML with strict keys.

Every section is a dataclass; :func:`load_config` accepts exactly their fields, so a
misspelt key (``lr_stpes``) is an :class:`InputFileError` naming the key and the file
instead of a silently ignored setting. Values are type-checked against the field
annotations (ints where ints are expected, lists of the right length, choices).

Sizes are ``[width, height]`` (DESIGN.md: never assume H == W). Steps count optimiser
updates; the learning-rate milestones are in steps too (the paper's step decay: Adam,
lr 1e-3, x0.1 at two milestones).
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

import yaml

from imupose.errors import InputFileError


@dataclass
class ModelConfig:
    arch: Literal["resnet18", "resnet34", "resnet50"] = "resnet50"
    width: int = 64  # ResNet base channels (torchvision: 64)
    deconv_channels: tuple[int, int, int] = (256, 256, 256)
    pretrained: str | None = None  # local torchvision checkpoint, e.g. resnet50-19c8e357.pth
    # Start from the weights of an imupose checkpoint (e.g. an SN run's snapshot, to
    # fine-tune ORN end to end); optimizer and step start afresh.
    init_from: str | None = None


@dataclass
class AugmentConfig:
    scale: float = 0.25  # crop zoom factor drawn from 1 +- scale
    rotation_deg: float = 30.0  # in-plane rotation drawn from +- rotation_deg
    rotation_prob: float = 0.6
    # A flip mirrors the crop AND its affine (the affine gets det < 0); labels are NOT
    # swapped, so the fusion geometry stays exact. Off by default: real people are not
    # colour-coded left/right, so a mirrored image with unswapped labels is ambiguous.
    flip_prob: float = 0.0
    color_jitter: float = 0.2  # brightness/contrast/saturation factor 1 +- color_jitter


@dataclass
class SyntheticConfig:
    """Frames of the synthetic world (BVH clips x rig), rendered on the fly."""

    clips: list[str] | None = None  # None: the fixed split of imupose.data.splits
    val_clips: list[str] | None = None
    # Folder of the BVH clips; None: $IMUPOSE_MOCAP_DIR, else the repository's shipped copy
    # data/mocap/cmu (imupose.data.mocap.resolve_mocap_dir, the one rule).
    mocap_dir: str | None = None
    rig: str = "h36m:S1,S5,S6,S7,S8"  # "h36m:SUBJECT[,SUBJECT...]" (one per clip) or "ring:V"
    val_rig: str = "h36m:S9,S11"
    step: int = 4  # take every step-th mocap frame
    val_step: int = 20
    max_frames: int | None = None  # per split, after the step
    max_val_frames: int | None = 200
    imu_noise: bool = True  # imupose.imu.simulate.REALISTIC_NOISE, else perfect IMUs
    # Render every frame once into .npy memmaps (re-augmented each epoch) instead of
    # rendering on the fly: rendering is slower than a training step on CPU.
    prerender: bool = True
    cache_dir: str | None = None  # None: RUN_DIR/cache


@dataclass
class DataConfig:
    source: Literal["synthetic", "rendered", "totalcapture", "h36m"] = "synthetic"
    # "rendered": directories written by `imupose synth --images`; totalcapture / h36m:
    # dataset roots read through the dataset adapters.
    train_dir: str | None = None
    val_dir: str | None = None
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)
    skeleton: str = "totalcapture16"
    image_size: tuple[int, int] = (256, 256)  # [width, height], multiples of 32
    heatmap_size: tuple[int, int] = (64, 64)  # [width, height] = image_size / 4
    sigma: float = 2.0  # Gaussian target std, heatmap pixels
    views: list[int] | None = None  # camera indices to use; None: all
    augment: AugmentConfig = field(default_factory=AugmentConfig)


@dataclass
class FusionSection:
    enabled: bool = False  # False: SN; True: ORN trained end-to-end
    # Keyword arguments of imupose.fusion.config.FusionConfig (lam, depth_min_mm,
    # depth_max_mm, num_depths, mode "cross"|"same", ...), checked against its fields.
    options: dict[str, Any] = field(default_factory=dict)
    # The fused loss ignores pixels whose target is below this (the background).
    background_threshold: float = 0.01
    fused_loss_weight: float = 1.0
    # Validation rows with the fusion layer applied (same-view, cross-view); costly on CPU.
    validate: bool = True


@dataclass
class OptimConfig:
    lr: float = 1e-3
    weight_decay: float = 0.0
    milestones: list[int] = field(default_factory=lambda: [90_000, 120_000])
    gamma: float = 0.1
    grad_clip: float | None = None


@dataclass
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    fusion: FusionSection = field(default_factory=FusionSection)
    optim: OptimConfig = field(default_factory=OptimConfig)
    batch_size: int = 8  # multi-view samples per step, per process
    steps: int = 140_000
    workers: int = 2  # DataLoader worker processes, per process
    val_every: int = 1000  # steps
    val_batches: int | None = None  # None: the whole validation set
    log_every: int = 20
    checkpoint_every: int = 500
    keep_every: int | None = None  # also keep RUN_DIR/step_NNNNNN.pt every this many steps
    run_dir: str = "runs/default"
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    threads: int | None = None  # torch intra-op threads per process; None: torch's default


def load_config(path: str | os.PathLike, overrides: list[str] | None = None) -> TrainConfig:
    """Read a YAML config; ``overrides`` are ``"a.b=value"`` strings (YAML values)."""
    try:
        with open(path, encoding="utf-8") as f:
            raw = yaml.safe_load(f)
    except FileNotFoundError:
        raise InputFileError(path, "file", "an existing YAML config") from None
    except yaml.YAMLError as e:
        raise InputFileError(path, "contents", "valid YAML", str(e).splitlines()[0]) from None
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise InputFileError(path, "top level", "a mapping of sections", type(raw).__name__)
    for item in overrides or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise InputFileError(path, f"override {item!r}", "KEY=VALUE")
        node = raw
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise InputFileError(path, f"override {key!r}", f"{p!r} to be a section")
        node[leaf] = yaml.safe_load(value)
    cfg = from_dict(TrainConfig, raw, path)
    validate(cfg, path)
    return cfg


def from_dict(cls: type, raw: dict, path: str | os.PathLike | None, where: str = "") -> Any:
    """Build dataclass ``cls`` from ``raw``, rejecting unknown keys and wrong types."""
    if not isinstance(raw, dict):
        raise InputFileError(path, where or "top level", "a mapping", type(raw).__name__)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in raw:
        if key not in names:
            raise InputFileError(
                path, f"key {where + str(key)!r}", f"one of {sorted(names)} (unknown key)"
            )
    kwargs = {k: _coerce(hints[k], v, path, where + k) for k, v in raw.items()}
    return cls(**kwargs)


def _coerce(tp: Any, value: Any, path, where: str) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, path, where + ".")
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, value, path, where)
            except InputFileError as e:
                errors.append(e.expected)
        raise InputFileError(path, f"key {where!r}", " or ".join(errors), repr(value))
    if origin is Literal:
        if value not in args:
            raise InputFileError(path, f"key {where!r}", f"one of {list(args)}", repr(value))
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise InputFileError(path, f"key {where!r}", f"a list ({_name(tp)})", repr(value))
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise InputFileError(path, f"key {where!r}", f"{len(args)} values", list(value))
            return tuple(_coerce(a, v, path, f"{where}[{i}]")
                         for i, (a, v) in enumerate(zip(args, value)))
        item = args[0] if args else Any
        out = [_coerce(item, v, path, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise InputFileError(path, f"key {where!r}", "a mapping", repr(value))
        return dict(value)
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise InputFileError(path, f"key {where!r}", "true or false", repr(value))
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputFileError(path, f"key {where!r}", "an integer", repr(value))
        return value
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads "5e-4" (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputFileError(path, f"key {where!r}", "a number", repr(value))
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise InputFileError(path, f"key {where!r}", "a string", repr(value))
        return value
    raise TypeError(f"unsupported config type {tp!r} at {where}")  # a bug in this module


def _name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def validate(cfg: TrainConfig, path: str | os.PathLike | None = None) -> None:
    """Cross-field checks (sizes consistent with the stride-4 network, positive counts)."""
    d = cfg.data
    for name, size in (("data.image_size", d.image_size), ("data.heatmap_size", d.heatmap_size)):
        if min(size) < 1:
            raise InputFileError(path, f"key {name!r}", "positive [width, height]", list(size))
    if d.image_size[0] % 32 or d.image_size[1] % 32:
        raise InputFileError(path, "key 'data.image_size'", "multiples of 32", list(d.image_size))
    if (d.heatmap_size[0] * 4, d.heatmap_size[1] * 4) != tuple(d.image_size):
        raise InputFileError(path, "key 'data.heatmap_size'", "image_size / 4 (stride-4 heatmaps)",
                             list(d.heatmap_size))
    positive = {"batch_size": cfg.batch_size, "steps": cfg.steps, "val_every": cfg.val_every,
                "log_every": cfg.log_every, "checkpoint_every": cfg.checkpoint_every,
                "model.width": cfg.model.width}
    for name, v in positive.items():
        if v < 1:
            raise InputFileError(path, f"key {name!r}", "a positive integer", v)
    if cfg.workers < 0:
        raise InputFileError(path, "key 'workers'", "a non-negative integer", cfg.workers)
    if d.sigma <= 0:
        raise InputFileError(path, "key 'data.sigma'", "a positive number", d.sigma)
    if list(cfg.optim.milestones) != sorted(cfg.optim.milestones):
        raise InputFileError(path, "key 'optim.milestones'", "increasing steps",
                             list(cfg.optim.milestones))
    try:
        from imupose.fusion.config import FusionConfig
    except ImportError:  # the fusion layer is optional for SN-only installs
        FusionConfig = None
    if FusionConfig is not None:
        known = {f.name for f in dataclasses.fields(FusionConfig)}
        for key in cfg.fusion.options:
            if key not in known:
                raise InputFileError(path, f"key 'fusion.options.{key}'",
                                     f"one of {sorted(known)} (unknown key)")
        try:
            FusionConfig(**cfg.fusion.options)
        except (ValueError, TypeError) as e:
            raise InputFileError(path, "key 'fusion.options'", "valid FusionConfig values",
                                 str(e)) from None
    if d.source in ("rendered", "totalcapture", "h36m") and not d.train_dir:
        raise InputFileError(path, "key 'data.train_dir'", f"a directory for source {d.source!r}")


def to_dict(cfg: TrainConfig) -> dict:
    """Plain-YAML-able dict (tuples as lists), the inverse of :func:`from_dict`."""
    def conv(x):
        if isinstance(x, (list, tuple)):
            return [conv(v) for v in x]
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        return x

    return conv(dataclasses.asdict(cfg))
