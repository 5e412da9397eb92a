"""Hand-made tables in the common schema: the one scene factory of the tests and the benchmarks.

:func:`scene_tables` makes whole scenes (straight-line tracks, chosen validity, roles, types and one lane
each); :func:`tiny_scenes` is its smallest preset, with exact, readable values. Its pieces,
:func:`agents_table`, :func:`scenarios_table` and :func:`map_table`, build a scene literal from dense
``(N, T)`` arrays; :func:`scene_parts` cuts tables into parts by scenario and :func:`write_scenes` writes
parts as a dataset directory.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from rmpdata.arrays import BoolArray, FloatArray, IntArray
from rmpdata.dataset import DatasetWriter, part_name, schema
from rmpdata.engine.stage import PartOutput, PartTask
from rmpdata.errors import InputError
from rmpdata.geometry import index_within_groups

Tables = dict[str, pa.Table]

#: Agents columns stored as float32 (the rest of the states are float64).
_FLOAT32_STATES = ("heading", "vx", "vy", "length", "width", "height")


def _per_item(value: str | Sequence[str | None] | None, count: int) -> list[str | None]:
    """``value`` repeated ``count`` times when it is one string (or None), else ``value`` as a list."""
    if value is None or isinstance(value, str):
        return [value] * count
    return list(value)


def _group_index(keys: Sequence[str]) -> IntArray:
    """(N,) int64: each item's index in its run of equal consecutive ``keys``."""
    keys_array = np.asarray(keys, dtype=object)
    if keys_array.size == 0:
        return np.zeros(0, dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, keys_array[1:] != keys_array[:-1]])
    counts = np.diff(np.r_[starts, keys_array.size])
    return index_within_groups(counts).astype(np.int64)


def agents_table(
    scenario_id: str | Sequence[str],
    valid: BoolArray,
    states: Mapping[str, FloatArray],
    *,
    track_id: Sequence[str] | None = None,
    object_type: str | Sequence[str] = "vehicle",
    is_sdc: BoolArray | None = None,
    is_target: BoolArray | None = None,
    is_scored: BoolArray | None = None,
) -> pa.Table:
    """Agents rows (common schema, row order track by track) of N tracks over T steps.

    Tracks of a scenario must be consecutive; ``track_index`` counts the tracks of each scenario from 0.
    A state is null where its track is not observed or its value is NaN; states not given are null.

    Args:
        scenario_id: the scenario of every track, (N,), or one id for all.
        valid: (N, T) bool, ``True`` where the track is observed.
        states: (N, T) arrays (or what broadcasts to them) named after agents columns: ``x``, ``y``,
            ``z`` [m], ``heading`` [rad], ``vx``, ``vy`` [m/s], ``length``, ``width``, ``height`` [m].
        track_id: (N,) ids; default ``t0``, ``t1``, ... within each scenario.
        object_type: (N,) type names, or one for all.
        is_sdc: (N,) bool; default none.
        is_target: (N,) bool; default none.
        is_scored: (N,) bool; default ``is_target``.
    """
    num_tracks, num_steps = valid.shape
    scenario_ids = _per_item(scenario_id, num_tracks)
    track_index = _group_index([str(s) for s in scenario_ids])
    track_ids = [f"t{i}" for i in track_index] if track_id is None else list(track_id)
    no_tracks = np.zeros(num_tracks, dtype=bool)
    target = no_tracks if is_target is None else np.asarray(is_target, dtype=bool)
    flags = {
        "is_sdc": no_tracks if is_sdc is None else np.asarray(is_sdc, dtype=bool),
        "is_target": target,
        "is_scored": target if is_scored is None else np.asarray(is_scored, dtype=bool),
        "is_interest": no_tracks,
    }
    flat_valid = valid.reshape(-1)
    columns: dict[str, Any] = {
        "scenario_id": pa.array(np.repeat(np.asarray(scenario_ids, dtype=object), num_steps), pa.string()),
        "track_id": pa.array(np.repeat(np.asarray(track_ids, dtype=object), num_steps), pa.string()),
        "track_index": pa.array(np.repeat(track_index, num_steps).astype(np.int32)),
        "step": pa.array(np.tile(np.arange(num_steps, dtype=np.int32), num_tracks)),
        "valid": pa.array(flat_valid),
    }
    for name, values in states.items():
        flat = np.broadcast_to(np.asarray(values, dtype=np.float64), valid.shape).reshape(-1)
        if name in _FLOAT32_STATES:
            flat = flat.astype(np.float32)
        columns[name] = pa.array(flat, mask=~flat_valid | np.isnan(flat))
    columns["object_type"] = pa.array(
        np.repeat(np.asarray(_per_item(object_type, num_tracks), dtype=object), num_steps), pa.string()
    )
    for name, flag in flags.items():
        columns[name] = pa.array(np.repeat(flag, num_steps))
    return schema.conform(pa.table(columns), "agents")


def scenarios_table(
    scenario_id: Sequence[str],
    *,
    num_steps: int | Sequence[int],
    current_step: int | Sequence[int],
    num_agents: int | Sequence[int],
    num_polylines: int | Sequence[int] = 0,
    source: str | Sequence[str] = "synthetic",
    split: str | Sequence[str] | None = None,
    sdc_track_id: str | Sequence[str | None] | None = None,
    dt: float = 0.1,
) -> pa.Table:
    """Scenarios rows (common schema) of S scenarios, one value for all or one per scenario.

    Args:
        scenario_id: (S,) ids.
        num_steps: steps of each scenario.
        current_step: the current (last history) step of each scenario.
        num_agents: tracks of each scenario.
        num_polylines: map polylines of each scenario.
        source: the source dataset name(s).
        split: the split name(s); default null.
        sdc_track_id: the self-driving car's track id(s); default null.
        dt: seconds between steps; ``timestamps_s`` are ``dt * step``.
    """
    count = len(scenario_id)

    def each(value: int | Sequence[int]) -> list[int]:
        return [value] * count if isinstance(value, int) else [int(v) for v in value]

    steps = each(num_steps)
    table = pa.table(
        {
            "scenario_id": pa.array(list(scenario_id), pa.string()),
            "source": pa.array(_per_item(source, count), pa.string()),
            "split": pa.array(_per_item(split, count), pa.string()),
            "num_steps": pa.array(steps, pa.int32()),
            "current_step": pa.array(each(current_step), pa.int32()),
            "dt": pa.array([dt] * count, pa.float64()),
            "timestamps_s": pa.array([[dt * i for i in range(n)] for n in steps], pa.list_(pa.float64())),
            "sdc_track_id": pa.array(_per_item(sdc_track_id, count), pa.string()),
            "num_agents": pa.array(each(num_agents), pa.int32()),
            "num_polylines": pa.array(each(num_polylines), pa.int32()),
        }
    )
    return schema.conform(table, "scenarios")


def map_table(
    scenario_id: str | Sequence[str],
    points: Sequence[FloatArray],
    *,
    polyline_id: Sequence[str] | None = None,
    polyline_type: str | Sequence[str] = "lane_center",
) -> pa.Table:
    """Map rows (common schema) of polylines; polylines of a scenario must be consecutive.

    Args:
        scenario_id: the scenario of every polyline, or one id for all.
        points: one (P, 2) array of x, y [m] per polyline.
        polyline_id: ids; default ``100 + index`` within each scenario.
        polyline_type: type name(s).
    """
    lengths = np.array([len(p) for p in points], dtype=np.int64)
    scenario_ids = _per_item(scenario_id, len(points))
    polyline_index = _group_index([str(s) for s in scenario_ids])
    ids = [str(100 + i) for i in polyline_index] if polyline_id is None else list(polyline_id)
    xy = np.concatenate(points).astype(np.float64) if len(points) else np.zeros((0, 2))

    def per_point(values: Sequence[Any]) -> pa.Array:
        return pa.array(np.repeat(np.asarray(values, dtype=object), lengths), pa.string())

    table = pa.table(
        {
            "scenario_id": per_point(scenario_ids),
            "polyline_id": per_point(ids),
            "polyline_index": pa.array(np.repeat(polyline_index, lengths).astype(np.int32)),
            "point_index": pa.array(index_within_groups(lengths).astype(np.int32)),
            "x": pa.array(xy[:, 0]),
            "y": pa.array(xy[:, 1]),
            "polyline_type": per_point(_per_item(polyline_type, len(points))),
        }
    )
    return schema.conform(table, "map")


def scene_tables(
    num_scenes: int = 2,
    *,
    tracks: int = 3,
    num_steps: int = 5,
    current_step: int = 2,
    valid: BoolArray | None = None,
    seed: int | None = None,
    types: Sequence[str] = ("vehicle",),
    sdc: int | None = 0,
    targets: Iterable[int] = (2,),
    scenario_ids: Sequence[str] | None = None,
    offset: int = 0,
    sizes: tuple[float, float, float] | None = None,
    lane: tuple[str, int, float] = ("7", 4, -2.0),
) -> Tables:
    """``num_scenes`` scenes of ``tracks`` straight-moving tracks and one straight lane each.

    Without a seed, track ``k`` of scene ``s`` drives east at 10 m/s from ``x = 10 (s + offset) + k``,
    ``y = k`` (so ``x = 10 (s + offset) + k + step``, exactly). With a seed, every track starts at a
    random point within 500 m, at a random speed (0 to 15 m/s) and heading.

    Args:
        num_scenes: how many scenes.
        tracks: tracks per scene; track ids are ``100 + k``.
        num_steps: steps per scene (0.1 s apart).
        current_step: every scene's current step.
        valid: (num_scenes * tracks, num_steps) bool validity; default every step observed.
        seed: random starts, speeds and headings from this seed; default the exact layout above.
        types: object types, cycled over the tracks of a scene.
        sdc: the track of each scene that is the self-driving car (None: no sdc).
        targets: the tracks of each scene that are targets (and scored).
        scenario_ids: (num_scenes,) ids; default ``scene{s + offset:04d}``.
        offset: added to the scene number in the default ids and positions.
        sizes: every track's (length, width, height) [m]; default null.
        lane: (polyline id, points, y [m]) of the lane ``x = 0, 1, ...`` of every scene.
    """
    n = num_scenes * tracks
    steps = np.arange(num_steps)
    track = np.tile(np.arange(tracks), num_scenes)
    scene = np.repeat(np.arange(num_scenes), tracks)
    if seed is None:
        start = np.stack([10.0 * (scene + offset) + track, track.astype(np.float64)], axis=1)
        speed = np.full(n, 10.0)
        heading = np.zeros(n)
    else:
        rng = np.random.default_rng(seed)
        start = rng.uniform(-500, 500, size=(n, 2))
        speed = rng.uniform(0, 15, size=n)
        heading = rng.uniform(-np.pi, np.pi, size=n)
    dt = 0.1
    ids = [f"scene{offset + s:04d}" for s in range(num_scenes)] if scenario_ids is None else scenario_ids
    target_tracks = np.isin(track, list(targets))
    shape = (n, num_steps)
    state: dict[str, FloatArray] = {
        "x": start[:, :1] + np.cos(heading)[:, None] * speed[:, None] * dt * steps,
        "y": start[:, 1:] + np.sin(heading)[:, None] * speed[:, None] * dt * steps,
        "z": np.zeros(shape),
        "heading": np.broadcast_to(heading[:, None], shape),
        "vx": np.broadcast_to((np.cos(heading) * speed)[:, None], shape),
        "vy": np.broadcast_to((np.sin(heading) * speed)[:, None], shape),
    }
    if sizes is not None:
        for name, size in zip(("length", "width", "height"), sizes):
            state[name] = np.full(shape, size)
    agents = agents_table(
        [ids[int(s)] for s in scene],
        np.ones(shape, dtype=bool) if valid is None else valid,
        state,
        track_id=[str(100 + k) for k in track],
        object_type=[types[k % len(types)] for k in track],
        is_sdc=track == sdc,
        is_target=target_tracks,
    )
    lane_id, lane_points, lane_y = lane
    lane_xy = np.stack([np.arange(lane_points, dtype=np.float64), np.full(lane_points, lane_y)], axis=1)
    return {
        "scenarios": scenarios_table(
            ids,
            num_steps=num_steps,
            current_step=current_step,
            num_agents=tracks,
            num_polylines=1,
            sdc_track_id=None if sdc is None else str(100 + sdc),
            dt=dt,
        ),
        "agents": agents,
        "map": map_table(ids, [lane_xy] * num_scenes, polyline_id=[lane_id] * num_scenes),
    }


def tiny_scenes(
    num_scenes: int = 2, *, num_tracks: int = 3, num_steps: int = 5, current_step: int = 2, offset: int = 0
) -> Tables:
    """``num_scenes`` scenes of ``num_tracks`` straight-moving tracks and one 4-point lane each.

    Track ``k`` of scene ``s`` is at ``x = 10 s + k + step``, ``y = k``; track 1 misses step 0; track 0
    is the sdc, track 2 the target.

    Args:
        num_scenes: how many scenes (ids ``scene{offset + s:04d}``).
        num_tracks: tracks per scene.
        num_steps: steps per scene.
        current_step: every scene's current step.
        offset: the first scene's number (in ids and positions).
    """
    track = np.tile(np.arange(num_tracks), num_scenes)
    valid = np.ones((num_scenes * num_tracks, num_steps), dtype=bool)
    valid[track == 1, 0] = False
    return scene_tables(
        num_scenes,
        tracks=num_tracks,
        num_steps=num_steps,
        current_step=current_step,
        valid=valid,
        offset=offset,
    )


def scene_parts(tables: Mapping[str, pa.Table], parts: int) -> list[Tables]:
    """``tables`` cut into ``parts`` parts of consecutive scenarios, as even as they go.

    Args:
        tables: ``scenarios``, ``agents`` and ``map`` tables, rows grouped by scenario.
        parts: how many parts.
    """
    ids = np.asarray(tables["scenarios"].column("scenario_id").to_pylist(), dtype=object)
    bounds = np.linspace(0, len(ids), parts + 1).astype(int)
    columns = {
        name: np.asarray(table.column("scenario_id").to_pylist(), dtype=object)
        for name, table in tables.items()
    }
    out = []
    for k in range(parts):
        keep = ids[bounds[k] : bounds[k + 1]]
        out.append(
            {name: table.filter(pa.array(np.isin(columns[name], keep))) for name, table in tables.items()}
        )
    return out


def write_scenes(
    path: Path,
    parts: Iterable[Mapping[str, pa.Table]],
    *,
    source: str = "synthetic",
    stage: str = "test",
    config: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``parts`` (each a dict of tables) as a dataset directory ``path`` (parts ``part-00000``, ...).

    Args:
        path: the dataset directory to write.
        parts: the tables of each part, in order.
        source: the manifest's source.
        stage: the manifest's stage.
        config: the manifest's config (default empty).
    """
    writer = DatasetWriter(path, source=source, stage=stage, config=dict(config or {}))
    for k, tables in enumerate(parts):
        writer.write_part(part_name(k), dict(tables))
    writer.finalize()
    return path


def build_tiny_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """A ``build_part`` for stage tests: ``tiny_scenes(num_scenes, offset=offset)`` from ``task.options``.

    Args:
        task: the part; ``options`` give ``num_scenes`` and ``offset``; ``corrupt`` raises an InputError.
        skip_corrupt: unused (the stage's flag).
    """
    if task.options.get("corrupt"):
        raise InputError("bytes are not a scenario", file=task.inputs[0], record=3, offset=1234)
    return PartOutput(tables=tiny_scenes(task.options["num_scenes"], offset=task.options["offset"]))


def build_streamed_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """A streaming ``build_part``: ``batches`` batches of one tiny scene each, one drop per batch.

    Args:
        task: the part; ``options`` give ``batches``; ``fail_after`` raises an InputError at that batch.
        skip_corrupt: unused (the stage's flag).
    """
    output = PartOutput(tables={})

    def batches() -> Iterator[Tables]:
        for k in range(task.options["batches"]):
            if k == task.options.get("fail_after"):
                raise InputError("truncated record", file=task.inputs[0], record=k, offset=100 * k)
            output.drops.append({"scenario_id": f"scene{k:04d}", "reason": "a test drop"})
            yield tiny_scenes(1, offset=k)

    output.batches = batches()
    return output
