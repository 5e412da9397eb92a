"""Waymo metric definitions: worked examples, threshold boundaries, speed scaling, invalid steps, K."""

from __future__ import annotations

import math

import numpy as np
import pytest
from metrics_helpers import P, exact_config, make_gt, make_preds, straight_track

from rmpdata.metrics.waymo import (
    TYPE_PEDESTRIAN,
    TYPE_VEHICLE,
    WaymoAccumulator,
    WaymoMetricsConfig,
    average_precision,
    boxes_intersect,
    predicted_headings,
    score_samples,
    speed_scale,
    subsample_10hz,
)
from rmpdata.testing.metric_inputs import synthetic_waymo_batch
from rmpdata.testing.metric_oracle import reference_average_precision, reference_waymo_metrics


def score(gt, preds, config=None):
    config = config or exact_config()
    return score_samples(gt, preds, config)


# --- AP worked examples (official unit tests) -------------------------------------------------------


def test_ap_worked_example_065():
    conf = [0.3, 0.7, 0.4, 0.8, 0.5, 0.2]
    tp = [True, True, False, True, False, False]
    assert average_precision(np.array(conf), np.array(tp), 4) == pytest.approx(0.65)
    assert reference_average_precision(list(zip(conf, tp)), 4) == pytest.approx(0.65)


def test_ap_worked_example_one_third_ties_put_false_positives_first():
    conf = [0.8, 0.5, 0.5, 0.5, 0.5, 0.5]
    tp = [True, False, True, True, False, False]
    assert average_precision(np.array(conf), np.array(tp), 6) == pytest.approx(1 / 3)
    assert reference_average_precision(list(zip(conf, tp)), 6) == pytest.approx(1 / 3)


def test_ap_empty_and_vectorised_equals_backward_walk():
    assert average_precision(np.array([]), np.array([], dtype=bool), 3) == 0.0
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 30))
        conf = np.round(rng.random(n), 1)  # many ties
        tp = rng.random(n) < 0.4
        num_gt = int(tp.sum() + rng.integers(0, 4))
        for float32 in (True, False):
            expected = reference_average_precision(list(zip(conf.tolist(), tp.tolist())), num_gt, float32)
            assert average_precision(conf, tp, num_gt, float32_like_official=float32) == expected


def test_ap_uses_the_ops_float_precision_recall_and_products():
    # PrSample holds float precision/recall and each rectangle is a float product added to a double:
    # the 0.65 example is 0.5 * 1 + float(0.6) * 0.25 = 0.65000000596 (float64 arithmetic: 0.65).
    conf = np.array([0.3, 0.7, 0.4, 0.8, 0.5, 0.2])
    tp = np.array([True, True, False, True, False, False])
    assert average_precision(conf, tp, 4) == 0.0 + float(np.float32(0.6)) * 0.25 + 0.0 + 0.5
    assert average_precision(conf, tp, 4, float32_like_official=False) == pytest.approx(0.65, abs=1e-15)
    assert average_precision(conf, tp, 4) != average_precision(conf, tp, 4, float32_like_official=False)


# --- minADE / minFDE per-step definitions ------------------------------------------------------------


def test_min_ade_and_fde_per_step_and_min_over_modes():
    track = straight_track()
    gt = make_gt([track])
    truth = track["xy"][1:]
    offset_a = truth + np.array([0.0, 3.0])  # 3 m everywhere
    ramp = np.arange(P, dtype=float)[:, None] * np.array([[1.0, 0.0]])
    offset_b = truth + ramp  # error p at point p
    s = score(gt, make_preds([0], [[offset_a, offset_b]]))
    # step 5: mode b has ADE mean(0..5) = 2.5 < 3, FDE 5 > 3
    assert s.min_ade[0, 0] == pytest.approx(2.5)
    assert s.min_fde[0, 0] == pytest.approx(3.0)
    # step 15: mode b ADE = 7.5 -> min is mode a's 3; FDE min(3, 15) = 3
    assert s.min_ade[0, 2] == pytest.approx(3.0)
    assert s.min_fde[0, 2] == pytest.approx(3.0)


def test_invalid_ground_truth_steps_are_skipped_or_unmeasured():
    track = straight_track()
    track["valid"][1 + 5] = False  # prediction index 5 (track step 40) invalid
    track["valid"][1 + 0] = False
    gt = make_gt([track])
    ramp = np.arange(P, dtype=float)[:, None] * np.array([[1.0, 0.0]])
    s = score(gt, make_preds([0], [[track["xy"][1:] + ramp]]))
    # ADE at step 5 averages only points 1..4: (1+2+3+4)/4
    assert s.min_ade[0, 0] == pytest.approx(2.5)
    assert np.isnan(s.min_fde[0, 0])  # FDE at an invalid step: no measurement
    assert np.isnan(s.miss[0, 0])  # not measurable -> no miss-rate measurement
    assert not s.measured[0, 0] and not s.pr_included[0, 0].any()
    assert s.min_fde[0, 1] == pytest.approx(9.0)
    # all points invalid -> no ADE at all
    track2 = straight_track()
    track2["valid"][1:] = False
    s2 = score(make_gt([track2]), make_preds([0], [[track2["xy"][1:]]]))
    assert np.isnan(s2.min_ade).all() and np.isnan(s2.miss).all()


def test_ground_truth_as_prediction_is_perfect():
    gt, preds = synthetic_waymo_batch(20, 7)
    fully_valid = gt.valid[preds.track, 1:].all(axis=1)
    perfect_xy = np.repeat(gt.xy[preds.track, None, 1:], 6, axis=1)
    perfect = type(preds)(preds.track, perfect_xy, preds.confidence, preds.mode_valid)
    assert fully_valid.sum() > 10
    exact = score_samples(gt, perfect, exact_config())
    assert (exact.min_ade[fully_valid] == 0).all() and (exact.min_fde[fully_valid] == 0).all()
    assert (exact.miss[fully_valid] == 0).all()
    # as submitted (float32 points, coordinates ~5 km): errors below the float32 spacing
    official = score_samples(gt, perfect, WaymoMetricsConfig())
    assert np.allclose(official.min_ade[fully_valid], 0.0, atol=5e-4)
    assert (official.miss[fully_valid] == 0).all()


def test_only_first_k_modes_in_submission_order_count():
    track = straight_track()
    gt = make_gt([track])
    far = track["xy"][1:] + np.array([0.0, 50.0])
    modes = [far] * 6 + [track["xy"][1:]]  # the perfect 7th mode must be ignored
    s = score(gt, make_preds([0], [modes], [[0.1] * 6 + [0.9]]))
    assert s.min_ade[0, 0] == pytest.approx(50.0)
    assert (s.miss[0] == 1).all()


# --- miss thresholds, boundaries and speed scaling ---------------------------------------------------


@pytest.mark.parametrize("m_index, lat, lon", [(0, 1.0, 2.0), (1, 1.8, 3.6), (2, 3.0, 6.0)])
def test_threshold_exactly_at_is_not_a_miss_just_over_is(m_index, lat, lon):
    track = straight_track(speed=12.0)  # > 11 m/s: scale 1
    track["xy"][:] = 0.0  # the truth at the origin keeps the error arithmetic exact
    gt = make_gt([track])
    truth = track["xy"][1:]
    eps = 1e-9
    cases = {
        "lat_at": (np.array([0.0, lat]), 0.0),
        "lat_over": (np.array([0.0, lat + eps]), 1.0),
        "lon_at": (np.array([lon, 0.0]), 0.0),
        "lon_over": (np.array([lon + eps, 0.0]), 1.0),
        "lon_at_negative": (np.array([-lon, 0.0]), 0.0),
    }
    for name, (offset, expected) in cases.items():
        s = score(gt, make_preds([0], [[truth + offset]]))
        assert s.miss[0, m_index] == expected, name


def test_threshold_axes_follow_the_ground_truth_heading():
    heading = math.pi / 2  # moving along +y: longitudinal is +y, lateral is -x
    track = straight_track(speed=12.0, heading=heading)
    gt = make_gt([track])
    truth = track["xy"][1:]
    inside = score(gt, make_preds([0], [[truth + np.array([0.0, 1.9])]]))  # 1.9 m longitudinal
    outside = score(gt, make_preds([0], [[truth + np.array([1.1, 0.0])]]))  # 1.1 m lateral
    assert inside.miss[0, 0] == 0.0
    assert outside.miss[0, 0] == 1.0


def test_speed_scale_values():
    config = exact_config()
    speeds = np.array([0.0, 1.39, 1.4, 6.2, 11.0, 11.01, 30.0])
    assert np.allclose(speed_scale(speeds, config), [0.5, 0.5, 0.5, 0.75, 1.0, 1.0, 1.0])
    # official float32 bounds: 1.4f is slightly below 1.4, so 1.4 m/s is already interpolated
    official = speed_scale(np.array([1.4]), WaymoMetricsConfig())[0]
    assert 0.5 < official < 0.5 + 1e-7


@pytest.mark.parametrize("speed, scale", [(0.5, 0.5), (6.2, 0.75), (20.0, 1.0)])
def test_speed_scaling_moves_the_boundary(speed: float, scale: float) -> None:
    track = straight_track(speed=speed)
    track["xy"][:] = 0.0
    gt = make_gt([track])
    truth = track["xy"][1:]
    at = score(gt, make_preds([0], [[truth + np.array([0.0, 1.0 * scale])]]))
    over = score(gt, make_preds([0], [[truth + np.array([0.0, 1.0 * scale + 1e-9])]]))
    assert at.miss[0, 0] == 0.0
    assert over.miss[0, 0] == 1.0


def test_float32_thresholds_like_the_official_protos():
    # The protos hold the 1.8 m threshold as float32 (1.79999995) and the points as float32: a point
    # at y = 1.9 (float32 1.89999998) against the truth at y = 0.1 is 1.79999998 m off -> a miss,
    # while in exact arithmetic 1.9 - 0.1 < 1.8 is none.
    track = straight_track(speed=12.0)
    track["xy"][:] = np.array([0.0, 0.1])
    gt = make_gt([track])
    pred = np.zeros((P, 2))
    pred[:, 1] = 1.9
    preds = make_preds([0], [[pred]])
    assert score_samples(gt, preds, WaymoMetricsConfig()).miss[0, 1] == 1.0
    assert score_samples(gt, preds, exact_config()).miss[0, 1] == 0.0


# --- mAP / Soft mAP sample rules ---------------------------------------------------------------------


def test_map_counts_later_matches_as_false_positives_soft_map_drops_them():
    track = straight_track(speed=12.0)
    gt = make_gt([track])
    truth = track["xy"][1:]
    far = truth + np.array([0.0, 30.0])
    s = score(gt, make_preds([0], [[truth, truth, far]], [[0.5, 0.3, 0.2]]))
    assert s.pr_included[0, 0].tolist() == [True, True, True]
    assert s.pr_true_positive[0, 0].tolist() == [True, False, False]
    assert s.soft_included[0, 0].tolist() == [True, False, True]
    assert s.soft_true_positive[0, 0].tolist() == [True, False, False]
    acc = WaymoAccumulator(exact_config())
    acc.add(s)
    result = acc.result().breakdowns[0]
    # mAP: samples (.5,T),(.3,F),(.2,F), 1 GT -> AP 1; Soft: (.5,T),(.2,F) -> AP 1
    assert result.map == pytest.approx(1.0) and result.soft_map == pytest.approx(1.0)


def test_map_true_positive_is_the_highest_confidence_match():
    track = straight_track(speed=12.0)
    gt = make_gt([track])
    truth = track["xy"][1:]
    far = truth + np.array([0.0, 30.0])
    # submission order: far (0.9), match (0.1), match (0.6) -> sorted: far, match(0.6) TP, match(0.1) FP
    s = score(gt, make_preds([0], [[far, truth, truth]], [[0.9, 0.1, 0.6]]))
    assert s.pr_true_positive[0, 0].tolist() == [False, False, True]
    assert s.soft_included[0, 0].tolist() == [True, False, True]


def test_unclassified_samples_are_skipped_for_map_only():
    gt = make_gt([straight_track()], trajectory_type=-1)
    s = score(gt, make_preds([0], [[gt.xy[0, 1:]]]))
    acc = WaymoAccumulator(exact_config())
    acc.add(s)
    b = acc.result().breakdowns[0]
    assert b.min_ade == pytest.approx(0.0) and b.map == 0.0 and b.num_samples == 1


def test_missing_type_reports_minus_one_and_leaderboard_means_the_rest():
    gt = make_gt([straight_track()], object_type=TYPE_PEDESTRIAN)
    acc = WaymoAccumulator(exact_config())
    acc.add(score(gt, make_preds([0], [[gt.xy[0, 1:]]])))
    result = acc.result()
    names = [f"{b.object_type}_{b.measurement_step}" for b in result.breakdowns]
    assert names[:3] == ["TYPE_VEHICLE_5", "TYPE_VEHICLE_9", "TYPE_VEHICLE_15"]
    vehicle = result.breakdowns[0]
    assert vehicle.num_samples == 0 and vehicle.soft_map == -1.0
    assert result.averages()["soft_map"] == pytest.approx(1.0)
    assert result.averages()["miss_rate"] == pytest.approx(0.0)


# --- overlap ------------------------------------------------------------------------------------------


def test_boxes_intersect_rules():
    z = np.zeros(1)
    one = np.ones(1)

    def hit(dx, dy, h2=0.0, l2=2.0, w2=2.0):
        return bool(
            boxes_intersect(
                np.zeros((1, 2)),
                z,
                2 * one,
                2 * one,
                np.array([[dx, dy]]),
                np.array([h2]),
                np.array([l2]),
                np.array([w2]),
            )[0]
        )

    assert hit(1.0, 1.0)
    assert not hit(2.0, 0.0)  # touching edges: zero area
    assert hit(1.999, 0.0)
    assert not hit(2.5, 0.0, h2=0.0)
    assert hit(2.3, 0.0, h2=math.pi / 4)  # rotated square reaches 1.414 m
    assert not hit(0.0, 0.0, l2=0.0)  # empty box (invalid state) never overlaps


def test_overlap_uses_most_confident_mode_and_valid_obstacles_only():
    ego = straight_track(speed=10.0)
    other = straight_track(speed=10.0, start=(0.0, 10.0))  # 10 m to the left, parallel
    gt = make_gt([ego, other])
    truth = ego["xy"][1:]
    into_other = truth + np.array([0.0, 10.0])
    # most confident mode drives into the other car -> overlap at every step
    s = score(gt, make_preds([0], [[truth, into_other]], [[0.2, 0.8]]))
    assert (s.overlap[0] == 1).all()
    # same modes, other order of confidence -> no overlap
    s = score(gt, make_preds([0], [[truth, into_other]], [[0.8, 0.2]]))
    assert (s.overlap[0] == 0).all()
    # obstacle not valid at the current step is no candidate
    other_late = straight_track(speed=10.0, start=(0.0, 10.0))
    other_late["valid"][0] = False
    gt2 = make_gt([ego, other_late])
    s = score(gt2, make_preds([0], [[into_other]]))
    assert (s.overlap[0] == 0).all()
    # obstacles of other scenarios are no candidates
    gt3 = make_gt([ego, other], scenario_index=[0, 1])
    assert (score(gt3, make_preds([0], [[into_other]])).overlap[0] == 0).all()


def test_overlap_normalises_confidences_over_all_submitted_modes():
    # Six negative confidences and a large positive 7th: the op divides by the sum of all seven
    # (positive), so the highest raw confidence among the first six is chosen (mode 0, no overlap);
    # dividing by the first six's (negative) sum would pick mode 2, which overlaps.
    ego = straight_track(speed=10.0)
    other = straight_track(speed=10.0, start=(0.0, 10.0))
    gt = make_gt([ego, other])
    truth = ego["xy"][1:]
    modes = [truth, truth, truth + np.array([0.0, 10.0]), truth, truth, truth, truth]
    conf = [[-1.0, -2.0, -3.0, -1.0, -1.0, -1.0, 20.0]]
    preds = make_preds([0], [modes], conf)
    assert (score(gt, preds).overlap[0] == 0).all()
    assert reference_waymo_metrics(gt, preds, exact_config())["TYPE_VEHICLE_15"]["overlap_rate"] == 0.0


def test_overlap_counts_up_to_the_measurement_step():
    ego = straight_track(speed=10.0)
    other = straight_track(speed=0.0, start=(100.0, 0.0))  # parked 100 m ahead
    gt = make_gt([ego, other])
    truth = ego["xy"][1:]  # reaches x = 100 at point 19 (beyond 8 s? 10 m/s * 8 s = 80 m)
    pred = truth.copy()
    pred[10:] = np.array([100.0, 0.0])  # stops inside the parked car from point 10 (5.5 s)
    s = score(gt, make_preds([0], [[pred]]))
    assert s.overlap[0].tolist() == [0.0, 0.0, 1.0]


def test_predicted_headings_circular_and_legacy():
    xy = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    circ = predicted_headings(xy, "circular")
    assert circ[0] == pytest.approx(0.0) and circ[-1] == pytest.approx(math.pi)
    assert circ[1] == pytest.approx(math.pi / 4)
    assert circ[2] == pytest.approx(3 * math.pi / 4)
    legacy = predicted_headings(xy, "legacy")
    assert legacy[2] == pytest.approx((math.pi + math.pi / 2) / 2)


# --- inputs -------------------------------------------------------------------------------------------


def test_subsample_10hz_takes_points_4_9_to_79():
    xy = np.arange(80, dtype=float)[:, None].repeat(2, axis=1)
    out = subsample_10hz(xy)
    assert out.shape == (16, 2)
    assert out[:, 0].tolist() == list(range(4, 80, 5))


@pytest.mark.parametrize(
    "variant",
    [{}, {"trajectory_types": "legacy", "overlap_heading": "legacy"}, {"float32_like_official": False}],
)
def test_vectorised_equals_per_trajectory_reference(variant):
    config = WaymoMetricsConfig(**variant)
    gt, preds = synthetic_waymo_batch(25, 11, config, tracks_per_scenario=(6, 24))
    # exercise fewer modes for some samples and ties of confidence
    mode_valid = preds.mode_valid.copy()
    mode_valid[::4, 3:] = False
    confidence = np.round(preds.confidence, 1)
    preds = type(preds)(preds.track, preds.xy, confidence, mode_valid)
    acc = WaymoAccumulator(config)
    acc.add(score_samples(gt, preds, config, overlap_chunk_pairs=50))
    result = acc.result().to_dict()["breakdowns"]
    expected = reference_waymo_metrics(gt, preds, config)
    assert expected
    for key, values in expected.items():
        for name, value in values.items():
            assert result[key][name] == pytest.approx(value, abs=1e-9), (key, name)


def test_vehicle_type_constant():
    assert TYPE_VEHICLE == 1


def test_joint_samples_vectorised_equals_reference():
    config = WaymoMetricsConfig()
    gt, preds = synthetic_waymo_batch(30, 13, config, max_targets=3, tracks_per_scenario=(6, 20))
    # group the targets of each scenario into one joint sample (up to 3 objects, -1 padding)
    scen = gt.scenario_index[preds.track]
    uniq, sample = np.unique(scen, return_inverse=True)
    slot = np.arange(sample.size) - np.searchsorted(sample, sample)
    track = np.full((uniq.size, 3), -1)
    track[sample, slot] = preds.track
    xy = np.zeros((uniq.size, 6, 3, P, 2))
    xy[sample, :, slot] = preds.xy
    first = np.searchsorted(sample, np.arange(uniq.size))
    joint = type(preds)(track, xy, np.round(preds.confidence[first], 1), preds.mode_valid[first])
    acc = WaymoAccumulator(config)
    acc.add(score_samples(gt, joint, config))
    result = acc.result().to_dict()["breakdowns"]
    expected = reference_waymo_metrics(gt, joint, config)
    assert expected
    for key, values in expected.items():
        for name, value in values.items():
            assert result[key][name] == pytest.approx(value, abs=1e-9), (key, name)


# --- float arithmetic of the op ----------------------------------------------------------------------


def test_speed_scale_reads_a_float32_speed():
    # SpeedScaleFactor's speed is std::hypot of the float velocity components, a float: sqrt(32) m/s
    # rounds down to 5.65685415 and its scale is 5e-9 smaller than the double speed's. A lateral
    # error halfway between the two scaled thresholds misses with the float speed (the op) only.
    config = WaymoMetricsConfig()
    speed = math.hypot(4.0, 4.0)
    s32 = speed_scale(np.array([float(np.float32(speed))]), config)[0]
    s64 = speed_scale(np.array([speed]), config)[0]
    assert s32 < s64
    lateral = (s32 + s64) / 2.0  # the 3 s lateral threshold is 1.0 m
    track = straight_track(speed=speed)
    track["xy"][:] = np.array([0.0, -lateral])  # truth below the predicted origin (double centres)
    gt = make_gt([track])
    preds = make_preds([0], [[np.zeros((P, 2))]])
    assert score_samples(gt, preds, config).miss[0, 0] == 1.0
    assert reference_waymo_metrics(gt, preds, config)["TYPE_VEHICLE_5"]["miss_rate"] == 1.0
    assert score_samples(gt, preds, exact_config()).miss[0, 0] == 0.0


def test_overlap_confidences_are_normalised_in_float32():
    # GetNormalizedConfidences sums and divides in float: 0.4 and the next float up, with a 7th mode
    # (outside the first K) of 2.2, sum to 3.0 and both divide to the same float, so the tie goes to
    # the first mode - which drives on the other car. In double the second mode would win.
    f32 = np.float32
    c1 = f32(0.4)
    c2 = np.nextafter(c1, f32(1.0))
    assert c1 / f32(3.0) == c2 / f32(3.0) and float(c1) < float(c2)
    ego = straight_track(speed=10.0)
    other = straight_track(speed=10.0, start=(0.0, 10.0))
    gt = make_gt([ego, other])
    truth = ego["xy"][1:]
    modes = [truth + np.array([0.0, 10.0]), truth, truth, truth, truth, truth, truth]
    conf = [[float(c1), float(c2), 0.0, 0.0, 0.0, 0.0, 2.2]]
    preds = make_preds([0], [modes], conf)
    config = WaymoMetricsConfig()
    assert (score_samples(gt, preds, config).overlap[0] == 1).all()
    assert reference_waymo_metrics(gt, preds, config)["TYPE_VEHICLE_15"]["overlap_rate"] == 1.0
    assert (score_samples(gt, preds, exact_config()).overlap[0] == 0).all()


def test_config_rejects_k_below_one():
    with pytest.raises(ValueError, match="max_predictions"):
        WaymoMetricsConfig(max_predictions=0)
