"""Arrow schemas of every table in a dataset directory, the enums, and the schema version.

A dataset directory holds one Parquet file per *part* and per table (see ``rmpdata.dataset``). Every
source (WOMD, Argoverse 1, Argoverse 2, synthetic) is converted into exactly these tables, so every
later stage (masking, stats, relative motion, training, metrics) reads one format.

Row order inside a part is part of the contract, because consumers reshape columns into dense
``(num_tracks, num_steps)`` grids without sorting:

- ``scenarios``: one row per scenario, in part order;
- ``agents``: grouped by scenario in the order of ``scenarios``, then by ``track_index`` (0..N-1), then
  by ``step`` (0..num_steps-1): a dense grid, every track has ``num_steps`` rows;
- ``map``: grouped by scenario, then ``polyline_index`` (0..P-1), then ``point_index``;
- ``signals``: grouped by scenario, then ``step``;
- ``relative_motion``: grouped by scenario, then agent, then ``rank``, then ``step``;
- ``lane_graph``: grouped by scenario, then ``lane_index``, then ``relation`` in :data:`LANE_RELATIONS`
  order (not alphabetical), then ``ordinal``.

Schema versions (:data:`SCHEMA_VERSION`; every version in :data:`READABLE_SCHEMA_VERSIONS` opens):

- 1.0: the first release.
- 1.1: the optional ``lane_graph`` table (lane connectivity and boundary segments) and three nullable
  lane-attribute columns of ``map`` (``interpolating``, ``turn_direction``, ``has_traffic_control``).
  Migration: a 1.0 dataset opens and validates as it is (its map files simply lack the three columns,
  which readers then see as null, and it has no ``lane_graph``); re-convert it to get the lane graph.

Validation of a whole dataset directory lives in :func:`rmpdata.dataset.validate.validate`.
"""

from __future__ import annotations

from enum import Enum

import numpy as np
import pyarrow as pa

from rmpdata.arrays import BoolArray

SCHEMA_VERSION = "1.1"
#: Versions this release reads and validates (older ones lack only optional tables and nullable columns).
READABLE_SCHEMA_VERSIONS: tuple[str, ...] = ("1.0", "1.1")

TABLES: tuple[str, ...] = ("scenarios", "agents", "map", "signals", "relative_motion", "lane_graph")
#: Tables every dataset has; the others are optional.
REQUIRED_TABLES: tuple[str, ...] = ("scenarios", "agents", "map")

SOURCES: tuple[str, ...] = ("womd", "av1", "av2", "synthetic")


#: The columns that key an agents row: scenario, track (id and index) and step.
AGENT_KEY_COLUMNS: tuple[str, ...] = ("scenario_id", "track_id", "track_index", "step")
#: Per-track columns, the same on every row of a track.
AGENT_TRACK_COLUMNS: tuple[str, ...] = ("object_type", "is_sdc", "is_target", "is_scored")
#: The observed state columns whose source truth a split keeps beside them as ``gt_<name>``.
TRUTH_COLUMNS: tuple[str, ...] = ("valid", "x", "y", "heading", "vx", "vy")


class AgentSet(str, Enum):
    """The one vocabulary of "which agents" (a config or a command names a set by its value).

    Masking generators and their figures, the statistics, relative motion and the trainer select agents with it.

    ``targets`` are ``agents.is_target``, ``scored`` are ``agents.is_scored``, ``non_targets`` are the rest
    (``~is_target``) and ``all`` is every agent.
    """

    ALL = "all"
    TARGETS = "targets"
    SCORED = "scored"
    NON_TARGETS = "non_targets"

    def __str__(self) -> str:
        return self.value

    def select(self, is_target: BoolArray, is_scored: BoolArray) -> BoolArray:
        """(N,) bool, a new array: which of N agents (flags ``is_target``, ``is_scored``, each (N,) bool) are in the set."""
        if self is AgentSet.TARGETS:
            return np.array(is_target, dtype=bool)
        if self is AgentSet.SCORED:
            return np.array(is_scored, dtype=bool)
        if self is AgentSet.NON_TARGETS:
            return ~np.asarray(is_target, dtype=bool)
        return np.ones(np.shape(is_target), dtype=bool)


#: The values of :class:`AgentSet`, in its order.
AGENT_SETS: tuple[str, ...] = tuple(s.value for s in AgentSet)


class AgentGroup(str, Enum):
    """The partition of agents in the completeness statistics (column ``agent_group``).

    Each agent is in the first group that applies, in this order. Not a selection (that is :class:`AgentSet`):
    ``target`` is the targets set, ``scored`` the scored agents that are not targets, then the SDC, then the rest.
    """

    TARGET = "target"
    SCORED = "scored"
    SDC = "sdc"
    OTHER = "other"

    def __str__(self) -> str:
        return self.value


#: The values of :class:`AgentGroup`, in precedence order.
AGENT_GROUPS: tuple[str, ...] = tuple(g.value for g in AgentGroup)

OBJECT_TYPES: tuple[str, ...] = (
    "vehicle",
    "pedestrian",
    "cyclist",
    "motorcyclist",
    "bus",
    "static",
    "background",
    "construction",
    "riderless_bicycle",
    "other",
    "unknown",
)

POLYLINE_TYPES: tuple[str, ...] = (
    "lane_center",
    "lane_boundary",
    "road_line",
    "road_edge",
    "crosswalk",
    "stop_sign",
    "speed_bump",
    "driveway",
    "drivable_area",
)

#: Polyline types whose points form a closed polygon (the last point connects back to the first).
POLYGON_TYPES: frozenset[str] = frozenset({"crosswalk", "speed_bump", "driveway", "drivable_area"})

#: Relations of ``lane_graph`` rows, in their row order within a lane. The first four link two lanes
#: (``other_id`` is a lane); the boundary relations name a boundary polyline (``other_id`` a road line,
#: road edge or lane boundary): ``*_boundary`` the lane's own boundary segments (WOMD
#: ``left_boundaries``/``right_boundaries``, AV2 lane marks), ``*_neighbor_boundary`` the segments a WOMD
#: ``LaneNeighbor`` lists between the lane and that neighbour (``neighbor_ordinal`` says which).
LANE_RELATIONS: tuple[str, ...] = (
    "successor",
    "predecessor",
    "left_neighbor",
    "right_neighbor",
    "left_boundary",
    "right_boundary",
    "left_neighbor_boundary",
    "right_neighbor_boundary",
)
#: The relations whose ``other_id`` is a lane (the edges of the lane graph).
LANE_EDGE_RELATIONS: tuple[str, ...] = LANE_RELATIONS[:4]

#: ``map.turn_direction`` values (AV1 ``turn_direction``, lower case).
TURN_DIRECTIONS: tuple[str, ...] = ("none", "left", "right")

#: Traffic-signal states (WOMD ``TrafficSignalLaneState.State``, lower case without the prefix).
SIGNAL_STATES: tuple[str, ...] = (
    "unknown",
    "arrow_stop",
    "arrow_caution",
    "arrow_go",
    "stop",
    "caution",
    "go",
    "flashing_stop",
    "flashing_caution",
)

SCENARIOS_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("source", pa.string(), nullable=False),
        pa.field("split", pa.string()),
        pa.field("city", pa.string()),
        pa.field("num_steps", pa.int32(), nullable=False),
        pa.field("current_step", pa.int32(), nullable=False),
        pa.field("dt", pa.float64(), nullable=False),
        pa.field("timestamps_s", pa.list_(pa.float64()), nullable=False),
        pa.field("sdc_track_id", pa.string()),
        pa.field("num_agents", pa.int32(), nullable=False),
        pa.field("num_polylines", pa.int32(), nullable=False),
    ],
    metadata={"rmpdata.table": "scenarios", "rmpdata.schema_version": SCHEMA_VERSION},
)

#: Columns a masking split adds beside the observed state: the source truth.
GROUND_TRUTH_FIELDS: tuple[pa.Field, ...] = (
    pa.field("gt_valid", pa.bool_(), nullable=False),
    pa.field("gt_x", pa.float64()),
    pa.field("gt_y", pa.float64()),
    pa.field("gt_heading", pa.float32()),
    pa.field("gt_vx", pa.float32()),
    pa.field("gt_vy", pa.float32()),
    pa.field("gt_track_id", pa.string(), nullable=False),
)

AGENTS_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("track_id", pa.string(), nullable=False),
        pa.field("track_index", pa.int32(), nullable=False),
        pa.field("step", pa.int32(), nullable=False),
        pa.field("valid", pa.bool_(), nullable=False),
        pa.field("x", pa.float64()),
        pa.field("y", pa.float64()),
        pa.field("z", pa.float64()),
        pa.field("heading", pa.float32()),
        pa.field("vx", pa.float32()),
        pa.field("vy", pa.float32()),
        pa.field("length", pa.float32()),
        pa.field("width", pa.float32()),
        pa.field("height", pa.float32()),
        pa.field("object_type", pa.string(), nullable=False),
        pa.field("source_type", pa.string()),
        pa.field("is_sdc", pa.bool_(), nullable=False),
        pa.field("is_target", pa.bool_(), nullable=False),
        pa.field("is_scored", pa.bool_(), nullable=False),
        pa.field("is_interest", pa.bool_(), nullable=False),
        pa.field("difficulty", pa.int8()),
        pa.field("category", pa.string()),
    ],
    metadata={"rmpdata.table": "agents", "rmpdata.schema_version": SCHEMA_VERSION},
)

SPLIT_AGENTS_SCHEMA = pa.schema(
    list(AGENTS_SCHEMA) + list(GROUND_TRUTH_FIELDS),
    metadata={"rmpdata.table": "agents", "rmpdata.schema_version": SCHEMA_VERSION},
)

MAP_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("polyline_id", pa.string(), nullable=False),
        pa.field("polyline_index", pa.int32(), nullable=False),
        pa.field("point_index", pa.int32(), nullable=False),
        pa.field("x", pa.float64(), nullable=False),
        pa.field("y", pa.float64(), nullable=False),
        pa.field("z", pa.float64()),
        pa.field("polyline_type", pa.string(), nullable=False),
        pa.field("subtype", pa.string()),
        pa.field("speed_limit_mph", pa.float32()),
        pa.field("is_intersection", pa.bool_()),
        # Lanes a stop sign controls, lanes a boundary belongs to, ... (source ids, as in polyline_id).
        pa.field("related_ids", pa.list_(pa.string())),
        # Lane attributes (schema 1.1; null where the source has none or the polyline is not a lane):
        # WOMD LaneCenter.interpolating, AV1 turn_direction (TURN_DIRECTIONS) and has_traffic_control.
        pa.field("interpolating", pa.bool_()),
        pa.field("turn_direction", pa.string()),
        pa.field("has_traffic_control", pa.bool_()),
    ],
    metadata={"rmpdata.table": "map", "rmpdata.schema_version": SCHEMA_VERSION},
)

SIGNALS_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("step", pa.int32(), nullable=False),
        pa.field("lane_id", pa.string(), nullable=False),
        pa.field("state", pa.string(), nullable=False),
        pa.field("stop_x", pa.float64()),
        pa.field("stop_y", pa.float64()),
        pa.field("stop_z", pa.float64()),
    ],
    metadata={"rmpdata.table": "signals", "rmpdata.schema_version": SCHEMA_VERSION},
)

RELATIVE_MOTION_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("track_id", pa.string(), nullable=False),
        # Rank of the segment by distance to the agent at the current step (0 = nearest).
        pa.field("rank", pa.int32(), nullable=False),
        pa.field("segment_index", pa.int32(), nullable=False),
        pa.field("polyline_index", pa.int32(), nullable=False),
        pa.field("step", pa.int32(), nullable=False),
        pa.field("valid", pa.bool_(), nullable=False),
        # Segment centre in the agent's frame at this step (m), its distance (m), and the segment
        # direction minus the agent heading (rad, wrapped to [-pi, pi)).
        pa.field("dx", pa.float32()),
        pa.field("dy", pa.float32()),
        pa.field("distance", pa.float32()),
        pa.field("rel_orientation", pa.float32()),
    ],
    metadata={"rmpdata.table": "relative_motion", "rmpdata.schema_version": SCHEMA_VERSION},
)

LANE_GRAPH_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string(), nullable=False),
        # The lane (a lane_center polyline of the same scenario): its source id and polyline_index.
        pa.field("lane_id", pa.string(), nullable=False),
        pa.field("lane_index", pa.int32(), nullable=False),
        pa.field("relation", pa.string(), nullable=False),
        # Position in the source's list for this (lane, relation): keeps the source order exactly.
        pa.field("ordinal", pa.int32(), nullable=False),
        # The other end: a lane (edge relations) or a boundary polyline (boundary relations), by source id,
        # and its polyline_index in this scenario's map; null (and outside_crop true) where the source
        # names a polyline this scenario's map does not hold (the source map is a crop of a larger one).
        pa.field("other_id", pa.string(), nullable=False),
        pa.field("other_index", pa.int32()),
        pa.field("outside_crop", pa.bool_(), nullable=False),
        # Index ranges where the source gives them (WOMD): point indices on the lane (neighbour
        # self_start/self_end, boundary lane_start/lane_end) and on the neighbour (neighbor_start/end).
        pa.field("self_start", pa.int32()),
        pa.field("self_end", pa.int32()),
        pa.field("other_start", pa.int32()),
        pa.field("other_end", pa.int32()),
        # Boundary relations: the boundary's type (WOMD road line type as in map.subtype, AV2 mark type).
        pa.field("boundary_type", pa.string()),
        # *_neighbor_boundary rows: the ordinal of the neighbour row (same lane, left/right_neighbor).
        pa.field("neighbor_ordinal", pa.int32()),
    ],
    metadata={"rmpdata.table": "lane_graph", "rmpdata.schema_version": SCHEMA_VERSION},
)

SCHEMAS: dict[str, pa.Schema] = {
    "scenarios": SCENARIOS_SCHEMA,
    "agents": AGENTS_SCHEMA,
    "map": MAP_SCHEMA,
    "signals": SIGNALS_SCHEMA,
    "relative_motion": RELATIVE_MOTION_SCHEMA,
    "lane_graph": LANE_GRAPH_SCHEMA,
}

#: Sort keys within a scenario (the scenario order itself is the order of the ``scenarios`` table).
ORDER_KEYS: dict[str, tuple[str, ...]] = {
    "scenarios": (),
    "agents": ("track_index", "step"),
    "map": ("polyline_index", "point_index"),
    "signals": ("step",),
    "relative_motion": ("track_id", "rank", "step"),
    "lane_graph": ("lane_index", "relation", "ordinal"),
}


def schema_for(table: str, *, split: bool = False) -> pa.Schema:
    """The Arrow schema of ``table``; with ``split=True`` the agents schema carries the ``gt_*`` columns."""
    if table not in SCHEMAS:
        raise KeyError(f"unknown table {table!r}; tables are {', '.join(TABLES)}")
    if table == "agents" and split:
        return SPLIT_AGENTS_SCHEMA
    return SCHEMAS[table]


def conform(table: pa.Table, name: str, *, split: bool | None = None) -> pa.Table:
    """Cast ``table`` to the schema of table ``name``, in the schema's column order.

    Columns the schema has and ``table`` lacks are added as nulls when nullable; a missing non-nullable
    column or an extra column raises ``ValueError`` naming it. ``split=None`` picks the split agents
    schema when ``table`` has ``gt_valid``.
    """
    if split is None:
        split = "gt_valid" in table.column_names
    schema = schema_for(name, split=split)
    extra = [c for c in table.column_names if schema.get_field_index(c) < 0]
    if extra:
        raise ValueError(f"table {name!r}: columns not in the schema: {', '.join(extra)}")
    columns = []
    for field in schema:
        if field.name in table.column_names:
            column = table.column(field.name)
            if column.type != field.type:
                column = column.cast(field.type)
        elif field.nullable:
            column = pa.nulls(table.num_rows, type=field.type)
        else:
            raise ValueError(f"table {name!r}: required column {field.name!r} is missing")
        columns.append(column)
    return pa.Table.from_arrays(columns, schema=schema)


def empty_table(name: str, *, split: bool = False) -> pa.Table:
    """A table with no rows in the schema of ``name``."""
    return schema_for(name, split=split).empty_table()
