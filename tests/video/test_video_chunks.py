"""imupose video in chunks (bounded memory): the same outputs as everything at once.

Every method and the whole-sequence quantities (PSM limb lengths, IMU reliability
weights, ORN-fused limb lengths, offsets, swaps, the fusion figure's instant) are
checked with chunks of 1, 3 and 7 instants against ``chunk_frames=0`` (in memory).
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from _video_scene import TrackBackend, projected, rig, write_video

from imupose.errors import ImuposeError
from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.toy import toy_poses
from imupose.temporal import TemporalConfig
from imupose.video import VideoConfig, run_video
from imupose.video.chunks import DEFAULT_CHUNK_FRAMES, chunk_bounds
from imupose.video.io import probe_video
from imupose.video.spill import FrameSpill

PSM = {"num_bins": 8, "min_bin_mm": 10.0}


def _scene(tmp_path, lags=(0, 2, -1), num_frames=20, swap_view=None):
    """Videos of a toy motion, view v ``lags[v]`` frames ahead, an IMU file with one
    flipped sensor (reliability must matter), and a fake backend factory."""
    cams = rig(len(lags))
    T = num_frames + 2 * max(abs(x) for x in lags) + 2
    world = toy_poses(SK, T, seed=3, fps=30.0)
    base = max(abs(x) for x in lags) + 1
    tracks, videos = [], []
    for v, (cam, lag) in enumerate(zip(cams, lags)):
        x = projected([cam], world[base - lag: base - lag + num_frames])[0]
        if v == swap_view:  # left/right swapped in this view on some frames
            from imupose.video.flips import apply_swaps

            m = np.zeros((num_frames, 1, 2), bool)
            m[::3, 0, 0] = True
            x = apply_swaps(x[:, None], m, SK)[:, 0]
        # 2D noise: triangulated limb lengths then vary from frame to frame, so a
        # median taken per chunk would differ from the sequence's
        x = x + np.random.default_rng(v).normal(0.0, 0.3, x.shape)
        x[5, :4] = np.nan  # a few joints lost
        tracks.append(x)
        videos.append(write_video(tmp_path / f"{cam.name}.avi", num_frames, cam.image_size,
                                  seed=v))
    truth = world[base: base + num_frames]
    idx = SK.imu_limb_indices
    d = truth[:, idx[:, 1]] - truth[:, idx[:, 0]]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d[:, 2] = -d[:, 2]  # an upside-down sensor
    d[7] = np.nan  # a missing reading
    imu = tmp_path / "imu.npz"
    np.savez(imu, limb_dirs=d, imu_limbs=np.array(SK.imu_limbs), frame_ids=np.arange(num_frames))
    made = []

    def factory():
        made.append(TrackBackend(tracks[len(made) % len(tracks)]))
        return made[-1]

    return cams, videos, factory, imu


def _outputs(out):
    with np.load(out / "poses.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = json.loads((out / "poses.json").read_text())
    summary = [line for line in (out / "summary.txt").read_text().splitlines()
               if not line.startswith("time per stage")]
    return arrays, doc, summary


def _same(a, b, what):
    assert set(a) == set(b), what
    for k in a:
        x, y = a[k], b[k]
        assert x.shape == y.shape and x.dtype == y.dtype, (what, k)
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, equal_nan=True,
                                       err_msg=f"{what}: {k}")
        else:
            np.testing.assert_array_equal(x, y, err_msg=f"{what}: {k}")


CASES = {
    "triangulate": dict(method="triangulate"),
    "psm": dict(method="psm", method_options=PSM),
    "orpsm+reliability": dict(method="orpsm", method_options=PSM),
    "orpsm+reliability(triangulate)": dict(
        method="orpsm", method_options={**PSM, "reliability_source": "triangulate"}),
    "psm+fuse": dict(method="psm", method_options=PSM, fuse=True,
                     fuse_options={"num_depths": 8}),
    "triangulate+fuse+reliability": dict(method="triangulate", fuse=True,
                                         fuse_options={"num_depths": 8}),
    # the temporal stage: its halo spans several chunks of 1 and 3 instants
    "triangulate+smooth": dict(method="triangulate", smooth=TemporalConfig(window=5,
                                                                            max_gap=2)),
    "orpsm+reliability+smooth": dict(method="orpsm", method_options=PSM,
                                     smooth=TemporalConfig(method="gaussian", sigma=1.5)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_chunked_equals_in_memory(tmp_path, case):
    cams, videos, factory, imu = _scene(tmp_path, swap_view=1)
    kw = dict(max_offset=3, progress=False, overlay_height=32, save_bundle=True, **CASES[case])
    uses_imu = kw["method"] == "orpsm" or kw.get("fuse")
    ref = run_video(cams, videos, VideoConfig(chunk_frames=0, **kw),
                    imu_file=imu if uses_imu else None, backend_factory=factory,
                    out_dir=tmp_path / "mem")
    N = len(ref.frames)
    assert ref.offsets.tolist() == [0, 2, -1] and N == 17
    if case == "triangulate":
        assert ref.swaps[:, 1].any()  # the swap search ran on something
    want = _outputs(tmp_path / "mem")
    with np.load(tmp_path / "mem" / "bundle.npz", allow_pickle=False) as z:
        want_bundle = {k: z[k] for k in z.files}
    for chunk in (1, 3, 7):
        out = tmp_path / f"c{chunk}"
        res = run_video(cams, videos, VideoConfig(chunk_frames=chunk, **kw),
                        imu_file=imu if uses_imu else None, backend_factory=factory,
                        out_dir=out)
        np.testing.assert_allclose(res.poses_3d, ref.poses_3d, rtol=0, atol=1e-9,
                                   equal_nan=True)
        assert res.bundle is None and res.joints_2d is None  # nothing kept for the sequence
        got = _outputs(out)
        _same(got[0], want[0], f"{case} chunk {chunk} poses.npz")
        assert got[1] == want[1] and got[2] == want[2], f"{case} chunk {chunk}"
        with np.load(out / "bundle.npz", allow_pickle=False) as z:
            _same({k: z[k] for k in z.files}, want_bundle, f"{case} chunk {chunk} bundle")
        assert probe_video(out / "overlay.mp4").num_frames == N
        if kw.get("fuse"):
            assert (out / "fusion_frame.png").stat().st_size > 1000
            a, b = res.fusion_instant, ref.fusion_instant
            assert (a.n, a.v, a.j) == (b.n, b.v, b.j)
        assert not [p for p in os.listdir(out) if p.startswith(".")]  # no temporary left
    if kw.get("smooth") is not None:  # the per-frame poses kept beside the smoothed ones
        arrays = want[0]
        assert {"poses_3d_raw", "smooth_status"} <= set(arrays)
        assert not np.array_equal(arrays["poses_3d"], arrays["poses_3d_raw"], equal_nan=True)
        assert ref.smoothing is not None and ref.poses_3d_raw is not None
        assert any(line.startswith("temporal stage") for line in want[2])


def test_chunk_bounds_and_default():
    from imupose.commands.video import CHUNK_FRAMES_HELP_DEFAULT

    assert CHUNK_FRAMES_HELP_DEFAULT == DEFAULT_CHUNK_FRAMES
    assert chunk_bounds(7, 0) == [(0, 7)] == chunk_bounds(7, 7) == chunk_bounds(7, 9)
    assert chunk_bounds(7, 3) == [(0, 3), (3, 6), (6, 7)]
    with pytest.raises(ImuposeError, match="chunk_frames"):
        VideoConfig(chunk_frames=-1)


def test_frame_spill_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    a = rng.random((10, 2, 3, 4)).astype(np.float32)
    with FrameSpill((2, 3, 4), np.float32, tmp_path) as s:
        for i in range(0, 10, 4):
            s.append(a[i:i + 4])
        assert len(s) == 10 and s.shape == a.shape
        np.testing.assert_array_equal(s[3:8], a[3:8])
        np.testing.assert_array_equal(s[:], a)
        assert s[4:4].shape == (0, 2, 3, 4)
        assert not os.listdir(tmp_path)  # anonymous: freed by the OS even after a kill
        with pytest.raises(ImuposeError, match="shape"):
            s.append(np.zeros((1, 3, 3, 4)))
        with pytest.raises(IndexError):
            s.read(5, 11)


def test_interrupted_run_keeps_the_previous_outputs(tmp_path, monkeypatch):
    """A run stopped in the middle of the 3D stage replaces nothing and leaves no
    temporary file; the rerun completes and keeps the user's own files."""
    import imupose.video.pipeline as pipeline

    cams, videos, factory, _ = _scene(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "poses.npz").write_bytes(b"previous run")
    (out / "notes.txt").write_text("mine")
    real = pipeline.estimate_chunks

    def stopped(*args, **kwargs):
        for i, item in enumerate(real(*args, **kwargs)):
            if i == 2:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(pipeline, "estimate_chunks", stopped)
    cfg = VideoConfig(max_offset=3, progress=False, overlay_height=32, chunk_frames=3,
                      save_bundle=True)
    with pytest.raises(KeyboardInterrupt):
        run_video(cams, videos, cfg, backend_factory=factory, out_dir=out)
    assert sorted(os.listdir(out)) == ["notes.txt", "poses.npz"]
    assert (out / "poses.npz").read_bytes() == b"previous run"
    monkeypatch.setattr(pipeline, "estimate_chunks", real)
    res = run_video(cams, videos, cfg, backend_factory=factory, out_dir=out)
    assert sorted(os.listdir(out)) == ["bundle.npz", "notes.txt", "overlay.mp4", "poses.json",
                                       "poses.npz", "summary.txt"]
    assert (out / "notes.txt").read_text() == "mine"
    with np.load(out / "poses.npz") as z:
        assert z["poses_3d"].shape == res.poses_3d.shape
    assert "time per stage" in (out / "summary.txt").read_text()


def test_blocked_sync_and_swap_search_equal_one_block(tmp_path, monkeypatch):
    """The sub-frame sync cost and the swap search run in blocks of instants on long
    videos (bounded transients): the blocks change nothing."""
    import imupose.video.flips as flips
    import imupose.video.sync as sync

    cams, videos, factory, _ = _scene(tmp_path, swap_view=2)
    cfg = VideoConfig(max_offset=3, progress=False, overlay=False, chunk_frames=0)
    whole = run_video(cams, videos, cfg, backend_factory=factory)
    monkeypatch.setattr(sync, "SUBFRAME_BLOCK", 4)
    monkeypatch.setattr(flips, "SWAP_BLOCK", 5)
    blocked = run_video(cams, videos, cfg, backend_factory=factory)
    np.testing.assert_array_equal(blocked.sync.fractional, whole.sync.fractional)
    np.testing.assert_array_equal(blocked.sync.interval, whole.sync.interval)
    np.testing.assert_array_equal(blocked.swaps, whole.swaps)
    assert whole.swaps[:, 2].any()
    np.testing.assert_array_equal(blocked.poses_3d, whole.poses_3d)
