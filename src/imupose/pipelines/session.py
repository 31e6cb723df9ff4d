"""One session, file to file: read a bundle, :func:`~imupose.pipelines.estimate.estimate`,
write the estimate atomically -- the code path of ``imupose estimate`` and of every
session of ``imupose batch``, with the seconds of each stage.

The stages (:data:`STAGES`): ``reading`` (the bundle, validated), ``reliability`` (the
vision-only PSM pass that weights the IMUs), ``fusion`` (ORN), ``method`` (the 3D
method), ``decode`` (2D detections from the heatmaps used) and ``writing`` (the atomic
``.npz``). Stages that did not run are absent.
"""

from __future__ import annotations

import dataclasses
import os
import time

from imupose.formats.bundle import Bundle, load_bundle
from imupose.formats.estimate_file import Estimate, save_estimate
from imupose.io_safety import check_output, command_inputs
from imupose.pipelines.estimate import estimate

STAGES = ("reading", "reliability", "fusion", "method", "decode", "writing")


@dataclasses.dataclass
class SessionResult:
    """What :func:`estimate_file` did: the estimate, its bundle, seconds per stage."""

    result: Estimate
    bundle: Bundle
    timings: dict[str, float]


def estimate_file(
    bundle_path: str | os.PathLike,
    output: str | os.PathLike,
    method: str,
    fuse: bool = False,
    fuse_options: dict | None = None,
    reliability: bool = True,
    progress: bool = False,
    options: dict | None = None,
) -> SessionResult:
    """Estimate the poses of the bundle at ``bundle_path`` and write them to ``output``.

    ``output`` is checked before any work (never over the input) and written atomically
    (:mod:`imupose.io_safety`): after a kill it is either absent or complete.
    ``options`` are the method's typed options (``imupose estimate -O``).
    """
    check_output(output, inputs=[bundle_path])
    timings: dict[str, float] = {}
    tic = time.perf_counter()
    bundle = load_bundle(bundle_path)
    timings["reading"] = time.perf_counter() - tic
    result = estimate(bundle, method, fuse=fuse, fuse_options=fuse_options, progress=progress,
                      reliability=reliability, timings=timings, **dict(options or {}))
    tic = time.perf_counter()
    with command_inputs(bundle_path):
        save_estimate(output, result)
    timings["writing"] = time.perf_counter() - tic
    return SessionResult(result, bundle, timings)


def timings_line(timings: dict[str, float], num_frames: int) -> str:
    """``"times: reading 0.10 s, fusion 3.2 s (0.016 s/frame), ...; total 4.1 s"``."""
    parts = []
    for stage in STAGES:
        if stage in timings:
            s = timings[stage]
            parts.append(f"{stage} {s:.3g} s ({s / max(num_frames, 1):.3g} s/frame)")
    total = sum(timings.values())
    return f"times: {', '.join(parts)}; total {total:.3g} s for {num_frames} frames"
