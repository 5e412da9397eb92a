"""``rmpdata synthetic``: procedural scenes as a dataset (see :mod:`rmpdata.synthetic`)."""

from __future__ import annotations

import argparse
import sys

from rmpdata.cli.options import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    add_run_options,
    engine_option,
    positive_int,
    progress_option,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """The ``rmpdata synthetic`` command."""
    from rmpdata import synthetic

    parser = subparsers.add_parser(
        "synthetic", help="generate procedural scenes (road network, agents, signals) as a dataset"
    )
    parser.add_argument("-o", "--out", required=True, help="output dataset directory")
    parser.add_argument("--scenes", type=positive_int, default=64, help="number of scenes (default 64)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--preset", choices=sorted(synthetic.PRESETS), default="womd", help="time layout (default womd)"
    )
    parser.add_argument(
        "--scenes-per-part", type=positive_int, default=16, help="scenes per output part (default 16)"
    )
    parser.add_argument(
        "--source", default=None, help="source name written into the tables (default synthetic)"
    )
    add_run_options(parser)
    parser.set_defaults(func=_synthetic_command)


def _synthetic_command(args: argparse.Namespace) -> int:
    from rmpdata import synthetic

    overrides = {"source": args.source} if args.source else {}
    try:
        config = synthetic.PRESETS[args.preset](**overrides)
    except ValueError as exc:
        print(f"rmpdata synthetic: {exc}", file=sys.stderr)
        return EXIT_USAGE
    summary = synthetic.write_synthetic_dataset(
        args.out,
        args.scenes,
        seed=args.seed,
        config=config,
        scenes_per_part=args.scenes_per_part,
        workers=args.workers,
        engine=engine_option(args),
        progress=progress_option(args),
        overwrite=args.overwrite,
    )
    print(summary.describe())
    return EXIT_OK if summary.ok else EXIT_FAILED
