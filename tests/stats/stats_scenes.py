"""Hand-made scenes with known observation patterns, written as real dataset directories."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from rmpdata.dataset import schema
from rmpdata.testing.factories import agents_table, scenarios_table, write_scenes


@dataclass(frozen=True)
class Track:
    """One track: ``pattern`` has one character per step, ``1`` observed and ``0`` not."""

    pattern: str
    object_type: str = "vehicle"
    is_target: bool = False
    is_scored: bool = False
    is_sdc: bool = False


@dataclass(frozen=True)
class HandScene:
    scenario_id: str
    current_step: int
    tracks: Sequence[Track] = field(default_factory=tuple)
    source: str = "synthetic"
    split: str = "val"


def scene_tables(scenes: Sequence[HandScene]) -> dict[str, pa.Table]:
    """Scenarios, agents and (empty) map tables of ``scenes`` in the common schema's row order.

    Track ``k`` is ``t{k}``, at ``x = step``, ``y = 0`` where its pattern says observed.
    """
    agents = []
    for scene in scenes:
        if not scene.tracks:
            continue
        valid = np.array([[c == "1" for c in t.pattern] for t in scene.tracks], dtype=bool)
        steps = np.broadcast_to(np.arange(valid.shape[1], dtype=np.float64), valid.shape)
        agents.append(
            agents_table(
                scene.scenario_id,
                valid,
                {"x": steps, "y": np.zeros(valid.shape)},
                object_type=[t.object_type for t in scene.tracks],
                is_sdc=np.array([t.is_sdc for t in scene.tracks]),
                is_target=np.array([t.is_target for t in scene.tracks]),
                is_scored=np.array([t.is_scored for t in scene.tracks]),
            )
        )
    scenarios = scenarios_table(
        [scene.scenario_id for scene in scenes],
        num_steps=[_num_steps(scene) for scene in scenes],
        current_step=[scene.current_step for scene in scenes],
        num_agents=[len(scene.tracks) for scene in scenes],
        source=[scene.source for scene in scenes],
        split=[scene.split for scene in scenes],
        sdc_track_id=[next((f"t{i}" for i, t in enumerate(s.tracks) if t.is_sdc), None) for s in scenes],
    )
    return {
        "scenarios": scenarios,
        "agents": pa.concat_tables(agents) if agents else schema.empty_table("agents"),
        "map": schema.empty_table("map"),
    }


def _num_steps(scene: HandScene) -> int:
    """Steps of ``scene``: its patterns' length (they must agree), or up to the current step without tracks."""
    lengths = {len(t.pattern) for t in scene.tracks}
    assert len(lengths) <= 1, f"{scene.scenario_id}: patterns of different lengths"
    return lengths.pop() if lengths else scene.current_step + 1


def write_hand_dataset(
    path: Path, parts: Sequence[Sequence[HandScene]], *, source: str = "synthetic"
) -> Path:
    """Write ``parts`` (each a list of scenes) as a dataset directory at ``path``."""
    return write_scenes(path, [scene_tables(scenes) for scenes in parts], source=source, stage="handmade")


def random_patterns(rng: np.random.Generator, num_tracks: int, num_steps: int, p: float) -> list[str]:
    """Random validity patterns with observed probability ``p`` per step."""
    grid = rng.random((num_tracks, num_steps)) < p
    return ["".join("1" if v else "0" for v in row) for row in grid]


def reference(pattern: str, current_step: int) -> dict:
    """Straightforward per-track figures, the definition written out step by step."""
    history = [c == "1" for c in pattern[: current_step + 1]]
    future = [c == "1" for c in pattern[current_step + 1 :]]
    observed = [s for s, v in enumerate(history) if v]
    gaps: list[int] = []
    if observed:
        run = 0
        for step in range(observed[0], observed[-1] + 1):
            if history[step]:
                if run:
                    gaps.append(run)
                run = 0
            else:
                run += 1
    return {
        "history_steps": current_step + 1,
        "history_observed": len(observed),
        "observed_fraction": len(observed) / (current_step + 1),
        "complete_history": len(observed) == current_step + 1,
        "observed_at_current": history[-1],
        "first_observed_step": observed[0] if observed else None,
        "last_observed_step": observed[-1] if observed else None,
        "num_gaps": len(gaps),
        "gap_steps": sum(gaps),
        "longest_gap": max(gaps, default=0),
        "gap_lengths": sorted(gaps),
        "future_steps": len(future),
        "future_observed": sum(future),
        "future_observed_fraction": (sum(future) / len(future)) if future else None,
    }


def write_synthetic(path: Path, *, num_scenes: int, seed: int, scenes_per_part: int) -> Path:
    """Synthetic WOMD-sized scenes (:func:`rmpdata.synthetic.generate_scenes`) as a dataset at ``path``."""
    from rmpdata.synthetic import generate_scenes

    starts = range(0, num_scenes, scenes_per_part)
    parts = (
        generate_scenes(min(scenes_per_part, num_scenes - start), seed=seed, start_index=start)
        for start in starts
    )
    return write_scenes(path, parts, stage="synthetic", config={"seed": seed})
