"""The ``rmpdata`` command: a thin layer over the library (each subcommand is a Python function).

Subcommands live beside the code they drive: every module in :data:`COMMAND_MODULES` defines
``register(subparsers)``, adding parsers whose ``func`` default is the handler ``(args) -> exit code``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from rmpdata.errors import RmpdataError

#: Modules that add subcommands (each has ``register(subparsers)``).
COMMAND_MODULES: list[str] = [
    "rmpdata.commands",
    "rmpdata.stats.cli",
    "rmpdata.relative_cli",
    "rmpdata.metrics.cli",
    "rmpdata.masking.cli",
    "rmpdata.synthetic",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a usage error otherwise, not a traceback later)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def progress_option(args: argparse.Namespace) -> bool | None:
    """The ``progress`` argument of a stage from ``--quiet``: off when quiet, else on for a terminal."""
    return False if getattr(args, "quiet", False) else None


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    from rmpdata import __version__

    parser = argparse.ArgumentParser(
        prog="rmpdata",
        description=(
            "Robust motion forecasting data: convert WOMD / Argoverse 1 / Argoverse 2 into one Parquet schema, "
            "make partially observable benchmark splits, measure observation completeness, score predictions."
        ),
    )
    parser.add_argument("--version", action="version", version=f"rmpdata {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rmpdata`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING, format="rmpdata: %(levelname)s: %(message)s"
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.func(args) or EXIT_OK)
    except RmpdataError as exc:
        print(f"rmpdata {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:
        from rmpdata.dataset import is_disk_full

        if not is_disk_full(exc):
            raise
        # A full disk that a writer did not name itself (a library's own temporary file, say).
        where = f" while writing {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"rmpdata {args.command}: error: disk full{where}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"rmpdata {args.command}: interrupted; re-run the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
