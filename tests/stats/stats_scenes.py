"""Hand-made scenes with known observation patterns, written as real dataset directories."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from rmpdata.dataset import DatasetWriter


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
    """Scenarios, agents and (empty) map tables of ``scenes`` in the common schema's row order."""
    scen_rows = []
    cols: dict[str, list] = {
        k: []
        for k in (
            "scenario_id",
            "track_id",
            "track_index",
            "step",
            "valid",
            "x",
            "y",
            "object_type",
            "is_sdc",
            "is_target",
            "is_scored",
            "is_interest",
        )
    }
    for scene in scenes:
        num_steps = len(scene.tracks[0].pattern) if scene.tracks else scene.current_step + 1
        sdc = next((f"t{i}" for i, t in enumerate(scene.tracks) if t.is_sdc), None)
        scen_rows.append(
            {
                "scenario_id": scene.scenario_id,
                "source": scene.source,
                "split": scene.split,
                "city": None,
                "num_steps": num_steps,
                "current_step": scene.current_step,
                "dt": 0.1,
                "timestamps_s": [0.1 * s for s in range(num_steps)],
                "sdc_track_id": sdc,
                "num_agents": len(scene.tracks),
                "num_polylines": 0,
            }
        )
        for index, track in enumerate(scene.tracks):
            assert len(track.pattern) == num_steps
            for step, char in enumerate(track.pattern):
                valid = char == "1"
                cols["scenario_id"].append(scene.scenario_id)
                cols["track_id"].append(f"t{index}")
                cols["track_index"].append(index)
                cols["step"].append(step)
                cols["valid"].append(valid)
                cols["x"].append(float(step) if valid else None)
                cols["y"].append(0.0 if valid else None)
                cols["object_type"].append(track.object_type)
                cols["is_sdc"].append(track.is_sdc)
                cols["is_target"].append(track.is_target)
                cols["is_scored"].append(track.is_scored)
                cols["is_interest"].append(False)
    from rmpdata.dataset import schema

    scenarios = schema.conform(pa.Table.from_pylist(scen_rows), "scenarios")
    agents = schema.conform(pa.table(cols), "agents")
    return {"scenarios": scenarios, "agents": agents, "map": schema.empty_table("map")}


def write_hand_dataset(
    path: Path, parts: Sequence[Sequence[HandScene]], *, source: str = "synthetic"
) -> Path:
    """Write ``parts`` (each a list of scenes) as a dataset directory at ``path``."""
    writer = DatasetWriter(path, source=source, stage="handmade", config={})
    for index, scenes in enumerate(parts):
        writer.write_part(f"part-{index:05d}", scene_tables(scenes))
    writer.finalize()
    return path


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

    writer = DatasetWriter(path, source="synthetic", stage="synthetic", config={"seed": seed})
    for k, start in enumerate(range(0, num_scenes, scenes_per_part)):
        count = min(scenes_per_part, num_scenes - start)
        writer.write_part(f"part-{k:05d}", generate_scenes(count, seed=seed, start_index=start))
    writer.finalize()
    return path
