"""Clear errors for videos that do not fit the calibration, and for < 2 cameras."""

from __future__ import annotations

import numpy as np
import pytest
from _video_scene import IMAGE_SIZE, rig, write_video

from imupose.cli import main
from imupose.errors import ImuposeError, InputFileError
from imupose.formats.calibration.rig_json import save_rig
from imupose.video.io import check_videos, match_videos, probe_video, read_frames


def test_probe_and_read(tmp_path):
    path = write_video(tmp_path / "cam01.avi", 7)
    info = probe_video(path)
    assert info.size == IMAGE_SIZE and info.num_frames == 7 and info.fps == pytest.approx(30)
    frames = list(read_frames(path, 2, 3))
    assert len(frames) == 3 and frames[0].shape == (IMAGE_SIZE[1], IMAGE_SIZE[0], 3)
    assert len(list(read_frames(path, 5))) == 2


def test_unreadable_and_missing_videos(tmp_path):
    with pytest.raises(InputFileError, match="no such file"):
        probe_video(tmp_path / "nope.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all")
    with pytest.raises(InputFileError, match="bad.mp4"):
        probe_video(bad)


def test_frame_size_must_match_calibration(tmp_path):
    cams = rig(2)
    good = probe_video(write_video(tmp_path / "cam01.avi", 5))
    small = probe_video(write_video(tmp_path / "cam02.avi", 5, size=(48, 32)))
    with pytest.raises(InputFileError) as e:
        check_videos(cams, [good, small], max_offset=2)
    msg = str(e.value)
    assert "cam02.avi" in msg and "frame size" in msg and "96x64" in msg and "48x32" in msg
    rotated = probe_video(write_video(tmp_path / "rot.avi", 5, size=(64, 96)))
    with pytest.raises(InputFileError, match="rotated"):
        check_videos(cams, [good, rotated], max_offset=2)
    # codec padding (< 16 px at the right/bottom edge) is accepted with a warning
    padded = probe_video(write_video(tmp_path / "pad.avi", 5, size=(88, 64)))
    with pytest.warns(UserWarning, match="codec padding"):
        check_videos(cams, [good, padded], max_offset=2)


def test_frame_counts_must_agree(tmp_path):
    cams = rig(2)
    a = probe_video(write_video(tmp_path / "cam01.avi", 5))
    b = probe_video(write_video(tmp_path / "cam02.avi", 12))
    with pytest.raises(InputFileError) as e:
        check_videos(cams, [a, b], max_offset=3)
    assert "cam02.avi" in str(e.value) and "frame count" in str(e.value) and "12" in str(e.value)
    check_videos(cams, [a, b], max_offset=7)  # a 7-frame offset could explain it


def test_match_by_name_or_order(tmp_path):
    cams = rig(3)
    assert match_videos(cams, ["x/cam03.mp4", "cam01.mp4"]) == [2, 0]
    assert match_videos(cams, ["a.mp4", "b.mp4", "c.mp4"]) == [0, 1, 2]
    with pytest.raises(ImuposeError, match="2 videos for 3 cameras"):
        match_videos(cams, ["a.mp4", "b.mp4"])
    with pytest.raises(ImuposeError, match="at least 2 calibrated cameras"):
        match_videos(cams[:1], ["cam01.mp4", "cam02.mp4"])
    with pytest.raises(ImuposeError, match="at least 2 views"):
        match_videos(cams, ["cam01.mp4"])


def test_cli_reports_one_camera_calibration(tmp_path, capsys):
    calib = tmp_path / "one.json"
    save_rig(calib, rig(1))
    videos = [write_video(tmp_path / f"cam0{i}.avi", 4) for i in (1, 2)]
    code = main(["video", str(calib), *videos, "-o", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "at least 2 calibrated cameras" in err and "Traceback" not in err


def test_cli_imupose_backend_without_checkpoint_uses_the_shipped_model(tmp_path, capsys):
    """No ``--checkpoint``: the shipped network runs (what ``imupose synth --session``
    renders are made for) and, on videos that are not declared renders, says that they are
    out of its domain."""
    calib = tmp_path / "rig.json"
    save_rig(calib, rig(2))
    videos = [write_video(tmp_path / f"cam0{i}.avi", 4, seed=i) for i in (1, 2)]
    out = tmp_path / "out"
    code = main(["video", str(calib), *videos, "-o", str(out), "--no-progress",
                 "--backend", "imupose", "--offsets", "0,0", "--no-overlay"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "out of" in (captured.out + captured.err) and "domain" in captured.out + captured.err
    with np.load(out / "poses.npz") as z:
        assert z["poses_3d"].shape == (4, 16, 3)


def test_cli_video_runs_end_to_end_with_a_checkpoint(tmp_path, capsys):
    """``imupose video`` with the imupose backend (a tiny untrained network: only the
    command's plumbing is checked -- arguments, given offsets, outputs)."""
    import torch

    from imupose.models.checkpoint import build_model, save_checkpoint
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.training.config import TrainConfig

    cfg = TrainConfig()
    cfg.fusion.enabled = False
    cfg.model.arch, cfg.model.width, cfg.model.deconv_channels = "resnet18", 8, (16, 16, 16)
    cfg.data.image_size, cfg.data.heatmap_size = (64, 64), (16, 16)
    torch.manual_seed(0)
    ckpt = tmp_path / "model.pt"
    model = build_model(cfg.model_config(), TOTALCAPTURE16)
    torch.nn.init.constant_(model.pose_net.final_layer.bias, 0.5)  # positive heatmaps
    save_checkpoint(ckpt, model, cfg.model_config(), np.full(8, 300.0))
    calib = tmp_path / "rig.json"
    save_rig(calib, rig(2))
    videos = [write_video(tmp_path / f"cam0{i}.avi", 5 + i, seed=i) for i in (1, 2)]
    out = tmp_path / "out"
    code = main(["video", str(calib), *videos, "-o", str(out), "--backend", "imupose",
                 "--checkpoint", str(ckpt), "--offsets", "0,1", "--no-progress",
                 "--overlay-height", "48"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "cam02: +1" in captured.out and "reprojection error" in captured.out
    with np.load(out / "poses.npz") as z:
        assert z["poses_3d"].shape == (6, 16, 3) and z["offsets"].tolist() == [0, 1]
        assert (z["frames"][:, 1] == z["frames"][:, 0] + 1).all()
    assert probe_video(out / "overlay.mp4").num_frames == 6
    code = main(["video", str(calib), *videos, "-o", str(out), "--backend", "imupose",
                 "--checkpoint", str(ckpt), "--offsets", "1,1", "--no-progress"])
    assert code == 2 and "offsets" in capsys.readouterr().err
