"""Map segmentation: hand-checked cuts, invariants on random and real maps, clear errors."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

import rmpdata
from rmpdata.dataset.schema import POLYGON_TYPES, conform
from rmpdata.errors import InputError
from rmpdata.features.segments import SegmentConfig, segment_config_for, segment_map


def map_table(
    polylines: list[tuple[str, list[tuple[float, float]], str]], scenario_id: str = "s"
) -> pa.Table:
    """Map rows of one scenario from ``(polyline_id, points, polyline_type)`` in order."""
    rows: dict[str, list] = {
        k: [] for k in ("polyline_id", "polyline_index", "point_index", "x", "y", "polyline_type")
    }
    for index, (pid, points, kind) in enumerate(polylines):
        for j, (x, y) in enumerate(points):
            rows["polyline_id"].append(pid)
            rows["polyline_index"].append(index)
            rows["point_index"].append(j)
            rows["x"].append(float(x))
            rows["y"].append(float(y))
            rows["polyline_type"].append(kind)
    rows["scenario_id"] = [scenario_id] * len(rows["x"])
    rows["subtype"] = [f"sub-{pid}" for pid in rows["polyline_id"]]
    return conform(pa.table(rows), "map")


def check_invariants(table: pa.Table, config: SegmentConfig):
    """No segment over P points or spanning a gap over G; every map point in exactly one segment of its polyline."""
    seg = segment_map(table, config)
    xy = np.stack([table.column("x").to_numpy(), table.column("y").to_numpy()], axis=1)
    polyline = table.column("polyline_index").to_numpy()[seg.point_row]
    scenario = np.asarray(table.column("scenario_id").to_pylist())[seg.point_row]
    assert seg.num_points.max() <= config.max_points
    # Points conserved: every map row appears exactly once, unchanged, as an original point.
    assert np.array_equal(seg.point_row[seg.point_is_original], np.arange(table.num_rows))
    assert np.array_equal(seg.points[seg.point_is_original], xy)
    assert int(seg.num_points.sum()) == seg.points.shape[0]
    assert np.array_equal(np.bincount(seg.point_segment, minlength=len(seg)), seg.num_points)
    assert np.array_equal(seg.first_point, np.flatnonzero(np.diff(np.append(-1, seg.point_segment))))
    same = seg.point_segment[1:] == seg.point_segment[:-1]
    gaps = np.hypot(*np.diff(seg.points, axis=0).T)
    assert np.all(gaps[same] <= config.max_gap_m)
    assert np.all(polyline[1:][same] == polyline[:-1][same]) and np.all(
        scenario[1:][same] == scenario[:-1][same]
    )
    assert np.array_equal(seg.polyline_index, polyline[seg.first_point])
    centre_x = np.bincount(seg.point_segment, weights=seg.points[:, 0]) / seg.num_points
    assert np.allclose(seg.centre[:, 0], centre_x)
    assert np.all((seg.direction >= -np.pi) & (seg.direction < np.pi))
    # Segment indices restart at 0 per scenario.
    for c in range(len(seg.scenario_ids)):
        part = seg.segment_index[seg.scenario_offsets[c] : seg.scenario_offsets[c + 1]]
        assert np.array_equal(part, np.arange(part.size))
    return seg


def test_densify_interpolates_long_edges_and_keeps_the_original_points():
    table = map_table([("L", [(0, 0), (2.0, 0), (2.0, 0.3)], "lane_center"), ("S", [(10, 10)], "stop_sign")])
    seg = check_invariants(table, SegmentConfig(densify_m=0.5))
    assert np.allclose(seg.points[:, 0], [0, 0.5, 1.0, 1.5, 2.0, 2.0, 10])
    assert seg.point_is_original.tolist() == [True, False, False, False, True, True, True]
    assert seg.point_row.tolist() == [0, 0, 0, 0, 1, 2, 3]
    assert seg.num_points.tolist() == [6, 1] and seg.has_direction.tolist() == [True, False]
    # Without densify the 2 m edge is a gap: the first point is left alone, without a direction.
    plain = check_invariants(table, SegmentConfig())
    assert plain.num_points.tolist() == [1, 2, 1] and plain.has_direction.tolist() == [False, True, False]


def test_segment_config_for_sources():
    womd = segment_config_for("womd")
    assert womd.densify_m == 0.5 and set(womd.densify_types) == set(POLYGON_TYPES)
    assert segment_config_for("av2").densify_m == 0.5 and segment_config_for("av2").densify_types is None
    assert segment_config_for("av1", max_points=10).max_points == 10
    with pytest.raises(ValueError, match="unknown polyline type"):
        SegmentConfig(densify_m=1.0, densify_types=("lane",))


def test_densify_types_limit_densification_to_polygons():
    crosswalk = [(0, 0), (3, 0), (3, 10), (0, 10)]  # bare corners, as WOMD stores them
    lane = [(20, 0), (22, 0)]
    table = map_table([("C", crosswalk, "crosswalk"), ("L", lane, "lane_center")])
    seg = check_invariants(table, segment_config_for("womd"))
    crosswalk_segments = seg.polyline_type == "crosswalk"
    # 3 + 10 + 3 m of outline at 0.5 m: 33 points in 2 segments, all with a direction.
    assert seg.num_points[crosswalk_segments].sum() == 33 and seg.has_direction[crosswalk_segments].all()
    # The lane is not densified: its 2 m edge is a gap, so two single points.
    assert seg.num_points[~crosswalk_segments].tolist() == [1, 1]
    plain = check_invariants(table, SegmentConfig())
    assert not plain.has_direction.any()  # every corner alone


def test_long_lane_is_cut_into_balanced_segments():
    lane = [(0.5 * i, 0.0) for i in range(45)]
    seg = segment_map(map_table([("L", lane, "lane_center")]))
    assert seg.num_points.tolist() == [15, 15, 15]
    assert seg.first_point_index.tolist() == [0, 15, 30]
    assert np.allclose(seg.centre, [[3.5, 0.0], [11.0, 0.0], [18.5, 0.0]])
    assert np.allclose(seg.direction, 0.0) and seg.has_direction.all()
    assert seg.polyline_id.tolist() == ["L"] * 3 and seg.polyline_type.tolist() == ["lane_center"] * 3
    assert seg.subtype.tolist() == ["sub-L"] * 3
    greedy = segment_map(map_table([("L", lane, "lane_center")]), SegmentConfig(balance_chunks=False))
    assert greedy.num_points.tolist() == [20, 20, 5]


def test_gap_breaks_a_segment_and_single_points_have_no_direction():
    points = [(0, 0), (0.5, 0), (1.0, 0), (2.5, 0), (3.0, 0)]  # 1.5 m gap after the third point
    seg = segment_map(map_table([("E", points, "road_edge"), ("stop", [(9, 9)], "stop_sign")]))
    assert seg.num_points.tolist() == [3, 2, 1]
    assert np.allclose(seg.centre, [[0.5, 0], [2.75, 0], [9, 9]])
    assert seg.has_direction.tolist() == [True, True, False]
    assert seg.direction[2] == 0.0
    # A gap of exactly G does not break.
    exact = segment_map(map_table([("E", [(0, 0), (1.0, 0), (2.0, 0)], "road_edge")]))
    assert exact.num_points.tolist() == [3]


def test_direction_is_the_mean_of_unit_edge_directions():
    # One long east edge and one short north edge: unit vectors weigh equally -> 45 degrees.
    seg = segment_map(map_table([("A", [(0, 0), (0.9, 0), (0.9, 0.1)], "lane_center")]))
    assert seg.direction[0] == pytest.approx(np.pi / 4)
    # Due west is -pi (the interval is [-pi, pi)), and repeated points don't count as edges.
    west = segment_map(map_table([("W", [(0, 0), (0, 0), (-0.5, 0), (-1, 0)], "road_line")]))
    assert west.direction[0] == -np.pi and west.has_direction[0]
    # All points coincide: no direction.
    same = segment_map(map_table([("P", [(1, 1), (1, 1)], "crosswalk")]))
    assert not same.has_direction[0] and same.direction[0] == 0.0


def test_padded_points_and_per_scenario_views():
    a = map_table([("L", [(0.5 * i, 0.0) for i in range(25)], "lane_center")], "a")
    b = map_table([("M", [(0, 5), (0, 5.5)], "road_line"), ("N", [(3, 3)], "stop_sign")], "b")
    seg = segment_map(pa.concat_tables([a, b]), scenario_ids=["a", "empty", "b"])
    assert seg.scenario_ids == ("a", "empty", "b")
    assert seg.scenario_offsets.tolist() == [0, 2, 2, 4]
    points, mask = seg.padded_points()
    assert points.shape == (4, 20, 2) and mask.sum(axis=1).tolist() == [13, 12, 2, 1]
    assert np.allclose(points[1, :12, 0], 0.5 * np.arange(13, 25)) and np.all(points[1, 12:] == 0)
    only_b = seg.scenario(2)
    assert len(only_b) == 2 and only_b.segment_index.tolist() == [0, 1]
    assert (
        only_b.first_point.tolist() == [0, 2]
        and only_b.point_row.tolist() == [0, 1, 2]
        and only_b.point_segment.tolist() == [0, 0, 1]
    )
    assert np.allclose(only_b.padded_points()[0][0, :2], [[0, 5], [0, 5.5]])
    assert len(seg.scenario(1)) == 0


def test_random_maps_keep_the_invariants():
    rng = np.random.default_rng(7)
    tables = []
    for scene in range(3):
        polylines = []
        for p in range(40):
            n = int(rng.integers(1, 90))
            steps = rng.exponential(0.4, size=(n, 2)) * rng.choice([-1, 1], size=(n, 2))
            steps[rng.random(n) < 0.05] *= 8  # occasional gaps
            polylines.append((f"{scene}-{p}", np.cumsum(steps, axis=0).tolist(), "lane_boundary"))
        tables.append(map_table(polylines, f"scene{scene}"))
    table = pa.concat_tables(tables)
    for config in (
        SegmentConfig(),
        SegmentConfig(max_points=7, max_gap_m=0.3),
        SegmentConfig(balance_chunks=False),
        SegmentConfig(densify_m=0.3),
        SegmentConfig(densify_m=2.0, max_points=5),
    ):
        check_invariants(table, config)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda t: t.take([1, 0, 2, 3]), "point_index"),
        (lambda t: t.set_column(5, "y", pa.array([0.0, np.nan, 0.0, 0.0])), "non-finite"),
        (lambda t: t.set_column(7, "polyline_type", pa.array(["lane"] * 4)), "unknown polyline_type"),
    ],
)
def test_bad_maps_raise_naming_the_scenario(mutate, message):
    table = map_table([("L", [(0, 0), (0.5, 0), (1, 0), (1.5, 0)], "lane_center")], "scene-x")
    with pytest.raises(InputError, match=message) as info:
        segment_map(mutate(table))
    assert "scenario scene-x" in str(info.value)


def test_map_rows_must_be_grouped_by_scenario():
    a = map_table([("L", [(0, 0)], "lane_center")], "a")
    b = map_table([("L", [(0, 0)], "lane_center")], "b")
    with pytest.raises(InputError, match="not grouped by scenario"):
        segment_map(pa.concat_tables([a, b, a]))
    with pytest.raises(InputError, match="not listed"):
        segment_map(a, scenario_ids=["b"])


def test_config_is_checked():
    with pytest.raises(ValueError):
        SegmentConfig(max_points=0)
    with pytest.raises(ValueError):
        SegmentConfig(max_gap_m=-1)


REAL_SAMPLES = {
    "womd": "womd/motion_data_one_scenario.tfrecord",
    "av2": "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151",
}


@pytest.fixture(scope="module", params=sorted(REAL_SAMPLES))
def converted(request, shared_data, tmp_path_factory):
    """``(source, dataset)`` of a real sample converted with the project's converter."""
    from sample_data import sample_path

    source = request.param
    sample = sample_path(shared_data, REAL_SAMPLES[source])
    from rmpdata.converters import CONVERTERS, convert

    pytest.importorskip(CONVERTERS[source], reason=f"the {source} converter is not available")

    path = tmp_path_factory.mktemp(source) / "ds"
    convert(source, [str(sample)], str(path), progress=False)
    return source, rmpdata.open(path)


def test_real_sample_maps_segment_within_the_limits(converted):
    source, dataset = converted
    table = dataset.map.collect().to_arrow()
    for config in (SegmentConfig(), segment_config_for(source), SegmentConfig(max_points=5, max_gap_m=0.25)):
        seg = check_invariants(table, config)
        # Every polyline of the map is represented, with its own type.
        assert set(seg.polyline_index.tolist()) == set(table.column("polyline_index").to_pylist())
        types = np.asarray(table.column("polyline_type").to_pylist(), dtype=object)
        assert np.array_equal(seg.polyline_type, types[seg.point_row[seg.first_point]])
    seg = segment_map(table, segment_config_for(source))
    # With the source's default (Argoverse densified, WOMD as sampled) nearly every line segment has a direction.
    lines = seg.polyline_type != "stop_sign"
    assert seg.has_direction[lines].mean() > 0.95


def test_densify_interpolates_z_where_both_ends_have_one():
    table = map_table([("L", [(0, 0), (1.0, 0), (2.0, 0)], "lane_center")])
    table = table.set_column(table.schema.get_field_index("z"), "z", pa.array([0.0, 2.0, None]))
    seg = segment_map(table, SegmentConfig(densify_m=0.5, max_gap_m=10))
    assert np.allclose(seg.point_x, [0, 0.5, 1.0, 1.5, 2.0])
    assert seg.num_points.tolist() == [5]
    # z: 0, 1 (interpolated), 2, NaN (one end unknown), NaN (unknown): the mean of the known three.
    assert seg.centre_z[0] == pytest.approx(1.0)
