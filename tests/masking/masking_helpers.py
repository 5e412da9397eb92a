"""Fast hand-built scenes for masking tests: dense agent grids with known validity, written as datasets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from rmpdata.dataset import DatasetWriter, part_name
from rmpdata.dataset.schema import conform

TYPES = ("vehicle", "pedestrian", "cyclist")


def make_tables(
    num_scenes: int,
    *,
    tracks: int = 10,
    num_steps: int = 20,
    current_step: int = 10,
    seed: int = 0,
    prefix: str = "s",
    valid: np.ndarray | None = None,
    targets: int = 2,
) -> dict[str, pa.Table]:
    """Scenes of ``tracks`` agents each moving in a straight line; all steps valid unless ``valid``.

    Track 0 is the sdc; tracks 1..targets are targets (and scored); types cycle over ``TYPES``.

    Args:
        valid: optional (num_scenes * tracks, num_steps) bool validity.
    """
    rng = np.random.default_rng(seed)
    n = num_scenes * tracks
    t = num_steps
    scenario_ids = [f"{prefix}{seed}-{i:05d}" for i in range(num_scenes)]
    track_in_scene = np.tile(np.arange(tracks), num_scenes)
    if valid is None:
        valid = np.ones((n, t), dtype=bool)
    start = rng.uniform(-500, 500, size=(n, 2))
    speed = rng.uniform(0, 15, size=n)
    heading = rng.uniform(-np.pi, np.pi, size=n)
    steps = np.arange(t)
    x = start[:, :1] + np.cos(heading)[:, None] * speed[:, None] * 0.1 * steps
    y = start[:, 1:] + np.sin(heading)[:, None] * speed[:, None] * 0.1 * steps
    flat_valid = valid.ravel()

    def masked(values: np.ndarray, dtype) -> pa.Array:
        return pa.array(values.ravel().astype(dtype), mask=~flat_valid)

    types = np.array(TYPES)[track_in_scene % len(TYPES)]
    is_target = (track_in_scene >= 1) & (track_in_scene <= targets)
    agents = pa.table(
        {
            "scenario_id": pa.array(np.repeat(np.array(scenario_ids), tracks * t)),
            "track_id": pa.array(np.repeat((track_in_scene + 100).astype(str), t)),
            "track_index": pa.array(np.repeat(track_in_scene, t).astype(np.int32)),
            "step": pa.array(np.tile(steps, n).astype(np.int32)),
            "valid": pa.array(flat_valid),
            "x": masked(x, np.float64),
            "y": masked(y, np.float64),
            "z": masked(np.zeros((n, t)), np.float64),
            "heading": masked(np.repeat(heading[:, None], t, axis=1), np.float32),
            "vx": masked(np.repeat((np.cos(heading) * speed)[:, None], t, axis=1), np.float32),
            "vy": masked(np.repeat((np.sin(heading) * speed)[:, None], t, axis=1), np.float32),
            "length": masked(np.full((n, t), 4.5), np.float32),
            "width": masked(np.full((n, t), 2.0), np.float32),
            "height": masked(np.full((n, t), 1.6), np.float32),
            "object_type": pa.array(np.repeat(types, t)),
            "is_sdc": pa.array(np.repeat(track_in_scene == 0, t)),
            "is_target": pa.array(np.repeat(is_target, t)),
            "is_scored": pa.array(np.repeat(is_target, t)),
            "is_interest": pa.array(np.zeros(n * t, dtype=bool)),
        }
    )
    scenarios = pa.table(
        {
            "scenario_id": pa.array(scenario_ids),
            "source": pa.array(["synthetic"] * num_scenes),
            "num_steps": pa.array([t] * num_scenes, pa.int32()),
            "current_step": pa.array([current_step] * num_scenes, pa.int32()),
            "dt": pa.array([0.1] * num_scenes),
            "timestamps_s": pa.array([list(np.arange(t) * 0.1)] * num_scenes, pa.list_(pa.float64())),
            "sdc_track_id": pa.array(["100"] * num_scenes),
            "num_agents": pa.array([tracks] * num_scenes, pa.int32()),
            "num_polylines": pa.array([1] * num_scenes, pa.int32()),
        }
    )
    points = 3
    map_table = pa.table(
        {
            "scenario_id": pa.array(np.repeat(np.array(scenario_ids), points)),
            "polyline_id": pa.array(["1"] * points * num_scenes),
            "polyline_index": pa.array(np.zeros(points * num_scenes, np.int32)),
            "point_index": pa.array(np.tile(np.arange(points, dtype=np.int32), num_scenes)),
            "x": pa.array(np.tile(np.arange(points, dtype=float), num_scenes)),
            "y": pa.array(np.zeros(points * num_scenes)),
            "polyline_type": pa.array(["lane_center"] * points * num_scenes),
        }
    )
    return {
        "scenarios": conform(scenarios, "scenarios"),
        "agents": conform(agents, "agents"),
        "map": conform(map_table, "map"),
    }


def slice_scenes(tables: dict[str, pa.Table], start: int, stop: int) -> dict[str, pa.Table]:
    """Scenes ``start:stop`` of tables made by :func:`make_tables` (uniform tracks and steps)."""
    scen = tables["scenarios"]
    per_agents = tables["agents"].num_rows // scen.num_rows
    per_map = tables["map"].num_rows // scen.num_rows
    return {
        "scenarios": scen.slice(start, stop - start),
        "agents": tables["agents"].slice(start * per_agents, (stop - start) * per_agents),
        "map": tables["map"].slice(start * per_map, (stop - start) * per_map),
    }


def write_dataset(path: Path, tables: dict[str, pa.Table], *, parts: int = 1) -> Path:
    """Write ``tables`` as a dataset of ``parts`` parts (scenes split evenly)."""
    writer = DatasetWriter(path, source="synthetic", stage="synthetic", config={"test": True})
    if parts == 1:  # any tables, also scenes of different sizes
        writer.write_part(part_name(0), tables)
        writer.finalize()
        return path
    count = tables["scenarios"].num_rows
    bounds = np.linspace(0, count, parts + 1).astype(int)
    for k in range(parts):
        writer.write_part(part_name(k), slice_scenes(tables, int(bounds[k]), int(bounds[k + 1])))
    writer.finalize()
    return path


def imperfect_validity(
    num_tracks: int, num_steps: int, current_step: int, seed: int, *, p_late: float = 0.5
) -> np.ndarray:
    """Validity with late starts and Markov on/off gaps in the history, always observed at the current step."""
    rng = np.random.default_rng(seed)
    h = current_step + 1
    valid = np.ones((num_tracks, num_steps), dtype=bool)
    late = rng.random(num_tracks) < p_late
    first = np.where(late, rng.integers(0, h, size=num_tracks), 0)
    state = np.ones(num_tracks, dtype=bool)
    for step in range(h):
        flip = rng.random(num_tracks)
        state = np.where(state, flip >= 0.12, flip < 0.5)
        valid[:, step] = state & (step >= first)
    valid[np.arange(num_tracks), first] = True
    valid[:, current_step] = True
    return valid


def ks_statistic(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: the largest gap between the empirical CDFs."""
    grid = np.union1d(a, b)
    cdf_a = np.searchsorted(np.sort(a), grid, side="right") / a.size
    cdf_b = np.searchsorted(np.sort(b), grid, side="right") / b.size
    return float(np.max(np.abs(cdf_a - cdf_b)))
