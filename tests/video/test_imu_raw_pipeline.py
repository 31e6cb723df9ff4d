"""``--imu-raw`` end to end on tiny videos with a fake 2D backend (true 2D joints)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _video_scene import TrackBackend, projected, write_video

from imupose.formats.bundle import write_npz
from imupose.synthetic.session import (
    SessionConfig,
    build_session,
    sensor_map_yaml,
    write_recording,
)
from imupose.video import VideoConfig
from imupose.video.imu_raw import (
    ImuRawConfig,
    imu_summary_text,
    run_video_imu_raw,
    write_imu_outputs,
)


def test_imu_raw_path_runs_writes_and_reuses_its_calibration(tmp_path):
    s = build_session(SessionConfig(clip="002_07", frames=12, render=False, rig="ring:3",
                                    imu_offset_s=1.25, seed=4), progress=False)
    cams = s.cameras
    joints = s.truth["joints_3d"]
    tracks = projected(cams, joints)
    videos = [write_video(tmp_path / f"{c.name}.avi", len(joints), c.image_size, seed=v)
              for v, c in enumerate(cams)]
    made = []

    def factory():
        b = TrackBackend(tracks[len(made) % len(tracks)])
        made.append(b)
        return b

    rec = write_recording(tmp_path / "imu", s.recording, "csv")
    (tmp_path / "map.yaml").write_text(sensor_map_yaml(s.sensor_map))
    write_npz(tmp_path / "truth.npz", s.truth)
    cfg = VideoConfig(method="orpsm", method_options={},
                      offsets=(0, 0, 0), overlay=False, progress=False)
    calib = tmp_path / "suit.json"
    raw = ImuRawConfig(offset_s=1.25)  # 12 frames are too few to time the clock
    run = run_video_imu_raw(cams, videos, cfg, [str(rec[0])], None, str(tmp_path / "map.yaml"),
                            raw, str(calib), str(tmp_path / "truth.npz"),
                            backend_factory=factory)
    assert calib.exists() and run.imu.calibration_source == "video"
    assert run.result.limb_dirs.shape == (len(joints), 8, 3)
    assert run.result.method == "orpsm+reliability" and run.weights.shape == (len(joints), 8)
    assert np.isfinite(run.truth["mpjpe_mm"]) and run.truth["mpjpe_mm"] < 80
    assert abs(run.truth["offset_error_ms"]) < 1e-6
    text = imu_summary_text(run)  # with a truth: each sensor's own calibration errors
    assert "heading err" in text and "axis err" in text
    row = next(ln for ln in text.splitlines() if ln.startswith(run.truth["truth_sensors"][0]))
    assert float(row.split()[-2]) == pytest.approx(run.truth["global_deg"][0], abs=0.006)
    paths = write_imu_outputs(run, tmp_path)
    with np.load(paths["imu"], allow_pickle=False) as z:
        assert z["limb_dirs"].shape == (len(joints), 8, 3) and float(z["offset_s"]) == 1.25
        # the vision-only pass is kept, so PSM can be scored against ORPSM from the files
        np.testing.assert_array_equal(z["vision_poses_3d"], run.vision.poses_3d)
    png = Path(paths["imu_stages"]).read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000
    made.clear()
    again = run_video_imu_raw(cams, videos, cfg, [str(rec[0])], None, str(tmp_path / "map.yaml"),
                              raw, str(calib), backend_factory=factory)
    assert again.imu.calibration_source == "file"
    # in chunks of 5 instants (heatmaps on disk), writing the outputs: the same as in memory
    for chunk, out in ((0, "mem"), (5, "chunked")):
        made.clear()
        r = run_video_imu_raw(cams, videos, replace(cfg, chunk_frames=chunk), [str(rec[0])],
                              None, str(tmp_path / "map.yaml"), raw, str(calib),
                              backend_factory=factory, out_dir=tmp_path / out)
        if chunk == 0:
            ref = r
    np.testing.assert_allclose(r.result.poses_3d, ref.result.poses_3d, atol=1e-9, rtol=0)
    np.testing.assert_allclose(r.vision.poses_3d, ref.vision.poses_3d, atol=1e-9, rtol=0)
    assert r.result.method == ref.result.method == "orpsm+reliability"
    assert r.result.notes == ref.result.notes
    for out in ("mem", "chunked"):
        with np.load(tmp_path / out / "poses.npz") as z:
            np.testing.assert_allclose(z["poses_3d"], ref.result.poses_3d, atol=1e-9, rtol=0)


def test_imu_raw_flags_need_imu_raw(tmp_path, capsys):
    from imupose.cli import main

    args = ["video", "calib.json", "a.mp4", "b.mp4", "-o", str(tmp_path / "out")]
    assert main(args + ["--imu-offset", "1.0"]) == 2
    assert "go with --imu-raw" in capsys.readouterr().err
    assert main(args + ["--imu-raw", "x.csv", "--imu", "d.npz"]) == 2
    assert "not both" in capsys.readouterr().err


def test_imu_raw_fuse_passes_the_reliability_weights_to_the_fuser(tmp_path, monkeypatch):
    import functools

    import imupose.pipelines.estimate as est_mod
    from imupose.video.imu_raw import imu_summary_text

    s = build_session(SessionConfig(clip="002_07", frames=10, render=False, rig="ring:3",
                                    imu_offset_s=0.5, seed=2), progress=False)
    cams, joints = s.cameras, s.truth["joints_3d"]
    tracks = projected(cams, joints)
    videos = [write_video(tmp_path / f"{c.name}.avi", len(joints), c.image_size, seed=v)
              for v, c in enumerate(cams)]
    made = []

    def factory():
        b = TrackBackend(tracks[len(made) % len(tracks)])
        made.append(b)
        return b

    seen = {}
    orn = est_mod.FUSERS["orn"]

    @functools.wraps(orn)
    def spy(bundle, *args, **kwargs):
        seen["limb_dirs"] = bundle.limb_dirs
        seen["limb_weights"] = kwargs.get("limb_weights")
        return orn(bundle, *args, **kwargs)

    monkeypatch.setitem(est_mod.FUSERS, "orn", spy)
    rec = write_recording(tmp_path / "imu", s.recording, "csv")
    (tmp_path / "map.yaml").write_text(sensor_map_yaml(s.sensor_map))
    # chunk_frames=0 keeps the bundle and the fused heatmaps in the result to compare
    cfg = VideoConfig(method="orpsm", method_options={}, offsets=(0, 0, 0), overlay=False,
                      progress=False, fuse=True, chunk_frames=0)
    run = run_video_imu_raw(cams, videos, cfg, [str(rec[0])], None, str(tmp_path / "map.yaml"),
                            ImuRawConfig(offset_s=0.5), backend_factory=factory)
    assert run.result.method == "orpsm+fuse+reliability"
    assert run.result.fused_heatmaps is not None
    assert run.result.fused_heatmaps.shape == run.result.bundle.heatmaps.shape
    # The fuser saw the calibrated directions of the IMU stages and their weights.
    np.testing.assert_array_equal(seen["limb_dirs"], run.imu.limb_dirs)
    np.testing.assert_array_equal(seen["limb_weights"], run.weights)
    # Fusion with IMUs changes the heatmaps.
    assert not np.allclose(run.result.fused_heatmaps, run.result.bundle.heatmaps)
    text = imu_summary_text(run)
    assert "ORN fusion" in text and "reliability-weighted" in text

    made.clear()
    off = run_video_imu_raw(cams, videos, replace(cfg, reliability=False), [str(rec[0])], None,
                            str(tmp_path / "map.yaml"), ImuRawConfig(offset_s=0.5),
                            backend_factory=factory)
    assert off.result.method == "orpsm+fuse" and off.weights is None
    assert seen["limb_weights"] is None
    assert "unweighted (--no-reliability)" in imu_summary_text(off)


def _cli_session(tmp_path, monkeypatch):
    """A 30-frame session on disk and ``make_backend`` replaced by the true-joint backend
    (the command then runs as a user runs it)."""
    from imupose.formats.calibration.rig_json import save_rig
    from imupose.geometry.rig import Rig

    s = build_session(SessionConfig(clip="002_07", frames=30, render=False, rig="ring:3",
                                    imu_offset_s=1.25, seed=4), progress=False)
    cams, joints = s.cameras, s.truth["joints_3d"]
    tracks = projected(cams, joints)
    tracks[:, 10:13, 5] = np.nan  # a joint no view sees for 3 frames...
    tracks[:, 15:27, 9] = np.nan  # ...and another for 12: longer than max_gap
    videos = [write_video(tmp_path / f"{c.name}.avi", len(joints), c.image_size, seed=v)
              for v, c in enumerate(cams)]
    made = []

    def fake(name, **options):
        made.append(TrackBackend(tracks[len(made) % len(tracks)]))
        return made[-1]

    monkeypatch.setattr("imupose.video.pipeline.make_backend", fake)
    rec = write_recording(tmp_path / "imu", s.recording, "csv")
    (tmp_path / "map.yaml").write_text(sensor_map_yaml(s.sensor_map))
    write_npz(tmp_path / "truth.npz", s.truth)
    save_rig(tmp_path / "calib.json", Rig.from_cameras(cams))
    return videos, rec


@pytest.mark.parametrize("path", ["imu-raw", "triangulate"])
def test_video_cli_smooth_reaches_the_temporal_stage(tmp_path, monkeypatch, capsys, path):
    from imupose.cli import main
    from imupose.video.overlay import OverlayWriter

    videos, rec = _cli_session(tmp_path, monkeypatch)
    drawn = []
    add = OverlayWriter.add

    def spy(self, frames, poses, joints_2d):  # the overlay shows the smoothed poses
        drawn.append(np.array(poses))
        return add(self, frames, poses, joints_2d)

    monkeypatch.setattr(OverlayWriter, "add", spy)
    args = ["video", str(tmp_path / "calib.json"), *map(str, videos), "--offsets", "0,0,0",
            "--overlay-height", "32", "--no-progress", "--chunk-frames", "4", "--smooth",
            "--smooth-option", "max_gap=4", "-o", str(tmp_path / "out")]
    if path == "imu-raw":
        args += ["--imu-raw", str(rec[0]), "--imu-map", str(tmp_path / "map.yaml"),
                 "--imu-offset", "1.25", "--truth", str(tmp_path / "truth.npz")]
    assert main(args) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "temporal stage (Savitzky-Golay 7 frames order 2" in text and "gaps <= 4" in text
    if path == "imu-raw":
        assert "truth: temporal stage: MPJPE per-frame" in text
    with np.load(tmp_path / "out" / "poses.npz", allow_pickle=False) as z:
        raw, smooth, status = z["poses_3d_raw"], z["poses_3d"], z["smooth_status"]
    if path == "triangulate":  # (ORPSM places every joint: its poses have no gap)
        assert np.isnan(raw[10:13, 5]).all() and np.isnan(raw[15:27, 9]).all()
    # every gap of the per-frame poses: filled up to max_gap frames, else left NaN
    for j in range(raw.shape[1]):
        seen = np.isfinite(raw[:, j]).all(-1)
        d = np.diff(np.r_[0, (~seen).astype(int), 0])
        for s, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            inner = s > 0 and e < len(raw) and e - s <= 4
            assert np.isfinite(smooth[s:e, j]).all() == inner, (j, s, e)
            assert (status[s:e, j] == (2 if inner else 3)).all(), (j, s, e)
    doc = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert [f["joints_3d"] for f in doc["frames"]] == [
        [None if not np.isfinite(p).all() else [round(float(c), 2) for c in p] for p in pose]
        for pose in smooth]  # the smoothed poses
    assert doc["temporal_stage"].startswith("temporal stage")
    assert np.array_equal(np.concatenate(drawn), smooth, equal_nan=True)
