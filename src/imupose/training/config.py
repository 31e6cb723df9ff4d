"""The training configuration: a tree of dataclasses read from YAML with strict keys.

Every section is a dataclass; :func:`load_config` accepts exactly their fields, so a
misspelt key (``lr_stpes``) is an :class:`InputFileError` naming the key and the file
instead of a silently ignored setting. Values are type-checked against the field
annotations (ints where ints are expected, lists of the right length, choices).

Sizes are ``[width, height]`` (docs/design.md, "Conventions": never assume H == W). Steps count
optimiser updates; the learning-rate milestones are in steps too (the paper's step decay: Adam,
lr 1e-3, x0.1 at two milestones).
"""

from __future__ import annotations

import dataclasses
import os
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

import yaml

from imupose.errors import InputFileError
from imupose.fusion.config import FusionConfig
from imupose.models.config import ModelConfig
from imupose.options import check_device, coerce, from_mapping, parse_value, yaml_load


@dataclass
class ModelSection:
    """The network to train (the rest of its :class:`~imupose.models.config.ModelConfig`
    comes from the data and fusion sections: :meth:`TrainConfig.model_config`)."""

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

    clips: list[str] | None = None  # None: the fixed split of imupose.synthetic.splits
    val_clips: list[str] | None = None
    # Folder of the BVH clips; None: $IMUPOSE_MOCAP_DIR, else the repository's shipped copy
    # data/mocap/cmu (imupose.synthetic.mocap.resolve_mocap_dir, the one rule).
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
    # depth_max_mm, num_depths, mode "cross"|"same", ...), checked against its fields;
    # what is not given takes FusionConfig's default (the one place the defaults live).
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
    model: ModelSection = field(default_factory=ModelSection)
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

    def fusion_config(self, mode: str | None = None) -> FusionConfig:
        """The fusion layer of ``fusion.options`` (``mode`` overrides; FusionConfig's
        defaults for what the options leave out)."""
        options = dict(self.fusion.options)
        if mode is not None:
            options["mode"] = mode
        return FusionConfig(**options)

    def model_config(self) -> ModelConfig:
        """What the trained network's checkpoint carries: the model section, the data's
        skeleton and sizes, and the fusion layer when ``fusion.enabled``."""
        m, d = self.model, self.data
        return ModelConfig(arch=m.arch, width=int(m.width),
                           deconv_channels=tuple(int(c) for c in m.deconv_channels),
                           skeleton=d.skeleton, image_size=tuple(d.image_size),
                           heatmap_size=tuple(d.heatmap_size),
                           fusion=self.fusion_config() if self.fusion.enabled else None)


MAX_CONFIG_BYTES = 1 << 20  # a training config is a page of YAML; 1 MiB bounds the parse
MAX_IMAGE_SIDE = 4096  # crops larger than this are a typo (the paper uses 256 x 256)
# Counts and probabilities validated at load, so a run cannot crash (or silently do
# nothing) hours in: name -> (lower, upper, lower inclusive); None = unbounded.
_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "optim.lr": (0.0, None, False), "optim.weight_decay": (0.0, None, True),
    "optim.gamma": (0.0, None, False), "optim.grad_clip": (0.0, None, False),
    "data.sigma": (0.0, None, False),
    "data.augment.scale": (0.0, 1.0, True), "data.augment.rotation_deg": (0.0, 180.0, True),
    "data.augment.rotation_prob": (0.0, 1.0, True), "data.augment.flip_prob": (0.0, 1.0, True),
    "data.augment.color_jitter": (0.0, 1.0, True),
    "fusion.background_threshold": (0.0, 1.0, True),
    "fusion.fused_loss_weight": (0.0, None, True),
    "batch_size": (1, None, True), "steps": (1, None, True), "workers": (0, None, True),
    "val_every": (1, None, True), "val_batches": (1, None, True), "log_every": (1, None, True),
    "checkpoint_every": (1, None, True), "keep_every": (1, None, True),
    "threads": (1, None, True), "seed": (0, 2**63 - 1, True),
    "model.width": (1, None, True), "data.synthetic.step": (1, None, True),
    "data.synthetic.val_step": (1, None, True), "data.synthetic.max_frames": (1, None, True),
    "data.synthetic.max_val_frames": (1, None, True),
}
# The fields that shape the network's weights: a resumed run or an ``init_from``
# checkpoint must agree on them, or its weights cannot be loaded (training-config key ->
# ModelConfig field).
ARCHITECTURE_FIELDS = {"model.arch": "arch", "model.width": "width",
                       "model.deconv_channels": "deconv_channels", "data.skeleton": "skeleton"}


def load_config(path: str | os.PathLike, overrides: list[str] | None = None) -> TrainConfig:
    """Read and validate a YAML config (:func:`validate`).

    ``overrides`` are ``"a.b=value"`` strings, values parsed like the file's
    (:func:`imupose.options.parse_value`: YAML with YAML 1.2 numbers, ``1e-3`` a float).
    """
    try:
        size = os.path.getsize(path)
        if size > MAX_CONFIG_BYTES:
            raise InputFileError(path, "file", f"a YAML config of at most {MAX_CONFIG_BYTES} "
                                 "bytes (imupose.training.config.MAX_CONFIG_BYTES)",
                                 f"{size} bytes")
        with open(path, encoding="utf-8") as f:
            raw = yaml_load(f.read())
    except InputFileError:
        raise
    except FileNotFoundError:
        raise InputFileError(path, "file", "an existing YAML config") from None
    except IsADirectoryError:
        raise InputFileError(path, "file", "a YAML config file", "a directory") from None
    except UnicodeDecodeError as e:
        raise InputFileError(path, "file", "UTF-8 text", f"undecodable byte at {e.start}") from None
    except OSError as e:
        raise InputFileError(path, "file", "a readable YAML config", e.strerror) from None
    except yaml.YAMLError as e:
        raise InputFileError(path, "contents", "valid YAML", str(e).splitlines()[0]) from None
    except RecursionError:
        raise InputFileError(path, "contents", "YAML nested a few levels deep",
                             "nesting too deep to parse") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise InputFileError(path, "contents", "valid YAML values", str(e)[:80]) from None
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise InputFileError(path, "top level", "a mapping of sections", type(raw).__name__)
    for item in overrides or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputFileError(path, f"override {item!r}", "KEY=VALUE")
        node = raw
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise InputFileError(path, f"override {key!r}", f"{p!r} to be a section")
        node[leaf] = parse_value(value, f"--set {key}")
    cfg = from_dict(TrainConfig, raw, path)
    validate(cfg, path)
    return cfg


def from_dict(cls: type, raw: dict, path: str | os.PathLike | None, where: str = "") -> Any:
    """Build dataclass ``cls`` from ``raw``, rejecting unknown keys and wrong types
    (:func:`imupose.options.from_mapping`: the parser the command-line options use)."""
    return from_mapping(cls, raw, path, where)


def _get(cfg: TrainConfig, name: str) -> Any:
    node = cfg
    for part in name.split("."):
        node = getattr(node, part)
    return node


def _check_range(cfg: TrainConfig, name: str, path) -> None:
    value = _get(cfg, name)
    if value is None:
        return
    lo, hi, inclusive = _RANGES[name]
    ok = (lo is None or (value >= lo if inclusive else value > lo)) and (hi is None or value <= hi)
    if not ok:
        left = "[" if inclusive else "("
        want = (f"an integer >= {lo}" if isinstance(lo, int) and hi is None else
                f"a value in {left}{lo}, {'inf' if hi is None else hi}]")
        raise InputFileError(path, f"key {name!r}", want, repr(value))


def rig_num_views(spec: str, path=None, key: str = "data.synthetic.rig") -> int:
    """Cameras of a synthetic rig spec, the fewest over its rigs (``"h36m:S1,S5"``: 4;
    ``"ring:V"``: V), parsed by :func:`imupose.synthetic.rigs.make_rigs`."""
    from imupose.synthetic.rigs import RigSpecError, make_rigs

    try:
        return min(len(cams) for cams in make_rigs(spec))
    except RigSpecError as e:
        raise InputFileError(path, f"key {key!r}", e.expected, e.got) from None


def validate(cfg: TrainConfig, path: str | os.PathLike | None = None) -> None:
    """Cross-field checks at load time, so a run never starts on a config it cannot finish:
    ranges (:data:`_RANGES`), sizes consistent with the stride-4 network, views inside
    the rig, a known skeleton that the data source provides, a device this machine has,
    valid fusion options. (Files and folders are checked where they are read.)"""
    d = cfg.data
    for name in _RANGES:
        _check_range(cfg, name, path)
    for name, size in (("data.image_size", d.image_size), ("data.heatmap_size", d.heatmap_size)):
        if min(size) < 1 or max(size) > MAX_IMAGE_SIDE:
            raise InputFileError(path, f"key {name!r}", "[width, height] in 1 ... "
                                 f"{MAX_IMAGE_SIDE} (imupose.training.config.MAX_IMAGE_SIDE)",
                                 list(size))
    if d.image_size[0] % 32 or d.image_size[1] % 32:
        raise InputFileError(path, "key 'data.image_size'", "multiples of 32", list(d.image_size))
    if (d.heatmap_size[0] * 4, d.heatmap_size[1] * 4) != tuple(d.image_size):
        raise InputFileError(path, "key 'data.heatmap_size'", "image_size / 4 (stride-4 heatmaps)",
                             list(d.heatmap_size))
    if min(cfg.model.deconv_channels) < 1:
        raise InputFileError(path, "key 'model.deconv_channels'", "3 positive channel counts",
                             list(cfg.model.deconv_channels))
    milestones = list(cfg.optim.milestones)
    if any(m < 1 for m in milestones) or milestones != sorted(set(milestones)):
        raise InputFileError(path, "key 'optim.milestones'", "strictly increasing steps >= 1",
                             milestones)
    _validate_skeleton_and_views(cfg, path)
    try:
        check_device(cfg.device, "key 'device'", allow_auto=True)
    except InputFileError as e:
        raise InputFileError(path, e.field, e.expected, e.got) from None
    _validate_fusion_options(cfg, path)
    if d.source in ("rendered", "totalcapture", "h36m") and not d.train_dir:
        raise InputFileError(path, "key 'data.train_dir'", f"a directory for source {d.source!r}")


def _validate_skeleton_and_views(cfg: TrainConfig, path) -> None:
    from imupose.skeleton import SKELETONS

    d = cfg.data
    if d.skeleton not in SKELETONS:
        raise InputFileError(path, "key 'data.skeleton'", f"one of {sorted(SKELETONS)}",
                             repr(d.skeleton))
    num_views = None
    if d.source == "synthetic":
        from imupose.formats.bvh import CC_BASE_MAP, CMU_ASF_MAP

        # The synthetic world's joints come from the BVH joint maps, not from this key.
        provided = sorted({m.skeleton for m in (CC_BASE_MAP, CMU_ASF_MAP)})
        if d.skeleton not in provided:
            raise InputFileError(path, "key 'data.skeleton'",
                                 f"{' or '.join(map(repr, provided))} (the joints the "
                                 "synthetic source renders)", repr(d.skeleton))
        sc = d.synthetic
        num_views = min(rig_num_views(sc.rig, path, "data.synthetic.rig"),
                        rig_num_views(sc.val_rig, path, "data.synthetic.val_rig"))
    if d.views is not None:
        views = list(d.views)
        top = "" if num_views is None else f" < {num_views} (the rig's cameras)"
        if (not views or len(set(views)) != len(views) or min(views) < 0
                or (num_views is not None and max(views) >= num_views)):
            raise InputFileError(path, "key 'data.views'",
                                 f"distinct camera indices >= 0{top}", views)


def _validate_fusion_options(cfg: TrainConfig, path) -> None:
    """``fusion.options`` typed and range-checked as :class:`FusionConfig` fields."""
    where = "fusion.options."
    hints = typing.get_type_hints(FusionConfig)
    options = {}
    for key, value in cfg.fusion.options.items():
        if key not in hints:
            raise InputFileError(path, f"key {where + str(key)!r}", f"one of {sorted(hints)}",
                                 "an unknown key")
        options[key] = coerce(hints[key], value, path, where + key)
    try:
        FusionConfig(**options)
    except (ValueError, TypeError) as e:
        raise InputFileError(path, "key 'fusion.options'", "valid FusionConfig values",
                             str(e)) from None
    cfg.fusion.options = options


def check_compatible(trained: ModelConfig | TrainConfig | dict, cfg: TrainConfig, checkpoint,
                     purpose: str = "resume") -> None:
    """Raise unless the checkpoint's network ``trained`` (its ModelConfig, or a training
    config or its dict) is the one ``cfg`` builds (:data:`ARCHITECTURE_FIELDS`);
    ``purpose`` says what for (``"resume"``, ``"init_from"``).

    Raises:
        InputFileError: ``CHECKPOINT: config 'model.width': expected 8 (...), got 16``.
    """
    if isinstance(trained, dict):
        trained = from_dict(TrainConfig, trained, checkpoint, "config.")
    if isinstance(trained, TrainConfig):
        trained = trained.model_config()
    want = cfg.model_config()
    for name, attr in ARCHITECTURE_FIELDS.items():
        old, new = getattr(trained, attr), getattr(want, attr)
        if isinstance(old, (list, tuple)):
            old, new = list(old), list(new)
        if old != new:
            hint = ("resume with the same value or start a new run_dir" if purpose == "resume"
                    else "start from a checkpoint of the same network")
            raise InputFileError(checkpoint, f"config {name!r}",
                                 f"{old!r} as this checkpoint was trained ({hint})",
                                 f"{new!r} in the config")


def to_dict(cfg: TrainConfig) -> dict:
    """Plain-YAML-able dict (tuples as lists), the inverse of :func:`from_dict`."""
    def conv(x):
        if isinstance(x, (list, tuple)):
            return [conv(v) for v in x]
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        return x

    return conv(dataclasses.asdict(cfg))
