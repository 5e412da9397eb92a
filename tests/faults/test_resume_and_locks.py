"""Issue 17, items 2, 4 and 6: stale parts after inputs changed, one writer per output, no leaked temporaries."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pytest
from masking_helpers import make_tables, write_dataset

import rmpdata
from rmpdata.cli import main
from rmpdata.dataset import LOCK_NAME, DatasetWriter, OutputLock, add_table, part_name, remove_temporaries
from rmpdata.demo import write_womd_files
from rmpdata.engine.stage import PartTask, run_stage
from rmpdata.errors import OutputLockedError
from rmpdata.testing.factories import build_tiny_part, tiny_scenes


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _scenario_ids(path: Path) -> list[str]:
    return rmpdata.open(path).scenarios.collect()["scenario_id"].to_list()


@pytest.fixture(scope="module")
def womd_inputs(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("womd")
    a = write_womd_files(root / "a", num_scenes=2, seed=1)
    b = write_womd_files(root / "b", num_scenes=2, seed=2)
    return next(a.glob("*.tfrecord-*")), next(b.glob("*.tfrecord-*"))


def test_a_rerun_with_other_inputs_redoes_the_part(tmp_path, womd_inputs, capsys, caplog):
    a, b = womd_inputs
    out = tmp_path / "ds"
    assert main(["convert", "womd", str(a), "-o", str(out), "--quiet"]) == 0
    from_a = _scenario_ids(out)
    assert main(["convert", "womd", str(b), "-o", str(out), "--quiet"]) == 0
    printed = capsys.readouterr()
    assert "1 written, 0 kept" in printed.out
    assert f"rewriting part part-00000: it was made from {a}" in caplog.text
    fresh = tmp_path / "fresh"
    assert main(["convert", "womd", str(b), "-o", str(fresh), "--quiet"]) == 0
    assert _scenario_ids(out) == _scenario_ids(fresh) != from_a
    assert (out / "manifest.json").read_bytes().replace(b"/ds", b"/fresh") == (
        fresh / "manifest.json"
    ).read_bytes().replace(b"/ds", b"/fresh")


def test_an_input_repaired_in_place_redoes_the_part(tmp_path, womd_inputs, capsys, caplog):
    a, b = womd_inputs
    work = tmp_path / "in.tfrecord-00000-of-00001"
    work.write_bytes(a.read_bytes())
    out = tmp_path / "ds"
    assert main(["convert", "womd", str(work), "-o", str(out), "--quiet"]) == 0
    assert main(["convert", "womd", str(work), "-o", str(out), "--quiet"]) == 0
    assert "0 written, 1 kept" in capsys.readouterr().out
    work.write_bytes(b.read_bytes())  # the file is replaced in place under the same name
    assert main(["convert", "womd", str(work), "-o", str(out), "--quiet"]) == 0
    printed = capsys.readouterr()
    assert "1 written, 0 kept" in printed.out and f"its input {work} changed" in caplog.text
    record = rmpdata.open(out).manifest["parts"][0]
    assert record["input_files"][0]["bytes"] == work.stat().st_size
    assert _scenario_ids(out) == _scenario_ids(_convert_fresh(tmp_path, b))


def _convert_fresh(tmp_path: Path, path: Path) -> Path:
    out = tmp_path / "fresh"
    assert main(["convert", "womd", str(path), "-o", str(out), "--quiet"]) == 0
    return out


def test_fewer_inputs_leave_no_stale_part_files(tmp_path):
    tasks = [
        PartTask(part_name(k), (f"in{k}",), options={"offset": 2 * k, "num_scenes": 2}) for k in range(3)
    ]
    out = tmp_path / "ds"
    run_stage(tasks, build_tiny_part, out, source="synthetic", stage="t")
    run_stage(tasks[:1], build_tiny_part, out, source="synthetic", stage="t")
    assert sorted(p.name for p in (out / "agents").iterdir()) == ["part-00000.parquet"]


def test_a_second_writer_is_refused_with_the_holders_pid(tmp_path):
    first = DatasetWriter(tmp_path / "ds", source="synthetic", stage="t")
    with pytest.raises(
        OutputLockedError, match=rf"another rmpdata process \(pid {os.getpid()}\) is writing here"
    ):
        DatasetWriter(tmp_path / "ds", source="synthetic", stage="t")
    with pytest.raises(OutputLockedError):
        add_table(tmp_path / "ds", "signals", [])
    first.write_part(part_name(0), tiny_scenes(1))
    first.finalize()  # releases the lock and removes the lock file
    assert not (tmp_path / "ds" / LOCK_NAME).exists()
    DatasetWriter(tmp_path / "ds", source="synthetic", stage="t").close()


def test_a_lock_left_by_a_killed_process_does_not_block(tmp_path):
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / LOCK_NAME).write_text(f"{_dead_pid()}\n")  # flock went with the process
    with OutputLock(tmp_path / "ds") as lock:
        assert lock.held and (tmp_path / "ds" / LOCK_NAME).read_text() == f"{os.getpid()}\n"


def test_only_temporaries_of_dead_writers_are_removed(tmp_path):
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (tmp_path / "agents").mkdir()
        dead_tmp = tmp_path / "agents" / f".part-00000.parquet.tmp-{_dead_pid()}"
        live_tmp = tmp_path / "agents" / f".part-00001.parquet.tmp-{live.pid}"
        dead_tmp.write_bytes(b"x")
        live_tmp.write_bytes(b"y")
        assert remove_temporaries(tmp_path) == [dead_tmp]
        assert live_tmp.exists() and not dead_tmp.exists()
    finally:
        live.kill()
        live.wait()


def test_add_table_removes_temporaries_a_killed_run_left(tmp_path):
    ds = write_dataset(tmp_path / "ds", make_tables(2, tracks=3, num_steps=12, current_step=5))
    (ds / "signals").mkdir()
    leaked = ds / "signals" / f".part-00000.parquet.tmp-{_dead_pid()}"
    leaked.write_bytes(b"\0" * 1000)
    signals = pa.table({"scenario_id": ["s0-00000"], "step": [0], "lane_id": ["7"], "state": ["go"]})
    add_table(ds, "signals", [("part-00000", signals)])
    assert sorted(p.name for p in (ds / "signals").iterdir()) == ["part-00000.parquet"]


def test_stats_removes_report_folders_a_killed_run_left(tmp_path):
    ds = write_dataset(tmp_path / "ds", make_tables(2, tracks=3, num_steps=12, current_step=5))
    leaked = tmp_path / f".report.tmp-{_dead_pid()}"
    (leaked / "tables").mkdir(parents=True)
    assert main(["stats", str(ds), "-o", str(tmp_path / "report"), "--quiet", "--no-plots"]) == 0
    assert not leaked.exists() and (tmp_path / "report" / "report.md").is_file()
