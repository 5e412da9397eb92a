"""The road network of a synthetic scene: a signalised main junction, a stop-controlled side street, sometimes a freeway, and every map kind of the schema (lane centres, boundaries, road lines and edges, crosswalks, speed bumps, driveways, drivable areas).

It is one concept, the network builder (junction arms, side street, freeway, then every map kind
emitted from the same lanes), kept whole because its pieces share the private network types; about 700 lines.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from rmpdata.geometry import wrap_angle
from rmpdata.synthetic.config import SceneConfig
from rmpdata.synthetic.shapes import (
    _arc_length,
    _hermite,
    _normals,
    _offset,
    _reference_line,
    _resample,
    _resample_batch,
    _split,
    _unit,
)

# --------------------------------------------------------------------------------------------------
# Road network


@dataclass
class _Road:
    """A road: a reference line with ``n_fwd`` lanes along it (right side) and ``n_bwd`` against it."""

    ref: np.ndarray
    n_fwd: int
    n_bwd: int
    lane_width: float
    median: float
    bike: bool
    speed_mph: float
    lane_type: str
    start_node: int | None
    end_node: int | None
    z_offset: float = 0.0
    sidewalks: bool = True
    parking: bool = True
    centre_line: str = "solid_double_yellow"
    #: Whether the innermost lane arriving at the start / end node is a dedicated left-turn lane.
    pocket_at_start: bool = False
    pocket_at_end: bool = False

    bike_width: float = 1.6

    def half_width(self, side: int) -> float:
        """Distance from the reference line to the road edge on the left (+1) or right (-1) side."""
        lanes = self.n_bwd if side > 0 else self.n_fwd
        return self.median / 2 + lanes * self.lane_width + (self.bike_width if self.bike else 0.0)


@dataclass
class _Lane:
    """A lane centre line and what agents and writers need to know about it."""

    points: np.ndarray  # (N, 2)
    width: float
    lane_type: str
    speed_mph: float
    is_intersection: bool
    left_mark: str
    right_mark: str
    z_offset: float = 0.0
    is_bike: bool = False
    successors: list[int] = field(default_factory=list)
    #: Junction node this lane arrives at (None for lanes that leave the map or cross a junction).
    end_node: int | None = None
    #: For connectors: (node, signal group, movement) where movement is "left_pocket", "left", "through".
    signal: tuple[int, int, str] | None = None
    stop_sign: bool = False  # a stop sign controls the end of this lane
    #: A main-road movement through the stop-controlled junction: side-street traffic yields to it.
    priority: bool = False
    polyline: int = -1  # index into the scene's polylines, set when the map is emitted
    #: Every piece's (centre, left boundary, right boundary) polyline indices, in driving order.
    pieces: list[tuple[int, int, int]] = field(default_factory=list)

    @functools.cached_property
    def length(self) -> float:
        """Length of the lane (m)."""
        return float(_arc_length(self.points)[-1])


@dataclass
class _Polyline:
    points: np.ndarray  # (N, 3) local frame
    kind: str
    subtype: str | None = None
    speed_mph: float | None = None
    is_intersection: bool | None = None
    related: list[int] | None = None  # polyline indices, turned into ids at the end
    related_lanes: list[int] | None = None  # lane indices (the lanes' last pieces), turned into ids


_MARK_FOR_LINE = {
    "solid_double_yellow": "double_solid_yellow",
    "broken_single_yellow": "dashed_yellow",
    "passing_double_yellow": "dash_solid_yellow",
    "solid_single_yellow": "solid_yellow",
    "broken_single_white": "dashed_white",
    "solid_single_white": "solid_white",
}


@dataclass
class _Network:
    roads: list[_Road]
    lanes: list[_Lane] = field(default_factory=list)
    polylines: list[_Polyline] = field(default_factory=list)
    #: Pedestrian paths (N, 2) along sidewalks and across crosswalks.
    walkways: list[np.ndarray] = field(default_factory=list)
    #: Parking slots: (point (2,), heading) beside road edges.
    parking: list[tuple[np.ndarray, float]] = field(default_factory=list)
    #: Signalised node: list of groups, each a list of arm indices; and the per-lane signal plans.
    signal_groups: dict[int, list[list[int]]] = field(default_factory=dict)
    signal_lanes: list[int] = field(default_factory=list)
    sidewalks: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)


def _build_roads(rng: np.random.Generator, cfg: SceneConfig) -> tuple[list[_Road], dict[int, np.ndarray]]:
    """The roads of one scene and the centre of each junction node (0: signalised, 1: stop-controlled)."""
    four_way = rng.random() < cfg.four_way_prob
    angles = np.array([0.0, 0.5, 1.0, 1.5]) * np.pi + rng.uniform(-0.17, 0.17, 4)
    # Opposite arms are one road through the junction: arm k + 2 mirrors arm k's lanes, so every lane
    # going straight across has a lane to go to.
    specs = []
    for _ in range(2):
        specs.append(
            dict(
                n_fwd=int(rng.choice([1, 2, 2, 3])),
                n_bwd=int(rng.choice([1, 2, 2, 3])),
                lane_width=float(rng.uniform(3.3, 3.8)),
                median=float(rng.uniform(1.5, 4.0)) if rng.random() < cfg.median_prob else 0.0,
                bike=bool(rng.random() < cfg.bike_lane_prob),
                speed_mph=float(rng.choice([25.0, 30.0, 35.0, 40.0, 45.0])),
                centre_line=str(
                    rng.choice(
                        [
                            "solid_double_yellow",
                            "solid_double_yellow",
                            "broken_single_yellow",
                            "passing_double_yellow",
                        ]
                    )
                ),
            )
        )
    specs += [dict(specs[k], n_fwd=specs[k]["n_bwd"], n_bwd=specs[k]["n_fwd"]) for k in range(2)]
    if not four_way:
        dropped = int(rng.integers(4))
        angles = np.delete(angles, dropped)
        del specs[dropped]

    # The left-turn lane is an extra lane arriving at the junction (so widths are known before the box),
    # only on arms that have a left turn.
    def has_left(k: int) -> bool:
        deltas = [float(wrap_angle(angles[j] - angles[k] - np.pi)) for j in range(len(angles)) if j != k]
        return any(np.pi / 4 <= d <= 0.85 * np.pi for d in deltas)

    pockets = [bool(has_left(k) and rng.random() < cfg.left_turn_lane_prob) for k in range(len(specs))]
    for spec, pocket in zip(specs, pockets):
        spec["n_bwd"] += int(pocket)
    probe = [
        _Road(ref=np.zeros((2, 2)), start_node=0, end_node=None, lane_type="surface_street", **s)
        for s in specs
    ]
    box = max(max(r.half_width(1), r.half_width(-1)) for r in probe) + 3.0
    crosswalk_width = float(rng.uniform(3.0, 4.5))
    stop_radius = box + crosswalk_width + 1.0

    roads: list[_Road] = []
    centres = {0: np.zeros(2)}
    side_arm = int(rng.integers(len(angles)))
    for k, (angle, spec) in enumerate(zip(angles, specs)):
        length = float(rng.uniform(*cfg.arm_length_m))
        straight = float(rng.uniform(0.3, 0.6)) * length
        curvature = 0.0
        if k != side_arm and rng.random() < cfg.curve_prob:
            curvature = float(rng.choice([-1.0, 1.0]) * rng.uniform(1 / 150, 1 / 60))
        start = stop_radius * _unit(angle)
        if k == side_arm:
            # The side street's T junction splits this arm into two roads.
            junction_at = float(rng.uniform(40.0, 55.0))
            length = max(length, junction_at + 25.0)  # room for the road beyond the side street
            minor_box = max(spec["n_fwd"], spec["n_bwd"]) * spec["lane_width"] + spec["median"] / 2 + 2.5
            minor_box = max(minor_box, 6.0)
            centre = (stop_radius + junction_at) * _unit(angle)
            centres[1] = centre
            first = _reference_line(start, angle, junction_at - minor_box, 1e9, 0.0)
            roads.append(_Road(ref=first, start_node=0, end_node=1, lane_type="surface_street", **spec))
            second = _reference_line(
                centre + minor_box * _unit(angle), angle, length - junction_at, straight, curvature
            )
            roads.append(_Road(ref=second, start_node=1, end_node=None, lane_type="surface_street", **spec))
            side = float(rng.choice([-1.0, 1.0]))
            side_angle = angle + side * np.pi / 2 + float(rng.uniform(-0.15, 0.15))
            side_start = centre + minor_box * _unit(side_angle)
            side_ref = _reference_line(side_start, side_angle, float(rng.uniform(40.0, 70.0)), 1e9, 0.0)
            roads.append(
                _Road(
                    ref=side_ref,
                    n_fwd=1,
                    n_bwd=1,
                    lane_width=float(rng.uniform(3.0, 3.5)),
                    median=0.0,
                    bike=False,
                    speed_mph=25.0,
                    lane_type="surface_street",
                    start_node=1,
                    end_node=None,
                    centre_line="broken_single_yellow",
                )
            )
            roads[-3].pocket_at_start = pockets[k]
        else:
            ref = _reference_line(start, angle, length, straight, curvature)
            roads.append(_Road(ref=ref, start_node=0, end_node=None, lane_type="surface_street", **spec))
            roads[-1].pocket_at_start = pockets[k]
    if rng.random() < cfg.freeway_prob:
        # An overpass: long, fast, no junctions, elevated above the surface streets.
        angle = float(rng.uniform(-np.pi, np.pi))
        distance = float(rng.uniform(30.0, 70.0))
        normal = _unit(angle + np.pi / 2)
        half = 150.0
        start = distance * normal - half * _unit(angle)
        ref = _reference_line(start, angle, 2 * half, 1e9, 0.0)
        roads.append(
            _Road(
                ref=ref,
                n_fwd=3,
                n_bwd=3,
                lane_width=3.7,
                median=float(rng.uniform(2.0, 6.0)),
                bike=False,
                speed_mph=float(rng.choice([55.0, 65.0, 70.0])),
                lane_type="freeway",
                start_node=None,
                end_node=None,
                z_offset=float(rng.uniform(6.0, 9.0)),
                sidewalks=False,
                parking=False,
                centre_line="solid_double_yellow",
            )
        )
    return roads, centres


def _road_lanes(net: _Network, road_index: int, spacing: float) -> dict[tuple[str, int], int]:
    """Emit the lanes, road lines and road edges of one road (all offsets of its reference line).

    Returns {("fwd"|"bwd"|"bike_fwd"|"bike_bwd", i): lane index}; i = 0 is the lane nearest the centre.
    """
    road = net.roads[road_index]
    w = road.lane_width
    # (lateral offset, what) for every line of the road; resampled together below.
    specs: list[tuple[float, tuple]] = []
    for direction, count, sign, pocket, end_node in (
        ("fwd", road.n_fwd, -1.0, road.pocket_at_end, road.end_node),
        ("bwd", road.n_bwd, 1.0, road.pocket_at_start, road.start_node),
    ):
        for i in range(count):
            if i == 0:
                left = "none" if road.median > 0 else _MARK_FOR_LINE[road.centre_line]
            else:
                left = "solid_white" if (i == 1 and pocket) else "dashed_white"
            if i == count - 1:
                right = "solid_white" if road.bike else "none"
            else:
                right = "solid_white" if (i == 0 and pocket) else "dashed_white"
            lane = dict(
                width=w, lane_type=road.lane_type, speed_mph=road.speed_mph, left_mark=left, right_mark=right
            )
            specs.append((sign * (road.median / 2 + (i + 0.5) * w), ("lane", (direction, i), end_node, lane)))
        if road.bike:
            lane = dict(
                width=road.bike_width,
                lane_type="bike_lane",
                speed_mph=15.0,
                left_mark="solid_white",
                right_mark="none",
                is_bike=True,
            )
            offset = sign * (road.median / 2 + count * w + road.bike_width / 2)
            specs.append((offset, ("lane", ("bike_" + direction, 0), end_node, lane)))
    if road.median > 0:
        specs.append((road.median / 2, ("line", "road_edge", "road_edge_median")))
        specs.append((-road.median / 2, ("line", "road_edge", "road_edge_median")))
    else:
        specs.append((0.0, ("line", "road_line", road.centre_line)))
    for count, sign, pocket in (
        (road.n_fwd, -1.0, road.pocket_at_end),
        (road.n_bwd, 1.0, road.pocket_at_start),
    ):
        for i in range(1, count):
            subtype = "solid_single_white" if (i == 1 and pocket) else "broken_single_white"
            specs.append((sign * (road.median / 2 + i * w), ("line", "road_line", subtype)))
        if road.bike:
            specs.append((sign * (road.median / 2 + count * w), ("line", "road_line", "solid_single_white")))
    specs.append((road.half_width(1), ("line", "road_edge", "road_edge_boundary")))
    specs.append((-road.half_width(-1), ("line", "road_edge", "road_edge_boundary")))

    offsets = np.array([offset for offset, _ in specs])
    normals = _normals(road.ref)
    flat = (road.ref[None, :, :] + offsets[:, None, None] * normals[None, :, :]).reshape(-1, 2)
    resampled, counts = _resample_batch(flat, np.full(len(specs), len(road.ref)), spacing)
    out: dict[tuple[str, int], int] = {}
    for points, (_, what) in zip(_split(resampled, counts), specs):
        if what[0] == "lane":
            _, key, end_node, lane = what
            if key[0].endswith("bwd"):
                points = points[::-1].copy()
            out[key] = len(net.lanes)
            net.lanes.append(
                _Lane(points=points, is_intersection=False, z_offset=road.z_offset, end_node=end_node, **lane)
            )
        else:
            _, kind, subtype = what
            net.polylines.append(_Polyline(points=_with_z(points, road.z_offset), kind=kind, subtype=subtype))
    return out


def _with_z(points: np.ndarray, z: float) -> np.ndarray:
    """(N, 2) -> (N, 3) with a constant height offset (the ground slope is added at the end)."""
    out = np.empty((len(points), 3))
    out[:, :2] = points
    out[:, 2] = z
    return out


def _rectangle(
    centre: np.ndarray, along: np.ndarray, half_along: float, left: float, right: float
) -> np.ndarray:
    """Four corners (4, 2) of a rectangle spanning ``-right..left`` across ``along`` (counter-clockwise)."""
    across = np.array([-along[1], along[0]])
    return np.stack(
        [
            centre - half_along * along - right * across,
            centre + half_along * along - right * across,
            centre + half_along * along + left * across,
            centre - half_along * along + left * across,
        ]
    )


def _build_network(rng: np.random.Generator, cfg: SceneConfig) -> _Network:
    """Roads, lanes, junction connectors, lines, edges, crossings, signs and areas of one scene."""
    roads, centres = _build_roads(rng, cfg)
    net = _Network(roads=roads)
    spacing = cfg.map_spacing_m
    road_lanes = [_road_lanes(net, r, spacing) for r in range(len(roads))]

    # Junction arms: (road, at_start) with the outward direction and the lanes arriving / leaving.
    for node in centres:
        arms = []
        for r, road in enumerate(roads):
            for at_start, node_here in ((True, road.start_node), (False, road.end_node)):
                if node_here != node:
                    continue
                if at_start:
                    point, outward = road.ref[0], road.ref[1] - road.ref[0]
                    arriving, leaving, arr_bike, leave_bike = "bwd", "fwd", "bike_bwd", "bike_fwd"
                    n_arr, n_leave, pocket = road.n_bwd, road.n_fwd, road.pocket_at_start
                else:
                    point, outward = road.ref[-1], road.ref[-2] - road.ref[-1]
                    arriving, leaving, arr_bike, leave_bike = "fwd", "bwd", "bike_fwd", "bike_bwd"
                    n_arr, n_leave, pocket = road.n_fwd, road.n_bwd, road.pocket_at_end
                outward = outward / np.linalg.norm(outward)
                lanes = road_lanes[r]
                arms.append(
                    dict(
                        road=r,
                        point=point,
                        outward=outward,
                        angle=math.atan2(outward[1], outward[0]),
                        arriving=[lanes[(arriving, i)] for i in range(n_arr)],
                        leaving=[lanes[(leaving, i)] for i in range(n_leave)],
                        bike_arriving=lanes.get((arr_bike, 0)),
                        bike_leaving=lanes.get((leave_bike, 0)),
                        pocket=pocket,
                        at_start=at_start,
                    )
                )
        arms.sort(key=lambda a: a["angle"])
        _connect_junction(net, node, arms)
        _junction_features(net, node, arms, rng, spacing, cfg.drivable_area_spacing_m)
    connectors = [lane for lane in net.lanes if lane.is_intersection]
    if connectors:
        flat, counts = _resample_batch(
            np.concatenate([c.points for c in connectors]),
            np.array([len(c.points) for c in connectors]),
            spacing,
        )
        for lane, points in zip(connectors, _split(flat, counts)):
            lane.points = points
            lane.__dict__.pop("length", None)  # drop a cached length of the raw curve

    _side_features(net, rng, cfg.drivable_area_spacing_m)
    return net


def _turn(arm_in: dict, arm_out: dict) -> str | None:
    """Movement from ``arm_in`` to ``arm_out``: "left", "right", "through" or None (a U-turn)."""
    travel = arm_in["angle"] + np.pi
    delta = float(wrap_angle(arm_out["angle"] - travel))
    if abs(delta) < np.pi / 4:
        return "through"
    if abs(delta) > 0.85 * np.pi:
        return None
    return "left" if delta > 0 else "right"


def _connect_junction(net: _Network, node: int, arms: list[dict]) -> None:
    """Connector lanes through a junction (and, at node 0, their signal groups)."""
    if node == 0:
        # Split phasing: each arm has its own green, so movements through the box never cross.
        groups = [[k] for k in range(len(arms))]
        net.signal_groups[node] = groups
        group_of = {k: k for k in range(len(arms))}
    # At node 1 the side street (the arm that is neither of the two collinear main-road arms) stops.
    minor_arm = None
    if node == 1:
        pairs = [(a, b) for a in range(3) for b in range(a + 1, 3)]
        a, b = max(pairs, key=lambda p: abs(float(wrap_angle(arms[p[0]]["angle"] - arms[p[1]]["angle"]))))
        minor_arm = 3 - a - b

    for k, arm in enumerate(arms):
        arriving = arm["arriving"]
        n_in = len(arriving)
        turns = {j: _turn(arm, other) for j, other in enumerate(arms) if j != k}
        has_left = any(t == "left" for t in turns.values())
        pocket = bool(arm["pocket"] and has_left and n_in >= 2)
        through_lanes = list(range(1, n_in)) if pocket else list(range(n_in))
        for j, movement in turns.items():
            if movement is None:
                continue
            if node == 1 and j == minor_arm and movement == "left":
                continue  # no left turns into the side street (nobody would yield to oncoming traffic)
            leaving = arms[j]["leaving"]
            if not leaving:
                continue
            if movement == "left":
                pairs_in_out = [(0, 0)]
            elif movement == "right":
                pairs_in_out = [(n_in - 1, len(leaving) - 1)]
            else:
                pairs_in_out = [(lane, min(t, len(leaving) - 1)) for t, lane in enumerate(through_lanes)]
            for i, o in pairs_in_out:
                if movement == "left" and pocket:
                    kind = "left_pocket"
                elif movement == "right" and pocket and n_in == 2 and i == 0:
                    continue
                else:
                    kind = "left" if movement == "left" else "through"
                src, dst = net.lanes[arriving[i]], net.lanes[leaving[o]]
                connector = _connector(src, dst, movement)
                if node == 0:
                    connector.signal = (node, group_of[k], kind)
                if node == 1 and k == minor_arm:
                    src.stop_sign = True
                if node == 1 and k != minor_arm:
                    connector.priority = True
                src.successors.append(len(net.lanes))
                connector.successors.append(leaving[o])
                net.lanes.append(connector)
            # Bike lanes: through to the opposite bike lane, right into the outer lane or bike lane.
            bike_in = arm["bike_arriving"]
            if bike_in is not None and movement in ("through", "right"):
                target = arms[j]["bike_leaving"]
                if target is None:
                    target = leaving[-1]
                src, dst = net.lanes[bike_in], net.lanes[target]
                connector = _connector(src, dst, movement)
                connector.lane_type = "bike_lane"
                connector.is_bike = True
                connector.width = src.width
                if node == 0:
                    connector.signal = (node, group_of[k], "through")
                src.successors.append(len(net.lanes))
                connector.successors.append(target)
                net.lanes.append(connector)


def _connector(src: _Lane, dst: _Lane, movement: str) -> _Lane:
    """A lane from the end of ``src`` to the start of ``dst`` (raw Hermite curve, resampled later)."""
    p0, p1 = src.points[-1], dst.points[0]
    d0 = src.points[-1] - src.points[-2]
    d1 = dst.points[1] - dst.points[0]
    d0 = d0 / np.linalg.norm(d0)
    d1 = d1 / np.linalg.norm(d1)
    curve = _hermite(p0, d0, p1, d1, 1.0 if movement == "through" else 1.17)
    return _Lane(
        points=curve,  # resampled with all connectors in _build_network
        width=src.width,
        lane_type=src.lane_type,
        speed_mph=src.speed_mph,
        is_intersection=True,
        left_mark="none",
        right_mark="none",
        z_offset=src.z_offset,
        end_node=None,
    )


def _junction_features(
    net: _Network, node: int, arms: list[dict], rng: np.random.Generator, spacing: float, area_spacing: float
) -> None:
    """Curb corners, crosswalks (all arms at node 0, some at node 1), crossing walkways and the junction's
    drivable area."""
    corners = []
    for k, arm in enumerate(arms):
        road = net.roads[arm["road"]]
        nxt = arms[(k + 1) % len(arms)]
        nroad = net.roads[nxt["road"]]
        u, v = arm["outward"], nxt["outward"]
        n_u, n_v = np.array([-u[1], u[0]]), np.array([-v[1], v[0]])
        # Edge on the counter-clockwise side of this arm, and on the clockwise side of the next arm.
        at_start = arm["at_start"]
        left_half = road.half_width(1 if at_start else -1)
        n_at_start = nxt["at_start"]
        right_half = nroad.half_width(-1 if n_at_start else 1)
        p0 = arm["point"] + left_half * n_u
        p1 = nxt["point"] - right_half * n_v
        corners.extend([p0, p1])
        curb = _hermite(p0, -u, p1, v, 0.6)
        net.polylines.append(
            _Polyline(
                points=_with_z(_resample(curb, spacing), 0.0), kind="road_edge", subtype="road_edge_boundary"
            )
        )
        if node == 0 or (node == 1 and rng.random() < 0.5):
            # Crosswalk just inside the stop line, spanning the whole road.
            distance_in = float(rng.uniform(1.0, 1.5))
            width = float(rng.uniform(3.0, 4.0))
            cw_centre = arm["point"] - (distance_in + width / 2) * u
            left = road.half_width(1 if at_start else -1)
            right = road.half_width(-1 if at_start else 1)
            polygon = _rectangle(cw_centre, u, width / 2, left + 0.5, right + 0.5)
            net.polylines.append(_Polyline(points=_with_z(polygon, 0.0), kind="crosswalk"))
            if road.sidewalks:
                net.walkways.append(
                    _walkway_across(net, road, at_start, cw_centre, n_u, left + 0.5, right + 0.5, spacing)
                )
    area = np.array(corners)
    net.polylines.append(
        _Polyline(points=_with_z(_resample_polygon(area, area_spacing), 0.0), kind="drivable_area")
    )


def _walkway_across(
    net: _Network,
    road: _Road,
    at_start: bool,
    centre: np.ndarray,
    n_u: np.ndarray,
    left: float,
    right: float,
    spacing: float,
) -> np.ndarray:
    """A pedestrian path: along one sidewalk toward the junction, across the crosswalk, away on the other."""
    walk_left = _sidewalk(net, road, 1)
    walk_right = _sidewalk(net, road, -1)
    if not at_start:
        walk_left, walk_right = walk_right[::-1], walk_left[::-1]
    # Sidewalks run away from the junction here; "left" is the counter-clockwise side (+n_u).
    start_side = walk_left[:60][::-1]
    end_side = walk_right[:60]
    path = _resample(
        np.concatenate([start_side, [centre + left * n_u], [centre - right * n_u], end_side]), 0.5
    )
    # Round the corners (people do not turn on the spot): a 2.5 m moving average, ends kept.
    kernel = np.ones(5) / 5
    smooth = path.copy()
    smooth[2:-2, 0] = np.convolve(path[:, 0], kernel, mode="valid")
    smooth[2:-2, 1] = np.convolve(path[:, 1], kernel, mode="valid")
    return _resample(smooth, spacing)


def _sidewalk(net: _Network, road: _Road, side: int) -> np.ndarray:
    """The sidewalk centre line (N, 2) along ``road`` on its left (+1) or right (-1), 3.5 m past the edge
    (computed once per road and side)."""
    key = (id(road), side)
    if key not in net.sidewalks:
        net.sidewalks[key] = _resample(_offset(road.ref, side * (road.half_width(side) + 3.5)), 0.5)
    return net.sidewalks[key]


def _resample_polygon(vertices: np.ndarray, spacing: float) -> np.ndarray:
    """A closed polygon (N, 2) densified to about ``spacing`` m, without repeating the first vertex."""
    closed = np.concatenate([vertices, vertices[:1]])
    dense = _resample(closed, spacing)
    return dense[:-1]


def _side_features(net: _Network, rng: np.random.Generator, area_spacing: float) -> None:
    """Per road: drivable area, sidewalks, parking, driveways, speed bumps; and the stop sign."""
    driveways = 0
    for road in net.roads:
        left_edge = _offset(road.ref, road.half_width(1))
        right_edge = _offset(road.ref, -road.half_width(-1))
        outline = np.concatenate([right_edge, left_edge[::-1]])
        polygon = _resample_polygon(outline[::8] if len(outline) > 16 else outline, area_spacing)
        net.polylines.append(_Polyline(points=_with_z(polygon, road.z_offset), kind="drivable_area"))
        length = float(_arc_length(road.ref)[-1])
        s_ref = _arc_length(road.ref)
        if road.sidewalks:
            for side in (1, -1):
                walk = _sidewalk(net, road, side)
                net.walkways.append(walk)
                net.walkways.append(walk[::-1].copy())
        if road.parking:
            normals = _normals(road.ref)
            tangents = np.stack([normals[:, 1], -normals[:, 0]], axis=1)
            i = np.minimum(np.searchsorted(s_ref, np.arange(8.0, length - 4.0, 6.5)), len(s_ref) - 1)
            along = np.arctan2(tangents[i, 1], tangents[i, 0])
            for side in (1, -1):
                points = road.ref[i] + side * (road.half_width(side) + 1.2) * normals[i]
                # Cars park facing the traffic of their side of the road.
                net.parking.extend(zip(points, (along + (np.pi if side > 0 else 0.0)).tolist()))
        if road.lane_type != "freeway" and (driveways == 0 or rng.random() < 0.5):
            driveways += 1
            side = int(rng.choice([-1, 1]))
            s = float(rng.uniform(0.3, 0.8) * length)
            i = int(np.searchsorted(s_ref, s))
            normals = _normals(road.ref)
            along = road.ref[min(i + 1, len(road.ref) - 1)] - road.ref[max(i - 1, 0)]
            along = along / np.linalg.norm(along)
            edge = road.ref[i] + side * road.half_width(side) * normals[i]
            depth = float(rng.uniform(5.0, 8.0))
            inner, outer = (depth, 0.0) if side > 0 else (0.0, depth)
            polygon = _rectangle(edge, along, float(rng.uniform(2.0, 3.0)), inner, outer)
            net.polylines.append(_Polyline(points=_with_z(polygon, 0.0), kind="driveway"))
        is_side_street = (
            road.start_node == 1 and road.n_fwd == 1 and road.centre_line == "broken_single_yellow"
        )
        if is_side_street or (road.lane_type != "freeway" and rng.random() < 0.15):
            s = float(rng.uniform(15.0, 25.0))
            i = int(np.searchsorted(s_ref, min(s, length - 2.0)))
            along = road.ref[min(i + 1, len(road.ref) - 1)] - road.ref[max(i - 1, 0)]
            along = along / np.linalg.norm(along)
            polygon = _rectangle(
                road.ref[i], along, float(rng.uniform(0.3, 0.6)), road.half_width(1), road.half_width(-1)
            )
            net.polylines.append(_Polyline(points=_with_z(polygon, road.z_offset), kind="speed_bump"))
    # Stop signs: at the end of lanes a stop sign controls, beside the road (one sign per approach).
    controlled = [i for i, lane in enumerate(net.lanes) if lane.stop_sign]
    if controlled:
        outer = controlled[-1]
        lane = net.lanes[outer]
        normal = _normals(lane.points)[-1]
        position = lane.points[-1] - (lane.width / 2 + 1.5) * normal
        net.polylines.append(
            _Polyline(points=_with_z(position[None, :], 0.0), kind="stop_sign", related_lanes=controlled)
        )


def _emit_lanes(net: _Network, spacing: float, max_length: float) -> None:
    """Lane centres and their AV2-style left/right boundaries (offset by half the lane width), appended as
    polylines. Lanes longer than ``max_length`` are emitted as consecutive pieces (like WOMD lane
    segments); a lane's ``polyline`` is its last piece, where stop lines and signals are."""
    pieces: list[tuple[int, np.ndarray]] = []
    for index, lane in enumerate(net.lanes):
        parts = 1 if lane.is_intersection else max(1, int(math.ceil(lane.length / max_length)))
        parts = min(parts, len(lane.points) - 1)
        cuts = np.linspace(0, len(lane.points) - 1, parts + 1).round().astype(np.int64)
        pieces.extend((index, lane.points[a : b + 1]) for a, b in zip(cuts[:-1], cuts[1:]))
    counts = np.array([len(points) for _, points in pieces])
    flat = np.concatenate([points for _, points in pieces])
    first = np.concatenate(([0], np.cumsum(counts)[:-1]))
    last = first + counts - 1
    tangent = np.empty_like(flat)
    tangent[1:-1] = flat[2:] - flat[:-2]
    tangent[first] = flat[first + 1] - flat[first]
    tangent[last] = flat[last] - flat[last - 1]
    tangent /= np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    half = np.repeat([net.lanes[index].width / 2 for index, _ in pieces], counts)[:, None]
    sides = np.concatenate([flat + half * normal, flat - half * normal])
    boundaries, boundary_counts = _resample_batch(sides, np.concatenate([counts, counts]), spacing)
    boundaries = _split(boundaries, boundary_counts)
    for k, (index, points) in enumerate(pieces):
        lane = net.lanes[index]
        centre = len(net.polylines)
        lane.polyline = centre
        lane.pieces.append((centre, centre + 1, centre + 2))
        net.polylines.append(
            _Polyline(
                points=_with_z(points, lane.z_offset),
                kind="lane_center",
                subtype=lane.lane_type,
                speed_mph=lane.speed_mph,
                is_intersection=lane.is_intersection,
            )
        )
        for boundary, mark in (
            (boundaries[k], lane.left_mark),
            (boundaries[len(pieces) + k], lane.right_mark),
        ):
            net.polylines.append(
                _Polyline(
                    points=_with_z(boundary, lane.z_offset),
                    kind="lane_boundary",
                    subtype=mark,
                    related=[centre],
                )
            )
