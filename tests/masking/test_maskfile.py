"""Mask files: export -> apply rebuilds the identical split; a different parent is refused."""

from __future__ import annotations

import json
import shutil

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from masking_helpers import imperfect_validity, make_tables, write_dataset

from rmpdata.dataset import open_dataset
from rmpdata.errors import RmpdataError
from rmpdata.masking import apply_mask, export_mask, mask_dataset
from rmpdata.masking.maskfile import METADATA_KEY, content_digest, read_mask_metadata

STEPS, CURRENT = 20, 10
PIPELINE = {
    "name": "all-kinds",
    "generators": [
        {"name": "truncate", "agents": "targets", "length": {"uniform": [2, 11]}},
        {
            "name": "occlusion",
            "gap_count": {"values": [0, 1], "weights": [0.5, 0.5]},
            "gap_length": {"uniform": [1, 3]},
        },
        {"name": "id_switch", "probability": 0.3},
        {"name": "random_steps", "ratio": 0.1},
        {"name": "noise", "kind": "random_walk", "position_std": 0.3, "heading_std": 0.5},
        {"name": "noise", "kind": "gaussian", "velocity_std": 2.0, "agents": "non_targets"},
    ],
}


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = tmp_path_factory.mktemp("share")
    valid = imperfect_validity(60 * 8, STEPS, CURRENT, seed=4)
    parent = write_dataset(
        root / "parent",
        make_tables(60, tracks=8, num_steps=STEPS, current_step=CURRENT, valid=valid, seed=4),
        parts=2,
    )
    split = root / "split"
    mask_dataset(parent, split, config=PIPELINE, seed=11, progress=False)
    mask_file = root / "split.mask.parquet"
    summary = export_mask(split, mask_file)
    return parent, split, mask_file, summary


def test_export_then_apply_reproduces_the_split_exactly(made, tmp_path):
    parent, split, mask_file, summary = made
    assert summary.tracks > 0
    # The recipient has their own copy of the parent, somewhere else.
    copy = tmp_path / "their-copy"
    shutil.copytree(parent, copy)
    rebuilt = apply_mask(mask_file, copy, tmp_path / "rebuilt", workers=2, progress=False)
    assert rebuilt.ok
    original, again = open_dataset(split), open_dataset(rebuilt.path)
    for part in original.parts:
        a = original.read_part(part)
        b = again.read_part(part)
        assert set(a) == set(b)
        for name in a:
            assert a[name].equals(b[name]), (part, name)
        assert content_digest(a["agents"]) == content_digest(b["agents"])
    file_hashes = [r["files"]["agents"]["sha256"] for r in original.manifest["parts"]]
    assert file_hashes == [r["files"]["agents"]["sha256"] for r in again.manifest["parts"]]
    assert original.manifest["masking"]["realised"] == again.manifest["masking"]["realised"]
    assert original.manifest["config"] == again.manifest["config"]


def test_mask_file_is_plain_parquet_without_data(made):
    _, split, mask_file, summary = made
    table = pq.read_table(mask_file)
    assert "x" not in table.column_names and "gt_x" not in table.column_names
    assert summary.bytes < sum(f.stat().st_size for f in open_dataset(split).files("agents")) / 5
    metadata = json.loads(table.schema.metadata[METADATA_KEY])
    assert metadata["config"]["seed"] == 11
    assert metadata["config"]["pipeline"]["name"] == "all-kinds"
    assert set(metadata["parent"]["content_sha256"]["part-00000"]) == {"scenarios", "agents", "map"}
    assert read_mask_metadata(mask_file)["format"] == "rmpdata-mask"
    assert table.column("switch_step").null_count < table.num_rows, "id switches are recorded"


def test_apply_onto_a_different_parent_is_refused(made, tmp_path):
    parent, _, mask_file, _ = made
    other = tmp_path / "other"
    shutil.copytree(parent, other)
    agents_file = other / "agents" / "part-00001.parquet"
    table = pq.read_table(agents_file)
    x = table.column("x").to_pylist()
    x[5] = (x[5] or 0.0) + 0.001
    table = table.set_column(table.schema.get_field_index("x"), "x", pa.array(x, pa.float64()))
    pq.write_table(table, agents_file)
    with pytest.raises(RmpdataError, match=r"not the split's parent: agents/part-00001 content differs"):
        apply_mask(mask_file, other, tmp_path / "never", progress=False)
    assert not (tmp_path / "never").exists()
    fewer = tmp_path / "fewer"
    write_dataset(fewer, make_tables(10, tracks=8, num_steps=STEPS, current_step=CURRENT, seed=4), parts=1)
    with pytest.raises(RmpdataError, match="not the split's parent"):
        apply_mask(mask_file, fewer, tmp_path / "never", progress=False)


def test_export_refuses_a_plain_dataset_and_a_changed_parent(made, tmp_path):
    parent, split, _, _ = made
    with pytest.raises(RmpdataError, match="not a masking split"):
        export_mask(parent, tmp_path / "m.parquet")
    fake_parent = tmp_path / "fake"
    write_dataset(
        fake_parent, make_tables(60, tracks=8, num_steps=STEPS, current_step=CURRENT, seed=9), parts=2
    )
    with pytest.raises(RmpdataError, match="not the dataset"):
        export_mask(split, tmp_path / "m.parquet", parent=fake_parent)
    with pytest.raises(RmpdataError, match="not an rmpdata mask file|cannot read"):
        apply_mask(parent / "agents" / "part-00000.parquet", parent, tmp_path / "x", progress=False)
