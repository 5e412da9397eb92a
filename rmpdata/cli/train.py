"""``rmpdata train`` and ``rmpdata predict`` (torch is imported only when one of them runs).

``rmpdata train DATA [--val VAL] -o RUN --config tiny|small|paper|NAME|FILE [--epochs N]
[--mask-preset rmp70|none|FILE] [--device cpu|cuda] [--workers N] [--seed S] [--resume]``

``rmpdata predict RUN DATA -o predictions.parquet [--checkpoint best|last|PATH]`` and
``rmpdata predict --baseline ctrv DATA -o predictions.parquet``: one command for learned and physics
predictions, both in the table ``rmpdata eval`` reads.
"""

from __future__ import annotations

import argparse
import sys

from rmpdata.cli.options import EXIT_OK, add_quiet_option, positive_int, progress_option
from rmpdata.errors import RmpdataError

BASELINES = ("ctrv",)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``train`` and ``predict`` subcommands."""
    p = subparsers.add_parser("train", help="train the recover-then-predict model on a dataset or split")
    p.add_argument("data", help="training dataset (masked on the fly) or split (used as it is)")
    p.add_argument("--val", help="validation dataset or split (official metrics after every epoch)")
    p.add_argument("-o", "--out", required=True, help="run directory")
    p.add_argument(
        "--config",
        default="tiny",
        help="named config (tiny, small, paper, tiny-a/b/c, small-a/b/c) or a TOML file",
    )
    p.add_argument("--epochs", type=positive_int, help="override optim.epochs")
    p.add_argument("--batch-size", type=positive_int, help="override optim.batch_size")
    p.add_argument("--lr", type=float, help="override optim.lr")
    p.add_argument("--samples", choices=("targets", "scored", "full_future"), help="override data.samples")
    p.add_argument(
        "--mask-preset", help="override optim.mask_preset: a preset name (rmp70), a pipeline file, or none"
    )
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes (default 0)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--amp", action="store_true", help="bfloat16 mixed precision on CUDA (no effect on CPU)")
    p.add_argument("--resume", action="store_true", help="continue the run in -o from its last checkpoint")
    p.add_argument("--max-minutes", type=float, help="start no epoch that would end after this many minutes")
    p.add_argument("--threads", type=positive_int, help="torch CPU threads (default: torch's choice)")
    add_quiet_option(p)
    p.set_defaults(func=_train)

    q = subparsers.add_parser(
        "predict", help="predictions of a trained run (or a physics baseline) on a dataset"
    )
    q.add_argument("inputs", nargs="+", metavar="RUN DATA", help="RUN DATA, or DATA alone with --baseline")
    q.add_argument("-o", "--out", required=True, help="predictions Parquet file")
    q.add_argument(
        "--baseline", choices=BASELINES, help="a physics baseline instead of a run (ctrv: constant turn rate)"
    )
    q.add_argument("--checkpoint", default="best", help="best (default), last, or a checkpoint path")
    q.add_argument("--agents", choices=("targets", "scored"), default="targets", help="agents to predict")
    q.add_argument("--device", default="cpu")
    q.add_argument("--batch-size", type=positive_int, default=64)
    q.add_argument("--workers", type=int, default=0)
    add_quiet_option(q)
    q.set_defaults(func=_predict)


def _train(args: argparse.Namespace) -> int:
    from rmpdata.train.config import load_config

    config = load_config(args.config)
    overrides = {
        "epochs": args.epochs,
        "batch_size": args.batch_size,
        "lr": args.lr,
        "mask_preset": args.mask_preset,
    }
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if overrides:
        config = config.replace("optim", **overrides)
    if args.samples:
        config = config.replace("data", samples=args.samples)
    if args.workers < 0:
        raise RmpdataError("--workers must be >= 0")
    from rmpdata.train.loop import train

    result = train(
        args.data,
        args.out,
        config,
        val_data=args.val,
        device=args.device,
        workers=args.workers,
        seed=args.seed,
        resume=args.resume,
        progress=progress_option(args),
        max_minutes=args.max_minutes,
        amp=args.amp,
        threads=args.threads,
    )
    line = f"{result.run_dir}: {result.epochs} epoch(s), {result.global_step} steps, {result.parameters:,} parameters, {result.seconds:.1f} s"
    if result.last_validation:
        wanted = ("minADE_6", "minFDE_6", "brier-minFDE_6", "MR_6", "min_ade", "min_fde", "soft_map", "map")
        shown = {k: v for k, v in result.last_validation.items() if k in wanted}
        line += "; validation " + ", ".join(f"{k} {v:.3f}" for k, v in shown.items())
    if result.stopped_early:
        line += " (stopped by --max-minutes)"
    print(line)
    return EXIT_OK


def _predict(args: argparse.Namespace) -> int:
    from rmpdata.metrics.predictions import write_predictions

    if args.baseline:
        if len(args.inputs) != 1:
            raise RmpdataError("with --baseline give one DATA argument (no RUN)")
        from rmpdata.baselines import predict_dataset as baseline_predictions

        table = baseline_predictions(args.inputs[0], stride=1, agents=args.agents)
        what = f"baseline {args.baseline}"
    else:
        if len(args.inputs) != 2:
            raise RmpdataError("give RUN DATA (or --baseline ctrv DATA)")
        if args.workers < 0:
            raise RmpdataError("--workers must be >= 0")
        from rmpdata.train.predict import predict_dataset

        table = predict_dataset(
            args.inputs[0],
            args.inputs[1],
            checkpoint=args.checkpoint,
            device=args.device,
            batch_size=args.batch_size,
            workers=args.workers,
            agents=args.agents,
        )
        what = f"run {args.inputs[0]} ({args.checkpoint})"
    write_predictions(table, args.out)
    tracks = len(set(zip(table.column("scenario_id").to_pylist(), table.column("track_id").to_pylist())))
    print(
        f"{args.out}: {tracks:,} agents x {table.num_rows // max(tracks, 1)} modes from {what}",
        file=sys.stdout,
    )
    return EXIT_OK
