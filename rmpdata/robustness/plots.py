"""``curves.png``: one figure per family, one panel per headline metric, one line per model.

Drawn on the Agg canvas directly (no pyplot) and saved without a timestamp, like the stats plots, so the
same table gives the same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import polars as pl

from rmpdata.robustness.levels import CORRUPTION_GROWS_WITH_LEVEL, LEVEL_MEANING
from rmpdata.stats.plots import _figure, _save

_STYLES = ("o-", "s-", "^-", "D-", "v-", "P-", "X-", "*-")


def plot_family_curves(
    table: pl.DataFrame, family: str, models: Sequence[str], metrics: Sequence[str], path: Path
) -> Path:
    """Write the curves of ``family``: metric value against level, most corrupted to the right.

    Args:
        table: the tidy robustness table (:func:`rmpdata.robustness.table.tidy_table`).
        models: line order and legend; metrics: panel order (metrics without rows are left out).
    """
    rows = table.filter(pl.col("family") == family)
    shown = [m for m in metrics if rows.filter(pl.col("metric") == m).height]
    figure, axes = _figure(max(1, len(shown)))
    for axis, metric in zip(axes, shown):
        for i, model in enumerate(models):
            line = rows.filter((pl.col("metric") == metric) & (pl.col("model") == model)).sort("level_order")
            if line.height == 0:
                continue
            axis.plot(
                line["level"].to_list(), line["value"].to_list(), _STYLES[i % len(_STYLES)], label=model
            )
        axis.set_title(metric, fontsize=10)
        axis.set_xlabel(LEVEL_MEANING.get(family, "level"), fontsize=9)
        axis.grid(True, alpha=0.3)
        if not CORRUPTION_GROWS_WITH_LEVEL.get(family, True):
            axis.invert_xaxis()  # fewer kept steps is more corruption: keep "worse" to the right
        axis.legend(fontsize=8)
    if not shown:
        axes[0].text(0.5, 0.5, "no scores", ha="center", va="center", transform=axes[0].transAxes)
    figure.suptitle(f"{family}: metric against corruption level", fontsize=11)
    return _save(figure, path)
