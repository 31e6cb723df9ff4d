"""``imupose train CONFIG``: train SN or ORN (see :mod:`imupose.training.train`)."""

from __future__ import annotations

HELP = "train the 2D network (SN, or ORN end to end) from a YAML config"


def add_arguments(parser) -> None:
    parser.add_argument("config", help="YAML training config (strict keys), e.g. "
                        "configs/orn_small.yaml")
    parser.add_argument("--resume", action="store_true",
                        help="continue from RUN_DIR/last.pt if it exists")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="override a config value, e.g. --set steps=100 --set "
                        "optim.lr=5e-4 (repeatable)")
    parser.add_argument("--run-dir", help="override run_dir (checkpoints, logs)")
    parser.add_argument("--export", metavar="PATH",
                        help="after training, write the model alone (float16) to PATH")
    parser.add_argument("--evaluate", metavar="CHECKPOINT",
                        help="do not train: print the validation PCKh tables of CHECKPOINT "
                        "on CONFIG's validation data (SN/ORN rows with same- and cross-view "
                        "fusion)")
    parser.add_argument("--json", metavar="PATH", help="with --evaluate: also write the "
                        "tables as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress bars or tables")


def run(args) -> int:
    import os

    from imupose.io_safety import check_output, command_inputs
    from imupose.training.config import load_config

    overrides = list(args.overrides)
    if args.run_dir:
        overrides.append(f"run_dir={args.run_dir}")
    cfg = load_config(args.config, overrides)
    # Nothing this command writes may replace the config or a checkpoint it reads
    # (RUN_DIR/last.pt is both with --resume: it is meant to be replaced).
    loaded = [] if args.resume else [cfg.model.init_from, cfg.model.pretrained]  # resume: unused
    with command_inputs(args.config, args.evaluate, *loaded):
        written = [args.json] if args.evaluate else [
            args.export, *(os.path.join(cfg.run_dir, n)
                           for n in ("config.yaml", "last.pt", "log.csv", "val.csv"))]
        for path in written:
            if path and os.path.isdir(os.path.dirname(os.path.abspath(path))):
                check_output(path)  # before any work (a missing folder is made later)
        return _run(args, cfg)


def _run(args, cfg) -> int:
    from imupose.training.train import export_model, train

    if args.evaluate:
        import json

        from imupose.io_safety import write_text
        from imupose.skeleton import get_skeleton
        from imupose.training.train import evaluate_checkpoint
        from imupose.training.validation import format_tables

        tables = evaluate_checkpoint(cfg, args.evaluate, quiet=args.quiet)
        print(format_tables(tables, get_skeleton(cfg.data.skeleton)))
        if args.json:
            write_text(args.json, json.dumps(tables, indent=1))
        return 0
    model = train(cfg, resume=args.resume, config_path=args.config, quiet=args.quiet)
    if args.export and model is not None:
        export_model(model, cfg, args.export)
    return 0
