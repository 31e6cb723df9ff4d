"""``imupose synth --session``: a session folder whose truth matches its IMU recording."""

import numpy as np
import pytest

from imupose.cli import main
from imupose.formats.calibration.readers import read_calibration
from imupose.formats.imu import read_imu
from imupose.imu.quaternion import quat_rotate
from imupose.imu.resample import resample_quats
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.session import SessionConfig, build_session


def _truth_angles(session, per_frame=False):
    """Angle (deg) between the truth's limb directions and G R(tau(t)) a of the readings
    (``G`` the calibration's, or with ``per_frame`` that of each frame)."""
    tr, rec = session.truth, session.recording
    tau = tr["imu_offset_s"] + (1 + tr["imu_drift"]) * tr["video_times_s"]
    q = resample_quats(rec.times_s, rec.quat_wxyz, tau)
    u = quat_rotate(q, tr["limb_axis_in_sensor"][None])
    if per_frame:
        d = np.einsum("flij,flj->fli", tr["world_from_global_t"], u)
    else:
        d = np.einsum("lij,flj->fli", tr["world_from_global"], u)
    idx = TOTALCAPTURE16.imu_limb_indices
    v = tr["joints_3d"][:, idx[:, 1]] - tr["joints_3d"][:, idx[:, 0]]
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(d * v, -1), -1, 1)))


def test_truth_clock_and_calibration_explain_the_readings():
    from imupose.imu.simulate import ImuNoiseConfig

    s = build_session(SessionConfig(clip="006_03", frames=60, render=False, imu_rate_hz=73,
                                    imu_offset_s=3.2, imu_drift_ppm=400,
                                    noise=ImuNoiseConfig()), progress=False)
    assert s.recording.rate_hz == 73 and s.recording.times_s[0] < 3.2
    # perfect sensors: only slerp between samples separates them from the truth
    assert np.nanmax(_truth_angles(s)) < 1.0
    # a wrong clock does not explain them
    s.truth["imu_offset_s"] = np.float64(3.2 + 0.1)
    assert np.nanmedian(_truth_angles(s)) > 3.0


def test_per_frame_truth_global_follows_the_heading_drift():
    from imupose.imu.simulate import ImuNoiseConfig

    # Only slow errors (a fast heading drift, a bias walk): the per-frame truth explains
    # the readings, the start-of-recording one drifts away from them.
    noise = ImuNoiseConfig(heading_drift_deg_per_min=60.0, bias_walk_deg_per_sqrt_s=0.5)
    s = build_session(SessionConfig(clip="006_03", frames=240, render=False, noise=noise,
                                    imu_offset_s=1.0, seed=1), progress=False)
    assert s.truth["world_from_global_t"].shape == (len(s.truth["joints_3d"]), 8, 3, 3)
    assert np.nanmax(_truth_angles(s, per_frame=True)) < 1.0
    assert np.nanmax(_truth_angles(s)) > 3.0


def test_failures_and_dropout():
    s = build_session(SessionConfig(clip="006_03", frames=40, render=False, dropout=0.2,
                                    stuck_sensor=1, flip_sensor=4), progress=False)
    assert list(s.truth["failure_mode"][[1, 4]]) == ["stuck", "flipped"]
    miss = 1 - s.recording.valid().mean()
    assert 0.15 < miss < 0.25
    ang = np.nanmedian(_truth_angles(s), axis=0)
    assert ang[4] > 20 and np.all(np.delete(ang, [1, 4]) < 5)


@pytest.mark.parametrize("fmt", ["csv", "mvnx", "sto", "dot-csv", "mt-txt", "totalcapture"])
def test_recording_round_trips_through_every_writer(tmp_path, fmt):
    from imupose.synthetic.session import write_recording

    s = build_session(SessionConfig(clip="006_03", frames=10, render=False, dropout=0.1,
                                    imu_offset_s=1.0), progress=False)
    if fmt == "totalcapture":  # 60 Hz frames: the session's own rate
        s = build_session(SessionConfig(clip="006_03", frames=10, render=False, dropout=0.1,
                                        imu_offset_s=1.0, imu_rate_hz=60.0), progress=False)
    paths = write_recording(tmp_path / "imu", s.recording, fmt)
    back = read_imu(paths[0] if len(paths) == 1 else paths)
    assert back.sensors == s.recording.sensors
    np.testing.assert_allclose(back.times_s, s.recording.times_s, atol=1e-4)
    ok = s.recording.valid()
    assert (back.valid() == ok).all()
    dots = np.abs(np.sum(back.quat_wxyz[ok] * s.recording.quat_wxyz[ok], -1))
    assert dots.min() > 1 - 1e-6


def test_synth_session_command_writes_a_session(tmp_path):
    out = tmp_path / "s"
    assert main(["synth", "--session", str(out), "--clips", "006_03", "--frames", "8",
                 "--ring-image-size", "64", "48", "--ring-focal", "80", "--imu-offset", "0.5",
                 "--imu-flip", "L_UpArm"]) == 0
    cams = read_calibration(out / "calibration.json")
    assert sorted(p.name for p in (out / "videos").glob("*.mp4")) == \
        sorted(f"{name}.mp4" for name in cams.names)
    from imupose.formats.rendered import rendered_videos

    # the manifest says these are imupose renders (no out-of-domain warning on them)
    assert rendered_videos(sorted((out / "videos").glob("*.mp4"))) == [True] * len(cams.names)
    truth = np.load(out / "truth.npz", allow_pickle=False)
    assert truth["joints_3d"].shape == (8, 16, 3) and float(truth["imu_offset_s"]) == 0.5
    rec = read_imu(out / "imu" / "recording.csv")
    assert rec.sensors[4] == "L_UpArm" and rec.times_s[0] >= 0
    from imupose.formats.imu import load_sensor_map

    assert load_sensor_map(out / "sensor_map.yaml").sensors["L_UpArm"] == ("lshoulder", "lelbow")
    from imupose.video.io import probe_video

    info = probe_video(out / "videos" / f"{cams.names[0]}.mp4")
    assert info.num_frames == 8 and info.size == (64, 48)


def test_totalcapture_writer_resamples_another_rate_onto_its_60_hz_grid(tmp_path):
    from imupose.imu import quat_angle_between
    from imupose.imu.resample import resample_quats
    from imupose.synthetic.session import write_recording

    s = build_session(SessionConfig(clip="006_03", frames=30, render=False, dropout=0.1,
                                    imu_offset_s=1.0, imu_rate_hz=100.0), progress=False)
    rec = s.recording
    paths = write_recording(tmp_path / "imu", rec, "totalcapture")
    back = read_imu(paths[0])
    assert back.rate_hz == 60.0 and back.sensors == rec.sensors
    assert back.times_s[0] >= rec.times_s[0] and back.times_s[-1] <= rec.times_s[-1]
    np.testing.assert_allclose(np.diff(back.times_s), 1 / 60, atol=1e-9)
    # Where both neighbouring 100 Hz samples exist the 60 Hz reading is their slerp ...
    ok = back.valid()
    want = resample_quats(rec.times_s, rec.quat_wxyz, back.times_s)
    err = np.degrees(quat_angle_between(back.quat_wxyz[ok], want[ok]))
    assert err.max() < 1e-3
    # ... and next to a dropped reading it stays missing: more gaps than none, none invented.
    assert 0 < (~ok).mean() < 0.5


def test_loop_vary_turns_at_random_rows_continuous_and_not_periodic():
    """``loop_vary``: the clip plays forward and back with turns inside it, so a long
    session does not repeat (a plain ping-pong repeats every two clip lengths)."""
    from imupose.synthetic.session import _ping_pong, _varied_turns

    U, R = _varied_turns(500, 60, 5000.0, np.random.default_rng(0))
    assert U[-1] > 5000 and (np.abs(np.diff(R)) == np.diff(U)).all()  # slopes +-1
    assert (R[1::2] >= 0.6 * 499).all() and (R[2::2] <= 0.4 * 499).all() and R[1] > 60
    rows = np.interp(np.arange(5000.0), U, R)
    assert np.array_equal(rows, np.round(rows)) and (np.abs(np.diff(rows)) == 1).all()
    # forward legs end at different rows: the sequence is not the ping-pong's period
    assert len(set(R[1::2].tolist())) > 1
    assert not np.array_equal(rows[:2000], _ping_pong(np.arange(2000.0), 500))
    cfg = dict(clip="002_07", frames=3000, render=False, loop=True, seed=4)
    plain = build_session(SessionConfig(**cfg), progress=False).truth["joints_3d"]
    varied = build_session(SessionConfig(**cfg, loop_vary=True),
                           progress=False).truth["joints_3d"]
    assert varied.shape == plain.shape
    assert np.abs(varied - plain).max() > 100  # it turned elsewhere than at the clip's ends
    # continuous: no frame-to-frame jump beyond what the clip itself moves
    step = np.linalg.norm(np.diff(varied, axis=0), axis=-1).max()
    assert step <= np.linalg.norm(np.diff(plain, axis=0), axis=-1).max() + 1e-6
