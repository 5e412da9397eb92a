"""The lane_graph table in a dataset: validate's checks and report, older (schema 1.0) datasets still opening,
masking splits copying it, and ``rmpdata.lane_graph`` edge arrays."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from sample_data import sample_path
from test_validate import problems_of, rewrite

import rmpdata
from rmpdata.converters import convert
from rmpdata.dataset import schema, sha256_file
from rmpdata.dataset.validate import validate
from rmpdata.errors import RmpdataError

SAMPLE = "womd/motion_data_one_scenario.tfrecord"


@pytest.fixture()
def womd_dataset(shared_data: Path, tmp_path: Path) -> Path:
    out = tmp_path / "womd"
    convert("womd", [str(sample_path(shared_data, SAMPLE))], out, progress=False)
    return out


def _graph(dataset: Path) -> pa.Table:
    return pq.read_table(dataset / "lane_graph" / "part-00000.parquet")


def _set(table: pa.Table, row: int, column: str, value) -> pa.Table:
    values = table.column(column).to_pylist()
    values[row] = value
    index = table.schema.get_field_index(column)
    return table.set_column(
        index, table.schema.field(index), pa.array(values, table.schema.field(index).type)
    )


def test_converted_dataset_is_valid_with_a_report(womd_dataset: Path) -> None:
    report: dict[str, int] = {}
    assert validate(womd_dataset, report=report) == []
    assert report == {"rows": 1590, "edges": 768, "outside_crop": 0, "non_mutual": 0}
    assert rmpdata.open(womd_dataset).manifest["schema_version"] == schema.SCHEMA_VERSION == "1.1"


def test_references_that_do_not_resolve_are_problems(womd_dataset: Path) -> None:
    graph = _graph(womd_dataset)
    successor = graph.column("relation").to_pylist().index("successor")
    lane_index = graph.column("lane_index")[successor].as_py()
    bad = _set(_set(graph, successor, "other_index", None), successor, "outside_crop", False)
    rewrite(womd_dataset, "lane_graph", "part-00000", bad)
    found = problems_of(womd_dataset)
    assert (
        "lane_graph/part-00000.parquet: table lane_graph, scenario 637f20cafde22ff8, column other_index"
        in found
    )
    assert "does not resolve to a polyline of the scenario and is not flagged outside_crop" in found

    rewrite(womd_dataset, "lane_graph", "part-00000", _set(bad, successor, "outside_crop", True))
    assert "is flagged outside the crop but the map holds it" in problems_of(womd_dataset)

    rewrite(womd_dataset, "lane_graph", "part-00000", _set(graph, successor, "other_index", lane_index + 100))
    assert "is not the lane with that id" in problems_of(womd_dataset)

    rewrite(womd_dataset, "lane_graph", "part-00000", graph.take(pa.array(np.arange(graph.num_rows)[::-1])))
    assert "rows are not in (lane_index, relation, ordinal) order" in problems_of(womd_dataset)


def test_non_mutual_pairs_are_reported_not_failed(womd_dataset: Path) -> None:
    graph = _graph(womd_dataset)
    keep = pc.invert(
        pc.equal(
            pa.array(np.arange(graph.num_rows)), graph.column("relation").to_pylist().index("predecessor")
        )
    )
    rewrite(womd_dataset, "lane_graph", "part-00000", graph.filter(keep))
    report: dict[str, int] = {}
    assert validate(womd_dataset, report=report) == []
    assert report["non_mutual"] == 1


def _make_schema_1_0(dataset: Path) -> None:
    """Turn a dataset into what release 1.0 wrote: no lane_graph table, no lane-attribute map columns."""
    manifest = json.loads((dataset / "manifest.json").read_text())
    for record in manifest["parts"]:
        path = dataset / record["files"]["map"]["path"]
        table = pq.read_table(path).drop_columns(["interpolating", "turn_direction", "has_traffic_control"])
        pq.write_table(table, path)
        record["files"]["map"].update(bytes=path.stat().st_size, sha256=sha256_file(path))
        del record["files"]["lane_graph"]
    manifest["tables"].remove("lane_graph")
    del manifest["counts"]["rows"]["lane_graph"]
    manifest["schema_version"] = "1.0"
    (dataset / "manifest.json").write_text(json.dumps(manifest))
    for stray in (dataset / "lane_graph").glob("*"):
        stray.unlink()


def test_a_schema_1_0_dataset_still_opens_and_validates(womd_dataset: Path) -> None:
    _make_schema_1_0(womd_dataset)
    assert validate(womd_dataset) == []
    dataset = rmpdata.open(womd_dataset)
    assert dataset.map.select("x").collect().height == 19636
    assert not dataset.has_table("lane_graph")
    with pytest.raises(
        RmpdataError, match=r"no lane_graph table \(schema version 1.0\); convert the source again"
    ):
        rmpdata.lane_graph(dataset, "637f20cafde22ff8")


def test_lane_graph_from_a_dataset_equals_from_tables(womd_dataset: Path) -> None:
    dataset = rmpdata.open(womd_dataset)
    from_dataset = rmpdata.lane_graph(dataset, "637f20cafde22ff8")
    tables = dataset.read_part("part-00000", ["map", "lane_graph"])
    from_tables = rmpdata.lane_graph(tables, "637f20cafde22ff8")
    assert np.array_equal(from_dataset.edge_index, from_tables.edge_index)
    assert np.array_equal(from_dataset.edge_relation, from_tables.edge_relation)
    assert from_dataset.edges("left_neighbor").shape == (2, 191)
    with pytest.raises(RmpdataError, match="scenario nope is not in the dataset"):
        rmpdata.lane_graph(dataset, "nope")


def test_one_polars_join_builds_the_successor_graph(womd_dataset: Path) -> None:
    import polars as pl

    dataset = rmpdata.open(womd_dataset)
    lanes = dataset.map.filter(pl.col("polyline_type") == "lane_center")
    # The recipe of docs/lane_graph.md: successor edges with the other lane's first point, by one join.
    edges = (
        dataset.lazy("lane_graph")
        .filter(pl.col("relation") == "successor")
        .join(
            lanes.filter(pl.col("point_index") == 0).select("scenario_id", "polyline_id", "x", "y"),
            left_on=["scenario_id", "other_id"],
            right_on=["scenario_id", "polyline_id"],
        )
        .collect()
    )
    assert edges.height == 193
    # The successor's first point is near the lane's last point (the lanes connect).
    last = lanes.group_by("scenario_id", "polyline_id").agg(pl.col("x").last(), pl.col("y").last()).collect()
    joined = edges.join(last, left_on=["scenario_id", "lane_id"], right_on=["scenario_id", "polyline_id"])
    gap = np.hypot(joined["x"] - joined["x_right"], joined["y"] - joined["y_right"])
    assert np.median(gap) < 1.0


def test_masking_split_copies_it_and_stats_report_it(womd_dataset: Path, tmp_path: Path) -> None:
    from rmpdata.masking.split import mask_dataset
    from rmpdata.stats import ReportConfig, make_report

    split = tmp_path / "split"
    mask_dataset(womd_dataset, split, preset="rmp70", seed=3, progress=False)
    parent_file = womd_dataset / "lane_graph" / "part-00000.parquet"
    split_file = split / "lane_graph" / "part-00000.parquet"
    assert split_file.read_bytes() == parent_file.read_bytes()
    assert validate(split) == []
    report = make_report(
        [womd_dataset, split], tmp_path / "report", config=ReportConfig(progress=False, plots=False)
    )
    import polars as pl

    figures = pl.read_parquet(report.tables["lane_graph"]).to_dicts()
    assert [f["dataset"] for f in figures] == ["womd", "split"]
    assert figures[0] == {**figures[1], "dataset": "womd"}
    assert (
        figures[0]["lanes"] == 199 and figures[0]["successor_edges"] == 193 and figures[0]["components"] == 6
    )
    assert "## Lane graph" in report.report_md.read_text()
