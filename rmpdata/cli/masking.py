"""``rmpdata mask`` and ``rmpdata splits {export,apply,make}``: thin wrappers over the library functions."""

from __future__ import annotations

import argparse
import json
import sys

from rmpdata.cli.options import (
    EXIT_FAILED,
    EXIT_OK,
    add_quiet_option,
    add_run_options,
    finish,
    progress_option,
    run_arguments,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mask`` and ``splits`` to the ``rmpdata`` command."""
    from rmpdata.masking.config import preset_names

    mask = subparsers.add_parser(
        "mask",
        help="make a partially observable split of a dataset (missing history, gaps, id switches, noise)",
        description="Corrupt the history of a dataset's agents with a pipeline of generators and write a split "
        "(same schema; observed values in valid/x/y/..., the truth in gt_*).",
    )
    mask.add_argument("dataset", help="the parent dataset directory")
    mask.add_argument("-o", "--out", required=True, help="the split directory (never the parent)")
    source = mask.add_mutually_exclusive_group(required=True)
    source.add_argument("--config", help="a pipeline file (.toml or .json)")
    source.add_argument("--preset", choices=preset_names(), help="a shipped pipeline")
    mask.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    mask.add_argument(
        "--calibrate-from",
        metavar="REF",
        help="fit the generators marked calibrate = true to the non-selected agents of dataset REF",
    )
    mask.add_argument("--no-validate", action="store_true", help="skip validating the parent first")
    mask.add_argument("--json", action="store_true", help="print the realised figures as JSON")
    add_run_options(mask)
    mask.set_defaults(func=_mask)

    splits = subparsers.add_parser("splits", help="share splits as mask files; make benchmark suites")
    actions = splits.add_subparsers(dest="action", metavar="ACTION", required=True)
    export = actions.add_parser("export", help="write a split's compact mask file (no data in it)")
    export.add_argument("split", help="the split directory")
    export.add_argument("-o", "--out", required=True, help="the mask file to write (.parquet)")
    export.add_argument("--parent", help="the split's parent dataset (default: the path in its manifest)")
    add_quiet_option(export)
    export.set_defaults(func=_export)

    apply = actions.add_parser("apply", help="rebuild a split from a mask file and your copy of its parent")
    apply.add_argument("mask_file", metavar="FILE", help="a mask file from 'rmpdata splits export'")
    apply.add_argument("dataset", help="your copy of the split's parent dataset")
    apply.add_argument("-o", "--out", required=True, help="the split directory to write")
    add_run_options(apply)
    apply.set_defaults(func=_apply)

    from rmpdata.masking.suite import FAMILIES, LEVEL_MEANINGS

    make = actions.add_parser(
        "make",
        help="a benchmark suite: one split per corruption level",
        description="Write one split per level of one corruption family, and suite.json (the input of "
        "robustness curves). What a level means:\n"
        + "\n".join(f"  {family:<13} {meaning}" for family, meaning in LEVEL_MEANINGS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    make.add_argument("dataset", help="the parent dataset directory")
    make.add_argument(
        "-o", "--out", required=True, help="the suite directory (one split per level + suite.json)"
    )
    make.add_argument("--family", required=True, choices=FAMILIES, help="the corruption to vary (see above)")
    make.add_argument(
        "--levels",
        required=True,
        help="comma list; 'a,b,...,z' expands the progression (e.g. 0,0.1,...,0.9 or 1,...,11)",
    )
    make.add_argument(
        "--agents",
        default="all",
        choices=("targets", "scored", "non_targets", "all"),
        help="which agents are corrupted (default all)",
    )
    make.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    make.add_argument("--no-validate", action="store_true", help="skip validating the parent first")
    add_run_options(make)
    make.set_defaults(func=_make)


def _mask(args: argparse.Namespace) -> int:
    from rmpdata.masking.split import mask_dataset

    summary = mask_dataset(
        args.dataset,
        args.out,
        config=args.config,
        preset=args.preset,
        seed=args.seed,
        calibrate_from=args.calibrate_from,
        validate_parent=not args.no_validate,
        **run_arguments(args),
    )
    print(json.dumps(summary.realised, indent=2) if args.json else summary.describe())
    return EXIT_OK if summary.ok else EXIT_FAILED


def _export(args: argparse.Namespace) -> int:
    from rmpdata.masking.maskfile import export_mask

    summary = export_mask(args.split, args.out, parent=args.parent, progress=progress_option(args))
    print(f"wrote {summary.path}: {summary.tracks:,} changed tracks, {summary.bytes:,} bytes")
    return EXIT_OK


def _apply(args: argparse.Namespace) -> int:
    from rmpdata.masking.maskfile import apply_mask

    summary = apply_mask(args.mask_file, args.dataset, args.out, **run_arguments(args))
    print(summary.describe())
    if summary.ok:
        print("verified: every rebuilt part matches the exported split's checksum")
        return EXIT_OK
    print("some parts could not be rebuilt (see above); nothing else was written for them", file=sys.stderr)
    return EXIT_FAILED


def _make(args: argparse.Namespace) -> int:
    from rmpdata.masking.suite import make_suite

    summary = make_suite(
        args.dataset,
        args.out,
        family=args.family,
        levels=args.levels,
        seed=args.seed,
        agents=args.agents,
        validate_parent=not args.no_validate,
        **run_arguments(args),
    )
    return finish(summary)
