"""The text of a completeness report: the sections of report.md and report.html, built from its tables.

:func:`report_sections` chooses what a reader sees (headline sentences, the summaries with their main
columns, wide histograms, formatted split comparisons, the first rows of long tables, the plots);
:mod:`rmpdata.stats.render` turns the sections into Markdown and HTML.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import polars as pl

from rmpdata.stats.render import ImageBlock, Section, TableBlock, format_value
from rmpdata.stats.report_types import DatasetFigures, ReportConfig

#: Columns of the summaries shown in the report (the files have every column).
_REPORT_SUMMARY_COLUMNS = (
    "agents",
    "complete_share",
    "observed_fraction_mean",
    "observed_fraction_q05",
    "observed_fraction_q50",
    "observed_at_current_share",
    "never_observed_share",
    "with_gap_share",
    "longest_gap_max",
    "future_observed_fraction_mean",
)


def _summary_view(frame: pl.DataFrame, keys: Sequence[str]) -> pl.DataFrame:
    return frame.select([*keys, *[c for c in _REPORT_SUMMARY_COLUMNS if c in frame.columns]])


def _histogram_view(histogram: pl.DataFrame) -> pl.DataFrame:
    """One row per (dataset, selection), one column per bin: the shares a reader compares."""
    if histogram.height == 0:
        return histogram
    labels = histogram.select("bin", "bin_label").unique().sort("bin")["bin_label"].to_list()
    wide = histogram.pivot(
        on="bin_label", index=["dataset", "is_selected"], values="share", maintain_order=True
    )
    return wide.select("dataset", "is_selected", *labels)


def _comparison_view(comparison: pl.DataFrame) -> pl.DataFrame:
    """Values formatted by what each metric is (shares in %, their change in percentage points)."""
    rows = []
    for row in comparison.iter_rows(named=True):
        metric = row["metric"]
        integral = metric in ("agents", "longest_gap_max")
        parent, split, change = row["parent_value"], row["split_value"], row["change"]
        if integral:
            parent, split = (None if v is None else int(v) for v in (parent, split))
        if change is None:
            change_text = "–"
        elif metric.endswith("_share") or metric.startswith("observed_fraction") or "fraction" in metric:
            change_text = f"{100 * change:+.1f} pp"
        else:
            change_text = f"{change:+.3f}" if not integral else f"{int(change):+d}"
        rows.append(
            {
                "parent": row["parent"],
                "split": row["split"],
                "metric": metric,
                "parent_value": format_value(metric, parent),
                "split_value": format_value(metric, split),
                "change": change_text,
            }
        )
    return pl.DataFrame(
        rows,
        schema={c: pl.String for c in ("parent", "split", "metric", "parent_value", "split_value", "change")},
    )


def _head(name: str, caption: str, frame: pl.DataFrame, limit: int) -> TableBlock:
    return TableBlock(
        name, caption, frame.head(limit), total_rows=frame.height if frame.height > limit else None
    )


def report_sections(
    tables: dict[str, pl.DataFrame],
    scenario_frame: pl.LazyFrame,
    figures: Sequence[DatasetFigures],
    pairs: Sequence[tuple[str, str]],
    plot_paths: dict[str, Path],
    root: Path,
    notes: Sequence[str],
    config: ReportConfig,
) -> list[Section]:
    """The sections of report.md and report.html, in reading order.

    Args:
        tables: every report table by name (``datasets``, the summaries, distributions, comparisons).
        scenario_frame: the per-scenario completeness rows (only the first rows are shown).
        figures: each dataset's headline figures, in input order.
        pairs: ``(parent, split)`` labels of the splits given with their parents.
        plot_paths: the PNG of each plot drawn, by name (none without matplotlib).
        root: the report directory (image paths are written relative to it).
        notes: remarks on the inputs (unpaired splits, skipped plots), shown under "Datasets".
        config: ``max_report_rows`` caps long tables.
    """
    limit = config.max_report_rows

    def image(name: str, caption: str) -> list[ImageBlock]:
        if name not in plot_paths:
            return []
        return [ImageBlock(name, caption, plot_paths[name].relative_to(root))]

    headline = []
    for f in figures:
        if f.selected_agents and f.selected_complete_share is not None and f.other_complete_share is not None:
            headline.append(
                f"{f.label}: {100 * f.selected_complete_share:.1f}% of the {f.selected_agents:,} selected agents "
                f"have a complete history, against {100 * f.other_complete_share:.1f}% of the "
                f"{f.agents - f.selected_agents:,} others."
            )
    sections = [
        Section(
            "Datasets",
            [
                "Observation completeness of every agent's history (steps 0 to the current step). An agent is "
                "selected when the benchmark asks for its prediction (target or scored). A gap is a run of "
                "unobserved history steps between two observed ones; steps before the first observation and "
                "after the last one are counted by the first and last observed step instead.",
                *notes,
            ],
            [TableBlock("datasets", "Datasets measured", tables["datasets"])],
        ),
        Section(
            "Selected against other agents",
            headline,
            [
                *image(
                    "observed_fraction",
                    "Observed fraction of history: selected (target or scored) against other agents",
                ),
                TableBlock(
                    "summary_by_selection",
                    "Completeness by selection",
                    _summary_view(tables["summary_by_selection"], ["dataset", "is_selected"]),
                ),
                _head(
                    "observed_fraction_histogram",
                    "Observed fraction of history: share of agents per bin",
                    _histogram_view(tables["observed_fraction_histogram"]),
                    limit,
                ),
            ],
        ),
        Section(
            "Agent groups and object types",
            ["Agent groups in precedence order: target > scored > sdc > other."],
            [
                TableBlock(
                    "summary_by_group",
                    "Completeness by agent group",
                    _summary_view(tables["summary_by_group"], ["dataset", "agent_group"]),
                ),
                TableBlock(
                    "summary_by_object_type",
                    "Completeness by object type",
                    _summary_view(tables["summary_by_object_type"], ["dataset", "object_type"]),
                ),
                TableBlock(
                    "summary_by_source_split",
                    "Completeness by source and source split",
                    _summary_view(tables["summary_by_source_split"], ["dataset", "source", "split"]),
                ),
            ],
        ),
        Section(
            "Gaps",
            [],
            [
                *image("gap_lengths", "Gap lengths (steps): selected against other agents"),
                _head("gap_lengths", "Gaps by length", tables["gap_lengths"], limit),
            ],
        ),
        Section(
            "First observed step",
            [],
            [
                *image("first_observed_step", "First observed history step: selected against other agents"),
                _head(
                    "first_observed_step",
                    "Agents by first observed step",
                    tables["first_observed_step"],
                    limit,
                ),
            ],
        ),
    ]
    if pairs:
        blocks: list[TableBlock | ImageBlock] = []
        for i, (parent, split) in enumerate(pairs):
            blocks += image(f"split_{i}", f"{split} (split) beside {parent} (parent)")
        blocks.append(
            TableBlock(
                "split_comparison",
                "Splits against their parents",
                _comparison_view(tables["split_comparison"]),
            )
        )
        sections.append(
            Section(
                "Splits against their parents", ["What the corruption removed, figure by figure."], blocks
            )
        )
    if "lane_graph" in tables:
        sections.append(
            Section(
                "Lane graph",
                [
                    "Lanes and their connectivity (the lane_graph table), for datasets that have one. "
                    "Components: connected parts of the undirected graph of lane-lane edges inside each "
                    "scenario's map (an isolated lane counts as one); edges outside the crop name lanes the "
                    "scenario's map does not hold."
                ],
                [TableBlock("lane_graph", "Lane graph per dataset", tables["lane_graph"])],
            )
        )
    scenario_rows = scenario_frame.head(limit).collect()
    total = sum(f.scenarios for f in figures)
    sections.append(
        Section(
            "Scenarios",
            [],
            [
                TableBlock(
                    "scenario_completeness",
                    "Completeness per scenario",
                    scenario_rows,
                    total_rows=total if total > scenario_rows.height else None,
                )
            ],
        )
    )
    return sections
