r"""Calibrated videos -> synchronised per-frame 3D poses and an overlay video.

Steps (:func:`run_video`):

1. Read the calibration (any format :func:`~imupose.formats.calibration.read_calibration` reads),
   match videos to cameras and check sizes and frame counts (:mod:`imupose.video.io`).
2. Decode every video and run a 2D backend per view (:mod:`imupose.detect`): per frame,
   heatmaps in a person crop and the crop affine.
3. Estimate the integer time offsets between the videos from the decoded 2D joints
   (:mod:`imupose.video.sync`), or take them from the caller, and keep the instants that
   every video has; relabel the detector's left/right swaps (:mod:`imupose.video.flips`).
4. Build bundles (format: docs/design.md, "The bundle"; IMU limb directions from
   ``--imu``), fuse their heatmaps with the IMU directions first when ``fuse`` (ORN,
   :mod:`imupose.fusion`), and
   estimate 3D per instant with :func:`imupose.pipelines.estimate.estimate` (``triangulate``,
   ``psm``, ``orpsm``). Implausible results are flagged (:mod:`imupose.video.plausibility`).
5. Write ``poses.npz`` / ``poses.json`` (poses, skeleton, offsets, frames, 2D detections,
   reprojection errors, limb lengths), ``summary.txt`` and ``overlay.mp4``
   (:mod:`imupose.video.overlay`); ``bundle.npz`` on request (re-estimate it with
   ``imupose estimate``); with ``fuse``, ``fusion_frame.png`` (Fig. 4 on a real frame,
   :mod:`imupose.video.fusion_frame`). With ``smooth`` (``--smooth``), the temporal stage
   (:func:`imupose.temporal.temporal_stage`) runs on the poses of every instant after
   step 4, in chunks with a halo: ``poses_3d`` is smoothed, the chunks' rows are
   written as ``poses_3d_raw`` and ``smooth_status``/``poses_3d``/``poses.json``/the overlay
   (its 2D detections kept meanwhile, 8 bytes a joint and view) at the end; the
   reprojection errors and limb statistics stay per-frame.

**Bounded memory** (``chunk_frames``, ``imupose video --chunk-frames``, default
:data:`~imupose.video.chunks.DEFAULT_CHUNK_FRAMES`): step 2 streams every video and keeps
in memory only the per-frame 2D joints, confidences, crop affines and boxes (about 0.5 kB
a frame and view); the heatmaps (``J h w`` floats a frame and view, 196 kB at 16 x 64 x 48)
go to an anonymous temporary file per view (:class:`~imupose.video.spill.FrameSpill`,
``spill_dir``). Steps 3 and the swap search read only those small arrays (the offsets
need the whole tracks). Step 4 runs over chunks of ``chunk_frames`` instants
(:func:`~imupose.video.chunks.estimate_chunks`: equal to one pass over all instants), and
step 5 is written as the chunks come: the overlay frame by frame from the videos decoded
again, ``poses.npz`` and ``bundle.npz`` by :class:`~imupose.formats.npz_stream.FrameArraysWriter`,
``poses.json`` via a temporary file. What stays for the whole recording is small
per-instant arrays: poses, reprojection errors, drop reasons, swaps and frame numbers
(about 1 kB an instant with 4 views and 16 joints, beside the 2D tracks), for the summary and
:class:`VideoResult`. Every output is atomic (:mod:`imupose.io_safety`) and committed at
the end: a killed run leaves the outputs of the previous run as they were and no
temporary file behind. ``chunk_frames=0`` keeps everything in memory and in the result
(``bundle``, ``joints_2d``, ``fused_heatmaps``), for short clips and experiments.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from imupose.detect.base import Backend, make_backend
from imupose.dropped import describe_drops
from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle
from imupose.formats.calibration.readers import read_calibration
from imupose.formats.estimate_file import Estimate
from imupose.formats.npz_stream import FrameArraysWriter
from imupose.formats.rendered import rendered_videos
from imupose.geometry.camera import Camera
from imupose.geometry.rig import Rig
from imupose.io_safety import atomic_output, check_output, ensure_output_dir, write_text
from imupose.temporal import TemporalConfig, TemporalReport, temporal_stage
from imupose.video.chunks import DEFAULT_CHUNK_FRAMES, estimate_chunks
from imupose.video.flips import GROUPS, apply_swaps, find_swaps
from imupose.video.fusion_frame import FusionInstant
from imupose.video.imu_file import read_imu_file
from imupose.video.io import VideoInfo, check_videos, match_videos, probe_video, read_frames
from imupose.video.overlay import OverlayWriter
from imupose.video.plausibility import plausibility_flags
from imupose.video.spill import FrameSpill, trim_heap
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
        chunk_frames: instants per chunk of the 3D stage, heatmaps on disk between the
            stages (module doc, "Bounded memory"); 0: everything in memory at once.
        spill_dir: folder of the temporary heatmap files (default: the system's).
        smooth: the temporal stage (:mod:`imupose.temporal`) after the per-frame 3D, chunk
            by chunk with a halo (the same poses whatever ``chunk_frames``); None: off.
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
    chunk_frames: int = DEFAULT_CHUNK_FRAMES
    spill_dir: str | None = None
    smooth: TemporalConfig | None = None

    def __post_init__(self) -> None:
        if self.smooth is not None and not isinstance(self.smooth, TemporalConfig):
            raise ImuposeError(f"smooth: expected a TemporalConfig or None, got "
                               f"{type(self.smooth).__name__}")
        if self.sync not in (*SYNC_METHODS, "none"):
            raise ImuposeError(f"sync must be one of {(*SYNC_METHODS, 'none')}, got {self.sync!r}")
        if self.max_offset < 0:
            raise ImuposeError(f"max_offset must be >= 0, got {self.max_offset}")
        if isinstance(self.chunk_frames, bool) or not isinstance(self.chunk_frames, int) \
                or self.chunk_frames < 0:
            raise ImuposeError(f"chunk_frames must be an integer >= 0, got {self.chunk_frames!r}")

    @property
    def in_memory(self) -> bool:
        return self.chunk_frames == 0


@dataclass
class ViewDetections:
    """One video's per-frame backend output: heatmaps ``(T, J, h, w)`` (an array, or a
    :class:`~imupose.video.spill.FrameSpill` on disk that slices like one), affines
    ``(T, 2, 3)``, boxes ``(T, 4)``; decoded joints ``(T, J, 2)`` px, confidence ``(T, J)``."""

    heatmaps: np.ndarray | FrameSpill
    heatmap_from_image: np.ndarray
    boxes: np.ndarray
    joints_2d: np.ndarray
    confidence: np.ndarray

    def close(self) -> None:
        if isinstance(self.heatmaps, FrameSpill):
            self.heatmaps.close()


@dataclass
class VideoResult:
    """Everything :func:`run_video` computed (``N`` synchronised instants, ``V`` views).

    ``bundle``, ``joints_2d``, ``confidence_2d`` and ``fused_heatmaps`` are kept only with
    ``config.chunk_frames == 0`` (in memory); otherwise they went to the output files
    chunk by chunk and are None here.
    """

    rig: Rig  # the camera of each video, in video order
    videos: list[str]
    infos: list[VideoInfo]
    sync: SyncResult | None
    offsets: np.ndarray  # (V,)
    frames: np.ndarray  # (N, V) frame number of each view per instant
    skeleton: object  # the Skeleton of the 2D backend
    poses_3d: np.ndarray  # (N, J, 3) mm (smoothed with config.smooth)
    reprojection_px: np.ndarray  # (N, V, J), NaN where the detection is unsure
    method: str
    config: VideoConfig
    swaps: np.ndarray | None = None  # (N, V, G) left/right relabelling (video.flips)
    drop_reason: np.ndarray | None = None  # (N, J) int8, why a joint is NaN (imupose.dropped)
    views_behind: int = 0  # view detections excluded for cheirality
    limb_dirs: np.ndarray | None = None  # (N, L, 3) the IMU directions used
    bundle: Bundle | None = None  # in memory only
    joints_2d: np.ndarray | None = None  # (N, V, J, 2) px, decoded detections; in memory only
    confidence_2d: np.ndarray | None = None  # (N, V, J); in memory only
    fused_heatmaps: np.ndarray | None = None  # (N, V, J, h, w) with config.fuse; in memory
    fusion_instant: FusionInstant | None = None  # with config.fuse: the figure's instant
    notes: list[str] = field(default_factory=list)  # warnings and plausibility flags
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage
    outputs: dict[str, str] = field(default_factory=dict)  # name -> path written
    poses_3d_raw: np.ndarray | None = None  # (N, J, 3) per-frame poses, with config.smooth
    smooth_status: np.ndarray | None = None  # (N, J) int8 imupose.temporal.SMOOTH_STATUS
    smoothing: TemporalReport | None = None  # what the temporal stage did

    @property
    def frame_ids(self) -> np.ndarray:
        """``(N,)`` the reference video's frame number of each instant."""
        return self.frames[:, self.config.reference].astype(np.int64)

    @property
    def cameras(self) -> list[Camera]:
        return self.rig.cameras()

    def reprojection_table(self) -> list[dict]:
        return reprojection_summary(self.reprojection_px, list(self.rig.names))

    @property
    def per_frame_poses(self) -> np.ndarray:
        """``(N, J, 3)`` the 3D method's poses, before any temporal stage."""
        return self.poses_3d if self.poses_3d_raw is None else self.poses_3d_raw

    def limb_table(self) -> list[dict]:
        # of the per-frame poses: the smoothed ones have the median lengths re-imposed,
        # which would hide the spread that the plausibility flags look for
        return limb_summary(self.per_frame_poses, self.skeleton)


DECODE_BLOCK = 64  # frames decoded (heatmap -> joints) at once while detecting


def detect_video(path: str, backend: Backend, num_frames: int | None = None,
                 progress: bool = False, spill: bool = False,
                 spill_dir: str | None = None) -> ViewDetections:
    """Run ``backend`` on every frame of ``path`` (after :meth:`Backend.reset`), decoding
    as it goes; ``spill``: heatmaps to a temporary file (module doc), else in memory."""
    from imupose.heatmaps import decode_to_image

    backend.reset()
    kept, affines, boxes, xs, cs = [], [], [], [], []
    store, block = None, []

    def flush():
        nonlocal store
        if not block:
            return
        hm = np.stack(block)  # (n, J, h, w)
        A = np.stack(affines[-len(block):])  # (n, 2, 3)
        x, c = decode_to_image(hm[:, None], A[:, None])  # (n, 1, J, 2), (n, 1, J)
        xs.append(x[:, 0])
        cs.append(c[:, 0])
        if spill:
            if store is None:
                store = FrameSpill(hm.shape[1:], np.float32, spill_dir)
            store.append(hm)
        else:
            kept.append(hm)
        block.clear()

    frames = read_frames(path, 0, num_frames)
    try:
        for frame in tqdm(frames, total=num_frames, desc=f"2D {Path(path).name}",
                          unit="frame", disable=not progress):
            d = backend.detect(frame)
            if block and d.heatmaps.shape != block[0].shape:
                raise ImuposeError(f"{path}: the 2D backend returned heatmaps of shape "
                                   f"{d.heatmaps.shape} after {block[0].shape}")
            block.append(d.heatmaps)
            affines.append(d.heatmap_from_image)
            boxes.append(d.box)
            if len(block) == DECODE_BLOCK:
                flush()
        flush()
    except BaseException:
        if store is not None:
            store.close()
        raise
    finally:
        frames.close()
    if not affines:
        raise ImuposeError(f"{path}: no frame could be decoded")
    heatmaps = store if spill else np.concatenate(kept)
    return ViewDetections(heatmaps, np.stack(affines), np.stack(boxes), np.concatenate(xs),
                          np.concatenate(cs))


def _rig(calibration) -> Rig:
    if isinstance(calibration, (str, os.PathLike)):
        return read_calibration(calibration)
    if isinstance(calibration, Rig):
        return calibration
    return Rig.from_cameras(calibration)


@dataclass
class DetectedVideos:
    """Steps 1-2 of the module doc: the videos' cameras and per-view detections (heatmaps
    possibly on disk: :meth:`close` frees them; a context manager)."""

    rig: Rig
    videos: list[str]
    infos: list[VideoInfo]
    views: list[ViewDetections]
    skeleton: object
    notes: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    def close(self) -> None:
        for v in self.views:
            v.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def detect_videos(
    calibration: str | os.PathLike | Rig | list[Camera],
    videos: list[str | os.PathLike],
    config: VideoConfig | None = None,
    backend_factory: Callable[[], Backend] | None = None,
) -> DetectedVideos:
    """Steps 1-2 of the module doc (heatmaps on disk unless ``config.chunk_frames == 0``)."""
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
    timings = {}
    views: list[ViewDetections] = []
    try:
        tic = time.perf_counter()
        infos = [probe_video(v) for v in videos]
        check_videos(rig.cameras(), infos, config.max_offset, config.size_tolerance_px)
        timings["probe"] = time.perf_counter() - tic
        tic = time.perf_counter()
        for v, path in enumerate(videos):
            if v > 0:
                backend.close()
                backend = backend_factory()  # fresh tracking state per view
            views.append(detect_video(path, backend, infos[v].num_frames, config.progress,
                                      spill=not config.in_memory, spill_dir=config.spill_dir))
            trim_heap()
        timings["2D detection"] = time.perf_counter() - tic
    except BaseException:
        for d in views:
            d.close()
        raise
    finally:
        backend.close()
    return DetectedVideos(rig, videos, infos, views, backend.skeleton, notes, timings)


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
    if config.fuse and imu_file is None:
        raise ImuposeError("--fuse needs IMU limb directions: pass --imu FILE")
    with detect_videos(calibration, videos, config, backend_factory) as det:
        return estimate_from_detections(det.rig, det.videos, det.infos, det.views,
                                        det.skeleton, config, imu_file, out_dir, det.notes,
                                        timings=det.timings)


def synchronise(views: list[ViewDetections], rig: Rig, config: VideoConfig
                ) -> tuple[SyncResult | None, np.ndarray, list[str]]:
    """Step 3's offsets: ``(sync result or None, (V,) offsets, warnings)``."""
    V = len(views)
    if config.offsets is not None:
        offsets = np.asarray(config.offsets, dtype=np.int64)
        if offsets.shape != (V,) or offsets[config.reference] != 0:
            raise ImuposeError(f"offsets: expected {V} integers with 0 for the reference "
                               f"video, got {offsets.tolist()}")
        return None, offsets, []
    if config.sync == "none":
        return None, np.zeros(V, dtype=np.int64), []
    sync = estimate_offsets([d.joints_2d for d in views], [d.confidence for d in views],
                            rig.cameras(), config.max_offset, config.sync,
                            config.reference, config.min_confidence)
    return sync, sync.offsets, sync.warnings(list(rig.names))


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
    *,
    synced: tuple[SyncResult | None, np.ndarray] | None = None,
    limb_dirs: np.ndarray | None = None,
    limb_weights: np.ndarray | None = None,
    method_suffix: str = "",
    flag: bool = True,
    timings: dict[str, float] | None = None,
) -> VideoResult:
    """Steps 3-5 of the module doc on the 2D detections of every view (one per video,
    view ``v`` of ``rig`` its camera) -- e.g. to try several methods on one detection pass.

    Args:
        synced: ``(sync result, offsets)`` of an earlier call on these detections (no
            second estimation, no second set of sync warnings).
        limb_dirs: ``(N, L, 3)`` IMU directions per instant on the skeleton's IMU limbs,
            instead of ``imu_file``.
        limb_weights: ``(N, L)`` reliability weights of those directions.
        method_suffix: appended to the result's method name.
        flag: add the plausibility flags of this result to ``notes``.
        timings: seconds per stage of the earlier steps, kept in the result.
    """
    notes = list(notes or [])
    timings = dict(timings or {})
    if config.fuse and imu_file is None and limb_dirs is None:
        raise ImuposeError("--fuse needs IMU limb directions: pass --imu FILE")
    tic = time.perf_counter()
    if synced is None:
        sync, offsets, warned = synchronise(views, rig, config)
        notes += warned
        trim_heap()
    else:
        sync, offsets = synced[0], np.asarray(synced[1], dtype=np.int64)
    ref = config.reference
    frames = aligned_frames(offsets - offsets[ref], [len(d.joints_2d) for d in views])  # (N, V)
    timings["sync"] = timings.get("sync", 0.0) + time.perf_counter() - tic
    N, V = frames.shape
    tic = time.perf_counter()
    swaps = None
    if config.fix_swaps:
        x = np.stack([d.joints_2d[frames[:, v]] for v, d in enumerate(views)], 1)
        c = np.stack([d.confidence[frames[:, v]] for v, d in enumerate(views)], 1)
        swaps = find_swaps(x, c, rig, skeleton, config.min_confidence)  # (N, V, G)
        del x, c
    timings["swaps"] = timings.get("swaps", 0.0) + time.perf_counter() - tic
    imu_limbs = None
    if limb_dirs is not None:
        imu_limbs = np.array(skeleton.imu_limbs, dtype=str).reshape(-1, 2)
        limb_dirs = np.asarray(limb_dirs, dtype=np.float64)
    elif imu_file is not None:
        imu_limbs, limb_dirs = read_imu_file(imu_file, skeleton, frames[:, ref])

    def load(s: int, e: int) -> Bundle:
        hm = np.stack([d.heatmaps[frames[s, v]:frames[s, v] + e - s]
                       for v, d in enumerate(views)], 1)  # (n, V, J, h, w)
        A = np.stack([d.heatmap_from_image[frames[s:e, v]] for v, d in enumerate(views)], 1)
        if swaps is not None:
            hm = apply_swaps(hm, swaps[s:e], skeleton)
        optional = {}
        if limb_dirs is not None:
            optional["imu_limbs"], optional["limb_dirs"] = imu_limbs, limb_dirs[s:e]
        return Bundle.from_rig(skeleton, hm, rig, A, frame_ids=frames[s:e, ref].astype(np.int64),
                               **optional)

    method = config.method + ("+fuse" if config.fuse else "") + method_suffix
    options = dict(config.method_options)
    if limb_weights is not None:
        options["limb_weights"] = np.asarray(limb_weights, dtype=np.float64)
    poses = np.full((N, skeleton.num_joints, 3), np.nan)
    reproj = np.full((N, V, skeleton.num_joints), np.nan)
    drops = np.zeros((N, skeleton.num_joints), dtype=np.int8)
    behind = 0
    keep = {"bundle": [], "joints_2d": [], "confidence_2d": [], "fused_heatmaps": []}
    best = None
    # (the overlay has no bar of its own here: the 3D bar counts the same instants)
    outputs = _Outputs(out_dir, config, rig, videos, infos, skeleton, frames, method, offsets,
                       sync, swaps, False) if out_dir is not None else None
    stage: dict[str, float] = {}
    try:
        tic = time.perf_counter()
        for s, e, b, est in estimate_chunks(
                load, N, config.method, fuse=config.fuse, fuse_options=config.fuse_options,
                reliability=config.reliability, chunk_frames=config.chunk_frames,
                progress=config.progress, timings=stage, spill_dir=config.spill_dir,
                **options):
            poses[s:e] = est.poses_3d
            reproj[s:e] = reprojection_errors(est.poses_3d, est.joints_2d, est.confidence_2d,
                                              rig, config.min_confidence)
            drops[s:e] = est.drop_reason
            if est.views_behind is not None:
                behind += int(np.sum(est.views_behind))
            fused = est.fused_heatmaps
            if fused is not None:
                best = FusionInstant.update(best, b, fused, s)
            if config.in_memory:
                for k, v in (("bundle", b), ("joints_2d", est.joints_2d),
                             ("confidence_2d", est.confidence_2d), ("fused_heatmaps", fused)):
                    keep[k].append(v)
            if outputs is not None:
                t = time.perf_counter()
                outputs.add(s, e, b, est, reproj[s:e])
                stage["outputs"] = stage.get("outputs", 0.0) + time.perf_counter() - t
            del b, est, fused
            if not config.in_memory:
                trim_heap()  # what the chunk freed goes back to the system (spill.trim_heap)
        stage["3D (all passes)"] = time.perf_counter() - tic - stage.get("outputs", 0.0)
        timings.update({f"3D {k}" if k not in ("outputs", "3D (all passes)") else k: v
                        for k, v in stage.items()})
        smoothed = None
        if config.smooth is not None:
            from imupose.imu.reliability import segments_from_frame_ids

            tic = time.perf_counter()
            smoothed = temporal_stage(poses, skeleton, config.smooth,
                                      segments_from_frame_ids(frames[:, ref], N),
                                      chunk_frames=config.chunk_frames)
            timings["temporal"] = time.perf_counter() - tic
        result = VideoResult(rig, videos, infos, sync, offsets, frames, skeleton,
                             poses if smoothed is None else smoothed.poses, reproj,
                             method, config, swaps, drop_reason=drops, views_behind=behind,
                             limb_dirs=limb_dirs, fusion_instant=best, timings=timings)
        if smoothed is not None:
            result.poses_3d_raw, result.smooth_status = poses, smoothed.status
            result.smoothing = smoothed.report
        if config.in_memory:
            result.bundle = keep["bundle"][0] if len(keep["bundle"]) == 1 else None
            result.joints_2d = np.concatenate(keep["joints_2d"])
            result.confidence_2d = np.concatenate(keep["confidence_2d"])
            if keep["fused_heatmaps"][0] is not None:
                result.fused_heatmaps = np.concatenate(keep["fused_heatmaps"])
        result.notes = notes + (plausibility_flags(result.reprojection_table(),
                                                   result.limb_table(), config.max_median_px)
                                if flag else [])
        if outputs is not None:
            t = time.perf_counter()
            result.outputs = outputs.finish(result)
            result.timings["outputs"] = result.timings.get("outputs", 0.0) + \
                time.perf_counter() - t
        return result
    finally:
        if outputs is not None:
            outputs.abort()  # nothing left to drop after a finish


def summary_text(result: VideoResult) -> str:
    """Offsets, reprojection errors per view, limb lengths and the time per stage."""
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
        lines.append("dropped: " + (drops or "nothing (every joint estimated)")
                     + (" (per-frame, before the temporal stage)"
                        if result.smoothing is not None else ""))
    if result.smoothing is not None:
        lines.append(result.smoothing.line() + " (poses_3d and the overlay smoothed; "
                     "poses_3d_raw, the reprojection errors and the limb table per-frame)")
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
    if result.timings:
        chunk = result.config.chunk_frames
        lines += ["", "time per stage (s; " + (f"3D in chunks of {chunk} instants"
                                                if chunk else "all instants at once") + "): "
                  + ", ".join(f"{k} {v:.2f}" for k, v in result.timings.items())]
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
# poses.npz keys with one row per instant (written chunk by chunk); the others once
_ESTIMATE_FRAME_KEYS = ("poses_3d", "joints_2d", "confidence_2d", "drop_reason", "frame_ids")
_JSON_FRAMES = '"@@frames@@"'


def _frames_json(frames: np.ndarray, poses: np.ndarray) -> str:
    """The ``"frames"`` entries of ``poses.json`` for some instants, as ``json.dumps(doc,
    indent=1)`` would write them inside the document's list."""
    items = [{"frames": [int(f) for f in frames[n]],
              "joints_3d": [[round(float(c), 2) for c in p] if np.isfinite(p).all() else None
                            for p in poses[n]]} for n in range(len(frames))]
    return ",\n".join("  " + json.dumps(it, indent=1).replace("\n", "\n  ") for it in items)


class _Outputs:
    """Step 5 written chunk by chunk into ``out_dir`` (module doc); :meth:`finish` writes
    what needs the whole sequence and commits every file, :meth:`abort` drops them."""

    def __init__(self, out_dir, config: VideoConfig, rig: Rig, videos, infos, skeleton,
                 frames, method, offsets, sync, swaps, progress: bool) -> None:
        self.out = ensure_output_dir(out_dir)
        self.config, self.rig, self.videos, self.infos = config, rig, videos, infos
        self.skeleton, self.frames, self.method, self.offsets = skeleton, frames, method, offsets
        self.sync, self.swaps = sync, swaps
        for name in OUTPUT_NAMES:  # refused now (an input, a folder...), not after hours
            check_output(self.out / name)
        N = len(frames)
        self.poses = _open(FrameArraysWriter(self.out / "poses.npz", N))
        self.bundle = (_open(FrameArraysWriter(self.out / "bundle.npz", N))
                       if config.save_bundle else None)
        self.json = tempfile.TemporaryFile("w+", encoding="utf-8", dir=config.spill_dir)
        # With the temporal stage, the rows of each chunk are the per-frame poses
        # (poses_3d_raw); the smoothed poses_3d and poses.json need the whole recording's
        # thresholds first, so they are written by finish().
        self.smooth = config.smooth is not None
        self.shown = None  # with smooth and an overlay: (N, V, J, 2) float32 2D shown
        self.overlay = None
        if config.overlay:
            self.overlay = OverlayWriter(self.out / "overlay.mp4", videos, frames[0],
                                         len(frames), rig.cameras(), skeleton, infos[0].fps,
                                         config.overlay_height, config.overlay_columns,
                                         progress)
        self._done = False

    def add(self, s: int, e: int, b: Bundle, est: Estimate, reproj: np.ndarray) -> None:
        piece = Estimate(est.poses_3d, self.skeleton, self.method, joints_2d=est.joints_2d,
                         confidence_2d=est.confidence_2d, drop_reason=est.drop_reason,
                         frame_ids=b.frame_ids)  # validates this chunk's rows
        arrays = piece.to_arrays()
        rows = {k: arrays[k] for k in _ESTIMATE_FRAME_KEYS}
        if self.smooth:
            rows["poses_3d_raw"] = rows.pop("poses_3d")
        rows.update(frames=self.frames[s:e], reprojection_px=reproj,
                    limb_lengths_mm=limb_lengths(est.poses_3d, self.skeleton))
        if self.swaps is not None:
            rows["swaps"] = self.swaps[s:e]
        self.poses.append(**rows)
        if self.bundle is not None:
            self.bundle.append(**{k: v for k, v in b.to_arrays().items()
                                  if k in _BUNDLE_FRAME_KEYS})
        if not self.smooth:
            if s > 0:
                self.json.write(",\n")
            self.json.write(_frames_json(self.frames[s:e], est.poses_3d))
        if self.overlay is not None:
            shown = np.where(est.confidence_2d[..., None] >= self.config.min_confidence,
                             est.joints_2d, np.nan)
            if self.smooth:  # drawn by finish() with the smoothed poses
                if self.shown is None:
                    self.shown = np.full((len(self.frames), *shown.shape[1:]), np.nan,
                                         np.float32)
                self.shown[s:e] = shown
            else:
                self.overlay.add(self.frames[s:e], est.poses_3d, shown)
        self._last = b

    def finish(self, result: VideoResult) -> dict[str, str]:
        out, sk, names = self.out, self.skeleton, np.array(self.rig.names, dtype=str)
        paths = {}
        if self.smooth:  # the smoothed rows, block by block (__init__)
            N = len(self.frames)
            step = self.config.chunk_frames or N
            for s in range(0, N, step):
                e = min(N, s + step)
                piece = Estimate(result.poses_3d[s:e], sk, result.method)  # validated
                self.poses.append(poses_3d=piece.poses_3d,
                                  smooth_status=result.smooth_status[s:e])
                if s > 0:
                    self.json.write(",\n")
                self.json.write(_frames_json(self.frames[s:e], result.poses_3d[s:e]))
                if self.overlay is not None:
                    self.overlay.add(self.frames[s:e], result.poses_3d[s:e],
                                     self.shown[s:e].astype(np.float64))
        head = Estimate(result.poses_3d[:1], sk, result.method, fps=self.infos[0].fps,
                        frame_ids=result.frame_ids[:1]).to_arrays()
        for k, v in head.items():
            if k not in _ESTIMATE_FRAME_KEYS:
                self.poses.add(k, v)
        extras = {"camera_names": names, "videos": np.array(self.videos, dtype=str),
                  "offsets": self.offsets}
        if self.swaps is not None:
            extras["swap_groups"] = np.array(list(GROUPS), dtype=str)
        if self.sync is not None:
            extras["sync_lags"], extras["sync_scores"] = self.sync.lags, self.sync.scores
            extras["sync_method"] = np.array(self.sync.method)
            extras["sync_fractional_offsets"] = self.sync.fractional_offsets
            if self.sync.interval is not None:
                extras["sync_interval"] = self.sync.interval
        for k, v in extras.items():
            self.poses.add(k, v)
        paths["poses.npz"] = _commit(self.poses)
        self.poses = None
        doc = {
            "skeleton": sk.name, "joint_names": list(sk.joint_names), "units": "mm",
            "method": result.method, "cameras": names.tolist(), "videos": self.videos,
            "fps": self.infos[0].fps,
            "offsets": {n: int(o) for n, o in zip(names, self.offsets)},
            "offset_convention": "frame i of the reference video = frame i + offset of a view",
            "reprojection": [{k: _json_safe(v) for k, v in r.items()}
                             for r in result.reprojection_table()],
            "limb_lengths": [{k: _json_safe(v) for k, v in r.items()}
                             for r in result.limb_table()],
            "warnings": list(result.notes), "frames": "@@frames@@",
        }
        if result.smoothing is not None:
            doc["temporal_stage"] = result.smoothing.line()
        before, after = json.dumps(doc, indent=1).split(_JSON_FRAMES)
        paths["poses.json"] = str(out / "poses.json")
        with atomic_output(paths["poses.json"], "w") as f:
            f.write(before + "[\n")
            self.json.seek(0)
            shutil.copyfileobj(self.json, f, 1 << 20)
            f.write("\n ]" + after)
        paths["summary.txt"] = str(out / "summary.txt")
        write_text(paths["summary.txt"], summary_text(result) + "\n")
        if result.fusion_instant is not None:
            from imupose.video.fusion_frame import write_fusion_frame

            paths["fusion_frame.png"] = write_fusion_frame(result, out / "fusion_frame.png")
        if self.bundle is not None:
            for k, v in self._last.to_arrays().items():
                if k not in _BUNDLE_FRAME_KEYS:
                    self.bundle.add(k, v)
            paths["bundle.npz"] = _commit(self.bundle)
            self.bundle = None
        if self.overlay is not None:
            if self.overlay.commit():
                paths["overlay.mp4"] = str(out / "overlay.mp4")
            self.overlay = None
        self._done = True
        return paths

    def abort(self) -> None:
        if self.overlay is not None:
            self.overlay.abort()
            self.overlay = None
        for w in (self.poses, self.bundle):
            if w is not None:
                w.__exit__(_Aborted, _Aborted(), None)
        self.poses = self.bundle = None
        self.json.close()


class _Aborted(Exception):
    """The run stopped before its outputs were complete: drop them."""


def _open(writer: FrameArraysWriter) -> FrameArraysWriter:
    writer.__enter__()
    return writer


def _commit(writer: FrameArraysWriter) -> str:
    writer.__exit__(None, None, None)
    return os.fspath(writer.path)


def write_outputs(result: VideoResult, out_dir: str | os.PathLike) -> dict[str, str]:
    """Write the outputs of an in-memory result (``config.chunk_frames == 0``) into
    ``out_dir``; returns name -> path. (:func:`run_video` with ``out_dir`` writes them as
    the chunks come, whatever ``chunk_frames``.)"""
    if result.bundle is None or result.joints_2d is None:
        raise ImuposeError("write_outputs needs a result computed in memory "
                           "(chunk_frames=0); give run_video an out_dir instead")
    b = result.bundle
    est = Estimate(result.per_frame_poses, result.skeleton, result.method,
                   joints_2d=result.joints_2d,
                   confidence_2d=result.confidence_2d, drop_reason=result.drop_reason,
                   frame_ids=result.frame_ids)
    outputs = _Outputs(out_dir, result.config, result.rig, result.videos, result.infos,
                       result.skeleton, result.frames, result.method, result.offsets,
                       result.sync, result.swaps, result.config.progress)
    try:
        outputs.add(0, len(result.frames), b, est, result.reprojection_px)
        return outputs.finish(result)
    finally:
        outputs.abort()


_BUNDLE_FRAME_KEYS = ("heatmaps", "heatmap_from_image", "limb_dirs", "joints_3d", "joints_2d",
                      "visibility", "frame_ids")


def config_dict(config: VideoConfig) -> dict:
    return asdict(config)
