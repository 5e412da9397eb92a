"""Relative motion of one scene, in memory: the config, nearest segments, per-step features, table rows.

The per-step features are those of the nearest segments in an agent's frame
(:func:`scene_relative_motion`); the rows are those of the ``relative_motion`` table.

The definitions (frames, units, validity) are in :mod:`rmpdata.features.relative`, which re-exports this
module's public names; parts and the dataset-level stage are there too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import (
    AnyArray,
    BoolArray,
    Float32Array,
    FloatArray,
    Int32Array,
    IntArray,
    ObjectArray,
    UInt8Array,
)
from rmpdata.dataset import (
    schema,
)
from rmpdata.dataset.grid import AgentGrid, agent_grid
from rmpdata.dataset.schema import AGENT_KEY_COLUMNS, AGENT_SETS, AgentSet
from rmpdata.errors import InputError, RmpdataError
from rmpdata.features import kernels
from rmpdata.features.segments import (
    MapSegments,
    SegmentConfig,
    scenario_codes,
    segment_map,
)

TABLE = "relative_motion"
#: Which agents get features: the prediction targets, the scored agents, or every track.
#: Bound on the elements of one (agents, K, T) working array, so ``k=all`` on big scenes stays in memory.
MAX_CHUNK_ELEMENTS = 2_000_000

_AGENT_COLUMNS = (*AGENT_KEY_COLUMNS, "valid", "x", "y", "heading", "is_target", "is_scored")
_MAP_COLUMNS = (
    "scenario_id",
    "polyline_id",
    "polyline_index",
    "point_index",
    "x",
    "y",
    "polyline_type",
)
_SCENARIO_COLUMNS = ("scenario_id", "num_steps", "current_step")


@dataclass(frozen=True)
class RelativeMotionConfig:
    """What to compute.

    Attributes:
        k: number of nearest segments per agent; ``None`` means every segment of the scenario. A scene
            with fewer segments gives all of them.
        agents: ``targets`` (``is_target``), ``scored`` (``is_scored``) or ``all`` tracks.
        segments: how polylines are cut into segments.
    """

    k: int | None = 256
    agents: str = "targets"
    segments: SegmentConfig = field(default_factory=SegmentConfig)

    def __post_init__(self) -> None:
        if self.k is not None and (int(self.k) != self.k or self.k < 1):
            raise ValueError(f"k must be a positive integer or None (all segments), got {self.k!r}")
        if self.agents not in AGENT_SETS:
            raise ValueError(f"agents must be one of {', '.join(AGENT_SETS)}, got {self.agents!r}")

    def as_dict(self) -> dict[str, Any]:
        """JSON-able form (recorded in the manifest)."""
        return {
            "k": "all" if self.k is None else int(self.k),
            "agents": self.agents,
            "segments": self.segments.as_dict(),
        }

    @classmethod
    def from_dict(cls, value: Mapping[str, Any]) -> RelativeMotionConfig:
        """Inverse of :meth:`as_dict`."""
        return cls(
            k=parse_k(value.get("k", 256)),
            agents=str(value.get("agents", "targets")),
            segments=SegmentConfig(**dict(value.get("segments", {}))),
        )


def parse_k(value: int | str | None) -> int | None:
    """``"all"`` or ``None`` -> ``None``; otherwise a positive integer."""
    if value is None or (isinstance(value, str) and value.strip().lower() == "all"):
        return None
    k = int(value)
    if k < 1:
        raise ValueError(f"k must be >= 1 or 'all', got {value!r}")
    return k


@dataclass(frozen=True)
class RelativeMotion:
    """Relative-motion features of ``A`` agents of one scenario, ``K`` segments, ``T = current_step + 1`` steps.

    Agents are in ``track_index`` order. Segment ``rank`` r of agent a is ``segment_index[a, r]`` (index
    into the scenario's :class:`~rmpdata.features.segments.MapSegments`, nearest first).

    Attributes:
        scenario_id: the scenario.
        current_step: the last observed step; steps are ``0..current_step``.
        track_index: (A,) int32.
        track_id: (A,) object (str).
        has_reference: (A,) bool False for an agent never observed at or before ``current_step`` (all its
            values are NaN and its segment choice is meaningless).
        reference_step: (A,) int32 the step of the reference position (0 where ``has_reference`` is False).
        segment_index: (A, K) int32 segments, nearest first.
        polyline_index: (A, K) int32 their source polylines.
        step_valid: (A, T) bool the agent was observed at the step (valid, finite x, y, heading).
        dx, dy: (A, K, T) float32 segment centre in the agent frame, metres; NaN where not valid.
        distance: (A, K, T) float32 metres; NaN where not valid.
        rel_orientation: (A, K, T) float32 radians in [-pi, pi); NaN where not valid or the segment has
            no direction.
    """

    scenario_id: str
    current_step: int
    track_index: Int32Array
    track_id: ObjectArray
    has_reference: BoolArray
    reference_step: Int32Array
    segment_index: Int32Array
    polyline_index: Int32Array
    step_valid: BoolArray
    dx: Float32Array
    dy: Float32Array
    distance: Float32Array
    rel_orientation: Float32Array

    @property
    def num_agents(self) -> int:
        """A, the number of selected agents."""
        return int(self.track_index.shape[0])

    @property
    def k(self) -> int:
        """K, the number of nearest-segment ranks per agent."""
        return int(self.segment_index.shape[1])

    @property
    def valid(self) -> BoolArray:
        """(A, K, T) bool validity of every feature row (a read-only broadcast view)."""
        valid = self.step_valid & self.has_reference[:, None]
        return np.broadcast_to(valid[:, None, :], self.dx.shape)

    def features(self) -> Float32Array:
        """(A, K, T, 4) float32 ``[dx, dy, distance, rel_orientation]`` (NaN where invalid; mask with ``valid``)."""
        return np.stack([self.dx, self.dy, self.distance, self.rel_orientation], axis=-1)

    def to_table(self) -> pa.Table:
        """The rows in the ``relative_motion`` schema: agents by ``track_id``, then rank, then step.

        Agents without a reference position have no rows.
        """
        keep = np.flatnonzero(self.has_reference) if self.k else np.zeros(0, dtype=np.int64)
        scenario = np.zeros(keep.size, dtype=np.int64)
        keep = keep[_table_order(self.track_id[keep], self.track_index[keep], scenario)]
        return _rows_table(
            [self.scenario_id],
            scenario,
            self.track_id[keep],
            self.segment_index[keep],
            self.polyline_index[keep],
            np.ones((keep.size, self.k), dtype=bool),
            self.step_valid[keep],
            [getattr(self, name)[keep] for name in ("dx", "dy", "distance", "rel_orientation")],
        )


def _to_float32_wrapped(angle: FloatArray) -> Float32Array:
    """float32 radians in [-pi, pi) of float64 ``angle`` radians already in [-pi, pi) (any shape)."""
    # Rounding can land on float32(pi) (or, in float32 arithmetic, just above -pi's bound); keep [-pi, pi).
    out = angle.astype(np.float32, copy=False)
    return np.where(
        out >= np.float32(np.pi), out - np.float32(2 * np.pi), np.maximum(out, -np.float32(np.pi))
    )


def _wrap_to_pi(angle: FloatArray) -> FloatArray:
    """float64 radians (any finite value, any shape) wrapped to [-pi, pi)."""
    wrapped = np.mod(angle + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped >= np.pi, wrapped - 2 * np.pi, wrapped)


def nearest_segments(squared_distance: FloatArray, k: int) -> IntArray:
    """The ``k`` nearest segments per agent, nearest first; equal distances keep segment order.

    Args:
        squared_distance: (A, S) float64 (``inf`` for a segment an agent may not pick).
        k: 1..S.

    Returns:
        (A, k) int64 segment positions. Identical to the first ``k`` columns of a stable argsort, but
        partitions first (O(S) instead of O(S log S)) when no tie straddles the k-th distance.
    """
    num_agents, num_segments = squared_distance.shape
    if k >= num_segments:
        return np.argsort(squared_distance, axis=1, kind="stable")
    rows = np.arange(num_agents)[:, None]
    chosen = np.argpartition(squared_distance, k - 1, axis=1)[:, :k]
    chosen.sort(axis=1)  # segment order, so that the stable sort below breaks distance ties by index
    chosen_distance = squared_distance[rows, chosen]
    nearest = chosen[rows, np.argsort(chosen_distance, axis=1, kind="stable")]
    # A tie at the k-th distance could have been broken either way by the partition: sort those rows fully.
    kth = chosen_distance.max(axis=1, keepdims=True)
    straddles = (squared_distance <= kth).sum(axis=1) != k
    if straddles.any():
        nearest[straddles] = np.argsort(squared_distance[straddles], axis=1, kind="stable")[:, :k]
    return nearest


def _squared_distances(
    centres: FloatArray, reference: FloatArray, first: IntArray, count: IntArray, width: int
) -> FloatArray:
    """(A, width) float64 squared distances (metres^2) from each agent to its candidate segments.

    Args:
        centres: (S, 2) segment centres, metres.
        reference: (A, 2) each agent's reference position, metres.
        first: (A,) first candidate segment of each agent.
        count: (A,) candidates of each agent (``first[a] .. first[a] + count[a] - 1``).
        width: columns of the result; ``inf`` past ``count[a]``.
    """
    out = np.empty((reference.shape[0], width))
    if kernels.fast is not None:
        kernels.fast.squared_distances(
            reference.shape[0],
            centres.shape[0],
            width,
            np.ascontiguousarray(centres, dtype=np.float64),
            np.ascontiguousarray(reference, dtype=np.float64),
            np.ascontiguousarray(first, dtype=np.int64),
            np.ascontiguousarray(count, dtype=np.int64),
            out,
        )
        return out
    columns = np.arange(width)
    candidate_ok = columns[None, :] < count[:, None]
    candidate = np.where(candidate_ok, first[:, None] + columns[None, :], 0)
    offset_x = centres[candidate, 0] - reference[:, 0, None]
    offset_y = centres[candidate, 1] - reference[:, 1, None]
    np.copyto(out, np.where(candidate_ok, offset_x * offset_x + offset_y * offset_y, np.inf))
    return out


def _element_features_numpy(
    centre_x: Float32Array,
    centre_y: Float32Array,
    direction: FloatArray,
    flags: AnyArray,
    local_x: Float32Array,
    local_y: Float32Array,
    cos_h: Float32Array,
    sin_h: Float32Array,
    heading: FloatArray,
    step_valid: UInt8Array,
    out: tuple[Float32Array, ...],
) -> None:
    """The (agent, rank, step) block of :func:`relative_features` (see ``features`` in _kernels.c)."""
    dx, dy, distance, rel_orientation = out
    rel_x = centre_x[:, :, None] - local_x[:, None, :]
    rel_y = centre_y[:, :, None] - local_y[:, None, :]
    c, s = cos_h[:, None, :], sin_h[:, None, :]
    np.add(c * rel_x, s * rel_y, out=dx)
    np.subtract(c * rel_y, s * rel_x, out=dy)
    np.sqrt(rel_x * rel_x + rel_y * rel_y, out=distance)
    # Both angles are in [-pi, pi): one turn at most brings the difference back into it.
    diff = direction[:, :, None] - heading[:, None, :]
    diff = np.where(diff >= np.pi, diff - 2 * np.pi, np.where(diff < -np.pi, diff + 2 * np.pi, diff))
    rel_orientation[...] = _to_float32_wrapped(diff)
    nan32 = np.float32(np.nan)
    invalid = ~(((flags & 1) != 0)[:, :, None] & (step_valid != 0)[:, None, :])
    for values in out:
        np.copyto(values, nan32, where=invalid)
    np.copyto(rel_orientation, nan32, where=((flags & 2) == 0)[:, :, None])


def relative_features(
    positions: FloatArray,
    headings: FloatArray,
    observed: BoolArray,
    centres: FloatArray,
    directions: FloatArray,
    has_direction: BoolArray,
    k: int | None,
    segment_ranges: IntArray | None = None,
) -> dict[str, AnyArray]:
    """The numeric core: nearest segments and their relative motion, vectorised over agents, segments, steps.

    Args:
        positions: (A, T, 2) float64 agent (x, y) at steps 0..T-1, world frame, metres (NaN allowed where
            not observed).
        headings: (A, T) float64 radians.
        observed: (A, T) bool the state at the step is observed (only those steps are used).
        centres: (S, 2) float64 segment centres, world frame, metres.
        directions: (S,) float64 segment directions, radians in [-pi, pi).
        has_direction: (S,) bool.
        k: number of nearest segments (``None``: all of an agent's candidates).
        segment_ranges: (A, 2) int64 ``[start, stop)`` of the segments each agent picks from (agents of a
            batch of scenarios share one ``centres`` array); default: all ``S`` for every agent.

    Returns:
        dict with ``has_reference`` (A,) bool, ``reference_step`` (A,) int32, ``segment`` (A, K) int64
        (position in ``centres``, nearest first; -1 past the agent's candidates), ``exists`` (A, K) bool
        (the rank exists: ``K = min(k, most candidates)`` and an agent with fewer candidates has fewer
        ranks), ``step_valid`` (A, T) bool and ``dx``, ``dy``, ``distance``, ``rel_orientation`` (A, K, T)
        float32 (NaN where not valid or the rank does not exist).
    """
    num_agents, num_steps = observed.shape
    num_segments = centres.shape[0]
    if segment_ranges is None:
        first = np.zeros(num_agents, dtype=np.int64)
        count = np.full(num_agents, num_segments, dtype=np.int64)
    else:
        ranges = np.asarray(segment_ranges, dtype=np.int64).reshape(num_agents, 2)
        first, count = ranges[:, 0], ranges[:, 1] - ranges[:, 0]
    widest = int(count.max()) if num_agents else 0
    kk = widest if k is None else min(int(k), widest)
    finite_position = np.isfinite(positions).all(axis=-1)
    has_position = observed & finite_position
    step_valid = has_position & np.isfinite(headings)
    has_reference = np.asarray(has_position.any(axis=1))  # (A,) bool; asarray only narrows the type
    reference_step = np.where(has_reference, num_steps - 1 - np.argmax(has_position[:, ::-1], axis=1), 0)
    reference = positions[np.arange(num_agents), reference_step]
    reference = np.where(has_reference[:, None], reference, 0.0)

    shape = (num_agents, kk, num_steps)
    out = tuple(np.empty(shape, dtype=np.float32) for _ in range(4))  # every element is written below
    segment = np.full((num_agents, kk), -1, dtype=np.int64)
    exists = np.zeros((num_agents, kk), dtype=bool)
    if kk and num_agents:
        chunk = max(1, MAX_CHUNK_ELEMENTS // max(1, kk * num_steps, widest))
        # Work in float32 around each agent's reference position: centring in float64 first keeps
        # city-scale coordinates exact, and the outputs are float32 anyway.
        local = np.where(step_valid[..., None], positions - reference[:, None, :], 0.0).astype(np.float32)
        local_x, local_y = np.ascontiguousarray(local[..., 0]), np.ascontiguousarray(local[..., 1])
        heading = np.where(step_valid, headings, 0.0)
        heading32 = heading.astype(np.float32)
        cos_h, sin_h = np.cos(heading32), np.sin(heading32)
        heading_wrapped = _wrap_to_pi(heading)
        valid_u8 = step_valid.view(np.uint8)
        for a0 in range(0, num_agents, chunk):  # loop over agent chunks only (bounded memory)
            a1 = min(num_agents, a0 + chunk)
            squared = _squared_distances(centres, reference[a0:a1], first[a0:a1], count[a0:a1], widest)
            nearest = nearest_segments(squared, kk)
            ok = nearest < count[a0:a1, None]
            chosen = np.where(ok, first[a0:a1, None] + nearest, 0)
            segment[a0:a1] = np.where(ok, chosen, -1)
            exists[a0:a1] = ok
            flags = ok.view(np.uint8) | ((has_direction[chosen] & ok).view(np.uint8) << 1)
            args = (
                (centres[chosen, 0] - reference[a0:a1, 0, None]).astype(np.float32),
                (centres[chosen, 1] - reference[a0:a1, 1, None]).astype(np.float32),
                np.ascontiguousarray(directions[chosen], dtype=np.float64),
                flags,
                local_x[a0:a1],
                local_y[a0:a1],
                cos_h[a0:a1],
                sin_h[a0:a1],
                heading_wrapped[a0:a1],
                valid_u8[a0:a1],
            )
            block = tuple(values[a0:a1] for values in out)
            if kernels.fast is not None:
                kernels.fast.features(a1 - a0, kk, num_steps, *args, *block)
            else:
                _element_features_numpy(*args, block)
    return {
        "dx": out[0],
        "dy": out[1],
        "distance": out[2],
        "rel_orientation": out[3],
        "segment": segment,
        "exists": exists,
        "step_valid": step_valid,
        "has_reference": has_reference,
        "reference_step": reference_step.astype(np.int32),
    }


def _select_tracks(is_target: npt.ArrayLike, is_scored: npt.ArrayLike, agents: str) -> IntArray:
    """Rows ``(n,) int64`` of the agents in the set ``agents`` (an :class:`AgentSet` value), from ``(N,)`` bool flags."""
    return np.flatnonzero(AgentSet(agents).select(np.asarray(is_target), np.asarray(is_scored)))


def scene_relative_motion(
    agents: pa.Table | pl.DataFrame,
    map_segments: MapSegments | pa.Table | pl.DataFrame,
    *,
    current_step: int,
    config: RelativeMotionConfig | None = None,
    num_steps: int | None = None,
) -> RelativeMotion:
    """Relative-motion features of one scenario, in memory.

    Args:
        agents: the scenario's agents rows (dense grid in contract order; a split's agents table works
            the same: its ``gt_*`` columns are ignored).
        map_segments: the scenario's map rows, or their :class:`MapSegments` (from :func:`segment_map`;
            may hold several scenarios, then this scenario's are used).
        current_step: the scenario's last observed step.
        config: k, agent set and segmentation (the segmentation is used only when a map table is given).
        num_steps: steps per track (default: inferred from the ``step`` column).

    Returns:
        :class:`RelativeMotion` for the selected agents.

    Raises:
        InputError: the agents are not one scenario's dense grid, or ``current_step`` is out of range.
    """
    config = config or RelativeMotionConfig()
    table = agents.to_arrow() if isinstance(agents, pl.DataFrame) else agents
    missing = [c for c in _AGENT_COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(f"agents table lacks column(s) {', '.join(missing)}", table="agents")
    scenario_ids, _ = scenario_codes(table.column("scenario_id"), table="agents")
    if len(scenario_ids) != 1:
        raise InputError(f"expected the agents of one scenario, got {len(scenario_ids)}", table="agents")
    scenario_id = scenario_ids[0]
    if isinstance(map_segments, MapSegments):
        segments = map_segments
        if len(segments.scenario_ids) != 1 or segments.scenario_ids[0] != scenario_id:
            if scenario_id not in segments.scenario_ids:
                raise InputError(
                    "map segments do not cover this scenario", scenario_id=scenario_id, table="map"
                )
            segments = segments.scenario(segments.scenario_ids.index(scenario_id))
    else:
        segments = segment_map(map_segments, config.segments, scenario_ids=(scenario_id,))
    grid = _grid(table, num_steps, scenario_id)
    chosen = _chosen_tracks(grid.columns, grid.num_steps, scenario_id, current_step, config)
    steps = slice(0, current_step + 1)
    positions = np.stack([grid.columns["x"][chosen, steps], grid.columns["y"][chosen, steps]], axis=-1)
    raw = relative_features(
        positions.astype(np.float64),
        grid.columns["heading"][chosen, steps].astype(np.float64),
        grid.columns["valid"][chosen, steps].astype(bool),
        segments.centre,
        segments.direction,
        segments.has_direction,
        config.k,
    )
    segment = np.maximum(raw["segment"], 0)
    return RelativeMotion(
        scenario_id=scenario_id,
        current_step=int(current_step),
        track_index=chosen.astype(np.int32),
        track_id=_take_track_ids(table.column("track_id"), chosen.astype(np.int64) * grid.num_steps),
        has_reference=raw["has_reference"],
        reference_step=raw["reference_step"],
        segment_index=segments.segment_index[segment].astype(np.int32),
        polyline_index=segments.polyline_index[segment].astype(np.int32),
        step_valid=raw["step_valid"],
        dx=raw["dx"],
        dy=raw["dy"],
        distance=raw["distance"],
        rel_orientation=raw["rel_orientation"],
    )


_GRID_COLUMNS = ("track_index", "valid", "x", "y", "heading", "is_target", "is_scored")


def _grid(
    table: pa.Table, num_steps: int | None, scenario_id: str | None, codes: Int32Array | None = None
) -> AgentGrid:
    """The (tracks, steps) arrays relative motion reads; only observed columns, never ``gt_*``.

    ``codes``: the rows' (M,) int32 scenario codes when the caller has them (:func:`scenario_codes`).
    """
    # The grid only needs to know where scenarios change: integer codes, not the id strings.
    if codes is None:
        _, codes = scenario_codes(table.column("scenario_id"), table="agents")
    table = pa.table(
        {"scenario_id": codes, **{name: table.column(name) for name in ("step", *_GRID_COLUMNS)}}
    )
    try:
        return agent_grid(table, _GRID_COLUMNS, num_steps)
    except RmpdataError as exc:
        raise InputError(str(exc), table="agents", scenario_id=scenario_id) from exc


def _take_track_ids(track_ids: pa.ChunkedArray, rows: IntArray) -> ObjectArray:
    """(A,) object (str) ``track_id`` of the given (A,) int64 agents rows."""
    taken = pc.take(track_ids, pa.array(rows)).combine_chunks()
    if pa.types.is_dictionary(taken.type):
        taken = taken.cast(pa.string())
    return np.asarray(taken.to_numpy(zero_copy_only=False), dtype=object)


def _chosen_tracks(
    columns: Mapping[str, AnyArray],
    num_steps: int,
    scenario_id: str,
    current_step: int,
    config: RelativeMotionConfig,
) -> IntArray:
    """Track positions, (A,) int64 rows of the (N, num_steps) grid ``columns``, of the selected agents of one scenario."""
    if not 0 <= current_step < num_steps:
        raise InputError(
            f"current_step {current_step} is not in 0..{num_steps - 1}",
            table="scenarios",
            scenario_id=scenario_id,
        )
    num_tracks = columns["valid"].shape[0]
    if not np.array_equal(columns["track_index"][:, 0], np.arange(num_tracks)):
        raise InputError("track_index is not 0..N-1 in row order", table="agents", scenario_id=scenario_id)
    return _select_tracks(columns["is_target"].any(axis=1), columns["is_scored"].any(axis=1), config.agents)


def _float_column(values: Float32Array, validity: pa.Array | None) -> pa.Array:
    """A float32 column over (R,) ``values`` (no copy); null where ``validity`` is False (or, without it, NaN)."""
    if validity is None:
        return pa.array(values, type=pa.float32(), mask=np.isnan(values))
    # A boolean array's bits are exactly a validity bitmap.
    return pa.Array.from_buffers(pa.float32(), values.size, [validity.buffers()[1], pa.py_buffer(values)])


def _string_runs_column(values: Sequence[str], counts: IntArray) -> pa.Array:
    """A string column holding ``values[i]`` ``counts[i]`` ((N,) int64) times in a row, in order."""
    keep = counts > 0
    ends = np.cumsum(counts[keep])
    runs = pa.RunEndEncodedArray.from_arrays(
        pa.array(ends, type=pa.int64()), pa.array([v for v, k in zip(values, keep) if k], type=pa.string())
    )
    return pc.run_end_decode(runs)


def _rows_table(
    scenario_ids: Sequence[str],
    agent_scenario: IntArray,
    track_ids: ObjectArray,
    segment_index: Int32Array,
    polyline_index: Int32Array,
    exists: BoolArray,
    step_valid: BoolArray,
    values: Sequence[Float32Array],
) -> pa.Table:
    """The ``relative_motion`` rows of ``N`` agents already in table order.

    Args:
        scenario_ids: the batch's scenario ids.
        agent_scenario: (N,) int64 position of each agent's scenario in ``scenario_ids``.
        track_ids: (N,) object (str).
        segment_index: (N, K) int32 segment of each rank.
        polyline_index: (N, K) int32 its source polyline.
        exists: (N, K) bool the rank exists (a prefix of each row).
        step_valid: (N, T) bool.
        values: dx, dy, distance, rel_orientation, each (N, K, T) float32.
    """
    num_agents, num_k = exists.shape
    num_t = step_valid.shape[1]
    if exists.all():  # the usual case: every agent has K ranks, the rows are the arrays as they lie
        pairs_agent = np.repeat(np.arange(num_agents, dtype=np.int32), num_k)
        pairs_rank = np.tile(np.arange(num_k, dtype=np.int32), num_agents)
        flat = [np.ascontiguousarray(v).reshape(-1) for v in values]
        pair_segment, pair_polyline = segment_index.reshape(-1), polyline_index.reshape(-1)
    else:
        pairs_agent, pairs_rank = (a.astype(np.int32) for a in np.nonzero(exists))
        flat = [v[exists].reshape(-1) for v in values]
        pair_segment, pair_polyline = segment_index[exists], polyline_index[exists]
    num_rows = pairs_agent.size * num_t
    if num_rows == 0:
        return schema.empty_table(TABLE)
    valid = pa.array(step_valid[pairs_agent].reshape(-1), type=pa.bool_())
    # The id columns are long runs of few values: decoded from run-end encodings (a memcpy per run).
    rows_per_agent = np.bincount(pairs_agent, minlength=num_agents) * num_t
    rows_per_scenario = np.bincount(agent_scenario, weights=rows_per_agent, minlength=len(scenario_ids))
    scenario_column = _string_runs_column(list(scenario_ids), rows_per_scenario.astype(np.int64))
    track_column = _string_runs_column([str(t) for t in track_ids], rows_per_agent)
    columns = {
        "scenario_id": scenario_column,
        "track_id": track_column,
        "rank": pa.array(np.repeat(pairs_rank, num_t), type=pa.int32()),
        "segment_index": pa.array(np.repeat(pair_segment.astype(np.int32), num_t), type=pa.int32()),
        "polyline_index": pa.array(np.repeat(pair_polyline.astype(np.int32), num_t), type=pa.int32()),
        "step": pa.array(np.tile(np.arange(num_t, dtype=np.int32), pairs_agent.size), type=pa.int32()),
        "valid": valid,
        "dx": _float_column(flat[0], valid),
        "dy": _float_column(flat[1], valid),
        "distance": _float_column(flat[2], valid),
        "rel_orientation": _float_column(flat[3], None),
    }
    return pa.Table.from_pydict(columns, schema=schema.RELATIVE_MOTION_SCHEMA)


def _table_order(track_ids: ObjectArray, track_index: Int32Array, agent_scenario: IntArray) -> IntArray:
    """Positions of agents in table order: by scenario, then ``track_id``, ties (never expected) by index.

    All arguments are (A,) per agent (str ids, int32 track index, int64 scenario position); returns (A,) int64.
    """
    return np.lexsort((track_index, track_ids.astype(str), agent_scenario))
