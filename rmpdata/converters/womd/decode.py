"""Decode a batch of serialized WOMD ``Scenario`` messages straight into numpy columns.

Built on the lock-step walker of :mod:`rmpdata.converters.womd.wire`: one walk per message level
(Scenario, Track, MapFeature, feature body, DynamicMapState, TrafficSignalLaneState, RequiredPrediction)
for the whole batch, and layout-template decoding for the ~7.5k ``ObjectState`` and ~20k ``MapPoint``
messages of each scenario. Field numbers are those of the spec (``shared/spec/womd-format.md``).

The result (:class:`ScenarioColumns`) keeps protobuf's meaning of presence (``*_present`` masks) and
its ordering (tracks, states, features, points in file order). Scenarios that are malformed or
contradict themselves are listed in ``ScenarioColumns.problems`` (index -> reason); the caller decides
to raise or skip, and decodes the batch again without them.

Two implementations give the same columns:

- ``rmpdata-c``: the compiled extension ``rmpdata.converters.womd._fast`` (built by the package's install
  when a C compiler is present) decodes the wire bytes of the batch straight into preallocated numpy
  arrays, in two passes (count, then fill). It handles well-formed, self-consistent batches only: when a
  record is malformed, or the columns fail one of the consistency checks, the batch goes to the numpy
  path, which finds and names the precise problem.
- ``rmpdata-numpy``: the vectorised numpy decoder below (always available).

:data:`DECODER` is the one in use: ``rmpdata-c`` when the extension imports, unless the environment
variable ``RMPDATA_COMPILED=numpy`` asks for the numpy path (see :mod:`rmpdata.extensions`).

About 800 lines: the numpy decoder and the Python side of the compiled fast path stay in one module
because they share the field tables and the consistency checks and must agree bit for bit.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from rmpdata.converters.womd.proto import (
    LANE_TYPE_NAMES,
    OBJECT_TYPE_NAMES,
    ROAD_EDGE_TYPE_NAMES,
    ROAD_LINE_TYPE_NAMES,
    SIGNAL_STATE_NAMES,
)
from rmpdata.converters.womd.wire import (
    PAD,
    REASONS,
    WIRE_FIXED32,
    WIRE_FIXED64,
    WIRE_LEN,
    WIRE_VARINT,
    Fields,
    FixedField,
    decode_fixed,
    gather_fixed,
    repeated_fixed,
    repeated_varint,
    walk,
    walk_sequential,
)
from rmpdata.extensions import NUMPY, C, implementation, load_extension
from rmpdata.geometry import offsets_from_counts

log = logging.getLogger(__name__)

#: The output layout this module expects of the compiled extension (``LAYOUT_VERSION`` in womd/_fast.c).
_FAST_LAYOUT = 2

#: The compiled fast path (see setup.py), or None when it is not built (or stale).
_womd_fast = load_extension("rmpdata.converters.womd._fast", _FAST_LAYOUT)

DECODER_C, DECODER_NUMPY = C, NUMPY


def _choose_decoder() -> str:
    return implementation(_womd_fast, "rmpdata.converters.womd._fast")


#: The decoder :func:`decode_scenarios` uses: "rmpdata-c" (compiled extension) or "rmpdata-numpy".
#: Fixed per installation and environment, so a stage config that records it is deterministic there.
DECODER: str = _choose_decoder()
log.debug(
    "WOMD decoder: %s (compiled extension %s)", DECODER, "importable" if _womd_fast else "not importable"
)

# MapFeature.feature_data field numbers.
LANE, ROAD_LINE, ROAD_EDGE, STOP_SIGN, CROSSWALK, SPEED_BUMP, DRIVEWAY = 3, 4, 5, 7, 8, 9, 10
FEATURE_KINDS: dict[int, str] = {
    LANE: "lane_center",
    ROAD_LINE: "road_line",
    ROAD_EDGE: "road_edge",
    STOP_SIGN: "stop_sign",
    CROSSWALK: "crosswalk",
    SPEED_BUMP: "speed_bump",
    DRIVEWAY: "driveway",
}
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


def _body_wire_table() -> np.ndarray:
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


def _int64(values: np.ndarray) -> np.ndarray:
    return values.view(np.int64)


def _int32(values: np.ndarray) -> np.ndarray:
    # int32 fields are sign-extended to 64 bits on the wire; protobuf truncates to 32 bits.
    return values.astype(np.int64).astype(np.int32)


@dataclass
class LaneTopology:
    """The connectivity fields of every ``LaneCenter`` of a batch (feature indices index the batch's features).

    Rows of each array group are in a canonical order both decoders give: links and boundary segments
    sorted (stably, so file order inside) by feature then field; neighbours in file order per feature. ``*_field`` holds the LaneCenter field number: 9 entry_lanes, 10 exit_lanes,
    11 left_neighbors, 12 right_neighbors, 13 left_boundaries, 14 right_boundaries (a boundary segment
    inside a neighbour carries its neighbour's field, 11 or 12, and the neighbour's row).
    """

    interpolating: np.ndarray  # (P,) bool, per feature (false for non-lanes)
    link_feature: np.ndarray  # (E,) int64 feature index of the lane
    link_field: np.ndarray  # (E,) int64: 9 entry, 10 exit
    link_lane: np.ndarray  # (E,) int64 the other lane's feature id
    neighbor_feature: np.ndarray  # (B,) int64
    neighbor_field: np.ndarray  # (B,) int64: 11 left, 12 right
    neighbor_id: np.ndarray  # (B,) int64 the neighbour's feature id
    neighbor_self_start: np.ndarray  # (B,) int32
    neighbor_self_end: np.ndarray  # (B,) int32
    neighbor_start: np.ndarray  # (B,) int32
    neighbor_end: np.ndarray  # (B,) int32
    boundary_feature: np.ndarray  # (U,) int64
    boundary_field: np.ndarray  # (U,) int64: 13 left, 14 right, or 11/12 inside a neighbour
    boundary_neighbor: np.ndarray  # (U,) int64 row in the neighbour arrays, -1 for lane boundaries
    boundary_start: np.ndarray  # (U,) int32 lane_start_index
    boundary_end: np.ndarray  # (U,) int32 lane_end_index
    boundary_id: np.ndarray  # (U,) int64 boundary_feature_id
    boundary_type: np.ndarray  # (U,) int64 RoadLine.RoadLineType value


def _canonical_topology(topology: LaneTopology) -> LaneTopology:
    """Sort links and boundary segments into the canonical order (see :class:`LaneTopology`)."""
    t = topology
    # One stable sort of one key (field numbers are < 16). Boundary segments of one neighbour are
    # contiguous and in neighbour order in both decoders, so (feature, field) keeps them grouped.
    order = np.argsort((t.link_feature << 4) | t.link_field, kind="stable")
    for name in ("link_feature", "link_field", "link_lane"):
        setattr(t, name, getattr(t, name)[order])
    order = np.argsort((t.boundary_feature << 4) | t.boundary_field, kind="stable")
    for name in (
        "boundary_feature",
        "boundary_field",
        "boundary_neighbor",
        "boundary_start",
        "boundary_end",
        "boundary_id",
        "boundary_type",
    ):
        setattr(t, name, getattr(t, name)[order])
    return t


def _bad_boundary_type(boundary_type: np.ndarray) -> np.ndarray:
    """(U,) bool: a boundary segment's type is not a ``RoadLine.RoadLineType``."""
    return ~np.isin(boundary_type, _SUBTYPE_CODES[ROAD_LINE])


_NEIGHBOR_WIRES = {1: _V, 2: _V, 3: _V, 4: _V, 5: _V, 6: _L}
_BOUNDARY_WIRES = {1: _V, 2: _V, 3: _V, 4: _V}


def _lane_topology(
    buf: np.ndarray,
    bodies: Fields,
    lane_bodies: np.ndarray,
    body_feature: np.ndarray,
    body_scen: np.ndarray,
    num_features: int,
    problems: _Problems,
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
    link_lane = np.concatenate([_int64(values.astype(np.uint64)) for _, values in link_parts])

    def sub_messages(numbers: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        index = np.flatnonzero(np.isin(lanes.num, numbers) & (lanes.wire == WIRE_LEN))
        owner, start, length = lanes.elements(index)
        return owner, np.repeat(lanes.num[index], lanes.count[index]), start, start + length

    def varints(fields: Fields, count: int, numbers: range) -> list[np.ndarray]:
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
    seg_type = _int64(seg_type)
    problems.add(
        _bad_boundary_type(seg_type),
        lane_scen[seg_owner],
        lambda u: f"a lane boundary segment has type {seg_type[u]}, not a RoadLine.RoadLineType",
    )
    _merge_bad(bodies, lane_bodies, lanes)
    return _canonical_topology(
        LaneTopology(
            interpolating=interpolating,
            link_feature=link_feature,
            link_field=link_field,
            link_lane=link_lane,
            neighbor_feature=lane_feature[nb_owner].astype(np.int64),
            neighbor_field=nb_field.astype(np.int64),
            neighbor_id=_int64(nb_id),
            neighbor_self_start=_int32(nb_self_start),
            neighbor_self_end=_int32(nb_self_end),
            neighbor_start=_int32(nb_other_start),
            neighbor_end=_int32(nb_other_end),
            boundary_feature=lane_feature[seg_owner].astype(np.int64),
            boundary_field=seg_field,
            boundary_neighbor=seg_neighbor,
            boundary_start=_int32(seg_lane_start),
            boundary_end=_int32(seg_lane_end),
            boundary_id=_int64(seg_id),
            boundary_type=seg_type,
        )
    )


@dataclass
class ScenarioColumns:
    """Columns of a batch of scenarios (arrays are numpy; S scenarios, K tracks, R states, ...).

    Offsets arrays have one more entry than their owners (``a[off[i]:off[i+1]]`` belongs to owner i).
    """

    num_scenarios: int
    scenario_id: list[str]
    timestamps: np.ndarray  # (sum T,) float64 s
    timestamp_offsets: np.ndarray  # (S+1,)
    current_time_index: np.ndarray  # (S,) int32
    sdc_track_index: np.ndarray  # (S,) int32, -1 where absent
    track_offsets: np.ndarray  # (S+1,) into tracks
    track_id: np.ndarray  # (K,) int64
    track_type: np.ndarray  # (K,) int64 enum value
    states: dict[str, np.ndarray]  # (R,) per ObjectState field, R = sum over tracks of T
    states_present: dict[str, np.ndarray]  # (R,) bool
    predict_scenario: np.ndarray  # (Q,) scenario index of each tracks_to_predict entry
    predict_track_index: np.ndarray  # (Q,) int32
    predict_difficulty: np.ndarray  # (Q,) int32
    interest_scenario: np.ndarray  # (I,) scenario index of each objects_of_interest id
    interest_id: np.ndarray  # (I,) int64 object ids
    feature_offsets: np.ndarray  # (S+1,) into features
    feature_id: np.ndarray  # (P,) int64
    feature_kind: np.ndarray  # (P,) int64: MapFeature field number of the body, 0 when none is set
    feature_subtype: np.ndarray  # (P,) int64 enum value (lane/line/edge type), 0 for other kinds
    speed_limit_mph: np.ndarray  # (P,) float64
    speed_limit_present: np.ndarray  # (P,) bool
    point_offsets: np.ndarray  # (P+1,) into points
    points: dict[str, np.ndarray]  # (N,) x, y, z float64
    points_present: dict[str, np.ndarray]  # (N,) bool
    stop_lane_feature: np.ndarray  # (L,) feature index of each stop-sign controlled lane
    stop_lane_id: np.ndarray  # (L,) int64
    signal_step_offsets: np.ndarray  # (S+1,) into dynamic map states
    signal_state_offsets: np.ndarray  # (D+1,) into lane states
    signal_lane: np.ndarray  # (G,) int64 lane feature id
    signal_state: np.ndarray  # (G,) int64 enum value
    signal_stop: dict[str, np.ndarray]  # (G,) x, y, z float64
    signal_stop_present: dict[str, np.ndarray]  # (G,) bool
    #: Lane topology (:class:`LaneTopology`): entry/exit lanes, neighbours, boundary segments.
    topology: LaneTopology
    problems: dict[int, str] = field(default_factory=dict)


def track_keys(scenario: np.ndarray, object_id: np.ndarray) -> np.ndarray:
    """One int64 per (scenario, object id) pair, equal exactly where both are: for id membership tests.

    Args:
        scenario: (N,) scenario index of each id (non-negative).
        object_id: (N,) object ids in the int32 range (``Track.id``, ``objects_of_interest``).

    Returns:
        (N,) int64 ``scenario * 2**33 + (object_id + 2**31)`` (the id part is non-negative and < 2**32).
    """
    return np.asarray(scenario, dtype=np.int64) * (1 << 33) + (object_id + (1 << 31))


def _offsets(owner: np.ndarray, num_owners: int) -> np.ndarray:
    """Offsets from a sorted owner index per item: (num_owners + 1,)."""
    counts = np.bincount(owner, minlength=num_owners) if owner.size else np.zeros(num_owners, dtype=np.int64)
    return offsets_from_counts(counts)


# --- consistency rules both decoders apply (the numpy path names the scenario, the fast path falls back)

#: The values each enum defines (a value outside them makes the scenario invalid).
_OBJECT_TYPE_CODES = np.array(sorted(OBJECT_TYPE_NAMES), dtype=np.int64)
_SIGNAL_STATE_CODES = np.array(sorted(SIGNAL_STATE_NAMES), dtype=np.int64)
_SUBTYPE_CODES = {
    LANE: np.array(sorted(LANE_TYPE_NAMES), dtype=np.int64),
    ROAD_LINE: np.array(sorted(ROAD_LINE_TYPE_NAMES), dtype=np.int64),
    ROAD_EDGE: np.array(sorted(ROAD_EDGE_TYPE_NAMES), dtype=np.int64),
}


def _bad_current_index(current: np.ndarray, num_steps: np.ndarray) -> np.ndarray:
    """(S,) bool: ``current_time_index`` is not one of the scenario's ``num_steps`` timestamps."""
    return (current < 0) | (current >= np.maximum(num_steps, 1))


def _bad_sdc_index(sdc: np.ndarray, sdc_has: np.ndarray, tracks_per_scenario: np.ndarray) -> np.ndarray:
    """(S,) bool: ``sdc_track_index`` is set and not a track index (``sdc`` is -1 where unset)."""
    return (sdc >= tracks_per_scenario) | (sdc_has & (sdc < 0))


def _duplicate_track_ids(track_scen: np.ndarray, track_id: np.ndarray) -> np.ndarray:
    """(K,) bool: the track's id was already used by an earlier track of its scenario."""
    key = track_keys(track_scen, track_id)
    order = np.argsort(key, kind="stable")
    dup = np.zeros(key.size, dtype=bool)
    dup[order[1:][key[order][1:] == key[order][:-1]]] = True
    return dup


def _bad_predict_index(
    predict_index: np.ndarray, predict_scen: np.ndarray, tracks_per_scenario: np.ndarray
) -> np.ndarray:
    """(Q,) bool: a ``tracks_to_predict`` entry's ``track_index`` is not a track of its scenario."""
    if predict_scen.size == 0:
        return np.zeros(0, dtype=bool)
    return (predict_index < 0) | (predict_index >= tracks_per_scenario[predict_scen])


def _bad_difficulty(difficulty: np.ndarray) -> np.ndarray:
    """(Q,) bool: not a ``DifficultyLevel`` (0 none, 1 level 1, 2 level 2)."""
    return ~np.isin(difficulty, [0, 1, 2])


def _unknown_interest(
    interest_scenario: np.ndarray, interest_id: np.ndarray, track_scen: np.ndarray, track_id: np.ndarray
) -> np.ndarray:
    """(I,) bool: an ``objects_of_interest`` id is not the id of a track of its scenario."""
    return ~np.isin(track_keys(interest_scenario, interest_id), track_keys(track_scen, track_id))


class _Problems:
    """Per-scenario reasons; the first problem found for a scenario is kept."""

    def __init__(self) -> None:
        self.reasons: dict[int, str] = {}

    def add_bad(self, bad: np.ndarray, scenario_of: np.ndarray, what: str) -> None:
        for i in np.flatnonzero(bad):
            self.reasons.setdefault(
                int(scenario_of[i]), f"malformed {what}: {REASONS.get(int(bad[i]), 'bad bytes')}"
            )

    def add(self, mask: np.ndarray, scenario_of: np.ndarray, reason) -> None:
        for i in np.flatnonzero(mask):
            self.reasons.setdefault(int(scenario_of[i]), reason(int(i)))


def _children(
    fields: Fields, num: int, parent_scenario: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sub-messages in field ``num``: ``(parent index, start, end, scenario index)`` in order."""
    parent, start, length = fields.elements(fields.select(num, WIRE_LEN))
    return parent, start, start + length, parent_scenario[parent]


def decode_scenarios(records: list[bytes], *, decoder: str | None = None) -> ScenarioColumns:
    """Decode serialized ``Scenario`` messages (one per element of ``records``) into columns.

    ``decoder`` ("rmpdata-c" or "rmpdata-numpy", default :data:`DECODER`) picks the implementation; both
    give the same columns and problems. The C path hands a batch it does not accept (malformed or
    inconsistent records) to the numpy path.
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


def _decode(data: bytes, buf: np.ndarray, scen_start: np.ndarray, scen_end: np.ndarray) -> ScenarioColumns:
    num = scen_start.size
    problems = _Problems()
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
            problems.reasons.setdefault(i, "scenario_id is not valid UTF-8")
    problems.add(np.array([s == "" for s in scenario_id], dtype=bool), scen_index, lambda i: "no scenario_id")

    def scalar(fields: Fields, n: int, count: int, default: int) -> tuple[np.ndarray, np.ndarray]:
        at = fields.last(n, WIRE_VARINT, count)
        has = at >= 0
        out = np.full(count, default, dtype=np.int64)
        out[has] = _int64(fields.value[at[has]])
        return out, has

    current, _ = scalar(top, 10, num, 0)
    sdc, sdc_has = scalar(top, 6, num, -1)
    current = _int32(current.view(np.uint64))
    sdc = np.where(sdc_has, _int32(sdc.view(np.uint64)), -1).astype(np.int32)
    ts_offsets = _offsets(ts_owner, num)
    num_steps = np.diff(ts_offsets)
    problems.add(num_steps == 0, scen_index, lambda i: "no timestamps_seconds")
    problems.add(
        _bad_current_index(current, num_steps),
        scen_index,
        lambda i: f"current_time_index {current[i]} is outside the {num_steps[i]} timestamps",
    )

    # --- Tracks and their states -------------------------------------------------------------------
    _, t_start, t_end, track_scen = _children(top, 2, scen_index)
    track_offsets = _offsets(track_scen, num)
    tracks = walk(buf, t_start, t_end)
    tracks.check_wire(_TRACK_WIRES)
    problems.add_bad(tracks.bad, track_scen, "Track")
    num_tracks = t_start.size
    track_id, _ = scalar(tracks, 1, num_tracks, 0)
    track_id = _int32(track_id.view(np.uint64)).astype(np.int64)
    track_type, _ = scalar(tracks, 2, num_tracks, 0)
    state_track, s_start, s_end, state_scen = _children(tracks, 3, track_scen)
    state_counts = (
        np.bincount(state_track, minlength=num_tracks) if state_track.size else np.zeros(num_tracks, np.int64)
    )
    expected_steps = num_steps[track_scen] if num_tracks else np.zeros(0, np.int64)
    mismatch = state_counts != expected_steps
    problems.add(
        mismatch,
        track_scen,
        lambda k: (
            f"track {track_id[k]} (index {k - track_offsets[track_scen[k]]}) has {state_counts[k]} states but the "
            f"scenario has {expected_steps[k]} timestamps"
        ),
    )
    problems.add(
        ~np.isin(track_type, _OBJECT_TYPE_CODES),
        track_scen,
        lambda k: f"track {track_id[k]} has object_type {track_type[k]}, not a Track.ObjectType",
    )
    states, states_present, state_bad = decode_fixed(buf, s_start, s_end, OBJECT_STATE)
    problems.add_bad(state_bad, state_scen, "ObjectState")

    per_scen_tracks = np.diff(track_offsets)
    problems.add(
        _bad_sdc_index(sdc, sdc_has, per_scen_tracks),
        scen_index,
        lambda i: f"sdc_track_index {sdc[i]} is not one of the {per_scen_tracks[i]} tracks",
    )
    if num_tracks:
        # Duplicate object ids would make track_id ambiguous.
        dup = _duplicate_track_ids(track_scen, track_id)
        problems.add(dup, track_scen, lambda k: f"track id {track_id[k]} appears twice")

    # --- tracks_to_predict and objects_of_interest --------------------------------------------------
    _, r_start, r_end, predict_scen = _children(top, 11, scen_index)
    required = walk(buf, r_start, r_end)
    required.check_wire(_REQUIRED_WIRES)
    problems.add_bad(required.bad, predict_scen, "RequiredPrediction")
    predict_index, _ = scalar(required, 1, r_start.size, 0)
    predict_index = _int32(predict_index.view(np.uint64))
    difficulty, _ = scalar(required, 2, r_start.size, 0)
    problems.add(
        _bad_predict_index(predict_index, predict_scen, per_scen_tracks),
        predict_scen,
        lambda q: f"tracks_to_predict index {predict_index[q]} is not a track index",
    )
    problems.add(
        _bad_difficulty(difficulty),
        predict_scen,
        lambda q: f"tracks_to_predict difficulty {difficulty[q]} is not a DifficultyLevel",
    )
    interest_id = _int32(interest_raw).astype(np.int64)
    if interest_id.size:
        problems.add(
            _unknown_interest(interest_scenario, interest_id, track_scen, track_id),
            interest_scenario,
            lambda j: f"objects_of_interest id {interest_id[j]} is not a track id",
        )

    # --- Map features ------------------------------------------------------------------------------
    _, f_start, f_end, feat_scen = _children(top, 8, scen_index)
    num_features = f_start.size
    feature_offsets = _offsets(feat_scen, num)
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
    point_offsets = _offsets(point_feature, num_features)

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
        bad_enum = np.zeros(num_features, dtype=bool)
        bad_enum[body_feature[which]] = ~np.isin(subtype[body_feature[which]], _SUBTYPE_CODES[kind])
        problems.add(
            bad_enum,
            feat_scen,
            lambda p, kind=kind: (
                f"map feature {feature_id[p]} ({FEATURE_KINDS[kind]}) has type {subtype[p]}, not in its enum"
            ),
        )

    # --- Traffic signals ---------------------------------------------------------------------------
    _, d_start, d_end, dms_scen = _children(top, 7, scen_index)
    signal_step_offsets = _offsets(dms_scen, num)
    problems.add(
        np.diff(signal_step_offsets) > num_steps,
        scen_index,
        lambda i: (
            f"{signal_step_offsets[i + 1] - signal_step_offsets[i]} dynamic_map_states but only {num_steps[i]} timestamps"
        ),
    )
    dynamic = walk(buf, d_start, d_end)
    dynamic.check_wire({1: _L})
    problems.add_bad(dynamic.bad, dms_scen, "DynamicMapState")
    lane_state_dms, g_start, g_end, signal_scen = _children(dynamic, 1, dms_scen)
    signal_state_offsets = _offsets(lane_state_dms, d_start.size)
    lane_states, lane_states_present, lane_state_bad = decode_fixed(buf, g_start, g_end, LANE_STATE)
    problems.add_bad(lane_state_bad, signal_scen, "TrafficSignalLaneState")
    signal_lane = _int64(lane_states["lane"])
    signal_state = _int64(lane_states["state"])
    problems.add(
        ~np.isin(signal_state, _SIGNAL_STATE_CODES),
        signal_scen,
        lambda g: f"traffic signal state {signal_state[g]} is not a TrafficSignalLaneState.State",
    )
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

    return ScenarioColumns(
        num_scenarios=num,
        scenario_id=scenario_id,
        timestamps=timestamps,
        timestamp_offsets=ts_offsets,
        current_time_index=current,
        sdc_track_index=sdc,
        track_offsets=track_offsets,
        track_id=track_id,
        track_type=track_type,
        states=states,
        states_present=states_present,
        predict_scenario=predict_scen,
        predict_track_index=predict_index,
        predict_difficulty=difficulty.astype(np.int32),
        interest_scenario=interest_scenario,
        interest_id=interest_id,
        feature_offsets=feature_offsets,
        feature_id=feature_id,
        feature_kind=feature_kind,
        feature_subtype=subtype,
        speed_limit_mph=speed_limit,
        speed_limit_present=speed_present,
        point_offsets=point_offsets,
        points=points,
        points_present=points_present,
        stop_lane_feature=stop_lane_feature,
        stop_lane_id=_int64(stop_lane_raw.astype(np.uint64)),
        signal_step_offsets=signal_step_offsets,
        signal_state_offsets=signal_state_offsets,
        signal_lane=signal_lane,
        signal_state=signal_state,
        signal_stop=signal_stop,
        signal_stop_present=signal_stop_present,
        topology=topology,
        problems=dict(sorted(problems.reasons.items())),
    )


def _subset(fields: Fields, messages: np.ndarray) -> Fields:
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


def _merge_bad(fields: Fields, messages: np.ndarray, subset: Fields) -> None:
    """Copy reason codes found on a subset back to the parent's messages (first reason wins)."""
    newly = (fields.bad[messages] == 0) & (subset.bad != 0)
    fields.bad[messages[newly]] = subset.bad[newly]


# --- the compiled fast path --------------------------------------------------------------------------

# Columns of the extension's per-scenario, per-track and per-feature outputs (see womd/_fast.c).
_SC_ID_OFF, _SC_ID_LEN, _SC_ID_HAS, _SC_CURRENT, _SC_SDC, _SC_SDC_HAS = range(6)
_SC_N_TS, _SC_N_TRACKS, _SC_N_PREDICT, _SC_N_INTEREST, _SC_N_FEATURES, _SC_N_DMS = range(6, 12)
_FE_ID, _FE_KIND, _FE_SUBTYPE, _FE_N_POINTS, _FE_N_STOP_LANES, _FE_INTERPOLATING = range(6)
_STATE_FIELDS = ("x", "y", "z", "length", "width", "height", "heading", "vx", "vy", "valid")


def _output_layout(num: int, counts: tuple[int, ...]) -> list[tuple[tuple[int, ...], type]]:
    """Shapes and dtypes of the extension's outputs, in the order ``_womd_fast.fill`` takes them."""
    num_ts, num_tracks, num_states, num_q, num_i, num_features, num_points, num_l, num_d, num_g = counts[:10]
    num_links, num_neighbors, num_segments = counts[10:]
    f8, f4, u8, i8 = np.float64, np.float32, np.uint64, np.int64
    return [
        ((num, 12), i8),  # per scenario: see _SC_*
        ((num_ts,), f8),
        ((num_tracks, 3), u8),  # id, type, number of states
        *[((num_states,), f8)] * 3,  # x y z
        *[((num_states,), f4)] * 6,  # length width height heading vx vy
        ((num_states,), u8),  # valid
        ((10, num_states), np.bool_),  # presence of the ten ObjectState fields
        ((num_q, 2), u8),  # track_index, difficulty
        ((num_i,), u8),
        ((num_features, 6), u8),  # see _FE_*
        ((num_features,), f8),  # speed limit
        ((num_features,), np.bool_),
        *[((num_points,), f8)] * 3,
        ((3, num_points), np.bool_),
        ((num_l,), u8),
        ((num_d,), i8),  # lane states per dynamic map state
        ((num_g,), u8),  # lane
        ((num_g,), u8),  # state
        *[((num_g,), f8)] * 3,  # stop point
        ((3, num_g), np.bool_),
        ((num_links, 3), u8),  # feature, field, lane id
        ((num_neighbors, 7), u8),  # feature, field, id, self start/end, neighbour start/end
        ((num_segments, 7), u8),  # feature, field, neighbour row, lane start/end, boundary id, type
    ]


_ALIGN = 64


def _fast_outputs(num: int, counts: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    """The extension's output arrays for ``num`` records with element ``counts`` (see ``womd/_fast.c``).

    Uninitialised (the extension writes every element); all of them views of one allocation, which
    numpy backs with huge pages where the system allows: a batch's ~30 MB of outputs then costs a few
    hundred page faults instead of several thousand (each costs ~1 us here).
    """
    layout = _output_layout(num, counts)
    sizes = [int(np.prod(shape)) * np.dtype(dtype).itemsize for shape, dtype in layout]
    padded = [-(-n // _ALIGN) * _ALIGN for n in sizes]
    arena = np.empty(max(_ALIGN, sum(padded)), dtype=np.uint8)
    starts = np.cumsum([0, *padded[:-1]]).tolist()
    return tuple(
        arena[o : o + n].view(dtype).reshape(shape) for o, n, (shape, dtype) in zip(starts, sizes, layout)
    )


def _decode_fast(records: list[bytes]) -> ScenarioColumns | None:
    """The batch through the compiled extension; None when it is malformed or fails a consistency check.

    Every check of the numpy path that can produce a problem is repeated here on the finished columns, so
    a batch is accepted exactly when the numpy path would find no problem in it.
    """
    counts = _womd_fast.count(records)
    if counts is None:
        return None
    num = len(records)
    num_tracks, num_features = counts[1], counts[5]
    outputs = _fast_outputs(num, counts)
    (scen, timestamps, track, *rest) = outputs
    state_cols, state_present, pred, interest, feat, speed, speed_has = rest[:10], *rest[10:16]
    point_cols, point_present, stop_lane, dms, g_lane, g_state = rest[16:19], *rest[19:24]
    stop_cols, stop_present = rest[24:27], rest[27]
    links, neighbors, segments = rest[28:31]
    if _womd_fast.fill(records, counts, outputs) != 0:
        return None

    scenario_id = []
    for i, record in enumerate(records):
        if not scen[i, _SC_ID_HAS]:
            return None  # "no scenario_id"
        begin = int(scen[i, _SC_ID_OFF])
        try:
            text = bytes(record[begin : begin + int(scen[i, _SC_ID_LEN])]).decode("utf-8")
        except UnicodeDecodeError:
            return None
        if text == "":
            return None
        scenario_id.append(text)

    scen_index = np.arange(num)
    ts_offsets = offsets_from_counts(scen[:, _SC_N_TS])
    num_steps = np.diff(ts_offsets)
    current = _int32(scen[:, _SC_CURRENT].view(np.uint64))
    sdc_has = scen[:, _SC_SDC_HAS] != 0
    sdc = np.where(sdc_has, _int32(scen[:, _SC_SDC].view(np.uint64)), -1).astype(np.int32)
    track_offsets = offsets_from_counts(scen[:, _SC_N_TRACKS])
    per_scen_tracks = np.diff(track_offsets)
    track_scen = np.repeat(scen_index, per_scen_tracks)
    track_id = _int32(track[:, 0]).astype(np.int64)
    track_type = _int64(np.ascontiguousarray(track[:, 1]))
    state_counts = track[:, 2].astype(np.int64)
    predict_scen = np.repeat(scen_index, scen[:, _SC_N_PREDICT])
    predict_index = _int32(pred[:, 0])
    difficulty = _int64(np.ascontiguousarray(pred[:, 1]))
    interest_scenario = np.repeat(scen_index, scen[:, _SC_N_INTEREST])
    interest_id = _int32(interest).astype(np.int64)
    feature_offsets = offsets_from_counts(scen[:, _SC_N_FEATURES])
    feature_id = _int64(np.ascontiguousarray(feat[:, _FE_ID]))
    feature_kind = feat[:, _FE_KIND].astype(np.int64)
    subtype = _int64(np.ascontiguousarray(feat[:, _FE_SUBTYPE]))
    point_offsets = offsets_from_counts(feat[:, _FE_N_POINTS].astype(np.int64))
    stop_lane_feature = np.repeat(np.arange(num_features), feat[:, _FE_N_STOP_LANES].astype(np.int64))
    signal_step_offsets = offsets_from_counts(scen[:, _SC_N_DMS])
    signal_state_offsets = offsets_from_counts(dms)
    signal_state = _int64(g_state)

    # The consistency checks of the numpy path (same conditions); any failure -> the numpy path.
    if (num_steps == 0).any() or _bad_current_index(current, num_steps).any():
        return None
    if num_tracks and (state_counts != num_steps[track_scen]).any():
        return None
    if not np.isin(track_type, _OBJECT_TYPE_CODES).all():
        return None
    if _bad_sdc_index(sdc, sdc_has, per_scen_tracks).any():
        return None
    if num_tracks and _duplicate_track_ids(track_scen, track_id).any():
        return None
    if _bad_predict_index(predict_index, predict_scen, per_scen_tracks).any():
        return None
    if _bad_difficulty(difficulty).any():
        return None
    if interest_id.size and _unknown_interest(interest_scenario, interest_id, track_scen, track_id).any():
        return None
    for kind, codes in _SUBTYPE_CODES.items():
        if not np.isin(subtype[feature_kind == kind], codes).all():
            return None
    if (np.diff(signal_step_offsets) > num_steps).any():
        return None
    if not np.isin(signal_state, _SIGNAL_STATE_CODES).all():
        return None
    topology = _canonical_topology(
        LaneTopology(
            interpolating=feat[:, _FE_INTERPOLATING] != 0,
            link_feature=links[:, 0].astype(np.int64),
            link_field=links[:, 1].astype(np.int64),
            link_lane=_int64(np.ascontiguousarray(links[:, 2])),
            neighbor_feature=neighbors[:, 0].astype(np.int64),
            neighbor_field=neighbors[:, 1].astype(np.int64),
            neighbor_id=_int64(np.ascontiguousarray(neighbors[:, 2])),
            neighbor_self_start=_int32(neighbors[:, 3]),
            neighbor_self_end=_int32(neighbors[:, 4]),
            neighbor_start=_int32(neighbors[:, 5]),
            neighbor_end=_int32(neighbors[:, 6]),
            boundary_feature=segments[:, 0].astype(np.int64),
            boundary_field=segments[:, 1].astype(np.int64),
            boundary_neighbor=_int64(np.ascontiguousarray(segments[:, 2])),
            boundary_start=_int32(segments[:, 3]),
            boundary_end=_int32(segments[:, 4]),
            boundary_id=_int64(np.ascontiguousarray(segments[:, 5])),
            boundary_type=_int64(np.ascontiguousarray(segments[:, 6])),
        )
    )
    if _bad_boundary_type(topology.boundary_type).any():
        return None

    return ScenarioColumns(
        num_scenarios=num,
        scenario_id=scenario_id,
        timestamps=timestamps,
        timestamp_offsets=ts_offsets,
        current_time_index=current,
        sdc_track_index=sdc,
        track_offsets=track_offsets,
        track_id=track_id,
        track_type=track_type,
        states=dict(zip(_STATE_FIELDS, state_cols)),
        states_present=dict(zip(_STATE_FIELDS, state_present)),
        predict_scenario=predict_scen,
        predict_track_index=predict_index,
        predict_difficulty=difficulty.astype(np.int32),
        interest_scenario=interest_scenario,
        interest_id=interest_id,
        feature_offsets=feature_offsets,
        feature_id=feature_id,
        feature_kind=feature_kind,
        feature_subtype=subtype,
        speed_limit_mph=speed,
        speed_limit_present=speed_has,
        point_offsets=point_offsets,
        points=dict(zip(("x", "y", "z"), point_cols)),
        points_present=dict(zip(("x", "y", "z"), point_present)),
        stop_lane_feature=stop_lane_feature,
        stop_lane_id=_int64(stop_lane),
        signal_step_offsets=signal_step_offsets,
        signal_state_offsets=signal_state_offsets,
        signal_lane=_int64(g_lane),
        signal_state=signal_state,
        signal_stop=dict(zip(("x", "y", "z"), stop_cols)),
        signal_stop_present=dict(zip(("x", "y", "z"), stop_present)),
        topology=topology,
    )
