"""The point pass of map segmentation: check the rows, densify, cut into segments and sum per segment.

Two paths produce the same :class:`_Sums`: :func:`_point_sums_numpy` (the reference, which also names a
bad row) and :func:`_point_sums_c` (one compiled pass, :mod:`rmpdata.features.kernels`). Every sum is
accumulated point by point from 0.0, so they agree bit for bit. :func:`rmpdata.features.segments.segment_map`
turns the sums into :class:`~rmpdata.features.segments.MapSegments`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import AnyArray, BoolArray, FloatArray, Int32Array, IntArray
from rmpdata.errors import InputError
from rmpdata.features import kernels
from rmpdata.features.segment_config import SegmentConfig
from rmpdata.geometry import index_within_groups

#: Below this edge length (m) two consecutive points count as the same point (the edge has no direction).
MIN_EDGE_LENGTH_M = 1e-6


def _column_numpy(table: pa.Table, name: str, dtype: type) -> AnyArray:
    """Map column ``name`` as an (M,) array of ``dtype``; null x or y is an error."""
    column = table.column(name)
    if column.null_count and name in ("x", "y"):
        raise InputError(
            f"map column {name!r} has {column.null_count} null value(s)", table="map", column=name
        )
    return np.asarray(column.to_numpy(), dtype=dtype)


def _densify(
    x: FloatArray, y: FloatArray, z: FloatArray, same_polyline: BoolArray, spacing: float
) -> tuple[FloatArray, FloatArray, FloatArray, IntArray]:
    """Interpolate points on every edge longer than ``spacing``.

    Args:
        x: (M,) float64 point x, metres.
        y: (M,) float64 point y, metres.
        z: (M,) float64 point z, metres (may be NaN).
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

    def lerp(values: FloatArray) -> FloatArray:
        out = values[row]  # original points keep their exact values (and a missing z stays NaN)
        out[moved] += fraction[moved] * (values[end] - values[start])
        return out

    return lerp(x), lerp(y), lerp(z), row


@dataclass(frozen=True)
class PointArrays:
    """The ``M`` points of a segmentation (map rows plus interpolated points), in segment order."""

    x: FloatArray  # (M,) float64 metres, world frame
    y: FloatArray  # (M,) float64 metres
    segment: IntArray  # (M,) int64 segment of the point
    row: IntArray  # (M,) int64 map row the point is (or follows, when interpolated)
    original: BoolArray  # (M,) bool the point is a map row


@dataclass(frozen=True)
class _Sums:
    """What both segmentation paths produce: per-segment sums, and the points (or how to make them).

    Every sum is accumulated point by point from 0.0 (the order of ``numpy.bincount``), so the compiled
    and the numpy path agree bit for bit.
    """

    # int64 from the numpy path, int32 (the schema's type, no copy) from the compiled one.
    polyline: AnyArray  # (M_rows,) int polyline_index of every map row
    point: AnyArray  # (M_rows,) int point_index of every map row
    num_points_total: int  # M, after densification
    points: PointArrays | Callable[[], PointArrays]
    first_point: IntArray  # (S,) int64
    first_row: IntArray  # (S,) int64
    sum_x: FloatArray  # (S,) float64 sums of the points' x, y (m)
    sum_y: FloatArray
    sum_z: FloatArray  # (S,) float64 sum of the finite z (m), and their count (float64)
    count_z: FloatArray
    unit_x: FloatArray  # (S,) float64 sums of the unit vectors of the segment's edges
    unit_y: FloatArray
    num_edges: IntArray  # (S,) int64 edges longer than MIN_EDGE_LENGTH_M


def _point_sums_numpy(
    table: pa.Table,
    codes: Int32Array,
    own_ids: tuple[str, ...],
    densify_rows: BoolArray | None,
    config: SegmentConfig,
) -> _Sums:
    """Validate the rows, densify, cut and sum with numpy (the reference path; raises on bad rows).

    ``codes`` and ``densify_rows`` as in :func:`_point_sums_c`; ``own_ids`` names the scenarios of errors.
    """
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

    def per_segment(weights: AnyArray) -> FloatArray:
        # Weighted, bincount gives float64 (numpy's stubs say intp for every call).
        return cast(FloatArray, np.bincount(point_segment, weights=weights, minlength=num_segments))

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
    table: pa.Table, codes: Int32Array, densify_rows: BoolArray | None, config: SegmentConfig
) -> _Sums | None:
    """The same as :func:`_point_sums_numpy` in one compiled pass, or ``None`` where the numpy path must run.

    ``None`` when the rows need the numpy path (a column of another type, nulls, or a bad row, which the
    numpy path then names). The per-point arrays are made by a second call, only if they are used.

    Args:
        table: the map rows.
        codes: (M,) int32 scenario code of every row.
        densify_rows: (M,) bool rows whose polyline type is densified, or ``None`` for all.
        config: the segmentation config.
    """
    fast = kernels.fast
    if fast is None:
        return None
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
    out = fast.segment(*arguments, False)
    if isinstance(out, int):
        return None
    total, _, (first, first_row, sx, sy, sz, cz, ux, uy, edges) = out

    def points() -> PointArrays:
        _, (x, y, row, segment, original), _ = fast.segment(*arguments, True)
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


def _contiguous(column: pa.ChunkedArray, nulls: float | None = None) -> AnyArray:
    """A column as one (N,) numpy array of its own dtype, without a copy when it is one chunk without nulls."""
    if column.num_chunks == 1 and not column.null_count:
        return column.chunk(0).to_numpy()
    if nulls is not None and column.null_count:
        column = pc.fill_null(column, nulls)
    return column.to_numpy()
