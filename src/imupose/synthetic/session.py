r"""A synthetic capture *session*: what a real recording with cameras and an IMU suit leaves.

:func:`build_session` turns one mocap clip into

- full-frame videos of the capsule body (:func:`imupose.synthetic.render.render_views`
  with the identity crop) from a rig of calibrated cameras, one frame per mocap frame
  (``step`` keeps every ``step``-th: video fps = mocap fps / step);
- an IMU recording on the IMU's *own clock* at its own rate: the IMU clock reads
  ``tau(t) = offset + (1 + drift) t`` at video time ``t`` (the clock model of
  :mod:`imupose.imu.time_alignment`); sample ``k`` is taken at ``tau_k = tau_0 + k / rate``,
  i.e. at video time ``(tau_k - offset) / (1 + drift)``, where the bone orientations are
  slerped between mocap frames. The recording starts ``lead_s`` before the first video
  frame (but not before the IMU clock's 0: it samples on its grid ``n / rate``, n >= 0) and
  ends ``lead_s`` after the last one where the clip has the motion. Sensors get
  random sensor-to-bone mountings and global headings and the noise model of
  :mod:`imupose.imu.simulate`; optionally one sensor flips (``q ⊗ Rx(180°)``) and one
  sticks from a given fraction of the video on, and readings drop at ``dropout``;
- the truth: joints per video frame, the clock, the calibration.

:func:`write_session` writes it the way a session folder looks::

    DIR/videos/<camera>.mp4     rendered views, full frames
    DIR/videos/rendered.json    says they are imupose renders (imupose.formats.rendered)
    DIR/calibration.json        the rig (imupose-rig JSON, read by read_calibration)
    DIR/imu/<file(s)>           the recording in any format of imupose.formats.imu
                                (default the plain CSV ``time,sensor,w,x,y,z``)
    DIR/sensor_map.yaml         skeleton + sensors: {sensor: [parent_joint, child_joint]}
    DIR/truth.npz               joints_3d (F, J, 3) mm, video_times_s (F,), fps,
                                imu_offset_s, imu_drift, world_from_global (L, 3, 3)
                                (at the recording's start), world_from_global_t
                                (F, L, 3, 3) (at each frame: heading drift and bias
                                walk included),
                                limb_axis_in_sensor (L, 3), sensor_to_bone (L, 4),
                                heading (L,), limb_in_bone (L, 3), bone_quats (F, L, 4),
                                imu_limbs (L, 2), sensors (L,), failure_mode (L,)

Every file is written atomically (:mod:`imupose.io_safety`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from imupose.errors import ImuposeError
from imupose.formats.bvh import load_motion
from imupose.formats.imu.recording import ImuRecording
from imupose.geometry.camera import Camera, cameras_to_arrays, project_points
from imupose.imu.calibration import ImuCalibration
from imupose.imu.calibration_from_video import rotation_about
from imupose.imu.quaternion import matrix_to_quat_wxyz, quat_multiply, quat_rotate
from imupose.imu.resample import resample_quats
from imupose.imu.simulate import REALISTIC_NOISE, ImuNoiseConfig, simulate_imus
from imupose.synthetic.body import BodyShape
from imupose.synthetic.mocap import clip_file
from imupose.synthetic.motion import PlacementConfig, place_motion
from imupose.synthetic.render import RenderConfig, render_views
from imupose.synthetic.rigs import WORLD_UP, RingConfig, capture_center, make_rig

# Total Capture's names of the sensors on the eight IMU limbs (skeleton.imu_limbs order).
SENSOR_NAMES = {
    ("rhip", "rknee"): "R_UpLeg", ("rknee", "rankle"): "R_LowLeg",
    ("lhip", "lknee"): "L_UpLeg", ("lknee", "lankle"): "L_LowLeg",
    ("lshoulder", "lelbow"): "L_UpArm", ("lelbow", "lwrist"): "L_LowArm",
    ("rshoulder", "relbow"): "R_UpArm", ("relbow", "rwrist"): "R_LowArm",
}
SESSION_RING = RingConfig(image_size=(320, 240), focal_px=370.0)


@dataclass
class SessionConfig:
    """Everything that defines a session (all randomness flows from ``seed``).

    Attributes:
        clip: CMU clip id or BVH path. mocap_dir: where clip ids are found.
        rig: ``"ring:V"`` or ``"h36m:S9"`` (:func:`imupose.synthetic.rigs.make_rig`).
        ring: the ring's geometry (default: 320x240 images, so rendering takes minutes).
        frames: at most this many video frames. step: video frame = every step-th mocap one.
        lead_s: the recording runs this long before and after the video (where the clip
            has motion).
        imu_rate_hz: the IMU's sample rate (its own clock).
        imu_offset_s: the IMU clock's reading at the first video frame.
        imu_drift_ppm: the IMU clock runs fast by this (parts per million).
        noise: the IMU noise model (its ``failure_prob`` is ignored: see below).
        dropout: probability that a reading is missing (None: ``noise.dropout_prob``).
        flip_sensor / stuck_sensor: index of a sensor that flips / sticks from
            ``failure_at`` (fraction of the video's duration) on; None = healthy.
        render: render the videos (False: only the IMU recording and the truth).
        render_config: renderer options (the body shape is drawn per session).
        loop: play the clip forward and back (ping-pong) as often as ``frames`` and the
            lead need: sessions longer than the clip (e.g. 40 s of a 19 s clip, for the
            clock drift); poses stay continuous, the motion reverses at each end.
        loop_vary: with ``loop``, turn at random rows instead of the clip's ends: each
            forward leg turns back in the last 40 % of the clip, each backward leg in the
            first 40 % (drawn from ``seed``, apart from the other draws). The motion then
            never repeats, where a plain ping-pong is periodic (two clip lengths): over
            minutes that period makes the IMU clock's correlation with the video
            ambiguous by whole periods, which a real recording is not.
        seed: the one random seed.
    """

    clip: str = "002_07"
    mocap_dir: str | None = None
    rig: str = "ring:4"
    ring: RingConfig = SESSION_RING
    frames: int = 500
    step: int = 1
    lead_s: float = 1.0
    imu_rate_hz: float = 100.0
    imu_offset_s: float = 0.0
    imu_drift_ppm: float = 0.0
    noise: ImuNoiseConfig = field(default_factory=lambda: REALISTIC_NOISE)
    dropout: float | None = None
    flip_sensor: int | None = None
    stuck_sensor: int | None = None
    failure_at: float = 0.4
    render: bool = True
    render_config: RenderConfig = field(default_factory=RenderConfig)
    loop: bool = False
    loop_vary: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.frames < 8 or self.step < 1:
            raise ImuposeError("SessionConfig: frames >= 8 and step >= 1 required")
        if not (self.imu_rate_hz > 0 and self.lead_s >= 0 and abs(self.imu_drift_ppm) < 1e5):
            raise ImuposeError("SessionConfig: imu_rate_hz > 0, lead_s >= 0 and |drift| < "
                               "1e5 ppm required")
        if self.dropout is not None and not 0 <= self.dropout < 1:
            raise ImuposeError("SessionConfig.dropout: expected a probability in [0, 1)")
        if not 0 <= self.failure_at < 1:
            raise ImuposeError("SessionConfig.failure_at: expected a fraction in [0, 1)")


@dataclass
class Session:
    """A built session (module doc).

    Attributes:
        cameras: the rig. videos: ``(V, F, H, W, 3)`` uint8 RGB, or None (not rendered).
        fps: video frame rate. recording: the IMU recording (IMU clock).
        sensor_map: sensor name -> (parent, child) joint names.
        truth: the arrays of ``truth.npz``.
    """

    cameras: list[Camera]
    videos: np.ndarray | None
    fps: float
    recording: ImuRecording
    sensor_map: dict[str, tuple[str, str]]
    truth: dict[str, np.ndarray]


def _place(motion, cameras, rng, tries=8):
    """The random heading (of ``tries``) that keeps most joints inside the images."""
    rig = cameras_to_arrays(cameras)
    sizes = np.array([c.image_size for c in cameras])
    best, score = None, -1.0
    for _ in range(tries):
        placed = place_motion(motion, capture_center(cameras), PlacementConfig(), rng)
        uv = project_points(placed.joints[::5, None], rig["K"], rig["dist"], rig["R"], rig["t"])
        s = float(np.mean(np.all((uv >= 0) & (uv < sizes[None, :, None] - 1), -1)))
        if s > score:
            best, score = placed, s
    return best


def _interp_rows(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``x`` ``(N, ...)`` at fractional row indices ``idx``."""
    i0 = np.clip(np.floor(idx).astype(int), 0, len(x) - 2)
    u = (idx - i0).reshape((-1,) + (1,) * (x.ndim - 1))
    return (1 - u) * x[i0] + u * x[i0 + 1]


def _ping_pong(rows: np.ndarray, n: int) -> np.ndarray:
    """Fractional rows of an endless forward-and-back play of ``n`` rows, in ``[0, n-1]``."""
    period = 2.0 * (n - 1)
    y = np.mod(rows, period)
    return np.where(y <= n - 1, y, period - y)


def _varied_turns(n: int, first: int, u_max: float, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Breakpoints ``(U, R)`` of a forward-and-back play of ``n`` rows that turns at random
    integer rows (:attr:`SessionConfig.loop_vary`): unfolded position ``U`` (rows played
    since row 0) and clip row ``R``, slopes +-1, from ``(0, 0)`` past ``u_max``; the first
    turn lies after row ``first``."""
    hi_lo = max(int(np.ceil(0.6 * (n - 1))), first + 1)
    lo_hi = int(np.floor(0.4 * (n - 1)))
    U, R = [0.0], [0.0]
    while U[-1] <= u_max:
        forward = len(R) % 2 == 1
        row = float(rng.integers(hi_lo, n) if forward else rng.integers(0, lo_hi + 1))
        U.append(U[-1] + abs(row - R[-1]))
        R.append(row)
    return np.array(U), np.array(R)


def build_session(config: SessionConfig, progress: bool = True) -> Session:
    """Simulate the session of ``config`` (module doc)."""
    rng = np.random.default_rng(config.seed)
    cameras = make_rig(config.rig, config.ring)
    motion = load_motion(clip_file(config.clip, config.mocap_dir))
    placed = _place(motion, cameras, rng)
    skeleton = placed.skeleton
    # BVH files round the frame time (0.016667 s for 60 Hz): the session's video clock
    # takes the rate to 0.01 Hz, so the truth and the videos' declared fps agree.
    mocap_fps = round(1.0 / motion.frame_time, 2)
    n_mocap = len(placed.joints)
    lead = int(round(config.lead_s * mocap_fps))
    first = min(lead, max(n_mocap - config.step * 8, 0))
    turns = None
    if config.loop and config.loop_vary:
        if n_mocap < 8 or first + 1 >= n_mocap:
            raise ImuposeError(f"clip {config.clip!r} has {n_mocap} frames: too short to loop")
        u_max = first + config.step * config.frames + 2 * lead + 2 * mocap_fps
        turns = _varied_turns(n_mocap, first, u_max, np.random.default_rng([config.seed, 7]))
        video_rows = np.round(np.interp(first + config.step * np.arange(config.frames),
                                        *turns)).astype(int)
    elif config.loop:
        video_rows = _ping_pong(first + config.step * np.arange(config.frames),
                                n_mocap).astype(int)
    else:
        video_rows = np.arange(first, n_mocap, config.step)[: config.frames]
    if len(video_rows) < 8:
        raise ImuposeError(f"clip {config.clip!r} has {n_mocap} frames: too short for a session")
    fps = mocap_fps / config.step
    F = len(video_rows)
    video_t = np.arange(F) / fps  # video clock, first frame at 0

    # IMU samples on the IMU clock over the motion the clip has within +-lead of the video.
    drift = config.imu_drift_ppm * 1e-6
    t_lo = max(-config.lead_s, -first / mocap_fps)
    t_hi = video_t[-1] + config.lead_s
    if not config.loop:
        t_hi = min(t_hi, (n_mocap - 1 - first) / mocap_fps)
    tau_lo = config.imu_offset_s + (1 + drift) * t_lo
    tau_hi = config.imu_offset_s + (1 + drift) * t_hi
    # The IMU clock starts at 0 (power on) and samples on its grid n / rate.
    n0 = max(int(np.ceil(tau_lo * config.imu_rate_hz)), 0)
    n1 = int(np.floor(tau_hi * config.imu_rate_hz))
    if n1 - n0 < 8:
        raise ImuposeError(f"the IMU recording would end before the video ({tau_hi:.2f} s on "
                           "its clock): give a larger --imu-offset")
    tau = np.arange(n0, n1 + 1) / config.imu_rate_hz
    t_true = (tau - config.imu_offset_s) / (1 + drift)  # video time of each sample
    rows = first + t_true * mocap_fps  # fractional mocap rows
    if turns is not None:
        rows = np.interp(rows, *turns)
    else:
        rows = _ping_pong(rows, n_mocap) if config.loop else np.clip(rows, 0, n_mocap - 1)

    mocap_t = np.arange(n_mocap, dtype=np.float64)
    bone_q = matrix_to_quat_wxyz(placed.bone_rotations)  # (N, L, 4) bone -> world
    bone_at = resample_quats(mocap_t, bone_q, rows, max_gap_s=1.5)
    dirs_at = _interp_rows(placed.limb_dirs, rows)
    dirs_at /= np.linalg.norm(dirs_at, axis=-1, keepdims=True)
    from imupose.imu.quaternion import quat_wxyz_to_matrix

    noise = replace(config.noise, failure_prob=0.0, dropout_prob=0.0)
    imu = simulate_imus(quat_wxyz_to_matrix(bone_at), dirs_at, 1.0 / config.imu_rate_hz,
                        noise, rng, up=WORLD_UP)
    q = imu.quats.copy()
    L = q.shape[1]
    modes = np.full(L, "", dtype="<U8")
    start = int(np.searchsorted(t_true, config.failure_at * video_t[-1]))
    for idx, mode in ((config.stuck_sensor, "stuck"), (config.flip_sensor, "flipped")):
        if idx is None:
            continue
        if not 0 <= idx < L:
            raise ImuposeError(f"SessionConfig: sensor {idx} does not exist (0..{L - 1})")
        modes[idx] = mode
        if mode == "stuck":
            q[start:, idx] = q[start, idx]
        else:
            q[start:, idx] = quat_multiply(q[start:, idx], np.array([0.0, 1.0, 0.0, 0.0]))
    p_drop = config.noise.dropout_prob if config.dropout is None else config.dropout
    q[rng.random(q.shape[:2]) < p_drop] = np.nan

    names = tuple(SENSOR_NAMES.get(tuple(limb), f"{limb[0]}_{limb[1]}")
                  for limb in skeleton.imu_limbs)
    recording = ImuRecording(times_s=tau, sensors=names, quat_wxyz=q,
                             rate_hz=config.imu_rate_hz, frame="ENU", source="synthetic",
                             format="synthetic")

    videos = None
    if config.render:
        rig = cameras_to_arrays(cameras)
        shape = BodyShape.sample(rng)
        rcfg = replace(config.render_config, shape=shape)
        W, H = cameras[0].image_size
        if any(tuple(c.image_size) != (W, H) for c in cameras):
            raise ImuposeError("build_session: the rig's cameras must share one image size")
        identity = np.broadcast_to(np.array([[1.0, 0, 0], [0, 1.0, 0]]), (len(cameras), 2, 3))
        videos = np.empty((len(cameras), F, H, W, 3), dtype=np.uint8)
        for f in tqdm(range(F), desc="render", disable=not progress):
            out = render_views(placed.joints[video_rows[f]], rig["K"], rig["dist"], rig["R"],
                               rig["t"], identity.copy(), (W, H), rng, rcfg, skeleton)
            videos[:, f] = out.images

    calib: ImuCalibration = imu.calibration
    world_from_global = rotation_about(WORLD_UP, calib.heading)  # (L, 3, 3)
    # The readings' own IMU-global-to-world rotation at each video frame: the calibration
    # times the inverse of the slow errors (heading drift, bias walk) at that instant.
    slow_at = resample_quats(t_true, imu.drift_quats, video_t, max_gap_s=1.0)  # (F, L, 4)
    world_from_global_t = world_from_global[None] @ np.swapaxes(
        quat_wxyz_to_matrix(slow_at), -1, -2)  # (F, L, 3, 3)
    limb_axis = quat_rotate(
        np.concatenate((calib.sensor_to_bone[:, :1], -calib.sensor_to_bone[:, 1:]), -1),
        calib.limb_in_bone)  # R_bone_sensor^T d_bone: the limb axis in sensor coordinates
    truth = {
        "joints_3d": placed.joints[video_rows], "video_times_s": video_t,
        "fps": np.float64(fps), "imu_offset_s": np.float64(config.imu_offset_s),
        "imu_drift": np.float64(drift), "world_from_global": world_from_global,
        "world_from_global_t": world_from_global_t,
        "limb_axis_in_sensor": limb_axis, "sensor_to_bone": calib.sensor_to_bone,
        "heading": calib.heading, "limb_in_bone": calib.limb_in_bone, "up": WORLD_UP.copy(),
        "bone_quats": bone_q[video_rows], "imu_limbs": np.array(skeleton.imu_limbs),
        "sensors": np.array(names), "failure_mode": modes,
        "joint_names": np.array(skeleton.joint_names),
    }
    sensor_map = {n: tuple(limb) for n, limb in zip(names, skeleton.imu_limbs, strict=True)}
    return Session(cameras=cameras, videos=videos, fps=fps, recording=recording,
                   sensor_map=sensor_map, truth=truth)


# --------------------------------------------------------------------------- writing

RECORDING_FILES = {"csv": "recording.csv", "mvnx": "recording.mvnx",
                   "sto": "recording_orientations.sto", "totalcapture": "s1_acting1_Xsens.sensors"}


def totalcapture_grid(recording: ImuRecording) -> ImuRecording:
    """The recording as a Total Capture suit stores it: on the 60 Hz frame grid ``n / 60``
    of its clock (a ``.sensors`` file has frame indices, no time stamps). Readings are
    slerped between *adjacent* samples only: a grid instant next to a dropped reading
    stays missing (NaN), nothing is invented across a gap."""
    from imupose.formats.imu.totalcapture import RATE_HZ

    t = recording.times_s
    grid = np.arange(np.ceil(t[0] * RATE_HZ - 1e-9), np.floor(t[-1] * RATE_HZ + 1e-9) + 1)
    grid = grid[grid >= 0] / RATE_HZ
    if len(grid) < 2:
        raise ImuposeError("the recording is shorter than two 60 Hz frames")
    step = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    q = resample_quats(t, recording.quat_wxyz, grid, max_gap_s=1.5 * step)
    return replace(recording, times_s=grid, quat_wxyz=q, rate_hz=RATE_HZ)


def write_recording(folder: Path, recording: ImuRecording, imu_format: str) -> list[Path]:
    """Write the recording in ``imu_format`` (:func:`imupose.formats.imu.write_imu`): one
    file in ``folder``, or one file per sensor there (``dot-csv``, ``mt-txt``). Total
    Capture's ``.sensors`` holds 60 Hz frames: another rate is resampled onto that grid
    first (:func:`totalcapture_grid`)."""
    from imupose.formats.imu import IMU_FORMATS, write_imu
    from imupose.formats.imu.totalcapture import RATE_HZ
    from imupose.io_safety import ensure_output_dir

    if imu_format not in IMU_FORMATS:
        raise ImuposeError(f"--imu-format: expected one of {', '.join(IMU_FORMATS)}, got "
                           f"{imu_format!r}")
    if imu_format == "totalcapture" and np.abs(
            recording.times_s * RATE_HZ - np.round(recording.times_s * RATE_HZ)).max() > 1e-6:
        recording = totalcapture_grid(recording)
    ensure_output_dir(folder)
    if imu_format in RECORDING_FILES:
        path = folder / RECORDING_FILES[imu_format]
        write_imu(path, recording, imu_format)
        return [path]
    return [Path(p) for p in write_imu(folder, recording, imu_format)]


def sensor_map_yaml(sensor_map: dict[str, tuple[str, str]],
                    skeleton: str = "totalcapture16") -> str:
    """The sensor-map YAML: ``skeleton:`` and ``sensors: {name: [parent, child]}``."""
    return f"skeleton: {skeleton}\nsensors:\n" + "".join(
        f"  {name}: [{p}, {c}]\n" for name, (p, c) in sensor_map.items())


def _write_video(path: Path, frames: np.ndarray, fps: float) -> None:
    import cv2

    from imupose.io_safety import atomic_path

    H, W = frames.shape[1:3]
    with atomic_path(path) as tmp:
        writer = cv2.VideoWriter(os.fspath(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
        if not writer.isOpened():
            raise ImuposeError(f"{path}: OpenCV cannot write an mp4 video here")
        try:
            for f in frames:
                writer.write(np.ascontiguousarray(f[..., ::-1]))  # RGB -> BGR
        finally:
            writer.release()


SESSION_NAMES = ("videos", "calibration.json", "imu", "sensor_map.yaml", "truth.npz")


def write_session(out_dir: str | os.PathLike, session: Session,
                  imu_format: str = "csv") -> dict[str, list[Path]]:
    """Write ``session`` into ``out_dir`` (module doc); returns the written paths by kind."""
    from imupose.formats.bundle import write_npz
    from imupose.formats.calibration.rig_json import save_rig
    from imupose.formats.rendered import write_rendered_manifest
    from imupose.io_safety import ensure_output_dir, write_text

    out = ensure_output_dir(out_dir)
    written: dict[str, list[Path]] = {"videos": []}
    if session.videos is not None:
        vdir = ensure_output_dir(out / "videos")
        for cam, frames in zip(session.cameras, session.videos, strict=True):
            path = vdir / f"{cam.name}.mp4"
            _write_video(path, frames, session.fps)
            written["videos"].append(path)
        # says these videos are imupose renders (no "out of domain" warning on them)
        write_rendered_manifest(vdir, written["videos"])
    save_rig(out / "calibration.json", session.cameras)
    written["calibration"] = [out / "calibration.json"]
    written["imu"] = write_recording(out / "imu", session.recording, imu_format)
    write_text(out / "sensor_map.yaml", sensor_map_yaml(session.sensor_map))
    written["sensor_map"] = [out / "sensor_map.yaml"]
    write_npz(out / "truth.npz", session.truth)
    written["truth"] = [out / "truth.npz"]
    return written
