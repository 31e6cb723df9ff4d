"""The ``imupose`` command line.

Each subcommand lives in its own module under ``imupose.commands`` with a module-level
``HELP`` string, ``add_arguments(parser)`` and ``run(args) -> int``. Only the chosen
subcommand's module is imported, so ``imupose --help`` stays fast and one broken
subcommand cannot break the others.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from imupose.errors import ImuposeError

# name -> (module, one-line help). Add a line here when adding a subcommand.
COMMANDS: dict[str, tuple[str, str]] = {}


def _register(name: str, module: str, help_text: str) -> None:
    COMMANDS[name] = (module, help_text)


_register("demo", "imupose.commands.demo", "run the whole pipeline on the embedded default")
_register("estimate", "imupose.commands.estimate", "estimate 3D poses from a bundle")
_register("synth", "imupose.commands.synth", "build a synthetic multi-view + IMU dataset")
_register("evaluate", "imupose.commands.evaluate", "MPJPE / PA-MPJPE / PCKh tables")
_register("train", "imupose.commands.train", "train the 2D network (SN or ORN end to end)")
_register("video", "imupose.commands.video", "3D poses from calibrated videos (+ overlay video)")
_register("export", "imupose.commands.export", "export estimated poses (BVH, TRC, JSON, NPZ)")
_register("calibrate", "imupose.commands.calibrate", "make or convert camera calibrations")
_register("export-bundle", "imupose.commands.export_bundle",
          "export a dataset split + 2D model as multi-view bundles")


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="imupose",
        description="3D human pose from multi-view cameras and wearable IMUs (ORN + ORPSM).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except ImuposeError as e:
        print(f"imupose {args.command}: error: {e}", file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"imupose {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"imupose {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
