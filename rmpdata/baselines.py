"""A physics baseline predictor: constant speed and turn rate from each agent's last observed state.

It reads only what is *observed* (``valid`` and the state columns), so on a split it predicts from the
corrupted history exactly as a deployed model would. It is the yardstick the demo scores with the official
metrics, and a sanity floor for learned models.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import BoolArray, Float32Array, FloatArray, IntArray
from rmpdata.dataset import Dataset, open_dataset
from rmpdata.dataset.grid import AgentGrid, agent_grid
from rmpdata.metrics.predictions import predictions_table


@dataclass(frozen=True)
class ConstantTurnRateModes:
    """The modes of the baseline: (speed factor, turn rate in rad/s, probability), K = len(modes)."""

    modes: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.0, 0.40),
        (0.6, 0.0, 0.15),
        (1.25, 0.0, 0.15),
        (1.0, 0.25, 0.10),
        (1.0, -0.25, 0.10),
        (0.15, 0.0, 0.10),
    )
    #: Below this speed (m/s) the heading column, not the velocity direction, gives the direction.
    min_speed_for_direction: float = 0.5


def constant_turn_rate_rollout(
    position: FloatArray,
    velocity: FloatArray | Float32Array,
    heading: FloatArray | Float32Array,
    horizon_s: FloatArray,
    config: ConstantTurnRateModes = ConstantTurnRateModes(),
) -> FloatArray:
    """Roll every agent forward under each mode.

    Args:
        position: (A, 2) float64 m, the last observed position.
        velocity: (A, 2) m/s, the last observed velocity (float32, the grid's precision, or float64).
        heading: (A,) rad (float32 or float64), the last observed heading (used when the agent is nearly still).
        horizon_s: (A, T) float64 seconds from each agent's last observation to each predicted point.
        config: the modes (speed scale, turn rate, probability of each) and the still-agent threshold.

    Returns:
        (A, K, T, 2) float64 predicted positions, m.
    """
    speed = np.hypot(velocity[:, 0], velocity[:, 1])
    direction = np.where(
        speed > config.min_speed_for_direction, np.arctan2(velocity[:, 1], velocity[:, 0]), heading
    )
    modes = np.asarray([(s, w) for s, w, _ in config.modes])  # (K, 2)
    v = speed[:, None, None] * modes[None, :, 0, None]  # (A, K, 1)
    w = np.broadcast_to(modes[None, :, 1, None], v.shape)
    t = horizon_s[:, None, :]  # (A, 1, T)
    h0 = direction[:, None, None]
    turning = np.abs(w) > 1e-9
    safe_w = np.where(turning, w, 1.0)
    dx = np.where(turning, v / safe_w * (np.sin(h0 + w * t) - np.sin(h0)), v * t * np.cos(h0))
    dy = np.where(turning, v / safe_w * (np.cos(h0) - np.cos(h0 + w * t)), v * t * np.sin(h0))
    return np.stack([position[:, None, None, 0] + dx, position[:, None, None, 1] + dy], axis=-1)


def predict_dataset(
    dataset: Dataset | str,
    *,
    stride: int = 5,
    agents: str = "targets",
    config: ConstantTurnRateModes = ConstantTurnRateModes(),
) -> pa.Table:
    """Baseline predictions for every selected agent of a dataset or split, as a predictions table.

    Points are at steps ``current_step + stride, current_step + 2 * stride, ...`` (stride 5 on WOMD gives
    the challenge's 16 points at 2 Hz; stride 1 gives every future step). Agents never observed at or
    before the current step get no prediction (a metric then counts them as missing, as the official
    tools do).

    Args:
        dataset: a dataset or split directory.
        stride: steps between predicted points.
        agents: ``targets`` (``is_target``) or ``scored`` (``is_scored``).
        config: the constant-turn-rate modes (see :class:`ConstantTurnRateModes`).
    """
    dataset = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    select = {"targets": "is_target", "scored": "is_scored"}[agents]
    tables = []
    columns = ["scenario_id", "track_id", "step", "valid", "x", "y", "vx", "vy", "heading", select]
    for part_name in dataset.parts:
        part = dataset.read_part(part_name, ["scenarios", "agents"], columns={"agents": columns})
        scenarios = part["scenarios"]
        for num_steps in sorted(set(scenarios.column("num_steps").to_pylist())):
            tables.extend(_predict_part(scenarios, part["agents"], num_steps, stride, select, config))
    if not tables:
        return predictions_table(
            [], [], np.zeros((0, len(config.modes), 0, 2)), np.zeros((0, len(config.modes)))
        )
    return pa.concat_tables(tables)


def _predict_part(
    scenarios: pa.Table,
    agents: pa.Table,
    num_steps: int,
    stride: int,
    select: str,
    config: ConstantTurnRateModes,
) -> list[pa.Table]:
    keep = pc.equal(scenarios.column("num_steps"), num_steps)
    if not pc.all(keep).as_py():  # a part mixing time layouts (rare): its rows of this layout
        scenarios = scenarios.filter(keep)
        ids = scenarios.column("scenario_id")
        agents = agents.filter(pc.is_in(agents.column("scenario_id"), value_set=ids))
    # Only the selected tracks are predicted: reshaping the rest (most rows on AV1) is wasted work.
    agents = agents.filter(pc.fill_null(agents.column(select), False))
    if agents.num_rows == 0:
        return []
    grid = agent_grid(agents, ["valid", "x", "y", "vx", "vy", "heading", select, "track_id"], num_steps)
    info = {
        row["scenario_id"]: row
        for row in scenarios.select(["scenario_id", "current_step", "timestamps_s"]).to_pylist()
    }
    current = np.array([info[s]["current_step"] for s in grid.scenario_ids])[grid.track_scenario]
    stamps = np.array([info[s]["timestamps_s"] for s in grid.scenario_ids])[grid.track_scenario]  # (A, T)
    steps = np.arange(num_steps)
    observed = grid["valid"] & (steps[None, :] <= current[:, None])
    chosen = grid[select][:, 0] & observed.any(axis=1)
    if not chosen.any():
        return []
    last = num_steps - 1 - np.argmax(observed[:, ::-1], axis=1)
    rows = np.flatnonzero(chosen)
    last = last[rows]
    currents = current[rows]
    if len(set(currents.tolist())) != 1:
        raise ValueError("scenarios of one part with the same num_steps must share current_step")
    future = np.arange(currents[0] + stride, num_steps, stride)
    horizon = stamps[rows][:, future] - stamps[rows, last][:, None]
    pick = (rows, last)
    velocity = _last_velocity(grid, observed[rows], rows, last, stamps[rows])
    xy = constant_turn_rate_rollout(
        np.stack([grid["x"][pick], grid["y"][pick]], axis=1),
        velocity,
        np.nan_to_num(grid["heading"][pick]),
        horizon,
        config,
    )
    probability = np.broadcast_to(np.asarray([p for _, _, p in config.modes]), xy.shape[:2])
    track_ids = grid["track_id"][rows, 0]
    return [predictions_table(grid.scenario_ids[grid.track_scenario[rows]], track_ids, xy, probability)]


def _last_velocity(
    grid: AgentGrid, observed: BoolArray, rows: IntArray, last: IntArray, stamps: FloatArray
) -> Float32Array:
    """Velocity at each chosen agent's last observed state, m/s, shape (A, 2) float32.

    The observed velocity where the state has one; where it is null (a lone observation on a split whose
    kinematics were re-derived from the observed positions, docs/masking.md), the difference between the
    last two observed positions over their real time stamps, which is what the observed history says;
    zero where the agent was observed only once.

    Args:
        grid: the agent grid (``x``, ``y``, ``vx``, ``vy`` of shape (N, T)).
        observed: (A, T) bool, observed at or before the current step, for the chosen agents.
        rows: (A,) int64, the chosen agents' rows in the grid.
        last: (A,) int64, each chosen agent's last observed step.
        stamps: (A, T) float64 s, each chosen agent's scenario time stamps.
    """
    pick = (rows, last)
    # The grid's own precision (float32), so that observed velocities give the same rollout as before.
    velocity = np.stack([grid["vx"][pick], grid["vy"][pick]], axis=1)
    missing = ~np.isfinite(velocity).all(axis=1)
    if missing.any():
        steps = np.arange(observed.shape[1])
        earlier = observed & (steps[None, :] < last[:, None])
        has_earlier = earlier.any(axis=1)
        previous = observed.shape[1] - 1 - np.argmax(earlier[:, ::-1], axis=1)
        fill = np.flatnonzero(missing & has_earlier)
        if fill.size:
            a, b = (rows[fill], previous[fill]), (rows[fill], last[fill])
            span = stamps[fill, last[fill]] - stamps[fill, previous[fill]]
            velocity[fill, 0] = (grid["x"][b] - grid["x"][a]) / span
            velocity[fill, 1] = (grid["y"][b] - grid["y"][a]) / span
    return np.nan_to_num(velocity)
