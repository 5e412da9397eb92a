"""``make_report``: completeness tables, plots and a report for one or more datasets and splits.

Output directory layout::

    REPORT/report.md            Markdown report (plots linked from plots/)
    REPORT/report.html          the same report as one self-contained page (plots embedded)
    REPORT/report.json          what was measured: datasets, labels, split/parent pairs, files
    REPORT/tables/<name>.parquet and <name>.csv   every table (see TABLE_DESCRIPTIONS)
    REPORT/plots/<name>.png     the plots (needs matplotlib; tables and report are written without it)

The report is built in a hidden temporary directory beside ``REPORT`` and renamed into place at the end,
so an interrupted run leaves no half-written report.

This module computes and writes the report; the figures themselves are in ``completeness`` and
``distributions``, the plots in ``plots``, the report's text in ``sections`` (rendered by ``render``), and
its config and result types in ``report_types``.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from rmpdata.dataset import (
    Dataset,
    disk_full_error,
    is_disk_full,
    manifest_sha256,
    open_dataset,
    remove_temporaries,
)
from rmpdata.dataset.lane_graph import dataset_graph_figures
from rmpdata.engine.choice import EngineLike
from rmpdata.engine.progress import show_progress
from rmpdata.errors import RmpdataError
from rmpdata.stats import distributions as dist
from rmpdata.stats import plots
from rmpdata.stats.completeness import (
    AGENT_COMPLETENESS_SCHEMA,
    SCENARIO_COMPLETENESS_SCHEMA,
    iter_dataset_completeness,
)
from rmpdata.stats.render import render_html, render_markdown
from rmpdata.stats.report_types import DatasetFigures, ReportConfig, ReportSummary
from rmpdata.stats.sections import report_sections
from rmpdata.storage import as_path

if TYPE_CHECKING:
    from tqdm import tqdm

REPORT_MARKER = "report.json"
REPORT_FORMAT = "rmpdata-stats-report"

TABLE_DESCRIPTIONS: dict[str, str] = {
    "agent_completeness": "one row per agent: observed fraction, gaps, first/last observed step, future",
    "scenario_completeness": "one row per scenario: agents, targets, selected, share complete",
    "datasets": "the datasets measured, their labels, sources and split/parent relations",
    "summary_by_dataset": "headline figures per dataset",
    "summary_by_selection": "per dataset, selected (target or scored) against other agents",
    "summary_by_group": "per dataset and agent group (target > scored > sdc > other)",
    "summary_by_object_type": "per dataset and object type",
    "summary_by_source_split": "per dataset, source and source split",
    "observed_fraction_histogram": "observed fraction of history in fixed bins, per dataset and selection",
    "first_observed_step": "agents by first observed history step, per dataset and selection",
    "gap_lengths": "gaps by length in steps, per dataset and selection",
    "split_comparison": "each split beside the dataset it was made from",
}


def _unique_labels(datasets: Sequence[Dataset], labels: Sequence[str] | None) -> list[str]:
    if labels is not None:
        if len(labels) != len(datasets) or len(set(labels)) != len(labels):
            raise RmpdataError("labels must be unique and one per dataset")
        return list(labels)
    out: list[str] = []
    for dataset in datasets:
        base = dataset.path.resolve().name or "dataset"
        label, n = base, 2
        while label in out:
            label, n = f"{base}-{n}", n + 1
        out.append(label)
    return out


def _find_pairs(
    datasets: Sequence[Dataset], labels: Sequence[str]
) -> tuple[list[tuple[str, str]], list[str]]:
    """(parent label, split label) for every input whose manifest names another input as its parent."""
    from rmpdata.masking.split import made_from

    hashes = {label: manifest_sha256(d.path) for d, label in zip(datasets, labels)}
    paths = {label: d.path.resolve() for d, label in zip(datasets, labels)}
    by_label = dict(zip(labels, datasets))
    pairs, notes = [], []
    for dataset, label in zip(datasets, labels):
        parent = dataset.manifest.get("parent")
        if not parent:
            continue
        match = [
            other for other, h in hashes.items() if other != label and h == parent.get("manifest_sha256")
        ]
        if not match:  # the parent's manifest changed, but maybe only by a derived table (relative_motion)
            match = [o for o in labels if o != label and made_from(dataset.manifest, by_label[o])]
        if not match and parent.get("path"):
            match = [o for o, p in paths.items() if o != label and p == as_path(parent["path"]).resolve()]
            if match:
                notes.append(
                    f"{label}: its parent {match[0]} changed since the split was made (manifest hash differs)"
                )
        if match:
            pairs.append((match[0], label))
        else:
            notes.append(
                f"{label}: its parent ({parent.get('path')}) is not among the inputs, so it is not paired"
            )
    return pairs, notes


def _write_table(frame: pl.DataFrame, tables_dir: Path, name: str, written: dict[str, Path]) -> None:
    parquet = tables_dir / f"{name}.parquet"
    frame.write_parquet(parquet, compression="zstd", statistics=False)
    frame.write_csv(tables_dir / f"{name}.csv")
    written[name] = parquet


def _arrow_schema(columns: dict[str, pl.DataType]) -> pa.Schema:
    return pl.DataFrame(schema=columns).to_arrow().schema


def _pooled(table: pl.DataFrame, keys: Sequence[str], count: str, share: str) -> pl.DataFrame:
    """Sum ``count`` over selection to per-dataset figures and recompute ``share`` (for split comparisons)."""
    pooled = table.group_by(["dataset", *keys], maintain_order=True).agg(pl.col(count).sum())
    return pooled.with_columns(
        (pl.col(count) / pl.col(count).sum().over("dataset")).fill_nan(None).alias(share)
    )


def _split_comparison(summary: pl.DataFrame, pairs: Sequence[tuple[str, str]]) -> pl.DataFrame:
    metrics = [c for c in summary.columns if c != "dataset"]
    rows = []
    for parent, split in pairs:
        a = summary.filter(pl.col("dataset") == parent).row(0, named=True)
        b = summary.filter(pl.col("dataset") == split).row(0, named=True)
        for metric in metrics:
            pv = None if a[metric] is None else float(a[metric])
            sv = None if b[metric] is None else float(b[metric])
            rows.append(
                {
                    "parent": parent,
                    "split": split,
                    "metric": metric,
                    "parent_value": pv,
                    "split_value": sv,
                    "change": None if pv is None or sv is None else sv - pv,
                }
            )
    schema = {
        "parent": pl.String,
        "split": pl.String,
        "metric": pl.String,
        "parent_value": pl.Float64,
        "split_value": pl.Float64,
        "change": pl.Float64,
    }
    return pl.DataFrame(rows, schema=schema)


def _share_or_none(frame: pl.DataFrame, label: str, selected: bool) -> float | None:
    rows = frame.filter((pl.col("dataset") == label) & (pl.col("is_selected") == selected))
    return None if rows.height == 0 else rows["complete_share"][0]


def _progress(total: int, unit: str, desc: str, enabled: bool | None) -> tqdm:
    """A progress bar over ``total`` units (off unless ``enabled``, or stderr is a terminal for ``None``)."""
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc=desc, disable=not show_progress(enabled))


def _replace_directory(tmp: Path, out: Path) -> None:
    if out.exists():
        if not out.is_dir():
            raise RmpdataError(f"{out}: exists and is not a directory")
        if any(out.iterdir()) and not (out / REPORT_MARKER).is_file():
            raise RmpdataError(f"{out}: exists and is not an rmpdata stats report; choose another -o")
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def make_report(
    paths: Sequence[Path | str | Dataset],
    out: Path | str,
    *,
    config: ReportConfig | None = None,
    labels: Sequence[str] | None = None,
    workers: int = 1,
    engine: EngineLike = None,
) -> ReportSummary:
    """Measure observation completeness of datasets and splits and write tables, plots and a report.

    Args:
        paths: dataset or split directories (or opened datasets); several are compared in one report, and a
            split whose parent is also given is shown beside it.
        out: the report directory (replaced if it holds an earlier report; refused if it holds anything else).
        config: what to write (:class:`ReportConfig`).
        labels: names of the datasets in the report (default: their directory names, made unique).
        workers: processes computing the per-part figures (through :mod:`rmpdata.engine.executor`); the
            report is the same for any count.
        engine: ``local`` (default) or ``ray``: where the per-part figures are computed (one task per part);
            the report is the same on either.

    Returns:
        :class:`ReportSummary` with the paths written and each dataset's headline figures.
    """
    config = config or ReportConfig()
    if not paths:
        raise RmpdataError("give at least one dataset")
    datasets = [p if isinstance(p, Dataset) else open_dataset(p) for p in paths]
    labels = _unique_labels(datasets, labels)
    pairs, notes = _find_pairs(datasets, labels)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    # Folders of earlier runs that were killed before they could clean up (their process is gone).
    remove_temporaries(out.parent, pattern=f".{glob.escape(out.name)}.tmp-*", recursive=False)
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        summary = _build(datasets, labels, pairs, notes, tmp, config, workers, engine)
        _replace_directory(tmp, out)
    except OSError as exc:
        if is_disk_full(exc):
            raise disk_full_error(Path(exc.filename) if exc.filename else out, exc) from exc
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    relocate = lambda p: out / p.relative_to(tmp)  # noqa: E731  (paths were built under tmp)
    return ReportSummary(
        out=out,
        report_md=out / "report.md",
        report_html=out / "report.html",
        tables={k: relocate(v) for k, v in summary.tables.items()},
        plots={k: relocate(v) for k, v in summary.plots.items()},
        datasets=summary.datasets,
        pairs=summary.pairs,
        notes=summary.notes,
    )


#: Columns of the ``lane_graph`` report table (one row per dataset that has a lane graph).
LANE_GRAPH_COLUMNS: dict[str, pl.DataType] = {
    "lanes": pl.Int64(),
    "successor_edges": pl.Int64(),
    "predecessor_edges": pl.Int64(),
    "left_neighbor_edges": pl.Int64(),
    "right_neighbor_edges": pl.Int64(),
    "mean_successor_out_degree": pl.Float64(),
    "components": pl.Int64(),
    "edges_outside_crop": pl.Int64(),
}


def _build(
    datasets: Sequence[Dataset],
    labels: Sequence[str],
    pairs: Sequence[tuple[str, str]],
    notes: list[str],
    root: Path,
    config: ReportConfig,
    workers: int,
    engine: EngineLike,
) -> ReportSummary:
    tables_dir, plots_dir = root / "tables", root / "plots"
    tables_dir.mkdir(parents=True)
    written: dict[str, Path] = {}

    # 1. Per-agent and per-scenario tables, one dataset part at a time (bounded memory).
    agent_path = tables_dir / "agent_completeness.parquet"
    scenario_path = tables_dir / "scenario_completeness.parquet"
    agent_writer = pq.ParquetWriter(agent_path, _arrow_schema(AGENT_COMPLETENESS_SCHEMA), compression="zstd")
    scenario_writer = pq.ParquetWriter(
        scenario_path, _arrow_schema(SCENARIO_COMPLETENESS_SCHEMA), compression="zstd"
    )
    try:
        with _progress(sum(len(d.parts) for d in datasets), "part", "stats", config.progress) as bar:
            for dataset, label in zip(datasets, labels):
                for _, per_agent, per_scenario in iter_dataset_completeness(
                    dataset, label=label, workers=workers, engine=engine
                ):
                    agent_writer.write_table(per_agent.to_arrow())
                    scenario_writer.write_table(per_scenario.to_arrow())
                    bar.update(1)
    finally:
        agent_writer.close()
        scenario_writer.close()
    written["agent_completeness"] = agent_path
    written["scenario_completeness"] = scenario_path
    agents = pl.scan_parquet(agent_path)
    scenario_frame = pl.scan_parquet(scenario_path)
    if config.agent_csv:
        agents.with_columns(
            pl.col("gap_lengths").list.eval(pl.element().cast(pl.String)).list.join(" ")
        ).sink_csv(tables_dir / "agent_completeness.csv", engine="streaming")
    scenario_frame.sink_csv(tables_dir / "scenario_completeness.csv", engine="streaming")

    # 2. Distributions (small tables).
    summaries = dist.completeness_summaries(
        agents,
        [
            ["dataset"],
            ["dataset", "is_selected"],
            ["dataset", "agent_group"],
            ["dataset", "object_type"],
            ["dataset", "source", "split"],
        ],
    )
    tables = {
        "summary_by_dataset": summaries[0],
        "summary_by_selection": summaries[1],
        "summary_by_group": summaries[2],
        "summary_by_object_type": summaries[3],
        "summary_by_source_split": summaries[4],
        "observed_fraction_histogram": dist.observed_fraction_histogram(agents, ["dataset", "is_selected"]),
        "first_observed_step": dist.first_observed_step_distribution(agents, ["dataset", "is_selected"]),
        "gap_lengths": dist.gap_length_distribution(agents, ["dataset", "is_selected"]),
    }
    order = {label: i for i, label in enumerate(labels)}
    for name, frame in tables.items():  # datasets in input order, not alphabetical
        tables[name] = frame.sort(
            pl.col("dataset").replace_strict(order, return_dtype=pl.Int32), maintain_order=True
        )
    summary_by_dataset = tables["summary_by_dataset"]
    by_selection = tables["summary_by_selection"]
    if pairs:
        tables["split_comparison"] = _split_comparison(summary_by_dataset, pairs)

    # 3. The datasets table and headline figures.
    scenario_counts = scenario_frame.group_by("dataset").agg(scenarios=pl.len()).collect()
    scenario_count = dict(zip(scenario_counts["dataset"].to_list(), scenario_counts["scenarios"].to_list()))
    agent_count = dict(zip(summary_by_dataset["dataset"].to_list(), summary_by_dataset["agents"].to_list()))
    selected = by_selection.filter(pl.col("is_selected"))
    selected_count = dict(zip(selected["dataset"].to_list(), selected["agents"].to_list()))
    parent_of = {split: parent for parent, split in pairs}
    figures = tuple(
        DatasetFigures(
            label=label,
            path=dataset.path,
            source=dataset.source,
            is_split=dataset.is_split,
            parent=parent_of.get(label),
            scenarios=int(scenario_count.get(label, 0)),
            agents=int(agent_count.get(label, 0)),
            selected_agents=int(selected_count.get(label, 0)),
            selected_complete_share=_share_or_none(by_selection, label, True),
            other_complete_share=_share_or_none(by_selection, label, False),
        )
        for dataset, label in zip(datasets, labels)
    )
    tables["datasets"] = pl.DataFrame(
        [
            {
                "dataset": f.label,
                "path": str(f.path),
                "source": f.source,
                "is_split": f.is_split,
                "parent": f.parent,
                "scenarios": f.scenarios,
                "agents": f.agents,
                "selected_agents": f.selected_agents,
            }
            for f in figures
        ],
        schema={
            "dataset": pl.String,
            "path": pl.String,
            "source": pl.String,
            "is_split": pl.Boolean,
            "parent": pl.String,
            "scenarios": pl.Int64,
            "agents": pl.Int64,
            "selected_agents": pl.Int64,
        },
    )
    graph_rows = []
    for dataset, label in zip(datasets, labels):
        graph = dataset_graph_figures(dataset)
        if graph is not None:
            graph_rows.append({"dataset": label, **{k: graph[k] for k in LANE_GRAPH_COLUMNS}})
    if graph_rows:
        tables["lane_graph"] = pl.DataFrame(graph_rows, schema={"dataset": pl.String, **LANE_GRAPH_COLUMNS})
    for name, frame in tables.items():
        _write_table(frame, tables_dir, name, written)

    # 4. Plots.
    plot_paths: dict[str, Path] = {}
    if config.plots and not plots.matplotlib_available():
        notes.append("plots skipped: matplotlib is not installed (pip install 'rmpdata[plot]')")
    elif config.plots:
        titles = {f.label: f"{f.label} ({f.source}{', split' if f.is_split else ''})" for f in figures}
        current_steps = {
            row["dataset"]: int(row["current_step"])
            for row in agents.group_by("dataset")
            .agg((pl.col("history_steps").max() - 1).alias("current_step"))
            .collect()
            .iter_rows(named=True)
            if row["current_step"] is not None
        }
        bar = _progress(3 + len(pairs), "plot", "plots", config.progress)
        plot_paths["observed_fraction"] = plots.plot_observed_fraction_by_selection(
            tables["observed_fraction_histogram"], labels, plots_dir / "observed_fraction.png", titles=titles
        )
        bar.update(1)
        plot_paths["gap_lengths"] = plots.plot_gap_lengths_by_selection(
            tables["gap_lengths"], labels, plots_dir / "gap_lengths.png", titles=titles
        )
        bar.update(1)
        plot_paths["first_observed_step"] = plots.plot_first_observed_by_selection(
            tables["first_observed_step"],
            labels,
            plots_dir / "first_observed_step.png",
            titles=titles,
            current_steps=current_steps,
        )
        bar.update(1)
        if pairs:
            histogram_all = _pooled(
                tables["observed_fraction_histogram"], ["bin", "bin_label"], "agents", "share"
            )
            gaps_all = _pooled(tables["gap_lengths"], ["gap_length"], "gaps", "gap_share")
            first_all = _pooled(tables["first_observed_step"], ["first_observed_step"], "agents", "share")
            for i, (parent, split) in enumerate(pairs):
                plot_paths[f"split_{i}"] = plots.plot_split_against_parent(
                    parent,
                    split,
                    histogram_all,
                    gaps_all,
                    first_all,
                    plots_dir / f"split_{i}.png",
                    current_step=max(current_steps.get(parent, 0), current_steps.get(split, 0)),
                )
                bar.update(1)
        bar.close()

    # 5. Report text.
    sections = report_sections(tables, scenario_frame, figures, pairs, plot_paths, root, notes, config)
    title = "Observation completeness: " + ", ".join(labels)
    (root / "report.md").write_text(render_markdown(title, sections), encoding="utf-8")
    (root / "report.html").write_text(render_html(title, sections, root), encoding="utf-8")
    marker = {
        "format": REPORT_FORMAT,
        "datasets": [
            {
                "label": f.label,
                "path": str(f.path),
                "source": f.source,
                "is_split": f.is_split,
                "parent": f.parent,
            }
            for f in figures
        ],
        "pairs": [list(p) for p in pairs],
        "tables": {k: str(v.relative_to(root)) for k, v in sorted(written.items())},
        "plots": {k: str(v.relative_to(root)) for k, v in sorted(plot_paths.items())},
        "notes": list(notes),
    }
    (root / REPORT_MARKER).write_text(json.dumps(marker, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return ReportSummary(
        out=root,
        report_md=root / "report.md",
        report_html=root / "report.html",
        tables=written,
        plots=plot_paths,
        datasets=figures,
        pairs=tuple(pairs),
        notes=tuple(notes),
    )
