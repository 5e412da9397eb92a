"""Waymo metric constants and configuration: object and trajectory-type enums, measurement steps, :class:`WaymoMetricsConfig` (the challenge's thresholds, as the official protos store them)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np

from rmpdata.arrays import IntArray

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
        """Index of the current state in a ground-truth track (10)."""
        return self.track_history_samples

    def prediction_track_steps(self) -> IntArray:
        """(P,) track step of every prediction index: ``(p + 1) * ratio + history`` (15, 20, ..., 90)."""
        p = np.arange(self.num_prediction_points)
        return (p + 1) * self.step_ratio + self.track_history_samples

    def _value(self, x: float) -> float:
        return float(np.float32(x)) if self.float32_like_official else float(x)


def challenge_config(**overrides: object) -> WaymoMetricsConfig:
    """The challenge configuration (``GetChallengeConfig``), with optional field overrides."""
    return WaymoMetricsConfig(**overrides)  # type: ignore[arg-type]
