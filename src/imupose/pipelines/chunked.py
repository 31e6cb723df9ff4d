"""One session in frame chunks: bounded memory on long recordings, resumable after a kill.

:func:`estimate_chunked` is what ``imupose estimate`` runs (``--chunk-frames``): the
bundle is read chunk by chunk (:func:`imupose.formats.bundle_stream.open_bundle`), each
chunk's results go to a partial folder next to the output (``OUT.npz.partial/``), and the
output is assembled from them at the end (:class:`imupose.formats.npz_stream.NpzStreamWriter`,
atomic). Memory is that of one chunk plus a few numbers per frame (below); the output is
the file the in-memory :func:`~imupose.pipelines.estimate.estimate` writes, array for array.

Everything per frame runs per chunk: fusion (ORN), triangulation, PSM / ORPSM, decoding,
drop reasons. What couples frames is computed over the whole recording, in passes before
the chunk results, from small per-frame arrays kept on disk in the partial folder:

* **limb lengths** of PSM / ORPSM when neither ``-O limb_lengths_file`` nor the bundle's
  ``limb_lengths_mm`` gives them: the median over a triangulation pass of *all* frames
  (of the fused heatmaps with ``--fuse``, so the fusion pass comes first), passed to
  every chunk (``(N, J, 3)`` triangulated joints: 24 B per joint and frame);
* **IMU reliability** weights: the vision-only pass is per frame, but the weights'
  running medians (``window``, ``noise_window`` frames) and the segments found in the
  ``frame_ids`` span the recording: they are computed once over all frames from the
  vision poses and ``limb_dirs`` (:func:`imupose.pipelines.reliability.weights_from_vision`)
  and sliced per chunk;
* the ``views_behind`` key is written when any chunk excluded a view detection, as the
  in-memory run writes it when any frame did; ``frame_ids`` must be unique over the file.

With ``smooth`` (``--smooth``), the temporal stage runs after the chunks on their
``poses_3d`` gathered (``(N, J, 3)``, small), chunk by chunk with a halo
(:func:`imupose.temporal.temporal_stage`: the in-memory result exactly); the output's
``poses_3d`` is smoothed, the chunks' poses go to ``poses_3d_raw``. The partial results
do not depend on it: a rerun with or without ``--smooth`` resumes them.

Resuming: the partial folder holds ``manifest.json`` -- the input (path, size, mtime and a
hash of its zip directory, which holds every member's CRC-32), the method and its options,
``--fuse``, the fusion options, ``--no-reliability`` and the chunk size -- and one file per
finished chunk of each pass, each written atomically. A rerun with the same manifest redoes
only the chunks without a file; a different manifest (the input or an option changed)
clears the folder and starts over, and says so. The folder is removed after the output is
written. A folder of that name without our manifest is never touched.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from imupose.dropped import ESTIMATED, reason_counts
from imupose.errors import ImuposeError
from imupose.formats.bundle import FRAME_KEYS, Bundle, write_npz
from imupose.formats.bundle_stream import BundleReader, open_bundle
from imupose.formats.estimate_file import check_unique_ids
from imupose.formats.npz_stream import NpzStreamWriter
from imupose.imu.reliability import segments_from_frame_ids
from imupose.io_safety import (
    OutputError,
    check_output,
    command_inputs,
    ensure_output_dir,
    remove_stale_temps,
    write_text,
)
from imupose.metrics import joint_errors
from imupose.pipelines.estimate import (
    EstimatePlan,
    estimate_frames,
    fuse_frames,
    plan_estimate,
)
from imupose.pipelines.methods import METHODS
from imupose.pipelines.reliability import vision_poses, weights_from_vision
from imupose.psm.api import PSMConfig, estimate_limb_lengths, triangulate_heatmaps
from imupose.temporal import TemporalConfig, TemporalReport, TemporalResult, temporal_stage

PARTIAL_SUFFIX = ".partial"
MANIFEST = "manifest.json"
FORMAT = "imupose estimate partial results, version 1"
# Default chunk: the frames whose heatmaps fill this many bytes (the fused heatmaps, PSM
# grids and decoded arrays of a chunk come on top, a small multiple).
HEATMAP_BUDGET_BYTES = 256 * 2 ** 20
# Keys of an estimate that have a frame axis (the others are written once).
ESTIMATE_FRAME_KEYS = ("poses_3d", "joints_2d", "confidence_2d", "drop_reason",
                      "limb_weights", "views_behind", "fused_heatmaps", "frame_ids")


def default_chunk_frames(heatmaps_shape: tuple[int, ...],
                         budget_bytes: int = HEATMAP_BUDGET_BYTES) -> int:
    """Frames per chunk whose float32 heatmaps ``(N, V, J, H, W)`` fit ``budget_bytes``."""
    per_frame = 4 * int(np.prod(heatmaps_shape[1:], dtype=np.int64))
    return max(1, int(budget_bytes) // max(per_frame, 1))


@dataclasses.dataclass
class ChunkedSummary:
    """What a chunked run found, summed over chunks (what the command's summary prints)."""

    num_frames: int
    num_joints: int
    method: str
    chunks: int = 0
    chunks_resumed: int = 0
    frames_resumed: int = 0  # frames of those chunks (not computed by this run)
    restarted: str | None = None  # why the partial results were discarded
    err_sum: float = 0.0
    err_count: int = 0
    has_gt: bool = False
    weights_low: int = 0
    weights_size: int = 0
    imu_missing: int = 0
    has_imu: bool = False
    drop_counts: np.ndarray = dataclasses.field(default_factory=lambda: reason_counts([]))
    dropped_frames: int = 0
    views_behind: int = 0
    smoothing: TemporalReport | None = None  # with the temporal stage (--smooth)
    raw_err_sum: float = 0.0  # ... the errors of the per-frame poses (poses_3d_raw)
    raw_err_count: int = 0

    @property
    def mpjpe(self) -> float | None:
        """MPJPE of ``poses_3d`` against the bundle's ``joints_3d`` (None without; NaN when
        no joint was estimated where the ground truth is known)."""
        if not self.has_gt:
            return None
        return self.err_sum / self.err_count if self.err_count else float("nan")

    @property
    def mpjpe_raw(self) -> float | None:
        """With the temporal stage: the MPJPE of the per-frame poses (else None)."""
        if not self.has_gt or self.smoothing is None:
            return None
        return self.raw_err_sum / self.raw_err_count if self.raw_err_count else float("nan")


def _accepts(fn: Callable, name: str) -> bool:
    return name in inspect.signature(fn).parameters


def _psm_config(options: dict) -> PSMConfig:
    """The PSM configuration a PSM method builds from its options."""
    names = {f.name for f in dataclasses.fields(PSMConfig)}
    base = options.get("config") or PSMConfig()
    return dataclasses.replace(base, **{k: v for k, v in options.items() if k in names})


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in sorted(value.items())}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return repr(value)


def input_identity(path: str | os.PathLike, reader: BundleReader) -> dict:
    """The input as the manifest records it: path, size, mtime and a hash of the zip
    directory (names, CRC-32s and sizes of every member)."""
    st = os.stat(path)
    return {"path": os.path.realpath(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
            "directory_sha256": reader.fingerprint()}


class PartialStore:
    """The partial folder of one output: the manifest and one ``.npz`` per finished
    chunk of each pass (``NAME.000003.npz``), each written atomically."""

    def __init__(self, folder: Path, manifest: dict, log: Callable[[str], None]) -> None:
        self.folder = folder
        self.restarted: str | None = None
        path = folder / MANIFEST
        if folder.exists() or folder.is_symlink():
            if not folder.is_dir() or folder.is_symlink():
                raise OutputError(folder, "the partial-results folder exists and is not a "
                                  "folder; remove it")
            old = self._read_manifest(path)
            if old is None:
                # killed while writing the manifest: only our dead temp files are there
                remove_stale_temps(folder)
                if any(folder.iterdir()):
                    raise OutputError(folder, "the partial-results folder exists without "
                                      f"an imupose {MANIFEST}; remove it or choose another "
                                      "output")
            elif old != manifest:
                changed = sorted(k for k in set(old) | set(manifest)
                                 if old.get(k) != manifest.get(k))
                self.restarted = " and ".join(changed)
                log(f"{folder}: the partial results there are of another "
                    f"{self.restarted}; starting over")
                self.clear()
        ensure_output_dir(folder)
        if self._read_manifest(path) != manifest:
            write_text(path, json.dumps(manifest, indent=1, sort_keys=True) + "\n")

    @staticmethod
    def _read_manifest(path: Path) -> dict | None:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) and data.get("format") == FORMAT else None

    def path(self, name: str, index: int) -> Path:
        return self.folder / f"{name}.{index:06d}.npz"

    def has(self, name: str, index: int) -> bool:
        return self.path(name, index).is_file()

    def save(self, name: str, index: int, arrays: dict[str, np.ndarray]) -> None:
        write_npz(self.path(name, index), arrays)

    def load(self, name: str, index: int, keys=None) -> dict[str, np.ndarray]:
        p = self.path(name, index)
        try:
            with np.load(p, allow_pickle=False) as f:
                return {k: f[k] for k in f.files if keys is None or k in keys}
        except Exception as e:  # a file of ours that is broken: say which, redo it
            with contextlib.suppress(OSError):
                p.unlink()
            raise ImuposeError(f"{p}: unreadable partial result ({type(e).__name__}); it "
                               "was removed, run the command again to redo that chunk") from None

    def _ours(self):
        for p in self.folder.iterdir():
            if p.name == MANIFEST or (p.suffix == ".npz" and p.name.count(".") == 2):
                yield p

    def clear(self) -> None:
        for p in list(self._ours()):
            if p.name != MANIFEST:
                with contextlib.suppress(OSError):
                    p.unlink()

    def remove(self) -> None:
        """Delete our files and the folder (left in place if anything else is in it)."""
        for p in list(self._ours()):
            with contextlib.suppress(OSError):
                p.unlink()
        with contextlib.suppress(OSError):
            self.folder.rmdir()


class _Run:
    """The passes of one chunked session (module doc)."""

    def __init__(self, reader: BundleReader, store: PartialStore, chunk_frames: int,
                 progress: bool, timings: dict[str, float]) -> None:
        self.reader, self.store, self.F = reader, store, chunk_frames
        self.starts = list(reader.chunk_starts(chunk_frames))
        self.progress, self.timings = progress, timings

    def _chunks(self, todo):
        it = self.reader.chunks(self.F, select=todo)
        while True:
            tic = time.perf_counter()
            try:
                start, chunk = next(it)
            except StopIteration:
                return
            finally:
                self._add("reading", time.perf_counter() - tic)
            yield start // self.F, start, chunk
            del chunk  # before the next chunk is read: one chunk in memory, not two

    def _add(self, stage: str, seconds: float) -> None:
        self.timings[stage] = self.timings.get(stage, 0.0) + seconds

    def run_pass(self, name: str, desc: str, stage: str | None,
                 compute: Callable[[int, int, Bundle], dict]) -> None:
        """``compute(index, start, chunk) -> arrays`` for every chunk without a file of
        pass ``name`` (``stage``: where its seconds count; None: compute counts itself)."""
        todo = [i for i in range(len(self.starts)) if not self.store.has(name, i)]
        N = self.reader.num_frames
        left = sum(min(self.F, N - self.starts[i]) for i in todo)
        with tqdm(total=N, initial=N - left, desc=desc, unit="frame",
                  disable=not self.progress) as bar:
            for index, start, chunk in self._chunks(todo):
                tic = time.perf_counter()
                arrays = compute(index, start, chunk)
                if stage is not None:
                    self._add(stage, time.perf_counter() - tic)
                tic = time.perf_counter()
                self.store.save(name, index, arrays)
                self._add("writing", time.perf_counter() - tic)
                after_chunk(name, index)
                bar.update(chunk.num_frames)
                del chunk, arrays  # (the loop variable would hold it during the next read)

    def gather(self, name: str, key: str) -> np.ndarray:
        """Key ``key`` of pass ``name`` over all chunks, concatenated (small arrays)."""
        return np.concatenate([self.store.load(name, i, (key,))[key]
                               for i in range(len(self.starts))])


def after_chunk(name: str, index: int) -> None:
    """Called after each chunk of each pass is saved (a hook for tests: raising here
    is a kill between two chunks)."""


def estimate_chunked(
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
) -> tuple[ChunkedSummary, dict[str, float]]:
    """Estimate the poses of the bundle at ``bundle_path`` chunk by chunk and write them to
    ``output`` (module doc); arguments as :func:`imupose.pipelines.session.estimate_file`.

    Args:
        chunk_frames: frames per chunk (None: :func:`default_chunk_frames`).
        log: receives one-line notes (resuming, starting over); default: none.
        smooth: the temporal stage, after the chunks' per-frame poses (module doc).
    Returns:
        The :class:`ChunkedSummary` and the seconds per stage.
    """
    log = log or (lambda text: None)
    final = check_output(output, inputs=[bundle_path])
    timings: dict[str, float] = {}
    tic = time.perf_counter()
    with open_bundle(bundle_path) as reader, command_inputs(bundle_path):
        N = reader.num_frames
        F = default_chunk_frames(reader.shapes["heatmaps"]) if not chunk_frames \
            else int(chunk_frames)
        if F < 1:
            raise ImuposeError(f"--chunk-frames: expected an integer >= 1, got {chunk_frames}")
        F = min(F, N)
        template = reader.read(0, 1)  # the static keys, validated, and the first frame
        timings["reading"] = time.perf_counter() - tic
        plan = plan_estimate(method, template.limb_dirs is not None, fuse, None,
                             fuse_options, reliability, options)
        if "frame_ids" in reader.shapes:
            check_unique_ids(None, "frame_ids", reader.read_key("frame_ids"))
        settings = {"method": method, "fuse": bool(fuse), "reliability": bool(reliability),
                    "options": _jsonable(dict(options or {})),
                    "fuse_options": _jsonable(dict(fuse_options or {})),
                    "chunk_frames": F}
        manifest = {"format": FORMAT, "input": input_identity(bundle_path, reader),
                    "settings": settings}
        store = PartialStore(final.with_name(final.name + PARTIAL_SUFFIX), manifest, log)
        run = _Run(reader, store, F, progress, timings)
        summary = ChunkedSummary(N, template.num_joints, plan.name, len(run.starts),
                                 restarted=store.restarted)
        done = sum(store.has("chunk", i) for i in range(len(run.starts)))
        summary.chunks_resumed = done
        summary.frames_resumed = sum(min(F, N - s) for i, s in enumerate(run.starts)
                                     if store.has("chunk", i))
        if done:
            log(f"{store.folder}: resuming, {done} of {len(run.starts)} chunks already done")
        _passes(run, plan, template)
        smoothed = None
        if smooth is not None:
            tic = time.perf_counter()
            ids = reader.read_key("frame_ids") if "frame_ids" in reader.shapes else None
            smoothed = temporal_stage(run.gather("chunk", "poses_3d"), template.skeleton,
                                      smooth, segments_from_frame_ids(ids, N), chunk_frames=F)
            summary.smoothing = smoothed.report
            run._add("temporal", time.perf_counter() - tic)
        tic = time.perf_counter()
        _assemble(run, final, summary, bundle_path, template, smoothed)
        run._add("writing", time.perf_counter() - tic)
    store.remove()
    return summary, timings


def _passes(run: _Run, plan: EstimatePlan, template: Bundle) -> None:
    """The global passes (limb lengths, reliability, fusion first when needed), then the
    chunk results (module doc)."""
    options = plan.options
    psm_config = _psm_config(options)
    threshold = psm_config.ransac_threshold_px

    def tri_raw(index, start, chunk):  # what estimate_psm triangulates for its lengths
        return {"tri": triangulate_heatmaps(chunk.heatmaps, chunk.rig,
                                            chunk.heatmap_from_image, threshold)}

    def lengths(name: str) -> np.ndarray:
        return estimate_limb_lengths(run.gather(name, "tri"), template.skeleton)

    weights = None
    if plan.needs_weights:
        source = options.get("reliability_source", "psm")
        raw_lengths = template.limb_lengths_mm
        if source == "psm" and raw_lengths is None:
            run.run_pass("tri_raw", "reliability: triangulation", "reliability",
                         tri_raw)
            raw_lengths = lengths("tri_raw")

        def vision(index, start, chunk):
            return {"poses": vision_poses(chunk, source, psm_config, None,
                                          options.get("device"), False, raw_lengths)}

        run.run_pass("vision", "reliability: vision-only pass", "reliability", vision)
        tic = time.perf_counter()
        limb_dirs = np.asarray(run.reader.read_key("limb_dirs"), dtype=np.float64)
        ids = run.reader.read_key("frame_ids") if "frame_ids" in run.reader.shapes else None
        weights = weights_from_vision(limb_dirs, run.gather("vision", "poses"),
                                      template.imu_limb_indices, ids)
        del limb_dirs
        run._add("reliability", time.perf_counter() - tic)

    fn = METHODS[plan.method]
    extra = {}
    needs_lengths = (_accepts(fn, "limb_lengths") and options.get("limb_lengths") is None
                     and options.get("limb_lengths_file") is None
                     and template.limb_lengths_mm is None)
    fused_first = plan.fuse and needs_lengths
    if fused_first:  # the lengths come from the fused heatmaps of all frames

        def fuse(index, start, chunk):
            w = None if weights is None else weights[start:start + chunk.num_frames]
            est_timings: dict[str, float] = {}
            fused = fuse_frames(chunk, plan, w, est_timings)
            run._add("fusion", est_timings.get("fusion", 0.0))
            t0 = time.perf_counter()
            out = {"fused": fused, "tri": triangulate_heatmaps(
                fused, chunk.rig, chunk.heatmap_from_image, threshold)}
            run._add("method", time.perf_counter() - t0)
            return out

        run.run_pass("fused", "fusion", None, fuse)
    if needs_lengths:
        name = "fused" if fused_first else "tri_raw"
        if not fused_first:
            run.run_pass("tri_raw", "triangulation (limb lengths)", "method",
                         tri_raw)
        tic = time.perf_counter()
        extra["limb_lengths"] = lengths(name)
        run._add("method", time.perf_counter() - tic)

    def final(index, start, chunk):
        w = None if weights is None else weights[start:start + chunk.num_frames]
        fused = run.store.load("fused", index, ("fused",))["fused"] if fused_first else None
        est_timings: dict[str, float] = {}
        est = estimate_frames(chunk, plan, w, False, est_timings, fused=fused, **extra)
        for k, v in est_timings.items():
            run._add(k, v)
        arrays = {k: v for k, v in est.to_arrays().items() if k in ESTIMATE_FRAME_KEYS}
        arrays.update(_chunk_stats(est, chunk, plan))
        return arrays

    run.run_pass("chunk", "estimate", None, final)


def _chunk_stats(est, chunk: Bundle, plan: EstimatePlan) -> dict[str, np.ndarray]:
    """The numbers of the command's summary line for one chunk (summed at the end)."""
    stats = {"stat_drops": reason_counts(est.drop_reason),
             "stat_dropped_frames": np.array((est.drop_reason != ESTIMATED).all(-1).sum())}
    if chunk.joints_3d is not None:
        e = joint_errors(est.poses_3d, chunk.joints_3d)
        ok = np.isfinite(e)
        stats["stat_err"] = np.array([e[ok].sum(), ok.sum()], dtype=np.float64)
    if est.limb_weights is not None:
        stats["stat_weights"] = np.array([(est.limb_weights < 0.5).sum(),
                                          est.limb_weights.size])
    if chunk.limb_dirs is not None:
        stats["stat_imu_missing"] = np.array(np.isnan(chunk.limb_dirs).any(-1).sum())
    if est.views_behind is not None:
        stats["stat_behind"] = np.array(est.views_behind.sum())
    return stats


def _assemble(run: _Run, final: Path, summary: ChunkedSummary, bundle_path,
              template: Bundle, smoothed: TemporalResult | None = None) -> None:
    """Write the output from the chunk files, key by key (module doc); with ``smoothed``,
    its poses are ``poses_3d`` and the chunks' go to ``poses_3d_raw``."""
    store, n_chunks = run.store, len(run.starts)
    shapes: dict[str, tuple] = {}
    present = set()
    for i in range(n_chunks):
        with np.load(store.path("chunk", i), allow_pickle=False) as f:
            present |= set(f.files)
            for k in f.files:
                if k.startswith("stat_"):
                    _add_stat(summary, k, f[k])
                elif k not in shapes:
                    shapes[k] = (f[k].shape[1:], f[k].dtype) if k != "views_behind" else None
    summary.has_gt = "stat_err" in present
    summary.has_imu = template.limb_dirs is not None
    if summary.views_behind:
        shapes["views_behind"] = ((template.num_views, template.num_joints), np.dtype(bool))
    else:
        shapes.pop("views_behind", None)
    order = [k for k in ESTIMATE_FRAME_KEYS if k in shapes]

    def blocks(key, tail, dtype):
        for i in range(n_chunks):
            part = store.load("chunk", i, (key,))
            n = min(run.F, run.reader.num_frames - run.starts[i])
            yield part[key] if key in part else np.zeros((n, *tail), dtype)

    def rows(a):
        for s in run.starts:
            yield a[s:s + run.F]

    sk = template.skeleton
    N = run.reader.num_frames
    if smoothed is not None:  # the chunks' errors were those of the per-frame poses
        summary.raw_err_sum, summary.raw_err_count = summary.err_sum, summary.err_count
        if summary.has_gt:
            e = joint_errors(smoothed.poses, run.reader.read_key("joints_3d"))
            ok = np.isfinite(e)
            summary.err_sum, summary.err_count = float(e[ok].sum()), int(ok.sum())
    with NpzStreamWriter(final, inputs=[bundle_path]) as w:
        for key in order:
            tail, dtype = shapes[key]
            if key == "poses_3d" and smoothed is not None:
                w.add_rows(key, (N, *tail), dtype, rows(smoothed.poses))
                w.add_rows("poses_3d_raw", (N, *tail), dtype, blocks(key, tail, dtype))
                w.add_rows("smooth_status", smoothed.status.shape, np.int8,
                           rows(smoothed.status))
            else:
                w.add_rows(key, (N, *tail), dtype, blocks(key, tail, dtype))
        w.add("skeleton", np.array(sk.name))
        w.add("method", np.array(summary.method))
        w.add("joint_names", np.array(sk.joint_names))
        w.add("parents", np.array(sk.parents, dtype=np.int64))


def _add_stat(summary: ChunkedSummary, key: str, value: np.ndarray) -> None:
    if key == "stat_drops":
        summary.drop_counts = summary.drop_counts + value
    elif key == "stat_dropped_frames":
        summary.dropped_frames += int(value)
    elif key == "stat_err":
        summary.err_sum += float(value[0])
        summary.err_count += int(value[1])
    elif key == "stat_weights":
        summary.weights_low += int(value[0])
        summary.weights_size += int(value[1])
    elif key == "stat_imu_missing":
        summary.imu_missing += int(value)
    elif key == "stat_behind":
        summary.views_behind += int(value)


__all__ = ["ChunkedSummary", "FRAME_KEYS", "PartialStore", "default_chunk_frames",
           "estimate_chunked"]
