"""``imupose batch SOURCE --out DIR [--workers N | --address tcp://...]``: many sessions.

``SOURCE`` is a folder of bundles (each ``*.npz`` one session, written to
``DIR/<name>.npz``, with this command's ``--method`` / ``--fuse`` / ``-O`` settings) or a
manifest, one session per row, whose fields override those settings:

* YAML (``.yaml`` / ``.yml``): a list of mappings, or ``{sessions: [...]}``, each with
  ``bundle`` (required), ``output``, ``name``, ``method``, ``fuse``, ``reliability``,
  ``smooth``, ``options``, ``fuse_options`` and ``smooth_options`` (a mapping, or a list
  of ``KEY=VALUE``; ``smooth_options`` as ``--smooth-option``);
* CSV (``.csv``): a header row naming the same columns, the options as space-separated
  ``KEY=VALUE`` and ``fuse`` / ``reliability`` / ``smooth`` as true/false.

Relative paths are relative to the manifest's folder; a row without ``output`` writes
``DIR/<name>.npz``; missing output folders are created. Every row is checked (and its
options typed against its method) before any session starts, so a bad manifest is one
error naming the file, the row and the field. The sessions then run on Dask
(:mod:`imupose.pipelines.batch`): outputs atomic, complete outputs skipped on rerun, a
failed session one line without stopping the others, then a table of session, status and
seconds, and sessions per minute. Exit status 0 when every session is done or skipped, 1
when some failed (2: nothing ran, an input error).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

from imupose.errors import ImuposeError, InputFileError

HELP = "estimate many sessions in parallel on Dask (a folder of bundles or a manifest)"
FIELDS = ("name", "bundle", "output", "method", "fuse", "reliability", "smooth", "options",
          "fuse_options", "smooth_options")
MAX_SESSIONS = 100_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from imupose.commands.estimate import add_smooth_arguments
    from imupose.options import arg_number
    from imupose.pipelines.estimate import available_methods

    parser.add_argument("source", help="a folder of bundle .npz files, or a manifest "
                        "(.yaml/.yml/.csv: bundle, output, method, options per row)")
    parser.add_argument("--out", required=True, help="output folder (outputs not named "
                        "by the manifest go here, as <session>.npz)")
    parser.add_argument("--method", choices=available_methods(), default="triangulate",
                        help="3D method of sessions that name none (default: triangulate)")
    parser.add_argument("--fuse", action="store_true", help="ORN fusion first (as estimate)")
    parser.add_argument("-O", "--option", action="append", default=[], metavar="KEY=VALUE",
                        help="method option for sessions that give none (repeatable)")
    parser.add_argument("--fuse-option", action="append", default=[], metavar="KEY=VALUE",
                        help="fusion option for sessions that give none (repeatable)")
    parser.add_argument("--no-reliability", action="store_true",
                        help="do not weight IMU terms by sensor reliability")
    add_smooth_arguments(parser)
    parser.add_argument("--workers", type=arg_number(int, 1, 4096), default=None,
                        metavar="N", help="local Dask worker processes, one thread each "
                        "(default: the CPUs this process may use, at most one per session)")
    parser.add_argument("--address", default=None, metavar="tcp://HOST:PORT",
                        help="the scheduler of a running Dask cluster instead of a local one")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _flag(value, path, field: str) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("true", "yes", "1"):
        return True
    if text in ("false", "no", "0", ""):
        return False
    raise InputFileError(path, field, "true or false", repr(value)[:60])


def _items(value, path, field: str) -> list[str]:
    """A manifest's options as ``KEY=VALUE`` strings (a mapping, a list or one string)."""
    if value is None or value == "":
        return []
    if isinstance(value, dict):
        return [f"{k}={json.dumps(v)}" for k, v in value.items()]
    if isinstance(value, str):
        return value.split()
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return list(value)
    raise InputFileError(path, field, "a mapping or a list of KEY=VALUE", repr(value)[:60])


def _rows(path: Path) -> list[dict]:
    """The manifest's rows as mappings (YAML or CSV)."""
    from imupose.jsonio import read_text
    from imupose.options import yaml_load

    text = read_text(path, "batch manifest", max_bytes=64 * 1024 * 1024)
    if path.suffix.lower() == ".csv":
        reader = csv.DictReader(io.StringIO(text))
        unknown = set(reader.fieldnames or ()) - set(FIELDS)
        if not reader.fieldnames or "bundle" not in reader.fieldnames or unknown:
            raise InputFileError(path, "header", f"columns among {list(FIELDS)} with "
                                 "'bundle'", reader.fieldnames)
        rows = list(reader)
        if any(None in r for r in rows):
            bad = next(i for i, r in enumerate(rows) if None in r)
            raise InputFileError(path, f"row {bad + 2}", "no more cells than the header")
        return rows
    try:
        doc = yaml_load(text)
    except Exception as e:  # yaml.YAMLError, RecursionError, a huge int literal
        raise InputFileError(path, "contents", "a YAML manifest",
                             " ".join(str(e).split())[:80]) from None
    if isinstance(doc, dict) and set(doc) == {"sessions"}:
        doc = doc["sessions"]
    if not isinstance(doc, list) or not all(isinstance(r, dict) for r in doc):
        raise InputFileError(path, "sessions", "a list of mappings (one per session)",
                             type(doc).__name__)
    return doc


def _session_from_row(row: dict, where: str, base: Path, out_dir: Path, defaults: dict,
                      path: Path):
    from imupose.commands.estimate import fuser_options, method_options, temporal_config
    from imupose.pipelines.batch import Session

    unknown = sorted(set(row) - set(FIELDS))
    if unknown:
        raise InputFileError(path, f"{where}: {unknown[0]}", f"a field among {list(FIELDS)}")
    bundle = row.get("bundle")
    if not isinstance(bundle, str) or not bundle.strip():
        raise InputFileError(path, f"{where}: bundle", "a bundle path", repr(bundle)[:60])
    bundle_path = base / bundle.strip()
    name = str(row.get("name") or bundle_path.stem).strip()
    if not name or "/" in name or name in (".", ".."):
        raise InputFileError(path, f"{where}: name", "a session name without '/'", name)
    output = row.get("output") or ""
    output_path = base / str(output).strip() if str(output).strip() else out_dir / f"{name}.npz"
    method = str(row.get("method") or defaults["method"]).strip()
    items = _items(row.get("options"), path, f"{where}: options")
    fuse_items = _items(row.get("fuse_options"), path, f"{where}: fuse_options")
    smooth_items = _items(row.get("smooth_options"), path, f"{where}: smooth_options")
    smooth = _flag(row.get("smooth", defaults["smooth"]), path, f"{where}: smooth")
    try:
        options = method_options(method, items or defaults["option"])
        fuse_options = fuser_options(fuse_items or defaults["fuse_option"])
        temporal = temporal_config(smooth, smooth_items or
                                   (defaults["smooth_option"] if smooth else []))
    except ImuposeError as e:
        raise InputFileError(path, where, "valid method, fusion and smoothing options",
                             str(e)) from None
    fuse = _flag(row.get("fuse", defaults["fuse"]), path, f"{where}: fuse")
    reliability = _flag(row.get("reliability", defaults["reliability"]), path,
                        f"{where}: reliability")
    return Session(name, str(bundle_path), str(output_path), method, fuse, reliability,
                   options, fuse_options, temporal)


def sessions_from_source(source: str, out_dir: str, defaults: dict) -> list:
    """The sessions of a folder of bundles or of a manifest (module doc)."""
    src, out = Path(source), Path(out_dir)
    if src.is_dir():
        bundles = sorted(p for p in src.glob("*.npz") if p.is_file())
        if not bundles:
            raise InputFileError(src, "folder", "a folder with bundle .npz files", "none")
        rows, base, path = [{"bundle": str(p)} for p in bundles], Path("."), src
    elif src.suffix.lower() in (".yaml", ".yml", ".csv"):
        rows, base, path = _rows(src), src.parent, src
    else:
        raise InputFileError(src, "source", "a folder of bundles or a .yaml/.yml/.csv "
                             "manifest", "no such folder" if not src.exists() else src.suffix)
    if not rows or len(rows) > MAX_SESSIONS:
        raise InputFileError(path, "sessions", f"1 to {MAX_SESSIONS} sessions", len(rows))
    sessions = [_session_from_row(r, f"session {i + 1}", base, out, defaults, path)
                for i, r in enumerate(rows)]
    if len({s.name for s in sessions}) != len(sessions):
        names = [s.name for s in sessions]
        raise InputFileError(path, "name", "one name per session (rename with 'name')",
                             f"{sorted({n for n in names if names.count(n) > 1})[:5]} twice")
    return sessions


def outcome_table(outcomes) -> str:
    """The summary table: session, status, seconds (and the error of failed ones)."""
    width = max([len("session")] + [len(o.name) for o in outcomes])
    lines = [f"{'session':<{width}}  {'status':<7}  {'seconds':>8}"]
    for o in outcomes:
        seconds = f"{o.seconds:8.2f}" if o.status != "skipped" else f"{'-':>8}"
        lines.append(f"{o.name:<{width}}  {o.status:<7}  {seconds}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import time

    from tqdm.auto import tqdm

    from imupose.commands.estimate import temporal_config
    from imupose.io_safety import ensure_output_dir
    from imupose.pipelines.batch import DONE, FAILED, SKIPPED, run_sessions
    from imupose.threads import available_cpus

    if args.fuse_option and not args.fuse:
        raise ImuposeError("--fuse-option: expected --fuse as well, got no --fuse")
    temporal_config(args.smooth, args.smooth_option)  # --smooth-option without --smooth
    defaults = {"method": args.method, "fuse": args.fuse, "option": args.option,
                "fuse_option": args.fuse_option, "reliability": not args.no_reliability,
                "smooth": args.smooth, "smooth_option": args.smooth_option}
    sessions = sessions_from_source(args.source, args.out, defaults)
    for folder in sorted({str(Path(s.output).parent) for s in sessions} | {args.out}):
        ensure_output_dir(folder)  # a manifest's output folders too, before any work
    workers = args.workers or max(1, min(available_cpus(), len(sessions)))
    threads = getattr(args, "threads", None) or 1  # one per worker process unless asked
    where = f"Dask scheduler {args.address}" if args.address else \
        f"a local Dask cluster of {workers} worker process(es), {threads} thread(s) each"
    print(f"imupose batch: {len(sessions)} sessions on {where}", file=sys.stdout)
    bar = tqdm(total=len(sessions), desc="sessions", unit="session",
               disable=args.no_progress)

    def report(outcome) -> None:
        bar.update(1)
        if outcome.status == FAILED:
            tqdm.write(f"{outcome.name}: failed: {outcome.error}", file=sys.stdout)

    tic = time.perf_counter()
    stats: dict[str, float] = {}
    try:
        outcomes = run_sessions(sessions, workers=workers, address=args.address,
                                threads=threads, on_outcome=report, stats=stats)
    finally:
        bar.close()
    wall = time.perf_counter() - tic
    order = {s.name: i for i, s in enumerate(sessions)}
    outcomes.sort(key=lambda o: order[o.name])
    print(outcome_table(outcomes), file=sys.stdout)
    count = {k: sum(o.status == k for o in outcomes) for k in (DONE, SKIPPED, FAILED)}
    rate = count[DONE] / wall * 60 if wall > 0 and count[DONE] else 0.0
    line = (f"{count[DONE]} done, {count[SKIPPED]} skipped (output complete), "
            f"{count[FAILED]} failed in {wall:.1f} s: {rate:.1f} sessions/min")
    if "running" in stats and stats["running"] > 0 and count[DONE]:
        line += (f" ({stats['startup']:.1f} s starting the cluster; "
                 f"{count[DONE] / stats['running'] * 60:.1f} sessions/min once running)")
    print(line, file=sys.stdout)
    return 1 if count[FAILED] else 0
