"""Datasets on object storage: the same files as on disk, through a real S3 API served locally (moto)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import polars as pl
import pyarrow as pa
import pytest
from sample_data import sample_path

import rmpdata
from rmpdata.dataset import read_parquet, write_table_stream
from rmpdata.errors import RmpdataError
from rmpdata.storage import ObjectPath, as_path, polars_source
from rmpdata.synthetic import SceneConfig, generate_scene, write_synthetic_dataset

pytestmark = pytest.mark.s3


def _local_files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _remote_files(uri: str, keys: list[str]) -> dict[str, bytes]:
    root = as_path(uri)
    return {key: (root / key).read_bytes() for key in keys}


def test_uri_names_and_joins_like_a_path():
    path = as_path("s3://bucket/data/set?endpoint_override=localhost%3A9000")
    assert isinstance(path, ObjectPath)
    child = path / "agents" / "part-00000.parquet"
    assert child.uri == "s3://bucket/data/set/agents/part-00000.parquet"
    assert child.fs_path == "bucket/data/set/agents/part-00000.parquet"
    assert str(child).endswith("?endpoint_override=localhost%3A9000")  # the child reaches the same server
    assert child.name == "part-00000.parquet" and child.suffix == ".parquet" and child.stem == "part-00000"
    assert child.parent.parent == path and path in child.parents
    assert polars_source(child)[1] == {"aws_endpoint_url": "https://localhost:9000"}
    assert as_path("file:///tmp/x") == Path("/tmp/x") and as_path("relative/dir") == Path("relative/dir")


def test_synthetic_dataset_on_s3_is_byte_identical_and_opens_with_polars(tmp_path, s3_server):
    config = SceneConfig.womd()
    local = write_synthetic_dataset(tmp_path / "local", 6, seed=3, config=config, scenes_per_part=2)
    uri = s3_server.uri("synthetic")
    remote = write_synthetic_dataset(uri, 6, seed=3, config=config, scenes_per_part=2)
    assert remote.ok and remote.parts_written == 3

    keys = s3_server.keys(uri)
    assert not [k for k in keys if k.startswith("_parts") or ".tmp-" in k]  # committed, nothing left over
    assert _remote_files(uri, keys) == _local_files(local.path)

    dataset = rmpdata.open(uri)
    assert dataset.num_scenarios == 6 and dataset.parts == ["part-00000", "part-00001", "part-00002"]
    rows = dataset.agents.filter(pl.col("valid")).select(pl.len()).collect().item()
    assert rows == rmpdata.open(local.path).agents.filter(pl.col("valid")).select(pl.len()).collect().item()
    part = dataset.read_part("part-00001", ["scenarios"])["scenarios"]
    assert part.num_rows == 2


def test_resume_on_s3_keeps_finished_parts_and_redoes_a_damaged_one(s3_server):
    uri = s3_server.uri("resume")
    first = write_synthetic_dataset(uri, 6, seed=1, scenes_per_part=2)
    manifest = as_path(uri) / "manifest.json"
    before = manifest.read_bytes()
    again = write_synthetic_dataset(uri, 6, seed=1, scenes_per_part=2)
    assert (again.parts_written, again.parts_kept) == (0, 3)
    damaged = as_path(uri) / first.manifest["parts"][1]["files"]["agents"]["path"]
    damaged.write_bytes(b"not parquet")
    redone = write_synthetic_dataset(uri, 6, seed=1, scenes_per_part=2)
    assert (redone.parts_written, redone.parts_kept) == (1, 2)
    assert manifest.read_bytes() == before


def test_an_interrupted_stream_leaves_no_key_on_s3(s3_server):
    uri = s3_server.uri("torn")

    def batches():
        yield {"scenarios": _scenarios(0)}
        raise RuntimeError("producer died")

    with pytest.raises(RuntimeError, match="producer died"):
        write_table_stream(uri, "part-00000", batches())
    assert s3_server.keys(uri) == []


def test_a_streamed_part_on_s3_records_the_uploaded_bytes(s3_server):
    uri = s3_server.uri("stream")
    files = write_table_stream(
        uri, "part-00000", [{"scenarios": _scenarios(0)}, {"scenarios": _scenarios(1)}]
    )
    stored = (as_path(uri) / files["scenarios"]["path"]).read_bytes()
    assert files["scenarios"]["bytes"] == len(stored)
    assert files["scenarios"]["sha256"] == hashlib.sha256(stored).hexdigest()
    assert read_parquet(as_path(uri) / files["scenarios"]["path"]).num_rows == 2


def test_opening_a_missing_s3_dataset_is_a_clear_error(s3_server):
    uri = s3_server.uri("nothing")
    with pytest.raises(RmpdataError, match="not a dataset directory"):
        rmpdata.open(uri)
    (as_path(uri) / "manifest.json").write_bytes(json.dumps({"format": "other"}).encode())
    with pytest.raises(RmpdataError, match="not an rmpdata dataset"):
        rmpdata.open(uri)


def _scenarios(index: int) -> pa.Table:
    return generate_scene(index, seed=5)["scenarios"]


def test_womd_shards_on_s3_convert_to_the_same_parts(tmp_path, shared_data, s3_server):
    from rmpdata.converters import convert
    from rmpdata.converters.womd import tfrecord

    sample = sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord")
    shards = s3_server.uri("womd-input")
    (record,) = tfrecord.read_records(sample)
    for k in range(2):
        (as_path(shards) / f"training.tfrecord-{k:05d}-of-00002").write_bytes(
            tfrecord.encode_record(record.data) * (k + 1)
        )
    local_dir = tmp_path / "input"
    local_dir.mkdir()
    for k in range(2):
        (local_dir / f"training.tfrecord-{k:05d}-of-00002").write_bytes(
            (as_path(shards) / f"training.tfrecord-{k:05d}-of-00002").read_bytes()
        )

    from_local = convert("womd", [str(local_dir)], str(tmp_path / "a"), progress=False)
    from_s3 = convert("womd", [shards + "/training.tfrecord-*"], str(tmp_path / "b"), progress=False)
    from_prefix = convert("womd", [shards], s3_server.uri("womd-out"), progress=False)
    assert from_local.ok and from_s3.ok and from_prefix.ok
    assert from_s3.manifest["parts"][1]["inputs"] == [shards + "/training.tfrecord-00001-of-00002"]
    files = _local_files(from_local.path)
    assert {k: v for k, v in _local_files(from_s3.path).items() if k.endswith(".parquet")} == {
        k: v for k, v in files.items() if k.endswith(".parquet")
    }
    remote = _remote_files(str(from_prefix.path), s3_server.keys(str(from_prefix.path)))
    assert {k: v for k, v in remote.items() if k.endswith(".parquet")} == {
        k: v for k, v in files.items() if k.endswith(".parquet")
    }
    assert rmpdata.open(str(from_prefix.path)).num_scenarios == 3


def test_a_missing_s3_input_is_a_clear_error(s3_server):
    from rmpdata.converters.womd import tfrecord
    from rmpdata.errors import InputError

    with pytest.raises(InputError, match="glob matches no files"):
        tfrecord.expand_inputs([s3_server.uri("none") + "/*.tfrecord"])
    with pytest.raises(InputError, match="no such file or directory"):
        tfrecord.expand_inputs([s3_server.uri("none")])


def test_an_av2_scenario_folder_on_s3_converts_like_the_local_one(tmp_path, shared_data, s3_server):
    from rmpdata.converters import convert

    folder = sample_path(shared_data, "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151")
    uri = s3_server.uri("av2/scenarios")
    for file in folder.iterdir():
        (as_path(uri) / folder.name / file.name).write_bytes(file.read_bytes())
    local = convert("av2", [str(folder)], str(tmp_path / "local"), progress=False)
    remote = convert("av2", [uri], str(tmp_path / "remote"), progress=False)
    globbed = convert("av2", [uri + "/*/scenario_*.parquet"], str(tmp_path / "globbed"), progress=False)
    assert local.ok and remote.ok and globbed.ok
    parquet = {k: v for k, v in _local_files(local.path).items() if k.endswith(".parquet")}
    for other in (remote, globbed):
        assert {k: v for k, v in _local_files(other.path).items() if k.endswith(".parquet")} == parquet
    assert remote.manifest["parts"][0]["inputs"][0].startswith(uri)


def test_av1_csvs_on_s3_are_refused_before_any_work(tmp_path, s3_server):
    from rmpdata.converters import convert
    from rmpdata.errors import InputError

    uri = s3_server.uri("av1")
    (as_path(uri) / "1.csv").write_bytes(b"TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n")
    with pytest.raises(InputError, match="not supported yet") as caught:
        convert("av1", [uri], str(tmp_path / "out"), progress=False)
    assert caught.value.file == uri + "/1.csv"
    assert not (tmp_path / "out").exists()
