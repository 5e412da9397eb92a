"""Relative-motion features: hand-computed cases, invariance, splits, the dataset-level stage and CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import test_segments

import rmpdata
from rmpdata.cli import main as cli_main
from rmpdata.dataset.schema import GROUND_TRUTH_FIELDS, RELATIVE_MOTION_SCHEMA, conform
from rmpdata.dataset.validate import validate
from rmpdata.errors import InputError
from rmpdata.features.relative import (
    RelativeMotionConfig,
    compute_relative_motion,
    nearest_segments,
    relative_motion_tables,
    scene_relative_motion,
)
from rmpdata.features.segments import segment_map
from rmpdata.geometry import wrap_angle
from rmpdata.testing import factories
from rmpdata.testing.factories import tiny_scenes, write_scenes

#: The real-sample fixture (converted WOMD / AV2 datasets) shared with the segmentation tests.
converted = test_segments.converted


def agents_table(
    x: np.ndarray,
    y: np.ndarray,
    heading: np.ndarray,
    valid: np.ndarray,
    *,
    is_target: np.ndarray | None = None,
    scenario_id: str = "s",
    track_ids: list[str] | None = None,
) -> pa.Table:
    """Agents rows of one scenario from (N, T) arrays (invalid rows get nulls); every track a target by default."""
    is_target = np.ones(valid.shape[0], bool) if is_target is None else is_target
    states = {"x": x, "y": y, "heading": heading}
    return factories.agents_table(scenario_id, valid, states, track_id=track_ids, is_target=is_target)


def map_table(
    polylines: list[np.ndarray], scenario_id: str = "s", kinds: list[str] | None = None
) -> pa.Table:
    return factories.map_table(scenario_id, polylines, polyline_type=kinds or "lane_center")


def test_agent_heading_north_beside_an_east_west_lane():
    steps = 4
    # Agent drives north along x = 0 (y = 0, 1, 2, 3); an east-bound lane at y = 2 from x = 4 to 6.
    y = np.arange(steps, dtype=float)[None, :]
    agents = agents_table(np.zeros((1, steps)), y, np.full((1, steps), np.pi / 2), np.ones((1, steps), bool))
    east = np.array([[4.0, 2.0], [5.0, 2.0], [6.0, 2.0]])
    west = east[::-1] + [0.0, 10.0]  # a west-bound lane further away, at y = 12
    result = scene_relative_motion(agents, map_table([east, west]), current_step=3)
    assert result.segment_index.tolist() == [[0, 1]]
    # Agent frame: x forward (north), y to the left (west). The lane centre (5, 2) is seen at
    # forward 2 - y_t, left -5; its direction (east) is -pi/2 relative to a northward heading.
    assert np.allclose(result.dx[0, 0], 2.0 - y[0], atol=1e-5)
    assert np.allclose(result.dy[0, 0], -5.0, atol=1e-5)
    assert np.allclose(result.distance[0, 0], np.hypot(2.0 - y[0], 5.0), atol=1e-5)
    assert np.allclose(result.rel_orientation[0, 0], -np.pi / 2, atol=1e-6)
    # West-bound lane: direction pi (stored as -pi) minus pi/2 -> pi/2.
    assert np.allclose(result.rel_orientation[0, 1], np.pi / 2, atol=1e-6)
    assert result.valid.all() and result.features().shape == (1, 2, 4, 4)

    table = result.to_table()
    assert table.schema.equals(RELATIVE_MOTION_SCHEMA, check_metadata=False)
    assert table.num_rows == 1 * 2 * 4
    assert table.column("rank").to_pylist() == [0] * 4 + [1] * 4
    assert table.column("step").to_pylist() == [0, 1, 2, 3] * 2
    assert table.column("polyline_index").to_pylist() == [0] * 4 + [1] * 4
    assert np.allclose(table.column("dy").to_numpy()[:4], -5.0, atol=1e-5)


def test_orientation_is_wrapped_and_single_points_have_none():
    agents = agents_table(np.zeros((1, 1)), np.zeros((1, 1)), np.full((1, 1), -3.0), np.ones((1, 1), bool))
    lane = np.array([[1.0, 0.0], [1.0, 1.0]])  # north: pi/2 - (-3) = 4.57 -> wraps to 4.57 - 2 pi
    stop = np.array([[0.0, 2.0]])
    result = scene_relative_motion(
        agents, map_table([lane, stop], kinds=["lane_center", "stop_sign"]), current_step=0
    )
    order = result.segment_index[0].tolist()
    assert order == [0, 1]
    assert result.rel_orientation[0, 0, 0] == pytest.approx(np.pi / 2 + 3.0 - 2 * np.pi, abs=1e-6)
    assert np.isnan(result.rel_orientation[0, 1, 0]) and np.isfinite(result.dx[0, 1, 0])
    table = result.to_table()
    assert table.column("rel_orientation").null_count == 1 and table.column("dx").null_count == 0


def random_scene(rng: np.random.Generator, num_tracks: int = 5, num_steps: int = 8):
    x = rng.uniform(-40, 40, (num_tracks, 1)) + np.cumsum(rng.normal(0, 1, (num_tracks, num_steps)), axis=1)
    y = rng.uniform(-40, 40, (num_tracks, 1)) + np.cumsum(rng.normal(0, 1, (num_tracks, num_steps)), axis=1)
    heading = rng.uniform(-np.pi, np.pi, (num_tracks, num_steps))
    valid = rng.random((num_tracks, num_steps)) > 0.2
    valid[:, -1] = True
    polylines = []
    for _ in range(30):
        start = rng.uniform(-60, 60, 2)
        angle = rng.uniform(-np.pi, np.pi)
        n = int(rng.integers(1, 50))
        steps = np.stack(
            [
                np.cos(angle + np.cumsum(rng.normal(0, 0.05, n))),
                np.sin(angle + np.cumsum(rng.normal(0, 0.05, n))),
            ],
            1,
        )
        polylines.append(start + 0.5 * np.cumsum(steps, axis=0))
    return x, y, heading, valid, polylines


def test_rotating_and_translating_the_scene_changes_nothing():
    rng = np.random.default_rng(3)
    x, y, heading, valid, polylines = random_scene(rng)
    config = RelativeMotionConfig(k=40)
    base = scene_relative_motion(
        agents_table(x, y, heading, valid), map_table(polylines), current_step=6, config=config
    )

    theta, shift = 1.1, np.array([2500.0, -1300.0])
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    xy = np.stack([x, y], -1) @ rot.T + shift
    moved_agents = agents_table(xy[..., 0], xy[..., 1], wrap_angle(heading + theta), valid)
    moved_map = map_table([p @ rot.T + shift for p in polylines])
    moved = scene_relative_motion(moved_agents, moved_map, current_step=6, config=config)

    assert np.array_equal(base.segment_index, moved.segment_index)
    assert np.array_equal(base.valid, moved.valid)
    for name in ("dx", "dy", "distance"):
        a, b = getattr(base, name), getattr(moved, name)
        assert np.array_equal(np.isnan(a), np.isnan(b))
        assert np.allclose(a, b, atol=2e-4, equal_nan=True), name
    diff = wrap_angle(base.rel_orientation.astype(np.float64) - moved.rel_orientation)
    assert np.nanmax(np.abs(diff)) < 1e-5


def test_nearest_segments_come_from_the_last_observed_position():
    # Observed at steps 0 and 1 near lane A, unobserved at 2 (the current step) where it would be near B.
    x = np.array([[0.0, 0.0, 100.0]])
    agents = agents_table(x, np.zeros((1, 3)), np.zeros((1, 3)), np.array([[True, True, False]]))
    lane_a = np.array([[0.0, 1.0], [1.0, 1.0]])
    lane_b = np.array([[100.0, 1.0], [101.0, 1.0]])
    result = scene_relative_motion(
        agents, map_table([lane_b, lane_a]), current_step=2, config=RelativeMotionConfig(k=1)
    )
    assert result.reference_step.tolist() == [1]
    assert result.polyline_index.tolist() == [[1]]
    assert result.step_valid.tolist() == [[True, True, False]]
    table = result.to_table()
    assert table.column("valid").to_pylist() == [True, True, False]
    assert table.column("dx").to_pylist()[2] is None


def split_of(agents: pa.Table, masked: np.ndarray, *, keep_values: bool = False) -> pa.Table:
    """A hand-made split: rows where ``masked`` (flat) is True become unobserved; the truth moves to gt_*."""
    truth = {
        f.name: agents.column(f.name[3:]) for f in GROUND_TRUTH_FIELDS if f.name[3:] in agents.column_names
    }
    observed = agents.set_column(
        agents.schema.get_field_index("valid"),
        "valid",
        pa.array(agents["valid"].to_numpy(zero_copy_only=False) & ~masked),
    )
    if not keep_values:  # a perception stack delivers nothing at masked steps
        for name in ("x", "y", "heading"):
            col = observed.column(name)
            observed = observed.set_column(observed.schema.get_field_index(name), name, pc_mask(col, masked))
    for field in GROUND_TRUTH_FIELDS:
        if field.name == "gt_track_id":
            observed = observed.append_column(field, agents.column("track_id"))
        else:
            observed = observed.append_column(field, truth[field.name].cast(field.type))
    return conform(observed, "agents", split=True)


def pc_mask(column: pa.ChunkedArray, masked: np.ndarray) -> pa.Array:
    values = column.to_numpy()
    return pa.array(values, type=column.type, mask=masked | np.isnan(values))


@pytest.mark.parametrize("keep_values", [False, True])
def test_split_masked_steps_give_invalid_rows_exactly_there(keep_values):
    rng = np.random.default_rng(11)
    x, y, heading, _, polylines = random_scene(rng, num_tracks=4, num_steps=9)
    valid = np.ones_like(x, dtype=bool)
    agents = agents_table(x, y, heading, valid)
    current = 6
    masked = np.zeros_like(valid)
    masked[0, [1, 2]] = True  # gaps in the history (not the last observed step)
    masked[2, :3] = True  # late detection
    masked[:, current + 1 :] = False  # future steps are never corrupted
    split = split_of(agents, masked.reshape(-1), keep_values=keep_values)
    config = RelativeMotionConfig(k=12)
    raw = scene_relative_motion(agents, map_table(polylines), current_step=current, config=config)
    obs = scene_relative_motion(split, map_table(polylines), current_step=current, config=config)
    expected_valid = ~masked[:, : current + 1]
    assert np.array_equal(obs.step_valid, expected_valid)
    assert np.array_equal(obs.segment_index, raw.segment_index)  # the last observed step is unmasked
    for name in ("dx", "dy", "distance", "rel_orientation"):
        values = getattr(obs, name)
        assert np.all(np.isnan(values[~np.broadcast_to(expected_valid[:, None, :], values.shape)]))
        both = obs.valid
        assert np.array_equal(values[both], getattr(raw, name)[both], equal_nan=True)
    table = obs.to_table()
    valid_col = table.column("valid").to_numpy(zero_copy_only=False)
    assert table.column("dx").null_count == int((~valid_col).sum()) > 0
    rows = (
        pl.from_arrow(table)
        .filter(~pl.col("valid"))
        .select("track_id", "step")
        .unique()
        .sort("track_id", "step")
    )
    assert rows.rows() == [("t0", 1), ("t0", 2), ("t2", 0), ("t2", 1), ("t2", 2)]

    # The truth columns are never read: scrambling them changes nothing.
    scrambled = split.set_column(
        split.schema.get_field_index("gt_x"), "gt_x", pa.array(np.full(split.num_rows, 1e6))
    )
    again = scene_relative_motion(scrambled, map_table(polylines), current_step=current, config=config)
    assert again.to_table().equals(table)


def test_agent_sets_and_unobserved_agents():
    x = np.zeros((3, 3))
    valid = np.array([[True] * 3, [False] * 3, [True] * 3])
    agents = agents_table(x, x, x, valid, is_target=np.array([False, True, True]), track_ids=["b", "c", "a"])
    lane = map_table([np.array([[0.0, 1.0], [1.0, 1.0]])])
    everyone = scene_relative_motion(agents, lane, current_step=2, config=RelativeMotionConfig(agents="all"))
    assert everyone.track_index.tolist() == [0, 1, 2] and everyone.has_reference.tolist() == [
        True,
        False,
        True,
    ]
    targets = scene_relative_motion(agents, lane, current_step=2)
    assert targets.track_id.tolist() == ["c", "a"]
    # Rows are ordered by track_id; the never-observed agent has none.
    assert targets.to_table().column("track_id").to_pylist() == ["a"] * 3
    assert everyone.to_table().column("track_id").to_pylist() == ["a"] * 3 + ["b"] * 3


def test_k_all_and_k_larger_than_the_map():
    rng = np.random.default_rng(5)
    x, y, heading, valid, polylines = random_scene(rng, num_tracks=2, num_steps=3)
    table = map_table(polylines)
    segments = segment_map(table)
    result = scene_relative_motion(
        agents_table(x, y, heading, valid), segments, current_step=2, config=RelativeMotionConfig(k=None)
    )
    assert result.k == len(segments)
    assert all(sorted(row) == list(range(len(segments))) for row in result.segment_index.tolist())
    d = result.distance[:, :, -1]
    assert np.all(np.diff(d, axis=1) >= -1e-4)  # nearest first (distance at the reference step)
    big = scene_relative_motion(
        agents_table(x, y, heading, valid), table, current_step=2, config=RelativeMotionConfig(k=10_000)
    )
    assert big.k == len(segments)


def test_bad_scenes_raise_input_errors():
    agents = agents_table(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), np.ones((1, 3), bool))
    lane = map_table([np.array([[0.0, 1.0], [1.0, 1.0]])])
    with pytest.raises(InputError, match="current_step 3"):
        scene_relative_motion(agents, lane, current_step=3)
    with pytest.raises(InputError, match="dense grid"):
        scene_relative_motion(agents.slice(0, 2).take([1, 0]), lane, current_step=1, num_steps=2)
    with pytest.raises(ValueError):
        RelativeMotionConfig(agents="everyone")


def write_dataset(path: Path, parts: int = 2) -> Path:
    pieces = [tiny_scenes(2, offset=2 * k, current_step=2) for k in range(parts)]
    return write_scenes(path, pieces, config={"parts": parts})


def test_dataset_stage_writes_a_valid_table_and_records_drops(tmp_path):
    path = write_dataset(tmp_path / "ds")
    summary = compute_relative_motion(path, k=4, agents="all", progress=False)
    assert validate(path) == []
    ds = rmpdata.open(path)
    assert ds.has_table("relative_motion")
    manifest = ds.manifest
    assert manifest["derived"]["relative_motion"]["config"]["k"] == 4
    # 4 scenes x 3 tracks x 1 segment (a 4-point lane) x 3 history steps.
    assert summary.rows == manifest["counts"]["rows"]["relative_motion"] == 4 * 3 * 1 * 3
    assert summary.dropped_agents == 0
    in_memory, _ = relative_motion_tables(
        ds.read_part("part-00001", ("scenarios", "agents", "map")), RelativeMotionConfig(k=4, agents="all")
    )
    assert pq.read_table(ds.files("relative_motion")[1]).equals(conform(in_memory, "relative_motion"))
    rows = ds.relative_motion.filter(pl.col("scenario_id") == "scene0000").collect()
    # Track 1 misses step 0 (see rmpdata/testing/factories.py): exactly those rows are invalid.
    assert rows.filter(~pl.col("valid")).select("track_id", "step").rows() == [("101", 0)]

    again = compute_relative_motion(path, k=4, agents="all", progress=False)
    assert again.up_to_date and "up to date" in again.describe()
    before = ds.files("relative_motion")[0].read_bytes()
    forced = compute_relative_motion(path, k=4, agents="all", progress=False, force=True)
    recomputed = rmpdata.open(path).files("relative_motion")[0]
    assert not forced.up_to_date and recomputed.read_bytes() == before  # deterministic
    targets = compute_relative_motion(path, k="all", agents="targets", progress=False)
    assert targets.rows == 4 * 1 * 1 * 3 and validate(path) == []


def test_dataset_stage_is_independent_of_workers_and_names_drops(tmp_path):
    one = write_dataset(tmp_path / "one")
    two = write_dataset(tmp_path / "two")
    write_scenes(tmp_path / "late", [tiny_scenes(1, current_step=0)], stage="test")
    compute_relative_motion(one, agents="all", workers=1, progress=False)
    compute_relative_motion(two, agents="all", workers=2, progress=False)
    for a, b in zip(rmpdata.open(one).files("relative_motion"), rmpdata.open(two).files("relative_motion")):
        assert a.read_bytes() == b.read_bytes()
    late = compute_relative_motion(tmp_path / "late", agents="all", progress=False)
    drops = json.loads((tmp_path / "late" / "manifest.json").read_text())["derived"]["relative_motion"][
        "drops"
    ]
    assert (
        late.dropped_agents == 1 and drops[0]["track_id"] == "101" and "never observed" in drops[0]["reason"]
    )


def test_cli_relative(tmp_path, capsys):
    path = write_dataset(tmp_path / "ds", parts=1)
    assert cli_main(["relative", str(path), "--k", "all", "--agents", "scored", "--quiet"]) == 0
    assert "relative_motion" in capsys.readouterr().out
    assert rmpdata.open(path).manifest["derived"]["relative_motion"]["config"]["agents"] == "scored"


@pytest.mark.parametrize(
    "option", [["--max-points", "0"], ["--max-gap", "-1"], ["--max-gap", "nan"], ["--workers", "0"]]
)
def test_cli_relative_rejects_bad_segmentation_options(tmp_path, capsys, option):
    # These used to end in a ValueError traceback from SegmentConfig instead of a usage error.
    path = write_dataset(tmp_path / "ds", parts=1)
    with pytest.raises(SystemExit) as info:
        cli_main(["relative", str(path), "--quiet", *option])
    assert info.value.code == 2
    assert option[0] in capsys.readouterr().err
    assert not rmpdata.open(path).has_table("relative_motion")


def test_real_samples_end_to_end(converted):
    """The stage on the converted WOMD / AV2 samples: a valid table with K x history rows per target."""
    source, dataset = converted
    summary = compute_relative_motion(dataset.path, progress=False)
    assert validate(dataset.path) == []
    scenario = dataset.scenarios.collect().row(0, named=True)
    targets = dataset.agents.filter(pl.col("is_target") & (pl.col("step") == 0)).collect()
    table = rmpdata.open(dataset.path).relative_motion.collect()
    history = scenario["current_step"] + 1
    assert (
        summary.rows == table.height == targets.height * min(256, table["segment_index"].max() + 1) * history
    )
    assert sorted(table["track_id"].unique().to_list()) == sorted(targets["track_id"].to_list())
    # Valid rows are exactly the targets' observed history steps.
    observed = dataset.agents.filter(
        pl.col("is_target") & (pl.col("step") <= scenario["current_step"])
    ).collect()
    joined = table.join(
        observed.select("track_id", "step", pl.col("valid").alias("observed")), on=["track_id", "step"]
    )
    assert joined.height == table.height and (joined["valid"] == joined["observed"]).all()
    assert table.filter(pl.col("valid"))["distance"].null_count() == 0


def test_agents_of_a_scenario_without_map_are_recorded_as_drops(tmp_path):
    # They get no rows (K = 0 segments); before, the dataset stage dropped them without a record.
    tables = tiny_scenes(2, current_step=2)
    keep = pc.equal(tables["map"].column("scenario_id"), "scene0000")
    scenarios = tables["scenarios"]
    polylines = pc.if_else(
        pc.equal(scenarios.column("scenario_id"), "scene0001"), 0, scenarios["num_polylines"]
    )
    scenarios = scenarios.set_column(
        scenarios.schema.get_field_index("num_polylines"),
        scenarios.schema.field("num_polylines"),
        polylines.cast(scenarios.schema.field("num_polylines").type),
    )
    write_scenes(
        tmp_path / "no-map",
        [{**tables, "scenarios": scenarios, "map": tables["map"].filter(keep)}],
        stage="test",
    )
    summary = compute_relative_motion(tmp_path / "no-map", agents="all", progress=False)
    drops = rmpdata.open(tmp_path / "no-map").manifest["derived"]["relative_motion"]["drops"]
    no_map = [d for d in drops if d["scenario_id"] == "scene0001"]
    assert len(no_map) == 3 and all("no map segments" in d["reason"] for d in no_map)
    assert summary.dropped_agents == len(drops) and "no map segments" in summary.describe()
    assert (
        rmpdata.open(tmp_path / "no-map")
        .relative_motion.filter(pl.col("scenario_id") == "scene0001")
        .collect()
        .height
        == 0
    )


def test_nearest_segments_matches_a_stable_sort_even_with_ties():
    rng = np.random.default_rng(2)
    for trial in range(200):
        agents, segments = int(rng.integers(1, 5)), int(rng.integers(1, 200))
        k = int(rng.integers(1, segments + 1))
        # Integer distances make ties at the k-th place common.
        squared = (
            rng.integers(0, 15, (agents, segments)).astype(float)
            if trial % 2
            else rng.random((agents, segments))
        )
        expected = np.argsort(squared, axis=1, kind="stable")[:, :k]
        assert np.array_equal(nearest_segments(squared, k), expected)


def test_chunked_agents_give_the_same_features(monkeypatch):
    rng = np.random.default_rng(8)
    x, y, heading, valid, polylines = random_scene(rng, num_tracks=6, num_steps=5)
    agents, lanes = agents_table(x, y, heading, valid), map_table(polylines)
    config = RelativeMotionConfig(k=None, agents="all")
    whole = scene_relative_motion(agents, lanes, current_step=4, config=config)
    import rmpdata.features.relative as relative

    monkeypatch.setattr(relative, "MAX_CHUNK_ELEMENTS", 1)  # one agent per chunk
    chunked = scene_relative_motion(agents, lanes, current_step=4, config=config)
    assert chunked.to_table().equals(whole.to_table())


def test_scenes_without_map_or_targets_give_no_rows():
    agents = agents_table(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.ones((2, 3), bool))
    empty_map = map_table([np.array([[0.0, 0.0]])]).slice(0, 0)
    result = scene_relative_motion(agents, empty_map, current_step=2)
    assert result.k == 0 and result.to_table().num_rows == 0
    assert result.to_table().schema.equals(RELATIVE_MOTION_SCHEMA, check_metadata=False)
    nobody = agents_table(
        np.zeros((2, 3)),
        np.zeros((2, 3)),
        np.zeros((2, 3)),
        np.ones((2, 3), bool),
        is_target=np.zeros(2, bool),
    )
    lane = map_table([np.array([[0.0, 1.0], [1.0, 1.0]])])
    assert scene_relative_motion(nobody, lane, current_step=2).to_table().num_rows == 0


def test_a_corrupt_part_names_its_file_and_commits_nothing(tmp_path):
    path = write_dataset(tmp_path / "ds", parts=1)
    tables = rmpdata.open(path).read_part("part-00000")
    bad_map = tables["map"].take([1, 0, *range(2, tables["map"].num_rows)])  # points out of order
    write_scenes(tmp_path / "bad", [{**tables, "map": bad_map}], stage="test")
    manifest_before = (tmp_path / "bad" / "manifest.json").read_bytes()
    with pytest.raises(InputError, match=r"map/part-00000.parquet.*scenario scene0000.*point_index"):
        compute_relative_motion(tmp_path / "bad", progress=False)
    assert (tmp_path / "bad" / "manifest.json").read_bytes() == manifest_before


def test_a_batch_gives_the_rows_of_its_scenarios_one_by_one():
    # relative_motion_tables computes all scenarios of a part together (grouped by history length);
    # it must give exactly the rows of each scenario computed alone, in scenario order, including
    # scenarios with fewer segments than k and different current steps.
    from rmpdata.features.segments import segment_config_for
    from rmpdata.synthetic import SceneConfig, generate_scenes

    tables = generate_scenes(4, seed=21, config=SceneConfig.womd())
    scenarios = tables["scenarios"]
    current = pa.array([10, 4, 10, 0], scenarios.schema.field("current_step").type)
    tables = {
        **tables,
        "scenarios": scenarios.set_column(
            scenarios.schema.get_field_index("current_step"), "current_step", current
        ),
    }
    segments_config = segment_config_for("womd")
    counts = np.diff(segment_map(tables["map"], segments_config).scenario_offsets)
    k = int(np.sort(counts)[1])  # at least one scenario has fewer segments than k
    assert counts.min() < k
    for agent_set in ("targets", "all"):
        config = RelativeMotionConfig(k=k, agents=agent_set, segments=segments_config)
        batch, drops = relative_motion_tables(tables, config)
        one_by_one = []
        for index, scenario_id in enumerate(scenarios.column("scenario_id").to_pylist()):
            agents = tables["agents"].filter(pc.equal(tables["agents"]["scenario_id"], scenario_id))
            lanes = tables["map"].filter(pc.equal(tables["map"]["scenario_id"], scenario_id))
            alone = scene_relative_motion(agents, lanes, current_step=current[index].as_py(), config=config)
            one_by_one.append(alone.to_table())
        assert batch.equals(pa.concat_tables(one_by_one).combine_chunks())
        assert sorted(set(batch.column("scenario_id").to_pylist())) == sorted(
            scenarios.column("scenario_id").to_pylist()
        )
        assert all(d["table"] == "relative_motion" for d in drops)
