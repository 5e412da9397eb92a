"""Every rule of the trajectory-type classifier (current and legacy) and the bucket merge."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmpdata.metrics.waymo import TrajectoryType as T
from rmpdata.metrics.waymo import classify_trajectories, map_bucket, normalize_angle, normalize_angle_float32
from rmpdata.testing.metric_oracle import classify_track


def track(end_xy, end_heading, *, start_heading=0.0, speed=5.0, end_speed=None, valid_end=80, t_steps=81):
    """A start state at index 0 and the last valid state at ``valid_end`` (later states invalid)."""
    valid = np.zeros(t_steps, dtype=bool)
    valid[0] = True
    valid[valid_end] = True
    xy = np.zeros((t_steps, 2))
    xy[valid_end] = end_xy
    heading = np.zeros(t_steps)
    heading[0] = start_heading
    heading[valid_end] = end_heading
    vel = np.zeros((t_steps, 2))
    vel[0] = [speed, 0.0]
    vel[valid_end] = [speed if end_speed is None else end_speed, 0.0]
    return valid, xy, heading, vel


H170 = math.radians(170)
# 40 m ahead and 1 m to the right of a start heading of 170 deg, in world coordinates
WRAP_END = (40 * math.cos(H170) + math.sin(H170), 40 * math.sin(H170) - math.cos(H170))


def classify(tracks, version="current"):
    valid, xy, heading, vel = (np.stack(a) for a in zip(*tracks))
    out = classify_trajectories(valid, xy, heading, vel, start_step=0, version=version)
    # the literal per-track reference agrees
    for i in range(len(tracks)):
        ref = classify_track(
            valid[i].tolist(),
            [tuple(p) for p in xy[i]],
            heading[i].tolist(),
            [tuple(v) for v in vel[i]],
            0,
            version,
        )
        assert out[i] == ref
    return out.tolist()


CURRENT_CASES = {
    "stationary": (track((1.0, 0.5), 0.0, speed=1.0), T.STATIONARY),
    "slow_but_far_is_not_stationary": (track((3.5, 0.0), 0.0, speed=1.0), T.STRAIGHT),
    "fast_but_near_is_not_stationary": (track((2.0, 0.0), 0.0, speed=2.5), T.STRAIGHT),
    "straight": (track((40.0, 2.0), 0.1), T.STRAIGHT),
    "straight_left": (track((40.0, 3.0), 0.1), T.STRAIGHT_LEFT),
    "straight_right": (track((40.0, -3.0), -0.1), T.STRAIGHT_RIGHT),
    "right_turn": (track((20.0, -15.0), -math.pi / 2), T.RIGHT_TURN),
    "right_u_turn": (track((-2.0, -10.0), math.pi), T.RIGHT_U_TURN),
    "left_turn": (track((20.0, 15.0), math.pi / 2), T.LEFT_TURN),
    "left_u_turn": (track((-2.0, 10.0), -math.pi), T.LEFT_U_TURN),
    # heading wraps: +170 deg -> -170 deg is a 20 deg change, straight after normalisation
    "wrapped_heading_is_straight": (track(WRAP_END, -H170, start_heading=H170), T.STRAIGHT),
    "end_is_last_valid_state": (track((20.0, 15.0), math.pi / 2, valid_end=30), T.LEFT_TURN),
}


@pytest.mark.parametrize("name", list(CURRENT_CASES))
def test_current_rules(name):
    case, expected = CURRENT_CASES[name]
    assert classify([case]) == [expected]


def test_boundaries_are_strict():
    # displacement exactly 3.0 -> not stationary; |dy| exactly 2.5 -> not straight; heading exactly 30 deg
    assert classify([track((3.0, 0.0), 0.0, speed=1.0)]) == [T.STRAIGHT]
    assert classify([track((40.0, 2.5), 0.0)]) == [T.STRAIGHT_LEFT]
    assert classify([track((40.0, 10.0), float(np.float32(math.pi / 6)))]) == [T.LEFT_TURN]
    # speed exactly 2.0 -> not stationary
    assert classify([track((1.0, 0.0), 0.0, speed=2.0)]) == [T.STRAIGHT]
    # dx exactly 0 -> turn, not U-turn
    assert classify([track((0.0, 10.0), math.pi / 2)]) == [T.LEFT_TURN]


def test_end_speed_counts_for_stationary():
    assert classify([track((1.0, 0.0), 0.0, speed=0.5, end_speed=2.5)]) == [T.STRAIGHT]


def test_unclassifiable_tracks():
    no_future = track((1.0, 0.0), 0.0)
    no_future[0][1:] = False
    no_start = track((10.0, 0.0), 0.0)
    no_start[0][0] = False
    assert classify([no_future, no_start]) == [-1, -1]


LEGACY_CASES = {
    "stationary_within_5m": (track((4.5, 0.0), 0.0, speed=1.0), T.STATIONARY),
    "straight_within_5m_lateral": (track((40.0, 4.5), 0.1), T.STRAIGHT),
    "straight_left_beyond_5m": (track((40.0, 6.0), 0.2), T.STRAIGHT_LEFT),
    "right_turn_needs_negative_heading_change": (track((20.0, -15.0), -math.pi / 2), T.RIGHT_TURN),
    # dy < 0 but heading turned left: the legacy rules fall through to the left branch
    "right_offset_with_left_heading_is_left_turn": (track((20.0, -15.0), math.pi / 2), T.LEFT_TURN),
    "u_turn_needs_dx_below_minus_5": (track((-3.0, 10.0), 2.5), T.LEFT_TURN),
    "left_u_turn": (track((-6.0, 10.0), 2.5), T.LEFT_U_TURN),
    "right_u_turn": (track((-6.0, -10.0), -2.5), T.RIGHT_U_TURN),
    # heading change not normalised: +170 -> -170 deg is -340 deg, so not straight
    "unnormalised_heading": (track(WRAP_END, -H170, start_heading=H170), T.RIGHT_TURN),
}


@pytest.mark.parametrize("name", list(LEGACY_CASES))
def test_legacy_rules(name):
    case, expected = LEGACY_CASES[name]
    assert classify([case], version="legacy") == [expected]


def test_right_u_turn_binned_with_right_turn():
    assert map_bucket(np.array([T.RIGHT_U_TURN, T.RIGHT_TURN, T.LEFT_U_TURN, -1])).tolist() == [
        T.RIGHT_TURN,
        T.RIGHT_TURN,
        T.LEFT_U_TURN,
        -1,
    ]


def test_normalize_angle_range():
    a = normalize_angle(np.array([math.pi, -math.pi, 3 * math.pi, 0.5]))
    assert np.all(a >= -math.pi) and np.all(a < math.pi)
    assert a[3] == pytest.approx(0.5)


# --- precision of the C++ classifier -----------------------------------------------------------------


def test_heading_difference_is_wrapped_in_float32_like_the_cpp_code():
    # NormalizeAngle<float> rounds every step to float32: the raw difference 5.759587 (float32) wraps
    # to a value with |diff| >= pi/6, so the track is a turn; wrapping in float64 and rounding once
    # gives |diff| just under pi/6 and STRAIGHT_LEFT.
    raw = np.float32(5.759587)
    assert not abs(float(np.float32(normalize_angle_float32(np.array([raw]))[0]))) < np.float32(math.pi / 6)
    assert classify([track((40.0, 10.0), float(raw))]) == [T.LEFT_TURN]


def test_straight_lateral_test_reads_the_double_offset():
    # |dy| = 2.4999999 m (double) is under 2.5: STRAIGHT, although float32(dy) rounds to 2.5
    assert np.float32(2.4999999) == np.float32(2.5)
    assert classify([track((40.0, 2.4999999), 0.0)]) == [T.STRAIGHT]
    assert classify([track((40.0, 4.9999999), 0.0)], version="legacy") == [T.STRAIGHT]


def test_legacy_right_u_turn_reads_the_double_dx_left_u_turn_the_float_dx():
    # dx = -5.0000001 m: float32(dx) is -5.0 (not < -5), the double is; the legacy C++ code used the
    # double for the right U-turn and the float for the left one.
    assert np.float32(-5.0000001) == np.float32(-5.0)
    assert classify([track((-5.0000001, -10.0), -2.5)], version="legacy") == [T.RIGHT_U_TURN]
    assert classify([track((-5.0000001, 10.0), 2.5)], version="legacy") == [T.LEFT_TURN]


def _official_track(points, angle=0.0):
    """The official unit tests' track: start index 1, headings and 10 Hz velocities from the point
    deltas (the last state repeats the previous one), optionally rotated about the first point with the
    heading offset added unwrapped."""
    pts = np.asarray(points, dtype=np.float64)
    delta = np.diff(pts, axis=0)
    delta = np.concatenate([delta, delta[-1:]])
    heading = np.arctan2(delta[:, 1], delta[:, 0]).astype(np.float32).astype(np.float64)
    velocity = (delta * 10).astype(np.float32).astype(np.float64)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    pts = (pts - pts[0]) @ rot.T + pts[0]
    velocity = velocity @ rot.T
    return np.ones(len(pts), dtype=bool), pts, heading + angle, velocity


#: The official U-turn cases share their first nine points (the right ones mirror the left ones in y) and
#: differ in the last two.
_LEFT_U_TURN_START = [(0, 0), (-2, 0), (-4, 0), (-6, -2), (-6, -4), (-4, -6), (-2, -8), (0, -10), (2, -10)]
_RIGHT_U_TURN_START = [(x, -y) for x, y in _LEFT_U_TURN_START]

OFFICIAL_CLASSIFY_CASES = {
    "stationary": ([(0, 0), (0, 0.1), (0, 0.2), (0, 0.3), (0, 0.4)], T.STATIONARY),
    "straight": ([(0, 0), (0, 1), (0, 2), (0, 3), (0, 4)], T.STRAIGHT),
    "semi_straight_across_pi": ([(0, 0), (-1, 0.05), (-2, 0), (-3, -0.5), (-4, -0.5)], T.STRAIGHT),
    "straight_left": (
        [
            (0, 0),
            (0, 2),
            (0, 4),
            (-0.5, 6),
            (-1.5, 8),
            (-2, 10),
            (-2.5, 12),
            (-3, 14),
            (-4, 16),
            (-5, 18),
            (-5.5, 20),
        ],
        T.STRAIGHT_LEFT,
    ),
    "straight_right": (
        [
            (0, 0),
            (0, 2),
            (0, 4),
            (0.5, 6),
            (1.5, 8),
            (2, 10),
            (2.5, 12),
            (3, 14),
            (4, 16),
            (5, 18),
            (5.5, 20),
        ],
        T.STRAIGHT_RIGHT,
    ),
    "right": (
        [(0, 0), (0, 2), (0, 4), (0.5, 6), (2, 8), (4, 10), (6, 12), (8, 14), (10, 16), (12, 18), (14, 20)],
        T.RIGHT_TURN,
    ),
    "left": (
        [
            (0, 0),
            (0, 2),
            (0, 4),
            (-0.5, 6),
            (-2, 8),
            (-4, 10),
            (-6, 12),
            (-8, 14),
            (-10, 16),
            (-12, 18),
            (-14, 20),
        ],
        T.LEFT_TURN,
    ),
    "left_u_turn": (
        [
            (0, 0),
            (-2, 2),
            (-2, 4),
            (-4, 4),
            (-6, 2),
            (-7, 0),
            (-8, -2),
            (-9, -4),
            (-10, -6),
            (-12, -8),
            (-14, -10),
        ],
        T.LEFT_U_TURN,
    ),
    "left_u_turn_180": ([*_LEFT_U_TURN_START, (4, -10), (6, -10)], T.LEFT_U_TURN),
    "left_u_turn_gt_180": ([*_LEFT_U_TURN_START, (4, -9), (6, -8)], T.LEFT_U_TURN),
    "left_u_turn_lt_180": ([*_LEFT_U_TURN_START, (4, -10), (6, -11)], T.LEFT_U_TURN),
    "right_u_turn_180": ([*_RIGHT_U_TURN_START, (4, 10), (6, 10)], T.RIGHT_U_TURN),
    "right_u_turn_gt_180": ([*_RIGHT_U_TURN_START, (4, 9), (6, 8)], T.RIGHT_U_TURN),
    "right_u_turn_lt_180": ([*_RIGHT_U_TURN_START, (4, 11), (6, 12)], T.RIGHT_U_TURN),
    "right_u_turn": (
        [(0, 0), (2, 2), (2, 4), (4, 4), (6, 2), (7, 0), (8, -2), (9, -4), (10, -6), (12, -8), (14, -10)],
        T.RIGHT_U_TURN,
    ),
}


@pytest.mark.parametrize("name", list(OFFICIAL_CLASSIFY_CASES))
def test_official_classifier_cases_under_rotation(name):
    """The official ClassifyTrack unit cases (start index 1): the track as given, rotated by 0.52 and
    -1.0 rad with unwrapped headings, and its points rotated through -pi..pi in pi/32 steps."""
    points, expected = OFFICIAL_CLASSIFY_CASES[name]
    tracks = [_official_track(points), _official_track(points, 0.52), _official_track(points, -1.0)]
    for i in range(65):
        c, s = math.cos(-math.pi + i * math.pi / 32), math.sin(-math.pi + i * math.pi / 32)
        tracks.append(_official_track([(c * x - s * y, s * x + c * y) for x, y in points]))
    valid, xy, heading, vel = (np.stack(a) for a in zip(*tracks))
    out = classify_trajectories(valid, xy, heading, vel, start_step=1, version="current")
    assert out.tolist() == [expected] * len(tracks)
    for i in range(len(tracks)):
        ref = classify_track(
            valid[i].tolist(), [tuple(p) for p in xy[i]], heading[i].tolist(), [tuple(v) for v in vel[i]], 1
        )
        assert ref == expected
