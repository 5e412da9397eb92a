"""Each generator's realised statistics match its parameters, on many hand-built tracks."""

from __future__ import annotations

import numpy as np
import pytest
from masking_helpers import imperfect_validity, make_tables

from rmpdata.dataset.grid import interior_gaps
from rmpdata.masking import hashing
from rmpdata.masking.batch import track_batch
from rmpdata.masking.config import (
    Downsample,
    DropAgent,
    IdSwitch,
    Noise,
    Occlusion,
    Pipeline,
    RandomSteps,
    Truncate,
)
from rmpdata.masking.distributions import IntDistribution
from rmpdata.masking.generators import GENERATOR_FUNCTIONS, apply_pipeline, eligible_steps, selected_tracks
from rmpdata.masking.split_rows import split_agents

SCENES, TRACKS, STEPS, CURRENT = 500, 10, 20, 10
H = CURRENT + 1


@pytest.fixture(scope="module")
def tables():
    return make_tables(SCENES, tracks=TRACKS, num_steps=STEPS, current_step=CURRENT)


@pytest.fixture(scope="module")
def imperfect_tables():
    valid = imperfect_validity(SCENES * TRACKS, STEPS, CURRENT, seed=3)
    return make_tables(SCENES, tracks=TRACKS, num_steps=STEPS, current_step=CURRENT, valid=valid, seed=3)


def batch_of(tables, seed: int = 0):
    ids = tables["scenarios"].column("scenario_id").to_pylist()
    return track_batch(tables["agents"], ids, STEPS, CURRENT, seed)


def run(tables, config, seed: int = 0):
    batch = batch_of(tables, seed)
    eligible = eligible_steps(batch, config)
    GENERATOR_FUNCTIONS[config.name](batch, config, hashing.stream_id(0, config.name))
    return batch, eligible


def test_random_steps_drops_the_ratio_of_eligible_steps(imperfect_tables):
    batch, eligible = run(imperfect_tables, RandomSteps(ratio=0.7))
    dropped = (eligible & ~batch.valid).sum() / eligible.sum()
    assert eligible.sum() > 30_000
    assert abs(dropped - 0.70) < 0.01
    assert not np.any(~eligible & (batch.valid != batch.base_valid)), "only eligible steps change"


def test_random_steps_exact_drops_exactly_round_ratio_times_eligible(imperfect_tables):
    batch, eligible = run(imperfect_tables, RandomSteps(ratio=0.3, exact=True))
    expected = np.floor(0.3 * eligible.sum(axis=1) + 0.5)
    assert np.array_equal((eligible & ~batch.valid).sum(axis=1), expected)


def test_keep_current_holds_for_targets_by_default_and_for_all_when_true(tables):
    batch, _ = run(tables, RandomSteps(ratio=1.0))
    predicted = batch.is_target | batch.is_scored
    assert batch.valid[predicted, CURRENT].all()
    assert not batch.valid[~predicted & ~batch.is_sdc].any(), "ratio 1 drops everything else"
    assert batch.valid[batch.is_sdc].all(), "the sdc is not selected by default"
    batch, _ = run(tables, RandomSteps(ratio=1.0, keep_current=True))
    assert batch.valid[~batch.is_sdc, CURRENT].all()
    batch, _ = run(tables, RandomSteps(ratio=1.0, keep_current=False, agents="targets"))
    assert not batch.valid[batch.is_target].any()


@pytest.mark.parametrize("k", [1, 4, H])
def test_truncate_leaves_exactly_k_steps(tables, k):
    batch, _ = run(tables, Truncate(length=IntDistribution.fixed(k)))
    observed = batch.valid[~batch.is_sdc]
    assert np.all(observed.sum(axis=1) == k)
    assert observed[:, H - k :].all(), "the last k steps are the ones kept"


def test_truncate_length_distribution_is_realised(tables):
    length = IntDistribution.parse({"values": [1, 3, 11], "weights": [0.2, 0.3, 0.5]}, field="length")
    batch, _ = run(tables, Truncate(length=length))
    counts = batch.valid[~batch.is_sdc].sum(axis=1)
    for value, weight in zip(length.values, length.probabilities):
        assert abs(np.mean(counts == value) - weight) < 0.02


def test_occlusion_places_the_configured_gaps(tables):
    config = Occlusion(gap_count=IntDistribution.fixed(2), gap_length=IntDistribution.fixed(3))
    batch, _ = run(tables, config)
    count, _, lengths = interior_gaps(batch.valid[~batch.is_sdc])
    assert np.all(count == 2) and np.all(lengths == 3)
    assert np.all((~batch.valid[~batch.is_sdc]).sum(axis=1) == 6)
    assert batch.valid[:, 0].all() and batch.valid[:, CURRENT].all(), "gaps are interior"


def test_occlusion_gap_count_and_length_distributions(tables):
    config = Occlusion(
        gap_count=IntDistribution.parse({"values": [0, 1, 2], "weights": [0.5, 0.3, 0.2]}, field="c"),
        gap_length=IntDistribution.parse({"uniform": [1, 3]}, field="l"),
    )
    batch, _ = run(tables, config)
    count, _, lengths = interior_gaps(batch.valid[~batch.is_sdc])
    assert abs(np.mean(count == 0) - 0.5) < 0.02
    assert abs(np.mean(count == 1) - 0.3) < 0.02
    assert abs(np.mean(count == 2) - 0.2) < 0.02
    assert abs(lengths.mean() - 2.0) < 0.05


def test_id_switch_splits_a_track_into_fragment_and_remainder(tables):
    config = IdSwitch(probability=0.5)
    batch, _ = run(tables, config)
    switched = batch.switch_step >= 0
    eligible = selected_tracks(batch, config)
    assert abs(switched[eligible].mean() - 0.5) < 0.02
    assert np.all(batch.switch_step[switched] >= 1) and np.all(batch.switch_step[switched] <= CURRENT)
    table, layout = split_agents(tables["agents"], batch)
    assert table.num_rows == tables["agents"].num_rows + layout.fragment_tracks.size * STEPS
    track_ids = np.asarray(table.column("track_id").to_pylist())
    gt_ids = np.asarray(table.column("gt_track_id").to_pylist())
    steps = table.column("step").to_numpy()
    valid = table.column("valid").to_numpy()
    gt_valid = table.column("gt_valid").to_numpy()
    fragment = track_ids != gt_ids
    assert fragment.sum() == layout.fragment_tracks.size * STEPS
    switch_of_row = np.array([int(t.rsplit("~", 1)[1]) for t in track_ids[fragment]])
    assert not valid[fragment][steps[fragment] >= switch_of_row].any(), "a fragment ends before its switch"
    assert np.array_equal(gt_valid[fragment], steps[fragment] < switch_of_row), "truth covers its stretch"
    # The agent keeps only the part from its switch step on.
    own = ~fragment
    track_switch = np.repeat(batch.switch_step, STEPS)
    before_switch = steps[own] < track_switch
    assert not valid[own][before_switch].any()
    assert np.array_equal(gt_valid[own], tables["agents"].column("valid").to_numpy())


def test_drop_agent_misses_whole_histories_of_non_targets(tables):
    batch, _ = run(tables, DropAgent(probability=0.4))
    non_targets = ~batch.is_target & ~batch.is_sdc
    missed = ~batch.valid.any(axis=1)
    assert abs(missed[non_targets].mean() - 0.4) < 0.02
    assert not missed[batch.is_target].any()


def test_downsample_keeps_every_nth_step_back_from_current(tables):
    batch, _ = run(tables, Downsample(every=3))
    expected = (CURRENT - np.arange(H)) % 3 == 0
    assert np.all(batch.valid[~batch.is_sdc] == expected)


def test_gaussian_noise_has_the_configured_scale_per_type(tables):
    config = Noise(position_std=0.5, heading_std=0.1, velocity_std=0.2, type_scale=(("pedestrian", 2.0),))
    batch, _ = run(tables, config)
    pedestrian = batch.type_code == 1
    vehicles = (batch.type_code == 0) & ~batch.is_sdc
    x = batch.noise["x"] * 2.0**-20
    assert abs(x[vehicles].std() - 0.5) < 0.01
    assert abs(x[pedestrian].std() - 1.0) < 0.02
    assert abs(batch.noise["heading"][vehicles].std() * 2.0**-12 - 0.1) < 0.003
    assert not batch.noise["x"][batch.is_sdc].any()


def test_random_walk_noise_is_correlated_with_stationary_scale(tables):
    batch, _ = run(tables, Noise(kind="random_walk", correlation=0.9, position_std=0.3))
    x = batch.noise["x"][~batch.is_sdc] * 2.0**-20
    assert abs(x.std() - 0.3) < 0.01
    lag1 = np.corrcoef(x[:, :-1].ravel(), x[:, 1:].ravel())[0, 1]
    assert abs(lag1 - 0.9) < 0.02


def test_draws_depend_only_on_ids_not_batch_composition(tables):
    full = batch_of(tables, seed=7)
    apply_pipeline(full, Pipeline(generators=(RandomSteps(ratio=0.5), Noise())))
    half_tables = {
        "agents": tables["agents"].slice(0, (SCENES // 2) * TRACKS * STEPS),
        "scenarios": tables["scenarios"].slice(0, SCENES // 2),
    }
    half = batch_of(half_tables, seed=7)
    apply_pipeline(half, Pipeline(generators=(RandomSteps(ratio=0.5), Noise())))
    n = half.num_tracks
    assert np.array_equal(full.valid[:n], half.valid)
    assert np.array_equal(full.noise["x"][:n], half.noise["x"])
    other_seed = batch_of(half_tables, seed=8)
    apply_pipeline(other_seed, Pipeline(generators=(RandomSteps(ratio=0.5),)))
    assert not np.array_equal(other_seed.valid, half.valid)


def test_generators_never_mark_unobserved_steps_observed(imperfect_tables):
    batch = batch_of(imperfect_tables)
    apply_pipeline(
        batch,
        Pipeline(
            generators=(
                Truncate(length=IntDistribution.parse({"uniform": [1, 11]}, field="l")),
                Occlusion(),
                RandomSteps(ratio=0.2),
                Downsample(every=2, agents="non_targets"),
                DropAgent(probability=0.2),
            )
        ),
    )
    assert not np.any(batch.valid & ~batch.base_valid)
