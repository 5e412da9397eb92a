"""The decoded columns of a batch of WOMD scenarios, and the one place they are checked and assembled.

Both decoders (the numpy walk of :mod:`rmpdata.converters.womd.decode` and the compiled fast path of
:mod:`rmpdata.converters.womd.compiled`) decode the wire bytes into the same raw arrays and hand them to
:func:`assemble`, which runs the consistency rules of the spec (``shared/spec/womd-format.md``) on them and
builds :class:`ScenarioColumns`. A scenario that breaks a rule is named in ``ScenarioColumns.problems``
with the first problem found, in the order of :data:`CHECK_ORDER` (the order the numpy decoder meets
them while it walks the messages), so both decoders name the same problem.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rmpdata.arrays import AnyArray, BoolArray, FloatArray, Int32Array, IntArray, UInt64Array
from rmpdata.converters.womd.proto import (
    LANE_TYPE_NAMES,
    OBJECT_TYPE_NAMES,
    ROAD_EDGE_TYPE_NAMES,
    ROAD_LINE_TYPE_NAMES,
    SIGNAL_STATE_NAMES,
)
from rmpdata.converters.womd.wire import REASONS
from rmpdata.geometry import offsets_from_counts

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

#: The values each enum defines (a value outside them makes the scenario invalid).
_OBJECT_TYPE_CODES = np.array(sorted(OBJECT_TYPE_NAMES), dtype=np.int64)
_SIGNAL_STATE_CODES = np.array(sorted(SIGNAL_STATE_NAMES), dtype=np.int64)
_SUBTYPE_CODES = {
    LANE: np.array(sorted(LANE_TYPE_NAMES), dtype=np.int64),
    ROAD_LINE: np.array(sorted(ROAD_LINE_TYPE_NAMES), dtype=np.int64),
    ROAD_EDGE: np.array(sorted(ROAD_EDGE_TYPE_NAMES), dtype=np.int64),
}


def as_int64(values: UInt64Array) -> IntArray:
    """The int64 reading of raw uint64 wire values ``(N,)`` (two's complement, as protobuf reads int64)."""
    return values.view(np.int64)


def as_int32(values: AnyArray) -> Int32Array:
    """The int32 reading of raw 64-bit wire values ``(N,)``.

    int32 fields are sign-extended to 64 bits on the wire; protobuf truncates them to 32 bits.
    """
    return values.astype(np.int64).astype(np.int32)


@dataclass
class LaneTopology:
    """The connectivity fields of every ``LaneCenter`` of a batch (feature indices index the batch's features).

    Rows of each array group are in a canonical order both decoders give (:func:`canonical_topology`):
    links and boundary segments sorted (stably, so file order inside) by feature then field; neighbours
    in file order per feature. ``*_field`` holds the LaneCenter field number: 9 entry_lanes, 10
    exit_lanes, 11 left_neighbors, 12 right_neighbors, 13 left_boundaries, 14 right_boundaries (a
    boundary segment inside a neighbour carries its neighbour's field, 11 or 12, and the neighbour's row).
    """

    interpolating: BoolArray  # (P,) bool, per feature (false for non-lanes)
    link_feature: IntArray  # (E,) int64 feature index of the lane
    link_field: IntArray  # (E,) int64: 9 entry, 10 exit
    link_lane: IntArray  # (E,) int64 the other lane's feature id
    neighbor_feature: IntArray  # (B,) int64
    neighbor_field: IntArray  # (B,) int64: 11 left, 12 right
    neighbor_id: IntArray  # (B,) int64 the neighbour's feature id
    neighbor_self_start: Int32Array  # (B,) int32
    neighbor_self_end: Int32Array  # (B,) int32
    neighbor_start: Int32Array  # (B,) int32
    neighbor_end: Int32Array  # (B,) int32
    boundary_feature: IntArray  # (U,) int64
    boundary_field: IntArray  # (U,) int64: 13 left, 14 right, or 11/12 inside a neighbour
    boundary_neighbor: IntArray  # (U,) int64 row in the neighbour arrays, -1 for lane boundaries
    boundary_start: Int32Array  # (U,) int32 lane_start_index
    boundary_end: Int32Array  # (U,) int32 lane_end_index
    boundary_id: IntArray  # (U,) int64 boundary_feature_id
    boundary_type: IntArray  # (U,) int64 RoadLine.RoadLineType value


def canonical_topology(topology: LaneTopology) -> LaneTopology:
    """Sort links and boundary segments into the canonical order (see :class:`LaneTopology`), in place.

    Args:
        topology: the lane topology of a batch in the order its decoder found the rows.

    Returns:
        ``topology`` itself, reordered.
    """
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


def topology_from_rows(
    interpolating: BoolArray, links: UInt64Array, neighbors: UInt64Array, segments: UInt64Array
) -> LaneTopology:
    """The :class:`LaneTopology` of a batch from its rows of raw uint64 wire values, in the decoder's order.

    Args:
        interpolating: (P,) per feature.
        links: (E, 3) feature index, field (9 entry, 10 exit), the other lane's id.
        neighbors: (B, 7) feature index, field (11 left, 12 right), the neighbour's id, self start and
            end index, neighbour start and end index.
        segments: (U, 7) feature index, field (13, 14, or the neighbour's), neighbour row (-1 for a lane
            boundary), lane start and end index, boundary feature id, boundary type.

    Returns:
        The topology, rows as given (:func:`assemble` puts them in the canonical order).
    """
    return LaneTopology(
        interpolating=interpolating,
        link_feature=links[:, 0].astype(np.int64),
        link_field=links[:, 1].astype(np.int64),
        link_lane=as_int64(np.ascontiguousarray(links[:, 2])),
        neighbor_feature=neighbors[:, 0].astype(np.int64),
        neighbor_field=neighbors[:, 1].astype(np.int64),
        neighbor_id=as_int64(np.ascontiguousarray(neighbors[:, 2])),
        neighbor_self_start=as_int32(neighbors[:, 3]),
        neighbor_self_end=as_int32(neighbors[:, 4]),
        neighbor_start=as_int32(neighbors[:, 5]),
        neighbor_end=as_int32(neighbors[:, 6]),
        boundary_feature=segments[:, 0].astype(np.int64),
        boundary_field=segments[:, 1].astype(np.int64),
        boundary_neighbor=as_int64(np.ascontiguousarray(segments[:, 2])),
        boundary_start=as_int32(segments[:, 3]),
        boundary_end=as_int32(segments[:, 4]),
        boundary_id=as_int64(np.ascontiguousarray(segments[:, 5])),
        boundary_type=as_int64(np.ascontiguousarray(segments[:, 6])),
    )


@dataclass
class ScenarioColumns:
    """Columns of a batch of scenarios (arrays are numpy; S scenarios, K tracks, R states, ...).

    Offsets arrays have one more entry than their owners (``a[off[i]:off[i+1]]`` belongs to owner i).
    """

    num_scenarios: int
    scenario_id: list[str]
    timestamps: FloatArray  # (sum T,) float64 s
    timestamp_offsets: IntArray  # (S+1,)
    current_time_index: Int32Array  # (S,) int32
    sdc_track_index: Int32Array  # (S,) int32, -1 where absent
    track_offsets: IntArray  # (S+1,) into tracks
    track_id: IntArray  # (K,) int64
    track_type: IntArray  # (K,) int64 enum value
    states: dict[str, AnyArray]  # (R,) per ObjectState field, R = sum over tracks of T
    states_present: dict[str, BoolArray]  # (R,) bool
    predict_scenario: IntArray  # (Q,) scenario index of each tracks_to_predict entry
    predict_track_index: Int32Array  # (Q,) int32
    predict_difficulty: Int32Array  # (Q,) int32
    interest_scenario: IntArray  # (I,) scenario index of each objects_of_interest id
    interest_id: IntArray  # (I,) int64 object ids
    feature_offsets: IntArray  # (S+1,) into features
    feature_id: IntArray  # (P,) int64
    feature_kind: IntArray  # (P,) int64: MapFeature field number of the body, 0 when none is set
    feature_subtype: IntArray  # (P,) int64 enum value (lane/line/edge type), 0 for other kinds
    speed_limit_mph: FloatArray  # (P,) float64
    speed_limit_present: BoolArray  # (P,) bool
    point_offsets: IntArray  # (P+1,) into points
    points: dict[str, FloatArray]  # (N,) x, y, z float64
    points_present: dict[str, BoolArray]  # (N,) bool
    stop_lane_feature: IntArray  # (L,) feature index of each stop-sign controlled lane
    stop_lane_id: IntArray  # (L,) int64
    signal_step_offsets: IntArray  # (S+1,) into dynamic map states
    signal_state_offsets: IntArray  # (D+1,) into lane states
    signal_lane: IntArray  # (G,) int64 lane feature id
    signal_state: IntArray  # (G,) int64 enum value
    signal_stop: dict[str, FloatArray]  # (G,) x, y, z float64
    signal_stop_present: dict[str, BoolArray]  # (G,) bool
    #: Lane topology (:class:`LaneTopology`): entry/exit lanes, neighbours, boundary segments.
    topology: LaneTopology
    problems: dict[int, str] = field(default_factory=dict)


def track_keys(scenario: IntArray, object_id: IntArray) -> IntArray:
    """One int64 per (scenario, object id) pair, equal exactly where both are: for id membership tests.

    Args:
        scenario: (N,) scenario index of each id (non-negative).
        object_id: (N,) object ids in the int32 range (``Track.id``, ``objects_of_interest``).

    Returns:
        (N,) int64 ``scenario * 2**33 + (object_id + 2**31)`` (the id part is non-negative and < 2**32).
    """
    return np.asarray(scenario, dtype=np.int64) * (1 << 33) + (object_id + (1 << 31))


# --- problems ------------------------------------------------------------------------------------------

#: Every check a scenario goes through, in the order the numpy decoder meets them while it walks the
#: messages: malformed wire data is named after its message (``Track``, ``MapPoint``, ...), broken rules
#: after what they check. A scenario with several problems is reported with the first in this order.
CHECK_ORDER = (
    "Scenario",
    "scenario_id encoding",
    "scenario_id",
    "timestamps",
    "current_time_index",
    "Track",
    "state count",
    "object_type",
    "ObjectState",
    "sdc_track_index",
    "track id",
    "RequiredPrediction",
    "track_index",
    "difficulty",
    "objects_of_interest",
    "MapFeature",
    "LaneNeighbor",
    "BoundarySegment",
    "boundary_type",
    "map feature body",
    "MapPoint",
    "feature type",
    "dynamic_map_states",
    "DynamicMapState",
    "TrafficSignalLaneState",
    "signal state",
    "stop_point",
)
_RANK = {check: rank for rank, check in enumerate(CHECK_ORDER)}


class Problems:
    """Per-scenario reasons: the first problem of a scenario in :data:`CHECK_ORDER` is kept."""

    def __init__(self) -> None:
        self._found: dict[int, tuple[int, str]] = {}

    @property
    def reasons(self) -> dict[int, str]:
        """Scenario index -> reason, in scenario order."""
        return {i: self._found[i][1] for i in sorted(self._found)}

    def note(self, scenario: int, check: str, reason: str) -> None:
        """Record ``reason`` for scenario index ``scenario`` unless an earlier check named it.

        Args:
            scenario: the scenario's index in the batch.
            check: the check that failed (one of :data:`CHECK_ORDER`).
            reason: what is wrong, for the error message.
        """
        rank = _RANK[check]
        found = self._found.get(scenario)
        if found is None or rank < found[0]:
            self._found[scenario] = (rank, reason)

    def add_bad(self, bad: AnyArray, scenario_of: IntArray, what: str) -> None:
        """Record the malformed messages of a walk.

        Args:
            bad: (M,) reason codes of the walked messages (0 = well formed; see ``wire.REASONS``).
            scenario_of: (M,) scenario index of each message.
            what: the message's name (one of :data:`CHECK_ORDER`).
        """
        for i in np.flatnonzero(bad):
            self.note(int(scenario_of[i]), what, f"malformed {what}: {REASONS.get(int(bad[i]), 'bad bytes')}")

    def add(self, mask: BoolArray, scenario_of: IntArray, check: str, reason: Callable[[int], str]) -> None:
        """Record the items that break a rule.

        Args:
            mask: (M,) True where an item breaks the rule.
            scenario_of: (M,) scenario index of each item.
            check: the rule (one of :data:`CHECK_ORDER`).
            reason: item index -> what is wrong with it.
        """
        for i in np.flatnonzero(mask):
            self.note(int(scenario_of[i]), check, reason(int(i)))


# --- assembly: the consistency rules of the spec, then the columns --------------------------------------


@dataclass
class RawScenarios:
    """What a decoder read of a batch, before the consistency rules: S scenarios, K tracks, ... .

    Per-owner counts stand where :class:`ScenarioColumns` has offsets; raw enum values are int64 as read.
    """

    scenario_id: list[str]  # (S,) "" where absent
    timestamps: FloatArray  # (sum T,) float64 [s]
    steps: IntArray  # (S,) timestamps per scenario
    current: Int32Array  # (S,) current_time_index
    sdc: Int32Array  # (S,) sdc_track_index, -1 where unset
    sdc_present: BoolArray  # (S,) sdc_track_index set
    tracks: IntArray  # (S,) tracks per scenario
    track_id: IntArray  # (K,)
    track_type: IntArray  # (K,) Track.ObjectType value
    track_states: IntArray  # (K,) ObjectStates per track
    states: dict[str, AnyArray]  # (R,) per ObjectState field
    states_present: dict[str, BoolArray]  # (R,)
    predictions: IntArray  # (S,) tracks_to_predict entries per scenario
    predict_index: Int32Array  # (Q,) track_index
    difficulty: IntArray  # (Q,) DifficultyLevel value
    interests: IntArray  # (S,) objects_of_interest ids per scenario
    interest_id: IntArray  # (I,)
    features: IntArray  # (S,) map features per scenario
    feature_id: IntArray  # (P,)
    feature_kind: IntArray  # (P,) field number of the feature body, 0 when none
    subtype: IntArray  # (P,) lane / road line / road edge type value, 0 for other kinds
    speed_limit: FloatArray  # (P,) [mph]
    speed_present: BoolArray  # (P,)
    feature_points: IntArray  # (P,) map points per feature
    points: dict[str, FloatArray]  # (N,) x, y, z
    points_present: dict[str, BoolArray]  # (N,)
    stop_lane_feature: IntArray  # (L,) feature index of each stop sign lane
    stop_lane_id: IntArray  # (L,)
    dynamic_states: IntArray  # (S,) dynamic_map_states per scenario
    lane_states: IntArray  # (D,) lane states per dynamic map state
    signal_lane: IntArray  # (G,)
    signal_state: IntArray  # (G,) TrafficSignalLaneState.State value
    signal_stop: dict[str, FloatArray]  # (G,) x, y, z
    signal_stop_present: dict[str, BoolArray]  # (G,)
    topology: LaneTopology  # rows in the decoder's order (canonicalised by assemble)


def _owners(counts: IntArray) -> IntArray:
    """(sum counts,) int64 owner index of each item, from ``counts`` (M,) items per owner."""
    return np.repeat(np.arange(counts.size, dtype=np.int64), counts)


def assemble(raw: RawScenarios, problems: Problems) -> ScenarioColumns:
    """Check a decoded batch against the spec's consistency rules and build its columns.

    Args:
        raw: what the decoder read.
        problems: the problems found so far (malformed messages); the broken rules are added to it.

    Returns:
        The columns, with ``problems`` (scenario index -> the first reason in :data:`CHECK_ORDER`).
    """
    r = raw
    num = len(r.scenario_id)
    scen_index = np.arange(num)
    steps = r.steps
    problems.add(
        np.array([s == "" for s in r.scenario_id], dtype=bool),
        scen_index,
        "scenario_id",
        lambda i: "no scenario_id",
    )
    problems.add(steps == 0, scen_index, "timestamps", lambda i: "no timestamps_seconds")
    problems.add(
        (r.current < 0) | (r.current >= np.maximum(steps, 1)),
        scen_index,
        "current_time_index",
        lambda i: f"current_time_index {r.current[i]} is outside the {steps[i]} timestamps",
    )

    track_offsets = offsets_from_counts(r.tracks)
    track_scen = _owners(r.tracks)
    expected = steps[track_scen] if track_scen.size else np.zeros(0, np.int64)
    problems.add(
        r.track_states != expected,
        track_scen,
        "state count",
        lambda k: (
            f"track {r.track_id[k]} (index {k - track_offsets[track_scen[k]]}) has {r.track_states[k]} states "
            f"but the scenario has {expected[k]} timestamps"
        ),
    )
    problems.add(
        ~np.isin(r.track_type, _OBJECT_TYPE_CODES),
        track_scen,
        "object_type",
        lambda k: f"track {r.track_id[k]} has object_type {r.track_type[k]}, not a Track.ObjectType",
    )
    problems.add(
        (r.sdc >= r.tracks) | (r.sdc_present & (r.sdc < 0)),
        scen_index,
        "sdc_track_index",
        lambda i: f"sdc_track_index {r.sdc[i]} is not one of the {r.tracks[i]} tracks",
    )
    if track_scen.size:
        # Duplicate object ids would make track_id ambiguous.
        key = track_keys(track_scen, r.track_id)
        order = np.argsort(key, kind="stable")
        dup = np.zeros(key.size, dtype=bool)
        dup[order[1:][key[order][1:] == key[order][:-1]]] = True
        problems.add(dup, track_scen, "track id", lambda k: f"track id {r.track_id[k]} appears twice")

    predict_scen = _owners(r.predictions)
    if predict_scen.size:
        problems.add(
            (r.predict_index < 0) | (r.predict_index >= r.tracks[predict_scen]),
            predict_scen,
            "track_index",
            lambda q: f"tracks_to_predict index {r.predict_index[q]} is not a track index",
        )
    problems.add(
        ~np.isin(r.difficulty, [0, 1, 2]),  # DifficultyLevel: 0 none, 1 level 1, 2 level 2
        predict_scen,
        "difficulty",
        lambda q: f"tracks_to_predict difficulty {r.difficulty[q]} is not a DifficultyLevel",
    )
    interest_scen = _owners(r.interests)
    if r.interest_id.size:
        problems.add(
            ~np.isin(track_keys(interest_scen, r.interest_id), track_keys(track_scen, r.track_id)),
            interest_scen,
            "objects_of_interest",
            lambda j: f"objects_of_interest id {r.interest_id[j]} is not a track id",
        )

    feat_scen = _owners(r.features)
    boundary_type = r.topology.boundary_type
    problems.add(
        ~np.isin(boundary_type, _SUBTYPE_CODES[ROAD_LINE]),
        feat_scen[r.topology.boundary_feature],
        "boundary_type",
        lambda u: f"a lane boundary segment has type {boundary_type[u]}, not a RoadLine.RoadLineType",
    )
    for kind, codes in _SUBTYPE_CODES.items():

        def bad_type(p: int, kind_name: str = FEATURE_KINDS[kind]) -> str:
            return f"map feature {r.feature_id[p]} ({kind_name}) has type {r.subtype[p]}, not in its enum"

        problems.add(
            (r.feature_kind == kind) & ~np.isin(r.subtype, codes), feat_scen, "feature type", bad_type
        )

    problems.add(
        r.dynamic_states > steps,
        scen_index,
        "dynamic_map_states",
        lambda i: f"{r.dynamic_states[i]} dynamic_map_states but only {steps[i]} timestamps",
    )
    problems.add(
        ~np.isin(r.signal_state, _SIGNAL_STATE_CODES),
        _owners(r.dynamic_states)[_owners(r.lane_states)],
        "signal state",
        lambda g: f"traffic signal state {r.signal_state[g]} is not a TrafficSignalLaneState.State",
    )

    return ScenarioColumns(
        num_scenarios=num,
        scenario_id=r.scenario_id,
        timestamps=r.timestamps,
        timestamp_offsets=offsets_from_counts(steps),
        current_time_index=r.current,
        sdc_track_index=r.sdc,
        track_offsets=track_offsets,
        track_id=r.track_id,
        track_type=r.track_type,
        states=r.states,
        states_present=r.states_present,
        predict_scenario=predict_scen,
        predict_track_index=r.predict_index,
        predict_difficulty=r.difficulty.astype(np.int32),
        interest_scenario=interest_scen,
        interest_id=r.interest_id,
        feature_offsets=offsets_from_counts(r.features),
        feature_id=r.feature_id,
        feature_kind=r.feature_kind,
        feature_subtype=r.subtype,
        speed_limit_mph=r.speed_limit,
        speed_limit_present=r.speed_present,
        point_offsets=offsets_from_counts(r.feature_points),
        points=r.points,
        points_present=r.points_present,
        stop_lane_feature=r.stop_lane_feature,
        stop_lane_id=r.stop_lane_id,
        signal_step_offsets=offsets_from_counts(r.dynamic_states),
        signal_state_offsets=offsets_from_counts(r.lane_states),
        signal_lane=r.signal_lane,
        signal_state=r.signal_state,
        signal_stop=r.signal_stop,
        signal_stop_present=r.signal_stop_present,
        topology=canonical_topology(r.topology),
        problems=problems.reasons,
    )
