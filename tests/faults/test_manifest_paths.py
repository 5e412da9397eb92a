"""Issue 17, item 1: part names and file paths read from a manifest never leave the dataset."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from masking_helpers import make_tables, write_dataset

import rmpdata
from rmpdata.cli import main
from rmpdata.dataset import DatasetWriter, add_table, dataset_file
from rmpdata.dataset.validate import validate
from rmpdata.errors import RmpdataError


def _dataset(tmp_path: Path) -> Path:
    return write_dataset(tmp_path / "ds", make_tables(2, tracks=3, num_steps=12, current_step=5))


def _rename_part(ds: Path, new: str) -> None:
    manifest_path = ds / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["parts"][0]["part"] = new
    manifest_path.write_text(json.dumps(manifest))


def _set_path(ds: Path, table: str, new: str) -> None:
    manifest_path = ds / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["parts"][0]["files"][table]["path"] = new
    manifest_path.write_text(json.dumps(manifest))


def _files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


def test_a_traversing_part_name_is_reported_by_validate_and_refused_by_every_stage(tmp_path, capsys):
    ds = _dataset(tmp_path)
    _rename_part(ds, "../../../escape")
    problems = validate(ds, raise_on_error=False)
    assert any("'../../../escape' is not a part name rmpdata writes" in p for p in problems)
    with pytest.raises(RmpdataError, match="not a part name"):
        rmpdata.open(ds)
    before = _files_under(tmp_path)
    out = tmp_path / "a" / "b" / "split"
    assert main(["mask", str(ds), "-o", str(out), "--preset", "rmp70", "--no-validate", "--quiet"]) == 1
    assert "not a part name rmpdata writes" in capsys.readouterr().err
    assert main(["relative", str(ds), "--quiet"]) == 1
    assert "not a part name rmpdata writes" in capsys.readouterr().err
    assert not (tmp_path / "a" / "escape.parquet").exists()
    assert _files_under(tmp_path) - before == set()  # nothing written anywhere (an empty out dir at most)


@pytest.mark.parametrize(
    "bad", ["../outside/x.parquet", "/etc/passwd", "agents/../../x.parquet", "map/part-00000.parquet"]
)
def test_a_file_path_outside_the_dataset_is_never_read(tmp_path, bad):
    ds = _dataset(tmp_path)
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "x.parquet").write_bytes((ds / "agents" / "part-00000.parquet").read_bytes())
    _set_path(ds, "agents", bad)
    problems = validate(ds, raise_on_error=False)
    assert any(f"file path {bad!r}" in p for p in problems), problems
    with pytest.raises(RmpdataError, match="file path"):
        rmpdata.open(ds)


def test_a_symbolic_link_out_of_the_dataset_is_refused(tmp_path):
    ds = _dataset(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    (ds / "agents").rename(elsewhere)
    (ds / "agents").symlink_to(elsewhere)
    with pytest.raises(RmpdataError, match="outside the dataset"):
        dataset_file(ds, "agents/part-00000.parquet", table="agents", part="part-00000")
    assert any("outside the dataset" in p for p in validate(ds, raise_on_error=False))


def test_a_writer_never_resumes_from_a_hostile_manifest_or_part_record(tmp_path):
    ds = _dataset(tmp_path)
    _rename_part(ds, "../escape")
    with pytest.raises(RmpdataError, match="refusing to resume"):
        DatasetWriter(ds, source="synthetic", stage="synthetic", config={"test": True})
    # A stray part record naming another directory is dropped (the part is redone), never used.
    out = tmp_path / "fresh"
    (out / "_parts").mkdir(parents=True)
    (out / "_parts" / "part-00000.json").write_text(
        json.dumps(
            {"part": "../x", "files": {"agents": {"path": "../../x.parquet", "bytes": 1, "sha256": ""}}}
        )
    )
    writer = DatasetWriter(out, source="synthetic", stage="synthetic", config={})
    assert writer.record("../x") is None and not (out / "_parts" / "part-00000.json").exists()
    writer.close()
    with pytest.raises(RmpdataError, match="not a table name"):
        add_table(_dataset(tmp_path / "other"), "../up", [])
