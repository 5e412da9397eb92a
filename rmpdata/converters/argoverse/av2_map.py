"""Argoverse 2 log map archives (``log_map_archive_<id>.json``) -> ``map`` table columns and lane_graph rows.

For every lane segment a ``lane_center`` polyline computed from the two lane boundaries as the av2 API
does (both resampled by chord length and averaged, for all scenarios of a part in one batch at assembly),
its two ``lane_boundary`` polylines (``<lane>_left``/``<lane>_right``, subtype = mark type,
``related_ids = [lane]``), the pedestrian crossings as ``crosswalk`` polygons (``edge1`` then ``edge2``
reversed) and the ``drivable_area`` polygons; lane relations become lane_graph rows. Errors name the file
and the map element. The scenario side of the converter is :mod:`rmpdata.converters.argoverse.av2`.
"""

from __future__ import annotations

import json
from operator import itemgetter
from typing import Any

import numpy as np
import pyarrow as pa

from rmpdata import geometry
from rmpdata.arrays import FloatArray, IntArray
from rmpdata.converters.argoverse.common import first_bad_row, map_table
from rmpdata.errors import InputError
from rmpdata.storage import AnyPath, as_path

_XYZ = itemgetter("x", "y", "z")


_LANE_KEYS = (
    "id",
    "lane_type",
    "is_intersection",
    "left_lane_mark_type",
    "right_lane_mark_type",
    "left_lane_boundary",
    "right_lane_boundary",
    "successors",
    "predecessors",
    "left_neighbor_id",
    "right_neighbor_id",
)


def _lane_references(value: Any, key: str, name: str, path: AnyPath) -> list[str]:
    """A lane's ``successors``/``predecessors`` (list of int) or neighbour id (int or null) as id strings."""
    values = value if key in ("successors", "predecessors") else ([] if value is None else [value])
    if not isinstance(values, list) or not all(
        isinstance(v, int) and not isinstance(v, bool) for v in values
    ):
        wanted = (
            "a list of integer lane ids"
            if key in ("successors", "predecessors")
            else "an integer lane id or null"
        )
        raise InputError(f"{name}.{key} is not {wanted}", file=str(path))
    return [str(v) for v in values]


#: AV2 lane-segment keys of each lane_graph relation (neighbours: one id or null).
_RELATION_KEYS = (
    ("successor", "successors"),
    ("predecessor", "predecessors"),
    ("left_neighbor", "left_neighbor_id"),
    ("right_neighbor", "right_neighbor_id"),
)


def _graph_rows(
    scenario_id: str,
    values: list[dict[str, Any]],
    lane_ids: list[str],
    names: list[str],
    marks: list[str],
    path: AnyPath,
) -> dict[str, list[Any]]:
    """The lane_graph rows of one map's lanes (by id; :func:`rmpdata.dataset.lane_graph.graph_table` resolves them)."""
    rows: dict[str, list[Any]] = {
        k: [] for k in ("scenario_id", "lane_id", "relation", "ordinal", "other_id", "boundary_type")
    }

    def add(lane: str, relation: str, ordinal: int, other: str, boundary_type: str | None = None) -> None:
        rows["scenario_id"].append(scenario_id)
        rows["lane_id"].append(lane)
        rows["relation"].append(relation)
        rows["ordinal"].append(ordinal)
        rows["other_id"].append(other)
        rows["boundary_type"].append(boundary_type)

    for k, (lane, lane_id, name) in enumerate(zip(values, lane_ids, names)):
        for relation, key in _RELATION_KEYS:
            for ordinal, other in enumerate(_lane_references(_field(lane, key, name, path), key, name, path)):
                add(lane_id, relation, ordinal, other)
        for j, side in enumerate(("left", "right")):
            add(lane_id, f"{side}_boundary", 0, f"{lane_id}_{side}", marks[2 * k + j])
    return rows


def _load_json(path: AnyPath) -> dict[str, Any]:
    try:
        data = json.loads(as_path(path).read_bytes())
    except FileNotFoundError:
        raise InputError("the map file does not exist", file=str(path)) from None
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the map JSON: {exc}", file=str(path)) from None
    if not isinstance(data, dict):
        raise InputError("the map JSON is not an object", file=str(path))
    return data


def _elements(
    data: dict[str, Any], key: str, path: AnyPath, required: bool
) -> list[tuple[str, dict[str, Any]]]:
    value = data.get(key)
    if value is None:
        if required:
            raise InputError(f"the map has no {key!r}", file=str(path))
        return []
    if not isinstance(value, dict):
        raise InputError(f"{key!r} is not an object keyed by id", file=str(path))
    return list(value.items())


def _flatten(polylines: list[Any], names: list[str], path: AnyPath) -> tuple[FloatArray, IntArray]:
    """Flat (M, 3) float64 points (m) and (P + 1,) int64 offsets of lists of xyz dicts; errors name the element."""
    try:
        counts = np.fromiter((len(p) for p in polylines), dtype=np.int64, count=len(polylines))
        points = np.array([_XYZ(p) for polyline in polylines for p in polyline], dtype=np.float64).reshape(
            -1, 3
        )
    except (KeyError, TypeError, ValueError):
        _diagnose_points(polylines, names, path)
        raise
    empty = counts == 0
    if empty.any():
        raise InputError(f"{names[first_bad_row(empty)]} is empty", file=str(path))
    offsets = geometry.offsets_from_counts(counts)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        row = first_bad_row(bad)
        polyline = int(np.searchsorted(offsets, row, side="right") - 1)
        raise InputError(
            f"{names[polyline]}[{row - offsets[polyline]}] has a non-finite coordinate", file=str(path)
        )
    return points, offsets


def _diagnose_points(polylines: list[Any], names: list[str], path: AnyPath) -> None:
    """Raise an InputError naming the first malformed polyline or point (slow; only after a failure)."""
    for polyline, name in zip(polylines, names):
        if not isinstance(polyline, list):
            raise InputError(f"{name} is not a list of points", file=str(path))
        for index, point in enumerate(polyline):
            if not isinstance(point, dict) or any(k not in point for k in "xyz"):
                raise InputError(f"{name}[{index}] is not an {{x, y, z}} point", file=str(path))
            if not all(isinstance(point[k], (int, float)) and not isinstance(point[k], bool) for k in "xyz"):
                raise InputError(f"{name}[{index}] has a non-numeric coordinate", file=str(path))


def _field(element: dict[str, Any], key: str, name: str, path: AnyPath) -> Any:
    if not isinstance(element, dict) or key not in element:
        raise InputError(f"{name} has no {key!r}", file=str(path))
    return element[key]


def _check_distinct_ids(ids: list[str], names: list[str], path: AnyPath) -> None:
    """Raise an InputError naming two elements of one kind that share an ``id``.

    The av2 API keys each kind by ``id``, so the second would silently replace the first.
    """
    if len(set(ids)) == len(ids):
        return
    first: dict[str, str] = {}
    for element_id, name in zip(ids, names):
        if element_id in first:
            raise InputError(f"{name} has id {element_id}, as {first[element_id]} has", file=str(path))
        first[element_id] = name


def read_map(
    path: AnyPath | str, scenario_id: str, *, centerline_points: int = geometry.DEFAULT_CENTERLINE_POINTS
) -> pa.Table:
    """The map table of one AV2 map JSON (``log_map_archive_<id>.json``), for ``scenario_id``.

    Polylines in this order: every lane's computed centerline (file order), every lane's left and
    right boundary, pedestrian crossings, drivable areas.

    Raises:
        InputError naming the file and the element (e.g. ``lane_segments['123'].left_lane_boundary``).
    """
    return _assemble_map(_map_columns(as_path(path), scenario_id), centerline_points)


def _assemble_map(columns: dict[str, Any], centerline_points: int) -> pa.Table:
    """The map table of one or more scenarios' map columns (concatenated in scenario order).

    Computes every lane centerline of all of them in one batch and puts each scenario's centerlines
    before its other polylines (the order the per-polyline lists already have).
    """
    center_pts, center_off = geometry.lane_centerlines(
        columns["left_points"],
        geometry.offsets_from_counts(columns["left_counts"]),
        columns["right_points"],
        geometry.offsets_from_counts(columns["right_counts"]),
        centerline_points,
    )
    num_lanes = columns["num_lanes"]
    rest_counts = columns["counts"]
    scenarios = np.arange(num_lanes.size)
    # Polylines per scenario: its lanes' centerlines, then everything else (lists are in that order).
    rest_per_scenario = columns["num_polylines"] - num_lanes
    lane_scenario = np.repeat(scenarios, num_lanes)
    rest_scenario = np.repeat(scenarios, rest_per_scenario)
    kind = np.concatenate([np.zeros(lane_scenario.size, np.int64), np.ones(rest_scenario.size, np.int64)])
    order = np.lexsort((np.arange(kind.size), kind, np.concatenate([lane_scenario, rest_scenario])))
    combined = np.concatenate([center_pts, columns["points"]])
    starts = np.concatenate(
        [center_off[:-1], geometry.offsets_from_counts(rest_counts)[:-1] + center_pts.shape[0]]
    )
    counts = np.concatenate([np.diff(center_off), rest_counts])
    points = combined[geometry.ragged_rows(starts[order], counts[order])]
    return map_table(
        scenario_ids=columns["scenario_ids"],
        polyline_ids=columns["polyline_ids"],
        points=points,
        offsets=geometry.offsets_from_counts(counts[order]),
        polyline_type=columns["polyline_type"],
        subtype=columns["subtype"],
        is_intersection=columns["is_intersection"],
        related_ids=columns["related_ids"],
    )


def _map_columns(path: AnyPath, scenario_id: str) -> dict[str, Any]:
    """One map's polylines as columns; lane centerlines are left to :func:`_assemble_map`."""
    data = _load_json(path)
    lanes = _elements(data, "lane_segments", path, required=True)
    crossings = _elements(data, "pedestrian_crossings", path, required=False)  # the API tolerates its absence
    areas = _elements(data, "drivable_areas", path, required=True)

    lane_names = [f"lane_segments[{key!r}]" for key, _ in lanes]
    values = [lane for _, lane in lanes]
    try:
        lane_ids = [str(lane["id"]) for lane in values]
        lane_types = [str(lane["lane_type"]) for lane in values]
        intersections = [bool(lane["is_intersection"]) for lane in values]
        left_marks = [str(lane["left_lane_mark_type"]) for lane in values]
        right_marks = [str(lane["right_lane_mark_type"]) for lane in values]
        lefts = [lane["left_lane_boundary"] for lane in values]
        rights = [lane["right_lane_boundary"] for lane in values]
    except (KeyError, TypeError):
        for lane, name in zip(values, lane_names):
            for key in _LANE_KEYS:
                _field(lane, key, name, path)
        raise
    left_pts, left_off = _flatten(lefts, [f"{n}.left_lane_boundary" for n in lane_names], path)
    right_pts, right_off = _flatten(rights, [f"{n}.right_lane_boundary" for n in lane_names], path)
    # Boundaries interleaved per lane: left of lane 0, right of lane 0, left of lane 1, ...
    num_lanes = len(lanes)
    both_pts = np.concatenate([left_pts, right_pts])
    both_off = np.concatenate([left_off[:-1], right_off + left_off[-1]])
    interleave = np.stack([np.arange(num_lanes), np.arange(num_lanes) + num_lanes], axis=1).ravel()
    boundary_pts, boundary_off = geometry.select_polylines(both_pts, both_off, interleave)

    crossing_names = [f"pedestrian_crossings[{key!r}]" for key, _ in crossings]
    edge1 = [_field(c, "edge1", n, path) for (_, c), n in zip(crossings, crossing_names)]
    edge2 = [_field(c, "edge2", n, path) for (_, c), n in zip(crossings, crossing_names)]
    polygons = [
        a + list(reversed(b)) if isinstance(a, list) and isinstance(b, list) else None
        for a, b in zip(edge1, edge2)
    ]
    for polygon, a, b, n in zip(polygons, edge1, edge2, crossing_names):
        if polygon is None:
            raise InputError(f"{n}.edge1/edge2 are not lists of points", file=str(path))
        if not a or not b:
            raise InputError(f"{n}.{'edge1' if not a else 'edge2'} is empty", file=str(path))
    crossing_pts, crossing_off = _flatten(polygons, crossing_names, path)
    crossing_ids = [str(_field(c, "id", n, path)) for (_, c), n in zip(crossings, crossing_names)]

    area_names = [f"drivable_areas[{key!r}]" for key, _ in areas]
    area_pts, area_off = _flatten(
        [_field(a, "area_boundary", n, path) for (_, a), n in zip(areas, area_names)],
        [f"{n}.area_boundary" for n in area_names],
        path,
    )
    area_ids = [str(_field(a, "id", n, path)) for (_, a), n in zip(areas, area_names)]
    for ids, names in ((lane_ids, lane_names), (crossing_ids, crossing_names), (area_ids, area_names)):
        _check_distinct_ids(ids, names, path)

    # Centerlines are computed for a whole part at once (see _assemble_map); these are the other polylines.
    pieces = [(boundary_pts, boundary_off), (crossing_pts, crossing_off), (area_pts, area_off)]
    points = np.concatenate([p for p, _ in pieces]).reshape(-1, 3)
    counts = np.concatenate([np.diff(o) for _, o in pieces])
    boundary_ids = [f"{lane}_{side}" for lane in lane_ids for side in ("left", "right")]
    marks = [m for pair in zip(left_marks, right_marks) for m in pair]
    num_crossings, num_areas = len(crossings), len(areas)
    polyline_ids = lane_ids + boundary_ids + crossing_ids + area_ids
    graph = _graph_rows(scenario_id, values, lane_ids, lane_names, marks, path)
    return dict(
        **{f"graph_{k}": v for k, v in graph.items()},
        scenario_ids=[scenario_id] * len(polyline_ids),
        polyline_ids=polyline_ids,
        points=points,
        counts=counts,
        left_points=left_pts,
        left_counts=np.diff(left_off),
        right_points=right_pts,
        right_counts=np.diff(right_off),
        num_lanes=np.array([num_lanes]),
        num_polylines=np.array([len(polyline_ids)]),
        polyline_type=["lane_center"] * num_lanes
        + ["lane_boundary"] * (2 * num_lanes)
        + ["crosswalk"] * num_crossings
        + ["drivable_area"] * num_areas,
        subtype=lane_types + marks + [None] * (num_crossings + num_areas),
        is_intersection=intersections + [None] * (2 * num_lanes + num_crossings + num_areas),
        related_ids=[None] * num_lanes
        + [[lane] for lane in lane_ids for _ in range(2)]
        + [None] * (num_crossings + num_areas),
    )
