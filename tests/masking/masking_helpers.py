"""Fast hand-built scenes for masking tests: dense agent grids with known validity, written as datasets."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rmpdata.testing.factories import scene_parts, scene_tables, write_scenes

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
    return scene_tables(
        num_scenes,
        tracks=tracks,
        num_steps=num_steps,
        current_step=current_step,
        valid=valid,
        seed=seed,
        types=TYPES,
        targets=range(1, targets + 1),
        scenario_ids=[f"{prefix}{seed}-{i:05d}" for i in range(num_scenes)],
        sizes=(4.5, 2.0, 1.6),
        lane=("1", 3, 0.0),
    )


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
    pieces = [tables] if parts == 1 else scene_parts(tables, parts)  # one part: any tables
    return write_scenes(path, pieces, stage="synthetic", config={"test": True})


def tampered_copy(source: Path, copy: Path, part: str, change: Callable[[pa.Table], pa.Table]) -> Path:
    """Copy the dataset ``source`` to ``copy`` and rewrite the agents file of ``part`` with ``change``.

    The manifest is copied unchanged, so its checksums no longer match the rewritten file.
    """
    shutil.copytree(source, copy)
    agents_file = copy / "agents" / f"{part}.parquet"
    pq.write_table(change(pq.read_table(agents_file)), agents_file)
    return copy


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
