"""The driving model of synthetic movers: routes resampled along their lanes, and the intelligent-driver simulation.

Placement (:mod:`rmpdata.synthetic.agents`) hands over each mover's route pieces and model parameters;
this module resamples the routes (with speed caps for curves) and steps every mover of several scenes
in one loop: follow the mover ahead, brake for red lights and stop signs, wait for the main road.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rmpdata.arrays import AnyArray, FloatArray, Int8Array, IntArray
from rmpdata.geometry import index_within_groups
from rmpdata.synthetic.config import _CAUTION, _RED, SceneConfig

_ROUTE_SPACING = 0.5  # m between resampled route points


_EXTRAPOLATE_MARGIN_M = 10.0  # routes continue straight past the map edge (agents there are unobserved)


_MAX_STOPS = 3


@dataclass
class _Routes:
    """Movers' routes resampled every ``_ROUTE_SPACING`` m, concatenated.

    Per point: ``points`` (P, 3) float64 (x, y, height offset, m), unwrapped ``heading`` (P,) float64 rad,
    ``speed_cap`` (P,) float64 m/s (desired speed, curves and the braking to reach them). Per mover: ``first``
    point (M,) int64, point ``count`` (M,) int64, point spacing ``step`` (M,) float64 m and ``on_map``
    length (M,) float64 m.
    """

    points: FloatArray
    heading: FloatArray
    speed_cap: FloatArray
    first: IntArray
    count: IntArray
    step: FloatArray
    on_map: FloatArray


def _build_routes(
    raw: list[FloatArray], s0: FloatArray, a_lat: FloatArray, b_comf: FloatArray, horizon: float
) -> _Routes:
    """Resample every mover's route at once, extended straight past its end for ``horizon`` seconds.

    The extension is long enough for the mover to stay on its route (movers never exceed their route's
    highest desired speed). All routes are laid end to end on one long arc-length axis with a gap between them, so one
    ``np.interp`` per column resamples all of them without mixing neighbours.
    """
    movers = len(raw)
    raw_count = np.array([len(r) for r in raw])
    route_of_raw = np.repeat(np.arange(movers), raw_count)
    pts = np.concatenate(raw)  # (R, 4): x, y, height offset, desired speed
    last = np.cumsum(raw_count) - 1
    tail = pts[last, :2] - pts[last - 1, :2]
    tail /= np.maximum(np.hypot(tail[:, 0], tail[:, 1]), 1e-9)[:, None]
    d = np.diff(pts[:, :2], axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    seg[last[:-1]] = 0.0  # no length between one route's end and the next route's start
    s_raw = np.concatenate(([0.0], np.cumsum(seg)))
    route_start = s_raw[last - raw_count + 1]
    on_map = s_raw[last] - route_start
    top_speed = np.maximum.reduceat(pts[:, 3], last - raw_count + 1)
    extension = np.maximum(s0 + top_speed * horizon - on_map, 0.0) + _EXTRAPOLATE_MARGIN_M
    length = on_map + extension
    count = np.ceil(length / _ROUTE_SPACING).astype(np.int64) + 1
    step = length / (count - 1)
    gap = 4000.0  # > any reachable speed cap^2 / (2 b), keeps the backward pass inside one route
    base = np.concatenate(([0.0], np.cumsum(length + gap)[:-1]))
    # Raw points on the long axis, plus each route's far extrapolated end point.
    axis_raw = s_raw - route_start[route_of_raw] + base[route_of_raw]
    far = np.concatenate([pts[last, :2] + extension[:, None] * tail, pts[last, 2:]], axis=1)
    axis_far = base + length
    insert_at = last + 1
    axis_all = np.insert(axis_raw, insert_at, axis_far)
    pts_all = np.insert(pts, insert_at, far, axis=0)
    keep = np.concatenate(([True], np.diff(axis_all) > 1e-9))
    axis_all, pts_all = axis_all[keep], pts_all[keep]
    first = np.concatenate(([0], np.cumsum(count)[:-1]))
    route_of = np.repeat(np.arange(movers), count)
    local = index_within_groups(count) * step[route_of]
    grid = local + base[route_of]
    route = np.stack([np.interp(grid, axis_all, pts_all[:, c]) for c in range(4)], axis=1)

    tangent = np.empty((len(route), 2))
    tangent[1:-1] = route[2:, :2] - route[:-2, :2]
    ends = first + count - 1
    tangent[first] = route[first + 1, :2] - route[first, :2]
    tangent[ends] = route[ends, :2] - route[ends - 1, :2]
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    turn = np.abs(np.diff(heading, append=heading[-1]))
    turn[ends] = 0.0
    curvature = np.convolve(turn, np.ones(5) / 5, mode="same") / step[route_of]
    v_curve_sq = np.minimum(a_lat[route_of] / np.maximum(curvature, 1e-6), route[:, 3] ** 2)
    # Slow down *before* a curve: the cap at s is the best speed from which every later cap is reachable
    # with comfortable braking: cap(s)^2 = 2 b min_{s' >= s} (v(s')^2 / 2b + s' - s).
    two_b = 2.0 * b_comf[route_of]
    reach = np.minimum.accumulate((v_curve_sq / two_b + grid)[::-1])[::-1] - grid
    return _Routes(
        points=route[:, :3],
        heading=heading,
        speed_cap=np.sqrt(np.maximum(reach * two_b, 0.0)),
        first=first,
        count=count,
        step=step,
        on_map=on_map,
    )


def _simulate(
    routes: _Routes, p: dict[str, AnyArray], states: Int8Array, cfg: SceneConfig, scene_sizes: IntArray
) -> tuple[FloatArray, FloatArray]:
    """Distance along the route (T, M) float64 m and speed (T, M) float64 m/s of every mover, with an intelligent-driver model.

    ``p`` holds the (M,) model parameters (as :class:`rmpdata.synthetic.agents._Placed`), ``states`` the
    (L, T) int8 signal codes, ``scene_sizes`` the (C,) int64 movers per scene (the movers are grouped by scene).

    Each vehicle or cyclist accelerates toward its speed cap (desired speed, slower in curves), keeps a
    time headway to whatever is in its path (the nearest mover ahead within its lateral band, refreshed
    every few steps, or the mover ahead in its start lane), brakes for red (and, when it comfortably can,
    yellow) lights at stop lines, stops at stop signs and then waits until the main road is clear, and
    brakes to a standstill while paused. Pedestrians keep their pace and have right of way.
    """
    num_steps, dt = cfg.num_steps, cfg.dt
    movers = len(p["s0"])
    s, v = p["s0"].copy(), p["v0"].copy()
    along = np.empty((num_steps, movers))
    speed = np.empty((num_steps, movers))
    a_max, b_comf, b_max = p["a_max"], p["b_comf"], p["b_max"]
    headway, standstill = p["headway"], p["gap"]
    inv_sqrt_ab = 1.0 / (2.0 * np.sqrt(a_max * b_comf))
    half_length = 0.5 * p["length"]
    reacts = ~p["is_pedestrian"]
    # Start-lane leader (robust on curves, where the straight "in my path" test looks past the lane).
    group_leader = p["leader"]
    has_group_leader = group_leader >= 0
    group_lead = np.where(has_group_leader, group_leader, 0)
    group_gap_offset = half_length + half_length[group_lead]
    group_until = p["start_length"][group_lead] + 20.0
    # Pairwise "in my path" test within each scene (block a:b): lateral band.
    scene_start = np.concatenate(([0], np.cumsum(scene_sizes)[:-1]))
    blocks = [(a, a + n) for a, n in zip(scene_start.tolist(), scene_sizes.tolist())]
    bands = [0.5 * (p["width"][a:b, None] + p["width"][None, a:b]) + 0.4 for a, b in blocks]
    not_self = [~np.eye(b - a, dtype=bool) for a, b in blocks]
    path_leader = np.zeros(movers, dtype=np.int64)
    has_path_leader = np.zeros(movers, dtype=bool)
    refresh = 3  # steps between searches for the mover in each path
    # Stop lines.
    stop_s, kind = p["stop_s"], p["stop_kind"]
    if len(states):
        light = np.moveaxis(states[p["stop_row"]], 2, 0)  # (T, M, K)
    else:
        light = np.zeros((num_steps, movers, _MAX_STOPS), dtype=np.int8)
    red_all = np.isin(light, _RED) & (kind == 1)[None]
    caution_all = np.isin(light, _CAUTION) & (kind == 1)[None]
    sign = kind == 2
    released = np.zeros(stop_s.shape, dtype=bool)
    waited = np.zeros(stop_s.shape, dtype=np.int32)
    wait_steps = max(1, int(round(1.0 / dt)))
    zone_in, zone_out = p["zone_in"], p["zone_out"]
    red_limit = 1.5 * b_max[:, None]
    caution_limit = b_comf[:, None]
    steps = np.arange(num_steps)
    paused_all = p["standing"][:, None] | (
        (steps[None, :] >= p["pause_start"][:, None]) & (steps[None, :] < p["pause_end"][:, None])
    )
    first, last_segment = routes.first, routes.count - 2
    inv_step = 1.0 / routes.step
    # Per route point: position, heading direction and their increments to the next point.
    px, py = routes.points[:, 0], routes.points[:, 1]
    pc, ps = np.cos(routes.heading), np.sin(routes.heading)
    dpx, dpy, dpc, dps = (np.append(np.diff(a), 0.0) for a in (px, py, pc, ps))
    inv_cap4 = 1.0 / np.maximum(routes.speed_cap, 0.1) ** 4
    for t in range(num_steps):
        along[t], speed[t] = s, v
        f = s * inv_step
        i0 = np.minimum(f.astype(np.int64), last_segment)
        w = np.minimum(f - i0, 1.0)
        g = first + i0
        x = px[g] + w * dpx[g]
        y = py[g] + w * dpy[g]
        cos_h = pc[g] + w * dpc[g]  # (nearly unit: the heading turns little between route points)
        sin_h = ps[g] + w * dps[g]
        if t % refresh == 0:
            for (a, b), band, other in zip(blocks, bands, not_self):
                dx = x[None, a:b] - x[a:b, None]
                dy = y[None, a:b] - y[a:b, None]
                lon = dx * cos_h[a:b, None] + dy * sin_h[a:b, None]
                lat = dy * cos_h[a:b, None] - dx * sin_h[a:b, None]
                in_path = (lon > 0.0) & (lon < 60.0) & (np.abs(lat) < band) & other
                has_path_leader[a:b] = in_path.any(axis=1)
                path_leader[a:b] = a + np.where(in_path, lon, np.inf).argmin(axis=1)
        # Follow the mover in my path and the start-lane leader; the tighter one wins.
        j = path_leader
        lon_j = (x[j] - x) * cos_h + (y[j] - y) * sin_h
        v_j = v[j] * (cos_h[j] * cos_h + sin_h[j] * sin_h)
        wanted = standstill + v * headway + v * (v - v_j) * inv_sqrt_ab
        follow = np.where(
            has_path_leader,
            (np.maximum(wanted, 0.0) / np.maximum(lon_j - half_length - half_length[j], 0.1)) ** 2,
            0.0,
        )
        group_gap = s[group_lead] - s - group_gap_offset
        wanted = standstill + v * headway + v * (v - v[group_lead]) * inv_sqrt_ab
        use_group = has_group_leader & (s[group_lead] < group_until)
        follow = np.maximum(
            follow, np.where(use_group, (np.maximum(wanted, 0.0) / np.maximum(group_gap, 0.1)) ** 2, 0.0)
        )
        follow = np.where(reacts, follow, 0.0)
        # Stop lines ahead that apply now.
        to_line = stop_s - (s + half_length)[:, None]
        ahead = to_line > -0.5
        brake_needed = (v * v)[:, None] / (2.0 * np.maximum(to_line, 0.05))
        active = ahead & (
            (red_all[t] & (brake_needed < red_limit))
            | (caution_all[t] & (to_line > 0.0) & (brake_needed < caution_limit))
            | (sign & ~released)
        )
        wanted_line = 1.0 + v * headway + v * v * inv_sqrt_ab
        line = np.where(active, (wanted_line[:, None] / np.maximum(to_line, 0.1)) ** 2, 0.0).max(axis=1)
        v2 = v * v
        acc = a_max * (1.0 - v2 * v2 * inv_cap4[g] - np.maximum(follow, line))
        acc = np.where(paused_all[:, t], -np.minimum(b_comf, v / dt), acc)
        acc = np.clip(acc, -b_max, a_max)
        # Stop signs: stand a second at the line, then go once nobody is in or near the junction.
        # Busy: a main-road mover inside the junction, or arriving within ~3 s (queued ones do not count).
        front = s + half_length
        arriving = (front < zone_in) & (zone_in - front < 3.0 * v + 2.0) & (v > 0.5)
        busy = arriving | ((front >= zone_in) & (s - half_length < zone_out))
        busy_scene = np.repeat(np.logical_or.reduceat(busy, scene_start), scene_sizes)
        waited += sign & (np.abs(to_line) < 3.0) & (v[:, None] < 0.3)
        released |= (waited >= wait_steps) & ~busy_scene[:, None]
        v_next = v + acc * dt
        moved = np.where(v_next < 0.0, v * v / (2.0 * np.maximum(-acc, 1e-9)), 0.5 * (v + v_next) * dt)
        s = s + moved
        v = np.maximum(v_next, 0.0)
    return along, speed


def _route_states(
    routes: _Routes, along: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """x, y, height offset (m) and heading (rad), each (T, M) float64, at distances ``along`` (T, M) m on the routes."""
    f = along / routes.step
    i0 = np.clip(np.floor(f).astype(np.int64), 0, routes.count - 2)
    w = np.clip(f - i0, 0.0, 1.0)
    g = routes.first + i0
    p0, p1 = routes.points[g], routes.points[g + 1]
    xyz = p0 * (1.0 - w)[..., None] + p1 * w[..., None]
    heading = routes.heading[g] * (1.0 - w) + routes.heading[g + 1] * w
    return xyz[..., 0], xyz[..., 1], xyz[..., 2], heading
