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

Modules: :mod:`~rmpdata.metrics.waymo.config` (enums, configuration), :mod:`~rmpdata.metrics.waymo.trajectory_types`
(headings, subsampling, speed scale, trajectory types), :mod:`~rmpdata.metrics.waymo.inputs` (ground truth and
predictions), :mod:`~rmpdata.metrics.waymo.overlap`, :mod:`~rmpdata.metrics.waymo.scores` (per-sample scores),
:mod:`~rmpdata.metrics.waymo.average_precision` and :mod:`~rmpdata.metrics.waymo.accumulator` (across batches,
the result). Every public name is re-exported here.
"""

from rmpdata.metrics.waymo.accumulator import (
    WaymoAccumulator,
    WaymoBreakdown,
    WaymoResult,
    compute_waymo_metrics,
)
from rmpdata.metrics.waymo.average_precision import average_precision
from rmpdata.metrics.waymo.config import (
    CHALLENGE_STEPS,
    NUM_TRAJECTORY_TYPES,
    OBJECT_TYPE_NAMES,
    REPORTED_OBJECT_TYPES,
    TYPE_CYCLIST,
    TYPE_OTHER,
    TYPE_PEDESTRIAN,
    TYPE_UNSET,
    TYPE_VEHICLE,
    UNCLASSIFIED,
    WAYMO_OBJECT_TYPE,
    StepConfig,
    TrajectoryType,
    WaymoMetricsConfig,
    challenge_config,
)
from rmpdata.metrics.waymo.inputs import (
    OBJECT_TYPE_PRIORITY,
    TRAJECTORY_TYPE_PRIORITY,
    WaymoGroundTruth,
    WaymoPredictionBatch,
)
from rmpdata.metrics.waymo.overlap import boxes_intersect
from rmpdata.metrics.waymo.scores import WaymoSampleScores, score_samples
from rmpdata.metrics.waymo.trajectory_types import (
    classify_trajectories,
    map_bucket,
    normalize_angle,
    normalize_angle_float32,
    predicted_headings,
    speed_scale,
    subsample_10hz,
)

__all__ = [
    "CHALLENGE_STEPS",
    "NUM_TRAJECTORY_TYPES",
    "OBJECT_TYPE_NAMES",
    "OBJECT_TYPE_PRIORITY",
    "REPORTED_OBJECT_TYPES",
    "StepConfig",
    "TRAJECTORY_TYPE_PRIORITY",
    "TYPE_CYCLIST",
    "TYPE_OTHER",
    "TYPE_PEDESTRIAN",
    "TYPE_UNSET",
    "TYPE_VEHICLE",
    "TrajectoryType",
    "UNCLASSIFIED",
    "WAYMO_OBJECT_TYPE",
    "WaymoAccumulator",
    "WaymoBreakdown",
    "WaymoGroundTruth",
    "WaymoMetricsConfig",
    "WaymoPredictionBatch",
    "WaymoResult",
    "WaymoSampleScores",
    "average_precision",
    "boxes_intersect",
    "challenge_config",
    "classify_trajectories",
    "compute_waymo_metrics",
    "map_bucket",
    "normalize_angle",
    "normalize_angle_float32",
    "predicted_headings",
    "score_samples",
    "speed_scale",
    "subsample_10hz",
]
