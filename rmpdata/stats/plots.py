"""PNG plots of completeness distributions (matplotlib, the optional ``plot`` extra, imported lazily).

Every function takes the small distribution tables of :mod:`rmpdata.stats.distributions` and writes one
PNG. Figures are drawn on the Agg canvas directly (no pyplot, so a user's interactive backend and global
figure state are left alone) and saved without a timestamp, so the same tables give the same bytes.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import polars as pl

SELECTED_COLOUR = "#1f77b4"
OTHER_COLOUR = "#ff7f0e"
PARENT_COLOUR = "#4c72b0"
SPLIT_COLOUR = "#c44e52"
DPI = 100
_PANEL_WIDTH_IN = 5.0
_PANEL_HEIGHT_IN = 3.6
_MAX_COLUMNS = 3


def matplotlib_available() -> bool:
    """True when matplotlib can be imported (``pip install rmpdata[plot]``)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _figure(num_panels: int) -> tuple[Any, list[Any]]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = max(1, min(num_panels, _MAX_COLUMNS))
    rows = max(1, math.ceil(num_panels / columns))
    figure = Figure(
        figsize=(_PANEL_WIDTH_IN * columns, _PANEL_HEIGHT_IN * rows), dpi=DPI, layout="constrained"
    )
    FigureCanvasAgg(figure)
    axes = [figure.add_subplot(rows, columns, i + 1) for i in range(num_panels)]
    return figure, axes


def _save(figure: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
    return path


def _nothing(axis: Any, rows: pl.DataFrame, count: str, title: str) -> bool:
    """Label an empty panel "no agents" (a dataset without agents) and say so."""
    if rows.height and int(rows[count].sum()) > 0:
        return False
    axis.set_title(title, fontsize=10)
    axis.text(0.5, 0.5, "no agents", ha="center", va="center", transform=axis.transAxes)
    axis.set_xticks([])
    axis.set_yticks([])
    return True


def _integer_ticks(axis: Any) -> None:
    from matplotlib.ticker import MaxNLocator

    axis.xaxis.set_major_locator(MaxNLocator(integer=True))


def _bars(axis: Any, positions: Sequence[float], series: Sequence[tuple[str, str, Sequence[float]]]) -> None:
    """Grouped bars: ``series`` is ``(label, colour, heights)``; heights align with ``positions``."""
    width = 0.8 / max(1, len(series))
    for i, (label, colour, heights) in enumerate(series):
        offset = (i - (len(series) - 1) / 2) * width
        axis.bar([p + offset for p in positions], heights, width=width, color=colour, label=label)


def _selection_series(
    table: pl.DataFrame, key: str, keys: Sequence[Any], value: str, count: str, flag: str = "is_selected"
) -> list[tuple[str, str, list[float]]]:
    """Selected / not-selected series of ``value`` (a share, drawn in %) at ``keys`` of column ``key``."""
    series = []
    for selected, name, colour in (
        (True, "selected", SELECTED_COLOUR),
        (False, "not selected", OTHER_COLOUR),
    ):
        rows = table.filter(pl.col(flag) == selected)
        lookup = dict(zip(rows[key].to_list(), rows[value].to_list()))
        total = int(rows[count].sum()) if rows.height else 0
        series.append((f"{name} (n={total:,})", colour, [100.0 * (lookup.get(k) or 0.0) for k in keys]))
    return series


def _gap_lengths(rows: pl.DataFrame) -> list[int]:
    """Every gap length from 1 to the longest in ``rows`` (steps), the x positions of a gap plot."""
    return list(range(1, int(rows.select(pl.col("gap_length").max()).item()) + 1))


def _fraction_axis(axis: Any, bins: pl.DataFrame, title: str) -> None:
    """Ticks, labels and title of an observed-fraction panel (``bins``: ``bin``, ``bin_label`` in order)."""
    axis.set_xticks(list(range(bins.height)), bins["bin_label"].to_list(), rotation=60, fontsize=7)
    axis.set_xlabel("observed fraction of history")
    axis.set_ylabel("% of agents")
    axis.set_title(title, fontsize=10)


def _gap_axis(axis: Any, title: str) -> None:
    """Title and labels of a gap-length panel."""
    axis.set_title(title, fontsize=10)
    axis.set_xlabel("gap length (steps)")
    axis.set_ylabel("% of gaps")


def _first_step_axis(axis: Any, tick_labels: Sequence[str], title: str) -> None:
    """Ticks (at most about 12 labelled steps), labels and title of a first-observed-step panel."""
    positions = list(range(len(tick_labels)))
    step = max(1, len(tick_labels) // 12)
    axis.set_xticks(positions[::step], tick_labels[::step], fontsize=7)
    axis.set_xlabel("first observed step")
    axis.set_ylabel("% of agents")
    axis.set_title(title, fontsize=10)


def _selection_legend(axis: Any) -> None:
    """The legend and horizontal grid lines of a selected-against-not panel."""
    axis.legend(fontsize=8)
    axis.grid(axis="y", alpha=0.3)


def _agent_panels(
    axes: Sequence[Any], table: pl.DataFrame, datasets: Sequence[str], titles: dict[str, str] | None
) -> Iterator[tuple[Any, str, pl.DataFrame, str]]:
    """``(axis, label, rows, title)`` per dataset that has agents; a panel without any says "no agents"."""
    for axis, label in zip(axes, datasets):
        rows = table.filter(pl.col("dataset") == label)
        title = (titles or {}).get(label, label)
        if not _nothing(axis, rows, "agents", title):
            yield axis, label, rows, title


def plot_observed_fraction_by_selection(
    histogram: pl.DataFrame, datasets: Sequence[str], path: Path, *, titles: dict[str, str] | None = None
) -> Path:
    """Observed fraction of history, selected against non-selected agents, one panel per dataset.

    Args:
        histogram: :func:`~rmpdata.stats.distributions.observed_fraction_histogram` by
            ``[dataset, is_selected]``.
        datasets: dataset labels in panel order.
        path: the PNG to write.
        titles: panel title per label (default the label).
    """
    figure, axes = _figure(len(datasets))
    for axis, _, rows, title in _agent_panels(axes, histogram, datasets, titles):
        bins = rows.select("bin", "bin_label").unique().sort("bin")
        series = _selection_series(rows, "bin", bins["bin"].to_list(), "share", "agents")
        _bars(axis, list(range(bins.height)), series)
        _fraction_axis(axis, bins, title)
        _selection_legend(axis)
    return _save(figure, path)


def plot_gap_lengths_by_selection(
    gaps: pl.DataFrame, datasets: Sequence[str], path: Path, *, titles: dict[str, str] | None = None
) -> Path:
    """Gap-length distribution (share of gaps per length in steps), selected against not, per dataset.

    Args:
        gaps: :func:`~rmpdata.stats.distributions.gap_length_distribution` by ``[dataset, is_selected]``.
        datasets: dataset labels in panel order.
        path: the PNG to write.
        titles: panel title per label (default the label).
    """
    figure, axes = _figure(len(datasets))
    for axis, label in zip(axes, datasets):
        rows = gaps.filter(pl.col("dataset") == label)
        _gap_axis(axis, (titles or {}).get(label, label))
        if rows.height == 0:
            axis.text(0.5, 0.5, "no gaps", ha="center", va="center", transform=axis.transAxes)
            axis.set_xticks([])
            continue
        lengths = _gap_lengths(rows)
        series = _selection_series(rows, "gap_length", lengths, "gap_share", "gaps")
        series = [(name.replace("n=", "gaps="), colour, heights) for name, colour, heights in series]
        _bars(axis, lengths, series)
        _integer_ticks(axis)
        _selection_legend(axis)
    return _save(figure, path)


def _first_step_keys(table: pl.DataFrame, current_step: int | None = None) -> tuple[list[Any], list[str]]:
    """Every history step up to the current one (the axis must not stop at the last step seen), then never."""
    steps = sorted(s for s in table["first_observed_step"].unique().to_list() if s is not None)
    last = max([*steps[-1:], *([] if current_step is None else [current_step]), 0])
    keys: list[Any] = list(range(0, last + 1))
    labels = [str(k) for k in keys]
    if table["first_observed_step"].null_count():
        keys.append(None)
        labels.append("never")
    return keys, labels


def plot_first_observed_by_selection(
    first: pl.DataFrame,
    datasets: Sequence[str],
    path: Path,
    *,
    titles: dict[str, str] | None = None,
    current_steps: dict[str, int] | None = None,
) -> Path:
    """Share of agents first observed at each history step ("never": not in the history), per dataset.

    Args:
        first: :func:`~rmpdata.stats.distributions.first_observed_step_distribution` by
            ``[dataset, is_selected]``.
        datasets: dataset labels in panel order.
        path: the PNG to write.
        titles: panel title per label (default the label).
        current_steps: each dataset's current step: its axis runs from step 0 to it.
    """
    figure, axes = _figure(len(datasets))
    for axis, label, rows, title in _agent_panels(axes, first, datasets, titles):
        keys, tick_labels = _first_step_keys(rows, (current_steps or {}).get(label))
        series = _selection_series(rows, "first_observed_step", keys, "share", "agents")
        _bars(axis, list(range(len(keys))), series)
        _first_step_axis(axis, tick_labels, title)
        _selection_legend(axis)
    return _save(figure, path)


def plot_split_against_parent(
    parent: str,
    split: str,
    histogram: pl.DataFrame,
    gaps: pl.DataFrame,
    first: pl.DataFrame,
    path: Path,
    *,
    current_step: int | None = None,
) -> Path:
    """A split beside the dataset it was made from: observed fraction, gap lengths, first observed step.

    Args:
        parent: the parent dataset's label.
        split: the split's label.
        histogram: the observed-fraction histogram by ``[dataset]`` (all agents).
        gaps: the gap-length distribution by ``[dataset]``.
        first: the first-observed-step distribution by ``[dataset]``.
        path: the PNG to write.
        current_step: the later current step of the two: the first-observed axis runs from step 0 to it.
    """
    figure, axes = _figure(3)
    pair = ((parent, f"{parent} (parent)", PARENT_COLOUR), (split, f"{split} (split)", SPLIT_COLOUR))

    def series(table: pl.DataFrame, key: str, keys: Sequence[Any], value: str) -> list:
        out = []
        for label, name, colour in pair:
            rows = table.filter(pl.col("dataset") == label)
            lookup = dict(zip(rows[key].to_list(), rows[value].to_list()))
            out.append((name, colour, [100.0 * (lookup.get(k) or 0.0) for k in keys]))
        return out

    bins = histogram.select("bin", "bin_label").unique().sort("bin")
    _bars(axes[0], list(range(bins.height)), series(histogram, "bin", bins["bin"].to_list(), "share"))
    _fraction_axis(axes[0], bins, "observed fraction (all agents)")

    _gap_axis(axes[1], "gap lengths (all agents)")
    pair_gaps = gaps.filter(pl.col("dataset").is_in([parent, split]))
    if pair_gaps.height:
        lengths = _gap_lengths(pair_gaps)
        _bars(axes[1], lengths, series(pair_gaps, "gap_length", lengths, "gap_share"))
        _integer_ticks(axes[1])
    else:
        axes[1].text(0.5, 0.5, "no gaps", ha="center", va="center", transform=axes[1].transAxes)

    pair_first = first.filter(pl.col("dataset").is_in([parent, split]))
    keys, tick_labels = _first_step_keys(pair_first, current_step)
    _bars(axes[2], list(range(len(keys))), series(pair_first, "first_observed_step", keys, "share"))
    _first_step_axis(axes[2], tick_labels, "first observed step (all agents)")
    for axis in axes:
        axis.grid(axis="y", alpha=0.3)
        if axis.get_legend_handles_labels()[0]:
            axis.legend(fontsize=8)
    figure.suptitle(f"{split} against its parent {parent}", fontsize=11)
    return _save(figure, path)
