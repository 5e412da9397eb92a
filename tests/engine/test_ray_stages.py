"""Every stage on the session's Ray cluster writes the same bytes as locally, and survives faults.

Few tests on purpose (each runs several stages): they are part of the product, so CI runs them.
"""

from __future__ import annotations

import functools
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import polars as pl
import pytest
import ray_helpers
from sample_data import sample_path

import rmpdata
from rmpdata.converters import convert
from rmpdata.converters.womd import tfrecord
from rmpdata.engine.stage import PartTask, run_stage
from rmpdata.features.relative import compute_relative_motion
from rmpdata.masking import mask_dataset
from rmpdata.stats import make_report
from rmpdata.storage import as_path
from rmpdata.synthetic import write_synthetic_dataset
from rmpdata.synthetic.stage import _config_options, build_synthetic_part

pytestmark = pytest.mark.ray

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ray_engine(ray_cluster):
    ray_cluster.cloudpickle.register_pickle_by_value(ray_helpers)  # workers cannot import tests/
    return ray_cluster


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _remote_files(uri: str, keys: list[str]) -> dict[str, bytes]:
    return {key: (as_path(uri) / key).read_bytes() for key in keys}


def _womd_shards(folder: Path, sample: Path, counts: tuple[int, ...] = (1, 2)) -> Path:
    (record,) = tfrecord.read_records(sample)
    folder.mkdir(parents=True)
    for k, count in enumerate(counts):
        tfrecord.write_records(
            folder / f"training.tfrecord-{k:05d}-of-{len(counts):05d}", [record.data] * count
        )
    return folder


def test_convert_womd_av1_av2_on_ray_is_byte_identical(tmp_path, shared_data, ray_engine):
    womd = _womd_shards(tmp_path / "womd", sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord"))
    av1 = tmp_path / "av1"
    av1.mkdir()
    for csv in sorted(sample_path(shared_data, "av1").glob("*.csv"), key=lambda p: int(p.stem))[:45]:
        (av1 / csv.name).symlink_to(csv)
    av2 = sample_path(shared_data, "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151")
    cases = [("womd", womd, {}, 2), ("av1", av1, {"files_per_part": 15}, 3), ("av2", av2, {}, 1)]
    for source, inputs, options, parts in cases:
        local = convert(
            source, [str(inputs)], str(tmp_path / f"{source}-local"), options=options, progress=False
        )
        on_ray = convert(
            source,
            [str(inputs)],
            str(tmp_path / f"{source}-ray"),
            options=options,
            progress=False,
            engine="ray",
        )
        assert local.ok and on_ray.ok and len(on_ray.manifest["parts"]) == parts
        assert _files(on_ray.path) == _files(local.path), source


def test_mask_relative_and_stats_on_ray_match_local(tmp_path, ray_engine):
    dataset = write_synthetic_dataset(tmp_path / "data", 6, seed=2, scenes_per_part=2, progress=False).path
    local = mask_dataset(dataset, tmp_path / "split-local", preset="rmp70", seed=1, progress=False)
    on_ray = mask_dataset(
        dataset, tmp_path / "split-ray", preset="rmp70", seed=1, progress=False, engine="ray"
    )
    assert local.ok and on_ray.ok
    assert _files(on_ray.path) == _files(local.path)

    for name in ("rel-local", "rel-ray"):
        shutil.copytree(dataset, tmp_path / name)
    compute_relative_motion(tmp_path / "rel-local", k=16, progress=False)
    compute_relative_motion(tmp_path / "rel-ray", k=16, progress=False, engine="ray")
    assert _files(tmp_path / "rel-ray") == _files(tmp_path / "rel-local")
    assert rmpdata.open(tmp_path / "rel-ray").manifest["counts"]["rows"]["relative_motion"] > 0

    from rmpdata.subsets import shard

    sharded = shard(dataset, tmp_path / "shard-local", parts=2, progress=False)
    sharded_on_ray = shard(dataset, tmp_path / "shard-ray", parts=2, progress=False, engine="ray")
    assert sharded.ok and _files(sharded_on_ray.path) == _files(sharded.path)

    inputs, labels = [dataset, local.path], ["data", "split"]
    report_local = make_report(inputs, tmp_path / "report-local", labels=labels)
    report_ray = make_report(inputs, tmp_path / "report-ray", labels=labels, engine="ray")
    for name, path in report_local.tables.items():
        assert report_ray.tables[name].read_bytes() == path.read_bytes(), name


def _synthetic_tasks(num_parts: int) -> tuple[list[PartTask], dict]:
    config = rmpdata.synthetic.SceneConfig.womd()
    options = _config_options(config)
    tasks = [
        PartTask(
            part=f"part-{k:05d}",
            inputs=(f"synthetic:{k}",),
            size_bytes=1,
            options={"seed": 4, "start": 2 * k, "count": 2, "config": options},
        )
        for k in range(num_parts)
    ]
    return tasks, {"scene": options}


def test_a_worker_killed_mid_part_is_retried_and_the_output_is_identical(tmp_path, ray_engine):
    tasks, config = _synthetic_tasks(3)
    stage = {"source": "synthetic", "stage": "synthetic", "config": config, "progress": False, "unit": "part"}
    local = run_stage(tasks, build_synthetic_part, tmp_path / "local", **stage)
    killer = threading.Thread(target=ray_helpers.kill_when_marked, args=(tmp_path / "pid-part-00001",))
    killer.start()
    build = functools.partial(ray_helpers.die_once_then_build, str(tmp_path))
    on_ray = run_stage(tasks, build, tmp_path / "ray", engine="ray", **stage)
    killer.join()
    assert (tmp_path / "pid-part-00001").is_file()  # the worker really was killed mid-part
    assert on_ray.ok and on_ray.parts_written == 3
    assert _files(on_ray.path) == _files(local.path)


def test_a_corrupt_input_is_recorded_like_locally(tmp_path, shared_data, ray_engine):
    shards = _womd_shards(tmp_path / "in", sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord"))
    bad = shards / "training.tfrecord-00001-of-00002"
    data = bytearray(bad.read_bytes())
    data[5000] ^= 0xFF  # inside the first record's payload: its data CRC no longer matches
    bad.write_bytes(bytes(data))
    local = convert("womd", [str(shards)], str(tmp_path / "local"), progress=False)
    on_ray = convert("womd", [str(shards)], str(tmp_path / "ray"), progress=False, engine="ray")
    assert not on_ray.ok and on_ray.failures == local.failures
    (failure,) = on_ray.failures
    assert failure["part"] == "part-00001" and "data CRC mismatch" in failure["message"]
    assert failure["file"] == str(bad) and failure["record"] == 0
    assert _files(on_ray.path) == _files(local.path)
    assert on_ray.manifest["complete"] is False


def test_s3_round_trip_on_ray(tmp_path, s3_server, ray_engine):
    from rmpdata.converters.womd.writer import write_womd_shards
    from rmpdata.synthetic import generate_scenes

    shards = tmp_path / "in"
    write_womd_shards(generate_scenes(3, seed=8), shards, num_shards=2)
    dataset_uri, split_uri = s3_server.uri("dataset"), s3_server.uri("split")
    converted = convert("womd", [str(shards)], dataset_uri, progress=False, engine="ray")
    split = mask_dataset(dataset_uri, split_uri, preset="rmp70", seed=3, progress=False, engine="ray")
    assert converted.ok and split.ok
    local_dataset = convert("womd", [str(shards)], str(tmp_path / "dataset"), progress=False)
    local_split = mask_dataset(local_dataset.path, tmp_path / "split", preset="rmp70", seed=3, progress=False)

    remote = rmpdata.open(split_uri)
    assert remote.is_split and remote.num_scenarios == 3
    observed = remote.agents.filter(pl.col("valid")).select(pl.len()).collect().item()
    local = rmpdata.open(local_split.path).agents.filter(pl.col("valid")).select(pl.len()).collect().item()
    assert observed == local > 0
    for uri, path in ((dataset_uri, local_dataset.path), (split_uri, local_split.path)):
        keys = s3_server.keys(uri)
        remote_parts = {k: v for k, v in _remote_files(uri, keys).items() if k.endswith(".parquet")}
        local_parts = {k: v for k, v in _files(path).items() if k.endswith(".parquet")}
        # one file per table for each of the 2 shards (the lane_graph table included)
        assert remote_parts == local_parts and len(remote_parts) == 2 * len(rmpdata.open(path).tables)

    # relative motion written into the split on S3 by Ray tasks; stats read both datasets from S3
    compute_relative_motion(split_uri, k=8, progress=False, engine="ray")
    compute_relative_motion(local_split.path, k=8, progress=False)
    remote_rel = {
        k: v for k, v in _remote_files(split_uri, s3_server.keys(split_uri)).items() if "relative" in k
    }
    assert remote_rel == {k: v for k, v in _files(local_split.path).items() if "relative" in k} != {}
    report = make_report([dataset_uri, split_uri], tmp_path / "report", labels=["d", "s"], engine="ray")
    local_report = make_report(
        [local_dataset.path, local_split.path], tmp_path / "report-local", labels=["d", "s"]
    )
    for name, path in local_report.tables.items():
        if name != "datasets":  # that table names where each dataset lives (s3:// vs a local path)
            assert report.tables[name].read_bytes() == path.read_bytes(), name
    assert pl.read_parquet(report.tables["datasets"])["path"].to_list() == [dataset_uri, split_uri]


def _cli(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rmpdata.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,  # guards against a hang; not a timing assertion
        env=env,
        cwd=REPO,
    )


def test_the_command_line_engine_options(tmp_path, ray_engine):
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    unreachable = _cli(
        "synthetic", "-o", str(tmp_path / "a"), "--engine", "ray", "--address", "127.0.0.1:9", env=env
    )
    assert unreachable.returncode == 1
    assert "cannot reach the Ray cluster at 127.0.0.1:9" in unreachable.stderr
    assert "Traceback" not in unreachable.stderr

    mixed = _cli("synthetic", "-o", str(tmp_path / "b"), "--address", "127.0.0.1:9", env=env)
    assert mixed.returncode == 2 and "--address is for --engine ray" in mixed.stderr

    no_ray = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; sys.modules['ray'] = None\n"
            "from rmpdata.cli.main import main\n"
            f"sys.exit(main(['synthetic', '-o', {str(tmp_path / 'c')!r}, '--engine', 'ray']))",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert no_ray.returncode == 1 and "pip install 'rmpdata[ray]'" in no_ray.stderr


def test_a_killed_driver_resumes_and_keeps_finished_parts(tmp_path, ray_engine):
    out = tmp_path / "out"
    address = ray_engine.get_runtime_context().gcs_address
    args = ["synthetic", "-o", str(out), "--scenes", "60", "--scenes-per-part", "2", "--quiet"]
    driver = subprocess.Popen(
        [sys.executable, "-m", "rmpdata.cli", *args, "--engine", "ray", "--address", address],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=REPO,
    )
    deadline = time.monotonic() + 120
    while driver.poll() is None and time.monotonic() < deadline:
        if len(list((out / "_parts").glob("part-*.json"))) >= 2:
            break
        time.sleep(0.02)
    driver.send_signal(signal.SIGKILL)
    driver.wait(timeout=30)
    finished = len(list((out / "_parts").glob("part-*.json")))
    assert finished >= 2 and not (out / "manifest.json").exists()  # killed mid-stage

    resumed = write_synthetic_dataset(out, 60, scenes_per_part=2, progress=False, engine="ray")
    assert resumed.ok and resumed.parts_kept >= finished and resumed.parts_kept + resumed.parts_written == 30
    fresh = write_synthetic_dataset(tmp_path / "fresh", 60, scenes_per_part=2, progress=False)
    assert _files(out) == _files(fresh.path)
