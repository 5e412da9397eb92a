"""Argoverse 1 city vector-map XML: reader and writer on small files written from the documented format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rmpdata.converters.argoverse import av1_map
from rmpdata.errors import InputError


def _way(lane_id: str, tags: dict[str, str], nodes: list[int], *, links: str = "") -> str:
    """One ``<way>`` of a vector map: its tags, then its node refs, then ``links`` (predecessor/successor tags)."""
    lines = [f'  <way lane_id="{lane_id}">']
    lines += [f'    <tag k="{k}" v="{v}"/>' for k, v in tags.items()]
    lines += [f'    <nd ref="{n}"/>' for n in nodes]
    return "\n".join(lines) + "\n" + links + "  </way>\n"


#: A hand-written map in the layout of argoverse-api's vector_map_loader docstring.
DOCUMENTED_XML = (
    """<?xml version="1.0" encoding="utf-8"?>
<ArgoverseVectorMap>
  <node id="0" x="3168.066310258233" y="1674.663991981186"/>
  <node id="1" x="3168.0663" y="1680.5" height="12.5"/>
  <node id="2" x="3170.25" y="1690.0"/>
  <node id="7" x="-5.0" y="0.25"/>
"""
    + _way(
        "9604854",
        {
            "has_traffic_control": "True",
            "turn_direction": "LEFT",
            "is_intersection": "True",
            "l_neighbor_id": "None",
            "r_neighbor_id": "9604855",
        },
        [0, 1, 2],
        links="""    <tag k="predecessor" v="9608794"/>
    <tag k="successor" v="9609147"/>
    <tag k="successor" v="9609148"/>
""",
    )
    + _way(
        "9604855",
        {
            "has_traffic_control": "False",
            "turn_direction": "NONE",
            "is_intersection": "False",
            "l_neighbor_id": "9604854",
            "r_neighbor_id": "None",
        },
        [2, 7],
    )
    + "</ArgoverseVectorMap>\n"
)


def _write(tmp_path: Path, text: str, name: str = "pruned_argoverse_PIT_10314_vector_map.xml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_reads_the_documented_format(tmp_path: Path) -> None:
    vector_map = av1_map.read_vector_map(_write(tmp_path, DOCUMENTED_XML))
    assert vector_map.city == "PIT" and vector_map.num_lanes == 2
    assert vector_map.lane_ids.tolist() == [9604854, 9604855]
    assert vector_map.offsets.tolist() == [0, 3, 5]
    np.testing.assert_array_equal(
        vector_map.points[:, :2],
        [
            [3168.066310258233, 1674.663991981186],
            [3168.0663, 1680.5],
            [3170.25, 1690.0],
            [3170.25, 1690.0],
            [-5.0, 0.25],
        ],
    )
    assert vector_map.points[1, 2] == 12.5 and np.isnan(vector_map.points[0, 2])
    assert vector_map.has_traffic_control.tolist() == [True, False]
    assert vector_map.is_intersection.tolist() == [True, False]
    assert vector_map.turn_direction.tolist() == ["LEFT", "NONE"]
    assert vector_map.left_neighbor.tolist() == [-1, 9604854] and vector_map.right_neighbor.tolist() == [
        9604855,
        -1,
    ]
    assert vector_map.predecessors == ((9608794,), ()) and vector_map.successors == ((9609147, 9609148), ())
    np.testing.assert_array_equal(vector_map.bboxes[1], [-5.0, 0.25, 3170.25, 1690.0])


def test_write_then_read_is_exact(tmp_path: Path) -> None:
    original = av1_map.read_vector_map(_write(tmp_path, DOCUMENTED_XML))
    path = av1_map.write_vector_map(original, tmp_path / "out" / av1_map.map_file_name("MIA"))
    assert path.name == "pruned_argoverse_MIA_10316_vector_map.xml"
    back = av1_map.read_vector_map(path)
    assert back.city == "MIA"
    np.testing.assert_array_equal(back.points, original.points)  # NaN heights stay absent
    for name in (
        "lane_ids",
        "offsets",
        "has_traffic_control",
        "is_intersection",
        "turn_direction",
        "left_neighbor",
        "right_neighbor",
    ):
        np.testing.assert_array_equal(getattr(back, name), getattr(original, name))
    assert back.predecessors == original.predecessors and back.successors == original.successors
    assert av1_map.find_city_map(tmp_path / "out", "MIA") == path


def test_cache_sees_a_rewritten_file(tmp_path: Path) -> None:
    path = _write(tmp_path, DOCUMENTED_XML)
    assert av1_map.read_vector_map(path).num_lanes == 2
    text = DOCUMENTED_XML.split('  <way lane_id="9604855">')[0] + "</ArgoverseVectorMap>\n"
    path.write_text(text + " " * 3)  # a different size, so the cache key changes
    assert av1_map.read_vector_map(path).num_lanes == 1


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            DOCUMENTED_XML.replace('<nd ref="7"/>', '<nd ref="8"/>'),
            "lane 9604855 references node 8, which is not defined",
        ),
        (DOCUMENTED_XML.replace("</way>\n</Argo", "</wy>\n</Argo"), "malformed XML at line"),
        (DOCUMENTED_XML.replace('x="-5.0"', 'x="west"'), "node '7' needs an integer id and numeric x, y"),
        (DOCUMENTED_XML.replace('v="LEFT"', 'v="UP"'), "turn_direction 'UP'"),
        (DOCUMENTED_XML.replace('<node id="7"', '<node id="2"'), "node id 2 is defined more than once"),
        (DOCUMENTED_XML.replace('y="0.25"', 'y="nan"'), "node 7 has a non-finite coordinate"),
        (DOCUMENTED_XML.replace('    <nd ref="2"/>\n    <nd ref="7"/>\n', ""), "lane 9604855 has no nodes"),
    ],
)
def test_bad_maps_name_the_element(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(InputError, match=message) as info:
        av1_map.read_vector_map(path)
    assert info.value.file == str(path.resolve())


def test_find_city_map_requires_exactly_one(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no vector map for city 'MIA'"):
        av1_map.find_city_map(tmp_path, "MIA")
    _write(tmp_path, DOCUMENTED_XML, "pruned_argoverse_MIA_1_vector_map.xml")
    _write(tmp_path, DOCUMENTED_XML, "pruned_argoverse_MIA_2_vector_map.xml")
    with pytest.raises(InputError, match="2 vector map for city 'MIA'"):
        av1_map.find_city_map(tmp_path, "MIA")


def test_crop_equals_brute_force() -> None:
    rng = np.random.default_rng(1)
    counts = rng.integers(2, 12, 400)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    starts = rng.uniform(-500, 500, (400, 2))
    steps = rng.normal(0, 3, (int(offsets[-1]), 2))
    points = (
        np.repeat(starts, counts, axis=0)
        + np.cumsum(steps, axis=0)
        - np.repeat(np.cumsum(steps, axis=0)[offsets[:-1]], counts, axis=0)
    )
    vector_map = av1_map.VectorMap.unconnected_lanes(
        "PIT", np.arange(400), np.column_stack([points, np.full(points.shape[0], np.nan)]), offsets
    )
    positions = np.cumsum(rng.normal(0, 2, (300, 2)), axis=0)
    distance = np.array(
        [polyline_distance(points[offsets[i] : offsets[i + 1]], positions) for i in range(400)]
    )
    for radius in (5.0, 37.5, 100.0, 250.0):
        expected = np.flatnonzero(distance <= radius)
        np.testing.assert_array_equal(av1_map.crop_lanes(vector_map, positions, radius, chunk=97), expected)
    assert av1_map.crop_lanes(vector_map, np.zeros((0, 2)), 10.0).size == 0


def polyline_distance(polyline: np.ndarray, positions: np.ndarray) -> float:
    """Smallest distance from any position to the polyline (its segments), one segment at a time."""
    if polyline.shape[0] == 1:
        return float(np.hypot(*(positions - polyline[0]).T).min())
    best = np.inf
    for a, b in zip(polyline[:-1], polyline[1:]):
        d = b - a
        t = np.clip(((positions - a) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
        best = min(best, float(np.hypot(*(positions - (a + t[:, None] * d)).T).min()))
    return best


def test_crop_counts_a_lane_passing_by_between_far_vertices() -> None:
    # One straight 200 m lane with only its two end vertices, and an agent beside its middle.
    vector_map = av1_map.VectorMap.unconnected_lanes(
        "PIT",
        np.array([1, 2]),
        np.array([[-100.0, 3.0, np.nan], [100.0, 3.0, np.nan], [0.0, 50.0, np.nan]]),
        np.array([0, 2, 3]),
    )
    agent = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert av1_map.crop_lanes(vector_map, agent, 5.0).tolist() == [0]  # both vertices are 100 m away
    assert av1_map.crop_lanes(vector_map, agent, 2.9).tolist() == []
    assert av1_map.crop_lanes(vector_map, agent, 50.0).tolist() == [0, 1]  # a one-vertex lane: a point


def test_fast_parser_equals_elementtree(tmp_path: Path) -> None:
    path = _write(tmp_path, DOCUMENTED_XML)
    fast = av1_map._parse_fast(path.read_bytes())
    slow = av1_map._parse_etree(path)
    assert fast is not None
    np.testing.assert_array_equal(fast.node_ids, slow.node_ids)
    np.testing.assert_array_equal(fast.node_xyz, slow.node_xyz)
    assert (fast.lane_ids, fast.refs, fast.tags) == (slow.lane_ids, slow.refs, slow.tags)
    assert (fast.predecessors, fast.successors) == (slow.predecessors, slow.successors)
    # Another attribute order, or a comment, is valid XML the fast path leaves to ElementTree.
    reordered = DOCUMENTED_XML.replace('<node id="7" x="-5.0" y="0.25"/>', '<node x="-5.0" id="7" y="0.25"/>')
    assert av1_map._parse_fast(reordered.encode()) is None
    path = _write(
        tmp_path, reordered.replace("<ArgoverseVectorMap>", "<ArgoverseVectorMap><!-- map -->"), "b.xml"
    )
    assert av1_map.read_vector_map(path).points[4, 0] == -5.0


def test_a_lane_id_defined_twice_is_an_error(tmp_path: Path) -> None:
    text = DOCUMENTED_XML.replace('<way lane_id="9604855">', '<way lane_id="9604854">')
    for variant in (text, text.replace("<ArgoverseVectorMap>", "<ArgoverseVectorMap><!-- slow path -->")):
        path = _write(tmp_path, variant)
        with pytest.raises(InputError, match="lane id 9604854 is defined by more than one way") as info:
            av1_map.read_vector_map(path)
        assert info.value.file == str(path)
