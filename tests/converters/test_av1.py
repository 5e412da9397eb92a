"""Argoverse 1 converter: all 393 real sequences, derived kinematics, round trips, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest
from sample_data import sample_path
from test_av1_map import polyline_distance

from rmpdata.converters import convert
from rmpdata.converters.argoverse import av1
from rmpdata.converters.argoverse.writers import write_av1_city_maps, write_av1_sequences
from rmpdata.dataset import open_dataset
from rmpdata.dataset.info import dataset_info, format_info
from rmpdata.dataset.validate import validate
from rmpdata.errors import InputError

HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n"
AV_ID = "00000000-0000-0000-0000-000000000000"


@pytest.fixture(scope="module")
def real(shared_data: Path) -> dict[str, pl.DataFrame]:
    folder = sample_path(shared_data, "av1")
    tables, errors = av1.read_sequences(av1.find_sequences([folder]))
    assert errors == []
    return {name: pl.from_arrow(table) for name, table in tables.items()}


def test_all_real_sequences(shared_data: Path, real: dict[str, pl.DataFrame]) -> None:
    scenarios, agents = real["scenarios"], real["agents"]
    assert scenarios.height == 393
    assert dict(scenarios["city"].value_counts().iter_rows()) == {"MIA": 205, "PIT": 188}
    assert set(scenarios["num_steps"].to_list()) == {50} and set(scenarios["current_step"].to_list()) == {19}
    assert agents["valid"].sum() == 345_373  # one valid row per CSV row
    assert agents.select(pl.struct("scenario_id", "track_id").n_unique()).item() == 15_266
    assert agents.height == 15_266 * 50
    assert real["map"].height == 0 and scenarios["num_polylines"].sum() == 0

    # Row counts per file equal the CSVs.
    csv_rows = {p.stem: sum(1 for _ in open(p)) - 1 for p in sample_path(shared_data, "av1").glob("*.csv")}
    per_scenario = dict(agents.group_by("scenario_id").agg(pl.col("valid").sum()).iter_rows())
    assert per_scenario == csv_rows

    tracks = agents.group_by("scenario_id", "track_index").agg(
        pl.col("track_id").first(),
        pl.col("source_type").first(),
        pl.col("object_type").first(),
        pl.col("is_target").first(),
        pl.col("is_scored").first(),
        pl.col("is_sdc").first(),
        pl.col("valid").sum().alias("valid_steps"),
    )
    per = tracks.group_by("scenario_id").agg(
        pl.col("is_target").sum().alias("targets"),
        pl.col("is_sdc").sum().alias("sdcs"),
        pl.col("valid_steps").filter(pl.col("is_target")).min().alias("target_steps"),
        pl.col("valid_steps").filter(pl.col("is_sdc")).min().alias("sdc_steps"),
    )
    assert per["targets"].to_list() == [1] * 393 and per["sdcs"].to_list() == [1] * 393
    assert set(per["target_steps"].to_list()) == {50} and set(per["sdc_steps"].to_list()) == {50}
    assert (tracks["is_target"] == (tracks["source_type"] == "AGENT")).all()
    assert (tracks["is_scored"] == tracks["is_target"]).all()
    assert set(tracks.filter(pl.col("is_sdc"))["track_id"].to_list()) == {AV_ID}
    assert dict(tracks.group_by("source_type").agg(pl.col("object_type").unique()).iter_rows()) == {
        "AV": ["vehicle"],
        "AGENT": ["vehicle"],
        "OTHERS": ["unknown"],
    }
    assert (scenarios["sdc_track_id"] == AV_ID).all()
    # Track order: TRACK_ID within each sequence, so the all-zero AV id comes first.
    assert tracks.filter(pl.col("is_sdc"))["track_index"].to_list() == [0] * 393

    times = np.array(scenarios["timestamps_s"].to_list())
    assert (times[:, 0] == 0).all() and (np.diff(times, axis=1) > 0).all()
    assert 0.09 < scenarios["dt"].median() < 0.11
    assert scenarios["timestamps_s"][0][1] == pytest.approx(0.1027994, abs=1e-6)  # 1.csv, real jitter kept


def test_real_timestamps_are_the_csvs_own(shared_data: Path, real: dict[str, pl.DataFrame]) -> None:
    folder = sample_path(shared_data, "av1")
    csv = pl.read_csv(folder / "*.csv", include_file_paths="path", schema_overrides={"TIMESTAMP": pl.Float64})
    expected = (
        csv.select(pl.col("path").str.extract(r"(\d+)\.csv$").alias("scenario_id"), "TIMESTAMP")
        .unique()
        .sort("scenario_id", "TIMESTAMP")
        .group_by("scenario_id", maintain_order=True)
        .agg((pl.col("TIMESTAMP") - pl.col("TIMESTAMP").first()).alias("expected"))
    )
    joined = real["scenarios"].join(expected, on="scenario_id", how="full")
    assert joined.height == 393 and joined["timestamps_s"].null_count() == 0
    assert (joined["timestamps_s"] == joined["expected"]).all()  # exact: every real time stamp kept
    steps = np.diff(np.array(joined["timestamps_s"].to_list()), axis=1)
    # Not the 0.09-0.13 s the samples' README says: some sequences have gaps of up to half a second.
    assert 0.02 < steps.min() < 0.03 and 0.5 < steps.max() < 0.52
    assert 0.098 < np.median(steps) < 0.104


def test_real_values_and_derived_kinematics(shared_data: Path, real: dict[str, pl.DataFrame]) -> None:
    csv = pl.read_csv(sample_path(shared_data, "av1/1.csv"))
    agent = csv.filter(pl.col("OBJECT_TYPE") == "AGENT").sort("TIMESTAMP")
    ours = real["agents"].filter((pl.col("scenario_id") == "1") & pl.col("is_target")).sort("step")
    np.testing.assert_array_equal(ours["x"].to_numpy(), agent["X"].to_numpy())
    t = agent["TIMESTAMP"].to_numpy()
    x = agent["X"].to_numpy()
    np.testing.assert_allclose(ours["vx"][10], (x[11] - x[9]) / (t[11] - t[9]), rtol=1e-6)  # central
    np.testing.assert_allclose(ours["vx"][0], (x[1] - x[0]) / (t[1] - t[0]), rtol=1e-6)  # one-sided
    np.testing.assert_allclose(ours["vx"][49], (x[49] - x[48]) / (t[49] - t[48]), rtol=1e-6)
    np.testing.assert_allclose(ours["vx"][19], (x[19] - x[18]) / (t[19] - t[18]), rtol=1e-6)  # backward
    np.testing.assert_allclose(ours["vx"][20], (x[21] - x[20]) / (t[21] - t[20]), rtol=1e-6)  # forward
    valid = real["agents"].filter(pl.col("valid"))
    assert valid["heading"].min() >= -np.pi and valid["heading"].max() < np.pi
    assert valid["vx"].null_count() < 0.01 * valid.height  # only lone observations lack a velocity


def test_target_velocity_at_the_current_step_is_the_backward_difference(
    shared_data: Path, real: dict[str, pl.DataFrame]
) -> None:
    """On all 393 sequences: vx, vy at step 19 use steps 18 and 19 only, over the real time stamps."""
    folder = sample_path(shared_data, "av1")
    csv = pl.read_csv(folder / "*.csv", include_file_paths="path", schema_overrides={"TIMESTAMP": pl.Float64})
    agent = (
        csv.filter(pl.col("OBJECT_TYPE") == "AGENT")
        .with_columns(pl.col("path").str.extract(r"(\d+)\.csv$").alias("scenario_id"))
        .sort("scenario_id", "TIMESTAMP")
        .group_by("scenario_id", maintain_order=True)
        .agg(pl.col("TIMESTAMP"), pl.col("X"), pl.col("Y"))
    )
    assert agent.height == 393
    t0 = np.array([ts[0] for ts in agent["TIMESTAMP"].to_list()])
    t = np.array(agent["TIMESTAMP"].to_list()) - t0[:, None]  # seconds from the first time stamp
    x, y = np.array(agent["X"].to_list()), np.array(agent["Y"].to_list())
    assert x.shape == (393, 50)  # the AGENT is present at all 50 time stamps
    backward_vx = ((x[:, 19] - x[:, 18]) / (t[:, 19] - t[:, 18])).astype(np.float32)
    backward_vy = ((y[:, 19] - y[:, 18]) / (t[:, 19] - t[:, 18])).astype(np.float32)
    central_vx = ((x[:, 20] - x[:, 18]) / (t[:, 20] - t[:, 18])).astype(np.float32)
    ours = (
        real["agents"]
        .filter(pl.col("is_target") & (pl.col("step") == 19))
        .join(agent.select("scenario_id"), on="scenario_id", how="right")
    )
    np.testing.assert_array_equal(ours["vx"].to_numpy(), backward_vx)
    np.testing.assert_array_equal(ours["vy"].to_numpy(), backward_vy)
    assert np.mean(ours["vx"].to_numpy() != central_vx) > 0.9  # the old, leaking value is gone
    first = ours.filter(pl.col("scenario_id") == "1").row(0, named=True)
    assert first["vx"] == pytest.approx(12.11301, abs=1e-5)  # the figure (central: 11.95178)
    # The first future step starts the future's own run: the forward difference to step 21.
    step20 = real["agents"].filter(pl.col("is_target") & (pl.col("step") == 20))
    step20 = step20.join(agent.select("scenario_id"), on="scenario_id", how="right")
    forward_vx = ((x[:, 21] - x[:, 20]) / (t[:, 21] - t[:, 20])).astype(np.float32)
    np.testing.assert_array_equal(step20["vx"].to_numpy(), forward_vx)


def _write_csv(path: Path, rows: list[str]) -> Path:
    path.write_text(HEADER + "".join(r + "\n" for r in rows))
    return path


def _sequence_rows(num_steps: int = 20, jitter: bool = True) -> list[str]:
    rng = np.random.default_rng(0)
    times = 100.0 + np.cumsum(0.1 + (rng.uniform(-0.01, 0.01, num_steps) if jitter else 0.0))
    rows = []
    for step, t in enumerate(times.tolist()):
        rows.append(f"{t!r},{AV_ID},AV,{2.0 * t!r},{1.0!r},PIT")
        rows.append(f"{t!r},00000000-0000-0000-0000-000000000007,AGENT,{3.0 * t!r},{-4.0 * t!r},PIT")
        if step != 5:  # a parked car seen at every step but one
            rows.append(f"{t!r},00000000-0000-0000-0000-000000000009,OTHERS,{10.0 + 0.001 * step!r},5.0,PIT")
    return rows


def test_derived_velocity_and_heading_on_exact_motion(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "7.csv", _sequence_rows())
    tables, _ = av1.read_sequences([path])
    agents = pl.from_arrow(tables["agents"])
    target = agents.filter(pl.col("is_target"))
    np.testing.assert_allclose(target["vx"].to_numpy(), 3.0, rtol=1e-5)
    np.testing.assert_allclose(target["vy"].to_numpy(), -4.0, rtol=1e-5)
    np.testing.assert_allclose(target["heading"].to_numpy(), np.arctan2(-4.0, 3.0), rtol=1e-6)
    parked = agents.filter(pl.col("source_type") == "OTHERS")
    assert parked["valid"].to_list()[5] is False and parked["vx"][5] is None
    # A run that never moves fast takes the direction of its net displacement (here: east).
    assert parked["heading"].null_count() == 1  # only the invalid row
    np.testing.assert_allclose(parked.filter(pl.col("valid"))["heading"].to_numpy(), 0.0, atol=1e-6)
    sdc = agents.filter(pl.col("is_sdc"))
    np.testing.assert_allclose(sdc["heading"].to_numpy(), 0.0, atol=1e-6)
    scenario = pl.from_arrow(tables["scenarios"]).row(0, named=True)
    assert (
        scenario["scenario_id"] == "7" and scenario["num_steps"] == 20 and scenario["sdc_track_id"] == AV_ID
    )


def test_config_and_info_say_there_is_no_map(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    _write_csv(tmp_path / "in" / "1.csv", _sequence_rows())
    summary = convert("av1", [str(tmp_path / "in")], str(tmp_path / "out"), progress=False)
    assert summary.ok
    assert validate(tmp_path / "out") == []
    manifest = open_dataset(tmp_path / "out").manifest
    assert manifest["config"]["map"] == "none"
    assert set(manifest["config"]["derived_columns"]) == {"heading", "vx", "vy"}
    assert manifest["config"]["kinematics"]["rule"] == "no-crossing-current-step"
    info = dataset_info(tmp_path / "out")
    assert any(note.startswith("map: none") for note in info["notes"])
    assert "kinematics derived without crossing the current step" in info["kinematics"]
    assert "kinematics derived without crossing the current step" in format_info(info)


def test_info_recognises_a_dataset_made_before_the_rule(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    _write_csv(tmp_path / "in" / "1.csv", _sequence_rows())
    assert convert("av1", [str(tmp_path / "in")], str(tmp_path / "out"), progress=False).ok
    manifest_path = tmp_path / "out" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    del manifest["config"]["kinematics"]  # what a dataset converted before the rule records
    manifest_path.write_text(json.dumps(manifest))
    assert "older rule that crosses the current step" in dataset_info(tmp_path / "out")["kinematics"]


# ------------------------------------------------------------------------------------------- round trip


def _synthetic(num: int) -> dict[str, pa.Table]:
    synthetic = pytest.importorskip("rmpdata.synthetic")
    return synthetic.generate_scenes(num, seed=5, config=synthetic.SceneConfig.av1(city="PIT"))


def test_round_trip_synthetic_scenes_with_a_city_map(tmp_path: Path) -> None:
    scenes = _synthetic(1)
    files = write_av1_sequences(scenes, tmp_path / "data")
    write_av1_city_maps(scenes, tmp_path / "maps")
    options = {"map_dir": str(tmp_path / "maps"), "map_radius": 10_000.0}
    summary = convert("av1", [str(tmp_path / "data")], str(tmp_path / "out"), options=options, progress=False)
    assert summary.ok and len(files) == 1
    assert validate(tmp_path / "out") == []
    dataset = open_dataset(tmp_path / "out")
    back = dataset.agents.collect()
    source = pl.from_arrow(scenes["agents"])
    joined = source.join(back, on=["scenario_id", "track_id", "step"], how="inner", suffix="_back")
    assert joined.height == source.height == back.height
    assert (joined["valid"] == joined["valid_back"]).all()
    valid = joined.filter(pl.col("valid"))
    np.testing.assert_array_equal(valid["x"].to_numpy(), valid["x_back"].to_numpy())
    np.testing.assert_array_equal(valid["y"].to_numpy(), valid["y_back"].to_numpy())
    assert (joined["is_sdc"] == joined["is_sdc_back"]).all()
    assert back.filter(pl.col("is_target") & (pl.col("step") == 0)).height == 1
    scenario_in = pl.from_arrow(scenes["scenarios"]).row(0, named=True)
    scenario_out = dataset.scenarios.collect().row(0, named=True)
    np.testing.assert_array_equal(scenario_in["timestamps_s"], scenario_out["timestamps_s"])
    assert scenario_out["dt"] == pytest.approx(0.1) and scenario_out["split"] is None

    lanes_in = pl.from_arrow(scenes["map"]).filter(pl.col("polyline_type") == "lane_center")
    lanes_out = dataset.map.collect()
    assert set(lanes_out["polyline_type"].to_list()) == {"lane_center"}
    np.testing.assert_array_equal(
        lanes_in.select("x", "y", "z").to_numpy(), lanes_out.select("x", "y", "z").to_numpy()
    )
    assert lanes_out["polyline_id"].to_list() == lanes_in["polyline_id"].to_list()
    assert dataset.manifest["config"]["map"]["radius_m"] == 10_000.0


def test_map_crop_keeps_only_nearby_lanes(tmp_path: Path) -> None:
    scenes = _synthetic(1)
    write_av1_sequences(scenes, tmp_path / "data")
    # The city map also holds a far-away copy of the scene's lanes (5 km east), which no crop may keep.
    lanes_here = pl.from_arrow(scenes["map"]).filter(pl.col("polyline_type") == "lane_center")
    far = lanes_here.with_columns(
        pl.col("x") + 5000.0,
        (pl.col("polyline_id").cast(pl.Int64) + 100_000).cast(pl.String),
        pl.col("polyline_index") + lanes_here["polyline_index"].max() + 1,
    )
    city_map = pl.concat([lanes_here, far]).to_arrow()
    write_av1_city_maps({"scenarios": scenes["scenarios"], "map": city_map}, tmp_path / "maps")
    radius = 5.0
    options = av1.Av1Options(map_dir=str(tmp_path / "maps"), map_radius=radius)
    tables, _ = av1.read_sequences(sorted((tmp_path / "data").glob("*.csv")), options)
    lanes = pl.from_arrow(tables["map"])
    agents = pl.from_arrow(scenes["agents"]).filter(pl.col("valid") & (pl.col("step") <= 19))
    positions = agents.select("x", "y").to_numpy()
    near = []
    for lane_id, group in pl.concat([lanes_here, far]).group_by("polyline_id", maintain_order=True):
        if polyline_distance(group.select("x", "y").to_numpy(), positions) <= radius:
            near.append(lane_id[0])
    kept = lanes["polyline_id"].unique(maintain_order=True).to_list()
    assert kept == near and 0 < len(kept) <= lanes_here["polyline_id"].n_unique()
    assert pl.from_arrow(tables["scenarios"])["num_polylines"][0] == len(kept)


# -------------------------------------------------------------------------------------------- bad input


def test_malformed_row(tmp_path: Path) -> None:
    rows = _sequence_rows()
    rows[7] = rows[7].rsplit(",", 1)[0]  # a field short
    path = _write_csv(tmp_path / "3.csv", rows)
    with pytest.raises(InputError, match="line 9 has 5 fields, expected 6") as info:
        av1.read_sequences([path])
    assert info.value.file == str(path) and info.value.row == 7
    rows = _sequence_rows()
    rows[3] = rows[3].replace(",1.0,", ",one,")
    _write_csv(path, rows)
    with pytest.raises(InputError, match="line 5: Y 'one' is not a number"):
        av1.read_sequences([path])


def test_duplicate_track_timestamp(tmp_path: Path) -> None:
    rows = _sequence_rows()
    path = _write_csv(tmp_path / "4.csv", rows[:10] + [rows[4]] + rows[10:])
    with pytest.raises(InputError, match="duplicate row: track .* already has a row at TIMESTAMP") as info:
        av1.read_sequences([path])
    assert info.value.row == 10 and "line 12" in str(info.value)


def test_non_finite_and_empty_values(tmp_path: Path) -> None:
    rows = _sequence_rows()
    rows[3] = rows[3].replace(",1.0,", ",inf,")
    path = _write_csv(tmp_path / "5.csv", rows)
    with pytest.raises(InputError, match="line 5: non-finite Y") as info:
        av1.read_sequences([path])
    assert info.value.column == "Y"
    rows = _sequence_rows()
    rows[2] = rows[2].replace(",OTHERS,", ",,")
    _write_csv(path, rows)
    with pytest.raises(InputError, match="line 4: OBJECT_TYPE is empty"):
        av1.read_sequences([path])


def test_wrong_header_short_sequence_and_missing_city_map(tmp_path: Path) -> None:
    path = tmp_path / "6.csv"
    path.write_text("TIME,TRACK,TYPE,X,Y,CITY\n")
    with pytest.raises(InputError, match="header is"):
        av1.read_sequences([path])
    path.write_text(HEADER)
    with pytest.raises(InputError, match="the sequence file has no rows"):
        av1.read_sequences([path])
    _write_csv(path, _sequence_rows(num_steps=12))
    with pytest.raises(InputError, match="the sequence has 12 timestamps"):
        av1.read_sequences([path])
    _write_csv(path, _sequence_rows())
    (tmp_path / "maps").mkdir()
    with pytest.raises(InputError, match="no vector map for city 'PIT'") as info:
        av1.read_sequences([path], av1.Av1Options(map_dir=str(tmp_path / "maps")))
    assert info.value.scenario_id == "6"


def test_skip_corrupt_records_every_bad_file_and_goes_on(tmp_path: Path, shared_data: Path) -> None:
    folder = tmp_path / "data"
    folder.mkdir()
    for name in ("1.csv", "2.csv", "3.csv"):
        shutil.copy(sample_path(shared_data, f"av1/{name}"), folder / name)
    rows = _sequence_rows()
    _write_csv(folder / "10.csv", rows[:3] + ["oops"] + rows[3:])  # unparseable
    _write_csv(folder / "11.csv", rows + [rows[0]])  # duplicate
    tasks = av1.plan([str(folder)], {})
    assert [Path(p).name for p in tasks[0].inputs] == ["1.csv", "2.csv", "3.csv", "10.csv", "11.csv"]
    with pytest.raises(InputError, match="10.csv"):
        av1.build_part(tasks[0], skip_corrupt=False)
    output = av1.build_part(tasks[0], skip_corrupt=True)
    assert output.tables["scenarios"]["scenario_id"].to_pylist() == ["1", "2", "3"]
    assert sorted(Path(e["file"]).name for e in output.errors) == ["10.csv", "11.csv"]
    assert set(output.tables["agents"]["scenario_id"].to_pylist()) == {"1", "2", "3"}
    summary = convert("av1", [str(folder)], str(tmp_path / "out"), skip_corrupt=True, progress=False)
    assert summary.ok and summary.num_scenarios == 3 and len(summary.manifest["errors"]) == 2


def test_the_same_sequence_id_in_two_folders_is_refused(tmp_path: Path) -> None:
    for split in ("train", "val"):
        (tmp_path / split).mkdir()
        _write_csv(tmp_path / split / "1.csv", _sequence_rows())
    with pytest.raises(InputError, match="scenario id '1' also comes from"):
        av1.plan([str(tmp_path / "train"), str(tmp_path / "val")], {})
    assert len(av1.plan([str(tmp_path / "train")], {})) == 1


def test_paths_with_glob_characters_and_unicode_are_taken_literally(
    tmp_path: Path, shared_data: Path
) -> None:
    folder = tmp_path / "dätä [v1]" / "val"
    folder.mkdir(parents=True)
    shutil.copy(sample_path(shared_data, "av1/1.csv"), folder / "1.csv")
    (tmp_path / "dätä v").mkdir()  # what the pattern "[v1]" would match instead
    files = av1.find_sequences([str(tmp_path / "dätä [v1]")])
    assert files == [folder / "1.csv"]
    tables, errors = av1.read_sequences(files)
    rows = sum(1 for _ in open(folder / "1.csv")) - 1
    assert errors == [] and tables["agents"]["valid"].to_numpy(zero_copy_only=False).sum() == rows
    assert tables["scenarios"]["split"].to_pylist() == ["val"]


def test_a_track_whose_object_type_changes_is_an_error(tmp_path: Path) -> None:
    rows = _sequence_rows()
    # Row 7 is the AGENT at step 2; calling it OTHERS there would make is_target depend on the row.
    assert ",AGENT," in rows[7]
    rows[7] = rows[7].replace(",AGENT,", ",OTHERS,")
    path = _write_csv(tmp_path / "8.csv", rows)
    with pytest.raises(InputError, match=r"is OTHERS here but AGENT on its first row \(line 3\)") as info:
        av1.read_sequences([path])
    assert info.value.row == 7 and info.value.column == "OBJECT_TYPE" and "line 9" in str(info.value)


def test_folder_search_skips_hidden_files(tmp_path: Path) -> None:
    _write_csv(tmp_path / "1.csv", _sequence_rows())
    (tmp_path / "._1.csv").write_bytes(b"\x00\x05\x16\x07 macOS resource fork")
    (tmp_path / "sub").mkdir()
    _write_csv(tmp_path / "sub" / "2.csv", _sequence_rows())
    assert av1.find_sequences([tmp_path]) == [tmp_path / "1.csv", tmp_path / "sub" / "2.csv"]
    tables, errors = av1.read_sequences(av1.find_sequences([tmp_path]))
    assert errors == [] and tables["scenarios"]["scenario_id"].to_pylist() == ["1", "2"]


def _with_roles(rows: list[str], agent_to: str | None = None, av_to: str | None = None) -> list[str]:
    """The rows with the AGENT (or AV) track's OBJECT_TYPE replaced by ``agent_to`` (``av_to``)."""
    out = []
    for row in rows:
        if agent_to is not None:
            row = row.replace(",AGENT,", f",{agent_to},")
        if av_to is not None:
            row = row.replace(",AV,", f",{av_to},")
        out.append(row)
    return out


def test_a_sequence_without_or_with_two_agent_tracks_is_refused_or_listed(tmp_path: Path) -> None:
    no_agent = _write_csv(tmp_path / "10.csv", _with_roles(_sequence_rows(), agent_to="OTHERS"))
    with pytest.raises(InputError, match="no AGENT track, so it has no target") as info:
        av1.read_sequences([no_agent])
    assert info.value.file == str(no_agent) and info.value.column == "OBJECT_TYPE"
    two = _sequence_rows() + [
        r.replace("-000000000009,OTHERS,", "-000000000009,AGENT,")
        for r in _sequence_rows()
        if ",OTHERS," in r
    ]
    two = [r for r in two if ",OTHERS," not in r]
    two_agents = _write_csv(tmp_path / "11.csv", two)
    with pytest.raises(InputError, match="2 AGENT tracks .*the target is ambiguous"):
        av1.read_sequences([two_agents])
    good = _write_csv(tmp_path / "12.csv", _sequence_rows())
    out = tmp_path / "ds"
    summary = convert("av1", [str(tmp_path)], out, progress=False, skip_corrupt=True)
    reasons = {e["file"]: e["reason"] for e in summary.manifest["errors"]}
    assert sorted(reasons) == [str(no_agent), str(two_agents)] and "ambiguous" in reasons[str(two_agents)]
    assert open_dataset(out).scenarios.collect()["scenario_id"].to_list() == [good.stem]


def test_a_sequence_without_an_av_track_is_converted_and_its_missing_sdc_recorded(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "13.csv", _with_roles(_sequence_rows(), av_to="OTHERS"))
    drops: list[dict] = []
    tables, errors = av1.read_sequences([path], drops=drops)
    assert errors == [] and tables["scenarios"].column("sdc_track_id").to_pylist() == [None]
    assert drops == [
        {
            "file": str(path),
            "scenario_id": "13",
            "table": "agents",
            "reason": "the sequence has no AV track: converted without an sdc (sdc_track_id is null)",
        }
    ]
    summary = convert("av1", [str(path)], tmp_path / "ds", progress=False)
    assert summary.ok and summary.manifest["drops"] == drops
