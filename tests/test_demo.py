"""imupose demo end to end on a tiny setting: a freshly initialised tiny ORN checkpoint, 4
frames at 64x64 -> 16x16, a coarse PSM; the report, tables and exports it writes."""

import json
import re

import numpy as np
import pytest
import torch

from imupose.cli import main
from imupose.errors import ImuposeError
from imupose.formats.poses import read_bvh_poses, read_trc
from imupose.pipelines.demo import (
    BASELINE,
    BEST,
    DemoConfig,
    asset_path,
    require_model,
    run_demo,
    shipped_model_path,
    write_outputs,
)
from imupose.psm.api import PSMConfig, load_limb_lengths
from imupose.skeleton import TOTALCAPTURE16
from imupose.training.config import TrainConfig


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from imupose.models.checkpoint import build_model, save_checkpoint

    cfg = TrainConfig()
    cfg.model.arch, cfg.model.width, cfg.model.deconv_channels = "resnet18", 8, (16, 16, 16)
    cfg.data.image_size, cfg.data.heatmap_size = (64, 64), (16, 16)
    cfg.fusion.enabled, cfg.fusion.options = True, {"num_depths": 8}
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    mc = cfg.model_config()
    save_checkpoint(path, build_model(mc, TOTALCAPTURE16), mc, np.full(8, 300.0))
    return path


@pytest.fixture(scope="module")
def demo_run(tiny_model, tmp_path_factory):
    torch.set_num_threads(1)
    cfg = DemoConfig(frames=4, model=str(tiny_model), progress=False,
                     psm=PSMConfig(min_bin_mm=30.0))
    result = run_demo(cfg)
    out = tmp_path_factory.mktemp("demo")
    messages = write_outputs(result, out, rerun=True)
    return result, out, messages


def test_demo_tables_and_outputs(demo_run):
    result, out, messages = demo_run
    b = result.bundle
    assert b.num_frames == 4 and b.num_views == 4
    assert result.dataset.images.shape == (4, 4, 64, 64, 3)
    assert {k: h.shape for k, h in result.heatmaps.items()} == {
        k: (4, 4, 16, 16, 16) for k in ("SN", "ORN same-view", "ORN")}
    # Fusion changed the IMU joints' heatmaps and left the others alone.
    diff = np.abs(result.heatmaps["ORN"] - result.heatmaps["SN"]).max(axis=(0, 1, 3, 4))
    imu_joints = np.unique(b.imu_limb_indices)
    assert (diff[imu_joints] > 0).all()
    assert np.allclose(diff[np.setdiff1d(np.arange(16), imu_joints)], 0)
    # The limb-length prior is the shipped training statistics, not the test frames'.
    np.testing.assert_array_equal(
        b.limb_lengths_mm, load_limb_lengths(asset_path("limb_lengths_train.json"),
                                             TOTALCAPTURE16))
    titles = [t.title for t in result.tables]
    assert titles[0].startswith("Table 1") and titles[1].startswith("Table 2")
    assert [r[0] for r in result.tables[0].rows][::3] == [
        "SN @1/2", "ORN same-view @1/2", "ORN @1/2"]
    assert [r[0] for r in result.tables[1].rows] == [
        "SN + PSM", "SN + ORPSM", "ORN + PSM", "ORN + ORPSM"]
    pck = np.array([v for _, v in result.tables[0].rows])
    assert ((pck >= 0) & (pck <= 100)).all()
    a, bb, rel = result.improvement()
    assert np.isclose(rel, (a - bb) / a)
    # Files: report, tables, estimates, exports; rerun either written or skipped clearly.
    for name in ("report.html", "tables.json", "tables.csv", "bundle.npz",
                 "orn_orpsm.bvh", "orn_orpsm.trc", "orn_orpsm.json",
                 "estimates/sn_psm.npz", "estimates/orn_orpsm.npz"):
        assert (out / name).is_file(), name
    data = json.loads((out / "tables.json").read_text())
    assert [t["title"] for t in data["tables"]] == titles
    assert data["frames"] == 4 and data["mpjpe_baseline_mm"] == pytest.approx(a)
    csv = (out / "tables.csv").read_text()
    assert csv.count("# ") == len(titles) and "ORN + ORPSM," in csv
    assert any("rerun" in m for m in messages)
    np.testing.assert_allclose(read_bvh_poses(out / "orn_orpsm.bvh", TOTALCAPTURE16).shape,
                               (4, 16, 3))
    assert read_trc(out / "orn_orpsm.trc")[2].shape == (4, 16, 3)


def test_demo_report_has_figures_and_tables(demo_run):
    _, out, _ = demo_run
    page = (out / "report.html").read_text()
    imgs = re.findall(r'<img alt="([a-z_0-9]+)" src="data:image/png;base64,', page)
    assert imgs == ["fusion", "per_frame", "reprojection_a", "reprojection_b", "skeleton_3d"]
    assert page.count('<table class="results">') == 4
    assert "Table 1: PCKh" in page and "Table 2: 3D MPJPE" in page
    assert BASELINE in page and BEST in page
    assert "src=\"http" not in page and "href=" not in page  # self-contained
    for name in imgs:
        assert (out / "figures" / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_evaluate_report_on_demo_outputs(demo_run, tmp_path):
    _, out, _ = demo_run
    code = main(["evaluate", str(out / "estimates/sn_psm.npz"),
                 str(out / "estimates/orn_orpsm.npz"), "--gt", str(out / "bundle.npz"),
                 "--report", str(tmp_path / "rep")])
    assert code == 0
    page = (tmp_path / "rep" / "report.html").read_text()
    assert page.count("<img ") == 4  # no fused heatmaps in these estimates: no Fig. 4
    assert "SN + PSM" in page and json.loads((tmp_path / "rep" / "tables.json").read_text())


def test_missing_model_is_a_clear_error(tmp_path):
    with pytest.raises(ImuposeError, match="missing"):
        require_model(tmp_path / "nope.pt")
    assert main(["demo", "--model", str(tmp_path / "nope.pt"), "--out", str(tmp_path)]) == 2
    if not shipped_model_path().is_file():
        with pytest.raises(ImuposeError, match="shipped demo model"):
            require_model(None)


def test_demo_config_rejects_zero_frames():
    with pytest.raises(ImuposeError, match="frames"):
        DemoConfig(frames=0)


def test_imupose_evaluate_on_the_demo_outputs_reproduces_its_tables(demo_run, capsys):
    """`imupose evaluate` on estimates/*.npz + bundle.npz prints the demo's numbers: the
    same rows of Table 1 (per heatmap set), Table 2, triangulation and PA-MPJPE, to the
    last bit (both score with imupose.evaluation under the same mask policy)."""
    result, out, _ = demo_run
    files = sorted((out / "estimates").glob("*.npz"))
    assert len(files) == 6
    capsys.readouterr()
    assert main(["evaluate", *map(str, files), "--gt", str(out / "bundle.npz"), "--json"]) == 0
    evaluated = {t["title"]: t for t in json.loads(capsys.readouterr().out)["tables"]}
    assert set(evaluated) == {"MPJPE", "PA-MPJPE", "PCKh of the 2D detections"}

    def rows(table):
        return {r["method"]: r["values"] for r in table["rows"]}

    demo = {t.title: t.to_dict() for t in result.tables}
    mpjpe, pa = rows(evaluated["MPJPE"]), rows(evaluated["PA-MPJPE"])
    for title in ("Table 2: 3D MPJPE", "3D MPJPE of triangulation"):
        for label, values in rows(demo[title]).items():
            assert mpjpe[label] == values, (title, label)
        # The notes of missing predictions are the same lines.
        assert set(demo[title]["notes"]) <= set(evaluated["MPJPE"]["notes"])
    assert rows(demo["PA-MPJPE (after similarity Procrustes)"]) == pa
    # Table 1: each estimate carries the 2D detections of its heatmaps (SN or ORN).
    pck = rows(evaluated["PCKh of the 2D detections"])
    checked = 0
    for label, values in rows(demo["Table 1: PCKh of the 2D joints"]).items():
        heatmaps, threshold = label.rsplit(" @", 1)
        if heatmaps == "ORN same-view":  # 2D only (Table 1), no 3D estimate file
            continue
        for method in ("triangulation", "PSM", "ORPSM"):
            assert pck[f"{heatmaps} + {method} @{threshold}"] == values, label
            checked += 1
    assert checked == 2 * 3 * 3
    assert demo["Table 1: PCKh of the 2D joints"]["notes"] == \
        evaluated["PCKh of the 2D detections"]["notes"]
    # ... and the printed digits.
    capsys.readouterr()
    assert main(["evaluate", str(out / "estimates/orn_orpsm.npz"),
                 "--gt", str(out / "bundle.npz")]) == 0
    text = capsys.readouterr().out
    t2 = next(t for t in result.tables if t.title.startswith("Table 2")).render()
    line = next(ln for ln in t2.splitlines() if ln.startswith("ORN + ORPSM"))
    assert line.split()[3:] == next(ln for ln in text.splitlines()
                                    if ln.startswith("ORN + ORPSM")).split()[3:]


def test_demo_estimates_are_what_estimate_returns(demo_run):
    result, out, _ = demo_run
    from imupose.formats.estimate_file import load_estimate

    assert list(result.estimates) == list(result.poses)
    for label, est in result.estimates.items():
        assert est.method == label and est.poses_3d is result.poses[label]
        back = load_estimate(out / "estimates" / f"{label.lower().replace(' + ', '_')}.npz")
        assert back.method == label and back.fps is not None
        np.testing.assert_array_equal(back.poses_3d, est.poses_3d)
        np.testing.assert_array_equal(back.joints_2d, est.joints_2d)
        np.testing.assert_array_equal(back.drop_reason, est.drop_reason)
        assert back.fused_heatmaps is None  # not written (size)
    np.testing.assert_array_equal(result.estimates["ORN + triangulation"].fused_heatmaps,
                                  result.heatmaps["ORN"])
