"""rmpdata: robust motion forecasting data.

Converters (WOMD, Argoverse 1, Argoverse 2) into one Parquet schema, partial-observability splits,
observation-completeness statistics and the official metrics.
"""

__version__ = "0.1.0"

from rmpdata.dataset import Dataset, open_dataset  # noqa: E402
from rmpdata.lanegraph import LaneGraph, lane_graph  # noqa: E402

open = open_dataset  # noqa: A001  (rmpdata.open(path) mirrors the built-in on purpose)

__all__ = ["Dataset", "LaneGraph", "lane_graph", "open", "open_dataset", "__version__"]
