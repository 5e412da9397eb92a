"""Converters from native dataset files into the common schema, and writers of the native formats.

Each source is one module behind one small contract (so a new dataset is one new file):

- ``SOURCE``: the source name written into ``scenarios.source`` and the manifest (``womd``, ``av1``, ``av2``);
- ``add_arguments(parser)``: source-specific options of ``rmpdata convert <source>`` (``parser`` is an
  :class:`OptionParser`);
- ``plan(inputs, options) -> list[PartTask]``: expand files/globs/directories into one task per output part,
  in a deterministic order (sorted paths);
- ``build_part(task, skip_corrupt) -> PartOutput``: convert one task's inputs into tables (runs in a worker);
- ``config(options) -> dict``: the stage config recorded in the manifest.

``rmpdata.converters.convert`` runs any of them through the shared stage machinery (workers, resumability,
progress, summary).
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from rmpdata.engine.choice import EngineLike
    from rmpdata.engine.stage import StageSummary


class OptionParser(Protocol):
    """What ``add_arguments`` is given: anything with argparse's ``add_argument``.

    The CLI passes its subparser; converters do not import argparse, which belongs to :mod:`rmpdata.cli`.
    """

    def add_argument(self, *names: str, **kwargs: Any) -> Any:
        """Declare one option, as :meth:`argparse.ArgumentParser.add_argument`."""
        ...


#: Source name -> module implementing the converter contract.
CONVERTERS: dict[str, str] = {
    "womd": "rmpdata.converters.womd.convert",
    "av2": "rmpdata.converters.argoverse.av2",
    "av1": "rmpdata.converters.argoverse.av1",
}


def converter_module(source: str) -> ModuleType:
    """The module that converts ``source`` (raises ``KeyError`` for an unknown source)."""
    if source not in CONVERTERS:
        raise KeyError(f"unknown source {source!r}; known: {', '.join(CONVERTERS)}")
    return importlib.import_module(CONVERTERS[source])


def convert(
    source: str,
    inputs: list[str],
    out: str,
    *,
    options: dict | None = None,
    workers: int = 1,
    skip_corrupt: bool = False,
    overwrite: bool = False,
    progress: bool | None = None,
    engine: EngineLike = None,
) -> StageSummary:
    """Convert native files of ``source`` into a dataset directory (or object-store URI) at ``out``.

    Args:
        source: ``womd``, ``av1`` or ``av2``.
        inputs: files, globs or directories (each converter says which it accepts).
        out: the output dataset directory; an interrupted run re-run with the same arguments resumes.
        options: converter-specific options (see each module's ``add_arguments``).
        workers: processes (one output part per task; the output does not depend on this).
        engine: ``local`` (default) or ``ray``: where the parts run (see :mod:`rmpdata.engine.choice`).
        skip_corrupt: skip corrupt scenarios (recorded in the manifest) instead of failing their part.
        overwrite: delete an existing dataset at ``out`` first instead of resuming it.
        progress: a progress bar over input bytes (``None``: only on a terminal).

    Returns:
        The :class:`rmpdata.engine.stage.StageSummary`.
    """
    from rmpdata.converters.sniff import check_inputs
    from rmpdata.engine.stage import run_stage
    from rmpdata.errors import RmpdataError

    module = converter_module(source)
    options = dict(options or {})
    check_inputs(source, list(inputs))
    tasks = module.plan(list(inputs), options)
    summary = run_stage(
        tasks,
        module.build_part,
        out,
        source=module.SOURCE,
        stage="convert",
        config=module.config(options),
        workers=workers,
        progress=progress,
        skip_corrupt=skip_corrupt,
        overwrite=overwrite,
        engine=engine,
    )
    if summary.ok and summary.num_scenarios == 0 and any(t.size_bytes for t in tasks):
        raise RmpdataError(
            f"no scenario was converted from {len(tasks)} non-empty input part(s) "
            f"({', '.join(tasks[0].inputs[:3])}{', ...' if len(tasks) > 1 or len(tasks[0].inputs) > 3 else ''}): "
            f"are these {source} files? (the empty dataset written to {out} can be deleted)"
        )
    return summary
