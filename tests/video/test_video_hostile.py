"""imupose video: IMU reliability on by default (a flipped sensor is dropped), and the
summary counts what was dropped (issue 17, part b)."""

from __future__ import annotations

import numpy as np
from _video_scene import TrackBackend, projected, rig, write_video

from imupose.skeleton import TOTALCAPTURE16 as SK
from imupose.synthetic.toy import toy_poses
from imupose.video import VideoConfig, run_video
from imupose.video.pipeline import summary_text


def test_flipped_imu_is_dropped_by_default_and_summary_counts_drops(tmp_path):
    cams = rig(3)
    truth = toy_poses(SK, 6, seed=4, fps=30.0)
    tracks = [projected([c], truth)[0] for c in cams]
    tracks[1][3] = np.nan  # view 2 sees nothing at frame 3
    tracks[2][3] = np.nan  # nor view 3: frame 3 has a single view
    videos = [write_video(tmp_path / f"{c.name}.avi", 6, c.image_size, seed=v)
              for v, c in enumerate(cams)]
    made = []

    def factory():
        made.append(TrackBackend(tracks[len(made) % 3]))
        return made[-1]

    idx = SK.imu_limb_indices
    d = truth[:, idx[:, 1]] - truth[:, idx[:, 0]]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d[:, 0] = -d[:, 0]  # a sensor mounted upside down
    imu = tmp_path / "imu.npz"
    np.savez(imu, limb_dirs=d, imu_limbs=np.array(SK.imu_limbs), frame_ids=np.arange(6))
    err = {}
    for reliability in (True, False):
        made.clear()
        cfg = VideoConfig(method="orpsm", method_options={"num_bins": 8, "min_bin_mm": 10.0},
                          offsets=(0, 0, 0), overlay=False, progress=False,
                          reliability=reliability)
        res = run_video(cams, videos, cfg, imu_file=imu, backend_factory=factory)
        e = np.linalg.norm(res.poses_3d - truth[res.frames[:, 0]], axis=-1)
        err[reliability] = np.nanmean(e[:, idx[0]])  # the flipped limb's joints
        assert np.isnan(res.poses_3d[3]).all()  # one view: no pose, not a guess
        assert (res.drop_reason[3] != 0).all() and (res.drop_reason[[0, 1, 2, 4, 5]] == 0).all()
        text = summary_text(res)
        assert "dropped: 16 joints NaN (no position 16; 1 whole frames)" in text
    assert err[True] < 40.0 < err[False]
