r"""The evaluation report: a self-contained HTML page plus the tables as CSV and JSON.

:func:`write_report` writes into ``DIR``::

    report.html        tables + figures, PNGs embedded as base64 (one file, no links)
    tables.json        every table (imupose.tables.Table.to_dict), plus run facts
    tables.csv         every table, each under a "# title (unit)" line
    figures/*.png      the figures as files (the same images the page embeds)

Figures (each when its inputs are there):

- ``fusion``: heatmaps before and after ORN's fusion (paper Fig. 4,
  :mod:`imupose.viz.fusion_figure`) at the (frame, view, IMU joint) where fusion moved the
  heatmap peak closest to the truth (or, without fused heatmaps, where it was worst);
- ``per_frame``: per-frame MPJPE of the baseline and its difference to the compared
  method (Fig. 5, :mod:`imupose.viz.errors_figure`);
- ``reprojection_*``: both methods' 3D poses projected onto the views of the frame the
  compared method improves most, left/right limbs coloured (Fig. 6,
  :mod:`imupose.viz.reprojection`);
- ``skeleton_3d``: the compared method against the ground truth in 3D
  (:mod:`imupose.viz.skeleton3d`).

Ground truth enters only here, to score and to pick which frames to show.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle
from imupose.formats.estimate_file import Estimate
from imupose.io_safety import check_output, ensure_output_dir, write_bytes, write_text
from imupose.metrics import joint_errors
from imupose.tables import Table


@dataclass
class Figure:
    name: str
    caption: str
    png: bytes


@dataclass
class ReportData:
    """Inputs of :func:`write_report`.

    Attributes:
        title: page title. intro: paragraphs shown above the tables (plain text).
        gt: the ground-truth bundle (rig, crops, ``joints_3d``; heatmaps = "before fusion").
        poses: label -> ``(N, J, 3)`` mm, frames aligned with ``gt``.
        tables: the tables to show and write.
        baseline, compared: labels of ``poses`` compared in Figs. 5 and 6.
        images: ``(N, V, H, W, 3)`` uint8 view crops, with ``crop_from_image`` ``(N, V, 2,
            3)`` (image px -> crop px); None: heatmaps are the figures' backgrounds.
        heatmaps_after: ``(N, V, J, h, w)`` fused heatmaps (None: computed for the shown
            frame when the bundle has IMU directions and ``fusion`` is set).
        fusion: :class:`imupose.fusion.FusionConfig` for the Fig. 4 per-view responses.
        clip_index, clip_names: clip of each frame (separators in Fig. 5).
        facts: extra key/values for ``tables.json`` (wall time, model, ...).
    """

    title: str
    gt: Bundle
    poses: dict[str, np.ndarray]
    tables: list[Table]
    baseline: str
    compared: str
    intro: list[str] = field(default_factory=list)
    images: np.ndarray | None = None
    crop_from_image: np.ndarray | None = None
    heatmaps_after: np.ndarray | None = None
    fusion: object | None = None
    clip_index: np.ndarray | None = None
    clip_names: tuple[str, ...] | None = None
    facts: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in (self.baseline, self.compared):
            if key not in self.poses:
                raise ImuposeError(f"report: no poses labelled {key!r}; have {list(self.poses)}")
        if self.gt.joints_3d is None:
            raise ImuposeError("report: the ground-truth bundle has no joints_3d")


def _slug(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", title.lower()).strip("_")[:48]


# --------------------------------------------------------------------------- figures


def _fusion_figure(data: ReportData) -> Figure | None:
    """Fig. 4 at the most instructive (frame, view, IMU joint)."""
    gt = data.gt
    if gt.limb_dirs is None or (data.fusion is None and data.heatmaps_after is None):
        return None
    import torch

    from imupose.evaluation import gt_joints_2d
    from imupose.fusion import FusionConfig, OrientationFusion, imu_limb_lengths
    from imupose.geometry.camera import apply_affine
    from imupose.viz.common import figure_png
    from imupose.viz.fusion_figure import per_view_responses, plot_fusion_example

    limbs = gt.imu_limb_indices  # (L, 2)
    joints = np.unique(limbs)
    before = gt.heatmaps[:, :, joints]  # (N, V, Ji, h, w)
    truth = apply_affine(gt_joints_2d(gt), gt.heatmap_from_image)[:, :, joints]  # (N,V,Ji,2)
    h, w = before.shape[-2:]

    def peak_error(hm):
        flat = hm.reshape(*hm.shape[:3], -1).argmax(-1)  # (N, V, Ji)
        xy = np.stack((flat % w, flat // w), -1).astype(np.float64)
        return np.linalg.norm(xy - truth, axis=-1)

    inside = np.all((truth >= 0) & (truth <= np.array([w - 1, h - 1])), -1)
    score = peak_error(before)
    if data.heatmaps_after is not None:
        score = score - peak_error(data.heatmaps_after[:, :, joints])
    score = np.where(inside & np.isfinite(score), score, -np.inf)
    n, v, k = np.unravel_index(int(np.argmax(score)), score.shape)
    j = int(joints[k])
    cfg = data.fusion if data.fusion is not None else FusionConfig()
    layer = OrientationFusion(FusionConfig(**{**vars(cfg), "mode": "cross"}), limbs)
    lengths = imu_limb_lengths(gt.skeleton, limbs, gt.limb_lengths_mm)
    hm = torch.from_numpy(np.ascontiguousarray(gt.heatmaps[n:n + 1]))  # (1, V, J, h, w)
    args = (gt.K, gt.dist, gt.R, gt.t, gt.heatmap_from_image[n:n + 1], gt.limb_dirs[n:n + 1],
            lengths)
    responses = per_view_responses(layer, hm, *args, view=int(v), joint=j)
    if data.heatmaps_after is not None:
        fused = data.heatmaps_after[n, v, j]
    else:
        with torch.no_grad():
            fused = layer(hm, *args)[0, v, j].numpy()
    names = [str(c) for c in gt.camera_names] if gt.camera_names is not None else None
    fig = plot_fusion_example(gt.heatmaps[n, v, j], fused, responses, truth[n, v, k],
                              gt.skeleton.joint_names[j], names, int(v))
    caption = (f"Heatmaps before and after ORN's cross-view fusion (paper Fig. 4): joint "
               f"{gt.skeleton.joint_names[j]}, frame {n}, view {v}. Left: the network's "
               "heatmap; middle: for each view, the max over depth of the linked joint's "
               "heatmap along the IMU-oriented limb (the lines fusion adds); right: fused. "
               "Green +: ground truth, blue o: argmax.")
    return Figure("fusion", caption, figure_png(fig))


def _per_frame_figure(data: ReportData, err: dict[str, np.ndarray]) -> Figure:
    from imupose.viz.common import figure_png
    from imupose.viz.errors_figure import plot_per_frame_errors

    a = np.nanmean(err[data.baseline], axis=1)
    b = np.nanmean(err[data.compared], axis=1)
    fig = plot_per_frame_errors(a, b, data.baseline, data.compared, data.clip_index,
                                data.clip_names)
    return Figure("per_frame", f"Per-frame MPJPE of {data.baseline} (top) and the difference "
                  f"{data.compared} minus {data.baseline} (bottom; green: better), as in the "
                  "paper's Fig. 5. Dotted lines separate clips.", figure_png(fig))


def _backgrounds(data: ReportData, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(V, H, W[, 3])`` panel backgrounds of frame ``n`` and their ``(V, 2, 3)``
    image -> panel affines."""
    if data.images is not None and data.crop_from_image is not None:
        return data.images[n], data.crop_from_image[n]
    return data.gt.heatmaps[n].max(axis=1), data.gt.heatmap_from_image[n]


def _reprojection_figures(data: ReportData, err: dict[str, np.ndarray]) -> list[Figure]:
    from imupose.viz.common import figure_png
    from imupose.viz.reprojection import panel_points, plot_reprojection

    gt = data.gt
    gain = np.nanmean(err[data.baseline], 1) - np.nanmean(err[data.compared], 1)
    n = int(np.nanargmax(np.where(np.isfinite(gain), gain, -np.inf))) if np.isfinite(
        gain).any() else 0
    bg, affine = _backgrounds(data, n)
    names = [str(c) for c in gt.camera_names] if gt.camera_names is not None else None
    truth = panel_points(gt.joints_3d[n], gt.K, gt.dist, gt.R, gt.t, affine)
    out = []
    for key, label in ((data.baseline, "a"), (data.compared, "b")):
        pts = panel_points(data.poses[key][n], gt.K, gt.dist, gt.R, gt.t, affine)
        e = float(np.nanmean(err[key][n]))
        fig = plot_reprojection(bg, pts, gt.skeleton, truth, names,
                                title=f"{key}: frame {n}, MPJPE {e:.1f} mm")
        out.append(Figure(f"reprojection_{label}", f"{key} reprojected onto the views of "
                          f"frame {n} (paper Fig. 6): left limbs blue, right red, ground "
                          "truth thin green.", figure_png(fig)))
    return out


def _skeleton_figure(data: ReportData, err: dict[str, np.ndarray]) -> Figure:
    from imupose.viz.common import figure_png
    from imupose.viz.skeleton3d import plot_skeletons_3d

    N = data.gt.num_frames
    frames = sorted(set(np.linspace(0, N - 1, min(3, N)).round().astype(int).tolist()))
    est = data.poses[data.compared][frames]
    titles = [f"frame {f}: {np.nanmean(err[data.compared][f]):.1f} mm" for f in frames]
    fig = plot_skeletons_3d(est, data.gt.joints_3d[frames], data.gt.skeleton, titles,
                            label=data.compared)
    return Figure("skeleton_3d", f"{data.compared} in 3D (solid, coloured by side) against "
                  "the ground truth (dashed green), world frame, mm.", figure_png(fig))


def make_figures(data: ReportData) -> list[Figure]:
    """All figures whose inputs ``data`` has (see the module docstring)."""
    err = {k: joint_errors(p, data.gt.joints_3d) for k, p in data.poses.items()}
    figs = []
    fusion = _fusion_figure(data)
    if fusion is not None:
        figs.append(fusion)
    figs.append(_per_frame_figure(data, err))
    figs.extend(_reprojection_figures(data, err))
    figs.append(_skeleton_figure(data, err))
    return figs


# --------------------------------------------------------------------------- page

_CSS = """
body{font-family:system-ui,sans-serif;max-width:1300px;margin:24px auto;color:#222;
background:#fff;line-height:1.4}
h1{font-size:24px} h2{font-size:18px;margin-top:28px}
table{border-collapse:collapse;margin:8px 0 4px 0;font-size:13px}
th,td{border:1px solid #bbb;padding:3px 8px;text-align:right}
th:first-child,td:first-child{text-align:left}
th{background:#eee} .notes{font-size:12px;color:#555;margin:0 0 10px 0}
figure{margin:16px 0} figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:13px;color:#444;max-width:1100px}
pre{background:#f6f6f6;padding:8px;font-size:12px}
"""


def table_html(table: Table) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in ("Method", *table.columns))
    rows = []
    for label, values in table.rows:
        cells = "".join(f"<td>{html.escape(table._cell(v))}</td>" for v in values)
        rows.append(f"<tr><td>{html.escape(label)}</td>{cells}</tr>")
    title = html.escape(table.title + (f" ({table.unit})" if table.unit else ""))
    notes = "".join(f"<div>{html.escape(n)}</div>" for n in table.notes)
    return (f'<h2>{title}</h2>\n<table class="results"><thead><tr>{head}</tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table>\n<div class="notes">{notes}</div>')


def page_html(data: ReportData, figures: list[Figure]) -> str:
    intro = "".join(f"<p>{html.escape(p)}</p>" for p in data.intro)
    tables = "\n".join(table_html(t) for t in data.tables)
    figs = "\n".join(
        f'<figure id="fig-{f.name}"><img alt="{html.escape(f.name)}" '
        f'src="data:image/png;base64,{base64.b64encode(f.png).decode("ascii")}">'
        f"<figcaption>{html.escape(f.caption)}</figcaption></figure>"
        for f in figures)
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(data.title)}</title><style>{_CSS}</style></head>\n<body>"
            f"<h1>{html.escape(data.title)}</h1>\n{intro}\n{tables}\n<h2>Figures</h2>\n{figs}"
            "\n</body></html>\n")


def write_tables(out_dir: str | os.PathLike, tables: list[Table], facts: dict | None = None):
    """``tables.json`` and ``tables.csv`` in ``out_dir``."""
    out = Path(out_dir)
    payload = {"tables": [t.to_dict() for t in tables], **(facts or {})}
    write_text(out / "tables.json", json.dumps(payload, indent=1, default=str) + "\n")
    write_text(out / "tables.csv",
               "\n".join(f"# {t.title} ({t.unit})\n{t.to_csv()}" for t in tables))


def write_report(out_dir: str | os.PathLike, data: ReportData) -> Path:
    """Write the report (module docstring) into ``out_dir``; returns ``report.html``."""
    out = Path(out_dir)
    ensure_output_dir(out)
    ensure_output_dir(out / "figures")
    for name in ("report.html", "tables.json", "tables.csv"):
        check_output(out / name)  # before the figures are drawn
    figures = make_figures(data)
    for f in figures:
        write_bytes(out / "figures" / f"{f.name}.png", f.png)
    write_tables(out, data.tables, {**data.facts,
                                    "figures": [f"figures/{f.name}.png" for f in figures]})
    page = out / "report.html"
    write_text(page, page_html(data, figures))
    return page


def evaluation_report(out_dir: str | os.PathLike, estimates: list[Estimate], gt: Bundle,
                      tables: list[Table], gt_path: str | None = None) -> Path:
    """The report of ``imupose evaluate --report DIR`` for any estimate/bundle pair.

    ``estimates`` as :func:`imupose.formats.estimate_file.load_estimate` returns them;
    frames are those of the first estimate (matched to ``gt`` by ``frame_ids``, else by
    position, :func:`imupose.evaluation.match_frames`). Figs. 5 and 6 compare the first
    estimate (baseline) with the last; Fig. 4 appears when the last estimate carries
    ``fused_heatmaps`` (in memory, or in its file) and the bundle IMU directions.
    """
    from imupose.evaluation import match_frames, unique_label
    from imupose.formats.estimate_file import load_estimate

    if not estimates:
        raise ImuposeError("report: no estimates")
    frames = match_frames(estimates[0], gt, gt_path)
    sub = gt.subset(frames)
    poses: dict[str, np.ndarray] = {}
    for est in estimates:
        idx = match_frames(est, gt, gt_path)
        lookup = {int(f): i for i, f in enumerate(idx)}
        if not set(frames.tolist()) <= set(lookup):
            raise ImuposeError(f"report: {est.method} does not cover the frames of "
                               f"{estimates[0].method}")
        poses[unique_label(est.method, poses)] = est.poses_3d[[lookup[int(f)] for f in frames]]
    labels = list(poses)
    last = estimates[-1]
    fh = last.fused_heatmaps
    if fh is None and last.path is not None:
        fh = load_estimate(last.path, fused_heatmaps=True).fused_heatmaps
    fused = None
    if fh is not None and fh.shape[1:] == gt.heatmaps.shape[1:]:
        pos = {int(f): i for i, f in enumerate(match_frames(last, gt))}
        fused = fh[[pos[int(f)] for f in frames]].astype(np.float32)
    intro = [f"Ground truth: {gt_path or 'bundle'} ({sub.num_frames} frames, "
             f"{sub.num_views} views, skeleton {sub.skeleton.name}).",
             "Estimates: " + ", ".join(f"{e.method} ({e.path or '-'})"
                                       for e in estimates) + "."]
    data = ReportData(title="imupose evaluation report", gt=sub, poses=poses, tables=tables,
                      baseline=labels[0], compared=labels[-1], intro=intro,
                      heatmaps_after=fused, facts={"gt": gt_path, "estimates": [
                          e.path for e in estimates]})
    return write_report(out_dir, data)
