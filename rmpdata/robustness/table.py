"""The tidy robustness table and the figures a reader wants from a curve.

One row per (family, level, model, metric)::

    family, level, level_name, level_order, observed_fraction, model, metric, value, num_agents,
    higher_is_better, reference_level, reference_value, relative_degradation, relative_loss,
    first_10pct_loss_level

- ``relative_degradation`` = value / value at the family's reference level (its least corrupted one:
  ``random_steps-0``, ``truncate`` with the longest history), as the seed paper plots it;
- ``relative_loss`` = the share of performance lost: ``(value - ref) / ref`` for errors (lower is
  better), ``(ref - value) / ref`` for mAP and Soft mAP (higher is better);
- ``first_10pct_loss_level`` = the least corrupted level whose ``relative_loss`` exceeds 0.10, per
  (family, model, metric); null when the model never loses that much (or the reference value is 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import polars as pl

from rmpdata.robustness.levels import Suite

#: Metrics where a larger value is better (everything else is an error, a rate of misses or overlaps).
HIGHER_IS_BETTER = frozenset({"map", "soft_map"})
#: The metrics drawn and shown in the report per metric family (the table has every metric).
HEADLINE_METRICS: dict[str, tuple[str, ...]] = {
    "waymo": ("soft_map", "map", "min_ade", "min_fde", "miss_rate"),
    "waymo-interactive": ("soft_map", "map", "min_ade", "min_fde", "miss_rate"),
    "av1": ("brier-minFDE_6", "minADE_6", "minFDE_6", "MR_6"),
    "av2": ("brier-minFDE_6", "minADE_6", "minFDE_6", "MR_6"),
    "av2-multi": ("brier-minFDE_6", "minADE_6", "minFDE_6", "MR_6"),
}
LOSS_THRESHOLD = 0.10

TABLE_SCHEMA: dict[str, Any] = {
    "family": pl.String,
    "level": pl.Float64,
    "level_name": pl.String,
    "level_order": pl.Int32,
    "observed_fraction": pl.Float64,
    "model": pl.String,
    "metric": pl.String,
    "value": pl.Float64,
    "num_agents": pl.Int64,
    "higher_is_better": pl.Boolean,
    "reference_level": pl.Float64,
    "reference_value": pl.Float64,
    "relative_degradation": pl.Float64,
    "relative_loss": pl.Float64,
    "first_10pct_loss_level": pl.Float64,
}


def _finite(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def metric_values(result: dict[str, Any]) -> list[tuple[str, float | None, int]]:
    """``(metric, value, scored agents)`` of an :func:`rmpdata.metrics.evaluate` result.

    Waymo: the averages over the 9 breakdowns (scored agents: the tracks scored). Argoverse: every value,
    with its own count (a probability metric has no count when the predictions carry no probabilities).
    """
    if "averages" in result:
        tracks = int(result.get("num_tracks", 0))
        return [(name, _finite(value), tracks) for name, value in result["averages"].items()]
    counts = result.get("counts", {})
    return [(name, _finite(value), int(counts.get(name, 0))) for name, value in result["values"].items()]


def tidy_table(
    suites: Sequence[Suite], models: Sequence[str], scores: dict[tuple[str, str, str], dict[str, Any]]
) -> pl.DataFrame:
    """The table of every scored (family, level, model).

    Rows are in suite, level (least corrupted first), model and metric order; levels or models without
    scores (failed jobs) have no rows.
    """
    rows = []
    for suite in suites:
        for level in suite.levels:
            for model in models:
                result = scores.get((suite.family, level.name, model))
                if result is None:
                    continue
                for metric, value, count in metric_values(result):
                    rows.append(
                        {
                            "family": suite.family,
                            "level": level.level,
                            "level_name": level.name,
                            "level_order": level.order,
                            "observed_fraction": _finite(level.observed_fraction),
                            "model": model,
                            "metric": metric,
                            "value": value,
                            "num_agents": count,
                            "higher_is_better": metric in HIGHER_IS_BETTER,
                        }
                    )
    if not rows:
        return pl.DataFrame(schema=TABLE_SCHEMA)
    base = pl.DataFrame(rows, schema={k: TABLE_SCHEMA[k] for k in rows[0]})
    return with_degradation(base, suites)


def with_degradation(table: pl.DataFrame, suites: Sequence[Suite]) -> pl.DataFrame:
    """Add the reference, relative degradation, relative loss and first-10%-loss level columns."""
    reference = pl.DataFrame(
        {
            "family": [s.family for s in suites],
            "reference_level": [s.reference.level for s in suites],
            "reference_name": [s.reference.name for s in suites],
        },
        schema={"family": pl.String, "reference_level": pl.Float64, "reference_name": pl.String},
    )
    ref_values = table.join(
        reference, left_on=["family", "level_name"], right_on=["family", "reference_name"]
    ).select("family", "model", "metric", pl.col("value").alias("reference_value"))
    out = (
        table.join(reference.drop("reference_name"), on="family", how="left", maintain_order="left")
        .join(ref_values, on=["family", "model", "metric"], how="left", maintain_order="left")
        .with_columns(
            pl.when(pl.col("reference_value").is_not_null() & (pl.col("reference_value") != 0))
            .then(pl.col("value") / pl.col("reference_value"))
            .otherwise(None)
            .alias("relative_degradation")
        )
        .with_columns(
            pl.when(pl.col("higher_is_better"))
            .then(1.0 - pl.col("relative_degradation"))
            .otherwise(pl.col("relative_degradation") - 1.0)
            .alias("relative_loss")
        )
    )
    first = (
        out.filter(pl.col("relative_loss") > LOSS_THRESHOLD)
        .group_by("family", "model", "metric")
        .agg(pl.col("level").sort_by("level_order").first().alias("first_10pct_loss_level"))
    )
    out = out.join(first, on=["family", "model", "metric"], how="left", maintain_order="left")
    return out.select([pl.col(c).cast(t) for c, t in TABLE_SCHEMA.items()])


def summary_table(table: pl.DataFrame) -> pl.DataFrame:
    """One row per (family, model, metric): how much the metric degrades with corruption.

    The reference value, the value and degradation at the most corrupted level scored, the largest
    relative loss, and the first level that loses more than 10%.
    """
    if table.height == 0:
        return pl.DataFrame(
            schema={
                "family": pl.String,
                "model": pl.String,
                "metric": pl.String,
                "reference_level": pl.Float64,
                "reference_value": pl.Float64,
                "worst_level": pl.Float64,
                "worst_level_value": pl.Float64,
                "worst_level_degradation": pl.Float64,
                "max_relative_loss": pl.Float64,
                "first_10pct_loss_level": pl.Float64,
                "levels": pl.UInt32,
            }
        )
    return table.group_by("family", "model", "metric", maintain_order=True).agg(
        pl.col("reference_level").first(),
        pl.col("reference_value").first(),
        pl.col("level").sort_by("level_order").last().alias("worst_level"),
        pl.col("value").sort_by("level_order").last().alias("worst_level_value"),
        pl.col("relative_degradation").sort_by("level_order").last().alias("worst_level_degradation"),
        pl.col("relative_loss").max().alias("max_relative_loss"),
        pl.col("first_10pct_loss_level").first(),
        pl.len().alias("levels"),
    )


def wide_view(table: pl.DataFrame, family: str, metrics: Sequence[str], column: str) -> pl.DataFrame:
    """One row per (model, metric), one column per level (least corrupted first): ``column``'s values."""
    rows = table.filter((pl.col("family") == family) & pl.col("metric").is_in(list(metrics)))
    if rows.height == 0:
        return pl.DataFrame(schema={"model": pl.String, "metric": pl.String})
    names = rows.select("level_name", "level_order").unique().sort("level_order")["level_name"].to_list()
    order = {m: i for i, m in enumerate(metrics)}
    wide = rows.pivot(on="level_name", index=["model", "metric"], values=column, maintain_order=True)
    extra = rows.group_by("model", "metric", maintain_order=True).agg(
        pl.col("first_10pct_loss_level").first()
    )
    wide = wide.join(extra, on=["model", "metric"], how="left", maintain_order="left")
    wide = wide.with_columns(pl.col("metric").replace_strict(order, return_dtype=pl.Int32).alias("_o"))
    wide = wide.sort("_o", maintain_order=True).drop("_o")
    return wide.select("model", "metric", *names, "first_10pct_loss_level")
