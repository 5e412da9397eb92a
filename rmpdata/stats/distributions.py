"""Distributions of per-agent completeness, grouped by any of dataset, source, split, object type, group.

Every function takes the per-agent completeness table (:mod:`rmpdata.stats.completeness`) as a polars
LazyFrame or DataFrame, runs one streaming aggregation over it and returns a small DataFrame sorted by
its group keys (so the output is the same whatever the input order or thread count).

Quantiles are exact and interpolate linearly between order statistics (numpy's default method): the
observed fraction takes few distinct values (``k / history_steps``), so they are read off the value counts
rather than a sort of every agent, which keeps memory bounded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import polars as pl

from rmpdata.arrays import FloatArray, IntArray
from rmpdata.dataset.schema import AGENT_GROUPS

#: Columns the distributions may be grouped by.
GROUP_COLUMNS: tuple[str, ...] = (
    "dataset",
    "source",
    "split",
    "object_type",
    "agent_group",
    "is_selected",
)

#: Quantiles of the observed fraction reported by :func:`completeness_summary`.
DEFAULT_QUANTILES: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.95)


@dataclass(frozen=True)
class FractionBins:
    """Fixed histogram bins for a fraction in [0, 1].

    ``num_bins`` equal half-open bins ``[k/n, (k+1)/n)``; when ``separate_never``, a first bin holding exactly 0 (never observed), so that agents never seen are
    not mixed with barely seen ones; when ``separate_complete``, a last bin holding exactly 1.0 (complete),
    so that "complete" is never mixed with "almost complete".
    """

    num_bins: int = 10
    separate_complete: bool = True
    separate_never: bool = True

    @property
    def size(self) -> int:
        """Bins in all (the equal bins plus the separate ``never`` and ``complete`` bins)."""
        return self.num_bins + int(self.separate_complete) + int(self.separate_never)

    def labels(self) -> list[str]:
        """Bin labels: ``never``, ``0-10%`` (above 0 with ``never`` apart) ... ``90-100%``, ``100%``."""
        width = 100 / self.num_bins
        labels = [f"{k * width:g}-{(k + 1) * width:g}%" for k in range(self.num_bins)]
        if self.separate_never:
            labels[0] = f">0-{width:g}%"
            labels.insert(0, "never")
        if self.separate_complete:
            labels.append("100%")
        return labels

    def edges(self) -> tuple[list[float], list[float]]:
        """Lower and upper edge of every bin (the never bin is [0, 0], the complete bin [1, 1])."""
        lower = [k / self.num_bins for k in range(self.num_bins)]
        upper = [(k + 1) / self.num_bins for k in range(self.num_bins)]
        if self.separate_never:
            lower.insert(0, 0.0)
            upper.insert(0, 0.0)
        if self.separate_complete:
            lower.append(1.0)
            upper.append(1.0)
        return lower, upper


OBSERVED_FRACTION_BINS = FractionBins()


def _check_by(by: Sequence[str]) -> list[str]:
    by = list(by)
    unknown = [c for c in by if c not in GROUP_COLUMNS]
    if unknown:
        raise ValueError(f"cannot group by {', '.join(unknown)}; choose from {', '.join(GROUP_COLUMNS)}")
    if len(set(by)) != len(by):
        raise ValueError(f"group keys repeat: {by}")
    return by


def _sort_keys(frame: pl.DataFrame, by: Sequence[str], *extra: str) -> pl.DataFrame:
    """Sort by the group keys (agent groups in precedence order, not alphabetically), then ``extra``."""
    if frame.height == 0:
        return frame
    keys: list[pl.Expr] = []
    for column in by:
        if column == "agent_group":
            rank = {g: i for i, g in enumerate(AGENT_GROUPS)}
            keys.append(pl.col(column).replace_strict(rank, default=len(rank), return_dtype=pl.Int32))
        else:
            keys.append(pl.col(column))
    keys.extend(pl.col(c) for c in extra)
    return frame.sort(keys, nulls_last=True, maintain_order=True)


def _collect(frame: pl.LazyFrame) -> pl.DataFrame:
    return frame.collect(engine="streaming")


def _interpolated_quantiles(values: FloatArray, counts: IntArray, quantiles: Sequence[float]) -> list[float]:
    """Quantiles of a sample given as sorted distinct ``values`` with their ``counts`` (linear method).

    ``values``: (n,) float64 sorted distinct values (observed fractions, no unit); ``counts``: (n,) int64.
    """
    total = int(counts.sum())
    if total == 0:
        return [float("nan")] * len(quantiles)
    # The sample sorted is values repeated counts times; order statistic r (0-based) is the value whose
    # cumulative count first exceeds r.
    cumulative = np.cumsum(counts)
    result = []
    for q in quantiles:
        position = q * (total - 1)
        below, above = int(np.floor(position)), int(np.ceil(position))
        low = values[np.searchsorted(cumulative, below, side="right")]
        high = values[np.searchsorted(cumulative, above, side="right")]
        result.append(float(low + (high - low) * (position - below)))
    return result


def completeness_summary(
    agents: pl.LazyFrame | pl.DataFrame,
    by: Sequence[str] = ("dataset",),
    *,
    quantiles: Sequence[float] = DEFAULT_QUANTILES,
) -> pl.DataFrame:
    """Headline completeness figures per group.

    Every figure is computed from integer sums (exact, so the same whatever the row order or thread
    count); the means of fractions add their per-denominator terms with ``math.fsum``.

    Returns:
        One row per group: the keys, ``agents``, ``complete_share`` (share with a complete history),
        ``observed_at_current_share``, ``never_observed_share`` (no observed history step),
        ``observed_fraction_mean`` and ``observed_fraction_q<NN>`` for each quantile, ``with_gap_share``,
        ``num_gaps_mean``, ``gap_steps_mean``, ``longest_gap_max``, ``first_observed_step_mean`` (over agents
        observed at all) and ``future_observed_fraction_mean`` (over agents with a future). Shares are
        fractions in [0, 1].
    """
    by = _check_by(by)
    partial, value_counts = _summary_partials(agents.lazy(), by)
    return _summary_from_partials(partial, value_counts, by, quantiles)


def completeness_summaries(
    agents: pl.LazyFrame | pl.DataFrame,
    groupings: Sequence[Sequence[str]],
    *,
    quantiles: Sequence[float] = DEFAULT_QUANTILES,
) -> list[pl.DataFrame]:
    """:func:`completeness_summary` for several groupings from one pass over ``agents``.

    The integer partial sums are taken once at the union of all keys and re-added per grouping, so the
    figures equal those of separate calls exactly.
    """
    checked = [_check_by(by) for by in groupings]
    keys = [c for c in GROUP_COLUMNS if any(c in by for by in checked)]
    partial, value_counts = _summary_partials(agents.lazy(), keys)
    return [_summary_from_partials(partial, value_counts, by, quantiles) for by in checked]


_PARTIAL_SUMS = (
    "agents",
    "complete",
    "at_current",
    "never",
    "observed_sum",
    "with_gap",
    "gaps_sum",
    "gap_steps_sum",
    "first_sum",
    "first_count",
    "future_sum",
)


def _summary_partials(frame: pl.LazyFrame, keys: Sequence[str]) -> tuple[pl.DataFrame, pl.DataFrame]:
    """Integer sums per ``keys`` x history length x future length, and counts per observed fraction."""
    has_future = pl.col("future_steps") > 0
    partial = _collect(
        frame.group_by([*keys, "history_steps", "future_steps"]).agg(
            agents=pl.len().cast(pl.Int64),
            complete=pl.col("complete_history").sum().cast(pl.Int64),
            at_current=pl.col("observed_at_current").sum().cast(pl.Int64),
            never=(pl.col("history_observed") == 0).sum().cast(pl.Int64),
            observed_sum=pl.col("history_observed").cast(pl.Int64).sum(),
            with_gap=(pl.col("num_gaps") > 0).sum().cast(pl.Int64),
            gaps_sum=pl.col("num_gaps").cast(pl.Int64).sum(),
            gap_steps_sum=pl.col("gap_steps").cast(pl.Int64).sum(),
            longest_gap_max=pl.col("longest_gap").max(),
            first_sum=pl.col("first_observed_step").cast(pl.Int64).sum(),
            first_count=pl.col("first_observed_step").count().cast(pl.Int64),
            future_sum=pl.col("future_observed").cast(pl.Int64).filter(has_future).sum(),
        )
    )
    value_counts = _collect(frame.group_by([*keys, "observed_fraction"]).agg(count=pl.len().cast(pl.Int64)))
    return partial, value_counts


def _summary_from_partials(
    partial: pl.DataFrame, value_counts: pl.DataFrame, by: Sequence[str], quantiles: Sequence[float]
) -> pl.DataFrame:
    # Integer re-aggregation to the requested keys: exact, so any key set gives the same figures.
    partial = (
        partial.group_by([*by, "history_steps", "future_steps"])
        .agg([pl.col(c).sum() for c in _PARTIAL_SUMS] + [pl.col("longest_gap_max").max()])
        .sort([*by, "history_steps", "future_steps"], nulls_last=True)
    )
    value_counts = value_counts.group_by([*by, "observed_fraction"]).agg(pl.col("count").sum())
    quantile_names = [f"observed_fraction_q{round(q * 100):02d}" for q in quantiles]
    counts_by_key: dict[tuple, pl.DataFrame] = {}
    value_counts = value_counts.sort([*by, "observed_fraction"], nulls_last=True)
    if by:
        for key, group in value_counts.group_by(by, maintain_order=True):
            counts_by_key[tuple(key)] = group
    else:
        counts_by_key[()] = value_counts

    rows = []
    groups = partial.group_by(by, maintain_order=True) if by else [((), partial)]
    for key, group in groups:
        key = tuple(key)
        g = group.to_dict(as_series=False)
        n = sum(g["agents"])
        with_future = [a for a, f in zip(g["agents"], g["future_steps"]) if f > 0]
        future_terms = [s / f for s, f in zip(g["future_sum"], g["future_steps"]) if f > 0]
        first_count = sum(g["first_count"])
        fraction_counts = counts_by_key[key]
        row = {
            **dict(zip(by, key)),
            "agents": n,
            "complete_share": sum(g["complete"]) / n,
            "observed_at_current_share": sum(g["at_current"]) / n,
            "never_observed_share": sum(g["never"]) / n,
            "observed_fraction_mean": math.fsum(s / h for s, h in zip(g["observed_sum"], g["history_steps"]))
            / n,
            **dict(
                zip(
                    quantile_names,
                    _interpolated_quantiles(
                        fraction_counts["observed_fraction"].to_numpy(),
                        fraction_counts["count"].to_numpy(),
                        quantiles,
                    ),
                )
            ),
            "with_gap_share": sum(g["with_gap"]) / n,
            "num_gaps_mean": sum(g["gaps_sum"]) / n,
            "gap_steps_mean": sum(g["gap_steps_sum"]) / n,
            "longest_gap_max": max(g["longest_gap_max"]),
            "first_observed_step_mean": sum(g["first_sum"]) / first_count if first_count else None,
            "future_observed_fraction_mean": math.fsum(future_terms) / sum(with_future)
            if with_future
            else None,
        }
        rows.append(row)
    schema: dict[str, pl.DataType] = {c: partial.schema[c] for c in by}
    schema |= {"agents": pl.UInt64()}
    for name in (
        "complete_share",
        "observed_at_current_share",
        "never_observed_share",
        "observed_fraction_mean",
    ):
        schema[name] = pl.Float64()
    schema |= {name: pl.Float64() for name in quantile_names}
    schema |= {"with_gap_share": pl.Float64(), "num_gaps_mean": pl.Float64(), "gap_steps_mean": pl.Float64()}
    schema |= {"longest_gap_max": pl.Int32(), "first_observed_step_mean": pl.Float64()}
    schema |= {"future_observed_fraction_mean": pl.Float64()}
    return _sort_keys(pl.DataFrame(rows, schema=schema, orient="row"), by)


def _with_shares(counts: pl.DataFrame, by: Sequence[str], count: str, share: str) -> pl.DataFrame:
    total = pl.col(count).sum().over(by) if by else pl.col(count).sum()
    return counts.with_columns((pl.col(count) / total).fill_nan(None).alias(share))


def observed_fraction_histogram(
    agents: pl.LazyFrame | pl.DataFrame,
    by: Sequence[str] = ("dataset",),
    *,
    bins: FractionBins = OBSERVED_FRACTION_BINS,
    column: str = "observed_fraction",
) -> pl.DataFrame:
    """Histogram of a fraction column (default the observed fraction of history) with fixed bins.

    Bin membership is computed from the integer counts behind the fraction where possible
    (``history_observed * n // history_steps``), so 0.3 = 3/10 lands in the 30-40% bin exactly.

    Returns:
        Every group x every bin (zeros included): the keys, ``bin`` (0-based), ``bin_label``,
        ``bin_lower``, ``bin_upper``, ``agents`` (count) and ``share`` (of the group's agents).
    """
    by = _check_by(by)
    frame = agents.lazy()
    n = bins.num_bins
    if column == "observed_fraction":
        raw_bin = (pl.col("history_observed") * n) // pl.col("history_steps")
        complete = pl.col("history_observed") == pl.col("history_steps")
        never = pl.col("history_observed") == 0
    elif column == "future_observed_fraction":
        raw_bin = (pl.col("future_observed") * n) // pl.col("future_steps")
        complete = pl.col("future_observed") == pl.col("future_steps")
        never = pl.col("future_observed") == 0
    else:
        raw_bin = (pl.col(column) * n).floor()
        complete = pl.col(column) >= 1.0
        never = pl.col(column) <= 0.0
    first = int(bins.separate_never)
    last = first + (n if bins.separate_complete else n - 1)
    fraction_bin = raw_bin.clip(0, n - 1) + first
    if bins.separate_never:
        fraction_bin = pl.when(never).then(pl.lit(0)).otherwise(fraction_bin)
    bin_index = pl.when(complete).then(pl.lit(last)).otherwise(fraction_bin).cast(pl.Int32).alias("bin")
    rows = frame.filter(pl.col(column).is_not_null())
    counts = _collect(rows.group_by([*by, bin_index]).agg(agents=pl.len()))
    lower, upper = bins.edges()
    bin_table = pl.DataFrame(
        {
            "bin": pl.Series(range(bins.size), dtype=pl.Int32),
            "bin_label": bins.labels(),
            "bin_lower": lower,
            "bin_upper": upper,
        }
    )
    if by:
        groups = _collect(frame.select(by).unique())
        grid = groups.join(bin_table, how="cross")
        table = grid.join(counts, on=[*by, "bin"], how="left", nulls_equal=True)
    else:
        table = bin_table.join(counts, on="bin", how="left")
    table = table.with_columns(pl.col("agents").fill_null(0).cast(pl.UInt64))
    table = _with_shares(table, by, "agents", "share")
    return _sort_keys(table, by, "bin")


def first_observed_step_distribution(
    agents: pl.LazyFrame | pl.DataFrame, by: Sequence[str] = ("dataset",)
) -> pl.DataFrame:
    """How many agents are first observed at each history step (null: never observed in the history).

    Returns:
        The keys, ``first_observed_step``, ``agents`` and ``share`` (of the group's agents); steps with no
        agent are absent.
    """
    by = _check_by(by)
    counts = _collect(agents.lazy().group_by([*by, "first_observed_step"]).agg(agents=pl.len()))
    counts = counts.with_columns(pl.col("agents").cast(pl.UInt64))
    return _sort_keys(_with_shares(counts, by, "agents", "share"), by, "first_observed_step")


def gap_length_distribution(
    agents: pl.LazyFrame | pl.DataFrame, by: Sequence[str] = ("dataset",)
) -> pl.DataFrame:
    """How many gaps (interior unobserved runs) have each length, in steps.

    Returns:
        The keys, ``gap_length`` (steps), ``gaps`` (count), ``gap_share`` (of the group's gaps) and
        ``agents_with_gap_of_length`` (agents having at least one gap of that length).
    """
    by = _check_by(by)
    frame = agents.lazy().select([*by, "gap_lengths"])
    gap_length = pl.col("gap_lengths").alias("gap_length")
    gaps = _collect(
        frame.explode("gap_lengths")
        .filter(pl.col("gap_lengths").is_not_null())
        .group_by([*by, gap_length])
        .agg(gaps=pl.len())
    )
    # Each agent once per distinct length it has: counting those rows counts agents, in bounded memory.
    agents_with = _collect(
        frame.with_columns(pl.col("gap_lengths").list.unique())
        .explode("gap_lengths")
        .filter(pl.col("gap_lengths").is_not_null())
        .group_by([*by, gap_length])
        .agg(agents_with_gap_of_length=pl.len())
    )
    counts = gaps.join(agents_with, on=[*by, "gap_length"], how="left", nulls_equal=True)
    counts = counts.with_columns(
        pl.col("gap_length").cast(pl.Int32),
        pl.col("gaps").cast(pl.UInt64),
        pl.col("agents_with_gap_of_length").cast(pl.UInt64),
    )
    counts = _with_shares(counts, by, "gaps", "gap_share")
    return _sort_keys(
        counts.select([*by, "gap_length", "gaps", "gap_share", "agents_with_gap_of_length"]), by, "gap_length"
    )
