"""Procedural driving scenes in the common schema, for the demo, the tests and the benchmarks.

A scene is a small road network and the agents that use it:

- a signalised main junction (four arms, or three for a T) whose arms run straight and then curve, with
  one to three lanes per direction, optional medians, bike lanes and dedicated left-turn lanes, crosswalks
  on every arm and split-phase traffic lights (green / arrow, yellow, all-red per arm in turn);
- a stop-controlled side street joining one arm at a T junction (stop sign, speed bump);
- sometimes an elevated freeway passing over the scene;
- every map kind of :data:`rmpdata.schema.POLYLINE_TYPES`: lane centres (WOMD lane types, speed limits,
  intersection flags), AV2-style lane boundaries with mark types, WOMD road lines and road edges, stop
  signs, crosswalks, speed bumps, driveways and drivable areas, densely sampled (0.5 m by default);
- vehicles, buses, motorcyclists and cyclists driving lane routes with an intelligent-driver model
  (accelerate, follow, brake for red lights and curves, stop at stop signs, turn through the junction),
  pedestrians walking sidewalks and crosswalks, parked cars and static objects; realistic sizes;
- one self-driving car (fully observed), up to eight fully observed moving targets, and the imperfections
  of real tracks on the others (late starts, early ends, gaps; agents leaving the map become invalid).

Every scene depends only on ``(seed, index)``: generating scenes 0..99 in one call or in chunks gives
identical tables, so workers can generate in parallel. Scenario ids are 16 hex characters of a SHA-256 of
``(seed, index)``. The geometry is built in a local frame and then rotated and translated to a random
world pose, as real datasets use city coordinates.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import math
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata import schema
from rmpdata.geometry import wrap_angle

if TYPE_CHECKING:
    from rmpdata.stage import PartOutput, PartTask, StageSummary

__all__ = [
    "PRESETS",
    "SceneConfig",
    "generate_scene",
    "generate_scenes",
    "iter_scene_batches",
    "scenario_id_for",
    "write_synthetic_dataset",
]

_MPH = 0.44704  # metres per second per mile per hour
_STATE_CODE = {name: code for code, name in enumerate(schema.SIGNAL_STATES)}
_RED = np.array([_STATE_CODE[s] for s in ("stop", "arrow_stop", "flashing_stop")])
_CAUTION = np.array([_STATE_CODE[s] for s in ("caution", "arrow_caution", "flashing_caution")])
_FLOAT32_PI_BELOW = np.nextafter(np.float32(np.pi), np.float32(0.0))  # largest float32 < pi


@dataclass(frozen=True)
class SceneConfig:
    """How synthetic scenes look. Use the presets :meth:`womd`, :meth:`av1`, :meth:`av2` to mimic a source.

    Ranges are inclusive ``(low, high)`` pairs drawn uniformly per scene.
    """

    num_steps: int = 91
    current_step: int = 10
    dt: float = 0.1
    source: str = "synthetic"
    split: str | None = "train"
    city: str | None = "synthetic"
    #: Agents per scene including the sdc, parked cars and static objects.
    num_agents: tuple[int, int] = (60, 80)
    #: At most this many targets (is_target & is_scored) per scene; at least one.
    max_targets: int = 8
    #: Probability that a scene flags two interacting agents as is_interest (else none).
    interest_prob: float = 0.5
    #: Spacing of map polyline points (WOMD: about 0.5 m).
    map_spacing_m: float = 0.5
    #: Lanes longer than this are emitted as consecutive lane pieces (WOMD-like lane segments).
    max_lane_length_m: float = 40.0
    #: Spacing of drivable-area polygon vertices (AV2 areas are coarse).
    drivable_area_spacing_m: float = 2.0
    #: Length of each junction arm beyond its stop line (m).
    arm_length_m: tuple[float, float] = (50.0, 100.0)
    four_way_prob: float = 0.75
    curve_prob: float = 0.4
    bike_lane_prob: float = 0.3
    median_prob: float = 0.25
    left_turn_lane_prob: float = 0.6
    freeway_prob: float = 0.3
    #: Imperfections of non-target, non-sdc tracks (probabilities per track).
    late_start_prob: float = 0.15
    early_end_prob: float = 0.15
    gap_prob: float = 0.15
    #: Probability that a target has a gap or ends early in the *future* (its history stays complete
    #: unless ``target_history_imperfection_prob`` > 0).
    target_future_imperfection_prob: float = 0.05
    target_history_imperfection_prob: float = 0.0

    def __post_init__(self) -> None:
        if self.num_steps < 2:
            raise ValueError(f"SceneConfig: num_steps must be >= 2, got {self.num_steps}")
        if not 0 <= self.current_step < self.num_steps:
            raise ValueError(
                f"SceneConfig: current_step must be in [0, num_steps), got {self.current_step} "
                f"with num_steps {self.num_steps}"
            )
        if not self.dt > 0:
            raise ValueError(f"SceneConfig: dt must be > 0, got {self.dt}")
        low, high = self.num_agents
        if not 2 <= low <= high:
            raise ValueError(f"SceneConfig: num_agents must satisfy 2 <= low <= high, got {self.num_agents}")
        if self.max_targets < 1:
            raise ValueError(f"SceneConfig: max_targets must be >= 1, got {self.max_targets}")
        if not 20.0 <= self.arm_length_m[0] <= self.arm_length_m[1]:
            raise ValueError(
                f"SceneConfig: arm_length_m must satisfy 20 <= low <= high, got {self.arm_length_m}"
            )
        if not self.max_lane_length_m > 0:
            raise ValueError(f"SceneConfig: max_lane_length_m must be > 0, got {self.max_lane_length_m}")
        if not self.map_spacing_m > 0 or not self.drivable_area_spacing_m > 0:
            raise ValueError("SceneConfig: map spacings must be > 0")
        if self.source not in schema.SOURCES:
            raise ValueError(f"SceneConfig: source must be one of {schema.SOURCES}, got {self.source!r}")

    @classmethod
    def womd(cls, **overrides: Any) -> SceneConfig:
        """Waymo Open Motion Dataset layout: 91 steps at 10 Hz, current step 10 (1.1 s history, 8 s future)."""
        return cls(**{"num_steps": 91, "current_step": 10, "dt": 0.1, "split": "training", **overrides})

    @classmethod
    def av1(cls, **overrides: Any) -> SceneConfig:
        """Argoverse 1 layout: 50 steps at 10 Hz, current step 19 (2 s history, 3 s future)."""
        return cls(**{"num_steps": 50, "current_step": 19, "dt": 0.1, "split": "train", **overrides})

    @classmethod
    def av2(cls, **overrides: Any) -> SceneConfig:
        """Argoverse 2 layout: 110 steps at 10 Hz, current step 49 (5 s history, 6 s future)."""
        return cls(**{"num_steps": 110, "current_step": 49, "dt": 0.1, "split": "train", **overrides})


def scenario_id_for(seed: int, index: int) -> str:
    """The scenario id of scene ``index`` under ``seed``: 16 lower-case hex characters (like WOMD ids)."""
    return hashlib.sha256(f"rmpdata.synthetic:{seed}:{index}".encode()).hexdigest()[:16]


def _rng(seed: int, index: int, name: str) -> np.random.Generator:
    """A generator for one named part of one scene, from a stable hash (independent of call chunking)."""
    digest = hashlib.sha256(f"rmpdata.synthetic:{seed}:{index}:{name}".encode()).digest()
    return np.random.default_rng(np.frombuffer(digest, dtype=np.uint32))


# --------------------------------------------------------------------------------------------------
# Geometry helpers (local frame, metres)


def _arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) in the x-y plane of a polyline (N, D >= 2); other columns ride along."""
    d = np.diff(points[:, :2], axis=0)
    out = np.empty(len(points))
    out[0] = 0.0
    np.cumsum(np.hypot(d[:, 0], d[:, 1]), out=out[1:])
    return out


def _resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a polyline (N, D) to points evenly spaced in x-y (M, D), M >= 2, spacing <= ``spacing``;
    the other columns (height offset, speed, ...) are interpolated linearly."""
    flat, _ = _resample_batch(points, np.array([len(points)]), spacing)
    return flat


def _resample_batch(flat: np.ndarray, counts: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample K polylines stored end to end in ``flat`` (sum(counts), D), like :func:`_resample` each.

    The polylines are laid out on one long arc-length axis with gaps between them, so one ``np.interp``
    per column resamples all of them. Returns the resampled polylines end to end (M, D) and their point
    counts (K,).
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
    grid = (np.arange(int(new_counts.sum())) - new_first[new_owner]) * step[new_owner] + base[new_owner]
    grid[new_first + new_counts - 1] = base + length  # exact end points
    out = np.empty((len(grid), flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.interp(grid, axis, flat[:, c])
    return out, new_counts


def _split(flat: np.ndarray, counts: np.ndarray) -> list[np.ndarray]:
    """The K polylines (counts[k], D) stored end to end in ``flat``."""
    return np.split(flat, np.cumsum(counts)[:-1])


def _tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangents (N, 2) of a polyline (N, >= 2) by central differences (one-sided at the ends)."""
    t = np.empty((len(points), 2))
    t[1:-1] = points[2:, :2] - points[:-2, :2]
    t[0] = points[1, :2] - points[0, :2]
    t[-1] = points[-1, :2] - points[-2, :2]
    t /= np.hypot(t[:, 0], t[:, 1])[:, None]
    return t


def _normals(points: np.ndarray) -> np.ndarray:
    """Unit left normals (N, 2) of a polyline (N, 2)."""
    t = _tangents(points)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def _offset(points: np.ndarray, distance: float) -> np.ndarray:
    """The polyline (N, 2) shifted ``distance`` metres to its left (negative: right)."""
    return points + distance * _normals(points)


def _reference_line(
    start: np.ndarray, heading: float, length: float, straight: float, curvature: float
) -> np.ndarray:
    """A road reference line (N, 2) sampled every 0.25 m: straight for ``straight`` m, then a constant
    ``curvature`` (1/m, positive turns left)."""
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


def _hermite_basis(count: int) -> np.ndarray:
    """Cubic Hermite basis (count, 4): weights of p0, m0, p1, m1 at ``count`` even parameters in [0, 1]."""
    t = np.linspace(0.0, 1.0, count)
    return np.stack([2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2], axis=1)


_HERMITE_BASIS = _hermite_basis(64)


def _hermite(p0: np.ndarray, d0: np.ndarray, p1: np.ndarray, d1: np.ndarray, scale: float) -> np.ndarray:
    """A cubic Hermite curve (64, 2) from ``p0`` heading ``d0`` to ``p1`` heading ``d1`` (unit vectors);
    tangent magnitudes are ``scale`` times the chord (1.17 approximates a circular quarter turn)."""
    m = scale * math.hypot(p1[0] - p0[0], p1[1] - p0[1])
    b = _HERMITE_BASIS  # elementwise, not BLAS: bit-identical on every machine
    return b[:, 0:1] * p0 + b[:, 1:2] * (m * d0) + b[:, 2:3] * p1 + b[:, 3:4] * (m * d1)


def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


# --------------------------------------------------------------------------------------------------
# Road network


@dataclass
class _Road:
    """A road: a reference line with ``n_fwd`` lanes along it (right side) and ``n_bwd`` against it."""

    ref: np.ndarray
    n_fwd: int
    n_bwd: int
    lane_width: float
    median: float
    bike: bool
    speed_mph: float
    lane_type: str
    start_node: int | None
    end_node: int | None
    z_offset: float = 0.0
    sidewalks: bool = True
    parking: bool = True
    centre_line: str = "solid_double_yellow"
    #: Whether the innermost lane arriving at the start / end node is a dedicated left-turn lane.
    pocket_at_start: bool = False
    pocket_at_end: bool = False

    bike_width: float = 1.6

    def half_width(self, side: int) -> float:
        """Distance from the reference line to the road edge on the left (+1) or right (-1) side."""
        lanes = self.n_bwd if side > 0 else self.n_fwd
        return self.median / 2 + lanes * self.lane_width + (self.bike_width if self.bike else 0.0)


@dataclass
class _Lane:
    """A lane centre line and what agents and writers need to know about it."""

    points: np.ndarray  # (N, 2)
    width: float
    lane_type: str
    speed_mph: float
    is_intersection: bool
    left_mark: str
    right_mark: str
    z_offset: float = 0.0
    is_bike: bool = False
    successors: list[int] = field(default_factory=list)
    #: Junction node this lane arrives at (None for lanes that leave the map or cross a junction).
    end_node: int | None = None
    #: For connectors: (node, signal group, movement) where movement is "left_pocket", "left", "through".
    signal: tuple[int, int, str] | None = None
    stop_sign: bool = False  # a stop sign controls the end of this lane
    #: A main-road movement through the stop-controlled junction: side-street traffic yields to it.
    priority: bool = False
    polyline: int = -1  # index into the scene's polylines, set when the map is emitted
    #: Every piece's (centre, left boundary, right boundary) polyline indices, in driving order.
    pieces: list[tuple[int, int, int]] = field(default_factory=list)

    @functools.cached_property
    def length(self) -> float:
        """Length of the lane (m)."""
        return float(_arc_length(self.points)[-1])


@dataclass
class _Polyline:
    points: np.ndarray  # (N, 3) local frame
    kind: str
    subtype: str | None = None
    speed_mph: float | None = None
    is_intersection: bool | None = None
    related: list[int] | None = None  # polyline indices, turned into ids at the end
    related_lanes: list[int] | None = None  # lane indices (the lanes' last pieces), turned into ids


_MARK_FOR_LINE = {
    "solid_double_yellow": "double_solid_yellow",
    "broken_single_yellow": "dashed_yellow",
    "passing_double_yellow": "dash_solid_yellow",
    "solid_single_yellow": "solid_yellow",
    "broken_single_white": "dashed_white",
    "solid_single_white": "solid_white",
}


@dataclass
class _Network:
    roads: list[_Road]
    lanes: list[_Lane] = field(default_factory=list)
    polylines: list[_Polyline] = field(default_factory=list)
    #: Pedestrian paths (N, 2) along sidewalks and across crosswalks.
    walkways: list[np.ndarray] = field(default_factory=list)
    #: Parking slots: (point (2,), heading) beside road edges.
    parking: list[tuple[np.ndarray, float]] = field(default_factory=list)
    #: Signalised node: list of groups, each a list of arm indices; and the per-lane signal plans.
    signal_groups: dict[int, list[list[int]]] = field(default_factory=dict)
    signal_lanes: list[int] = field(default_factory=list)
    sidewalks: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)


def _build_roads(rng: np.random.Generator, cfg: SceneConfig) -> tuple[list[_Road], dict[int, np.ndarray]]:
    """The roads of one scene and the centre of each junction node (0: signalised, 1: stop-controlled)."""
    four_way = rng.random() < cfg.four_way_prob
    angles = np.array([0.0, 0.5, 1.0, 1.5]) * np.pi + rng.uniform(-0.17, 0.17, 4)
    # Opposite arms are one road through the junction: arm k + 2 mirrors arm k's lanes, so every lane
    # going straight across has a lane to go to.
    specs = []
    for _ in range(2):
        specs.append(
            dict(
                n_fwd=int(rng.choice([1, 2, 2, 3])),
                n_bwd=int(rng.choice([1, 2, 2, 3])),
                lane_width=float(rng.uniform(3.3, 3.8)),
                median=float(rng.uniform(1.5, 4.0)) if rng.random() < cfg.median_prob else 0.0,
                bike=bool(rng.random() < cfg.bike_lane_prob),
                speed_mph=float(rng.choice([25.0, 30.0, 35.0, 40.0, 45.0])),
                centre_line=str(
                    rng.choice(
                        [
                            "solid_double_yellow",
                            "solid_double_yellow",
                            "broken_single_yellow",
                            "passing_double_yellow",
                        ]
                    )
                ),
            )
        )
    specs += [dict(specs[k], n_fwd=specs[k]["n_bwd"], n_bwd=specs[k]["n_fwd"]) for k in range(2)]
    if not four_way:
        dropped = int(rng.integers(4))
        angles = np.delete(angles, dropped)
        del specs[dropped]

    # The left-turn lane is an extra lane arriving at the junction (so widths are known before the box),
    # only on arms that have a left turn.
    def has_left(k: int) -> bool:
        deltas = [float(wrap_angle(angles[j] - angles[k] - np.pi)) for j in range(len(angles)) if j != k]
        return any(np.pi / 4 <= d <= 0.85 * np.pi for d in deltas)

    pockets = [bool(has_left(k) and rng.random() < cfg.left_turn_lane_prob) for k in range(len(specs))]
    for spec, pocket in zip(specs, pockets):
        spec["n_bwd"] += int(pocket)
    probe = [
        _Road(ref=np.zeros((2, 2)), start_node=0, end_node=None, lane_type="surface_street", **s)
        for s in specs
    ]
    box = max(max(r.half_width(1), r.half_width(-1)) for r in probe) + 3.0
    crosswalk_width = float(rng.uniform(3.0, 4.5))
    stop_radius = box + crosswalk_width + 1.0

    roads: list[_Road] = []
    centres = {0: np.zeros(2)}
    side_arm = int(rng.integers(len(angles)))
    for k, (angle, spec) in enumerate(zip(angles, specs)):
        length = float(rng.uniform(*cfg.arm_length_m))
        straight = float(rng.uniform(0.3, 0.6)) * length
        curvature = 0.0
        if k != side_arm and rng.random() < cfg.curve_prob:
            curvature = float(rng.choice([-1.0, 1.0]) * rng.uniform(1 / 150, 1 / 60))
        start = stop_radius * _unit(angle)
        if k == side_arm:
            # The side street's T junction splits this arm into two roads.
            junction_at = float(rng.uniform(40.0, 55.0))
            length = max(length, junction_at + 25.0)  # room for the road beyond the side street
            minor_box = max(spec["n_fwd"], spec["n_bwd"]) * spec["lane_width"] + spec["median"] / 2 + 2.5
            minor_box = max(minor_box, 6.0)
            centre = (stop_radius + junction_at) * _unit(angle)
            centres[1] = centre
            first = _reference_line(start, angle, junction_at - minor_box, 1e9, 0.0)
            roads.append(_Road(ref=first, start_node=0, end_node=1, lane_type="surface_street", **spec))
            second = _reference_line(
                centre + minor_box * _unit(angle), angle, length - junction_at, straight, curvature
            )
            roads.append(_Road(ref=second, start_node=1, end_node=None, lane_type="surface_street", **spec))
            side = float(rng.choice([-1.0, 1.0]))
            side_angle = angle + side * np.pi / 2 + float(rng.uniform(-0.15, 0.15))
            side_start = centre + minor_box * _unit(side_angle)
            side_ref = _reference_line(side_start, side_angle, float(rng.uniform(40.0, 70.0)), 1e9, 0.0)
            roads.append(
                _Road(
                    ref=side_ref,
                    n_fwd=1,
                    n_bwd=1,
                    lane_width=float(rng.uniform(3.0, 3.5)),
                    median=0.0,
                    bike=False,
                    speed_mph=25.0,
                    lane_type="surface_street",
                    start_node=1,
                    end_node=None,
                    centre_line="broken_single_yellow",
                )
            )
            roads[-3].pocket_at_start = pockets[k]
        else:
            ref = _reference_line(start, angle, length, straight, curvature)
            roads.append(_Road(ref=ref, start_node=0, end_node=None, lane_type="surface_street", **spec))
            roads[-1].pocket_at_start = pockets[k]
    if rng.random() < cfg.freeway_prob:
        # An overpass: long, fast, no junctions, elevated above the surface streets.
        angle = float(rng.uniform(-np.pi, np.pi))
        distance = float(rng.uniform(30.0, 70.0))
        normal = _unit(angle + np.pi / 2)
        half = 150.0
        start = distance * normal - half * _unit(angle)
        ref = _reference_line(start, angle, 2 * half, 1e9, 0.0)
        roads.append(
            _Road(
                ref=ref,
                n_fwd=3,
                n_bwd=3,
                lane_width=3.7,
                median=float(rng.uniform(2.0, 6.0)),
                bike=False,
                speed_mph=float(rng.choice([55.0, 65.0, 70.0])),
                lane_type="freeway",
                start_node=None,
                end_node=None,
                z_offset=float(rng.uniform(6.0, 9.0)),
                sidewalks=False,
                parking=False,
                centre_line="solid_double_yellow",
            )
        )
    return roads, centres


def _road_lanes(net: _Network, road_index: int, spacing: float) -> dict[tuple[str, int], int]:
    """Emit the lanes, road lines and road edges of one road (all offsets of its reference line).

    Returns {("fwd"|"bwd"|"bike_fwd"|"bike_bwd", i): lane index}; i = 0 is the lane nearest the centre.
    """
    road = net.roads[road_index]
    w = road.lane_width
    # (lateral offset, what) for every line of the road; resampled together below.
    specs: list[tuple[float, tuple]] = []
    for direction, count, sign, pocket, end_node in (
        ("fwd", road.n_fwd, -1.0, road.pocket_at_end, road.end_node),
        ("bwd", road.n_bwd, 1.0, road.pocket_at_start, road.start_node),
    ):
        for i in range(count):
            if i == 0:
                left = "none" if road.median > 0 else _MARK_FOR_LINE[road.centre_line]
            else:
                left = "solid_white" if (i == 1 and pocket) else "dashed_white"
            if i == count - 1:
                right = "solid_white" if road.bike else "none"
            else:
                right = "solid_white" if (i == 0 and pocket) else "dashed_white"
            lane = dict(
                width=w, lane_type=road.lane_type, speed_mph=road.speed_mph, left_mark=left, right_mark=right
            )
            specs.append((sign * (road.median / 2 + (i + 0.5) * w), ("lane", (direction, i), end_node, lane)))
        if road.bike:
            lane = dict(
                width=road.bike_width,
                lane_type="bike_lane",
                speed_mph=15.0,
                left_mark="solid_white",
                right_mark="none",
                is_bike=True,
            )
            offset = sign * (road.median / 2 + count * w + road.bike_width / 2)
            specs.append((offset, ("lane", ("bike_" + direction, 0), end_node, lane)))
    if road.median > 0:
        specs.append((road.median / 2, ("line", "road_edge", "road_edge_median")))
        specs.append((-road.median / 2, ("line", "road_edge", "road_edge_median")))
    else:
        specs.append((0.0, ("line", "road_line", road.centre_line)))
    for count, sign, pocket in (
        (road.n_fwd, -1.0, road.pocket_at_end),
        (road.n_bwd, 1.0, road.pocket_at_start),
    ):
        for i in range(1, count):
            subtype = "solid_single_white" if (i == 1 and pocket) else "broken_single_white"
            specs.append((sign * (road.median / 2 + i * w), ("line", "road_line", subtype)))
        if road.bike:
            specs.append((sign * (road.median / 2 + count * w), ("line", "road_line", "solid_single_white")))
    specs.append((road.half_width(1), ("line", "road_edge", "road_edge_boundary")))
    specs.append((-road.half_width(-1), ("line", "road_edge", "road_edge_boundary")))

    offsets = np.array([offset for offset, _ in specs])
    normals = _normals(road.ref)
    flat = (road.ref[None, :, :] + offsets[:, None, None] * normals[None, :, :]).reshape(-1, 2)
    resampled, counts = _resample_batch(flat, np.full(len(specs), len(road.ref)), spacing)
    out: dict[tuple[str, int], int] = {}
    for points, (_, what) in zip(_split(resampled, counts), specs):
        if what[0] == "lane":
            _, key, end_node, lane = what
            if key[0].endswith("bwd"):
                points = points[::-1].copy()
            out[key] = len(net.lanes)
            net.lanes.append(
                _Lane(points=points, is_intersection=False, z_offset=road.z_offset, end_node=end_node, **lane)
            )
        else:
            _, kind, subtype = what
            net.polylines.append(_Polyline(points=_with_z(points, road.z_offset), kind=kind, subtype=subtype))
    return out


def _with_z(points: np.ndarray, z: float) -> np.ndarray:
    """(N, 2) -> (N, 3) with a constant height offset (the ground slope is added at the end)."""
    out = np.empty((len(points), 3))
    out[:, :2] = points
    out[:, 2] = z
    return out


def _rectangle(
    centre: np.ndarray, along: np.ndarray, half_along: float, left: float, right: float
) -> np.ndarray:
    """Four corners (4, 2) of a rectangle spanning ``-right..left`` across ``along`` (counter-clockwise)."""
    across = np.array([-along[1], along[0]])
    return np.stack(
        [
            centre - half_along * along - right * across,
            centre + half_along * along - right * across,
            centre + half_along * along + left * across,
            centre - half_along * along + left * across,
        ]
    )


def _build_network(rng: np.random.Generator, cfg: SceneConfig) -> _Network:
    """Roads, lanes, junction connectors, lines, edges, crossings, signs and areas of one scene."""
    roads, centres = _build_roads(rng, cfg)
    net = _Network(roads=roads)
    spacing = cfg.map_spacing_m
    road_lanes = [_road_lanes(net, r, spacing) for r in range(len(roads))]

    # Junction arms: (road, at_start) with the outward direction and the lanes arriving / leaving.
    for node in centres:
        arms = []
        for r, road in enumerate(roads):
            for at_start, node_here in ((True, road.start_node), (False, road.end_node)):
                if node_here != node:
                    continue
                if at_start:
                    point, outward = road.ref[0], road.ref[1] - road.ref[0]
                    arriving, leaving, arr_bike, leave_bike = "bwd", "fwd", "bike_bwd", "bike_fwd"
                    n_arr, n_leave, pocket = road.n_bwd, road.n_fwd, road.pocket_at_start
                else:
                    point, outward = road.ref[-1], road.ref[-2] - road.ref[-1]
                    arriving, leaving, arr_bike, leave_bike = "fwd", "bwd", "bike_fwd", "bike_bwd"
                    n_arr, n_leave, pocket = road.n_fwd, road.n_bwd, road.pocket_at_end
                outward = outward / np.linalg.norm(outward)
                lanes = road_lanes[r]
                arms.append(
                    dict(
                        road=r,
                        point=point,
                        outward=outward,
                        angle=math.atan2(outward[1], outward[0]),
                        arriving=[lanes[(arriving, i)] for i in range(n_arr)],
                        leaving=[lanes[(leaving, i)] for i in range(n_leave)],
                        bike_arriving=lanes.get((arr_bike, 0)),
                        bike_leaving=lanes.get((leave_bike, 0)),
                        pocket=pocket,
                        at_start=at_start,
                    )
                )
        arms.sort(key=lambda a: a["angle"])
        _connect_junction(net, node, arms)
        _junction_features(net, node, arms, rng, spacing, cfg.drivable_area_spacing_m)
    connectors = [lane for lane in net.lanes if lane.is_intersection]
    if connectors:
        flat, counts = _resample_batch(
            np.concatenate([c.points for c in connectors]),
            np.array([len(c.points) for c in connectors]),
            spacing,
        )
        for lane, points in zip(connectors, _split(flat, counts)):
            lane.points = points
            lane.__dict__.pop("length", None)  # drop a cached length of the raw curve

    _side_features(net, rng, cfg.drivable_area_spacing_m)
    return net


def _turn(arm_in: dict, arm_out: dict) -> str | None:
    """Movement from ``arm_in`` to ``arm_out``: "left", "right", "through" or None (a U-turn)."""
    travel = arm_in["angle"] + np.pi
    delta = float(wrap_angle(arm_out["angle"] - travel))
    if abs(delta) < np.pi / 4:
        return "through"
    if abs(delta) > 0.85 * np.pi:
        return None
    return "left" if delta > 0 else "right"


def _connect_junction(net: _Network, node: int, arms: list[dict]) -> None:
    """Connector lanes through a junction (and, at node 0, their signal groups)."""
    if node == 0:
        # Split phasing: each arm has its own green, so movements through the box never cross.
        groups = [[k] for k in range(len(arms))]
        net.signal_groups[node] = groups
        group_of = {k: k for k in range(len(arms))}
    # At node 1 the side street (the arm that is neither of the two collinear main-road arms) stops.
    minor_arm = None
    if node == 1:
        pairs = [(a, b) for a in range(3) for b in range(a + 1, 3)]
        a, b = max(pairs, key=lambda p: abs(float(wrap_angle(arms[p[0]]["angle"] - arms[p[1]]["angle"]))))
        minor_arm = 3 - a - b

    for k, arm in enumerate(arms):
        arriving = arm["arriving"]
        n_in = len(arriving)
        turns = {j: _turn(arm, other) for j, other in enumerate(arms) if j != k}
        has_left = any(t == "left" for t in turns.values())
        pocket = bool(arm["pocket"] and has_left and n_in >= 2)
        through_lanes = list(range(1, n_in)) if pocket else list(range(n_in))
        for j, movement in turns.items():
            if movement is None:
                continue
            if node == 1 and j == minor_arm and movement == "left":
                continue  # no left turns into the side street (nobody would yield to oncoming traffic)
            leaving = arms[j]["leaving"]
            if not leaving:
                continue
            if movement == "left":
                pairs_in_out = [(0, 0)]
            elif movement == "right":
                pairs_in_out = [(n_in - 1, len(leaving) - 1)]
            else:
                pairs_in_out = [(lane, min(t, len(leaving) - 1)) for t, lane in enumerate(through_lanes)]
            for i, o in pairs_in_out:
                if movement == "left" and pocket:
                    kind = "left_pocket"
                elif movement == "right" and pocket and n_in == 2 and i == 0:
                    continue
                else:
                    kind = "left" if movement == "left" else "through"
                src, dst = net.lanes[arriving[i]], net.lanes[leaving[o]]
                connector = _connector(src, dst, movement)
                if node == 0:
                    connector.signal = (node, group_of[k], kind)
                if node == 1 and k == minor_arm:
                    src.stop_sign = True
                if node == 1 and k != minor_arm:
                    connector.priority = True
                src.successors.append(len(net.lanes))
                connector.successors.append(leaving[o])
                net.lanes.append(connector)
            # Bike lanes: through to the opposite bike lane, right into the outer lane or bike lane.
            bike_in = arm["bike_arriving"]
            if bike_in is not None and movement in ("through", "right"):
                target = arms[j]["bike_leaving"]
                if target is None:
                    target = leaving[-1]
                src, dst = net.lanes[bike_in], net.lanes[target]
                connector = _connector(src, dst, movement)
                connector.lane_type = "bike_lane"
                connector.is_bike = True
                connector.width = src.width
                if node == 0:
                    connector.signal = (node, group_of[k], "through")
                src.successors.append(len(net.lanes))
                connector.successors.append(target)
                net.lanes.append(connector)


def _connector(src: _Lane, dst: _Lane, movement: str) -> _Lane:
    """A lane from the end of ``src`` to the start of ``dst`` (raw Hermite curve, resampled later)."""
    p0, p1 = src.points[-1], dst.points[0]
    d0 = src.points[-1] - src.points[-2]
    d1 = dst.points[1] - dst.points[0]
    d0 = d0 / np.linalg.norm(d0)
    d1 = d1 / np.linalg.norm(d1)
    curve = _hermite(p0, d0, p1, d1, 1.0 if movement == "through" else 1.17)
    return _Lane(
        points=curve,  # resampled with all connectors in _build_network
        width=src.width,
        lane_type=src.lane_type,
        speed_mph=src.speed_mph,
        is_intersection=True,
        left_mark="none",
        right_mark="none",
        z_offset=src.z_offset,
        end_node=None,
    )


def _junction_features(
    net: _Network, node: int, arms: list[dict], rng: np.random.Generator, spacing: float, area_spacing: float
) -> None:
    """Curb corners, crosswalks (all arms at node 0, some at node 1), crossing walkways and the junction's
    drivable area."""
    corners = []
    for k, arm in enumerate(arms):
        road = net.roads[arm["road"]]
        nxt = arms[(k + 1) % len(arms)]
        nroad = net.roads[nxt["road"]]
        u, v = arm["outward"], nxt["outward"]
        n_u, n_v = np.array([-u[1], u[0]]), np.array([-v[1], v[0]])
        # Edge on the counter-clockwise side of this arm, and on the clockwise side of the next arm.
        at_start = arm["at_start"]
        left_half = road.half_width(1 if at_start else -1)
        n_at_start = nxt["at_start"]
        right_half = nroad.half_width(-1 if n_at_start else 1)
        p0 = arm["point"] + left_half * n_u
        p1 = nxt["point"] - right_half * n_v
        corners.extend([p0, p1])
        curb = _hermite(p0, -u, p1, v, 0.6)
        net.polylines.append(
            _Polyline(
                points=_with_z(_resample(curb, spacing), 0.0), kind="road_edge", subtype="road_edge_boundary"
            )
        )
        if node == 0 or (node == 1 and rng.random() < 0.5):
            # Crosswalk just inside the stop line, spanning the whole road.
            distance_in = float(rng.uniform(1.0, 1.5))
            width = float(rng.uniform(3.0, 4.0))
            cw_centre = arm["point"] - (distance_in + width / 2) * u
            left = road.half_width(1 if at_start else -1)
            right = road.half_width(-1 if at_start else 1)
            polygon = _rectangle(cw_centre, u, width / 2, left + 0.5, right + 0.5)
            net.polylines.append(_Polyline(points=_with_z(polygon, 0.0), kind="crosswalk"))
            if road.sidewalks:
                net.walkways.append(
                    _walkway_across(net, road, at_start, cw_centre, n_u, left + 0.5, right + 0.5, spacing)
                )
    area = np.array(corners)
    net.polylines.append(
        _Polyline(points=_with_z(_resample_polygon(area, area_spacing), 0.0), kind="drivable_area")
    )


def _walkway_across(
    net: _Network,
    road: _Road,
    at_start: bool,
    centre: np.ndarray,
    n_u: np.ndarray,
    left: float,
    right: float,
    spacing: float,
) -> np.ndarray:
    """A pedestrian path: along one sidewalk toward the junction, across the crosswalk, away on the other."""
    walk_left = _sidewalk(net, road, 1)
    walk_right = _sidewalk(net, road, -1)
    if not at_start:
        walk_left, walk_right = walk_right[::-1], walk_left[::-1]
    # Sidewalks run away from the junction here; "left" is the counter-clockwise side (+n_u).
    start_side = walk_left[:60][::-1]
    end_side = walk_right[:60]
    path = _resample(
        np.concatenate([start_side, [centre + left * n_u], [centre - right * n_u], end_side]), 0.5
    )
    # Round the corners (people do not turn on the spot): a 2.5 m moving average, ends kept.
    kernel = np.ones(5) / 5
    smooth = path.copy()
    smooth[2:-2, 0] = np.convolve(path[:, 0], kernel, mode="valid")
    smooth[2:-2, 1] = np.convolve(path[:, 1], kernel, mode="valid")
    return _resample(smooth, spacing)


def _sidewalk(net: _Network, road: _Road, side: int) -> np.ndarray:
    """The sidewalk centre line (N, 2) along ``road`` on its left (+1) or right (-1), 3.5 m past the edge
    (computed once per road and side)."""
    key = (id(road), side)
    if key not in net.sidewalks:
        net.sidewalks[key] = _resample(_offset(road.ref, side * (road.half_width(side) + 3.5)), 0.5)
    return net.sidewalks[key]


def _resample_polygon(vertices: np.ndarray, spacing: float) -> np.ndarray:
    """A closed polygon (N, 2) densified to about ``spacing`` m, without repeating the first vertex."""
    closed = np.concatenate([vertices, vertices[:1]])
    dense = _resample(closed, spacing)
    return dense[:-1]


def _side_features(net: _Network, rng: np.random.Generator, area_spacing: float) -> None:
    """Per road: drivable area, sidewalks, parking, driveways, speed bumps; and the stop sign."""
    driveways = 0
    for road in net.roads:
        left_edge = _offset(road.ref, road.half_width(1))
        right_edge = _offset(road.ref, -road.half_width(-1))
        outline = np.concatenate([right_edge, left_edge[::-1]])
        polygon = _resample_polygon(outline[::8] if len(outline) > 16 else outline, area_spacing)
        net.polylines.append(_Polyline(points=_with_z(polygon, road.z_offset), kind="drivable_area"))
        length = float(_arc_length(road.ref)[-1])
        s_ref = _arc_length(road.ref)
        if road.sidewalks:
            for side in (1, -1):
                walk = _sidewalk(net, road, side)
                net.walkways.append(walk)
                net.walkways.append(walk[::-1].copy())
        if road.parking:
            normals = _normals(road.ref)
            tangents = np.stack([normals[:, 1], -normals[:, 0]], axis=1)
            i = np.minimum(np.searchsorted(s_ref, np.arange(8.0, length - 4.0, 6.5)), len(s_ref) - 1)
            along = np.arctan2(tangents[i, 1], tangents[i, 0])
            for side in (1, -1):
                points = road.ref[i] + side * (road.half_width(side) + 1.2) * normals[i]
                # Cars park facing the traffic of their side of the road.
                net.parking.extend(zip(points, (along + (np.pi if side > 0 else 0.0)).tolist()))
        if road.lane_type != "freeway" and (driveways == 0 or rng.random() < 0.5):
            driveways += 1
            side = int(rng.choice([-1, 1]))
            s = float(rng.uniform(0.3, 0.8) * length)
            i = int(np.searchsorted(s_ref, s))
            normals = _normals(road.ref)
            along = road.ref[min(i + 1, len(road.ref) - 1)] - road.ref[max(i - 1, 0)]
            along = along / np.linalg.norm(along)
            edge = road.ref[i] + side * road.half_width(side) * normals[i]
            depth = float(rng.uniform(5.0, 8.0))
            inner, outer = (depth, 0.0) if side > 0 else (0.0, depth)
            polygon = _rectangle(edge, along, float(rng.uniform(2.0, 3.0)), inner, outer)
            net.polylines.append(_Polyline(points=_with_z(polygon, 0.0), kind="driveway"))
        is_side_street = (
            road.start_node == 1 and road.n_fwd == 1 and road.centre_line == "broken_single_yellow"
        )
        if is_side_street or (road.lane_type != "freeway" and rng.random() < 0.15):
            s = float(rng.uniform(15.0, 25.0))
            i = int(np.searchsorted(s_ref, min(s, length - 2.0)))
            along = road.ref[min(i + 1, len(road.ref) - 1)] - road.ref[max(i - 1, 0)]
            along = along / np.linalg.norm(along)
            polygon = _rectangle(
                road.ref[i], along, float(rng.uniform(0.3, 0.6)), road.half_width(1), road.half_width(-1)
            )
            net.polylines.append(_Polyline(points=_with_z(polygon, road.z_offset), kind="speed_bump"))
    # Stop signs: at the end of lanes a stop sign controls, beside the road (one sign per approach).
    controlled = [i for i, lane in enumerate(net.lanes) if lane.stop_sign]
    if controlled:
        outer = controlled[-1]
        lane = net.lanes[outer]
        normal = _normals(lane.points)[-1]
        position = lane.points[-1] - (lane.width / 2 + 1.5) * normal
        net.polylines.append(
            _Polyline(points=_with_z(position[None, :], 0.0), kind="stop_sign", related_lanes=controlled)
        )


def _emit_lanes(net: _Network, spacing: float, max_length: float) -> None:
    """Lane centres and their AV2-style left/right boundaries (offset by half the lane width), appended as
    polylines. Lanes longer than ``max_length`` are emitted as consecutive pieces (like WOMD lane
    segments); a lane's ``polyline`` is its last piece, where stop lines and signals are."""
    pieces: list[tuple[int, np.ndarray]] = []
    for index, lane in enumerate(net.lanes):
        parts = 1 if lane.is_intersection else max(1, int(math.ceil(lane.length / max_length)))
        parts = min(parts, len(lane.points) - 1)
        cuts = np.linspace(0, len(lane.points) - 1, parts + 1).round().astype(np.int64)
        pieces.extend((index, lane.points[a : b + 1]) for a, b in zip(cuts[:-1], cuts[1:]))
    counts = np.array([len(points) for _, points in pieces])
    flat = np.concatenate([points for _, points in pieces])
    first = np.concatenate(([0], np.cumsum(counts)[:-1]))
    last = first + counts - 1
    tangent = np.empty_like(flat)
    tangent[1:-1] = flat[2:] - flat[:-2]
    tangent[first] = flat[first + 1] - flat[first]
    tangent[last] = flat[last] - flat[last - 1]
    tangent /= np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    half = np.repeat([net.lanes[index].width / 2 for index, _ in pieces], counts)[:, None]
    sides = np.concatenate([flat + half * normal, flat - half * normal])
    boundaries, boundary_counts = _resample_batch(sides, np.concatenate([counts, counts]), spacing)
    boundaries = _split(boundaries, boundary_counts)
    for k, (index, points) in enumerate(pieces):
        lane = net.lanes[index]
        centre = len(net.polylines)
        lane.polyline = centre
        lane.pieces.append((centre, centre + 1, centre + 2))
        net.polylines.append(
            _Polyline(
                points=_with_z(points, lane.z_offset),
                kind="lane_center",
                subtype=lane.lane_type,
                speed_mph=lane.speed_mph,
                is_intersection=lane.is_intersection,
            )
        )
        for boundary, mark in (
            (boundaries[k], lane.left_mark),
            (boundaries[len(pieces) + k], lane.right_mark),
        ):
            net.polylines.append(
                _Polyline(
                    points=_with_z(boundary, lane.z_offset),
                    kind="lane_boundary",
                    subtype=mark,
                    related=[centre],
                )
            )


# --------------------------------------------------------------------------------------------------
# Traffic signals


def _signal_states(net: _Network, rng: np.random.Generator, cfg: SceneConfig) -> np.ndarray:
    """Signal state codes (L, T) of the signalised lanes ``net.signal_lanes`` at every step.

    Split phasing: each arm in turn gets green (arrow_go on its left-turn lane), 3 s yellow, then 2-3 s
    all-red; the cycle starts at a random offset. Movements of different arms never run together.
    """
    groups = net.signal_groups.get(0, [])
    lanes = [net.lanes[i] for i in net.signal_lanes]
    if not lanes:
        return np.zeros((0, cfg.num_steps), dtype=np.int8)
    # Phase kinds: 0 green, 1 yellow, 2 all red.
    durations, phase_group, phase_kind = [], [], []
    for g in range(len(groups)):
        for kind, length in enumerate((float(rng.uniform(8.0, 16.0)), 3.0, float(rng.uniform(2.0, 3.0)))):
            durations.append(length)
            phase_group.append(g)
            phase_kind.append(kind)
    ends = np.cumsum(durations)
    cycle = float(ends[-1])
    times = (np.arange(cfg.num_steps) * cfg.dt + rng.uniform(0.0, cycle)) % cycle
    phase = np.minimum(np.searchsorted(ends, times, side="right"), len(ends) - 1)
    active_group = np.asarray(phase_group)[phase]
    active_kind = np.asarray(phase_kind)[phase]
    c = _STATE_CODE
    # table[movement][phase kind] -> state while the lane's group is active.
    arrows = np.array([c["arrow_go"], c["arrow_caution"], c["arrow_stop"]])
    balls = np.array([c["go"], c["caution"], c["stop"]])
    states = np.empty((len(lanes), cfg.num_steps), dtype=np.int8)
    for row, lane in enumerate(lanes):
        _, group, movement = lane.signal
        table = arrows if movement == "left_pocket" else balls
        states[row] = np.where(active_group == group, table[active_kind], table[2])
    return states


# --------------------------------------------------------------------------------------------------
# Agents

#: Size distributions per type: (mean, sd, low, high) of length, width, height in metres.
_SIZES: dict[str, tuple[tuple[float, float, float, float], ...]] = {
    "vehicle": ((4.7, 0.45, 3.6, 6.2), (1.9, 0.12, 1.6, 2.2), (1.6, 0.15, 1.35, 2.2)),
    "bus": ((12.0, 0.8, 10.0, 14.0), (2.55, 0.04, 2.45, 2.6), (3.2, 0.15, 2.9, 3.6)),
    "motorcyclist": ((2.1, 0.15, 1.8, 2.5), (0.8, 0.08, 0.6, 1.0), (1.5, 0.1, 1.2, 1.8)),
    "cyclist": ((1.8, 0.1, 1.5, 2.1), (0.7, 0.08, 0.5, 0.9), (1.7, 0.1, 1.4, 2.0)),
    "pedestrian": ((0.7, 0.15, 0.4, 1.1), (0.7, 0.15, 0.4, 1.1), (1.7, 0.1, 1.4, 2.0)),
    "static": ((1.0, 0.5, 0.3, 3.0), (0.8, 0.3, 0.3, 2.0), (1.0, 0.4, 0.3, 2.5)),
    "construction": ((0.45, 0.1, 0.3, 0.8), (0.45, 0.1, 0.3, 0.8), (0.8, 0.15, 0.5, 1.2)),
    "riderless_bicycle": ((1.75, 0.1, 1.5, 2.0), (0.6, 0.08, 0.45, 0.8), (1.05, 0.08, 0.9, 1.2)),
    "background": ((1.0, 0.5, 0.3, 3.0), (0.8, 0.3, 0.3, 2.0), (1.0, 0.4, 0.3, 2.5)),
    "other": ((1.2, 0.5, 0.3, 3.0), (0.8, 0.3, 0.3, 2.0), (1.0, 0.4, 0.3, 2.5)),
    "unknown": ((1.0, 0.5, 0.3, 3.0), (0.8, 0.3, 0.3, 2.0), (1.0, 0.4, 0.3, 2.5)),
}

#: Driver / walker model ranges per moving type: desired speed factor of the limit (or absolute m/s for
#: pedestrians and cyclists), max acceleration, comfortable and max braking (m/s^2), time headway (s),
#: standstill gap (m), lateral acceleration limit in curves (m/s^2).
_KINEMATICS: dict[str, dict[str, tuple[float, float] | float]] = {
    "vehicle": dict(
        speed=(0.8, 1.1),
        a_max=(1.2, 2.5),
        b_comf=(2.0, 3.0),
        b_max=6.0,
        headway=(1.0, 1.8),
        gap=2.0,
        a_lat=(2.0, 3.5),
    ),
    "bus": dict(
        speed=(0.7, 0.9),
        a_max=(0.8, 1.2),
        b_comf=(1.5, 2.0),
        b_max=4.5,
        headway=(1.5, 2.0),
        gap=3.0,
        a_lat=(1.5, 2.0),
    ),
    "motorcyclist": dict(
        speed=(0.9, 1.2),
        a_max=(2.0, 3.5),
        b_comf=(2.0, 3.0),
        b_max=6.5,
        headway=(0.8, 1.4),
        gap=2.0,
        a_lat=(2.5, 4.0),
    ),
    "cyclist": dict(
        speed=(3.5, 7.0),
        a_max=(0.6, 1.2),
        b_comf=(1.0, 1.5),
        b_max=3.5,
        headway=(1.0, 1.5),
        gap=1.5,
        a_lat=(1.5, 2.5),
    ),
    "pedestrian": dict(
        speed=(0.9, 1.7),
        a_max=(0.4, 0.9),
        b_comf=(0.8, 1.2),
        b_max=2.5,
        headway=(0.5, 0.8),
        gap=0.5,
        a_lat=(0.8, 1.2),
    ),
}

_KINEMATIC_TABLE = {
    name: (
        tuple(spec),
        np.array([v[0] if isinstance(v, tuple) else v for v in spec.values()]),
        np.array([v[1] if isinstance(v, tuple) else v for v in spec.values()]),
    )
    for name, spec in _KINEMATICS.items()
}

_ROUTE_SPACING = 0.5  # m between resampled route points
_EXTRAPOLATE_MARGIN_M = 10.0  # routes continue straight past the map edge (agents there are unobserved)
_MAX_STOPS = 3


_SIZE_TABLE = {name: np.array(spec).T for name, spec in _SIZES.items()}  # (4: mean sd low high, 3)


def _sizes(rng: np.random.Generator, object_type: str) -> tuple[float, float, float]:
    """Length, width, height (m) of one agent of ``object_type``."""
    mean, sd, low, high = _SIZE_TABLE[object_type]
    length, width, height = np.clip(rng.normal(mean, sd), low, high).tolist()
    return length, width, height


@dataclass
class _Mover:
    object_type: str
    points: list[np.ndarray]  # pieces of the route, (N, 4): x, y, height offset, desired speed
    stops: list[tuple[float, int, int]]  # (s, kind 1 signal / 2 stop sign, signal row)
    group: int  # agents with the same group follow each other (same start lane); -1 none
    s0: float
    v0: float
    length: float
    width: float
    height: float
    standing: bool = False
    pause: tuple[int, int] = (-1, -1)
    #: Route interval (s_in, s_out) through the stop-controlled junction on the main road (side-street
    #: traffic waits while a mover is in or near it).
    priority_zone: tuple[float, float] = (math.inf, -math.inf)
    start_length: float = math.inf  # length of the start lane (group leaders count while on it)


def _lane_chain(net: _Network, start: int, rng: np.random.Generator, needed: float) -> list[int]:
    chain = [start]
    total = net.lanes[start].length
    while total < needed and net.lanes[chain[-1]].successors:
        successors = net.lanes[chain[-1]].successors
        nxt = successors[int(rng.integers(len(successors)))]
        chain.append(nxt)
        total += net.lanes[nxt].length
    return chain


def _chain_geometry(
    net: _Network, chain: list[int], signal_row: dict[int, int], speed_factor: float, speed_max: float
) -> tuple[list[np.ndarray], list[tuple[float, int, int]], tuple[float, float]]:
    """Route pieces (N, 4: x, y, height offset, desired speed m/s) along ``chain``, its stop lines
    (s along the route, kind 1 signal / 2 stop sign, signal row) and its priority zone (s_in, s_out)."""
    pieces, stops, s = [], [], 0.0
    zone = (math.inf, -math.inf)
    for position, index in enumerate(chain):
        lane = net.lanes[index]
        speed = min(speed_factor * lane.speed_mph * _MPH, speed_max)
        pts = np.empty((len(lane.points), 4))
        pts[:, :2] = lane.points
        pts[:, 2] = lane.z_offset
        pts[:, 3] = speed
        if lane.signal is not None and index in signal_row:
            stops.append((s, 1, signal_row[index]))
        pieces.append(pts if position == 0 else pts[1:])
        if lane.priority and zone[0] == math.inf:
            zone = (s, s + lane.length)
        s += lane.length
        if lane.stop_sign and position + 1 < len(chain):
            stops.append((s, 2, 0))
    return pieces, stops, zone


@dataclass
class _Routes:
    """Movers' routes resampled every ``_ROUTE_SPACING`` m, concatenated: points (P, 3) (x, y, height
    offset), unwrapped heading (P,), speed cap (P,) (desired speed, curves and the braking to reach them), and per mover the first point (M,), point count (M,), point spacing (M,)
    and on-map length (M,)."""

    points: np.ndarray
    heading: np.ndarray
    speed_cap: np.ndarray
    first: np.ndarray
    count: np.ndarray
    step: np.ndarray
    on_map: np.ndarray


def _build_routes(movers: list[_Mover], a_lat: np.ndarray, b_comf: np.ndarray, horizon: float) -> _Routes:
    """Resample every mover's route at once, extended straight past its end far enough for the mover
    to stay on it for ``horizon`` seconds (movers never exceed their route's highest desired speed).

    All routes are laid end to end on one long arc-length axis with a gap between them, so one
    ``np.interp`` per column resamples all of them without mixing neighbours.
    """
    raw = [np.concatenate(mover.points) for mover in movers]
    raw_count = np.array([len(r) for r in raw])
    route_of_raw = np.repeat(np.arange(len(movers)), raw_count)
    pts = np.concatenate(raw)  # (R, 4): x, y, height offset, desired speed
    last = np.cumsum(raw_count) - 1
    tail = pts[last, :2] - pts[last - 1, :2]
    tail /= np.maximum(np.hypot(tail[:, 0], tail[:, 1]), 1e-9)[:, None]
    d = np.diff(pts[:, :2], axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    seg[last[:-1]] = 0.0  # no length between one route's end and the next route's start
    s_raw = np.concatenate(([0.0], np.cumsum(seg)))
    route_start = s_raw[last - raw_count + 1]
    on_map = s_raw[last] - route_start
    top_speed = np.maximum.reduceat(pts[:, 3], last - raw_count + 1)
    s0 = np.array([mover.s0 for mover in movers])
    extension = np.maximum(s0 + top_speed * horizon - on_map, 0.0) + _EXTRAPOLATE_MARGIN_M
    length = on_map + extension
    count = np.ceil(length / _ROUTE_SPACING).astype(np.int64) + 1
    step = length / (count - 1)
    gap = 4000.0  # > any reachable speed cap^2 / (2 b), keeps the backward pass inside one route
    base = np.concatenate(([0.0], np.cumsum(length + gap)[:-1]))
    # Raw points on the long axis, plus each route's far extrapolated end point.
    axis_raw = s_raw - route_start[route_of_raw] + base[route_of_raw]
    far = np.concatenate([pts[last, :2] + extension[:, None] * tail, pts[last, 2:]], axis=1)
    axis_far = base + length
    insert_at = last + 1
    axis_all = np.insert(axis_raw, insert_at, axis_far)
    pts_all = np.insert(pts, insert_at, far, axis=0)
    keep = np.concatenate(([True], np.diff(axis_all) > 1e-9))
    axis_all, pts_all = axis_all[keep], pts_all[keep]
    first = np.concatenate(([0], np.cumsum(count)[:-1]))
    route_of = np.repeat(np.arange(len(movers)), count)
    local = (np.arange(count.sum()) - first[route_of]) * step[route_of]
    grid = local + base[route_of]
    route = np.stack([np.interp(grid, axis_all, pts_all[:, c]) for c in range(4)], axis=1)

    tangent = np.empty((len(route), 2))
    tangent[1:-1] = route[2:, :2] - route[:-2, :2]
    ends = first + count - 1
    tangent[first] = route[first + 1, :2] - route[first, :2]
    tangent[ends] = route[ends, :2] - route[ends - 1, :2]
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    turn = np.abs(np.diff(heading, append=heading[-1]))
    turn[ends] = 0.0
    curvature = np.convolve(turn, np.ones(5) / 5, mode="same") / step[route_of]
    v_curve_sq = np.minimum(a_lat[route_of] / np.maximum(curvature, 1e-6), route[:, 3] ** 2)
    # Slow down *before* a curve: the cap at s is the best speed from which every later cap is reachable
    # with comfortable braking: cap(s)^2 = 2 b min_{s' >= s} (v(s')^2 / 2b + s' - s).
    two_b = 2.0 * b_comf[route_of]
    reach = np.minimum.accumulate((v_curve_sq / two_b + grid)[::-1])[::-1] - grid
    return _Routes(
        points=route[:, :3],
        heading=heading,
        speed_cap=np.sqrt(np.maximum(reach * two_b, 0.0)),
        first=first,
        count=count,
        step=step,
        on_map=on_map,
    )


def _simulate(
    routes: _Routes, p: dict[str, np.ndarray], states: np.ndarray, cfg: SceneConfig, scene_sizes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance along the route (T, M) and speed (T, M) of every mover, with an intelligent-driver model.

    Each vehicle or cyclist accelerates toward its speed cap (desired speed, slower in curves), keeps a
    time headway to whatever is in its path (the nearest mover ahead within its lateral band, refreshed
    every few steps, or the mover ahead in its start lane), brakes for red (and, when it comfortably can,
    yellow) lights at stop lines, stops at stop signs and then waits until the main road is clear, and
    brakes to a standstill while paused. Pedestrians keep their pace and have right of way.
    """
    num_steps, dt = cfg.num_steps, cfg.dt
    movers = len(p["s0"])
    s, v = p["s0"].copy(), p["v0"].copy()
    along = np.empty((num_steps, movers))
    speed = np.empty((num_steps, movers))
    a_max, b_comf, b_max = p["a_max"], p["b_comf"], p["b_max"]
    headway, standstill = p["headway"], p["gap"]
    inv_sqrt_ab = 1.0 / (2.0 * np.sqrt(a_max * b_comf))
    half_length = 0.5 * p["length"]
    reacts = ~p["is_pedestrian"]
    # Start-lane leader (robust on curves, where the straight "in my path" test looks past the lane).
    group_leader = p["leader"]
    has_group_leader = group_leader >= 0
    group_lead = np.where(has_group_leader, group_leader, 0)
    group_gap_offset = half_length + half_length[group_lead]
    group_until = p["start_length"][group_lead] + 20.0
    # Pairwise "in my path" test within each scene (block a:b): lateral band.
    scene_start = np.concatenate(([0], np.cumsum(scene_sizes)[:-1]))
    blocks = [(a, a + n) for a, n in zip(scene_start.tolist(), scene_sizes.tolist())]
    bands = [0.5 * (p["width"][a:b, None] + p["width"][None, a:b]) + 0.4 for a, b in blocks]
    not_self = [~np.eye(b - a, dtype=bool) for a, b in blocks]
    path_leader = np.zeros(movers, dtype=np.int64)
    has_path_leader = np.zeros(movers, dtype=bool)
    refresh = 3  # steps between searches for the mover in each path
    # Stop lines.
    stop_s, kind = p["stop_s"], p["stop_kind"]
    if len(states):
        light = np.moveaxis(states[p["stop_row"]], 2, 0)  # (T, M, K)
    else:
        light = np.zeros((num_steps, movers, _MAX_STOPS), dtype=np.int8)
    red_all = np.isin(light, _RED) & (kind == 1)[None]
    caution_all = np.isin(light, _CAUTION) & (kind == 1)[None]
    sign = kind == 2
    released = np.zeros(stop_s.shape, dtype=bool)
    waited = np.zeros(stop_s.shape, dtype=np.int32)
    wait_steps = max(1, int(round(1.0 / dt)))
    zone_in, zone_out = p["zone_in"], p["zone_out"]
    red_limit = 1.5 * b_max[:, None]
    caution_limit = b_comf[:, None]
    steps = np.arange(num_steps)
    paused_all = p["standing"][:, None] | (
        (steps[None, :] >= p["pause_start"][:, None]) & (steps[None, :] < p["pause_end"][:, None])
    )
    first, last_segment = routes.first, routes.count - 2
    inv_step = 1.0 / routes.step
    # Per route point: position, heading direction and their increments to the next point.
    px, py = routes.points[:, 0], routes.points[:, 1]
    pc, ps = np.cos(routes.heading), np.sin(routes.heading)
    dpx, dpy, dpc, dps = (np.append(np.diff(a), 0.0) for a in (px, py, pc, ps))
    inv_cap4 = 1.0 / np.maximum(routes.speed_cap, 0.1) ** 4
    for t in range(num_steps):
        along[t], speed[t] = s, v
        f = s * inv_step
        i0 = np.minimum(f.astype(np.int64), last_segment)
        w = np.minimum(f - i0, 1.0)
        g = first + i0
        x = px[g] + w * dpx[g]
        y = py[g] + w * dpy[g]
        cos_h = pc[g] + w * dpc[g]  # (nearly unit: the heading turns little between route points)
        sin_h = ps[g] + w * dps[g]
        if t % refresh == 0:
            for (a, b), band, other in zip(blocks, bands, not_self):
                dx = x[None, a:b] - x[a:b, None]
                dy = y[None, a:b] - y[a:b, None]
                lon = dx * cos_h[a:b, None] + dy * sin_h[a:b, None]
                lat = dy * cos_h[a:b, None] - dx * sin_h[a:b, None]
                in_path = (lon > 0.0) & (lon < 60.0) & (np.abs(lat) < band) & other
                has_path_leader[a:b] = in_path.any(axis=1)
                path_leader[a:b] = a + np.where(in_path, lon, np.inf).argmin(axis=1)
        # Follow the mover in my path and the start-lane leader; the tighter one wins.
        j = path_leader
        lon_j = (x[j] - x) * cos_h + (y[j] - y) * sin_h
        v_j = v[j] * (cos_h[j] * cos_h + sin_h[j] * sin_h)
        wanted = standstill + v * headway + v * (v - v_j) * inv_sqrt_ab
        follow = np.where(
            has_path_leader,
            (np.maximum(wanted, 0.0) / np.maximum(lon_j - half_length - half_length[j], 0.1)) ** 2,
            0.0,
        )
        group_gap = s[group_lead] - s - group_gap_offset
        wanted = standstill + v * headway + v * (v - v[group_lead]) * inv_sqrt_ab
        use_group = has_group_leader & (s[group_lead] < group_until)
        follow = np.maximum(
            follow, np.where(use_group, (np.maximum(wanted, 0.0) / np.maximum(group_gap, 0.1)) ** 2, 0.0)
        )
        follow = np.where(reacts, follow, 0.0)
        # Stop lines ahead that apply now.
        to_line = stop_s - (s + half_length)[:, None]
        ahead = to_line > -0.5
        brake_needed = (v * v)[:, None] / (2.0 * np.maximum(to_line, 0.05))
        active = ahead & (
            (red_all[t] & (brake_needed < red_limit))
            | (caution_all[t] & (to_line > 0.0) & (brake_needed < caution_limit))
            | (sign & ~released)
        )
        wanted_line = 1.0 + v * headway + v * v * inv_sqrt_ab
        line = np.where(active, (wanted_line[:, None] / np.maximum(to_line, 0.1)) ** 2, 0.0).max(axis=1)
        v2 = v * v
        acc = a_max * (1.0 - v2 * v2 * inv_cap4[g] - np.maximum(follow, line))
        acc = np.where(paused_all[:, t], -np.minimum(b_comf, v / dt), acc)
        acc = np.clip(acc, -b_max, a_max)
        # Stop signs: stand a second at the line, then go once nobody is in or near the junction.
        # Busy: a main-road mover inside the junction, or arriving within ~3 s (queued ones do not count).
        front = s + half_length
        arriving = (front < zone_in) & (zone_in - front < 3.0 * v + 2.0) & (v > 0.5)
        busy = arriving | ((front >= zone_in) & (s - half_length < zone_out))
        busy_scene = np.repeat(np.logical_or.reduceat(busy, scene_start), scene_sizes)
        waited += sign & (np.abs(to_line) < 3.0) & (v[:, None] < 0.3)
        released |= (waited >= wait_steps) & ~busy_scene[:, None]
        v_next = v + acc * dt
        moved = np.where(v_next < 0.0, v * v / (2.0 * np.maximum(-acc, 1e-9)), 0.5 * (v + v_next) * dt)
        s = s + moved
        v = np.maximum(v_next, 0.0)
    return along, speed


def _route_states(
    routes: _Routes, along: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x, y, height offset and heading (each (T, M)) at distances ``along`` (T, M) on the routes."""
    f = along / routes.step
    i0 = np.clip(np.floor(f).astype(np.int64), 0, routes.count - 2)
    w = np.clip(f - i0, 0.0, 1.0)
    g = routes.first + i0
    p0, p1 = routes.points[g], routes.points[g + 1]
    xyz = p0 * (1.0 - w)[..., None] + p1 * w[..., None]
    heading = routes.heading[g] * (1.0 - w) + routes.heading[g + 1] * w
    return xyz[..., 0], xyz[..., 1], xyz[..., 2], heading


@dataclass
class _Agents:
    """Per-agent (A,) and per-agent-step (A, T) arrays of one scene, local frame."""

    object_type: list[str]
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z_offset: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    valid: np.ndarray
    moving: np.ndarray  # (A,) bool: a mover that is not standing
    sdc: int


@dataclass
class _Placed:
    """One scene's agents before simulation: movers (routes, model parameters ``p``), statics."""

    routes: _Routes
    p: dict[str, np.ndarray]
    states: np.ndarray  # (L, T) signal codes
    mover_type: list[str]
    mover_width: np.ndarray
    mover_height: np.ndarray
    static_type: list[str]
    static_xy: np.ndarray  # (S, 2)
    static_heading: np.ndarray  # (S,)
    static_sizes: np.ndarray  # (S, 3)


def _place_agents(net: _Network, rng: np.random.Generator, cfg: SceneConfig, states: np.ndarray) -> _Placed:
    """Place the agents of one scene: movers on lanes and walkways (with routes), parked cars, objects."""
    num_steps, dt = cfg.num_steps, cfg.dt
    total = int(rng.integers(cfg.num_agents[0], cfg.num_agents[1] + 1))
    counts = {
        "pedestrian": int(round(total * rng.uniform(0.1, 0.2))),
        "cyclist": int(rng.integers(1, 4)),
        "motorcyclist": int(rng.random() < 0.3),
        "bus": int(rng.random() < 0.3),
        "misc": int(rng.integers(2, 6)),
        "parked": int(round(total * rng.uniform(0.15, 0.25))),
    }
    while sum(counts.values()) > total - 2 and sum(counts.values()) > 0:
        counts[max(counts, key=counts.get)] -= 1
    counts["parked"] = min(counts["parked"], len(net.parking))
    num_vehicles = total - sum(counts.values())  # the sdc included
    horizon = num_steps * dt

    signal_row = {lane: row for row, lane in enumerate(net.signal_lanes)}
    road_lanes = [
        i
        for i, lane in enumerate(net.lanes)
        if not lane.is_intersection and not lane.is_bike and lane.length > 12
    ]
    cumulative_weights = np.cumsum([net.lanes[i].length for i in road_lanes])
    cumulative_weights /= cumulative_weights[-1]
    sdc_lanes = [i for i in road_lanes if net.lanes[i].end_node == 0 and net.lanes[i].length > 25]
    bike_lanes = [i for i, lane in enumerate(net.lanes) if lane.is_bike and not lane.is_intersection]
    occupied: dict[int, list[tuple[float, float]]] = {}
    movers: list[_Mover] = []
    params: dict[str, list[float]] = {k: [] for k in ("a_max", "b_comf", "b_max", "headway", "gap", "a_lat")}

    def kinematics(object_type: str) -> dict[str, float]:
        keys, low, high = _KINEMATIC_TABLE[object_type]
        return dict(zip(keys, rng.uniform(low, high).tolist()))

    def place_on_lane(
        object_type: str, lanes: list[int], lane_weights: np.ndarray | None, sdc: bool = False
    ) -> bool:
        length, width, height = _sizes(rng, object_type)
        kin = kinematics(object_type)
        absolute = object_type == "cyclist"
        for _ in range(12):
            if lane_weights is None:
                lane = lanes[int(rng.integers(len(lanes)))]
            else:
                lane = lanes[min(int(np.searchsorted(lane_weights, rng.random())), len(lanes) - 1)]
            lane_length = net.lanes[lane].length
            factor, cap = (1.0, kin["speed"]) if absolute else (kin["speed"], 40.0)
            v_des = min(factor * net.lanes[lane].speed_mph * _MPH, cap)
            stopped = not sdc and net.lanes[lane].lane_type != "freeway" and rng.random() < 0.2
            v0 = 0.0 if stopped else float(rng.uniform(0.4, 1.0)) * v_des
            s0 = (
                float(rng.uniform(0.2, 0.8) * lane_length)
                if sdc
                else float(rng.uniform(0.0, lane_length - 1.0))
            )
            margin = kin["gap"] + 1.0 * v0
            lo, hi = s0 - length / 2 - margin, s0 + length / 2 + margin
            if any(lo < b and a < hi for a, b in occupied.get(lane, [])):
                continue
            occupied.setdefault(lane, []).append((lo, hi))
            chain = _lane_chain(net, lane, rng, s0 + 1.3 * v_des * horizon + 30.0)
            pieces, stops, zone = _chain_geometry(net, chain, signal_row, factor, cap)
            pause = (-1, -1)
            if not sdc and rng.random() < (0.1 if object_type == "cyclist" else 0.03):
                start = int(rng.integers(0, num_steps))
                pause = (start, start + int(rng.integers(10, 40)))
            movers.append(
                _Mover(
                    object_type,
                    pieces,
                    stops,
                    lane,
                    s0,
                    v0,
                    length,
                    width,
                    height,
                    pause=pause,
                    priority_zone=zone,
                    start_length=lane_length,
                )
            )
            for key in params:
                params[key].append(kin[key])
            return True
        return False

    place_on_lane("vehicle", sdc_lanes or road_lanes, None, sdc=True)
    leftovers = 0
    for object_type, count in (
        ("vehicle", num_vehicles - 1),
        ("bus", counts["bus"]),
        ("motorcyclist", counts["motorcyclist"]),
    ):
        for _ in range(count):
            leftovers += not place_on_lane(object_type, road_lanes, cumulative_weights)
    for _ in range(counts["cyclist"]):
        if bike_lanes:
            ok = place_on_lane("cyclist", bike_lanes, None)
        else:
            outer = [i for i in road_lanes if net.lanes[i].right_mark == "none"] or road_lanes
            ok = place_on_lane("cyclist", outer, None)
        leftovers += not ok
    walkways = [walk for walk in net.walkways if len(walk) > 10]  # at least ~5 m to walk on
    for _ in range(counts["pedestrian"]):
        length, width, height = _sizes(rng, "pedestrian")
        kin = kinematics("pedestrian")
        walk = walkways[int(rng.integers(len(walkways)))]
        walk_length = float(_arc_length(walk)[-1])
        standing = bool(rng.random() < 0.25)
        pause = (-1, -1)
        if not standing and rng.random() < 0.2:
            start = int(rng.integers(0, num_steps))
            pause = (start, start + int(rng.integers(10, 30)))
        piece = np.concatenate([_with_z(walk, 0.0), np.full((len(walk), 1), kin["speed"])], axis=1)
        v0 = 0.0 if standing else float(rng.uniform(0.6, 1.0)) * kin["speed"]
        movers.append(
            _Mover(
                "pedestrian",
                [piece],
                [],
                -1,
                float(rng.uniform(0.0, walk_length - 1.0)),
                v0,
                length,
                width,
                height,
                standing,
                pause,
            )
        )
        for key in params:
            params[key].append(kin[key])

    # Movers -> arrays, leaders within each start lane (ordered by position), simulation.
    m = len(movers)
    p = {key: np.asarray(values) for key, values in params.items()}
    p["s0"] = np.array([mv.s0 for mv in movers])
    p["v0"] = np.array([mv.v0 for mv in movers])
    p["length"] = np.array([mv.length for mv in movers])
    p["width"] = np.array([mv.width for mv in movers])
    p["is_pedestrian"] = np.array([mv.object_type == "pedestrian" for mv in movers])
    p["zone_in"] = np.array([mv.priority_zone[0] for mv in movers])
    p["zone_out"] = np.array([mv.priority_zone[1] for mv in movers])
    p["start_length"] = np.array([mv.start_length for mv in movers])
    p["standing"] = np.array([mv.standing for mv in movers])
    p["pause_start"] = np.array([mv.pause[0] for mv in movers])
    p["pause_end"] = np.array([mv.pause[1] for mv in movers])
    leader = np.full(m, -1)
    groups = np.array([mv.group for mv in movers])
    for group in np.unique(groups[groups >= 0]):
        members = np.flatnonzero(groups == group)
        members = members[np.argsort(p["s0"][members], kind="stable")]
        leader[members[:-1]] = members[1:]
    p["leader"] = leader
    p["stop_s"] = np.full((m, _MAX_STOPS), np.inf)
    p["stop_kind"] = np.zeros((m, _MAX_STOPS), dtype=np.int8)
    p["stop_row"] = np.zeros((m, _MAX_STOPS), dtype=np.int64)
    for i, mv in enumerate(movers):
        for k, (s_stop, stop_kind, row) in enumerate(mv.stops[:_MAX_STOPS]):
            p["stop_s"][i, k], p["stop_kind"][i, k], p["stop_row"][i, k] = s_stop, stop_kind, row
    # Start slow enough to stop comfortably for a red light or stop sign ahead (else the first steps
    # would run it or brake beyond the driver's limits).
    to_line = p["stop_s"] - (p["s0"] + 0.5 * p["length"])[:, None]
    if len(states):
        red_now = np.isin(states[p["stop_row"], 0], np.concatenate([_RED, _CAUTION]))
    else:
        red_now = np.zeros(to_line.shape, dtype=bool)
    must_stop = (to_line > 0) & (((p["stop_kind"] == 1) & red_now) | (p["stop_kind"] == 2))
    safe = np.sqrt(2.0 * p["b_comf"][:, None] * np.maximum(to_line - 1.5, 0.0))
    p["v0"] = np.minimum(p["v0"], np.where(must_stop, safe, np.inf).min(axis=1))
    # ... and slow enough to stop comfortably behind the mover ahead in the start lane (front to back).
    has_leader = leader >= 0
    lead = np.where(has_leader, leader, 0)
    gap = p["s0"][lead] - p["s0"] - 0.5 * (p["length"] + p["length"][lead]) - p["gap"]
    for _ in range(4):
        safe = np.sqrt(p["v0"][lead] ** 2 + 2.0 * p["b_comf"] * np.maximum(gap, 0.0))
        p["v0"] = np.where(has_leader, np.minimum(p["v0"], safe), p["v0"])
    routes = _build_routes(movers, p["a_lat"], p["b_comf"], horizon)

    # Parked cars and static objects.
    statics_type, statics_pose = [], []
    num_parked = counts["parked"] + min(leftovers, len(net.parking) - counts["parked"])
    slots = rng.choice(len(net.parking), size=num_parked, replace=False) if num_parked else []
    for slot in slots:
        point, slot_heading = net.parking[int(slot)]
        flip = np.pi if rng.random() < 0.1 else 0.0
        statics_type.append("vehicle")
        statics_pose.append((point + rng.normal(0.0, 0.15, 2), slot_heading + flip + rng.normal(0.0, 0.04)))
    misc_types = ["static", "construction", "riderless_bicycle", "background", "other", "unknown"]
    for _ in range(counts["misc"]):
        object_type = str(rng.choice(misc_types, p=[0.3, 0.2, 0.2, 0.1, 0.1, 0.1]))
        if object_type == "construction" and net.parking:
            point = net.parking[int(rng.integers(len(net.parking)))][0]
        else:
            walk = walkways[int(rng.integers(len(walkways)))]
            point = walk[int(rng.integers(len(walk)))]
        statics_type.append(object_type)
        statics_pose.append((point + rng.uniform(-1.0, 1.0, 2), float(rng.uniform(-np.pi, np.pi))))
    n_static = len(statics_type)
    return _Placed(
        routes=routes,
        p=p,
        states=states,
        mover_type=[mv.object_type for mv in movers],
        mover_width=np.array([mv.width for mv in movers]),
        mover_height=np.array([mv.height for mv in movers]),
        static_type=statics_type,
        static_xy=np.array([pose[0] for pose in statics_pose]).reshape(n_static, 2),
        static_heading=np.array([pose[1] for pose in statics_pose], dtype=float),
        static_sizes=np.array([_sizes(rng, t) for t in statics_type]).reshape(n_static, 3),
    )


def _finish_agents(placed: _Placed, along: np.ndarray, speed: np.ndarray, num_steps: int) -> _Agents:
    """Agent arrays of one scene from its placement and the simulated distance/speed (T, M)."""
    routes, p = placed.routes, placed.p
    x, y, z_off, heading = _route_states(routes, along)
    on_map = along <= routes.on_map[None, :]
    on_map[:, 0] = True  # the sdc is always observed, on the map or not
    n_static = len(placed.static_type)

    def stack(moving_part: np.ndarray, static_values: np.ndarray) -> np.ndarray:
        return np.concatenate([moving_part.T, np.repeat(static_values[:, None], num_steps, axis=1)], axis=0)

    return _Agents(
        object_type=placed.mover_type + placed.static_type,
        length=np.concatenate([p["length"], placed.static_sizes[:, 0]]),
        width=np.concatenate([placed.mover_width, placed.static_sizes[:, 1]]),
        height=np.concatenate([placed.mover_height, placed.static_sizes[:, 2]]),
        x=stack(x, placed.static_xy[:, 0]),
        y=stack(y, placed.static_xy[:, 1]),
        z_offset=stack(z_off, np.zeros(n_static)),
        heading=stack(heading, placed.static_heading),
        speed=stack(speed, np.zeros(n_static)),
        valid=np.concatenate([on_map.T, np.ones((n_static, num_steps), dtype=bool)], axis=0),
        moving=np.concatenate([~p["standing"], np.zeros(n_static, dtype=bool)]),
        sdc=0,
    )


def _simulate_scenes(placed: list[_Placed], cfg: SceneConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """Simulate the movers of several scenes in one driver-model loop; (along, speed) (T, M) per scene.

    Scenes only share the loop, not interactions: every operation is elementwise or confined to one
    scene's block, so a scene's result does not depend on which scenes it is simulated with.
    """
    sizes = np.array([len(pl.p["s0"]) for pl in placed])
    mover_offset = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    point_offset = np.concatenate(([0], np.cumsum([len(pl.routes.heading) for pl in placed])[:-1]))
    row_offset = np.concatenate(([0], np.cumsum([len(pl.states) for pl in placed])[:-1]))
    routes = _Routes(
        points=np.concatenate([pl.routes.points for pl in placed]),
        heading=np.concatenate([pl.routes.heading for pl in placed]),
        speed_cap=np.concatenate([pl.routes.speed_cap for pl in placed]),
        first=np.concatenate([pl.routes.first + off for pl, off in zip(placed, point_offset)]),
        count=np.concatenate([pl.routes.count for pl in placed]),
        step=np.concatenate([pl.routes.step for pl in placed]),
        on_map=np.concatenate([pl.routes.on_map for pl in placed]),
    )
    p = {key: np.concatenate([pl.p[key] for pl in placed]) for key in placed[0].p}
    p["leader"] = np.concatenate(
        [np.where(pl.p["leader"] >= 0, pl.p["leader"] + off, -1) for pl, off in zip(placed, mover_offset)]
    )
    p["stop_row"] = np.concatenate([pl.p["stop_row"] + off for pl, off in zip(placed, row_offset)])
    states = (
        np.concatenate([pl.states for pl in placed])
        if row_offset[-1] + len(placed[-1].states)
        else placed[0].states
    )
    p["stop_row"] = np.minimum(p["stop_row"], max(len(states) - 1, 0))  # rows of movers without lights
    along, speed = _simulate(routes, p, states, cfg, sizes)
    return [(along[:, a : a + n], speed[:, a : a + n]) for a, n in zip(mover_offset, sizes)]


# --------------------------------------------------------------------------------------------------
# One scene: labels, imperfections, world pose; then the tables

_TARGET_WEIGHT = {"vehicle": 1.0, "cyclist": 1.0, "motorcyclist": 1.0, "bus": 0.5, "pedestrian": 0.6}


@dataclass
class _Scene:
    """One scene, ready for the tables (world frame, schema dtypes)."""

    scenario_id: str
    track_id: list[str]
    object_type: list[str]
    category: list[str]
    valid: np.ndarray  # (A, T) bool
    x: np.ndarray  # (A, T) float64
    y: np.ndarray
    z: np.ndarray
    heading: np.ndarray  # (A, T) float32
    vx: np.ndarray
    vy: np.ndarray
    length: np.ndarray  # (A,) float32
    width: np.ndarray
    height: np.ndarray
    is_sdc: np.ndarray  # (A,) bool
    is_target: np.ndarray
    is_interest: np.ndarray
    difficulty: np.ndarray  # (A,) int8, 0 where none
    map_points: np.ndarray  # (N, 3) float64
    map_polyline: np.ndarray  # (N,) polyline index of each point
    map_point_index: np.ndarray  # (N,)
    map_counts: np.ndarray  # (P,) points per polyline
    polyline_id: list[str]
    polyline_type: list[str]
    polyline_subtype: list[str | None]
    polyline_speed: list[float | None]
    polyline_intersection: list[bool | None]
    polyline_related: list[list[str] | None]
    signal_states: np.ndarray  # (L, T) int8 codes
    signal_lane_id: list[str]
    signal_stop: np.ndarray  # (L, 3) float64
    #: lane_graph rows by polyline index (see :func:`_lane_graph_rows`).
    graph: dict[str, np.ndarray]


def _imperfections(
    rng: np.random.Generator,
    valid: np.ndarray,
    eligible: np.ndarray,
    late: float,
    early: float,
    gap: float,
    low: int,
    high: int,
) -> np.ndarray:
    """``valid`` (A, T) with late starts, early ends and gaps applied to ``eligible`` tracks (A,) inside
    steps ``[low, high)``; every track keeps at least one valid step."""
    num_tracks, num_steps = valid.shape
    steps = np.arange(num_steps)[None, :]
    span = max(high - low, 1)
    start = low + rng.integers(0, max(span // 2, 1), num_tracks)[:, None]
    end = high - rng.integers(0, max(span // 2, 1), num_tracks)[:, None]
    gap_start = low + rng.integers(0, span, num_tracks)[:, None]
    gap_length = rng.integers(2, 16, num_tracks)[:, None]
    use_late = (eligible & (rng.random(num_tracks) < late))[:, None]
    use_early = (eligible & (rng.random(num_tracks) < early))[:, None]
    use_gap = (eligible & (rng.random(num_tracks) < gap))[:, None]
    drop = (
        (use_late & (steps < start))
        | (use_early & (steps >= end))
        | (use_gap & (steps >= gap_start) & (steps < gap_start + gap_length))
    )
    drop &= (steps >= low) & (steps < high)
    out = valid & ~drop
    empty = ~out.any(axis=1)
    out[empty] = valid[empty]
    return out


def _scene_start(seed: int, index: int, cfg: SceneConfig) -> tuple[_Network, _Placed]:
    """Road network, signals and agent placement of scene ``index``."""
    net = _build_network(_rng(seed, index, "map"), cfg)
    _emit_lanes(net, cfg.map_spacing_m, cfg.max_lane_length_m)
    net.signal_lanes = [i for i, lane in enumerate(net.lanes) if lane.signal is not None]
    states = _signal_states(net, _rng(seed, index, "signals"), cfg)
    return net, _place_agents(net, _rng(seed, index, "agents"), cfg, states)


def _scene(seed: int, index: int, cfg: SceneConfig) -> _Scene:
    """Scene ``index`` alone (``generate_scenes`` simulates several scenes together, same result)."""
    net, placed = _scene_start(seed, index, cfg)
    ((along, speed),) = _simulate_scenes([placed], cfg)
    return _scene_finish(seed, index, cfg, net, placed, along, speed)


def _scene_finish(
    seed: int,
    index: int,
    cfg: SceneConfig,
    net: _Network,
    placed: _Placed,
    along: np.ndarray,
    speed: np.ndarray,
) -> _Scene:
    """Labels, imperfections, world pose and map assembly of a simulated scene."""
    agents = _finish_agents(placed, along, speed, cfg.num_steps)
    states = placed.states
    rng = _rng(seed, index, "labels")
    num_tracks, num_steps = agents.valid.shape
    types = np.array(agents.object_type)

    # Targets: moving, fully observed agents that travel, weighted toward vehicles.
    travelled = agents.speed.sum(axis=1) * cfg.dt
    is_sdc = np.zeros(num_tracks, dtype=bool)
    is_sdc[agents.sdc] = True
    weight = np.array([_TARGET_WEIGHT.get(t, 0.0) for t in agents.object_type])
    candidates = np.flatnonzero(
        agents.moving & ~is_sdc & agents.valid.all(axis=1) & (travelled > 2.0) & (weight > 0)
    )
    wanted = int(rng.integers(max(1, cfg.max_targets // 2), cfg.max_targets + 1))
    if len(candidates):
        chosen = rng.choice(
            candidates,
            size=min(wanted, len(candidates)),
            replace=False,
            p=weight[candidates] / weight[candidates].sum(),
        )
    else:
        # No fully observed mover: promote the best-observed other agent (its states exist off-map too).
        others = np.flatnonzero(~is_sdc)
        chosen = others[
            np.argsort(-(agents.valid[others].sum(axis=1) + travelled[others]), kind="stable")[:1]
        ]
    is_target = np.zeros(num_tracks, dtype=bool)
    is_target[chosen] = True
    valid = agents.valid.copy()
    valid[is_target] = True
    ordinary = ~is_target & ~is_sdc
    valid = _imperfections(
        rng, valid, ordinary, cfg.late_start_prob, cfg.early_end_prob, cfg.gap_prob, 0, num_steps
    )
    # Half of the imperfect targets end early, half have a gap.
    imperfect_future = cfg.target_future_imperfection_prob / 2
    valid = _imperfections(
        rng, valid, is_target, 0.0, imperfect_future, imperfect_future, cfg.current_step + 1, num_steps
    )
    valid = _imperfections(
        rng, valid, is_target, 0.0, 0.0, cfg.target_history_imperfection_prob, 0, cfg.current_step
    )
    difficulty = np.where(is_target, rng.choice(np.array([1, 2], dtype=np.int8), num_tracks, p=[0.6, 0.4]), 0)
    is_interest = np.zeros(num_tracks, dtype=bool)
    if rng.random() < cfg.interest_prob:
        pool = np.flatnonzero(is_target)
        if len(pool) < 2:
            pool = np.flatnonzero(is_target | is_sdc)
        if len(pool) >= 2:
            # The interacting pair: the two closest of the pool at the current step (like WOMD's
            # objects_of_interest, which mark agents that interact).
            now = cfg.current_step
            px, py = agents.x[pool, now], agents.y[pool, now]
            distance = np.hypot(px[:, None] - px[None, :], py[:, None] - py[None, :])
            distance[np.arange(len(pool)), np.arange(len(pool))] = np.inf
            a, b = np.unravel_index(int(np.argmin(distance)), distance.shape)
            is_interest[pool[[a, b]]] = True
    focal = chosen[0] if len(chosen) else -1
    category = []
    complete = valid.all(axis=1)
    for a in range(num_tracks):
        if a == focal:
            category.append("FOCAL_TRACK")
        elif is_target[a]:
            category.append("SCORED_TRACK")
        elif is_sdc[a] or complete[a]:
            category.append("UNSCORED_TRACK")
        else:
            category.append("TRACK_FRAGMENT")

    # Track order: shuffled (the sdc lands anywhere), ids unique integers.
    order = rng.permutation(num_tracks)
    ids = np.sort(rng.choice(np.arange(1, 20 * num_tracks + 100), size=num_tracks, replace=False))
    ids = rng.permutation(ids)

    # World pose and ground.
    pose = _rng(seed, index, "pose")
    phi = float(pose.uniform(-np.pi, np.pi))
    tx, ty = pose.uniform(-4000.0, 4000.0, 2)
    z0 = float(pose.uniform(-20.0, 250.0))
    gx, gy = pose.uniform(-0.02, 0.02, 2)
    cos_phi, sin_phi = math.cos(phi), math.sin(phi)

    def world(xl: np.ndarray, yl: np.ndarray, z_off: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (
            cos_phi * xl - sin_phi * yl + tx,
            sin_phi * xl + cos_phi * yl + ty,
            z0 + gx * xl + gy * yl + z_off,
        )

    ax, ay, az = world(agents.x[order], agents.y[order], agents.z_offset[order])
    height = agents.height[order].astype(np.float32)
    az = az + 0.5 * height.astype(np.float64)[:, None]
    heading = wrap_angle(agents.heading[order] + phi)
    speed = agents.speed[order]
    vx = (speed * np.cos(heading)).astype(np.float32)
    vy = (speed * np.sin(heading)).astype(np.float32)
    heading32 = np.clip(heading.astype(np.float32), -_FLOAT32_PI_BELOW, _FLOAT32_PI_BELOW)

    # Map: polylines grouped by type (schema order), ids increasing with the index.
    kinds = {kind: k for k, kind in enumerate(schema.POLYLINE_TYPES)}
    polyline_order = sorted(range(len(net.polylines)), key=lambda i: kinds[net.polylines[i].kind])
    new_index = np.empty(len(polyline_order), dtype=np.int64)
    new_index[polyline_order] = np.arange(len(polyline_order))
    ids_rng = _rng(seed, index, "ids")
    polyline_ids = (
        int(ids_rng.integers(1, 500)) + np.cumsum(ids_rng.integers(1, 4, len(polyline_order)))
    ).astype(str)
    lane_id = [str(polyline_ids[new_index[lane.polyline]]) for lane in net.lanes]
    lines = [net.polylines[i] for i in polyline_order]
    point_counts = np.array([len(line.points) for line in lines])
    map_polyline = np.repeat(np.arange(len(lines), dtype=np.int32), point_counts)
    first_point = np.concatenate(([0], np.cumsum(point_counts)[:-1])).astype(np.int32)
    map_point_index = np.arange(len(map_polyline), dtype=np.int32) - np.repeat(first_point, point_counts)
    related = []
    for line in lines:
        if line.related is not None:
            related.append([str(polyline_ids[new_index[i]]) for i in line.related])
        elif line.related_lanes is not None:
            related.append([lane_id[i] for i in line.related_lanes])
        else:
            related.append(None)
    local = np.concatenate([line.points for line in lines])
    mx, my, mz = world(local[:, 0], local[:, 1], local[:, 2])
    graph = _lane_graph_rows(net, new_index)

    stops = np.array([net.lanes[i].points[0] for i in net.signal_lanes]).reshape(-1, 2)
    stop_off = np.array([net.lanes[i].z_offset for i in net.signal_lanes])
    sx, sy, sz = world(stops[:, 0], stops[:, 1], stop_off)
    return _Scene(
        scenario_id=scenario_id_for(seed, index),
        track_id=[str(i) for i in ids],
        object_type=list(types[order]),
        category=[category[a] for a in order],
        valid=valid[order],
        x=ax,
        y=ay,
        z=az,
        heading=heading32,
        vx=vx,
        vy=vy,
        length=agents.length[order].astype(np.float32),
        width=agents.width[order].astype(np.float32),
        height=height,
        is_sdc=is_sdc[order],
        is_target=is_target[order],
        is_interest=is_interest[order],
        difficulty=difficulty[order].astype(np.int8),
        map_points=np.stack([mx, my, mz], axis=1),
        map_polyline=map_polyline,
        map_point_index=map_point_index,
        map_counts=point_counts,
        polyline_id=list(polyline_ids),
        polyline_type=[line.kind for line in lines],
        polyline_subtype=[line.subtype for line in lines],
        polyline_speed=[line.speed_mph for line in lines],
        polyline_intersection=[line.is_intersection for line in lines],
        polyline_related=related,
        signal_states=states,
        signal_lane_id=[lane_id[i] for i in net.signal_lanes],
        signal_stop=np.stack([sx, sy, sz], axis=1),
        graph=graph,
    )


def _lane_graph_rows(net: _Network, new_index: np.ndarray) -> dict[str, np.ndarray]:
    """The lane graph the routes use, over the emitted polylines (indices in map order).

    A lane emitted in pieces links them in order; its last piece links to the first piece of each
    successor lane (the successors the routes choose from, in their order). Predecessors are the same
    edges reversed (ordinal: the order of the predecessor lanes). Each piece's two lane_boundary
    polylines are its left/right boundaries (type: the mark). The network has no lane neighbours, so
    there are no neighbour rows.
    """
    lanes, relations, ordinals, others, marks = [], [], [], [], []

    def add(lane: int, relation: int, ordinal: int, other: int, mark: str | None = None) -> None:
        lanes.append(lane)
        relations.append(relation)
        ordinals.append(ordinal)
        others.append(other)
        marks.append(mark)

    successors: list[tuple[int, int]] = []  # (piece, next piece) in emission order
    for lane in net.lanes:
        for (centre, _, _), (after, _, _) in zip(lane.pieces[:-1], lane.pieces[1:]):
            successors.append((centre, after))
        for nxt in lane.successors:
            successors.append((lane.pieces[-1][0], net.lanes[nxt].pieces[0][0]))
    count: dict[tuple[int, int], int] = {}
    for a, b in successors:
        add(a, _SUCCESSOR, count.setdefault((a, _SUCCESSOR), 0), b)
        count[(a, _SUCCESSOR)] += 1
    for a, b in sorted(successors, key=lambda edge: (edge[1], new_index[edge[0]])):
        add(b, _PREDECESSOR, count.setdefault((b, _PREDECESSOR), 0), a)
        count[(b, _PREDECESSOR)] += 1
    for lane in net.lanes:
        for centre, left, right in lane.pieces:
            add(centre, _LEFT_BOUNDARY, 0, left, net.polylines[left].subtype)
            add(centre, _RIGHT_BOUNDARY, 0, right, net.polylines[right].subtype)
    lane_index = new_index[np.asarray(lanes, dtype=np.int64)] if lanes else np.zeros(0, np.int64)
    other_index = new_index[np.asarray(others, dtype=np.int64)] if others else np.zeros(0, np.int64)
    relation = np.asarray(relations, dtype=np.int64)
    ordinal = np.asarray(ordinals, dtype=np.int64)
    order = np.lexsort((ordinal, relation, lane_index))
    return {
        "lane_index": lane_index[order].astype(np.int32),
        "relation": relation[order],
        "ordinal": ordinal[order].astype(np.int32),
        "other_index": other_index[order].astype(np.int32),
        "boundary_type": np.asarray(marks, dtype=object)[order] if marks else np.zeros(0, object),
    }


_RELATION_CODE = {name: code for code, name in enumerate(schema.LANE_RELATIONS)}
_SUCCESSOR, _PREDECESSOR = _RELATION_CODE["successor"], _RELATION_CODE["predecessor"]
_LEFT_BOUNDARY, _RIGHT_BOUNDARY = _RELATION_CODE["left_boundary"], _RELATION_CODE["right_boundary"]


def _repeat(values: pa.Array, counts: np.ndarray) -> pa.Array:
    """``values[i]`` repeated ``counts[i]`` (> 0) times, by run-end decoding (much faster than ``take``
    for strings with nulls)."""
    ends = pa.array(np.cumsum(counts, dtype=np.int64))
    return pc.run_end_decode(pa.RunEndEncodedArray.from_arrays(ends, values))


def _tables(scenes: list[_Scene], cfg: SceneConfig) -> dict[str, pa.Table]:
    """The four tables of ``scenes``, conforming to :mod:`rmpdata.schema`, rows in contract order."""
    num_steps = cfg.num_steps
    scenario_ids = pa.array([sc.scenario_id for sc in scenes], type=pa.string())
    tracks = np.array([len(sc.track_id) for sc in scenes])
    polylines = np.array([len(sc.polyline_id) for sc in scenes])
    timestamps = (np.arange(num_steps) * cfg.dt).tolist()
    sdc_ids = [sc.track_id[int(np.flatnonzero(sc.is_sdc)[0])] for sc in scenes]
    scenarios = pa.table(
        {
            "scenario_id": scenario_ids,
            "source": pa.array([cfg.source] * len(scenes), type=pa.string()),
            "split": pa.array([cfg.split] * len(scenes), type=pa.string()),
            "city": pa.array([cfg.city] * len(scenes), type=pa.string()),
            "num_steps": pa.array(np.full(len(scenes), num_steps, dtype=np.int32)),
            "current_step": pa.array(np.full(len(scenes), cfg.current_step, dtype=np.int32)),
            "dt": pa.array(np.full(len(scenes), cfg.dt, dtype=np.float64)),
            "timestamps_s": pa.array([timestamps] * len(scenes), type=pa.list_(pa.float64())),
            "sdc_track_id": pa.array(sdc_ids, type=pa.string()),
            "num_agents": pa.array(tracks.astype(np.int32)),
            "num_polylines": pa.array(polylines.astype(np.int32)),
        }
    )

    # Agents: one row per (track, step); per-track values are taken from per-track arrays.
    track_of_row = np.repeat(np.arange(tracks.sum()), num_steps)
    valid = np.concatenate([sc.valid.reshape(-1) for sc in scenes])
    invalid = ~valid

    def per_step(name: str) -> np.ndarray:
        return np.concatenate([getattr(sc, name).reshape(-1) for sc in scenes])

    def per_track(name: str) -> np.ndarray:
        return np.concatenate([getattr(sc, name) for sc in scenes])

    def strings(name: str) -> pa.Array:
        return pa.array([v for sc in scenes for v in getattr(sc, name)], type=pa.string())

    steps_per_track = np.full(int(tracks.sum()), num_steps)

    def masked(values: np.ndarray) -> pa.Array:
        return pa.array(values, mask=invalid)

    lengths = per_track("length")[track_of_row]
    agents = pa.table(
        {
            "scenario_id": _repeat(scenario_ids, tracks * num_steps),
            "track_id": _repeat(strings("track_id"), steps_per_track),
            "track_index": pa.array(
                np.concatenate([np.repeat(np.arange(n, dtype=np.int32), num_steps) for n in tracks])
            ),
            "step": pa.array(np.tile(np.arange(num_steps, dtype=np.int32), int(tracks.sum()))),
            "valid": pa.array(valid),
            "x": masked(per_step("x")),
            "y": masked(per_step("y")),
            "z": masked(per_step("z")),
            "heading": masked(per_step("heading")),
            "vx": masked(per_step("vx")),
            "vy": masked(per_step("vy")),
            "length": masked(lengths),
            "width": masked(per_track("width")[track_of_row]),
            "height": masked(per_track("height")[track_of_row]),
            "object_type": _repeat(strings("object_type"), steps_per_track),
            "source_type": _repeat(strings("object_type"), steps_per_track),
            "is_sdc": pa.array(per_track("is_sdc")[track_of_row]),
            "is_target": pa.array(per_track("is_target")[track_of_row]),
            "is_scored": pa.array(per_track("is_target")[track_of_row]),
            "is_interest": pa.array(per_track("is_interest")[track_of_row]),
            "difficulty": pa.array(
                per_track("difficulty")[track_of_row],
                mask=~per_track("is_target")[track_of_row],
                type=pa.int8(),
            ),
            "category": _repeat(strings("category"), steps_per_track),
        }
    )

    # Map: one row per point; per-polyline values are repeated over the polyline's points.
    points_per_polyline = np.concatenate([sc.map_counts for sc in scenes])
    points_per_scene = np.array([len(sc.map_points) for sc in scenes])
    points = np.concatenate([sc.map_points for sc in scenes])

    def polyline_values(name: str, type_: pa.DataType) -> pa.Array:
        return _repeat(
            pa.array([v for sc in scenes for v in getattr(sc, name)], type=type_), points_per_polyline
        )

    map_table = pa.table(
        {
            "scenario_id": _repeat(scenario_ids, points_per_scene),
            "polyline_id": polyline_values("polyline_id", pa.string()),
            "polyline_index": pa.array(np.concatenate([sc.map_polyline for sc in scenes])),
            "point_index": pa.array(np.concatenate([sc.map_point_index for sc in scenes])),
            "x": pa.array(points[:, 0]),
            "y": pa.array(points[:, 1]),
            "z": pa.array(points[:, 2]),
            "polyline_type": polyline_values("polyline_type", pa.string()),
            "subtype": polyline_values("polyline_subtype", pa.string()),
            "speed_limit_mph": polyline_values("polyline_speed", pa.float32()),
            "is_intersection": polyline_values("polyline_intersection", pa.bool_()),
            "related_ids": polyline_values("polyline_related", pa.list_(pa.string())),
        }
    )

    # Signals: per scene, step-major, lanes in polyline order within a step.
    sig_scene, sig_step, sig_lane, sig_state, sig_stop = [], [], [], [], []
    lane_base = 0
    lane_ids: list[str] = []
    for s_i, sc in enumerate(scenes):
        count = len(sc.signal_lane_id)
        if count == 0:
            continue
        order = np.argsort(np.array(sc.signal_lane_id, dtype=np.int64), kind="stable")
        sig_scene.append(np.full(count * num_steps, s_i))
        sig_step.append(np.repeat(np.arange(num_steps, dtype=np.int32), count))
        sig_lane.append(np.tile(lane_base + order, num_steps))
        sig_state.append(sc.signal_states[order].T.reshape(-1))
        sig_stop.append(np.tile(sc.signal_stop[order], (num_steps, 1)))
        lane_ids.extend(sc.signal_lane_id)
        lane_base += count
    if sig_scene:
        stop = np.concatenate(sig_stop)
        signals = pa.table(
            {
                "scenario_id": scenario_ids.take(pa.array(np.concatenate(sig_scene))),
                "step": pa.array(np.concatenate(sig_step)),
                "lane_id": pa.array(lane_ids, type=pa.string()).take(pa.array(np.concatenate(sig_lane))),
                "state": pa.array(list(schema.SIGNAL_STATES), type=pa.string()).take(
                    pa.array(np.concatenate(sig_state).astype(np.int64))
                ),
                "stop_x": pa.array(stop[:, 0]),
                "stop_y": pa.array(stop[:, 1]),
                "stop_z": pa.array(stop[:, 2]),
            }
        )
    else:
        signals = schema.empty_table("signals")
    return {
        "scenarios": schema.conform(scenarios, "scenarios"),
        "agents": schema.conform(agents, "agents", split=False),
        "map": schema.conform(map_table, "map"),
        "signals": schema.conform(signals, "signals"),
        "lane_graph": _lane_graph_table(scenes, scenario_ids),
    }


def _lane_graph_table(scenes: list[_Scene], scenario_ids: pa.Array) -> pa.Table:
    """The scenes' lane_graph rows as the ``lane_graph`` table (every reference is in the scene's map)."""
    per_scene = np.array([sc.graph["lane_index"].size for sc in scenes])

    def joined(name: str) -> np.ndarray:
        return np.concatenate([sc.graph[name] for sc in scenes])

    ids = pa.array([v for sc in scenes for v in sc.polyline_id], type=pa.string())
    base = np.concatenate(([0], np.cumsum([len(sc.polyline_id) for sc in scenes])[:-1]))
    scene_base = np.repeat(base, per_scene)
    lane_index, other_index = joined("lane_index"), joined("other_index")
    num = lane_index.size
    no_range = pa.nulls(num, pa.int32())
    return schema.conform(
        pa.table(
            {
                "scenario_id": _repeat(scenario_ids, per_scene),
                "lane_id": ids.take(pa.array(scene_base + lane_index)),
                "lane_index": pa.array(lane_index),
                "relation": pa.array(list(schema.LANE_RELATIONS), pa.string()).take(
                    pa.array(joined("relation"))
                ),
                "ordinal": pa.array(joined("ordinal")),
                "other_id": ids.take(pa.array(scene_base + other_index)),
                "other_index": pa.array(other_index),
                "outside_crop": pa.array(np.zeros(num, dtype=bool)),
                "self_start": no_range,
                "self_end": no_range,
                "other_start": no_range,
                "other_end": no_range,
                "boundary_type": pa.array(list(joined("boundary_type")), pa.string()),
            }
        ),
        "lane_graph",
    )


def generate_scenes(
    num_scenes: int,
    *,
    seed: int = 0,
    config: SceneConfig | None = None,
    start_index: int = 0,
    num_steps: int | None = None,
    current_step: int | None = None,
    dt: float | None = None,
) -> dict[str, pa.Table]:
    """Generate scenes ``start_index .. start_index + num_scenes - 1`` as tables in the common schema.

    Returns {"scenarios", "agents", "map", "signals", "lane_graph"} conforming to :mod:`rmpdata.schema`,
    rows in the schema's order (agents: scenario, track_index, step; map: scenario, polyline_index,
    point_index; signals: scenario, step; lane_graph: scenario, lane_index, relation, ordinal). Scene ``i`` depends only on ``(seed, i)`` and ``config``, so any chunking of
    the index range gives the same scenes. ``num_steps`` / ``current_step`` / ``dt`` override ``config``
    (default :meth:`SceneConfig.womd`).
    """
    if num_scenes < 0:
        raise ValueError(f"generate_scenes: num_scenes must be >= 0, got {num_scenes}")
    cfg = config if config is not None else SceneConfig.womd()
    overrides = {
        k: v
        for k, v in (("num_steps", num_steps), ("current_step", current_step), ("dt", dt))
        if v is not None
    }
    if overrides:
        cfg = dataclasses.replace(cfg, **overrides)
    indices = range(start_index, start_index + num_scenes)
    started = [_scene_start(seed, index, cfg) for index in indices]
    motions = _simulate_scenes([placed for _, placed in started], cfg)
    scenes = [
        _scene_finish(seed, index, cfg, net, placed, along, speed)
        for index, (net, placed), (along, speed) in zip(indices, started, motions)
    ]
    if not scenes:
        return {
            name: schema.empty_table(name) for name in ("scenarios", "agents", "map", "signals", "lane_graph")
        }
    return _tables(scenes, cfg)


def generate_scene(index: int, *, seed: int = 0, config: SceneConfig | None = None) -> dict[str, pa.Table]:
    """Scene ``index`` alone: the same tables ``generate_scenes`` gives for that index."""
    return generate_scenes(1, seed=seed, config=config, start_index=index)


def iter_scene_batches(
    num_scenes: int,
    *,
    seed: int = 0,
    config: SceneConfig | None = None,
    batch_size: int = 16,
    start_index: int = 0,
) -> Iterator[dict[str, pa.Table]]:
    """Scenes ``start_index ..`` in batches of ``batch_size`` (bounded memory); the concatenation of the
    batches equals ``generate_scenes(num_scenes, ...)``."""
    if batch_size < 1:
        raise ValueError(f"iter_scene_batches: batch_size must be >= 1, got {batch_size}")
    for first in range(start_index, start_index + num_scenes, batch_size):
        count = min(batch_size, start_index + num_scenes - first)
        yield generate_scenes(count, seed=seed, config=config, start_index=first)


# --------------------------------------------------------------------------------------------------
# Writing a synthetic dataset (library function and the ``rmpdata synthetic`` command)

PRESETS: dict[str, Callable[..., SceneConfig]] = {
    "womd": SceneConfig.womd,
    "av1": SceneConfig.av1,
    "av2": SceneConfig.av2,
}


def _config_options(config: SceneConfig) -> dict[str, Any]:
    """``config`` as JSON-able options (tuples become lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def _config_from_options(options: dict[str, Any]) -> SceneConfig:
    fields = {f.name: f for f in dataclasses.fields(SceneConfig)}
    return SceneConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in options.items() if k in fields}
    )


def build_synthetic_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Stage worker: generate the scenes of one part (options: seed, start, count, config)."""
    from rmpdata.stage import PartOutput

    del skip_corrupt  # generated scenes cannot be corrupt
    options = task.options
    tables = generate_scenes(
        int(options["count"]),
        seed=int(options["seed"]),
        config=_config_from_options(dict(options["config"])),
        start_index=int(options["start"]),
    )
    return PartOutput(tables=tables)


def write_synthetic_dataset(
    out: Path | str,
    num_scenes: int,
    *,
    seed: int = 0,
    config: SceneConfig | None = None,
    scenes_per_part: int = 16,
    workers: int = 1,
    progress: bool | None = None,
    overwrite: bool = False,
) -> StageSummary:
    """Generate ``num_scenes`` scenes into a dataset directory at ``out`` (``scenes_per_part`` per part).

    Parts are generated in worker processes and written atomically; a re-run resumes. The files do not
    depend on ``workers``.
    """
    from rmpdata.dataset import part_name
    from rmpdata.stage import PartTask, run_stage

    if num_scenes < 1 or scenes_per_part < 1:
        raise ValueError("write_synthetic_dataset: num_scenes and scenes_per_part must be >= 1")
    cfg = config if config is not None else SceneConfig.womd()
    options = _config_options(cfg)
    tasks = [
        PartTask(
            part=part_name(k),
            inputs=(f"synthetic:seed={seed}:scenes={start}..{min(start + scenes_per_part, num_scenes) - 1}",),
            size_bytes=min(scenes_per_part, num_scenes - start),
            options={
                "seed": seed,
                "start": start,
                "count": min(scenes_per_part, num_scenes - start),
                "config": options,
            },
        )
        for k, start in enumerate(range(0, num_scenes, scenes_per_part))
    ]
    return run_stage(
        tasks,
        build_synthetic_part,
        out,
        source=cfg.source,
        stage="synthetic",
        config={"num_scenes": num_scenes, "seed": seed, "scenes_per_part": scenes_per_part, "scene": options},
        workers=workers,
        progress=progress,
        overwrite=overwrite,
        unit="part",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """The ``rmpdata synthetic`` command."""
    from rmpdata.commands import _add_common_run_options

    parser = subparsers.add_parser(
        "synthetic", help="generate procedural scenes (road network, agents, signals) as a dataset"
    )
    parser.add_argument("-o", "--out", required=True, help="output dataset directory")
    parser.add_argument("--scenes", type=int, default=64, help="number of scenes (default 64)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--preset", choices=sorted(PRESETS), default="womd", help="time layout (default womd)"
    )
    parser.add_argument("--scenes-per-part", type=int, default=16)
    parser.add_argument(
        "--source", default=None, help="source name written into the tables (default synthetic)"
    )
    _add_common_run_options(parser)
    parser.set_defaults(func=_synthetic_command)


def _synthetic_command(args: argparse.Namespace) -> int:
    from rmpdata.cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE, progress_option

    overrides = {"source": args.source} if args.source else {}
    try:
        config = PRESETS[args.preset](**overrides)
    except ValueError as exc:
        print(f"rmpdata synthetic: {exc}", file=sys.stderr)
        return EXIT_USAGE
    summary = write_synthetic_dataset(
        args.out,
        args.scenes,
        seed=args.seed,
        config=config,
        scenes_per_part=args.scenes_per_part,
        workers=args.workers,
        progress=progress_option(args),
        overwrite=args.overwrite,
    )
    print(summary.describe())
    return EXIT_OK if summary.ok else EXIT_FAILED
