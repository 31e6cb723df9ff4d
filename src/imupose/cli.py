"""The ``imupose`` command line.

Each subcommand lives in its own module under ``imupose.commands`` with a module-level
``HELP`` string, ``add_arguments(parser)`` and ``run(args) -> int``. Only the chosen
subcommand's module is imported, so ``imupose --help`` stays fast and one broken
subcommand cannot break the others.

Whatever goes wrong, a command ends with ONE line on stderr, ``imupose CMD: error: ...``
(for input errors ``FILE: FIELD: expected ..., got ...``), and exit status 2; ``--debug``
(before or after the command name) shows the traceback instead. Ctrl-C exits with 130.

``--threads N`` (before or after the command name) sets the CPU threads of torch and
numba alike (:mod:`imupose.threads`; default: the CPUs this process may use, capped).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from imupose import __version__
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
_register("imu", "imupose.commands.imu", "inspect IMU recordings (sensors, rate, gaps, clock)")
_register("export-bundle", "imupose.commands.export_bundle",
          "export a dataset split + 2D model as multi-view bundles")
_register("batch", "imupose.commands.batch",
          "estimate many sessions in parallel on Dask (a folder of bundles or a manifest)")


class OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line too (``imupose CMD: error: ...``)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} "
                     f"(see {self.prog} --help)\n")


def command_name(argv: list[str]) -> str | None:
    """The subcommand of ``argv``: its first word that is neither an option nor the value
    of a global ``--threads N``."""
    skip = False
    for a in argv:
        if skip:
            skip = False
        elif a == "--threads":
            skip = True
        elif not a.startswith("-"):
            return a
    return None


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="imupose",
        description="3D human pose from multi-view cameras and wearable IMUs (ORN + ORPSM).",
    )
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error instead of one line")
    parser.add_argument("--version", action="version", version=f"imupose {__version__}")
    parser.add_argument("--threads", type=_positive_int, default=None, metavar="N",
                        help="CPU threads for torch and numba (default: the CPUs this "
                        "process may use, capped at 16; OMP_NUM_THREADS if set)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = command_name(argv)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        # SUPPRESS: `imupose --debug CMD` is not reset to False by the subparser.
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of an error instead of one line")
        p.add_argument("--threads", type=_positive_int, default=argparse.SUPPRESS,
                       metavar="N", help="CPU threads for torch and numba (see imupose --help)")
        if name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def error_line(e: BaseException) -> str:
    """The one line that stands for exception ``e`` (no traceback, no newlines)."""
    if isinstance(e, ImuposeError):
        text = str(e)
    elif isinstance(e, OSError) and e.filename is not None:
        # PermissionError, IsADirectoryError, ...: "PATH: Permission denied"
        names = [str(e.filename)] + ([str(e.filename2)] if e.filename2 is not None else [])
        text = f"{' -> '.join(names)}: {e.strerror or type(e).__name__}"
    elif isinstance(e, OSError):
        text = f"{type(e).__name__}: {e.strerror or e}"
    elif isinstance(e, RecursionError):
        text = "an input is nested too deeply to read (RecursionError)"
    elif isinstance(e, MemoryError):
        text = f"out of memory ({e or 'MemoryError'}): an input or option asks for more " \
               "than this machine holds"
    else:
        detail = str(e)[:300]
        text = (f"{type(e).__name__}: {detail} (an internal error: rerun with --debug for "
                "the traceback and report it)")
    return " ".join(text.split())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # Known before parsing, so that even an error while building the parser obeys it.
    debug = "--debug" in argv
    command = command_name(argv) or "imupose"
    try:
        parser = build_parser(argv)
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        from imupose.threads import configure

        configure(args.threads)  # before the command imports torch / numba
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"imupose {command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout left (``imupose ... | head``): no error line, but the status
        # a shell gives a command killed by SIGPIPE, since the command stopped where it
        # printed. stdout goes to devnull so that the interpreter's final flush stays quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except Exception as e:
        if debug:
            raise
        prefix = "imupose" if command == "imupose" else f"imupose {command}"
        print(f"{prefix}: error: {error_line(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
