"""rmpdata: robust motion forecasting data.

Converters (WOMD, Argoverse 1, Argoverse 2) into one Parquet schema, partial-observability splits,
observation-completeness statistics and the official metrics.
"""

from rmpdata.dataset import Dataset, open_dataset
from rmpdata.version import __version__

open = open_dataset  # noqa: A001  (rmpdata.open(path) mirrors the built-in on purpose)

__all__ = ["Dataset", "open", "open_dataset", "__version__"]
