"""The road network of a synthetic scene: a signalised main junction, a stop-controlled side street, sometimes a freeway.

Lays the roads out, builds their lanes and side features (drivable areas, sidewalks, parking, driveways,
speed bumps, the stop sign), connects the junctions (:mod:`~rmpdata.synthetic.junctions`) and emits every
map kind of the schema from the same lanes (lane centres, boundaries, road lines and edges). The types
are in :mod:`~rmpdata.synthetic.network`.
"""

from __future__ import annotations

import math
from typing import TypedDict

import numpy as np

from rmpdata.arrays import FloatArray
from rmpdata.geometry import wrap_angle
from rmpdata.synthetic.config import SceneConfig
from rmpdata.synthetic.junctions import _connect_junction, _junction_features
from rmpdata.synthetic.network import (
    _Lane,
    _Network,
    _Polyline,
    _rectangle,
    _resample_polygon,
    _Road,
    _sidewalk,
    _with_z,
)
from rmpdata.synthetic.shapes import (
    _arc_length,
    _normals,
    _offset,
    _reference_line,
    _resample_batch,
    _split,
    _unit,
)

# --------------------------------------------------------------------------------------------------
# Road network


_MARK_FOR_LINE = {
    "solid_double_yellow": "double_solid_yellow",
    "broken_single_yellow": "dashed_yellow",
    "passing_double_yellow": "dash_solid_yellow",
    "solid_single_yellow": "solid_yellow",
    "broken_single_white": "dashed_white",
    "solid_single_white": "solid_white",
}


class _RoadSpec(TypedDict):
    """The lane layout of one junction arm (the keyword arguments of :class:`_Road` it decides)."""

    n_fwd: int
    n_bwd: int
    lane_width: float
    median: float
    bike: bool
    speed_mph: float
    centre_line: str


def _build_roads(rng: np.random.Generator, cfg: SceneConfig) -> tuple[list[_Road], dict[int, FloatArray]]:
    """The roads of one scene and the (2,) float64 centre (m) of each junction node (0: signalised, 1: stop-controlled)."""
    four_way = rng.random() < cfg.four_way_prob
    angles = np.array([0.0, 0.5, 1.0, 1.5]) * np.pi + rng.uniform(-0.17, 0.17, 4)
    # Opposite arms are one road through the junction: arm k + 2 mirrors arm k's lanes, so every lane
    # going straight across has a lane to go to.
    specs: list[_RoadSpec] = []
    for _ in range(2):
        specs.append(
            _RoadSpec(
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
    specs += [specs[k] | {"n_fwd": specs[k]["n_bwd"], "n_bwd": specs[k]["n_fwd"]} for k in range(2)]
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
            slot_at = np.minimum(np.searchsorted(s_ref, np.arange(8.0, length - 4.0, 6.5)), len(s_ref) - 1)
            along = np.arctan2(tangents[slot_at, 1], tangents[slot_at, 0])
            for side in (1, -1):
                points = road.ref[slot_at] + side * (road.half_width(side) + 1.2) * normals[slot_at]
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
    """Append lane centres and their AV2-style left/right boundaries (half a lane width out) as polylines.

    Lanes longer than ``max_length`` are emitted as consecutive pieces (like WOMD lane
    segments); a lane's ``polyline`` is its last piece, where stop lines and signals are.
    """
    pieces: list[tuple[int, FloatArray]] = []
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
    flat_boundaries, boundary_counts = _resample_batch(sides, np.concatenate([counts, counts]), spacing)
    boundaries = _split(flat_boundaries, boundary_counts)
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
