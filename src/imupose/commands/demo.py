"""``imupose demo``: the whole method on the embedded default scene (:mod:`imupose.pipelines.demo`).

Renders the held-out shipped clips into the real Human3.6M S9 cameras, runs the shipped
network (SN) and ORN's fusion, triangulation / PSM / ORPSM, prints the paper's Tables 1 and
2 (plus triangulation and PA-MPJPE) and writes the report into ``--out``.
"""

from __future__ import annotations

import argparse

HELP = "run the whole pipeline on the embedded default and write a report"
DEFAULT_FRAMES = 120


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="imupose-demo", metavar="DIR",
                        help="folder of the report and exports (default: ./imupose-demo)")
    parser.add_argument("--frames", type=int, default=DEFAULT_FRAMES,
                        help=f"frames over the four shipped clips ({DEFAULT_FRAMES})")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    parser.add_argument("--rerun", action="store_true",
                        help="also write a rerun recording DIR/demo.rrd (extra 'viewer')")
    parser.add_argument("--model", default=None, metavar="CHECKPOINT",
                        help="a trained checkpoint instead of the shipped model")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    import time

    from imupose.io_safety import check_output_dir, command_inputs
    from imupose.pipelines.demo import DemoConfig, describe, run_demo, summary_line, write_outputs
    from imupose.threads import summary

    start = time.perf_counter()
    cfg = DemoConfig(frames=args.frames, seed=args.seed, model=args.model,
                     progress=not args.no_progress)
    check_output_dir(args.out, ("report.html", "tables.json", "tables.csv", "bundle.npz"))
    with command_inputs(args.model):
        result = run_demo(cfg)
        tic = time.perf_counter()
        messages = write_outputs(result, args.out, rerun=args.rerun)
        result.seconds["outputs (report, tables, estimates, exports)"] = (
            time.perf_counter() - tic)
    elapsed = time.perf_counter() - start
    print()
    print(describe(result))
    print()
    print("\n\n".join(t.render() for t in result.tables))
    print()
    print(summary_line(result))
    print("\n".join(messages))
    frames = max(result.bundle.num_frames, 1)
    stages = ", ".join(f"{k} {v:.1f} s ({v / frames:.3g} s/frame)"
                       for k, v in result.seconds.items())
    print(f"wall time {elapsed:.0f} s for {frames} frames ({stages}); {summary()}")
    return 0
