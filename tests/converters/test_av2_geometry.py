"""Chord-length resampling, lane centerlines (the Argoverse 2 construction) and finite differences."""

from __future__ import annotations

import numpy as np

from rmpdata import geometry


def _reference_interp(points: np.ndarray, num: int) -> np.ndarray:
    """A plain per-polyline chordal interpolation, written independently for comparison."""
    chord = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(chord)]) / chord.sum()
    targets = np.linspace(0, 1, num)
    return np.stack([np.interp(targets, arc, points[:, d]) for d in range(points.shape[1])], axis=1)


def test_resample_matches_a_reference_per_polyline() -> None:
    rng = np.random.default_rng(0)
    counts = rng.integers(2, 15, 50)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    points = rng.normal(size=(int(offsets[-1]), 3)) * 10
    out = geometry.resample_polylines(points, offsets, 10)
    assert out.shape == (50, 10, 3)
    for i in range(50):
        np.testing.assert_allclose(
            out[i], _reference_interp(points[offsets[i] : offsets[i + 1]], 10), atol=1e-9
        )


def test_resample_handles_repeated_and_single_vertices() -> None:
    line = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.0]])
    np.testing.assert_allclose(geometry.interp_arc(line, 5), [[0, 0], [0.5, 0], [1, 0], [1.5, 0], [2, 0]])
    np.testing.assert_allclose(geometry.interp_arc(np.array([[3.0, 4.0]]), 4), [[3.0, 4.0]] * 4)
    np.testing.assert_allclose(geometry.interp_arc(np.array([[1.0, 1.0], [1.0, 1.0]]), 3), [[1.0, 1.0]] * 3)


def test_lane_centerlines_average_and_pivot() -> None:
    left = np.array([[0.0, 1.0, 0.0], [10.0, 1.0, 1.0], [3.0, 9.0, 0.0]])
    right = np.array(
        [[0.0, -1.0, 0.0], [5.0, -1.0, 0.5], [10.0, -1.0, 1.0], [2.0, -5.0, 4.0], [4.0, -5.0, 4.0]]
    )
    # Lane 0: 2-point left, 3-point right (regular); lane 1: single-point left (cul-de-sac).
    points, offsets = geometry.lane_centerlines(left, np.array([0, 2, 3]), right, np.array([0, 3, 5]), 5)
    assert offsets.tolist() == [0, 5, 7]
    np.testing.assert_allclose(
        points[:5, :2], np.column_stack([np.linspace(0, 10, 5), np.zeros(5)]), atol=1e-12
    )
    np.testing.assert_allclose(points[:5, 2], np.linspace(0, 1, 5), atol=1e-12)
    np.testing.assert_allclose(points[5:], [[2.5, 2.0, 2.0], [3.5, 2.0, 2.0]])


def test_flat_batch_index_helpers_match_a_loop() -> None:
    counts = np.array([3, 0, 1, 4, 0])
    starts = np.array([10, 99, 5, 20, 7])
    assert geometry.offsets_from_counts(counts).tolist() == [0, 3, 3, 4, 8, 8]
    assert geometry.offsets_from_counts(np.zeros(0, np.int64)).tolist() == [0]
    assert geometry.index_within_groups(counts).tolist() == [i for c in counts for i in range(c)]
    assert geometry.index_within_groups(np.zeros(0, np.int64)).size == 0
    assert geometry.ragged_rows(starts, counts).tolist() == [
        s + i for s, c in zip(starts, counts) for i in range(c)
    ]


def test_wrap_angle() -> None:
    wrapped = geometry.wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi / 2, np.nan, 0.25]))
    np.testing.assert_allclose(wrapped[[0, 1, 2, 4]], [-np.pi, -np.pi, -np.pi / 2, 0.25])
    assert np.isnan(wrapped[3])


def test_finite_differences_and_held_heading() -> None:
    # Two tracks of 6 rows; track 0 has a gap at row 3, track 1 is parked then drives north.
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.4, 0.5] * 2)
    x = np.array([0.0, 1.0, 2.5, 0.0, 4.0, 5.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0])
    y = np.array([0.0] * 6 + [0.0, 0.0, 0.0, 0.1, 0.3, 0.5])
    valid = np.array([True, True, True, False, True, True] + [True] * 6)
    start = np.zeros(12, dtype=bool)
    start[[0, 6]] = True
    vx, vy = geometry.finite_difference_velocity(x, y, t, valid, start)
    np.testing.assert_allclose(vx[:3], [10.0, 2.5 / 0.25, 1.5 / 0.15])
    assert np.isnan(vx[3])
    np.testing.assert_allclose(vx[4:6], [10.0, 10.0])  # a two-row run: one-sided at both ends
    np.testing.assert_allclose(vy[6:], [0.0, 0.0, 0.1 / 0.2, 0.3 / 0.15, 0.4 / 0.2, 0.2 / 0.1], atol=1e-9)
    heading = geometry.heading_from_velocity(vx, vy, valid, start, min_speed=0.9)
    np.testing.assert_allclose(heading[:3], 0.0)
    # The parked rows take the heading of the first fast row of their run (north).
    np.testing.assert_allclose(heading[6:], np.pi / 2, atol=1e-12)


def test_fill_undefined_heading_uses_net_motion_or_zero() -> None:
    heading = np.array([np.nan, np.nan, np.nan, 1.0, np.nan, np.nan])
    x = np.array([0.0, 0.0, 0.0, 5.0, 2.0, 2.0])
    y = np.array([0.0, 0.1, 0.2, 5.0, 3.0, 3.0])
    valid = np.array([True, True, True, True, False, True])
    start = np.array([True, False, False, False, False, False])
    out = geometry.fill_undefined_heading(heading, x, y, valid, start)
    # Rows 0..3 are one run: row 3 keeps its heading, the others take the run's net direction.
    np.testing.assert_allclose(out[:3], np.arctan2(5.0, 5.0))
    assert out[3] == 1.0 and np.isnan(out[4]) and out[5] == 0.0  # a lone observation gets 0


def test_centerlines_agree_with_the_av2_api_on_random_lanes(av2_module) -> None:
    from av2.geometry.interpolate import compute_midpoint_line

    rng = np.random.default_rng(7)
    left_counts = rng.integers(1, 14, 400)
    right_counts = rng.integers(1, 14, 400)
    left_counts[:20] = 1  # cul-de-sacs on either side (the API's mid pivot arc), and both
    right_counts[10:30] = 1
    left = np.round(rng.normal(size=(int(left_counts.sum()), 3)) * 20, 2)  # 1 cm, as the maps
    right = np.round(rng.normal(size=(int(right_counts.sum()), 3)) * 20, 2)
    left_off = np.concatenate([[0], np.cumsum(left_counts)])
    right_off = np.concatenate([[0], np.cumsum(right_counts)])
    inner = np.flatnonzero(left_counts >= 4)
    left[left_off[inner] + 2] = left[left_off[inner] + 1]  # a repeated interior vertex
    points, offsets = geometry.lane_centerlines(left, left_off, right, right_off, 10)
    for lane in range(400):
        api, _ = compute_midpoint_line(
            left[left_off[lane] : left_off[lane + 1]], right[right_off[lane] : right_off[lane + 1]], 10
        )
        ours = points[offsets[lane] : offsets[lane + 1]]
        # The pivot case returns 2-D points in the API; we keep z, x and y must agree.
        np.testing.assert_allclose(ours[:, : api.shape[1]], api, atol=1e-9, err_msg=f"lane {lane}")
