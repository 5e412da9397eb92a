"""Grouped distributions: exact counts, quantiles equal to numpy's, fixed bins."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from stats_scenes import HandScene, Track, random_patterns, write_hand_dataset

import rmpdata
from rmpdata.stats import (
    FractionBins,
    completeness_summary,
    first_observed_step_distribution,
    gap_length_distribution,
    iter_dataset_completeness,
    observed_fraction_histogram,
)


@pytest.fixture(scope="module")
def agents(tmp_path_factory: pytest.TempPathFactory) -> pl.DataFrame:
    rng = np.random.default_rng(7)
    scenes = []
    for i in range(8):
        tracks = [Track("1" * 30, is_target=True, is_scored=True)]
        kinds = ("vehicle", "pedestrian", "cyclist")
        for j, pattern in enumerate(random_patterns(rng, 20, 30, float(rng.uniform(0.3, 0.9)))):
            tracks.append(Track(pattern, object_type=kinds[j % 3], is_sdc=j == 0, is_scored=j == 1))
        scenes.append(HandScene(f"d{i}", 9, tracks, split="train" if i < 4 else "val"))
    path = write_hand_dataset(tmp_path_factory.mktemp("dist") / "d", [scenes])
    return pl.concat([a for _, a, _ in iter_dataset_completeness(rmpdata.open(path), label="d")])


def test_summary_matches_direct_computation(agents: pl.DataFrame) -> None:
    summary = completeness_summary(agents, ["is_selected"])
    assert summary["is_selected"].to_list() == [False, True]
    for selected in (False, True):
        rows = agents.filter(pl.col("is_selected") == selected)
        got = summary.filter(pl.col("is_selected") == selected).row(0, named=True)
        fractions = rows["observed_fraction"].to_numpy()
        assert got["agents"] == rows.height
        assert got["complete_share"] == pytest.approx(float(np.mean(fractions == 1.0)))
        assert got["observed_fraction_mean"] == pytest.approx(float(fractions.mean()))
        for q in (0.05, 0.25, 0.5, 0.75, 0.95):
            assert got[f"observed_fraction_q{round(q * 100):02d}"] == pytest.approx(
                float(np.quantile(fractions, q))
            )
        assert got["with_gap_share"] == pytest.approx(float((rows["num_gaps"] > 0).mean()))
        assert got["longest_gap_max"] == rows["longest_gap"].max()


def test_summary_without_keys_and_by_every_column(agents: pl.DataFrame) -> None:
    overall = completeness_summary(agents, [])
    assert overall.height == 1 and overall["agents"][0] == agents.height
    for by in (["dataset"], ["source", "split"], ["object_type"], ["agent_group"]):
        summary = completeness_summary(agents, by)
        assert int(summary["agents"].sum()) == agents.height
    groups = completeness_summary(agents, ["agent_group"])["agent_group"].to_list()
    assert groups == ["target", "scored", "sdc", "other"]
    with pytest.raises(ValueError, match="cannot group by"):
        completeness_summary(agents, ["x"])


def test_histogram_bins_are_exact() -> None:
    # 3/10 must land in 30-40% (floating 0.3 * 10 could fall below 3), 10/10 in the complete bin.
    frame = pl.DataFrame(
        {
            "dataset": ["a"] * 4,
            "history_observed": [3, 10, 9, 0],
            "history_steps": [10, 10, 10, 10],
        }
    ).with_columns(observed_fraction=pl.col("history_observed") / pl.col("history_steps"))
    histogram = observed_fraction_histogram(frame, ["dataset"])
    assert histogram.height == 12
    # Never observed (0/10) has a bin of its own, apart from the barely observed.
    assert histogram.filter(pl.col("agents") > 0)["bin_label"].to_list() == [
        "never",
        "30-40%",
        "90-100%",
        "100%",
    ]
    assert histogram["share"].sum() == pytest.approx(1.0)
    five = observed_fraction_histogram(
        frame, [], bins=FractionBins(num_bins=5, separate_complete=False, separate_never=False)
    )
    assert five["agents"].to_list() == [1, 1, 0, 0, 2]
    barely = frame.with_columns(
        history_observed=pl.Series([1, 20, 19, 0]), history_steps=pl.Series([20, 20, 20, 20])
    ).with_columns(observed_fraction=pl.col("history_observed") / pl.col("history_steps"))
    labels = observed_fraction_histogram(barely, [])
    assert labels.filter(pl.col("agents") > 0)["bin_label"].to_list() == [
        "never",
        ">0-10%",
        "90-100%",
        "100%",
    ]


def test_histogram_counts(agents: pl.DataFrame) -> None:
    histogram = observed_fraction_histogram(agents, ["is_selected"])
    assert histogram.height == 2 * 12
    for selected in (False, True):
        rows = agents.filter(pl.col("is_selected") == selected)
        h = histogram.filter(pl.col("is_selected") == selected)
        observed, steps = rows["history_observed"].to_numpy(), rows["history_steps"].to_numpy()
        binned = np.where(observed == 0, 0, observed * 10 // steps + 1)
        expected = np.bincount(np.where(observed == steps, 11, binned), minlength=12)
        assert h["agents"].to_list() == expected.tolist()


def test_gap_and_first_observed_distributions(agents: pl.DataFrame) -> None:
    gaps = gap_length_distribution(agents, ["dataset"])
    lengths = [g for row in agents["gap_lengths"].to_list() for g in row]
    values, counts = np.unique(lengths, return_counts=True)
    assert gaps["gap_length"].to_list() == values.tolist()
    assert gaps["gaps"].to_list() == counts.tolist()
    assert int(gaps["gaps"].sum()) == int(agents["num_gaps"].sum())
    with_length = [sum(1 for row in agents["gap_lengths"].to_list() if v in row) for v in values]
    assert gaps["agents_with_gap_of_length"].to_list() == with_length

    first = first_observed_step_distribution(agents, ["dataset"])
    assert int(first["agents"].sum()) == agents.height
    direct = agents.group_by("first_observed_step").len()
    joined = first.join(direct, on="first_observed_step", nulls_equal=True)
    assert joined.height == first.height
    assert (joined["agents"] == joined["len"]).all()


def test_outputs_do_not_depend_on_row_order(agents: pl.DataFrame) -> None:
    shuffled = agents.sample(fraction=1.0, shuffle=True, seed=3)
    for function in (completeness_summary, gap_length_distribution, first_observed_step_distribution):
        assert function(agents, ["object_type"]).equals(function(shuffled, ["object_type"]))
    assert observed_fraction_histogram(agents, ["split"]).equals(
        observed_fraction_histogram(shuffled, ["split"])
    )


def test_empty_table() -> None:
    from rmpdata.stats import AGENT_COMPLETENESS_SCHEMA

    empty = pl.DataFrame(schema=AGENT_COMPLETENESS_SCHEMA)
    assert completeness_summary(empty, ["dataset"]).height == 0
    assert gap_length_distribution(empty, ["dataset"]).height == 0
    assert observed_fraction_histogram(empty, ["dataset"]).height == 0


def test_written_dataset_round_trip(tmp_path: Path) -> None:
    path = write_hand_dataset(tmp_path / "d", [[HandScene("x", 2, [Track("1011")])]])
    ((_, agent_rows, _),) = iter_dataset_completeness(rmpdata.open(path))
    assert agent_rows["dataset"].to_list() == ["d"]
    assert agent_rows["gap_lengths"].to_list() == [[1]]


def test_one_pass_summaries_equal_separate_calls(agents: pl.DataFrame) -> None:
    from rmpdata.stats import completeness_summaries

    groupings = [["dataset"], ["dataset", "is_selected"], ["object_type"], ["source", "split"], []]
    together = completeness_summaries(agents, groupings)
    for by, summary in zip(groupings, together):
        assert summary.equals(completeness_summary(agents, by)), by
