"""Argoverse lane graphs: the real AV2 sample against the installed av2 API's ``LaneSegment`` lane by lane,
AV1 through a map written by the project's XML writer, and round trips through the native writers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from sample_data import sample_path

from rmpdata.converters.argoverse import av2
from rmpdata.converters.argoverse.writers import write_av2_scenarios
from rmpdata.dataset.lane_graph import check_lane_graph, graph_figures, lane_graph

SCENARIO_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


@pytest.fixture(scope="module")
def av2_sample(shared_data: Path) -> tuple[Path, dict[str, pa.Table]]:
    folder = sample_path(shared_data, f"av2/{SCENARIO_ID}")
    return folder, av2.read_scenario(folder / f"scenario_{SCENARIO_ID}.parquet")


def _relations(graph: pa.Table) -> dict[str, dict[str, list]]:
    out: dict[str, dict[str, list]] = {}
    for row in graph.to_pylist():
        lane = out.setdefault(row["lane_id"], {})
        value = (
            (row["other_id"], row["boundary_type"])
            if row["relation"].endswith("boundary")
            else row["other_id"]
        )
        lane.setdefault(row["relation"], []).append(value)
    return out


def test_av2_every_lane_equals_the_api_lane_segment(av2_module, av2_sample) -> None:
    from av2.map.map_api import ArgoverseStaticMap

    folder, tables = av2_sample
    static_map = ArgoverseStaticMap.from_json(folder / f"log_map_archive_{SCENARIO_ID}.json")
    segments = static_map.vector_lane_segments
    assert len(segments) == 71
    actual = _relations(tables["lane_graph"])
    assert set(actual) == {str(i) for i in segments}
    for lane_id, segment in segments.items():
        lanes = actual[str(lane_id)]
        assert lanes.get("successor", []) == [str(s) for s in segment.successors], lane_id
        assert lanes.get("predecessor", []) == [str(p) for p in segment.predecessors], lane_id
        for side in ("left", "right"):
            neighbor = getattr(segment, f"{side}_neighbor_id")
            assert lanes.get(f"{side}_neighbor", []) == ([] if neighbor is None else [str(neighbor)]), lane_id
            mark = getattr(segment, f"{side}_mark_type").value
            assert lanes[f"{side}_boundary"] == [(f"{lane_id}_{side}", mark)], lane_id


def test_av2_sample_figures_and_crop(av2_sample) -> None:
    _, tables = av2_sample
    graph, map_table = tables["lane_graph"], tables["map"]
    problems, figures = check_lane_graph(graph, map_table, "lane_graph/part-00000.parquet")
    assert problems == []
    # 17 successor/predecessor ids name lanes beyond the log map's crop; every pair inside is mutual.
    assert figures == {"rows": 359, "edges": 217, "outside_crop": 17, "non_mutual": 0}
    outside = graph.filter(pa.compute.field("outside_crop"))
    assert set(outside.column("relation").to_pylist()) == {"successor", "predecessor"}
    assert outside.column("other_index").null_count == outside.num_rows
    stats = graph_figures(map_table, graph)
    assert stats["lanes"] == 71 and stats["successor_edges"] == 87 and stats["components"] == 1
    edges = lane_graph(tables, SCENARIO_ID)
    assert edges.edge_index.shape == (2, 200) and edges.num_outside_crop == 17
    # Node numbers index lanes; each edge joins two lane_center polylines of the map.
    assert edges.edge_index.max() < edges.lane_ids.size == 71


def test_av2_round_trip_through_the_native_writer(av2_sample, tmp_path: Path) -> None:
    _, tables = av2_sample
    write_av2_scenarios(tables, tmp_path)
    again = av2.read_scenario(tmp_path / SCENARIO_ID / f"scenario_{SCENARIO_ID}.parquet")
    assert again["lane_graph"].equals(tables["lane_graph"])
    assert again["map"].equals(tables["map"])


def test_av2_bad_reference_is_an_input_error(av2_sample, tmp_path: Path) -> None:
    import json
    import shutil

    from rmpdata.errors import InputError

    folder, _ = av2_sample
    copy = tmp_path / SCENARIO_ID
    shutil.copytree(folder, copy)
    path = copy / f"log_map_archive_{SCENARIO_ID}.json"
    data = json.loads(path.read_text())
    key = next(iter(data["lane_segments"]))
    data["lane_segments"][key]["successors"] = ["12"]
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=rf"lane_segments\['{key}'\]\.successors is not a list of integer"):
        av2.read_scenario(copy / f"scenario_{SCENARIO_ID}.parquet")
    data["lane_segments"][key]["successors"] = []
    del data["lane_segments"][key]["left_neighbor_id"]
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="has no 'left_neighbor_id'"):
        av2.read_scenario(copy / f"scenario_{SCENARIO_ID}.parquet")


# --- AV1 ------------------------------------------------------------------------------------------------


def _city_map_along(xy: np.ndarray, city: str):
    """A hand-made AV1 city map: a chain of lanes along ``xy`` (N, 2), a parallel chain beside it, and
    two lanes far away that the chains reference (so a crop leaves them out)."""
    from rmpdata.converters.argoverse import av1_map

    chain = np.array_split(xy, 4)
    ids, points, offsets = [], [], [0]
    for k, piece in enumerate(chain):
        for lane_id, shift in ((100 + k, 0.0), (200 + k, 3.8)):
            line = np.column_stack([piece[:, 0], piece[:, 1] + shift, np.full(len(piece), np.nan)])
            ids.append(lane_id)
            points.append(line)
            offsets.append(offsets[-1] + len(line))
    far = xy[-1] + 5_000.0
    for lane_id in (900, 901):
        ids.append(lane_id)
        points.append(np.array([[far[0], far[1], np.nan], [far[0] + 10, far[1], np.nan]]))
        offsets.append(offsets[-1] + 2)
    num = len(ids)
    successors, predecessors, left, right, turn, control = [], [], [], [], [], []
    for lane_id in ids:
        chain_of, k = divmod(lane_id, 100)
        if lane_id >= 900:
            successors.append(())
            predecessors.append(())
            left.append(-1)
            right.append(-1)
        else:
            successors.append((lane_id + 1,) if k < 3 else (900 if chain_of == 1 else 901, lane_id - 3))
            predecessors.append((lane_id - 1,) if k > 0 else ())
            left.append(lane_id + 100 if chain_of == 1 else -1)
            right.append(lane_id - 100 if chain_of == 2 else -1)
        turn.append("LEFT" if lane_id % 2 else "NONE")
        control.append(lane_id % 3 == 0)
    return av1_map.VectorMap(
        city=city,
        lane_ids=np.array(ids, dtype=np.int64),
        points=np.concatenate(points),
        offsets=np.array(offsets, dtype=np.int64),
        has_traffic_control=np.array(control),
        is_intersection=np.zeros(num, bool),
        turn_direction=np.array(turn, dtype=object),
        left_neighbor=np.array(left, dtype=np.int64),
        right_neighbor=np.array(right, dtype=np.int64),
        predecessors=tuple(predecessors),
        successors=tuple(successors),
    )


def test_av1_graph_through_the_projects_xml_writer(shared_data: Path, tmp_path: Path) -> None:
    import polars as pl

    from rmpdata.converters.argoverse import av1, av1_map
    from rmpdata.converters.argoverse.writers import write_av1_city_maps

    csv = sample_path(shared_data, "av1/1.csv")
    frame = pl.read_csv(csv)
    agent = frame.filter(pl.col("OBJECT_TYPE") == "AGENT").sort("TIMESTAMP")
    city = frame["CITY_NAME"][0]
    vector_map = _city_map_along(agent.select("X", "Y").to_numpy(), city)
    av1_map.write_vector_map(vector_map, tmp_path / "maps" / av1_map.map_file_name(city))
    options = av1.Av1Options(map_dir=str(tmp_path / "maps"), map_radius=50.0)
    tables, errors = av1.read_sequences([csv], options)
    assert errors == []
    graph, map_table = tables["lane_graph"], tables["map"]
    # Every lane of the chains is in the crop, the far lanes are not.
    lanes = set(pl.from_arrow(map_table)["polyline_id"].unique().to_list())
    assert lanes == {str(i) for i in vector_map.lane_ids.tolist() if i < 900}
    actual = _relations(graph)
    for index, lane_id in enumerate(vector_map.lane_ids.tolist()):
        if lane_id >= 900:
            continue
        got = actual.get(str(lane_id), {})
        assert got.get("successor", []) == [str(s) for s in vector_map.successors[index]]
        assert got.get("predecessor", []) == [str(p) for p in vector_map.predecessors[index]]
        for side, values in (("left", vector_map.left_neighbor), ("right", vector_map.right_neighbor)):
            expected = [] if values[index] < 0 else [str(values[index])]
            assert got.get(f"{side}_neighbor", []) == expected
    outside = graph.filter(pa.compute.field("outside_crop")).to_pylist()
    assert sorted(r["other_id"] for r in outside) == ["900", "901"]
    problems, figures = check_lane_graph(graph, map_table, "lane_graph/part-00000.parquet")
    # The loops back (103 -> 100, 203 -> 200) are successors that 100 and 200 do not list as predecessors.
    assert problems == [] and figures["non_mutual"] == 2 and figures["outside_crop"] == 2
    first = pl.from_arrow(map_table).filter(pl.col("point_index") == 0)
    by_id = {int(r["polyline_id"]): r for r in first.to_dicts()}
    for index, lane_id in enumerate(vector_map.lane_ids.tolist()):
        if lane_id in by_id:
            assert by_id[lane_id]["turn_direction"] == vector_map.turn_direction[index].lower()
            assert by_id[lane_id]["has_traffic_control"] == bool(vector_map.has_traffic_control[index])

    # Round trip: the converted tables -> the project's AV1 map writer -> the same lane graph and attributes.
    written = write_av1_city_maps(tables, tmp_path / "again")
    assert len(written) == 1
    again, _ = av1.read_sequences([csv], av1.Av1Options(map_dir=str(tmp_path / "again"), map_radius=50.0))
    assert again["lane_graph"].equals(graph)
    assert again["map"].equals(map_table)
