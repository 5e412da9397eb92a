"""Polyline resampling, lane centerlines from boundaries, and finite-difference kinematics.

Everything here works on *batches* of ragged polylines stored flat: ``points`` of shape ``(M, D)``
(D = 2 or 3) and ``offsets`` of shape ``(P + 1,)`` where polyline ``p`` is
``points[offsets[p]:offsets[p + 1]]``. There is no Python loop per point or per polyline.

Resampling follows the chordal parameterisation the Argoverse 2 API uses for lane centerlines
(Floater & Surazhsky): the output points are equally spaced in normalised cumulative chord length and
linearly interpolated between the input vertices. Zero-length chords (repeated consecutive vertices)
are dropped first; that changes nothing where the API's result is finite and avoids its 0/0 where a
polyline starts or ends with a repeated vertex.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rmpdata.arrays import AnyArray, BoolArray, FloatArray, IntArray

#: Points per computed lane centerline, as in the Argoverse 2 API (``NUM_CENTERLINE_INTERP_PTS``).
DEFAULT_CENTERLINE_POINTS = 10


def wrap_angle(angle: npt.ArrayLike) -> FloatArray:
    """Angles wrapped to ``[-pi, pi)`` (radians, any shape; NaN stays NaN)."""
    angle = np.asarray(angle, dtype=np.float64)
    finite = np.isfinite(angle)
    # The modulo of NaN is very slow on some CPUs, so only finite values go through it.
    wrapped = (np.where(finite, angle, 0.0) + np.pi) % (2.0 * np.pi) - np.pi
    return np.where(finite, wrapped, np.nan)


def offsets_from_counts(counts: npt.ArrayLike) -> IntArray:
    """Flat-batch offsets of items with ``counts`` (P,) elements each: (P + 1,) int64, starting at 0."""
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _dedupe_consecutive(points: FloatArray, offsets: IntArray) -> tuple[FloatArray, IntArray]:
    """Drop vertices equal to their predecessor in the same polyline. Returns ``(points, offsets)``."""
    num_points = points.shape[0]
    keep = np.ones(num_points, dtype=bool)
    if num_points > 1:
        keep[1:] = np.any(points[1:] != points[:-1], axis=1)
    starts = offsets[:-1][offsets[:-1] < offsets[1:]]
    keep[starts] = True  # the first vertex of every polyline survives
    kept_before = np.concatenate([[0], np.cumsum(keep)])
    return points[keep], kept_before[offsets]


def resample_polylines(points: npt.ArrayLike, offsets: IntArray, num_points: int) -> FloatArray:
    """Resample every polyline to ``num_points`` points equally spaced by chord length.

    Args:
        points: (M, D) float vertices of all polylines, flat.
        offsets: (P + 1,) int polyline boundaries into ``points``; every polyline has >= 1 vertex.
        num_points: points per output polyline (>= 2).

    Returns:
        (P, num_points, D) float64. A polyline whose vertices all coincide gives that vertex repeated.
        The first and last output points are the polyline's first and last vertices.
    """
    points = np.asarray(points, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.int64)
    num_polylines = offsets.shape[0] - 1
    dim = points.shape[1]
    if num_polylines == 0:
        return np.zeros((0, num_points, dim))
    if np.any(offsets[1:] <= offsets[:-1]):
        raise ValueError("every polyline needs at least one vertex")
    points, offsets = _dedupe_consecutive(points, offsets)
    counts = np.diff(offsets)
    polyline_of_point = np.repeat(np.arange(num_polylines), counts)

    # Chord length of the edge that ends at each vertex (0 at a polyline's first vertex).
    edge = np.zeros(points.shape[0])
    if points.shape[0] > 1:
        edge[1:] = np.linalg.norm(points[1:] - points[:-1], axis=1)
    edge[offsets[:-1]] = 0.0
    cumulative = np.cumsum(edge)
    start_length = cumulative[offsets[:-1]]
    total_length = cumulative[offsets[1:] - 1] - start_length
    safe_total = np.where(total_length > 0, total_length, 1.0)
    arc = (cumulative - start_length[polyline_of_point]) / safe_total[polyline_of_point]  # in [0, 1]

    targets = np.linspace(0.0, 1.0, num_points)
    # One sorted key for all polylines: polyline p lives in [2p, 2p + 1], so the searches never mix.
    key = 2.0 * polyline_of_point + arc
    query = (2.0 * np.arange(num_polylines)[:, None] + targets[None, :]).ravel()
    upper = np.searchsorted(key, query, side="right")  # first vertex strictly beyond the target
    first = np.repeat(offsets[:-1], num_points)
    last = np.repeat(offsets[1:] - 1, num_points)
    # The edge (upper - 1, upper), kept inside the polyline (targets 0 and 1 use its end edges).
    upper = np.clip(upper, first + 1, last)
    single = counts == 1
    upper = np.where(np.repeat(single, num_points), first, upper)
    lower = np.where(np.repeat(single, num_points), first, upper - 1)
    span = arc[upper] - arc[lower]
    fraction = np.where(
        span > 0, (np.tile(targets, num_polylines) - arc[lower]) / np.where(span > 0, span, 1.0), 0.0
    )
    out = points[lower] + (points[upper] - points[lower]) * fraction[:, None]
    return out.reshape(num_polylines, num_points, dim)


def interp_arc(points: npt.ArrayLike, num_points: int) -> FloatArray:
    """Resample one polyline, ``(N, D) -> (num_points, D)``, equally spaced by chord length."""
    points = np.asarray(points, dtype=np.float64)
    return resample_polylines(points, np.array([0, points.shape[0]]), num_points)[0]


def lane_centerlines(
    left_points: npt.ArrayLike,
    left_offsets: npt.ArrayLike,
    right_points: npt.ArrayLike,
    right_offsets: npt.ArrayLike,
    num_points: int = DEFAULT_CENTERLINE_POINTS,
) -> tuple[FloatArray, IntArray]:
    """Lane centerlines as the midpoints of the two lane boundaries (the Argoverse 2 construction).

    Both boundaries of a lane are resampled to ``num_points`` points by chord length and averaged point
    by point. Where one boundary has a single vertex (a cul-de-sac), the centerline is the midpoint
    between that vertex and each vertex of the other boundary (as many points as that boundary has),
    as the API's "mid pivot arc" does; unlike the API, which returns 2-D points there, z is kept.

    Args:
        left_points: (M_l, D) left boundary vertices of all lanes, flat (metres).
        left_offsets: (L + 1,) int boundaries of each lane's left polyline in ``left_points``.
        right_points: (M_r, D) right boundary vertices of all lanes, flat (metres).
        right_offsets: (L + 1,) int boundaries of each lane's right polyline in ``right_points``.
        num_points: points per centerline in the regular case.

    Returns:
        ``(points, offsets)``: (K, D) float64 centerline vertices and (L + 1,) int64 offsets.
    """
    left_points = np.asarray(left_points, dtype=np.float64)
    right_points = np.asarray(right_points, dtype=np.float64)
    left_offsets = np.asarray(left_offsets, dtype=np.int64)
    right_offsets = np.asarray(right_offsets, dtype=np.int64)
    dim = left_points.shape[1]
    left_counts = np.diff(left_offsets)
    right_counts = np.diff(right_offsets)
    pivot_left = left_counts == 1
    pivot_right = (right_counts == 1) & ~pivot_left
    regular = ~(pivot_left | pivot_right)

    counts = np.where(regular, num_points, np.where(pivot_left, right_counts, left_counts))
    offsets = offsets_from_counts(counts)
    out = np.empty((int(offsets[-1]), dim))

    if regular.any():
        index = np.flatnonzero(regular)
        left = resample_polylines(*select_polylines(left_points, left_offsets, index), num_points)
        right = resample_polylines(*select_polylines(right_points, right_offsets, index), num_points)
        rows = (offsets[index][:, None] + np.arange(num_points)[None, :]).ravel()
        out[rows] = ((left + right) / 2.0).reshape(-1, dim)
    for pivot_mask, pivot_pts, pivot_off, arc_pts, arc_off in (
        (pivot_left, left_points, left_offsets, right_points, right_offsets),
        (pivot_right, right_points, right_offsets, left_points, left_offsets),
    ):
        if not pivot_mask.any():
            continue
        index = np.flatnonzero(pivot_mask)
        arc, arc_offsets = select_polylines(arc_pts, arc_off, index)
        pivot = np.repeat(pivot_pts[pivot_off[index]], np.diff(arc_offsets), axis=0)
        rows = ragged_rows(offsets[index], np.diff(arc_offsets))
        out[rows] = (pivot + arc) / 2.0
    return out, offsets


def select_polylines(points: AnyArray, offsets: IntArray, index: IntArray) -> tuple[AnyArray, IntArray]:
    """The polylines ``index`` ``(K,)`` of a flat batch ``points`` ``(M, D)`` / ``offsets`` ``(P + 1,)``, as a new flat batch ``(points, offsets)``."""
    counts = offsets[index + 1] - offsets[index]
    rows = ragged_rows(offsets[index], counts)
    return points[rows], offsets_from_counts(counts)


def index_within_groups(counts: npt.ArrayLike) -> IntArray:
    """Concatenated ``arange(count)`` for every count: (sum(counts),) int64, each item's index in its group."""
    counts = np.asarray(counts)
    group_start = np.cumsum(counts) - counts
    return np.arange(int(counts.sum())) - np.repeat(group_start, counts)


def ragged_rows(starts: IntArray, counts: IntArray) -> IntArray:
    """Concatenated ``arange(start, start + count)`` for every pair of ``(G,)`` starts and counts: ``(sum(counts),)`` int64."""
    if int(counts.sum()) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.repeat(starts, counts) + index_within_groups(counts)


def finite_difference_velocity(
    x: FloatArray, y: FloatArray, t: FloatArray, valid: BoolArray, track_start: BoolArray
) -> tuple[FloatArray, FloatArray]:
    """Velocity from positions by finite differences over the real time stamps.

    Rows are flat: tracks are contiguous runs of rows in step order, and ``track_start`` marks the
    first row of each track (or of each segment: :mod:`rmpdata.kinematics` cuts every track at the
    current step, so that no difference crosses it). Inside a run of consecutive valid rows the velocity is the central
    difference ``(p[i+1] - p[i-1]) / (t[i+1] - t[i-1])``; at a run's first and last row it is the
    one-sided difference to its only neighbour. A run of one row has no velocity (NaN); so do
    invalid rows.

    Args:
        x: (R,) x positions in metres (any value where invalid).
        y: (R,) y positions in metres (any value where invalid).
        t: (R,) time of each row in seconds (strictly increasing within a track).
        valid: (R,) bool, the state exists.
        track_start: (R,) bool, the row starts a new track.

    Returns:
        ``(vx, vy)``: (R,) float64 m/s, NaN where undefined.
    """
    valid = np.asarray(valid, dtype=bool)
    has_prev = np.zeros_like(valid)
    has_prev[1:] = valid[1:] & valid[:-1] & ~track_start[1:]
    has_next = np.zeros_like(valid)
    has_next[:-1] = has_prev[1:]
    prev_index = np.where(has_prev, np.arange(valid.size) - 1, np.arange(valid.size))
    next_index = np.where(has_next, np.arange(valid.size) + 1, np.arange(valid.size))
    span = t[next_index] - t[prev_index]
    defined = valid & (has_prev | has_next) & (span > 0)
    safe_span = np.where(defined, span, 1.0)
    with np.errstate(invalid="ignore"):
        vx = np.where(defined, (x[next_index] - x[prev_index]) / safe_span, np.nan)
        vy = np.where(defined, (y[next_index] - y[prev_index]) / safe_span, np.nan)
    return vx, vy


def heading_from_velocity(
    vx: FloatArray, vy: FloatArray, valid: BoolArray, track_start: BoolArray, min_speed: float
) -> FloatArray:
    """Heading (rad, ``[-pi, pi)``) as the direction of motion, held through slow stretches.

    Where the speed is at least ``min_speed`` the heading is ``atan2(vy, vx)``. Below it the direction
    of a position difference is mostly measurement noise, so a slow row takes the heading of the
    nearest earlier fast row of the same run of valid rows, or else the nearest later one; a run that
    is never fast has no heading (NaN). Row layout as in :func:`finite_difference_velocity`.

    Args:
        vx: (R,) velocity x in m/s (NaN where undefined).
        vy: (R,) velocity y in m/s (NaN where undefined).
        valid: (R,) bool, the state exists.
        track_start: (R,) bool, the row starts a new track (or segment).
        min_speed: m/s; slower rows take a neighbouring fast row's heading.

    Returns:
        (R,) float64 radians, NaN where undefined.
    """
    rows = np.arange(vx.size)
    valid = np.asarray(valid, dtype=bool)
    run_start = valid & (track_start | ~np.concatenate([[False], valid[:-1]]))
    run_id = np.cumsum(run_start)  # same id for every row of a run of valid rows
    speed = np.hypot(vx, vy)
    fast = valid & np.isfinite(speed) & (speed >= min_speed)
    raw = wrap_angle(np.arctan2(vy, vx))

    earlier = np.maximum.accumulate(np.where(fast, rows, -1))
    later = np.minimum.accumulate(np.where(fast, rows, vx.size)[::-1])[::-1]
    earlier_ok = (earlier >= 0) & (run_id[np.maximum(earlier, 0)] == run_id)
    later_ok = (later < vx.size) & (run_id[np.minimum(later, vx.size - 1)] == run_id)
    source = np.where(earlier_ok, earlier, np.where(later_ok, later, -1))
    heading = np.where(valid & (source >= 0), raw[np.maximum(source, 0)], np.nan)
    return heading


def fill_undefined_heading(
    heading: FloatArray, x: FloatArray, y: FloatArray, valid: BoolArray, track_start: BoolArray
) -> FloatArray:
    """Give every valid row a heading: where ``heading`` is NaN, use the direction of the run's net motion.

    A run of consecutive valid rows that never moved fast enough for :func:`heading_from_velocity`
    (a parked car, a pedestrian standing) takes the direction from its first to its last position;
    a run with no net displacement (a single observation, or no motion at all) gets 0. These values
    say nothing about the object's real orientation; they exist because the schema requires a finite
    heading on valid rows. Row layout as in :func:`finite_difference_velocity`.

    Args:
        heading: (R,) radians, NaN where undefined (e.g. from :func:`heading_from_velocity`).
        x: (R,) x positions in metres.
        y: (R,) y positions in metres.
        valid: (R,) bool, the state exists.
        track_start: (R,) bool, the row starts a new track (or segment).

    Returns:
        (R,) float64 radians in ``[-pi, pi)``, NaN exactly where ``valid`` is false.
    """
    valid = np.asarray(valid, dtype=bool)
    out = np.where(valid, heading, np.nan)
    missing = valid & ~np.isfinite(out)
    if not missing.any():
        return out
    run_start = valid & (track_start | ~np.concatenate([[False], valid[:-1]]))
    run_id = np.cumsum(run_start) - 1
    rows = np.flatnonzero(valid)
    first = np.flatnonzero(run_start)
    last = np.zeros(first.size, dtype=np.int64)
    np.maximum.at(last, run_id[rows], rows)
    dx = x[last] - x[first]
    dy = y[last] - y[first]
    net = np.where(np.hypot(dx, dy) > 0, wrap_angle(np.arctan2(dy, dx)), 0.0)
    out[missing] = net[run_id[missing]]
    return out
