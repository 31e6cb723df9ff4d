r"""Calibrated videos -> synchronised per-frame 3D poses and an overlay video.

Steps (:func:`run_video`):

1. Read the calibration (any format :func:`~imupose.formats.calibration.read_calibration` reads),
   match videos to cameras and check sizes and frame counts (:mod:`imupose.video.io`).
2. Decode every video and run a 2D backend per view (:mod:`imupose.detect`): per frame,
   heatmaps in a person crop and the crop affine.
3. Estimate the integer time offsets between the videos from the decoded 2D joints
   (:mod:`imupose.video.sync`), or take them from the caller, and keep the instants that
   every video has; relabel the detector's left/right swaps (:mod:`imupose.video.flips`).
4. Build a bundle (format: docs/design.md, "The bundle"; IMU limb directions from
   ``--imu``), fuse its heatmaps with the IMU directions first when ``fuse`` (ORN,
   :mod:`imupose.fusion`), and
   estimate 3D per instant with :func:`imupose.pipelines.estimate.estimate` (``triangulate``,
   ``psm``, ``orpsm``). Implausible results are flagged (:mod:`imupose.video.plausibility`).
5. Write ``poses.npz`` / ``poses.json`` (poses, skeleton, offsets, frames, 2D detections,
   reprojection errors, limb lengths), ``summary.txt`` and ``overlay.mp4``
   (:mod:`imupose.video.overlay`); ``bundle.npz`` on request (re-estimate it with
   ``imupose estimate``); with ``fuse``, ``fusion_frame.png`` (Fig. 4 on a real frame,
   :mod:`imupose.video.fusion_frame`).
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from imupose.detect.base import Backend, make_backend
from imupose.dropped import describe_drops
from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle, save_bundle
from imupose.formats.calibration.readers import read_calibration
from imupose.formats.estimate_file import Estimate, save_estimate
from imupose.formats.rendered import rendered_videos
from imupose.geometry.camera import Camera
from imupose.geometry.rig import Rig
from imupose.io_safety import ensure_output_dir, write_text
from imupose.pipelines.estimate import estimate
from imupose.video.flips import GROUPS, apply_swaps, find_swaps
from imupose.video.imu_file import read_imu_file
from imupose.video.io import VideoInfo, check_videos, match_videos, probe_video, read_frames
from imupose.video.overlay import write_overlay
from imupose.video.plausibility import plausibility_flags
from imupose.video.stats import (
    format_table,
    limb_lengths,
    limb_summary,
    reprojection_errors,
    reprojection_summary,
)
from imupose.video.sync import SYNC_METHODS, SyncResult, aligned_frames, estimate_offsets


@dataclass
class VideoConfig:
    """Settings of :func:`run_video`.

    Attributes:
        backend, backend_options: the 2D backend (:func:`imupose.detect.make_backend`).
        method, method_options: the 3D method (:func:`imupose.pipelines.estimate.estimate`).
        sync: ``"epipolar"``, ``"speed"`` or ``"none"`` (all offsets 0).
        offsets: known offsets per video (``offsets[reference] == 0``); skip estimation.
        max_offset: largest offset searched (and allowed between frame counts).
        reference: the video whose frame numbers index the instants.
        min_confidence: detections below this heatmap peak do not count for the offset
            estimation and the reprojection statistics.
        size_tolerance_px: see :mod:`imupose.video.io`.
        fix_swaps: relabel left/right swaps of the detector (:mod:`imupose.video.flips`).
        overlay, overlay_height, overlay_columns: the overlay video.
        save_bundle: also write ``bundle.npz``.
        fuse, fuse_options: ORN fusion of the heatmaps with the IMU directions (needs an
            IMU file) before the 3D method; options of the ``"orn"`` fuser.
        max_median_px: a view's median reprojection error above this is flagged.
        progress: tqdm bars.
        reliability: weight the IMU terms of ``orpsm`` by sensor reliability
            (:func:`imupose.pipelines.estimate.estimate`; ``imupose video --no-reliability``).
    """

    backend: str = "mediapipe"
    backend_options: dict = field(default_factory=dict)
    method: str = "triangulate"
    method_options: dict = field(default_factory=dict)
    sync: str = "epipolar"
    offsets: tuple[int, ...] | None = None
    max_offset: int = 10
    reference: int = 0
    min_confidence: float = 0.5
    size_tolerance_px: int = 16
    fix_swaps: bool = True
    overlay: bool = True
    overlay_height: int = 720
    overlay_columns: int | None = None
    save_bundle: bool = False
    fuse: bool = False
    fuse_options: dict = field(default_factory=dict)
    max_median_px: float = 25.0
    progress: bool = True
    reliability: bool = True

    def __post_init__(self) -> None:
        if self.sync not in (*SYNC_METHODS, "none"):
            raise ImuposeError(f"sync must be one of {(*SYNC_METHODS, 'none')}, got {self.sync!r}")
        if self.max_offset < 0:
            raise ImuposeError(f"max_offset must be >= 0, got {self.max_offset}")


@dataclass
class ViewDetections:
    """One video's per-frame backend output: heatmaps ``(T, J, h, w)``, affines
    ``(T, 2, 3)``, boxes ``(T, 4)``; decoded joints ``(T, J, 2)`` px, confidence ``(T, J)``."""

    heatmaps: np.ndarray
    heatmap_from_image: np.ndarray
    boxes: np.ndarray
    joints_2d: np.ndarray
    confidence: np.ndarray


@dataclass
class VideoResult:
    """Everything :func:`run_video` computed (``N`` synchronised instants, ``V`` views)."""

    rig: Rig  # the camera of each video, in video order
    videos: list[str]
    infos: list[VideoInfo]
    sync: SyncResult | None
    offsets: np.ndarray  # (V,)
    frames: np.ndarray  # (N, V) frame number of each view per instant
    bundle: Bundle
    poses_3d: np.ndarray  # (N, J, 3) mm
    joints_2d: np.ndarray  # (N, V, J, 2) px, decoded detections
    confidence_2d: np.ndarray  # (N, V, J)
    reprojection_px: np.ndarray  # (N, V, J), NaN where the detection is unsure
    method: str
    config: VideoConfig
    swaps: np.ndarray | None = None  # (N, V, G) left/right relabelling (video.flips)
    drop_reason: np.ndarray | None = None  # (N, J) int8, why a joint is NaN (imupose.dropped)
    views_behind: int = 0  # view detections excluded for cheirality
    fused_heatmaps: np.ndarray | None = None  # (N, V, J, h, w) with config.fuse
    notes: list[str] = field(default_factory=list)  # warnings and plausibility flags

    @property
    def skeleton(self):
        return self.bundle.skeleton

    @property
    def cameras(self) -> list[Camera]:
        return self.rig.cameras()

    def reprojection_table(self) -> list[dict]:
        return reprojection_summary(self.reprojection_px, list(self.rig.names))

    def limb_table(self) -> list[dict]:
        return limb_summary(self.poses_3d, self.skeleton)


def detect_video(path: str, backend: Backend, num_frames: int | None = None,
                 progress: bool = False) -> ViewDetections:
    """Run ``backend`` on every frame of ``path`` (after :meth:`Backend.reset`)."""
    from imupose.heatmaps import decode_to_image

    backend.reset()
    hms, affines, boxes = [], [], []
    frames = read_frames(path, 0, num_frames)
    for frame in tqdm(frames, total=num_frames, desc=f"2D {Path(path).name}", unit="frame",
                      disable=not progress):
        d = backend.detect(frame)
        hms.append(d.heatmaps)
        affines.append(d.heatmap_from_image)
        boxes.append(d.box)
    if not hms:
        raise ImuposeError(f"{path}: no frame could be decoded")
    hm = np.stack(hms)  # (T, J, h, w)
    A = np.stack(affines)  # (T, 2, 3)
    x, c = decode_to_image(hm[:, None], A[:, None])  # (T, 1, J, 2), (T, 1, J)
    return ViewDetections(hm, A, np.stack(boxes), x[:, 0], c[:, 0])


def _rig(calibration) -> Rig:
    if isinstance(calibration, (str, os.PathLike)):
        return read_calibration(calibration)
    if isinstance(calibration, Rig):
        return calibration
    return Rig.from_cameras(calibration)


def run_video(
    calibration: str | os.PathLike | Rig | list[Camera],
    videos: list[str | os.PathLike],
    config: VideoConfig | None = None,
    imu_file: str | os.PathLike | None = None,
    backend_factory: Callable[[], Backend] | None = None,
    out_dir: str | os.PathLike | None = None,
) -> VideoResult:
    """The whole video pipeline (module doc); writes outputs when ``out_dir`` is given.

    Args:
        calibration: a calibration file, a :class:`Rig` or a list of cameras.
        videos: one video per view (matched to cameras by name or order).
        backend_factory: makes one 2D backend per view (default: ``config.backend``).
    """
    config = config or VideoConfig()
    calibrated = _rig(calibration)
    videos = [os.fspath(v) for v in videos]
    rig = calibrated.subset(match_videos(calibrated.cameras(), videos))
    if backend_factory is None:
        def backend_factory():
            return make_backend(config.backend, **config.backend_options)
    backend = backend_factory()  # first, so a missing optional extra fails at once
    warning = getattr(backend, "domain_warning", None)
    if warning and all(rendered_videos(videos)):
        warning = None  # imupose's own renders (their manifest): the network's own domain
    notes = [warning] if warning else []
    if notes:  # at once (stderr), and again in the summary
        warnings.warn(notes[0], stacklevel=2)
    try:
        infos = [probe_video(v) for v in videos]
        check_videos(rig.cameras(), infos, config.max_offset, config.size_tolerance_px)
        views = []
        for v, path in enumerate(videos):
            if v > 0:
                backend.close()
                backend = backend_factory()  # fresh tracking state per view
            views.append(detect_video(path, backend, infos[v].num_frames, config.progress))
    finally:
        backend.close()
    return estimate_from_detections(rig, videos, infos, views, backend.skeleton, config,
                                    imu_file, out_dir, notes)


def estimate_from_detections(
    rig: Rig,
    videos: list[str],
    infos: list[VideoInfo],
    views: list[ViewDetections],
    skeleton,
    config: VideoConfig,
    imu_file: str | os.PathLike | None = None,
    out_dir: str | os.PathLike | None = None,
    notes: list[str] | None = None,
) -> VideoResult:
    """Steps 3-5 of the module doc on the 2D detections of every view (one per video,
    view ``v`` of ``rig`` its camera) -- e.g. to try several methods on one detection pass."""
    V = len(videos)
    sync = None
    notes = list(notes or [])
    if config.fuse and imu_file is None:
        raise ImuposeError("--fuse needs IMU limb directions: pass --imu FILE")
    if config.offsets is not None:
        offsets = np.asarray(config.offsets, dtype=np.int64)
        if offsets.shape != (V,) or offsets[config.reference] != 0:
            raise ImuposeError(f"offsets: expected {V} integers with 0 for the reference "
                               f"video, got {offsets.tolist()}")
    elif config.sync == "none":
        offsets = np.zeros(V, dtype=np.int64)
    else:
        sync = estimate_offsets([d.joints_2d for d in views], [d.confidence for d in views],
                                rig.cameras(), config.max_offset, config.sync,
                                config.reference, config.min_confidence)
        offsets = sync.offsets
        notes += sync.warnings(list(rig.names))
    frames = aligned_frames(offsets - offsets[config.reference],
                            [len(d.heatmaps) for d in views])  # (N, V)
    heatmaps = np.stack([d.heatmaps[frames[:, v]] for v, d in enumerate(views)], 1)
    affines = np.stack([d.heatmap_from_image[frames[:, v]] for v, d in enumerate(views)], 1)
    swaps = None
    if config.fix_swaps:
        x = np.stack([d.joints_2d[frames[:, v]] for v, d in enumerate(views)], 1)
        c = np.stack([d.confidence[frames[:, v]] for v, d in enumerate(views)], 1)
        swaps = find_swaps(x, c, rig, skeleton, config.min_confidence)  # (N, V, G)
        heatmaps = apply_swaps(heatmaps, swaps, skeleton)
    optional = {}
    if imu_file is not None:
        optional["imu_limbs"], optional["limb_dirs"] = read_imu_file(
            imu_file, skeleton, frames[:, config.reference])
    bundle = Bundle.from_rig(skeleton, heatmaps, rig, affines,
                             frame_ids=frames[:, config.reference].astype(np.int64),
                             **optional)
    est = estimate(bundle, config.method, fuse=config.fuse, fuse_options=config.fuse_options,
                   progress=config.progress, reliability=config.reliability,
                   **config.method_options)
    poses = est.poses_3d
    reproj = reprojection_errors(poses, est.joints_2d, est.confidence_2d, rig,
                                 config.min_confidence)
    behind = est.views_behind
    result = VideoResult(rig, videos, infos, sync, offsets, frames, bundle, poses,
                         est.joints_2d, est.confidence_2d, reproj,
                         config.method + ("+fuse" if config.fuse else ""), config, swaps,
                         drop_reason=est.drop_reason,
                         views_behind=0 if behind is None else int(behind.sum()),
                         fused_heatmaps=est.fused_heatmaps)
    result.notes = notes + plausibility_flags(result.reprojection_table(), result.limb_table(),
                                              config.max_median_px)
    if out_dir is not None:
        write_outputs(result, out_dir)
    return result


def summary_text(result: VideoResult) -> str:
    """Offsets, reprojection errors per view and limb lengths as text tables."""
    names = list(result.rig.names)
    ref = result.config.reference
    lines = [f"method: {result.method}   instants: {len(result.frames)}   "
             f"skeleton: {result.skeleton.name}"]
    how = result.sync.method if result.sync is not None else (
        "given" if result.config.offsets is not None else "none")
    lines.append(f"time offsets against {names[ref]} ({how}; frame i of {names[ref]} = frame "
                 "i + offset of the view):")
    frac = result.sync.fractional_offsets if result.sync is not None else result.offsets
    ci = (result.sync.interval if result.sync is not None and result.sync.interval is not None
          else np.full((len(names), 2), np.nan))
    for i, (n, o, f) in enumerate(zip(names, result.offsets, frac)):
        line = f"  {n}: {int(o):+d}"
        if result.sync is not None and i != ref:
            line += f"   (sub-frame estimate {f:+.2f}"
            line += (f", 95 % interval {ci[i, 0]:+.2f}..{ci[i, 1]:+.2f})"
                     if np.isfinite(ci[i]).all() else ")")
        lines.append(line)
    if result.drop_reason is not None:
        drops = describe_drops(result.drop_reason, result.views_behind)
        lines.append("dropped: " + (drops or "nothing (every joint estimated)"))
    if result.swaps is not None:
        counts = result.swaps.sum(0)  # (V, G)
        lines.append("left/right swaps fixed (instants per view, " + "/".join(GROUPS) + "): "
                     + ", ".join(f"{n} {'/'.join(str(int(x)) for x in row)}"
                                 for n, row in zip(names, counts)))
    lines += ["", f"reprojection error (px, detections with confidence >= "
                  f"{result.config.min_confidence}):",
              format_table(result.reprojection_table(), ["view", "median_px", "p90_px", "count"]),
              "", "limb lengths over the sequence (mm):",
              format_table(result.limb_table(), ["limb", "median_mm", "std_mm", "p10_mm",
                                                 "p90_mm", "spread_mm"])]
    if result.notes:
        lines += ["", "WARNINGS (results the evidence may not support):"]
        lines += [f"  - {n}" for n in result.notes]
    return "\n".join(lines)


def _json_safe(x):
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


OUTPUT_NAMES = ("poses.npz", "poses.json", "summary.txt", "bundle.npz", "overlay.mp4",
                "fusion_frame.png")


def write_outputs(result: VideoResult, out_dir: str | os.PathLike) -> dict[str, str]:
    """Write ``poses.npz``, ``poses.json``, ``summary.txt``, ``overlay.mp4`` (and
    ``bundle.npz``) into ``out_dir``; returns name -> path."""
    out = ensure_output_dir(out_dir)
    sk = result.skeleton
    names = np.array(result.rig.names, dtype=str)
    paths = {}
    arrays = {  # the estimate file's extra keys (imupose.formats.estimate_file)
        "camera_names": names,
        "videos": np.array(result.videos, dtype=str), "offsets": result.offsets,
        "frames": result.frames, "reprojection_px": result.reprojection_px,
        "limb_lengths_mm": limb_lengths(result.poses_3d, sk),
    }
    if result.swaps is not None:
        arrays["swaps"] = result.swaps
        arrays["swap_groups"] = np.array(list(GROUPS), dtype=str)
    if result.sync is not None:
        arrays["sync_lags"], arrays["sync_scores"] = result.sync.lags, result.sync.scores
        arrays["sync_method"] = np.array(result.sync.method)
        arrays["sync_fractional_offsets"] = result.sync.fractional_offsets
        if result.sync.interval is not None:
            arrays["sync_interval"] = result.sync.interval
    paths["poses.npz"] = str(out / "poses.npz")
    save_estimate(paths["poses.npz"], Estimate(
        result.poses_3d, sk, result.method, joints_2d=result.joints_2d,
        confidence_2d=result.confidence_2d, drop_reason=result.drop_reason,
        frame_ids=result.bundle.frame_ids, fps=result.infos[0].fps, extras=arrays))
    doc = {
        "skeleton": sk.name, "joint_names": list(sk.joint_names), "units": "mm",
        "method": result.method, "cameras": names.tolist(), "videos": result.videos,
        "fps": result.infos[0].fps,
        "offsets": {n: int(o) for n, o in zip(names, result.offsets)},
        "offset_convention": "frame i of the reference video = frame i + offset of a view",
        "reprojection": [{k: _json_safe(v) for k, v in r.items()}
                         for r in result.reprojection_table()],
        "limb_lengths": [{k: _json_safe(v) for k, v in r.items()} for r in result.limb_table()],
        "warnings": list(result.notes),
        "frames": [
            {"frames": [int(f) for f in result.frames[n]],
             "joints_3d": [[round(float(c), 2) for c in p] if np.isfinite(p).all() else None
                           for p in result.poses_3d[n]]}
            for n in range(len(result.frames))
        ],
    }
    paths["poses.json"] = str(out / "poses.json")
    write_text(paths["poses.json"], json.dumps(doc, indent=1))
    paths["summary.txt"] = str(out / "summary.txt")
    write_text(paths["summary.txt"], summary_text(result) + "\n")
    if result.fused_heatmaps is not None:
        from imupose.video.fusion_frame import write_fusion_frame

        paths["fusion_frame.png"] = write_fusion_frame(result, out / "fusion_frame.png")
    if result.config.save_bundle:
        paths["bundle.npz"] = str(out / "bundle.npz")
        save_bundle(paths["bundle.npz"], result.bundle)
    if result.config.overlay:
        paths["overlay.mp4"] = str(out / "overlay.mp4")
        shown = np.where(result.confidence_2d[..., None] >= result.config.min_confidence,
                         result.joints_2d, np.nan)
        write_overlay(paths["overlay.mp4"], result.videos, result.frames, result.poses_3d,
                      result.cameras, sk, result.infos[0].fps, result.config.overlay_height,
                      shown, result.config.progress, result.config.overlay_columns)
    return paths


def config_dict(config: VideoConfig) -> dict:
    return asdict(config)
