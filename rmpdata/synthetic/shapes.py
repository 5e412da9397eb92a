"""Geometry helpers of the scene builder, in the local frame (metres): arc length, resampling, tangents and normals, offsets, Hermite curves."""

from __future__ import annotations

import math

import numpy as np

from rmpdata.arrays import FloatArray, IntArray
from rmpdata.geometry import index_within_groups

# --------------------------------------------------------------------------------------------------
# Geometry helpers (local frame, metres; every point array is float64)


def _arc_length(points: FloatArray) -> FloatArray:
    """Cumulative arc length (N,) in the x-y plane of a polyline (N, D >= 2); other columns ride along."""
    d = np.diff(points[:, :2], axis=0)
    out = np.empty(len(points))
    out[0] = 0.0
    np.cumsum(np.hypot(d[:, 0], d[:, 1]), out=out[1:])
    return out


def _resample(points: FloatArray, spacing: float) -> FloatArray:
    """Resample a polyline (N, D) to points evenly spaced in x-y (M, D), M >= 2, spacing <= ``spacing``.

    The other columns (height offset, speed, ...) are interpolated linearly.
    """
    flat, _ = _resample_batch(points, np.array([len(points)]), spacing)
    return flat


def _resample_batch(flat: FloatArray, counts: IntArray, spacing: float) -> tuple[FloatArray, IntArray]:
    """Resample K polylines stored end to end in ``flat`` (sum(counts), D), like :func:`_resample` each.

    The polylines are laid out on one long arc-length axis with gaps between them, so one ``np.interp``
    per column resamples all of them. Returns the resampled polylines end to end (M, D) float64 and their
    point counts (K,) int64.
    """
    counts = np.asarray(counts, dtype=np.int64)
    first = np.concatenate(([0], np.cumsum(counts)[:-1]))
    last = first + counts - 1
    owner = np.repeat(np.arange(len(counts)), counts)
    d = np.diff(flat[:, :2], axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    seg[last[:-1]] = 0.0
    s = np.empty(len(flat))
    s[0] = 0.0
    np.cumsum(seg, out=s[1:])
    start = s[first]
    length = s[last] - start
    new_counts = np.maximum(np.ceil(length / spacing).astype(np.int64), 1) + 1
    step = length / (new_counts - 1)
    base = np.concatenate(([0.0], np.cumsum(length + 1.0)[:-1]))
    axis = s - start[owner] + base[owner]
    keep = np.ones(len(flat), dtype=bool)
    keep[1:] = np.diff(axis) > 0.0  # drop repeated points (np.interp needs an increasing axis)
    if not keep.all():
        axis, flat = axis[keep], flat[keep]
    new_first = np.concatenate(([0], np.cumsum(new_counts)[:-1]))
    new_owner = np.repeat(np.arange(len(counts)), new_counts)
    grid = index_within_groups(new_counts) * step[new_owner] + base[new_owner]
    grid[new_first + new_counts - 1] = base + length  # exact end points
    out = np.empty((len(grid), flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.interp(grid, axis, flat[:, c])
    return out, new_counts


def _split(flat: FloatArray, counts: IntArray) -> list[FloatArray]:
    """The K polylines (counts[k], D) stored end to end in ``flat``."""
    return np.split(flat, np.cumsum(counts)[:-1])


def _tangents(points: FloatArray) -> FloatArray:
    """Unit tangents (N, 2) of a polyline (N, >= 2) by central differences (one-sided at the ends)."""
    t = np.empty((len(points), 2))
    t[1:-1] = points[2:, :2] - points[:-2, :2]
    t[0] = points[1, :2] - points[0, :2]
    t[-1] = points[-1, :2] - points[-2, :2]
    t /= np.hypot(t[:, 0], t[:, 1])[:, None]
    return t


def _normals(points: FloatArray) -> FloatArray:
    """Unit left normals (N, 2) of a polyline (N, 2)."""
    t = _tangents(points)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def _offset(points: FloatArray, distance: float) -> FloatArray:
    """The polyline (N, 2) shifted ``distance`` metres to its left (negative: right)."""
    return points + distance * _normals(points)


def _reference_line(
    start: FloatArray, heading: float, length: float, straight: float, curvature: float
) -> FloatArray:
    """A road reference line (N, 2) sampled every 0.25 m: straight, then curving.

    Straight for ``straight`` m, then a constant ``curvature`` (1/m, positive turns left).
    """
    count = max(int(math.ceil(length / 0.25)), 1) + 1
    s = np.linspace(0.0, length, count)
    h = heading + curvature * np.clip(s - straight, 0.0, None)
    h_mid = 0.5 * (h[1:] + h[:-1])
    ds = np.diff(s)
    xy = np.empty((count, 2))
    xy[0] = start
    xy[1:, 0] = start[0] + np.cumsum(ds * np.cos(h_mid))
    xy[1:, 1] = start[1] + np.cumsum(ds * np.sin(h_mid))
    return xy


def _hermite_basis(count: int) -> FloatArray:
    """Cubic Hermite basis (count, 4): weights of p0, m0, p1, m1 at ``count`` even parameters in [0, 1]."""
    t = np.linspace(0.0, 1.0, count)
    return np.stack([2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2], axis=1)


_HERMITE_BASIS = _hermite_basis(64)


def _hermite(p0: FloatArray, d0: FloatArray, p1: FloatArray, d1: FloatArray, scale: float) -> FloatArray:
    """A cubic Hermite curve (64, 2) from ``p0`` heading ``d0`` to ``p1`` heading ``d1`` (unit vectors).

    Tangent magnitudes are ``scale`` times the chord (1.17 approximates a circular quarter turn).
    """
    m = scale * math.hypot(p1[0] - p0[0], p1[1] - p0[1])
    b = _HERMITE_BASIS  # elementwise, not BLAS: bit-identical on every machine
    return b[:, 0:1] * p0 + b[:, 1:2] * (m * d0) + b[:, 2:3] * p1 + b[:, 3:4] * (m * d1)


def _unit(angle: float) -> FloatArray:
    """The (2,) float64 unit vector at ``angle`` radians."""
    return np.array([math.cos(angle), math.sin(angle)])
