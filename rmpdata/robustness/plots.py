"""``curves.png``: one figure per family, one panel per headline metric, one line per model.

Drawn on the Agg canvas directly (no pyplot) and saved without a timestamp, like the stats plots, so the
same table gives the same bytes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import polars as pl

from rmpdata.robustness.levels import CORRUPTION_GROWS_WITH_LEVEL, LEVEL_MEANING

_STYLES = ("o-", "s-", "^-", "D-", "v-", "P-", "X-", "*-")
_DPI = 100
_COLUMNS = 3


def _figure(num_panels: int) -> tuple[Any, list[Any]]:
    """A figure of ``num_panels`` axes, laid out once by hand.

    Constrained layout would cost about as much as drawing the whole figure.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = 2 if num_panels == 4 else max(1, min(num_panels, _COLUMNS))
    rows = max(1, math.ceil(num_panels / columns))
    figure = Figure(figsize=(4.8 * columns, 3.6 * rows + 0.5), dpi=_DPI)  # inches
    FigureCanvasAgg(figure)
    axes = [figure.add_subplot(rows, columns, i + 1) for i in range(num_panels)]
    height = 3.6 * rows + 0.5
    figure.subplots_adjust(
        left=0.08, right=0.98, bottom=0.45 / height, top=1 - 0.75 / height, wspace=0.25, hspace=0.45
    )
    return figure, axes


def _save(figure: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png", dpi=_DPI, metadata={"Software": None})  # no timestamp: same bytes
    return path


def plot_family_curves(
    table: pl.DataFrame, family: str, models: Sequence[str], metrics: Sequence[str], path: Path
) -> Path:
    """Write the curves of ``family``: metric value against level, most corrupted to the right.

    Args:
        table: the tidy robustness table (:func:`rmpdata.robustness.table.tidy_table`).
        family: the corruption family drawn (one suite).
        models: line order and legend.
        metrics: panel order (metrics without rows are left out).
        path: the PNG to write.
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
    figure.suptitle(f"{family}: metric against corruption level", fontsize=11, y=0.995)
    return _save(figure, path)
