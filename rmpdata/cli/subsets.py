"""``rmpdata subset``, ``rmpdata merge`` and ``rmpdata shard``: thin wrappers over :mod:`rmpdata.subsets`."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from rmpdata.cli.options import add_engine_options, add_quiet_option, finish, positive_int, run_arguments

if TYPE_CHECKING:
    from rmpdata.engine.stage import StageSummary


def _run_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--out", required=True, help="the output dataset directory")
    add_engine_options(parser)
    add_quiet_option(parser)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output dataset")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``subset``, ``merge`` and ``shard``."""
    sub = subparsers.add_parser(
        "subset",
        help="write a dataset of selected scenarios (ids, sample, filter)",
        description="Write the scenarios that pass every given criterion as a new dataset (a split's subset keeps "
        "its gt_* columns). The manifest records the parent, its hash and the selection, so the subset is "
        "reproducible.",
    )
    sub.add_argument("dataset", help="the dataset (or split) directory")
    sub.add_argument(
        "--scenarios", nargs="+", metavar="FILE|ID", help="scenario ids, or files of ids (one per line)"
    )
    sub.add_argument(
        "--where", metavar="EXPR", help='a SQL condition on the scenarios table, e.g. "num_agents > 40"'
    )
    sub.add_argument("--min-targets", type=int, metavar="N", help="scenarios with at least N target tracks")
    sub.add_argument(
        "--object-type",
        action="append",
        metavar="T",
        help="scenarios with a target of this type (vehicle, pedestrian, cyclist, ...; repeatable)",
    )
    sub.add_argument("--sample", type=positive_int, metavar="N", help="then keep N, chosen by a seeded hash")
    sub.add_argument("--seed", type=int, default=0, help="seed of --sample (default 0)")
    _run_options(sub)
    sub.set_defaults(func=_subset)

    merge = subparsers.add_parser(
        "merge",
        help="put datasets of one source together into one dataset",
        description="Put datasets (or splits) of one source and schema version together; their parts are copied "
        "as bytes. Duplicate scenario ids are refused.",
    )
    merge.add_argument("datasets", nargs="+", metavar="DATASET", help="two or more dataset directories")
    _run_options(merge)
    merge.set_defaults(func=_merge)

    shard = subparsers.add_parser(
        "shard",
        help="re-partition a dataset into N parts",
        description="Re-partition a dataset into N parts of near-equal scenario counts (scenario order kept), "
        "e.g. to spread work over more workers or to make parts small enough for a loader.",
    )
    shard.add_argument("dataset", help="the dataset (or split) directory")
    shard.add_argument("--parts", required=True, type=positive_int, help="the number of output parts")
    _run_options(shard)
    shard.set_defaults(func=_shard)


def _finish(summary: StageSummary) -> int:
    from rmpdata.subsets import describe_lineage

    code = finish(summary)
    print(describe_lineage(summary.manifest))
    return code


def _subset(args: argparse.Namespace) -> int:
    from rmpdata.subsets import Selection, read_scenario_list, subset

    selection = Selection(
        scenario_ids=read_scenario_list(args.scenarios) if args.scenarios else None,
        where=args.where,
        min_targets=args.min_targets,
        object_types=tuple(args.object_type) if args.object_type else None,
        sample=args.sample,
        seed=args.seed,
    )
    return _finish(subset(args.dataset, args.out, selection, **run_arguments(args)))


def _merge(args: argparse.Namespace) -> int:
    from rmpdata.subsets import merge

    return _finish(merge(args.datasets, args.out, **run_arguments(args)))


def _shard(args: argparse.Namespace) -> int:
    from rmpdata.subsets import shard

    return _finish(shard(args.dataset, args.out, parts=args.parts, **run_arguments(args)))
