"""The junctions of a synthetic road network: connector lanes and their signal groups, curbs, crosswalks and walkways.

Arms are dicts built by :func:`rmpdata.synthetic.roads._build_network` (``road``, ``point``, ``outward``,
``angle``, ``arriving``/``leaving`` lane indices, bike lanes, ``pocket``, ``at_start``); node 0 is the
signalised main junction, node 1 the stop-controlled side street.
"""

from __future__ import annotations

import numpy as np

from rmpdata.arrays import FloatArray
from rmpdata.geometry import wrap_angle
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
from rmpdata.synthetic.shapes import _hermite, _resample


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
    """Curb corners, crosswalks, crossing walkways and the drivable area of junction ``node``.

    Node 0 gets a crosswalk on every arm, node 1 on some.
    """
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
    centre: FloatArray,
    n_u: FloatArray,
    left: float,
    right: float,
    spacing: float,
) -> FloatArray:
    """A pedestrian path, (N, 2) float64 m: along one sidewalk toward the junction, across the crosswalk, away on the other.

    ``centre`` (2,) m is the crosswalk's centre, ``n_u`` its (2,) unit direction across the road; the
    crossing spans ``left`` and ``right`` m from the centre.
    """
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
