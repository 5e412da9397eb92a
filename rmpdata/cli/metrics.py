"""``rmpdata eval`` (score predictions on a dataset) and ``rmpdata export-submission``.

``rmpdata eval --predictions P --dataset D --metric waymo|waymo-interactive|av2|av2-multi|av1 [-o JSON]`` prints a table
and writes the full result as JSON.
``rmpdata export-submission --predictions P --format waymo|av2 -o OUT [--account-name ...]`` writes the
official submission file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from rmpdata.cli.options import EXIT_OK, add_quiet_option, positive_int, progress_option
from rmpdata.dataset import atomic_write_bytes
from rmpdata.metrics.evaluate import METRICS, EvaluationOptions, evaluate
from rmpdata.metrics.waymo import WaymoMetricsConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``eval`` and ``export-submission`` subcommands."""
    p = subparsers.add_parser("eval", help="score a predictions table on a dataset with the official metrics")
    p.add_argument(
        "--predictions", required=True, type=Path, help="predictions Parquet (see docs/metrics.md)"
    )
    p.add_argument("--dataset", required=True, type=Path, help="dataset directory with the ground truth")
    p.add_argument("--metric", required=True, choices=METRICS)
    p.add_argument("-o", "--output", type=Path, help="write the full result as JSON here")
    p.add_argument(
        "--trajectory-types",
        choices=("current", "legacy"),
        default="current",
        help="Waymo mAP buckets: current (2024+) or legacy (2021-2023) classifier",
    )
    p.add_argument(
        "--overlap-heading",
        choices=("circular", "legacy"),
        default="circular",
        help="Waymo overlap box heading: circular mean (2025+) or legacy (a+b)/2",
    )
    p.add_argument("--subset", action="store_true", help="score only the scenarios that have predictions")
    p.add_argument(
        "--batch-scenarios", type=positive_int, default=1024, help="scenarios scored at once (memory bound)"
    )
    add_quiet_option(p)
    p.set_defaults(func=_eval)

    e = subparsers.add_parser(
        "export-submission", help="write predictions as an official challenge submission"
    )
    e.add_argument("--predictions", required=True, type=Path)
    e.add_argument("--format", required=True, choices=("waymo", "av2"))
    e.add_argument("-o", "--output", required=True, type=Path)
    e.add_argument("--account-name", default="", help="Waymo: registered e-mail")
    e.add_argument("--method-name", default="", help="Waymo: unique method name")
    e.add_argument("--author", action="append", default=[], help="Waymo: author (repeatable)")
    e.add_argument("--affiliation", default="")
    e.add_argument("--description", default="")
    e.add_argument("--method-link", default="")
    e.add_argument("--num-model-parameters", default="", help='Waymo: e.g. "200K"')
    e.add_argument(
        "--interactive", action="store_true", help="Waymo: an interaction-prediction (joint) submission"
    )
    e.set_defaults(func=_export)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.4f}"
    return str(value)


def format_result(result: dict[str, Any]) -> str:
    """A plain-text table of an :func:`evaluate` result."""
    lines = []
    if result.get("metric") in ("waymo", "waymo-interactive"):
        cols = ("num_samples", "min_ade", "min_fde", "miss_rate", "overlap_rate", "map", "soft_map")
        lines.append(f"{'breakdown':<22}" + "".join(f"{c:>13}" for c in cols))
        for name, row in result["breakdowns"].items():
            lines.append(f"{name:<22}" + "".join(f"{_fmt(row[c]):>13}" for c in cols))
        avg = result["averages"]
        lines.append(f"{'average':<22}{'':>13}" + "".join(f"{_fmt(avg[c]):>13}" for c in cols[1:]))
        lines.append(f"ranking metric (Soft mAP, mean of the 9 breakdowns): {_fmt(avg['soft_map'])}")
    else:
        for name, value in result["values"].items():
            lines.append(f"{name:<20}{_fmt(value):>12}")
        if result.get("num_excluded_no_final_ground_truth"):
            lines.append(f"excluded (no final ground truth): {result['num_excluded_no_final_ground_truth']}")
    lines.append(f"scenarios {result['num_scenarios']}, tracks {result['num_tracks']}")
    return "\n".join(lines)


def _eval(args: argparse.Namespace) -> int:
    config = WaymoMetricsConfig(trajectory_types=args.trajectory_types, overlap_heading=args.overlap_heading)
    result = evaluate(
        args.predictions,
        args.dataset,
        args.metric,
        waymo_config=config,
        options=EvaluationOptions(
            batch_scenarios=args.batch_scenarios,
            allow_missing_scenarios=args.subset,
            progress=progress_option(args),
        ),
    )
    print(format_result(result))
    if args.output:
        atomic_write_bytes(args.output, (json.dumps(result, indent=2, allow_nan=True) + "\n").encode())
        print(f"wrote {args.output}", file=sys.stderr)
    return EXIT_OK


def _export(args: argparse.Namespace) -> int:
    from rmpdata.metrics.submission import write_av2_submission, write_waymo_submission

    if args.format == "waymo":
        size = write_waymo_submission(
            args.predictions,
            args.output,
            account_name=args.account_name,
            unique_method_name=args.method_name,
            authors=args.author,
            affiliation=args.affiliation,
            description=args.description,
            method_link=args.method_link,
            num_model_parameters=args.num_model_parameters,
            interactive=args.interactive,
        )
        print(f"wrote {args.output} ({size} bytes, MotionChallengeSubmission)")
    else:
        rows = write_av2_submission(args.predictions, args.output)
        print(f"wrote {args.output} ({rows} rows, AV2 submission parquet)")
    return EXIT_OK
