r"""A dataset by name: its reader, its protocol split, a 2D heatmap source, bundles out.

What ``imupose export-bundle`` does, as plain functions (the command only parses the
arguments and prints). Three datasets are read (:data:`DATASETS`):

* ``"totalcapture"``: a TotalCapture-Toolbox pickle (:func:`.totalcapture.read_toolbox_frames`);
* ``"totalcapture-raw"``: the raw release root (:func:`.totalcapture.load_sequence`), whose
  videos are the images;
* ``"h36m"``: an H36M-Toolbox pickle (:func:`.h36m.read_h36m_frames`), with virtual IMUs
  from the ground truth.

Splits and default cameras are the paper's protocols (:mod:`.protocols`); cameras are
1-based as in the datasets' file names. Heatmaps come from a 2D network checkpoint
(:class:`.export.ModelHeatmaps`) or from the oracle detector (:class:`.export.OracleHeatmaps`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from imupose.errors import ImuposeError

from .multiview_frames import MultiViewFrame
from .protocols import H36M, H36M_ACTION_NAMES, TOTALCAPTURE

DATASETS = ("totalcapture", "totalcapture-raw", "h36m")


def _check_dataset(dataset: str) -> None:
    if dataset not in DATASETS:
        raise ImuposeError(f"unknown dataset {dataset!r}; expected one of {', '.join(DATASETS)}")


def protocol_cameras(dataset: str) -> tuple[int, ...]:
    """The 1-based cameras the paper's protocol uses for ``dataset``."""
    _check_dataset(dataset)
    return H36M.cameras if dataset == "h36m" else TOTALCAPTURE.cameras


def read_split_frames(
    dataset: str,
    source: str | Path,
    split: str = "test",
    *,
    images: str | Path | None = None,
    cameras: tuple[int, ...] | None = None,
    subjects: tuple[int, ...] | None = None,
    step: int = 1,
    with_images: bool = True,
    on_mismatch: str = "error",
    limb_axes: str = "bvh",
    camera_data: str | Path | None = None,
    imu_noise_deg: float = 0.0,
    seed: int = 0,
    progress: bool = False,
) -> list[MultiViewFrame]:
    """The protocol split of a dataset as multi-view frames.

    Args:
        dataset: one of :data:`DATASETS`. source: the toolbox pickle or the raw release root.
        split: ``"train"`` or ``"test"`` of the paper's protocol.
        images: the toolbox images (folder or zip); raw Total Capture: a folder of frames
            extracted as the toolbox names them (``None``: the videos).
        cameras: 1-based cameras in view order (``None``: the protocol's).
        subjects: keep only these subjects of the split (``None``: all).
        step: keep every ``step``-th frame.
        with_images: toolbox datasets: read the images (a model needs them, the oracle not).
        on_mismatch, limb_axes: raw Total Capture, see :func:`.totalcapture.load_sequence`.
        camera_data: Human3.6M ``camera_data.pkl`` (optional).
        imu_noise_deg: Human3.6M: RMS white noise of the virtual IMUs (degrees).
        seed: Human3.6M: seed of that noise.
    """
    _check_dataset(dataset)
    cams = cameras or protocol_cameras(dataset)

    def wanted(subject: int) -> bool:
        return subjects is None or subject in subjects

    if dataset == "totalcapture":
        from .totalcapture import read_toolbox_frames
        from .totalcapture.names import ACTION_NAMES

        keep = set(TOTALCAPTURE.sequences(split))
        frames = read_toolbox_frames(source, images if with_images else None,
                                     tuple(c - 1 for c in cams), progress=progress)
        frames = [f for f in frames if (f.subject, ACTION_NAMES[f.action], f.subaction) in keep
                  and wanted(f.subject)]
        return frames[::step]
    if dataset == "totalcapture-raw":
        from .totalcapture import load_rig, load_sequence

        rig = load_rig(source, cams)
        frames = []
        for s, a, i in TOTALCAPTURE.sequences(split):
            if not wanted(s):
                continue
            seq = load_sequence(source, s, a, i, cams, on_mismatch=on_mismatch,
                                limb_axes=limb_axes)
            frames += seq.frames(rig, cams, step=step, images_dir=images)
        return frames
    from imupose.imu.simulate import ImuNoiseConfig

    from .h36m import read_h36m_frames

    noise = ImuNoiseConfig(white_noise_deg=imu_noise_deg) if imu_noise_deg else None
    return read_h36m_frames(source, images if with_images else None, tuple(c - 1 for c in cams),
                            subjects=tuple(s for s in H36M.subjects(split) if wanted(s)),
                            step=step, camera_data=camera_data, imu_noise=noise, seed=seed,
                            progress=progress)


def heatmap_source(
    model: str | Path | None = None,
    *,
    device: str = "cpu",
    crop_size: tuple[int, int] = (256, 256),
    heatmap_size: tuple[int, int] = (64, 64),
    sigma: float = 2.0,
    noise_px: float = 0.0,
    seed: int = 0,
):
    """The 2D stage: a network checkpoint's :class:`.export.ModelHeatmaps` (its own crop size;
    the other arguments are ignored), or without ``model`` the oracle
    :class:`.export.OracleHeatmaps` (Gaussians of ``sigma`` heatmap px at the ground-truth
    joints, jittered by ``noise_px``). Both have ``crop_size`` ``(W, H)`` and ``needs_images``."""
    from .export import ModelHeatmaps, OracleHeatmaps

    if model is not None:
        return ModelHeatmaps.from_checkpoint(model, device=device)
    return OracleHeatmaps(tuple(crop_size), tuple(heatmap_size), sigma, noise_px, seed)


def bundle_namer(dataset: str) -> Callable[[tuple[int, int, int]], tuple[str, str, str]]:
    """``(subject, action, subaction)`` -> ``(file stem, subject name, action name)``:
    ``("s1_walking2", "S1", "walking2")`` for Total Capture, ``("s9_Eating-1", "S9",
    "Eating-1")`` for Human3.6M."""
    from .totalcapture.names import ACTION_NAMES

    _check_dataset(dataset)

    def name(key: tuple[int, int, int]) -> tuple[str, str, str]:
        s, a, i = key
        if dataset == "h36m":
            act = f"{H36M_ACTION_NAMES.get(a, f'act{a}')}-{i}"
        else:
            act = f"{ACTION_NAMES[a]}{i}"
        return f"s{s}_{act}", f"S{s}", act

    return name


@dataclass(frozen=True)
class ExportedSplit:
    """What :func:`export_split` wrote: the ``index.json`` entries and the view count."""

    index: list[dict]
    num_views: int

    @property
    def num_frames(self) -> int:
        return sum(e["frames"] for e in self.index)


def export_split(
    dataset: str,
    source: str | Path,
    out_dir: str | Path,
    heatmaps,
    split: str = "test",
    *,
    train_source: str | Path | None = None,
    compress: bool = False,
    progress: bool = False,
    **read_options,
) -> ExportedSplit:
    """One bundle per sequence of the split, and an ``index.json``, written to ``out_dir``.

    Args:
        heatmaps: a source from :func:`heatmap_source` (its ``crop_size`` crops the views).
        train_source: the dataset's training split (same form as ``source``): its median
            limb lengths become the bundles' ``limb_lengths_mm`` prior.
        read_options: keywords of :func:`read_split_frames` (``images``, ``cameras``, ...).
    Raises:
        ImuposeError: no frames in the split, or the model's joints are not the dataset's.
    """
    from .export import export_bundles, limb_lengths_from_frames

    frames = read_split_frames(dataset, source, split, with_images=heatmaps.needs_images,
                               progress=progress, **read_options)
    if not frames:
        raise ImuposeError(f"{source}: no frames of the {split} split")
    skeleton = frames[0].skeleton
    model_skeleton = getattr(heatmaps, "skeleton", None)
    if model_skeleton is not None and model_skeleton.name != skeleton.name:
        raise ImuposeError(f"the 2D model predicts {model_skeleton.name!r} joints, the dataset "
                           f"has {skeleton.name!r}")
    lengths = None
    if train_source:
        train_options = {k: v for k, v in read_options.items() if k != "step"}
        train_options["images"] = None
        train = read_split_frames(dataset, train_source, "train", with_images=False,
                                  progress=progress, **train_options)
        if not train:
            raise ImuposeError(f"{train_source}: no frames of the train split")
        lengths = limb_lengths_from_frames(train, skeleton)
    index = export_bundles(frames, out_dir, heatmaps, heatmaps.crop_size, bundle_namer(dataset),
                           limb_lengths_mm=lengths, compress=compress, progress=progress)
    return ExportedSplit(index, frames[0].num_views)


@dataclass(frozen=True)
class SequenceCheck:
    """One raw Total Capture sequence as :func:`check_release` found it.

    Attributes:
        name: ``"s1/walking2"``. counts: frames per stream (Vicon, Xsens, each camera).
        agreement_deg: ``(8,)`` median angle between IMU and Vicon limb directions.
        aligned: every stream has the same frame count. error: why it could not be read.
    """

    name: str
    counts: dict[str, int] | None = None
    agreement_deg: np.ndarray | None = None
    aligned: bool = False
    error: str | None = None

    @property
    def ok(self) -> bool:
        from .totalcapture.sequence import AGREEMENT_WARN_DEG

        return (self.error is None and self.aligned
                and (self.agreement_deg is None
                     or not np.any(self.agreement_deg > AGREEMENT_WARN_DEG)))


def check_release(
    root: str | Path,
    split: str = "test",
    *,
    cameras: tuple[int, ...] | None = None,
    subjects: tuple[int, ...] | None = None,
    limb_axes: str = "bvh",
) -> Iterator[SequenceCheck]:
    """Each sequence of a raw Total Capture split, read one at a time (a sequence's videos
    and streams are freed before the next): frame counts and IMU-vs-Vicon agreement."""
    from .totalcapture import load_sequence

    cams = cameras or TOTALCAPTURE.cameras
    for s, a, i in TOTALCAPTURE.sequences(split):
        if subjects is not None and s not in subjects:
            continue
        name = f"s{s}/{a}{i}"
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the report says what a warning would
                seq = load_sequence(root, s, a, i, cams, on_mismatch="truncate",
                                    limb_axes=limb_axes)
        except ImuposeError as e:
            yield SequenceCheck(name, error=str(e))
            continue
        yield SequenceCheck(name, dict(seq.alignment.counts), seq.imu_agreement_deg,
                            seq.alignment.aligned)
        del seq
