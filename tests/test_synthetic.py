"""Tests of the procedural scene generator (rmpdata.synthetic)."""

from __future__ import annotations

import pyarrow as pa
import pytest

from rmpdata import schema
from rmpdata.synthetic import generate_scene, generate_scenes, scenario_id_for


@pytest.fixture(scope="module")
def scenes() -> dict[str, pa.Table]:
    return generate_scenes(6, seed=7)


def test_deterministic_by_seed(scenes: dict[str, pa.Table]) -> None:
    again = generate_scenes(6, seed=7)
    for name, table in scenes.items():
        assert table.equals(again[name]), name
    other = generate_scenes(1, seed=8)
    assert not other["agents"].equals(generate_scenes(1, seed=7)["agents"])


def test_chunked_generation_equals_one_call(scenes: dict[str, pa.Table]) -> None:
    parts = [generate_scenes(2, seed=7, start_index=0), generate_scenes(3, seed=7, start_index=2)]
    single = generate_scene(5, seed=7)
    for name in scenes:
        joined = pa.concat_tables([p[name] for p in parts] + [single[name]])
        assert joined.equals(scenes[name]), name


def test_schema_conformance(scenes: dict[str, pa.Table]) -> None:
    for name, table in scenes.items():
        assert table.schema.equals(schema.schema_for(name)), name
    ids = scenes["scenarios"].column("scenario_id").to_pylist()
    assert ids == [scenario_id_for(7, i) for i in range(6)]
    assert all(len(i) == 16 and int(i, 16) >= 0 for i in ids)
