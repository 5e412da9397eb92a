"""Issue 17, items 3 and 9: configs and mask files that would exhaust memory, or whose metadata is broken,
are refused with a clear error naming the file and field, under a capped address space, writing nothing."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from limits import assert_refused, run_limited
from masking_helpers import make_tables, write_dataset

from rmpdata.masking.maskfile import METADATA_KEY, export_mask
from rmpdata.masking.split import mask_dataset


@pytest.fixture(scope="module")
def shared(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("hostile")
    ds = write_dataset(root / "ds", make_tables(4, tracks=6, num_steps=20, current_step=10), parts=2)
    split = root / "split"
    mask_dataset(ds, split, preset="rmp70", seed=3, progress=False)
    mask = root / "split.mask.parquet"
    export_mask(split, mask, progress=False)
    return {"root": root, "ds": ds, "mask": mask}


BOMBS = {
    "uniform": ("length = { uniform = [1, 10000000000] }", "beyond the largest supported value"),
    "poisson-rate": ("length = { poisson = 1e12 }", "poisson rate"),
    "poisson-max": ("length = { poisson = 2, max = 10000000000 }", "poisson max"),
    "values": (
        "length = { values = [1, 10000000000], weights = [1, 1] }",
        "beyond the largest supported value",
    ),
}


@pytest.mark.parametrize("name", sorted(BOMBS))
def test_a_pipeline_that_would_allocate_gigabytes_is_refused(shared, tmp_path, name):
    line, needle = BOMBS[name]
    config = tmp_path / "bomb.toml"
    config.write_text(f'[[generators]]\nname = "truncate"\n{line}\n')
    out = tmp_path / "out"
    result = run_limited(["mask", str(shared["ds"]), "-o", str(out), "--config", str(config), "--quiet"])
    assert_refused(result, str(config), needle)
    assert not out.exists()


def test_a_level_progression_of_ten_billion_levels_is_refused(shared, tmp_path):
    out = tmp_path / "suite"
    args = ["splits", "make", str(shared["ds"]), "-o", str(out), "--family", "truncate"]
    assert_refused(run_limited([*args, "--levels", "1,...,1e10"]), "'1e10' is not a level")
    assert_refused(
        run_limited([*args, "--levels", "1,...,999999"]), "999,999 levels; a suite has at most 256"
    )
    assert_refused(run_limited([*args, "--levels", "1,nan"]), "is not a level")
    assert not out.exists()


def _rewrite(mask: Path, out: Path, *, rows: pa.Table | None = None, metadata: bytes | None = None) -> Path:
    table = pq.read_table(mask)
    meta = dict(table.schema.metadata)
    if metadata is not None:
        meta[METADATA_KEY] = metadata
    target = (rows if rows is not None else table).replace_schema_metadata(meta)
    pq.write_table(target, out, compression="zstd")
    return out


def test_a_small_mask_file_that_inflates_to_gigabytes_is_refused_unread(shared, tmp_path):
    table = pq.read_table(shared["mask"])
    one_row = table.slice(0, 1)
    batch = one_row.take(pa.array([0] * 1_000_000))
    bomb = tmp_path / "bomb.mask.parquet"
    with pq.ParquetWriter(bomb, table.schema, compression="zstd") as writer:
        for _ in range(20):  # 20 M copies of one row: a few hundred KiB on disk
            writer.write_table(batch)
    assert bomb.stat().st_size < 4 << 20
    out = tmp_path / "out"
    result = run_limited(["splits", "apply", str(bomb), str(shared["ds"]), "-o", str(out), "--quiet"])
    assert_refused(result, str(bomb), "20,000,000 rows", "refusing to read it")
    assert not out.exists()


def _metadata(shared) -> dict:
    return json.loads(pq.read_schema(shared["mask"]).metadata[METADATA_KEY])


def _broken(shared, tmp_path, change) -> Path:
    metadata = _metadata(shared)
    change(metadata)
    return _rewrite(shared["mask"], tmp_path / "broken.mask.parquet", metadata=json.dumps(metadata).encode())


METADATA_DEFECTS = {
    "no parent": (lambda m: m.pop("parent"), "field parent is missing"),
    "missing digest": (
        lambda m: m["split"]["agents_content_sha256"].pop("part-00001"),
        "field split.agents_content_sha256.part-00001 is missing",
    ),
    "bad digest": (
        lambda m: m["parent"]["content_sha256"]["part-00000"].update(agents="zz"),
        "field parent.content_sha256.part-00000.agents is not a sha256 digest",
    ),
    "seed not a number": (lambda m: m["config"].update(seed="abc"), "field config.seed must be a int"),
    "seed negative": (lambda m: m["config"].update(seed=-1), "config.seed must be in 0..2**63-1"),
    "traversing part": (lambda m: m.update(parts=["../x"]), "'../x' is not a part name"),
    "pipeline not a table": (
        lambda m: m["config"].update(pipeline=7),
        "field config.pipeline must be a dict",
    ),
}


@pytest.mark.parametrize("defect", sorted(METADATA_DEFECTS))
def test_a_mask_files_broken_metadata_names_the_file_and_field(shared, tmp_path, defect):
    change, needle = METADATA_DEFECTS[defect]
    broken = _broken(shared, tmp_path, change)
    out = tmp_path / "out"
    result = run_limited(["splits", "apply", str(broken), str(shared["ds"]), "-o", str(out), "--quiet"])
    assert_refused(result, str(broken), needle)
    assert not out.exists()


def test_mask_metadata_that_is_not_json_is_refused(shared, tmp_path):
    broken = _rewrite(shared["mask"], tmp_path / "garbled.mask.parquet", metadata=b"{not json")
    result = run_limited(
        ["splits", "apply", str(broken), str(shared["ds"]), "-o", str(tmp_path / "out"), "--quiet"]
    )
    assert_refused(result, str(broken), "metadata rmpdata.mask is not JSON")
    json_list = _rewrite(shared["mask"], tmp_path / "list.mask.parquet", metadata=b"[1, 2]")
    result = run_limited(
        ["splits", "apply", str(json_list), str(shared["ds"]), "-o", str(tmp_path / "o2"), "--quiet"]
    )
    assert_refused(result, "is not a JSON object")


def test_the_intact_mask_file_still_applies(shared, tmp_path):
    out = tmp_path / "out"
    result = run_limited(
        ["splits", "apply", str(shared["mask"]), str(shared["ds"]), "-o", str(out), "--quiet"]
    )
    assert result.returncode == 0, result.stderr
    assert (out / "manifest.json").is_file()
