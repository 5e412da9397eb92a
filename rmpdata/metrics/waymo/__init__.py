"""Waymo Open Motion Dataset challenge metrics, without TensorFlow.

minADE, minFDE, miss rate, overlap rate, mAP and Soft mAP per (object type, measurement step), exactly as
the official C++ op (``motion_metrics.cc``) defines them, plus Soft mAP (which the op does not return)
and the leaderboard averages. Definitions and constants: ``shared/spec/metrics.md`` W1-W8.

Everything is vectorised over all predicted objects of a batch of scenarios at once; statistics
accumulate across batches in :class:`WaymoAccumulator`, so a whole split streams in bounded memory.

Conventions (arrays, units):

- ``P`` = number of prediction points (16 at the challenge's 2 Hz), ``K`` = modes kept (<= 6),
  ``M`` = number of measurement steps (3: prediction indices 5, 9, 15 = 3, 5, 8 s).
- Positions in metres, world frame; headings in radians; speeds in m/s.
- A *sample* is one predicted object (the motion-prediction challenge: one ``MultimodalPrediction``
  per object, each joint prediction holding that object's single trajectory).

The official protos store thresholds, speed bounds, predicted points and confidences as 32-bit floats;
the C++ code compares double errors with those float values. This module does the same (see
:attr:`WaymoMetricsConfig.float32_like_official`), so e.g. an error of exactly 1.8 m is above the
float32 threshold 1.79999995 m and counts as a miss, as it does on the leaderboard; where the C++ code
computes in ``float`` (speed, confidence normalisation, AP, the trajectory-type heading difference)
this module does too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal

import numpy as np

from rmpdata.geometry import index_within_groups

# --- enums -------------------------------------------------------------------------------------------

#: Waymo ``Track.ObjectType`` values.
TYPE_UNSET, TYPE_VEHICLE, TYPE_PEDESTRIAN, TYPE_CYCLIST, TYPE_OTHER = 0, 1, 2, 3, 4
OBJECT_TYPE_NAMES: dict[int, str] = {
    TYPE_UNSET: "TYPE_UNSET",
    TYPE_VEHICLE: "TYPE_VEHICLE",
    TYPE_PEDESTRIAN: "TYPE_PEDESTRIAN",
    TYPE_CYCLIST: "TYPE_CYCLIST",
    TYPE_OTHER: "TYPE_OTHER",
}
#: Types the challenge reports, in the op's output order.
REPORTED_OBJECT_TYPES: tuple[int, ...] = (TYPE_VEHICLE, TYPE_PEDESTRIAN, TYPE_CYCLIST)
#: rmpdata ``agents.object_type`` -> Waymo ObjectType (WOMD converts only vehicle/pedestrian/cyclist/
#: other/unknown; the rest is a documented best fit for other sources).
WAYMO_OBJECT_TYPE: dict[str, int] = {
    "vehicle": TYPE_VEHICLE,
    "bus": TYPE_VEHICLE,
    "pedestrian": TYPE_PEDESTRIAN,
    "cyclist": TYPE_CYCLIST,
    "motorcyclist": TYPE_CYCLIST,
    "unknown": TYPE_UNSET,
}


class TrajectoryType(IntEnum):
    """Trajectory-shape buckets of mAP (Waymo ``TrajectoryType``)."""

    STATIONARY = 0
    STRAIGHT = 1
    STRAIGHT_LEFT = 2
    STRAIGHT_RIGHT = 3
    LEFT_U_TURN = 4
    LEFT_TURN = 5
    RIGHT_U_TURN = 6
    RIGHT_TURN = 7


NUM_TRAJECTORY_TYPES = 8
UNCLASSIFIED = -1

# --- config ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepConfig:
    """One measurement step: prediction index and miss thresholds (m) in the ground truth's frame."""

    measurement_step: int
    lateral_miss_threshold: float
    longitudinal_miss_threshold: float


CHALLENGE_STEPS: tuple[StepConfig, ...] = (
    StepConfig(5, 1.0, 2.0),
    StepConfig(9, 1.8, 3.6),
    StepConfig(15, 3.0, 6.0),
)


@dataclass(frozen=True)
class WaymoMetricsConfig:
    """``MotionMetricsConfig`` with the challenge values, plus rmpdata's variant switches.

    Attributes:
        trajectory_types: ``"current"`` (since 2024-03, commit 62b97ad) or ``"legacy"`` (2021-2023)
            trajectory-type classifier for the mAP buckets.
        overlap_heading: ``"circular"`` (since 2025-03) or ``"legacy"`` ((a + b) / 2) mean of the
            incoming and outgoing segment directions for the predicted boxes.
        float32_like_official: round predicted points, confidences, thresholds and speed bounds to
            float32 as the protos do, and replay the op's float arithmetic: the current speed
            (``std::hypot`` of floats), the overlap's confidence normalisation (float sum and
            division) and the AP's precision, recall and rectangles (floats). The trajectory-type
            classifier always follows the C++ precision.
    """

    track_steps_per_second: int = 10
    prediction_steps_per_second: int = 2
    track_history_samples: int = 10
    track_future_samples: int = 80
    speed_lower_bound: float = 1.4
    speed_upper_bound: float = 11.0
    speed_scale_lower: float = 0.5
    speed_scale_upper: float = 1.0
    step_configurations: tuple[StepConfig, ...] = CHALLENGE_STEPS
    max_predictions: int = 6
    trajectory_types: Literal["current", "legacy"] = "current"
    overlap_heading: Literal["circular", "legacy"] = "circular"
    float32_like_official: bool = True

    def __post_init__(self) -> None:
        if self.prediction_steps_per_second > self.track_steps_per_second:
            raise ValueError("prediction_steps_per_second cannot be greater than track_steps_per_second")
        if self.track_steps_per_second % self.prediction_steps_per_second:
            raise ValueError(
                "track_steps_per_second must be an integer multiple of prediction_steps_per_second"
            )
        for step in self.step_configurations:
            if not 0 <= step.measurement_step < self.num_prediction_points:
                raise ValueError(f"measurement step {step.measurement_step} is outside the prediction")
        if self.max_predictions < 1:
            raise ValueError("max_predictions (K) must be at least 1")
        if self.speed_lower_bound >= self.speed_upper_bound:
            raise ValueError("speed_upper_bound must be greater than speed_lower_bound")
        if self.trajectory_types not in ("current", "legacy"):
            raise ValueError("trajectory_types must be 'current' or 'legacy'")
        if self.overlap_heading not in ("circular", "legacy"):
            raise ValueError("overlap_heading must be 'circular' or 'legacy'")

    @property
    def step_ratio(self) -> int:
        """Track steps per prediction step (5)."""
        return self.track_steps_per_second // self.prediction_steps_per_second

    @property
    def num_prediction_points(self) -> int:
        """Points of a submitted trajectory (16)."""
        return self.track_future_samples * self.prediction_steps_per_second // self.track_steps_per_second

    @property
    def num_track_steps(self) -> int:
        """States per ground-truth track (91)."""
        return self.track_history_samples + self.track_future_samples + 1

    @property
    def current_step(self) -> int:
        return self.track_history_samples

    def prediction_track_steps(self) -> np.ndarray:
        """(P,) track step of every prediction index: ``(p + 1) * ratio + history`` (15, 20, ..., 90)."""
        p = np.arange(self.num_prediction_points)
        return (p + 1) * self.step_ratio + self.track_history_samples

    def _value(self, x: float) -> float:
        return float(np.float32(x)) if self.float32_like_official else float(x)


def challenge_config(**overrides: object) -> WaymoMetricsConfig:
    """The challenge configuration (``GetChallengeConfig``), with optional field overrides."""
    return WaymoMetricsConfig(**overrides)  # type: ignore[arg-type]


# --- geometry helpers --------------------------------------------------------------------------------


def normalize_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi


def normalize_angle_float32(angle: np.ndarray) -> np.ndarray:
    """Wrap float32 angles (rad) to [-pi, pi) with the single-precision steps of the C++ code.

    ``ClassifyTrack`` wraps a ``float`` heading difference with ``NormalizeAngle<float>``
    (``WrapToRange(-pi, pi, x)`` = ``PositiveModulo(x + pi, 2 pi) - pi``, every operation in float32),
    which shifts values by up to an ulp of ``x + pi``: e.g. a difference one ulp below pi/6 comes out
    at pi/6 or above. Replaying the same float32 operations keeps the STRAIGHT boundary exact.

    Args:
        angle: (...) rad, rounded to float32.
    Returns:
        (...) float32 rad in [-pi, pi).
    """
    f32 = np.float32
    x = np.asarray(angle, dtype=f32)
    low, high = f32(-np.pi), f32(np.pi)
    span = f32(high - low)
    shifted = x - low  # float32 - float32 stays float32
    quotient = np.trunc(shifted * (f32(1.0) / span))
    modulo = shifted - quotient * span
    wrapped = modulo + span
    positive = np.where(modulo >= 0, modulo, np.where(wrapped >= span, f32(0.0), wrapped)).astype(f32)
    return (positive + low).astype(f32)


def subsample_10hz(xy: np.ndarray, config: WaymoMetricsConfig | None = None) -> np.ndarray:
    """Keep the challenge points of a 10 Hz prediction: indices ratio-1, 2*ratio-1, ... (4, 9, ..., 79).

    Args:
        xy: (..., track_future_samples, 2) predicted points at the track rate.
    Returns:
        (..., P, 2) points at the prediction rate.
    """
    config = config or WaymoMetricsConfig()
    if xy.shape[-2] != config.track_future_samples:
        raise ValueError(
            f"expected {config.track_future_samples} points at the track rate, got {xy.shape[-2]}"
        )
    return xy[..., config.step_ratio - 1 :: config.step_ratio, :]


def speed_scale(speed: np.ndarray, config: WaymoMetricsConfig) -> np.ndarray:
    """Miss-threshold scale from the current speed (m/s): 0.5 below 1.4, 1.0 above 11, linear between.

    Args:
        speed: (A,) ground-truth speed at the current step.
    Returns:
        (A,) scale factors.
    """
    lo, hi = config._value(config.speed_lower_bound), config._value(config.speed_upper_bound)
    s_lo, s_hi = config._value(config.speed_scale_lower), config._value(config.speed_scale_upper)
    speed = np.asarray(speed, dtype=np.float64)
    fraction = (speed - lo) / (hi - lo)
    scale = s_lo + (s_hi - s_lo) * fraction
    return np.where(speed < lo, s_lo, np.where(speed > hi, s_hi, scale))


def classify_trajectories(
    valid: np.ndarray,
    xy: np.ndarray,
    heading: np.ndarray,
    velocity: np.ndarray,
    *,
    start_step: int = 10,
    version: Literal["current", "legacy"] = "current",
) -> np.ndarray:
    """Trajectory type of each ground-truth track (``ClassifyTrack``), vectorised.

    The end state is the last valid one after ``start_step`` (whole future, independent of the
    measurement step). Precision follows the C++ code: dx, dy, heading_diff and speeds are ``float``
    there (the heading difference wrapped in float32, see :func:`normalize_angle_float32`), while the
    displacement and the two tests that read the rotated vector directly (``|dy| < 2.5`` for
    STRAIGHT and, in the legacy rules, ``dx < -5`` for RIGHT_U_TURN) use ``double``.

    Args:
        valid: (N, T) bool.
        xy: (N, T, 2) centres (m).
        heading: (N, T) rad.
        velocity: (N, T, 2) m/s.
        start_step: the current step (10).
        version: ``"current"`` or ``"legacy"`` rules (spec W7).
    Returns:
        (N,) int8 :class:`TrajectoryType` values, ``-1`` where the start state is invalid or no later
        state is valid. RIGHT_U_TURN is *not* merged here (see :func:`map_bucket`).
    """
    valid = np.asarray(valid, dtype=bool)
    n, t = valid.shape
    out = np.full(n, UNCLASSIFIED, dtype=np.int8)
    if n == 0 or start_step >= t - 1:
        return out
    future = valid[:, start_step + 1 :]
    has_end = future.any(axis=1)
    last = t - 1 - np.argmax(future[:, ::-1], axis=1)
    ok = has_end & valid[:, start_step]
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        return out
    end = last[rows]
    start_xy = xy[rows, start_step].astype(np.float64)
    end_xy = xy[rows, end].astype(np.float64)
    delta = end_xy - start_xy
    displacement = np.hypot(delta[:, 0], delta[:, 1])
    h0_f32 = heading[rows, start_step].astype(np.float32)
    raw_diff = heading[rows, end].astype(np.float32) - h0_f32  # float - float: a float32 difference
    heading_diff = normalize_angle_float32(raw_diff) if version == "current" else raw_diff
    h0 = h0_f32.astype(np.float64)
    cos, sin = np.cos(-h0), np.sin(-h0)
    dx_double = cos * delta[:, 0] - sin * delta[:, 1]
    dy_double = sin * delta[:, 0] + cos * delta[:, 1]
    dx, dy = dx_double.astype(np.float32), dy_double.astype(np.float32)
    v0 = velocity[rows, start_step].astype(np.float32)
    v1 = velocity[rows, end].astype(np.float32)
    max_speed = np.maximum(np.hypot(v0[:, 0], v0[:, 1]), np.hypot(v1[:, 0], v1[:, 1]))

    f32 = np.float32
    if version == "current":
        stationary_displacement, straight_lateral, u_turn_longitudinal = f32(3.0), f32(2.5), f32(0.0)
    else:
        stationary_displacement, straight_lateral, u_turn_longitudinal = f32(5.0), f32(5.0), f32(-5.0)
    straight_heading = f32(np.pi / 6.0)

    result = np.empty(rows.size, dtype=np.int8)
    decided = np.zeros(rows.size, dtype=bool)

    def assign(mask: np.ndarray, value: int | np.ndarray) -> None:
        take = mask & ~decided
        result[take] = value if np.isscalar(value) else np.asarray(value)[take]
        decided[take] = True

    assign(
        (max_speed < f32(2.0)) & (displacement < float(stationary_displacement)), TrajectoryType.STATIONARY
    )
    straight = np.abs(heading_diff) < straight_heading
    # The C++ code tests |normalized_delta.y()| (double) here, not the float dy.
    assign(straight & (np.abs(dy_double) < float(straight_lateral)), TrajectoryType.STRAIGHT)
    assign(
        straight,
        np.where(dy < 0, TrajectoryType.STRAIGHT_RIGHT, TrajectoryType.STRAIGHT_LEFT).astype(np.int8),
    )
    right = dy < 0 if version == "current" else (heading_diff < -straight_heading) & (dy < 0)
    # Legacy rules compared normalized_delta.x() (double) for the right U-turn, the float dx elsewhere.
    right_dx = dx if version == "current" else dx_double
    assign(
        right,
        np.where(
            right_dx < u_turn_longitudinal, TrajectoryType.RIGHT_U_TURN, TrajectoryType.RIGHT_TURN
        ).astype(np.int8),
    )
    assign(
        np.ones(rows.size, dtype=bool),
        np.where(dx < u_turn_longitudinal, TrajectoryType.LEFT_U_TURN, TrajectoryType.LEFT_TURN).astype(
            np.int8
        ),
    )
    out[rows] = result
    return out


def map_bucket(trajectory_type: np.ndarray) -> np.ndarray:
    """mAP bucket of a trajectory type: RIGHT_U_TURN is binned with RIGHT_TURN; -1 stays -1."""
    t = np.asarray(trajectory_type, dtype=np.int8)
    return np.where(t == TrajectoryType.RIGHT_U_TURN, np.int8(TrajectoryType.RIGHT_TURN), t).astype(np.int8)


def predicted_headings(xy: np.ndarray, mode: Literal["circular", "legacy"] = "circular") -> np.ndarray:
    """Box heading at every predicted point from the path itself (``PredictionToPolygon``).

    Args:
        xy: (..., P, 2) predicted points, P >= 2.
    Returns:
        (..., P) rad: first point uses segment 0->1, the last the final segment, the others the mean of
        the outgoing and incoming segment directions (circular mean, or (a + b) / 2 for ``legacy``).
    """
    seg = np.diff(xy, axis=-2)
    angle = np.arctan2(seg[..., 1], seg[..., 0])
    out = np.empty(xy.shape[:-1], dtype=np.float64)
    out[..., 0] = angle[..., 0]
    out[..., -1] = angle[..., -1]
    nxt, prev = angle[..., 1:], angle[..., :-1]
    if mode == "circular":
        out[..., 1:-1] = np.arctan2(np.sin(nxt) + np.sin(prev), np.cos(nxt) + np.cos(prev))
    else:
        out[..., 1:-1] = (nxt + prev) / 2.0
    return out


def boxes_intersect(
    center_a: np.ndarray,
    heading_a: np.ndarray,
    length_a: np.ndarray,
    width_a: np.ndarray,
    center_b: np.ndarray,
    heading_b: np.ndarray,
    length_b: np.ndarray,
    width_b: np.ndarray,
) -> np.ndarray:
    """Whether pairs of oriented boxes intersect with positive area (separating-axis test).

    Two convex boxes with positive area have a positive-area intersection exactly when no edge normal
    separates them, touching included as separated; a box with zero length or width has no area.

    Args:
        center_a, center_b: (n, 2) m; heading_a, heading_b: (n,) rad; length/width: (n,) m.
    Returns:
        (n,) bool.
    """
    d = center_b - center_a
    ca, sa = np.cos(heading_a), np.sin(heading_a)
    cb, sb = np.cos(heading_b), np.sin(heading_b)
    hla, hwa, hlb, hwb = length_a / 2.0, width_a / 2.0, length_b / 2.0, width_b / 2.0
    cos_rel = np.abs(ca * cb + sa * sb)
    sin_rel = np.abs(sa * cb - ca * sb)
    # Projections of the centre offset onto the four edge normals, against the sum of the radii.
    sep = np.abs(d[:, 0] * ca + d[:, 1] * sa) >= hla + hlb * cos_rel + hwb * sin_rel
    sep |= np.abs(-d[:, 0] * sa + d[:, 1] * ca) >= hwa + hlb * sin_rel + hwb * cos_rel
    sep |= np.abs(d[:, 0] * cb + d[:, 1] * sb) >= hlb + hla * cos_rel + hwa * sin_rel
    sep |= np.abs(-d[:, 0] * sb + d[:, 1] * cb) >= hwb + hla * sin_rel + hwa * cos_rel
    has_area = (length_a > 0) & (width_a > 0) & (length_b > 0) & (width_b > 0)
    return ~sep & has_area


# --- inputs ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WaymoGroundTruth:
    """Ground truth of a batch of scenarios, sampled at the current step and the P prediction steps.

    Column 0 of every (N, 1 + P) array is the current step (10); column 1 + p is track step
    ``(p + 1) * 5 + 10``. Every track of the batch is here (all are obstacles for the overlap rate).

    Attributes:
        scenario_index: (N,) int64, non-decreasing: the track's scenario within the batch.
        valid: (N, 1 + P) bool.
        xy: (N, 1 + P, 2) box centres (m).
        heading: (N, 1 + P) rad.
        length, width: (N, 1 + P) m, 0 where invalid (as in the WOMD files).
        speed: (N,) m/s, ground-truth speed at the current step.
        object_type: (N,) int8 Waymo ObjectType.
        trajectory_type: (N,) int8 :class:`TrajectoryType` from :func:`classify_trajectories` (needed
            for predicted tracks only; -1 elsewhere or when unclassifiable).
    """

    scenario_index: np.ndarray
    valid: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    length: np.ndarray
    width: np.ndarray
    speed: np.ndarray
    object_type: np.ndarray
    trajectory_type: np.ndarray

    @property
    def num_tracks(self) -> int:
        return int(self.valid.shape[0])


@dataclass(frozen=True)
class WaymoPredictionBatch:
    """Predictions of a batch: one sample (``MultimodalPrediction``) per predicted object or group.

    Single-object samples (the motion-prediction challenge) use ``track`` (A,) and ``xy``
    (A, K, P, 2). Joint samples (the interaction challenge: each mode is one joint prediction of J
    objects with one confidence) use ``track`` (A, J), -1 for padding, and ``xy`` (A, K, J, P, 2).

    Attributes:
        track: row(s) of the predicted object(s) in :class:`WaymoGroundTruth`.
        xy: predicted points (m) at the prediction rate, modes in submission order.
        confidence: (A, K) raw confidences (not normalised).
        mode_valid: (A, K) bool, False for padding of samples with fewer than K modes (each sample has
            at least one mode; valid modes come first).
    """

    track: np.ndarray
    xy: np.ndarray
    confidence: np.ndarray
    mode_valid: np.ndarray

    @property
    def num_samples(self) -> int:
        return int(self.track.shape[0])

    def joint(self) -> tuple[np.ndarray, np.ndarray]:
        """``track`` as (A, J) and ``xy`` as (A, K, J, P, 2) (J = 1 for single-object samples)."""
        track = np.asarray(self.track, dtype=np.int64)
        if track.ndim == 1:
            return track[:, None], np.asarray(self.xy)[:, :, None]
        return track, np.asarray(self.xy)


#: ``GetObjectTypePriority``: the type of a joint sample is its highest-priority object's.
OBJECT_TYPE_PRIORITY = np.array([0, 2, 3, 4, 1], dtype=np.int8)  # by enum: UNSET, VEHICLE, PED, CYC, OTHER
#: ``GetTrajectoryTypePriority``, indexed by TrajectoryType value.
TRAJECTORY_TYPE_PRIORITY = np.array([0, 1, 3, 2, 6, 5, 7, 4], dtype=np.int8)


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

    object_type: np.ndarray
    bucket: np.ndarray
    min_ade: np.ndarray
    min_fde: np.ndarray
    miss: np.ndarray
    overlap: np.ndarray
    pr_confidence: np.ndarray
    pr_included: np.ndarray
    pr_true_positive: np.ndarray
    soft_included: np.ndarray
    soft_true_positive: np.ndarray
    measured: np.ndarray


def _rounded(x: np.ndarray, config: WaymoMetricsConfig) -> np.ndarray:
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
    ade_ok = mode_valid[:, :, None] & ((cum_cnt > 0) | absent).all(axis=1)[:, None, :]
    fde = dist[..., steps]
    gv_steps = gt_valid[..., steps]  # (A, J, M)
    fde_ok = mode_valid[:, :, None] & (gv_steps | absent).all(axis=1)[:, None, :]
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
    hit = (hit | absent[:, None]).all(axis=2)  # (A, K, M)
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


def _masked_min(values: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Minimum over axis 1 of ``values`` where ``ok``; NaN where nothing is ok. (A, K, M) -> (A, M)."""
    best = np.where(ok, values, np.inf).min(axis=1)
    return np.where(np.isfinite(best), best, np.nan)


def _overlap_rate_samples(
    gt: WaymoGroundTruth,
    track: np.ndarray,
    pred_xy: np.ndarray,
    confidence: np.ndarray,
    mode_valid: np.ndarray,
    total_confidence: np.ndarray,
    steps: np.ndarray,
    config: WaymoMetricsConfig,
    chunk_pairs: int,
) -> np.ndarray:
    """Overlap measurement (0/1) of each sample at each measurement step (W6). Returns (A, M).

    Args: track (A, J) rows (-1 padding); pred_xy (A, K, J, P, 2); total_confidence (A,) sum over
    all submitted modes (the normaliser; float32 when the op's float arithmetic is replayed, and then
    the division is float32 too).
    """
    num_samples, _, _, num_points, _ = pred_xy.shape
    overlap_at_point = np.zeros((num_samples, num_points), dtype=bool)
    if num_samples:
        # Highest normalised confidence among the first K (uniform when they sum to 0; ties -> first).
        total = total_confidence[:, None]
        uniform = np.broadcast_to(1.0 / mode_valid.sum(axis=1, keepdims=True), confidence.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            normalized = np.where(total == 0.0, uniform, confidence.astype(total.dtype) / total)
        chosen = np.argmax(np.where(mode_valid, normalized, -np.inf), axis=1)
        sample, obj = np.nonzero(track >= 0)  # every object of every sample, flattened
        rows = track[sample, obj]
        path = pred_xy[sample, chosen[sample], obj]  # (n, P, 2)
        heading = predicted_headings(path, config.overlap_heading)
        length = np.nan_to_num(gt.length[rows, 1:]) * gt.valid[rows, 1:]
        width = np.nan_to_num(gt.width[rows, 1:]) * gt.valid[rows, 1:]
        per_object = np.zeros((rows.size, num_points), dtype=bool)
        _find_overlaps(gt, rows, path, heading, length, width, per_object, chunk_pairs)
        np.logical_or.at(overlap_at_point, sample, per_object)
    # An overlap at any point up to the measurement step counts once.
    cumulative = np.logical_or.accumulate(overlap_at_point, axis=1)
    return cumulative[:, steps].astype(np.float64)


def _find_overlaps(
    gt: WaymoGroundTruth,
    rows: np.ndarray,
    path: np.ndarray,
    heading: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    out: np.ndarray,
    chunk_pairs: int,
) -> None:
    """Set ``out[a, p]`` where sample a's box at point p overlaps another track's GT box."""
    obstacle = np.flatnonzero(gt.valid[:, 0])  # valid at the current step
    if obstacle.size == 0:
        return
    obs_scenario = gt.scenario_index[obstacle]
    sample_scenario = gt.scenario_index[rows]
    first = np.searchsorted(obs_scenario, sample_scenario, side="left")
    count = np.searchsorted(obs_scenario, sample_scenario, side="right") - first

    # Broad phase on whole trajectories: axis-aligned bounds over all points, padded by the
    # largest half diagonal, must intersect for any step to overlap.
    pred_reach = np.hypot(length, width) / 2.0  # (A, P), 0 for empty boxes
    pred_pad = pred_reach.max(axis=1)
    px, py = path[..., 0], path[..., 1]
    pred_x_lo, pred_x_hi = px.min(axis=1) - pred_pad, px.max(axis=1) + pred_pad
    pred_y_lo, pred_y_hi = py.min(axis=1) - pred_pad, py.max(axis=1) + pred_pad
    o_valid = gt.valid[obstacle, 1:]
    o_xy = gt.xy[obstacle, 1:]
    o_len = gt.length[obstacle, 1:]  # 0 where invalid (a WaymoGroundTruth invariant)
    o_wid = gt.width[obstacle, 1:]
    obs_reach = np.hypot(o_len, o_wid) / 2.0
    obs_pad = obs_reach.max(axis=1)
    # Obstacles never valid in the future get empty bounds (lo = +inf, hi = -inf).
    ox = np.ascontiguousarray(o_xy[..., 0])
    oy = np.ascontiguousarray(o_xy[..., 1])
    obs_x_lo = np.where(o_valid, ox, np.inf).min(axis=1) - obs_pad
    obs_x_hi = np.where(o_valid, ox, -np.inf).max(axis=1) + obs_pad
    obs_y_lo = np.where(o_valid, oy, np.inf).min(axis=1) - obs_pad
    obs_y_hi = np.where(o_valid, oy, -np.inf).max(axis=1) + obs_pad
    has_area = (length > 0).any(axis=1)
    pred_live = (length > 0) & (width > 0)

    num_samples = rows.size
    start = 0
    cum = np.cumsum(count)
    while start < num_samples:
        # Chunk samples so that a chunk's candidate pairs stay near ``chunk_pairs``.
        base = cum[start - 1] if start else 0
        stop = int(np.searchsorted(cum, base + chunk_pairs, side="right"))
        stop = max(stop, start + 1)
        sel = np.arange(start, min(stop, num_samples))
        start = sel[-1] + 1
        counts = count[sel]
        total = int(counts.sum())
        if total == 0:
            continue
        pair_sample = np.repeat(sel, counts)
        offsets = index_within_groups(counts)
        pair_obs = np.repeat(first[sel], counts) + offsets  # index into ``obstacle``
        keep = (obstacle[pair_obs] != rows[pair_sample]) & has_area[pair_sample]
        keep &= pred_x_lo[pair_sample] < obs_x_hi[pair_obs]
        keep &= obs_x_lo[pair_obs] < pred_x_hi[pair_sample]
        keep &= pred_y_lo[pair_sample] < obs_y_hi[pair_obs]
        keep &= obs_y_lo[pair_obs] < pred_y_hi[pair_sample]
        pair_sample, pair_obs = pair_sample[keep], pair_obs[keep]
        if pair_sample.size == 0:
            continue
        # Narrow phase per (pair, point): both boxes present and their circles overlap ...
        delta = path[pair_sample] - o_xy[pair_obs]  # (pairs, P, 2); NaN where the obstacle is invalid
        reach = pred_reach[pair_sample] + obs_reach[pair_obs]
        with np.errstate(invalid="ignore"):
            near = (
                (delta[..., 0] ** 2 + delta[..., 1] ** 2 < reach**2)
                & pred_live[pair_sample]
                & o_valid[pair_obs]
            )
        pair_index, pt = np.nonzero(near)
        if pair_index.size == 0:
            continue
        # ... then the exact oriented-box test.
        ps, po = pair_sample[pair_index], pair_obs[pair_index]
        ca, cb = path[ps, pt], o_xy[po, pt]
        hit = boxes_intersect(
            ca,
            heading[ps, pt],
            length[ps, pt],
            width[ps, pt],
            cb,
            gt.heading[obstacle[po], 1 + pt].astype(np.float32).astype(np.float64),
            o_len[po, pt],
            o_wid[po, pt],
        )
        out[ps[hit], pt[hit]] = True


# --- AP ----------------------------------------------------------------------------------------------


def average_precision(
    confidence: np.ndarray,
    true_positive: np.ndarray,
    num_ground_truth: int,
    *,
    float32_like_official: bool = True,
) -> float:
    """Interpolated average precision of pooled PR samples (``ComputeMeanAveragePrecision``).

    Samples are sorted by confidence (descending; false positives first among equal confidences); the
    area is that under the monotone precision envelope up to the largest recall reached, summed the
    op's way: walking back from the last point, each point whose precision is strictly higher than
    every later one closes a rectangle.

    Args:
        confidence: (S,) sample confidences; true_positive: (S,) bool; num_ground_truth: bucket's count.
        float32_like_official: precision and recall are ``float`` in the op's ``PrSample`` and each
            rectangle is a float product (added to a double total); ``False`` computes in float64.
    Returns:
        AP in [0, 1]; 0 for no samples.
    """
    confidence = np.asarray(confidence, dtype=np.float64)
    tp = np.asarray(true_positive, dtype=bool)
    if confidence.size == 0:
        return 0.0
    dtype = np.float32 if float32_like_official else np.float64
    order = np.lexsort((tp, -confidence))
    positives = np.cumsum(tp[order]).astype(dtype)
    precision = positives / np.arange(1, positives.size + 1).astype(dtype)
    recall = positives / dtype(num_ground_truth) if num_ground_truth else np.zeros_like(positives)
    # Records: points whose precision beats every later point's (the last point starts the walk).
    later_best = np.concatenate((np.maximum.accumulate(precision[::-1])[::-1][1:], [-np.inf]))
    record = np.flatnonzero(precision > later_best)  # ascending; always ends with the last point
    p_rec, r_rec = precision[record], recall[record]
    # Walking back: each record closes best.precision * (best.recall - record.recall), then the
    # leftmost record adds its whole recall; the double total adds the terms in that order.
    widths = (r_rec[1:] - r_rec[:-1]).astype(dtype)
    terms = np.concatenate(((p_rec[1:] * widths)[::-1], [r_rec[0] * p_rec[0]])).astype(np.float64)
    return float(np.cumsum(terms)[-1])


# --- accumulation across batches ---------------------------------------------------------------------


@dataclass
class _StepPool:
    ade_sum: np.ndarray
    ade_n: np.ndarray
    fde_sum: np.ndarray
    fde_n: np.ndarray
    miss_sum: np.ndarray
    miss_n: np.ndarray
    overlap_sum: np.ndarray
    overlap_n: np.ndarray
    num_gt: np.ndarray  # (types, buckets)
    pr: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    soft: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)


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

        def zeros() -> np.ndarray:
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
    chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    num_gt: np.ndarray,
    float32_like_official: bool,
) -> np.ndarray:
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
