"""The official C++ unit tests' scenario (two vehicles, 4 future steps), ported: joint predictions of
both objects, with the op's test config (10 Hz predictions, no history, one measurement step)."""

from __future__ import annotations

import numpy as np
import pytest

from rmpdata.metrics.waymo import (
    TYPE_PEDESTRIAN,
    TYPE_VEHICLE,
    StepConfig,
    TrajectoryType,
    WaymoAccumulator,
    WaymoGroundTruth,
    WaymoMetricsConfig,
    WaymoPredictionBatch,
    classify_trajectories,
    score_samples,
)

TEST_CONFIG = dict(
    track_steps_per_second=10,
    prediction_steps_per_second=10,
    track_history_samples=0,
    track_future_samples=4,
    speed_lower_bound=1.4,
    speed_upper_bound=11.0,
    speed_scale_lower=1.0,
    speed_scale_upper=1.0,
    step_configurations=(StepConfig(3, 1.0, 2.0),),
)
HEADING_1, HEADING_2 = 0.78539816, 3.14159
EXACT_1 = [[4, 4], [6, 6], [8, 8], [10, 10]]
EXACT_2 = [[-2, 0], [-3, 0], [-4, 0], [-5, 0]]


def scenario(*, velocity_2=(-10.0, 0.0), track_1_still=False, type_2=TYPE_VEHICLE):
    xy1 = np.array([[2, 2], [4, 4], [6, 6], [8, 8], [10, 10]], dtype=float)
    v1 = np.zeros((5, 2))
    v1[0] = [20.0, 20.0]
    if track_1_still:
        xy1[:] = 0.0
        v1[:] = 0.0
    xy2 = np.array([[-1, 0], [-2, 0], [-3, 0], [-4, 0], [-5, 0]], dtype=float)
    v2 = np.zeros((5, 2))
    v2[0] = velocity_2
    xy = np.stack([xy1, xy2])
    heading = np.array([[HEADING_1] * 5, [HEADING_2] * 5])
    velocity = np.stack([v1, v2])
    valid = np.ones((2, 5), dtype=bool)
    types = classify_trajectories(valid, xy, heading, velocity, start_step=0)
    return WaymoGroundTruth(
        scenario_index=np.zeros(2, dtype=np.int64),
        valid=valid,
        xy=xy,
        heading=heading,
        length=np.zeros((2, 5)),
        width=np.zeros((2, 5)),
        speed=np.hypot(velocity[:, 0, 0], velocity[:, 0, 1]),
        object_type=np.array([TYPE_VEHICLE, type_2], dtype=np.int8),
        trajectory_type=types,
    )


def joint(*modes, confidences=None):
    """One joint sample of objects 0 and 1; each mode is (points of object 1, points of object 2)."""
    xy = np.array([[m[0], m[1]] for m in modes], dtype=float)[None]  # (1, K, 2, 4, 2)
    conf = np.array([confidences or [0.5] * len(modes)], dtype=float)
    return WaymoPredictionBatch(np.array([[0, 1]]), xy, conf, np.ones(conf.shape, dtype=bool))


def run(predictions, gt=None, **overrides):
    config = WaymoMetricsConfig(**{**TEST_CONFIG, **overrides})
    scores = score_samples(gt if gt is not None else scenario(), predictions, config)
    acc = WaymoAccumulator(config)
    acc.add(scores)
    return scores, acc


def stats(acc, object_type=TYPE_VEHICLE):
    return acc.result(object_types=(object_type,)).breakdowns[0]


def with_final(points, final):
    out = [list(p) for p in points]
    out[-1] = list(final)
    return out


def test_no_misses():
    _, acc = run(joint((EXACT_1, EXACT_2)))
    assert stats(acc).miss_rate == 0.0 and stats(acc).map == 1.0


@pytest.mark.parametrize(
    "obj1, obj2, missed",
    [
        (EXACT_1, [[-2, 1.01], [-3, 1.01], [-4, 1.01], [-5, 1.01]], True),  # lateral 1.01 m
        (with_final(EXACT_1, (9.292, 10.708)), EXACT_2, True),  # lateral 1.0013 m
        (with_final(EXACT_1, (9.294, 10.706)), EXACT_2, False),  # lateral 0.9984 m
        (EXACT_1, with_final(EXACT_2, (-7.01, 0)), True),  # longitudinal 2.01 m
        (with_final(EXACT_1, (11.415, 11.415)), EXACT_2, True),  # longitudinal 2.0011 m
        (with_final(EXACT_1, (11.414, 11.414)), EXACT_2, False),  # longitudinal 1.9997 m
    ],
)
def test_miss_thresholds(obj1, obj2, missed):
    _, acc = run(joint((obj1, obj2)))
    assert stats(acc).miss_rate == (1.0 if missed else 0.0)
    assert stats(acc).map == (0.0 if missed else 1.0)


@pytest.mark.parametrize("vx, missed", [(10.0, False), (0.0, True), (1.9999, True), (2.001, False)])
def test_velocity_scaling_lateral(vx, missed):
    obj2 = with_final(EXACT_2, (-5, 0.75))
    bounds = dict(speed_scale_lower=0.5, speed_scale_upper=1.0, speed_lower_bound=1.0, speed_upper_bound=3.0)
    _, acc = run(joint((EXACT_1, obj2)), scenario(velocity_2=(vx, 0.0)), **bounds)
    assert stats(acc).miss_rate == (1.0 if missed else 0.0)


def test_velocity_scaling_longitudinal():
    obj2 = with_final(EXACT_2, (-6.5, 0))
    bounds = dict(speed_scale_lower=0.5, speed_scale_upper=1.0, speed_lower_bound=1.0, speed_upper_bound=3.0)
    _, acc = run(joint((EXACT_1, obj2)), **bounds)
    assert stats(acc).miss_rate == 0.0 and stats(acc).map == 1.0
    _, acc = run(joint((EXACT_1, obj2)), scenario(velocity_2=(0.0, 0.0)), **bounds)
    assert stats(acc).miss_rate == 1.0


def test_two_joint_predictions_no_miss_map_half():
    miss = (EXACT_1, with_final(EXACT_2, (-7.01, 0)))
    _, acc = run(joint(miss, (EXACT_1, EXACT_2), confidences=[0.8, 0.5]))
    assert stats(acc).miss_rate == 0.0 and stats(acc).map == 0.5


def test_two_joint_predictions_miss():
    miss_2 = (EXACT_1, with_final(EXACT_2, (-7.01, 0)))
    miss_1 = (with_final(EXACT_1, (14, 14)), EXACT_2)
    _, acc = run(joint(miss_2, miss_1, confidences=[0.8, 0.5]))
    assert stats(acc).miss_rate == 1.0 and stats(acc).map == 0.0


def test_object_and_trajectory_types_of_a_joint_sample():
    still = [[0, 0]] * 4
    gt = scenario(track_1_still=True, type_2=TYPE_PEDESTRIAN)
    assert gt.trajectory_type.tolist() == [TrajectoryType.STATIONARY, TrajectoryType.STRAIGHT]
    predictions = joint((still, with_final(EXACT_2, (-7.01, 0))), (still, EXACT_2), confidences=[0.8, 0.5])
    scores, acc = run(predictions, gt)
    assert scores.object_type.tolist() == [TYPE_PEDESTRIAN]  # pedestrian outranks vehicle
    assert scores.bucket.tolist() == [TrajectoryType.STRAIGHT]  # straight outranks stationary
    assert acc.result(object_types=(TYPE_VEHICLE,)).breakdowns[0].num_samples == 0
    ped = stats(acc, TYPE_PEDESTRIAN)
    assert ped.miss_rate == 0.0 and ped.map == 0.5
    pool = acc._pools[0]
    assert pool.num_gt[TYPE_PEDESTRIAN, TrajectoryType.STATIONARY] == 0
    assert pool.num_gt[TYPE_PEDESTRIAN, TrajectoryType.STRAIGHT] == 1


def test_min_ade_and_min_fde_official_values():
    mode_a = ([[4, 0], [6, 0], [8, 0], [10, 0]], [[0, 2], [0, 3], [0, 4], [0, 5]])
    mode_b = ([[14, 0], [16, 0], [18, 0], [20, 0]], [[0, 22], [0, 23], [0, 24], [0, 25]])
    _, acc = run(joint(mode_a, mode_b))
    assert stats(acc).min_ade == pytest.approx(5.97487, abs=1e-4)
    assert stats(acc).min_fde == pytest.approx(8.53553, abs=1e-4)


def test_single_object_samples_equal_one_object_joint_samples():
    gt = scenario()
    config = WaymoMetricsConfig(**TEST_CONFIG)
    rng = np.random.default_rng(3)
    xy = np.array(EXACT_1, dtype=float)[None, None] + rng.normal(0, 1.0, (1, 4, 4, 2))
    conf = rng.random((1, 4))
    single = score_samples(gt, WaymoPredictionBatch(np.array([0]), xy, conf, np.ones((1, 4), bool)), config)
    as_joint = score_samples(
        gt,
        WaymoPredictionBatch(np.array([[0, -1]]), np.stack([xy, xy], axis=2), conf, np.ones((1, 4), bool)),
        config,
    )
    for name in ("min_ade", "min_fde", "miss", "overlap", "pr_true_positive", "soft_included", "bucket"):
        np.testing.assert_array_equal(getattr(single, name), getattr(as_joint, name))
