"""Map segmentation: cut every polyline of a map table into short segments.

Long lanes make a single polyline "centre" meaningless, so (as in MTR) every polyline is cut into
*segments* of at most ``max_points`` points, breaking additionally wherever two consecutive points of
a polyline are more than ``max_gap_m`` metres apart. Each segment keeps its source polyline (id, index,
type, subtype) and gets a centre (mean of its points) and a direction (mean direction of its edges).

This is the one segmentation used everywhere: relative-motion features (:mod:`rmpdata.features.relative`) and
the trainer's map tokens. It works on all points of a map table at once (one scene or a whole part):
in one compiled pass when ``rmpdata.features._kernels`` is built (:mod:`rmpdata.features.kernels`), otherwise vectorised
with numpy, with no Python loop per point or per polyline; both give the same segments bit for bit.

Decisions (documented here because both consumers depend on them):

- Gaps are measured in the ground plane (x, y), like every other feature of rmpdata.
- A run of ``n`` points (a polyline, or a piece of one between gaps) is cut into ``ceil(n / P)``
  segments of near-equal size (sizes differ by at most one) instead of ``P, P, ..., rest``: this never
  leaves a lone trailing point without a direction when ``n > P``. ``balance_chunks=False`` gives the
  greedy ``P, P, ..., rest`` cut instead.
- Segments do not share points: every map point belongs to exactly one segment (points are conserved);
  the edge between the last point of one segment and the first of the next belongs to neither.
- Polygon types (crosswalk, ...) are cut like open polylines; their closing edge is not used.
- Optional densification (``densify_m``): sources whose polylines are sparse vertex lists (Argoverse 1
  and 2: a straight lane boundary may be two points 30 m apart, a lane centre ten points) would lose
  almost every point to the gap rule, leaving single-point segments without direction. With
  ``densify_m`` set, every edge longer than it first gets evenly spaced interpolated points (so no edge
  exceeds ``densify_m``), then the cut above runs on the denser points. Original points keep their
  exact coordinates and each is in exactly one segment; ``point_is_original`` tells them apart.
  ``densify_types`` limits it to some polyline types. :func:`segment_config_for` densifies at 0.5 m
  (WOMD's own sampling) every Argoverse polyline, and the polygons of WOMD and synthetic maps
  (crosswalks, speed bumps, driveways are stored as bare corners there, so the gap rule would leave
  them as four direction-less points); WOMD's lines are already sampled every 0.5 m.
- Direction = angle of the mean of the unit vectors of the segment's edges, in [-pi, pi). It is
  undefined for a single-point segment (stop signs, isolated points), for a segment whose points all
  coincide, and where the edge directions cancel out; there ``direction`` is 0 and ``has_direction``
  is False.

The config and its per-source defaults are :mod:`~rmpdata.features.segment_config`; the point pass
(checks, densification, cut, per-segment sums; numpy and compiled) is :mod:`~rmpdata.features.segment_points`.
This module decodes the map table's columns and assembles :class:`MapSegments`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import AnyArray, BoolArray, FloatArray, Int8Array, Int32Array, IntArray, ObjectArray
from rmpdata.dataset.schema import POLYLINE_TYPES
from rmpdata.errors import InputError
from rmpdata.features import kernels
from rmpdata.features.segment_config import SegmentConfig, segment_config_for
from rmpdata.features.segment_points import PointArrays, _point_sums_c, _point_sums_numpy
from rmpdata.geometry import index_within_groups

_MAP_COLUMNS = ("scenario_id", "polyline_id", "polyline_index", "point_index", "x", "y", "polyline_type")


class _PointColumn:
    """A read-only attribute of :class:`MapSegments`: one field of its :class:`PointArrays` (made on first use)."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, segments: MapSegments, owner: type | None = None) -> AnyArray:
        return getattr(segments.point_arrays(), self.name)


@dataclass(frozen=True)
class MapSegments:
    """The segments of a map table holding one or more scenarios.

    ``S`` is the number of segments, ``M`` the number of points (the map table's rows, plus the
    interpolated ones when ``config.densify_m`` is set), ``C`` the number of scenarios. Segments are ordered like the map rows: by scenario (first-appearance order),
    polyline, point. Segments of scenario ``c`` are ``scenario_offsets[c]:scenario_offsets[c + 1]``.

    Attributes:
        config: the segmentation config used.
        scenario_ids: (C,) scenario ids in order.
        scenario_offsets: (C + 1,) int64 segment offsets per scenario.
        segment_index: (S,) int32 index of the segment within its scenario (0..).
        scenario_code: (S,) int32 position of the segment's scenario in ``scenario_ids``.
        polyline_index: (S,) int32 the source polyline's ``polyline_index``.
        type_code: (S,) int8 index of the polyline type in :data:`rmpdata.dataset.schema.POLYLINE_TYPES`.
        first_point: (S,) int64 position of the segment's first point in ``points``; its points are
            ``points[first_point[s] : first_point[s] + num_points[s]]``.
        first_point_index: (S,) int32 ``point_index`` of the map row of that point (for an
            interpolated point: of the row it follows).
        num_points: (S,) int32 number of points (1..max_points).
        centre: (S, 2) float64 mean of the points' (x, y), metres, world frame.
        centre_z: (S,) float64 mean z of the points that have one (NaN where none has).
        direction: (S,) float64 mean edge direction, radians in [-pi, pi); 0 where undefined.
        has_direction: (S,) bool False for single-point or degenerate segments (direction undefined).
        first_row: (S,) int64 map-table row of the segment's first point (of the row it follows when
            interpolated).

    Per point (``M`` points, made on first use: relative motion needs only the per-segment values):
    ``point_x``, ``point_y`` (M,) float64 metres, world frame (``points`` stacks them); ``point_segment``
    (M,) int64 segment (position 0..S-1 in this structure); ``point_row`` (M,) int64 map-table row (for
    an interpolated point: the row it follows); ``point_is_original`` (M,) bool True for map rows, False
    for interpolated points.

    ``polyline_id`` ((S,) object, str) and ``subtype`` ((S,) object, str or None) of the source polylines
    are read from the map table's columns on first use (the numeric consumers never decode them).
    """

    config: SegmentConfig
    scenario_ids: tuple[str, ...]
    scenario_offsets: IntArray
    segment_index: Int32Array
    scenario_code: Int32Array
    polyline_index: Int32Array
    type_code: Int8Array
    first_point: IntArray
    first_point_index: Int32Array
    num_points: Int32Array
    centre: FloatArray
    centre_z: FloatArray
    direction: FloatArray
    has_direction: BoolArray
    first_row: IntArray
    #: The per-point arrays, or a function that makes them (called once, on first use).
    points_source: PointArrays | Callable[[], PointArrays] = field(repr=False, compare=False)
    #: The map rows' polyline_id (and subtype when present) columns, rows as ``point_row`` counts them.
    labels: pa.Table = field(
        repr=False,
        compare=False,
        default_factory=lambda: pa.table({"polyline_id": pa.array([], pa.string())}),
    )

    def __len__(self) -> int:
        return int(self.segment_index.shape[0])

    @property
    def points(self) -> FloatArray:
        """(M, 2) float64 (x, y) of every point, metres, world frame."""
        return np.stack([self.point_x, self.point_y], axis=1)

    def point_arrays(self) -> PointArrays:
        """The per-point arrays (made on the first call)."""
        source = self.points_source
        if callable(source):
            source = source()
            object.__setattr__(self, "points_source", source)  # frozen dataclass: cache once, by hand
        return source

    point_x = _PointColumn("x")
    point_y = _PointColumn("y")
    point_segment = _PointColumn("segment")
    point_row = _PointColumn("row")
    point_is_original = _PointColumn("original")

    @functools.cached_property
    def polyline_id(self) -> ObjectArray:
        """(S,) object (str) the source polyline's id."""
        return self._label("polyline_id")

    @functools.cached_property
    def subtype(self) -> ObjectArray:
        """(S,) object (str or None) the source polyline's subtype (None where the map has no subtype)."""
        if "subtype" not in self.labels.column_names:
            return np.full(len(self), None, dtype=object)
        return self._label("subtype")

    def _label(self, name: str) -> ObjectArray:
        """(S,) object (str) the ``labels`` column ``name`` at each segment's first row."""
        return (
            _take_strings(self.labels.column(name), self.first_row)
            .to_numpy(zero_copy_only=False)
            .astype(object)
        )

    @property
    def polyline_type(self) -> ObjectArray:
        """(S,) object (str) polyline type names."""
        return np.asarray(POLYLINE_TYPES, dtype=object)[self.type_code]

    def scenario(self, index: int) -> MapSegments:
        """The segments of scenario ``scenario_ids[index]`` alone (point positions and rows re-based)."""
        start, stop = int(self.scenario_offsets[index]), int(self.scenario_offsets[index + 1])
        # Points are grouped by scenario, so the scenario's points are one contiguous range.
        p0 = int(self.first_point[start]) if stop > start else 0
        p1 = int(self.first_point[stop - 1] + self.num_points[stop - 1]) if stop > start else 0
        row0 = int(self.first_row[start]) if stop > start else 0
        # Rows run from this scenario's first segment to the next scenario's (points are conserved).
        if stop == start:
            end_row = row0
        else:
            end_row = int(self.first_row[stop]) if stop < len(self) else self.labels.num_rows
        parent = self

        def points() -> PointArrays:
            arrays = parent.point_arrays()
            return PointArrays(
                x=arrays.x[p0:p1],
                y=arrays.y[p0:p1],
                segment=arrays.segment[p0:p1] - start,
                row=arrays.row[p0:p1] - row0,
                original=arrays.original[p0:p1],
            )

        return MapSegments(
            config=self.config,
            scenario_ids=(self.scenario_ids[index],),
            scenario_offsets=np.array([0, stop - start], dtype=np.int64),
            segment_index=self.segment_index[start:stop],
            scenario_code=np.zeros(stop - start, dtype=np.int32),
            polyline_index=self.polyline_index[start:stop],
            type_code=self.type_code[start:stop],
            first_point=self.first_point[start:stop] - p0,
            first_point_index=self.first_point_index[start:stop],
            num_points=self.num_points[start:stop],
            centre=self.centre[start:stop],
            centre_z=self.centre_z[start:stop],
            direction=self.direction[start:stop],
            has_direction=self.has_direction[start:stop],
            first_row=self.first_row[start:stop] - row0,
            points_source=points if callable(self.points_source) else points(),
            labels=self.labels.slice(row0, max(0, end_row - row0)),
        )

    def padded_point_indices(self) -> tuple[IntArray, BoolArray]:
        """Positions in ``points`` of every segment's points, padded to ``max_points``.

        Returns:
            indices: (S, P) int64 (0 where padded).
            mask: (S, P) bool True for a real point.
        """
        offsets = np.arange(self.config.max_points, dtype=np.int64)
        mask = offsets[None, :] < self.num_points[:, None]
        return np.where(mask, self.first_point[:, None] + offsets[None, :], 0), mask

    def padded_points(self) -> tuple[FloatArray, BoolArray]:
        """Every segment's (x, y) points, padded: ((S, P, 2) float64 metres, 0 where padded; (S, P) bool mask)."""
        indices, mask = self.padded_point_indices()
        if not len(self.point_x):
            return np.zeros((*indices.shape, 2)), mask
        points = np.stack([self.point_x[indices], self.point_y[indices]], axis=-1)
        return np.where(mask[..., None], points, 0.0), mask


def string_runs(column: pa.ChunkedArray | pa.Array) -> tuple[IntArray, pa.Array]:
    """Runs of equal consecutive values of a (non-dictionary) string column.

    Returns:
        ``(starts, values)``: (R,) int64 first row of every run and the (R,) run values. Consecutive runs
        always differ. Found by comparing neighbouring rows (compiled when the kernels are built, else
        Arrow's run-end encoding), chunk by chunk, without copying or hashing the column.
    """
    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    pieces, offset = [], 0
    for chunk in chunks:
        if len(chunk) == 0:
            continue
        width = {pa.string(): 4, pa.large_string(): 8}.get(chunk.type)
        if kernels.fast is not None and width is not None and chunk.null_count == 0:
            _, offsets, data = chunk.buffers()
            offsets = np.frombuffer(offsets, dtype=np.int32 if width == 4 else np.int64)
            offsets = offsets[chunk.offset : chunk.offset + len(chunk) + 1]
            starts = np.frombuffer(kernels.fast.string_runs(offsets, data or b"", width == 8), dtype=np.int64)
        else:
            run_ends = pc.run_end_encode(chunk, run_end_type=pa.int64()).run_ends.to_numpy()
            starts = np.concatenate([[0], run_ends[:-1]])
        pieces.append(starts + offset)
        offset += len(chunk)
    if not pieces:
        return np.zeros(0, dtype=np.int64), pa.array([], type=column.type)
    starts = np.concatenate(pieces)
    values = pc.take(column, pa.array(starts))
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if len(pieces) > 1:  # a run may continue across a chunk boundary
        repeated = pc.fill_null(pc.equal(values[1:], values[:-1]), False).to_numpy(zero_copy_only=False)
        if repeated.any():
            keep = np.concatenate([[True], ~repeated])
            starts, values = starts[keep], values.filter(pa.array(keep))
    return starts, values


def scenario_codes(
    column: pa.ChunkedArray | pa.Array, table: str = "map"
) -> tuple[tuple[str, ...], Int32Array]:
    """Scenario ids in order of appearance and the (M,) int32 position of every row's scenario in them.

    Works on plain or dictionary-encoded string columns (read with ``read_dictionary``): either way it
    only finds where consecutive rows differ (a run-end encoding) and hashes one id per run, never one
    per row. Rows must be grouped by scenario; otherwise ``InputError`` names the first row that breaks
    the grouping.
    """
    if len(column) == 0:
        return (), np.zeros(0, dtype=np.int32)
    if pa.types.is_dictionary(column.type):
        if isinstance(column, pa.ChunkedArray):
            column = column.unify_dictionaries().combine_chunks()
        indices = column.indices.to_numpy(zero_copy_only=False)
        starts = np.concatenate([[0], np.flatnonzero(indices[1:] != indices[:-1]) + 1])
        run_values = column.dictionary.take(pa.array(indices[starts]))
    else:
        starts, run_values = string_runs(column)
    encoded = pc.dictionary_encode(run_values)
    heads = encoded.indices.to_numpy(zero_copy_only=False)
    order = np.argsort(heads, kind="stable")
    repeated = order[1:][heads[order][1:] == heads[order][:-1]]  # runs of a scenario seen before
    if repeated.size:
        bad = int(repeated.min())
        raise InputError(
            "rows are not grouped by scenario",
            table=table,
            row=int(starts[bad]),
            scenario_id=run_values[bad].as_py(),
        )
    lengths = np.diff(np.append(starts, len(column)))
    codes = np.repeat(np.arange(starts.size, dtype=np.int32), lengths)
    return tuple(run_values.to_pylist()), codes


def _row_type_codes(column: pa.ChunkedArray, scenario_ids: tuple[str, ...], codes: Int32Array) -> Int8Array:
    """(M,) int8 polyline type code of every row; a dictionary column maps its few values, not its rows.

    ``codes`` are the rows' (M,) int32 scenario positions in ``scenario_ids`` (for the error's scenario).
    """
    if pa.types.is_dictionary(column.type):
        combined = column.unify_dictionaries().combine_chunks()
        indices = combined.indices.to_numpy(zero_copy_only=False)
        known = pc.index_in(combined.dictionary.cast(pa.string()), value_set=pa.array(list(POLYLINE_TYPES)))
        if known.null_count:  # name the first row that uses an unknown value
            unknown_value = known.is_null().to_numpy(zero_copy_only=False)
            if unknown_value[indices].any():
                row = int(np.flatnonzero(unknown_value[indices])[0])
                _type_codes(
                    combined.dictionary.take(pa.array([indices[row]])).cast(pa.string()),
                    scenario_ids,
                    codes[row : row + 1],
                )
        return known.fill_null(0).to_numpy(zero_copy_only=False).astype(np.int8)[indices]
    # Types are constant along a polyline: look up one value per run of equal rows, not per row.
    starts, values = string_runs(column)
    run_codes = _type_codes(values, scenario_ids, codes[starts])
    return np.repeat(run_codes, np.diff(np.append(starts, len(column))))


def _take_strings(column: pa.ChunkedArray, rows: IntArray) -> pa.Array:
    """``column[rows]`` ((N,) int64 rows) as plain strings (dictionary-encoded columns decoded for these rows only)."""
    taken = pc.take(column, pa.array(rows)).combine_chunks()
    return taken.cast(pa.string()) if pa.types.is_dictionary(taken.type) else taken


def _type_codes(types: pa.Array, scenario_ids: tuple[str, ...], scenario_of: Int32Array) -> Int8Array:
    """(N,) int8 polyline type codes of (N,) type names; ``scenario_of`` (N,) int32 names the scenario of an error."""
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
        type_code=np.zeros(0, dtype=np.int8),
        first_point=np.zeros(0, dtype=np.int64),
        first_point_index=empty_int,
        num_points=empty_int,
        centre=np.zeros((0, 2)),
        centre_z=np.zeros(0),
        direction=np.zeros(0),
        has_direction=np.zeros(0, dtype=bool),
        first_row=np.zeros(0, dtype=np.int64),
        points_source=PointArrays(
            x=np.zeros(0),
            y=np.zeros(0),
            segment=np.zeros(0, dtype=np.int64),
            row=np.zeros(0, dtype=np.int64),
            original=np.zeros(0, dtype=bool),
        ),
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
    own_ids, codes = scenario_codes(table.column("scenario_id"))
    if scenario_ids is not None:
        wanted = tuple(str(s) for s in scenario_ids)
        position = {sid: i for i, sid in enumerate(wanted)}
        unknown = [sid for sid in own_ids if sid not in position]
        if unknown:
            raise InputError(
                "map rows name a scenario that is not listed", table="map", scenario_id=unknown[0]
            )
        remap = np.array([position[sid] for sid in own_ids], dtype=np.int32)
        if codes.size and not np.array_equal(remap, np.arange(remap.size)):  # identity: the usual case
            codes = remap[codes]
        if codes.size and np.any(np.diff(codes) < 0):
            row = int(np.flatnonzero(np.diff(codes) < 0)[0]) + 1
            raise InputError(
                "map rows are not in the order of the scenarios",
                table="map",
                row=row,
                scenario_id=wanted[codes[row]],
            )
        own_ids = wanted
    if table.num_rows == 0:
        return _empty_segments(config, own_ids)

    densify_rows = row_types = None
    if config.densify_m is not None and config.densify_types is not None:
        wanted_types = np.isin(np.asarray(POLYLINE_TYPES), config.densify_types)
        row_types = _row_type_codes(table.column("polyline_type"), own_ids, codes)
        densify_rows = wanted_types[row_types]
    sums = _point_sums_c(table, codes, densify_rows, config) if kernels.fast is not None else None
    if sums is None:  # the numpy path (also names the problem when the compiled one found bad rows)
        sums = _point_sums_numpy(table, codes, own_ids, densify_rows, config)
    polyline = sums.polyline
    point = sums.point
    first_point = sums.first_point
    num_points = np.diff(np.append(first_point, sums.num_points_total))
    first_row = sums.first_row
    centre = np.stack([sums.sum_x, sums.sum_y], axis=1) / num_points[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        centre_z = np.where(sums.count_z > 0, sums.sum_z / np.maximum(sums.count_z, 1), np.nan)
    resultant = np.hypot(sums.unit_x, sums.unit_y)
    num_edges = sums.num_edges
    # Edges that cancel out (a segment doubling back on itself) have no meaningful mean direction.
    has_direction = (num_edges > 0) & (resultant > 1e-6 * np.maximum(num_edges, 1))
    direction = np.where(has_direction, np.arctan2(sums.unit_y, sums.unit_x), 0.0)
    direction = np.where(direction >= np.pi, direction - 2 * np.pi, direction)  # atan2 gives (-pi, pi]

    segment_scenario = codes[first_row]
    scenario_offsets = np.searchsorted(segment_scenario, np.arange(len(own_ids) + 1), side="left").astype(
        np.int64
    )
    segment_index = index_within_groups(np.diff(scenario_offsets)).astype(np.int32)

    if row_types is not None:  # already checked and coded per row for densification
        type_code = row_types[first_row]
    else:
        type_code = _type_codes(
            _take_strings(table.column("polyline_type"), first_row), own_ids, segment_scenario
        )
    labels = table.select([c for c in ("polyline_id", "subtype") if c in table.column_names])

    return MapSegments(
        config=config,
        scenario_ids=own_ids,
        scenario_offsets=scenario_offsets,
        segment_index=segment_index,
        scenario_code=segment_scenario.astype(np.int32),
        polyline_index=polyline[first_row].astype(np.int32),
        type_code=type_code,
        first_point=first_point.astype(np.int64),
        first_point_index=point[first_row].astype(np.int32),
        num_points=num_points.astype(np.int32),
        centre=centre,
        centre_z=centre_z,
        direction=direction,
        has_direction=has_direction,
        first_row=first_row,
        points_source=sums.points,
        labels=labels,
    )


__all__ = [
    "MapSegments",
    "PointArrays",
    "SegmentConfig",
    "scenario_codes",
    "segment_config_for",
    "segment_map",
    "string_runs",
]
