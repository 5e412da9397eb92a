"""Per-sample Waymo scores: minADE, minFDE, miss, overlap and the matched-prediction records that average precision is computed from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rmpdata.arrays import BoolArray, FloatArray, Int8Array
from rmpdata.metrics.waymo.config import UNCLASSIFIED, WaymoMetricsConfig
from rmpdata.metrics.waymo.inputs import (
    OBJECT_TYPE_PRIORITY,
    TRAJECTORY_TYPE_PRIORITY,
    WaymoGroundTruth,
    WaymoPredictionBatch,
)
from rmpdata.metrics.waymo.overlap import _overlap_rate_samples
from rmpdata.metrics.waymo.trajectory_types import map_bucket, speed_scale

# --- per-sample scores -------------------------------------------------------------------------------


@dataclass(frozen=True)
class WaymoSampleScores:
    """Per-sample measurements of one batch; NaN where the official code records no measurement.

    Attributes:
        object_type: (A,) int8; bucket: (A,) int8 mAP bucket (-1: skipped for mAP).
        min_ade, min_fde, miss, overlap: (A, M) float64.
        pr_confidence: (A, K) raw confidences.
        pr_included, pr_true_positive: (A, M, K) bool, PR samples of mAP.
        soft_included, soft_true_positive: (A, M, K) bool, PR samples of Soft mAP.
        measured: (A, M) bool, the sample counts as a ground-truth trajectory of its bucket.
    """

    object_type: Int8Array
    bucket: Int8Array
    min_ade: FloatArray
    min_fde: FloatArray
    miss: FloatArray
    overlap: FloatArray
    pr_confidence: FloatArray
    pr_included: BoolArray
    pr_true_positive: BoolArray
    soft_included: BoolArray
    soft_true_positive: BoolArray
    measured: BoolArray


def _rounded(x: FloatArray, config: WaymoMetricsConfig) -> FloatArray:
    """``x`` (any shape) as float64, through float32 first when the official float arithmetic is replayed."""
    x = np.asarray(x)
    return x.astype(np.float32).astype(np.float64) if config.float32_like_official else x.astype(np.float64)


def score_samples(
    gt: WaymoGroundTruth,
    predictions: WaymoPredictionBatch,
    config: WaymoMetricsConfig | None = None,
    *,
    overlap_chunk_pairs: int = 1 << 18,
) -> WaymoSampleScores:
    """All per-sample Waymo measurements of a batch, vectorised over samples, modes, objects and steps.

    Only the first ``config.max_predictions`` modes are used (submission order). For joint samples a
    mode's ADE/FDE is the mean over its objects (only if every object has a value) and it matches only
    if every object matches (W3-W5).
    """
    config = config or WaymoMetricsConfig()
    track, joint_xy = predictions.joint()
    k_max = min(config.max_predictions, joint_xy.shape[1])
    pred_xy = _rounded(joint_xy[:, :k_max], config)  # (A, K, J, P, 2)
    confidence = _rounded(predictions.confidence[:, :k_max], config)
    mode_valid = np.asarray(predictions.mode_valid[:, :k_max], dtype=bool)
    # The op normalises the confidences over *all* submitted modes before keeping the first K.
    all_valid = np.asarray(predictions.mode_valid, dtype=bool)
    submitted = np.where(all_valid, _rounded(predictions.confidence, config), 0.0)
    if config.float32_like_official:
        # GetNormalizedConfidences adds the float confidences one by one in a float (cumsum is
        # sequential, unlike sum) and divides in float.
        total_confidence = np.cumsum(submitted.astype(np.float32), axis=1, dtype=np.float32)[:, -1]
    else:
        total_confidence = submitted.sum(axis=1)
    num_points = pred_xy.shape[3]
    if num_points != config.num_prediction_points:
        raise ValueError(
            f"predictions have {num_points} points, the config expects {config.num_prediction_points}"
        )
    steps = np.array([s.measurement_step for s in config.step_configurations], dtype=np.int64)
    present = track >= 0  # (A, J)
    rows = np.where(present, track, 0)
    num_objects = present.sum(axis=1)  # (A,)

    gt_valid = gt.valid[rows, 1:] & present[..., None]  # (A, J, P)
    gt_xy = gt.xy[rows, 1:]  # (A, J, P, 2)
    gt_heading = gt.heading[rows, 1:].astype(np.float32).astype(np.float64)
    err = pred_xy - gt_xy[:, None]  # (A, K, J, P, 2)
    dist = np.hypot(err[..., 0], err[..., 1])
    dist = np.where(gt_valid[:, None], dist, 0.0)

    # minADE / minFDE (W3, W4): per object, then the mean over the joint prediction's objects.
    cum_err = np.cumsum(dist, axis=-1)[..., steps]  # (A, K, J, M)
    cum_cnt = np.cumsum(gt_valid, axis=-1)[..., steps]  # (A, J, M)
    with np.errstate(invalid="ignore", divide="ignore"):
        ade = np.where(present[:, None, :, None], cum_err / cum_cnt[:, None], 0.0)
    absent = ~present[:, :, None]
    # asarray: the stubs type .all(axis=...) as possibly a scalar.
    ade_ok = mode_valid[:, :, None] & np.asarray(((cum_cnt > 0) | absent).all(axis=1))[:, None, :]
    fde = dist[..., steps]
    gv_steps = gt_valid[..., steps]  # (A, J, M)
    fde_ok = mode_valid[:, :, None] & np.asarray((gv_steps | absent).all(axis=1))[:, None, :]
    min_ade = _masked_min(ade.sum(axis=2) / num_objects[:, None, None], ade_ok)
    min_fde = _masked_min(fde.sum(axis=2) / num_objects[:, None, None], fde_ok)

    # Match test (W5): error in the GT frame at the measurement step, scaled by the current speed.
    cos, sin = np.cos(gt_heading[..., steps]), np.sin(gt_heading[..., steps])  # (A, J, M)
    ex, ey = err[..., steps, 0], err[..., steps, 1]  # (A, K, J, M)
    longitudinal = ex * cos[:, None] + ey * sin[:, None]
    lateral = -ex * sin[:, None] + ey * cos[:, None]
    # SpeedScaleFactor takes std::hypot of the float velocity components: a float32 speed.
    scale = speed_scale(_rounded(gt.speed[rows], config), config)[:, None, :, None]  # (A, 1, J, 1)
    lat_thr = np.array([config._value(s.lateral_miss_threshold) for s in config.step_configurations])
    lon_thr = np.array([config._value(s.longitudinal_miss_threshold) for s in config.step_configurations])
    hit = (np.abs(lateral) / scale <= lat_thr) & (np.abs(longitudinal) / scale <= lon_thr)
    hit = np.asarray((hit | absent[:, None]).all(axis=2))  # (A, K, M)
    measurable = fde_ok  # (A, K, M): a match needs what the FDE needs, every object's GT at the step
    match = hit & measurable
    any_measurable = measurable.any(axis=1)
    miss = np.where(any_measurable, np.where(match.any(axis=1), 0.0, 1.0), np.nan)

    # mAP / Soft mAP samples (W8): modes sorted by raw confidence, descending; stable for ties.
    order = np.argsort(np.where(mode_valid, -confidence, np.inf), axis=1, kind="stable")
    sorted_match = np.take_along_axis(match, order[:, :, None], axis=1)
    first_match = sorted_match & (np.cumsum(sorted_match, axis=1) == 1)
    first_match = np.take_along_axis(first_match, np.argsort(order, axis=1)[:, :, None], axis=1)
    pr_included = measurable.transpose(0, 2, 1)  # (A, M, K)
    pr_tp = first_match.transpose(0, 2, 1)
    soft_included = pr_included & ~(match.transpose(0, 2, 1) & ~pr_tp)

    overlap = _overlap_rate_samples(
        gt, track, pred_xy, confidence, mode_valid, total_confidence, steps, config, overlap_chunk_pairs
    )

    # Type of a sample: the highest-priority object type; bucket: highest-priority classifiable
    # trajectory type (-1 if none), right U-turns binned with right turns.
    type_priority = np.where(present, OBJECT_TYPE_PRIORITY[gt.object_type[rows]], -1)
    object_type = gt.object_type[rows][np.arange(rows.shape[0]), np.argmax(type_priority, axis=1)]
    trajectory_type = gt.trajectory_type[rows]
    classified = present & (trajectory_type >= 0)
    traj_priority = np.where(classified, TRAJECTORY_TYPE_PRIORITY[np.maximum(trajectory_type, 0)], -1)
    best = trajectory_type[np.arange(rows.shape[0]), np.argmax(traj_priority, axis=1)]
    bucket = map_bucket(np.where(classified.any(axis=1), best, UNCLASSIFIED))
    return WaymoSampleScores(
        object_type=np.asarray(object_type, dtype=np.int8),
        bucket=bucket,
        min_ade=min_ade,
        min_fde=min_fde,
        miss=miss,
        overlap=overlap,
        pr_confidence=confidence,
        pr_included=pr_included,
        pr_true_positive=pr_tp,
        soft_included=soft_included,
        soft_true_positive=pr_tp,
        measured=any_measurable,
    )


def _masked_min(values: FloatArray, ok: BoolArray) -> FloatArray:
    """Minimum over axis 1 of ``values`` where ``ok``; NaN where nothing is ok. (A, K, M) -> (A, M)."""
    best = np.where(ok, values, np.inf).min(axis=1)
    return np.where(np.isfinite(best), best, np.nan)
