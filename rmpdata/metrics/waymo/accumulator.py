"""Accumulating Waymo scores across batches (bounded memory) and the final breakdown per object type and measurement step."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rmpdata.arrays import BoolArray, FloatArray, Int8Array, IntArray
from rmpdata.metrics.waymo.average_precision import average_precision
from rmpdata.metrics.waymo.config import (
    NUM_TRAJECTORY_TYPES,
    OBJECT_TYPE_NAMES,
    REPORTED_OBJECT_TYPES,
    WaymoMetricsConfig,
)
from rmpdata.metrics.waymo.inputs import WaymoGroundTruth, WaymoPredictionBatch
from rmpdata.metrics.waymo.scores import WaymoSampleScores, score_samples

# --- accumulation across batches ---------------------------------------------------------------------


@dataclass
class _StepPool:
    """Pooled sums of one measurement step.

    ``*_sum`` / ``*_n``: (types,) float64 sums of the per-sample values (ADE and FDE [m], miss and overlap
    0/1) and their sample counts; ``num_gt``: (types, buckets) int64 ground-truth trajectories per mAP
    bucket; ``pr`` / ``soft``: per batch, the PR samples of mAP / Soft mAP as (object type (n,) int8,
    bucket (n,) int8, confidence (n,) float64, true positive (n,) bool).
    """

    ade_sum: FloatArray
    ade_n: FloatArray
    fde_sum: FloatArray
    fde_n: FloatArray
    miss_sum: FloatArray
    miss_n: FloatArray
    overlap_sum: FloatArray
    overlap_n: FloatArray
    num_gt: IntArray  # (types, buckets)
    pr: list[tuple[Int8Array, Int8Array, FloatArray, BoolArray]] = field(default_factory=list)
    soft: list[tuple[Int8Array, Int8Array, FloatArray, BoolArray]] = field(default_factory=list)


@dataclass(frozen=True)
class WaymoBreakdown:
    """Metrics of one (object type, measurement step); -1 where the type has no samples (as the op)."""

    object_type: str
    measurement_step: int
    seconds: float
    num_samples: int
    min_ade: float
    min_fde: float
    miss_rate: float
    overlap_rate: float
    map: float
    soft_map: float


@dataclass(frozen=True)
class WaymoResult:
    """Per-(type, step) breakdowns and the leaderboard averages over the 3 types x 3 steps."""

    breakdowns: tuple[WaymoBreakdown, ...]
    config: WaymoMetricsConfig

    def averages(self) -> dict[str, float]:
        """Leaderboard averages: mean over the reported (type, step) values that exist.

        ``soft_map`` is the ranking metric, ``miss_rate`` the secondary one. Combinations without
        samples (-1 in the op's output) are left out of the means.
        """
        out: dict[str, float] = {}
        for name in ("min_ade", "min_fde", "miss_rate", "overlap_rate", "map", "soft_map"):
            values = [getattr(b, name) for b in self.breakdowns if b.num_samples > 0]
            out[name] = float(np.mean(values)) if values else -1.0
        return out

    def to_dict(self) -> dict[str, object]:
        """JSON-able form: breakdowns keyed ``TYPE_VEHICLE_5`` like the op, plus ``averages``."""
        return {
            "metric": "waymo",
            "config": {
                "trajectory_types": self.config.trajectory_types,
                "overlap_heading": self.config.overlap_heading,
                "max_predictions": self.config.max_predictions,
            },
            "breakdowns": {
                f"{b.object_type}_{b.measurement_step}": {
                    k: v for k, v in b.__dict__.items() if k not in ("object_type", "measurement_step")
                }
                for b in self.breakdowns
            },
            "averages": self.averages(),
        }


class WaymoAccumulator:
    """Accumulates :class:`WaymoSampleScores` of many batches; :meth:`result` gives the metrics."""

    def __init__(self, config: WaymoMetricsConfig | None = None) -> None:
        self.config = config or WaymoMetricsConfig()
        n_types = len(OBJECT_TYPE_NAMES)

        def zeros() -> FloatArray:
            return np.zeros(n_types, dtype=np.float64)

        self._pools = [
            _StepPool(
                zeros(),
                zeros(),
                zeros(),
                zeros(),
                zeros(),
                zeros(),
                zeros(),
                zeros(),
                np.zeros((n_types, NUM_TRAJECTORY_TYPES), dtype=np.int64),
            )
            for _ in self.config.step_configurations
        ]
        self.num_samples = np.zeros(n_types, dtype=np.int64)

    def add(self, scores: WaymoSampleScores) -> None:
        """Pool one batch's per-sample measurements."""
        types = scores.object_type.astype(np.int64)
        n_types = len(OBJECT_TYPE_NAMES)
        self.num_samples += np.bincount(types, minlength=n_types)
        has_bucket = scores.bucket >= 0
        for m, pool in enumerate(self._pools):
            for value, sums, counts in (
                (scores.min_ade[:, m], pool.ade_sum, pool.ade_n),
                (scores.min_fde[:, m], pool.fde_sum, pool.fde_n),
                (scores.miss[:, m], pool.miss_sum, pool.miss_n),
                (scores.overlap[:, m], pool.overlap_sum, pool.overlap_n),
            ):
                ok = ~np.isnan(value)
                sums += np.bincount(types[ok], weights=value[ok], minlength=n_types)
                counts += np.bincount(types[ok], minlength=n_types)
            counted = scores.measured[:, m] & has_bucket
            np.add.at(pool.num_gt, (types[counted], scores.bucket[counted].astype(np.int64)), 1)
            for included, tp, sink in (
                (scores.pr_included[:, m], scores.pr_true_positive[:, m], pool.pr),
                (scores.soft_included[:, m], scores.soft_true_positive[:, m], pool.soft),
            ):
                take = included & has_bucket[:, None]
                a_idx, k_idx = np.nonzero(take)
                sink.append(
                    (
                        types[a_idx].astype(np.int8),
                        scores.bucket[a_idx],
                        scores.pr_confidence[a_idx, k_idx],
                        tp[a_idx, k_idx],
                    )
                )

    def result(self, object_types: Sequence[int] = REPORTED_OBJECT_TYPES) -> WaymoResult:
        """Metrics per (object type, measurement step), in the op's order (type-major)."""
        breakdowns = []
        f32 = self.config.float32_like_official
        maps = [_mean_aps(pool.pr, pool.num_gt, f32) for pool in self._pools]
        soft_maps = [_mean_aps(pool.soft, pool.num_gt, f32) for pool in self._pools]
        for object_type in object_types:
            for m, step in enumerate(self.config.step_configurations):
                pool = self._pools[m]
                n = int(self.num_samples[object_type])
                if n == 0:
                    values = dict.fromkeys(("min_ade", "min_fde", "miss", "overlap", "map", "soft"), -1.0)
                else:
                    values = {
                        "min_ade": _mean(pool.ade_sum[object_type], pool.ade_n[object_type]),
                        "min_fde": _mean(pool.fde_sum[object_type], pool.fde_n[object_type]),
                        "miss": _mean(pool.miss_sum[object_type], pool.miss_n[object_type]),
                        "overlap": _mean(pool.overlap_sum[object_type], pool.overlap_n[object_type]),
                        "map": float(maps[m][object_type]),
                        "soft": float(soft_maps[m][object_type]),
                    }
                breakdowns.append(
                    WaymoBreakdown(
                        object_type=OBJECT_TYPE_NAMES[object_type],
                        measurement_step=step.measurement_step,
                        seconds=(step.measurement_step + 1) / self.config.prediction_steps_per_second,
                        num_samples=n,
                        min_ade=values["min_ade"],
                        min_fde=values["min_fde"],
                        miss_rate=values["miss"],
                        overlap_rate=values["overlap"],
                        map=values["map"],
                        soft_map=values["soft"],
                    )
                )
        return WaymoResult(tuple(breakdowns), self.config)


def _mean(total: float, count: float) -> float:
    # The op's Accumulator::Mean of an empty accumulator is 0.
    return float(total / count) if count else 0.0


def _mean_aps(
    chunks: list[tuple[Int8Array, Int8Array, FloatArray, BoolArray]],
    num_gt: IntArray,
    float32_like_official: bool,
) -> FloatArray:
    """(types,) mean AP over each type's buckets that have at least one PR sample (0 if none).

    The pooled samples are concatenated and grouped by (type, bucket) once for all types.
    """
    n_types = num_gt.shape[0]
    out = np.zeros(n_types, dtype=np.float64)
    if not chunks:
        return out
    key = np.concatenate([c[0].astype(np.int64) * NUM_TRAJECTORY_TYPES + c[1] for c in chunks])
    conf = np.concatenate([c[2] for c in chunks])
    tp = np.concatenate([c[3] for c in chunks])
    order = np.argsort(key, kind="stable")
    key, conf, tp = key[order], conf[order], tp[order]
    groups = np.flatnonzero(np.concatenate(([True], key[1:] != key[:-1]))) if key.size else np.array([], int)
    bounds = np.append(groups, key.size)
    totals = [0.0] * n_types
    counts = [0] * n_types
    for g0, g1 in zip(bounds[:-1].tolist(), bounds[1:].tolist()):  # one per non-empty (type, bucket)
        object_type, bucket = divmod(int(key[g0]), NUM_TRAJECTORY_TYPES)
        ap = average_precision(
            conf[g0:g1],
            tp[g0:g1],
            int(num_gt[object_type, bucket]),
            float32_like_official=float32_like_official,
        )
        totals[object_type] += ap  # the op adds the buckets' APs one by one in a double
        counts[object_type] += 1
    for object_type in range(n_types):
        if counts[object_type]:
            out[object_type] = totals[object_type] / counts[object_type]
    return out


def compute_waymo_metrics(
    batches: Sequence[tuple[WaymoGroundTruth, WaymoPredictionBatch]] | object,
    config: WaymoMetricsConfig | None = None,
) -> WaymoResult:
    """Score an iterable of ``(ground truth, predictions)`` batches and return the pooled metrics."""
    accumulator = WaymoAccumulator(config)
    for gt, predictions in batches:  # type: ignore[union-attr]
        accumulator.add(score_samples(gt, predictions, accumulator.config))
    return accumulator.result()
