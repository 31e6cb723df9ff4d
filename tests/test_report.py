"""The evaluation report: figures present as embedded PNGs, tables as HTML/CSV/JSON, for a
bundle without rendered images (heatmap backgrounds) through ``imupose evaluate --report``."""

import json
import re

import numpy as np
import pytest

from imupose.cli import main
from imupose.errors import ImuposeError
from imupose.formats.bundle import save_bundle
from imupose.report import ReportData, table_html, write_report
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.scene import SceneConfig, build_synthetic_dataset
from imupose.tables import Table
from imupose.viz.common import CENTRE, LEFT, RIGHT, limb_colours, limb_side


@pytest.fixture(scope="module")
def scene():
    cfg = SceneConfig(clips=("002_03",), max_frames=3, step=10, image_size=(64, 64),
                      heatmap_size=(16, 16), seed=1)
    return build_synthetic_dataset(cfg, progress=False).bundle


def _images(page: str) -> list[str]:
    return re.findall(r'<img alt="([a-z_0-9]+)" src="data:image/png;base64,[A-Za-z0-9+/=]+"',
                      page)


def test_evaluate_report_with_fused_estimate(scene, tmp_path):
    gt = tmp_path / "gt.npz"
    save_bundle(gt, scene)
    base, fused = tmp_path / "tri.npz", tmp_path / "fused.npz"
    assert main(["estimate", str(gt), "--method", "triangulate", "-o", str(base),
                 "--no-progress"]) == 0
    assert main(["estimate", str(gt), "--method", "triangulate", "--fuse", "-o", str(fused),
                 "--fuse-option", "num_depths=8", "--no-progress"]) == 0
    out = tmp_path / "report"
    assert main(["evaluate", str(base), str(fused), "--gt", str(gt), "--report",
                 str(out)]) == 0
    page = (out / "report.html").read_text()
    assert _images(page) == ["fusion", "per_frame", "reprojection_a", "reprojection_b",
                             "skeleton_3d"]
    assert page.count('<table class="results">') == 3  # MPJPE, PA-MPJPE, PCKh
    tables = json.loads((out / "tables.json").read_text())
    assert [t["title"] for t in tables["tables"]][:2] == ["MPJPE", "PA-MPJPE"]
    assert tables["figures"] == [f"figures/{n}.png" for n in _images(page)]
    csv = (out / "tables.csv").read_text()
    assert csv.startswith("# MPJPE (mm)\nmethod,Hip,Knee,Ankle")
    assert "triangulate+fuse," in csv


def test_report_rejects_unknown_labels_and_escapes(scene, tmp_path):
    poses = {"a": scene.joints_3d}
    with pytest.raises(ImuposeError, match="no poses labelled 'b'"):
        ReportData("t", scene, poses, [], "a", "b")
    table = Table("<x>", ("c",))
    table.add_row("m&m", [float("nan")])
    html = table_html(table)
    assert "&lt;x&gt;" in html and "m&amp;m" in html and "<td>-</td>" in html


def test_report_without_imu_or_fusion_has_no_fig4(scene, tmp_path):
    rng = np.random.default_rng(0)
    noisy = scene.joints_3d + rng.normal(0, 20, scene.joints_3d.shape)
    data = ReportData("plain", scene, {"gt+noise": noisy, "gt": scene.joints_3d}, [],
                      "gt+noise", "gt", intro=["hello"])
    page = write_report(tmp_path, data).read_text()
    assert _images(page) == ["per_frame", "reprojection_a", "reprojection_b", "skeleton_3d"]
    assert "<p>hello</p>" in page


def test_limb_colours_by_side():
    sk = TOTALCAPTURE16
    sides = {sk.joint_names[c]: limb_side(sk, c) for _, c in sk.limbs}
    assert sides["lknee"] == "left" and sides["rwrist"] == "right" and sides["head"] == "centre"
    colours = dict(zip((sk.joint_names[c] for _, c in sk.limbs), limb_colours(sk)))
    assert (colours["lelbow"], colours["relbow"], colours["neck"]) == (LEFT, RIGHT, CENTRE)
