"""rmpdata: robust motion forecasting data.

Converters (WOMD, Argoverse 1, Argoverse 2) into one Parquet schema, partial-observability splits,
observation-completeness statistics and the official metrics.

``rmpdata.open``, ``rmpdata.Dataset``, ``rmpdata.open_dataset`` and ``rmpdata.lane_graph`` load the dataset module (and with it
polars and pyarrow) on first use, so ``import rmpdata`` and the command's start-up stay fast.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rmpdata.version import __version__

if TYPE_CHECKING:
    from rmpdata.dataset import Dataset, open_dataset
    from rmpdata.dataset.lane_graph import LaneGraph, lane_graph

    open = open_dataset  # noqa: A001

__all__ = ["Dataset", "LaneGraph", "lane_graph", "open", "open_dataset", "__version__"]


def __getattr__(name: str) -> Any:
    if name in ("Dataset", "open_dataset", "open"):
        from rmpdata import dataset

        return dataset.open_dataset if name in ("open", "open_dataset") else dataset.Dataset
    if name in ("LaneGraph", "lane_graph"):
        from rmpdata.dataset import lane_graph as module

        return getattr(module, name)
    raise AttributeError(f"module 'rmpdata' has no attribute {name!r}")
