"""Test oracle: the common-schema columns of a Scenario, read slowly through protobuf message objects.

Independent of the fast columnar decoder: it uses protobuf's own parser (upb) on the project's message
classes and plain Python loops, following the mapping documented in rmpdata.converters.womd.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sample_data import sample_path

from rmpdata.converters.womd import convert as womd
from rmpdata.converters.womd import proto as wp
from rmpdata.converters.womd import tfrecord
from rmpdata.dataset import schema

OBJECT_TYPES = {0: "unknown", 1: "vehicle", 2: "pedestrian", 3: "cyclist", 4: "other"}
KINDS = {
    "lane": "lane_center",
    "road_line": "road_line",
    "road_edge": "road_edge",
    "stop_sign": "stop_sign",
    "crosswalk": "crosswalk",
    "speed_bump": "speed_bump",
    "driveway": "driveway",
}


#: The agents and map columns the oracle reads from a Scenario (the rest are the scenario id, columns the
#: converter derives, or columns of other sources).
AGENT_COLUMNS = [
    c for c in schema.schema_for("agents").names if c not in ("scenario_id", "is_scored", "category")
]
MAP_COLUMNS = [
    c
    for c in schema.schema_for("map").names
    if c not in ("scenario_id", "is_intersection", "interpolating", "turn_direction", "has_traffic_control")
]


def read_sample(shared_data: Path, relative: str = "womd/motion_data_one_scenario.tfrecord"):
    """The real one-scenario sample: its path, the converter's result and the oracle's parsed Scenario."""
    path = sample_path(shared_data, relative)
    (record,) = tfrecord.read_records(path)
    return path, womd.convert_file(path), parse(record.data)


def parse(data: bytes):
    scenario = wp.Scenario()
    scenario.ParseFromString(data)
    return scenario


def agents_columns(scenario) -> dict[str, list]:
    out: dict[str, list] = {k: [] for k in AGENT_COLUMNS}
    targets = {r.track_index: int(r.difficulty) for r in scenario.tracks_to_predict}
    interest = set(scenario.objects_of_interest)
    names = {
        "x": "center_x",
        "y": "center_y",
        "z": "center_z",
        "heading": "heading",
        "vx": "velocity_x",
        "vy": "velocity_y",
        "length": "length",
        "width": "width",
        "height": "height",
    }
    for k, track in enumerate(scenario.tracks):
        for step, state in enumerate(track.states):
            out["track_id"].append(str(track.id))
            out["track_index"].append(k)
            out["step"].append(step)
            valid = state.HasField("valid") and state.valid
            out["valid"].append(valid)
            for column, field in names.items():
                out[column].append(getattr(state, field) if valid and state.HasField(field) else None)
            out["object_type"].append(OBJECT_TYPES[track.object_type])
            out["source_type"].append(wp.OBJECT_TYPE_NAMES[track.object_type])
            out["is_sdc"].append(scenario.HasField("sdc_track_index") and k == scenario.sdc_track_index)
            out["is_target"].append(k in targets)
            out["difficulty"].append(targets.get(k))
            out["is_interest"].append(track.id in interest)
    return out


def map_columns(scenario) -> dict[str, list]:
    out: dict[str, list] = {k: [] for k in MAP_COLUMNS}
    index = 0
    for feature in scenario.map_features:
        kind = feature.WhichOneof("feature_data")
        if kind is None:
            continue
        body = getattr(feature, kind)
        subtype = speed = related = None
        if kind == "lane":
            points = list(body.polyline)
            subtype = wp.subtype_name(wp.LANE_TYPE_NAMES[body.type])
            speed = float(np.float32(body.speed_limit_mph)) if body.HasField("speed_limit_mph") else None
        elif kind == "road_line":
            points = list(body.polyline)
            subtype = wp.subtype_name(wp.ROAD_LINE_TYPE_NAMES[body.type])
        elif kind == "road_edge":
            points = list(body.polyline)
            subtype = wp.subtype_name(wp.ROAD_EDGE_TYPE_NAMES[body.type])
        elif kind == "stop_sign":
            points = [body.position] if body.HasField("position") else []
            related = [str(lane) for lane in body.lane]
        else:
            points = list(body.polygon)
        if not points:
            continue
        for i, point in enumerate(points):
            out["polyline_id"].append(str(feature.id))
            out["polyline_index"].append(index)
            out["point_index"].append(i)
            out["x"].append(point.x)
            out["y"].append(point.y)
            out["z"].append(point.z if point.HasField("z") else None)
            out["polyline_type"].append(KINDS[kind])
            out["subtype"].append(subtype)
            out["speed_limit_mph"].append(speed)
            out["related_ids"].append(related)
        index += 1
    return out


def signals_columns(scenario) -> dict[str, list]:
    out: dict[str, list] = {k: [] for k in ("step", "lane_id", "state", "stop_x", "stop_y", "stop_z")}
    for step, dynamic in enumerate(scenario.dynamic_map_states):
        for lane_state in dynamic.lane_states:
            out["step"].append(step)
            out["lane_id"].append(str(lane_state.lane))
            out["state"].append(schema.SIGNAL_STATES[lane_state.state])
            has = lane_state.HasField("stop_point")
            point = lane_state.stop_point
            out["stop_x"].append(point.x if has and point.HasField("x") else None)
            out["stop_y"].append(point.y if has and point.HasField("y") else None)
            out["stop_z"].append(point.z if has and point.HasField("z") else None)
    return out


def lane_topology(scenario) -> dict[str, dict[str, list]]:
    """Per lane with points (by id): its topology lists as protobuf objects read them.

    ``{lane_id: {"entry": [ids], "exit": [ids], "left_neighbors": [(id, self_start, self_end,
    neighbor_start, neighbor_end, [boundary segments])], "right_neighbors": ..., "left_boundaries":
    [(lane_start, lane_end, boundary id, type name)], "right_boundaries": ..., "interpolating": bool}}``
    """

    def segments(values) -> list[tuple]:
        return [
            (
                b.lane_start_index,
                b.lane_end_index,
                str(b.boundary_feature_id),
                wp.subtype_name(wp.ROAD_LINE_TYPE_NAMES[b.boundary_type]),
            )
            for b in values
        ]

    out: dict[str, dict[str, list]] = {}
    for feature in scenario.map_features:
        if feature.WhichOneof("feature_data") != "lane" or not feature.lane.polyline:
            continue
        lane = feature.lane
        out[str(feature.id)] = {
            "entry": [str(v) for v in lane.entry_lanes],
            "exit": [str(v) for v in lane.exit_lanes],
            **{
                f"{side}_neighbors": [
                    (
                        str(n.feature_id),
                        n.self_start_index,
                        n.self_end_index,
                        n.neighbor_start_index,
                        n.neighbor_end_index,
                        segments(n.boundaries),
                    )
                    for n in getattr(lane, f"{side}_neighbors")
                ]
                for side in ("left", "right")
            },
            "left_boundaries": segments(lane.left_boundaries),
            "right_boundaries": segments(lane.right_boundaries),
            "interpolating": bool(lane.interpolating),
        }
    return out


def topology_from_tables(graph, map_table) -> dict[str, dict[str, list]]:
    """The same structure as :func:`lane_topology`, read back from ``lane_graph`` and ``map`` tables."""
    out: dict[str, dict[str, list]] = {}
    lanes = map_table.filter(pc_equal(map_table, "polyline_type", "lane_center")).to_pylist()
    for row in lanes:
        if row["point_index"] == 0:
            out[row["polyline_id"]] = {
                "entry": [],
                "exit": [],
                "left_neighbors": [],
                "right_neighbors": [],
                "left_boundaries": [],
                "right_boundaries": [],
                "interpolating": row["interpolating"],
            }
    for row in graph.to_pylist():
        lane = out[row["lane_id"]]
        relation = row["relation"]
        segment = (row["self_start"], row["self_end"], row["other_id"], row["boundary_type"])
        if relation == "successor":
            lane["exit"].append(row["other_id"])
        elif relation == "predecessor":
            lane["entry"].append(row["other_id"])
        elif relation.endswith("_neighbor"):
            lane[f"{relation}s"].append(
                (
                    row["other_id"],
                    row["self_start"],
                    row["self_end"],
                    row["other_start"],
                    row["other_end"],
                    [],
                )
            )
        elif relation.endswith("_neighbor_boundary"):
            side = relation.split("_")[0]
            lane[f"{side}_neighbors"][row["neighbor_ordinal"]][5].append(segment)
        else:
            lane[f"{relation.split('_')[0]}_boundaries"].append(segment)
    return out


def pc_equal(table, column: str, value: str):
    import pyarrow.compute as pc

    return pc.equal(table.column(column), value)
