"""Inputs of the Waymo metrics: ground truth and a batch of multimodal predictions, as arrays with their shapes and validity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rmpdata.arrays import BoolArray, FloatArray, Int8Array, IntArray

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

    scenario_index: IntArray
    valid: BoolArray
    xy: FloatArray
    heading: FloatArray
    length: FloatArray
    width: FloatArray
    speed: FloatArray
    object_type: Int8Array
    trajectory_type: Int8Array

    @property
    def num_tracks(self) -> int:
        """N, the ground-truth tracks."""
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

    track: IntArray
    xy: FloatArray
    confidence: FloatArray
    mode_valid: BoolArray

    @property
    def num_samples(self) -> int:
        """A, the prediction samples (one per object, or per joint prediction)."""
        return int(self.track.shape[0])

    def joint(self) -> tuple[IntArray, FloatArray]:
        """``track`` as (A, J) and ``xy`` as (A, K, J, P, 2) (J = 1 for single-object samples)."""
        track = np.asarray(self.track, dtype=np.int64)
        if track.ndim == 1:
            return track[:, None], np.asarray(self.xy)[:, :, None]
        return track, np.asarray(self.xy)


#: ``GetObjectTypePriority``: the type of a joint sample is its highest-priority object's.
OBJECT_TYPE_PRIORITY = np.array([0, 2, 3, 4, 1], dtype=np.int8)  # by enum: UNSET, VEHICLE, PED, CYC, OTHER
#: ``GetTrajectoryTypePriority``, indexed by TrajectoryType value.
TRAJECTORY_TYPE_PRIORITY = np.array([0, 1, 3, 2, 6, 5, 7, 4], dtype=np.int8)
