r"""The 3D stage over chunks of synchronised instants, equal to one pass over them all.

:func:`estimate_chunks` runs :func:`imupose.pipelines.estimate.estimate` on bundles of at
most ``chunk_frames`` instants (``load(start, stop)`` builds each from disk), so the
heatmaps of only one chunk are in memory. Per frame, every method and fuser is
independent of the other frames -- except three quantities that :func:`estimate` derives
from *the whole sequence*; they are computed here first, over all chunks, from small
per-frame arrays, and handed to every chunk, so that the chunked result equals the
unchunked one (``tests/video/test_video_chunks.py``: the poses to ``1e-9`` mm):

1. **PSM limb lengths** (``psm``/``orpsm`` without ``limb_lengths``/``limb_lengths_file``
   options and without the bundle's ``limb_lengths_mm``): the median over every frame of
   the RANSAC triangulation of the heatmaps the method reads
   (:func:`imupose.pipelines.psm.estimate_psm`). A pass triangulates every chunk
   (``(N, J, 3)``, 24 bytes a joint) and takes the median once. With ``fuse`` those are
   the *fused* heatmaps: the fusion pass runs first, triangulates its output and keeps it
   in a :class:`~imupose.video.spill.FrameSpill` on disk for the last pass (fusion
   runs once, as unchunked).
2. **IMU reliability weights** (``reliability`` with a method or fuser that takes
   ``limb_weights``, and IMU directions): the vision-only PSM (or triangulation) poses of
   every frame (:func:`imupose.pipelines.reliability.vision_poses`, per chunk), then
   :func:`~imupose.pipelines.reliability.weights_from_vision` over the whole sequence (its
   running windows and segments see every frame), ``(N, L)``.
3. Nothing else: ORN fuses frame batches, PSM/ORPSM solve frames, decoding and drop
   reasons are per frame. The frames a batch of PSM solves together differ at chunk
   boundaries, which changes nothing beyond float rounding.

A single chunk (``chunk_frames`` 0 or at least ``N``) is exactly one :func:`estimate` call;
several go through its pieces (:func:`~imupose.pipelines.estimate.plan_estimate`,
:func:`~imupose.pipelines.estimate.fuse_frames`,
:func:`~imupose.pipelines.estimate.estimate_frames`), as ``imupose estimate``'s chunked
path (:mod:`imupose.pipelines.chunked`) does for a bundle file.
"""

from __future__ import annotations

import dataclasses
import inspect
import time
from collections.abc import Callable, Iterator

import numpy as np
from tqdm.auto import tqdm

from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle
from imupose.formats.estimate_file import Estimate
from imupose.pipelines.estimate import estimate, estimate_frames, fuse_frames, plan_estimate
from imupose.pipelines.methods import METHODS
from imupose.pipelines.reliability import vision_poses, weights_from_vision
from imupose.psm.api import PSMConfig, estimate_limb_lengths, triangulate_heatmaps
from imupose.video.spill import FrameSpill

DEFAULT_CHUNK_FRAMES = 64


def chunk_bounds(num_frames: int, chunk_frames: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` covering ``0 .. num_frames`` (one chunk if
    ``chunk_frames <= 0``)."""
    if chunk_frames <= 0 or chunk_frames >= num_frames:
        return [(0, num_frames)]
    return [(s, min(num_frames, s + chunk_frames)) for s in range(0, num_frames, chunk_frames)]


def _accepts(fn: Callable, name: str) -> bool:
    return name in inspect.signature(fn).parameters


def _psm_config(options: dict) -> PSMConfig:
    """The PSM configuration :func:`estimate` builds from the method options."""
    names = {f.name for f in dataclasses.fields(PSMConfig)}
    base = options.get("config") or PSMConfig()
    return dataclasses.replace(base, **{k: v for k, v in options.items() if k in names})


def estimate_chunks(
    load: Callable[[int, int], Bundle],
    num_frames: int,
    method: str,
    *,
    fuse: bool = False,
    fuse_options: dict | None = None,
    reliability: bool = False,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    progress: bool = False,
    timings: dict[str, float] | None = None,
    spill_dir: str | None = None,
    **options,
) -> Iterator[tuple[int, int, Bundle, Estimate]]:
    """Yield ``(start, stop, bundle, estimate)`` per chunk of instants (module doc).

    Args:
        load: ``load(start, stop)`` -> the :class:`Bundle` of instants ``start .. stop-1``
            (called once per chunk and pass).
        num_frames: ``N``, the number of instants.
        method, fuse, fuse_options, reliability, **options: as :func:`estimate`
            (``limb_weights`` ``(N, L)`` for all instants, when given).
        timings: filled with the seconds per stage, summed over chunks (``lengths``,
            ``reliability``, ``fusion``, ``method``, ``decode``).
        spill_dir: folder of the fused heatmaps' temporary file (default: system temp).
    """
    if method not in METHODS:
        raise ImuposeError(f"unknown method {method!r}; available: {sorted(METHODS)}")
    timings = {} if timings is None else timings
    bounds = chunk_bounds(num_frames, chunk_frames)
    fuse_options = dict(fuse_options or {})
    if len(bounds) == 1:
        b = load(0, num_frames)
        t: dict[str, float] = {}
        est = estimate(b, method, fuse=fuse, fuse_options=fuse_options, progress=progress,
                       reliability=reliability, timings=t, **options)
        _add(timings, t)
        yield 0, num_frames, b, est
        return
    opts = dict(options)
    weights = opts.pop("limb_weights", None)
    first = load(*bounds[0])
    plan = plan_estimate(method, first.limb_dirs is not None, fuse, None, fuse_options,
                         reliability, opts)
    method_fn = METHODS[method]
    psm_cfg = _psm_config(plan.options)
    bundle_lengths = first.limb_lengths_mm is not None
    user_lengths = plan.options.get("limb_lengths") is not None or plan.options.get(
        "limb_lengths_file") is not None
    psm_based = _accepts(method_fn, "limb_lengths")
    need_weights = weights is None and plan.needs_weights
    vision = plan.options.get("reliability_source", "psm")
    need_raw = not bundle_lengths and ((need_weights and vision == "psm")
                                       or (psm_based and not user_lengths and not fuse))
    need_fused = fuse and psm_based and not user_lengths and not bundle_lengths

    def passes(desc: str):
        bar = tqdm(total=num_frames, desc=desc, unit="frame", disable=not progress)
        try:
            for i, (s, e) in enumerate(bounds):
                yield s, e, (first if i == 0 else load(s, e))
                bar.update(e - s)
        finally:
            bar.close()

    lengths_raw = None
    if need_raw:
        tic = time.perf_counter()
        tri = [triangulate_heatmaps(b.heatmaps, b.rig, b.heatmap_from_image,
                                    psm_cfg.ransac_threshold_px)
               for _, _, b in passes("3D: limb lengths")]  # (n, J, 3) each
        lengths_raw = estimate_limb_lengths(np.concatenate(tri), first.skeleton)
        _add(timings, {"lengths": time.perf_counter() - tic})
    if need_weights:
        tic = time.perf_counter()
        poses, dirs, ids = [], [], []
        for _, _, b in passes("3D: IMU reliability"):
            poses.append(vision_poses(b, vision, psm_cfg, device=plan.options.get("device"),
                                      limb_lengths=lengths_raw))
            dirs.append(b.limb_dirs)
            ids.append(b.frame_ids)
        weights = weights_from_vision(np.concatenate(dirs), np.concatenate(poses),
                                      first.imu_limb_indices,
                                      None if ids[0] is None else np.concatenate(ids))
        _add(timings, {"reliability": time.perf_counter() - tic})
    spill = None
    method_lengths = None if (user_lengths or bundle_lengths or not psm_based) else lengths_raw
    try:
        if need_fused:
            tic = time.perf_counter()
            tri = []
            for s, e, b in passes("3D: ORN fusion"):
                fused = np.asarray(fuse_frames(b, plan, None if weights is None
                                               else np.asarray(weights)[s:e]), np.float32)
                if spill is None:
                    spill = FrameSpill(fused.shape[1:], np.float32, spill_dir)
                spill.append(fused)
                tri.append(triangulate_heatmaps(fused, b.rig, b.heatmap_from_image,
                                                psm_cfg.ransac_threshold_px))
            method_lengths = estimate_limb_lengths(np.concatenate(tri), first.skeleton)
            _add(timings, {"fusion": time.perf_counter() - tic})
        extra = {} if method_lengths is None else {"limb_lengths": method_lengths}
        for s, e, b in passes("3D"):
            t: dict[str, float] = {}
            est = estimate_frames(b, plan, None if weights is None else np.asarray(weights)[s:e],
                                  False, t, None if spill is None else spill.read(s, e),
                                  **extra)
            _add(timings, t)
            yield s, e, b, est
    finally:
        if spill is not None:
            spill.close()


def _add(total: dict[str, float], part: dict[str, float]) -> None:
    for k, v in part.items():
        total[k] = total.get(k, 0.0) + v
