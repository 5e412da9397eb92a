"""Argoverse lane graphs: the real AV2 sample against the installed av2 API's ``LaneSegment`` lane by lane,
AV1 through a map written by the project's XML writer, and round trips through the native writers."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pytest
from sample_data import sample_path

from rmpdata.converters import av2
from rmpdata.converters.argoverse_writers import write_av2_scenarios
from rmpdata.lane_graph import check_lane_graph, graph_figures, lane_graph

SCENARIO_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


@pytest.fixture(scope="module")
def av2_sample(shared_data: Path) -> tuple[Path, dict[str, pa.Table]]:
    folder = sample_path(shared_data, f"av2/{SCENARIO_ID}")
    return folder, av2.read_scenario(folder / f"scenario_{SCENARIO_ID}.parquet")


def _relations(graph: pa.Table) -> dict[str, dict[str, list]]:
    out: dict[str, dict[str, list]] = {}
    for row in graph.to_pylist():
        lane = out.setdefault(row["lane_id"], {})
        value = (row["other_id"], row["boundary_type"]) if row["relation"].endswith("boundary") else row["other_id"]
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
