"""Exit codes and the options every stage command shares, defined once.

``--workers``, ``--quiet`` and ``--overwrite`` mean the same in every command that runs parts
(:func:`add_run_options`); :func:`progress_option` turns ``--quiet`` into a stage's ``progress`` argument.
"""

from __future__ import annotations

import argparse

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


def add_quiet_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--quiet``: no progress bar (results and errors still print). Read it with :func:`progress_option`."""
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--workers N``, ``--quiet`` and ``--overwrite`` (the options of every stage command)."""
    parser.add_argument(
        "--workers", type=positive_int, default=1, help="worker processes (output is the same for any count)"
    )
    add_quiet_option(parser)
    parser.add_argument(
        "--overwrite", action="store_true", help="delete an existing output instead of resuming"
    )
