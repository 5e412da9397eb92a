"""Core subcommands: ``convert``, ``validate``, ``info`` and ``demo``."""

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
    positive_int,
    progress_option,
    run_arguments,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``validate``, ``info`` and ``demo`` (``convert`` is :func:`register_convert`)."""
    _register_others(subparsers)


def register_convert(subparsers: argparse._SubParsersAction) -> None:
    """Add ``convert`` (it imports every converter module, for their options: only when it is run)."""
    from rmpdata.converters import CONVERTERS, converter_module

    convert = subparsers.add_parser("convert", help="convert native dataset files into an rmpdata dataset")
    sources = convert.add_subparsers(dest="source", metavar="SOURCE", required=True)
    for source in CONVERTERS:
        try:
            module = converter_module(source)
        except ImportError:  # a converter whose optional dependency is missing is simply not offered
            continue
        sub = sources.add_parser(source, help=(module.__doc__ or source).strip().splitlines()[0])
        sub.add_argument("inputs", nargs="+", metavar="INPUT", help="files, globs or directories")
        sub.add_argument("-o", "--out", required=True, help="output dataset directory")
        sub.add_argument(
            "--skip-corrupt", action="store_true", help="skip corrupt scenarios (recorded in the manifest)"
        )
        add_run_options(sub)
        module.add_arguments(sub)
        sub.set_defaults(func=_convert)


def _register_others(subparsers: argparse._SubParsersAction) -> None:
    validate = subparsers.add_parser("validate", help="check a dataset against the schema and its manifest")
    validate.add_argument("dataset", help="the dataset (or split) directory")
    validate.add_argument("--no-hashes", action="store_true", help="skip sha256 checks of the part files")
    add_quiet_option(validate)
    validate.set_defaults(func=_validate)

    info = subparsers.add_parser("info", help="counts per table, sources, steps, agent types, valid fraction")
    info.add_argument("dataset", help="the dataset (or split) directory")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_info)

    demo = subparsers.add_parser("demo", help="the whole pipeline on synthetic scenes (no downloads)")
    demo.add_argument("-o", "--out", default="rmpdata-demo", help="output folder (default ./rmpdata-demo)")
    demo.add_argument("--scenes", type=positive_int, default=64, help="synthetic scenes (default 64)")
    demo.add_argument("--seed", type=int, default=0)
    add_run_options(demo)
    demo.set_defaults(func=_demo)


def _convert(args: argparse.Namespace) -> int:
    from rmpdata.converters import convert

    stage_only = {"func", "command", "source", "inputs", "out", "engine", "address"}
    options = {k: v for k, v in vars(args).items() if k not in stage_only}
    summary = convert(
        args.source,
        args.inputs,
        args.out,
        options=options,
        skip_corrupt=args.skip_corrupt,
        **run_arguments(args),
    )
    return finish(summary)


def _validate(args: argparse.Namespace) -> int:
    from rmpdata.dataset.validate import validate

    report: dict[str, int] = {}
    problems = validate(
        args.dataset,
        check_hashes=not args.no_hashes,
        raise_on_error=False,
        progress=progress_option(args),
        report=report,
    )
    if report.get("rows"):
        print(
            f"lane graph: {report['edges']:,} lane-lane edges, {report['outside_crop']:,} leave the map's crop, "
            f"{report['non_mutual']:,} successor/predecessor edges not listed back by the other lane "
            "(reported, not a failure)"
        )
    if problems:
        print(f"{args.dataset}: INVALID, {len(problems)} problem(s):", file=sys.stderr)
        for problem in problems:
            print(f"  {problem}", file=sys.stderr)
        return EXIT_FAILED
    print(f"{args.dataset}: valid")
    return EXIT_OK


def _info(args: argparse.Namespace) -> int:
    from rmpdata.dataset.info import dataset_info, format_info

    info = dataset_info(args.dataset)
    print(json.dumps(info, indent=2, default=str) if args.json else format_info(info))
    return EXIT_OK


def _demo(args: argparse.Namespace) -> int:
    from rmpdata.demo import run_demo

    result = run_demo(args.out, num_scenes=args.scenes, seed=args.seed, **run_arguments(args))
    return EXIT_OK if result.ok else EXIT_FAILED
