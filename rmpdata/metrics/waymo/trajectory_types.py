"""Trajectory geometry of the Waymo metrics: angle normalisation, 10 Hz subsampling, the speed scale of the miss thresholds, predicted headings and the official trajectory-type classification (straight, turns, U-turn, stationary)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from rmpdata.arrays import BoolArray, Float32Array, FloatArray, Int8Array
from rmpdata.metrics.waymo.config import UNCLASSIFIED, TrajectoryType, WaymoMetricsConfig

# --- geometry helpers --------------------------------------------------------------------------------


def normalize_angle(angle: FloatArray) -> FloatArray:
    """Wrap angles (rad) to [-pi, pi)."""
    return np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi


def normalize_angle_float32(angle: FloatArray | Float32Array) -> Float32Array:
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


def subsample_10hz(xy: FloatArray, config: WaymoMetricsConfig | None = None) -> FloatArray:
    """Keep the challenge points of a 10 Hz prediction: indices ratio-1, 2*ratio-1, ... (4, 9, ..., 79).

    Args:
        xy: (..., track_future_samples, 2) predicted points at the track rate [m].
        config: the rates (default :class:`WaymoMetricsConfig`).

    Returns:
        (..., P, 2) points at the prediction rate.
    """
    config = config or WaymoMetricsConfig()
    if xy.shape[-2] != config.track_future_samples:
        raise ValueError(
            f"expected {config.track_future_samples} points at the track rate, got {xy.shape[-2]}"
        )
    return xy[..., config.step_ratio - 1 :: config.step_ratio, :]


def speed_scale(speed: FloatArray, config: WaymoMetricsConfig) -> FloatArray:
    """Miss-threshold scale from the current speed (m/s): 0.5 below 1.4, 1.0 above 11, linear between.

    Args:
        speed: (A,) ground-truth speed at the current step [m/s].
        config: the speed bounds and scales.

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
    valid: BoolArray,
    xy: FloatArray,
    heading: FloatArray,
    velocity: FloatArray,
    *,
    start_step: int = 10,
    version: Literal["current", "legacy"] = "current",
) -> Int8Array:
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

    def assign(mask: BoolArray, value: int | int | Int8Array) -> None:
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


def map_bucket(trajectory_type: Int8Array) -> Int8Array:
    """MAP bucket of a trajectory type: RIGHT_U_TURN is binned with RIGHT_TURN; -1 stays -1."""
    t = np.asarray(trajectory_type, dtype=np.int8)
    return np.where(t == TrajectoryType.RIGHT_U_TURN, np.int8(TrajectoryType.RIGHT_TURN), t).astype(np.int8)


def predicted_headings(xy: FloatArray, mode: Literal["circular", "legacy"] = "circular") -> FloatArray:
    """Box heading at every predicted point from the path itself (``PredictionToPolygon``).

    Args:
        xy: (..., P, 2) predicted points [m], P >= 2.
        mode: ``circular`` (the mean direction, 2025+) or ``legacy`` ((a + b) / 2).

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
