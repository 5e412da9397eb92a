"""Overlap of predicted boxes with other objects' ground-truth boxes (the overlap rate): rotated-rectangle intersection, vectorised over candidate pairs."""

from __future__ import annotations

import numpy as np

from rmpdata.arrays import BoolArray, Float32Array, FloatArray, IntArray
from rmpdata.geometry import index_within_groups
from rmpdata.metrics.waymo.config import WaymoMetricsConfig
from rmpdata.metrics.waymo.inputs import WaymoGroundTruth
from rmpdata.metrics.waymo.trajectory_types import predicted_headings


def boxes_intersect(
    center_a: FloatArray,
    heading_a: FloatArray,
    length_a: FloatArray,
    width_a: FloatArray,
    center_b: FloatArray,
    heading_b: FloatArray,
    length_b: FloatArray,
    width_b: FloatArray,
) -> BoolArray:
    """Whether pairs of oriented boxes intersect with positive area (separating-axis test).

    Two convex boxes with positive area have a positive-area intersection exactly when no edge normal
    separates them, touching included as separated; a box with zero length or width has no area.

    Args:
        center_a: (n, 2) centres of the first boxes [m].
        heading_a: (n,) their headings [rad].
        length_a: (n,) their lengths [m].
        width_a: (n,) their widths [m].
        center_b: (n, 2) centres of the second boxes [m].
        heading_b: (n,) their headings [rad].
        length_b: (n,) their lengths [m].
        width_b: (n,) their widths [m].

    Returns:
        (n,) bool.
    """
    d = center_b - center_a
    ca, sa = np.cos(heading_a), np.sin(heading_a)
    cb, sb = np.cos(heading_b), np.sin(heading_b)
    hla, hwa, hlb, hwb = length_a / 2.0, width_a / 2.0, length_b / 2.0, width_b / 2.0
    cos_rel = np.abs(ca * cb + sa * sb)
    sin_rel = np.abs(sa * cb - ca * sb)
    # Projections of the centre offset onto the four edge normals, against the sum of the radii.
    sep = np.abs(d[:, 0] * ca + d[:, 1] * sa) >= hla + hlb * cos_rel + hwb * sin_rel
    sep |= np.abs(-d[:, 0] * sa + d[:, 1] * ca) >= hwa + hlb * sin_rel + hwb * cos_rel
    sep |= np.abs(d[:, 0] * cb + d[:, 1] * sb) >= hlb + hla * cos_rel + hwa * sin_rel
    sep |= np.abs(-d[:, 0] * sb + d[:, 1] * cb) >= hwb + hla * sin_rel + hwa * cos_rel
    has_area = (length_a > 0) & (width_a > 0) & (length_b > 0) & (width_b > 0)
    return ~sep & has_area


def _overlap_rate_samples(
    gt: WaymoGroundTruth,
    track: IntArray,
    pred_xy: FloatArray,
    confidence: FloatArray,
    mode_valid: BoolArray,
    total_confidence: FloatArray | Float32Array,
    steps: IntArray,
    config: WaymoMetricsConfig,
    chunk_pairs: int,
) -> FloatArray:
    """Overlap measurement (0/1) of each sample at each measurement step (W6). Returns (A, M).

    Args: track (A, J) rows (-1 padding); pred_xy (A, K, J, P, 2); total_confidence (A,) sum over
    all submitted modes (the normaliser; float32 when the op's float arithmetic is replayed, and then
    the division is float32 too).
    """
    num_samples, _, _, num_points, _ = pred_xy.shape
    overlap_at_point = np.zeros((num_samples, num_points), dtype=bool)
    if num_samples:
        # Highest normalised confidence among the first K (uniform when they sum to 0; ties -> first).
        total = total_confidence[:, None]
        uniform = np.broadcast_to(1.0 / mode_valid.sum(axis=1, keepdims=True), confidence.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            # np.divide: the stubs cannot divide an array of the runtime dtype ``total.dtype``.
            normalized = np.where(total == 0.0, uniform, np.divide(confidence.astype(total.dtype), total))
        chosen = np.argmax(np.where(mode_valid, normalized, -np.inf), axis=1)
        sample, obj = np.nonzero(track >= 0)  # every object of every sample, flattened
        rows = track[sample, obj]
        path = pred_xy[sample, chosen[sample], obj]  # (n, P, 2)
        heading = predicted_headings(path, config.overlap_heading)
        length = np.nan_to_num(gt.length[rows, 1:]) * gt.valid[rows, 1:]
        width = np.nan_to_num(gt.width[rows, 1:]) * gt.valid[rows, 1:]
        per_object = np.zeros((rows.size, num_points), dtype=bool)
        _find_overlaps(gt, rows, path, heading, length, width, per_object, chunk_pairs)
        np.logical_or.at(overlap_at_point, sample, per_object)
    # An overlap at any point up to the measurement step counts once.
    cumulative = np.logical_or.accumulate(overlap_at_point, axis=1)
    return cumulative[:, steps].astype(np.float64)


def _find_overlaps(
    gt: WaymoGroundTruth,
    rows: IntArray,
    path: FloatArray,
    heading: FloatArray,
    length: FloatArray,
    width: FloatArray,
    out: BoolArray,
    chunk_pairs: int,
) -> None:
    """Set ``out[a, p]`` where sample a's box at point p overlaps another track's GT box.

    Args: rows (n,) int64 ground-truth row of each predicted object; path (n, P, 2) its chosen mode's
    points [m]; heading (n, P) [rad]; length, width (n, P) its box [m]; out (n, P) bool, written in place;
    chunk_pairs: (object, obstacle) pairs tested per chunk (bounds the memory).
    """
    obstacle = np.flatnonzero(gt.valid[:, 0])  # valid at the current step
    if obstacle.size == 0:
        return
    obs_scenario = gt.scenario_index[obstacle]
    sample_scenario = gt.scenario_index[rows]
    first = np.searchsorted(obs_scenario, sample_scenario, side="left")
    count = np.searchsorted(obs_scenario, sample_scenario, side="right") - first

    # Broad phase on whole trajectories: axis-aligned bounds over all points, padded by the
    # largest half diagonal, must intersect for any step to overlap.
    pred_reach = np.hypot(length, width) / 2.0  # (A, P), 0 for empty boxes
    pred_pad = pred_reach.max(axis=1)
    px, py = path[..., 0], path[..., 1]
    pred_x_lo, pred_x_hi = px.min(axis=1) - pred_pad, px.max(axis=1) + pred_pad
    pred_y_lo, pred_y_hi = py.min(axis=1) - pred_pad, py.max(axis=1) + pred_pad
    o_valid = gt.valid[obstacle, 1:]
    o_xy = gt.xy[obstacle, 1:]
    o_len = gt.length[obstacle, 1:]  # 0 where invalid (a WaymoGroundTruth invariant)
    o_wid = gt.width[obstacle, 1:]
    obs_reach = np.hypot(o_len, o_wid) / 2.0
    obs_pad = obs_reach.max(axis=1)
    # Obstacles never valid in the future get empty bounds (lo = +inf, hi = -inf).
    ox = np.ascontiguousarray(o_xy[..., 0])
    oy = np.ascontiguousarray(o_xy[..., 1])
    obs_x_lo = np.where(o_valid, ox, np.inf).min(axis=1) - obs_pad
    obs_x_hi = np.where(o_valid, ox, -np.inf).max(axis=1) + obs_pad
    obs_y_lo = np.where(o_valid, oy, np.inf).min(axis=1) - obs_pad
    obs_y_hi = np.where(o_valid, oy, -np.inf).max(axis=1) + obs_pad
    has_area = np.asarray((length > 0).any(axis=1))  # (N,); asarray: the stubs allow a scalar
    pred_live = (length > 0) & (width > 0)

    num_samples = rows.size
    start = 0
    cum = np.cumsum(count)
    while start < num_samples:
        # Chunk samples so that a chunk's candidate pairs stay near ``chunk_pairs``.
        base = cum[start - 1] if start else 0
        stop = int(np.searchsorted(cum, base + chunk_pairs, side="right"))
        stop = max(stop, start + 1)
        sel = np.arange(start, min(stop, num_samples))
        start = sel[-1] + 1
        counts = count[sel]
        total = int(counts.sum())
        if total == 0:
            continue
        pair_sample = np.repeat(sel, counts)
        offsets = index_within_groups(counts)
        pair_obs = np.repeat(first[sel], counts) + offsets  # index into ``obstacle``
        keep = (obstacle[pair_obs] != rows[pair_sample]) & has_area[pair_sample]
        keep &= pred_x_lo[pair_sample] < obs_x_hi[pair_obs]
        keep &= obs_x_lo[pair_obs] < pred_x_hi[pair_sample]
        keep &= pred_y_lo[pair_sample] < obs_y_hi[pair_obs]
        keep &= obs_y_lo[pair_obs] < pred_y_hi[pair_sample]
        pair_sample, pair_obs = pair_sample[keep], pair_obs[keep]
        if pair_sample.size == 0:
            continue
        # Narrow phase per (pair, point): both boxes present and their circles overlap ...
        delta = path[pair_sample] - o_xy[pair_obs]  # (pairs, P, 2); NaN where the obstacle is invalid
        reach = pred_reach[pair_sample] + obs_reach[pair_obs]
        with np.errstate(invalid="ignore"):
            near = (
                (delta[..., 0] ** 2 + delta[..., 1] ** 2 < reach**2)
                & pred_live[pair_sample]
                & o_valid[pair_obs]
            )
        pair_index, pt = np.nonzero(near)
        if pair_index.size == 0:
            continue
        # ... then the exact oriented-box test.
        ps, po = pair_sample[pair_index], pair_obs[pair_index]
        ca, cb = path[ps, pt], o_xy[po, pt]
        hit = boxes_intersect(
            ca,
            heading[ps, pt],
            length[ps, pt],
            width[ps, pt],
            cb,
            gt.heading[obstacle[po], 1 + pt].astype(np.float32).astype(np.float64),
            o_len[po, pt],
            o_wid[po, pt],
        )
        out[ps[hit], pt[hit]] = True
