"""Completeness of the real samples in ../shared/data, against the samples' known contents."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest
from sample_data import sample_path
from stats_scenes import reference

import rmpdata
from rmpdata.converters import convert
from rmpdata.stats import completeness_summary, iter_dataset_completeness


def _convert(source: str, inputs: list[Path], out: Path) -> Path:
    convert(source, [str(p) for p in inputs], str(out), progress=False)
    return out


def _agents(path: Path) -> pl.DataFrame:
    return pl.concat([a for _, a, _ in iter_dataset_completeness(rmpdata.open(path))])


def test_av1_agent_tracks_complete_others_not(shared_data: Path, tmp_path: Path) -> None:
    dataset = _convert("av1", [sample_path(shared_data, "av1")], tmp_path / "av1")
    agents = _agents(dataset)
    assert agents.height == 15266  # every track of the 393 sequences
    assert agents["current_step"].unique().to_list() == [19]
    source_type = (
        rmpdata.open(dataset).agents.group_by("scenario_id", "track_index").agg(pl.col("source_type").first())
    )
    agents = agents.join(source_type.collect(), on=["scenario_id", "track_index"])
    agent_tracks = agents.filter(pl.col("source_type") == "AGENT")
    others = agents.filter(pl.col("source_type") == "OTHERS")
    assert agent_tracks.height == 393 and agent_tracks["is_target"].all()
    assert agent_tracks["complete_history"].all() and (agent_tracks["observed_fraction"] == 1.0).all()
    assert (agent_tracks["num_gaps"] == 0).all() and (agent_tracks["future_observed_fraction"] == 1.0).all()
    av_tracks = agents.filter(pl.col("source_type") == "AV")
    assert av_tracks.height == 393 and av_tracks["complete_history"].all()
    assert others.height == 15266 - 2 * 393
    assert not others["complete_history"].all()
    summary = completeness_summary(agents, ["is_selected"])
    shares = dict(zip(summary["is_selected"].to_list(), summary["complete_share"].to_list()))
    assert shares[True] == 1.0 and shares[False] < 0.5


def test_womd_targets_equal_direct_count(shared_data: Path, tmp_path: Path) -> None:
    record = sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord")
    dataset = _convert("womd", [record], tmp_path / "womd")
    agents = _agents(dataset)
    assert agents.height == 83 and agents["current_step"].unique().to_list() == [10]
    targets = agents.filter(pl.col("is_target")).sort("track_index")
    assert targets["track_index"].to_list() == [42, 43, 72]
    assert agents.filter(pl.col("is_sdc"))["track_index"].to_list() == [82]
    rows = rmpdata.open(dataset).agents.filter(pl.col("is_target")).collect()
    for target in targets.iter_rows(named=True):
        steps = rows.filter(pl.col("track_index") == target["track_index"]).sort("step")
        assert steps.height == 91
        pattern = "".join("1" if v else "0" for v in steps["valid"].to_list())
        expected = reference(pattern, 10)
        assert {k: target[k] for k in expected} == expected, target["track_index"]
        assert target["history_observed"] == int(steps.filter(pl.col("step") <= 10)["valid"].sum())
        assert target["future_observed"] == int(steps.filter(pl.col("step") > 10)["valid"].sum())
    by_type = completeness_summary(agents, ["object_type"])
    assert dict(zip(by_type["object_type"].to_list(), by_type["agents"].to_list())) == {
        "cyclist": 3,
        "pedestrian": 10,
        "vehicle": 70,
    }


def test_av2_known_counts(shared_data: Path, tmp_path: Path) -> None:
    scenario = sample_path(shared_data, "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151")
    agents = _agents(_convert("av2", [scenario], tmp_path / "av2"))
    assert agents.height == 58 and agents["history_steps"].unique().to_list() == [50]
    assert agents["complete_history"].sum() == 12
    assert (agents["history_observed"] == 0).sum() == 20
    assert agents["observed_at_current"].sum() == 25
    focal = agents.filter(pl.col("is_target"))
    assert focal["track_id"].to_list() == ["138951"] and focal["complete_history"].all()


@pytest.mark.parametrize("name", ["av1"])
def test_real_sample_report(shared_data: Path, tmp_path: Path, name: str) -> None:
    from rmpdata.stats import ReportConfig, make_report

    dataset = _convert(name, [sample_path(shared_data, name)], tmp_path / name)
    summary = make_report([dataset], tmp_path / "report", config=ReportConfig(progress=False))
    (figures,) = summary.datasets
    assert figures.selected_agents == 393 and figures.selected_complete_share == 1.0
    assert figures.other_complete_share is not None and figures.other_complete_share < 0.5
