r"""Raw IMU recordings in the video pipeline: clock, calibration and reliability from video.

``imupose video CALIB VIDEOS... --imu-raw FILE...`` runs, on top of :mod:`.pipeline`:

1. a vision-only pass (PSM) of the videos: the poses that every later step compares with;
2. the IMU clock against the video clock (:func:`imupose.imu.time_alignment.
   align_imu_clock`: offset from the limbs' swing speeds, then offset and drift from the
   directions segment by segment, alternated with step 4:
   :func:`~imupose.imu.time_alignment.refine_clock_with_calibration`, the drift kept
   where it is significant), or the offset given (``--imu-offset``, drift 0);
3. the readings slerped onto each synchronised video instant
   (:func:`imupose.imu.resample.resample_quats`; gaps of more than a few samples = NaN);
4. the calibration from video (:func:`imupose.imu.calibration_from_video.
   calibrate_with_heading_drift`: one IMU-global-to-world heading per sensor and each
   sensor's limb axis, with the heading tracked over the clip by the state-space
   smoother of :mod:`imupose.imu.heading_smoother`), or one read from
   ``--imu-calibration FILE`` when that file exists (written there otherwise), whose
   heading is then tracked on this clip;
5. the calibrated world limb directions and their reliability against the vision pass
   (:mod:`imupose.imu.reliability`);
6. ORPSM (and ORN fusion with ``--fuse``) with those directions and weights.

The IMU calibration file (JSON)::

    {"format": "imupose-imu-calibration", "version": 1,
     "sensors": [{"name": str, "limb": [parent, child], "world_from_global": 3x3,
                  "limb_axis_in_sensor": [x, y, z]}, ...]}
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace

import numpy as np

from imupose.errors import ImuposeError, InputFileError
from imupose.formats.imu.recording import ImuRecording
from imupose.imu.calibration_from_video import (
    VideoCalibration,
    VideoCalibrationConfig,
    calibrate_with_heading_drift,
    calibration_sensitivity,
    limb_dirs_from_poses,
    track_heading,
    vector_angle_deg,
)
from imupose.imu.heading_smoother import HeadingSmoothing
from imupose.imu.resample import default_max_gap_s, resample_quats
from imupose.imu.time_alignment import (
    AlignmentConfig,
    ClockAlignment,
    DriftConfig,
    align_imu_clock,
    refine_clock_with_calibration,
)
from imupose.metrics import mpjpe

CALIBRATION_FORMAT = "imupose-imu-calibration"
# Total Capture-like suits: one global frame per sensor, gravity-referenced (heading only).
DEFAULT_CALIBRATION = VideoCalibrationConfig(shared_global=False, global_dof="heading")


@dataclass(frozen=True)
class ImuRawConfig:
    """Settings of :func:`imu_from_raw`.

    Attributes:
        offset_s: the IMU clock reading at video time 0, when known (skips estimation).
        drift_ppm: the drift used with a given ``offset_s``.
        alignment: clock estimation settings.
        calibration: calibration-from-video settings.
        heading_smoothing: the heading tracking's state-space priors
            (:mod:`imupose.imu.heading_smoother`); None: a sliding window of
            ``heading_window`` frames instead.
        heading_window: frames of the sliding window (only without ``heading_smoothing``).
        max_missing: a gap of more missing samples than this becomes NaN.
        refine_rounds: rounds of clock refinement against the calibration (offset and
            drift from the directions, segment by segment, alternating with the
            calibration; :func:`~imupose.imu.time_alignment.
            refine_clock_with_calibration`) after the speed-based estimate.
        refine_max_rounds: after ``refine_rounds``, rounds go on while the last one moved
            the clock (at the clip's middle) by more than ``refine_tol_frames`` video
            frames, up to this many in all: each round searches within a few frames, so an
            offset that starts a frame off (the joint correlation's grid) needs more.
        refine_tol_frames: see ``refine_max_rounds``.
        drift: the segments and the significance test of that refinement.
    """

    offset_s: float | None = None
    drift_ppm: float = 0.0
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    calibration: VideoCalibrationConfig = DEFAULT_CALIBRATION
    heading_smoothing: HeadingSmoothing | None = field(default_factory=HeadingSmoothing)
    heading_window: int = 61
    max_missing: int = 3
    refine_rounds: int = 2
    refine_max_rounds: int = 8
    refine_tol_frames: float = 0.05
    drift: DriftConfig = field(default_factory=DriftConfig)


@dataclass
class ImuRawResult:
    """The IMU stages' output for ``N`` instants and the ``L`` IMU limbs.

    Attributes:
        sensors: ``L`` sensor names (None: the limb has no sensor).
        clock: the clock (estimated, or the given offset with ``used`` all True).
        clock_estimated: False when the offset was given.
        calibration: the calibration of the limbs that have a sensor (``L'`` rows).
        calibration_source: ``"video"`` or the file it was read from.
        world_from_global: ``(N, L, 3, 3)`` tracked heading per instant (NaN: no sensor).
        sensor_quats: ``(N, L, 4)`` readings at the instants (NaN: none).
        limb_dirs: ``(N, L, 3)`` calibrated world limb directions (NaN: none).
        residual_frames_deg: ``(N, L)`` angle between ``limb_dirs`` and the vision pass's
            limb directions at each instant (NaN: either missing).
        residual_deg: ``(L,)`` its median over the instants.
        heading_bound_deg: ``(L,)`` how far a lasting vision error of the residual's size
            can move the sensor's heading (:func:`~imupose.imu.calibration_from_video.
            calibration_sensitivity` x ``residual_deg``; NaN: no sensor or undetermined).
        axis_bound_deg: ``(L,)`` the same for its limb axis.
        notes: what was dropped and why.
    """

    sensors: tuple[str | None, ...]
    clock: ClockAlignment
    clock_estimated: bool
    calibration: VideoCalibration
    calibration_source: str
    world_from_global: np.ndarray
    sensor_quats: np.ndarray
    limb_dirs: np.ndarray
    residual_frames_deg: np.ndarray
    residual_deg: np.ndarray
    heading_bound_deg: np.ndarray
    axis_bound_deg: np.ndarray
    notes: list[str] = field(default_factory=list)


# A calibration whose heading a lasting vision error of its residual's size could move by
# more than this is named in the notes (the seven rendered held-out takes of
# benchmarks/imu_session_video.py: the 33 sensors under it were all within 10.6 deg of the
# true heading; the 23 over it 0.5-64 deg: a flag for the doubtful, not only the wrong).
DOUBTFUL_BOUND_DEG = 20.0
# sensitivity above which the limb's own motion is the reason (it barely turns)
STILL_LIMB_FACTOR = 6.0

# --------------------------------------------------------------------------- calibration file


def save_imu_calibration(path: str | os.PathLike, sensors, limbs, calibration: VideoCalibration
                         ) -> None:
    """Write the calibration of the named sensors (module doc), atomically."""
    from imupose.io_safety import write_text

    entries = [{"name": s, "limb": list(limb), "world_from_global": G.tolist(),
                "limb_axis_in_sensor": a.tolist()}
               for s, limb, G, a in zip(sensors, limbs, calibration.world_from_global,
                                        calibration.limb_axis_in_sensor, strict=True)]
    doc = {"format": CALIBRATION_FORMAT, "version": 1, "sensors": entries}
    write_text(path, json.dumps(doc, indent=1) + "\n")


def load_imu_calibration(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read a calibration file: sensor name -> (world_from_global (3, 3), axis (3,)).

    Raises:
        InputFileError: naming the file and the field on anything malformed.
    """
    from imupose.formats.calibration._checks import as_array, get, load_json

    doc = load_json(path)
    if not isinstance(doc, dict) or doc.get("format") != CALIBRATION_FORMAT:
        raise InputFileError(path, "format", repr(CALIBRATION_FORMAT),
                             repr(doc.get("format") if isinstance(doc, dict) else doc))
    if doc.get("version") != 1:
        raise InputFileError(path, "version", "1", repr(doc.get("version")))
    entries = get(doc, "sensors", path, "sensors")
    if not isinstance(entries, list) or not entries:
        raise InputFileError(path, "sensors", "a non-empty list", entries)
    out = {}
    for i, e in enumerate(entries):
        where = f"sensors[{i}]"
        if not isinstance(e, dict) or not isinstance(e.get("name"), str):
            raise InputFileError(path, f"{where}.name", "a sensor name", e)
        G = as_array(get(e, "world_from_global", path, f"{where}.world_from_global"), (3, 3),
                     path, f"{where}.world_from_global")
        a = as_array(get(e, "limb_axis_in_sensor", path, f"{where}.limb_axis_in_sensor"),
                     (3,), path, f"{where}.limb_axis_in_sensor")
        if not np.allclose(G.T @ G, np.eye(3), atol=1e-6) or np.linalg.det(G) < 0:
            raise InputFileError(path, f"{where}.world_from_global", "a rotation matrix",
                                 "not orthonormal")
        if not np.linalg.norm(a) > 0:
            raise InputFileError(path, f"{where}.limb_axis_in_sensor", "a non-zero vector", a)
        out[e["name"]] = (G, a / np.linalg.norm(a))
    return out


# --------------------------------------------------------------------------- the stages


def imu_from_raw(
    recording: ImuRecording,
    columns: np.ndarray,
    vision_poses: np.ndarray,
    frame_times_s: np.ndarray,
    imu_limbs: np.ndarray,
    config: ImuRawConfig | None = None,
    calibration: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> ImuRawResult:
    """Steps 2-5 of the module doc.

    Args:
        recording: the raw recording (IMU clock).
        columns: ``(L,)`` the recording's sensor column of each IMU limb, -1 where none.
        vision_poses: ``(N, J, 3)`` vision-only poses (mm, NaN = missing).
        frame_times_s: ``(N,)`` video-clock seconds of the instants.
        imu_limbs: ``(L, 2)`` joint indices (parent, child) of the IMU limbs.
        calibration: a loaded calibration file (:func:`load_imu_calibration`), else None.
    """
    config = config or ImuRawConfig()
    columns = np.asarray(columns, dtype=np.int64)
    L = len(columns)
    has = np.flatnonzero(columns >= 0)
    if len(has) == 0:
        raise ImuposeError("no IMU limb has a sensor of the recording")
    names = tuple(recording.sensors[c] if c >= 0 else None for c in columns)
    notes: list[str] = []
    times = np.asarray(frame_times_s, dtype=np.float64)
    vision = limb_dirs_from_poses(vision_poses, imu_limbs)  # (N, L, 3)
    q_raw = recording.quat_wxyz[:, columns[has]]  # (T, L', 4)

    if config.offset_s is None:
        clock = align_imu_clock(times, vision[:, has], recording.times_s, q_raw,
                                config.alignment)
        if not np.isfinite(clock.offset_s):
            raise ImuposeError("the IMU clock could not be aligned to the video: "
                               + "; ".join(clock.notes) + " (give --imu-offset SECONDS)")
        notes += [n.replace("sensor ", "IMU sensor ") for n in clock.notes]
    else:
        n = len(has)
        clock = ClockAlignment(float(config.offset_s), 1e-6 * config.drift_ppm,
                               np.full(n, float(config.offset_s)), np.full(n, np.nan),
                               np.ones(n, bool), np.full((n, 3), np.nan), np.nan)
    tau = clock.imu_time(times)
    span = (recording.times_s[0], recording.times_s[-1])
    outside = (tau < span[0]) | (tau > span[1])
    if outside.all():
        raise ImuposeError(f"{recording.source or 'the IMU recording'}: it does not overlap the "
                           f"video in time (IMU {span[0]:.2f}..{span[1]:.2f} s, video instants "
                           f"at IMU {tau[0]:.2f}..{tau[-1]:.2f} s)")
    if outside.any():
        notes.append(f"{int(outside.sum())} video instants lie outside the IMU recording: "
                     "no IMU reading there")
    gap = default_max_gap_s(recording.times_s, config.max_missing)
    q = resample_quats(recording.times_s, q_raw, tau, max_gap_s=gap)  # (N, L', 4)

    dt = float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    heading = {"smoothing": config.heading_smoothing, "frame_time_s": dt}
    if calibration is None:
        source = "video"

        def fit(q):  # the calibration from this clip's vision pass
            return calibrate_with_heading_drift(q, vision[:, has], config.heading_window,
                                                config.calibration, **heading)
    else:
        missing = [names[i] for i in has if names[i] not in calibration]
        if missing:
            raise ImuposeError(f"the IMU calibration has no sensor(s) {missing}; it has "
                               f"{sorted(calibration)}")
        G = np.stack([calibration[names[i]][0] for i in has])
        a = np.stack([calibration[names[i]][1] for i in has])
        source = "file"

        def fit(q):  # the file's limb axes; only the heading is tracked on this clip
            cal = VideoCalibration(world_from_global=G, limb_axis_in_sensor=a,
                                   residual_deg=np.zeros((len(times), len(has))),
                                   weight=np.ones((len(times), len(has))), cost=np.nan)
            return cal, track_heading(cal, q, vision[:, has], config.heading_window,
                                      config.calibration, **heading)
    cal, G_t = fit(q)
    # The sub-frame clock: alternate the direction-based refinement with the calibration
    # (with a calibration file too: the speeds alone time the clock to a frame or so).
    speed_notes = list(clock.notes)
    moved = np.inf
    if config.refine_rounds > 0 and config.offset_s is None:
        # The refinement measures the drift on any length: the speed stage's
        # "not estimated" no longer holds.
        notes = [n for n in notes if not n.startswith("drift not estimated")]
    mid = 0.5 * (times[0] + times[-1])
    rounds = (max(config.refine_rounds, config.refine_max_rounds)
              if config.offset_s is None and config.refine_rounds > 0 else 0)
    for r in range(rounds):
        before = float(clock.imu_time(mid))
        if r >= config.refine_rounds and abs(moved) <= config.refine_tol_frames * dt:
            break  # converged: the last round moved the clock by a fraction of a frame
        clock = refine_clock_with_calibration(
            replace(clock, notes=speed_notes), times, vision[:, has], recording.times_s,
            q_raw, G_t, cal.limb_axis_in_sensor, config.drift, max_gap_s=gap)
        moved = float(clock.imu_time(mid)) - before
        q = resample_quats(recording.times_s, q_raw, clock.imu_time(times), max_gap_s=gap)
        cal, G_t = fit(q)
    notes += [n for n in clock.notes if n not in speed_notes]
    if calibration is None:
        # The heading at the clip's middle: the tracking's window is centred there
        # (its ends extrapolate), and that is the rotation a later session starts from.
        cal.world_from_global = G_t[len(times) // 2].copy()
    dirs = np.full((len(times), L, 3), np.nan)
    dirs[:, has] = cal.limb_dirs(q, G_t)
    world = np.full((len(times), L, 3, 3), np.nan)
    world[:, has] = G_t
    quats = np.full((len(times), L, 4), np.nan)
    quats[:, has] = q
    with np.errstate(all="ignore"):
        ang = vector_angle_deg(dirs, vision)
    residual = np.array([np.nanmedian(ang[:, i]) if np.isfinite(ang[:, i]).any() else np.nan
                         for i in range(L)])
    g_factor, a_factor = np.full(L, np.nan), np.full(L, np.nan)
    g_factor[has], a_factor[has] = calibration_sensitivity(
        q, vision[:, has], G_t, cal.limb_axis_in_sensor, config.calibration)
    heading_bound, axis_bound = g_factor * residual, a_factor * residual
    for i in has:
        if heading_bound[i] > DOUBTFUL_BOUND_DEG or not np.isfinite(g_factor[i]):
            why = ("the limb barely turns in this clip, so its heading and axis trade off"
                   if not g_factor[i] <= STILL_LIMB_FACTOR else
                   "its residual against the vision pass is large")
            notes.append(f"IMU calibration of {names[i]} is doubtful: a lasting vision error "
                         f"of its residual ({residual[i]:.1f} deg) could move its heading by "
                         f"up to {heading_bound[i]:.0f} deg ({why}); for a calibration file, "
                         "prefer a session where every limb moves")
    return ImuRawResult(names, clock, config.offset_s is None, cal, source, world, quats,
                        dirs, ang, residual, heading_bound, axis_bound, notes)


# --------------------------------------------------------------------------- the command


@dataclass
class ImuRawRun:
    """:func:`run_video_imu_raw`'s output: the ORPSM result, the vision pass, the IMU
    stages, the reliability ``(N, L)`` (None when off) and the truth comparison."""

    result: object  # VideoResult with ORPSM
    vision: object  # VideoResult of the vision-only pass (PSM)
    imu: ImuRawResult
    weights: np.ndarray | None
    imu_times: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) video clock
    truth: dict[str, float] = field(default_factory=dict)


def _sensor_columns(recording: ImuRecording, imu_map, skeleton):
    from imupose.formats.imu import limb_sensors, load_sensor_map

    sensor_map = load_sensor_map(imu_map)
    limbs = limb_sensors(recording, sensor_map, skeleton, allow_missing=True)
    return limbs.index, limbs.unused



def run_video_imu_raw(
    calibration,
    videos: list,
    config,
    raw_files: list,
    imu_format: str | None = None,
    imu_map: str | None = None,
    raw_config: ImuRawConfig | None = None,
    calibration_file: str | None = None,
    truth_file: str | None = None,
    backend_factory=None,
    out_dir=None,
) -> ImuRawRun:
    """The whole ``--imu-raw`` path (module doc) for a :class:`~.pipeline.VideoConfig`;
    ``backend_factory`` as in :func:`~.pipeline.run_video`. The videos are detected once
    (heatmaps on disk unless ``config.chunk_frames == 0``); the vision pass and the ORPSM
    pass both run over chunks (:func:`~.pipeline.estimate_from_detections`), the second
    writing the outputs into ``out_dir`` when given."""
    from imupose.formats.imu import read_imu
    from imupose.imu.reliability import reliability_from_poses
    from imupose.video.pipeline import detect_videos, estimate_from_detections

    raw_config = raw_config or ImuRawConfig()
    recording = read_imu(raw_files if len(raw_files) > 1 else raw_files[0], imu_format)
    loaded = None
    if calibration_file is not None and os.path.exists(calibration_file):
        loaded = load_imu_calibration(calibration_file)
    import dataclasses
    import inspect

    from imupose.pipelines.methods import METHODS
    from imupose.psm.api import PSMConfig

    # The vision pass is PSM with the PSM options the user gave for ORPSM (bins, grid...),
    # without the orientation ones.
    psm_names = (set(inspect.signature(METHODS["psm"]).parameters)
                 | {f.name for f in dataclasses.fields(PSMConfig)}) - {
                     "use_orientation", "orientation_weight", "orientation_mode"}
    vision_options = {k: v for k, v in config.method_options.items() if k in psm_names}
    # (per-frame: the clock and the calibration compare it with the IMUs sample by sample;
    # the temporal stage, when asked for, smooths only the final ORPSM poses)
    vision_cfg = replace(config, method="psm", method_options=vision_options, fuse=False,
                         overlay=False, save_bundle=False, smooth=None)
    with detect_videos(calibration, videos, vision_cfg, backend_factory) as det:
        vision = estimate_from_detections(det.rig, det.videos, det.infos, det.views,
                                          det.skeleton, vision_cfg, notes=det.notes,
                                          timings=det.timings)
        skeleton = vision.skeleton
        columns, unused = _sensor_columns(recording, imu_map or "totalcapture", skeleton)
        ref = config.reference
        fps = vision.infos[ref].fps
        times = vision.frames[:, ref] / fps
        imu = imu_from_raw(recording, columns, vision.poses_3d, times,
                           skeleton.imu_limb_indices, raw_config, loaded)
        if unused:
            imu.notes.append(f"sensors on no IMU limb (ignored): {', '.join(unused)}")
        if calibration_file is not None and loaded is None:
            has = [i for i, n in enumerate(imu.sensors) if n is not None]
            save_imu_calibration(calibration_file, [imu.sensors[i] for i in has],
                                 [skeleton.imu_limbs[i] for i in has], imu.calibration)
        weights = None
        if config.reliability:
            weights = reliability_from_poses(imu.limb_dirs, vision.poses_3d,
                                             skeleton.imu_limb_indices)
        method = config.method if config.method == "orpsm" else "orpsm"
        timings = {k: v for k, v in vision.timings.items()
                   if k in ("probe", "2D detection", "sync", "swaps")}
        timings["vision pass"] = sum(v for k, v in vision.timings.items() if k.startswith("3D"))
        result = estimate_from_detections(
            det.rig, det.videos, det.infos, det.views, det.skeleton,
            replace(config, method=method), out_dir=out_dir,
            notes=list(vision.notes) + imu.notes, synced=(vision.sync, vision.offsets),
            limb_dirs=imu.limb_dirs, limb_weights=weights,
            method_suffix="+reliability" if weights is not None else "", flag=False,
            timings=timings)
    run = ImuRawRun(result=result, vision=vision, imu=imu, weights=weights, imu_times=times)
    if truth_file is not None:
        run.truth = compare_truth(run, truth_file)
    return run


def compare_truth(run: ImuRawRun, truth_file: str) -> dict[str, float]:
    """MPJPE of the vision pass and the result, and the clock and calibration errors,
    against a session's ``truth.npz`` (:mod:`imupose.synthetic.session`)."""
    from imupose.imu.calibration_from_video import rotation_angle_deg

    with np.load(truth_file, allow_pickle=False) as z:
        truth = {k: z[k] for k in z.files}
    ref = run.result.config.reference
    frames = run.result.frames[:, ref]
    joints = truth["joints_3d"]
    if frames.max() >= len(joints):
        raise InputFileError(truth_file, "joints_3d", f"at least {frames.max() + 1} frames",
                             len(joints))
    out = {"mpjpe_vision_mm": mpjpe(run.vision.poses_3d, joints[frames]),
           "mpjpe_mm": mpjpe(run.result.poses_3d, joints[frames])}
    if run.result.poses_3d_raw is not None:  # the temporal stage ran: the per-frame poses
        out["mpjpe_raw_mm"] = mpjpe(run.result.poses_3d_raw, joints[frames])
        ok = np.isfinite(run.result.poses_3d).all(-1)
        out["smoothed_coverage"] = float(ok.mean())
    clock = run.imu.clock
    out["offset_error_ms"] = 1e3 * (clock.offset_s - float(truth["imu_offset_s"]))
    out["drift_error_ppm"] = clock.drift_ppm - 1e6 * float(truth["imu_drift"])
    names = [str(s) for s in truth["sensors"]]
    has = [i for i, n in enumerate(run.imu.sensors) if n is not None and n in names]
    idx = [names.index(run.imu.sensors[i]) for i in has]
    cal = run.imu.calibration
    k = [list(np.flatnonzero([n is not None for n in run.imu.sensors])).index(i) for i in has]
    # The tracked heading of every instant against the truth's, median over instants.
    tracked = run.imu.world_from_global[:, has]  # (N, L', 3, 3)
    # Each frame's true rotation (heading drift included) where the truth has it.
    true_g = (truth["world_from_global_t"][frames][:, idx] if "world_from_global_t" in truth
              else truth["world_from_global"][idx][None])
    out["global_deg"] = np.nanmedian(rotation_angle_deg(tracked, true_g), axis=0)
    true_tau = float(truth["imu_offset_s"]) + (1 + float(truth["imu_drift"])) * run.imu_times
    out["clock_max_error_ms"] = float(1e3 * np.max(np.abs(
        clock.imu_time(run.imu_times) - true_tau)))
    out["limb_axis_deg"] = vector_angle_deg(cal.limb_axis_in_sensor[k],
                                            truth["limb_axis_in_sensor"][idx])
    out["truth_sensors"] = [run.imu.sensors[i] for i in has]
    return out


def imu_summary_text(run: ImuRawRun) -> str:
    """The IMU part of the summary: clock, calibration residuals, reliability per sensor."""
    imu = run.imu
    c = imu.clock
    how = "estimated" if imu.clock_estimated else "given"
    lines = [f"IMU clock ({how}): offset {c.offset_s:+.4f} s, drift {c.drift_ppm:+.1f} ppm"
             + (f", correlation {c.correlation:.3f}" if imu.clock_estimated else ""),
             f"IMU calibration: from {imu.calibration_source}"]
    # with a truth file, each sensor's own calibration errors beside its residual
    truth_of = ({n: (g, a) for n, g, a in zip(run.truth["truth_sensors"],
                                               run.truth["global_deg"],
                                               run.truth["limb_axis_deg"], strict=True)}
                if run.truth else {})
    lines.append(f"{'sensor':<12} {'limb':<20} {'clock':>6} {'resid deg':>9} {'reliab':>7} "
                 f"{'head bound':>10} {'axis bound':>10}"
                 + (f" {'heading err':>11} {'axis err':>8}" if truth_of else ""))
    has = [i for i, n in enumerate(imu.sensors) if n is not None]
    for j, i in enumerate(has):
        limb = "-".join(run.result.skeleton.imu_limbs[i])
        used = "used" if c.used[j] else "-"
        w = np.nanmean(run.weights[:, i]) if run.weights is not None else np.nan
        row = (f"{imu.sensors[i]:<12} {limb:<20} {used:>6} {imu.residual_deg[i]:9.2f} "
               f"{w:7.2f} {imu.heading_bound_deg[i]:10.1f} {imu.axis_bound_deg[i]:10.1f}")
        if truth_of:
            g, a = truth_of.get(imu.sensors[i], (np.nan, np.nan))
            row += f" {g:11.2f} {a:8.2f}"
        lines.append(row)
    lines.append("(head / axis bound: about how far a lasting vision error of the residual's "
                 "size could move the sensor's heading / limb axis, deg, linearised; large "
                 "where the limb barely turns)")
    if run.result.fused_heatmaps is not None:
        n_dirs = int(np.isfinite(imu.limb_dirs).all(-1).any(0).sum())
        how = (f"reliability-weighted (mean weight {np.nanmean(run.weights[:, has]):.2f})"
               if run.weights is not None else "unweighted (--no-reliability)")
        lines.append(f"ORN fusion: the heatmaps of {len(imu.limb_dirs)} instants fused with "
                     f"the calibrated, resampled directions of {n_dirs} IMU sensors, {how}")
    if run.truth:
        t = run.truth
        lines.append(f"truth: clock offset error {t['offset_error_ms']:+.2f} ms (at most "
                     f"{t['clock_max_error_ms']:.2f} ms over the clip), drift error "
                     f"{t['drift_error_ppm']:+.1f} ppm; global heading error median "
                     f"{np.median(t['global_deg']):.2f} deg, limb axis error median "
                     f"{np.median(t['limb_axis_deg']):.2f} deg")
        lines.append(f"truth: MPJPE vision-only (PSM) {t['mpjpe_vision_mm']:.1f} mm -> "
                     f"{run.result.method} {t['mpjpe_mm']:.1f} mm "
                     f"({t['mpjpe_mm'] - t['mpjpe_vision_mm']:+.1f} mm)")
        if "mpjpe_raw_mm" in t:
            lines.append(f"truth: temporal stage: MPJPE per-frame {t['mpjpe_raw_mm']:.1f} mm "
                         f"-> smoothed {t['mpjpe_mm']:.1f} mm "
                         f"({t['mpjpe_mm'] - t['mpjpe_raw_mm']:+.1f} mm; "
                         f"{100 * t['smoothed_coverage']:.1f} % of joint samples finite)")
    return "\n".join(lines)


IMU_OUTPUT_NAMES = ("imu.npz", "imu_summary.txt", "imu_stages.png")


def run_command(args, config) -> int:
    """``imupose video ... --imu-raw``: run, write the outputs, print the summaries."""
    import sys

    from imupose.io_safety import check_output_dir, command_inputs
    from imupose.video.pipeline import OUTPUT_NAMES, summary_text

    inputs = (args.calibration, *args.videos, *args.imu_raw, args.checkpoint, args.truth,
              args.imu_map)
    with command_inputs(*inputs):
        check_output_dir(args.output, OUTPUT_NAMES + IMU_OUTPUT_NAMES)
        raw = ImuRawConfig(offset_s=args.imu_offset)
        run = run_video_imu_raw(args.calibration, args.videos, config, args.imu_raw,
                                args.imu_format, args.imu_map, raw, args.imu_calibration,
                                args.truth, out_dir=args.output)
        paths = dict(run.result.outputs)
        paths.update(write_imu_outputs(run, args.output))
    print(summary_text(run.result), file=sys.stdout)
    print(imu_summary_text(run), file=sys.stdout)
    if args.imu_calibration and run.imu.calibration_source == "video":
        print(f"wrote the IMU calibration {args.imu_calibration}", file=sys.stdout)
    print("wrote " + ", ".join(str(p) for p in paths.values()), file=sys.stdout)
    return 0


def imu_stages_png(run: ImuRawRun) -> bytes:
    """The figure of :mod:`imupose.viz.imu_figure` for this run: per sensor, the angle
    between its calibrated direction and the vision pass's at every instant, and its
    reliability weight; the clock."""
    from imupose.viz.imu_figure import imu_stages_figure

    imu = run.imu
    has = [i for i, n in enumerate(imu.sensors) if n is not None]
    c = imu.clock
    how = "estimated" if imu.clock_estimated else "given"
    title = (f"IMU clock ({how}): offset {c.offset_s:+.4f} s, drift {c.drift_ppm:+.1f} ppm; "
             f"calibration from {imu.calibration_source}\nblue: angle between the IMU and "
             "the vision limb direction (dashed: median)"
             + ("; orange: reliability weight" if run.weights is not None else ""))
    return imu_stages_figure(
        run.imu_times, imu.residual_frames_deg[:, has],
        None if run.weights is None else run.weights[:, has],
        [imu.sensors[i] for i in has],
        ["-".join(run.result.skeleton.imu_limbs[i]) for i in has],
        c.imu_time(run.imu_times), title)


def write_imu_outputs(run: ImuRawRun, out_dir) -> dict[str, str]:
    """``OUT/imu.npz`` (clock, readings at the instants, limb directions, weights, the
    vision-only poses), ``OUT/imu_summary.txt`` and the figure ``OUT/imu_stages.png``
    (:func:`imu_stages_png`), atomically."""
    from pathlib import Path

    from imupose.formats.bundle import write_npz
    from imupose.io_safety import write_bytes, write_text

    out = Path(out_dir)
    imu = run.imu
    arrays = {
        "offset_s": np.float64(imu.clock.offset_s), "drift": np.float64(imu.clock.drift),
        "clock_estimated": np.bool_(imu.clock_estimated), "frame_times_s": run.imu_times,
        "sensors": np.array(["" if n is None else n for n in imu.sensors]),
        "sensor_quats": imu.sensor_quats, "limb_dirs": imu.limb_dirs,
        "world_from_global": imu.world_from_global, "residual_deg": imu.residual_deg,
        "heading_bound_deg": imu.heading_bound_deg, "axis_bound_deg": imu.axis_bound_deg,
        "vision_poses_3d": run.vision.poses_3d,  # (N, J, 3) the vision-only pass (PSM)
    }
    if run.weights is not None:
        arrays["limb_weights"] = run.weights
    write_npz(out / "imu.npz", arrays)
    write_text(out / "imu_summary.txt", imu_summary_text(run) + "\n")
    write_bytes(out / "imu_stages.png", imu_stages_png(run))
    return {"imu": str(out / "imu.npz"), "imu_summary": str(out / "imu_summary.txt"),
            "imu_stages": str(out / "imu_stages.png")}
