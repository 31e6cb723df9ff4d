"""One session, file to file: read a bundle, estimate, write the estimate atomically --
the code path of ``imupose estimate`` and of every session of ``imupose batch``, with the
seconds of each stage.

By default the frames go in chunks (:mod:`imupose.pipelines.chunked`: bounded memory,
resumable after a kill, the same output); ``chunk_frames=0`` reads the whole bundle and
runs the in-memory :func:`~imupose.pipelines.estimate.estimate`.

The stages (:data:`STAGES`): ``reading`` (the bundle, validated), ``reliability`` (the
vision-only PSM pass that weights the IMUs), ``fusion`` (ORN), ``method`` (the 3D
method), ``decode`` (2D detections from the heatmaps used), ``temporal`` (the smoothing
of ``--smooth``) and ``writing`` (the atomic
``.npz``; chunked: also the partial results). Stages that did not run are absent.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable

import numpy as np

from imupose.dropped import ESTIMATED, reason_counts
from imupose.formats.bundle import Bundle, load_bundle
from imupose.formats.estimate_file import Estimate, save_estimate
from imupose.imu.reliability import segments_from_frame_ids
from imupose.io_safety import check_output, command_inputs
from imupose.metrics import joint_errors
from imupose.pipelines.chunked import ChunkedSummary, estimate_chunked
from imupose.pipelines.estimate import estimate
from imupose.temporal import TemporalConfig, TemporalReport, temporal_stage

STAGES = ("reading", "reliability", "fusion", "method", "decode", "temporal", "writing")


@dataclasses.dataclass
class SessionResult:
    """What :func:`estimate_file` did: its summary, seconds per stage and, in memory
    (``chunk_frames=0``), the estimate and its bundle (None when chunked)."""

    summary: ChunkedSummary
    timings: dict[str, float]
    result: Estimate | None = None
    bundle: Bundle | None = None

    @property
    def num_frames(self) -> int:
        return self.summary.num_frames


def estimate_file(
    bundle_path: str | os.PathLike,
    output: str | os.PathLike,
    method: str,
    fuse: bool = False,
    fuse_options: dict | None = None,
    reliability: bool = True,
    progress: bool = False,
    options: dict | None = None,
    chunk_frames: int | None = None,
    log: Callable[[str], None] | None = None,
    smooth: TemporalConfig | None = None,
) -> SessionResult:
    """Estimate the poses of the bundle at ``bundle_path`` and write them to ``output``.

    ``output`` is checked before any work (never over the input) and written atomically
    (:mod:`imupose.io_safety`): after a kill it is either absent or complete.
    ``options`` are the method's typed options (``imupose estimate -O``).
    ``chunk_frames``: frames per chunk (None: the default of
    :func:`~imupose.pipelines.chunked.default_chunk_frames`; 0: all at once, in memory).
    ``log`` receives one-line notes of a chunked run (resuming, starting over).
    ``smooth``: the temporal stage after the per-frame 3D (:func:`apply_temporal`;
    ``imupose estimate --smooth``), None: off.
    """
    if chunk_frames != 0:
        summary, timings = estimate_chunked(
            bundle_path, output, method, fuse=fuse, fuse_options=fuse_options,
            reliability=reliability, progress=progress, options=options,
            chunk_frames=chunk_frames, log=log, smooth=smooth)
        return SessionResult(summary, timings)
    check_output(output, inputs=[bundle_path])
    timings: dict[str, float] = {}
    tic = time.perf_counter()
    bundle = load_bundle(bundle_path)
    timings["reading"] = time.perf_counter() - tic
    result = estimate(bundle, method, fuse=fuse, fuse_options=fuse_options, progress=progress,
                      reliability=reliability, timings=timings, **dict(options or {}))
    raw = result.poses_3d
    report = None
    if smooth is not None:
        tic = time.perf_counter()
        report = apply_temporal(result, bundle.skeleton, smooth)
        timings["temporal"] = time.perf_counter() - tic
    tic = time.perf_counter()
    with command_inputs(bundle_path):
        save_estimate(output, result)
    timings["writing"] = time.perf_counter() - tic
    summary = summarise(result, bundle)
    if report is not None:
        summary.smoothing = report
        if bundle.joints_3d is not None:
            e = joint_errors(raw, bundle.joints_3d)
            ok = np.isfinite(e)
            summary.raw_err_sum, summary.raw_err_count = float(e[ok].sum()), int(ok.sum())
    return SessionResult(summary, timings, result, bundle)


def apply_temporal(result: Estimate, skeleton, config: TemporalConfig,
                   chunk_frames: int = 0) -> TemporalReport:
    """The temporal stage on an in-memory estimate: ``poses_3d`` becomes the smoothed poses,
    the per-frame ones move to the extra key ``poses_3d_raw``, and ``smooth_status``
    ``(N, J)`` int8 says what happened to each joint sample (docs/design.md, "The estimate
    file"); segments from the ``frame_ids``."""
    seg = segments_from_frame_ids(result.frame_ids, result.num_frames)
    ts = temporal_stage(result.poses_3d, skeleton, config, seg, chunk_frames)
    result.extras["poses_3d_raw"] = result.poses_3d
    result.extras["smooth_status"] = ts.status
    result.poses_3d = ts.poses
    return ts.report


def summarise(result: Estimate, bundle: Bundle) -> ChunkedSummary:
    """The :class:`ChunkedSummary` of an in-memory estimate (one chunk)."""
    s = ChunkedSummary(bundle.num_frames, bundle.num_joints, result.method, chunks=1)
    if result.drop_reason is not None:
        s.drop_counts = reason_counts(result.drop_reason)
        s.dropped_frames = int((result.drop_reason != ESTIMATED).all(-1).sum())
    if bundle.joints_3d is not None:
        s.has_gt = True
        e = joint_errors(result.poses_3d, bundle.joints_3d)
        ok = np.isfinite(e)
        s.err_sum, s.err_count = float(e[ok].sum()), int(ok.sum())
    if result.limb_weights is not None:
        s.weights_low = int((result.limb_weights < 0.5).sum())
        s.weights_size = int(result.limb_weights.size)
    if bundle.limb_dirs is not None:
        s.has_imu = True
        s.imu_missing = int(np.isnan(bundle.limb_dirs).any(-1).sum())
    if result.views_behind is not None:
        s.views_behind = int(result.views_behind.sum())
    return s


def timings_line(timings: dict[str, float], num_frames: int) -> str:
    """``"times: reading 0.10 s, fusion 3.2 s (0.016 s/frame), ...; total 4.1 s"``."""
    parts = []
    for stage in STAGES:
        if stage in timings:
            s = timings[stage]
            parts.append(f"{stage} {s:.3g} s ({s / max(num_frames, 1):.3g} s/frame)")
    total = sum(timings.values())
    return f"times: {', '.join(parts)}; total {total:.3g} s for {num_frames} frames"
