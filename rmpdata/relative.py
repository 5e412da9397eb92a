"""Relative-motion features: how the nearby map segments move in an agent's frame over its history.

RMP-YOLO feeds its encoder, beside agents and map polylines, the relative movement between the selected
agent and each road segment over the past steps, a tensor of shape ``(K, T, F)``. For every selected
agent and every history step ``t = 0..current_step``, and for the ``K`` map segments
(:mod:`rmpdata.segments`) nearest to the agent's reference position, this module computes:

- ``dx, dy``: the segment centre in the agent's frame at ``t`` (origin at the agent's position at ``t``,
  x axis along its heading at ``t``), metres;
- ``distance``: ``hypot(dx, dy)``, metres;
- ``rel_orientation``: segment direction minus agent heading at ``t``, radians wrapped to [-pi, pi)
  (null/NaN for a segment without a direction: single points such as stop signs);
- ``valid``: the agent was observed at ``t`` (its ``valid`` flag, with finite x, y and heading); the
  values of an invalid step are null/NaN.

The reference position is the agent's *last observed* position at or before ``current_step``; the
segments are ranked by the distance of their centre to it (ties: lower segment index first). Only the
observed columns (``valid``, ``x``, ``y``, ``heading``) are read, never the ``gt_*`` columns of a split,
so under masking the features reflect only what a perception stack would have delivered. An agent never
observed at or before ``current_step`` has no reference: it gets no rows, and the dataset-level function
records it in the manifest.

Two entry points: :func:`scene_relative_motion` computes one scenario in memory (the trainer uses it on
the fly); :func:`compute_relative_motion` writes the ``relative_motion`` table into a dataset directory
(same parts, atomically, manifest updated), also as ``rmpdata relative DATASET``.
"""

from __future__ import annotations

import multiprocessing
import time
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from tqdm.auto import tqdm

from rmpdata import schema
from rmpdata.dataset import (
    Dataset,
    add_table,
    open_dataset,
    verify_part_record,
)
from rmpdata.errors import InputError, RmpdataError
from rmpdata.grid import AgentGrid, agent_grid
from rmpdata.segments import MapSegments, SegmentConfig, scenario_codes, segment_config_for, segment_map
from rmpdata.stage import show_progress

TABLE = "relative_motion"
#: Which agents get features: the prediction targets, the scored agents, or every track.
AGENT_SETS: tuple[str, ...] = ("targets", "scored", "all")
#: Bound on the elements of one (agents, K, T) working array, so ``k=all`` on big scenes stays in memory.
MAX_CHUNK_ELEMENTS = 2_000_000

_AGENT_COLUMNS = (
    "scenario_id",
    "track_id",
    "track_index",
    "step",
    "valid",
    "x",
    "y",
    "heading",
    "is_target",
    "is_scored",
)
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
    into the scenario's :class:`~rmpdata.segments.MapSegments`, nearest first).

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
    track_index: np.ndarray
    track_id: np.ndarray
    has_reference: np.ndarray
    reference_step: np.ndarray
    segment_index: np.ndarray
    polyline_index: np.ndarray
    step_valid: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    distance: np.ndarray
    rel_orientation: np.ndarray

    @property
    def num_agents(self) -> int:
        return int(self.track_index.shape[0])

    @property
    def k(self) -> int:
        return int(self.segment_index.shape[1])

    @property
    def valid(self) -> np.ndarray:
        """(A, K, T) bool validity of every feature row (a read-only broadcast view)."""
        valid = self.step_valid & self.has_reference[:, None]
        return np.broadcast_to(valid[:, None, :], self.dx.shape)

    def features(self) -> np.ndarray:
        """(A, K, T, 4) float32 ``[dx, dy, distance, rel_orientation]`` (NaN where invalid; mask with ``valid``)."""
        return np.stack([self.dx, self.dy, self.distance, self.rel_orientation], axis=-1)

    def to_table(self) -> pa.Table:
        """The rows in the ``relative_motion`` schema: agents by ``track_id``, then rank, then step.

        Agents without a reference position have no rows.
        """
        return _assemble_table([_row_block(self)])


def _to_float32_wrapped(angle: np.ndarray) -> np.ndarray:
    # Rounding can land on float32(pi) (or, in float32 arithmetic, just above -pi's bound); keep [-pi, pi).
    out = angle.astype(np.float32, copy=False)
    return np.where(
        out >= np.float32(np.pi), out - np.float32(2 * np.pi), np.maximum(out, -np.float32(np.pi))
    )


def nearest_segments(squared_distance: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` nearest segments per agent, nearest first; equal distances keep segment order.

    Args:
        squared_distance: (A, S) float64.
        k: 1..S.

    Returns:
        (A, k) int64 segment positions. Identical to the first ``k`` columns of a stable argsort, but
        partitions first (O(S) instead of O(S log S)) when no tie straddles the k-th distance.
    """
    num_agents, num_segments = squared_distance.shape
    if k >= num_segments:
        return np.argsort(squared_distance, axis=1, kind="stable")
    kth = np.partition(squared_distance, k - 1, axis=1)[:, k - 1 : k]
    # A tie at the k-th distance could be broken either way by the partition: sort those rows fully.
    straddles = (squared_distance <= kth).sum(axis=1) != k
    chosen = np.argpartition(squared_distance, k - 1, axis=1)[:, :k]
    rows = np.arange(num_agents)[:, None]
    order = np.lexsort((chosen, squared_distance[rows, chosen]), axis=1)
    nearest = chosen[rows, order]
    if straddles.any():
        nearest[straddles] = np.argsort(squared_distance[straddles], axis=1, kind="stable")[:, :k]
    return nearest


def relative_features(
    positions: np.ndarray,
    headings: np.ndarray,
    observed: np.ndarray,
    centres: np.ndarray,
    directions: np.ndarray,
    has_direction: np.ndarray,
    k: int | None,
) -> dict[str, np.ndarray]:
    """The numeric core: nearest segments and their relative motion, vectorised over agents, segments, steps.

    Args:
        positions: (A, T, 2) float64 agent (x, y) at steps 0..T-1, world frame, metres (NaN allowed where
            not observed).
        headings: (A, T) float64 radians.
        observed: (A, T) bool the state at the step is observed (only those steps are used).
        centres: (S, 2) float64 segment centres, world frame.
        directions: (S,) float64 segment directions, radians.
        has_direction: (S,) bool.
        k: number of nearest segments (``None``: all ``S``); ``min(k, S)`` are returned.

    Returns:
        dict with ``has_reference`` (A,) bool, ``reference_step`` (A,) int32, ``segment`` (A, K) int64
        (position in ``centres``, nearest first), ``step_valid`` (A, T) bool and ``dx``, ``dy``,
        ``distance``, ``rel_orientation`` (A, K, T) float32 (NaN where not valid).
    """
    num_agents, num_steps = observed.shape
    num_segments = centres.shape[0]
    kk = num_segments if k is None else min(int(k), num_segments)
    finite_position = np.isfinite(positions).all(axis=-1)
    has_position = observed & finite_position
    step_valid = has_position & np.isfinite(headings)
    has_reference = has_position.any(axis=1)
    reference_step = np.where(has_reference, num_steps - 1 - np.argmax(has_position[:, ::-1], axis=1), 0)
    reference = positions[np.arange(num_agents), reference_step]
    reference = np.where(has_reference[:, None], reference, 0.0)

    names = ("dx", "dy", "distance", "rel_orientation")
    pieces: dict[str, list[np.ndarray]] = {name: [] for name in (*names, "segment")}
    if kk and num_agents:
        chunk = max(1, MAX_CHUNK_ELEMENTS // max(1, kk * num_steps, num_segments))
        # Work in float32 around each agent's reference position: centring in float64 first keeps
        # city-scale coordinates exact, and the outputs are float32 anyway.
        local = np.where(step_valid[..., None], positions - reference[:, None, :], 0.0).astype(np.float32)
        heading32 = np.where(step_valid, headings, 0.0).astype(np.float32)
        cos_h, sin_h = np.cos(heading32), np.sin(heading32)
        direction32 = directions.astype(np.float32)
        pi32, two_pi32, nan32 = np.float32(np.pi), np.float32(2 * np.pi), np.float32(np.nan)
        for a0 in range(0, num_agents, chunk):  # loop over agent chunks only (bounded memory)
            a1 = min(num_agents, a0 + chunk)
            offset = centres[None, :, :] - reference[a0:a1, None, :]
            nearest = nearest_segments(np.einsum("asd,asd->as", offset, offset), kk)
            centre = offset[np.arange(a1 - a0)[:, None], nearest].astype(np.float32)  # (a, K, 2)
            rel_x = centre[:, :, None, 0] - local[a0:a1, None, :, 0]  # (a, K, T)
            rel_y = centre[:, :, None, 1] - local[a0:a1, None, :, 1]
            c, s = cos_h[a0:a1, None, :], sin_h[a0:a1, None, :]
            dx = c * rel_x + s * rel_y
            dy = c * rel_y - s * rel_x
            orientation = (
                np.mod(direction32[nearest][:, :, None] - heading32[a0:a1, None, :] + pi32, two_pi32) - pi32
            )
            values = {
                "dx": dx,
                "dy": dy,
                "distance": np.sqrt(rel_x * rel_x + rel_y * rel_y),
                "rel_orientation": _to_float32_wrapped(orientation),
            }
            invalid = ~step_valid[a0:a1, None, :]
            for name in names:
                np.copyto(values[name], nan32, where=invalid)
                pieces[name].append(values[name])
            np.copyto(values["rel_orientation"], nan32, where=~has_direction[nearest][:, :, None])
            pieces["segment"].append(nearest)
        out = {name: np.concatenate(parts) if len(parts) > 1 else parts[0] for name, parts in pieces.items()}
    else:
        out = {name: np.full((num_agents, kk, num_steps), np.nan, dtype=np.float32) for name in names}
        out["segment"] = np.zeros((num_agents, kk), dtype=np.int64)
    out["step_valid"] = step_valid
    out["has_reference"] = has_reference
    out["reference_step"] = reference_step.astype(np.int32)
    return out


def _select_tracks(is_target: np.ndarray, is_scored: np.ndarray, agents: str) -> np.ndarray:
    if agents == "targets":
        return np.flatnonzero(is_target)
    if agents == "scored":
        return np.flatnonzero(is_scored)
    return np.arange(is_target.shape[0])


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
    return _scene_features(
        grid.columns, table.column("track_id"), 0, grid.num_steps, segments, scenario_id, current_step, config
    )


_GRID_COLUMNS = ("track_index", "valid", "x", "y", "heading", "is_target", "is_scored")


def _grid(table: pa.Table, num_steps: int | None, scenario_id: str | None) -> AgentGrid:
    """The (tracks, steps) arrays relative motion reads; only observed columns, never ``gt_*``."""
    # The grid only needs to know where scenarios change: integer codes, not the id strings.
    _, codes = scenario_codes(table.column("scenario_id"), table="agents")
    table = pa.table(
        {"scenario_id": codes, **{name: table.column(name) for name in ("step", *_GRID_COLUMNS)}}
    )
    try:
        return agent_grid(table, _GRID_COLUMNS, num_steps)
    except RmpdataError as exc:
        raise InputError(str(exc), table="agents", scenario_id=scenario_id) from exc


def _scene_features(
    columns: Mapping[str, np.ndarray],
    track_ids: pa.ChunkedArray,
    first_row: int,
    num_steps: int,
    segments: MapSegments,
    scenario_id: str,
    current_step: int,
    config: RelativeMotionConfig,
) -> RelativeMotion:
    """Features of one scenario from its (N, num_steps) grid columns; its rows start at ``first_row``."""
    if not 0 <= current_step < num_steps:
        raise InputError(
            f"current_step {current_step} is not in 0..{num_steps - 1}",
            table="scenarios",
            scenario_id=scenario_id,
        )
    num_tracks = columns["valid"].shape[0]
    if not np.array_equal(columns["track_index"][:, 0], np.arange(num_tracks)):
        raise InputError("track_index is not 0..N-1 in row order", table="agents", scenario_id=scenario_id)
    chosen = _select_tracks(columns["is_target"].any(axis=1), columns["is_scored"].any(axis=1), config.agents)
    rows = first_row + chosen.astype(np.int64) * num_steps
    taken = pc.take(track_ids, pa.array(rows)).combine_chunks()
    if pa.types.is_dictionary(taken.type):
        taken = taken.cast(pa.string())
    steps = slice(0, current_step + 1)
    positions = np.stack([columns["x"][chosen, steps], columns["y"][chosen, steps]], axis=-1).astype(
        np.float64
    )
    raw = relative_features(
        positions,
        columns["heading"][chosen, steps].astype(np.float64),
        columns["valid"][chosen, steps].astype(bool),
        segments.centre,
        segments.direction,
        segments.has_direction,
        config.k,
    )
    segment = raw["segment"]
    return RelativeMotion(
        scenario_id=scenario_id,
        current_step=int(current_step),
        track_index=chosen.astype(np.int32),
        track_id=np.asarray(taken.to_numpy(zero_copy_only=False), dtype=object),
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


def _row_block(result: RelativeMotion) -> dict[str, Any]:
    """Flat row arrays of one scenario's result in table order (agents with a reference, by track_id)."""
    keep = np.flatnonzero(result.has_reference)
    # Table order is by track_id (schema.ORDER_KEYS); ties (never expected) by track_index.
    keep = (
        keep[np.lexsort((result.track_index[keep], result.track_id[keep].astype(str)))] if keep.size else keep
    )
    num_k, num_t = result.k, result.current_step + 1
    num_agents = keep.size
    per_agent = num_k * num_t
    valid = np.broadcast_to(result.step_valid[keep][:, None, :], (num_agents, num_k, num_t))
    return {
        "scenario_id": result.scenario_id,
        "track_ids": result.track_id[keep],
        "agent_of_row": np.repeat(np.arange(num_agents, dtype=np.int32), per_agent),
        "rank": np.tile(np.repeat(np.arange(num_k, dtype=np.int32), num_t), num_agents),
        "segment_index": np.repeat(result.segment_index[keep].reshape(-1), num_t),
        "polyline_index": np.repeat(result.polyline_index[keep].reshape(-1), num_t),
        "step": np.tile(np.arange(num_t, dtype=np.int32), num_agents * num_k),
        "valid": valid.reshape(-1),
        "dx": result.dx[keep].reshape(-1),
        "dy": result.dy[keep].reshape(-1),
        "distance": result.distance[keep].reshape(-1),
        "rel_orientation": result.rel_orientation[keep].reshape(-1),
    }


def _float_column(values: np.ndarray) -> pa.Array:
    return pa.array(values, type=pa.float32(), mask=np.isnan(values))


def _assemble_table(blocks: Sequence[Mapping[str, Any]]) -> pa.Table:
    """One ``relative_motion`` table from row blocks (scenario order = block order)."""
    if not blocks:
        return schema.empty_table(TABLE)
    rows_per_block = np.array([b["agent_of_row"].size for b in blocks], dtype=np.int64)
    if rows_per_block.sum() == 0:
        return schema.empty_table(TABLE)
    scenario_dictionary = pa.array([b["scenario_id"] for b in blocks], type=pa.string())
    scenario_codes = np.repeat(np.arange(len(blocks), dtype=np.int32), rows_per_block)
    track_ids = np.concatenate([np.asarray(b["track_ids"], dtype=object) for b in blocks])
    agent_offsets = np.cumsum([0] + [len(b["track_ids"]) for b in blocks[:-1]]).astype(np.int32)
    track_codes = np.concatenate([b["agent_of_row"] + off for b, off in zip(blocks, agent_offsets)])

    def cat(name: str) -> np.ndarray:
        return np.concatenate([b[name] for b in blocks])

    # Dictionary arrays decoded by a cast: the string columns cost one gather, not a Python object per row.
    columns = {
        "scenario_id": pa.DictionaryArray.from_arrays(pa.array(scenario_codes), scenario_dictionary).cast(
            pa.string()
        ),
        "track_id": pa.DictionaryArray.from_arrays(
            pa.array(track_codes), pa.array(list(track_ids), type=pa.string())
        ).cast(pa.string()),
        "rank": pa.array(cat("rank"), type=pa.int32()),
        "segment_index": pa.array(cat("segment_index"), type=pa.int32()),
        "polyline_index": pa.array(cat("polyline_index"), type=pa.int32()),
        "step": pa.array(cat("step"), type=pa.int32()),
        "valid": pa.array(cat("valid"), type=pa.bool_()),
        "dx": _float_column(cat("dx")),
        "dy": _float_column(cat("dy")),
        "distance": _float_column(cat("distance")),
        "rel_orientation": _float_column(cat("rel_orientation")),
    }
    return pa.Table.from_pydict(columns, schema=schema.RELATIVE_MOTION_SCHEMA)


def _drops(result: RelativeMotion) -> list[dict[str, Any]]:
    """One record per selected agent that gets no rows: never observed at or before the current step
    (no reference position), or in a scenario without map segments (nothing to relate it to)."""
    reasons = np.where(
        ~result.has_reference,
        f"agent never observed at or before current_step {result.current_step}: no reference position",
        "the scenario has no map segments: no rows",
    )
    dropped = ~result.has_reference if result.k else np.ones(result.num_agents, dtype=bool)
    return [
        {"scenario_id": result.scenario_id, "track_id": str(tid), "table": TABLE, "reason": str(reason)}
        for tid, reason in zip(result.track_id[dropped], reasons[dropped])
    ]


def relative_motion_tables(
    tables: Mapping[str, pa.Table], config: RelativeMotionConfig | None = None
) -> tuple[pa.Table, list[dict[str, Any]]]:
    """The ``relative_motion`` table of a batch of scenarios (a part, or a batch from ``Dataset.iter_batches``).

    Args:
        tables: ``scenarios``, ``agents`` and ``map`` tables covering the same scenarios in the same order.
        config: what to compute.

    Returns:
        ``(table, drops)``: the rows in schema and row order, and one drop record (scenario_id, track_id,
        reason) per selected agent without rows: no reference position, or no map segments in its scenario.
    """
    config = config or RelativeMotionConfig()
    scenarios = tables["scenarios"]
    scenario_ids = scenarios.column("scenario_id").to_pylist()
    current_steps = scenarios.column("current_step").to_numpy(zero_copy_only=False)
    num_steps = scenarios.column("num_steps").to_numpy(zero_copy_only=False)
    agents = tables["agents"]
    agent_ids, agent_codes = scenario_codes(agents.column("scenario_id"), table="agents")
    position = {sid: i for i, sid in enumerate(scenario_ids)}
    unknown = [sid for sid in agent_ids if sid not in position]
    if unknown:
        raise InputError(
            "agents rows name a scenario that is not in the scenarios table", scenario_id=unknown[0]
        )
    in_order = np.array([position[sid] for sid in agent_ids], dtype=np.int64)
    if np.any(np.diff(in_order) < 0):
        raise InputError("agents rows are not in the order of the scenarios table", table="agents")
    # Row offsets per scenario of the scenarios table (a scenario without agents has an empty range).
    row_offsets = np.searchsorted(in_order[agent_codes], np.arange(len(scenario_ids) + 1), side="left")
    segments = segment_map(tables["map"], config.segments, scenario_ids=scenario_ids)
    uniform = num_steps.size > 0 and np.all(num_steps == num_steps[0])
    # One grid for the whole batch when every scenario has the same number of steps (the usual case).
    grid = _grid(agents, int(num_steps[0]), None) if uniform and agents.num_rows else None
    blocks: list[dict[str, Any]] = []
    drops: list[dict[str, Any]] = []
    for index, scenario_id in enumerate(scenario_ids):  # per scenario; the work inside is vectorised
        start, stop = int(row_offsets[index]), int(row_offsets[index + 1])
        if stop == start:
            continue
        steps = int(num_steps[index])
        if grid is not None:
            if start % steps or stop % steps:
                raise InputError(
                    f"agents rows are not whole {steps}-step tracks", table="agents", scenario_id=scenario_id
                )
            t0, t1 = start // steps, stop // steps
            columns = {name: values[t0:t1] for name, values in grid.columns.items()}
        else:
            columns = _grid(agents.slice(start, stop - start), steps, scenario_id).columns
        result = _scene_features(
            columns,
            agents.column("track_id"),
            start,
            steps,
            segments.scenario(index),
            scenario_id,
            int(current_steps[index]),
            config,
        )
        blocks.append(_row_block(result))
        drops.extend(_drops(result))
    return _assemble_table(blocks), drops


# ----------------------------------------------------------------------------------------------------
# Dataset level: add the relative_motion table to an existing dataset directory.


@dataclass(frozen=True)
class RelativeMotionSummary:
    """What :func:`compute_relative_motion` did."""

    path: Path
    config: RelativeMotionConfig
    parts_written: int
    rows: int
    dropped_agents: int
    seconds: float
    up_to_date: bool = False

    def describe(self) -> str:
        """A few human lines for the end of the command."""
        k = self.config.as_dict()["k"]
        if self.up_to_date:
            return f"{self.path}: relative_motion (k={k}, agents={self.config.agents}) is up to date, {self.rows:,} rows"
        lines = [
            f"wrote {self.path / TABLE}: {self.rows:,} rows (k={k}, agents={self.config.agents}), "
            f"{self.parts_written} part(s), {self.seconds:.1f} s"
        ]
        if self.dropped_agents:
            lines.append(
                f"{self.dropped_agents} selected agent(s) have no rows: never observed at or before the current "
                "step, or no map segments in their scenario (listed in manifest.json derived.relative_motion.drops)"
            )
        return "\n".join(lines)


def compute_part(
    dataset_path: str, part: str, config_dict: Mapping[str, Any]
) -> tuple[pa.Table, list[dict[str, Any]]]:
    """The ``relative_motion`` table and drops of one part of a dataset (top level: runs in worker processes).

    Reads only the columns it needs (never the ``gt_*`` columns of a split).
    """
    dataset = open_dataset(dataset_path)
    wanted = {"scenarios": _SCENARIO_COLUMNS, "agents": _AGENT_COLUMNS, "map": _MAP_COLUMNS}
    tables = {}
    for name, columns in wanted.items():
        path = dataset.part_file(part, name)
        file_schema = pq.read_schema(path)
        present = [c for c in columns if c in file_schema.names]
        # Strings stay dictionary-encoded: decoding every map point's ids costs more than the features.
        strings = [c for c in present if pa.types.is_string(file_schema.field(c).type)]
        tables[name] = pq.read_table(
            path, columns=present, read_dictionary=strings if name != "scenarios" else None
        )
    try:
        return relative_motion_tables(tables, RelativeMotionConfig.from_dict(config_dict))
    except InputError as exc:
        where = {k: getattr(exc, k) for k in ("record", "offset", "scenario_id", "row", "column", "table")}
        table = exc.table if exc.table in ("scenarios", "agents", "map") else "agents"
        raise InputError(exc.reason, file=str(dataset.part_file(part, table)), **where) from exc


def _up_to_date(dataset: Dataset, config: RelativeMotionConfig) -> bool:
    derived = dataset.manifest.get("derived", {}).get(TABLE) or {}
    if not dataset.has_table(TABLE) or derived.get("config") != config.as_dict():
        return False
    for record in dataset.manifest["parts"]:
        info = record["files"].get(TABLE)
        if info is None or not verify_part_record(dataset.path, {"files": {TABLE: info}}):
            return False
    return True


def _computed_parts(
    dataset_path: str, parts: Sequence[str], config_dict: Mapping[str, Any], workers: int
) -> Iterator[tuple[str, tuple[pa.Table, list[dict[str, Any]]]]]:
    """Yield ``(part, (table, drops))`` in part order, computing at most ``2 * workers`` parts ahead."""
    if workers <= 1 or len(parts) <= 1:
        for part in parts:
            yield part, compute_part(dataset_path, part, config_dict)
        return
    # spawn, not fork: polars and pyarrow thread pools can deadlock in a forked child.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        ahead: deque[tuple[str, Future]] = deque()
        queue = deque(parts)
        while queue or ahead:
            while queue and len(ahead) < 2 * workers:  # bounded: memory holds a few parts, not all
                part = queue.popleft()
                ahead.append((part, pool.submit(compute_part, dataset_path, part, dict(config_dict))))
            part, future = ahead.popleft()
            yield part, future.result()


def compute_relative_motion(
    dataset_path: Path | str,
    k: int | str | None = 256,
    agents: str = "targets",
    workers: int = 1,
    *,
    segments: SegmentConfig | None = None,
    progress: bool | None = None,
    force: bool = False,
) -> RelativeMotionSummary:
    """Compute the ``relative_motion`` table of a dataset (or split) and write it into the dataset.

    One ``relative_motion`` part per existing part, written atomically through
    :func:`rmpdata.dataset.add_table`; ``manifest.json`` is rewritten once all parts are written and
    records ``derived.relative_motion`` = ``{"config": ..., "drops": [...]}`` (the selected agents that got
    no rows: never observed at or before the current step, or no map segments in their scenario). Re-running with the same
    config on an unchanged table does nothing; another config replaces the table. The files do not depend
    on ``workers``.

    Args:
        dataset_path: the dataset directory.
        k: nearest segments per agent, or ``"all"``/``None``.
        agents: ``targets``, ``scored`` or ``all``.
        workers: processes (1: in this process).
        segments: segmentation config (default: :func:`rmpdata.segments.segment_config_for` the
            dataset's source: P 20, G 1 m, Argoverse maps densified to 0.5 m).
        progress: tqdm bar over parts (``None``: only on a terminal).
        force: recompute even when the table is up to date.

    Raises:
        InputError naming the part and scenario when a part's tables are inconsistent (the manifest is
        then left as it was).
    """
    started = time.perf_counter()
    dataset = open_dataset(dataset_path)
    segments = segments or segment_config_for(dataset.source)
    config = RelativeMotionConfig(k=parse_k(k), agents=agents, segments=segments)
    for required in ("scenarios", "agents", "map"):
        if not dataset.has_table(required):
            raise RmpdataError(f"{dataset.path}: dataset has no {required!r} table")
    if not force and _up_to_date(dataset, config):
        rows = int(dataset.manifest["counts"]["rows"][TABLE])
        return RelativeMotionSummary(dataset.path, config, 0, rows, 0, time.perf_counter() - started, True)

    drops: list[dict[str, Any]] = []
    rows = 0

    def tables() -> Iterator[tuple[str, pa.Table]]:
        nonlocal rows
        bar = tqdm(
            total=len(dataset.parts), unit="part", desc="relative", disable=not show_progress(progress)
        )
        with bar:
            for part, (table, part_drops) in _computed_parts(
                str(dataset.path), dataset.parts, config.as_dict(), workers
            ):
                drops.extend(part_drops)
                rows += table.num_rows
                bar.update(1)
                yield part, table

    # add_table consumes the generator before it writes the manifest, so `drops` is complete by then.
    add_table(dataset.path, TABLE, tables(), config={"config": config.as_dict(), "drops": drops})
    return RelativeMotionSummary(
        dataset.path, config, len(dataset.parts), rows, len(drops), time.perf_counter() - started
    )
