"""The video pipeline end to end on tiny synthetic videos with a fake 2D backend."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from _video_scene import TrackBackend, projected, rig, write_video

from imupose.errors import ImuposeError, InputFileError
from imupose.geometry.rig import Rig
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.toy import toy_poses
from imupose.video import VideoConfig, run_video
from imupose.video.flips import apply_swaps, find_swaps
from imupose.video.io import probe_video


def _setup(tmp_path, lags, num_frames=24, sizes=None):
    """Videos whose view v starts ``lags[v]`` frames earlier than view 0; returns the
    cameras, video paths, backend factory and the true poses of view 0's frames."""
    cams = rig(len(lags))
    T = num_frames + 2 * max(abs(x) for x in lags) + 2
    world = toy_poses(TOTALCAPTURE16, T, seed=2, fps=30.0)
    base = max(abs(x) for x in lags) + 1
    tracks, videos = [], []
    for v, (cam, lag) in enumerate(zip(cams, lags)):
        shown = world[base - lag: base - lag + num_frames]  # view v's frames
        tracks.append(projected([cam], shown)[0])
        size = sizes[v] if sizes else cam.image_size
        videos.append(write_video(tmp_path / f"{cam.name}.avi", num_frames, size, seed=v))
    made = []

    def factory():
        b = TrackBackend(tracks[len(made) % len(tracks)])
        made.append(b)
        return b

    return cams, videos, factory, world[base: base + num_frames]


def test_end_to_end_triangulate(tmp_path):
    lags = [0, 2, -1]
    cams, videos, factory, truth = _setup(tmp_path, lags)
    out = tmp_path / "out"
    cfg = VideoConfig(max_offset=4, progress=False, overlay_height=64)
    res = run_video(cams, videos, cfg, backend_factory=factory, out_dir=out)
    assert res.offsets.tolist() == lags
    N = len(res.frames)
    assert N == 24 - 2 - 1 and (res.frames[:, 1] == res.frames[:, 0] + 2).all()
    err = np.linalg.norm(res.poses_3d - truth[res.frames[:, 0]], axis=-1)
    assert np.nanmax(err) < 15.0  # heatmap rendering + decoding, tiny 24x32 maps
    table = res.reprojection_table()
    assert [r["view"] for r in table] == ["cam01", "cam02", "cam03", "all"]
    assert all(r["median_px"] < 0.5 for r in table)
    assert not res.swaps.any()  # the fake backend never swaps

    with np.load(out / "poses.npz") as z:
        assert z["poses_3d"].shape == (N, 16, 3) and str(z["skeleton"]) == "totalcapture16"
        assert z["offsets"].tolist() == lags and z["frames"].shape == (N, 3)
        assert z["limb_lengths_mm"].shape == (N, 15)
    doc = json.loads((out / "poses.json").read_text())
    assert doc["offsets"] == {"cam01": 0, "cam02": 2, "cam03": -1} and len(doc["frames"]) == N
    assert "time offsets" in (out / "summary.txt").read_text()
    overlay = probe_video(out / "overlay.mp4")
    assert overlay.num_frames == N and overlay.size[1] == 64


def test_swapped_view_is_relabelled(tmp_path):
    cams, videos, factory, truth = _setup(tmp_path, [0, 0, 0, 0])

    def swapping_factory():
        b = factory()
        if len(swapping_factory.made) % 4 == 2:  # the third view swaps left and right
            b.joints_2d = apply_swaps(b.joints_2d[:, None], np.ones((len(b.joints_2d), 1, 2),
                                                                    bool), TOTALCAPTURE16)[:, 0]
        swapping_factory.made.append(b)
        return b

    swapping_factory.made = []
    cams4 = rig(4)
    cfg = VideoConfig(sync="none", overlay=False, progress=False)
    res = run_video(cams4, videos, cfg, backend_factory=swapping_factory)
    # (when the legs overlap in that view a swap changes little and the penalty keeps it)
    assert res.swaps[:, 2].mean() > 0.8 and not res.swaps[:, [0, 1, 3]].any()
    err = np.linalg.norm(res.poses_3d - truth, axis=-1)
    assert np.nanmedian(err) < 5.0 and np.nanmax(err) < 60.0
    kept = run_video(cams4, videos, VideoConfig(sync="none", overlay=False, progress=False,
                                                fix_swaps=False),
                     backend_factory=swapping_factory)
    kept_err = np.linalg.norm(kept.poses_3d - truth, axis=-1)
    assert np.nanmax(kept_err) > 50.0 and np.nanmax(kept_err) > 2 * np.nanmax(err)


def test_find_swaps_keeps_majority_labelling():
    cams = rig(3)
    poses = toy_poses(TOTALCAPTURE16, 5, seed=1)
    x = projected(cams, poses).transpose(1, 0, 2, 3)  # (N, V, J, 2)
    conf = np.ones(x.shape[:3])
    r = Rig.from_cameras(cams)
    assert not find_swaps(x, conf, r, TOTALCAPTURE16).any()
    truth_swap = np.zeros((5, 3, 2), bool)
    truth_swap[:, 0, 0] = True  # legs of view 0
    bad = apply_swaps(x, truth_swap, TOTALCAPTURE16)
    found = find_swaps(bad, conf, r, TOTALCAPTURE16)
    assert (found == truth_swap).all()


def test_psm_and_orpsm_with_imu_file(tmp_path):
    cams, videos, factory, truth = _setup(tmp_path, [0, 1, 0], num_frames=6)
    limbs = np.array(TOTALCAPTURE16.imu_limbs)
    idx = TOTALCAPTURE16.imu_limb_indices
    # IMU rows for cam01 frames 0..5 (the file's frame_ids), true limb directions
    d = truth[:, idx[:, 1]] - truth[:, idx[:, 0]]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d[2, 0] = np.nan  # a missing reading
    imu = tmp_path / "imu.npz"
    np.savez(imu, limb_dirs=d, imu_limbs=limbs, frame_ids=np.arange(6))
    opts = {"num_bins": 8, "min_bin_mm": 10.0}
    for method in ("psm", "orpsm"):
        # 6 frames are too few to estimate offsets: give them (the --offsets path)
        cfg = VideoConfig(method=method, method_options=opts, offsets=(0, 1, 0), max_offset=2,
                          overlay=False, progress=False)
        res = run_video(cams, videos, cfg, imu_file=imu, backend_factory=factory)
        assert res.offsets.tolist() == [0, 1, 0]
        err = np.linalg.norm(res.poses_3d - truth[res.frames[:, 0]], axis=-1)
        assert np.nanmedian(err) < 40.0, method
        assert res.limb_dirs.shape == (len(res.frames), 8, 3)


def test_bad_imu_file(tmp_path):
    cams, videos, factory, _ = _setup(tmp_path, [0, 0], num_frames=4)
    bad = tmp_path / "imu.npz"
    np.savez(bad, limb_dirs=np.ones((4, 8, 3)))
    cfg = VideoConfig(sync="none", overlay=False, progress=False)
    with pytest.raises(InputFileError, match="unit vectors"):
        run_video(cams, videos, cfg, imu_file=bad, backend_factory=factory)


def test_size_mismatch_through_the_pipeline(tmp_path):
    cams, videos, factory, _ = _setup(tmp_path, [0, 0], num_frames=4,
                                      sizes=[(96, 64), (160, 120)])
    with pytest.raises(InputFileError, match="cam02.avi: frame size"):
        run_video(cams, videos, VideoConfig(progress=False), backend_factory=factory)


def test_fuse_writes_the_real_frame_figure(tmp_path):
    cams, videos, factory, truth = _setup(tmp_path, [0, 0, 0], num_frames=4)
    idx = TOTALCAPTURE16.imu_limb_indices
    d = truth[:, idx[:, 1]] - truth[:, idx[:, 0]]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    imu = tmp_path / "imu.npz"
    np.savez(imu, limb_dirs=d, imu_limbs=np.array(TOTALCAPTURE16.imu_limbs),
             frame_ids=np.arange(4))
    cfg = VideoConfig(offsets=(0, 0, 0), max_offset=1, overlay=False, progress=False,
                      fuse=True, fuse_options={"num_depths": 16})
    res = run_video(cams, videos, cfg, imu_file=imu, backend_factory=factory,
                    out_dir=tmp_path / "out")
    assert res.method == "triangulate+fuse"
    assert res.fused_heatmaps is None and res.fusion_instant.fused.shape[0] == 1
    mem = run_video(cams, videos, replace(cfg, chunk_frames=0), imu_file=imu,
                    backend_factory=factory)
    assert mem.fused_heatmaps.shape == mem.bundle.heatmaps.shape
    assert (tmp_path / "out" / "fusion_frame.png").stat().st_size > 1000
    with pytest.raises(ImuposeError, match="--imu"):
        run_video(cams, videos, cfg, backend_factory=factory)


def test_plausibility_flags():
    from imupose.video.plausibility import plausibility_flags

    reproj = [{"view": "cam01", "median_px": 12.0}, {"view": "cam02", "median_px": 208.0},
              {"view": "all", "median_px": 110.0}]
    limbs = [{"limb": "rknee-rankle", "median_mm": 950.0},
             {"limb": "lknee-lankle", "median_mm": 400.0},
             {"limb": "root-belly", "median_mm": 268.0}]  # trunk: not checked
    flags = plausibility_flags(reproj, limbs)
    assert len(flags) == 2
    assert flags[0].startswith("cam02") and "rknee-rankle" in flags[1]
    assert plausibility_flags(reproj[:1], limbs[1:]) == []


def test_checkpoint_training_domain():
    from imupose.models.checkpoint import training_domain

    assert training_domain({"config": {"data": {"source": "rendered"}}})["domain"] == \
        "synthetic"
    assert training_domain({"config": {"data": {"source": "h36m"}}})["domain"] == "real"
    rec = {"trained_on": {"source": "h36m", "domain": "real"},
           "config": {"data": {"source": "synthetic"}}}
    assert training_domain(rec) == {"source": "h36m", "domain": "real"}
    assert training_domain({"config": {"data": {"source": "other"}}})["domain"] == "unknown"


def test_domain_warning_only_on_videos_not_declared_renders(tmp_path):
    from imupose.formats.rendered import write_rendered_manifest

    cams, videos, factory, _ = _setup(tmp_path, [0, 0], num_frames=8)
    warning = "trained only on synthetic renders: out of its domain on real video"

    def warned():
        b = factory()
        b.domain_warning = warning
        return b

    cfg = VideoConfig(progress=False, overlay=False, sync="none")
    with pytest.warns(UserWarning, match="synthetic renders"):
        res = run_video(cams, videos, cfg, backend_factory=warned)
    assert warning in res.notes
    write_rendered_manifest(tmp_path, videos[:1])  # one video declared: still warned
    with pytest.warns(UserWarning, match="synthetic renders"):
        assert warning in run_video(cams, videos, cfg, backend_factory=warned).notes
    write_rendered_manifest(tmp_path, videos)  # imupose's own renders: its domain
    assert warning not in run_video(cams, videos, cfg, backend_factory=warned).notes
