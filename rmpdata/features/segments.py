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

About 820 lines, one concept: map segmentation (validate, densify, cut into segments), with the numpy
path beside the compiled one it must equal bit for bit.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.dataset.schema import POLYGON_TYPES, POLYLINE_TYPES
from rmpdata.errors import InputError
from rmpdata.features import kernels
from rmpdata.geometry import index_within_groups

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
        densify_m: when set, first interpolate points so that no edge of a polyline is longer than this
            (metres); ``None`` uses the map's points as they are.
        densify_types: the polyline types densified (``None``: every type).
    """

    max_points: int = 20
    max_gap_m: float = 1.0
    balance_chunks: bool = True
    densify_m: float | None = None
    densify_types: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if int(self.max_points) != self.max_points or self.max_points < 1:
            raise ValueError(f"max_points must be a positive integer, got {self.max_points!r}")
        if not np.isfinite(self.max_gap_m) or self.max_gap_m <= 0:
            raise ValueError(f"max_gap_m must be a positive number of metres, got {self.max_gap_m!r}")
        if self.densify_m is not None and not (np.isfinite(self.densify_m) and self.densify_m > 0):
            raise ValueError(f"densify_m must be a positive number of metres or None, got {self.densify_m!r}")
        if self.densify_types is not None:
            unknown = sorted(set(self.densify_types) - set(POLYLINE_TYPES))
            if unknown:
                raise ValueError(f"densify_types: unknown polyline type(s) {', '.join(unknown)}")
            object.__setattr__(self, "densify_types", tuple(sorted(set(self.densify_types))))

    def as_dict(self) -> dict[str, object]:
        """JSON-able form (for manifests)."""
        return {
            "max_points": int(self.max_points),
            "max_gap_m": float(self.max_gap_m),
            "balance_chunks": bool(self.balance_chunks),
            "densify_m": None if self.densify_m is None else float(self.densify_m),
            "densify_types": None if self.densify_types is None else list(self.densify_types),
        }


#: Sources whose polylines are sparse vertex lists and get densified by default (see the module docstring).
SPARSE_POLYLINE_SOURCES: frozenset[str] = frozenset({"av1", "av2"})
#: Spacing used for them: WOMD's own map sampling.
DEFAULT_DENSIFY_M = 0.5


def segment_config_for(source: str, **overrides: object) -> SegmentConfig:
    """The default segmentation for a dataset ``source`` (``womd``, ``av1``, ``av2``, ``synthetic``).

    P = 20 points and G = 1 m everywhere; Argoverse maps are first densified to 0.5 m, and so are the
    polygons (stored as bare corners) of the other sources. ``overrides`` replace any field.
    """
    types = None if source in SPARSE_POLYLINE_SOURCES else tuple(sorted(POLYGON_TYPES))
    fields: dict[str, object] = {"densify_m": DEFAULT_DENSIFY_M, "densify_types": types, **overrides}
    return SegmentConfig(**fields)  # type: ignore[arg-type]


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
    scenario_offsets: np.ndarray
    segment_index: np.ndarray
    scenario_code: np.ndarray
    polyline_index: np.ndarray
    type_code: np.ndarray
    first_point: np.ndarray
    first_point_index: np.ndarray
    num_points: np.ndarray
    centre: np.ndarray
    centre_z: np.ndarray
    direction: np.ndarray
    has_direction: np.ndarray
    first_row: np.ndarray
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
    def points(self) -> np.ndarray:
        """(M, 2) float64 (x, y) of every point, metres, world frame."""
        return np.stack([self.point_x, self.point_y], axis=1)

    def point_arrays(self) -> PointArrays:
        """The per-point arrays (made on the first call)."""
        source = self.points_source
        if callable(source):
            source = source()
            object.__setattr__(self, "points_source", source)  # frozen dataclass: cache once, by hand
        return source

    @property
    def point_x(self) -> np.ndarray:
        return self.point_arrays().x

    @property
    def point_y(self) -> np.ndarray:
        return self.point_arrays().y

    @property
    def point_segment(self) -> np.ndarray:
        return self.point_arrays().segment

    @property
    def point_row(self) -> np.ndarray:
        return self.point_arrays().row

    @property
    def point_is_original(self) -> np.ndarray:
        return self.point_arrays().original

    @functools.cached_property
    def polyline_id(self) -> np.ndarray:
        """(S,) object (str) the source polyline's id."""
        return self._label("polyline_id")

    @functools.cached_property
    def subtype(self) -> np.ndarray:
        """(S,) object (str or None) the source polyline's subtype (None where the map has no subtype)."""
        if "subtype" not in self.labels.column_names:
            return np.full(len(self), None, dtype=object)
        return self._label("subtype")

    def _label(self, name: str) -> np.ndarray:
        return (
            _take_strings(self.labels.column(name), self.first_row)
            .to_numpy(zero_copy_only=False)
            .astype(object)
        )

    @property
    def polyline_type(self) -> np.ndarray:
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

    def padded_point_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions in ``points`` of every segment's points, padded to ``max_points``.

        Returns:
            indices: (S, P) int64 (0 where padded).
            mask: (S, P) bool True for a real point.
        """
        offsets = np.arange(self.config.max_points, dtype=np.int64)
        mask = offsets[None, :] < self.num_points[:, None]
        return np.where(mask, self.first_point[:, None] + offsets[None, :], 0), mask

    def padded_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Every segment's (x, y) points, padded: ((S, P, 2) float64 metres, 0 where padded; (S, P) bool mask)."""
        indices, mask = self.padded_point_indices()
        if not len(self.point_x):
            return np.zeros((*indices.shape, 2)), mask
        points = np.stack([self.point_x[indices], self.point_y[indices]], axis=-1)
        return np.where(mask[..., None], points, 0.0), mask


def _column_numpy(table: pa.Table, name: str, dtype: type) -> np.ndarray:
    column = table.column(name)
    if column.null_count and name in ("x", "y"):
        raise InputError(
            f"map column {name!r} has {column.null_count} null value(s)", table="map", column=name
        )
    return np.asarray(column.to_numpy(), dtype=dtype)


def string_runs(column: pa.ChunkedArray | pa.Array) -> tuple[np.ndarray, pa.Array]:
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
) -> tuple[tuple[str, ...], np.ndarray]:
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


def _row_type_codes(column: pa.ChunkedArray, scenario_ids: tuple[str, ...], codes: np.ndarray) -> np.ndarray:
    """(M,) int8 polyline type code of every row; a dictionary column maps its few values, not its rows."""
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


def _take_strings(column: pa.ChunkedArray, rows: np.ndarray) -> pa.Array:
    """``column[rows]`` as plain strings (dictionary-encoded columns decoded for these rows only)."""
    taken = pc.take(column, pa.array(rows)).combine_chunks()
    return taken.cast(pa.string()) if pa.types.is_dictionary(taken.type) else taken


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


def _densify(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, same_polyline: np.ndarray, spacing: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Interpolate points on every edge longer than ``spacing``.

    Args:
        x, y, z: (M,) float64 points (z may be NaN).
        same_polyline: (M - 1,) bool edge i (row i -> i + 1) lies inside one polyline and is to be
            densified.
        spacing: the longest edge allowed, metres.

    Returns:
        ``(x, y, z, row)`` for the M' >= M points; ``row`` (M',) int64 is the map row each point is or follows.
    """
    step_x, step_y = np.diff(x), np.diff(y)
    long_edge = same_polyline & (step_x * step_x + step_y * step_y > spacing * spacing)
    if not long_edge.any():
        return x, y, z, np.arange(x.shape[0], dtype=np.int64)
    pieces = np.ones(x.shape[0], dtype=np.int64)
    pieces[:-1][long_edge] = np.ceil(np.hypot(step_x[long_edge], step_y[long_edge]) / spacing).astype(
        np.int64
    )
    row = np.repeat(np.arange(x.shape[0], dtype=np.int64), pieces)
    # Position k of the pieces after a row, as a fraction: 0 for the original point itself.
    fraction = index_within_groups(pieces) / np.repeat(pieces, pieces)
    moved = np.flatnonzero(fraction > 0)
    start, end = row[moved], row[moved] + 1

    def lerp(values: np.ndarray) -> np.ndarray:
        out = values[row]  # original points keep their exact values (and a missing z stays NaN)
        out[moved] += fraction[moved] * (values[end] - values[start])
        return out

    return lerp(x), lerp(y), lerp(z), row


@dataclass(frozen=True)
class PointArrays:
    """The ``M`` points of a segmentation (map rows plus interpolated points), in segment order."""

    x: np.ndarray  # (M,) float64 metres, world frame
    y: np.ndarray  # (M,) float64
    segment: np.ndarray  # (M,) int64 segment of the point
    row: np.ndarray  # (M,) int64 map row the point is (or follows, when interpolated)
    original: np.ndarray  # (M,) bool the point is a map row


@dataclass(frozen=True)
class _Sums:
    """What both segmentation paths produce: per-segment sums, and the points (or how to make them).

    Every sum is accumulated point by point from 0.0 (the order of ``numpy.bincount``), so the compiled
    and the numpy path agree bit for bit.
    """

    polyline: np.ndarray  # (M_rows,) int polyline_index of every map row
    point: np.ndarray  # (M_rows,) int point_index of every map row
    num_points_total: int  # M, after densification
    points: PointArrays | Callable[[], PointArrays]
    first_point: np.ndarray  # (S,) int64
    first_row: np.ndarray  # (S,) int64
    sum_x: np.ndarray  # (S,) float64 sums of the points' x, y
    sum_y: np.ndarray
    sum_z: np.ndarray  # (S,) float64 sum of the finite z, and their count
    count_z: np.ndarray
    unit_x: np.ndarray  # (S,) float64 sums of the unit vectors of the segment's edges
    unit_y: np.ndarray
    num_edges: np.ndarray  # (S,) int64 edges longer than MIN_EDGE_LENGTH_M


def _point_sums_numpy(
    table: pa.Table,
    codes: np.ndarray,
    own_ids: tuple[str, ...],
    densify_rows: np.ndarray | None,
    config: SegmentConfig,
) -> _Sums:
    """Validate the rows, densify, cut and sum with numpy (the reference path; raises on bad rows)."""
    num_rows = table.num_rows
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

    z = np.asarray(table.column("z").to_numpy(), dtype=np.float64) if "z" in table.column_names else None
    if config.densify_m is not None:
        densified = same_polyline if densify_rows is None else same_polyline & densify_rows[:-1]
        x, y, z_dense, row_of = _densify(
            x, y, np.full(num_rows, np.nan) if z is None else z, densified, config.densify_m
        )
        z = None if z is None else z_dense
        num_points_total = x.shape[0]
        same_polyline = (codes[row_of[1:]] == codes[row_of[:-1]]) & (
            polyline[row_of[1:]] == polyline[row_of[:-1]]
        )
        is_original = np.ones(num_points_total, dtype=bool)
        is_original[1:] = row_of[1:] != row_of[:-1]
    else:
        num_points_total = num_rows
        row_of = np.arange(num_rows, dtype=np.int64)
        is_original = np.ones(num_rows, dtype=bool)

    # A "run" is a maximal stretch of a polyline without a gap over max_gap_m.
    step_x, step_y = np.diff(x), np.diff(y)
    step_length = np.sqrt(step_x * step_x + step_y * step_y)
    run_start = np.ones(num_points_total, dtype=bool)
    run_start[1:] = ~same_polyline | (step_length > config.max_gap_m)
    run_first = np.flatnonzero(run_start)
    run_length = np.diff(np.append(run_first, num_points_total))
    # Cut each run into chunks, working on the (few) chunk starts, not on every point: chunk j of a
    # run of n points in c chunks starts at ceil(j n / c) (balanced) or j P (greedy).
    chunks = -(-run_length // config.max_points)  # ceil(n / P) >= 1
    run_of_chunk = np.repeat(np.arange(run_first.size), chunks)
    j = index_within_groups(chunks)
    if config.balance_chunks:
        n, c = run_length[run_of_chunk], chunks[run_of_chunk]
        first_point = run_first[run_of_chunk] + (j * n + c - 1) // c
    else:
        first_point = run_first[run_of_chunk] + j * config.max_points
    num_segments = first_point.size
    segment_start = np.zeros(num_points_total, dtype=np.int64)
    segment_start[first_point[1:]] = 1
    point_segment = np.cumsum(segment_start)

    def per_segment(weights: np.ndarray) -> np.ndarray:
        return np.bincount(point_segment, weights=weights, minlength=num_segments)

    if z is not None:  # nulls are NaN: the mean of the points that have a z
        has_z = np.isfinite(z)
        sum_z, count_z = per_segment(np.where(has_z, z, 0.0)), per_segment(has_z)
    else:
        sum_z = count_z = np.zeros(num_segments)
    # Unit edge vectors; edge i joins points i and i + 1 and belongs to a segment when both its ends do
    # (the edge joining two segments weighs 0).
    inner_edge = np.zeros(num_points_total, dtype=bool)
    inner_edge[:-1] = (point_segment[1:] == point_segment[:-1]) & (step_length > MIN_EDGE_LENGTH_M)
    unit_x = np.zeros(num_points_total)
    unit_y = np.zeros(num_points_total)
    np.divide(step_x, step_length, out=unit_x[:-1], where=inner_edge[:-1])
    np.divide(step_y, step_length, out=unit_y[:-1], where=inner_edge[:-1])
    first_point = first_point.astype(np.int64)
    return _Sums(
        polyline=polyline,
        point=point,
        num_points_total=int(num_points_total),
        points=PointArrays(x=x, y=y, segment=point_segment, row=row_of, original=is_original),
        first_point=first_point,
        first_row=row_of[first_point],
        sum_x=per_segment(x),
        sum_y=per_segment(y),
        sum_z=sum_z,
        count_z=count_z,
        unit_x=per_segment(unit_x),
        unit_y=per_segment(unit_y),
        num_edges=np.bincount(point_segment, weights=inner_edge, minlength=num_segments).astype(np.int64),
    )


def _point_sums_c(
    table: pa.Table, codes: np.ndarray, densify_rows: np.ndarray | None, config: SegmentConfig
) -> _Sums | None:
    """The same as :func:`_point_sums_numpy` in one compiled pass; ``None`` when the rows need the numpy
    path (a column of another type, nulls, or a bad row, which the numpy path then names). The per-point
    arrays are made by a second call, only if they are used."""
    columns = {}
    for name, dtype in (
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("polyline_index", pa.int32()),
        ("point_index", pa.int32()),
    ):
        column = table.column(name)
        if column.type != dtype or column.null_count:
            return None
        columns[name] = _contiguous(column)
    z = None
    if "z" in table.column_names:
        z = np.ascontiguousarray(_contiguous(table.column("z"), nulls=np.nan), dtype=np.float64)
    arguments = (
        columns["x"],
        columns["y"],
        z,
        np.ascontiguousarray(codes, dtype=np.int32),
        columns["polyline_index"],
        columns["point_index"],
        None if densify_rows is None else np.ascontiguousarray(densify_rows, dtype=np.uint8),
        -1.0 if config.densify_m is None else float(config.densify_m),
        int(config.max_points),
        float(config.max_gap_m),
        bool(config.balance_chunks),
        MIN_EDGE_LENGTH_M,
    )
    out = kernels.fast.segment(*arguments, False)
    if isinstance(out, int):
        return None
    total, _, (first, first_row, sx, sy, sz, cz, ux, uy, edges) = out

    def points() -> PointArrays:
        _, (x, y, row, segment, original), _ = kernels.built.segment(*arguments, True)
        return PointArrays(
            x=np.frombuffer(x, dtype=np.float64),
            y=np.frombuffer(y, dtype=np.float64),
            segment=np.frombuffer(segment, dtype=np.int64),
            row=np.frombuffer(row, dtype=np.int64),
            original=np.frombuffer(original, dtype=np.bool_),
        )

    f64, i64 = np.float64, np.int64
    return _Sums(
        polyline=columns["polyline_index"],
        point=columns["point_index"],
        num_points_total=int(total),
        points=points,
        first_point=np.frombuffer(first, dtype=i64),
        first_row=np.frombuffer(first_row, dtype=i64),
        sum_x=np.frombuffer(sx, dtype=f64),
        sum_y=np.frombuffer(sy, dtype=f64),
        sum_z=np.frombuffer(sz, dtype=f64),
        count_z=np.frombuffer(cz, dtype=f64),
        unit_x=np.frombuffer(ux, dtype=f64),
        unit_y=np.frombuffer(uy, dtype=f64),
        num_edges=np.frombuffer(edges, dtype=i64),
    )


def _contiguous(column: pa.ChunkedArray, nulls: float | None = None) -> np.ndarray:
    """A column as one numpy array, without a copy when it is one chunk without nulls."""
    if column.num_chunks == 1 and not column.null_count:
        return column.chunk(0).to_numpy()
    if nulls is not None and column.null_count:
        column = pc.fill_null(column, nulls)
    return column.to_numpy()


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
    num_segments = first_point.size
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
    segment_index = (np.arange(num_segments) - scenario_offsets[segment_scenario]).astype(np.int32)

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
