"""Exit codes and the options every stage command shares, defined once.

``--workers``, ``--engine``, ``--address``, ``--quiet`` and ``--overwrite`` mean the same in every command that
runs parts (:func:`add_run_options`); :func:`progress_option` turns ``--quiet`` into a stage's ``progress``
argument, :func:`engine_option` ``--engine``/``--address`` into its ``engine``, and :func:`run_arguments` all
of them into the four keyword arguments every stage function takes. :func:`finish` prints a stage's summary
and turns it into the exit code.
"""

from __future__ import annotations

import argparse
from typing import Protocol, TypedDict

from rmpdata.engine.choice import ENGINES, Engine
from rmpdata.errors import RmpdataError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


class UsageError(RmpdataError):
    """A command line whose options do not fit together (exit code 2, no traceback)."""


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


def add_quiet_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--quiet``: no progress bar (results and errors still print). Read it with :func:`progress_option`."""
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_engine_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--workers N``, ``--engine local|ray`` and ``--address ADDR``. Read them with :func:`engine_option`."""
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="worker processes (output is the same for any count); with --engine ray: parts running at once "
        "(default: every CPU of the cluster)",
    )
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default="local",
        help="where parts run: local (this machine, default) or ray (a Ray cluster; pip install 'rmpdata[ray]')",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --engine ray: the cluster (host:port as `ray start --head` prints, ray://host:port, or auto; "
        "default: RAY_ADDRESS, else the cluster started on this machine, else a new local one)",
    )


def engine_option(args: argparse.Namespace) -> Engine:
    """The ``engine`` argument of a stage from ``--engine`` and ``--address`` (a usage error when mixed up)."""
    kind = getattr(args, "engine", "local")
    address = getattr(args, "address", None)
    if address is not None and kind != "ray":
        raise UsageError("--address is for --engine ray")
    return Engine(kind, address=address)


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--workers N``, ``--engine``, ``--address``, ``--quiet`` and ``--overwrite`` (every stage command)."""
    add_engine_options(parser)
    add_quiet_option(parser)
    parser.add_argument(
        "--overwrite", action="store_true", help="delete an existing output instead of resuming"
    )


class RunArguments(TypedDict):
    """The keyword arguments every stage function takes, as the command line gave them."""

    workers: int
    engine: Engine
    progress: bool | None
    overwrite: bool


def run_arguments(args: argparse.Namespace) -> RunArguments:
    """``workers``, ``engine``, ``progress`` and ``overwrite`` of a stage from :func:`add_run_options`' options."""
    return RunArguments(
        workers=args.workers,
        engine=engine_option(args),
        progress=progress_option(args),
        overwrite=args.overwrite,
    )


class StageResult(Protocol):
    """What a stage function returns: a summary that describes itself and says whether every part worked."""

    @property
    def ok(self) -> bool:
        """``True`` when nothing failed."""
        ...

    def describe(self) -> str:
        """A few lines for a terminal."""
        ...


def finish(summary: StageResult) -> int:
    """Print ``summary.describe()`` and return the exit code: :data:`EXIT_OK` if ``summary.ok``, else failed."""
    print(summary.describe())
    return EXIT_OK if summary.ok else EXIT_FAILED
