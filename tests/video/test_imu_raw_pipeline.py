"""``--imu-raw`` end to end on tiny videos with a fake 2D backend (true 2D joints)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from _video_scene import TrackBackend, projected, write_video

from imupose.formats.bundle import write_npz
from imupose.synthetic.session import (
    SessionConfig,
    build_session,
    sensor_map_yaml,
    write_recording,
)
from imupose.video import VideoConfig
from imupose.video.imu_raw import ImuRawConfig, run_video_imu_raw, write_imu_outputs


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
    paths = write_imu_outputs(run, tmp_path)
    with np.load(paths["imu"], allow_pickle=False) as z:
        assert z["limb_dirs"].shape == (len(joints), 8, 3) and float(z["offset_s"]) == 1.25
        # the vision-only pass is kept, so PSM can be scored against ORPSM from the files
        np.testing.assert_array_equal(z["vision_poses_3d"], run.vision.poses_3d)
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
