"""Argoverse 2 converter: the real sample scenario and map, the official API, round trips, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from sample_data import sample_path

from rmpdata import geometry
from rmpdata.converters import convert
from rmpdata.converters.argoverse import av2
from rmpdata.converters.argoverse.writers import write_av2_scenarios
from rmpdata.dataset import open_dataset
from rmpdata.dataset.validate import validate
from rmpdata.engine.stage import PartTask
from rmpdata.errors import InputError

SCENARIO_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


@pytest.fixture(scope="module")
def scenario_dir(shared_data: Path) -> Path:
    return sample_path(shared_data, f"av2/{SCENARIO_ID}")


@pytest.fixture(scope="module")
def converted(scenario_dir: Path) -> dict[str, pl.DataFrame]:
    tables = av2.read_scenario(scenario_dir / f"scenario_{SCENARIO_ID}.parquet")
    return {name: pl.from_arrow(table) for name, table in tables.items()}


def _tracks(agents: pl.DataFrame, current_step: int = 49) -> pl.DataFrame:
    return agents.group_by("track_index", maintain_order=True).agg(
        pl.col("track_id").first(),
        pl.col("object_type").first(),
        pl.col("category").first(),
        pl.col("is_target").first(),
        pl.col("is_scored").first(),
        pl.col("is_sdc").first(),
        pl.col("valid").sum().alias("valid_steps"),
        pl.col("valid").filter(pl.col("step") <= current_step).sum().alias("observed_steps"),
        pl.col("valid").filter(pl.col("step") == current_step).first().alias("at_current"),
    )


def test_real_scenario_agents(converted: dict[str, pl.DataFrame]) -> None:
    scenarios, agents = converted["scenarios"], converted["agents"]
    row = scenarios.row(0, named=True)
    assert row["scenario_id"] == SCENARIO_ID and row["source"] == "av2" and row["city"] == "austin"
    assert (row["num_steps"], row["current_step"], row["dt"], row["num_agents"]) == (110, 49, 0.1, 58)
    assert row["sdc_track_id"] == "AV"
    np.testing.assert_allclose(row["timestamps_s"], np.arange(110) * 0.1, atol=1e-9)
    assert (
        agents.height == 58 * 110 and agents["valid"].sum() == 2434
    )  # dense grid, one valid row per source row

    tracks = _tracks(agents)
    assert tracks["track_id"].to_list() == sorted(tracks["track_id"].to_list())  # API order
    assert dict(tracks["category"].value_counts().iter_rows()) == {
        "TRACK_FRAGMENT": 51,
        "UNSCORED_TRACK": 5,
        "SCORED_TRACK": 1,
        "FOCAL_TRACK": 1,
    }
    assert dict(tracks["object_type"].value_counts().iter_rows()) == {
        "vehicle": 32,
        "pedestrian": 12,
        "static": 8,
        "riderless_bicycle": 4,
        "background": 2,
    }
    assert tracks.filter(pl.col("is_target"))["track_id"].to_list() == ["138951"]
    scored = tracks.filter(pl.col("is_scored"))
    assert sorted(scored["track_id"].to_list()) == ["138951", "139344"]
    assert scored["valid_steps"].to_list() == [110, 110]
    assert tracks.filter(pl.col("is_sdc"))["track_id"].to_list() == ["AV"]
    assert (tracks["observed_steps"] == 50).sum() == 12
    assert (tracks["observed_steps"] == 0).sum() == 20
    assert tracks["at_current"].sum() == 25
    assert (tracks["valid_steps"].min(), tracks["valid_steps"].max()) == (10, 110)
    # Invalid rows carry nulls; sizes and z do not exist in AV2.
    invalid = agents.filter(~pl.col("valid"))
    assert invalid["x"].null_count() == invalid.height and invalid["heading"].null_count() == invalid.height
    assert agents["length"].null_count() == agents.height and agents["z"].null_count() == agents.height
    valid = agents.filter(pl.col("valid"))
    assert valid["heading"].min() >= -np.pi and valid["heading"].max() < np.pi


def test_real_scenario_values_equal_the_parquet(
    scenario_dir: Path, converted: dict[str, pl.DataFrame]
) -> None:
    source = pl.read_parquet(scenario_dir / f"scenario_{SCENARIO_ID}.parquet")
    joined = source.join(
        converted["agents"].filter(pl.col("valid")),
        left_on=["track_id", "timestep"],
        right_on=["track_id", "step"],
        how="full",
    )
    assert joined.height == source.height == 2434  # every source row once, nothing else
    np.testing.assert_array_equal(joined["position_x"].to_numpy(), joined["x"].to_numpy())
    np.testing.assert_array_equal(joined["position_y"].to_numpy(), joined["y"].to_numpy())
    np.testing.assert_allclose(joined["velocity_x"].to_numpy(), joined["vx"].to_numpy(), rtol=1e-6, atol=1e-6)
    wrapped = geometry.wrap_angle(joined["heading"].to_numpy() - joined["heading_right"].to_numpy())
    assert np.abs(wrapped).max() < 1e-6


def test_real_map(scenario_dir: Path, converted: dict[str, pl.DataFrame]) -> None:
    polylines = (
        converted["map"]
        .group_by("polyline_index", maintain_order=True)
        .agg(
            pl.col("polyline_id").first(),
            pl.col("polyline_type").first(),
            pl.col("subtype").first(),
            pl.col("is_intersection").first(),
            pl.col("related_ids").first(),
            pl.len().alias("points"),
        )
    )
    counts = dict(polylines["polyline_type"].value_counts().iter_rows())
    assert counts == {"lane_center": 71, "lane_boundary": 142, "crosswalk": 6, "drivable_area": 2}
    assert converted["scenarios"]["num_polylines"][0] == polylines.height == 221
    lanes = polylines.filter(pl.col("polyline_type") == "lane_center")
    assert set(lanes["points"].to_list()) == {10}
    assert dict(lanes["subtype"].value_counts().iter_rows()) == {"BIKE": 37, "VEHICLE": 34}
    assert lanes["is_intersection"].sum() == 32
    boundaries = polylines.filter(pl.col("polyline_type") == "lane_boundary")
    lane_ids = lanes["polyline_id"].to_list()
    assert boundaries["polyline_id"].to_list() == [
        f"{i}_{side}" for i in lane_ids for side in ("left", "right")
    ]
    assert boundaries["related_ids"].to_list() == [[i] for i in lane_ids for _ in range(2)]
    assert set(boundaries["subtype"].to_list()) <= set(av2.LANE_MARK_TYPES)

    raw = json.loads((scenario_dir / f"log_map_archive_{SCENARIO_ID}.json").read_text())
    lane = raw["lane_segments"]["205119120"]
    row = boundaries.filter(pl.col("polyline_id") == "205119120_left").row(0, named=True)
    assert row["subtype"] == lane["left_lane_mark_type"] and row["points"] == len(lane["left_lane_boundary"])
    crossing = raw["pedestrian_crossings"]["13294505"]
    polygon = converted["map"].filter(
        (pl.col("polyline_id") == "13294505") & (pl.col("polyline_type") == "crosswalk")
    )
    expected = [[p["x"], p["y"], p["z"]] for p in crossing["edge1"] + crossing["edge2"][::-1]]
    np.testing.assert_array_equal(polygon.select("x", "y", "z").to_numpy(), expected)
    area = converted["map"].filter(pl.col("polyline_type") == "drivable_area")
    assert area.group_by("polyline_id").len().sort("polyline_id")["len"].to_list() == [153, 105]


def test_computed_centerlines_match_the_files_own(
    scenario_dir: Path, converted: dict[str, pl.DataFrame]
) -> None:
    raw = json.loads((scenario_dir / f"log_map_archive_{SCENARIO_ID}.json").read_text())
    lanes = converted["map"].filter(pl.col("polyline_type") == "lane_center")
    deviations = []
    for key, lane in raw["lane_segments"].items():
        own = np.array([[p["x"], p["y"]] for p in lane["centerline"]])
        ours = lanes.filter(pl.col("polyline_id") == key).select("x", "y").to_numpy()
        deviations.append(np.abs(geometry.interp_arc(own, 10) - ours).max())
    assert len(deviations) == 71
    assert np.median(deviations) < 0.02 and max(deviations) < 0.2  # metres


def test_dummy_static_map_without_centerline_key(shared_data: Path) -> None:
    path = sample_path(shared_data, "av2/static_maps/log_map_archive_dummy_log_map_v2.json")
    assert "centerline" not in next(iter(json.loads(path.read_text())["lane_segments"].values()))
    table = pl.from_arrow(av2.read_map(path, "dummy"))
    counts = dict(
        table.group_by("polyline_index")
        .agg(pl.col("polyline_type").first())["polyline_type"]
        .value_counts()
        .iter_rows()
    )
    assert counts == {"lane_center": 3, "lane_boundary": 6, "crosswalk": 2, "drivable_area": 1}
    assert table["scenario_id"].unique().to_list() == ["dummy"]


def test_agrees_with_the_official_api(
    av2_module, scenario_dir: Path, converted: dict[str, pl.DataFrame]
) -> None:
    from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet
    from av2.map.map_api import ArgoverseStaticMap

    scenario = load_argoverse_scenario_parquet(scenario_dir / f"scenario_{SCENARIO_ID}.parquet")
    agents = converted["agents"]
    tracks = _tracks(agents)
    assert tracks["track_id"].to_list() == [t.track_id for t in scenario.tracks]
    assert converted["scenarios"]["city"][0] == scenario.city_name
    np.testing.assert_allclose(
        converted["scenarios"]["timestamps_s"][0].to_numpy(),
        (scenario.timestamps_ns - scenario.timestamps_ns[0]) / 1e9,
        atol=1e-6,  # the API's absolute float64 ns lose ~64 ns; ours are exact differences
    )
    grid = agents.sort("track_index", "step")
    for index, track in enumerate(scenario.tracks):
        rows = grid.filter(pl.col("track_index") == index)
        assert rows["object_type"][0] == track.object_type.value
        assert rows["category"][0] == track.category.name
        assert rows["is_target"][0] == (track.track_id == scenario.focal_track_id)
        steps = np.array([s.timestep for s in track.object_states])
        assert np.flatnonzero(rows["valid"].to_numpy()).tolist() == steps.tolist()
        valid = rows.filter(pl.col("valid"))
        np.testing.assert_array_equal(
            valid.select("x", "y").to_numpy(), [s.position for s in track.object_states]
        )
        np.testing.assert_allclose(
            valid.select("vx", "vy").to_numpy(),
            [s.velocity for s in track.object_states],
            rtol=1e-6,
            atol=1e-5,
        )
        heading = np.array([s.heading for s in track.object_states])
        assert np.abs(geometry.wrap_angle(valid["heading"].to_numpy() - heading)).max() < 1e-6

    static_map = ArgoverseStaticMap.from_json(scenario_dir / f"log_map_archive_{SCENARIO_ID}.json")
    lanes = converted["map"].filter(pl.col("polyline_type") == "lane_center")
    for lane_id in static_map.get_scenario_lane_segment_ids():
        ours = lanes.filter(pl.col("polyline_id") == str(lane_id)).select("x", "y", "z").to_numpy()
        np.testing.assert_allclose(ours, static_map.get_lane_segment_centerline(lane_id), atol=1e-9)
    assert len(static_map.get_scenario_ped_crossings()) == 6
    assert len(static_map.get_scenario_vector_drivable_areas()) == 2


def test_plan_and_convert_a_split_folder(tmp_path: Path, scenario_dir: Path) -> None:
    split = tmp_path / "val"
    shutil.copytree(scenario_dir, split / SCENARIO_ID)
    tasks = av2.plan([str(split)], {"scenarios_per_part": 1})
    assert [t.part for t in tasks] == ["part-00000"]
    assert len(tasks[0].inputs) == 2 and tasks[0].size_bytes > 0
    summary = convert("av2", [str(split)], str(tmp_path / "out"), progress=False)
    assert summary.ok
    assert validate(tmp_path / "out") == []
    dataset = open_dataset(tmp_path / "out")
    scenarios = dataset.scenarios.collect()
    assert scenarios["split"].to_list() == ["val"] and scenarios["num_agents"].to_list() == [58]
    assert dataset.agents.select(pl.col("valid").sum()).collect().item() == 2434
    assert dataset.manifest["config"]["centerline_points"] == 10


# ------------------------------------------------------------------------------------------- round trip


def _synthetic(num: int = 2) -> dict[str, pa.Table]:
    synthetic = pytest.importorskip("rmpdata.synthetic")
    return synthetic.generate_scenes(num, seed=3, config=synthetic.SceneConfig.av2())


def test_round_trip_synthetic_scenes(tmp_path: Path) -> None:
    scenes = _synthetic()
    folders = write_av2_scenarios(scenes, tmp_path / "train")
    tasks = av2.plan([str(tmp_path / "train")], {})
    first = av2.build_part(tasks[0], skip_corrupt=False).tables
    source = pl.from_arrow(scenes["agents"])
    back = pl.from_arrow(first["agents"])
    sdc = source.filter(pl.col("is_sdc") & (pl.col("step") == 0)).select("scenario_id", "track_id")
    renamed = source.join(
        sdc.with_columns(pl.lit("AV").alias("new_id")), on=["scenario_id", "track_id"], how="left"
    )
    renamed = renamed.with_columns(pl.coalesce("new_id", "track_id").alias("track_id"))
    joined = renamed.join(back, on=["scenario_id", "track_id", "step"], how="inner", suffix="_back")
    assert joined.height == source.height == back.height
    assert (joined["valid"] == joined["valid_back"]).all()
    valid = joined.filter(pl.col("valid"))
    for a, b in (("x", "x_back"), ("y", "y_back"), ("heading", "heading_back"), ("vx", "vx_back")):
        np.testing.assert_array_equal(valid[a].to_numpy(), valid[b].to_numpy())
    expected_type = (
        pl.when(pl.col("object_type").is_in(list(av2.AV2_OBJECT_TYPES)))
        .then("object_type")
        .otherwise(pl.lit("unknown"))
    )
    assert (joined.select(expected_type)["object_type"] == joined["object_type_back"]).all()
    assert (joined["category"].str.to_uppercase() == joined["category_back"]).all()
    assert back.filter(pl.col("is_target") & (pl.col("step") == 0)).height == len(folders)

    map_back = pl.from_arrow(first["map"])
    original = pl.from_arrow(scenes["map"])
    for kind in ("crosswalk", "drivable_area"):
        a = original.filter(pl.col("polyline_type") == kind).select("scenario_id", "x", "y", "z")
        b = map_back.filter(pl.col("polyline_type") == kind).select("scenario_id", "x", "y", "z")
        assert a.sort(pl.all()).equals(b.sort(pl.all()))
    lanes = original.filter(pl.col("polyline_type") == "lane_center")
    assert (
        map_back.filter(pl.col("polyline_type") == "lane_center")["polyline_id"].n_unique()
        == lanes["polyline_id"].n_unique()
    )
    boundary_points = original.filter(pl.col("polyline_type") == "lane_boundary").height
    assert map_back.filter(pl.col("polyline_type") == "lane_boundary").height == boundary_points

    # Converted -> written -> converted again is the identity.
    write_av2_scenarios(first, tmp_path / "again")
    second = av2.build_part(av2.plan([str(tmp_path / "again")], {})[0], skip_corrupt=False).tables
    for name in ("agents", "map"):
        assert second[name].equals(first[name]), name
    assert second["scenarios"].drop(["split"]).equals(first["scenarios"].drop(["split"]))


def test_written_files_load_with_the_official_api(av2_module, tmp_path: Path) -> None:
    from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet
    from av2.map.map_api import ArgoverseStaticMap

    scenes = _synthetic(1)
    folder = write_av2_scenarios(scenes, tmp_path)[0]
    scenario = load_argoverse_scenario_parquet(next(folder.glob("scenario_*.parquet")))
    static_map = ArgoverseStaticMap.from_json(next(folder.glob("log_map_archive_*.json")))
    ours = av2.read_scenario(next(folder.glob("scenario_*.parquet")))
    assert len(scenario.tracks) == ours["scenarios"]["num_agents"][0].as_py()
    lanes = pl.from_arrow(ours["map"]).filter(pl.col("polyline_type") == "lane_center")
    for lane_id in static_map.get_scenario_lane_segment_ids()[:10]:
        np.testing.assert_allclose(
            lanes.filter(pl.col("polyline_id") == str(lane_id)).select("x", "y", "z").to_numpy(),
            static_map.get_lane_segment_centerline(lane_id),
            atol=1e-9,
        )


# -------------------------------------------------------------------------------------------- bad input


@pytest.fixture()
def scenario_copy(tmp_path: Path, scenario_dir: Path) -> Path:
    folder = tmp_path / SCENARIO_ID
    shutil.copytree(scenario_dir, folder)
    for path in folder.iterdir():
        path.chmod(0o644)
    return folder


def _parquet(folder: Path) -> Path:
    return folder / f"scenario_{SCENARIO_ID}.parquet"


def _map(folder: Path) -> Path:
    return folder / f"log_map_archive_{SCENARIO_ID}.json"


def _rewrite(folder: Path, change) -> None:
    table = pq.read_table(_parquet(folder))
    pq.write_table(change(table), _parquet(folder))


def _rewrite_map(folder: Path, change):
    """Apply ``change`` to the scenario's map JSON in place; what ``change`` returns."""
    data = json.loads(_map(folder).read_text())
    result = change(data)
    _map(folder).write_text(json.dumps(data))
    return result


def test_missing_column(scenario_copy: Path) -> None:
    _rewrite(scenario_copy, lambda t: t.drop(["heading"]))
    with pytest.raises(InputError, match="column 'heading' is missing") as info:
        av2.read_scenario(_parquet(scenario_copy))
    assert info.value.file == str(_parquet(scenario_copy)) and info.value.column == "heading"


def test_wrong_column_type(scenario_copy: Path) -> None:
    def to_text(t: pa.Table) -> pa.Table:
        index = t.schema.get_field_index("position_x")
        return t.set_column(index, "position_x", t.column("position_x").cast(pa.string()))

    _rewrite(scenario_copy, to_text)
    with pytest.raises(InputError, match="'position_x' has type string, expected floating point"):
        av2.read_scenario(_parquet(scenario_copy))


def test_non_finite_coordinate_names_the_row(scenario_copy: Path) -> None:
    def poison(t: pa.Table) -> pa.Table:
        values = t.column("position_y").to_numpy().copy()
        values[17] = np.inf
        return t.set_column(t.schema.get_field_index("position_y"), "position_y", pa.array(values))

    _rewrite(scenario_copy, poison)
    with pytest.raises(InputError, match="non-finite position_y") as info:
        av2.read_scenario(_parquet(scenario_copy))
    assert info.value.row == 17


def test_duplicate_state(scenario_copy: Path) -> None:
    _rewrite(scenario_copy, lambda t: pa.concat_tables([t, t.slice(5, 1)]))
    with pytest.raises(InputError, match="duplicate state: track '138902'") as info:
        av2.read_scenario(_parquet(scenario_copy))
    assert info.value.row == 2434


def test_missing_map_file(scenario_copy: Path) -> None:
    _map(scenario_copy).unlink()
    with pytest.raises(InputError, match="map file log_map_archive_.*json is missing") as info:
        av2.read_scenario(_parquet(scenario_copy))
    assert info.value.file == str(_parquet(scenario_copy))


def _empty_boundary(data: dict) -> str:
    data["lane_segments"]["205119120"]["right_lane_boundary"] = []
    return r"lane_segments\['205119120'\].right_lane_boundary is empty"


def _two_lanes_with_one_id(data: dict) -> str:
    lanes = data["lane_segments"]
    first, second = list(lanes)[:2]
    lanes[second]["id"] = lanes[first]["id"]
    return rf"lane_segments\['{second}'\] has id {first}, as lane_segments"


@pytest.mark.parametrize("break_map", [_empty_boundary, _two_lanes_with_one_id], ids=lambda f: f.__name__[1:])
def test_bad_map_is_named(scenario_copy: Path, break_map) -> None:
    match = _rewrite_map(scenario_copy, break_map)
    with pytest.raises(InputError, match=match) as info:
        av2.read_scenario(_parquet(scenario_copy))
    assert info.value.file == str(_map(scenario_copy))


def test_map_point_without_z_and_non_finite(scenario_copy: Path) -> None:
    _rewrite_map(
        scenario_copy, lambda data: data["lane_segments"]["205119120"]["left_lane_boundary"][1].pop("z")
    )
    with pytest.raises(InputError, match=r"left_lane_boundary\[1\] is not an \{x, y, z\} point"):
        av2.read_map(_map(scenario_copy), SCENARIO_ID)
    _rewrite_map(
        scenario_copy,
        lambda data: data["lane_segments"]["205119120"]["left_lane_boundary"][1].update(z=float("nan")),
    )
    with pytest.raises(InputError, match=r"left_lane_boundary\[1\] has a non-finite coordinate"):
        av2.read_map(_map(scenario_copy), SCENARIO_ID)


def test_skip_corrupt_records_and_goes_on(tmp_path: Path, scenario_dir: Path) -> None:
    good = tmp_path / "split" / SCENARIO_ID
    shutil.copytree(scenario_dir, good)
    bad = tmp_path / "split" / "ffffffff-0000-0000-0000-000000000000"
    bad.mkdir()
    (bad / "scenario_ffffffff-0000-0000-0000-000000000000.parquet").write_bytes(b"not parquet")
    shutil.copy(
        good / f"log_map_archive_{SCENARIO_ID}.json",
        bad / "log_map_archive_ffffffff-0000-0000-0000-000000000000.json",
    )
    tasks = av2.plan([str(tmp_path / "split")], {})
    task = PartTask(part=tasks[0].part, inputs=tasks[0].inputs, options=tasks[0].options)
    with pytest.raises(InputError, match="cannot read the scenario Parquet file"):
        av2.build_part(task, skip_corrupt=False)
    output = av2.build_part(task, skip_corrupt=True)
    assert output.tables["scenarios"]["scenario_id"].to_pylist() == [SCENARIO_ID]
    assert len(output.errors) == 1 and output.errors[0]["file"].endswith(
        "ffffffff-0000-0000-0000-000000000000.parquet"
    )

    summary = convert(
        "av2", [str(tmp_path / "split")], str(tmp_path / "out"), skip_corrupt=True, progress=False
    )
    assert summary.ok and summary.num_scenarios == 1
    assert len(summary.manifest["errors"]) == 1
    failed = convert("av2", [str(tmp_path / "split")], str(tmp_path / "out2"), progress=False)
    assert not failed.ok


def test_many_scenarios_per_part_and_several_parts_validate(tmp_path: Path) -> None:
    scenes = _synthetic(3)
    write_av2_scenarios(scenes, tmp_path / "train")
    for per_part, parts in ((2, 2), (10, 1)):
        out = tmp_path / f"out{per_part}"
        summary = convert(
            "av2",
            [str(tmp_path / "train")],
            str(out),
            options={"scenarios_per_part": per_part},
            progress=False,
        )
        assert summary.ok and len(open_dataset(out).parts) == parts
        assert validate(out) == []
        scenarios = open_dataset(out).scenarios.collect()
        assert scenarios["split"].to_list() == ["train"] * 3
        map_rows = open_dataset(out).map.collect()
        first_index = map_rows.group_by("scenario_id").agg(pl.col("polyline_index").min())["polyline_index"]
        assert first_index.to_list() == [0, 0, 0]  # polyline_index restarts in every scenario
    one = open_dataset(tmp_path / "out2").agents.collect()
    other = open_dataset(tmp_path / "out10").agents.collect()
    assert one.equals(other)  # the partition does not change the rows


def test_inputs_as_files_globs_and_missing_paths(tmp_path: Path, scenario_dir: Path) -> None:
    parquet = scenario_dir / f"scenario_{SCENARIO_ID}.parquet"
    assert av2.find_scenarios([str(parquet)]) == [parquet]
    assert av2.find_scenarios([str(scenario_dir.parent / "*")]) == [parquet]
    with pytest.raises(InputError, match="no such file or folder"):
        av2.find_scenarios([str(tmp_path / "nope")])
    with pytest.raises(InputError, match="no file or folder matches this pattern"):
        av2.find_scenarios([str(tmp_path / "nope*")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no AV2 scenario files"):
        av2.plan([str(tmp_path / "empty")], {})


def test_a_folder_of_several_scenarios_never_lends_one_scenarios_map_to_another(tmp_path: Path) -> None:
    folders = write_av2_scenarios(_synthetic(2), tmp_path / "nested")
    flat = tmp_path / "flat"
    flat.mkdir()
    for folder in folders:
        for path in folder.iterdir():
            path.rename(flat / path.name)
    first, second = (folder.name for folder in folders)
    (flat / f"log_map_archive_{first}.json").unlink()
    assert av2.map_path_for(flat / f"scenario_{second}.parquet") == flat / f"log_map_archive_{second}.json"
    assert av2.map_path_for(flat / f"scenario_{first}.parquet") is None  # the other map is not its map
    with pytest.raises(InputError, match="map file log_map_archive_.*json is missing"):
        av2.read_scenario(flat / f"scenario_{first}.parquet")
    # A lone scenario may still use a map under another name (the API's from_map_dir accepts any one).
    alone = tmp_path / "alone"
    alone.mkdir()
    (flat / f"scenario_{second}.parquet").rename(alone / f"scenario_{second}.parquet")
    (flat / f"log_map_archive_{second}.json").rename(alone / "log_map_archive_renamed.json")
    assert av2.map_path_for(alone / f"scenario_{second}.parquet") == alone / "log_map_archive_renamed.json"


def test_writer_leaves_no_half_written_scenario(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rmpdata.converters.argoverse import writers as argoverse_writers

    def fail_midway(table: pa.Table, where, **kwargs) -> None:
        sink = where if hasattr(where, "write") else open(where, "wb")
        sink.write(b"PAR1 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(argoverse_writers.pq, "write_table", fail_midway)
    with pytest.raises(OSError, match="disk full"):
        write_av2_scenarios(_synthetic(1), tmp_path)
    assert list(tmp_path.rglob("*.parquet")) == [] and list(tmp_path.rglob(".*tmp*")) == []
    monkeypatch.undo()
    folder = write_av2_scenarios(_synthetic(1), tmp_path)[0]
    assert sorted(p.name.split("_")[0] for p in folder.iterdir()) == ["log", "scenario"]
    assert av2.read_scenario(next(folder.glob("scenario_*.parquet")))["scenarios"].num_rows == 1


def test_heading_just_below_pi_stays_below_pi_in_float32(scenario_copy: Path) -> None:
    def near_pi(t: pa.Table) -> pa.Table:
        values = t.column("heading").to_numpy().copy()
        values[:3] = [np.pi - 1e-8, -np.pi, 3 * np.pi]
        return t.set_column(t.schema.get_field_index("heading"), "heading", pa.array(values))

    _rewrite(scenario_copy, near_pi)
    agents = av2.read_scenario(_parquet(scenario_copy))["agents"]
    heading = pl.from_arrow(agents).filter(pl.col("valid"))["heading"].to_numpy()
    assert heading.dtype == np.float32 and heading.max() < np.float32(np.pi)
    assert heading.min() >= -np.float32(np.pi)
    assert (heading == -np.float32(np.pi)).sum() >= 3  # pi - 1e-8 (float32: pi), -pi and 3 pi
