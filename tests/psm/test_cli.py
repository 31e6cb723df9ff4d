"""``imupose estimate BUNDLE --method psm|orpsm [--fuse]`` end to end on a tiny bundle."""

from __future__ import annotations

import dataclasses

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


@pytest.mark.parametrize("options", [["num_bins=8"],
                                     ["num_bins=4", "epsilon_mm=100", "recursive=false"]])
def test_estimate_command_names_an_empty_limb_shell(scene, tmp_path, options, capsys):
    """Bins so coarse that a short limb's length shell holds no grid offset (the shipped
    prior's 96.8 mm hips +- 150 mm at 250 mm bins): one error that names the options and
    the values that work, not an internal error (issue 19)."""
    lengths = scene.limb_lengths_mm.copy()
    lengths[[0, 3]] = 96.8  # rhip, lhip: limb_lengths_train.json
    bundle_path = tmp_path / "short_hips.npz"
    save_bundle(bundle_path, dataclasses.replace(scene.subset(slice(0, 2)),
                                                 limb_lengths_mm=lengths))
    args = ["estimate", str(bundle_path), "--method", "psm", "-o", str(tmp_path / "o.npz"),
            "--no-progress"]
    for kv in options:
        args += ["-O", kv]
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "num_bins >=" in err and "epsilon_mm >=" in err and "Traceback" not in err
    n = int(err.split("num_bins >= ")[1].split()[0])
    eps = float(err.split("epsilon_mm >= ")[1].split()[0])
    # the suggested values run
    for fix in (f"num_bins={n}", f"epsilon_mm={eps}"):
        extra = [kv for kv in options if not kv.startswith(fix.split("=")[0])]
        args = ["estimate", str(bundle_path), "--method", "psm", "-o",
                str(tmp_path / f"{fix}.npz"), "--no-progress", "-O", fix]
        for kv in extra:
            args += ["-O", kv]
        assert main(args) == 0, capsys.readouterr().err
