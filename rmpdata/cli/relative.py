"""``rmpdata relative DATASET``: write the relative-motion table into a dataset (see :mod:`rmpdata.features.relative`)."""

from __future__ import annotations

import argparse

from rmpdata.cli.options import (
    EXIT_OK,
    add_engine_options,
    add_quiet_option,
    engine_option,
    positive_int,
    progress_option,
)
from rmpdata.dataset import open_dataset
from rmpdata.dataset.schema import AGENT_SETS
from rmpdata.features.relative import compute_relative_motion, parse_k
from rmpdata.features.segments import SegmentConfig, segment_config_for


def _k(value: str) -> int | None:
    try:
        return parse_k(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a positive integer or 'all', got {value!r}") from exc


def _positive_metres(value: str) -> float:
    try:
        metres = float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected metres, got {value!r}") from exc
    if not (metres > 0 and metres < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number of metres, got {value!r}")
    return metres


def _densify(value: str) -> float | str | None:
    if value in ("auto", "none"):
        return None if value == "none" else value
    try:
        metres = float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected metres, 'none' or 'auto', got {value!r}") from exc
    if not metres > 0:
        raise argparse.ArgumentTypeError(f"--densify must be positive, got {value!r}")
    return metres


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``relative`` subcommand."""
    parser = subparsers.add_parser(
        "relative",
        help="compute relative-motion features (map segments in each agent's frame) into a dataset or split",
        description=(
            "For each selected agent and history step, the K map segments nearest to the agent's last observed "
            "position: segment centre in the agent frame (dx, dy), distance and relative orientation. Writes the "
            "relative_motion table into DATASET (same parts, atomically; manifest updated)."
        ),
    )
    parser.add_argument("dataset", metavar="DATASET")
    parser.add_argument(
        "--k", type=_k, default=256, help="nearest segments per agent, or 'all' (default 256)"
    )
    parser.add_argument("--agents", choices=AGENT_SETS, default="targets", help="agent set (default targets)")
    add_engine_options(parser)
    parser.add_argument(
        "--max-points", type=positive_int, default=20, help="points per map segment at most (default 20)"
    )
    parser.add_argument(
        "--max-gap",
        type=_positive_metres,
        default=1.0,
        help="break segments at gaps over this, m (default 1)",
    )
    parser.add_argument(
        "--densify",
        type=_densify,
        default="auto",
        help="interpolate map points so that no edge exceeds this many metres; 'none'; or 'auto' (default: "
        "0.5 for av1/av2 maps, whose polylines are sparse vertex lists, none otherwise)",
    )
    parser.add_argument("--force", action="store_true", help="recompute even when the table is up to date")
    add_quiet_option(parser)
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    options = {"max_points": args.max_points, "max_gap_m": args.max_gap}
    if args.densify == "auto":
        segments = segment_config_for(open_dataset(args.dataset).source, **options)
    else:
        segments = SegmentConfig(densify_m=args.densify, **options)
    summary = compute_relative_motion(
        args.dataset,
        k=args.k,
        agents=args.agents,
        workers=args.workers,
        engine=engine_option(args),
        segments=segments,
        progress=progress_option(args),
        force=args.force,
    )
    print(summary.describe())
    return EXIT_OK
