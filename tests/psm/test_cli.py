"""``imupose estimate BUNDLE --method psm|orpsm [--fuse]`` end to end on a tiny bundle."""

from __future__ import annotations

import numpy as np
import pytest

from imupose.cli import main
from imupose.formats.bundle import save_bundle
from imupose.pipelines.methods import FUSERS


@pytest.fixture()
def bundle_path(scene, tmp_path):
    path = tmp_path / "scene.npz"
    save_bundle(path, scene.subset(slice(0, 2)))
    return path


@pytest.mark.parametrize("method", ["psm", "orpsm"])
def test_estimate_command(bundle_path, tmp_path, scene, method, capsys):
    out = tmp_path / "out.npz"
    rc = main(["estimate", str(bundle_path), "--method", method, "-o", str(out),
               "--no-progress", "-O", "orientation_weight=5.0"])
    assert rc == 0, capsys.readouterr().err
    poses = np.load(out)["poses_3d"]
    assert poses.shape == (2, 16, 3)
    assert np.linalg.norm(poses - scene.joints_3d[:2], axis=-1).mean() < 5.0


def test_estimate_command_rejects_unknown_option(bundle_path, tmp_path, capsys):
    rc = main(["estimate", str(bundle_path), "--method", "psm", "-o", str(tmp_path / "o.npz"),
               "--no-progress", "-O", "num_binz=8"])
    assert rc == 2
    assert "num_binz" in capsys.readouterr().err


def test_estimate_command_with_fusion(bundle_path, tmp_path, scene, capsys):
    if not FUSERS:
        pytest.skip("no --fuse fuser registered (imupose.fusion has not registered one)")
    out = tmp_path / "fused.npz"
    rc = main(["estimate", str(bundle_path), "--method", "orpsm", "--fuse", "-o", str(out),
               "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    data = np.load(out)
    assert data["fused_heatmaps"].shape == scene.heatmaps[:2].shape
    assert np.linalg.norm(data["poses_3d"] - scene.joints_3d[:2], axis=-1).mean() < 10.0
