"""``imupose evaluate OUT.npz [OUT2.npz ...] --gt BUNDLE``: paper-style error tables.

One row per estimate file (its method); MPJPE and PA-MPJPE by joint type, and PCKh of
the 2D detections when the estimates carry ``joints_2d`` (:mod:`imupose.evaluation`:
``--pckh-joints`` says which joints count, default every joint inside the image, as the
demo's Table 1; ``--pckh-missing`` how a missing detection scores). ``--json`` / ``--csv``
print machine-readable output instead of aligned text. ``--report DIR`` also writes the
HTML report with figures (:func:`imupose.report.evaluation_report`).
"""

from __future__ import annotations

import argparse
import json
import sys

HELP = "MPJPE / PA-MPJPE / PCKh tables"
# The values of imupose.evaluation.PCKhJoints / MissingPrediction (that module imports
# torch: not at CLI start-up).
PCKH_JOINTS = ("in-image", "visible", "known")
PCKH_MISSING = ("wrong", "left-out")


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
    parser.add_argument("--pckh-joints", choices=PCKH_JOINTS, default="in-image",
                        help="joints PCKh counts: every joint inside the image (default, "
                        "the demo's Table 1), only the visible ones, or every known one")
    parser.add_argument("--pckh-missing", choices=PCKH_MISSING, default="wrong",
                        help="a missing (NaN) 2D detection is wrong (default) or left out")


def run(args: argparse.Namespace) -> int:
    from imupose.evaluation import MaskPolicy
    from imupose.pipelines.evaluate import evaluate_files

    policy = MaskPolicy(args.pckh_joints, args.pckh_missing)
    result = evaluate_files(args.estimates, args.gt, policy, report_dir=args.report)
    tables = result.tables
    if result.report is not None:
        print(f"report: {result.report}", file=sys.stderr)
    if args.json:
        print(json.dumps({"tables": [t.to_dict() for t in tables]}, indent=2))
    elif args.csv:
        print("\n".join(f"# {t.title} ({t.unit})\n{t.to_csv()}" for t in tables))
    else:
        print("\n\n".join(t.render() for t in tables))
    return 0
