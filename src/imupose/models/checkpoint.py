"""Checkpoints of SN/ORN: build a model from its config, save atomically, load with checks.

A checkpoint is a ``torch.save``'d dict (layout version 2)::

    format: "imupose-pose-net", version: 2
    model_config: the :class:`~imupose.models.config.ModelConfig` as a plain dict (backbone,
        head, skeleton, image/heatmap sizes, the fusion layer's FusionConfig or None)
    limb_lengths: (L,) prior IMU limb lengths, mm
    model: state dict (float32, or float16 in a shipped file: cast back on load)
    trained_on: {"source": data source, "domain": "synthetic" | "real" | "unknown"} --
        what the 2D network has seen (:func:`training_domain`)
    optional (training only, ignored when loading a model): train_config (the whole
        training configuration, for the record and resuming), optimizer, scheduler, step,
        epoch, batch_in_epoch, rng

Version 1 files (written before the model config had its own type) hold ``config``, the
whole training configuration, and ``skeleton``; they still load: :func:`model_config_of`
reads their model part (``model``, ``data.image_size``/``heatmap_size``, ``fusion``) and
ignores the rest.

Only tensors, numbers, strings, lists, tuples and dicts (``rng``: the numpy state as a
plain dict, see :func:`imupose.training.train.rng_state`): every file is read with
``torch.load(weights_only=True)``, so a checkpoint can never run code. The one extra
type allowed (:data:`LEGACY_GLOBALS`, scoped to :func:`read_checkpoint`) is numpy's array
reconstruction, for the RNG state of training checkpoints written before this layout;
any other pickled object is refused with one error naming it, without loading it.

Writes go through :func:`imupose.io_safety.atomic_output` (a temporary file, fsync, then
``os.replace``), so a process killed while saving never leaves a truncated checkpoint.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
from typing import Any

import numpy as np
import torch

from imupose.errors import ImuposeError, InputFileError
from imupose.fusion.config import FusionConfig
from imupose.io_safety import atomic_output
from imupose.models.config import ModelConfig
from imupose.models.orn import ORN, SN
from imupose.options import from_mapping
from imupose.skeleton import Skeleton, get_skeleton

FORMAT = "imupose-pose-net"
VERSION = 2
READABLE_VERSIONS = (1, 2)
# data source -> the image domain the network was trained on
SOURCE_DOMAINS = {"synthetic": "synthetic", "rendered": "synthetic", "totalcapture": "real",
                  "h36m": "real"}


def trained_on(source: str) -> dict:
    """The ``trained_on`` entry of a network trained on data ``source``."""
    return {"source": str(source), "domain": SOURCE_DOMAINS.get(source, "unknown")}


def training_domain(obj: dict) -> dict:
    """``{"source", "domain"}`` of a checkpoint dict: its ``trained_on`` entry, else
    derived from a version-1 ``config.data.source`` (``"unknown"`` when neither says)."""
    rec = obj.get("trained_on")
    if isinstance(rec, dict) and rec.get("domain") in ("synthetic", "real"):
        return {"source": str(rec.get("source", "unknown")), "domain": rec["domain"]}
    if "config" not in obj:  # layout 2 says it in trained_on, or does not know
        return {"source": "unknown", "domain": "unknown"}
    data = obj.get("config", {}).get("data", {}) if isinstance(obj.get("config"), dict) else {}
    source = data.get("source", "synthetic") if isinstance(data, dict) else "unknown"
    return {"source": str(source), "domain": SOURCE_DOMAINS.get(source, "unknown")}


def build_fusion(config: FusionConfig, skeleton: Skeleton, mode: str | None = None):
    """The :class:`imupose.fusion.OrientationFusion` of ``config`` (``mode`` overrides)."""
    from imupose.fusion.layer import OrientationFusion

    if mode is not None:
        config = dataclasses.replace(config, mode=mode)
    return OrientationFusion(config, skeleton)


def build_model(config: ModelConfig, skeleton: Skeleton | None = None) -> SN:
    """SN (``config.fusion`` None) or ORN, with fresh weights.

    ``skeleton``: the preset object when the caller has it (else ``config.skeleton``'s).
    """
    if not isinstance(config, ModelConfig):
        raise TypeError(f"build_model: expected a ModelConfig, got {type(config).__name__} "
                        "(a training config gives one: cfg.model_config())")
    skeleton = get_skeleton(config.skeleton) if skeleton is None else skeleton
    if skeleton.name != config.skeleton:
        raise ImuposeError(f"build_model: skeleton {skeleton.name!r} is not the config's "
                           f"{config.skeleton!r}")
    c = config
    if c.fused:
        return ORN(skeleton, build_fusion(c.fusion, skeleton), c.arch, c.width,
                   c.deconv_channels)
    return SN(skeleton, c.arch, c.width, c.deconv_channels)


def _numpy_reconstruct():
    try:
        from numpy._core.multiarray import _reconstruct  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core.multiarray import _reconstruct
    return _reconstruct


# The uint32 array inside old checkpoints' RNG state (np.random.get_state()): rebuilding
# an array from its dtype and raw bytes runs no code; only the uint32 dtype may be built.
# Both spellings of the module path (numpy 1.x wrote numpy.core, numpy 2 numpy._core).
LEGACY_GLOBALS = [np.ndarray, np.dtype, type(np.dtype(np.uint32)), _numpy_reconstruct(),
                  (_numpy_reconstruct(), "numpy.core.multiarray._reconstruct")]


def _atomic_save(obj: dict, path: str | os.PathLike) -> None:
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise ImuposeError(f"{path}: cannot write: cannot create the folder {folder} "
                           f"({e.strerror or e})") from None
    with atomic_output(path, "wb") as f:
        torch.save(obj, f)


def save_checkpoint(path, model: SN, config: ModelConfig, limb_lengths: np.ndarray,
                    half: bool = False, trained_on: dict | None = None,
                    **training_state) -> None:
    """Write ``model`` and its ``config`` atomically (layout version 2, module docstring).

    Args:
        limb_lengths: ``(L,)`` mm, the IMU limb-length prior the model travels with.
        half: store floating-point weights as float16 (a shipped file).
        trained_on: ``{"source", "domain"}`` (:func:`trained_on`); None: unknown.
        training_state: training-only entries (``train_config`` dict, optimizer and
            scheduler objects or their state dicts, counters, ``rng``).
    """
    if not isinstance(config, ModelConfig):
        raise TypeError(f"save_checkpoint: expected a ModelConfig, got "
                        f"{type(config).__name__} (a training config gives one: "
                        "cfg.model_config())")
    if model.skeleton.name != config.skeleton or isinstance(model, ORN) != config.fused:
        raise ImuposeError(f"save_checkpoint: the model ({type(model).__name__}, "
                           f"{model.skeleton.name}) is not the one its config describes "
                           f"({'ORN' if config.fused else 'SN'}, {config.skeleton})")
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    obj = {"format": FORMAT, "version": VERSION, "model_config": config.to_dict(),
           "limb_lengths": np.asarray(limb_lengths, dtype=np.float64).tolist(),
           "model": state,
           "trained_on": dict(trained_on) if trained_on else
           {"source": "unknown", "domain": "unknown"}}
    for key, value in training_state.items():
        obj[key] = value.state_dict() if hasattr(value, "state_dict") else value
    _atomic_save(obj, path)


def _unsafe_globals(path) -> list[str]:
    """Names of the Python objects (beyond tensors and containers) a file would unpickle,
    found without loading it; [] if that cannot be told."""
    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:
        return []
    allowed = {"numpy.ndarray", "numpy.dtype", "numpy.core.multiarray._reconstruct",
               "numpy._core.multiarray._reconstruct", "numpy.dtypes.UInt32DType"}
    return [n for n in names if n not in allowed]


def _weights_only_reason(message: str) -> str:
    """The one informative sentence of torch's weights_only refusal."""
    tail = message.split("WeightsUnpickler error:", 1)[-1].strip()
    return " ".join(tail.split("\n\n", 1)[0].split())[:160]


def read_checkpoint(path) -> dict:
    """Load and validate a checkpoint dict (InputFileError on any malformation).

    ``torch.load(weights_only=True)``: a file holding any other pickled object (a
    ``__reduce__`` payload) is refused before it is unpickled.
    """
    if not os.path.isfile(path):
        raise InputFileError(path, "file", "an existing checkpoint")
    try:
        with torch.serialization.safe_globals(LEGACY_GLOBALS):
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        bad = _unsafe_globals(path)
        detail = str(bad[:5]) if bad else _weights_only_reason(str(e))
        raise InputFileError(
            path, "contents", "an imupose checkpoint of tensors, numbers, strings, lists and "
            "dicts (read with torch.load(weights_only=True); a checkpoint never runs code)",
            f"pickled Python objects {detail}, not loaded") from None
    except Exception as e:
        raise InputFileError(path, "contents", "a torch checkpoint",
                             f"unreadable ({type(e).__name__}: {str(e)[:120]})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        got = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise InputFileError(path, "key 'format'", repr(FORMAT), repr(got))
    version = obj.get("version")
    if version not in READABLE_VERSIONS:
        raise InputFileError(path, "key 'version'", " or ".join(map(str, READABLE_VERSIONS)),
                             version)
    needed = ("model_config", "limb_lengths", "model") if version == 2 else (
        "config", "skeleton", "limb_lengths", "model")
    for key in needed:
        if key not in obj:
            raise InputFileError(path, f"key {key!r}", "present")
    if not isinstance(obj["model"], dict):
        raise InputFileError(path, "key 'model'", "a state dict", type(obj["model"]).__name__)
    return obj


@dataclasses.dataclass
class _V1Model:
    """The ``model`` section of a version-1 checkpoint's training config."""

    arch: str = "resnet50"
    width: int = 64
    deconv_channels: tuple[int, int, int] = (256, 256, 256)
    pretrained: str | None = None
    init_from: str | None = None


def _v1_model_config(obj: dict, path) -> ModelConfig:
    """The model part of a version-1 checkpoint (its whole training config in ``config``):
    the ``model`` section (strict), ``data.image_size``/``heatmap_size``, the top-level
    ``skeleton`` and ``fusion.enabled``/``options``; the training-only rest is ignored."""
    config = obj["config"]
    if not isinstance(config, dict):
        raise InputFileError(path, "key 'config'", "a mapping", type(config).__name__)

    def section(name: str) -> dict:
        raw = config.get(name, {})
        if not isinstance(raw, dict):
            raise InputFileError(path, f"key 'config.{name}'", "a mapping", type(raw).__name__)
        return raw

    m = from_mapping(_V1Model, section("model"), path, "config.model.")
    data, fusion = section("data"), section("fusion")
    options = fusion.get("options", {})
    fused = fusion.get("enabled", False)
    if not isinstance(fused, bool):
        raise InputFileError(path, "key 'config.fusion.enabled'", "true or false", fused)
    raw = {"arch": m.arch, "width": m.width, "deconv_channels": m.deconv_channels,
           "skeleton": obj["skeleton"],
           "image_size": data.get("image_size", [256, 256]),
           "heatmap_size": data.get("heatmap_size", [64, 64]),
           "fusion": options if fused else None}
    return ModelConfig.from_dict(raw, path, "config.")


def model_config_of(obj: dict, path=None) -> ModelConfig:
    """The :class:`ModelConfig` of a checkpoint dict from :func:`read_checkpoint` (either
    layout); an :class:`InputFileError` naming the key when it is malformed."""
    if obj.get("version") == 1:
        return _v1_model_config(obj, path)
    return ModelConfig.from_dict(obj["model_config"], path, "model_config.")


def load_model(path, device: str | torch.device = "cpu", fusion: bool | None = None):
    """Rebuild the network of a checkpoint and load its weights (eval mode).

    Args:
        path: a training checkpoint (``RUN_DIR/last.pt``) or a shipped model file.
        fusion: force ORN (True) or SN (False) around the same 2D weights; None: as trained.
    Returns:
        the model (SN or ORN, with ``.skeleton``), carrying ``.config`` (its
        :class:`ModelConfig`; with ``fusion`` forcing ORN onto an SN, the default
        FusionConfig), ``.limb_lengths`` ``(L,)`` mm (the training prior for fusion) and
        ``.trained_on`` (:func:`training_domain`).
    Raises:
        InputFileError: unreadable file, wrong format, invalid config, or weights that do
            not fit the network the config describes (missing/unexpected keys, shapes).
    """
    obj = read_checkpoint(path)
    config = model_config_of(obj, path)
    try:
        skeleton = get_skeleton(config.skeleton)
    except ImuposeError as e:
        raise InputFileError(path, "key 'skeleton'", "a skeleton preset", str(e)) from None
    if fusion is not None and bool(fusion) != config.fused:
        config = config.with_fusion(FusionConfig() if fusion else None)
    model = build_model(config, skeleton)
    own = model.state_dict()
    state = obj["model"]
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise InputFileError(
            path, "key 'model'", f"weights of {config.arch} width {config.width}",
            f"missing {missing[:4]}, unexpected {unexpected[:4]}",
        )
    for k, v in state.items():
        if not isinstance(v, torch.Tensor) or tuple(v.shape) != tuple(own[k].shape):
            got = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
            raise InputFileError(path, f"model weight {k!r}", f"shape {tuple(own[k].shape)}",
                                 got)
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})
    model.config = config
    model.limb_lengths = _limb_lengths(obj["limb_lengths"], skeleton, path)
    model.trained_on = training_domain(obj)
    return model.to(device).eval()


def _limb_lengths(raw: Any, skeleton: Skeleton, path) -> np.ndarray:
    """``(L,)`` float64 mm: the prior, one finite length per IMU limb of ``skeleton``."""
    try:
        lengths = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        lengths = None
    L = len(skeleton.imu_limbs)
    if lengths is None or lengths.shape != (L,):
        raise InputFileError(path, "key 'limb_lengths'", f"{L} numbers (mm), one per IMU "
                             f"limb of {skeleton.name}", raw if lengths is None else
                             f"shape {lengths.shape}")
    return lengths
