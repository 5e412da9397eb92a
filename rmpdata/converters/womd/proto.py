"""The project's own protobuf classes for the WOMD ``Scenario`` message and its sub-messages.

Built at import time from the field tables in ``shared/spec/womd-format.md`` (field numbers, types and enum
values are wire-format facts); no ``.proto`` file or generated code is used. The classes live in a private
descriptor pool, so they never clash with an installed ``waymo_open_dataset`` package.

They serve two purposes: the WOMD *writer* (synthetic scenes -> TFRecord files) and the test *oracle* of the
fast columnar decoder in :mod:`rmpdata.converters.womd.decode`. The converter itself does not go through
them, because reading every state through Python message objects is ~20x slower than parsing.

Fields 12/13 of ``Scenario`` (compressed lidar / camera tokens) are not modelled: they are kept as unknown
fields by protobuf and skipped by the fast decoder.
"""

from __future__ import annotations

from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

#: Package of the private descriptor pool (the official package is ``waymo.open_dataset``).
PACKAGE = "rmpdata.womd"

_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {
    "double": _F.TYPE_DOUBLE,
    "float": _F.TYPE_FLOAT,
    "bool": _F.TYPE_BOOL,
    "int32": _F.TYPE_INT32,
    "int64": _F.TYPE_INT64,
    "string": _F.TYPE_STRING,
}

# Enums: name -> [(value name, number)], exactly as in the spec's tables.
OBJECT_TYPE = [
    ("TYPE_UNSET", 0),
    ("TYPE_VEHICLE", 1),
    ("TYPE_PEDESTRIAN", 2),
    ("TYPE_CYCLIST", 3),
    ("TYPE_OTHER", 4),
]
DIFFICULTY_LEVEL = [("NONE", 0), ("LEVEL_1", 1), ("LEVEL_2", 2)]
SIGNAL_STATE = [
    ("LANE_STATE_UNKNOWN", 0),
    ("LANE_STATE_ARROW_STOP", 1),
    ("LANE_STATE_ARROW_CAUTION", 2),
    ("LANE_STATE_ARROW_GO", 3),
    ("LANE_STATE_STOP", 4),
    ("LANE_STATE_CAUTION", 5),
    ("LANE_STATE_GO", 6),
    ("LANE_STATE_FLASHING_STOP", 7),
    ("LANE_STATE_FLASHING_CAUTION", 8),
]
LANE_TYPE = [("TYPE_UNDEFINED", 0), ("TYPE_FREEWAY", 1), ("TYPE_SURFACE_STREET", 2), ("TYPE_BIKE_LANE", 3)]
ROAD_EDGE_TYPE = [("TYPE_UNKNOWN", 0), ("TYPE_ROAD_EDGE_BOUNDARY", 1), ("TYPE_ROAD_EDGE_MEDIAN", 2)]
ROAD_LINE_TYPE = [
    ("TYPE_UNKNOWN", 0),
    ("TYPE_BROKEN_SINGLE_WHITE", 1),
    ("TYPE_SOLID_SINGLE_WHITE", 2),
    ("TYPE_SOLID_DOUBLE_WHITE", 3),
    ("TYPE_BROKEN_SINGLE_YELLOW", 4),
    ("TYPE_BROKEN_DOUBLE_YELLOW", 5),
    ("TYPE_SOLID_SINGLE_YELLOW", 6),
    ("TYPE_SOLID_DOUBLE_YELLOW", 7),
    ("TYPE_PASSING_DOUBLE_YELLOW", 8),
]

# Messages: name -> (fields, nested enums, oneof of fields). A field is
# (name, number, type, label) where type is a scalar name, "enum:<Message.Enum>" or a message name.
_O, _R = "optional", "repeated"
_MESSAGES: dict[str, dict[str, Any]] = {
    "MapPoint": {"fields": [("x", 1, "double", _O), ("y", 2, "double", _O), ("z", 3, "double", _O)]},
    "BoundarySegment": {
        "fields": [
            ("lane_start_index", 1, "int32", _O),
            ("lane_end_index", 2, "int32", _O),
            ("boundary_feature_id", 3, "int64", _O),
            ("boundary_type", 4, "enum:RoadLine.RoadLineType", _O),
        ]
    },
    "LaneNeighbor": {
        "fields": [
            ("feature_id", 1, "int64", _O),
            ("self_start_index", 2, "int32", _O),
            ("self_end_index", 3, "int32", _O),
            ("neighbor_start_index", 4, "int32", _O),
            ("neighbor_end_index", 5, "int32", _O),
            ("boundaries", 6, "BoundarySegment", _R),
        ]
    },
    "LaneCenter": {
        "enums": {"LaneType": LANE_TYPE},
        "fields": [
            ("speed_limit_mph", 1, "double", _O),
            ("type", 2, "enum:LaneCenter.LaneType", _O),
            ("interpolating", 3, "bool", _O),
            ("polyline", 8, "MapPoint", _R),
            ("entry_lanes", 9, "int64", "packed"),
            ("exit_lanes", 10, "int64", "packed"),
            ("left_boundaries", 13, "BoundarySegment", _R),
            ("right_boundaries", 14, "BoundarySegment", _R),
            ("left_neighbors", 11, "LaneNeighbor", _R),
            ("right_neighbors", 12, "LaneNeighbor", _R),
        ],
    },
    "RoadEdge": {
        "enums": {"RoadEdgeType": ROAD_EDGE_TYPE},
        "fields": [("type", 1, "enum:RoadEdge.RoadEdgeType", _O), ("polyline", 2, "MapPoint", _R)],
    },
    "RoadLine": {
        "enums": {"RoadLineType": ROAD_LINE_TYPE},
        "fields": [("type", 1, "enum:RoadLine.RoadLineType", _O), ("polyline", 2, "MapPoint", _R)],
    },
    "StopSign": {"fields": [("lane", 1, "int64", _R), ("position", 2, "MapPoint", _O)]},
    "Crosswalk": {"fields": [("polygon", 1, "MapPoint", _R)]},
    "SpeedBump": {"fields": [("polygon", 1, "MapPoint", _R)]},
    "Driveway": {"fields": [("polygon", 1, "MapPoint", _R)]},
    "MapFeature": {
        "fields": [
            ("id", 1, "int64", _O),
            ("lane", 3, "LaneCenter", _O),
            ("road_line", 4, "RoadLine", _O),
            ("road_edge", 5, "RoadEdge", _O),
            ("stop_sign", 7, "StopSign", _O),
            ("crosswalk", 8, "Crosswalk", _O),
            ("speed_bump", 9, "SpeedBump", _O),
            ("driveway", 10, "Driveway", _O),
        ],
        "oneof": (
            "feature_data",
            ("lane", "road_line", "road_edge", "stop_sign", "crosswalk", "speed_bump", "driveway"),
        ),
    },
    "TrafficSignalLaneState": {
        "enums": {"State": SIGNAL_STATE},
        "fields": [
            ("lane", 1, "int64", _O),
            ("state", 2, "enum:TrafficSignalLaneState.State", _O),
            ("stop_point", 3, "MapPoint", _O),
        ],
    },
    "DynamicState": {
        "fields": [
            ("timestamp_seconds", 1, "double", _O),
            ("lane_states", 2, "TrafficSignalLaneState", _R),
        ]
    },
    "Map": {"fields": [("map_features", 1, "MapFeature", _R), ("dynamic_states", 2, "DynamicState", _R)]},
    "ObjectState": {
        "fields": [
            ("center_x", 2, "double", _O),
            ("center_y", 3, "double", _O),
            ("center_z", 4, "double", _O),
            ("length", 5, "float", _O),
            ("width", 6, "float", _O),
            ("height", 7, "float", _O),
            ("heading", 8, "float", _O),
            ("velocity_x", 9, "float", _O),
            ("velocity_y", 10, "float", _O),
            ("valid", 11, "bool", _O),
        ]
    },
    "Track": {
        "enums": {"ObjectType": OBJECT_TYPE},
        "fields": [
            ("id", 1, "int32", _O),
            ("object_type", 2, "enum:Track.ObjectType", _O),
            ("states", 3, "ObjectState", _R),
        ],
    },
    "DynamicMapState": {"fields": [("lane_states", 1, "TrafficSignalLaneState", _R)]},
    "RequiredPrediction": {
        "enums": {"DifficultyLevel": DIFFICULTY_LEVEL},
        "fields": [
            ("track_index", 1, "int32", _O),
            ("difficulty", 2, "enum:RequiredPrediction.DifficultyLevel", _O),
        ],
    },
    "Scenario": {
        "fields": [
            ("scenario_id", 5, "string", _O),
            ("timestamps_seconds", 1, "double", _R),
            ("current_time_index", 10, "int32", _O),
            ("tracks", 2, "Track", _R),
            ("dynamic_map_states", 7, "DynamicMapState", _R),
            ("map_features", 8, "MapFeature", _R),
            ("sdc_track_index", 6, "int32", _O),
            ("objects_of_interest", 4, "int32", _R),
            ("tracks_to_predict", 11, "RequiredPrediction", _R),
        ],
        "reserved": (9,),
    },
}


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(
        name="rmpdata/womd_scenario.proto", package=PACKAGE, syntax="proto2"
    )
    for name, spec in _MESSAGES.items():
        message = fdp.message_type.add(name=name)
        for enum_name, values in spec.get("enums", {}).items():
            enum = message.enum_type.add(name=enum_name)
            for value_name, number in values:
                enum.value.add(name=value_name, number=number)
        oneof_name, oneof_members = spec.get("oneof", (None, ()))
        if oneof_name:
            message.oneof_decl.add(name=oneof_name)
        for number in spec.get("reserved", ()):
            message.reserved_range.add(start=number, end=number + 1)
        for field_name, number, kind, label in spec["fields"]:
            field = message.field.add(name=field_name, number=number)
            field.label = _F.LABEL_OPTIONAL if label == _O else _F.LABEL_REPEATED
            if label == "packed":
                field.options.packed = True
            if kind in _SCALARS:
                field.type = _SCALARS[kind]
            elif kind.startswith("enum:"):
                field.type = _F.TYPE_ENUM
                field.type_name = f".{PACKAGE}.{kind[5:]}"
            else:
                field.type = _F.TYPE_MESSAGE
                field.type_name = f".{PACKAGE}.{kind}"
            if field_name in oneof_members:
                field.oneof_index = 0
    return fdp


_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_file_descriptor())


def message_class(name: str) -> type:
    """The generated message class of ``name`` (e.g. ``"Scenario"``, ``"MapFeature"``)."""
    return message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))


Scenario = message_class("Scenario")
Track = message_class("Track")
ObjectState = message_class("ObjectState")
MapFeature = message_class("MapFeature")
MapPoint = message_class("MapPoint")
DynamicMapState = message_class("DynamicMapState")
TrafficSignalLaneState = message_class("TrafficSignalLaneState")
RequiredPrediction = message_class("RequiredPrediction")
Map = message_class("Map")

#: Enum number -> name, per enum.
OBJECT_TYPE_NAMES: dict[int, str] = {n: s for s, n in OBJECT_TYPE}
LANE_TYPE_NAMES: dict[int, str] = {n: s for s, n in LANE_TYPE}
ROAD_LINE_TYPE_NAMES: dict[int, str] = {n: s for s, n in ROAD_LINE_TYPE}
ROAD_EDGE_TYPE_NAMES: dict[int, str] = {n: s for s, n in ROAD_EDGE_TYPE}
SIGNAL_STATE_NAMES: dict[int, str] = {n: s for s, n in SIGNAL_STATE}


def subtype_name(enum_name: str) -> str:
    """The common-schema ``map.subtype`` for a WOMD enum value name: lower case without ``TYPE_``.

    ``TYPE_SURFACE_STREET`` -> ``surface_street``, ``TYPE_ROAD_EDGE_BOUNDARY`` -> ``road_edge_boundary``.
    """
    return enum_name.removeprefix("TYPE_").lower()
