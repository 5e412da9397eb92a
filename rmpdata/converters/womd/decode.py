"""Decode a batch of serialized WOMD ``Scenario`` messages straight into numpy columns.

Built on the lock-step walker of :mod:`rmpdata.converters.womd.wire`: one walk per message level
(Scenario, Track, MapFeature, feature body, DynamicMapState, TrafficSignalLaneState, RequiredPrediction)
for the whole batch, and layout-template decoding for the ~7.5k ``ObjectState`` and ~20k ``MapPoint``
messages of each scenario. Field numbers are those of the spec (``shared/spec/womd-format.md``).

The result (:class:`ScenarioColumns`, :mod:`rmpdata.converters.womd.columns`) keeps protobuf's meaning of
presence (``*_present`` masks) and its ordering (tracks, states, features, points in file order).
Scenarios that are malformed or contradict themselves are listed in ``ScenarioColumns.problems``
(index -> reason); the caller decides to raise or skip, and decodes the batch again without them.

Two implementations give the same columns (both end in :func:`rmpdata.converters.womd.columns.assemble`,
which checks the consistency rules and builds the columns):

- ``rmpdata-c``: the compiled extension ``rmpdata.converters.womd._fast`` (built by the package's install
  when a C compiler is present; its Python side is :mod:`rmpdata.converters.womd.compiled`). It handles
  well-formed, self-consistent batches only: a batch it declines goes to the numpy path, which finds and
  names the precise problem.
- ``rmpdata-numpy``: the vectorised numpy decoder below (always available).

:data:`DECODER` is the one in use: ``rmpdata-c`` when the extension imports, unless the environment
variable ``RMPDATA_COMPILED=numpy`` asks for the numpy path (see :mod:`rmpdata.extensions`).
"""

from __future__ import annotations

import logging

import numpy as np

from rmpdata.arrays import AnyArray, BoolArray, IntArray, UInt8Array, UInt64Array
from rmpdata.converters.womd.columns import (
    CROSSWALK,
    DRIVEWAY,
    FEATURE_KINDS,
    LANE,
    ROAD_EDGE,
    ROAD_LINE,
    SPEED_BUMP,
    STOP_SIGN,
    LaneTopology,
    Problems,
    RawScenarios,
    ScenarioColumns,
    assemble,
    topology_from_rows,
    track_keys,
)
from rmpdata.converters.womd.columns import as_int32 as _int32
from rmpdata.converters.womd.columns import as_int64 as _int64
from rmpdata.converters.womd.compiled import EXTENSION as _womd_fast
from rmpdata.converters.womd.compiled import LAYOUT as _FAST_LAYOUT  # noqa: F401 (tests/test_extensions.py)
from rmpdata.converters.womd.compiled import NAME as _FAST_NAME
from rmpdata.converters.womd.compiled import decode_fast as _decode_fast
from rmpdata.converters.womd.fixed_layout import FixedField, decode_fixed
from rmpdata.converters.womd.wire import (
    PAD,
    WIRE_FIXED32,
    WIRE_FIXED64,
    WIRE_LEN,
    WIRE_VARINT,
    Fields,
    gather_fixed,
    repeated_fixed,
    repeated_varint,
    walk,
    walk_sequential,
)
from rmpdata.extensions import NUMPY, C, implementation

__all__ = [
    "DECODER",
    "DECODER_C",
    "DECODER_NUMPY",
    "FEATURE_KINDS",
    "LaneTopology",
    "ScenarioColumns",
    "decode_scenarios",
    "track_keys",
]

log = logging.getLogger(__name__)

DECODER_C, DECODER_NUMPY = C, NUMPY

#: The decoder :func:`decode_scenarios` uses: "rmpdata-c" (compiled extension) or "rmpdata-numpy".
#: Fixed per installation and environment, so a stage config that records it is deterministic there.
DECODER: str = implementation(_womd_fast, _FAST_NAME)
log.debug(
    "WOMD decoder: %s (compiled extension %s)", DECODER, "importable" if _womd_fast else "not importable"
)

#: Field number of the point list (or the single position) inside each feature body.
_POINTS_FIELD = {LANE: 8, ROAD_LINE: 2, ROAD_EDGE: 2, STOP_SIGN: 2, CROSSWALK: 1, SPEED_BUMP: 1, DRIVEWAY: 1}

OBJECT_STATE = (
    FixedField("x", 2, "double"),
    FixedField("y", 3, "double"),
    FixedField("z", 4, "double"),
    FixedField("length", 5, "float"),
    FixedField("width", 6, "float"),
    FixedField("height", 7, "float"),
    FixedField("heading", 8, "float"),
    FixedField("vx", 9, "float"),
    FixedField("vy", 10, "float"),
    FixedField("valid", 11, "varint"),
)
MAP_POINT = (FixedField("x", 1, "double"), FixedField("y", 2, "double"), FixedField("z", 3, "double"))
LANE_STATE = (
    FixedField("lane", 1, "varint"),
    FixedField("state", 2, "varint"),
    FixedField("stop_point", 3, "message"),
)

_V, _F64, _L, _F32 = (WIRE_VARINT,), (WIRE_FIXED64,), (WIRE_LEN,), (WIRE_FIXED32,)
_SCENARIO_WIRES = {
    1: (WIRE_FIXED64, WIRE_LEN),
    2: _L,
    4: (WIRE_VARINT, WIRE_LEN),
    5: _L,
    6: _V,
    7: _L,
    8: _L,
    10: _V,
    11: _L,
}
_TRACK_WIRES = {1: _V, 2: _V, 3: _L}
_FEATURE_WIRES = {1: _V, **{k: _L for k in FEATURE_KINDS}}
_LANE_WIRES = {1: _F64, 2: _V, 3: _V, 8: _L, 9: (0, 2), 10: (0, 2), 11: _L, 12: _L, 13: _L, 14: _L}
_LINE_WIRES = {1: _V, 2: _L}
_STOP_WIRES = {1: (WIRE_VARINT, WIRE_LEN), 2: _L}
_POLYGON_WIRES = {1: _L}
_REQUIRED_WIRES = {1: _V, 2: _V}


def _body_wire_table() -> BoolArray:
    """allowed[kind, field number, wire type] for the bodies of map features (unknown numbers: any)."""
    allowed = np.ones((max(FEATURE_KINDS) + 1, 16, 8), dtype=bool)
    for kind, wires in (
        (LANE, _LANE_WIRES),
        (ROAD_LINE, _LINE_WIRES),
        (ROAD_EDGE, _LINE_WIRES),
        (STOP_SIGN, _STOP_WIRES),
        (CROSSWALK, _POLYGON_WIRES),
        (SPEED_BUMP, _POLYGON_WIRES),
        (DRIVEWAY, _POLYGON_WIRES),
    ):
        for number, ok in wires.items():
            allowed[kind, number] = False
            allowed[kind, number, list(ok)] = True
    allowed[:, 15] = True  # numbers >= 15 are clipped to 15: none is known
    return allowed


_BODY_WIRES = _body_wire_table()


_NEIGHBOR_WIRES = {1: _V, 2: _V, 3: _V, 4: _V, 5: _V, 6: _L}
_BOUNDARY_WIRES = {1: _V, 2: _V, 3: _V, 4: _V}


def _lane_topology(
    buf: UInt8Array,
    bodies: Fields,
    lane_bodies: IntArray,
    body_feature: IntArray,
    body_scen: IntArray,
    num_features: int,
    problems: Problems,
) -> LaneTopology:
    """The topology fields of the lane bodies ``lane_bodies`` (indices into the walked ``bodies``)."""
    lanes = _subset(bodies, lane_bodies)
    lane_feature = body_feature[lane_bodies]
    lane_scen = body_scen[lane_bodies]
    interpolating = np.zeros(num_features, dtype=bool)
    at = lanes.last(3, WIRE_VARINT, lane_bodies.size)
    has = at >= 0
    interpolating[lane_feature[has]] = lanes.value[at[has]] != 0

    link_parts = [repeated_varint(buf, lanes, num) for num in (9, 10)]
    link_feature = np.concatenate([lane_feature[owner] for owner, _ in link_parts]).astype(np.int64)
    link_field = np.concatenate(
        [np.full(owner.size, num, np.int64) for (owner, _), num in zip(link_parts, (9, 10))]
    )
    link_lane = np.concatenate([values.astype(np.uint64) for _, values in link_parts])

    def sub_messages(numbers: tuple[int, ...]) -> tuple[IntArray, IntArray, IntArray, IntArray]:
        index = np.flatnonzero(np.isin(lanes.num, numbers) & (lanes.wire == WIRE_LEN))
        owner, start, length = lanes.elements(index)
        return owner, np.repeat(lanes.num[index], lanes.count[index]), start, start + length

    def varints(fields: Fields, count: int, numbers: range) -> list[UInt64Array]:
        out = []
        for num in numbers:
            at = fields.last(num, WIRE_VARINT, count)
            value = np.zeros(count, dtype=np.uint64)
            value[at >= 0] = fields.value[at[at >= 0]]
            out.append(value)
        return out

    nb_owner, nb_field, nb_start, nb_end = sub_messages((11, 12))
    neighbors = walk(buf, nb_start, nb_end)
    neighbors.check_wire(_NEIGHBOR_WIRES)
    nb_id, nb_self_start, nb_self_end, nb_other_start, nb_other_end = varints(
        neighbors, nb_start.size, range(1, 6)
    )
    nbb_owner, nbb_start, nbb_length = neighbors.elements(neighbors.select(6, WIRE_LEN))
    problems.add_bad(neighbors.bad, lane_scen[nb_owner], "LaneNeighbor")

    lb_owner, lb_field, lb_start, lb_end = sub_messages((13, 14))
    seg_start = np.concatenate([lb_start, nbb_start])
    seg_end = np.concatenate([lb_end, nbb_start + nbb_length])
    segments = walk(buf, seg_start, seg_end)
    segments.check_wire(_BOUNDARY_WIRES)
    seg_lane_start, seg_lane_end, seg_id, seg_type = varints(segments, seg_start.size, range(1, 5))
    seg_owner = np.concatenate([lb_owner, nb_owner[nbb_owner]]).astype(np.int64)
    seg_field = np.concatenate([lb_field, nb_field[nbb_owner]]).astype(np.int64)
    seg_neighbor = np.concatenate([np.full(lb_owner.size, -1, np.int64), nbb_owner.astype(np.int64)])
    problems.add_bad(segments.bad, lane_scen[seg_owner], "BoundarySegment")
    _merge_bad(bodies, lane_bodies, lanes)
    return topology_from_rows(
        interpolating,
        _rows(link_feature, link_field, link_lane),
        _rows(
            lane_feature[nb_owner], nb_field, nb_id, nb_self_start, nb_self_end, nb_other_start, nb_other_end
        ),
        _rows(
            lane_feature[seg_owner], seg_field, seg_neighbor, seg_lane_start, seg_lane_end, seg_id, seg_type
        ),
    )


def _rows(*columns: AnyArray) -> UInt64Array:
    """(N, len(columns)) uint64 rows from integer columns (N,) (two's complement for negative values)."""
    return np.column_stack([column.astype(np.uint64) for column in columns]).reshape(-1, len(columns))


def _children(
    fields: Fields, num: int, parent_scenario: IntArray
) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Sub-messages in field ``num``: ``(parent index, start, end, scenario index)`` in order."""
    parent, start, length = fields.elements(fields.select(num, WIRE_LEN))
    return parent, start, start + length, parent_scenario[parent]


def decode_scenarios(records: list[bytes], *, decoder: str | None = None) -> ScenarioColumns:
    """Decode serialized ``Scenario`` messages into columns.

    Both implementations give the same columns and problems. The C path hands a batch it does not accept
    (malformed or inconsistent records) to the numpy path.

    Args:
        records: one serialized ``Scenario`` per element (any bytes-like objects).
        decoder: "rmpdata-c" or "rmpdata-numpy"; default :data:`DECODER`.

    Returns:
        The batch's columns; ``problems`` names the scenarios that are malformed or inconsistent.

    Raises:
        ValueError: ``decoder`` is not one of the two.
    """
    decoder = DECODER if decoder is None else decoder
    if decoder not in (DECODER_C, DECODER_NUMPY):
        raise ValueError(f"unknown WOMD decoder {decoder!r} (use {DECODER_C!r} or {DECODER_NUMPY!r})")
    if not isinstance(records, (list, tuple)):
        records = list(records)  # both paths may read it
    if decoder == DECODER_C and _womd_fast is not None:
        columns = _decode_fast(records)
        if columns is not None:
            return columns
        log.debug("WOMD C decoder: batch of %d records not accepted; decoding it with numpy", len(records))
    return _decode_numpy(records)


def _decode_numpy(records: list[bytes]) -> ScenarioColumns:
    sizes = np.fromiter((len(r) for r in records), dtype=np.int64, count=len(records))
    data = b"".join([*records, bytes(PAD)])  # one copy, padded for look-ahead reads
    buf = np.frombuffer(data, dtype=np.uint8)
    scen_start = np.r_[0, np.cumsum(sizes)[:-1]].astype(np.int64) if len(records) else np.empty(0, np.int64)
    return _decode(data, buf, scen_start, scen_start + sizes)


def _counts(owner: IntArray, num_owners: int) -> IntArray:
    """(num_owners,) int64 items per owner, from the owner index ``owner`` (N,) of each item."""
    return np.bincount(owner, minlength=num_owners) if owner.size else np.zeros(num_owners, dtype=np.int64)


def _decode(data: bytes, buf: UInt8Array, scen_start: IntArray, scen_end: IntArray) -> ScenarioColumns:
    """Decode the scenarios at ``buf[scen_start[i]:scen_end[i]]`` (``data`` is ``buf``'s bytes, padded)."""
    num = scen_start.size
    problems = Problems()
    scen_index = np.arange(num)

    # --- Scenario: ~600 fields per message, walked in Python -----------------------------------------
    top = walk_sequential(data, scen_start, scen_end)
    top.check_wire(_SCENARIO_WIRES)
    ts_owner, timestamps = repeated_fixed(buf, top, 1, "<f8")
    interest_scenario, interest_raw = repeated_varint(buf, top, 4)
    problems.add_bad(top.bad, scen_index, "Scenario")

    id_at = top.last(5, WIRE_LEN, num)
    scenario_id = []
    for i in range(num):
        if id_at[i] < 0:
            scenario_id.append("")
            continue
        begin = int(top.last_start(id_at[i : i + 1])[0])
        raw = buf[begin : begin + int(top.length[id_at[i]])].tobytes()
        try:
            scenario_id.append(raw.decode("utf-8"))
        except UnicodeDecodeError:
            scenario_id.append("")
            problems.note(i, "scenario_id encoding", "scenario_id is not valid UTF-8")

    def scalar(fields: Fields, n: int, count: int, default: int) -> tuple[IntArray, BoolArray]:
        at = fields.last(n, WIRE_VARINT, count)
        has = at >= 0
        out = np.full(count, default, dtype=np.int64)
        out[has] = _int64(fields.value[at[has]])
        return out, has

    current, _ = scalar(top, 10, num, 0)
    sdc, sdc_has = scalar(top, 6, num, -1)

    # --- Tracks and their states -------------------------------------------------------------------
    _, t_start, t_end, track_scen = _children(top, 2, scen_index)
    tracks = walk(buf, t_start, t_end)
    tracks.check_wire(_TRACK_WIRES)
    problems.add_bad(tracks.bad, track_scen, "Track")
    num_tracks = t_start.size
    track_id, _ = scalar(tracks, 1, num_tracks, 0)
    track_type, _ = scalar(tracks, 2, num_tracks, 0)
    state_track, s_start, s_end, state_scen = _children(tracks, 3, track_scen)
    states, states_present, state_bad = decode_fixed(buf, s_start, s_end, OBJECT_STATE)
    problems.add_bad(state_bad, state_scen, "ObjectState")

    # --- tracks_to_predict ----------------------------------------------------------------------------
    _, r_start, r_end, predict_scen = _children(top, 11, scen_index)
    required = walk(buf, r_start, r_end)
    required.check_wire(_REQUIRED_WIRES)
    problems.add_bad(required.bad, predict_scen, "RequiredPrediction")
    predict_index, _ = scalar(required, 1, r_start.size, 0)
    difficulty, _ = scalar(required, 2, r_start.size, 0)

    # --- Map features ------------------------------------------------------------------------------
    _, f_start, f_end, feat_scen = _children(top, 8, scen_index)
    num_features = f_start.size
    features = walk(buf, f_start, f_end)
    features.check_wire(_FEATURE_WIRES)
    problems.add_bad(features.bad, feat_scen, "MapFeature")
    feature_id, _ = scalar(features, 1, num_features, 0)
    # The oneof: the last feature_data field set wins.
    body_mask = np.isin(features.num, list(FEATURE_KINDS)) & (features.wire == WIRE_LEN)
    body_index = np.flatnonzero(body_mask)
    if body_index.size:
        keep = np.r_[features.msg[body_index][1:] != features.msg[body_index][:-1], True]
        body_index = body_index[keep]
    body_feature = features.msg[body_index]
    feature_kind = np.zeros(num_features, dtype=np.int64)
    feature_kind[body_feature] = features.num[body_index]
    b_start = features.last_start(body_index)
    b_end = b_start + features.length[body_index]
    body_kind = feature_kind[body_feature]
    bodies = walk(buf, b_start, b_end)
    body_scen = feat_scen[body_feature]
    # Wire types allowed per (feature kind, field number): one lookup for all body fields.
    if bodies.num.size:
        entry_kind = body_kind[bodies.msg]
        wrong = ~_BODY_WIRES[entry_kind, np.minimum(bodies.num, _BODY_WIRES.shape[1] - 1), bodies.wire]
        if wrong.any():
            bodies.mark(bodies.msg[wrong], 5)
    stop_bodies = np.flatnonzero(body_kind == STOP_SIGN)
    stop_fields = _subset(bodies, stop_bodies)
    stop_lane_body, stop_lane_raw = repeated_varint(buf, stop_fields, 1)
    _merge_bad(bodies, stop_bodies, stop_fields)
    stop_lane_feature = (
        body_feature[stop_bodies[stop_lane_body]] if stop_lane_body.size else np.empty(0, np.int64)
    )
    topology = _lane_topology(
        buf, bodies, np.flatnonzero(body_kind == LANE), body_feature, body_scen, num_features, problems
    )
    problems.add_bad(bodies.bad, body_scen, "map feature body")

    entry_kind = body_kind[bodies.msg]
    points_field = np.zeros(entry_kind.shape, dtype=np.int64)
    for kind, n in _POINTS_FIELD.items():
        points_field[entry_kind == kind] = n
    point_entries = np.flatnonzero((bodies.num == points_field) & (bodies.wire == WIRE_LEN))
    point_body, p_start, p_length = bodies.elements(point_entries)
    point_feature = body_feature[point_body]
    p_end = p_start + p_length
    # A stop sign has one (optional) position: keep only its last occurrence.
    is_stop = feature_kind[point_feature] == STOP_SIGN
    if is_stop.any():
        drop = is_stop & np.r_[point_feature[1:] == point_feature[:-1], False]
        point_feature, p_start, p_end = point_feature[~drop], p_start[~drop], p_end[~drop]
    points, points_present, point_bad = decode_fixed(buf, p_start, p_end, MAP_POINT)
    problems.add_bad(point_bad, feat_scen[point_feature] if point_feature.size else point_feature, "MapPoint")

    # Lane speed limits and the type enums of lanes, road lines and road edges.
    speed_limit = np.zeros(num_features, dtype=np.float64)
    speed_present = np.zeros(num_features, dtype=bool)
    lane_bodies = np.flatnonzero(body_kind == LANE)
    lane_fields = _subset(bodies, lane_bodies)
    at = lane_fields.last(1, WIRE_FIXED64, lane_bodies.size)
    has = at >= 0
    speed_limit[body_feature[lane_bodies[has]]] = gather_fixed(buf, lane_fields.last_start(at[has]), "<f8")
    speed_present[body_feature[lane_bodies[has]]] = True
    subtype = np.zeros(num_features, dtype=np.int64)
    for kind, type_field in ((LANE, 2), (ROAD_LINE, 1), (ROAD_EDGE, 1)):
        which = np.flatnonzero(body_kind == kind)
        sub = _subset(bodies, which)
        at = sub.last(type_field, WIRE_VARINT, which.size)
        has = at >= 0
        subtype[body_feature[which[has]]] = _int64(sub.value[at[has]])

    # --- Traffic signals ---------------------------------------------------------------------------
    _, d_start, d_end, dms_scen = _children(top, 7, scen_index)
    dynamic = walk(buf, d_start, d_end)
    dynamic.check_wire({1: _L})
    problems.add_bad(dynamic.bad, dms_scen, "DynamicMapState")
    lane_state_dms, g_start, g_end, signal_scen = _children(dynamic, 1, dms_scen)
    lane_states, lane_states_present, lane_state_bad = decode_fixed(buf, g_start, g_end, LANE_STATE)
    problems.add_bad(lane_state_bad, signal_scen, "TrafficSignalLaneState")
    has_stop = np.flatnonzero(lane_states_present["stop_point"])
    sp_start = lane_states["stop_point"][has_stop]
    sp_end = sp_start + lane_states["stop_point.length"][has_stop]
    stop_values, stop_present_sub, stop_bad = decode_fixed(buf, sp_start, sp_end, MAP_POINT)
    problems.add_bad(stop_bad, signal_scen[has_stop], "stop_point")
    signal_stop = {k: np.zeros(g_start.size, dtype=np.float64) for k in ("x", "y", "z")}
    signal_stop_present = {k: np.zeros(g_start.size, dtype=bool) for k in ("x", "y", "z")}
    for k in ("x", "y", "z"):
        signal_stop[k][has_stop] = stop_values[k]
        signal_stop_present[k][has_stop] = stop_present_sub[k]

    raw_columns = RawScenarios(
        scenario_id=scenario_id,
        timestamps=timestamps,
        steps=_counts(ts_owner, num),
        current=_int32(current),
        sdc=np.where(sdc_has, _int32(sdc), -1).astype(np.int32),
        sdc_present=sdc_has,
        tracks=_counts(track_scen, num),
        track_id=_int32(track_id).astype(np.int64),
        track_type=track_type,
        track_states=_counts(state_track, num_tracks),
        states=states,
        states_present=states_present,
        predictions=_counts(predict_scen, num),
        predict_index=_int32(predict_index),
        difficulty=difficulty,
        interests=_counts(interest_scenario, num),
        interest_id=_int32(interest_raw).astype(np.int64),
        features=_counts(feat_scen, num),
        feature_id=feature_id,
        feature_kind=feature_kind,
        subtype=subtype,
        speed_limit=speed_limit,
        speed_present=speed_present,
        feature_points=_counts(point_feature, num_features),
        points=points,
        points_present=points_present,
        stop_lane_feature=stop_lane_feature,
        stop_lane_id=_int64(stop_lane_raw.astype(np.uint64)),
        dynamic_states=_counts(dms_scen, num),
        lane_states=_counts(lane_state_dms, d_start.size),
        signal_lane=_int64(lane_states["lane"]),
        signal_state=_int64(lane_states["state"]),
        signal_stop=signal_stop,
        signal_stop_present=signal_stop_present,
        topology=topology,
    )
    return assemble(raw_columns, problems)


def _subset(fields: Fields, messages: IntArray) -> Fields:
    """The fields of ``messages`` (sorted indices into the walked batch), renumbered 0..len-1.

    The subset has its own ``bad`` array; merge it back with :func:`_merge_bad`.
    """
    lookup = np.full(fields.bad.size, -1, dtype=np.int64)
    lookup[messages] = np.arange(messages.size)
    keep = np.flatnonzero(lookup[fields.msg] >= 0) if fields.msg.size else fields.msg
    return Fields(
        lookup[fields.msg[keep]],
        fields.num[keep],
        fields.wire[keep],
        fields.start[keep],
        fields.length[keep],
        fields.value[keep],
        fields.count[keep],
        fields.stride[keep],
        fields.bad[messages].copy(),
    )


def _merge_bad(fields: Fields, messages: IntArray, subset: Fields) -> None:
    """Copy reason codes found on a subset back to the parent's messages (first reason wins)."""
    newly = (fields.bad[messages] == 0) & (subset.bad != 0)
    fields.bad[messages[newly]] = subset.bad[newly]
