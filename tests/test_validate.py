"""Each kind of corruption is caught with a message that names the table, file, scenario and column."""

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from rmpdata.dataset import sha256_file
from rmpdata.dataset.validate import validate
from rmpdata.errors import ValidationError
from rmpdata.testing.factories import tiny_scenes, write_scenes


@pytest.fixture()
def dataset(tmp_path) -> Path:
    return write_scenes(tmp_path / "ds", [tiny_scenes(2, offset=2 * k) for k in range(2)])


def rewrite(dataset: Path, table_name: str, part: str, table: pa.Table) -> None:
    """Replace a part file and make the manifest agree, so only the content is wrong."""
    path = dataset / table_name / f"{part}.parquet"
    pq.write_table(table, path)
    manifest = json.loads((dataset / "manifest.json").read_text())
    for record in manifest["parts"]:
        if record["part"] == part:
            info = record["files"][table_name]
            delta = table.num_rows - info["rows"]
            info.update(rows=table.num_rows, bytes=path.stat().st_size, sha256=sha256_file(path))
            manifest["counts"]["rows"][table_name] += delta
    (dataset / "manifest.json").write_text(json.dumps(manifest))


def agents_of(dataset: Path, part: str = "part-00001") -> pa.Table:
    return pq.read_table(dataset / "agents" / f"{part}.parquet")


def problems_of(dataset: Path) -> str:
    with pytest.raises(ValidationError) as info:
        validate(dataset)
    return "\n".join(info.value.problems)


def test_clean_dataset_is_valid(dataset):
    assert validate(dataset) == []


def test_wrong_type(dataset):
    agents = agents_of(dataset)
    agents = agents.set_column(agents.schema.get_field_index("x"), "x", agents.column("x").cast(pa.float32()))
    rewrite(dataset, "agents", "part-00001", agents)
    assert "agents/part-00001.parquet: table agents, column x: type float, expected double" in problems_of(
        dataset
    )


def test_missing_step(dataset):
    agents = agents_of(dataset)
    keep = pc.invert(pc.and_(pc.equal(agents["track_index"], 2), pc.equal(agents["step"], 3)))
    rewrite(dataset, "agents", "part-00001", agents.filter(keep))
    text = problems_of(dataset)
    assert (
        "agents/part-00001.parquet: table agents, scenario scene0002, column step: track_index 2 has 4 rows"
        in text
    )


def test_duplicate_key(dataset):
    agents = agents_of(dataset)
    rows = list(range(agents.num_rows))
    rows[3] = 2  # track 0 of scene0002 has step 2 twice and no step 3
    rewrite(dataset, "agents", "part-00001", agents.take(pa.array(rows)))
    text = problems_of(dataset)
    assert "scenario scene0002, column step: track_index 0 has step 2 at position 3" in text


def test_duplicate_track(dataset):
    agents = agents_of(dataset)
    track_index = pc.if_else(pc.equal(agents["track_index"], 1), 0, agents["track_index"]).cast(pa.int32())
    agents = agents.set_column(agents.schema.get_field_index("track_index"), "track_index", track_index)
    text = problems_of_after(dataset, agents)
    assert "scenario scene0002, column step: track_index 0 has 10 rows, expected 5" in text


def problems_of_after(dataset: Path, agents: pa.Table) -> str:
    rewrite(dataset, "agents", "part-00001", agents)
    return problems_of(dataset)


def test_unknown_scenario_key(dataset):
    map_table = pq.read_table(dataset / "map" / "part-00000.parquet")
    ids = pa.array(["scene0000"] * 4 + ["nowhere"] * 4)
    rewrite(dataset, "map", "part-00000", map_table.set_column(0, "scenario_id", ids))
    text = problems_of(dataset)
    assert "map/part-00000.parquet: table map, scenario nowhere, column scenario_id: not in this part" in text


def test_non_finite_valid_coordinate(dataset):
    agents = agents_of(dataset)
    x = agents.column("x").to_numpy(zero_copy_only=False).copy()
    x[7] = float("inf")
    agents = agents.set_column(agents.schema.get_field_index("x"), "x", pa.array(x))
    assert "scenario scene0002, column x: 1 valid row(s) with a non-finite value" in problems_of_after(
        dataset, agents
    )


def test_current_step_outside_the_scenario(dataset):
    scenarios = pq.read_table(dataset / "scenarios" / "part-00000.parquet")
    idx = scenarios.schema.get_field_index("current_step")
    rewrite(
        dataset,
        "scenarios",
        "part-00000",
        scenarios.set_column(idx, "current_step", pa.array([2, 5], pa.int32())),
    )
    assert (
        "scenarios/part-00000.parquet: scenario scene0001, column current_step: 5 not in 0..4"
        in problems_of(dataset)
    )


def test_manifest_mismatch(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    manifest["parts"][0]["files"]["map"]["sha256"] = "0" * 64
    manifest["counts"]["rows"]["agents"] += 1
    (dataset / "manifest.json").write_text(json.dumps(manifest))
    text = problems_of(dataset)
    assert "map/part-00000.parquet: table map: sha256 does not match the manifest" in text
    assert "manifest.json: counts.rows.agents is 61, parts sum to 60" in text


def test_truncated_part_file(dataset):
    path = dataset / "agents" / "part-00000.parquet"
    path.write_bytes(path.read_bytes()[:200])
    text = problems_of(dataset)
    assert "agents/part-00000.parquet: table agents: file has 200 bytes" in text
    assert "agents/part-00000.parquet: table agents: not a readable Parquet file" in text


def test_missing_manifest(tmp_path):
    assert "not a dataset directory" in validate(tmp_path, raise_on_error=False)[0]
