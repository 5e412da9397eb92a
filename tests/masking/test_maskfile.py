"""Mask files: export -> apply rebuilds the identical split; a different parent is refused."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from masking_helpers import imperfect_validity, make_tables, tampered_copy, write_dataset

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

    def move_one_point(table: pa.Table) -> pa.Table:
        x = table.column("x").to_pylist()
        x[5] = (x[5] or 0.0) + 0.001
        return table.set_column(table.schema.get_field_index("x"), "x", pa.array(x, pa.float64()))

    other = tampered_copy(parent, tmp_path / "other", "part-00001", move_one_point)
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


def test_large_position_and_heading_noise_round_trip(tmp_path):
    # Position noise beyond 2**31 quanta (2 km) and heading noise beyond pi used to give a mask file
    # that could not rebuild its split (int32 overflow; heading wrapped past +-pi).
    parent = write_dataset(
        tmp_path / "parent", make_tables(12, tracks=6, num_steps=STEPS, current_step=CURRENT, seed=2)
    )
    pipeline = {
        "generators": [
            {
                "name": "noise",
                "kind": "random_walk",
                "correlation": 1.0,
                "position_std": 900.0,
                "heading_std": 3.0,
                "velocity_std": 0.0,
            }
        ]
    }
    split = mask_dataset(parent, tmp_path / "split", config=pipeline, seed=3, progress=False)
    assert split.realised["noise_rms"]["x"] > 2048.0, "the noise should exceed what int32 quanta hold"
    agents = open_dataset(split.path).read_part("part-00000")["agents"]
    heading = agents.column("heading").to_numpy(zero_copy_only=False)
    gt_heading = agents.column("gt_heading").to_numpy(zero_copy_only=False)
    assert np.nanmax(np.abs(np.mod(heading - gt_heading + np.pi, 2 * np.pi) - np.pi)) > 2.0
    mask_file = tmp_path / "m.parquet"
    export_mask(split.path, mask_file)
    assert pq.read_schema(mask_file).field("noise_x").type == pa.list_(pa.int64())
    rebuilt = apply_mask(mask_file, parent, tmp_path / "rebuilt", progress=False)
    assert rebuilt.ok
    assert open_dataset(rebuilt.path).read_part("part-00000")["agents"].equals(agents)


def test_export_refuses_noise_it_cannot_record(made, tmp_path):
    _, split, _, _ = made

    def off_the_quantum(table: pa.Table) -> pa.Table:
        valid = table.column("valid").to_numpy(zero_copy_only=False)
        steps = table.column("step").to_numpy()
        row = int(np.flatnonzero(valid & (steps <= CURRENT))[0])
        x = table.column("x").to_numpy(zero_copy_only=False).copy()
        x[row] += 0.3e-6  # less than one 2**-20 m quantum: not a noise the mask stage could have added
        return table.set_column(
            table.schema.get_field_index("x"), "x", pa.array(x, pa.float64(), mask=~valid)
        )

    tampered = tampered_copy(split, tmp_path / "tampered", "part-00000", off_the_quantum)
    out = tmp_path / "m.parquet"
    with pytest.raises(RmpdataError, match=r"part part-00000, scenario .* x noise .* refusing to export"):
        export_mask(tampered, out, parent=open_dataset(split).manifest["parent"]["path"])
    assert not out.exists()


def test_rows_without_noise_keep_their_bytes_and_round_trip(tmp_path):
    # Headings stored as float32(pi) (just above pi, as converted data has them) on rows that get no
    # noise must stay as they are; before, every history heading of a noised batch was re-wrapped to
    # -pi, and when every noised step was then masked the mask file could not rebuild the split.
    tables = make_tables(6, tracks=6, num_steps=STEPS, current_step=CURRENT, seed=5)
    agents = tables["agents"]
    heading = np.full(agents.num_rows, np.float32(np.pi), dtype=np.float32)
    agents = agents.set_column(
        agents.schema.get_field_index("heading"), agents.schema.field("heading"), pa.array(heading)
    )
    parent = write_dataset(tmp_path / "parent", {**tables, "agents": agents})
    pipeline = {
        "generators": [
            {
                "name": "noise",
                "agents": "targets",
                "heading_std": 0.1,
                "position_std": 0.0,
                "velocity_std": 0.0,
            },
            {"name": "random_steps", "agents": "targets", "ratio": 1.0, "keep_current": False},
        ]
    }
    split = mask_dataset(parent, tmp_path / "split", config=pipeline, seed=1, progress=False)
    observed = open_dataset(split.path).read_part("part-00000")["agents"]
    valid = observed.column("valid").to_numpy(zero_copy_only=False)
    got = observed.column("heading").to_numpy(zero_copy_only=False)[valid]
    assert valid.any() and np.all(got == np.float32(np.pi))
    mask_file = tmp_path / "m.parquet"
    export_mask(split.path, mask_file)
    rebuilt = apply_mask(mask_file, parent, tmp_path / "rebuilt", progress=False)
    assert rebuilt.ok
    assert open_dataset(rebuilt.path).read_part("part-00000")["agents"].equals(observed)


def test_export_after_a_derived_table_is_added_to_the_parent(tmp_path):
    # `rmpdata relative PARENT` rewrites the parent's manifest (new table) but none of the tables a
    # split is made from; export used to refuse that parent as "not the dataset the split was made from".
    from rmpdata.features.relative import compute_relative_motion

    parent = write_dataset(
        tmp_path / "parent", make_tables(8, tracks=6, num_steps=STEPS, current_step=CURRENT, seed=6), parts=2
    )
    split = mask_dataset(parent, tmp_path / "split", config=PIPELINE, seed=2, progress=False)
    compute_relative_motion(parent, k=4, progress=False)
    assert open_dataset(parent).has_table("relative_motion")
    mask_file = tmp_path / "m.parquet"
    export_mask(split.path, mask_file)
    rebuilt = apply_mask(mask_file, parent, tmp_path / "rebuilt", progress=False)
    assert rebuilt.ok
    for part in open_dataset(split.path).parts:
        assert (
            open_dataset(rebuilt.path)
            .read_part(part)["agents"]
            .equals(open_dataset(split.path).read_part(part)["agents"])
        )
    # The rebuilt split records its own parent's files, so it can be exported from there in turn.
    export_mask(rebuilt.path, tmp_path / "again.parquet")
    # A parent whose agents changed is still refused.
    agents_file = parent / "agents" / "part-00000.parquet"
    table = pq.read_table(agents_file)
    pq.write_table(table.slice(0, table.num_rows), agents_file, compression="snappy")
    manifest = json.loads((parent / "manifest.json").read_text())
    manifest["parts"][0]["files"]["agents"]["sha256"] = "0" * 64
    (parent / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(RmpdataError, match="not the dataset"):
        export_mask(split.path, tmp_path / "never.parquet")


def test_null_states_on_valid_rows_export_and_round_trip(tmp_path):
    # A source may lack a state on a valid row (a velocity it cannot derive): it stays null, and the
    # export check must not take null == null for a noise it cannot record.
    tables = make_tables(4, tracks=6, num_steps=STEPS, current_step=CURRENT, seed=8)
    agents = tables["agents"]
    vx = agents.column("vx").to_numpy(zero_copy_only=False).copy()
    steps = agents.column("step").to_numpy()
    missing = steps == 0
    vx[missing] = np.nan
    agents = agents.set_column(
        agents.schema.get_field_index("vx"),
        agents.schema.field("vx"),
        pa.array(vx, pa.float32(), mask=missing),
    )
    parent = write_dataset(tmp_path / "parent", {**tables, "agents": agents})
    pipeline = {"generators": [{"name": "noise", "velocity_std": 0.5, "position_std": 0.1}]}
    split = mask_dataset(
        parent, tmp_path / "split", config=pipeline, seed=4, progress=False, validate_parent=False
    )
    observed = open_dataset(split.path).read_part("part-00000")["agents"]
    assert observed.column("vx").null_count == int(missing.sum())
    mask_file = tmp_path / "m.parquet"
    export_mask(split.path, mask_file)
    rebuilt = apply_mask(mask_file, parent, tmp_path / "rebuilt", progress=False)
    assert rebuilt.ok and open_dataset(rebuilt.path).read_part("part-00000")["agents"].equals(observed)
