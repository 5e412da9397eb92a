"""``run_robustness``: score models on every level of benchmark suites; write the table, curves and report.

Output directory layout::

    OUT/robustness.json                  what was run: suites, models, metric per suite, files, failures
    OUT/report.md, OUT/report.html       the report (HTML: one self-contained page, plots embedded)
    OUT/tables/robustness.parquet|csv    the tidy table (see rmpdata.robustness.table)
    OUT/tables/summary.parquet|csv       one row per (family, model, metric)
    OUT/tables/<family>_values|_degradation.parquet|csv   the per-family views shown in the report
    OUT/<family>/curves.png              one panel per headline metric, one line per model
    OUT/levels/<model>/<level>/          predictions.parquet (+ .json key) and scores.json of each job

Every file is written atomically; the job files make a re-run resume (see :mod:`rmpdata.robustness.jobs`),
and the table, plots and report are rebuilt from them (cheap), so they always match the scores.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl
from tqdm.auto import tqdm

from rmpdata.dataset import atomic_write_bytes, atomic_write_json, config_hash
from rmpdata.engine.choice import EngineLike
from rmpdata.engine.progress import show_progress
from rmpdata.errors import RmpdataError
from rmpdata.robustness.jobs import Job, JobResult, run_jobs
from rmpdata.robustness.levels import LEVEL_MEANING, Suite, load_suites
from rmpdata.robustness.table import (
    HEADLINE_METRICS,
    LOSS_THRESHOLD,
    summary_table,
    tidy_table,
    wide_view,
)
from rmpdata.stats.render import ImageBlock, Section, TableBlock, render_html, render_markdown

MARKER = "robustness.json"
FORMAT = "rmpdata-robustness"


@dataclass(frozen=True)
class RobustnessSummary:
    """What :func:`run_robustness` did and wrote."""

    out: Path
    table: pl.DataFrame
    summary: pl.DataFrame
    report_md: Path
    report_html: Path
    plots: dict[str, Path]
    jobs: int
    predicted: int  # jobs whose predictions were computed in this run
    scored: int  # jobs scored in this run (the others were already there)
    failures: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """True when no job failed."""
        return not self.failures

    def describe(self) -> str:
        """A few lines for a terminal: where the report and table are, what ran, what failed."""
        lines = [
            f"report: {self.report_html}",
            f"        {self.report_md}",
            f"table:  {self.out / 'tables' / 'robustness.parquet'} ({self.table.height} rows)",
            f"jobs: {self.jobs} (level x model); {self.scored} scored now, {self.jobs - self.scored - len(self.failures)} "
            f"kept from an earlier run, {len(self.failures)} failed; {self.seconds:.1f} s",
        ]
        for row in self.summary.iter_rows(named=True):
            if row["metric"] not in _HEADLINE:
                continue
            first = row["first_10pct_loss_level"]
            lines.append(
                f"  {row['family']} {row['model']} {row['metric']}: {_num(row['reference_value'])} -> "
                f"{_num(row['worst_level_value'])} (x{_num(row['worst_level_degradation'])}); "
                f"loses >10% first at {'never' if first is None else f'{first:g}'}"
            )
        for failure in self.failures[:10]:
            lines.append(f"FAILED {failure['model']} on {failure['level']}: {failure['message']}")
        return "\n".join(lines)


_HEADLINE = frozenset(m for metrics in HEADLINE_METRICS.values() for m in metrics)


def _num(value: float | None) -> str:
    return "–" if value is None else f"{value:.3f}"


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise RmpdataError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).is_file():
        raise RmpdataError(f"{out}: exists and is not an rmpdata robustness run; choose another -o")


def run_robustness(
    suites: Sequence[Path | str],
    out: Path | str,
    predictors: Sequence[Any],
    *,
    metric: str | None = None,
    workers: int = 1,
    engine: EngineLike = None,
    plots: bool = True,
    progress: bool | None = None,
    overwrite: bool = False,
) -> RobustnessSummary:
    """Score every predictor on every level of ``suites`` and write the table, curves and report.

    Args:
        suites: suite directories of ``rmpdata splits make`` (one per family).
        out: the output directory (resumed when it holds an earlier robustness run).
        predictors: from :func:`rmpdata.robustness.predictors.make_predictors`.
        metric: the official metric (default: the suites' source's, see :mod:`rmpdata.robustness.levels`).
        workers: processes running (level, model) jobs; the files do not depend on it.
        engine: ``local`` (default: ``workers`` processes here) or ``ray`` (jobs as Ray tasks on a cluster).
        plots: draw ``curves.png`` per family (needs matplotlib).
        progress: a progress bar over the jobs (``None``: only when stderr is a terminal).
        overwrite: delete an earlier robustness run in ``out`` first instead of resuming it.

    Returns:
        :class:`RobustnessSummary`; ``ok`` is false when some job failed (named in ``failures`` and in
        ``robustness.json``; nothing was written for it, and a re-run retries it).
    """
    started = time.perf_counter()
    out = Path(out)
    loaded = load_suites(list(suites), metric=metric)
    _check_out(out)
    level_names = [lv.name for s in loaded for lv in s.levels]
    predictors = [p.prepare(level_names) for p in predictors]  # bad input is refused before any work
    if overwrite and out.exists():
        shutil.rmtree(out)  # _check_out made sure it is a robustness run (or empty)
    models = [p.label for p in predictors]
    jobs = [
        Job(level, predictor, suite.metric, out / "levels" / predictor.label / level.name)
        for suite in loaded
        for level in suite.levels
        for predictor in predictors
    ]
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(jobs), unit="job", desc="robustness", disable=not show_progress(progress))
    with bar:
        results = run_jobs(jobs, workers=workers, engine=engine, on_done=lambda _: bar.update(1))
    scores = {(r.family, r.level_name, r.model): r.scores for r in results if r.scores is not None}
    failures = [r.failure for r in results if r.failure is not None]
    table = tidy_table(loaded, models, scores)
    summary = summary_table(table)
    written = _write_outputs(out, loaded, predictors, table, summary, results, failures, plots)
    return RobustnessSummary(
        out=out,
        table=table,
        summary=summary,
        report_md=out / "report.md",
        report_html=out / "report.html",
        plots=written["plots"],
        jobs=len(jobs),
        predicted=sum(r.predicted for r in results),
        scored=sum(r.scored for r in results),
        failures=failures,
        seconds=time.perf_counter() - started,
    )


def _write_table(frame: pl.DataFrame, out: Path, name: str) -> str:
    import io

    buffer = io.BytesIO()
    frame.write_parquet(buffer, compression="zstd", statistics=False)
    atomic_write_bytes(out / "tables" / f"{name}.parquet", buffer.getvalue())
    atomic_write_bytes(out / "tables" / f"{name}.csv", frame.write_csv().encode())
    return f"tables/{name}.parquet"


def _write_outputs(
    out: Path,
    suites: Sequence[Suite],
    predictors: Sequence[Any],
    table: pl.DataFrame,
    summary: pl.DataFrame,
    results: Sequence[JobResult],
    failures: list[dict[str, Any]],
    draw: bool,
) -> dict[str, Any]:
    from rmpdata.stats.plots import matplotlib_available

    models = [p.label for p in predictors]
    tables = {
        "robustness": _write_table(table, out, "robustness"),
        "summary": _write_table(summary, out, "summary"),
    }
    views: dict[str, tuple[pl.DataFrame, pl.DataFrame]] = {}
    for suite in suites:
        metrics = HEADLINE_METRICS[suite.metric]
        values = wide_view(table, suite.family, metrics, "value")
        degradation = wide_view(table, suite.family, metrics, "relative_degradation")
        views[suite.family] = (values, degradation)
        tables[f"{suite.family}_values"] = _write_table(values, out, f"{suite.family}_values")
        tables[f"{suite.family}_degradation"] = _write_table(degradation, out, f"{suite.family}_degradation")
    notes = []
    plot_paths: dict[str, Path] = {}
    plot_keys: dict[str, str] = {}
    if draw and not matplotlib_available():
        notes.append("curves skipped: matplotlib is not installed (pip install 'rmpdata[plot]')")
    elif draw:
        from rmpdata.robustness.plots import plot_family_curves

        drawn = _previous_marker(out).get("plot_keys", {})
        for suite in suites:
            path = out / suite.family / "curves.png"
            metrics = HEADLINE_METRICS[suite.metric]
            rows = table.filter(pl.col("family") == suite.family).select(
                "level", "level_order", "model", "metric", "value"
            )
            plot_keys[suite.family] = config_hash(
                {"rows": rows.write_csv(), "models": models, "metrics": list(metrics)}
            )
            if not (path.is_file() and drawn.get(suite.family) == plot_keys[suite.family]):  # drawing is slow
                tmp = path.with_name(".curves.png.tmp")
                plot_family_curves(table, suite.family, models, metrics, tmp)
                tmp.replace(path)
            plot_paths[suite.family] = path
    sections = _sections(out, suites, predictors, views, plot_paths, failures, notes)
    for block in (b for section in sections for b in section.blocks):
        if isinstance(block, TableBlock) and block.name not in tables:  # every table shown has its file
            tables[block.name] = _write_table(block.frame, out, block.name)
    title = "Robustness: " + ", ".join(models) + " on " + ", ".join(s.family for s in suites)
    atomic_write_bytes(out / "report.md", render_markdown(title, sections).encode())
    atomic_write_bytes(out / "report.html", render_html(title, sections, out).encode())
    marker = {
        "format": FORMAT,
        "suites": [
            {
                "path": str(s.path),
                "family": s.family,
                "metric": s.metric,
                "parent": s.parent,
                "reference_level": s.reference.name,
                "levels": [lv.name for lv in s.levels],
            }
            for s in suites
        ],
        "models": [{"label": p.label, "kind": p.kind, "description": p.describe()} for p in predictors],
        "tables": tables,
        "plots": {k: str(v.relative_to(out)) for k, v in plot_paths.items()},
        "plot_keys": plot_keys,
        "jobs": [
            {"family": r.family, "level": r.level_name, "model": r.model, "ok": r.failure is None}
            for r in results
        ],
        "failures": failures,
        "notes": notes,
    }
    atomic_write_json(out / MARKER, marker)
    return {"plots": plot_paths, "tables": tables}


def _sections(
    out: Path,
    suites: Sequence[Suite],
    predictors: Sequence[Any],
    views: dict[str, tuple[pl.DataFrame, pl.DataFrame]],
    plot_paths: dict[str, Path],
    failures: list[dict[str, Any]],
    notes: list[str],
) -> list[Section]:
    suites_frame = pl.DataFrame(
        [
            {
                "family": s.family,
                "metric": s.metric,
                "levels": ", ".join(f"{lv.level:g}" for lv in s.levels),
                "reference_level": s.reference.name,
                "parent": str(s.parent.get("path", "")),
                "suite": str(s.path),
            }
            for s in suites
        ]
    )
    models_frame = pl.DataFrame(
        [{"model": p.label, "kind": p.kind, "what": p.describe()} for p in predictors],
        schema={"model": pl.String, "kind": pl.String, "what": pl.String},
    )
    sections = [
        Section(
            "Suites and models",
            [
                "Every model predicts each level's split from its observed history only and is scored against the "
                "ground truth of that split with the source's official metrics. A level's relative degradation "
                "is its metric over the metric at the family's reference level (the least corrupted one); the "
                f"first loss level is the least corrupted level where a model loses more than {LOSS_THRESHOLD:.0%} "
                "(errors up by more than 10%, mAP down by more than 10%). The full tidy table, with every metric, "
                "is tables/robustness.parquet (and .csv).",
                *notes,
            ],
            [
                TableBlock("suites", "Suites", suites_frame),
                TableBlock("models", "Models", models_frame),
            ],
        )
    ]
    for suite in suites:
        values, degradation = views[suite.family]
        blocks: list[TableBlock | ImageBlock] = []
        if suite.family in plot_paths:
            blocks.append(
                ImageBlock(
                    f"curves-{suite.family}",
                    f"{suite.family}: headline metrics against {LEVEL_MEANING[suite.family]}",
                    plot_paths[suite.family].relative_to(out),
                )
            )
        blocks.append(TableBlock(f"{suite.family}_values", f"{suite.family}: metric per level", values))
        blocks.append(
            TableBlock(
                f"{suite.family}_degradation",
                f"{suite.family}: relative degradation (metric over the {suite.reference.name} value)",
                degradation,
            )
        )
        observed = ", ".join(
            f"{lv.name} {100 * lv.observed_fraction:.1f}%"
            for lv in suite.levels
            if lv.observed_fraction is not None
        )
        sections.append(
            Section(
                f"Family {suite.family}",
                [
                    f"Levels: {LEVEL_MEANING[suite.family]}; metric {suite.metric}; reference level "
                    f"{suite.reference.name}.",
                    *([f"Observed share of history per level: {observed}."] if observed else []),
                ],
                blocks,
            )
        )
    if failures:
        frame = pl.DataFrame(
            [{"model": f["model"], "level": f["level"], "reason": f["message"]} for f in failures],
            schema={"model": pl.String, "level": pl.String, "reason": pl.String},
        )
        sections.append(
            Section(
                "Failures",
                ["These jobs could not be scored; they have no rows in the table. A re-run retries them."],
                [TableBlock("failures", "Failed jobs", frame)],
            )
        )
    return sections


def _previous_marker(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / MARKER).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}


def read_marker(out: Path | str) -> dict[str, Any]:
    """The ``robustness.json`` of an earlier run."""
    return json.loads((Path(out) / MARKER).read_text(encoding="utf-8"))
