"""``imupose evaluate OUT.npz [OUT2.npz ...] --gt BUNDLE``: paper-style error tables.

One row per estimate file (its method); MPJPE and PA-MPJPE by joint type, and PCKh of
the 2D detections when the estimates carry ``joints_2d``. ``--json`` / ``--csv`` print
machine-readable output instead of aligned text. ``--report DIR`` also writes the HTML
report with figures (:func:`imupose.report.evaluation_report`).
"""

from __future__ import annotations

import argparse
import json
import sys

HELP = "MPJPE / PA-MPJPE / PCKh tables"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("estimates", nargs="+", metavar="OUT.npz",
                        help="output(s) of imupose estimate")
    parser.add_argument("--gt", required=True, metavar="BUNDLE",
                        help="bundle with the ground truth joints_3d")
    fmt = parser.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print JSON")
    fmt.add_argument("--csv", action="store_true",
                     help="print CSV (tables separated by a blank line)")
    parser.add_argument("--report", metavar="DIR", default=None,
                        help="also write the HTML report (figures, tables as CSV/JSON) to DIR")


def run(args: argparse.Namespace) -> int:
    from imupose.formats.bundle import load_bundle
    from imupose.io_safety import command_inputs
    from imupose.pipelines.evaluate import evaluate, read_estimate

    gt = load_bundle(args.gt)
    estimates = [read_estimate(p) for p in args.estimates]
    tables = evaluate(estimates, gt, gt_path=args.gt)
    if args.report:
        from imupose.report import evaluation_report

        with command_inputs(args.gt, *args.estimates):  # the report never replaces them
            page = evaluation_report(args.report, estimates, gt, tables, gt_path=args.gt)
        print(f"report: {page}", file=sys.stderr)
    if args.json:
        print(json.dumps({"tables": [t.to_dict() for t in tables]}, indent=2))
    elif args.csv:
        print("\n".join(f"# {t.title} ({t.unit})\n{t.to_csv()}" for t in tables))
    else:
        print("\n\n".join(t.render() for t in tables))
    return 0
