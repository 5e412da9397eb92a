"""Argoverse 1 and 2 motion-forecasting metrics, vectorised.

Single agent (AV2 focal track, AV1 AGENT): keep the K most probable modes (stable sort, ties keep the
submission order) and renormalise their probabilities; the best mode is the one with the smallest
final displacement (first wins ties); minFDE is its FDE, minADE **its** ADE, a miss is FDE strictly
greater than 2.0 m, brier-minFDE/ADE add (1 - p_best)^2, and AV1's p-minADE/p-minFDE add
min(-ln p_best, -ln 0.05) and p-MR is 1 for a miss else 1 - p_best. Definitions: ``shared/spec/metrics.md``
A1-A3.

AV2 multi-agent ("worlds"): every scored actor (SCORED + FOCAL) has K modes that share one probability
per scenario and mode; the best world has the lowest mean FDE over the scenario's scored actors;
avgMinFDE/avgMinADE are that world's mean FDE/ADE averaged over scenarios, actorMR the fraction of all
scored actors whose FDE in their scenario's best world exceeds 2.0 m, actorCR the fraction that come
within 1 m of another scored actor in that world, avgBrierMinFDE adds (1 - p_world)^2.

Arrays: ``A`` agents, ``M`` submitted modes, ``K`` kept modes, ``T`` future steps (60 for AV2 at 10 Hz,
30 for AV1), metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from rmpdata.arrays import BoolArray, FloatArray, IntArray
from rmpdata.geometry import index_within_groups

LOW_PROB_THRESHOLD_FOR_METRICS = 0.05
MISS_THRESHOLD_M = 2.0


@dataclass(frozen=True)
class ArgoverseConfig:
    """Settings of an Argoverse evaluation.

    Attributes:
        version: ``"av2"`` or ``"av1"`` (AV1 adds p-minADE, p-minFDE and p-MR).
        ks: the K values reported (the leaderboards show K=6 and K=1).
        miss_threshold_m: a mode misses when its FDE is strictly greater.
        horizon: future steps scored (AV2 60, AV1 30); predictions and ground truth are cut to it.
        low_probability_floor: AV1's 0.05 floor of the log penalty.
    """

    version: Literal["av2", "av1"] = "av2"
    ks: tuple[int, ...] = (6, 1)
    miss_threshold_m: float = MISS_THRESHOLD_M
    horizon: int = 60
    low_probability_floor: float = LOW_PROB_THRESHOLD_FOR_METRICS

    def __post_init__(self) -> None:
        if self.version not in ("av2", "av1"):
            raise ValueError("version must be 'av2' or 'av1'")
        if not self.ks or min(self.ks) < 1:
            raise ValueError("ks must hold positive K values")
        if self.horizon < 1:
            raise ValueError("horizon must be at least 1 step")

    @property
    def max_modes(self) -> int:
        """The largest K scored: modes read per agent."""
        return max(self.ks)


def av1_config(**overrides: object) -> ArgoverseConfig:
    """AV1 leaderboard settings: K = 6 and 1, horizon 30 (3 s), 2.0 m."""
    values: dict[str, object] = {"version": "av1", "horizon": 30}
    values.update(overrides)
    return ArgoverseConfig(**values)  # type: ignore[arg-type]


def av2_config(**overrides: object) -> ArgoverseConfig:
    """AV2 leaderboard settings: K = 6 and 1, horizon 60 (6 s), 2.0 m."""
    return ArgoverseConfig(**overrides)  # type: ignore[arg-type]


def top_k_modes(
    probability: FloatArray | None, mode_valid: BoolArray, k: int
) -> tuple[IntArray, BoolArray, FloatArray | None]:
    """The K modes to score per agent, and their renormalised probabilities.

    With probabilities: a stable sort by descending probability (ties keep submission order), keep the
    first K, divide by their sum. Without: the first K in submission order.

    Args:
        probability: (A, M) mode probabilities, or None (submission order decides).
        mode_valid: (A, M) bool (valid modes first).
        k: modes kept per agent (at most M).

    Returns:
        index (A, K) int64 into the M modes, kept (A, K) bool, probability (A, K) or None.
    """
    mode_valid = np.asarray(mode_valid, dtype=bool)
    num_agents, num_modes = mode_valid.shape
    k_eff = min(k, num_modes)
    if probability is None:
        index = np.broadcast_to(np.arange(k_eff), (num_agents, k_eff)).copy()
        return index, np.take_along_axis(mode_valid, index, axis=1), None
    p = np.asarray(probability, dtype=np.float64)
    order = np.argsort(np.where(mode_valid, -p, np.inf), axis=1, kind="stable")[:, :k_eff]
    kept = np.take_along_axis(mode_valid, order, axis=1)
    kept_p = np.where(kept, np.take_along_axis(p, order, axis=1), 0.0)
    total = kept_p.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        renormalised = np.where(total > 0, kept_p / total, 0.0)
    return order, kept, renormalised


def displacement_errors(
    predictions: FloatArray, gt: FloatArray, gt_valid: BoolArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Per-mode ADE and FDE (``compute_ade`` / ``compute_fde`` for many agents at once).

    Args:
        predictions: (A, K, T, 2) predicted positions [m].
        gt: (A, T, 2) ground-truth positions [m].
        gt_valid: (A, T) bool, or None (all valid).

    Returns:
        ade (A, K): mean Euclidean error over the valid steps; fde (A, K): error at step T - 1.
    """
    err = np.hypot(predictions[..., 0] - gt[:, None, :, 0], predictions[..., 1] - gt[:, None, :, 1])
    fde = err[..., -1]
    if gt_valid is None:
        return err.mean(axis=-1), fde
    w = np.asarray(gt_valid, dtype=bool)[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        ade = np.where(w, err, 0.0).sum(axis=-1) / w.sum(axis=-1)
    return ade, fde


@dataclass(frozen=True)
class SingleAgentScores:
    """Per-agent values for one K (NaN where probabilities are absent).

    Attributes: all (A,): best_mode (index into the submitted modes), min_ade, min_fde, miss (0/1),
    best_probability, brier_min_ade, brier_min_fde, p_min_ade, p_min_fde, p_miss.
    """

    k: int
    best_mode: IntArray
    min_ade: FloatArray
    min_fde: FloatArray
    miss: FloatArray
    best_probability: FloatArray
    brier_min_ade: FloatArray
    brier_min_fde: FloatArray
    p_min_ade: FloatArray
    p_min_fde: FloatArray
    p_miss: FloatArray


def single_agent_scores(
    predictions: FloatArray,
    gt: FloatArray,
    mode_valid: BoolArray,
    probability: FloatArray | None,
    k: int,
    *,
    gt_valid: BoolArray | None = None,
    config: ArgoverseConfig | None = None,
) -> SingleAgentScores:
    """Best-of-K scores of every agent (AV1 ``get_displacement_errors_and_miss_rate`` semantics).

    Args:
        predictions: (A, M, T, 2) modes in submission order [m].
        gt: (A, T, 2) ground-truth positions [m].
        mode_valid: (A, M) bool.
        probability: (A, M) mode probabilities, or None.
        k: modes kept.
        gt_valid: (A, T) bool, or None (all valid).
        config: miss threshold and version (default :class:`ArgoverseConfig`).
    """
    config = config or ArgoverseConfig()
    index, kept, renormalised = top_k_modes(probability, mode_valid, k)
    chosen = np.take_along_axis(predictions, index[:, :, None, None], axis=1)
    ade, fde = displacement_errors(chosen, gt, gt_valid)
    best = np.argmin(np.where(kept, fde, np.inf), axis=1)  # first of equal FDEs wins
    rows = np.arange(best.size)
    min_fde = fde[rows, best]
    min_ade = ade[rows, best]
    miss = (min_fde > config.miss_threshold_m).astype(np.float64)
    nan = np.full(best.size, np.nan)
    if renormalised is None:
        return SingleAgentScores(k, index[rows, best], min_ade, min_fde, miss, nan, nan, nan, nan, nan, nan)
    p = renormalised[rows, best]
    brier = (1.0 - p) ** 2
    with np.errstate(divide="ignore"):
        log_penalty = np.minimum(-np.log(p), -np.log(config.low_probability_floor))
    return SingleAgentScores(
        k=k,
        best_mode=index[rows, best],
        min_ade=min_ade,
        min_fde=min_fde,
        miss=miss,
        best_probability=p,
        brier_min_ade=min_ade + brier,
        brier_min_fde=min_fde + brier,
        p_min_ade=min_ade + log_penalty,
        p_min_fde=min_fde + log_penalty,
        p_miss=np.where(miss > 0, 1.0, 1.0 - p),
    )


@dataclass(frozen=True)
class WorldScores:
    """Per-scenario and per-actor values of the multi-agent evaluation for one K.

    Attributes: best_world (S,) index into the submitted modes; avg_min_fde, avg_min_ade,
    brier_avg_min_fde, world_probability (S,); actor_miss (n,) 0/1 in the best world; actor_collision
    (n,) 0/1: the actor comes strictly within 1 m of another scored actor of its scenario at the same
    step in the best world (``compute_world_collisions``).
    """

    k: int
    best_world: IntArray
    avg_min_fde: FloatArray
    avg_min_ade: FloatArray
    world_probability: FloatArray
    brier_avg_min_fde: FloatArray
    actor_miss: FloatArray
    actor_collision: FloatArray


COLLISION_THRESHOLD_M = 1.0


def actor_collisions(
    trajectories: FloatArray, actor_scenario: IntArray, threshold_m: float = COLLISION_THRESHOLD_M
) -> BoolArray:
    """Whether each actor comes strictly within ``threshold_m`` of another actor of its scenario.

    Args:
        trajectories: (n, T, 2) one trajectory per actor (its scenario's chosen world).
        actor_scenario: (n,) scenario index, non-decreasing.
        threshold_m: the distance [m] under which two actors collide.

    Returns:
        (n,) bool.
    """
    n = actor_scenario.size
    out = np.zeros(n, dtype=bool)
    if n < 2:
        return out
    first = np.searchsorted(actor_scenario, actor_scenario, side="left")
    count = np.searchsorted(actor_scenario, actor_scenario, side="right") - first
    # Every ordered pair (i, j) of actors of one scenario.
    i = np.repeat(np.arange(n), count)
    j = np.repeat(first, count) + index_within_groups(count)
    other = i != j
    i, j = i[other], j[other]
    d = trajectories[i] - trajectories[j]
    close = (np.hypot(d[..., 0], d[..., 1]) < threshold_m).any(axis=1)
    out[i[close]] = True
    return out


def world_scores(
    predictions: FloatArray,
    gt: FloatArray,
    actor_scenario: IntArray,
    num_scenarios: int,
    world_probability: FloatArray,
    world_valid: BoolArray,
    k: int,
    *,
    gt_valid: BoolArray | None = None,
    config: ArgoverseConfig | None = None,
) -> WorldScores:
    """AV2 multi-agent scores: best world by mean FDE over each scenario's scored actors.

    Args:
        predictions: (n, M, T, 2) every scored actor's modes [m] (mode m = world m of its scenario).
        gt: (n, T, 2) ground-truth positions [m].
        actor_scenario: (n,) int64 scenario index in [0, S), every scenario has actors.
        num_scenarios: S.
        world_probability: (S, M) per-scenario world probabilities.
        world_valid: (S, M) bool.
        k: worlds kept (top K by probability, renormalised).
        gt_valid: (n, T) bool, or None (all valid).
        config: miss threshold and version (default :class:`ArgoverseConfig`).
    """
    config = config or ArgoverseConfig()
    index, kept, renormalised = top_k_modes(world_probability, world_valid, k)
    actor_index = index[actor_scenario]
    chosen = np.take_along_axis(predictions, actor_index[:, :, None, None], axis=1)
    ade, fde = displacement_errors(chosen, gt, gt_valid)  # (n, K)
    counts = np.bincount(actor_scenario, minlength=num_scenarios).astype(np.float64)
    k_eff = index.shape[1]
    mean_fde = np.zeros((num_scenarios, k_eff))
    mean_ade = np.zeros((num_scenarios, k_eff))
    np.add.at(mean_fde, actor_scenario, fde)
    np.add.at(mean_ade, actor_scenario, ade)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_fde /= counts[:, None]
        mean_ade /= counts[:, None]
    best = np.argmin(np.where(kept, mean_fde, np.inf), axis=1)
    rows = np.arange(num_scenarios)
    p = renormalised[rows, best] if renormalised is not None else np.full(num_scenarios, np.nan)
    actors = np.arange(fde.shape[0])
    actor_miss = (fde[actors, best[actor_scenario]] > config.miss_threshold_m).astype(np.float64)
    best_paths = chosen[actors, best[actor_scenario]]
    collision = actor_collisions(best_paths, actor_scenario, COLLISION_THRESHOLD_M).astype(np.float64)
    return WorldScores(
        k=k,
        best_world=index[rows, best],
        avg_min_fde=mean_fde[rows, best],
        avg_min_ade=mean_ade[rows, best],
        world_probability=p,
        brier_avg_min_fde=mean_fde[rows, best] + (1.0 - p) ** 2,
        actor_miss=actor_miss,
        actor_collision=collision,
    )


class ArgoverseAccumulator:
    """Sums of per-agent (or per-scenario) values across batches; :meth:`result` gives the means."""

    SINGLE_KEYS = (
        ("minADE", "min_ade"),
        ("minFDE", "min_fde"),
        ("MR", "miss"),
        ("brier-minADE", "brier_min_ade"),
        ("brier-minFDE", "brier_min_fde"),
    )
    AV1_KEYS = (("p-minADE", "p_min_ade"), ("p-minFDE", "p_min_fde"), ("p-MR", "p_miss"))

    def __init__(self, config: ArgoverseConfig, *, multi_agent: bool = False) -> None:
        self.config = config
        self.multi_agent = multi_agent
        self._sums: dict[str, float] = {}
        self._counts: dict[str, int] = {}
        self.num_excluded = 0

    def _add(self, name: str, values: FloatArray) -> None:
        # values: (A,) or (S,) float64 per agent or scenario; NaN contributes nothing.
        ok = ~np.isnan(values)
        self._sums[name] = self._sums.get(name, 0.0) + float(values[ok].sum())
        self._counts[name] = self._counts.get(name, 0) + int(ok.sum())

    def add_single(self, scores: SingleAgentScores) -> None:
        """Add a batch of single-agent scores (sums and counts of every metric at their K)."""
        keys = self.SINGLE_KEYS + (self.AV1_KEYS if self.config.version == "av1" else ())
        for name, attr in keys:
            self._add(f"{name}_{scores.k}", getattr(scores, attr))

    def add_worlds(self, scores: WorldScores) -> None:
        """Add a batch of multi-agent (world) scores (sums and counts of every metric at their K)."""
        self._add(f"avgMinFDE_{scores.k}", scores.avg_min_fde)
        self._add(f"avgMinADE_{scores.k}", scores.avg_min_ade)
        self._add(f"avgBrierMinFDE_{scores.k}", scores.brier_avg_min_fde)
        self._add(f"actorMR_{scores.k}", scores.actor_miss)
        self._add(f"actorCR_{scores.k}", scores.actor_collision)

    def result(self) -> dict[str, object]:
        """``{"metric": ..., "values": {name: mean}, "counts": {name: n}}``; names like ``brier-minFDE_6``."""
        # A value no agent contributed to (e.g. brier-minFDE without probabilities) is left out.
        values = {name: self._sums[name] / self._counts[name] for name in self._sums if self._counts[name]}
        return {
            "metric": self.config.version + ("-multi" if self.multi_agent else ""),
            "values": values,
            "counts": dict(self._counts),
            "num_excluded_no_final_ground_truth": self.num_excluded,
            "config": {
                "ks": list(self.config.ks),
                "horizon": self.config.horizon,
                "miss_threshold_m": self.config.miss_threshold_m,
            },
        }
