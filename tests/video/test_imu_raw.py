"""The --imu-raw stages on a synthetic session: clock, calibration, directions, files."""

import json

import numpy as np
import pytest

from imupose.errors import ImuposeError, InputFileError
from imupose.imu.calibration_from_video import rotation_angle_deg, vector_angle_deg
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.session import SessionConfig, build_session
from imupose.video.imu_raw import (
    ImuRawConfig,
    imu_from_raw,
    load_imu_calibration,
    save_imu_calibration,
)

LIMBS = TOTALCAPTURE16.imu_limb_indices


@pytest.fixture(scope="module")
def session():
    return build_session(SessionConfig(clip="002_07", frames=240, render=False,
                                       imu_offset_s=1.7, imu_drift_ppm=50, seed=2),
                         progress=False)


def _poses(session, noise_mm=10.0):
    rng = np.random.default_rng(0)
    return session.truth["joints_3d"] + rng.normal(0, noise_mm, session.truth["joints_3d"].shape)


def test_clock_calibration_and_directions_recovered(session):
    tr = session.truth
    r = imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                     LIMBS)
    assert abs(r.clock.offset_s - 1.7) < 0.25 / 60  # a quarter frame
    g = np.nanmedian(rotation_angle_deg(r.world_from_global, tr["world_from_global"][None]), 0)
    a = vector_angle_deg(r.calibration.limb_axis_in_sensor, tr["limb_axis_in_sensor"])
    assert np.median(g) < 4 and np.median(a) < 3
    # the calibrated directions follow the true limbs
    idx = LIMBS
    v = tr["joints_3d"][:, idx[:, 1]] - tr["joints_3d"][:, idx[:, 0]]
    err = vector_angle_deg(r.limb_dirs, v)
    assert np.nanmedian(err) < 6
    assert r.calibration_source == "video" and r.clock_estimated


def test_given_offset_and_missing_limb(session):
    tr = session.truth
    cols = np.arange(8)
    cols[3] = -1  # no sensor on that limb
    r = imu_from_raw(session.recording, cols, _poses(session), tr["video_times_s"], LIMBS,
                     ImuRawConfig(offset_s=1.7, drift_ppm=50))
    assert not r.clock_estimated and r.clock.offset_s == 1.7
    assert np.isnan(r.limb_dirs[:, 3]).all() and np.isfinite(r.limb_dirs[:, 0]).any()
    assert r.sensors[3] is None


def test_no_overlap_is_one_clear_error(session):
    tr = session.truth
    with pytest.raises(ImuposeError, match="overlap"):
        imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                     LIMBS, ImuRawConfig(offset_s=500.0))


def test_calibration_file_round_trip_and_reuse(session, tmp_path):
    tr = session.truth
    r = imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                     LIMBS, ImuRawConfig(offset_s=1.7, drift_ppm=50))
    path = tmp_path / "imu_calibration.json"
    save_imu_calibration(path, r.sensors, TOTALCAPTURE16.imu_limbs, r.calibration)
    loaded = load_imu_calibration(path)
    assert set(loaded) == set(session.recording.sensors)
    again = imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                         LIMBS, ImuRawConfig(offset_s=1.7, drift_ppm=50), calibration=loaded)
    assert again.calibration_source == "file"
    assert np.nanmedian(vector_angle_deg(again.limb_dirs, r.limb_dirs)) < 1.0


@pytest.mark.parametrize("change,field", [
    (lambda d: d.update(format="x"), "format"),
    (lambda d: d["sensors"][0].update(world_from_global=[[1, 0], [0, 1]]), "world_from_global"),
    (lambda d: d["sensors"][0].update(world_from_global=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]),
     "world_from_global"),
    (lambda d: d["sensors"][0].update(limb_axis_in_sensor=[0, 0, 0]), "limb_axis_in_sensor"),
    (lambda d: d.update(sensors=[]), "sensors"),
])
def test_bad_calibration_file_names_the_field(tmp_path, change, field):
    doc = {"format": "imupose-imu-calibration", "version": 1, "sensors": [
        {"name": "a", "limb": ["lhip", "lknee"], "world_from_global": np.eye(3).tolist(),
         "limb_axis_in_sensor": [0, 0, 1]}]}
    change(doc)
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputFileError, match=field):
        load_imu_calibration(path)


def test_long_session_drift_estimated_and_heading_steady():
    """40 s (the clip played forward and back): the drift is measured, not assumed 0.

    250 ppm (a camera clock against an IMU's can differ by that much): some six standard
    errors (43 ppm) here; a true 120 ppm is 2.8, which the t-test on 15 segments (3.7
    standard errors for 3 sigma) cannot tell from 0 (the clock then errs 2.4 ms at the
    ends, under a quarter frame).
    """
    s = build_session(SessionConfig(clip="002_07", frames=2400, render=False, loop=True,
                                    imu_offset_s=1.7, imu_drift_ppm=250, seed=3),
                      progress=False)
    tr = s.truth
    r = imu_from_raw(s.recording, np.arange(8), _poses(s), tr["video_times_s"], LIMBS)
    # 10 mm joint noise on every frame: a 2.5 s segment times the clock to a few ms, so
    # the drift's standard error is some tens of ppm here; the estimate lies within it.
    assert r.clock.drift != 0.0 and r.clock.drift_std < 60e-6
    assert abs(r.clock.drift - 250e-6) < 3 * r.clock.drift_std
    true_tau = 1.7 + (1 + 250e-6) * tr["video_times_s"]
    assert np.abs(r.clock.imu_time(tr["video_times_s"]) - true_tau).max() < 0.25 / 60
    assert not any("drift not estimated" in n or "taken as 0" in n for n in r.notes)
    g = np.nanmedian(rotation_angle_deg(r.world_from_global, tr["world_from_global"][None]), 0)
    assert g.max() < 3


def test_short_session_says_the_drift_is_not_significant(session):
    tr = session.truth
    r = imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                     LIMBS)
    # 4 s at 50 ppm moves the ends by 0.1 ms: below what the data resolve, said so.
    assert r.clock.drift == 0.0 and any("drift not measured" in n for n in r.notes)
    assert not any("drift not estimated" in n for n in r.notes)


def test_refinement_goes_on_until_the_clock_settles(session, monkeypatch):
    """A coarse clock two frames off (as the joint correlation's grid may leave it): the
    rounds against the calibration go on past ``refine_rounds`` until a round moves the
    clock by under ``refine_tol_frames``, and end within a quarter frame."""
    import imupose.video.imu_raw as imu_raw
    from imupose.imu.time_alignment import ClockAlignment

    def coarse(times, vision, imu_times, quats, config):
        n = vision.shape[1]
        return ClockAlignment(1.7 + 2.0 / 60, 0.0, np.full(n, 1.7), np.full(n, np.nan),
                              np.ones(n, bool), np.full((n, 3), np.nan), np.nan, [])

    calls = []
    real = imu_raw.refine_clock_with_calibration

    def counted(clock, *args, **kwargs):
        out = real(clock, *args, **kwargs)
        calls.append(out.imu_time(2.0) - clock.imu_time(2.0))
        return out

    monkeypatch.setattr(imu_raw, "align_imu_clock", coarse)
    monkeypatch.setattr(imu_raw, "refine_clock_with_calibration", counted)
    tr = session.truth
    r = imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                     LIMBS, ImuRawConfig(refine_rounds=2, refine_max_rounds=8))
    assert abs(r.clock.offset_s + r.clock.drift * 2.0 - 1.7) < 0.25 / 60
    assert 3 <= len(calls) <= 8  # two frames off: the second round still moves it
    if len(calls) < 8:  # it stopped because the last round hardly moved the clock
        assert abs(calls[-1]) <= 0.05 / 60 + 1e-12
    assert all(abs(c) > 0.05 / 60 for c in calls[1:-1])
    # refine_rounds=0: no refinement at all, whatever refine_max_rounds says
    calls.clear()
    imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                 LIMBS, ImuRawConfig(refine_rounds=0))
    assert calls == []


def test_a_calibration_file_still_gets_the_sub_frame_clock(session, monkeypatch):
    """With ``--imu-calibration`` read from a file, the clock is refined against the
    file's limb axes (and the heading tracked on this clip) as it is against a fresh
    calibration: from two frames off (a coarse grid) to within a quarter frame."""
    import imupose.video.imu_raw as imu_raw
    from imupose.imu.time_alignment import ClockAlignment

    tr = session.truth
    fresh = imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                         LIMBS)
    names = [str(n) for n in fresh.sensors]
    cal = {n: (fresh.world_from_global[len(tr["video_times_s"]) // 2, i],
               fresh.calibration.limb_axis_in_sensor[i]) for i, n in enumerate(names)}

    def coarse(times, vision, imu_times, quats, config):
        n = vision.shape[1]
        return ClockAlignment(1.7 + 2.0 / 60, 0.0, np.full(n, 1.7), np.full(n, np.nan),
                              np.ones(n, bool), np.full((n, 3), np.nan), np.nan, [])

    monkeypatch.setattr(imu_raw, "align_imu_clock", coarse)
    r = imu_from_raw(session.recording, np.arange(8), _poses(session), tr["video_times_s"],
                     LIMBS, calibration=cal)
    assert r.calibration_source == "file"
    assert abs(r.clock.offset_s + r.clock.drift * 2.0 - 1.7) < 0.25 / 60
    np.testing.assert_allclose(r.calibration.limb_axis_in_sensor,
                               fresh.calibration.limb_axis_in_sensor)  # the file's axes
