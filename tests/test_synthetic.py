"""Tests of the procedural scene generator (rmpdata.synthetic)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest

from rmpdata.dataset import schema
from rmpdata.synthetic import SceneConfig, generate_scene, generate_scenes, scenario_id_for

NUM_SCENES = 6
SEED = 7


@pytest.fixture(scope="module")
def scenes() -> dict[str, pa.Table]:
    return generate_scenes(NUM_SCENES, seed=SEED)


@pytest.fixture(scope="module")
def grid(scenes: dict[str, pa.Table]) -> dict[str, np.ndarray]:
    """Agent columns as (num_tracks_total, num_steps) arrays (every scene has the same num_steps)."""
    agents = scenes["agents"]
    steps = int(scenes["scenarios"].column("num_steps")[0].as_py())
    tracks = agents.num_rows // steps
    out = {}
    for name in ("x", "y", "z", "heading", "vx", "vy", "length", "width", "height"):
        out[name] = (
            agents.column(name).to_numpy(zero_copy_only=False).astype(np.float64).reshape(tracks, steps)
        )
    for name in ("valid", "is_sdc", "is_target", "is_scored", "is_interest", "step", "track_index"):
        out[name] = agents.column(name).to_numpy(zero_copy_only=False).reshape(tracks, steps)
    for name in ("object_type", "scenario_id", "track_id", "category"):
        out[name] = np.asarray(agents.column(name).to_pylist(), dtype=object).reshape(tracks, steps)[:, 0]
    out["difficulty"] = np.asarray(agents.column("difficulty").to_pylist(), dtype=object).reshape(
        tracks, steps
    )
    return out


def test_deterministic_by_seed(scenes: dict[str, pa.Table]) -> None:
    again = generate_scenes(NUM_SCENES, seed=SEED)
    for name, table in scenes.items():
        assert table.equals(again[name]), name
    other = generate_scenes(1, seed=SEED + 1)
    assert not other["agents"].equals(generate_scenes(1, seed=SEED)["agents"])


def test_chunked_generation_equals_one_call(scenes: dict[str, pa.Table]) -> None:
    parts = [
        generate_scenes(2, seed=SEED, start_index=0),
        generate_scenes(3, seed=SEED, start_index=2),
        generate_scene(5, seed=SEED),
    ]
    for name in scenes:
        assert pa.concat_tables([p[name] for p in parts]).equals(scenes[name]), name


def test_scenarios_table(scenes: dict[str, pa.Table]) -> None:
    scenarios = scenes["scenarios"].to_pylist()
    assert [s["scenario_id"] for s in scenarios] == [scenario_id_for(SEED, i) for i in range(NUM_SCENES)]
    agents = pl.from_arrow(scenes["agents"])
    map_ = pl.from_arrow(scenes["map"])
    for s in scenarios:
        assert len(s["scenario_id"]) == 16 and int(s["scenario_id"], 16) >= 0
        assert s["source"] == "synthetic" and s["split"] == "training" and s["city"] == "synthetic"
        assert (s["num_steps"], s["current_step"], s["dt"]) == (91, 10, 0.1)
        assert s["timestamps_s"] == [step * 0.1 for step in range(91)]
        mine = agents.filter(pl.col("scenario_id") == s["scenario_id"])
        assert mine["track_id"].n_unique() == s["num_agents"] == mine.height // 91
        assert 60 <= s["num_agents"] <= 80
        sdc = mine.filter(pl.col("is_sdc"))["track_id"].unique().to_list()
        assert sdc == [s["sdc_track_id"]]
        polylines = map_.filter(pl.col("scenario_id") == s["scenario_id"])
        assert polylines["polyline_id"].n_unique() == s["num_polylines"]
        assert polylines.height > 5000  # thousands of map points


def test_schema_and_row_order(scenes: dict[str, pa.Table], grid: dict[str, np.ndarray]) -> None:
    for name, table in scenes.items():
        assert table.schema.equals(schema.schema_for(name)), name
    order = scenes["scenarios"].column("scenario_id").to_pylist()
    # Agents: scenario blocks in scenarios order, track_index 0..N-1, steps 0..T-1 (a dense grid).
    scenario_of_track = list(grid["scenario_id"])
    assert [k for i, k in enumerate(scenario_of_track) if i == 0 or k != scenario_of_track[i - 1]] == order
    assert (grid["step"] == np.arange(91)[None, :]).all()
    assert (grid["track_index"] == grid["track_index"][:, :1]).all()
    for sid in order:
        rows = np.array([k == sid for k in scenario_of_track])
        assert (grid["track_index"][rows, 0] == np.arange(rows.sum())).all()
        ids = grid["track_id"][rows]
        assert len(set(ids)) == len(ids) and all(i.isdigit() for i in ids)
    # Map: by scenario, polyline_index 0..P-1, point_index 0..n-1; ids unique integer strings.
    m = pl.from_arrow(scenes["map"])
    assert m["scenario_id"].unique(maintain_order=True).to_list() == order
    check = m.group_by("scenario_id", maintain_order=True).agg(
        (pl.col("polyline_index").diff().fill_null(0).is_between(0, 1)).all().alias("index_steps"),
        pl.col("polyline_index").max().alias("last"),
        pl.col("polyline_index").n_unique().alias("count"),
        pl.col("polyline_id").n_unique().alias("ids"),
    )
    assert check["index_steps"].all() and (check["last"] + 1 == check["count"]).all()
    assert (check["ids"] == check["count"]).all()
    points = m.group_by(["scenario_id", "polyline_index"], maintain_order=True).agg(
        (pl.col("point_index") == pl.int_range(pl.len())).all().alias("ordered"),
        pl.col("polyline_id").n_unique().alias("ids"),
    )
    assert points["ordered"].all() and (points["ids"] == 1).all()
    assert m["polyline_id"].str.contains(r"^\d+$").all()
    # Signals: by scenario, then step.
    s = pl.from_arrow(scenes["signals"])
    assert s["scenario_id"].unique(maintain_order=True).to_list() == order
    assert (
        s.group_by("scenario_id", maintain_order=True)
        .agg((pl.col("step").diff().fill_null(0) >= 0).all())["step"]
        .all()
    )


def test_valid_rows_finite_invalid_rows_null(
    scenes: dict[str, pa.Table], grid: dict[str, np.ndarray]
) -> None:
    valid = grid["valid"]
    for name in ("x", "y", "z", "heading", "vx", "vy", "length", "width", "height"):
        assert np.isfinite(grid[name][valid]).all(), name
        assert np.isnan(grid[name][~valid]).all(), name  # nulls (read back as NaN), never sentinels
        assert scenes["agents"].column(name).null_count == int((~valid).sum()), name
    heading = grid["heading"][valid]
    assert heading.min() >= -np.pi and heading.max() < np.pi
    m = scenes["map"]
    for name in ("x", "y", "z"):
        assert np.isfinite(m.column(name).to_numpy()).all()


def test_kinematics_plausible(grid: dict[str, np.ndarray]) -> None:
    dt = 0.1
    valid = grid["valid"]
    speed = np.hypot(grid["vx"], grid["vy"])
    both = valid[:, 1:] & valid[:, :-1]
    accel = np.diff(speed, axis=1) / dt
    limits = {  # type: (max speed m/s, min accel, max accel m/s^2)
        "vehicle": (40.0, -7.0, 4.0),
        "bus": (30.0, -5.0, 2.0),
        "motorcyclist": (40.0, -7.0, 4.0),
        "cyclist": (9.0, -4.0, 2.0),
        "pedestrian": (2.5, -3.0, 1.5),
    }
    types = grid["object_type"]
    for object_type, (v_max, a_min, a_max) in limits.items():
        rows = types == object_type
        if not rows.any():
            continue
        assert speed[rows][valid[rows]].max() <= v_max, object_type
        a = accel[rows][both[rows]]
        assert a.min() >= a_min and a.max() <= a_max, object_type
    static = ~np.isin(types, list(limits))
    assert (speed[static][valid[static]] == 0).all()
    # Velocities agree with the positions: mean velocity over a step ~ displacement / dt.
    dx = np.diff(grid["x"], axis=1) / dt - 0.5 * (grid["vx"][:, 1:] + grid["vx"][:, :-1])
    dy = np.diff(grid["y"], axis=1) / dt - 0.5 * (grid["vy"][:, 1:] + grid["vy"][:, :-1])
    error = np.hypot(dx, dy)[both]
    assert np.percentile(error, 99) < 0.05 and error.max() < 0.5
    # Heading follows the velocity of moving agents, and agents really move (and also stop).
    moving = valid & (speed > 0.5)
    diff = np.angle(np.exp(1j * (np.arctan2(grid["vy"], grid["vx"]) - grid["heading"])))
    assert np.abs(diff[moving]).max() < 1e-3
    vehicles = types == "vehicle"
    assert (speed[vehicles][valid[vehicles]] > 5).mean() > 0.2
    assert (accel[vehicles][both[vehicles]] < -1.0).any() and (accel[vehicles][both[vehicles]] > 1.0).any()
    # Vehicles do not drive into each other (pairs at the same height, e.g. not under the overpass).
    for sid in np.unique(grid["scenario_id"]):
        rows = np.flatnonzero((grid["scenario_id"] == sid) & np.isin(types, ["vehicle", "bus"]))
        x, y, z = grid["x"][rows], grid["y"][rows], grid["z"][rows]
        close = np.hypot(x[:, None] - x[None], y[:, None] - y[None]) < 1.5
        close &= np.abs(z[:, None] - z[None]) < 3.0
        close[np.arange(len(rows)), np.arange(len(rows))] = False
        assert not close.any(), sid
    # Realistic sizes.
    length = np.nanmax(grid["length"], axis=1)
    assert ((length[vehicles] > 3.5) & (length[vehicles] < 6.5)).all()
    pedestrians = types == "pedestrian"
    assert (np.nanmax(grid["height"][pedestrians], axis=1) > 1.3).all() and (length[pedestrians] < 1.2).all()


def test_every_map_kind_present() -> None:
    for index in range(4):
        m = pl.from_arrow(generate_scene(index, seed=3)["map"])
        per_polyline = m.group_by("polyline_index", maintain_order=True).agg(
            pl.col("polyline_type").first(),
            pl.col("polyline_id").first(),
            pl.col("subtype").first(),
            pl.col("related_ids").first(),
            pl.col("is_intersection").first(),
            pl.col("speed_limit_mph").first(),
            pl.len().alias("points"),
            pl.col("x").first().alias("x0"),
            pl.col("y").first().alias("y0"),
            pl.col("x").last().alias("x1"),
            pl.col("y").last().alias("y1"),
        )
        kinds = set(per_polyline["polyline_type"].to_list())
        assert kinds == set(schema.POLYLINE_TYPES), index
        lanes = per_polyline.filter(pl.col("polyline_type") == "lane_center")
        lane_ids = set(lanes["polyline_id"].to_list())
        assert set(lanes["subtype"].to_list()) <= {"surface_street", "freeway", "bike_lane"}
        assert lanes["is_intersection"].any() and not lanes["is_intersection"].all()
        assert lanes["speed_limit_mph"].is_not_null().all()
        others = per_polyline.filter(pl.col("polyline_type") != "lane_center")
        assert others["speed_limit_mph"].is_null().all() and others["is_intersection"].is_null().all()
        signs = per_polyline.filter(pl.col("polyline_type") == "stop_sign")
        assert (signs["points"] == 1).all()
        for related in (
            signs["related_ids"].to_list()
            + per_polyline.filter(pl.col("polyline_type") == "lane_boundary")["related_ids"].to_list()
        ):
            assert related and set(related) <= lane_ids
        edges = set(per_polyline.filter(pl.col("polyline_type") == "road_edge")["subtype"].to_list())
        assert edges <= {"road_edge_boundary", "road_edge_median"} and "road_edge_boundary" in edges
        lines = set(per_polyline.filter(pl.col("polyline_type") == "road_line")["subtype"].to_list())
        assert "broken_single_white" in lines or "solid_double_yellow" in lines
        polygons = per_polyline.filter(pl.col("polyline_type").is_in(list(schema.POLYGON_TYPES)))
        assert (polygons["points"] >= 3).all()
        assert ((polygons["x0"] != polygons["x1"]) | (polygons["y0"] != polygons["y1"])).all()  # not closed
        # Densely sampled lines (~0.5 m like WOMD).
        lane_points = m.filter(pl.col("polyline_type") == "lane_center")
        step = np.hypot(np.diff(lane_points["x"].to_numpy()), np.diff(lane_points["y"].to_numpy()))
        same = np.diff(lane_points["polyline_index"].to_numpy()) == 0
        assert 0.4 < np.median(step[same]) <= 0.5 + 1e-9


def test_map_spacing_configurable() -> None:
    m = generate_scene(0, seed=1, config=SceneConfig.womd(map_spacing_m=1.0))["map"]
    dense = generate_scene(0, seed=1)["map"]
    assert m.num_rows < 0.7 * dense.num_rows


def test_presets() -> None:
    for config, steps, current in (
        (SceneConfig.womd(), 91, 10),
        (SceneConfig.av1(), 50, 19),
        (SceneConfig.av2(), 110, 49),
    ):
        assert (config.num_steps, config.current_step, config.dt) == (steps, current, 0.1)
        tables = generate_scenes(1, seed=2, config=config)
        row = tables["scenarios"].to_pylist()[0]
        assert (row["num_steps"], row["current_step"]) == (steps, current)
        assert tables["agents"].num_rows == row["num_agents"] * steps
        assert len(row["timestamps_s"]) == steps
    custom = generate_scenes(1, seed=2, config=SceneConfig.av2(source="av2", split="val", city="austin"))
    row = custom["scenarios"].to_pylist()[0]
    assert (row["source"], row["split"], row["city"]) == ("av2", "val", "austin")
    overridden = generate_scenes(1, seed=2, num_steps=30, current_step=5)
    assert overridden["scenarios"].column("num_steps")[0].as_py() == 30


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="current_step"):
        SceneConfig(num_steps=10, current_step=10)
    with pytest.raises(ValueError, match="dt"):
        SceneConfig(dt=0.0)
    with pytest.raises(ValueError, match="num_agents"):
        SceneConfig(num_agents=(5, 3))


def test_labels_and_observation(grid: dict[str, np.ndarray]) -> None:
    current = 10
    for sid in np.unique(grid["scenario_id"]):
        rows = grid["scenario_id"] == sid
        sdc = grid["is_sdc"][rows, 0]
        assert sdc.sum() == 1 and grid["valid"][rows][sdc].all()
        target = grid["is_target"][rows, 0]
        assert 1 <= target.sum() <= 8 and not (target & sdc).any()
        assert (grid["is_scored"][rows, 0] == target).all()
        # Targets are fully observed in their history (and move).
        assert grid["valid"][rows][target][:, : current + 1].all()
        speed = np.hypot(grid["vx"][rows][target], grid["vy"][rows][target])
        assert (np.nanmax(speed, axis=1) > 0.2).all()
        difficulty = grid["difficulty"][rows][:, 0]
        assert all(d in (1, 2) for d in difficulty[target]) and all(d is None for d in difficulty[~target])
        assert grid["is_interest"][rows, 0].sum() in (0, 2)
        categories = grid["category"][rows]
        assert list(categories).count("FOCAL_TRACK") == 1
    # Imperfections on ordinary tracks: late starts, early ends and gaps all occur.
    ordinary = ~grid["is_target"][:, 0] & ~grid["is_sdc"][:, 0]
    valid = grid["valid"][ordinary]
    first = valid.argmax(axis=1)
    last = valid.shape[1] - 1 - valid[:, ::-1].argmax(axis=1)
    inner_gaps = np.array([not v[a : b + 1].all() for v, a, b in zip(valid, first, last)])
    assert (first > 0).any() and (last < valid.shape[1] - 1).any() and inner_gaps.any()
    assert valid.any(axis=1).all()  # every track is observed at least once
    assert 0.5 < grid["valid"].mean() < 0.97


def test_signals_plausible(scenes: dict[str, pa.Table]) -> None:
    signals = pl.from_arrow(scenes["signals"])
    assert set(signals["state"].unique().to_list()) <= set(schema.SIGNAL_STATES)
    assert {"go", "stop"} <= set(signals["state"].unique().to_list())
    m = pl.from_arrow(scenes["map"])
    starts = m.filter((pl.col("polyline_type") == "lane_center") & (pl.col("point_index") == 0))
    joined = signals.join(starts, left_on=["scenario_id", "lane_id"], right_on=["scenario_id", "polyline_id"])
    assert joined.height == signals.height  # every controlled lane exists
    assert joined["is_intersection"].all()
    assert ((joined["stop_x"] == joined["x"]) & (joined["stop_y"] == joined["y"])).all()
    per_scene = signals.group_by("scenario_id").agg(pl.col("lane_id").n_unique(), pl.len())
    assert (per_scene["len"] == per_scene["lane_id"] * 91).all()  # one state per lane per step
    # A green never turns red without yellow.
    ordered = signals.sort(["scenario_id", "lane_id", "step"], maintain_order=True)
    pairs = ordered.with_columns(
        pl.col("state").shift(-1).over(["scenario_id", "lane_id"]).alias("next")
    ).drop_nulls("next")
    assert pairs.filter((pl.col("state") == "go") & (pl.col("next") == "stop")).height == 0
    assert pairs.filter((pl.col("state") == "arrow_go") & (pl.col("next") == "arrow_stop")).height == 0


def test_written_dataset_validates(tmp_path: Path, scenes: dict[str, pa.Table]) -> None:
    from rmpdata.dataset import DatasetWriter, open_dataset
    from rmpdata.dataset.validate import validate

    out = tmp_path / "synthetic"
    writer = DatasetWriter(out, source="synthetic", stage="synthetic", config={"seed": SEED})
    writer.write_part("part-00000", scenes)
    writer.finalize()
    assert validate(out) == []
    dataset = open_dataset(out)
    back = dataset.read_part("part-00000")
    for name, table in scenes.items():
        assert back[name].equals(table), name  # float32 columns round-trip exactly


def test_iter_scene_batches_equal_one_call(scenes: dict[str, pa.Table]) -> None:
    from rmpdata.synthetic import iter_scene_batches

    batches = list(iter_scene_batches(NUM_SCENES, seed=SEED, batch_size=4))
    assert len(batches) == 2
    for name in scenes:
        assert pa.concat_tables([b[name] for b in batches]).equals(scenes[name]), name


def test_synthetic_command_writes_a_valid_dataset_independent_of_workers(tmp_path: Path) -> None:
    import json

    from rmpdata.cli import main
    from rmpdata.dataset.validate import validate

    outputs = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        code = main(
            ["synthetic", "-o", str(out), "--scenes", "5", "--scenes-per-part", "2", "--preset", "av1"]
            + ["--seed", "3", "--workers", str(workers), "--quiet"]
        )
        assert code == 0
        assert validate(out) == []
        outputs.append(out)
    parts = [json.loads((out / "manifest.json").read_text())["parts"] for out in outputs]
    hashes = [[{k: v for k, v in p.items() if "sha" in k or k == "files"} for p in ps] for ps in parts]
    assert hashes[0] == hashes[1]
    steps = pl.read_parquet(outputs[0] / "scenarios" / "part-00000.parquet")["num_steps"].to_list()
    assert steps == [50, 50]
