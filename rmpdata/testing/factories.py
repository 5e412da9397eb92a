"""Tiny hand-made tables in the common schema, for tests that need exact, readable values."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from rmpdata.dataset import schema


def tiny_scenes(
    num_scenes: int = 2, *, num_tracks: int = 3, num_steps: int = 5, current_step: int = 2, offset: int = 0
) -> dict[str, pa.Table]:
    """``num_scenes`` scenes of ``num_tracks`` straight-moving tracks and one 4-point lane each.

    Track ``k`` of scene ``s`` is at ``x = 10 s + k + step``, ``y = k``; track 1 misses step 0.
    """
    scenario_ids = [f"scene{offset + s:04d}" for s in range(num_scenes)]
    steps = np.tile(np.arange(num_steps), num_scenes * num_tracks)
    track = np.tile(np.repeat(np.arange(num_tracks), num_steps), num_scenes)
    scene = np.repeat(np.arange(num_scenes), num_tracks * num_steps)
    valid = ~((track == 1) & (steps == 0))
    x = np.where(valid, 10.0 * (scene + offset) + track + steps, np.nan)
    y = np.where(valid, track.astype(float), np.nan)
    n = len(steps)
    agents = pa.table(
        {
            "scenario_id": pa.array([scenario_ids[i] for i in scene]),
            "track_id": pa.array([str(100 + t) for t in track]),
            "track_index": pa.array(track, pa.int32()),
            "step": pa.array(steps, pa.int32()),
            "valid": pa.array(valid),
            "x": pa.array(x, from_pandas=True),
            "y": pa.array(y, from_pandas=True),
            "z": pa.array(np.where(valid, 0.0, np.nan), from_pandas=True),
            "heading": pa.array(np.where(valid, 0.0, np.nan).astype(np.float32), from_pandas=True),
            "vx": pa.array(np.where(valid, 10.0, np.nan).astype(np.float32), from_pandas=True),
            "vy": pa.array(np.where(valid, 0.0, np.nan).astype(np.float32), from_pandas=True),
            "object_type": pa.array(["vehicle"] * n),
            "is_sdc": pa.array(track == 0),
            "is_target": pa.array(track == 2),
            "is_scored": pa.array(track == 2),
            "is_interest": pa.array(np.zeros(n, bool)),
        }
    )
    points = 4
    map_table = pa.table(
        {
            "scenario_id": pa.array([sid for sid in scenario_ids for _ in range(points)]),
            "polyline_id": pa.array(["7"] * points * num_scenes),
            "polyline_index": pa.array(np.zeros(points * num_scenes), pa.int32()),
            "point_index": pa.array(np.tile(np.arange(points), num_scenes), pa.int32()),
            "x": pa.array(np.tile(np.arange(points, dtype=float), num_scenes)),
            "y": pa.array(np.full(points * num_scenes, -2.0)),
            "polyline_type": pa.array(["lane_center"] * points * num_scenes),
        }
    )
    scenarios = pa.table(
        {
            "scenario_id": pa.array(scenario_ids),
            "source": pa.array(["synthetic"] * num_scenes),
            "num_steps": pa.array([num_steps] * num_scenes, pa.int32()),
            "current_step": pa.array([current_step] * num_scenes, pa.int32()),
            "dt": pa.array([0.1] * num_scenes),
            "timestamps_s": pa.array(
                [[0.1 * i for i in range(num_steps)]] * num_scenes, pa.list_(pa.float64())
            ),
            "sdc_track_id": pa.array(["100"] * num_scenes),
            "num_agents": pa.array([num_tracks] * num_scenes, pa.int32()),
            "num_polylines": pa.array([1] * num_scenes, pa.int32()),
        }
    )
    return {
        "scenarios": schema.conform(scenarios, "scenarios"),
        "agents": schema.conform(agents, "agents"),
        "map": schema.conform(map_table, "map"),
    }


def build_tiny_part(task, skip_corrupt: bool):
    """A ``build_part`` for stage tests: ``options`` give ``offset`` and ``num_scenes``; ``corrupt`` fails."""
    from rmpdata.engine.stage import PartOutput
    from rmpdata.errors import InputError

    if task.options.get("corrupt"):
        raise InputError("bytes are not a scenario", file=task.inputs[0], record=3, offset=1234)
    return PartOutput(tables=tiny_scenes(task.options["num_scenes"], offset=task.options["offset"]))


def build_streamed_part(task, skip_corrupt: bool):
    """A streaming ``build_part``: ``options`` give ``batches`` of 1 scene; ``fail_after`` raises mid-stream."""
    from rmpdata.engine.stage import PartOutput
    from rmpdata.errors import InputError

    output = PartOutput(tables={})

    def batches():
        for k in range(task.options["batches"]):
            if k == task.options.get("fail_after"):
                raise InputError("truncated record", file=task.inputs[0], record=k, offset=100 * k)
            output.drops.append({"scenario_id": f"scene{k:04d}", "reason": "a test drop"})
            yield tiny_scenes(1, offset=k)

    output.batches = batches()
    return output
