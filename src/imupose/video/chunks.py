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
   every frame, then :func:`imupose.imu.reliability.reliability_from_poses` over the whole
   sequence (its running windows and segments see every frame), ``(N, L)``.
3. Nothing else: ORN fuses frame batches, PSM/ORPSM solve frames, decoding and drop
   reasons are per frame. The frames a batch of PSM solves together differ at chunk
   boundaries, which changes nothing beyond float rounding.

A single chunk (``chunk_frames`` 0 or at least ``N``) is exactly one :func:`estimate` call.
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
from imupose.imu.reliability import reliability_from_poses, segments_from_frame_ids
from imupose.pipelines.estimate import estimate, fuse_bundle
from imupose.pipelines.methods import FUSERS, METHODS
from imupose.pipelines.psm import estimate_psm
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


def _fuse_options(fuse_options: dict, weights: np.ndarray | None, reliability: bool) -> dict:
    """The fuser options :func:`estimate` passes for one chunk's ``weights``."""
    out = dict(fuse_options)
    if weights is not None:
        out.setdefault("limb_weights", weights)
    elif not reliability:
        out.setdefault("reliability", False)
    return out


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
    rel = bool(opts.pop("reliability", reliability))
    weights = opts.pop("limb_weights", None)
    method_fn = METHODS[method]
    fuser_fn = FUSERS.get(next(iter(FUSERS), "")) if fuse else None
    imu_users = [fn for fn in (fuser_fn, method_fn)
                 if fn is not None and _accepts(fn, "limb_weights")]
    first = load(*bounds[0])
    psm_cfg = _psm_config(opts)
    bundle_lengths = first.limb_lengths_mm is not None
    user_lengths = opts.get("limb_lengths") is not None or opts.get(
        "limb_lengths_file") is not None
    psm_based = _accepts(method_fn, "limb_lengths")
    need_weights = (rel and weights is None and bool(imu_users)
                    and first.limb_dirs is not None)
    vision = opts.get("reliability_source", "psm")
    if need_weights and vision not in ("psm", "triangulate"):
        raise ImuposeError(f"reliability vision source: 'psm' or 'triangulate', got {vision!r}")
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
        timings["lengths"] = timings.get("lengths", 0.0) + time.perf_counter() - tic
    if need_weights:
        tic = time.perf_counter()
        poses, dirs, ids = [], [], []
        for _, _, b in passes("3D: IMU reliability"):
            if vision == "psm":
                poses.append(estimate_psm(b, False, psm_cfg, limb_lengths=lengths_raw,
                                          device=opts.get("device"), heatmaps=b.heatmaps))
            else:
                poses.append(triangulate_heatmaps(b.heatmaps, b.rig, b.heatmap_from_image))
            dirs.append(b.limb_dirs)
            ids.append(b.frame_ids)
        frame_ids = None if ids[0] is None else np.concatenate(ids)
        weights = reliability_from_poses(np.concatenate(dirs), np.concatenate(poses),
                                         first.imu_limb_indices, None,
                                         segments_from_frame_ids(frame_ids, num_frames))
        timings["reliability"] = timings.get("reliability", 0.0) + time.perf_counter() - tic
    spill = None
    method_lengths = None if (user_lengths or bundle_lengths or not psm_based) else lengths_raw
    try:
        if need_fused:
            tic = time.perf_counter()
            tri = []
            for s, e, b in passes("3D: ORN fusion"):
                fo = _fuse_options(fuse_options, None if weights is None else weights[s:e],
                                   rel)
                fused = fuse_bundle(b, None, fo)
                if spill is None:
                    spill = FrameSpill(fused.shape[1:], np.float32, spill_dir)
                spill.append(fused)
                tri.append(triangulate_heatmaps(fused, b.rig, b.heatmap_from_image,
                                                psm_cfg.ransac_threshold_px))
            method_lengths = estimate_limb_lengths(np.concatenate(tri), first.skeleton)
            timings["fusion"] = timings.get("fusion", 0.0) + time.perf_counter() - tic
        for s, e, b in passes("3D"):
            kw = dict(opts)
            if weights is not None:
                kw["limb_weights"] = np.asarray(weights)[s:e]
            if method_lengths is not None:
                kw["limb_lengths"] = method_lengths
            t = {}
            est = estimate(b, method, fuse=fuse, fuse_options=fuse_options, progress=False,
                           reliability=rel, timings=t,
                           fused=None if spill is None else spill.read(s, e), **kw)
            if spill is not None:
                t.pop("fusion", None)  # counted in the fusion pass
            _add(timings, t)
            yield s, e, b, est
    finally:
        if spill is not None:
            spill.close()


def _add(total: dict[str, float], part: dict[str, float]) -> None:
    for k, v in part.items():
        total[k] = total.get(k, 0.0) + v
