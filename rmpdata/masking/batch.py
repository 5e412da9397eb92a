"""A batch of tracks as dense history grids: :class:`TrackBatch`, read from a part by :func:`track_batch`.

Generators only ever touch the *history* (steps ``0..current_step``), so a :class:`TrackBatch` holds
``(num_tracks, history_steps)`` grids: the truth, the parent's observation and the observation being
corrupted, the integer noise added so far, and the id-switch step per track.
:func:`rmpdata.masking.split_rows.split_agents` turns a corrupted batch back into split agents rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import BoolArray, Int16Array, Int32Array, IntArray, UInt64Array
from rmpdata.dataset.grid import broken_tracks
from rmpdata.dataset.schema import OBJECT_TYPES
from rmpdata.errors import InputError
from rmpdata.masking import hashing

#: Columns that are nulled on masked rows.
STATE_COLUMNS: tuple[str, ...] = ("x", "y", "z", "heading", "vx", "vy", "length", "width", "height")


#: Columns noise acts on, and the quantum (units of the column) noise is rounded to. Powers of two, so
#: ``value + q * quantum`` is one exact rounding, and coarse enough that ``q`` is recovered exactly from
#: ``observed - base`` (float64 positions to well below 2**-21 m, float32 headings/velocities below 2**-13).
NOISE_QUANTUM: dict[str, float] = {
    "x": 2.0**-20,
    "y": 2.0**-20,
    "heading": 2.0**-12,
    "vx": 2.0**-12,
    "vy": 2.0**-12,
}


NOISE_COLUMNS: tuple[str, ...] = tuple(NOISE_QUANTUM)


#: Heading noise is kept within +-HEADING_NOISE_HALF_PERIOD quanta (just under pi): a larger total would
#: wrap the noisy heading, and ``observed - base`` (wrapped) could then no longer give the noise back
#: exactly, so a mask file could not rebuild the split. The period is ``floor(2 pi / quantum)`` quanta,
#: odd, so the range is symmetric and ``HALF_PERIOD * quantum < pi``.
HEADING_NOISE_PERIOD = int(np.floor(2.0 * np.pi / NOISE_QUANTUM["heading"])) | 1


HEADING_NOISE_HALF_PERIOD = HEADING_NOISE_PERIOD // 2


#: Truth column -> the parent column it copies (when the parent is not itself a split).
TRUTH_OF: dict[str, str] = {
    "gt_valid": "valid",
    "gt_x": "x",
    "gt_y": "y",
    "gt_heading": "heading",
    "gt_vx": "vx",
    "gt_vy": "vy",
    "gt_track_id": "track_id",
}


FRAGMENT_SEPARATOR = "~"


UNKNOWN_TYPE_CODE = len(OBJECT_TYPES)


@dataclass
class TrackBatch:
    """Tracks of consecutive scenarios that share ``num_steps`` and ``current_step``.

    Attributes (N tracks, H = current_step + 1 history steps):
        num_steps, current_step: the scenarios' step count and last observed step.
        scenario_ids: (S,) ids of the batch's scenarios, in order.
        track_scenario: (N,) int64 scenario of each track (index into ``scenario_ids``).
        track_index: (N,) int32 the parent's track index.
        keys: (N,) uint64 random keys from (seed, scenario_id, track_id) (see ``hashing``).
        type_code: (N,) int16 index of ``object_type`` in ``OBJECT_TYPES`` (``len(OBJECT_TYPES)`` if unknown).
        is_target, is_scored, is_sdc: (N,) bool.
        truth_valid: (N, H) bool truth (``gt_valid`` of a parent split, else the parent's ``valid``).
        base_valid: (N, H) bool what the parent observes.
        valid: (N, H) bool what stays observed (generators clear entries).
        noise: column -> (N, H) int64 noise in units of ``NOISE_QUANTUM[column]``.
        switch_step: (N,) int32 id-switch step, -1 for none.
        track_ids: (N,) the parent's (observed) track ids.
    """

    num_steps: int
    current_step: int
    scenario_ids: list[str]
    track_scenario: IntArray
    track_index: Int32Array
    keys: UInt64Array
    type_code: Int16Array
    is_target: BoolArray
    is_scored: BoolArray
    is_sdc: BoolArray
    truth_valid: BoolArray
    base_valid: BoolArray
    valid: BoolArray
    switch_step: Int32Array
    noise: dict[str, IntArray] = field(default_factory=dict)
    track_ids: pa.Array | None = None

    @property
    def num_tracks(self) -> int:
        """Number of tracks ``N``."""
        return int(self.keys.shape[0])

    @property
    def history_steps(self) -> int:
        """History steps ``H`` (steps ``0..current_step``)."""
        return self.current_step + 1

    def noise_array(self, column: str) -> IntArray:
        """The (N, H) int64 noise accumulator of ``column`` (created as zeros)."""
        if column not in self.noise:
            self.noise[column] = np.zeros((self.num_tracks, self.history_steps), dtype=np.int64)
        return self.noise[column]


@dataclass(frozen=True)
class ScenarioRun:
    """Consecutive scenarios of a part that share ``num_steps`` and ``current_step``, and their agents rows."""

    first: int
    end: int
    num_steps: int
    current_step: int
    row_start: int
    row_stop: int
    scenario_ids: list[str]


def scenario_runs(scenarios: pa.Table, agents: pa.Table, where: str = "") -> list[ScenarioRun]:
    """Split a part into maximal runs of scenarios with equal (num_steps, current_step).

    Raises:
        InputError when ``current_step`` is out of range or the agents row count does not match
        ``num_agents * num_steps`` summed over the scenarios.
    """
    steps = scenarios.column("num_steps").to_numpy(zero_copy_only=False).astype(np.int64)
    current = scenarios.column("current_step").to_numpy(zero_copy_only=False).astype(np.int64)
    num_agents = scenarios.column("num_agents").to_numpy(zero_copy_only=False).astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(num_agents * steps)]).astype(np.int64)
    if offsets[-1] != agents.num_rows:
        raise InputError(
            f"agents has {agents.num_rows} rows but the scenarios table implies {int(offsets[-1])} "
            "(num_agents x num_steps)",
            file=where,
            table="agents",
        )
    if steps.size == 0:
        return []
    bad = np.flatnonzero((current < 0) | (current >= steps))
    if bad.size:
        sid = scenarios.column("scenario_id")[int(bad[0])].as_py()
        raise InputError("current_step is outside 0..num_steps-1", file=where, scenario_id=sid)
    ids = scenarios.column("scenario_id").to_pylist()
    change = np.flatnonzero((np.diff(steps) != 0) | (np.diff(current) != 0)) + 1
    bounds = np.concatenate([[0], change, [steps.size]])
    return [
        ScenarioRun(
            int(a), int(b), int(steps[a]), int(current[a]), int(offsets[a]), int(offsets[b]), ids[a:b]
        )
        for a, b in zip(bounds[:-1], bounds[1:])
    ]


def bool_values(column: pa.ChunkedArray | pa.Array) -> BoolArray:
    """A bool column of R rows as an (R,) bool numpy array, nulls read as ``False``."""
    if column.null_count:
        column = column.fill_null(False)
    return column.to_numpy(zero_copy_only=False)


def take_sorted(column: pa.ChunkedArray | pa.Array, rows: IntArray) -> pa.Array:
    """``column`` at ascending ``rows`` ((M,) int64 row numbers), taken chunk by chunk.

    ``ChunkedArray.take`` first concatenates every chunk, which for a string column costs more than the take.
    """
    if isinstance(column, pa.Array):
        return column.take(pa.array(rows))
    pieces = []
    start = 0
    for chunk in column.chunks:
        stop = start + len(chunk)
        lo, hi = np.searchsorted(rows, [start, stop])
        if hi > lo:
            pieces.append(chunk.take(pa.array(rows[lo:hi] - start)))
        start = stop
    if not pieces:
        return pa.array([], type=column.type)
    return pieces[0] if len(pieces) == 1 else pa.concat_arrays(pieces)


def _first_rows(column: pa.ChunkedArray, num_tracks: int, num_steps: int) -> pa.Array:
    """The column's value on each track's first row."""
    return take_sorted(column, np.arange(num_tracks, dtype=np.int64) * num_steps)


def track_batch(
    agents: pa.Table,
    scenario_ids: list[str],
    num_steps: int,
    current_step: int,
    seed: int,
    *,
    where: str = "",
) -> TrackBatch:
    """Read an agents table (rows of ``scenario_ids``, in contract order) into a :class:`TrackBatch`.

    Raises:
        InputError (naming ``where``) when the rows are not a dense grid in contract order.
    """
    rows = agents.num_rows
    if num_steps <= 0 or rows % num_steps:
        raise InputError(
            f"agents rows ({rows}) are not a whole number of {num_steps}-step tracks", file=where
        )
    num_tracks = rows // num_steps
    if num_tracks and broken_tracks(agents.column("step").to_numpy(), num_steps).any():
        raise InputError(
            "agents rows are not a dense grid ordered by track then step", file=where, table="agents"
        )
    scen_first = _first_rows(agents.column("scenario_id"), num_tracks, num_steps)
    codes = pc.index_in(scen_first, value_set=pa.array(scenario_ids, type=pa.string()))

    def track_error(message: str, track: int) -> InputError:
        return InputError(
            message, file=where, table="agents", scenario_id=scen_first[track].as_py(), row=track * num_steps
        )

    if codes.null_count:
        track = int(np.flatnonzero(codes.is_null().to_numpy(zero_copy_only=False))[0])
        raise track_error("agents rows name a scenario not in the scenarios table", track)
    track_scenario = codes.to_numpy(zero_copy_only=False).astype(np.int64)
    if np.any(np.diff(track_scenario) < 0):
        track = int(np.flatnonzero(np.diff(track_scenario) < 0)[0]) + 1
        raise track_error("agents rows are not grouped by scenario in scenarios order", track)
    track_ids = _first_rows(agents.column("track_id"), num_tracks, num_steps)
    scenario_hashes = hashing.hash_strings(scenario_ids)
    keys = hashing.track_keys(seed, scenario_hashes[track_scenario], hashing.hash_strings(track_ids))
    type_codes = pc.index_in(
        _first_rows(agents.column("object_type"), num_tracks, num_steps), value_set=pa.array(OBJECT_TYPES)
    )
    type_code = type_codes.fill_null(UNKNOWN_TYPE_CODE).to_numpy(zero_copy_only=False).astype(np.int16)
    history = current_step + 1
    base_valid = bool_values(agents.column("valid")).reshape(num_tracks, num_steps)[:, :history]
    if "gt_valid" in agents.column_names:
        truth_valid = bool_values(agents.column("gt_valid")).reshape(num_tracks, num_steps)[:, :history]
    else:
        truth_valid = base_valid
    return TrackBatch(
        num_steps=num_steps,
        current_step=current_step,
        scenario_ids=list(scenario_ids),
        track_scenario=track_scenario,
        track_index=_first_rows(agents.column("track_index"), num_tracks, num_steps)
        .to_numpy(zero_copy_only=False)
        .astype(np.int32),
        keys=keys,
        type_code=type_code,
        is_target=bool_values(_first_rows(agents.column("is_target"), num_tracks, num_steps)),
        is_scored=bool_values(_first_rows(agents.column("is_scored"), num_tracks, num_steps)),
        is_sdc=bool_values(_first_rows(agents.column("is_sdc"), num_tracks, num_steps)),
        truth_valid=np.ascontiguousarray(truth_valid),
        base_valid=np.ascontiguousarray(base_valid),
        valid=base_valid.copy(),
        switch_step=np.full(num_tracks, -1, dtype=np.int32),
        track_ids=track_ids,
    )


def wrap_heading_quanta(quanta: IntArray) -> IntArray:
    """Heading noise (int64 quanta, any shape) reduced to ``-HALF_PERIOD .. HALF_PERIOD`` quanta.

    The reduced noise differs from the drawn one by whole periods (``HEADING_NOISE_PERIOD`` quanta,
    2 pi less 2.3e-4 rad), so a noisy heading differs from the drawn one by under 2.3e-4 rad per period,
    and only where the total heading noise exceeds pi.
    """
    half = np.int64(HEADING_NOISE_HALF_PERIOD)
    return np.mod(quanta + half, np.int64(HEADING_NOISE_PERIOD)) - half
