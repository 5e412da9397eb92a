"""The agents of a synthetic scene: sizes, kinematics, placement on lanes, sidewalks and parking.

Movers get lane routes (driven by :mod:`rmpdata.synthetic.driving`: follow, brake for red lights and
curves, stop at stop signs), pedestrians walk sidewalks and crosswalks, parked cars and static objects
stand still.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rmpdata.arrays import AnyArray, BoolArray, FloatArray, Int8Array
from rmpdata.synthetic.config import _CAUTION, _MPH, _RED, SceneConfig
from rmpdata.synthetic.driving import _MAX_STOPS, _build_routes, _route_states, _Routes, _simulate
from rmpdata.synthetic.network import _Network, _with_z
from rmpdata.synthetic.shapes import _arc_length

# --------------------------------------------------------------------------------------------------
# Agents

#: Size distributions per type: (mean, sd, low, high) of length, width, height in metres.
_SIZES: dict[str, tuple[tuple[float, float, float, float], ...]] = {
    "vehicle": ((4.7, 0.45, 3.6, 6.2), (1.9, 0.12, 1.6, 2.2), (1.6, 0.15, 1.35, 2.2)),
    "bus": ((12.0, 0.8, 10.0, 14.0), (2.55, 0.04, 2.45, 2.6), (3.2, 0.15, 2.9, 3.6)),
    "motorcyclist": ((2.1, 0.15, 1.8, 2.5), (0.8, 0.08, 0.6, 1.0), (1.5, 0.1, 1.2, 1.8)),
    "cyclist": ((1.8, 0.1, 1.5, 2.1), (0.7, 0.08, 0.5, 0.9), (1.7, 0.1, 1.4, 2.0)),
    "pedestrian": ((0.7, 0.15, 0.4, 1.1), (0.7, 0.15, 0.4, 1.1), (1.7, 0.1, 1.4, 2.0)),
    "static": ((1.0, 0.5, 0.3, 3.0), (0.8, 0.3, 0.3, 2.0), (1.0, 0.4, 0.3, 2.5)),
    "construction": ((0.45, 0.1, 0.3, 0.8), (0.45, 0.1, 0.3, 0.8), (0.8, 0.15, 0.5, 1.2)),
    "riderless_bicycle": ((1.75, 0.1, 1.5, 2.0), (0.6, 0.08, 0.45, 0.8), (1.05, 0.08, 0.9, 1.2)),
    "background": ((1.0, 0.5, 0.3, 3.0), (0.8, 0.3, 0.3, 2.0), (1.0, 0.4, 0.3, 2.5)),
    "other": ((1.2, 0.5, 0.3, 3.0), (0.8, 0.3, 0.3, 2.0), (1.0, 0.4, 0.3, 2.5)),
    "unknown": ((1.0, 0.5, 0.3, 3.0), (0.8, 0.3, 0.3, 2.0), (1.0, 0.4, 0.3, 2.5)),
}

#: Driver / walker model ranges per moving type: desired speed factor of the limit (or absolute m/s for
#: pedestrians and cyclists), max acceleration, comfortable and max braking (m/s^2), time headway (s),
#: standstill gap (m), lateral acceleration limit in curves (m/s^2); one row per type, in the order of
#: ``_KINEMATIC_FIELDS``.
_KINEMATIC_FIELDS = ("speed", "a_max", "b_comf", "b_max", "headway", "gap", "a_lat")
_KINEMATICS: dict[str, tuple[tuple[float, float] | float, ...]] = {
    #               speed        a_max       b_comf     b_max  headway     gap  a_lat
    "vehicle": ((0.8, 1.1), (1.2, 2.5), (2.0, 3.0), 6.0, (1.0, 1.8), 2.0, (2.0, 3.5)),
    "bus": ((0.7, 0.9), (0.8, 1.2), (1.5, 2.0), 4.5, (1.5, 2.0), 3.0, (1.5, 2.0)),
    "motorcyclist": ((0.9, 1.2), (2.0, 3.5), (2.0, 3.0), 6.5, (0.8, 1.4), 2.0, (2.5, 4.0)),
    "cyclist": ((3.5, 7.0), (0.6, 1.2), (1.0, 1.5), 3.5, (1.0, 1.5), 1.5, (1.5, 2.5)),
    "pedestrian": ((0.9, 1.7), (0.4, 0.9), (0.8, 1.2), 2.5, (0.5, 0.8), 0.5, (0.8, 1.2)),
}

#: Per moving type: the field names, the low ends and the high ends of its ranges (a fixed value is both).
_KINEMATIC_TABLE = {
    name: (
        _KINEMATIC_FIELDS,
        np.array([v[0] if isinstance(v, tuple) else v for v in spec]),
        np.array([v[1] if isinstance(v, tuple) else v for v in spec]),
    )
    for name, spec in _KINEMATICS.items()
}


_SIZE_TABLE = {name: np.array(spec).T for name, spec in _SIZES.items()}  # (4: mean sd low high, 3)


def _sizes(rng: np.random.Generator, object_type: str) -> tuple[float, float, float]:
    """Length, width, height (m) of one agent of ``object_type``."""
    mean, sd, low, high = _SIZE_TABLE[object_type]
    length, width, height = np.clip(rng.normal(mean, sd), low, high).tolist()
    return length, width, height


@dataclass
class _Mover:
    object_type: str
    points: list[
        FloatArray
    ]  # pieces of the route, (N, 4) float64: x, y, height offset (m), desired speed (m/s)
    stops: list[tuple[float, int, int]]  # (s, kind 1 signal / 2 stop sign, signal row)
    group: int  # agents with the same group follow each other (same start lane); -1 none
    s0: float
    v0: float
    length: float
    width: float
    height: float
    standing: bool = False
    pause: tuple[int, int] = (-1, -1)
    #: Route interval (s_in, s_out) through the stop-controlled junction on the main road (side-street
    #: traffic waits while a mover is in or near it).
    priority_zone: tuple[float, float] = (math.inf, -math.inf)
    start_length: float = math.inf  # length of the start lane (group leaders count while on it)


def _lane_chain(net: _Network, start: int, rng: np.random.Generator, needed: float) -> list[int]:
    chain = [start]
    total = net.lanes[start].length
    while total < needed and net.lanes[chain[-1]].successors:
        successors = net.lanes[chain[-1]].successors
        nxt = successors[int(rng.integers(len(successors)))]
        chain.append(nxt)
        total += net.lanes[nxt].length
    return chain


def _chain_geometry(
    net: _Network, chain: list[int], signal_row: dict[int, int], speed_factor: float, speed_max: float
) -> tuple[list[FloatArray], list[tuple[float, int, int]], tuple[float, float]]:
    """A route along the lanes ``chain``: its pieces, its stop lines and its priority zone.

    Pieces are (N, 4) float64: x, y, height offset (m) and desired speed (m/s); stop lines are (s along the route
    in m, kind 1 signal / 2 stop sign, signal row); the priority zone is (s_in, s_out) in m.
    """
    pieces, stops, s = [], [], 0.0
    zone = (math.inf, -math.inf)
    for position, index in enumerate(chain):
        lane = net.lanes[index]
        speed = min(speed_factor * lane.speed_mph * _MPH, speed_max)
        pts = np.empty((len(lane.points), 4))
        pts[:, :2] = lane.points
        pts[:, 2] = lane.z_offset
        pts[:, 3] = speed
        if lane.signal is not None and index in signal_row:
            stops.append((s, 1, signal_row[index]))
        pieces.append(pts if position == 0 else pts[1:])
        if lane.priority and zone[0] == math.inf:
            zone = (s, s + lane.length)
        s += lane.length
        if lane.stop_sign and position + 1 < len(chain):
            stops.append((s, 2, 0))
    return pieces, stops, zone


@dataclass
class _Agents:
    """Per-agent (A,) and per-agent-step (A, T) arrays of one scene, local frame."""

    object_type: list[str]
    length: FloatArray  # (A,) float64 metres
    width: FloatArray
    height: FloatArray
    x: FloatArray  # (A, T) float64 metres
    y: FloatArray
    z_offset: FloatArray  # (A, T) float64 metres above the ground
    heading: FloatArray  # (A, T) float64 radians
    speed: FloatArray  # (A, T) float64 m/s
    valid: BoolArray  # (A, T) bool
    moving: BoolArray  # (A,) bool: a mover that is not standing
    sdc: int


@dataclass
class _Placed:
    """One scene's agents before simulation: movers (routes, model parameters ``p``), statics."""

    routes: _Routes
    p: dict[str, AnyArray]  # (M,) per mover: float64 parameters, int64 leader and stop_row, bool standing
    states: Int8Array  # (L, T) int8 signal codes
    mover_type: list[str]
    mover_width: FloatArray  # (M,) float64 metres
    mover_height: FloatArray
    static_type: list[str]
    static_xy: FloatArray  # (S, 2) float64 metres
    static_heading: FloatArray  # (S,) float64 radians
    static_sizes: FloatArray  # (S, 3) float64 length, width, height in metres


def _place_agents(net: _Network, rng: np.random.Generator, cfg: SceneConfig, states: Int8Array) -> _Placed:
    """Place the agents of one scene: movers on lanes and walkways (with routes), parked cars, objects.

    ``states`` are the (L, T) int8 signal codes of the scene's signalised lanes.
    """
    num_steps, dt = cfg.num_steps, cfg.dt
    total = int(rng.integers(cfg.num_agents[0], cfg.num_agents[1] + 1))
    counts = {
        "pedestrian": int(round(total * rng.uniform(0.1, 0.2))),
        "cyclist": int(rng.integers(1, 4)),
        "motorcyclist": int(rng.random() < 0.3),
        "bus": int(rng.random() < 0.3),
        "misc": int(rng.integers(2, 6)),
        "parked": int(round(total * rng.uniform(0.15, 0.25))),
    }
    while sum(counts.values()) > total - 2 and sum(counts.values()) > 0:
        counts[max(counts, key=counts.__getitem__)] -= 1
    counts["parked"] = min(counts["parked"], len(net.parking))
    num_vehicles = total - sum(counts.values())  # the sdc included
    horizon = num_steps * dt

    signal_row = {lane: row for row, lane in enumerate(net.signal_lanes)}
    road_lanes = [
        i
        for i, lane in enumerate(net.lanes)
        if not lane.is_intersection and not lane.is_bike and lane.length > 12
    ]
    cumulative_weights = np.cumsum([net.lanes[i].length for i in road_lanes])
    cumulative_weights /= cumulative_weights[-1]
    sdc_lanes = [i for i in road_lanes if net.lanes[i].end_node == 0 and net.lanes[i].length > 25]
    bike_lanes = [i for i, lane in enumerate(net.lanes) if lane.is_bike and not lane.is_intersection]
    occupied: dict[int, list[tuple[float, float]]] = {}
    movers: list[_Mover] = []
    params: dict[str, list[float]] = {k: [] for k in ("a_max", "b_comf", "b_max", "headway", "gap", "a_lat")}

    def kinematics(object_type: str) -> dict[str, float]:
        keys, low, high = _KINEMATIC_TABLE[object_type]
        return dict(zip(keys, rng.uniform(low, high).tolist()))

    def place_on_lane(
        object_type: str, lanes: list[int], lane_weights: FloatArray | None, sdc: bool = False
    ) -> bool:
        length, width, height = _sizes(rng, object_type)
        kin = kinematics(object_type)
        absolute = object_type == "cyclist"
        for _ in range(12):
            if lane_weights is None:
                lane = lanes[int(rng.integers(len(lanes)))]
            else:
                lane = lanes[min(int(np.searchsorted(lane_weights, rng.random())), len(lanes) - 1)]
            lane_length = net.lanes[lane].length
            factor, cap = (1.0, kin["speed"]) if absolute else (kin["speed"], 40.0)
            v_des = min(factor * net.lanes[lane].speed_mph * _MPH, cap)
            stopped = not sdc and net.lanes[lane].lane_type != "freeway" and rng.random() < 0.2
            v0 = 0.0 if stopped else float(rng.uniform(0.4, 1.0)) * v_des
            s0 = (
                float(rng.uniform(0.2, 0.8) * lane_length)
                if sdc
                else float(rng.uniform(0.0, lane_length - 1.0))
            )
            margin = kin["gap"] + 1.0 * v0
            lo, hi = s0 - length / 2 - margin, s0 + length / 2 + margin
            if any(lo < b and a < hi for a, b in occupied.get(lane, [])):
                continue
            occupied.setdefault(lane, []).append((lo, hi))
            chain = _lane_chain(net, lane, rng, s0 + 1.3 * v_des * horizon + 30.0)
            pieces, stops, zone = _chain_geometry(net, chain, signal_row, factor, cap)
            pause = (-1, -1)
            if not sdc and rng.random() < (0.1 if object_type == "cyclist" else 0.03):
                start = int(rng.integers(0, num_steps))
                pause = (start, start + int(rng.integers(10, 40)))
            movers.append(
                _Mover(
                    object_type,
                    pieces,
                    stops,
                    lane,
                    s0,
                    v0,
                    length,
                    width,
                    height,
                    pause=pause,
                    priority_zone=zone,
                    start_length=lane_length,
                )
            )
            for key in params:
                params[key].append(kin[key])
            return True
        return False

    place_on_lane("vehicle", sdc_lanes or road_lanes, None, sdc=True)
    leftovers = 0
    for object_type, count in (
        ("vehicle", num_vehicles - 1),
        ("bus", counts["bus"]),
        ("motorcyclist", counts["motorcyclist"]),
    ):
        for _ in range(count):
            leftovers += not place_on_lane(object_type, road_lanes, cumulative_weights)
    for _ in range(counts["cyclist"]):
        if bike_lanes:
            ok = place_on_lane("cyclist", bike_lanes, None)
        else:
            outer = [i for i in road_lanes if net.lanes[i].right_mark == "none"] or road_lanes
            ok = place_on_lane("cyclist", outer, None)
        leftovers += not ok
    walkways = [walk for walk in net.walkways if len(walk) > 10]  # at least ~5 m to walk on
    for _ in range(counts["pedestrian"]):
        length, width, height = _sizes(rng, "pedestrian")
        kin = kinematics("pedestrian")
        walk = walkways[int(rng.integers(len(walkways)))]
        walk_length = float(_arc_length(walk)[-1])
        standing = bool(rng.random() < 0.25)
        pause = (-1, -1)
        if not standing and rng.random() < 0.2:
            start = int(rng.integers(0, num_steps))
            pause = (start, start + int(rng.integers(10, 30)))
        piece = np.concatenate([_with_z(walk, 0.0), np.full((len(walk), 1), kin["speed"])], axis=1)
        v0 = 0.0 if standing else float(rng.uniform(0.6, 1.0)) * kin["speed"]
        movers.append(
            _Mover(
                "pedestrian",
                [piece],
                [],
                -1,
                float(rng.uniform(0.0, walk_length - 1.0)),
                v0,
                length,
                width,
                height,
                standing,
                pause,
            )
        )
        for key in params:
            params[key].append(kin[key])

    # Movers -> arrays, leaders within each start lane (ordered by position), simulation.
    m = len(movers)
    p = {key: np.asarray(values) for key, values in params.items()}
    p["s0"] = np.array([mv.s0 for mv in movers])
    p["v0"] = np.array([mv.v0 for mv in movers])
    p["length"] = np.array([mv.length for mv in movers])
    p["width"] = np.array([mv.width for mv in movers])
    p["is_pedestrian"] = np.array([mv.object_type == "pedestrian" for mv in movers])
    p["zone_in"] = np.array([mv.priority_zone[0] for mv in movers])
    p["zone_out"] = np.array([mv.priority_zone[1] for mv in movers])
    p["start_length"] = np.array([mv.start_length for mv in movers])
    p["standing"] = np.array([mv.standing for mv in movers])
    p["pause_start"] = np.array([mv.pause[0] for mv in movers])
    p["pause_end"] = np.array([mv.pause[1] for mv in movers])
    leader = np.full(m, -1)
    groups = np.array([mv.group for mv in movers])
    for group in np.unique(groups[groups >= 0]):
        members = np.flatnonzero(groups == group)
        members = members[np.argsort(p["s0"][members], kind="stable")]
        leader[members[:-1]] = members[1:]
    p["leader"] = leader
    p["stop_s"] = np.full((m, _MAX_STOPS), np.inf)
    p["stop_kind"] = np.zeros((m, _MAX_STOPS), dtype=np.int8)
    p["stop_row"] = np.zeros((m, _MAX_STOPS), dtype=np.int64)
    for i, mv in enumerate(movers):
        for k, (s_stop, stop_kind, row) in enumerate(mv.stops[:_MAX_STOPS]):
            p["stop_s"][i, k], p["stop_kind"][i, k], p["stop_row"][i, k] = s_stop, stop_kind, row
    # Start slow enough to stop comfortably for a red light or stop sign ahead (else the first steps
    # would run it or brake beyond the driver's limits).
    to_line = p["stop_s"] - (p["s0"] + 0.5 * p["length"])[:, None]
    if len(states):
        red_now = np.isin(states[p["stop_row"], 0], np.concatenate([_RED, _CAUTION]))
    else:
        red_now = np.zeros(to_line.shape, dtype=bool)
    must_stop = (to_line > 0) & (((p["stop_kind"] == 1) & red_now) | (p["stop_kind"] == 2))
    safe = np.sqrt(2.0 * p["b_comf"][:, None] * np.maximum(to_line - 1.5, 0.0))
    p["v0"] = np.minimum(p["v0"], np.where(must_stop, safe, np.inf).min(axis=1))
    # ... and slow enough to stop comfortably behind the mover ahead in the start lane (front to back).
    has_leader = leader >= 0
    lead = np.where(has_leader, leader, 0)
    gap = p["s0"][lead] - p["s0"] - 0.5 * (p["length"] + p["length"][lead]) - p["gap"]
    for _ in range(4):
        safe = np.sqrt(p["v0"][lead] ** 2 + 2.0 * p["b_comf"] * np.maximum(gap, 0.0))
        p["v0"] = np.where(has_leader, np.minimum(p["v0"], safe), p["v0"])
    routes = _build_routes(
        [np.concatenate(mv.points) for mv in movers], p["s0"], p["a_lat"], p["b_comf"], horizon
    )

    # Parked cars and static objects.
    statics_type, statics_pose = [], []
    num_parked = counts["parked"] + min(leftovers, len(net.parking) - counts["parked"])
    slots: list[int] = (
        rng.choice(len(net.parking), size=num_parked, replace=False).tolist() if num_parked else []
    )
    for slot in slots:
        point, slot_heading = net.parking[int(slot)]
        flip = np.pi if rng.random() < 0.1 else 0.0
        statics_type.append("vehicle")
        statics_pose.append((point + rng.normal(0.0, 0.15, 2), slot_heading + flip + rng.normal(0.0, 0.04)))
    misc_types = ["static", "construction", "riderless_bicycle", "background", "other", "unknown"]
    for _ in range(counts["misc"]):
        object_type = str(rng.choice(misc_types, p=[0.3, 0.2, 0.2, 0.1, 0.1, 0.1]))
        if object_type == "construction" and net.parking:
            point = net.parking[int(rng.integers(len(net.parking)))][0]
        else:
            walk = walkways[int(rng.integers(len(walkways)))]
            point = walk[int(rng.integers(len(walk)))]
        statics_type.append(object_type)
        statics_pose.append((point + rng.uniform(-1.0, 1.0, 2), float(rng.uniform(-np.pi, np.pi))))
    n_static = len(statics_type)
    return _Placed(
        routes=routes,
        p=p,
        states=states,
        mover_type=[mv.object_type for mv in movers],
        mover_width=np.array([mv.width for mv in movers]),
        mover_height=np.array([mv.height for mv in movers]),
        static_type=statics_type,
        static_xy=np.array([pose[0] for pose in statics_pose]).reshape(n_static, 2),
        static_heading=np.array([pose[1] for pose in statics_pose], dtype=float),
        static_sizes=np.array([_sizes(rng, t) for t in statics_type]).reshape(n_static, 3),
    )


def _finish_agents(placed: _Placed, along: FloatArray, speed: FloatArray, num_steps: int) -> _Agents:
    """Agent arrays of one scene from its placement and the simulated distance (m) and speed (m/s), (T, M) float64."""
    routes, p = placed.routes, placed.p
    x, y, z_off, heading = _route_states(routes, along)
    on_map = along <= routes.on_map[None, :]
    on_map[:, 0] = True  # the sdc is always observed, on the map or not
    n_static = len(placed.static_type)

    def stack(moving_part: FloatArray, static_values: FloatArray) -> FloatArray:
        """(A, T): the movers' (T, M) values transposed, then each static's (S,) value at every step."""
        return np.concatenate([moving_part.T, np.repeat(static_values[:, None], num_steps, axis=1)], axis=0)

    return _Agents(
        object_type=placed.mover_type + placed.static_type,
        length=np.concatenate([p["length"], placed.static_sizes[:, 0]]),
        width=np.concatenate([placed.mover_width, placed.static_sizes[:, 1]]),
        height=np.concatenate([placed.mover_height, placed.static_sizes[:, 2]]),
        x=stack(x, placed.static_xy[:, 0]),
        y=stack(y, placed.static_xy[:, 1]),
        z_offset=stack(z_off, np.zeros(n_static)),
        heading=stack(heading, placed.static_heading),
        speed=stack(speed, np.zeros(n_static)),
        valid=np.concatenate([on_map.T, np.ones((n_static, num_steps), dtype=bool)], axis=0),
        moving=np.concatenate([~p["standing"], np.zeros(n_static, dtype=bool)]),
        sdc=0,
    )


def _simulate_scenes(placed: list[_Placed], cfg: SceneConfig) -> list[tuple[FloatArray, FloatArray]]:
    """Simulate the movers of several scenes in one driver-model loop; (along [m], speed [m/s]) (T, M) float64 per scene.

    Scenes only share the loop, not interactions: every operation is elementwise or confined to one
    scene's block, so a scene's result does not depend on which scenes it is simulated with.
    """
    sizes = np.array([len(pl.p["s0"]) for pl in placed])
    mover_offset = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    point_offset = np.concatenate(([0], np.cumsum([len(pl.routes.heading) for pl in placed])[:-1]))
    row_offset = np.concatenate(([0], np.cumsum([len(pl.states) for pl in placed])[:-1]))
    routes = _Routes(
        points=np.concatenate([pl.routes.points for pl in placed]),
        heading=np.concatenate([pl.routes.heading for pl in placed]),
        speed_cap=np.concatenate([pl.routes.speed_cap for pl in placed]),
        first=np.concatenate([pl.routes.first + off for pl, off in zip(placed, point_offset)]),
        count=np.concatenate([pl.routes.count for pl in placed]),
        step=np.concatenate([pl.routes.step for pl in placed]),
        on_map=np.concatenate([pl.routes.on_map for pl in placed]),
    )
    p = {key: np.concatenate([pl.p[key] for pl in placed]) for key in placed[0].p}
    p["leader"] = np.concatenate(
        [np.where(pl.p["leader"] >= 0, pl.p["leader"] + off, -1) for pl, off in zip(placed, mover_offset)]
    )
    p["stop_row"] = np.concatenate([pl.p["stop_row"] + off for pl, off in zip(placed, row_offset)])
    states = (
        np.concatenate([pl.states for pl in placed])
        if row_offset[-1] + len(placed[-1].states)
        else placed[0].states
    )
    p["stop_row"] = np.minimum(p["stop_row"], max(len(states) - 1, 0))  # rows of movers without lights
    along, speed = _simulate(routes, p, states, cfg, sizes)
    return [(along[:, a : a + n], speed[:, a : a + n]) for a, n in zip(mover_offset, sizes)]
