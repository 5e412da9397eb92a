"""Per-agent and per-scenario completeness on hand-made scenes with known gaps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from stats_scenes import HandScene, Track, random_patterns, reference, scene_tables, write_hand_dataset

import rmpdata
from rmpdata.errors import InputError
from rmpdata.stats import AGENT_COMPLETENESS_SCHEMA, SCENARIO_COMPLETENESS_SCHEMA, iter_dataset_completeness
from rmpdata.testing.factories import write_scenes


def completeness(path: Path) -> tuple[pl.DataFrame, pl.DataFrame]:
    parts = list(iter_dataset_completeness(rmpdata.open(path)))
    return pl.concat([a for _, a, _ in parts]), pl.concat([s for _, _, s in parts])


def test_known_gaps_exact(tmp_path: Path) -> None:
    scene = HandScene(
        "s1",
        5,
        [
            Track("11111111", is_target=True, is_scored=True),  # complete
            Track("01011000"),  # late start, one gap of 1, lost before current
            Track("10011011", is_sdc=True),  # gap of 2
            Track("00000011"),  # never observed in the history, seen in the future
            Track("10000100", is_scored=True),  # one gap of 4, observed at current
            Track("10101100", object_type="pedestrian"),  # gaps 1 and 1
        ],
    )
    agents, scenarios = completeness(write_hand_dataset(tmp_path / "d", [[scene]]))
    assert agents.schema == pl.Schema(AGENT_COMPLETENESS_SCHEMA)
    rows = agents.to_dicts()
    expected = [
        (6, True, True, 0, 5, 0, 0, 0, [], 2),
        (3, False, False, 1, 4, 1, 1, 1, [1], 0),
        (3, False, False, 0, 4, 1, 2, 2, [2], 2),
        (0, False, False, None, None, 0, 0, 0, [], 2),
        (2, False, True, 0, 5, 1, 4, 4, [4], 0),
        (4, False, True, 0, 5, 2, 2, 1, [1, 1], 0),
    ]
    for row, exp in zip(rows, expected):
        observed, complete, at_current, first, last, num_gaps, gap_steps, longest, lengths, future = exp
        assert row["history_steps"] == 6
        assert row["history_observed"] == observed
        assert row["observed_fraction"] == observed / 6
        assert row["complete_history"] is complete
        assert row["observed_at_current"] is at_current
        assert (row["first_observed_step"], row["last_observed_step"]) == (first, last)
        assert (row["num_gaps"], row["gap_steps"], row["longest_gap"]) == (num_gaps, gap_steps, longest)
        assert row["gap_lengths"] == lengths
        assert (row["future_steps"], row["future_observed"]) == (2, future)
    assert [r["agent_group"] for r in rows] == ["target", "other", "sdc", "other", "scored", "other"]
    assert [r["is_selected"] for r in rows] == [True, False, False, False, True, False]
    assert [r["track_index"] for r in rows] == list(range(6))
    assert rows[3]["future_observed_fraction"] == 1.0

    assert scenarios.schema == pl.Schema(SCENARIO_COMPLETENESS_SCHEMA)
    s = scenarios.row(0, named=True)
    assert (s["agents"], s["targets"], s["selected"], s["complete_agents"]) == (6, 1, 2, 1)
    assert s["complete_share"] == pytest.approx(1 / 6)
    assert s["selected_complete_share"] == 0.5
    assert s["observed_fraction_mean"] == pytest.approx((6 + 3 + 3 + 0 + 2 + 4) / 36)


def test_group_precedence(tmp_path: Path) -> None:
    scene = HandScene(
        "g",
        1,
        [
            Track("111", is_target=True, is_scored=True, is_sdc=True),
            Track("111", is_scored=True, is_sdc=True),
            Track("111", is_sdc=True),
            Track("111"),
            Track("111", is_target=True),
        ],
    )
    agents, _ = completeness(write_hand_dataset(tmp_path / "d", [[scene]]))
    assert agents["agent_group"].to_list() == ["target", "scored", "sdc", "other", "target"]
    assert agents["is_selected"].to_list() == [True, True, False, False, True]


@pytest.mark.parametrize("current_step", [0, 1, 10, 19, 49, 63])
def test_random_patterns_match_reference(tmp_path: Path, current_step: int) -> None:
    rng = np.random.default_rng(current_step)
    num_steps = current_step + 1 + int(rng.integers(0, 30))
    scenes = []
    for i in range(6):
        p = float(rng.uniform(0.2, 0.95))
        patterns = random_patterns(rng, 25, num_steps, p)
        patterns += ["0" * num_steps, "1" * num_steps, "1" + "0" * (num_steps - 2) + "1"]
        patterns.append("0" * current_step + "1" * (num_steps - current_step))
        scenes.append(HandScene(f"r{i}", current_step, [Track(pat) for pat in patterns]))
    agents, scenarios = completeness(write_hand_dataset(tmp_path / "d", [scenes[:4], scenes[4:]]))
    assert agents.height == sum(len(s.tracks) for s in scenes)
    rows = iter(agents.to_dicts())
    for scene in scenes:
        for index, track in enumerate(scene.tracks):
            row = next(rows)
            assert (row["scenario_id"], row["track_index"]) == (scene.scenario_id, index)
            expected = reference(track.pattern, current_step)
            assert {k: row[k] for k in expected} == expected, (scene.scenario_id, index, track.pattern)
    assert scenarios["scenario_id"].to_list() == [s.scenario_id for s in scenes]


def test_split_uses_observed_valid_not_ground_truth(tmp_path: Path) -> None:
    import pyarrow as pa

    from rmpdata.dataset import DatasetWriter, schema

    scene = HandScene("m", 4, [Track("111111", is_target=True), Track("111111")])
    parent = write_hand_dataset(tmp_path / "parent", [[scene]])
    tables = scene_tables([scene])
    agents = tables["agents"]
    masked_valid = pa.array([c == "1" for c in "101011" + "001111"])
    split_agents = agents.set_column(agents.schema.get_field_index("valid"), "valid", masked_valid)
    for name, column in (("gt_valid", agents["valid"]), ("gt_track_id", agents["track_id"])):
        split_agents = split_agents.append_column(name, column)
    tables["agents"] = schema.conform(split_agents, "agents")
    writer = DatasetWriter(tmp_path / "split", source="synthetic", stage="mask", config={}, parent=parent)
    writer.write_part("part-00000", tables)
    writer.finalize()
    assert rmpdata.open(tmp_path / "split").is_split
    split, _ = completeness(tmp_path / "split")
    assert split["history_observed"].to_list() == [3, 3]
    assert split["num_gaps"].to_list() == [2, 0]
    assert split["first_observed_step"].to_list() == [0, 2]
    raw, _ = completeness(parent)
    assert raw["complete_history"].to_list() == [True, True]


def test_history_longer_than_64_steps_is_a_clear_error(tmp_path: Path) -> None:
    scene = HandScene("long", 64, [Track("1" * 70)])
    path = write_hand_dataset(tmp_path / "d", [[scene]])
    with pytest.raises(InputError, match="at most 64 steps") as info:
        completeness(path)
    assert str(path) in str(info.value)


def test_scenario_without_agents_is_kept(tmp_path: Path) -> None:
    scenes = [
        HandScene("a", 2, [Track("1111")]),
        HandScene("empty", 2, []),
        HandScene("b", 2, [Track("0011")]),
    ]
    _, scenarios = completeness(write_hand_dataset(tmp_path / "d", [scenes]))
    assert scenarios["scenario_id"].to_list() == ["a", "empty", "b"]
    assert scenarios["agents"].to_list() == [1, 0, 1]
    assert scenarios["complete_agents"].to_list() == [1, 0, 0]


def test_fold_paths_agree(tmp_path: Path) -> None:
    from rmpdata.stats import agent_completeness

    rng = np.random.default_rng(5)
    scenes = [
        HandScene(
            f"f{i}", 7, [Track(p, is_target=j == 0) for j, p in enumerate(random_patterns(rng, 9, 20, 0.6))]
        )
        for i in range(5)
    ]
    path = write_hand_dataset(tmp_path / "d", [scenes])
    dataset = rmpdata.open(path)
    by_grid, _ = completeness(path)
    by_position = agent_completeness(dataset.agents, dataset.scenarios, dataset="d", ordered=True).collect()
    by_key = (
        agent_completeness(dataset.agents, dataset.scenarios, dataset="d", max_history_steps=8)
        .collect(engine="streaming")
        .sort("scenario_id", "track_index")
    )
    assert by_position.equals(by_grid)
    assert by_key.equals(by_grid.sort("scenario_id", "track_index"))


def test_part_with_mixed_num_steps(tmp_path: Path) -> None:
    scenes = [
        HandScene("short", 3, [Track("101101"), Track("011111")]),
        HandScene("long", 3, [Track("1001" + "1" * 8)]),
    ]
    agents, _ = completeness(write_hand_dataset(tmp_path / "d", [scenes]))
    patterns = [(t.pattern, s.current_step) for s in scenes for t in s.tracks]
    for row, (pattern, current) in zip(agents.to_dicts(), patterns):
        expected = reference(pattern, current)
        assert {k: row[k] for k in expected} == expected


@pytest.mark.parametrize("breakage", ["swapped steps", "repeated step 0"])
def test_rows_out_of_order_are_a_clear_error(tmp_path: Path, breakage: str) -> None:
    import pyarrow as pa

    tables = scene_tables([HandScene("bad", 2, [Track("1011"), Track("1111")])])
    agents = tables["agents"]
    if breakage == "swapped steps":
        tables["agents"] = agents.take([0, 1, 2, 3, 5, 4, 6, 7])  # two steps of track 1 swapped
    else:
        steps = agents["step"].to_pylist()
        steps[1] = 0  # track 0 has steps 0, 0, 2, 3
        tables["agents"] = agents.set_column(
            agents.schema.get_field_index("step"), "step", pa.array(steps, pa.int32())
        )
    write_scenes(tmp_path / "bad", [tables], stage="handmade")
    with pytest.raises(InputError, match="dense grid") as info:
        completeness(tmp_path / "bad")
    assert "agents/part-00000.parquet" in str(info.value) and "scenario bad" in str(info.value)


def test_parts_in_flight_do_not_change_output(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    parts = [
        [HandScene(f"p{k}-{i}", 5, [Track(p) for p in random_patterns(rng, 6, 12, 0.7)]) for i in range(3)]
        for k in range(5)
    ]
    dataset = rmpdata.open(write_hand_dataset(tmp_path / "d", parts))
    outputs = []
    for in_flight in (1, 2, 4):
        results = list(iter_dataset_completeness(dataset, parts_in_flight=in_flight))
        assert [part for part, _, _ in results] == dataset.parts
        outputs.append((pl.concat([a for _, a, _ in results]), pl.concat([s for _, _, s in results])))
    for agents, scenarios in outputs[1:]:
        assert agents.equals(outputs[0][0]) and scenarios.equals(outputs[0][1])


def test_scenario_ids_from_num_agents_and_when_num_agents_is_wrong(tmp_path: Path) -> None:
    import pyarrow as pa

    scenes = [
        HandScene("a", 2, [Track("1101"), Track("0111")]),
        HandScene("empty", 2, []),
        HandScene("b", 2, [Track("1011")]),
    ]
    tables = scene_tables(scenes)
    scenarios = tables["scenarios"]
    index = scenarios.schema.get_field_index("num_steps")
    tables["scenarios"] = scenarios.set_column(index, "num_steps", pa.array([4, 4, 4], pa.int32()))
    write_scenes(tmp_path / "good", [tables], stage="handmade")
    good, per_scenario = completeness(tmp_path / "good")
    assert good["scenario_id"].to_list() == ["a", "a", "b"]
    assert per_scenario["agents"].to_list() == [2, 0, 1]

    # Same total, wrong split between scenarios: the fast path notices and reads the rows' own ids.
    index = scenarios.schema.get_field_index("num_agents")
    wrong = tables["scenarios"].set_column(index, "num_agents", pa.array([1, 0, 2], pa.int32()))
    write_scenes(tmp_path / "wrong", [{**tables, "scenarios": wrong}], stage="handmade")
    again, _ = completeness(tmp_path / "wrong")
    assert again.equals(good.with_columns(dataset=pl.lit("wrong")))
