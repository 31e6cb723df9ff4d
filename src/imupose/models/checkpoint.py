"""Checkpoints of SN/ORN: build a model from a config, save atomically, load with checks.

A checkpoint is a ``torch.save``'d dict::

    format: "imupose-pose-net", version: 1
    config: the TrainConfig as a plain dict (model, data, fusion sections rebuild the net)
    skeleton: preset name;  limb_lengths: (L,) prior IMU limb lengths, mm
    model: state dict (float32, or float16 in a shipped file: cast back on load)
    trained_on: {"source": data.source, "domain": "synthetic" | "real"} -- what the 2D
        network has seen (older files lack it: :func:`training_domain` reads the config)
    optional (training only): optimizer, scheduler, step, epoch, batch_in_epoch, rng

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

import os
import pickle
from dataclasses import asdict

import numpy as np
import torch

from imupose.errors import ImuposeError, InputFileError
from imupose.io_safety import atomic_output
from imupose.models.orn import ORN, SN
from imupose.skeleton import Skeleton, get_skeleton
from imupose.training.config import TrainConfig, from_dict, to_dict

FORMAT = "imupose-pose-net"
VERSION = 1
# data.source -> the image domain the network was trained on
SOURCE_DOMAINS = {"synthetic": "synthetic", "rendered": "synthetic", "totalcapture": "real",
                  "h36m": "real"}


def training_domain(obj: dict) -> dict:
    """``{"source", "domain"}`` of a checkpoint dict: its ``trained_on`` entry, else
    derived from ``config.data.source`` (``"unknown"`` when neither says)."""
    rec = obj.get("trained_on")
    if isinstance(rec, dict) and rec.get("domain") in ("synthetic", "real"):
        return {"source": str(rec.get("source", "unknown")), "domain": rec["domain"]}
    data = obj.get("config", {}).get("data", {}) if isinstance(obj.get("config"), dict) else {}
    source = data.get("source", "synthetic") if isinstance(data, dict) else "unknown"
    return {"source": str(source), "domain": SOURCE_DOMAINS.get(source, "unknown")}


def build_fusion(cfg: TrainConfig, skeleton: Skeleton, mode: str | None = None):
    """The :class:`imupose.fusion.OrientationFusion` of ``cfg.fusion`` (``mode`` overrides)."""
    from imupose.fusion.config import FusionConfig
    from imupose.fusion.layer import OrientationFusion

    options = dict(cfg.fusion.options)
    if mode is not None:
        options["mode"] = mode
    try:
        fcfg = FusionConfig(**options)
    except TypeError as e:
        raise ImuposeError(f"fusion.options: {e} (fields: "
                           f"{sorted(asdict(FusionConfig()))})") from None
    return OrientationFusion(fcfg, skeleton)


def build_model(cfg: TrainConfig, skeleton: Skeleton) -> SN:
    """SN (``fusion.enabled: false``) or ORN from the config's model and fusion sections."""
    m = cfg.model
    if cfg.fusion.enabled:
        return ORN(skeleton, build_fusion(cfg, skeleton), m.arch, m.width, m.deconv_channels)
    return SN(skeleton, m.arch, m.width, m.deconv_channels)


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


def save_checkpoint(path, model: SN, cfg: TrainConfig, skeleton: Skeleton,
                    limb_lengths: np.ndarray, half: bool = False, **training_state) -> None:
    """Write ``model`` (+ optional optimizer/scheduler objects and counters) atomically."""
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    obj = {"format": FORMAT, "version": VERSION, "config": to_dict(cfg),
           "skeleton": skeleton.name, "limb_lengths": np.asarray(limb_lengths).tolist(),
           "model": state,
           "trained_on": {"source": cfg.data.source,
                          "domain": SOURCE_DOMAINS.get(cfg.data.source, "unknown")}}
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
    if obj.get("version") != VERSION:
        raise InputFileError(path, "key 'version'", str(VERSION), obj.get("version"))
    for key in ("config", "skeleton", "limb_lengths", "model"):
        if key not in obj:
            raise InputFileError(path, f"key {key!r}", "present")
    if not isinstance(obj["model"], dict):
        raise InputFileError(path, "key 'model'", "a state dict", type(obj["model"]).__name__)
    return obj


def load_model(path, device: str | torch.device = "cpu", fusion: bool | None = None):
    """Rebuild the network of a checkpoint and load its weights (eval mode).

    Args:
        path: a training checkpoint (``RUN_DIR/last.pt``) or a shipped model file.
        fusion: force ORN (True) or SN (False) around the same 2D weights; None: as trained.
    Returns:
        the model (SN or ORN, with ``.skeleton``), carrying ``.config`` (TrainConfig) and
        ``.limb_lengths`` ``(L,)`` mm (the training prior for fusion) and ``.trained_on``
        (:func:`training_domain`).
    Raises:
        InputFileError: unreadable file, wrong format, invalid config, or weights that do
            not fit the network the config describes (missing/unexpected keys, shapes).
    """
    obj = read_checkpoint(path)
    cfg = from_dict(TrainConfig, obj["config"], path, "config.")
    try:
        skeleton = get_skeleton(obj["skeleton"])
    except ImuposeError as e:
        raise InputFileError(path, "key 'skeleton'", "a skeleton preset", str(e)) from None
    if fusion is not None:
        cfg.fusion.enabled = bool(fusion)
    model = build_model(cfg, skeleton)
    own = model.state_dict()
    state = obj["model"]
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise InputFileError(
            path, "key 'model'", f"weights of {cfg.model.arch} width {cfg.model.width}",
            f"missing {missing[:4]}, unexpected {unexpected[:4]}",
        )
    for k, v in state.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise InputFileError(path, f"model weight {k!r}", f"shape {tuple(own[k].shape)}",
                                 tuple(v.shape))
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})
    model.config = cfg
    model.limb_lengths = np.asarray(obj["limb_lengths"], dtype=np.float64)
    model.trained_on = training_domain(obj)
    return model.to(device).eval()
