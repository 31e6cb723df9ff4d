r"""The calibration jobs behind ``imupose calibrate``: sources in, cameras + report out.

* :func:`run_intrinsics`: per camera source, detect the board in every ``step``-th frame,
  keep the views that cover the image best (:func:`~imupose.calibrate.intrinsics.select_views`)
  and calibrate (:func:`~imupose.calibrate.intrinsics.calibrate_intrinsics`).
* :func:`run_board_extrinsics`: intrinsics fixed; instant ``f`` is frame ``f + offset[v]``
  of camera ``v``; detect the board at every ``step``-th instant in every camera, then
  :func:`~imupose.calibrate.extrinsics_board.extrinsics_from_board`.
* :func:`run_person_extrinsics`: intrinsics fixed; 2D keypoints of every frame of every
  video from a detection backend (:mod:`imupose.detect`), aligned by the offsets, then
  :func:`~imupose.calibrate.person.extrinsics_from_person`.
* :func:`write_outputs`: the calibration file (TOML or JSON by extension), a JSON report of
  the per-camera (and, for intrinsics, per-view) reprojection errors, and the figures.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from imupose.calibrate.board import Board, detect_board
from imupose.calibrate.errors import CalibrationError
from imupose.calibrate.extrinsics_board import BoardExtrinsics, extrinsics_from_board
from imupose.calibrate.intrinsics import (
    IntrinsicsResult,
    calibrate_intrinsics,
    select_views,
)
from imupose.calibrate.sources import Source, iter_frames
from imupose.errors import ImuposeError
from imupose.geometry.camera import Camera
from imupose.io_safety import write_text

# A video is sampled so that at most this many frames are examined for the board.
MAX_EXAMINED_FRAMES = 200


def default_step(n_frames: int, limit: int = MAX_EXAMINED_FRAMES) -> int:
    return max(1, int(np.ceil(n_frames / limit)))


def _detect_source(board: Board, source: Source, indices: list[int] | None, step: int,
                   progress: bool):
    dets, labels, found_idx, size = {}, {}, [], None
    frames = iter_frames(source, step=step, indices=indices)
    for i, label, grey in tqdm(frames, desc=f"board {source.name}", unit="frame",
                               disable=not progress, leave=False):
        size = size or (grey.shape[1], grey.shape[0])
        if (grey.shape[1], grey.shape[0]) != size:
            raise CalibrationError(f"camera {source.name}: {label} is {grey.shape[1]}x"
                                   f"{grey.shape[0]}, the first frame {size[0]}x{size[1]}; "
                                   "one camera's frames must share one size")
        dets[i] = detect_board(grey, board)
        labels[i] = label
        if dets[i] is not None:
            found_idx.append(i)
    if size is None:
        raise CalibrationError(f"camera {source.name}: no frame could be read from "
                               f"{source.path}")
    return dets, labels, size


def run_intrinsics(board: Board, sources: list[Source], *, max_views: int = 40,
                   step: int | None = None, fix_k3: bool = True, min_views: int = 3,
                   progress: bool = True) -> list[IntrinsicsResult]:
    """One :class:`IntrinsicsResult` per source (see the module doc)."""
    results = []
    for src in sources:
        s = step or (default_step(src.num_frames()) if src.kind == "video" else 1)
        dets, labels, size = _detect_source(board, src, None, s, progress)
        order = sorted(dets)
        det_list = [dets[i] for i in order]
        chosen = set(select_views(det_list, size, max_views))
        kept = [d if k in chosen else None for k, d in enumerate(det_list)]
        res = calibrate_intrinsics(board, kept, size, [labels[i] for i in order],
                                   name=src.name, fix_k3=fix_k3, min_views=min_views)
        res.status = ["not selected" if det_list[k] is not None and k not in chosen else st
                      for k, st in enumerate(res.status)]
        res.detections = det_list
        results.append(res)
    return results


def intrinsics_cameras(results: list[IntrinsicsResult]) -> list[Camera]:
    """Cameras with the calibrated intrinsics and identity extrinsics (R = I, t = 0)."""
    return [Camera(r.K, r.dist, np.eye(3), np.zeros(3), r.image_size, r.name) for r in results]


def _check_offsets(offsets, V: int) -> np.ndarray:
    if offsets is None:
        return np.zeros(V, dtype=np.int64)
    off = np.asarray(offsets, dtype=np.int64)
    if off.shape != (V,):
        raise ImuposeError(f"--offsets: expected {V} integers (one per camera), got "
                           f"{list(np.atleast_1d(offsets))}")
    return off


def match_sources(cameras: list[Camera], sources: list[Source]) -> list[Camera]:
    """The intrinsics camera of each source: by name (a camera name inside the source's
    name, longest match), else by order (as many sources as cameras)."""
    names = [c.name for c in cameras]
    picks = []
    for s in sources:
        hits = sorted((i for i, n in enumerate(names) if n and n.lower() in s.name.lower()),
                      key=lambda i: -len(names[i]))
        picks.append(hits[0] if hits else None)
    if all(p is not None for p in picks) and len(set(picks)) == len(picks):
        return [cameras[p] for p in picks]
    if len(sources) != len(cameras):
        raise ImuposeError(
            f"{len(sources)} inputs for {len(cameras)} calibrated cameras ({', '.join(names)}):"
            " name each input after its camera (e.g. cam01.mp4, folder cam01/) or give one "
            "input per camera, in the calibration's order")
    return list(cameras)


def run_board_extrinsics(board: Board, cameras: list[Camera], sources: list[Source], *,
                         offsets=None, step: int | None = None, world: str = "board",
                         progress: bool = True) -> tuple[list[Camera], BoardExtrinsics]:
    """Cameras (intrinsics kept, extrinsics calibrated) and the board result."""
    V = len(sources)
    if V < 2:
        raise CalibrationError(f"extrinsics need at least 2 cameras, got {V} input(s)")
    cams = match_sources(cameras, sources)
    off = _check_offsets(offsets, V)
    n = [src.num_frames() for src in sources]
    T = min(n[v] - off[v] for v in range(V))
    if T < 1:
        raise CalibrationError("no instant has a frame in every camera with these offsets: "
                               + ", ".join(f"{s.name} {k} frames, offset {o}"
                                           for s, k, o in zip(sources, n, off)))
    s = step or default_step(T)
    instants = list(range(max(0, -int(off.min())), T, s))
    detections = []
    for v, src in enumerate(sources):
        dets, _, size = _detect_source(board, src, [f + int(off[v]) for f in instants], 1,
                                       progress)
        if tuple(size) != tuple(cams[v].image_size):
            raise CalibrationError(f"camera {cams[v].name}: frames are {size[0]}x{size[1]}, its "
                                   f"intrinsics are for {cams[v].image_size[0]}x"
                                   f"{cams[v].image_size[1]}")
        detections.append([dets.get(f + int(off[v])) for f in instants])
    K = np.stack([c.K for c in cams])
    dist = np.stack([c.dist for c in cams])
    res = extrinsics_from_board(board, detections, K, dist, [c.name for c in cams], world=world)
    res.info["instants"] = instants
    out = [Camera(c.K, c.dist, res.R[v], res.t[v], c.image_size, c.name)
           for v, c in enumerate(cams)]
    return out, res


def run_person_extrinsics(cameras: list[Camera], videos: list[str], *, offsets=None,
                          backend: str = "mediapipe", backend_options: dict | None = None,
                          height_mm: float | None = None,
                          limb_lengths_mm: dict | None = None, max_frames: int | None = None,
                          max_lag: int = 10, progress: bool = True, **options):
    """Cameras (intrinsics kept) calibrated from the person in ``videos``, the
    :class:`~imupose.calibrate.person.PersonCalibration` and an info dict (offsets used).

    ``offsets`` (frame ``f`` of video 0 is frame ``f + offsets[v]`` of video ``v``): when
    ``None``, the lag (up to ``max_lag``) at which each video's keypoints best fit one
    epipolar geometry with video 0
    (:func:`~imupose.calibrate.person_sync.offsets_from_essential`; intrinsics only)."""
    from imupose.calibrate.person import extrinsics_from_person
    from imupose.calibrate.person_sync import offsets_from_essential
    from imupose.detect.base import make_backend
    from imupose.video.io import probe_video
    from imupose.video.pipeline import detect_video
    from imupose.video.sync import aligned_frames

    srcs = [Source(Path(v).name.split(".")[0], "video", [Path(v)]) for v in videos]
    if len(srcs) < 2:
        raise CalibrationError(f"extrinsics need at least 2 videos, got {len(srcs)}")
    cams = match_sources(cameras, srcs)
    V = len(cams)
    off = None if offsets is None else _check_offsets(offsets, V)
    infos = [probe_video(v) for v in videos]
    for cam, info in zip(cams, infos):
        gap = np.abs(np.subtract(info.size, cam.image_size))
        if np.any(gap >= 16):  # codecs pad to multiples of 16 (see imupose.video.io)
            raise CalibrationError(f"camera {cam.name}: {info.path} is {info.size[0]}x"
                                   f"{info.size[1]}, its intrinsics are for "
                                   f"{cam.image_size[0]}x{cam.image_size[1]}")
    backend_options = backend_options or {}
    bk = make_backend(backend, **backend_options)
    try:
        views = []
        for v, path in enumerate(videos):
            if v > 0:
                bk.close()
                bk = make_backend(backend, **backend_options)  # fresh tracking per view
            n = infos[v].num_frames if max_frames is None else min(max_frames,
                                                                  infos[v].num_frames)
            views.append(detect_video(path, bk, n, progress))
    finally:
        bk.close()
    skeleton = bk.skeleton
    sync_note = "given"
    K = np.stack([c.K for c in cams])
    dist = np.stack([c.dist for c in cams])
    if off is None:  # no extrinsics yet: the lag whose keypoints fit one epipolar geometry
        off, _ = offsets_from_essential([d.joints_2d for d in views],
                                        [d.confidence for d in views], K, dist,
                                        max_lag=max_lag)
        off = np.asarray(off, dtype=np.int64)
        sync_note = "estimated from the keypoints: essential-matrix fit"
    frames = aligned_frames(off - off[0], [len(d.joints_2d) for d in views])  # (N, V)
    if len(frames) == 0:
        raise CalibrationError("no instant has a frame in every video with these offsets")
    pts = np.stack([d.joints_2d[frames[:, v]] for v, d in enumerate(views)])  # (V, N, J, 2)
    sc = np.stack([d.confidence[frames[:, v]] for v, d in enumerate(views)])  # (V, N, J)
    sizes = np.array([c.image_size for c in cams])
    res = extrinsics_from_person(pts, sc, K, dist, sizes, skeleton=skeleton,
                                 height_mm=height_mm, limb_lengths_mm=limb_lengths_mm,
                                 names=[c.name for c in cams], progress=progress, **options)
    out = [Camera(c.K, c.dist, res.R[v], res.t[v], c.image_size, c.name)
           for v, c in enumerate(cams)]
    min_score = options.get("min_score", 0.5)
    errors = []
    for v, c in enumerate(out):  # reprojection of the calibrated person, per camera
        proj = c.project(res.points_3d)  # (N, J, 2)
        ok = (sc[v] >= min_score) & np.isfinite(pts[v]).all(-1) & np.isfinite(proj).all(-1)
        errors.append(np.linalg.norm(proj - pts[v], axis=-1)[ok])
    info = {"offsets": [int(o) for o in off - off[0]], "offsets_source": sync_note,
            "errors_px": errors,
            "instants": int(len(frames)), "backend": backend, "skeleton": skeleton.name}
    return out, res, info


# --------------------------------------------------------------------------- outputs


def write_calibration(path: str | os.PathLike, cameras: list[Camera], units: str = "m",
                      metadata: dict | None = None) -> Path:
    """``.toml`` -> calibration TOML (translation in ``units``), ``.json`` -> imupose rig."""
    from imupose.formats.calibration.anipose_toml import write_calib_toml
    from imupose.formats.calibration.rig_json import save_rig

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return write_calib_toml(path, cameras, units=units, metadata=metadata)
    if suffix == ".json":
        save_rig(path, cameras)
        return path
    raise ImuposeError(f"{path}: expected an output ending in .toml (anipose / Pose2Sim / "
                       "FreeMoCap layout) or .json (imupose rig)")


def _json_safe(x):
    if isinstance(x, np.ndarray):
        return [_json_safe(v) for v in x.tolist()]
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float | np.floating):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_report(path: Path, doc: dict) -> Path:
    return write_text(path, json.dumps(_json_safe(doc), indent=1) + "\n")


def report_paths(output: str | os.PathLike, report_dir: str | os.PathLike | None
                 ) -> tuple[Path, str]:
    """The folder for the report and figures (``report_dir`` or the output's folder) and
    the file-name stem they start with (the output's stem)."""
    out = Path(output)
    folder = Path(report_dir) if report_dir is not None else out.parent
    folder.mkdir(parents=True, exist_ok=True)
    return folder, out.stem
