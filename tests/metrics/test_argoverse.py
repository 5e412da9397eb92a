"""Argoverse metrics: the av2 package as oracle, the spec's worked example, boundaries, AV1 p-metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmpdata.metrics.argoverse import (
    ArgoverseAccumulator,
    av1_config,
    av2_config,
    displacement_errors,
    single_agent_scores,
    top_k_modes,
    world_scores,
)
from rmpdata.testing.metric_oracle import reference_argoverse_single


def random_case(rng, num_agents=50, num_modes=6, steps=60):
    gt = np.cumsum(rng.normal(0, 1, (num_agents, steps, 2)), axis=1)
    pred = gt[:, None] + np.cumsum(rng.normal(0, 0.3, (num_agents, num_modes, steps, 2)), axis=2)
    prob = rng.dirichlet(np.ones(num_modes), num_agents)
    return pred, gt, prob


def test_per_mode_ade_fde_brier_match_av2(av2_module):
    from av2.datasets.motion_forecasting.eval import metrics as av2_metrics

    rng = np.random.default_rng(0)
    pred, gt, prob = random_case(rng, 40)
    ade, fde = displacement_errors(pred, gt)
    for a in range(pred.shape[0]):
        np.testing.assert_allclose(ade[a], av2_metrics.compute_ade(pred[a], gt[a]), rtol=1e-12)
        np.testing.assert_allclose(fde[a], av2_metrics.compute_fde(pred[a], gt[a]), rtol=1e-12)
        missed = av2_metrics.compute_is_missed_prediction(pred[a], gt[a])
        np.testing.assert_array_equal(fde[a] > 2.0, missed)
        # our scalar = the av2 per-mode brier value at the argmin-FDE mode
        s = single_agent_scores(pred[a : a + 1], gt[a : a + 1], np.ones((1, 6), bool), prob[a : a + 1], 6)
        best = int(np.argmin(av2_metrics.compute_fde(pred[a], gt[a])))
        assert s.best_mode[0] == best
        assert s.brier_min_fde[0] == pytest.approx(
            av2_metrics.compute_brier_fde(pred[a], gt[a], prob[a])[best]
        )
        assert s.brier_min_ade[0] == pytest.approx(
            av2_metrics.compute_brier_ade(pred[a], gt[a], prob[a])[best]
        )
        assert s.min_ade[0] == pytest.approx(av2_metrics.compute_ade(pred[a], gt[a])[best])


def test_world_metrics_match_av2(av2_module):
    from av2.datasets.motion_forecasting.eval import metrics as av2_metrics

    rng = np.random.default_rng(1)
    actors_per_scenario = [3, 1, 5, 2]
    n = sum(actors_per_scenario)
    pred, gt, _ = random_case(rng, n)
    pred[1, :, 20] = pred[0, :, 20] + 0.5  # actors 0 and 1 come within 1 m in every world
    world_p = rng.dirichlet(np.ones(6), len(actors_per_scenario))
    actor_scenario = np.repeat(np.arange(len(actors_per_scenario)), actors_per_scenario)
    s = world_scores(pred, gt, actor_scenario, 4, world_p, np.ones((4, 6), bool), 6)
    start = 0
    for i, count in enumerate(actors_per_scenario):
        sl = slice(start, start + count)
        start += count
        wf = av2_metrics.compute_world_fde(pred[sl], gt[sl])
        best = int(np.argmin(wf))
        assert s.best_world[i] == best
        assert s.avg_min_fde[i] == pytest.approx(wf[best])
        assert s.avg_min_ade[i] == pytest.approx(av2_metrics.compute_world_ade(pred[sl], gt[sl])[best])
        assert s.brier_avg_min_fde[i] == pytest.approx(
            av2_metrics.compute_world_brier_fde(pred[sl], gt[sl], world_p[i])[best]
        )
        np.testing.assert_array_equal(
            s.actor_miss[sl] > 0, av2_metrics.compute_world_misses(pred[sl], gt[sl])[:, best]
        )


def test_spec_brier_example():
    # p = [.5,.1,.1,.1,.1,.1], FDE = [0..5] -> brier-FDE per mode [0.25, 1.81, ..., 5.81]; best is mode 0
    gt = np.zeros((1, 60, 2))
    pred = np.zeros((1, 6, 60, 2))
    pred[0, :, -1, 0] = np.arange(6)
    prob = np.array([[0.5, 0.1, 0.1, 0.1, 0.1, 0.1]])
    s = single_agent_scores(pred, gt, np.ones((1, 6), bool), prob, 6)
    assert s.brier_min_fde[0] == pytest.approx(0.25)
    # without the best mode, the next best (FDE 1, p .1 renormalised to .2) gives 1 + .8^2
    s = single_agent_scores(pred[:, 1:], gt, np.ones((1, 5), bool), prob[:, 1:], 6)
    assert s.brier_min_fde[0] == pytest.approx(1 + 0.8**2)


def test_miss_is_strictly_greater_than_two_metres():
    gt = np.zeros((3, 60, 2))
    pred = np.zeros((3, 1, 60, 2))
    pred[0, 0, -1, 0] = 2.0
    pred[1, 0, -1, 0] = np.nextafter(2.0, 3.0)
    pred[2, 0, -1, 0] = 1.0
    s = single_agent_scores(pred, gt, np.ones((3, 1), bool), None, 6)
    assert s.miss.tolist() == [0.0, 1.0, 0.0]


def test_best_mode_is_min_fde_and_min_ade_is_that_modes_ade():
    gt = np.zeros((1, 3, 2))
    pred = np.zeros((1, 2, 3, 2))
    pred[0, 0] = [[0, 0], [0, 0], [1.0, 0]]  # ADE 1/3, FDE 1
    pred[0, 1] = [[5, 0], [5, 0], [0.5, 0]]  # ADE 3.5, FDE 0.5 -> best
    s = single_agent_scores(pred, gt, np.ones((1, 2), bool), None, 6)
    assert s.best_mode[0] == 1
    assert s.min_fde[0] == pytest.approx(0.5)
    assert s.min_ade[0] == pytest.approx(3.5)  # not the minimum ADE over modes


def test_top_k_stable_sort_and_renormalisation():
    prob = np.array([[0.1, 0.3, 0.3, 0.2, 0.05, 0.05, 0.0]])
    index, kept, p = top_k_modes(prob, np.ones((1, 7), bool), 3)
    assert index[0].tolist() == [1, 2, 3]  # ties keep submission order
    assert p[0] == pytest.approx(np.array([0.3, 0.3, 0.2]) / 0.8)
    index, _, p = top_k_modes(None, np.ones((1, 7), bool), 6)
    assert index[0].tolist() == [0, 1, 2, 3, 4, 5] and p is None


def test_ties_of_fde_pick_the_more_probable_mode():
    gt = np.zeros((1, 2, 2))
    pred = np.zeros((1, 2, 2, 2))
    pred[0, :, -1, 0] = 1.0  # equal FDE
    s = single_agent_scores(pred, gt, np.ones((1, 2), bool), np.array([[0.3, 0.7]]), 6)
    assert s.best_mode[0] == 1


def test_av1_probability_metrics_and_floor():
    gt = np.zeros((2, 30, 2))
    pred = np.zeros((2, 2, 30, 2))
    pred[:, 1, :, 0] = 10.0  # mode 1 far off: a miss if chosen
    prob = np.array([[0.02, 0.98], [0.6, 0.4]])  # agent 0: best mode has p 0.02 < 0.05 floor
    cfg = av1_config()
    s = single_agent_scores(pred, gt, np.ones((2, 2), bool), prob, 6, config=cfg)
    assert s.p_min_fde[0] == pytest.approx(-math.log(0.05))
    assert s.p_min_fde[1] == pytest.approx(-math.log(0.6))
    assert s.brier_min_fde[0] == pytest.approx((1 - 0.02) ** 2)  # no floor for Brier
    assert s.p_miss.tolist() == pytest.approx([1 - 0.02, 1 - 0.6])
    # a missed best mode gives p-MR 1
    pred2 = pred + np.array([3.0, 0.0])
    s2 = single_agent_scores(pred2, gt, np.ones((2, 2), bool), prob, 6, config=cfg)
    assert s2.p_miss.tolist() == [1.0, 1.0]


@pytest.mark.parametrize("version, steps", [("av2", 60), ("av1", 30)])
def test_vectorised_equals_reference_loop(version, steps):
    rng = np.random.default_rng(5)
    pred, gt, prob = random_case(rng, 60, num_modes=8, steps=steps)
    prob = np.round(prob, 2)  # ties
    cfg = av1_config() if version == "av1" else av2_config()
    for k in (6, 1):
        acc = ArgoverseAccumulator(cfg)
        acc.add_single(single_agent_scores(pred, gt, np.ones((60, 8), bool), prob, k, config=cfg))
        got = acc.result()["values"]
        expected = reference_argoverse_single(pred, gt, prob, k, version=version)
        assert set(got) == set(expected)
        for name, value in expected.items():
            assert got[name] == pytest.approx(value, rel=1e-12), name


def test_ade_skips_invalid_ground_truth_steps():
    gt = np.zeros((1, 4, 2))
    pred = np.zeros((1, 1, 4, 2))
    pred[0, 0, :, 0] = [1, 100, 1, 1]
    valid = np.array([[True, False, True, True]])
    ade, fde = displacement_errors(pred, gt, valid)
    assert ade[0, 0] == pytest.approx(1.0) and fde[0, 0] == pytest.approx(1.0)
