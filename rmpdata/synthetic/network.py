"""The data types of a synthetic road network (roads, lanes, map polylines, the network) and its small shape helpers.

:mod:`~rmpdata.synthetic.roads` lays the roads out and emits the map, :mod:`~rmpdata.synthetic.junctions`
connects them; both, and the agents, read and fill these types. Coordinates are the scene's local frame in
metres.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from rmpdata.arrays import FloatArray
from rmpdata.synthetic.shapes import _arc_length, _offset, _resample


@dataclass
class _Road:
    """A road: a reference line with ``n_fwd`` lanes along it (right side) and ``n_bwd`` against it."""

    ref: FloatArray  # (N, 2) float64 reference line, metres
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

    points: FloatArray  # (N, 2) float64 metres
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
    points: FloatArray  # (N, 3) float64 x, y, height offset in metres, local frame
    kind: str
    subtype: str | None = None
    speed_mph: float | None = None
    is_intersection: bool | None = None
    related: list[int] | None = None  # polyline indices, turned into ids at the end
    related_lanes: list[int] | None = None  # lane indices (the lanes' last pieces), turned into ids


@dataclass
class _Network:
    roads: list[_Road]
    lanes: list[_Lane] = field(default_factory=list)
    polylines: list[_Polyline] = field(default_factory=list)
    #: Pedestrian paths (N, 2) float64 m along sidewalks and across crosswalks.
    walkways: list[FloatArray] = field(default_factory=list)
    #: Parking slots: (point (2,) float64 m, heading rad) beside road edges.
    parking: list[tuple[FloatArray, float]] = field(default_factory=list)
    #: Signalised node: list of groups, each a list of arm indices; and the per-lane signal plans.
    signal_groups: dict[int, list[list[int]]] = field(default_factory=dict)
    signal_lanes: list[int] = field(default_factory=list)
    sidewalks: dict[tuple[int, int], FloatArray] = field(default_factory=dict)


def _with_z(points: FloatArray, z: float) -> FloatArray:
    """(N, 2) -> (N, 3) with a constant height offset (the ground slope is added at the end)."""
    out = np.empty((len(points), 3))
    out[:, :2] = points
    out[:, 2] = z
    return out


def _rectangle(
    centre: FloatArray, along: FloatArray, half_along: float, left: float, right: float
) -> FloatArray:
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


def _sidewalk(net: _Network, road: _Road, side: int) -> FloatArray:
    """The sidewalk centre line (N, 2) along ``road`` on its left (+1) or right (-1), 3.5 m past the edge.

    Computed once per road and side (cached in ``net.sidewalks``).
    """
    key = (id(road), side)
    if key not in net.sidewalks:
        net.sidewalks[key] = _resample(_offset(road.ref, side * (road.half_width(side) + 3.5)), 0.5)
    return net.sidewalks[key]


def _resample_polygon(vertices: FloatArray, spacing: float) -> FloatArray:
    """A closed polygon (N, 2) densified to about ``spacing`` m, without repeating the first vertex."""
    closed = np.concatenate([vertices, vertices[:1]])
    dense = _resample(closed, spacing)
    return dense[:-1]
