"""One synthetic scene from ``(seed, index)`` (labels, imperfections of real tracks, world pose) and the tables of many: :func:`generate_scenes`."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import AnyArray, BoolArray, Float32Array, FloatArray, Int8Array, Int32Array, IntArray
from rmpdata.dataset import schema
from rmpdata.geometry import index_within_groups, wrap_angle
from rmpdata.synthetic.agents import _finish_agents, _place_agents, _Placed, _simulate_scenes
from rmpdata.synthetic.config import _FLOAT32_PI_BELOW, SceneConfig, _rng, scenario_id_for
from rmpdata.synthetic.lane_graph import lane_graph_rows
from rmpdata.synthetic.network import _Network
from rmpdata.synthetic.roads import _build_network, _emit_lanes
from rmpdata.synthetic.signals import _signal_states

# --------------------------------------------------------------------------------------------------
# One scene: labels, imperfections, world pose; then the tables

_TARGET_WEIGHT = {"vehicle": 1.0, "cyclist": 1.0, "motorcyclist": 1.0, "bus": 0.5, "pedestrian": 0.6}


@dataclass
class _Scene:
    """One scene, ready for the tables (world frame, schema dtypes)."""

    scenario_id: str
    track_id: list[str]
    object_type: list[str]
    category: list[str]
    valid: BoolArray  # (A, T) bool
    x: FloatArray  # (A, T) float64 metres, world frame
    y: FloatArray
    z: FloatArray
    heading: Float32Array  # (A, T) float32 radians
    vx: Float32Array  # (A, T) float32 m/s
    vy: Float32Array
    length: Float32Array  # (A,) float32 metres
    width: Float32Array
    height: Float32Array
    is_sdc: BoolArray  # (A,) bool
    is_target: BoolArray
    is_interest: BoolArray
    difficulty: Int8Array  # (A,) int8, 0 where none
    map_points: FloatArray  # (N, 3) float64 metres, world frame
    map_polyline: Int32Array  # (N,) int32 polyline index of each point
    map_point_index: Int32Array  # (N,) int32
    map_counts: IntArray  # (P,) int64 points per polyline
    polyline_id: list[str]
    polyline_type: list[str]
    polyline_subtype: list[str | None]
    polyline_speed: list[float | None]
    polyline_intersection: list[bool | None]
    polyline_related: list[list[str] | None]
    signal_states: Int8Array  # (L, T) int8 codes
    signal_lane_id: list[str]
    signal_stop: FloatArray  # (L, 3) float64 metres
    #: lane_graph rows by polyline index (see :func:`rmpdata.synthetic.lane_graph.lane_graph_rows`).
    graph: dict[str, AnyArray]  # int32, int64 and object columns


def _imperfections(
    rng: np.random.Generator,
    valid: BoolArray,
    eligible: BoolArray,
    late: float,
    early: float,
    gap: float,
    low: int,
    high: int,
) -> BoolArray:
    """``valid`` (A, T) bool with late starts, early ends and gaps applied to ``eligible`` (A,) bool tracks.

    Only steps ``[low, high)`` change; every track keeps at least one valid step.
    """
    num_tracks, num_steps = map(int, valid.shape)
    steps = np.arange(num_steps)[None, :]
    span = max(high - low, 1)
    start = low + rng.integers(0, max(span // 2, 1), size=num_tracks)[:, None]
    end = high - rng.integers(0, max(span // 2, 1), size=num_tracks)[:, None]
    gap_start = low + rng.integers(0, span, size=num_tracks)[:, None]
    gap_length = rng.integers(2, 16, size=num_tracks)[:, None]
    use_late = (eligible & (rng.random(num_tracks) < late))[:, None]
    use_early = (eligible & (rng.random(num_tracks) < early))[:, None]
    use_gap = (eligible & (rng.random(num_tracks) < gap))[:, None]
    drop = (
        (use_late & (steps < start))
        | (use_early & (steps >= end))
        | (use_gap & (steps >= gap_start) & (steps < gap_start + gap_length))
    )
    drop &= (steps >= low) & (steps < high)
    out = valid & ~drop
    empty = ~out.any(axis=1)
    out[empty] = valid[empty]
    return out


def _scene_start(seed: int, index: int, cfg: SceneConfig) -> tuple[_Network, _Placed]:
    """Road network, signals and agent placement of scene ``index``."""
    net = _build_network(_rng(seed, index, "map"), cfg)
    _emit_lanes(net, cfg.map_spacing_m, cfg.max_lane_length_m)
    net.signal_lanes = [i for i, lane in enumerate(net.lanes) if lane.signal is not None]
    states = _signal_states(net, _rng(seed, index, "signals"), cfg)
    return net, _place_agents(net, _rng(seed, index, "agents"), cfg, states)


def _scene(seed: int, index: int, cfg: SceneConfig) -> _Scene:
    """Scene ``index`` alone (``generate_scenes`` simulates several scenes together, same result)."""
    net, placed = _scene_start(seed, index, cfg)
    ((along, speed),) = _simulate_scenes([placed], cfg)
    return _scene_finish(seed, index, cfg, net, placed, along, speed)


def _scene_finish(
    seed: int,
    index: int,
    cfg: SceneConfig,
    net: _Network,
    placed: _Placed,
    along: FloatArray,
    speed: FloatArray,
) -> _Scene:
    """Labels, imperfections, world pose and map assembly of a simulated scene.

    ``along`` (m along the route) and ``speed`` (m/s) are the movers' (T, M) float64 simulated states.
    """
    agents = _finish_agents(placed, along, speed, cfg.num_steps)
    states = placed.states
    rng = _rng(seed, index, "labels")
    num_tracks, num_steps = agents.valid.shape
    types = np.array(agents.object_type)

    # Targets: moving, fully observed agents that travel, weighted toward vehicles.
    travelled = agents.speed.sum(axis=1) * cfg.dt
    is_sdc = np.zeros(num_tracks, dtype=bool)
    is_sdc[agents.sdc] = True
    weight = np.array([_TARGET_WEIGHT.get(t, 0.0) for t in agents.object_type])
    candidates = np.flatnonzero(
        agents.moving & ~is_sdc & agents.valid.all(axis=1) & (travelled > 2.0) & (weight > 0)
    )
    wanted = int(rng.integers(max(1, cfg.max_targets // 2), cfg.max_targets + 1))
    if len(candidates):
        chosen = rng.choice(
            candidates,
            size=min(wanted, len(candidates)),
            replace=False,
            p=weight[candidates] / weight[candidates].sum(),
        )
    else:
        # No fully observed mover: promote the best-observed other agent (its states exist off-map too).
        others = np.flatnonzero(~is_sdc)
        chosen = others[
            np.argsort(-(agents.valid[others].sum(axis=1) + travelled[others]), kind="stable")[:1]
        ]
    is_target = np.zeros(num_tracks, dtype=bool)
    is_target[chosen] = True
    valid = agents.valid.copy()
    valid[is_target] = True
    ordinary = ~is_target & ~is_sdc
    valid = _imperfections(
        rng, valid, ordinary, cfg.late_start_prob, cfg.early_end_prob, cfg.gap_prob, 0, num_steps
    )
    # Half of the imperfect targets end early, half have a gap.
    imperfect_future = cfg.target_future_imperfection_prob / 2
    valid = _imperfections(
        rng, valid, is_target, 0.0, imperfect_future, imperfect_future, cfg.current_step + 1, num_steps
    )
    valid = _imperfections(
        rng, valid, is_target, 0.0, 0.0, cfg.target_history_imperfection_prob, 0, cfg.current_step
    )
    difficulty = np.where(is_target, rng.choice(np.array([1, 2], dtype=np.int8), num_tracks, p=[0.6, 0.4]), 0)
    is_interest = np.zeros(num_tracks, dtype=bool)
    if rng.random() < cfg.interest_prob:
        pool = np.flatnonzero(is_target)
        if len(pool) < 2:
            pool = np.flatnonzero(is_target | is_sdc)
        if len(pool) >= 2:
            # The interacting pair: the two closest of the pool at the current step (like WOMD's
            # objects_of_interest, which mark agents that interact).
            now = cfg.current_step
            px, py = agents.x[pool, now], agents.y[pool, now]
            distance = np.hypot(px[:, None] - px[None, :], py[:, None] - py[None, :])
            distance[np.arange(len(pool)), np.arange(len(pool))] = np.inf
            a, b = (int(i) for i in np.unravel_index(int(np.argmin(distance)), distance.shape))
            is_interest[pool[[a, b]]] = True
    focal = int(chosen[0]) if len(chosen) else -1
    category = []
    complete = np.asarray(valid.all(axis=1))
    for a in range(num_tracks):
        if a == focal:
            category.append("FOCAL_TRACK")
        elif is_target[a]:
            category.append("SCORED_TRACK")
        elif is_sdc[a] or complete[a]:
            category.append("UNSCORED_TRACK")
        else:
            category.append("TRACK_FRAGMENT")

    # Track order: shuffled (the sdc lands anywhere), ids unique integers.
    order = rng.permutation(num_tracks)
    ids = np.sort(rng.choice(np.arange(1, 20 * num_tracks + 100), size=num_tracks, replace=False))
    ids = rng.permutation(ids)

    # World pose and ground.
    pose = _rng(seed, index, "pose")
    phi = float(pose.uniform(-np.pi, np.pi))
    tx, ty = pose.uniform(-4000.0, 4000.0, 2)
    z0 = float(pose.uniform(-20.0, 250.0))
    gx, gy = pose.uniform(-0.02, 0.02, 2)
    cos_phi, sin_phi = math.cos(phi), math.sin(phi)

    def world(xl: FloatArray, yl: FloatArray, z_off: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """World x, y, z (m) of local-frame float64 x, y and height offset (m), any one shape."""
        return (
            cos_phi * xl - sin_phi * yl + tx,
            sin_phi * xl + cos_phi * yl + ty,
            z0 + gx * xl + gy * yl + z_off,
        )

    ax, ay, az = world(agents.x[order], agents.y[order], agents.z_offset[order])
    height = agents.height[order].astype(np.float32)
    az = az + 0.5 * height.astype(np.float64)[:, None]
    heading = wrap_angle(agents.heading[order] + phi)
    speed = agents.speed[order]
    vx = (speed * np.cos(heading)).astype(np.float32)
    vy = (speed * np.sin(heading)).astype(np.float32)
    heading32 = np.clip(heading.astype(np.float32), -_FLOAT32_PI_BELOW, _FLOAT32_PI_BELOW)

    # Map: polylines grouped by type (schema order), ids increasing with the index.
    kinds = {kind: k for k, kind in enumerate(schema.POLYLINE_TYPES)}
    polyline_order = sorted(range(len(net.polylines)), key=lambda i: kinds[net.polylines[i].kind])
    new_index = np.empty(len(polyline_order), dtype=np.int64)
    new_index[polyline_order] = np.arange(len(polyline_order))
    ids_rng = _rng(seed, index, "ids")
    polyline_ids = (
        int(ids_rng.integers(1, 500)) + np.cumsum(ids_rng.integers(1, 4, len(polyline_order)))
    ).astype(str)
    lane_id = [str(polyline_ids[new_index[lane.polyline]]) for lane in net.lanes]
    lines = [net.polylines[i] for i in polyline_order]
    point_counts = np.array([len(line.points) for line in lines])
    map_polyline = np.repeat(np.arange(len(lines), dtype=np.int32), point_counts)
    map_point_index = index_within_groups(point_counts).astype(np.int32)
    related: list[list[str] | None] = []
    for line in lines:
        if line.related is not None:
            related.append([str(polyline_ids[new_index[i]]) for i in line.related])
        elif line.related_lanes is not None:
            related.append([lane_id[i] for i in line.related_lanes])
        else:
            related.append(None)
    local = np.concatenate([line.points for line in lines])
    mx, my, mz = world(local[:, 0], local[:, 1], local[:, 2])
    graph = lane_graph_rows(net, new_index)

    stops = np.array([net.lanes[i].points[0] for i in net.signal_lanes]).reshape(-1, 2)
    stop_off = np.array([net.lanes[i].z_offset for i in net.signal_lanes])
    sx, sy, sz = world(stops[:, 0], stops[:, 1], stop_off)
    return _Scene(
        scenario_id=scenario_id_for(seed, index),
        track_id=[str(i) for i in ids],
        object_type=list(types[order]),
        category=[category[a] for a in order],
        valid=valid[order],
        x=ax,
        y=ay,
        z=az,
        heading=heading32,
        vx=vx,
        vy=vy,
        length=agents.length[order].astype(np.float32),
        width=agents.width[order].astype(np.float32),
        height=height,
        is_sdc=is_sdc[order],
        is_target=is_target[order],
        is_interest=is_interest[order],
        difficulty=difficulty[order].astype(np.int8),
        map_points=np.stack([mx, my, mz], axis=1),
        map_polyline=map_polyline,
        map_point_index=map_point_index,
        map_counts=point_counts,
        polyline_id=list(polyline_ids),
        polyline_type=[line.kind for line in lines],
        polyline_subtype=[line.subtype for line in lines],
        polyline_speed=[line.speed_mph for line in lines],
        polyline_intersection=[line.is_intersection for line in lines],
        polyline_related=related,
        signal_states=states,
        signal_lane_id=[lane_id[i] for i in net.signal_lanes],
        signal_stop=np.stack([sx, sy, sz], axis=1),
        graph=graph,
    )


def _repeat(values: pa.Array, counts: IntArray) -> pa.Array:
    """``values[i]`` repeated ``counts[i]`` ((N,) int64, > 0) times, by run-end decoding.

    Much faster than ``take`` for strings with nulls.
    """
    ends = pa.array(np.cumsum(counts, dtype=np.int64))
    return pc.run_end_decode(pa.RunEndEncodedArray.from_arrays(ends, values))


def _tables(scenes: list[_Scene], cfg: SceneConfig) -> dict[str, pa.Table]:
    """The five tables of ``scenes``, conforming to :mod:`rmpdata.dataset.schema`, rows in contract order."""
    num_steps = cfg.num_steps
    scenario_ids = pa.array([sc.scenario_id for sc in scenes], type=pa.string())
    tracks = np.array([len(sc.track_id) for sc in scenes])
    polylines = np.array([len(sc.polyline_id) for sc in scenes])
    timestamps = (np.arange(num_steps) * cfg.dt).tolist()
    sdc_ids = [sc.track_id[int(np.flatnonzero(sc.is_sdc)[0])] for sc in scenes]
    scenarios = pa.table(
        {
            "scenario_id": scenario_ids,
            "source": pa.array([cfg.source] * len(scenes), type=pa.string()),
            "split": pa.array([cfg.split] * len(scenes), type=pa.string()),
            "city": pa.array([cfg.city] * len(scenes), type=pa.string()),
            "num_steps": pa.array(np.full(len(scenes), num_steps, dtype=np.int32)),
            "current_step": pa.array(np.full(len(scenes), cfg.current_step, dtype=np.int32)),
            "dt": pa.array(np.full(len(scenes), cfg.dt, dtype=np.float64)),
            "timestamps_s": pa.array([timestamps] * len(scenes), type=pa.list_(pa.float64())),
            "sdc_track_id": pa.array(sdc_ids, type=pa.string()),
            "num_agents": pa.array(tracks.astype(np.int32)),
            "num_polylines": pa.array(polylines.astype(np.int32)),
        }
    )

    # Agents: one row per (track, step); per-track values are taken from per-track arrays.
    track_of_row = np.repeat(np.arange(tracks.sum()), num_steps)
    valid = np.concatenate([sc.valid.reshape(-1) for sc in scenes])
    invalid = ~valid

    def per_step(name: str) -> AnyArray:  # the column's own dtype
        return np.concatenate([getattr(sc, name).reshape(-1) for sc in scenes])

    def per_track(name: str) -> AnyArray:
        return np.concatenate([getattr(sc, name) for sc in scenes])

    def strings(name: str) -> pa.Array:
        return pa.array([v for sc in scenes for v in getattr(sc, name)], type=pa.string())

    steps_per_track = np.full(int(tracks.sum()), num_steps)

    def masked(values: AnyArray) -> pa.Array:
        return pa.array(values, mask=invalid)

    lengths = per_track("length")[track_of_row]
    agents = pa.table(
        {
            "scenario_id": _repeat(scenario_ids, tracks * num_steps),
            "track_id": _repeat(strings("track_id"), steps_per_track),
            "track_index": pa.array(
                np.concatenate([np.repeat(np.arange(n, dtype=np.int32), num_steps) for n in tracks])
            ),
            "step": pa.array(np.tile(np.arange(num_steps, dtype=np.int32), int(tracks.sum()))),
            "valid": pa.array(valid),
            "x": masked(per_step("x")),
            "y": masked(per_step("y")),
            "z": masked(per_step("z")),
            "heading": masked(per_step("heading")),
            "vx": masked(per_step("vx")),
            "vy": masked(per_step("vy")),
            "length": masked(lengths),
            "width": masked(per_track("width")[track_of_row]),
            "height": masked(per_track("height")[track_of_row]),
            "object_type": _repeat(strings("object_type"), steps_per_track),
            "source_type": _repeat(strings("object_type"), steps_per_track),
            "is_sdc": pa.array(per_track("is_sdc")[track_of_row]),
            "is_target": pa.array(per_track("is_target")[track_of_row]),
            "is_scored": pa.array(per_track("is_target")[track_of_row]),
            "is_interest": pa.array(per_track("is_interest")[track_of_row]),
            "difficulty": pa.array(
                per_track("difficulty")[track_of_row],
                mask=~per_track("is_target")[track_of_row],
                type=pa.int8(),
            ),
            "category": _repeat(strings("category"), steps_per_track),
        }
    )

    # Map: one row per point; per-polyline values are repeated over the polyline's points.
    points_per_polyline = np.concatenate([sc.map_counts for sc in scenes])
    points_per_scene = np.array([len(sc.map_points) for sc in scenes])
    points = np.concatenate([sc.map_points for sc in scenes])

    def polyline_values(name: str, type_: pa.DataType) -> pa.Array:
        return _repeat(
            pa.array([v for sc in scenes for v in getattr(sc, name)], type=type_), points_per_polyline
        )

    map_table = pa.table(
        {
            "scenario_id": _repeat(scenario_ids, points_per_scene),
            "polyline_id": polyline_values("polyline_id", pa.string()),
            "polyline_index": pa.array(np.concatenate([sc.map_polyline for sc in scenes])),
            "point_index": pa.array(np.concatenate([sc.map_point_index for sc in scenes])),
            "x": pa.array(points[:, 0]),
            "y": pa.array(points[:, 1]),
            "z": pa.array(points[:, 2]),
            "polyline_type": polyline_values("polyline_type", pa.string()),
            "subtype": polyline_values("polyline_subtype", pa.string()),
            "speed_limit_mph": polyline_values("polyline_speed", pa.float32()),
            "is_intersection": polyline_values("polyline_intersection", pa.bool_()),
            "related_ids": polyline_values("polyline_related", pa.list_(pa.string())),
        }
    )

    # Signals: per scene, step-major, lanes in polyline order within a step.
    sig_scene, sig_step, sig_lane, sig_state, sig_stop = [], [], [], [], []
    lane_base = 0
    lane_ids: list[str] = []
    for s_i, sc in enumerate(scenes):
        count = len(sc.signal_lane_id)
        if count == 0:
            continue
        order = np.argsort(np.array(sc.signal_lane_id, dtype=np.int64), kind="stable")
        sig_scene.append(np.full(count * num_steps, s_i))
        sig_step.append(np.repeat(np.arange(num_steps, dtype=np.int32), count))
        sig_lane.append(np.tile(lane_base + order, num_steps))
        sig_state.append(sc.signal_states[order].T.reshape(-1))
        sig_stop.append(np.tile(sc.signal_stop[order], (num_steps, 1)))
        lane_ids.extend(sc.signal_lane_id)
        lane_base += count
    if sig_scene:
        stop = np.concatenate(sig_stop)
        signals = pa.table(
            {
                "scenario_id": scenario_ids.take(pa.array(np.concatenate(sig_scene))),
                "step": pa.array(np.concatenate(sig_step)),
                "lane_id": pa.array(lane_ids, type=pa.string()).take(pa.array(np.concatenate(sig_lane))),
                "state": pa.array(list(schema.SIGNAL_STATES), type=pa.string()).take(
                    pa.array(np.concatenate(sig_state).astype(np.int64))
                ),
                "stop_x": pa.array(stop[:, 0]),
                "stop_y": pa.array(stop[:, 1]),
                "stop_z": pa.array(stop[:, 2]),
            }
        )
    else:
        signals = schema.empty_table("signals")
    return {
        "scenarios": schema.conform(scenarios, "scenarios"),
        "agents": schema.conform(agents, "agents", split=False),
        "map": schema.conform(map_table, "map"),
        "signals": schema.conform(signals, "signals"),
        "lane_graph": _lane_graph_table(scenes, scenario_ids),
    }


def _lane_graph_table(scenes: list[_Scene], scenario_ids: pa.Array) -> pa.Table:
    """The scenes' lane_graph rows as the ``lane_graph`` table (every reference is in the scene's map)."""
    per_scene = np.array([sc.graph["lane_index"].size for sc in scenes])

    def joined(name: str) -> AnyArray:
        return np.concatenate([sc.graph[name] for sc in scenes])

    ids = pa.array([v for sc in scenes for v in sc.polyline_id], type=pa.string())
    base = np.concatenate(([0], np.cumsum([len(sc.polyline_id) for sc in scenes])[:-1]))
    scene_base = np.repeat(base, per_scene)
    lane_index, other_index = joined("lane_index"), joined("other_index")
    num = lane_index.size
    no_range = pa.nulls(num, pa.int32())
    return schema.conform(
        pa.table(
            {
                "scenario_id": _repeat(scenario_ids, per_scene),
                "lane_id": ids.take(pa.array(scene_base + lane_index)),
                "lane_index": pa.array(lane_index),
                "relation": pa.array(list(schema.LANE_RELATIONS), pa.string()).take(
                    pa.array(joined("relation"))
                ),
                "ordinal": pa.array(joined("ordinal")),
                "other_id": ids.take(pa.array(scene_base + other_index)),
                "other_index": pa.array(other_index),
                "outside_crop": pa.array(np.zeros(num, dtype=bool)),
                "self_start": no_range,
                "self_end": no_range,
                "other_start": no_range,
                "other_end": no_range,
                "boundary_type": pa.array(list(joined("boundary_type")), pa.string()),
            }
        ),
        "lane_graph",
    )


def generate_scenes(
    num_scenes: int,
    *,
    seed: int = 0,
    config: SceneConfig | None = None,
    start_index: int = 0,
    num_steps: int | None = None,
    current_step: int | None = None,
    dt: float | None = None,
) -> dict[str, pa.Table]:
    """Generate scenes ``start_index .. start_index + num_scenes - 1`` as tables in the common schema.

    Returns {"scenarios", "agents", "map", "signals", "lane_graph"} conforming to
    :mod:`rmpdata.dataset.schema`, rows in the schema's order (agents: scenario, track_index, step; map:
    scenario, polyline_index, point_index; signals: scenario, step; lane_graph: scenario, lane_index,
    relation, ordinal). Scene ``i`` depends only on ``(seed, i)`` and ``config``, so any chunking of
    the index range gives the same scenes. ``num_steps`` / ``current_step`` / ``dt`` override ``config``
    (default :meth:`SceneConfig.womd`).
    """
    if num_scenes < 0:
        raise ValueError(f"generate_scenes: num_scenes must be >= 0, got {num_scenes}")
    cfg = config if config is not None else SceneConfig.womd()
    overrides: dict[str, Any] = {
        k: v
        for k, v in (("num_steps", num_steps), ("current_step", current_step), ("dt", dt))
        if v is not None
    }
    if overrides:
        cfg = dataclasses.replace(cfg, **overrides)
    indices = range(start_index, start_index + num_scenes)
    started = [_scene_start(seed, index, cfg) for index in indices]
    motions = _simulate_scenes([placed for _, placed in started], cfg)
    scenes = [
        _scene_finish(seed, index, cfg, net, placed, along, speed)
        for index, (net, placed), (along, speed) in zip(indices, started, motions)
    ]
    if not scenes:
        return {
            name: schema.empty_table(name) for name in ("scenarios", "agents", "map", "signals", "lane_graph")
        }
    return _tables(scenes, cfg)


def generate_scene(index: int, *, seed: int = 0, config: SceneConfig | None = None) -> dict[str, pa.Table]:
    """Scene ``index`` alone: the same tables ``generate_scenes`` gives for that index."""
    return generate_scenes(1, seed=seed, config=config, start_index=index)


def iter_scene_batches(
    num_scenes: int,
    *,
    seed: int = 0,
    config: SceneConfig | None = None,
    batch_size: int = 16,
    start_index: int = 0,
) -> Iterator[dict[str, pa.Table]]:
    """Scenes ``start_index ..`` in batches of ``batch_size`` (bounded memory).

    The concatenation of the batches equals ``generate_scenes(num_scenes, ...)``.
    """
    if batch_size < 1:
        raise ValueError(f"iter_scene_batches: batch_size must be >= 1, got {batch_size}")
    for first in range(start_index, start_index + num_scenes, batch_size):
        count = min(batch_size, start_index + num_scenes - first)
        yield generate_scenes(count, seed=seed, config=config, start_index=first)
