"""Progress bars: on for a terminal, off when a command says ``--quiet`` (``progress=False``)."""

from __future__ import annotations

import sys

from tqdm.auto import tqdm


def show_progress(progress: bool | None) -> bool:
    """Progress bars are on for a terminal unless turned off (``--quiet``)."""
    if progress is None:
        return sys.stderr.isatty()
    return progress


def progress_bar(progress: bool | None, **kwargs: object) -> tqdm:
    """A tqdm bar (keyword arguments as tqdm's) shown only when :func:`show_progress` says so."""
    return tqdm(disable=not show_progress(progress), **kwargs)
