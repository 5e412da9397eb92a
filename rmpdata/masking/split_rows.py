"""Split agents rows from a corrupted :class:`~rmpdata.masking.batch.TrackBatch`: :func:`split_agents`.

:func:`split_agents` writes the result as rows of ``SPLIT_AGENTS_SCHEMA``: observed ``valid`` and state
columns (masked rows get ``valid = False`` and null states), the truth beside them in ``gt_*``, future rows
exactly as in the parent, and a new short track for every id switch. Columns the split re-derives
(``Rederive``: AV1's derived kinematics, or every source's with ``kinematics = "rederive"``) are computed
again from the observed (noisy) positions of each kept track and each fragment, by :mod:`rmpdata.kinematics`.

Id-switch fragments (the part of a track before its switch step ``s``) become their own tracks:

- ``track_id`` ``<observed track id>~<s>``, ``track_index`` after the scenario's other tracks (in the
  order of the tracks they came from), ``num_steps`` rows like every track;
- ``valid`` and the state columns: what was observed of the agent at steps ``< s``; nothing after;
- ``gt_track_id``: the true agent's id; ``gt_valid``/``gt_x``/... : the true agent's truth at steps
  ``< s`` (the stretch the fragment stands for), ``False``/null from ``s`` on. The truth of later steps
  is on the agent's own rows, so rows with ``gt_track_id == track_id`` reproduce the parent's truth
  exactly, and ``observed - truth`` works on every row;
- ``is_sdc``, ``is_target``, ``is_scored``, ``is_interest``: false; ``difficulty``, ``category``: null;
  ``object_type``, ``source_type``, ``z`` and the box size: the agent's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata import kinematics
from rmpdata.arrays import AnyArray, BoolArray, FloatArray, IntArray
from rmpdata.dataset.schema import SPLIT_AGENTS_SCHEMA
from rmpdata.kinematics import Rederive
from rmpdata.masking.batch import (
    FRAGMENT_SEPARATOR,
    NOISE_QUANTUM,
    STATE_COLUMNS,
    TRUTH_OF,
    TrackBatch,
    bool_values,
    take_sorted,
)


@dataclass(frozen=True)
class SplitLayout:
    """Where the observation of each track ends up (derived from a corrupted batch).

    Attributes:
        kept_valid: (N, H) bool observed history left on the track's own rows.
        fragment_tracks: (F,) int64 tracks whose id switch produced a non-empty fragment.
        fragment_valid: (F, H) bool observed history of each fragment.
    """

    kept_valid: BoolArray
    fragment_tracks: IntArray
    fragment_valid: BoolArray


def split_layout(batch: TrackBatch) -> SplitLayout:
    """Separate each track's observation into the part it keeps and its id-switch fragment."""
    switched = batch.switch_step >= 0
    if not switched.any():
        return SplitLayout(batch.valid, np.zeros(0, np.int64), np.zeros((0, batch.history_steps), bool))
    before = np.arange(batch.history_steps)[None, :] < batch.switch_step[:, None]
    fragment_all = batch.valid & before
    kept = batch.valid & ~before
    tracks = np.flatnonzero(fragment_all.any(axis=1))
    return SplitLayout(kept, tracks, fragment_all[tracks])


def _numpy_dtype(kind: pa.DataType) -> np.dtype:
    return np.dtype(kind.to_pandas_dtype())


def _with_nulls(column: pa.ChunkedArray, keep: BoolArray) -> pa.ChunkedArray:
    """``column`` with the rows where ``keep`` (R,) bool is False made null; value buffers are shared."""
    chunks = []
    start = 0
    for chunk in column.chunks:
        length = len(chunk)
        rows = keep[start : start + length]
        start += length
        if rows.all():
            chunks.append(chunk)
            continue
        offset = chunk.offset
        bits = np.packbits(
            np.concatenate([np.zeros(offset, bool), rows]) if offset else rows, bitorder="little"
        )
        validity, values = chunk.buffers()[:2]
        if validity is not None:
            bits &= np.frombuffer(validity, dtype=np.uint8, count=bits.size)
        chunks.append(
            pa.Array.from_buffers(
                chunk.type, length, [pa.py_buffer(bits), values], null_count=-1, offset=offset
            )
        )
    return pa.chunked_array(chunks, type=column.type)


def _chunk_values(chunk: pa.Array) -> AnyArray:
    """Read-only (len,) view of a fixed-width chunk's values in its own dtype (nulls included, as stored)."""
    return np.frombuffer(chunk.buffers()[1], dtype=_numpy_dtype(chunk.type), count=chunk.offset + len(chunk))[
        chunk.offset :
    ]


def _chunk_validity(chunk: pa.Array) -> BoolArray:
    """(len,) bool validity of a chunk."""
    validity = chunk.buffers()[0]
    if validity is None or chunk.null_count == 0:
        return np.ones(len(chunk), dtype=bool)
    bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), bitorder="little")
    return bits[chunk.offset : chunk.offset + len(chunk)].astype(bool)


def gather(column: pa.ChunkedArray, rows: IntArray) -> tuple[AnyArray, BoolArray]:
    """Values and validity of a fixed-width column at ascending ``rows`` (M,) int64.

    Returns:
        ((M,) values in the column's dtype and units, as stored, also under nulls; (M,) bool validity).
    """
    values = np.empty(rows.size, dtype=_numpy_dtype(column.type))
    valid = np.empty(rows.size, dtype=bool)
    start = 0
    for chunk in column.chunks:
        stop = start + len(chunk)
        lo, hi = np.searchsorted(rows, [start, stop])
        if hi > lo:
            local = rows[lo:hi] - start
            values[lo:hi] = _chunk_values(chunk)[local]
            valid[lo:hi] = _chunk_validity(chunk)[local]
        start = stop
    return values, valid


def _with_noise(
    column: pa.ChunkedArray, q: IntArray, name: str, keep: BoolArray, num_steps: int
) -> pa.ChunkedArray:
    """``column`` plus ``q * quantum`` where ``q`` is not 0 (heading wrapped), rows not in ``keep`` null.

    ``q`` is the (N, H) int64 history noise in units of ``NOISE_QUANTUM[name]`` ([m], [rad], [m/s]); ``keep``
    the (N * num_steps,) bool rows that stay non-null.

    Rows without noise keep their exact bytes (a heading stored as float32(pi), just above pi, is not
    re-wrapped), so a mask file, which records only non-zero noise, rebuilds them the same.
    Works chunk by chunk so the parent's validity bitmaps are combined bitwise, never unpacked.
    """
    history = q.shape[1]
    rows = (np.arange(q.shape[0], dtype=np.int64)[:, None] * num_steps + np.arange(history)[None, :]).ravel()
    noisy_rows = q.ravel() != 0
    rows = rows[noisy_rows]
    offsets = q.ravel()[noisy_rows] * NOISE_QUANTUM[name]
    chunks = []
    start = 0
    for chunk in column.chunks:
        length = len(chunk)
        stop = start + length
        values = _chunk_values(chunk).copy()
        lo, hi = np.searchsorted(rows, [start, stop])
        local = rows[lo:hi] - start
        noisy = values[local].astype(np.float64) + offsets[lo:hi]
        if name == "heading":
            noisy = np.mod(noisy + np.pi, 2.0 * np.pi) - np.pi
        values[local] = noisy.astype(values.dtype)
        bits = np.packbits(keep[start:stop], bitorder="little")
        validity = chunk.buffers()[0]
        if validity is not None and chunk.null_count:
            if chunk.offset % 8:
                bits &= np.packbits(_chunk_validity(chunk), bitorder="little")
            else:
                bits &= np.frombuffer(validity, dtype=np.uint8, count=chunk.offset // 8 + bits.size)[
                    chunk.offset // 8 :
                ]
        chunks.append(
            pa.Array.from_buffers(
                chunk.type, length, [pa.py_buffer(bits), pa.py_buffer(values)], null_count=-1
            )
        )
        start = stop
    return pa.chunked_array(chunks, type=column.type)


def split_agents(
    agents: pa.Table,
    batch: TrackBatch,
    rederive: Rederive | None = None,
    times: FloatArray | None = None,
) -> tuple[pa.Table, SplitLayout]:
    """The split's agents rows for a corrupted batch (see the module docstring for fragments).

    Args:
        agents: the parent's agents rows of the batch (``AGENTS_SCHEMA`` or ``SPLIT_AGENTS_SCHEMA``).
        batch: the corrupted batch read from them.
        rederive: the columns re-derived from the split's observed (noisy) positions by
            :func:`rmpdata.kinematics.derive_kinematics` (history only; each track's kept observation and
            each id-switch fragment on its own), so no dropped or future state reaches an observed one.
            The future rows and ``gt_*`` keep the parent's values.
        times: (S, num_steps) float64 seconds of each batch scenario's steps (needed with ``rederive``).

    Returns:
        (rows in ``SPLIT_AGENTS_SCHEMA`` and contract order, the layout of kept/fragment observations).
    """
    n, t, h = batch.num_tracks, batch.num_steps, batch.history_steps
    layout = split_layout(batch)
    parent_is_split = "gt_valid" in agents.column_names
    valid_full = bool_values(agents.column("valid")).reshape(n, t).copy()
    keep = np.ones((n, t), dtype=bool)
    keep[:, :h] = ~(batch.base_valid & ~layout.kept_valid)
    valid_full[:, :h] = layout.kept_valid
    any_masked = not bool(keep.all())
    keep_flat = keep.ravel()
    schema = SPLIT_AGENTS_SCHEMA
    columns: dict[str, pa.Array | pa.ChunkedArray] = {}
    for name in STATE_COLUMNS:
        column = agents.column(name)
        if name in batch.noise and bool(batch.noise[name].any()):
            columns[name] = _with_noise(column, batch.noise[name], name, keep_flat, t)
        elif any_masked:
            columns[name] = _with_nulls(column, keep_flat)
        else:
            columns[name] = column
    columns["valid"] = pa.array(valid_full.ravel(), type=pa.bool_())
    for truth, source in TRUTH_OF.items():
        columns[truth] = agents.column(truth if parent_is_split else source)
    for f in schema:
        if f.name not in columns:
            columns[f.name] = agents.column(f.name)
    table = pa.Table.from_arrays([columns[f.name] for f in schema], schema=schema)
    if rederive:
        if times is None:
            raise ValueError("re-deriving kinematics needs the scenarios' times")
        table = _with_rederived(table, batch, layout, rederive, times)
    if layout.fragment_tracks.size:
        table = _with_fragments(table, agents, batch, layout, rederive, times)
    return table, layout


def _history_positions(
    table: pa.Table, rows: IntArray, count: int, num_steps: int, history: int
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """(count, H) float64 x, y [m] (as stored, also under nulls) and bool both-present, at ``rows``.

    ``rows`` is (count * num_steps,) int64: whole tracks in ascending order.
    """
    x, x_valid = gather(table.column("x"), rows)
    y, y_valid = gather(table.column("y"), rows)

    def grid(values: AnyArray) -> AnyArray:
        return values.reshape(count, num_steps)[:, :history]

    return grid(x).astype(np.float64), grid(y).astype(np.float64), grid(x_valid & y_valid)


def _with_rederived(
    table: pa.Table, batch: TrackBatch, layout: SplitLayout, rederive: Rederive, times: FloatArray
) -> pa.Table:
    """``table`` with the history of ``rederive.columns`` derived from the kept observed positions.

    ``times`` is (S, num_steps) float64 [s], the steps' times of each batch scenario.
    """
    n, t, h = batch.num_tracks, batch.num_steps, batch.history_steps
    rows = np.arange(n * t, dtype=np.int64)
    x, y, present = _history_positions(table, rows, n, t, h)
    observed = layout.kept_valid & present
    derived = kinematics.derive_history_grid(
        x, y, times[batch.track_scenario][:, :h], observed, rederive.heading_min_speed
    )
    for name in rederive.columns:
        kind = table.schema.field(name).type
        values, valid = gather(table.column(name), rows)  # the future keeps the parent's values
        values = values.reshape(n, t).copy()
        valid = valid.reshape(n, t).copy()
        if name == "heading":
            values[:, :h], valid[:, :h] = kinematics.heading_values(derived[name], observed)
        else:
            values[:, :h], valid[:, :h] = kinematics.float_values(derived[name], observed, kind)
        index = table.schema.get_field_index(name)
        table = table.set_column(index, name, pa.array(values.ravel(), type=kind, mask=~valid.ravel()))
    return table


def _with_fragments(
    table: pa.Table,
    agents: pa.Table,
    batch: TrackBatch,
    layout: SplitLayout,
    rederive: Rederive | None = None,
    times: FloatArray | None = None,
) -> pa.Table:
    """Append the id-switch fragments as new tracks, each after its scenario's tracks.

    With ``rederive``, a fragment's re-derived columns come from its own observed positions only.
    """
    t, h = batch.num_steps, batch.history_steps
    tracks = layout.fragment_tracks
    count = tracks.size
    rows = (tracks[:, None] * t + np.arange(t)[None, :]).ravel()
    frag_valid = np.zeros((count, t), dtype=bool)
    frag_valid[:, :h] = layout.fragment_valid
    frag_valid_flat = frag_valid.ravel()
    switch = batch.switch_step[tracks].astype(np.int64)
    covered = (np.arange(t)[None, :] < switch[:, None]).ravel()  # steps the fragment stands for
    schema = SPLIT_AGENTS_SCHEMA
    cols: dict[str, pa.Array] = {}
    for name in STATE_COLUMNS:
        # The observed (noisy) values sit in the split column's buffers, also where it is now null.
        values, _ = gather(table.column(name), rows)
        _, parent_valid = gather(agents.column(name), rows)
        cols[name] = pa.array(values, type=schema.field(name).type, mask=~(frag_valid_flat & parent_valid))
    if rederive and times is not None:
        # The fragment's (noisy) positions sit in the split's buffers under its nulls; the parent
        # says whether they exist.
        x, y, _ = _history_positions(table, rows, count, t, h)
        _, _, present = _history_positions(agents, rows, count, t, h)
        observed = layout.fragment_valid & present
        derived = kinematics.derive_history_grid(
            x, y, times[batch.track_scenario[tracks]][:, :h], observed, rederive.heading_min_speed
        )
        for name in rederive.columns:
            full = np.full((count, t), np.nan)
            full[:, :h] = derived[name]
            keep = np.zeros((count, t), dtype=bool)
            keep[:, :h] = observed
            cols[name] = kinematics.column_array(name, full.ravel(), keep.ravel(), schema.field(name).type)
    cols["valid"] = pa.array(frag_valid_flat, type=pa.bool_())
    # New ids: "<observed id>~<switch step>", vectorised.
    source_ids = take_sorted(table.column("track_id"), tracks * t)
    new_ids = pc.binary_join_element_wise(
        source_ids, pc.cast(pa.array(switch), pa.string()), FRAGMENT_SEPARATOR
    )
    cols["track_id"] = new_ids.take(pa.array(np.repeat(np.arange(count), t)))
    per_scenario = np.bincount(batch.track_scenario, minlength=len(batch.scenario_ids))
    frag_scenario = batch.track_scenario[tracks]
    rank = np.arange(count) - np.searchsorted(frag_scenario, frag_scenario, side="left")
    new_index = per_scenario[frag_scenario] + rank
    cols["track_index"] = pa.array(np.repeat(new_index, t).astype(np.int32))
    for name in ("is_sdc", "is_target", "is_scored", "is_interest"):
        cols[name] = pa.array(np.zeros(count * t, dtype=bool))
    for name in ("difficulty", "category"):
        cols[name] = pa.nulls(count * t, type=schema.field(name).type)
    truth_valid = bool_values(take_sorted(table.column("gt_valid"), rows)) & covered
    cols["gt_valid"] = pa.array(truth_valid, type=pa.bool_())
    for name in ("gt_x", "gt_y", "gt_heading", "gt_vx", "gt_vy"):
        values, truth_valid_column = gather(table.column(name), rows)
        cols[name] = pa.array(
            values,
            type=schema.field(name).type,
            mask=~(covered & truth_valid_column),
        )
    for f in schema:
        if f.name not in cols:
            cols[f.name] = take_sorted(table.column(f.name), rows)
    fragment_table = pa.Table.from_arrays([cols[f.name] for f in schema], schema=schema)
    # Contract order: each scenario's fragments right after its own tracks (zero-copy slices).
    track_end = np.cumsum(per_scenario) * t
    frag_start = np.searchsorted(frag_scenario, np.arange(len(batch.scenario_ids) + 1), side="left") * t
    pieces = []
    position = 0
    for scenario in np.unique(frag_scenario):  # scenarios with fragments (at most a part's scenarios)
        end = int(track_end[scenario])
        pieces.append(table.slice(position, end - position))
        pieces.append(
            fragment_table.slice(
                int(frag_start[scenario]), int(frag_start[scenario + 1] - frag_start[scenario])
            )
        )
        position = end
    pieces.append(table.slice(position))
    return pa.concat_tables(pieces)


def fragment_counts(batch: TrackBatch, layout: SplitLayout) -> IntArray:
    """(S,) int64 number of fragment tracks added to each scenario of the batch."""
    return np.bincount(batch.track_scenario[layout.fragment_tracks], minlength=len(batch.scenario_ids))
