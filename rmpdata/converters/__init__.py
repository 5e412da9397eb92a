"""Converters from native dataset files into the common schema, and writers of the native formats.

Each source is one module behind one small contract (so a new dataset is one new file):

- ``SOURCE``: the source name written into ``scenarios.source`` and the manifest (``womd``, ``av1``, ``av2``);
- ``add_arguments(parser)``: source-specific options of ``rmpdata convert <source>``;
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

#: Source name -> module implementing the converter contract.
CONVERTERS: dict[str, str] = {
    "womd": "rmpdata.converters.womd",
    "av2": "rmpdata.converters.av2",
    "av1": "rmpdata.converters.av1",
}


def converter_module(source: str) -> ModuleType:
    """The module that converts ``source`` (raises ``KeyError`` for an unknown source)."""
    if source not in CONVERTERS:
        raise KeyError(f"unknown source {source!r}; known: {', '.join(CONVERTERS)}")
    return importlib.import_module(CONVERTERS[source])
