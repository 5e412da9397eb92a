"""Deterministic synthetic ground truth and predictions for metric tests and benchmarks.

Tracks move on constant-speed, constant-yaw-rate arcs evaluated in closed form at just the steps a
metric needs, so a Waymo-validation-sized set (44,097 scenarios) is generated batch by batch without
holding 91-step grids of every track. Scenes are dense enough that boxes overlap now and then, some
states are invalid (late appearance, early disappearance, dropped steps), and the six predicted modes
range from close to the truth to far off, so every branch of the metrics is exercised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from rmpdata.arrays import AnyArray, BoolArray, FloatArray, Int8Array, IntArray
from rmpdata.dataset import schema
from rmpdata.geometry import index_within_groups
from rmpdata.metrics.waymo import (
    TYPE_CYCLIST,
    TYPE_OTHER,
    TYPE_PEDESTRIAN,
    TYPE_VEHICLE,
    WaymoGroundTruth,
    WaymoMetricsConfig,
    WaymoPredictionBatch,
    classify_trajectories,
)
from rmpdata.testing.factories import agents_table, scenarios_table

_TYPE_NAMES = {
    TYPE_VEHICLE: "vehicle",
    TYPE_PEDESTRIAN: "pedestrian",
    TYPE_CYCLIST: "cyclist",
    TYPE_OTHER: "other",
}
_DIMS = {
    TYPE_VEHICLE: (4.6, 2.0),
    TYPE_PEDESTRIAN: (0.8, 0.8),
    TYPE_CYCLIST: (1.9, 0.8),
    TYPE_OTHER: (1.5, 1.5),
}
_SPEED = {TYPE_VEHICLE: 14.0, TYPE_PEDESTRIAN: 2.0, TYPE_CYCLIST: 6.0, TYPE_OTHER: 3.0}


@dataclass(frozen=True)
class SyntheticScenes:
    """Per-track parameters of a synthetic batch (closed-form motion) and the predictions' layout.

    Attributes: all per track (N,) unless noted: scenario_index, object_type (Waymo enum), x0, y0,
    heading0, speed, yaw_rate, length, width, first_step, last_step (valid range), drop_seed;
    target_rows (A,) rows of the predicted tracks; num_scenarios; num_steps; current_step; dt.
    """

    scenario_index: IntArray
    object_type: Int8Array
    x0: FloatArray
    y0: FloatArray
    heading0: FloatArray
    speed: FloatArray
    yaw_rate: FloatArray
    length: FloatArray
    width: FloatArray
    first_step: IntArray
    last_step: IntArray
    drop_seed: IntArray
    target_rows: IntArray
    num_scenarios: int
    num_steps: int = 91
    current_step: int = 10
    dt: float = 0.1

    @property
    def num_tracks(self) -> int:
        """N, the tracks of every scenario together."""
        return int(self.x0.shape[0])

    def states(self, steps: IntArray, rows: IntArray | None = None) -> dict[str, AnyArray]:
        """Ground-truth states of ``rows`` (default all) at ``steps``: arrays (n, len(steps))."""
        rows = np.arange(self.num_tracks) if rows is None else rows
        steps = np.asarray(steps, dtype=np.int64)
        t = (steps[None, :] - self.current_step) * self.dt
        h0, w, v = self.heading0[rows, None], self.yaw_rate[rows, None], self.speed[rows, None]
        heading = h0 + w * t
        small = np.abs(w) < 1e-6
        w_safe = np.where(small, 1.0, w)
        x = np.where(small, v * t * np.cos(h0), v * (np.sin(heading) - np.sin(h0)) / w_safe)
        y = np.where(small, v * t * np.sin(h0), v * (np.cos(h0) - np.cos(heading)) / w_safe)
        # Dropped steps: a hash of (track seed, step) keeps them the same whichever steps are asked.
        drop = ((self.drop_seed[rows, None] * 2654435761 + steps[None, :] * 40503) % 1000) < 20
        valid = (steps[None, :] >= self.first_step[rows, None]) & (
            steps[None, :] <= self.last_step[rows, None]
        )
        valid &= ~drop | (steps[None, :] == self.current_step) & self.is_target[rows, None]
        return {
            "valid": valid,
            "x": self.x0[rows, None] + x,
            "y": self.y0[rows, None] + y,
            "heading": np.mod(heading + np.pi, 2 * np.pi) - np.pi,
            "vx": v * np.cos(heading),
            "vy": v * np.sin(heading),
            "length": np.broadcast_to(self.length[rows, None], valid.shape),
            "width": np.broadcast_to(self.width[rows, None], valid.shape),
        }

    @property
    def is_target(self) -> BoolArray:
        """(N,) bool: the tracks at ``target_rows``, the ones with predictions."""
        out = np.zeros(self.num_tracks, dtype=bool)
        out[self.target_rows] = True
        return out


def synthetic_scenes(
    num_scenarios: int,
    seed: int,
    *,
    max_targets: int = 8,
    tracks_per_scenario: tuple[int, int] = (16, 96),
    num_steps: int = 91,
    current_step: int = 10,
) -> SyntheticScenes:
    """Random scenes: ``num_scenarios`` with 1..``max_targets`` targets among the tracks.

    Defaults are WOMD's timing (91 steps, current step 10); AV2 is 110/49, AV1 50/19.
    """
    rng = np.random.default_rng(seed)
    counts = rng.integers(tracks_per_scenario[0], tracks_per_scenario[1] + 1, num_scenarios)
    targets = np.minimum(rng.integers(1, max_targets + 1, num_scenarios), counts)
    n = int(counts.sum())
    scenario_index = np.repeat(np.arange(num_scenarios), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    local = np.arange(n) - start
    is_target = local < np.repeat(targets, counts)
    object_type = rng.choice(
        np.array([TYPE_VEHICLE, TYPE_PEDESTRIAN, TYPE_CYCLIST, TYPE_OTHER]), n, p=[0.7, 0.18, 0.07, 0.05]
    )
    object_type[is_target] = rng.choice(
        np.array([TYPE_VEHICLE, TYPE_PEDESTRIAN, TYPE_CYCLIST]), int(is_target.sum()), p=[0.6, 0.25, 0.15]
    )
    dims = np.array([_DIMS[int(t)] for t in (TYPE_VEHICLE, TYPE_PEDESTRIAN, TYPE_CYCLIST, TYPE_OTHER)])
    type_slot = np.searchsorted(
        np.array([TYPE_VEHICLE, TYPE_PEDESTRIAN, TYPE_CYCLIST, TYPE_OTHER]), object_type
    )
    scale = rng.uniform(0.85, 1.15, n)
    length = dims[type_slot, 0] * scale
    width = dims[type_slot, 1] * scale
    top_speed = np.array([_SPEED[int(t)] for t in (TYPE_VEHICLE, TYPE_PEDESTRIAN, TYPE_CYCLIST, TYPE_OTHER)])[
        type_slot
    ]
    speed = rng.uniform(0.0, 1.0, n) ** 0.7 * top_speed
    speed[rng.random(n) < 0.2] = 0.0  # parked / waiting
    yaw_rate = rng.normal(0.0, 0.12, n)
    turning = rng.random(n) < 0.15
    yaw_rate[turning] = rng.choice([-1, 1], int(turning.sum())) * rng.uniform(0.2, 0.45, int(turning.sum()))
    half_box = np.repeat(9.0 * np.sqrt(counts), counts)
    x0 = rng.uniform(-1, 1, n) * half_box + np.repeat(rng.uniform(-5e3, 5e3, num_scenarios), counts)
    y0 = rng.uniform(-1, 1, n) * half_box + np.repeat(rng.uniform(-5e3, 5e3, num_scenarios), counts)
    heading0 = rng.uniform(-np.pi, np.pi, n)
    last = num_steps - 1
    first_step = np.where(rng.random(n) < 0.15, rng.integers(0, max(1, last - 30), n), 0)
    last_step = np.where(rng.random(n) < 0.15, rng.integers(current_step + 1, num_steps, n), last)
    first_step[is_target] = np.minimum(first_step[is_target], current_step)
    last_step = np.maximum(last_step, first_step)
    last_step[is_target] = np.maximum(last_step[is_target], current_step + 1)
    return SyntheticScenes(
        scenario_index=scenario_index.astype(np.int64),
        object_type=object_type.astype(np.int8),
        x0=x0,
        y0=y0,
        heading0=heading0,
        speed=speed,
        yaw_rate=yaw_rate,
        length=length,
        width=width,
        first_step=first_step.astype(np.int64),
        last_step=last_step.astype(np.int64),
        drop_seed=rng.integers(0, 1 << 30, n),
        target_rows=np.flatnonzero(is_target),
        num_scenarios=num_scenarios,
        num_steps=num_steps,
        current_step=current_step,
    )


def waymo_ground_truth_from_scenes(scenes: SyntheticScenes, config: WaymoMetricsConfig) -> WaymoGroundTruth:
    """The :class:`WaymoGroundTruth` of synthetic scenes (classifying the targets' whole futures)."""
    steps = np.concatenate(([config.current_step], config.prediction_track_steps()))
    s = scenes.states(steps)
    valid = s["valid"]
    trajectory_type = np.full(scenes.num_tracks, -1, dtype=np.int8)
    rows = scenes.target_rows
    fut = scenes.states(np.arange(config.current_step, config.num_track_steps), rows)
    trajectory_type[rows] = classify_trajectories(
        fut["valid"],
        np.stack([fut["x"], fut["y"]], axis=-1),
        fut["heading"],
        np.stack([fut["vx"], fut["vy"]], axis=-1),
        start_step=0,
        version=config.trajectory_types,
    )
    speed = np.where(
        valid[:, 0], np.hypot(s["vx"][:, 0].astype(np.float32), s["vy"][:, 0].astype(np.float32)), 0.0
    )
    return WaymoGroundTruth(
        scenario_index=scenes.scenario_index,
        valid=valid,
        xy=np.stack([s["x"], s["y"]], axis=-1),
        heading=s["heading"],
        length=np.where(valid, s["length"], 0.0),
        width=np.where(valid, s["width"], 0.0),
        speed=speed,
        object_type=scenes.object_type,
        trajectory_type=trajectory_type,
    )


def synthetic_predictions(
    scenes: SyntheticScenes, seed: int, *, num_modes: int = 6, steps: IntArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Predicted modes of every target: truth plus mode-dependent drift and noise.

    Args:
        scenes: the synthetic scenes whose targets are predicted.
        seed: seed of the drift and noise.
        num_modes: modes per target.
        steps: track steps of the predicted points (default the Waymo ones, 15..90 every 5).

    Returns:
        xy (A, num_modes, P, 2) m and confidence (A, num_modes).
    """
    rng = np.random.default_rng(seed)
    steps = np.arange(15, 91, 5) if steps is None else np.asarray(steps)
    rows = scenes.target_rows
    truth = scenes.states(steps, rows)
    num_targets, num_points = truth["x"].shape
    t = (steps - scenes.current_step) * scenes.dt
    # Mode k drifts along and across the true heading at its own rate; mode 0 stays close.
    drift_rate = (
        rng.normal(0.0, 1.0, (num_targets, num_modes, 2)) * np.linspace(0.3, 2.5, num_modes)[None, :, None]
    )
    noise = rng.normal(0.0, 0.15, (num_targets, num_modes, num_points, 2))
    h = truth["heading"][:, None, :]
    lon = drift_rate[..., 0:1] * t[None, None, :] + noise[..., 0]
    lat = drift_rate[..., 1:2] * t[None, None, :] + noise[..., 1]
    x = truth["x"][:, None, :] + lon * np.cos(h) - lat * np.sin(h)
    y = truth["y"][:, None, :] + lon * np.sin(h) + lat * np.cos(h)
    confidence = rng.dirichlet(np.ones(num_modes), num_targets)
    return np.stack([x, y], axis=-1), confidence


def synthetic_waymo_batch(
    num_scenarios: int, seed: int, config: WaymoMetricsConfig | None = None, **scene_options: object
) -> tuple[WaymoGroundTruth, WaymoPredictionBatch]:
    """A ready-to-score synthetic batch (ground truth and 6-mode predictions)."""
    config = config or WaymoMetricsConfig()
    scenes = synthetic_scenes(num_scenarios, seed, **scene_options)  # type: ignore[arg-type]
    gt = waymo_ground_truth_from_scenes(scenes, config)
    xy, confidence = synthetic_predictions(scenes, seed + 1, steps=config.prediction_track_steps())
    preds = WaymoPredictionBatch(
        track=scenes.target_rows,
        xy=xy,
        confidence=confidence,
        mode_valid=np.ones(confidence.shape, dtype=bool),
    )
    return gt, preds


def scenes_to_tables(
    scenes: SyntheticScenes, *, source: str = "womd", prefix: str = "s"
) -> dict[str, pa.Table]:
    """``scenarios`` and ``agents`` tables (common schema, every step) and an empty map of synthetic scenes.

    Args:
        scenes: the synthetic scenes.
        source: the scenarios' source name.
        prefix: scenario ids are ``{prefix}000000``, ``{prefix}000001``, ...
    """
    s = scenes.states(np.arange(scenes.num_steps))
    ids = _scenario_ids(scenes, prefix)
    counts, _, track_ids = _track_numbering(scenes)
    agents = agents_table(
        ids[scenes.scenario_index].tolist(),
        s["valid"],
        {
            **{name: s[name] for name in ("x", "y", "heading", "vx", "vy", "length", "width")},
            "z": np.zeros(s["valid"].shape),
            "height": np.full(s["valid"].shape, 1.5),
        },
        track_id=track_ids.tolist(),
        object_type=[_TYPE_NAMES[int(x)] for x in scenes.object_type],
        is_target=scenes.is_target,
    )
    scenarios = scenarios_table(
        ids.tolist(),
        num_steps=scenes.num_steps,
        current_step=scenes.current_step,
        num_agents=counts.tolist(),
        source=source,
        dt=scenes.dt,
    )
    return {"scenarios": scenarios, "agents": agents, "map": schema.empty_table("map")}


def _scenario_ids(scenes: SyntheticScenes, prefix: str) -> AnyArray:
    """(S,) object array of str: ``{prefix}000000``, ``{prefix}000001``, ..."""
    return np.array([f"{prefix}{i:06d}" for i in range(scenes.num_scenarios)], dtype=object)


def _track_numbering(scenes: SyntheticScenes) -> tuple[IntArray, IntArray, AnyArray]:
    """Tracks per scenario (S,), each track's index in its scenario (N,) and its id ``1000 + index`` (N,)."""
    counts = np.bincount(scenes.scenario_index, minlength=scenes.num_scenarios)
    local = index_within_groups(counts)
    return counts, local, (1000 + local).astype(str).astype(object)


def scene_track_keys(scenes: SyntheticScenes, *, prefix: str = "s") -> tuple[AnyArray, AnyArray]:
    """(scenario_id, track_id) of every target, matching :func:`scenes_to_tables`."""
    rows = scenes.target_rows
    return _scenario_ids(scenes, prefix)[scenes.scenario_index[rows]], _track_numbering(scenes)[2][rows]
