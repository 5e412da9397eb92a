"""subset / merge / shard on the real AV1 sequences and a split; random access by scenario id."""

from __future__ import annotations

import json

import polars as pl
import pytest
from polars.testing import assert_frame_equal
from sample_data import sample_path

from rmpdata.cli import main
from rmpdata.converters import convert
from rmpdata.dataset import open_dataset
from rmpdata.dataset.validate import validate
from rmpdata.errors import InputError, RmpdataError
from rmpdata.masking import mask_dataset
from rmpdata.subsets import Selection, merge, select_scenarios, shard, subset


@pytest.fixture(scope="module")
def av1(shared_data, tmp_path_factory):
    """The 393 real AV1 sequences, 50 files per part (8 parts)."""
    out = tmp_path_factory.mktemp("av1") / "ds"
    convert("av1", [str(sample_path(shared_data, "av1"))], str(out), options={"files_per_part": 50})
    return open_dataset(out)


def frame(ds, table: str) -> pl.DataFrame:
    return ds.lazy(table).collect()


def test_random_access(av1):
    assert len(av1) == 393 and len(av1.scenario_ids) == 393 and len(av1.parts) == 8
    assert av1.scenario_ids == frame(av1, "scenarios")["scenario_id"].to_list()
    assert all("scenario_ids" in record for record in av1.manifest["parts"])  # the part index
    sid = av1.scenario_ids[300]
    scene = av1.scenario(sid)
    expected = frame(av1, "agents").filter(pl.col("scenario_id") == sid)
    assert_frame_equal(pl.from_arrow(scene.tables["agents"]), expected)
    assert scene.info["scenario_id"] == sid and scene.tables["scenarios"].num_rows == 1
    with pytest.raises(KeyError, match="no scenario 'nope'"):
        av1.scenario("nope")


def test_subset_selection_and_lineage(av1, tmp_path):
    ids_file = tmp_path / "ids.txt"
    ids_file.write_text("# chosen\n1\n10\n100\n")
    out = tmp_path / "sub"
    cities = frame(av1, "scenarios")
    pit = cities.filter(pl.col("city") == "PIT")["scenario_id"].to_list()[:2]
    mia = cities.filter(pl.col("city") == "MIA")["scenario_id"].to_list()[:2]
    summary = subset(av1, out, Selection(scenario_ids=tuple(pit + mia), where="city = 'PIT'"))
    ds = open_dataset(out)
    assert sorted(ds.scenario_ids) == sorted(pit) and summary.ok
    validate(out)
    lineage = ds.manifest["lineage"]
    assert lineage["operation"] == "subset" and lineage["parents"][0]["path"] == str(av1.path)
    assert lineage["selection"]["where"] == "city = 'PIT'"
    # rows are the parent's rows, unchanged
    for table in ("scenarios", "agents"):
        parent_rows = frame(av1, table).filter(pl.col("scenario_id").is_in(ds.scenario_ids))
        assert_frame_equal(frame(ds, table), parent_rows)
    # ids from a file through the command line; a sample is the same whatever the parent's partition
    code = main(
        ["subset", str(av1.path), "-o", str(tmp_path / "cli"), "--scenarios", str(ids_file), "--quiet"]
    )
    assert code == 0 and sorted(open_dataset(tmp_path / "cli").scenario_ids) == ["1", "10", "100"]
    sample = select_scenarios(av1, Selection(sample=20, seed=7))
    reparted = shard(av1, tmp_path / "reparted", parts=3)
    assert reparted.ok
    assert select_scenarios(tmp_path / "reparted", Selection(sample=20, seed=7)) == sample
    assert select_scenarios(av1, Selection(sample=20, seed=8)) != sample
    with pytest.raises(InputError, match="keeps no scenario"):
        select_scenarios(av1, Selection(min_targets=2))  # one AGENT per AV1 sequence
    assert len(select_scenarios(av1, Selection(min_targets=1))) == 393


def test_subset_errors(av1, tmp_path, capsys):
    with pytest.raises(InputError, match="not in the dataset: nope"):
        select_scenarios(av1, Selection(scenario_ids=("1", "nope")))
    with pytest.raises(InputError, match="keeps no scenario"):
        select_scenarios(av1, Selection(object_types=("pedestrian",)))  # AV1 targets are vehicles
    code = main(["subset", str(av1.path), "-o", str(tmp_path / "x"), "--where", "no_such_column > 1"])
    assert code == 1 and "columns are scenario_id" in capsys.readouterr().err


def test_merge_restores_the_parent_and_refuses_duplicates(av1, tmp_path, shared_data):
    ids = av1.scenario_ids
    subset(av1, tmp_path / "a", Selection(scenario_ids=tuple(ids[:150])))
    subset(av1, tmp_path / "b", Selection(scenario_ids=tuple(ids[150:])))
    code = main(["merge", str(tmp_path / "a"), str(tmp_path / "b"), "-o", str(tmp_path / "ab"), "--quiet"])
    assert code == 0
    merged = open_dataset(tmp_path / "ab")
    validate(merged.path)
    assert merged.scenario_ids == ids
    for table in ("scenarios", "agents", "map"):
        assert_frame_equal(frame(merged, table), frame(av1, table))
    assert [p["path"] for p in merged.manifest["lineage"]["parents"]] == [
        str(tmp_path / "a"),
        str(tmp_path / "b"),
    ]
    with pytest.raises(InputError, match="duplicate scenario ids"):
        merge([tmp_path / "a", tmp_path / "ab"], tmp_path / "dup")
    womd = tmp_path / "womd"
    convert("womd", [str(sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord"))], str(womd))
    with pytest.raises(RmpdataError, match="source differs"):
        merge([tmp_path / "a", womd], tmp_path / "mixed")


def test_shard_keeps_every_row_in_order(av1, tmp_path):
    summary = shard(av1, tmp_path / "s", parts=5)
    ds = open_dataset(tmp_path / "s")
    validate(ds.path)
    counts = [len(r["scenario_ids"]) for r in ds.manifest["parts"]]
    assert len(counts) == 5 and sum(counts) == 393 and max(counts) - min(counts) <= 1 and summary.ok
    for table in ("scenarios", "agents"):
        assert_frame_equal(frame(ds, table), frame(av1, table))
    assert json.loads((ds.path / "manifest.json").read_text())["lineage"]["operation"] == "shard"
    assert main(["info", str(ds.path)]) == 0
    one = shard(av1, tmp_path / "one", parts=1)
    assert one.ok and len(open_dataset(tmp_path / "one").parts) == 1


def test_split_subset_keeps_ground_truth(shared_data, tmp_path):
    womd = tmp_path / "womd"
    convert("womd", [str(sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord"))], str(womd))
    split = tmp_path / "split"
    mask_dataset(womd, split, preset="rmp70", seed=0)
    assert main(["subset", str(split), "-o", str(tmp_path / "sub"), "--min-targets", "3", "--quiet"]) == 0
    sub = open_dataset(tmp_path / "sub")
    assert sub.is_split and "gt_x" in sub.agents.collect_schema().names()
    assert_frame_equal(frame(sub, "agents"), frame(open_dataset(split), "agents"))
    validate(sub.path)
