"""``rmpdata robustness SUITE... -o OUT --model RUN --baseline ctrv --predictions-dir DIR``."""

from __future__ import annotations

import argparse

from rmpdata.cli.options import add_run_options, finish, positive_int, run_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``robustness`` subcommand."""
    from rmpdata.metrics.evaluate import METRICS

    p = subparsers.add_parser(
        "robustness",
        help="robustness curves: score models on every level of benchmark suites (table, curves, report)",
        description="For each level of each suite (from 'rmpdata splits make'), predict with every model from "
        "the level's observed history, score with the source's official metrics, and write a tidy table "
        "(Parquet + CSV), curves.png per family, report.md and a self-contained report.html. A re-run resumes.",
    )
    p.add_argument("suites", nargs="+", metavar="SUITE", help="suite directories (one per family)")
    p.add_argument("-o", "--out", required=True, help="output directory (resumed when re-run)")
    p.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="[LABEL=]RUN",
        help="a run directory of 'rmpdata train' (repeatable; needs the 'train' extra)",
    )
    p.add_argument("--baseline", action="append", default=[], choices=("ctrv",), help="a physics baseline")
    p.add_argument(
        "--predictions-dir",
        action="append",
        default=[],
        metavar="[LABEL=]DIR",
        help="another team's predictions: DIR/<level name>.parquet for every level (repeatable)",
    )
    p.add_argument("--metric", choices=METRICS, help="official metric (default: the source's)")
    p.add_argument("--checkpoint", default="best", help="checkpoint of every --model: best, last or a path")
    p.add_argument("--device", default="cpu", help="device of --model predictions (cpu, cuda)")
    p.add_argument("--batch-size", type=positive_int, default=64, help="--model prediction batch size")
    p.add_argument("--no-plots", action="store_true", help="tables and report only")
    add_run_options(p)  # --workers (processes running (level, model) jobs), --quiet, --overwrite
    p.set_defaults(func=_robustness)


def _robustness(args: argparse.Namespace) -> int:
    from rmpdata.robustness import make_predictors, run_robustness

    predictors = make_predictors(
        models=args.model,
        baselines=args.baseline,
        predictions_dirs=args.predictions_dir,
        checkpoint=args.checkpoint,
        device=args.device,
        batch_size=args.batch_size,
    )
    summary = run_robustness(
        args.suites, args.out, predictors, metric=args.metric, plots=not args.no_plots, **run_arguments(args)
    )
    return finish(summary)
