"""Write tables in the common schema as WOMD scenario files (TFRecord of serialized ``Scenario`` protos).

Used to make WOMD files of any size from :mod:`rmpdata.synthetic` for the demo, tests and benchmarks,
and to round-trip: write native -> convert -> the same values. Messages are the project's own protobuf
classes (:mod:`rmpdata.converters.womd.proto`); the ~7.5k object states and ~20k map points of a scene
are encoded in bulk with numpy and merged into their track / feature in one protobuf call each.

WOMD cannot represent everything the common schema can; the writer maps, and reports in
:class:`WriteReport` what it mapped:

- object types: vehicle, bus -> TYPE_VEHICLE; pedestrian -> TYPE_PEDESTRIAN; cyclist, motorcyclist ->
  TYPE_CYCLIST; unknown -> TYPE_UNSET; every other type -> TYPE_OTHER (a ``source_type`` that already is a
  WOMD name wins);
- ``lane_boundary`` polylines become road lines (AV2-style mark names mapped to the nearest RoadLineType),
  ``drivable_area`` polygons become closed road-edge boundaries;
- columns WOMD lacks (``is_intersection``, ``turn_direction``, ``has_traffic_control``, ``category``,
  ``city``, ``split``) are not written; a target's null difficulty is written as NONE;
- ``lane_graph`` rows become the lane's ``exit_lanes`` (successor), ``entry_lanes`` (predecessor),
  ``left/right_neighbors`` (with their index ranges and ``*_neighbor_boundary`` segments) and
  ``left/right_boundaries``, in ``ordinal`` order; a boundary type that is not a RoadLineType (an AV2
  mark type) is mapped as lane-boundary subtypes are; a null index is written as 0.

Track and feature ids must be integers (WOMD ids are int32 / int64).
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from google.protobuf.message import Message
from numpy.typing import DTypeLike

from rmpdata.arrays import AnyArray, BoolArray, IntArray
from rmpdata.converters.womd import proto as wp
from rmpdata.converters.womd.fixed_layout import encode_repeated
from rmpdata.converters.womd.proto import subtype_name
from rmpdata.converters.womd.tfrecord import write_records
from rmpdata.dataset import scenario_row_slices, schema

#: Common-schema object type -> WOMD Track.ObjectType value.
OBJECT_TYPE_TO_WOMD: dict[str, int] = {
    "vehicle": 1,
    "bus": 1,
    "pedestrian": 2,
    "cyclist": 3,
    "motorcyclist": 3,
    "unknown": 0,
}
_WOMD_TYPE_BY_NAME = {name: number for number, name in wp.OBJECT_TYPE_NAMES.items()}
#: Common-schema types that WOMD has as such (the converter maps them back unchanged).
_WOMD_NATIVE_TYPES = frozenset({"vehicle", "pedestrian", "cyclist", "other", "unknown"})

#: Lane-boundary mark names (Argoverse style) -> WOMD RoadLineType name (lower case, no prefix).
LANE_BOUNDARY_TO_ROAD_LINE: dict[str, str] = {
    "dashed_white": "broken_single_white",
    "solid_white": "solid_single_white",
    "double_solid_white": "solid_double_white",
    "dashed_yellow": "broken_single_yellow",
    "double_dash_yellow": "broken_double_yellow",
    "solid_yellow": "solid_single_yellow",
    "double_solid_yellow": "solid_double_yellow",
    "dash_solid_yellow": "passing_double_yellow",
    "solid_dash_yellow": "passing_double_yellow",
}


def _subtype_numbers(names: dict[int, str]) -> dict[str, int]:
    return {subtype_name(name): number for number, name in names.items()}


LANE_SUBTYPES = _subtype_numbers(wp.LANE_TYPE_NAMES)
ROAD_LINE_SUBTYPES = _subtype_numbers(wp.ROAD_LINE_TYPE_NAMES)
ROAD_EDGE_SUBTYPES = _subtype_numbers(wp.ROAD_EDGE_TYPE_NAMES)
#: Common-schema signal state -> TrafficSignalLaneState.State value (the converter's mapping reversed).
SIGNAL_STATE_NUMBERS = {name: number for number, name in enumerate(schema.SIGNAL_STATES)}


def womd_object_type(object_type: str, source_type: str | None) -> int:
    """The WOMD ``Track.ObjectType`` value for a common-schema type (see module docstring)."""
    if source_type in _WOMD_TYPE_BY_NAME:
        return _WOMD_TYPE_BY_NAME[source_type]
    return OBJECT_TYPE_TO_WOMD.get(object_type, 4)


@dataclass
class WriteReport:
    """What the writer did: files, scenarios, and counts of values it had to map (``{what: count}``)."""

    files: list[Path] = field(default_factory=list)
    num_scenarios: int = 0
    mapped: Counter = field(default_factory=Counter)


def _rows_at(table: pa.Table, offsets: IntArray, index: int) -> pa.Table:
    """The rows of scenario ``index`` in a table grouped by scenario (``(S + 1,) int64`` ``offsets`` from scenario_row_slices)."""
    return table.slice(offsets[index], offsets[index + 1] - offsets[index])


def _numbers(table: pa.Table, name: str, dtype: DTypeLike = np.float64) -> tuple[AnyArray, BoolArray]:
    """Column values (nulls as 0) and presence mask."""
    column = table.column(name)
    present = ~np.asarray(column.is_null().to_numpy(zero_copy_only=False), dtype=bool)
    values = np.asarray(column.fill_null(0).to_numpy(zero_copy_only=False), dtype=dtype)
    return values, present


def scenario_messages(tables: dict[str, pa.Table], report: WriteReport | None = None) -> Iterator[bytes]:
    """Serialized ``Scenario`` messages, one per row of ``tables["scenarios"]``, in order.

    Raises:
        RmpdataError when agents, map or signals rows are not grouped by scenario in that order.
    """
    report = report if report is not None else WriteReport()
    scenarios = tables["scenarios"]
    agents, map_table = tables["agents"], tables["map"]
    signals = tables.get("signals")
    graph = tables.get("lane_graph")
    ids = scenarios.column("scenario_id").to_pylist()
    graph_off = None if graph is None else scenario_row_slices(graph, ids)
    agent_off = scenario_row_slices(agents, ids)
    map_off = scenario_row_slices(map_table, ids)
    signal_off = None if signals is None else scenario_row_slices(signals, ids)
    for index, row in enumerate(scenarios.to_pylist()):
        yield _scenario(
            row,
            _rows_at(agents, agent_off, index),
            _rows_at(map_table, map_off, index),
            None if signal_off is None else _rows_at(signals, signal_off, index),
            report,
            None if graph_off is None else _rows_at(graph, graph_off, index),
        ).SerializeToString()
        report.num_scenarios += 1


def _scenario(
    row: dict,
    agents: pa.Table,
    map_table: pa.Table,
    signals: pa.Table | None,
    report: WriteReport,
    graph: pa.Table | None = None,
) -> Message:
    scenario = wp.Scenario()
    scenario.scenario_id = row["scenario_id"]
    timestamps = list(row["timestamps_s"])
    num_steps = len(timestamps)
    scenario.timestamps_seconds.extend(timestamps)
    scenario.current_time_index = int(row["current_step"])
    for col in ("city", "split"):
        if row.get(col) is not None:
            report.mapped[f"scenarios.{col} not written"] += 1

    # Tracks: rows are (track_index, step) ordered, num_steps per track.
    if agents.num_rows % max(num_steps, 1):
        raise ValueError(
            f"scenario {row['scenario_id']}: agents rows are not a dense grid of {num_steps} steps"
        )
    num_tracks = agents.num_rows // max(num_steps, 1)
    first = np.arange(num_tracks) * num_steps
    track_ids = agents.column("track_id").to_pylist()
    object_types = agents.column("object_type").to_pylist()
    source_types = agents.column("source_type").to_pylist()
    valid = np.asarray(agents.column("valid").to_numpy(zero_copy_only=False), dtype=bool)
    state_fields = []
    for number, name, kind in (
        (2, "x", "double"),
        (3, "y", "double"),
        (4, "z", "double"),
        (5, "length", "float"),
        (6, "width", "float"),
        (7, "height", "float"),
        (8, "heading", "float"),
        (9, "vx", "float"),
        (10, "vy", "float"),
    ):
        values, present = _numbers(agents, name)
        state_fields.append((number, kind, values, present & valid))
    state_fields.append((11, "bool", valid, np.ones(valid.size, dtype=bool)))
    encoded, offsets = encode_repeated(3, state_fields)
    is_target = agents.column("is_target").to_pylist()
    is_interest = agents.column("is_interest").to_pylist()
    difficulty = agents.column("difficulty").to_pylist()
    sdc_id = row.get("sdc_track_id")
    for k, start in enumerate(first.tolist()):
        track = scenario.tracks.add()
        track.id = int(track_ids[start])
        womd_type = womd_object_type(object_types[start], source_types[start])
        if object_types[start] not in _WOMD_NATIVE_TYPES:
            report.mapped[f"object_type {object_types[start]} -> {wp.OBJECT_TYPE_NAMES[womd_type]}"] += 1
        track.object_type = womd_type
        track.MergeFromString(encoded[offsets[start] : offsets[start + num_steps]])
        if is_target[start]:
            required = scenario.tracks_to_predict.add()
            required.track_index = k
            required.difficulty = int(difficulty[start] or 0)
        if is_interest[start]:
            scenario.objects_of_interest.append(int(track_ids[start]))
        if sdc_id is not None and track_ids[start] == sdc_id:
            scenario.sdc_track_index = k

    _write_map(scenario, map_table, report, _rows_by_lane(graph))
    if signals is not None:
        steps = signals.column("step").to_pylist()
        lanes = signals.column("lane_id").to_pylist()
        states = signals.column("state").to_pylist()
        stops = [signals.column(c).to_pylist() for c in ("stop_x", "stop_y", "stop_z")]
        dynamic = [scenario.dynamic_map_states.add() for _ in range(num_steps)]
        for i, step in enumerate(steps):
            lane_state = dynamic[step].lane_states.add()
            lane_state.lane = int(lanes[i])
            lane_state.state = SIGNAL_STATE_NUMBERS[states[i]]
            if stops[0][i] is not None:
                lane_state.stop_point.x = stops[0][i]
                lane_state.stop_point.y = stops[1][i]
                if stops[2][i] is not None:
                    lane_state.stop_point.z = stops[2][i]
    return scenario


def _rows_by_lane(graph: pa.Table | None) -> dict[int, list[dict]]:
    """A scenario's lane_graph rows grouped by ``lane_index`` (row order kept)."""
    out: dict[int, list[dict]] = {}
    if graph is not None:
        for row in graph.to_pylist():
            out.setdefault(row["lane_index"], []).append(row)
    return out


def _boundary_type(name: str | None, report: WriteReport) -> int:
    name = name or "unknown"
    if name not in ROAD_LINE_SUBTYPES:
        mapped = LANE_BOUNDARY_TO_ROAD_LINE.get(name.lower(), "unknown")
        report.mapped[f"boundary type {name} -> {mapped}"] += 1
        name = mapped
    return ROAD_LINE_SUBTYPES[name]


def _fill_segment(segment: Any, row: dict, report: WriteReport) -> None:
    segment.lane_start_index = int(row["self_start"] or 0)
    segment.lane_end_index = int(row["self_end"] or 0)
    segment.boundary_feature_id = int(row["other_id"])
    segment.boundary_type = _boundary_type(row["boundary_type"], report)


def _write_topology(lane: Any, rows: list[dict], report: WriteReport) -> None:
    """The lane_graph rows of one lane as LaneCenter topology fields (rows in lane_graph order)."""
    neighbors: dict[tuple[str, int], Any] = {}
    for row in rows:
        relation = row["relation"]
        if relation == "successor":
            lane.exit_lanes.append(int(row["other_id"]))
        elif relation == "predecessor":
            lane.entry_lanes.append(int(row["other_id"]))
        elif relation in ("left_neighbor", "right_neighbor"):
            neighbor = getattr(lane, f"{relation}s").add()
            neighbor.feature_id = int(row["other_id"])
            neighbor.self_start_index = int(row["self_start"] or 0)
            neighbor.self_end_index = int(row["self_end"] or 0)
            neighbor.neighbor_start_index = int(row["other_start"] or 0)
            neighbor.neighbor_end_index = int(row["other_end"] or 0)
            neighbors[(relation, row["ordinal"])] = neighbor
        elif relation in ("left_boundary", "right_boundary"):
            side = relation.removesuffix("_boundary")
            _fill_segment(getattr(lane, f"{side}_boundaries").add(), row, report)
        else:  # *_neighbor_boundary: rows come after their neighbour's row
            side = relation.removesuffix("_boundary")
            neighbor = neighbors.get((side, row["neighbor_ordinal"]))
            if neighbor is None:
                report.mapped[f"{relation} without its neighbour row not written"] += 1
                continue
            _fill_segment(neighbor.boundaries.add(), row, report)


def _write_map(
    scenario: Any, map_table: pa.Table, report: WriteReport, graph_rows: dict[int, list[dict]] | None = None
) -> None:
    if map_table.num_rows == 0:
        return
    polyline_index = np.asarray(map_table.column("polyline_index").to_numpy(zero_copy_only=False))
    change = np.flatnonzero(polyline_index[1:] != polyline_index[:-1]) + 1
    starts = np.r_[0, change]
    ends = np.r_[change, polyline_index.size]
    x, _ = _numbers(map_table, "x")
    y, _ = _numbers(map_table, "y")
    z, z_present = _numbers(map_table, "z")
    kinds = map_table.column("polyline_type").to_pylist()
    subtypes = map_table.column("subtype").to_pylist()
    ids = map_table.column("polyline_id").to_pylist()
    speed = map_table.column("speed_limit_mph").to_pylist()
    related = map_table.column("related_ids").to_pylist()
    intersections = map_table.column("is_intersection").to_pylist()
    names = map_table.column_names
    interpolating = map_table.column("interpolating").to_pylist() if "interpolating" in names else None
    lane_attributes = [
        map_table.column(c).to_pylist() for c in ("turn_direction", "has_traffic_control") if c in names
    ]
    graph_rows = graph_rows or {}
    ones = np.ones(x.size, dtype=bool)
    # Point entries for each container field number used by the feature kinds (8 lane, 2 line/edge, 1 polygon).
    encoded = {
        number: encode_repeated(
            number, [(1, "double", x, ones), (2, "double", y, ones), (3, "double", z, z_present)]
        )
        for number in (1, 2, 8)
    }
    for start, end in zip(starts.tolist(), ends.tolist()):
        kind, subtype = kinds[start], subtypes[start]
        feature = scenario.map_features.add()
        feature.id = int(ids[start])
        if intersections[start] is not None:
            report.mapped["map.is_intersection not written"] += 1
        if any(values[start] is not None for values in lane_attributes):
            report.mapped["map.turn_direction/has_traffic_control not written"] += 1

        def points(number: int, first: int = start, last: int = end) -> bytes:
            data, offsets = encoded[number]
            return data[offsets[first] : offsets[last]]

        if kind == "lane_center":
            lane = feature.lane
            if speed[start] is not None:
                lane.speed_limit_mph = float(speed[start])
            lane.type = LANE_SUBTYPES.get(subtype or "undefined", 0)
            if subtype is not None and subtype not in LANE_SUBTYPES:
                report.mapped[f"lane subtype {subtype} -> undefined"] += 1
            lane.MergeFromString(points(8))
            if interpolating is not None and interpolating[start]:
                lane.interpolating = True
            _write_topology(lane, graph_rows.get(int(polyline_index[start]), []), report)
        elif kind in ("road_line", "lane_boundary"):
            name = subtype or "unknown"
            if kind == "lane_boundary":
                name = LANE_BOUNDARY_TO_ROAD_LINE.get(name, name)
                report.mapped["lane_boundary -> road_line"] += 1
            if name not in ROAD_LINE_SUBTYPES:
                report.mapped[f"road line subtype {name} -> unknown"] += 1
            feature.road_line.type = ROAD_LINE_SUBTYPES.get(name, 0)
            feature.road_line.MergeFromString(points(2))
        elif kind in ("road_edge", "drivable_area"):
            name = subtype or "unknown"
            if kind == "drivable_area":
                name = "road_edge_boundary"
                report.mapped["drivable_area -> closed road_edge"] += 1
            feature.road_edge.type = ROAD_EDGE_SUBTYPES.get(name, 0)
            feature.road_edge.MergeFromString(points(2))
            if kind == "drivable_area":
                feature.road_edge.MergeFromString(points(2, start, start + 1))  # close the ring
        elif kind in ("crosswalk", "speed_bump", "driveway"):
            getattr(feature, kind).MergeFromString(points(1))
        elif kind == "stop_sign":
            stop = feature.stop_sign
            stop.position.x, stop.position.y = float(x[start]), float(y[start])
            if z_present[start]:
                stop.position.z = float(z[start])
            stop.lane.extend(int(lane) for lane in (related[start] or []))
            if end - start > 1:
                report.mapped["stop_sign extra points not written"] += end - start - 1
        else:
            raise ValueError(f"polyline type {kind!r} has no WOMD map feature")


def write_womd(
    tables: dict[str, pa.Table], path: str | os.PathLike[str], report: WriteReport | None = None
) -> WriteReport:
    """Write every scenario of ``tables`` into one WOMD TFRecord file (atomically)."""
    report = report if report is not None else WriteReport()
    write_records(path, scenario_messages(tables, report))
    report.files.append(Path(path))
    return report


def write_womd_shards(
    tables: dict[str, pa.Table],
    out_dir: str | os.PathLike[str],
    *,
    num_shards: int = 1,
    split: str = "training",
) -> WriteReport:
    """Write the scenarios as ``num_shards`` files named like WOMD's (``training.tfrecord-00000-of-00004``).

    Scenario ``i`` goes to shard ``i * num_shards // num_scenarios`` (contiguous ranges, order kept).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = WriteReport()
    scenario_ids = tables["scenarios"].column("scenario_id").to_pylist()
    total = len(scenario_ids)
    bounds = [k * total // num_shards for k in range(num_shards + 1)]
    for k in range(num_shards):
        chosen = set(scenario_ids[bounds[k] : bounds[k + 1]])
        shard = {name: _rows_of(table, chosen) for name, table in tables.items() if table is not None}
        write_womd(shard, out_dir / f"{split}.tfrecord-{k:05d}-of-{num_shards:05d}", report)
    return report


def _rows_of(table: pa.Table, scenario_ids: set[str]) -> pa.Table:
    return table.filter(
        pc.is_in(table.column("scenario_id"), value_set=pa.array(sorted(scenario_ids), pa.string()))
    )
