"""Dense ``(num_tracks, num_steps)`` arrays from an agents table, using the row-order contract.

The agents table is grouped by scenario, then ``track_index``, then ``step`` (``rmpdata.schema``), so a
column reshapes into a grid without sorting. Masking, stats, relative motion and metrics all work on
these grids.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.errors import RmpdataError


@dataclass(frozen=True)
class AgentGrid:
    """Columns of an agents table as ``(num_tracks, num_steps)`` arrays.

    Attributes:
        num_steps: steps per track (the same for every scenario of the table).
        columns: column name -> array of shape ``(num_tracks, num_steps)``. Nulls become NaN in float
            columns and False in boolean columns; strings stay object arrays.
        track_scenario: (num_tracks,) int64 index of each track's scenario, in table order.
        scenario_ids: (num_scenarios,) the scenario ids in table order.
        track_offsets: (num_scenarios + 1,) int64: scenario ``s`` owns tracks
            ``track_offsets[s]:track_offsets[s + 1]``.
    """

    num_steps: int
    columns: dict[str, np.ndarray]
    track_scenario: np.ndarray
    scenario_ids: np.ndarray
    track_offsets: np.ndarray

    @property
    def num_tracks(self) -> int:
        return int(self.track_scenario.shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def _column_numpy(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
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
    if not np.array_equal(
        steps.reshape(num_tracks, num_steps), np.broadcast_to(np.arange(num_steps), (num_tracks, num_steps))
    ):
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
