"""The ``rmpdata stats DATASET... -o REPORT`` subcommand (a thin layer over :func:`make_report`)."""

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


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``stats`` subcommand."""
    parser = subparsers.add_parser(
        "stats",
        help="observation-completeness tables, plots and report for datasets and splits",
        description=(
            "Measure how completely every agent's history is observed (observed fraction, gaps, first and "
            "last observed step, future) in one or more datasets or splits, and write Parquet/CSV tables, "
            "PNG plots, report.md and a self-contained report.html. A split given with its parent is shown "
            "beside it."
        ),
    )
    parser.add_argument("datasets", nargs="+", metavar="DATASET", help="dataset or split directories")
    parser.add_argument("-o", "--out", required=True, metavar="REPORT", help="report directory")
    parser.add_argument(
        "--label",
        action="append",
        dest="labels",
        metavar="NAME",
        help="name of each dataset in the report, once per DATASET in order (default: directory names)",
    )
    parser.add_argument("--no-plots", action="store_true", help="tables and report only, no PNG plots")
    parser.add_argument("--no-agent-csv", action="store_true", help="per-agent table as Parquet only")
    parser.add_argument(
        "--max-report-rows", type=positive_int, default=40, help="rows of long tables in the report"
    )
    add_engine_options(parser)
    add_quiet_option(parser)
    parser.set_defaults(func=_stats)


def _stats(args: argparse.Namespace) -> int:
    from rmpdata.stats.report import ReportConfig, make_report

    config = ReportConfig(
        plots=not args.no_plots,
        agent_csv=not args.no_agent_csv,
        max_report_rows=args.max_report_rows,
        progress=progress_option(args),
    )
    summary = make_report(
        args.datasets,
        args.out,
        config=config,
        labels=args.labels,
        workers=args.workers,
        engine=engine_option(args),
    )
    print(summary.describe())
    return EXIT_OK
