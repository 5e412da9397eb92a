"""The dense agent grid: ``(num_tracks, num_steps)`` arrays from an agents table, and the check of one.

Also what a track's validity row says (observed span, interior gaps).

The agents table is grouped by scenario, then ``track_index``, then ``step`` (``rmpdata.dataset.schema``), so a
column reshapes into a grid without sorting. Masking, stats, relative motion and metrics all work on
these grids; :func:`broken_tracks` is the one check that a block of rows is a whole track in step order,
:func:`observed_span` and :func:`interior_gaps` the one reading of first/last observed step and gaps
(:func:`mask_observed_span` and :func:`mask_interior_gaps` the same on packed 64-bit step masks).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import AnyArray, BoolArray, IntArray, ObjectArray, UInt64Array
from rmpdata.errors import RmpdataError
from rmpdata.geometry import index_within_groups


@dataclass(frozen=True)
class AgentGrid:
    """Columns of an agents table as ``(num_tracks, num_steps)`` arrays.

    Attributes:
        num_steps: steps per track (the same for every scenario of the table).
        columns: column name -> array of shape ``(num_tracks, num_steps)`` in the column's own units
            (``x`` [m], ``vx`` [m/s], ``heading`` [rad], ...). Nulls become NaN in float columns (integer
            columns with nulls become float64) and False in boolean columns; strings stay object arrays.
        track_scenario: (num_tracks,) int64 index of each track's scenario, in table order.
        scenario_ids: (num_scenarios,) object, the scenario ids (str, or int for integer codes) in table order.
        track_offsets: (num_scenarios + 1,) int64: scenario ``s`` owns tracks
            ``track_offsets[s]:track_offsets[s + 1]``.
    """

    num_steps: int
    columns: dict[str, AnyArray]
    track_scenario: IntArray
    scenario_ids: ObjectArray
    track_offsets: IntArray

    @property
    def num_tracks(self) -> int:
        """Number of tracks ``N`` in the grid."""
        return int(self.track_scenario.shape[0])

    def __getitem__(self, name: str) -> AnyArray:
        """The ``(num_tracks, num_steps)`` grid of column ``name`` (dtype as in :attr:`columns`)."""
        return self.columns[name]


def broken_tracks(
    steps: AnyArray,
    num_steps: int,
    *,
    track_index: AnyArray | None = None,
    expected_steps: AnyArray | None = None,
    consecutive: bool = False,
) -> BoolArray:
    """(T,) bool: which blocks of ``num_steps`` consecutive rows are not one whole track in step order.

    Args:
        steps: (T * num_steps,) the ``step`` column, any integer dtype (int32 as stored, int64 once cast);
            the caller checked the row count is a multiple.
        num_steps: rows per track.
        track_index: (T * num_steps,) integer ``track_index`` column; when given, a block must hold one value.
        expected_steps: (num_steps,) integer, the steps a block must hold (default ``0..num_steps-1``).
        consecutive: instead of ``expected_steps``, only require each step to follow the previous by one.
    """
    tracks = len(steps) // num_steps if num_steps else 0
    grid = np.asarray(steps).reshape(tracks, num_steps)
    if consecutive:
        bad = (np.diff(grid, axis=1) != 1).any(axis=1)
    else:
        expected = np.arange(num_steps) if expected_steps is None else expected_steps
        bad = (grid != expected[None, :]).any(axis=1)
    if track_index is not None:
        index = np.asarray(track_index).reshape(tracks, num_steps)
        bad |= (index != index[:, :1]).any(axis=1)
    return bad


def track_blocks(scenario: IntArray, track_index: IntArray) -> tuple[IntArray, IntArray]:
    """Runs of rows with the same (scenario, track_index): where each starts and how many rows it has.

    The ragged counterpart of :func:`broken_tracks`, for tables whose scenarios may differ in ``num_steps``
    or whose blocks may have the wrong length (``validate`` reports both).

    Args:
        scenario: (R,) int64 scenario code of each row.
        track_index: (R,) int64 ``track_index`` column.

    Returns:
        (starts (B,) int64 first row of each block, lengths (B,) int64 rows per block).
    """
    new_block = np.ones(len(scenario), dtype=bool)
    new_block[1:] = (scenario[1:] != scenario[:-1]) | (track_index[1:] != track_index[:-1])
    starts = np.flatnonzero(new_block)
    return starts, np.diff(np.append(starts, len(scenario)))


def misplaced_steps(steps: IntArray, lengths: IntArray) -> BoolArray:
    """(R,) bool: rows whose ``step`` (R,) int64 is not their position in their block.

    The blocks are consecutive runs of ``lengths`` (B,) int64 rows (``lengths.sum() == R``).

    A block is one whole track in step order exactly when none of its rows is misplaced and its length is
    the scenario's ``num_steps``: the rule :func:`broken_tracks` applies to equal-length blocks.
    """
    return steps != index_within_groups(lengths)


def observed_span(valid: BoolArray) -> tuple[IntArray, IntArray, BoolArray]:
    """First and last observed step of each row of ``valid`` (N, H) bool and whether it has any.

    Returns:
        (first (N,) int64, last (N,) int64, any (N,) bool); first = last = -1 where nothing is observed.
    """
    any_obs = np.asarray(valid.any(axis=1))
    h = valid.shape[1]
    first = np.where(any_obs, np.argmax(valid, axis=1), -1)
    last = np.where(any_obs, h - 1 - np.argmax(valid[:, ::-1], axis=1), -1)
    return first.astype(np.int64), last.astype(np.int64), any_obs


def interior_gaps(valid: BoolArray) -> tuple[IntArray, IntArray, IntArray]:
    """Gaps strictly between each row's first and last observed step.

    Args:
        valid: (N, H) bool observed steps.

    Returns:
        (gap count per row (N,) int64, row of each gap (G,) int64, length of each gap (G,) int64 [steps]).
    """
    if valid.shape[1] < 2:
        return np.zeros(valid.shape[0], np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    ends_gap = ~valid[:, :-1] & valid[:, 1:]  # a 0 -> 1 transition at step t + 1
    seen = np.cumsum(valid, axis=1)[:, :-1] > 0  # an observed step at or before t
    end_rows, end_steps = np.nonzero(ends_gap & seen)
    # The matching start of each interior gap: the last observed step before it, plus one.
    starts_gap = valid[:, :-1] & ~valid[:, 1:]
    later_obs = np.cumsum(valid[:, ::-1], axis=1)[:, ::-1][:, 1:] > 0  # an observed step after t
    start_rows, start_steps = np.nonzero(starts_gap & later_obs)
    lengths = (end_steps + 1) - (start_steps + 1)
    counts = np.bincount(end_rows, minlength=valid.shape[0]).astype(np.int64)
    return counts, end_rows.astype(np.int64), lengths.astype(np.int64)


#: Steps a packed validity mask holds: bit ``s`` of a track's UInt64 is "valid at step s".
MASK_STEPS = 64

_U64 = pl.UInt64()
_ALL_BITS = (1 << 64) - 1

# The same readings (observed span, interior gaps) on packed 64-bit masks, as polars expressions: the
# form the completeness statistics use, because it also works on rows in any order (a group-by ORs the
# step bits) where no dense grid exists, and it keeps a lazy query over a part in bounded memory.


def pack_step_masks(valid: BoolArray) -> UInt64Array:
    """(N,) uint64 masks of a validity grid ``valid`` (N, H) bool: bit ``s`` set = valid at step ``s < 64``."""
    first = valid[:, :MASK_STEPS]
    if first.shape[1] < MASK_STEPS:
        first = np.pad(first, ((0, 0), (0, MASK_STEPS - first.shape[1])))
    # Little-endian bit order: bit s of the uint64 is step s.
    return np.packbits(first, axis=1, bitorder="little").view("<u8").reshape(valid.shape[0])


def step_bit(num_steps: int = MASK_STEPS) -> pl.Expr:
    """2**step where the row is valid and step < 64, else 0 (UInt64): bit ``step`` of the track's mask."""
    powers = pl.Series([1 << s if s < MASK_STEPS else 0 for s in range(num_steps)], dtype=_U64)
    return (
        pl.when(pl.col("valid") & pl.col("step").is_between(0, num_steps - 1))
        .then(pl.lit(powers).gather(pl.col("step").clip(0, num_steps - 1)))
        .otherwise(pl.lit(0, _U64))
    )


def low_bits(count: pl.Expr) -> pl.Expr:
    """``2**count - 1`` as UInt64 for ``count`` in 0..64: a mask of bits ``0..count-1``."""
    # 2.0**k is exact in float64 for k < 64; 64 itself would overflow the cast, so it is a literal.
    below = (pl.lit(2.0).pow(pl.min_horizontal(count, pl.lit(63))).cast(_U64) - pl.lit(1, _U64)).cast(_U64)
    return pl.when(count >= MASK_STEPS).then(pl.lit(_ALL_BITS, _U64)).otherwise(below)


def run_starts(mask: pl.Expr) -> pl.Expr:
    """Number of runs of set bits in ``mask`` (bits set whose lower neighbour is clear), Int32."""
    return (mask & ~(mask * pl.lit(2, _U64))).bitwise_count_ones().cast(pl.Int32)


def mask_observed_span(mask: pl.Expr) -> tuple[pl.Expr, pl.Expr]:
    """:func:`observed_span` on UInt64 masks: (first, last) observed step, Int32, null where none is set."""
    observed = mask != 0
    first = pl.when(observed).then(mask.bitwise_trailing_zeros().cast(pl.Int32))
    last = pl.when(observed).then((63 - mask.bitwise_leading_zeros().cast(pl.Int32)).cast(pl.Int32))
    return first, last


def mask_interior_gaps(mask: pl.Expr, first: pl.Expr, last: pl.Expr) -> pl.Expr:
    """:func:`interior_gaps` on UInt64 step masks: the unobserved steps inside ``[first, last]``.

    The union of all gaps, as a UInt64 mask (0 where nothing is observed); ``first``/``last`` come from
    :func:`mask_observed_span`. :func:`run_starts` of it counts the gaps.
    """
    span = pl.when(mask != 0).then(low_bits(last + 1) ^ low_bits(first))
    return (span & ~mask).fill_null(pl.lit(0, _U64))


def _column_numpy(column: pa.ChunkedArray | pa.Array) -> AnyArray:
    """(R,) numpy values of a column: bool (nulls False), float (nulls NaN), int (float64 if nulls), else object."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    kind = column.type
    if pa.types.is_boolean(kind):
        return column.fill_null(False).to_numpy(zero_copy_only=False)
    if pa.types.is_floating(kind):
        return column.to_numpy(zero_copy_only=False)  # nulls -> NaN
    if pa.types.is_integer(kind):
        if column.null_count:
            return column.cast(pa.float64()).to_numpy(zero_copy_only=False)
        return column.to_numpy(zero_copy_only=False)
    return np.asarray(column.to_pylist(), dtype=object)


def agent_grid(
    agents: pa.Table | pl.DataFrame, columns: Sequence[str], num_steps: int | None = None
) -> AgentGrid:
    """Reshape ``columns`` of an agents table into ``(num_tracks, num_steps)`` arrays.

    Args:
        agents: agents rows of one or more scenarios with the same ``num_steps``, in contract order.
        columns: the columns to reshape (any agents column; ``scenario_id`` and ``step`` are read anyway).
        num_steps: steps per track; inferred as ``max(step) + 1`` when omitted.

    Raises:
        RmpdataError when the rows are not a dense grid in contract order.
    """
    table = agents.to_arrow() if isinstance(agents, pl.DataFrame) else agents
    steps = _column_numpy(table.column("step")).astype(np.int64)
    if num_steps is None:
        num_steps = int(steps.max()) + 1 if steps.size else 0
    if num_steps == 0 or table.num_rows % num_steps:
        raise RmpdataError(
            f"agents rows ({table.num_rows}) are not a whole number of {num_steps}-step tracks"
        )
    num_tracks = table.num_rows // num_steps
    if broken_tracks(steps, num_steps).any():
        raise RmpdataError("agents rows are not a dense grid ordered by track then step")
    scenario_column = table.column("scenario_id")
    if pa.types.is_integer(scenario_column.type):  # integer scenario codes: no string to encode
        track_values = _column_numpy(scenario_column).reshape(num_tracks, num_steps)[:, 0]
        if np.any(np.diff(track_values) < 0):
            raise RmpdataError("agents rows are not grouped by scenario")
        unique_values = np.unique(track_values)
        codes = np.searchsorted(unique_values, track_values)
        scenario_ids = unique_values.astype(object)
    else:
        scenario_codes = pc.dictionary_encode(scenario_column).combine_chunks()
        codes = scenario_codes.indices.to_numpy(zero_copy_only=False).reshape(num_tracks, num_steps)[:, 0]
        if np.any(np.diff(codes) < 0):
            raise RmpdataError("agents rows are not grouped by scenario")
        scenario_ids = np.asarray(scenario_codes.dictionary.to_pylist(), dtype=object)
    offsets = np.searchsorted(codes, np.arange(len(scenario_ids) + 1), side="left").astype(np.int64)
    out = {name: _column_numpy(table.column(name)).reshape(num_tracks, num_steps) for name in columns}
    return AgentGrid(
        num_steps=num_steps,
        columns=out,
        track_scenario=codes.astype(np.int64),
        scenario_ids=scenario_ids,
        track_offsets=offsets,
    )
