"""Straightforward per-trajectory Python implementations of the same metric definitions.

They follow the official C++/Python code's control flow literally (one object, one mode, one step, one
obstacle at a time, plain ``math``), so they serve as the oracle of the vectorised modules in the tests
and as the named baseline of ``bench/bench_metrics.py``. They are slow on purpose; do not use them to
score a split.
"""

from __future__ import annotations

import math

import numpy as np

from rmpdata.arrays import FloatArray
from rmpdata.metrics.waymo import (
    NUM_TRAJECTORY_TYPES,
    OBJECT_TYPE_NAMES,
    REPORTED_OBJECT_TYPES,
    TrajectoryType,
    WaymoGroundTruth,
    WaymoMetricsConfig,
    WaymoPredictionBatch,
)


def _f32(x: float) -> float:
    return float(np.float32(x))


def _speed_scale(speed: float, config: WaymoMetricsConfig) -> float:
    lo, hi = config._value(config.speed_lower_bound), config._value(config.speed_upper_bound)
    s_lo, s_hi = config._value(config.speed_scale_lower), config._value(config.speed_scale_upper)
    if speed < lo:
        return s_lo
    if speed > hi:
        return s_hi
    return s_lo + (s_hi - s_lo) * (speed - lo) / (hi - lo)


def _box_corners(
    cx: float, cy: float, heading: float, length: float, width: float
) -> list[tuple[float, float]]:
    c, s = math.cos(heading), math.sin(heading)
    out = []
    for dl, dw in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        x = cx + dl * length / 2 * c - dw * width / 2 * s
        y = cy + dl * length / 2 * s + dw * width / 2 * c
        out.append((x, y))
    return out


def _clip(subject: list[tuple[float, float]], clip: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Sutherland-Hodgman clipping of a convex polygon by a convex counter-clockwise polygon."""
    output = subject
    for i in range(len(clip)):
        ax, ay = clip[i]
        bx, by = clip[(i + 1) % len(clip)]
        inputs, output = output, []
        if not inputs:
            break

        def side(
            p: tuple[float, float], ax: float = ax, ay: float = ay, bx: float = bx, by: float = by
        ) -> float:
            return (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax)

        for j in range(len(inputs)):
            cur, prev = inputs[j], inputs[j - 1]
            sc, sp = side(cur), side(prev)
            if sc >= 0:
                if sp < 0:
                    output.append(_intersect(prev, cur, sp, sc))
                output.append(cur)
            elif sp >= 0:
                output.append(_intersect(prev, cur, sp, sc))
    return output


def _intersect(p: tuple[float, float], q: tuple[float, float], sp: float, sq: float) -> tuple[float, float]:
    t = sp / (sp - sq)
    return (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]))


def _area(poly: list[tuple[float, float]]) -> float:
    total = 0.0
    for i in range(len(poly)):
        x1, y1 = poly[i - 1]
        x2, y2 = poly[i]
        total += x1 * y2 - x2 * y1
    return abs(total) / 2.0


def box_intersection_area(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Intersection area (m^2) of two oriented boxes ``(cx, cy, heading, length, width)``."""
    if a[3] <= 0 or a[4] <= 0 or b[3] <= 0 or b[4] <= 0:
        return 0.0
    return _area(_clip(_box_corners(*a), _box_corners(*b)))


def classify_track(
    valid: list[bool],
    xy: list[tuple[float, float]],
    heading: list[float],
    velocity: list[tuple[float, float]],
    start: int,
    version: str = "current",
) -> int:
    """``ClassifyTrack`` for one track; -1 when unclassifiable."""
    last = -1
    for i in range(len(valid) - 1, start, -1):
        if valid[i]:
            last = i
            break
    if last == -1 or not valid[start]:
        return -1
    dxw = xy[last][0] - xy[start][0]
    dyw = xy[last][1] - xy[start][1]
    displacement = math.hypot(dxw, dyw)
    h0 = _f32(heading[start])
    diff = _f32(_f32(heading[last]) - h0)  # float - float
    if version == "current":
        diff = _wrap_angle_float32(diff)
    c, s = math.cos(-h0), math.sin(-h0)
    dx_double = c * dxw - s * dyw
    dy_double = s * dxw + c * dyw
    dx = _f32(dx_double)
    dy = _f32(dy_double)
    speed = max(
        math.hypot(_f32(velocity[start][0]), _f32(velocity[start][1])),
        math.hypot(_f32(velocity[last][0]), _f32(velocity[last][1])),
    )
    speed = _f32(speed)
    stationary_d, straight_lat, u_turn = (3.0, 2.5, 0.0) if version == "current" else (5.0, 5.0, -5.0)
    straight_h = _f32(math.pi / 6)
    if speed < 2.0 and displacement < stationary_d:
        return TrajectoryType.STATIONARY
    if abs(diff) < straight_h:
        if abs(dy_double) < straight_lat:  # the C++ code reads normalized_delta.y() (double) here
            return TrajectoryType.STRAIGHT
        return TrajectoryType.STRAIGHT_RIGHT if dy < 0 else TrajectoryType.STRAIGHT_LEFT
    if version == "current":
        if dy < 0:
            return TrajectoryType.RIGHT_U_TURN if dx < u_turn else TrajectoryType.RIGHT_TURN
    elif diff < -straight_h and dy < 0:
        # legacy: normalized_delta.x() (double) for the right U-turn
        return TrajectoryType.RIGHT_U_TURN if dx_double < u_turn else TrajectoryType.RIGHT_TURN
    return TrajectoryType.LEFT_U_TURN if dx < u_turn else TrajectoryType.LEFT_TURN


def _wrap_angle_float32(angle: float) -> float:
    """``NormalizeAngle<float>`` one float32 operation at a time: PositiveModulo(x + pi, 2 pi) - pi."""
    f = np.float32
    low, high = f(-math.pi), f(math.pi)
    span = f(high - low)
    x = f(f(angle) - low)
    quotient = f(np.trunc(f(x * f(f(1.0) / span))))
    modulo = f(x - f(quotient * span))
    if modulo < 0:
        shifted = f(span + modulo)
        modulo = f(0.0) if shifted >= span else shifted
    return float(f(modulo + low))


def reference_average_precision(
    samples: list[tuple[float, bool]], num_gt: int, float32: bool = True
) -> float:
    """The official backward walk over the PR curve, literally.

    Precision, recall and their products are floats when ``float32`` (as ``PrSample`` and
    ``ComputeMeanAveragePrecision``); the total is a double.

    Args:
        samples: (score, is true positive) of every prediction.
        num_gt: how many ground-truth objects the recall counts against.
        float32: round like the official float32 arithmetic.
    """
    if not samples:
        return 0.0
    f = _f32 if float32 else float
    samples = sorted(samples, key=lambda s: (-s[0], s[1]))
    curve = []
    tp = 0
    for i, (_, is_tp) in enumerate(samples):
        tp += int(is_tp)
        curve.append((f(tp / (i + 1)), f(tp / num_gt) if num_gt else 0.0))
    highest = curve[-1]
    area = 0.0
    for i in range(len(curve) - 1, -1, -1):
        if curve[i][0] > highest[0]:
            area += f(highest[0] * f(highest[1] - curve[i][1]))
            highest = curve[i]
    return area + f(highest[1] * highest[0])


_OBJECT_PRIORITY = {0: 0, 4: 1, 1: 2, 2: 3, 3: 4}
_TRAJECTORY_PRIORITY = {0: 0, 1: 1, 3: 2, 2: 3, 7: 4, 5: 5, 4: 6, 6: 7}


def _object_ade(gt: WaymoGroundTruth, row: int, path: list, m: int, final: bool) -> float | None:
    """ADE up to (or FDE at) prediction index m of one object; None without valid ground truth."""
    if final:
        if not gt.valid[row, 1 + m]:
            return None
        return math.hypot(path[m][0] - gt.xy[row, 1 + m, 0], path[m][1] - gt.xy[row, 1 + m, 1])
    total, count = 0.0, 0
    for p in range(m + 1):
        if gt.valid[row, 1 + p]:
            total += math.hypot(path[p][0] - gt.xy[row, 1 + p, 0], path[p][1] - gt.xy[row, 1 + p, 1])
            count += 1
    return total / count if count else None


def _path_heading(path: list, p: int, mode: str) -> float:
    if p == 0:
        return math.atan2(path[1][1] - path[0][1], path[1][0] - path[0][0])
    if p == len(path) - 1:
        return math.atan2(path[p][1] - path[p - 1][1], path[p][0] - path[p - 1][0])
    a1 = math.atan2(path[p + 1][1] - path[p][1], path[p + 1][0] - path[p][0])
    a2 = math.atan2(path[p][1] - path[p - 1][1], path[p][0] - path[p - 1][0])
    if mode == "circular":
        return math.atan2(math.sin(a1) + math.sin(a2), math.cos(a1) + math.cos(a2))
    return (a1 + a2) / 2


def _overlaps(gt: WaymoGroundTruth, row: int, path: list, m: int, tracks: list[int], mode: str) -> bool:
    """``ComputeOverlapRate`` for one object's path up to prediction index m."""
    for p in range(m + 1):
        box = (
            path[p][0],
            path[p][1],
            _path_heading(path, p, mode),
            float(gt.length[row, 1 + p]),
            float(gt.width[row, 1 + p]),
        )
        for o in tracks:
            if o == row or not gt.valid[o, 0] or not gt.valid[o, 1 + p]:
                continue
            other = (
                float(gt.xy[o, 1 + p, 0]),
                float(gt.xy[o, 1 + p, 1]),
                _f32(gt.heading[o, 1 + p]),
                float(gt.length[o, 1 + p]),
                float(gt.width[o, 1 + p]),
            )
            # Cheap reject first, like the op's MaybeHasIntersectionWith.
            reach = math.hypot(box[3], box[4]) / 2 + math.hypot(other[3], other[4]) / 2
            if math.hypot(box[0] - other[0], box[1] - other[1]) >= reach:
                continue
            if box_intersection_area(box, other) > 0:
                return True
    return False


def _joint_match(
    gt: WaymoGroundTruth,
    objects: list[tuple[int, int]],
    traj: dict,
    k: int,
    m_i: int,
    scale: dict[int, float],
    config: WaymoMetricsConfig,
) -> bool | None:
    """``IsTruePositive`` of joint prediction k: None if any object is unmeasurable, else all match."""
    m = config.step_configurations[m_i].measurement_step
    results = []
    for j, row in objects:
        r = _is_match(gt, row, traj[(k, j)][m], m_i, scale[row], config)
        if r is None:
            return None
        results.append(r)
    return all(results)


def reference_waymo_metrics(
    gt: WaymoGroundTruth, preds: WaymoPredictionBatch, config: WaymoMetricsConfig | None = None
) -> dict[str, dict[str, float]]:
    """Waymo metrics of one batch with a Python loop per sample, mode, object, step and obstacle.

    Single-object and joint samples (see :class:`WaymoPredictionBatch`). Returns
    ``{"TYPE_VEHICLE_5": {"min_ade": ..., ..., "soft_map": ...}, ...}`` for the reported types that
    have samples.
    """
    config = config or WaymoMetricsConfig()
    track, joint_xy = preds.joint()
    per_step = [s.measurement_step for s in config.step_configurations]
    stats: dict[tuple[int, int], dict] = {}
    # Tracks of each scenario (the op loops over the scenario's own tracks).
    scenario_tracks: dict[int, list[int]] = {}
    for o in range(gt.valid.shape[0]):
        scenario_tracks.setdefault(int(gt.scenario_index[o]), []).append(o)
    for a in range(track.shape[0]):
        objects = [(j, int(track[a, j])) for j in range(track.shape[1]) if track[a, j] >= 0]
        modes = [k for k in range(joint_xy.shape[1]) if preds.mode_valid[a, k]][: config.max_predictions]
        traj = {
            (k, j): [
                (_r(joint_xy[a, k, j, p, 0], config), _r(joint_xy[a, k, j, p, 1], config))
                for p in range(joint_xy.shape[3])
            ]
            for k in modes
            for j, _ in objects
        }
        conf = {k: _r(preds.confidence[a, k], config) for k in modes}
        otype = 0
        for _, row in objects:
            if _OBJECT_PRIORITY[int(gt.object_type[row])] > _OBJECT_PRIORITY[otype]:
                otype = int(gt.object_type[row])
        bucket, found_type = int(TrajectoryType.STATIONARY), False
        for _, row in objects:
            t = int(gt.trajectory_type[row])
            if t >= 0:
                found_type = True
                if _TRAJECTORY_PRIORITY[t] > _TRAJECTORY_PRIORITY[bucket]:
                    bucket = t
        if not found_type:
            bucket = -1
        elif bucket == TrajectoryType.RIGHT_U_TURN:
            bucket = int(TrajectoryType.RIGHT_TURN)
        # std::hypot of float velocity components is a float speed
        scale = {row: _speed_scale(_r(float(gt.speed[row]), config), config) for _, row in objects}

        for m_i, m in enumerate(per_step):
            st = stats.setdefault(
                (otype, m), {"ade": [], "fde": [], "miss": [], "overlap": [], "pr": {}, "soft": {}, "ngt": {}}
            )
            for key, final in (("ade", False), ("fde", True)):
                best = math.inf
                for k in modes:
                    values = [_object_ade(gt, row, traj[(k, j)], m, final) for j, row in objects]
                    known = [v for v in values if v is not None]
                    if len(known) == len(values):
                        best = min(best, sum(known) / len(known))
                if best < math.inf:
                    st[key].append(best)

            measured = found = False
            for k in modes:
                tp = _joint_match(gt, objects, traj, k, m_i, scale, config)
                if tp is None:
                    continue
                if tp:
                    found = True
                    break
                measured = True
            if found:
                st["miss"].append(0.0)
            elif measured:
                st["miss"].append(1.0)

            # Overlap of the most confident joint prediction's objects.
            # normalised over every submitted mode, as GetNormalizedConfidences does
            # (a float accumulator and a float division in the op)
            total_conf = 0.0
            for k in range(joint_xy.shape[1]):
                if preds.mode_valid[a, k]:
                    total_conf = _r(total_conf + _r(preds.confidence[a, k], config), config)
            norm = {
                k: (1.0 / len(modes) if total_conf == 0 else _r(conf[k] / total_conf, config)) for k in modes
            }
            chosen = max(modes, key=lambda k: (norm[k], -k))
            tracks = scenario_tracks[int(gt.scenario_index[objects[0][1]])]
            hit = any(
                _overlaps(gt, row, traj[(chosen, j)], m, tracks, config.overlap_heading) for j, row in objects
            )
            st["overlap"].append(1.0 if hit else 0.0)

            # mAP / Soft mAP samples.
            if bucket < 0:
                continue
            taken = already = False
            for k in sorted(modes, key=lambda k: -conf[k]):
                tp = _joint_match(gt, objects, traj, k, m_i, scale, config)
                if tp is None:
                    continue
                st["pr"].setdefault(bucket, []).append((conf[k], tp and not already))
                if not (tp and already):
                    st["soft"].setdefault(bucket, []).append((conf[k], tp and not already))
                already = already or tp
                taken = True
            if taken:
                st["ngt"][bucket] = st["ngt"].get(bucket, 0) + 1
    out: dict[str, dict[str, float]] = {}
    for (otype, m), st in stats.items():
        if otype not in REPORTED_OBJECT_TYPES:
            continue

        def mean(v: list[float]) -> float:
            return sum(v) / len(v) if v else 0.0

        def m_ap(samples: dict, ngt: dict = st["ngt"]) -> float:
            aps = [
                reference_average_precision(samples[b], ngt.get(b, 0), config.float32_like_official)
                for b in range(NUM_TRAJECTORY_TYPES)
                if samples.get(b)
            ]
            return sum(aps) / len(aps) if aps else 0.0

        out[f"{OBJECT_TYPE_NAMES[otype]}_{m}"] = {
            "min_ade": mean(st["ade"]),
            "min_fde": mean(st["fde"]),
            "miss_rate": mean(st["miss"]),
            "overlap_rate": mean(st["overlap"]),
            "map": m_ap(st["pr"]),
            "soft_map": m_ap(st["soft"]),
        }
    return out


def _is_match(
    gt: WaymoGroundTruth,
    row: int,
    point: tuple[float, float],
    m_i: int,
    scale: float,
    config: WaymoMetricsConfig,
) -> bool | None:
    """``IsTruePositive`` for one single-object joint prediction; None when not measurable."""
    m = config.step_configurations[m_i].measurement_step
    if not gt.valid[row, 1 + m]:
        return None
    dx = point[0] - gt.xy[row, 1 + m, 0]
    dy = point[1] - gt.xy[row, 1 + m, 1]
    h = _f32(gt.heading[row, 1 + m])
    lon = dx * math.cos(h) + dy * math.sin(h)
    lat = -dx * math.sin(h) + dy * math.cos(h)
    step_cfg = config.step_configurations[m_i]
    return not (
        abs(lat) / scale > config._value(step_cfg.lateral_miss_threshold)
        or abs(lon) / scale > config._value(step_cfg.longitudinal_miss_threshold)
    )


def _r(value: float, config: WaymoMetricsConfig) -> float:
    return _f32(value) if config.float32_like_official else float(value)


def reference_argoverse_single(
    predictions: FloatArray,
    gt: FloatArray,
    probabilities: FloatArray | None,
    k: int,
    miss_threshold: float = 2.0,
    version: str = "av2",
) -> dict[str, float]:
    """AV1 ``get_displacement_errors_and_miss_rate`` semantics, one sequence at a time.

    Args:
        predictions: (A, M, T, 2) predicted positions [m] of A agents, M modes, T steps.
        gt: (A, T, 2) true positions [m].
        probabilities: (A, M) mode probabilities, or None (modes in their given order).
        k: how many modes count (the most probable ones when probabilities are given).
        miss_threshold: final displacement [m] above which a prediction misses.
        version: ``av1`` adds the probability-weighted p-minADE/p-minFDE/p-MR; ``av2`` has Brier only.
    """
    sums: dict[str, float] = {}
    n = predictions.shape[0]
    for a in range(n):
        num = min(k, predictions.shape[1])
        if probabilities is not None:
            order = sorted(range(predictions.shape[1]), key=lambda i: -probabilities[a, i])[:num]
            kept = [probabilities[a, i] for i in order]
            total = sum(kept)
            probs = [p / total for p in kept]
        else:
            order = list(range(num))
            probs = None
        best, best_fde, best_ade = 0, math.inf, math.inf
        for j, i in enumerate(order):
            errs = [
                math.hypot(predictions[a, i, t, 0] - gt[a, t, 0], predictions[a, i, t, 1] - gt[a, t, 1])
                for t in range(gt.shape[1])
            ]
            if errs[-1] < best_fde:
                best, best_fde, best_ade = j, errs[-1], sum(errs) / len(errs)
        values = {"minADE": best_ade, "minFDE": best_fde, "MR": float(best_fde > miss_threshold)}
        if probs is not None:
            p = probs[best]
            values["brier-minADE"] = best_ade + (1 - p) ** 2
            values["brier-minFDE"] = best_fde + (1 - p) ** 2
            if version == "av1":
                penalty = min(-math.log(p) if p > 0 else math.inf, -math.log(0.05))
                values["p-minADE"] = best_ade + penalty
                values["p-minFDE"] = best_fde + penalty
                values["p-MR"] = 1.0 if best_fde > miss_threshold else 1 - p
        for key, v in values.items():
            sums[key] = sums.get(key, 0.0) + v
    return {f"{key}_{k}": v / n for key, v in sums.items()}
