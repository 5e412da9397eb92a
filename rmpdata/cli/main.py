"""The ``rmpdata`` command: the parser, the exit codes and the error handling around every handler.

Each command group is one module of this package (:data:`COMMAND_MODULES`); each defines
``register(subparsers)``, adding parsers whose ``func`` default is the handler ``(args) -> exit code``.
Handlers are thin layers over library functions; options shared by the stages are in :mod:`rmpdata.cli.options`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from rmpdata.cli.options import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from rmpdata.errors import RmpdataError

#: Modules that add subcommands (each has ``register(subparsers)``).
COMMAND_MODULES: list[str] = [
    "rmpdata.cli.core",
    "rmpdata.cli.stats",
    "rmpdata.cli.relative",
    "rmpdata.cli.metrics",
    "rmpdata.cli.masking",
    "rmpdata.cli.synthetic",
]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    from rmpdata.version import __version__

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
