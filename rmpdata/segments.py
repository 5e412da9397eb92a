"""Map segmentation: cut every polyline of a map table into short segments.

Long lanes make a single polyline "centre" meaningless, so (as in MTR) every polyline is cut into
*segments* of at most ``max_points`` points, breaking additionally wherever two consecutive points of
a polyline are more than ``max_gap_m`` metres apart. Each segment keeps its source polyline (id, index,
type, subtype) and gets a centre (mean of its points) and a direction (mean direction of its edges).

This is the one segmentation used everywhere: relative-motion features (:mod:`rmpdata.relative`) and
the trainer's map tokens. It runs vectorised over all points of a map table (one scene or a whole
part), with no Python loop per point or per polyline.

Decisions (documented here because both consumers depend on them):

- Gaps are measured in the ground plane (x, y), like every other feature of rmpdata.
- A run of ``n`` points (a polyline, or a piece of one between gaps) is cut into ``ceil(n / P)``
  segments of near-equal size (sizes differ by at most one) instead of ``P, P, ..., rest``: this never
  leaves a lone trailing point without a direction when ``n > P``. ``balance_chunks=False`` gives the
  greedy ``P, P, ..., rest`` cut instead.
- Segments do not share points: every map point belongs to exactly one segment (points are conserved);
  the edge between the last point of one segment and the first of the next belongs to neither.
- Polygon types (crosswalk, ...) are cut like open polylines; their closing edge is not used.
- Direction = angle of the mean of the unit vectors of the segment's edges, in [-pi, pi). It is
  undefined for a single-point segment (stop signs, isolated points), for a segment whose points all
  coincide, and where the edge directions cancel out; there ``direction`` is 0 and ``has_direction``
  is False.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.errors import InputError
from rmpdata.schema import POLYLINE_TYPES

#: Below this edge length (m) two consecutive points count as the same point (the edge has no direction).
MIN_EDGE_LENGTH_M = 1e-6

_MAP_COLUMNS = ("scenario_id", "polyline_id", "polyline_index", "point_index", "x", "y", "polyline_type")


@dataclass(frozen=True)
class SegmentConfig:
    """How polylines are cut into segments.

    Attributes:
        max_points: at most this many points per segment (P, MTR uses 20).
        max_gap_m: a segment never spans two consecutive points more than this far apart (G, metres).
        balance_chunks: cut a run of ``n`` points into ``ceil(n / P)`` near-equal segments (True) or
            greedily into ``P, P, ..., rest`` (False).
    """

    max_points: int = 20
    max_gap_m: float = 1.0
    balance_chunks: bool = True

    def __post_init__(self) -> None:
        if int(self.max_points) != self.max_points or self.max_points < 1:
            raise ValueError(f"max_points must be a positive integer, got {self.max_points!r}")
        if not np.isfinite(self.max_gap_m) or self.max_gap_m <= 0:
            raise ValueError(f"max_gap_m must be a positive number of metres, got {self.max_gap_m!r}")

    def as_dict(self) -> dict[str, object]:
        """JSON-able form (for manifests)."""
        return {
            "max_points": int(self.max_points),
            "max_gap_m": float(self.max_gap_m),
            "balance_chunks": bool(self.balance_chunks),
        }


@dataclass(frozen=True)
class MapSegments:
    """The segments of a map table holding one or more scenarios.

    ``S`` is the number of segments, ``M`` the number of map points (rows of the map table), ``C`` the
    number of scenarios. Segments are ordered like the map rows: by scenario (first-appearance order),
    polyline, point. Segments of scenario ``c`` are ``scenario_offsets[c]:scenario_offsets[c + 1]``.

    Attributes:
        config: the segmentation config used.
        scenario_ids: (C,) scenario ids in order.
        scenario_offsets: (C + 1,) int64 segment offsets per scenario.
        segment_index: (S,) int32 index of the segment within its scenario (0..).
        scenario_code: (S,) int32 position of the segment's scenario in ``scenario_ids``.
        polyline_index: (S,) int32 the source polyline's ``polyline_index``.
        polyline_id: (S,) object (str) the source polyline's id.
        type_code: (S,) int8 index of the polyline type in :data:`rmpdata.schema.POLYLINE_TYPES`.
        subtype: (S,) object (str or None) the source polyline's subtype.
        first_row: (S,) int64 row of the segment's first point in the map table.
        first_point_index: (S,) int32 ``point_index`` of that point within its polyline.
        num_points: (S,) int32 number of points (1..max_points).
        centre: (S, 2) float64 mean of the points' (x, y), metres, world frame.
        centre_z: (S,) float64 mean z of the points that have one (NaN where none has).
        direction: (S,) float64 mean edge direction, radians in [-pi, pi); 0 where undefined.
        has_direction: (S,) bool False for single-point or degenerate segments (direction undefined).
        point_segment: (M,) int64 segment (global position, 0..S-1) of every map row.
        points: (M, 2) float64 (x, y) of every map row, for :meth:`padded_points`.
    """

    config: SegmentConfig
    scenario_ids: tuple[str, ...]
    scenario_offsets: np.ndarray
    segment_index: np.ndarray
    scenario_code: np.ndarray
    polyline_index: np.ndarray
    polyline_id: np.ndarray
    type_code: np.ndarray
    subtype: np.ndarray
    first_row: np.ndarray
    first_point_index: np.ndarray
    num_points: np.ndarray
    centre: np.ndarray
    centre_z: np.ndarray
    direction: np.ndarray
    has_direction: np.ndarray
    point_segment: np.ndarray = field(repr=False)
    points: np.ndarray = field(repr=False)

    def __len__(self) -> int:
        return int(self.segment_index.shape[0])

    @property
    def polyline_type(self) -> np.ndarray:
        """(S,) object (str) polyline type names."""
        return np.asarray(POLYLINE_TYPES, dtype=object)[self.type_code]

    def scenario(self, index: int) -> MapSegments:
        """The segments of scenario ``scenario_ids[index]`` alone (``point_segment``/``points`` re-based)."""
        start, stop = int(self.scenario_offsets[index]), int(self.scenario_offsets[index + 1])
        # Map rows are grouped by scenario, so the scenario's points are one contiguous row range.
        row0 = int(self.first_row[start]) if stop > start else 0
        row1 = int(self.first_row[stop - 1] + self.num_points[stop - 1]) if stop > start else 0
        return MapSegments(
            config=self.config,
            scenario_ids=(self.scenario_ids[index],),
            scenario_offsets=np.array([0, stop - start], dtype=np.int64),
            segment_index=self.segment_index[start:stop],
            scenario_code=np.zeros(stop - start, dtype=np.int32),
            polyline_index=self.polyline_index[start:stop],
            polyline_id=self.polyline_id[start:stop],
            type_code=self.type_code[start:stop],
            subtype=self.subtype[start:stop],
            first_row=self.first_row[start:stop] - row0,
            first_point_index=self.first_point_index[start:stop],
            num_points=self.num_points[start:stop],
            centre=self.centre[start:stop],
            centre_z=self.centre_z[start:stop],
            direction=self.direction[start:stop],
            has_direction=self.has_direction[start:stop],
            point_segment=self.point_segment[row0:row1] - start,
            points=self.points[row0:row1],
        )

    def padded_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Map-table rows of every segment's points, padded to ``max_points``.

        Returns:
            rows: (S, P) int64 row in the map table (0 where padded).
            mask: (S, P) bool True for a real point.
        """
        offsets = np.arange(self.config.max_points, dtype=np.int64)
        mask = offsets[None, :] < self.num_points[:, None]
        rows = np.where(mask, self.first_row[:, None] + offsets[None, :], 0)
        return rows, mask

    def padded_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of every segment's points, padded: ((S, P, 2) float64 metres, zeros where padded; (S, P) bool mask)."""
        rows, mask = self.padded_rows()
        points = self.points[rows] if len(self.points) else np.zeros((*rows.shape, 2))
        return np.where(mask[..., None], points, 0.0), mask


def _column_numpy(table: pa.Table, name: str, dtype: type) -> np.ndarray:
    column = table.column(name)
    if column.null_count and name in ("x", "y"):
        raise InputError(
            f"map column {name!r} has {column.null_count} null value(s)", table="map", column=name
        )
    return np.asarray(column.to_numpy(), dtype=dtype)


def _scenario_codes(scenario_column: pa.ChunkedArray) -> tuple[tuple[str, ...], np.ndarray]:
    """Scenario ids in first-appearance order and the (M,) int32 code of every row; rows must be grouped."""
    encoded = pc.dictionary_encode(scenario_column).combine_chunks()
    dictionary = encoded.dictionary.to_pylist()
    codes = encoded.indices.to_numpy().astype(np.int32)
    # dictionary_encode numbers values by first appearance, so grouped rows give non-decreasing codes.
    if codes.size and np.any(np.diff(codes) < 0):
        row = int(np.flatnonzero(np.diff(codes) < 0)[0]) + 1
        raise InputError(
            "map rows are not grouped by scenario", table="map", row=row, scenario_id=dictionary[codes[row]]
        )
    return tuple(dictionary), codes


def _type_codes(types: pa.Array, scenario_ids: tuple[str, ...], scenario_of: np.ndarray) -> np.ndarray:
    codes = pc.index_in(types, value_set=pa.array(list(POLYLINE_TYPES)))
    if codes.null_count:
        bad = int(np.flatnonzero(codes.is_null().to_numpy(zero_copy_only=False))[0])
        raise InputError(
            f"unknown polyline_type {types[bad].as_py()!r} (known: {', '.join(POLYLINE_TYPES)})",
            table="map",
            column="polyline_type",
            scenario_id=scenario_ids[scenario_of[bad]],
        )
    return codes.to_numpy(zero_copy_only=False).astype(np.int8)


def _empty_segments(config: SegmentConfig, scenario_ids: tuple[str, ...]) -> MapSegments:
    empty_int = np.zeros(0, dtype=np.int32)
    return MapSegments(
        config=config,
        scenario_ids=scenario_ids,
        scenario_offsets=np.zeros(len(scenario_ids) + 1, dtype=np.int64),
        segment_index=empty_int,
        scenario_code=empty_int,
        polyline_index=empty_int,
        polyline_id=np.zeros(0, dtype=object),
        type_code=np.zeros(0, dtype=np.int8),
        subtype=np.zeros(0, dtype=object),
        first_row=np.zeros(0, dtype=np.int64),
        first_point_index=empty_int,
        num_points=empty_int,
        centre=np.zeros((0, 2)),
        centre_z=np.zeros(0),
        direction=np.zeros(0),
        has_direction=np.zeros(0, dtype=bool),
        point_segment=np.zeros(0, dtype=np.int64),
        points=np.zeros((0, 2)),
    )


def segment_map(
    map_table: pa.Table | pl.DataFrame,
    config: SegmentConfig | None = None,
    *,
    scenario_ids: tuple[str, ...] | list[str] | None = None,
) -> MapSegments:
    """Cut every polyline of a map table into segments (see the module docstring for the rules).

    Args:
        map_table: rows in the ``map`` schema (at least scenario_id, polyline_id, polyline_index,
            point_index, x, y, polyline_type; z and subtype are used when present), ordered as the
            row-order contract says: grouped by scenario, then polyline_index, then point_index.
        config: segmentation parameters (default: at most 20 points, break at gaps over 1 m).
        scenario_ids: the scenarios, in order, that the result should index (e.g. a part's scenarios
            table, so scenarios without map rows get an empty range). Default: the map's own scenarios in
            order of appearance.

    Returns:
        :class:`MapSegments` with ``S`` segments.

    Raises:
        InputError: rows out of order, non-finite coordinates, an unknown polyline type, or a scenario
            that is not in ``scenario_ids``; the message names the scenario and row.
    """
    config = config or SegmentConfig()
    table = map_table.to_arrow() if isinstance(map_table, pl.DataFrame) else map_table
    missing = [c for c in _MAP_COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(f"map table lacks column(s) {', '.join(missing)}", table="map")
    own_ids, codes = _scenario_codes(table.column("scenario_id"))
    if scenario_ids is not None:
        wanted = tuple(str(s) for s in scenario_ids)
        position = {sid: i for i, sid in enumerate(wanted)}
        unknown = [sid for sid in own_ids if sid not in position]
        if unknown:
            raise InputError(
                "map rows name a scenario that is not listed", table="map", scenario_id=unknown[0]
            )
        remap = np.array([position[sid] for sid in own_ids], dtype=np.int32)
        codes = remap[codes] if codes.size else codes
        if codes.size and np.any(np.diff(codes) < 0):
            row = int(np.flatnonzero(np.diff(codes) < 0)[0]) + 1
            raise InputError(
                "map rows are not in the order of the scenarios",
                table="map",
                row=row,
                scenario_id=wanted[codes[row]],
            )
        own_ids = wanted
    num_rows = table.num_rows
    if num_rows == 0:
        return _empty_segments(config, own_ids)

    x = _column_numpy(table, "x", np.float64)
    y = _column_numpy(table, "y", np.float64)
    bad = ~(np.isfinite(x) & np.isfinite(y))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError("non-finite map coordinate", table="map", row=row, scenario_id=own_ids[codes[row]])
    polyline = _column_numpy(table, "polyline_index", np.int64)
    point = _column_numpy(table, "point_index", np.int64)

    same_scenario = codes[1:] == codes[:-1]
    same_polyline = same_scenario & (polyline[1:] == polyline[:-1])
    out_of_order = (same_scenario & (polyline[1:] < polyline[:-1])) | (
        same_polyline & (point[1:] <= point[:-1])
    )
    if out_of_order.any():
        row = int(np.flatnonzero(out_of_order)[0]) + 1
        raise InputError(
            "map rows are not ordered by polyline_index, then increasing point_index",
            table="map",
            row=row,
            scenario_id=own_ids[codes[row]],
        )

    # A "run" is a maximal stretch of a polyline without a gap over max_gap_m.
    step_x, step_y = np.diff(x), np.diff(y)
    step_length = np.hypot(step_x, step_y)
    run_start = np.ones(num_rows, dtype=bool)
    run_start[1:] = ~same_polyline | (step_length > config.max_gap_m)
    run_first = np.flatnonzero(run_start)
    run_length = np.diff(np.append(run_first, num_rows))
    run_of = np.cumsum(run_start) - 1
    position_in_run = np.arange(num_rows) - run_first[run_of]
    if config.balance_chunks:
        chunks = -(-run_length // config.max_points)  # ceil
        chunk = position_in_run * chunks[run_of] // run_length[run_of]
    else:
        chunk = position_in_run // config.max_points
    segment_start = run_start.copy()
    segment_start[1:] |= chunk[1:] != chunk[:-1]
    first_row = np.flatnonzero(segment_start)
    num_segments = first_row.size
    num_points = np.diff(np.append(first_row, num_rows))
    point_segment = np.cumsum(segment_start) - 1

    centre = (
        np.stack([np.add.reduceat(x, first_row), np.add.reduceat(y, first_row)], axis=1) / num_points[:, None]
    )
    if "z" in table.column_names:
        z = np.asarray(table.column("z").to_numpy(), dtype=np.float64)  # nulls -> NaN
        has_z = np.isfinite(z)
        z_sum = np.bincount(point_segment, weights=np.where(has_z, z, 0.0), minlength=num_segments)
        z_count = np.bincount(point_segment, weights=has_z, minlength=num_segments)
        with np.errstate(invalid="ignore", divide="ignore"):
            centre_z = np.where(z_count > 0, z_sum / np.maximum(z_count, 1), np.nan)
    else:
        centre_z = np.full(num_segments, np.nan)

    # Mean of unit edge vectors; an edge belongs to a segment when both its ends do.
    inner_edge = (point_segment[1:] == point_segment[:-1]) & (step_length > MIN_EDGE_LENGTH_M)
    edge_segment = point_segment[:-1][inner_edge]
    unit_x = step_x[inner_edge] / step_length[inner_edge]
    unit_y = step_y[inner_edge] / step_length[inner_edge]
    sum_x = np.bincount(edge_segment, weights=unit_x, minlength=num_segments)
    sum_y = np.bincount(edge_segment, weights=unit_y, minlength=num_segments)
    num_edges = np.bincount(edge_segment, minlength=num_segments)
    resultant = np.hypot(sum_x, sum_y)
    # Edges that cancel out (a segment doubling back on itself) have no meaningful mean direction.
    has_direction = (num_edges > 0) & (resultant > 1e-6 * np.maximum(num_edges, 1))
    direction = np.where(has_direction, np.arctan2(sum_y, sum_x), 0.0)
    direction = np.where(direction >= np.pi, direction - 2 * np.pi, direction)  # atan2 gives (-pi, pi]

    segment_scenario = codes[first_row]
    scenario_offsets = np.searchsorted(segment_scenario, np.arange(len(own_ids) + 1), side="left").astype(
        np.int64
    )
    segment_index = (np.arange(num_segments) - scenario_offsets[segment_scenario]).astype(np.int32)

    take = pa.array(first_row)
    type_code = _type_codes(
        pc.take(table.column("polyline_type"), take).combine_chunks(), own_ids, segment_scenario
    )
    if "subtype" in table.column_names:
        subtype = (
            pc.take(table.column("subtype"), take)
            .combine_chunks()
            .to_numpy(zero_copy_only=False)
            .astype(object)
        )
    else:
        subtype = np.full(num_segments, None, dtype=object)
    polyline_id = (
        pc.take(table.column("polyline_id"), take)
        .combine_chunks()
        .to_numpy(zero_copy_only=False)
        .astype(object)
    )

    return MapSegments(
        config=config,
        scenario_ids=own_ids,
        scenario_offsets=scenario_offsets,
        segment_index=segment_index,
        scenario_code=segment_scenario.astype(np.int32),
        polyline_index=polyline[first_row].astype(np.int32),
        polyline_id=polyline_id,
        type_code=type_code,
        subtype=subtype,
        first_row=first_row.astype(np.int64),
        first_point_index=point[first_row].astype(np.int32),
        num_points=num_points.astype(np.int32),
        centre=centre,
        centre_z=centre_z,
        direction=direction,
        has_direction=has_direction,
        point_segment=point_segment.astype(np.int64),
        points=np.stack([x, y], axis=1),
    )
