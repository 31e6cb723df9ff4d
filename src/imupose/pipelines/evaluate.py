"""``imupose evaluate``: estimate files against a ground-truth bundle -> tables (+ report).

Reads the estimate files (:func:`imupose.formats.estimate_file.load_estimate`: every
malformed key one error naming the file) and the bundle, scores them with
:func:`imupose.evaluation.evaluate` (MPJPE, PA-MPJPE and PCKh by joint type under an
explicit :class:`~imupose.evaluation.MaskPolicy`; frames matched by ``frame_ids``, else by
position) and, on request, writes the HTML report (:func:`imupose.report.evaluation_report`).
The demo scores with the same function, so this command on the demo's ``estimates/`` and
``bundle.npz`` prints the demo's numbers.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from imupose.evaluation import DEFAULT_POLICY, MaskPolicy, evaluate
from imupose.formats.bundle import Bundle, load_bundle
from imupose.formats.estimate_file import Estimate, load_estimate
from imupose.io_safety import command_inputs
from imupose.tables import Table


@dataclass
class Evaluation:
    """What :func:`evaluate_files` computed: the tables, the inputs, the report page."""

    tables: list[Table]
    estimates: list[Estimate]
    gt: Bundle
    report: Path | None = None


def evaluate_files(estimate_paths: list[str | os.PathLike], gt_path: str | os.PathLike,
                   policy: MaskPolicy = DEFAULT_POLICY,
                   report_dir: str | os.PathLike | None = None) -> Evaluation:
    """Score the estimate files against the bundle ``gt_path``; with ``report_dir`` also
    write the report there (never over one of the inputs)."""
    gt = load_bundle(gt_path)
    estimates = [load_estimate(p) for p in estimate_paths]
    tables = evaluate(estimates, gt, gt_path=str(gt_path), policy=policy)
    page = None
    if report_dir is not None:
        from imupose.report import evaluation_report

        with command_inputs(gt_path, *estimate_paths):  # the report never replaces them
            page = evaluation_report(report_dir, estimates, gt, tables, gt_path=str(gt_path))
    return Evaluation(tables, estimates, gt, page)
