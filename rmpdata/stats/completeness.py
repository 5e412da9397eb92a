"""Per-agent observation completeness: how much of each agent's history (and future) was observed.

One row per agent (a ``(scenario_id, track_index)`` track of the ``agents`` table) with:

- ``history_steps``: ``current_step + 1`` (steps ``0..current_step`` are the history);
- ``history_observed``: valid steps in the history; ``observed_fraction`` = ``history_observed / history_steps``;
  ``complete_history``: every history step valid;
- ``observed_at_current``: valid at ``current_step``;
- ``first_observed_step`` / ``last_observed_step``: first and last valid history step (null: never observed
  in the history);
- gaps: a *gap* is a maximal run of unobserved history steps strictly between two observed history steps
  (an occlusion). Steps before the first observation (late detection) and after the last one (a track lost
  before the current step) are not gaps; they show in ``first_observed_step`` and ``last_observed_step``.
  ``num_gaps``, ``gap_steps`` (their total length), ``longest_gap`` and ``gap_lengths`` (every gap's length,
  ascending);
- future: ``future_steps`` = ``num_steps - history_steps``, ``future_observed`` valid future steps,
  ``future_observed_fraction`` (null without a future);
- the agent group: ``target`` > ``scored`` > ``sdc`` > ``other`` (the first that applies, in that precedence,
  so a WOMD SDC that is also a track to predict counts as a target) and ``is_selected`` = ``is_target`` or
  ``is_scored`` (the agents a benchmark selects for prediction).

A split (masking output) has the same ``agents`` columns plus ``gt_*``; the statistics read ``valid``, i.e.
what was observed after corruption, so the same code measures a raw dataset and a split.

How it is computed: each track's validity is folded into a 64-bit mask (bit ``s`` = valid at step ``s``)
plus its count of valid steps, by reshaping a part's rows to the dense ``(tracks, num_steps)`` grid of the
row-order contract (or, for arbitrary rows, by a polars group-by); everything else is bit arithmetic on
that one integer per track, in polars (the mask primitives of ``rmpdata.dataset.grid``: popcount, trailing/leading zeros; gap runs of length >= L are counted by
eroding the mask of interior unobserved steps L - 1 times). No per-agent Python, one pass over the rows.
Histories up to 64 steps are supported (WOMD 11, Argoverse 1 20, Argoverse 2 50).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator

import numpy as np
import polars as pl

from rmpdata.dataset import Dataset, read_frame
from rmpdata.dataset.grid import (
    MASK_STEPS,
    broken_tracks,
    mask_interior_gaps,
    mask_observed_span,
    pack_step_masks,
    step_bit,
)
from rmpdata.dataset.grid import low_bits as _low_bits
from rmpdata.dataset.grid import run_starts as _run_starts
from rmpdata.dataset.schema import AGENT_KEY_COLUMNS, AGENT_TRACK_COLUMNS, AgentGroup
from rmpdata.engine.choice import EngineLike, executor_for_engine
from rmpdata.errors import InputError
from rmpdata.storage import AnyPath, polars_source

#: Longest history (``current_step + 1``) the 64-bit step masks hold.
MAX_HISTORY_STEPS = MASK_STEPS

#: Columns the statistics read from the ``agents`` table.
AGENT_INPUT_COLUMNS: tuple[str, ...] = (*AGENT_KEY_COLUMNS, "valid", *AGENT_TRACK_COLUMNS)

#: Columns the statistics read from the ``scenarios`` table.
SCENARIO_INPUT_COLUMNS: tuple[str, ...] = ("scenario_id", "source", "split", "num_steps", "current_step")

#: The per-agent completeness table: column -> dtype, in order.
AGENT_COMPLETENESS_SCHEMA: dict[str, pl.DataType] = {
    "dataset": pl.String(),
    "scenario_id": pl.String(),
    "track_id": pl.String(),
    "track_index": pl.Int32(),
    "source": pl.String(),
    "split": pl.String(),
    "object_type": pl.String(),
    "agent_group": pl.String(),
    "is_selected": pl.Boolean(),
    "is_target": pl.Boolean(),
    "is_scored": pl.Boolean(),
    "is_sdc": pl.Boolean(),
    "num_steps": pl.Int32(),
    "current_step": pl.Int32(),
    "history_steps": pl.Int32(),
    "history_observed": pl.Int32(),
    "observed_fraction": pl.Float64(),
    "complete_history": pl.Boolean(),
    "observed_at_current": pl.Boolean(),
    "first_observed_step": pl.Int32(),
    "last_observed_step": pl.Int32(),
    "num_gaps": pl.Int32(),
    "gap_steps": pl.Int32(),
    "longest_gap": pl.Int32(),
    "gap_lengths": pl.List(pl.Int32()),
    "future_steps": pl.Int32(),
    "future_observed": pl.Int32(),
    "future_observed_fraction": pl.Float64(),
}

#: The per-scenario completeness table: column -> dtype, in order.
SCENARIO_COMPLETENESS_SCHEMA: dict[str, pl.DataType] = {
    "dataset": pl.String(),
    "scenario_id": pl.String(),
    "source": pl.String(),
    "split": pl.String(),
    "current_step": pl.Int32(),
    "agents": pl.UInt32(),
    "targets": pl.UInt32(),
    "selected": pl.UInt32(),
    "complete_agents": pl.UInt32(),
    "complete_share": pl.Float64(),
    "selected_complete_share": pl.Float64(),
    "observed_fraction_mean": pl.Float64(),
}

_U64 = pl.UInt64()


_TRACK_ATTRIBUTES = (
    "scenario_id",
    "track_index",
    "track_id",
    "object_type",
    "is_sdc",
    "is_target",
    "is_scored",
)


def _fold_blocks(rows: pl.DataFrame, num_steps: int) -> pl.DataFrame:
    """One row per track of agents rows in contract order where every track has ``num_steps`` rows.

    Tracks are then consecutive blocks of ``num_steps`` rows, so the columns reshape to
    ``(tracks, num_steps)`` grids (numpy views, no copy, no hashing, no sort): the validity of the
    first 64 steps packs into each track's 64-bit mask, and the track's attributes are its step-0 row.
    Every block is checked to hold steps ``0..num_steps-1`` in order and one ``track_index``.

    Args:
        rows: (T * num_steps) rows with at least :data:`AGENT_INPUT_COLUMNS`.
        num_steps: steps of every scenario of the part (rows per track).

    Returns:
        (T,) rows: the track attributes, ``step_mask`` (UInt64), ``valid_steps``, ``_rows``, ``_consistent``.
    """
    n = num_steps
    tracks = rows.height // n
    valid = rows["valid"].to_numpy().reshape(tracks, n)
    mask = pack_step_masks(valid)
    consistent = ~broken_tracks(rows["step"].to_numpy(), n, track_index=rows["track_index"].to_numpy())
    return rows.select(_TRACK_ATTRIBUTES)[np.arange(0, tracks * n, n)].with_columns(
        step_mask=pl.Series(mask, dtype=_U64),
        valid_steps=pl.Series(np.count_nonzero(valid, axis=1).astype(np.int32)),
        _rows=pl.lit(n, pl.UInt32),
        _consistent=pl.Series(consistent),
    )


def _fold_rows(agents: pl.LazyFrame, *, ordered: bool) -> pl.LazyFrame:
    """One row per track by grouping rows: by position when ``ordered`` (contract order), else by key."""
    rows = agents.with_columns(_bit=step_bit())
    if ordered:
        # Every track is a contiguous run starting at step 0, so a running count of step-0 rows numbers
        # the tracks; grouping by a sorted integer key takes a slice per group.
        rows = rows.with_columns(_track=(pl.col("step") == 0).cum_sum().set_sorted())
        return rows.group_by("_track", maintain_order=True).agg(
            scenario_id=pl.col("scenario_id").first(),
            track_index=pl.col("track_index").first(),
            track_id=pl.col("track_id").first(),
            object_type=pl.col("object_type").first(),
            is_sdc=pl.col("is_sdc").first(),
            is_target=pl.col("is_target").first(),
            is_scored=pl.col("is_scored").first(),
            # OR, not sum: a duplicated row can then never carry into a neighbouring step's bit.
            step_mask=pl.col("_bit").bitwise_or(),
            valid_steps=pl.col("valid").sum().cast(pl.Int32),
            _rows=pl.len(),
            _consistent=(pl.col("track_index").first() == pl.col("track_index").last())
            & (pl.col("scenario_id").first() == pl.col("scenario_id").last()),
        )
    return rows.group_by("scenario_id", "track_index").agg(
        track_id=pl.col("track_id").first(),
        object_type=pl.col("object_type").first(),
        is_sdc=pl.col("is_sdc").any(),
        is_target=pl.col("is_target").any(),
        is_scored=pl.col("is_scored").any(),
        step_mask=pl.col("_bit").bitwise_or(),
        valid_steps=pl.col("valid").sum().cast(pl.Int32),
        _rows=pl.len(),
        _consistent=pl.lit(True),
    )


def agent_completeness(
    agents: pl.LazyFrame,
    scenarios: pl.LazyFrame,
    *,
    dataset: str = "",
    max_history_steps: int = MAX_HISTORY_STEPS,
    ordered: bool = False,
) -> pl.LazyFrame:
    """Per-agent completeness of the agents rows in ``agents`` (a lazy query; nothing is read yet).

    Args:
        agents: rows of the ``agents`` table (raw dataset or split; at least :data:`AGENT_INPUT_COLUMNS`).
        scenarios: rows of the ``scenarios`` table covering those agents (:data:`SCENARIO_INPUT_COLUMNS`).
        dataset: label put in the ``dataset`` column (which dataset of a comparison a row comes from).
        max_history_steps: the longest ``current_step + 1`` among these scenarios (<= 64); it bounds the
            gap-length columns, so a smaller value is faster. Histories longer than it give wrong gap
            figures: callers pass the true maximum (:func:`max_history_steps` computes it).
        ordered: the rows follow the row-order contract (each track's ``num_steps`` rows contiguous, from
            step 0, as in one part file); folds tracks by position, which is several times faster, and
            keeps the rows' order. Without it any row order works (a hash group-by; output unordered).

    Returns:
        LazyFrame with the columns of :data:`AGENT_COMPLETENESS_SCHEMA`, one row per track (in row order
        when ``ordered``, else in no particular order).
    """
    return _agent_completeness(
        agents, scenarios, dataset=dataset, max_history_steps=max_history_steps, ordered=ordered
    )


def _agent_completeness(
    agents: pl.LazyFrame,
    scenarios: pl.LazyFrame,
    *,
    dataset: str,
    max_history_steps: int,
    ordered: bool,
    tracks: pl.LazyFrame | None = None,
    with_checks: bool = False,
) -> pl.LazyFrame:
    """:func:`agent_completeness`, with two options for the callers that fold the tracks themselves.

    ``tracks``: the tracks already folded (then ``agents`` is not read). ``with_checks`` adds ``_rows``
    (rows per track) and ``_consistent`` (the track's rows are one track, steps in order) for the caller
    to verify the grid.
    """
    if not 1 <= max_history_steps <= MAX_HISTORY_STEPS:
        raise ValueError(f"max_history_steps must be in 1..{MAX_HISTORY_STEPS}, got {max_history_steps}")
    if tracks is None:
        tracks = _fold_rows(agents, ordered=ordered)
    scene_info = scenarios.select(
        pl.col("scenario_id"),
        pl.col("source").cast(pl.String),
        pl.col("split").cast(pl.String),
        pl.col("num_steps").cast(pl.Int32),
        pl.col("current_step").cast(pl.Int32),
    )
    # Left join: a track whose scenario is missing keeps null scenario figures, which callers report.
    frame = tracks.join(scene_info, on="scenario_id", how="left", maintain_order="left")

    history_steps = (pl.col("current_step") + 1).cast(pl.Int32)
    frame = frame.with_columns(history_steps=history_steps).with_columns(
        history_mask=pl.col("step_mask") & _low_bits(pl.col("history_steps"))
    )
    first_step, last_step = mask_observed_span(pl.col("history_mask"))
    frame = frame.with_columns(
        history_observed=pl.col("history_mask").bitwise_count_ones().cast(pl.Int32),
        first_observed_step=first_step,
        last_observed_step=last_step,
    )
    frame = frame.with_columns(
        gap_mask=mask_interior_gaps(
            pl.col("history_mask"), pl.col("first_observed_step"), pl.col("last_observed_step")
        )
    )

    # Runs of length >= L in gap_mask are the runs of the mask eroded L - 1 times (bit s survives when
    # bits s..s+L-1 are all set); counting run starts of each erosion gives the gap-length histogram.
    longest_possible = max(max_history_steps - 2, 0)
    at_least = []
    eroded = "gap_mask"
    for length in range(1, longest_possible + 1):
        if length > 1:
            previous = eroded
            eroded = f"_eroded_{length}"
            frame = frame.with_columns(
                (pl.col(previous) & (pl.col(previous) // pl.lit(2, _U64))).alias(eroded)
            )
        frame = frame.with_columns(_run_starts(pl.col(eroded)).alias(f"_gaps_ge_{length}"))
        at_least.append(f"_gaps_ge_{length}")
    if at_least:
        exactly = [
            pl.col(at_least[i]) - (pl.col(at_least[i + 1]) if i + 1 < len(at_least) else 0)
            for i in range(len(at_least))
        ]
        gap_lengths = pl.concat_list(
            [pl.lit(i + 1, pl.Int32).repeat_by(count) for i, count in enumerate(exactly)]
        ).cast(pl.List(pl.Int32))
        num_gaps = pl.col(at_least[0])
        longest_gap = pl.sum_horizontal([(pl.col(c) > 0).cast(pl.Int32) for c in at_least]).cast(pl.Int32)
    else:
        gap_lengths = pl.lit([], dtype=pl.List(pl.Int32))
        num_gaps = pl.lit(0, pl.Int32)
        longest_gap = pl.lit(0, pl.Int32)

    agent_group = (
        pl.when(pl.col("is_target"))
        .then(pl.lit(AgentGroup.TARGET.value))
        .when(pl.col("is_scored"))
        .then(pl.lit(AgentGroup.SCORED.value))
        .when(pl.col("is_sdc"))
        .then(pl.lit(AgentGroup.SDC.value))
        .otherwise(pl.lit(AgentGroup.OTHER.value))
    )
    future_steps = (pl.col("num_steps") - pl.col("history_steps")).cast(pl.Int32)
    future_observed = (pl.col("valid_steps") - pl.col("history_observed")).cast(pl.Int32)
    checks = [pl.col("_rows"), pl.col("_consistent")] if with_checks else []
    return frame.select(
        pl.lit(dataset, pl.String).alias("dataset"),
        pl.col("scenario_id"),
        pl.col("track_id"),
        pl.col("track_index").cast(pl.Int32),
        pl.col("source"),
        pl.col("split"),
        pl.col("object_type"),
        agent_group.alias("agent_group"),
        (pl.col("is_target") | pl.col("is_scored")).alias("is_selected"),
        pl.col("is_target"),
        pl.col("is_scored"),
        pl.col("is_sdc"),
        pl.col("num_steps"),
        pl.col("current_step"),
        pl.col("history_steps"),
        pl.col("history_observed"),
        (pl.col("history_observed") / pl.col("history_steps")).alias("observed_fraction"),
        (pl.col("history_observed") == pl.col("history_steps")).alias("complete_history"),
        (pl.col("last_observed_step") == pl.col("current_step"))
        .fill_null(False)
        .alias("observed_at_current"),
        pl.col("first_observed_step"),
        pl.col("last_observed_step"),
        num_gaps.cast(pl.Int32).alias("num_gaps"),
        pl.col("gap_mask").bitwise_count_ones().cast(pl.Int32).alias("gap_steps"),
        longest_gap.alias("longest_gap"),
        gap_lengths.alias("gap_lengths"),
        future_steps.alias("future_steps"),
        future_observed.alias("future_observed"),
        pl.when(future_steps > 0)
        .then(future_observed / future_steps)
        .cast(pl.Float64)
        .alias("future_observed_fraction"),
        *checks,
    )


def scenario_completeness(
    agent_table: pl.LazyFrame | pl.DataFrame,
    scenarios: pl.LazyFrame | pl.DataFrame | None = None,
    *,
    dataset: str | None = None,
) -> pl.LazyFrame:
    """Per-scenario figures from a per-agent completeness table (:func:`agent_completeness` rows).

    Args:
        agent_table: per-agent completeness rows.
        scenarios: the ``scenarios`` rows they come from; when given, every one of them gets a row (a
            scenario without agents shows 0 agents) in this table's order, and ``dataset`` labels them.
            Without it, scenarios come in the order they first appear in ``agent_table``.
        dataset: the ``dataset`` label of the rows (with ``scenarios``; default: the agent rows' label).

    Returns:
        LazyFrame with :data:`SCENARIO_COMPLETENESS_SCHEMA`: agents, targets, selected agents, agents with a
        complete history, their share, the share among selected agents (null without any) and the mean
        observed fraction; one row per ``(dataset, scenario_id)``.
    """
    # Integer sums, then one division: exact, whatever the row order.
    figures = (
        agent_table.lazy()
        .group_by("dataset", "scenario_id", maintain_order=True)
        .agg(
            source=pl.col("source").first(),
            split=pl.col("split").first(),
            current_step=pl.col("current_step").first(),
            history_steps=pl.col("history_steps").first(),
            agents=pl.len(),
            targets=pl.col("is_target").sum(),
            selected=pl.col("is_selected").sum(),
            complete_agents=pl.col("complete_history").sum(),
            selected_complete=(pl.col("complete_history") & pl.col("is_selected")).sum(),
            observed_sum=pl.col("history_observed").cast(pl.Int64).sum(),
        )
        .with_columns(
            complete_share=pl.col("complete_agents") / pl.col("agents"),
            selected_complete_share=pl.when(pl.col("selected") > 0).then(
                pl.col("selected_complete") / pl.col("selected")
            ),
            observed_fraction_mean=pl.col("observed_sum") / (pl.col("agents") * pl.col("history_steps")),
        )
    )
    if scenarios is not None:
        counts = ("agents", "targets", "selected", "complete_agents")
        figures = (
            scenarios.lazy()
            .select("scenario_id", "source", "split", "current_step")
            .with_columns(dataset=pl.lit(dataset or "", pl.String))
            .join(
                figures.drop("dataset", "source", "split", "current_step"),
                on="scenario_id",
                how="left",
                maintain_order="left",
            )
            .with_columns([pl.col(c).fill_null(0) for c in counts])
        )
    return figures.select([pl.col(name).cast(dtype) for name, dtype in SCENARIO_COMPLETENESS_SCHEMA.items()])


def max_history_steps(scenarios: pl.LazyFrame, *, where: str = "") -> int:
    """The longest history (``current_step + 1``) among ``scenarios``; ``InputError`` above 64 steps.

    ``where`` names the dataset in the error message.
    """
    figures = scenarios.select(
        pl.col("current_step").max().alias("max"), pl.col("current_step").min().alias("min")
    ).collect()
    if figures.height == 0 or figures["max"][0] is None:
        return 1
    low, high = int(figures["min"][0]), int(figures["max"][0])
    if low < 0:
        raise InputError(f"current_step {low} is negative", file=where or None, table="scenarios")
    if high + 1 > MAX_HISTORY_STEPS:
        raise InputError(
            f"current_step {high} gives a history of {high + 1} steps; completeness statistics support "
            f"histories of at most {MAX_HISTORY_STEPS} steps",
            file=where or None,
            table="scenarios",
            column="current_step",
        )
    return high + 1


def check_columns(dataset: Dataset) -> None:
    """``InputError`` naming the dataset when its agents or scenarios table lacks a column the stats read."""
    for table, needed in (("agents", AGENT_INPUT_COLUMNS), ("scenarios", SCENARIO_INPUT_COLUMNS)):
        if not dataset.has_table(table):
            raise InputError(f"dataset has no {table} table", file=str(dataset.path))
        names = dataset.lazy(table).collect_schema().names()
        missing = [c for c in needed if c not in names]
        if missing:
            raise InputError(f"missing column(s) {', '.join(missing)}", file=str(dataset.path), table=table)


def _check_grid(per_agent: pl.DataFrame, agent_file: AnyPath) -> None:
    """``InputError`` naming the file and scenario when the rows break the dense, ordered grid contract."""
    orphan = pl.col("current_step").is_null()
    broken = ~pl.col("_consistent") | (pl.col("_rows") != pl.col("num_steps"))
    if not per_agent.select((orphan | broken.fill_null(True)).any()).item():
        return
    orphans = per_agent.filter(orphan)
    if orphans.height:
        raise InputError(
            f"{orphans.height} track(s) belong to no scenario of the part's scenarios table",
            file=str(agent_file),
            table="agents",
            scenario_id=orphans["scenario_id"][0],
        )
    first = per_agent.filter(broken).row(0, named=True)
    raise InputError(
        f"rows are not a dense grid in step order (track_index {first['track_index']} has "
        f"{first['_rows']} consecutive rows from step 0, the scenario has num_steps {first['num_steps']}); "
        "run `rmpdata validate` on the dataset",
        file=str(agent_file),
        table="agents",
        scenario_id=first["scenario_id"],
    )


def _fold_part(rows: pl.DataFrame, num_steps: pl.Series) -> pl.DataFrame:
    """One part's tracks, folded to one row each (see :func:`_fold_blocks`).

    By blocks when all its scenarios share ``num_steps`` (the usual case), else by runs starting at step 0
    (a sorted-key group-by that works on any contiguous layout). ``num_steps``: the part's scenarios'.
    """
    steps = num_steps.unique().to_list()
    # The rows' strings are Categorical (read undecoded, see iter_dataset_completeness): decoded here,
    # once per track instead of once per row.
    decode = pl.col(pl.Categorical).cast(pl.String)
    if len(steps) == 1 and steps[0] > 0 and rows.height % steps[0] == 0:
        tracks = _fold_blocks(rows, steps[0])
        if tracks["_consistent"].all():
            return tracks.with_columns(decode)
    return _fold_rows(rows.lazy(), ordered=True).collect().with_columns(decode)


def _scan(path: AnyPath) -> pl.LazyFrame:
    """A polars scan of one part file, local or on an object store."""
    source, options = polars_source(path)
    return pl.scan_parquet(source, storage_options=options)


def part_completeness(
    part: tuple[str, AnyPath, AnyPath], label: str, history: int
) -> tuple[str, pl.DataFrame, pl.DataFrame]:
    """Completeness of one part (top level: runs in this process, a worker process or a Ray task).

    Args:
        part: ``(name, agents file, scenarios file)`` of the part, e.g. ``("part-00000", ..., ...)``.
        label: the ``dataset`` column's value.
        history: the longest history in the dataset (steps, ``current_step + 1``), at most 64.

    Returns:
        ``(name, agents, scenarios)``: the part name, its :data:`AGENT_COMPLETENESS_SCHEMA` frame (one row
        per track) and its :data:`SCENARIO_COMPLETENESS_SCHEMA` frame (one row per scenario).
    """
    name, agent_file, scenario_file = part
    # Read through pyarrow (which verifies the page checksums; polars' reader does not), fold the part's
    # tracks, then the per-track figures in one collect.
    scenario_rows = read_frame(scenario_file, columns=SCENARIO_INPUT_COLUMNS)
    rows = read_frame(agent_file, columns=AGENT_INPUT_COLUMNS, categorical=True)
    folded = _fold_part(rows, scenario_rows["num_steps"])
    del rows
    scenarios = scenario_rows.lazy()
    per_agent = _agent_completeness(
        pl.LazyFrame(),
        scenarios,
        dataset=label,
        max_history_steps=history,
        ordered=True,
        tracks=folded.lazy(),
        with_checks=True,
    ).collect()
    _check_grid(per_agent, agent_file)
    per_agent = per_agent.drop("_rows", "_consistent")
    return name, per_agent, scenario_completeness(per_agent, scenarios, dataset=label).collect()


def iter_dataset_completeness(
    dataset: Dataset,
    *,
    label: str = "",
    workers: int = 1,
    engine: EngineLike = None,
) -> Iterator[tuple[str, pl.DataFrame, pl.DataFrame]]:
    """Per-agent and per-scenario completeness of a dataset (or split), part by part.

    Every part is one item of the executor's ordered map (:mod:`rmpdata.engine.executor`): ``workers``
    processes (1: this process) or, with ``engine="ray"``, one Ray task per part. At most a few parts'
    results are held at a time (the executor's bound), so memory does not grow with the number of parts.
    Rows come out in the dataset's order (part order, scenarios-table order, then ``track_index``), and a
    part's figures depend only on that part, so the output does not depend on the worker count, the
    engine, threads or scheduling.

    Args:
        dataset: the dataset or split.
        label: the ``dataset`` column's value (default: the directory name).
        workers: worker processes on this machine (with ``engine="ray"``: parts running at once).
        engine: ``local`` (default) or ``ray``.

    Yields:
        ``(part, agents, scenarios)``: the part name, its :data:`AGENT_COMPLETENESS_SCHEMA` frame and its
        :data:`SCENARIO_COMPLETENESS_SCHEMA` frame.
    """
    if not dataset.parts:  # an empty dataset (e.g. converted from inputs without scenarios) has no agents
        return
    check_columns(dataset)
    history = max_history_steps(dataset.lazy("scenarios"), where=str(dataset.path))
    label = label or dataset.path.name
    parts = list(zip(dataset.parts, dataset.files("agents"), dataset.files("scenarios")))
    compute = functools.partial(part_completeness, label=label, history=history)
    yield from executor_for_engine(engine, workers, len(parts)).map_ordered(compute, parts)
