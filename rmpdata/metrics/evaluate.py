"""Score a predictions table against a dataset: ``evaluate(predictions, dataset, metric)``.

Metrics: ``waymo`` (challenge metrics on ``is_target`` = tracks_to_predict), ``waymo-interactive``
(the interaction challenge: a scenario's targets form one joint sample, mode m of every target is one
joint prediction with one confidence), ``av2`` (single agent,
``is_target`` = focal track), ``av2-multi`` (multi-agent worlds over ``is_scored`` = scored + focal),
``av1`` (``is_target`` = AGENT).

Checks before any scoring (each an :class:`InputError` naming the scenario and track):

- a prediction for a scenario the dataset does not have, or for a track that is not a target;
- a target track without predictions (a whole scenario without predictions too, unless
  ``allow_missing_scenarios``: the official Waymo op simply scores the scenarios it is given);
- the wrong number of points: Waymo 16 (2 Hz) or 80 (10 Hz, subsampled 4::5); AV2 exactly 60; AV1 at
  least 30 (longer predictions are cut to the horizon, as ``eval_forecasting.py`` does);
- probabilities: AV2 needs them, each in [0, 1] and summing to 1 per track (``np.isclose``, as the
  submission class checks); AV2 multi-agent also needs the same probabilities for every scored track of
  a scenario (they are world probabilities); AV1 needs them >= 0 with a positive sum of the kept top K
  (or none at all: then only minADE/minFDE/MR); Waymo confidences may be any finite numbers (the op
  accepts anything; absent -> 0);
- more than K modes: Waymo keeps the first K in submission order and AV1 the K most probable (both as
  the official code, silently); AV2 rejects more than 6 (its challenge accepts at most 6).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
from tqdm.auto import tqdm

from rmpdata.arrays import BoolArray, FloatArray, IntArray
from rmpdata.dataset import Dataset, open_dataset, scenario_row_slices
from rmpdata.engine.progress import show_progress
from rmpdata.errors import InputError
from rmpdata.metrics.argoverse import (
    ArgoverseAccumulator,
    ArgoverseConfig,
    av1_config,
    av2_config,
    single_agent_scores,
    world_scores,
)
from rmpdata.metrics.ground_truth import agents_columns, future_ground_truth, waymo_ground_truth
from rmpdata.metrics.predictions import PredictionSet, as_prediction_set
from rmpdata.metrics.waymo import (
    WaymoAccumulator,
    WaymoMetricsConfig,
    WaymoPredictionBatch,
    score_samples,
    subsample_10hz,
)

METRICS = ("waymo", "waymo-interactive", "av2", "av2-multi", "av1")
TARGET_COLUMN = {
    "waymo": "is_target",
    "waymo-interactive": "is_target",
    "av2": "is_target",
    "av2-multi": "is_scored",
    "av1": "is_target",
}


#: Metric -> the source whose time layout and target flags it scores.
METRIC_SOURCE = {"waymo": "womd", "waymo-interactive": "womd", "av2": "av2", "av2-multi": "av2", "av1": "av1"}
#: Source -> the metric ``eval`` uses when none is named.
DEFAULT_METRIC = {"womd": "waymo", "av2": "av2", "av1": "av1"}
#: ``num_steps`` -> the source whose layout it is (synthetic scenes take the layout of their preset).
LAYOUT_SOURCE = {91: "womd", 110: "av2", 50: "av1"}
SOURCE_NAMES = {"womd": "Waymo Open Motion", "av2": "Argoverse 2", "av1": "Argoverse 1"}


def dataset_layout(dataset: Dataset) -> str | None:
    """The source layout of a dataset (``womd``, ``av2``, ``av1``): its source, else its scenes' step count."""
    if dataset.source in DEFAULT_METRIC:
        return dataset.source
    steps = dataset.scenarios.select("num_steps").unique().collect()["num_steps"].to_list()
    layouts = {LAYOUT_SOURCE.get(int(n)) for n in steps}
    return layouts.pop() if len(layouts) == 1 else None


def choose_metric(dataset: Dataset | Path | str, metric: str | None = None) -> str:
    """``metric`` checked against the dataset's source (``None``: the source's own metric).

    Raises:
        InputError when the metric belongs to another source (``av1`` on an Argoverse 2 dataset would
        silently cut its 60-point futures to 30), or when no metric is named and the source has none.
    """
    ds = _as_dataset(dataset)
    layout = dataset_layout(ds)
    if metric is None:
        if layout is None:
            raise InputError(
                f"cannot tell which metric fits source {ds.source!r}; name one with --metric ({', '.join(METRICS)})",
                file=str(ds.path),
            )
        return DEFAULT_METRIC[layout]
    if metric not in METRICS:
        raise InputError(f"unknown metric {metric!r}; choose from {', '.join(METRICS)}")
    if layout is not None and METRIC_SOURCE[metric] != layout:
        fitting = [m for m in METRICS if METRIC_SOURCE[m] == layout]
        raise InputError(
            f"metric {metric!r} scores {SOURCE_NAMES[METRIC_SOURCE[metric]]} predictions, but this dataset is "
            f"{SOURCE_NAMES[layout]} (source {ds.source!r}); use --metric {' or '.join(fitting)}",
            file=str(ds.path),
        )
    return metric


@dataclass(frozen=True)
class EvaluationOptions:
    """Options of :func:`evaluate` beyond the metric configs.

    Attributes:
        batch_scenarios: scenarios scored at once (memory bound).
        allow_missing_scenarios: score only the scenarios that have predictions.
        progress: tqdm bar over scenarios (``None``: only on a terminal).
    """

    batch_scenarios: int = 1024
    allow_missing_scenarios: bool = False
    progress: bool | None = None

    def __post_init__(self) -> None:
        if self.batch_scenarios < 1:
            raise ValueError(f"batch_scenarios must be at least 1, got {self.batch_scenarios}")


def _as_dataset(dataset: Dataset | Path | str) -> Dataset:
    return dataset if isinstance(dataset, Dataset) else open_dataset(dataset)


def _error_at(reason: str, preds: PredictionSet, row: int) -> InputError:
    return InputError(
        f"track {preds.track_id[row]!r}: {reason}", file=preds.source, scenario_id=str(preds.scenario_id[row])
    )


def check_predictions(
    preds: PredictionSet, metric: str, *, waymo: WaymoMetricsConfig, argoverse: ArgoverseConfig
) -> None:
    """Metric-specific checks of points, probabilities and modes (see the module docstring)."""
    num_points = preds.num_points
    if metric in ("waymo", "waymo-interactive"):
        if metric == "waymo-interactive":
            _check_world_probabilities(preds, "interactive predictions need the same confidence")
        allowed = (waymo.num_prediction_points, waymo.track_future_samples)
        if num_points not in allowed:
            raise InputError(
                f"Waymo predictions need {allowed[0]} points at 2 Hz or {allowed[1]} at 10 Hz, got {num_points} "
                f"(e.g. scenario {preds.scenario_id[0]}, track {preds.track_id[0]!r})",
                file=preds.source,
            )
        return
    horizon = argoverse.horizon
    if metric == "av1" and num_points < horizon or metric != "av1" and num_points != horizon:
        need = f"at least {horizon}" if metric == "av1" else f"{horizon}"
        raise InputError(
            f"{metric} predictions need {need} points, got {num_points} "
            f"(e.g. scenario {preds.scenario_id[0]}, track {preds.track_id[0]!r})",
            file=preds.source,
        )
    p = np.where(preds.mode_valid, preds.probability, 0.0)
    if metric in ("av2", "av2-multi"):
        too_many = preds.num_modes > argoverse.max_modes
        if too_many.any():
            row = int(np.flatnonzero(too_many)[0])
            raise _error_at(
                f"{preds.num_modes[row]} modes; AV2 accepts at most {argoverse.max_modes}", preds, row
            )
        if not preds.has_probability:
            raise InputError("AV2 predictions need a 'probability' column", file=preds.source)
        bad = ((p < 0) | (p > 1)).any(axis=1)
        if bad.any():
            raise _error_at("probabilities must lie in [0, 1]", preds, int(np.flatnonzero(bad)[0]))
        sums = p.sum(axis=1)
        bad = ~np.isclose(1.0, sums)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise _error_at(f"probabilities sum to {sums[row]:.6g}, not 1", preds, row)
        if metric == "av2-multi":
            _check_world_probabilities(preds, "multi-agent predictions need the same world probabilities")
    elif metric == "av1" and preds.has_probability:
        negative = (p < 0).any(axis=1)
        if negative.any():
            raise _error_at("negative probability", preds, int(np.flatnonzero(negative)[0]))


def _check_world_probabilities(preds: PredictionSet, what: str) -> None:
    """Every track of a scenario must carry the same modes and probabilities (worlds / joint modes)."""
    first = preds.scenario_starts()
    owner = np.repeat(first, np.diff(np.concatenate((first, [preds.num_tracks]))))
    same_modes = (preds.mode_valid == preds.mode_valid[owner]).all(axis=1)
    same_p = np.isclose(
        np.nan_to_num(preds.probability), np.nan_to_num(preds.probability[owner]), rtol=0, atol=1e-12
    ).all(axis=1)
    bad = ~(same_modes & same_p)
    if bad.any():
        raise _error_at(
            f"{what} for every predicted track of a scenario (mode m of all tracks is one joint prediction)",
            preds,
            int(np.flatnonzero(bad)[0]),
        )


def _first_keys(frame: pl.DataFrame, n: int = 3) -> str:
    rows = frame.head(n).iter_rows()
    return ", ".join(f"scenario {s} track {t!r}" for s, t in rows) + (" ..." if frame.height > n else "")


def check_coverage(
    preds: PredictionSet, dataset: Dataset, target_column: str, *, allow_missing_scenarios: bool
) -> pl.DataFrame:
    """Compare predicted tracks with the dataset's targets; returns the scored scenario ids.

    Raises:
        InputError naming the scenario and track of the first problems found.
    """
    keys = preds.keys().select("scenario_id", "track_id")
    scenario_ids = dataset.scenarios.select("scenario_id").collect()
    unknown = keys.join(scenario_ids, on="scenario_id", how="anti")
    if unknown.height:
        raise InputError(
            f"predictions for scenarios the dataset does not have: {_first_keys(unknown)}",
            file=preds.source,
            scenario_id=str(unknown["scenario_id"][0]),
        )
    targets = (
        dataset.agents.filter(pl.col(target_column).fill_null(False) & (pl.col("step") == 0))
        .select(pl.col("scenario_id"), pl.col("track_id"))
        .collect()
    )
    extra = keys.join(targets, on=["scenario_id", "track_id"], how="anti")
    if extra.height:
        raise InputError(
            f"predictions for tracks that are not {target_column} targets: {_first_keys(extra)}",
            file=preds.source,
            scenario_id=str(extra["scenario_id"][0]),
        )
    predicted_scenarios = keys.select("scenario_id").unique()
    if allow_missing_scenarios:
        targets = targets.join(predicted_scenarios, on="scenario_id", how="semi")
    missing = targets.join(keys, on=["scenario_id", "track_id"], how="anti")
    if missing.height:
        raise InputError(
            f"{missing.height} target track(s) have no predictions: {_first_keys(missing)}",
            file=preds.source,
            scenario_id=str(missing["scenario_id"][0]),
        )
    return predicted_scenarios


def _iter_batches(
    dataset: Dataset, columns: list[str], batch_scenarios: int, progress: bool | None = None
) -> Iterator[dict[str, pa.Table]]:
    """Batches of ``scenarios`` + ``agents`` (only ``columns``), one part at a time."""
    bar = tqdm(total=dataset.num_scenarios, unit="scenario", desc="eval", disable=not show_progress(progress))
    with bar:
        for part in dataset.parts:
            strings = [c for c in ("scenario_id", "track_id", "object_type") if c in columns]
            tables = dataset.read_part(
                part,
                ["scenarios", "agents"],
                columns={"agents": columns},
                read_dictionary={"agents": strings},
            )
            ids = tables["scenarios"].column("scenario_id").to_pylist()
            if len(ids) <= batch_scenarios:  # the whole part is one batch: no row offsets needed
                yield tables
                bar.update(len(ids))
                continue
            offsets = scenario_row_slices(tables["agents"], ids)
            for start in range(0, len(ids), batch_scenarios):
                stop = min(start + batch_scenarios, len(ids))
                yield {
                    "scenarios": tables["scenarios"].slice(start, stop - start),
                    "agents": tables["agents"].slice(offsets[start], offsets[stop] - offsets[start]),
                }
                bar.update(stop - start)


def _join_rows(target_keys: pl.DataFrame, pred_keys: pl.DataFrame) -> pl.DataFrame:
    """Targets of a batch that have predictions, with their ``pred_row``."""
    return target_keys.join(pred_keys, on=["scenario_id", "track_id"], how="inner", maintain_order="left")


def evaluate(
    predictions: PredictionSet | Path | str | pa.Table | pl.DataFrame,
    dataset: Dataset | Path | str,
    metric: str | None = None,
    *,
    waymo_config: WaymoMetricsConfig | None = None,
    argoverse_config: ArgoverseConfig | None = None,
    options: EvaluationOptions | None = None,
) -> dict[str, Any]:
    """Score ``predictions`` on ``dataset`` with ``metric`` (``None``: the dataset source's metric).

    ``predictions`` is a predictions Parquet path, a submission file (a Waymo ``MotionChallengeSubmission``,
    a ``.tar.gz`` of them, an AV2 submission Parquet: see :func:`rmpdata.metrics.submission.read_any`), a
    table or a :class:`PredictionSet`. The metric must fit the dataset's source (:func:`choose_metric`).

    Returns:
        a JSON-able dict: Waymo ``{"metric", "config", "breakdowns", "averages", ...}``; Argoverse
        ``{"metric", "values", "counts", ...}``; both with ``num_scenarios`` and ``num_tracks`` scored.
    """
    if metric is not None and metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose from {', '.join(METRICS)}")
    ds = _as_dataset(dataset)
    metric = choose_metric(ds, metric)
    options = options or EvaluationOptions()
    waymo_config = waymo_config or WaymoMetricsConfig()
    if argoverse_config is None:
        argoverse_config = av1_config() if metric == "av1" else av2_config()
    if isinstance(predictions, (str, Path)):
        from rmpdata.metrics.submission import read_any

        predictions = read_any(predictions)
    preds = as_prediction_set(predictions)
    target_column = TARGET_COLUMN[metric]
    check_predictions(preds, metric, waymo=waymo_config, argoverse=argoverse_config)
    scored = check_coverage(preds, ds, target_column, allow_missing_scenarios=options.allow_missing_scenarios)
    schema_names = pq_schema_names(ds)
    columns = agents_columns(schema_names, target_column, waymo=metric.startswith("waymo"))

    pred_keys = preds.keys()
    num_tracks = 0
    scored_ids = set(scored["scenario_id"].to_list())
    if metric.startswith("waymo"):
        accumulator = WaymoAccumulator(waymo_config)
        for batch in _iter_batches(ds, columns, options.batch_scenarios, options.progress):
            gt, target_keys = waymo_ground_truth(
                batch["scenarios"], batch["agents"], waymo_config, target_column=target_column
            )
            rows = _join_rows(target_keys.frame, pred_keys)
            if rows.height == 0:
                continue
            pred_row = rows["pred_row"].to_numpy()
            xy = preds.xy[pred_row]
            if xy.shape[2] == waymo_config.track_future_samples:
                xy = subsample_10hz(xy, waymo_config)
            mode_valid = preds.mode_valid[pred_row]
            if preds.has_probability:
                confidence = np.nan_to_num(preds.probability[pred_row])
            else:
                confidence = np.zeros(mode_valid.shape)  # absent confidences are 0, as in the op
            batch_preds = WaymoPredictionBatch(
                rows["gt_row"].to_numpy(), np.nan_to_num(xy), confidence, mode_valid
            )
            if metric == "waymo-interactive":
                batch_preds = _joint_by_scenario(batch_preds, rows["scenario_index"].to_numpy())
            accumulator.add(score_samples(gt, batch_preds, waymo_config))
            num_tracks += rows.height
        out: dict[str, Any] = accumulator.result().to_dict()
        out["metric"] = metric
    else:
        multi = metric == "av2-multi"
        acc = ArgoverseAccumulator(argoverse_config, multi_agent=multi)
        horizon = argoverse_config.horizon
        for batch in _iter_batches(ds, columns, options.batch_scenarios, options.progress):
            fut = future_ground_truth(
                batch["scenarios"], batch["agents"], horizon, target_column=target_column, metric=metric
            )
            rows = _join_rows(fut.keys.frame, pred_keys)
            if rows.height == 0:
                continue
            gt_row = rows["gt_row"].to_numpy()
            pred_row = rows["pred_row"].to_numpy()
            final_ok = fut.valid[gt_row, -1]
            # The official code assumes complete ground truth; a target without its final state has no
            # FDE, so it is left out and counted.
            acc.num_excluded += int((~final_ok).sum())
            gt_row, pred_row = gt_row[final_ok], pred_row[final_ok]
            if gt_row.size == 0:
                continue
            gt_xy = np.nan_to_num(fut.xy[gt_row])
            gt_valid = fut.valid[gt_row]
            xy = np.nan_to_num(preds.xy[pred_row, :, :horizon])
            mode_valid = preds.mode_valid[pred_row]
            prob = preds.probability[pred_row] if preds.has_probability else None
            if multi:
                actor_scenario, first = _scenario_groups(rows["scenario_index"].to_numpy()[final_ok])
                for k in argoverse_config.ks:
                    scores = world_scores(
                        xy,
                        gt_xy,
                        actor_scenario,
                        first.size,
                        np.nan_to_num(prob[first]) if prob is not None else np.ones(mode_valid[first].shape),
                        mode_valid[first],
                        k,
                        gt_valid=gt_valid,
                        config=argoverse_config,
                    )
                    acc.add_worlds(scores)
            else:
                if prob is not None:
                    _check_top_k_sums(prob, mode_valid, argoverse_config, preds, pred_row)
                for k in argoverse_config.ks:
                    acc.add_single(
                        single_agent_scores(
                            xy,
                            gt_xy,
                            mode_valid,
                            None if prob is None else np.nan_to_num(prob),
                            k,
                            gt_valid=gt_valid,
                            config=argoverse_config,
                        )
                    )
            num_tracks += int(gt_row.size)
        out = acc.result()
    out["num_scenarios"] = len(scored_ids)
    out["num_tracks"] = num_tracks
    out["predictions"] = preds.source
    out["dataset"] = str(ds.path)
    return out


def _scenario_groups(scenario_index: IntArray) -> tuple[IntArray, IntArray]:
    """Rows grouped by their (sorted) scenario: ``(group of each row (n,), first row of each group (G,))``."""
    uniq, group = np.unique(scenario_index, return_inverse=True)
    return group, np.searchsorted(group, np.arange(uniq.size))


def _joint_by_scenario(single: WaymoPredictionBatch, scenario_index: IntArray) -> WaymoPredictionBatch:
    """One joint sample per scenario: mode m of the scenario's targets is one joint prediction."""
    sample, first = _scenario_groups(scenario_index)
    slot = np.arange(sample.size) - first[sample]
    num_objects = int(slot.max()) + 1
    track = np.full((first.size, num_objects), -1, dtype=np.int64)
    track[sample, slot] = single.track
    k, p = single.xy.shape[1], single.xy.shape[2]
    xy = np.zeros((first.size, k, num_objects, p, 2))
    xy[sample, :, slot] = single.xy
    return WaymoPredictionBatch(track, xy, single.confidence[first], single.mode_valid[first])


def _check_top_k_sums(
    prob: FloatArray,
    mode_valid: BoolArray,
    config: ArgoverseConfig,
    preds: PredictionSet,
    pred_row: IntArray,
) -> None:
    """The kept top-K probabilities must have a positive sum (renormalisation divides by it).

    Args:
        prob: (A, M) float64 mode probabilities (NaN padding).
        mode_valid: (A, M) bool, the submitted modes.
        config: the K values checked.
        preds: the predictions, named in the error.
        pred_row: (A,) int64 row of each track in the predictions table.
    """
    p = np.where(mode_valid, np.nan_to_num(prob), -np.inf)
    for k in config.ks:
        top = -np.sort(-p, axis=1)[:, :k]
        sums = np.where(np.isfinite(top), top, 0.0).sum(axis=1)
        bad = sums <= 0
        if bad.any():
            raise _error_at(
                f"the {k} most probable modes have probability sum 0",
                preds,
                int(pred_row[np.flatnonzero(bad)[0]]),
            )


def pq_schema_names(dataset: Dataset) -> list[str]:
    """Column names of the dataset's agents table."""
    return list(dataset.agents.collect_schema().names())
