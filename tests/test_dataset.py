import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import rmpdata
from rmpdata.dataset import DatasetWriter, add_table, part_name, scenario_row_slices
from rmpdata.dataset.grid import agent_grid
from rmpdata.dataset.validate import validate
from rmpdata.engine.stage import PartTask, run_stage
from rmpdata.errors import RmpdataError
from rmpdata.testing.factories import build_tiny_part, tiny_scenes, write_scenes


def write_tiny(path: Path, parts: int = 2, scenes_per_part: int = 2) -> Path:
    pieces = [tiny_scenes(scenes_per_part, offset=k * scenes_per_part) for k in range(parts)]
    return write_scenes(path, pieces, config={"parts": parts})


def dataset_bytes(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_written_dataset_validates_and_opens_everywhere(tmp_path):
    path = write_tiny(tmp_path / "ds")
    assert validate(path) == []
    ds = rmpdata.open(path)
    assert ds.parts == ["part-00000", "part-00001"]
    assert ds.num_scenarios == 4
    agents = ds.agents.collect()
    assert agents.height == 4 * 3 * 5
    assert ds.scenarios.select(pl.col("scenario_id")).collect().to_series().to_list() == [
        "scene0000",
        "scene0001",
        "scene0002",
        "scene0003",
    ]
    # Plain readers, no rmpdata: pyarrow, pandas, DuckDB.
    assert pq.read_table(path / "agents" / "part-00001.parquet").num_rows == 30
    import pandas as pd

    assert len(pd.read_parquet(path / "map")) == 16
    import duckdb

    rows = duckdb.sql(f"select count(*) from read_parquet('{path}/agents/*.parquet') where valid").fetchall()[
        0
    ][0]
    assert rows == int(agents["valid"].sum())


def test_iterators_slice_by_scenario(tmp_path):
    ds = rmpdata.open(write_tiny(tmp_path / "ds", parts=2, scenes_per_part=3))
    scenes = list(ds.iter_scenarios())
    assert [s.scenario_id for s in scenes] == [f"scene{i:04d}" for i in range(6)]
    assert all(s.tables["agents"].num_rows == 15 and s.tables["map"].num_rows == 4 for s in scenes)
    assert set(scenes[4].tables["agents"].column("scenario_id").to_pylist()) == {"scene0004"}
    batches = list(ds.iter_batches(2))
    assert [b["scenarios"].num_rows for b in batches] == [2, 1, 2, 1]  # batches never span parts
    with pytest.raises(RmpdataError, match="not grouped"):
        scenario_row_slices(ds.read_part("part-00000")["agents"], ["scene0002", "scene0001", "scene0000"])


def test_agent_grid_reshapes_in_contract_order():
    grid = agent_grid(tiny_scenes(2)["agents"], ["x", "valid"])
    assert grid["x"].shape == (6, 5)
    assert np.isnan(grid["x"][1, 0]) and not grid["valid"][1, 0]
    assert grid["x"][4, 3] == 10.0 + 1 + 3
    assert grid.track_offsets.tolist() == [0, 3, 6]


def test_resume_keeps_verified_parts_and_refuses_other_configs(tmp_path):
    path = write_tiny(tmp_path / "ds")
    before = dataset_bytes(path)
    mtime = (path / "agents" / "part-00000.parquet").stat().st_mtime_ns
    writer = DatasetWriter(path, source="synthetic", stage="test", config={"parts": 2})
    assert writer.part_done("part-00000") and writer.part_done("part-00001")
    writer.finalize()
    assert dataset_bytes(path) == before
    assert (path / "agents" / "part-00000.parquet").stat().st_mtime_ns == mtime
    # A part whose file changed is not done any more (so a re-run rewrites it).
    (path / "map" / "part-00001.parquet").write_bytes(b"garbage")
    writer = DatasetWriter(path, source="synthetic", stage="test", config={"parts": 2})
    assert writer.part_done("part-00000") and not writer.part_done("part-00001")
    with pytest.raises(RmpdataError, match="another source, stage, config"):
        DatasetWriter(path, source="synthetic", stage="test", config={"parts": 3})


def test_stage_output_does_not_depend_on_worker_count(tmp_path):
    tasks = [
        PartTask(part_name(k), (f"in{k}",), options={"offset": 2 * k, "num_scenes": 2}) for k in range(3)
    ]
    one = run_stage(tasks, build_tiny_part, tmp_path / "one", source="synthetic", stage="t", workers=1)
    two = run_stage(tasks, build_tiny_part, tmp_path / "two", source="synthetic", stage="t", workers=2)
    assert one.ok and two.ok and one.parts_written == 3
    assert dataset_bytes(tmp_path / "one") == dataset_bytes(tmp_path / "two")
    again = run_stage(tasks, build_tiny_part, tmp_path / "one", source="synthetic", stage="t", workers=2)
    assert again.parts_kept == 3 and again.parts_written == 0


def test_a_failing_part_is_recorded_writes_nothing_and_fails_the_stage(tmp_path):
    tasks = [
        PartTask("part-00000", ("a.tfrecord",), options={"offset": 0, "num_scenes": 2}),
        PartTask("part-00001", ("b.tfrecord",), options={"offset": 2, "num_scenes": 2, "corrupt": True}),
    ]
    summary = run_stage(tasks, build_tiny_part, tmp_path / "ds", source="synthetic", stage="t")
    assert not summary.ok
    assert not (tmp_path / "ds" / "agents" / "part-00001.parquet").exists()
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["complete"] is False
    (error,) = manifest["errors"]
    assert error["file"] == "b.tfrecord" and error["record"] == 3 and error["offset"] == 1234
    assert "FAILED part-00001" in summary.describe() and "byte offset 1234" in summary.describe()


def test_add_table_registers_a_derived_table(tmp_path):
    path = write_tiny(tmp_path / "ds")
    ds = rmpdata.open(path)
    signals = {
        part: pa.table({"scenario_id": [sid], "step": [0], "lane_id": ["7"], "state": ["go"]})
        for part, sid in zip(ds.parts, ["scene0000", "scene0002"])
    }
    manifest = add_table(path, "signals", signals.items(), config={"why": "test"})
    assert manifest["derived"] == {"signals": {"why": "test"}}
    assert rmpdata.open(path).signals.collect().height == 2
    assert validate(path) == []


WRITER_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys
    sys.path.insert(0, {tests!r})
    from rmpdata.testing.factories import tiny_scenes
    from rmpdata.dataset import atomic as dataset
    from rmpdata.dataset import DatasetWriter, part_name

    crash = sys.argv[2] == "crash"
    real_replace = os.replace
    def die_mid_part(src, dst):
        if crash and "part-00001" in str(dst) and "agents" in str(dst):
            with open(src, "r+b") as f:
                f.truncate(100)  # half a file on disk under its temporary name, then the process dies
            os.kill(os.getpid(), signal.SIGKILL)
        real_replace(src, dst)
    dataset.os.replace = die_mid_part
    writer = DatasetWriter(sys.argv[1], source="synthetic", stage="test", config={{}})
    for k in range(3):
        if not writer.part_done(part_name(k)):
            writer.write_part(part_name(k), tiny_scenes(2, offset=2 * k))
    writer.finalize()
    """
)


def test_killed_writer_leaves_no_visible_half_part_and_rerun_is_identical(tmp_path):
    script = tmp_path / "writer.py"
    script.write_text(WRITER_SCRIPT.format(tests=str(Path(__file__).parent)))
    out = tmp_path / "ds"
    killed = subprocess.run([sys.executable, str(script), str(out), "crash"], check=False)
    assert killed.returncode == -signal.SIGKILL
    assert (out / "agents" / "part-00000.parquet").exists()
    assert not (out / "agents" / "part-00001.parquet").exists()  # only a hidden temporary was left
    assert list((out / "agents").glob(".part-00001*"))
    assert not (out / "manifest.json").exists()
    subprocess.run([sys.executable, str(script), str(out), "ok"], check=True)
    clean = tmp_path / "clean"
    subprocess.run([sys.executable, str(script), str(clean), "ok"], check=True)
    assert dataset_bytes(out) == dataset_bytes(clean)
    assert validate(out) == []
    assert not any(name.startswith(".") for name in os.listdir(out / "agents"))


def test_replacing_a_derived_table_is_atomic(tmp_path):
    path = write_tiny(tmp_path / "ds")
    parts = rmpdata.open(path).parts

    def signals(state: str, fail_at: int | None = None):
        for k, part in enumerate(parts):
            if k == fail_at:
                raise RuntimeError("interrupted")
            yield (
                part,
                pa.table(
                    {"scenario_id": [f"scene{2 * k:04d}"], "step": [0], "lane_id": ["7"], "state": [state]}
                ),
            )

    add_table(path, "signals", signals("go"))
    before = (path / "manifest.json").read_bytes()
    with pytest.raises(RuntimeError):
        add_table(path, "signals", signals("stop", fail_at=1))
    assert (path / "manifest.json").read_bytes() == before  # the old table is still whole and valid
    assert validate(path) == []
    assert rmpdata.open(path).signals.collect()["state"].to_list() == ["go", "go"]
    add_table(path, "signals", signals("stop"))
    assert rmpdata.open(path).signals.collect()["state"].to_list() == ["stop", "stop"]
    assert sorted(p.name for p in (path / "signals").iterdir()) == [
        "part-00000.1.parquet",
        "part-00001.1.parquet",
    ]
    add_table(path, "signals", signals("caution"))
    assert sorted(p.name for p in (path / "signals").iterdir()) == [
        "part-00000.parquet",
        "part-00001.parquet",
    ]
    assert validate(path) == []


def test_rerunning_a_stage_keeps_derived_tables_while_its_parts_are_unchanged(tmp_path):
    path = write_tiny(tmp_path / "ds")
    parts = rmpdata.open(path).parts
    one_signal = pa.table({"scenario_id": ["scene0000"], "step": [0], "lane_id": ["7"], "state": ["go"]})
    empty = one_signal.slice(0, 0)
    add_table(path, "signals", [(parts[0], one_signal), (parts[1], empty)], config={"k": 1})
    before = (path / "manifest.json").read_bytes()
    write_tiny(path)  # the same stage again: every part is kept, so the derived table still holds
    assert (path / "manifest.json").read_bytes() == before
    writer = DatasetWriter(path, source="synthetic", stage="test", config={"parts": 2})
    writer.write_part(parts[1], tiny_scenes(3, offset=2))  # a part changed: the derived table is stale
    manifest = writer.finalize()
    assert "signals" not in manifest["tables"] and "derived" not in manifest
    assert validate(path) == []


def test_streamed_parts_write_one_row_group_per_batch_and_fail_cleanly(tmp_path):
    from rmpdata.testing.factories import build_streamed_part

    tasks = [
        PartTask("part-00000", ("a",), options={"batches": 3}),
        PartTask("part-00001", ("b",), options={"batches": 3, "fail_after": 2}),
    ]
    summary = run_stage(tasks, build_streamed_part, tmp_path / "ds", source="synthetic", stage="t")
    assert not summary.ok and summary.failures[0]["record"] == 2
    out = tmp_path / "ds"
    assert pq.ParquetFile(out / "agents" / "part-00000.parquet").num_row_groups == 3
    assert rmpdata.open(out).agents.collect().height == 3 * 15
    assert [d["scenario_id"] for d in summary.manifest["drops"]] == ["scene0000", "scene0001", "scene0002"]
    assert not list(out.rglob("part-00001*")) and not list(out.rglob(".*tmp*"))
    streamed = rmpdata.open(out).read_part("part-00000")
    whole = tiny_scenes(3)
    assert streamed["agents"].equals(whole["agents"]) and streamed["map"].equals(whole["map"])


def test_overwrite_never_deletes_a_directory_that_is_not_a_dataset(tmp_path):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "holiday.jpg").write_bytes(b"precious")
    with pytest.raises(RmpdataError, match="not an rmpdata dataset"):
        DatasetWriter(tmp_path / "photos", source="synthetic", stage="test", overwrite=True)
    assert (tmp_path / "photos" / "holiday.jpg").read_bytes() == b"precious"
    path = write_tiny(tmp_path / "ds")
    DatasetWriter(path, source="synthetic", stage="test", config={"other": 1}, overwrite=True).finalize()
    assert not (path / "agents").exists()
