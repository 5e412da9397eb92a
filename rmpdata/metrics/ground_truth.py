"""Ground truth for the metrics, extracted from a batch of a dataset's ``scenarios`` and ``agents`` rows.

The agents table is a dense grid in contract order (scenario, track_index, step), so after filtering
the steps a metric needs, every column reshapes into ``(tracks, steps)`` without sorting; the reshape
is verified (an :class:`InputError` names the scenario if the grid is broken).

For a masking split (agents carry ``gt_*`` columns) the metrics read the source truth (``gt_valid``,
``gt_x``, ``gt_y``, ``gt_heading``, ``gt_vx``, ``gt_vy``), not the corrupted observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import AnyArray, BoolArray, FloatArray, Int8Array, IntArray
from rmpdata.dataset.grid import broken_tracks
from rmpdata.dataset.schema import AGENT_KEY_COLUMNS, TRUTH_COLUMNS
from rmpdata.errors import InputError
from rmpdata.metrics.waymo import (
    TYPE_OTHER,
    WAYMO_OBJECT_TYPE,
    WaymoGroundTruth,
    WaymoMetricsConfig,
    classify_trajectories,
)

#: Columns every metric reads from the agents table (besides the target flag).
STATE_COLUMNS = TRUTH_COLUMNS


def agents_columns(agents_schema_names: list[str], target_column: str, *, waymo: bool) -> list[str]:
    """The agents columns a metric needs, with the ``gt_*`` truth columns when the table has them."""
    cols = [*AGENT_KEY_COLUMNS, target_column]
    split = "gt_valid" in agents_schema_names
    cols += [f"gt_{c}" if split else c for c in STATE_COLUMNS]
    if waymo:
        cols += ["length", "width", "object_type"]
    return list(dict.fromkeys(cols))


def _decoded(table: pa.Table) -> pa.Table:
    """``table`` with dictionary-encoded columns (as ``evaluate`` reads strings) cast to plain strings."""
    for i, field in enumerate(table.schema):
        if pa.types.is_dictionary(field.type):
            table = table.set_column(i, field.name, table.column(i).cast(field.type.value_type))
    return table


def _frame(
    agents: pa.Table | pl.DataFrame, keep: pa.ChunkedArray | pa.Array | None = None, *, decode: bool = True
) -> pl.DataFrame:
    """The agents rows as polars: only the rows ``keep`` selects, truth columns renamed.

    The rows are filtered in Arrow first, so the string columns of a batch decode only for the few rows a
    metric reads. ``decode=False`` leaves dictionary-encoded string columns as polars Categoricals (cheap); the caller
    casts the few rows it keeps (see :func:`_strings`).
    """
    if isinstance(agents, pl.DataFrame):
        frame = agents if keep is None else agents.filter(pl.Series(keep.to_numpy(zero_copy_only=False)))
    else:
        if keep is None:
            table = agents
        elif pa.types.is_integer(keep.type):
            table = agents.take(keep)
        else:
            table = agents.filter(keep)
        converted = pl.from_arrow(_decoded(table) if decode else table)
        assert isinstance(converted, pl.DataFrame)
        frame = converted
    assert isinstance(frame, pl.DataFrame)
    if "gt_valid" in frame.columns:
        frame = frame.drop([c for c in STATE_COLUMNS if c in frame.columns]).rename(
            {f"gt_{c}": c for c in STATE_COLUMNS}
        )
    return frame


def frame_columns(agents: pa.Table | pl.DataFrame) -> list[str]:
    """Column names of an Arrow table or a polars frame."""
    return list(agents.column_names if isinstance(agents, pa.Table) else agents.columns)


def _select(agents: pa.Table | pl.DataFrame, columns: list[str]) -> pa.Table | pl.DataFrame:
    names = frame_columns(agents)
    keep = list(dict.fromkeys(c for c in columns if c in names))
    return agents.select(keep)


def _strings(
    frame: pl.DataFrame, names: tuple[str, ...] = ("scenario_id", "track_id", "object_type")
) -> pl.DataFrame:
    """``frame`` with its Categorical string columns cast back to plain strings."""
    return frame.with_columns(pl.col(n).cast(pl.String) for n in names if n in frame.columns)


def _scenario_frame(scenarios: pa.Table | pl.DataFrame) -> pl.DataFrame:
    frame = scenarios if isinstance(scenarios, pl.DataFrame) else pl.from_arrow(scenarios)
    assert isinstance(frame, pl.DataFrame)
    return frame.select("scenario_id", "num_steps", "current_step").with_row_index("scenario_index")


def _reshape_checked(sub: pl.DataFrame, width: int, what: str, expected_steps: IntArray | None) -> int:
    """Number of tracks in ``sub`` (rows grouped per track, ``width`` rows each); verify the grid."""
    if sub.height % width:
        raise InputError(
            f"agents rows do not form a dense grid ({what}: {sub.height} rows, not a multiple of {width})",
            table="agents",
            scenario_id=str(sub["scenario_id"][0]) if sub.height else None,
        )
    n = sub.height // width
    if n == 0:
        return 0
    bad = broken_tracks(
        sub["step"].to_numpy(),
        width,
        track_index=sub["track_index"].to_numpy(),
        expected_steps=expected_steps,
        consecutive=expected_steps is None,
    )
    if bad.any():
        row = int(np.flatnonzero(bad)[0]) * width
        raise InputError(
            f"agents rows are not in (track_index, step) order or miss steps ({what})",
            table="agents",
            scenario_id=str(sub["scenario_id"][row]),
            row=row,
        )
    return n


def _column_grid(sub: pl.DataFrame, name: str, shape: tuple[int, int]) -> FloatArray:
    """A column of a grid checked by :func:`_reshape_checked` as float64 (tracks, steps); nulls are NaN."""
    return np.asarray(sub[name].to_numpy(), dtype=np.float64).reshape(shape)  # no copy when already float64


def _valid_grid(sub: pl.DataFrame, shape: tuple[int, int]) -> BoolArray:
    """The ``valid`` column of such a grid as bool (tracks, steps); a null is not valid."""
    return sub["valid"].fill_null(False).to_numpy().reshape(shape)


def _check_timing(scen: pl.DataFrame, num_steps: int | None, current_step: int | None, metric: str) -> None:
    bad = np.zeros(scen.height, dtype=bool)
    if num_steps is not None:
        bad |= scen["num_steps"].to_numpy() != num_steps
    if current_step is not None:
        bad |= scen["current_step"].to_numpy() != current_step
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{metric} needs {num_steps} steps with current step {current_step}; this scenario has "
            f"{scen['num_steps'][i]} steps, current step {scen['current_step'][i]}",
            table="scenarios",
            scenario_id=str(scen["scenario_id"][i]),
        )


def _target_flag_problem(sub: pl.DataFrame, width: int, target_column: str, steps: str) -> InputError | None:
    """The first target track of ``sub`` without its flag on all ``width`` scored steps (None if none)."""
    counts = sub.group_by(["scenario_id", "track_id"], maintain_order=True).len()
    short = counts.filter(pl.col("len") != width)
    if short.height == 0:
        return None
    return InputError(
        f"track {short['track_id'][0]!r}: {target_column} is set on only some of {steps} "
        "(a target flag holds for the whole track)",
        table="agents",
        scenario_id=str(short["scenario_id"][0]),
        column=target_column,
    )


@dataclass(frozen=True)
class TargetKeys:
    """Which ground-truth rows are targets: ``scenario_id, track_id, gt_row, scenario_index`` per target."""

    frame: pl.DataFrame


def waymo_ground_truth(
    scenarios: pa.Table | pl.DataFrame,
    agents: pa.Table | pl.DataFrame,
    config: WaymoMetricsConfig,
    *,
    target_column: str = "is_target",
) -> tuple[WaymoGroundTruth, TargetKeys]:
    """Waymo ground truth of a batch: every track at the current and prediction steps.

    Returns:
        the :class:`WaymoGroundTruth` (trajectory types filled for the targets) and the targets' keys.

    Raises:
        InputError when a scenario does not have 91 steps with current step 10 (challenge config), or
        the grid is broken.
    """
    scen = _scenario_frame(scenarios)
    _check_timing(scen, config.num_track_steps, config.current_step, "the Waymo metrics")
    steps = np.concatenate(([config.current_step], config.prediction_track_steps())).astype(np.int64)
    if isinstance(agents, pa.Table):
        dense = _dense_waymo_ground_truth(scen, agents, config, steps, target_column)
        if dense is not None:
            return dense
    width = steps.size
    step_column = agents["step"] if isinstance(agents, pl.DataFrame) else agents.column("step")
    if isinstance(agents, pl.DataFrame):
        scored_rows = step_column.is_in(steps.tolist()).to_arrow()
        target_future = (
            agents[target_column].fill_null(False) & (step_column >= config.current_step)
        ).to_arrow()
    else:
        target_future = pc.and_(
            pc.fill_null(agents.column(target_column), False),
            pc.greater_equal(step_column, config.current_step),
        )
        if agents.num_rows % config.num_track_steps == 0:
            # Every scenario has num_track_steps steps (checked above), so in a dense grid the scored rows
            # are at known offsets: take them (cheaper than a mask); _reshape_checked verifies them.
            tracks = agents.num_rows // config.num_track_steps
            scored_rows = pa.array(
                (np.arange(tracks)[:, None] * config.num_track_steps + steps[None, :]).ravel()
            )
        else:  # not a dense grid: the mask picks what there is and _reshape_checked names the problem
            scored_rows = pc.is_in(step_column, value_set=pa.array(steps, agents.schema.field("step").type))
    sub = _frame(agents, scored_rows, decode=False)
    n = _reshape_checked(sub, width, "Waymo steps", steps)

    def grid(name: str) -> FloatArray:
        return _column_grid(sub, name, (n, width))

    valid = _valid_grid(sub, (n, width))
    xy = np.stack([grid("x"), grid("y")], axis=-1)
    length = np.where(valid, np.nan_to_num(grid("length")), 0.0)
    width_m = np.where(valid, np.nan_to_num(grid("width")), 0.0)
    vx, vy = grid("vx")[:, 0], grid("vy")[:, 0]
    # The op reads float velocities; invalid current states have none (speed 0).
    speed = np.where(valid[:, 0], np.hypot(np.nan_to_num(vx), np.nan_to_num(vy)), 0.0)
    first = _strings(sub.gather_every(width))
    object_type, scenario_index = _track_types_and_scenarios(first, scen)
    is_target = first[target_column].fill_null(False).to_numpy()

    # Trajectory types of the targets from their whole future (independent of the measurement step).
    trajectory_type = np.full(n, -1, dtype=np.int8)
    target_rows = np.flatnonzero(is_target)
    if target_rows.size:
        future_columns = ["scenario_id", "track_id", "track_index", "step", target_column]
        future_columns += [c for c in frame_columns(agents) if c.removeprefix("gt_") in STATE_COLUMNS]
        fut = _frame(_select(agents, future_columns), target_future)
        future_width = config.num_track_steps - config.current_step
        scored_steps = f"steps {config.current_step}..{config.num_track_steps - 1}"
        try:
            m = _reshape_checked(fut, future_width, "target futures", None)
        except InputError as exc:
            raise _target_flag_problem(fut, future_width, target_column, scored_steps) or exc from None
        if m != target_rows.size:
            raise _target_flag_problem(fut, future_width, target_column, scored_steps) or InputError(
                "target tracks do not have every future step", table="agents"
            )

        def fgrid(name: str) -> FloatArray:
            return np.nan_to_num(_column_grid(fut, name, (m, future_width)))

        f_valid = _valid_grid(fut, (m, future_width))
        trajectory_type[target_rows] = classify_trajectories(
            f_valid,
            np.stack([fgrid("x"), fgrid("y")], axis=-1),
            fgrid("heading"),
            np.stack([fgrid("vx"), fgrid("vy")], axis=-1),
            start_step=0,
            version=config.trajectory_types,
        )
    heading = np.nan_to_num(grid("heading"))
    # WaymoGroundTruth's fields in order: scenario_index, valid, xy, heading, length, width, speed, types.
    index = scenario_index.astype(np.int64)
    gt = WaymoGroundTruth(index, valid, xy, heading, length, width_m, speed, object_type, trajectory_type)
    return gt, _target_keys(first, gt, is_target)


def _target_keys(first: pl.DataFrame, gt: WaymoGroundTruth, is_target: BoolArray) -> TargetKeys:
    """The keys of the target rows of ``gt``.

    Args:
        first: one row per track of ``gt`` (``scenario_id``, ``track_id``), in its row order.
        gt: the ground truth of those ``N`` tracks.
        is_target: (N,) bool, the tracks to predict.
    """
    keys = first.select("scenario_id", "track_id").with_columns(
        gt_row=pl.Series(np.arange(len(first), dtype=np.int64)),
        scenario_index=pl.Series(gt.scenario_index),
    )
    return TargetKeys(keys.filter(pl.Series(is_target)))


def _numpy(column: pa.ChunkedArray, dtype: type = np.float64) -> AnyArray:
    """A numeric Arrow column as a (rows,) numpy array of ``dtype`` (nulls as NaN for floats)."""
    return np.asarray(column.to_numpy(), dtype=dtype)


def _dense_waymo_ground_truth(
    scen: pl.DataFrame, agents: pa.Table, config: WaymoMetricsConfig, steps: IntArray, target_column: str
) -> tuple[WaymoGroundTruth, TargetKeys] | None:
    """:func:`waymo_ground_truth` on a dense grid, in numpy straight from the Arrow columns.

    Every scenario has ``num_track_steps`` steps (checked by the caller), so a verified grid reshapes into
    ``(tracks, steps)``: the scored steps and the targets' futures are slices, nothing is filtered or taken
    row by row, and the string columns decode for one row per track. Returns ``None`` when the table is not
    such a grid (the general path then names the problem) or a target flag is not constant over the future
    (the general path names the track).
    """
    total = config.num_track_steps
    if agents.num_rows % total:
        return None
    n = agents.num_rows // total
    if n == 0:
        return None
    # One chunk per column: numeric columns without nulls then convert to numpy without a copy.
    agents = agents.combine_chunks()
    track_index = np.asarray(agents.column("track_index").to_numpy()).reshape(n, total)
    step = np.asarray(agents.column("step").to_numpy()).reshape(n, total)
    if (track_index != track_index[:, :1]).any() or (
        step != np.arange(total, dtype=step.dtype)[None, :]
    ).any():
        return None
    truth = "gt_" if "gt_valid" in agents.column_names else ""

    def grid(name: str) -> AnyArray:
        # The source dtype (float32 for most): only the slices a caller takes are widened to float64.
        column = agents.column(f"{truth}{name}" if name in STATE_COLUMNS else name)
        return np.asarray(column.to_numpy()).reshape(n, total)

    valid_all = _numpy(pc.fill_null(agents.column(f"{truth}valid"), False), bool).reshape(n, total)
    flags = _numpy(pc.fill_null(agents.column(target_column), False), bool).reshape(n, total)
    current = config.current_step
    is_target = flags[:, current]
    if (flags[:, current:] != is_target[:, None]).any():
        return None
    valid = valid_all[:, steps]
    x_all, y_all = grid("x"), grid("y")
    xy = np.stack([x_all[:, steps], y_all[:, steps]], axis=-1).astype(np.float64)
    length = np.where(valid, np.nan_to_num(grid("length")[:, steps].astype(np.float64)), 0.0)
    width_m = np.where(valid, np.nan_to_num(grid("width")[:, steps].astype(np.float64)), 0.0)
    vx_all, vy_all = grid("vx"), grid("vy")
    speed = np.where(
        valid[:, 0],
        np.hypot(
            np.nan_to_num(vx_all[:, current].astype(np.float64)),
            np.nan_to_num(vy_all[:, current].astype(np.float64)),
        ),
        0.0,
    )
    heading_all = grid("heading")
    first_rows = pa.array(np.arange(n, dtype=np.int64) * total + current)
    first_frame = pl.from_arrow(agents.select(["scenario_id", "track_id", "object_type"]).take(first_rows))
    assert isinstance(first_frame, pl.DataFrame)
    first = _strings(first_frame)
    object_type, scenario_index = _track_types_and_scenarios(first, scen)
    trajectory_type = np.full(n, -1, dtype=np.int8)
    target_rows = np.flatnonzero(is_target)
    if target_rows.size:
        future = slice(current, total)
        trajectory_type[target_rows] = classify_trajectories(
            valid_all[target_rows, future],
            np.stack(
                [np.nan_to_num(x_all[target_rows, future]), np.nan_to_num(y_all[target_rows, future])],
                axis=-1,
            ),
            np.nan_to_num(heading_all[target_rows, future]),
            np.stack(
                [np.nan_to_num(vx_all[target_rows, future]), np.nan_to_num(vy_all[target_rows, future])],
                axis=-1,
            ),
            start_step=0,
            version=config.trajectory_types,
        )
    heading = np.nan_to_num(heading_all[:, steps].astype(np.float64))
    # WaymoGroundTruth's fields in order: scenario_index, valid, xy, heading, length, width, speed, types.
    index = scenario_index.astype(np.int64)
    gt = WaymoGroundTruth(index, valid, xy, heading, length, width_m, speed, object_type, trajectory_type)
    return gt, _target_keys(first, gt, is_target)


@dataclass(frozen=True)
class FutureGroundTruth:
    """Future ground truth of the target tracks of a batch (Argoverse metrics).

    Attributes:
        keys: ``scenario_id, track_id, gt_row, scenario_index`` per target.
        xy: (n, T, 2) m; valid: (n, T) bool; steps current + 1 .. current + T.
        num_scenarios: scenarios in the batch (``scenario_index`` is in [0, num_scenarios)).
    """

    keys: TargetKeys
    xy: FloatArray
    valid: BoolArray
    num_scenarios: int


def future_ground_truth(
    scenarios: pa.Table | pl.DataFrame,
    agents: pa.Table | pl.DataFrame,
    horizon: int,
    *,
    target_column: str = "is_target",
    metric: str = "the metric",
) -> FutureGroundTruth:
    """The next ``horizon`` steps after each scenario's current step, for the target tracks.

    Raises:
        InputError when a scenario has fewer than ``horizon`` future steps or the grid is broken.
    """
    scen = _scenario_frame(scenarios)
    short = (scen["num_steps"] - scen["current_step"] - 1 < horizon).to_numpy()
    if short.any():
        i = int(np.flatnonzero(short)[0])
        raise InputError(
            f"{metric} scores {horizon} future steps; this scenario has only "
            f"{scen['num_steps'][i] - scen['current_step'][i] - 1}",
            table="scenarios",
            scenario_id=str(scen["scenario_id"][i]),
        )
    if isinstance(agents, pl.DataFrame):
        frame = _frame(agents).filter(pl.col(target_column).fill_null(False))
    else:
        frame = _frame(agents, pc.fill_null(agents.column(target_column), False))
    frame = frame.join(
        scen.select("scenario_id", "current_step", "scenario_index"),
        on="scenario_id",
        how="left",
        maintain_order="left",
    )
    rel = pl.col("step") - pl.col("current_step")
    sub = frame.filter((rel >= 1) & (rel <= horizon))
    try:
        n = _reshape_checked(sub, horizon, "target futures", None)
    except InputError as exc:
        problem = _target_flag_problem(sub, horizon, target_column, f"the {horizon} scored future steps")
        raise problem or exc from None
    valid = _valid_grid(sub, (n, horizon))
    xy = np.stack([_column_grid(sub, "x", (n, horizon)), _column_grid(sub, "y", (n, horizon))], axis=-1)
    xy = np.where(valid[..., None], xy, np.nan)
    first = sub.gather_every(horizon)
    keys = first.select("scenario_id", "track_id", "scenario_index").with_columns(
        gt_row=pl.Series(np.arange(n, dtype=np.int64)), scenario_index=pl.col("scenario_index").cast(pl.Int64)
    )
    return FutureGroundTruth(TargetKeys(keys), xy, valid, scen.height)


def _track_types_and_scenarios(first: pl.DataFrame, scen: pl.DataFrame) -> tuple[Int8Array, AnyArray]:
    """Each track's Waymo object-type code (N,) int8 and its scenario's row in ``scen`` (N,) uint32.

    Args:
        first: one row per track (``scenario_id``, ``object_type``), in agents-row order.
        scen: the scenarios with their ``scenario_index``.

    Raises:
        InputError when a track names a scenario absent from ``scen``, or the tracks are not grouped in
        the scenarios-table order.
    """
    object_type = (
        first["object_type"]
        .replace_strict(WAYMO_OBJECT_TYPE, default=TYPE_OTHER, return_dtype=pl.Int8)
        .to_numpy()
        .astype(np.int8)
    )
    joined = first.select("scenario_id").join(
        scen.select("scenario_id", "scenario_index"), on="scenario_id", how="left", maintain_order="left"
    )
    unknown = joined.filter(pl.col("scenario_index").is_null())["scenario_id"].unique(maintain_order=True)
    if len(unknown):
        # a NaN row would become the smallest int64 below and pass the grouping check
        raise InputError(
            f"agents rows name scenario {unknown[0]!r} that is not in this part's scenarios table"
            + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""),
            table="agents",
        )
    scenario_index = joined["scenario_index"].to_numpy()
    if np.any(np.diff(scenario_index.astype(np.int64)) < 0):
        raise InputError("agents rows are not grouped in the scenarios-table order", table="agents")
    return object_type, scenario_index
