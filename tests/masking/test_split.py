"""Splits: the future is untouched, the truth travels beside the observation, outputs are deterministic,
and bad configs or outputs are refused before any work."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest
from masking_helpers import imperfect_validity, make_tables, tampered_copy, write_dataset

from rmpdata.dataset import manifest_sha256, open_dataset
from rmpdata.dataset.validate import validate
from rmpdata.errors import RmpdataError, ValidationError
from rmpdata.masking import make_split, mask_dataset
from rmpdata.masking.config import ConfigError, load_preset

STEPS, CURRENT = 20, 10
REALISTIC_LIKE = {
    "name": "everything",
    "generators": [
        {"name": "truncate", "agents": "scored", "length": {"uniform": [3, 11]}},
        {
            "name": "occlusion",
            "gap_count": {"values": [0, 1, 2], "weights": [0.4, 0.4, 0.2]},
            "gap_length": 2,
        },
        {"name": "random_steps", "ratio": 0.2, "agents": "non_targets"},
        {"name": "id_switch", "probability": 0.2},
        {"name": "drop_agent", "probability": 0.1},
        {"name": "noise", "kind": "random_walk", "type_scale": {"pedestrian": 2.0}},
    ],
}


@pytest.fixture(scope="module")
def parent(tmp_path_factory):
    root = tmp_path_factory.mktemp("parent")
    valid = imperfect_validity(120 * 8, STEPS, CURRENT, seed=1, p_late=0.3)
    tables = make_tables(120, tracks=8, num_steps=STEPS, current_step=CURRENT, valid=valid, seed=1)
    return write_dataset(root / "ds", tables, parts=3)


@pytest.fixture(scope="module")
def split(parent, tmp_path_factory):
    out = tmp_path_factory.mktemp("split") / "sp"
    summary = mask_dataset(parent, out, config=REALISTIC_LIKE, seed=5, progress=False)
    assert summary.ok
    return out


def read(path, table="agents") -> pl.DataFrame:
    return pl.concat([pl.read_parquet(f) for f in open_dataset(path).files(table)])


def test_split_is_valid_and_future_rows_equal_the_parent(parent, split):
    validate(split)
    ds = open_dataset(split)
    assert ds.is_split and not ds.has_table("relative_motion")
    parent_rows = read(parent)
    split_rows = read(split)
    own = split_rows.filter(pl.col("track_id") == pl.col("gt_track_id"))
    assert own.height == parent_rows.height
    columns = parent_rows.columns
    future_parent = parent_rows.filter(pl.col("step") > CURRENT)
    future_split = own.filter(pl.col("step") > CURRENT).select(columns)
    assert future_split.equals(future_parent), "future rows are exactly the parent's"
    # The truth columns reproduce the parent.
    truth = own.select(
        pl.col("gt_valid").alias("valid"),
        pl.col("gt_x").alias("x"),
        pl.col("gt_y").alias("y"),
        pl.col("gt_heading").alias("heading"),
        pl.col("gt_vx").alias("vx"),
        pl.col("gt_vy").alias("vy"),
        pl.col("gt_track_id").alias("track_id"),
    )
    assert truth.equals(parent_rows.select(truth.columns))
    # Masked rows have null states; observed rows are never more than the truth.
    hist = own.filter(pl.col("step") <= CURRENT)
    assert (
        hist.filter(~pl.col("valid") & pl.col("gt_valid"))["x"].null_count()
        == hist.filter(~pl.col("valid") & pl.col("gt_valid")).height
    )
    assert hist.filter(pl.col("valid") & ~pl.col("gt_valid")).height == 0


def test_targets_keep_their_current_step(parent, split):
    rows = read(split).filter(pl.col("is_target") & (pl.col("step") == CURRENT))
    assert rows.height > 0 and rows["valid"].all()


def test_scenarios_count_fragments_and_manifest_records_the_split(parent, split):
    ds = open_dataset(split)
    scen = read(split, "scenarios")
    agents = read(split)
    tracks = agents.group_by("scenario_id").agg(pl.col("track_index").n_unique().alias("n"))
    joined = scen.join(tracks, on="scenario_id")
    assert (joined["num_agents"] == joined["n"]).all()
    masking = ds.manifest["masking"]
    assert masking["seed"] == 5
    assert masking["pipeline"]["name"] == "everything"
    assert masking["parent_manifest_sha256"] == manifest_sha256(parent)
    assert ds.manifest["parent"]["manifest_sha256"] == manifest_sha256(parent)
    realised = masking["realised"]
    assert realised["switches"] > 0
    fragments = agents.filter(pl.col("track_id") != pl.col("gt_track_id"))
    assert realised["switches"] == fragments.height // STEPS
    fraction = realised["observed_fraction"]["all"]
    hist = agents.filter((pl.col("step") <= CURRENT) & (pl.col("track_id") == pl.col("gt_track_id")))
    assert fraction == pytest.approx(hist["valid"].sum() / hist["gt_valid"].sum())
    assert set(realised["observed_fraction"]) == {"all", "targets", "scored", "non_targets"}
    assert realised["noise_rms"]["x"] > 0


def test_same_seed_same_files_for_one_and_two_workers(parent, split, tmp_path):
    out2 = tmp_path / "sp2"
    mask_dataset(parent, out2, config=REALISTIC_LIKE, seed=5, workers=2, progress=False)
    a = json.loads((split / "manifest.json").read_text())
    b = json.loads((out2 / "manifest.json").read_text())
    files_a = [f for p in a["parts"] for f in sorted(p["files"].values(), key=lambda f: f["path"])]
    files_b = [f for p in b["parts"] for f in sorted(p["files"].values(), key=lambda f: f["path"])]
    assert [f["sha256"] for f in files_a] == [f["sha256"] for f in files_b]
    assert a["masking"] == b["masking"]
    out3 = tmp_path / "sp3"
    mask_dataset(parent, out3, config=REALISTIC_LIKE, seed=6, progress=False)
    c = json.loads((out3 / "manifest.json").read_text())
    assert c["parts"][0]["files"]["agents"]["sha256"] != a["parts"][0]["files"]["agents"]["sha256"]


def test_split_of_a_split_keeps_the_original_truth(split, tmp_path):
    out = tmp_path / "sp-of-sp"
    mask_dataset(split, out, preset="rmp70", seed=1, progress=False)
    validate(out)
    first = read(split)
    second = read(out).filter(pl.col("track_id") == pl.col("gt_track_id"))
    assert second.select("gt_valid", "gt_x").equals(
        first.filter(pl.col("track_id") == pl.col("gt_track_id")).select("gt_valid", "gt_x")
    )
    assert second["valid"].sum() < first.filter(pl.col("track_id") == pl.col("gt_track_id"))["valid"].sum()
    # A split of a split travels as a mask file too (its parent is the first split).
    from rmpdata.masking import apply_mask, export_mask

    export_mask(out, tmp_path / "m.parquet")
    rebuilt = apply_mask(tmp_path / "m.parquet", split, tmp_path / "rebuilt", progress=False)
    assert read(rebuilt.path).equals(read(out))


def test_config_errors_come_before_any_work(parent, tmp_path):
    out = tmp_path / "never"
    cases = [
        ({"generators": [{"name": "blur"}]}, "unknown generator 'blur'"),
        ({"generators": [{"name": "random_steps", "ratoi": 0.5}]}, "unknown field 'ratoi'"),
        ({"generators": [{"name": "random_steps", "ratio": 1.5}]}, "ratio must be in [0, 1]"),
        ({"generators": [{"name": "occlusion", "gap_length": 12}]}, "longer than the history"),
        ({"generators": [{"name": "truncate", "length": 0}]}, "length must be >= 1"),
        ({"generators": [{"name": "noise", "kind": "pink"}]}, "kind must be one of"),
        ({"generators": [{"name": "random_steps", "agents": "pedestrians"}]}, "agents must be one of"),
        ({"generators": [{"name": "random_steps", "types": ["tank"]}]}, "unknown object type"),
        ({"generators": []}, "non-empty list"),
        ({"generators": [{"name": "random_steps", "types": 5}]}, "types must be a list"),
        (
            {"generators": [{"name": "noise", "type_scale": {"vehicle": "x"}}]},
            "type_scale.vehicle must be a number",
        ),
    ]
    for config, message in cases:
        with pytest.raises(ConfigError) as info:
            mask_dataset(parent, out, config=config, progress=False)
        assert message in str(info.value), (config, str(info.value))
        assert not out.exists()
    with pytest.raises(ConfigError, match="unknown preset"):
        mask_dataset(parent, out, preset="rmp99", progress=False)
    with pytest.raises(ConfigError, match="seed"):
        mask_dataset(parent, out, preset="rmp70", seed=-1, progress=False)
    assert not out.exists()


def test_pipeline_files_in_toml_and_json(parent, tmp_path):
    toml = tmp_path / "p.toml"
    toml.write_text('name = "t"\n[[generators]]\nname = "truncate"\nlength = { uniform = [1, 3] }\n')
    as_json = tmp_path / "p.json"
    as_json.write_text(
        json.dumps({"name": "t", "generators": [{"name": "truncate", "length": {"uniform": [1, 3]}}]})
    )
    a = mask_dataset(parent, tmp_path / "a", config=toml, progress=False)
    b = mask_dataset(parent, tmp_path / "b", config=as_json, progress=False)
    assert a.pipeline == b.pipeline
    assert a.realised == b.realised
    bad = tmp_path / "bad.toml"
    bad.write_text("[[generators]\nname=")
    with pytest.raises(ConfigError, match="cannot parse"):
        mask_dataset(parent, tmp_path / "c", config=bad, progress=False)


def test_a_split_is_never_written_over_or_inside_its_parent(parent):
    with pytest.raises(RmpdataError, match="over its parent"):
        mask_dataset(parent, parent, preset="rmp70", progress=False)
    with pytest.raises(RmpdataError, match="inside its parent"):
        mask_dataset(parent, parent / "sub", preset="rmp70", progress=False)


def test_a_parent_that_fails_validation_is_refused(parent, tmp_path):
    broken = tampered_copy(parent, tmp_path / "broken", "part-00001", lambda t: t.slice(0, t.num_rows - 1))
    with pytest.raises(ValidationError):
        mask_dataset(broken, tmp_path / "out", preset="rmp70", progress=False)
    assert not (tmp_path / "out").exists()


def test_make_split_reports_the_realised_observed_fraction(parent, tmp_path):
    summary = make_split(parent, tmp_path / "rmp70", preset="rmp70", seed=0)
    assert 0.2 < summary.observed_fraction < 0.45
    assert "observed fraction" in summary.describe()


def test_synthetic_scenes_mask_end_to_end(tmp_path):
    from rmpdata.synthetic import generate_scenes

    tables = generate_scenes(3, seed=2)
    path = write_dataset(tmp_path / "syn", tables, parts=1)
    summary = mask_dataset(path, tmp_path / "split", preset="realistic", seed=0, progress=False)
    validate(summary.path)
    rows = read(summary.path)
    current = int(tables["scenarios"]["current_step"][0].as_py())
    targets_now = rows.filter(pl.col("is_target") & (pl.col("step") == current))
    assert targets_now["valid"].all()
    assert np.isfinite(summary.observed_fraction)


def test_parts_mixing_step_counts_and_sliced_chunks(tmp_path):
    import pyarrow as pa

    from rmpdata.masking import apply_mask, export_mask

    long = make_tables(7, tracks=5, num_steps=STEPS, current_step=CURRENT, seed=1, prefix="a")
    short = make_tables(5, tracks=4, num_steps=12, current_step=5, seed=2, prefix="b")
    again = make_tables(3, tracks=5, num_steps=STEPS, current_step=CURRENT, seed=3, prefix="c")
    # Three runs of scenarios in one part: long, short, long again.
    mixed = {name: pa.concat_tables([long[name], short[name], again[name]]) for name in long}
    path = write_dataset(tmp_path / "mixed", mixed, parts=1)
    config = {
        "generators": [{"name": "id_switch", "probability": 0.5}, {"name": "random_steps", "ratio": 0.3}]
    }
    summary = mask_dataset(path, tmp_path / "split", config=config, seed=2, progress=False)
    validate(summary.path)
    assert summary.realised["switches"] > 0
    mask_file = tmp_path / "m.parquet"
    export_mask(summary.path, mask_file)
    rebuilt = apply_mask(mask_file, path, tmp_path / "rebuilt", progress=False)
    assert read(rebuilt.path).equals(read(summary.path))


def test_cheap_checks_come_before_validation_and_calibration(parent, tmp_path, monkeypatch):
    import rmpdata.dataset.validate as validate
    import rmpdata.masking.calibrate as calibrate

    def must_not_run(*args, **kwargs):
        raise AssertionError("an expensive pass ran before a cheap check failed")

    monkeypatch.setattr(calibrate, "calibrate_pipeline", must_not_run)
    monkeypatch.setattr(validate, "validate", must_not_run)
    with pytest.raises(RmpdataError, match="refusing to write a split over its parent"):
        mask_dataset(parent, parent, preset="realistic", calibrate_from=parent, progress=False)
    config = tmp_path / "calibrated.toml"
    config.write_text(
        '[[generators]]\nname = "truncate"\nagents = "scored"\ncalibrate = true\n'
        '[[generators]]\nname = "downsample"\nevery = 50\n'
    )
    with pytest.raises(ConfigError, match=r"calibrated\.toml: generator 2 \(downsample\): every 50"):
        mask_dataset(parent, tmp_path / "never", config=config, calibrate_from=parent, progress=False)
    assert not (tmp_path / "never").exists()


def test_uncalibrated_realistic_is_refused_on_another_history_length(tmp_path):
    # Its built-in parameters are an 11-step (WOMD) fit: on a 20-step history they used to truncate
    # 90% of the scored agents to at most 11 steps without a word.
    path = write_dataset(tmp_path / "av1-like", make_tables(4, tracks=6, num_steps=50, current_step=19))
    with pytest.raises(ConfigError, match=r"preset realistic: .* fitted to 11-step histories.*20-step"):
        mask_dataset(path, tmp_path / "never", preset="realistic", progress=False)
    assert not (tmp_path / "never").exists()
    calibrated = mask_dataset(path, tmp_path / "ok", preset="realistic", calibrate_from=path, progress=False)
    assert calibrated.ok and calibrated.pipeline.defaults_history_steps is None
    assert load_preset("realistic").defaults_history_steps == 11
    assert mask_dataset(path, tmp_path / "rmp70", preset="rmp70", progress=False).ok


def test_misordered_agents_rows_name_the_scenario_and_row():
    from rmpdata.errors import InputError
    from rmpdata.masking.batch import track_batch

    tables = make_tables(3, tracks=2, num_steps=5, current_step=2)
    ids = tables["scenarios"].column("scenario_id").to_pylist()
    with pytest.raises(
        InputError, match=rf"file p\.parquet, table agents, scenario {ids[2]}, row 20: .*not in"
    ):
        track_batch(tables["agents"], ids[:2], 5, 2, 0, where="p.parquet")
    with pytest.raises(InputError, match=rf"scenario {ids[1]}, row 10: agents rows are not grouped"):
        track_batch(tables["agents"], [ids[1], ids[0], ids[2]], 5, 2, 0, where="p.parquet")


def test_per_track_results_do_not_depend_on_sharding_or_scenario_order(tmp_path):
    import pyarrow as pa
    from masking_helpers import slice_scenes

    from rmpdata.testing.factories import write_scenes

    tables = make_tables(12, tracks=6, num_steps=20, current_step=10, seed=7)
    pipeline = {
        "generators": [
            {"name": "truncate", "agents": "non_targets", "length": {"uniform": [2, 11]}},
            {"name": "occlusion", "gap_count": {"uniform": [0, 2]}, "gap_length": {"uniform": [1, 3]}},
            {"name": "id_switch", "probability": 0.4},
            {"name": "random_steps", "ratio": 0.3, "agents": "targets"},
            {"name": "drop_agent", "probability": 0.2},
            {"name": "noise", "kind": "random_walk", "position_std": 0.3, "heading_std": 0.1},
        ]
    }

    def write(path, partition):
        parts = []
        for scenes in partition:
            pieces = [slice_scenes(tables, i, i + 1) for i in scenes]
            parts.append({n: pa.concat_tables([p[n] for p in pieces]) for n in pieces[0]})
        return write_scenes(path, parts, stage="synthetic")

    a = write(tmp_path / "a", [range(0, 4), range(4, 8), range(8, 12)])
    b = write(tmp_path / "b", [[7, 2, 11, 0, 5, 9], [1, 3, 4, 6, 8, 10]])
    key = ["scenario_id", "track_id", "step"]
    split_a = read(mask_dataset(a, tmp_path / "sa", config=pipeline, seed=5, progress=False).path).sort(key)
    split_b = read(
        mask_dataset(b, tmp_path / "sb", config=pipeline, seed=5, workers=2, progress=False).path
    ).sort(key)
    assert split_a.filter(pl.col("track_id").str.contains("~")).height > 0, "some ids should switch"
    assert split_a.equals(split_b)
