"""The ``rmpdata`` command: the parser, the exit codes and the error handling around every handler.

Each command group is one module of this package; every module named in :data:`COMMANDS` defines
``register(subparsers)``, adding parsers whose ``func`` default is the handler ``(args) -> exit code``
(options shared by the stages are in :mod:`rmpdata.cli.options`). Only the module of the command being run is imported (``rmpdata --help`` and ``--version`` import none of
them), so the command starts at once instead of paying for polars, pyarrow and numpy first.

Errors: an :class:`~rmpdata.errors.RmpdataError` or an ``OSError`` (a path that cannot be read or written)
is one line on stderr and exit 1; anything else is a bug, reported in one line that says so, with the
traceback under ``-v/--verbose`` (accepted before or after the subcommand).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback
from collections.abc import Sequence

from rmpdata.cli.options import EXIT_FAILED, EXIT_OK, EXIT_USAGE, UsageError

#: Subcommand -> (module whose ``register`` adds it, or ``module:function``; the line ``rmpdata --help`` shows).
COMMANDS: dict[str, tuple[str, str]] = {
    "convert": (
        "rmpdata.cli.core:register_convert",
        "convert native dataset files (WOMD, AV1, AV2) into an rmpdata dataset",
    ),
    "synthetic": (
        "rmpdata.cli.synthetic",
        "generate procedural scenes (road network, agents, signals) as a dataset",
    ),
    "validate": ("rmpdata.cli.core", "check a dataset against the schema and its manifest"),
    "info": ("rmpdata.cli.core", "counts per table, sources, steps, agent types, valid fraction"),
    "show": (
        "rmpdata.cli.show",
        "draw one scenario (map, tracks, split corruption, predictions) as PNG/GIF/HTML",
    ),
    "subset": ("rmpdata.cli.subsets", "write a dataset of selected scenarios (ids, sample, filter)"),
    "merge": ("rmpdata.cli.subsets", "put datasets of one source together into one dataset"),
    "shard": ("rmpdata.cli.subsets", "re-partition a dataset into N parts"),
    "relative": ("rmpdata.cli.relative", "relative motion of agents to their nearest map segments"),
    "mask": (
        "rmpdata.cli.masking",
        "make a partially observable split (missing history, gaps, id switches, noise)",
    ),
    "splits": ("rmpdata.cli.masking", "share splits as mask files; make benchmark suites"),
    "stats": (
        "rmpdata.cli.stats",
        "observation-completeness tables, plots and report for datasets and splits",
    ),
    "eval": ("rmpdata.cli.metrics", "score predictions or a submission with the official metrics"),
    "export-submission": ("rmpdata.cli.metrics", "write predictions as an official challenge submission"),
    "train": ("rmpdata.cli.train", "train the recover-then-predict model on a dataset or split"),
    "predict": ("rmpdata.cli.train", "predictions of a trained run (or a physics baseline) on a dataset"),
    "robustness": (
        "rmpdata.cli.robustness",
        "robustness curves: score models on every level of benchmark suites (table, curves, report)",
    ),
    "demo": ("rmpdata.cli.core", "the whole pipeline on synthetic scenes (no downloads)"),
}


def _command_in(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (the first argument that is not an option), if it is a known one."""
    for token in argv:
        if token == "--":
            return None
        if not token.startswith("-"):
            return token if token in COMMANDS else None
    return None


def _add_verbose_everywhere(parser: argparse.ArgumentParser) -> None:
    """Accept ``-v/--verbose`` after any subcommand too (SUPPRESS: an absent flag keeps the top-level value)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                if not any("--verbose" in a.option_strings for a in sub._actions):
                    sub.add_argument(
                        "-v",
                        "--verbose",
                        action="store_true",
                        default=argparse.SUPPRESS,
                        help="log debug messages",
                    )
                _add_verbose_everywhere(sub)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser: every subcommand listed, with the full options of ``command`` only.

    ``command=None`` (no known subcommand named) imports no command module: enough for ``--help``,
    ``--version`` and a usage error that lists the commands.
    """
    from rmpdata.version import __version__

    parser = argparse.ArgumentParser(
        prog="rmpdata",
        description=(
            "Robust motion forecasting data: convert WOMD / Argoverse 1 / Argoverse 2 into one Parquet schema, "
            "make partially observable benchmark splits, measure observation completeness, score predictions."
        ),
        epilog="rmpdata COMMAND --help gives every option of a command.",
    )
    parser.add_argument("--version", action="version", version=f"rmpdata {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="store_true", help="log debug messages; show tracebacks of bugs"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    if command is not None:
        module, _, function = COMMANDS[command][0].partition(":")
        getattr(importlib.import_module(module), function or "register")(subparsers)
    for name, (
        _,
        help_text,
    ) in COMMANDS.items():  # the rest are listed for --help (their options load on use)
        if name not in subparsers.choices:
            subparsers.add_parser(name, help=help_text, add_help=False)
    _add_verbose_everywhere(parser)
    return parser


def _report_bug(command: str | None, exc: BaseException, verbose: bool) -> None:
    if verbose:
        traceback.print_exception(exc)
    print(
        f"rmpdata {command}: internal error (a bug in rmpdata, please report it): {type(exc).__name__}: {exc}"
        + ("" if verbose else "; re-run with --verbose to see the traceback"),
        file=sys.stderr,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rmpdata`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_in(argv)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    verbose = bool(getattr(args, "verbose", False))
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING, format="rmpdata: %(levelname)s: %(message)s"
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    from rmpdata.errors import RmpdataError

    try:
        return int(args.func(args) or EXIT_OK)
    except UsageError as exc:
        print(f"rmpdata {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except RmpdataError as exc:
        print(f"rmpdata {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"rmpdata {args.command}: interrupted; re-run the same command to resume", file=sys.stderr)
        return 130
    except OSError as exc:  # a path the user named that cannot be read or written
        if verbose:
            traceback.print_exception(exc)
        from rmpdata.dataset import is_disk_full

        if is_disk_full(exc):  # one a writer did not name itself (a library's own temporary file, say)
            where = f" while writing {exc.filename}" if exc.filename else ""
            print(f"rmpdata {args.command}: error: disk full{where}: {exc}", file=sys.stderr)
            return EXIT_FAILED
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"rmpdata {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as exc:  # noqa: BLE001  (a bug: say so in one line; the traceback under --verbose)
        _report_bug(args.command, exc, verbose)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
