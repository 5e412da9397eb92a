"""WOMD lane graph: the real sample's topology against the protobuf oracle, lane by lane, and round trips
through the project's WOMD writer."""

from __future__ import annotations

import pyarrow as pa
import pytest
import womd_oracle as oracle

from rmpdata.converters.womd import convert as womd
from rmpdata.converters.womd import tfrecord
from rmpdata.converters.womd import writer as womd_writer
from rmpdata.dataset import schema
from rmpdata.dataset.lane_graph import check_lane_graph, graph_figures, lane_graph

SAMPLE = "womd/motion_data_one_scenario.tfrecord"


@pytest.fixture(scope="module")
def sample(shared_data):
    _, result, scenario = oracle.read_sample(shared_data, SAMPLE)
    return result.tables, scenario


def test_every_lane_equals_the_protobuf_oracle(sample):
    tables, scenario = sample
    expected = oracle.lane_topology(scenario)
    actual = oracle.topology_from_tables(tables["lane_graph"], tables["map"])
    assert len(expected) == 199
    assert actual.keys() == expected.keys()
    for lane_id, lists in expected.items():
        assert actual[lane_id] == lists, f"lane {lane_id}"


def test_sample_known_figures(sample):
    tables, _ = sample
    graph = tables["lane_graph"]
    counts = {r: 0 for r in schema.LANE_RELATIONS}
    for relation in graph.column("relation").to_pylist():
        counts[relation] += 1
    assert counts == {
        "successor": 193,
        "predecessor": 193,
        "left_neighbor": 191,
        "right_neighbor": 191,
        "left_boundary": 141,
        "right_boundary": 223,
        "left_neighbor_boundary": 232,
        "right_neighbor_boundary": 226,
    }
    # Every lane-lane reference resolves inside the scenario; the only unresolved ids are the 290 neighbour
    # boundary segments whose boundary_feature_id is unset (0: no polyline), kept with outside_crop.
    outside = graph.filter(pa.compute.field("outside_crop")).to_pylist()
    assert len(outside) == 290 and {r["other_id"] for r in outside} == {"0"}
    assert {r["relation"] for r in outside} == {"left_neighbor_boundary", "right_neighbor_boundary"}
    problems, figures = check_lane_graph(graph, tables["map"], "lane_graph/part-00000.parquet")
    assert problems == []
    assert figures["non_mutual"] == 0 and figures["edges"] == 768
    stats = graph_figures(tables["map"], graph)
    assert stats["lanes"] == 199 and stats["components"] == 6
    assert stats["mean_successor_out_degree"] == pytest.approx(193 / 199)


def test_edge_arrays(sample):
    tables, scenario = sample
    graph = lane_graph(tables, scenario.scenario_id)
    assert graph.edge_index.shape == (2, 768) and graph.edge_index.dtype.name == "int64"
    assert graph.lane_ids.size == 199 and graph.num_outside_crop == 0
    expected = {
        (str(f.id), str(other))
        for f in scenario.map_features
        if f.WhichOneof("feature_data") == "lane"
        for other in f.lane.exit_lanes
    }
    successors = graph.edges("successor")
    got = {(graph.lane_ids[a], graph.lane_ids[b]) for a, b in successors.T}
    assert got == expected


def test_real_sample_round_trip_keeps_the_graph(sample, tmp_path):
    tables, _ = sample
    path = tmp_path / "training.tfrecord-00000-of-00001"
    womd_writer.write_womd(tables, path)
    again = womd.convert_file(path).tables
    assert again["lane_graph"].equals(tables["lane_graph"])
    assert again["map"].column("interpolating").equals(tables["map"].column("interpolating"))


def _record_with_lane_body(scenario, lane_id: int, body: bytes) -> bytes:
    """``scenario`` serialized plus one more map feature: lane ``lane_id`` with the raw body ``body``."""
    feature = bytes([1 << 3, lane_id]) + bytes([(3 << 3) | 2, len(body)]) + body
    return scenario.SerializeToString() + bytes([(8 << 3) | 2, len(feature)]) + feature


def test_packed_and_unpacked_lane_lists_and_a_bad_boundary_type(tmp_path):
    from rmpdata.converters.womd import proto as wp
    from rmpdata.errors import InputError

    scenario = wp.Scenario(scenario_id="00000000000000aa", current_time_index=0)
    scenario.timestamps_seconds.append(0.0)
    second = scenario.map_features.add(id=2).lane
    second.entry_lanes.append(1)
    second.polyline.add(x=2.0, y=0.0)
    first = wp.Scenario().map_features.add().lane
    first.polyline.add(x=1.0, y=0.0)
    packed = first.SerializeToString() + bytes([(10 << 3) | 2, 1, 2])  # exit_lanes [2], packed
    unpacked = first.SerializeToString() + bytes([10 << 3, 2])  # the same, one unpacked varint
    for body in (packed, unpacked):
        path = tmp_path / "x.tfrecord"
        tfrecord.write_records(path, [_record_with_lane_body(scenario, 1, body)])
        graph = womd.convert_file(path).tables["lane_graph"].to_pylist()
        edges = {(r["lane_id"], r["relation"], r["other_id"], r["outside_crop"]) for r in graph}
        assert edges == {("1", "successor", "2", False), ("2", "predecessor", "1", False)}
    bad_segment = bytes([(13 << 3) | 2, 2, 4 << 3, 99])  # left_boundaries: boundary_type 99
    path = tmp_path / "bad.tfrecord"
    tfrecord.write_records(path, [_record_with_lane_body(scenario, 1, packed + bad_segment)])
    with pytest.raises(InputError, match="boundary segment has type 99"):
        womd.convert_file(path)
