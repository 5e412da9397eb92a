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


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``eval`` and ``export-submission`` subcommands."""
    from rmpdata.metrics.evaluate import METRICS

    p = subparsers.add_parser(
        "eval",
        help="score predictions or a submission with the official metrics",
        description="Score predictions on a dataset's ground truth with the official metrics: Waymo (minADE, "
        "minFDE, miss rate, overlap, mAP, Soft mAP per type and horizon) or Argoverse (brier-minFDE, minADE, "
        "minFDE, miss rate at K=1 and K=6). Reads a predictions Parquet or any file export-submission writes.",
    )
    p.add_argument(
        "--predictions",
        required=True,
        type=Path,
        help="predictions Parquet (scenario_id, track_id, mode, probability, x, y: see docs/metrics.md), a Waymo "
        "submission (.bin or .tar.gz) or an AV2 submission Parquet",
    )
    p.add_argument(
        "--dataset", required=True, type=Path, help="dataset (or split) directory with the ground truth"
    )
    p.add_argument(
        "--metric",
        choices=METRICS,
        default=None,
        help="default: the dataset source's own (womd: waymo, av2: av2, av1: av1); must fit the source",
    )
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
        "export-submission",
        help="write predictions as an official challenge submission",
        description="Write a predictions Parquet as an official submission: the Waymo Motion Challenge "
        "MotionChallengeSubmission (sharded, with the .tar.gz the leaderboard takes) or the Argoverse 2 "
        "submission Parquet. `rmpdata eval` scores either file locally.",
    )
    e.add_argument(
        "--predictions", required=True, type=Path, help="predictions Parquet (see docs/metrics.md)"
    )
    e.add_argument("--format", required=True, choices=("waymo", "av2"))
    e.add_argument(
        "-o",
        "--output",
        required=True,
        type=Path,
        help="waymo: NAME.tar.gz (the leaderboard upload; its shards go into the folder NAME beside it) or one "
        "MotionChallengeSubmission file under any other name; av2: the submission Parquet",
    )
    waymo = e.add_argument_group("Waymo submission header (account and method name required)")
    waymo.add_argument("--account-name", default="", help="the e-mail registered with waymo.com/open")
    waymo.add_argument("--method-name", default="", help="a unique method name (shown on the leaderboard)")
    waymo.add_argument("--author", action="append", default=[], help="an author (repeatable, in order)")
    waymo.add_argument("--affiliation", default="", help="the authors' affiliation")
    waymo.add_argument("--description", default="", help="a short description of the method")
    waymo.add_argument("--method-link", default="", help="a link to the paper or code")
    waymo.add_argument("--uses-lidar-data", action="store_true", help="the method uses lidar data")
    waymo.add_argument("--uses-camera-data", action="store_true", help="the method uses camera data")
    waymo.add_argument(
        "--uses-public-model-pretraining",
        action="store_true",
        help="the method uses a publicly pretrained model",
    )
    waymo.add_argument(
        "--public-model-name", action="append", default=[], help="a public pretrained model used (repeatable)"
    )
    waymo.add_argument("--num-model-parameters", default="", help='the model size, e.g. "200K" or "1.2M"')
    waymo.add_argument(
        "--scenarios-per-shard",
        type=positive_int,
        default=5000,
        help="scenarios per shard file (default 5000)",
    )
    waymo.add_argument(
        "--interactive", action="store_true", help="an interaction-prediction (joint) submission"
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
    from rmpdata.dataset import atomic_write_bytes
    from rmpdata.metrics.evaluate import EvaluationOptions, evaluate
    from rmpdata.metrics.waymo import WaymoMetricsConfig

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

    if args.format == "av2":
        rows = write_av2_submission(args.predictions, args.output)
        print(f"wrote {args.output} ({rows} rows, AV2 submission parquet)")
        return EXIT_OK
    from rmpdata.metrics.submission_package import check_header, write_waymo_package

    check_header(args.account_name, args.method_name)
    fields = {
        "authors": args.author,
        "affiliation": args.affiliation,
        "description": args.description,
        "method_link": args.method_link,
        "uses_lidar_data": args.uses_lidar_data,
        "uses_camera_data": args.uses_camera_data,
        "uses_public_model_pretraining": args.uses_public_model_pretraining,
        "public_model_names": args.public_model_name,
        "num_model_parameters": args.num_model_parameters,
        "interactive": args.interactive,
    }
    if args.output.name.endswith(".tar.gz"):
        package = write_waymo_package(
            args.predictions,
            args.output,
            account_name=args.account_name,
            unique_method_name=args.method_name,
            scenarios_per_shard=args.scenarios_per_shard,
            **fields,
        )
        print(
            f"wrote {package.archive} ({package.archive_bytes} bytes: {len(package.shards)} MotionChallengeSubmission "
            f"shard(s), {package.num_scenarios} scenarios, in {package.shards[0].parent}/); upload the .tar.gz"
        )
        return EXIT_OK
    size = write_waymo_submission(
        args.predictions,
        args.output,
        account_name=args.account_name,
        unique_method_name=args.method_name,
        **fields,
    )
    print(f"wrote {args.output} ({size} bytes, MotionChallengeSubmission)")
    return EXIT_OK
