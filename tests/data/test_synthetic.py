"""The synthetic dataset builder and the ``imupose synth`` command on tiny scenes."""

from __future__ import annotations

import numpy as np
import pytest

from imupose.cli import main
from imupose.errors import ImuposeError
from imupose.formats.bundle import load_bundle
from imupose.geometry.camera import apply_affine, project_points
from imupose.imu import ImuCalibration, ImuNoiseConfig, limb_dirs_from_sensor_quats
from imupose.synthetic.scene import FRAME_ID_STRIDE, SceneConfig, build_synthetic_dataset


@pytest.fixture(scope="module")
def small():
    config = SceneConfig(clips=("002_03", "006_03"), rig="h36m:S9", step=7, max_frames=4,
                         image_size=(64, 48), heatmap_size=(32, 24), imu=ImuNoiseConfig(),
                         seed=3)
    return config, build_synthetic_dataset(config, progress=False)


def test_bundle_contents(small):
    config, data = small
    b = data.bundle
    assert b.heatmaps.shape == (8, 4, 16, 24, 32) and b.heatmaps.dtype == np.float32
    assert b.skeleton.name == "totalcapture16" and b.subject == "002_03+006_03"
    np.testing.assert_array_equal(b.frame_ids[:4], [0, 7, 14, 21])
    np.testing.assert_array_equal(b.frame_ids[4:], FRAME_ID_STRIDE + np.array([0, 7, 14, 21]))
    np.testing.assert_allclose(
        b.joints_2d, project_points(b.joints_3d[:, None], b.K, b.dist, b.R, b.t), atol=1e-9)
    # The crop is centred on the root: its projection lands near the heatmap centre
    # (distortion moves it slightly).
    root_hm = apply_affine(b.joints_2d[:, :, :1], b.heatmap_from_image)[:, :, 0]  # (N, V, 2)
    assert np.abs(root_hm - [15.5, 11.5]).max() < 2.0
    # Perfect IMUs: limb directions are the ground-truth ones.
    idx = b.imu_limb_indices
    d = b.joints_3d[:, idx[:, 1]] - b.joints_3d[:, idx[:, 0]]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    assert np.abs(b.limb_dirs - d).max() < 1e-6
    # The body stands on the floor of the Z-up world.
    assert b.joints_3d[..., 2].min() > 0 and np.median(b.joints_3d[:, 9, 2]) > 1300
    assert b.visibility.mean() > 0.6


def test_imu_raw_recalibrates_to_the_bundle_directions(small):
    _, data = small
    raw, b = data.imu_raw, data.bundle
    assert raw["quats"].shape == (8, 8, 4) and raw["sensor_to_bone"].shape == (2, 8, 4)
    for ci in range(2):
        sel = raw["clip_index"] == ci
        calib = ImuCalibration(raw["sensor_to_bone"][ci], raw["heading"][ci],
                               raw["limb_in_bone"][ci], raw["up"])
        dirs = limb_dirs_from_sensor_quats(raw["quats"][sel], calib)
        np.testing.assert_allclose(dirs, b.limb_dirs[sel], atol=1e-9)
    cb = data.clip_bundle("006_03")
    assert cb.subject == "006_03" and cb.action == "basketball" and cb.num_frames == 4


def test_seed_reproducible_and_changes_with_seed(small):
    config, data = small
    cfg = SceneConfig(**{**config.__dict__, "clips": ("002_03",)})
    a = build_synthetic_dataset(cfg, progress=False).bundle
    b = build_synthetic_dataset(cfg, progress=False).bundle
    np.testing.assert_array_equal(a.heatmaps, b.heatmaps)
    np.testing.assert_array_equal(a.joints_3d, b.joints_3d)
    cfg.seed = 4
    c = build_synthetic_dataset(cfg, progress=False).bundle
    assert np.abs(c.joints_3d - a.joints_3d).max() > 1.0


def test_config_errors():
    with pytest.raises(ImuposeError, match=r"clip .999_99.: no 999_99\.bvh\[\.xz\|\.gz\] in "):
        build_synthetic_dataset(SceneConfig(clips=("999_99",)), progress=False)
    with pytest.raises(ImuposeError, match="GB"):
        build_synthetic_dataset(SceneConfig(clips=("002_03",), max_memory_gb=0.01),
                                progress=False)
    with pytest.raises(ImuposeError):
        SceneConfig(step=0)
    with pytest.raises(ImuposeError):
        SceneConfig(image_size=(1, 64))


def test_synth_command_writes_bundle_imu_and_images(tmp_path, capsys):
    out = tmp_path / "synth"
    rc = main(["synth", "--clips", "002_03", "--rig", "ring:2", "--frames", "2", "--step", "9",
               "--ring-radius", "3000", "--ring-image-size", "640", "480",
               "--image-size", "32", "--images", "--out", str(out), "--seed", "1"])
    assert rc == 0, capsys.readouterr().err
    b = load_bundle(out / "bundle.npz")
    assert b.heatmaps.shape == (2, 2, 16, 8, 8) and b.limb_dirs.shape == (2, 8, 3)
    np.testing.assert_array_equal(b.image_size, [[640, 480], [640, 480]])
    np.testing.assert_allclose(np.linalg.norm(b.cameras()[0].center[:2]), 3000)
    raw = np.load(out / "imu_raw.npz")
    assert raw["quats"].shape == (2, 8, 4) and "sensor_to_bone" in raw
    img = np.load(out / "images.npz")
    assert img["images"].shape == (2, 2, 32, 32, 3) and img["images"].dtype == np.uint8
    assert img["joints_2d"].shape == (2, 2, 16, 2)
    assert (out / "scene.json").is_file()
    assert "wrote" in capsys.readouterr().out


def test_synth_command_user_errors(tmp_path, capsys):
    assert main(["synth", "--clips", "nope", "--out", str(tmp_path)]) == 2
    assert "nope" in capsys.readouterr().err
    # --split reads the resolved folder (here an empty one): one line naming clip and folder.
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["synth", "--split", "test", "--mocap-dir", str(empty), "--out",
                 str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "'002_03'" in err and str(empty) in err and "Traceback" not in err
