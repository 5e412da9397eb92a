"""Argoverse 1 city vector maps: read and write ``pruned_argoverse_<CITY>_<id>_vector_map.xml``, crop lanes.

The format (argoverse-api ``vector_map_loader``) is a modified OSM XML: the root's children are
``<node id=".." x=".." y=".." [height=".."]/>`` and ``<way lane_id="..">`` elements. A way has
``<tag k=.. v=../>`` entries (``has_traffic_control`` and ``is_intersection`` "True"/"False",
``turn_direction`` LEFT/RIGHT/NONE, ``l_neighbor_id``/``r_neighbor_id`` an id or "None", repeated
``predecessor``/``successor``) and an ordered list of ``<nd ref=".."/>``: the lane centerline.
Argoverse 1 has centerlines only (no boundaries); z exists only where nodes carry ``height``.

A city map is read once per process (cached by path) into flat numpy arrays, and each scenario takes
the lanes near its agents with :func:`crop_lanes`.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from rmpdata.arrays import BoolArray, FloatArray, IntArray, ObjectArray
from rmpdata.dataset import atomic_write_bytes
from rmpdata.errors import InputError
from rmpdata.geometry import offsets_from_counts, ragged_rows, select_polylines

#: Argoverse 1 city codes and the ids in their map file names (argoverse-api ``map_api``).
CITY_IDS: dict[str, int] = {"PIT": 10314, "MIA": 10316}
TURN_DIRECTIONS: tuple[str, ...] = ("NONE", "LEFT", "RIGHT")


@dataclass(frozen=True)
class VectorMap:
    """The lanes of one city map as flat arrays (L lanes, M centerline points in all).

    Attributes:
        city: the city code (``PIT``, ``MIA``, ...).
        lane_ids: (L,) int64 lane ids, in file order.
        points: (M, 3) float64 centerline x, y (m, city frame) and z (``height``; NaN where absent).
        offsets: (L + 1,) int64: lane ``i`` is ``points[offsets[i]:offsets[i + 1]]``.
        has_traffic_control, is_intersection: (L,) bool.
        turn_direction: (L,) object array of ``NONE``/``LEFT``/``RIGHT``.
        left_neighbor, right_neighbor: (L,) int64 lane ids, -1 where there is none.
        predecessors, successors: per lane, a tuple of lane ids.
    """

    city: str
    lane_ids: IntArray
    points: FloatArray
    offsets: IntArray
    has_traffic_control: BoolArray
    is_intersection: BoolArray
    turn_direction: ObjectArray
    left_neighbor: IntArray
    right_neighbor: IntArray
    predecessors: tuple[tuple[int, ...], ...]
    successors: tuple[tuple[int, ...], ...]

    @classmethod
    def unconnected_lanes(
        cls,
        city: str,
        lane_ids: IntArray,
        points: FloatArray,
        offsets: IntArray,
        is_intersection: BoolArray | None = None,
    ) -> VectorMap:
        """Lanes with no traffic control, turn direction, neighbours, predecessors or successors.

        Args:
            city: the city name.
            lane_ids: (L,) int64 lane ids.
            points: (M, 3) float64 centerline vertices of all lanes, flat, metres.
            offsets: (L + 1,) int64 lane boundaries into ``points``.
            is_intersection: (L,) bool; all False when omitted.
        """
        num = int(np.asarray(lane_ids).shape[0])
        return cls(
            city=city,
            lane_ids=np.asarray(lane_ids, dtype=np.int64),
            points=points,
            offsets=offsets,
            has_traffic_control=np.zeros(num, bool),
            is_intersection=np.zeros(num, bool) if is_intersection is None else is_intersection,
            turn_direction=np.full(num, "NONE", dtype=object),
            left_neighbor=np.full(num, -1, np.int64),
            right_neighbor=np.full(num, -1, np.int64),
            predecessors=((),) * num,
            successors=((),) * num,
        )

    @property
    def num_lanes(self) -> int:
        """L, the number of lanes."""
        return int(self.lane_ids.shape[0])

    @cached_property
    def bboxes(self) -> FloatArray:
        """(L, 4) float64 ``xmin, ymin, xmax, ymax`` of every lane centerline (computed once)."""
        if not self.num_lanes:
            return np.zeros((0, 4))
        starts = self.offsets[:-1]
        xy = self.points[:, :2]
        return np.concatenate(
            [np.minimum.reduceat(xy, starts, axis=0), np.maximum.reduceat(xy, starts, axis=0)], axis=1
        )


def map_file_name(city: str, city_id: int | None = None) -> str:
    """``pruned_argoverse_<CITY>_<id>_vector_map.xml`` (the id defaults to the known one of the city)."""
    if city_id is None:
        city_id = CITY_IDS.get(city, 0)
    return f"pruned_argoverse_{city}_{city_id}_vector_map.xml"


def find_city_map(map_dir: Path | str, city: str) -> Path:
    """The vector-map XML of ``city`` in ``map_dir`` (exactly one ``pruned_argoverse_<CITY>_*_vector_map.xml``)."""
    map_dir = Path(map_dir)
    matches = sorted(map_dir.glob(f"pruned_argoverse_{city}_*_vector_map.xml"))
    if len(matches) != 1:
        what = "no" if not matches else f"{len(matches)}"
        raise InputError(
            f"{what} vector map for city {city!r} (pruned_argoverse_{city}_<id>_vector_map.xml) in this folder",
            file=str(map_dir),
        )
    return matches[0]


def _bool_tag(value: str, where: str, path: Path) -> bool:
    if value not in ("True", "False"):
        raise InputError(f"{where}: expected True or False, got {value!r}", file=str(path))
    return value == "True"


def _id_tag(value: str, where: str, path: Path) -> int:
    if value == "None":
        return -1
    try:
        return int(value)
    except ValueError:
        raise InputError(f"{where}: expected a lane id or None, got {value!r}", file=str(path)) from None


def read_vector_map(path: Path | str) -> VectorMap:
    """Read a city vector-map XML (cached per process by path, size and mtime: read once per worker).

    Raises:
        InputError naming the file and the element (node id / lane id, XML line) and the reason.
    """
    path = Path(path)
    try:
        stat = path.stat()
    except OSError as exc:
        raise InputError(f"cannot read the vector map: {exc}", file=str(path)) from None
    return _read_vector_map(str(path.resolve()), stat.st_size, stat.st_mtime_ns)


@dataclass
class _RawMap:
    """Elements of a vector-map XML as parsed, before validation and array building."""

    node_ids: IntArray  # (N,) int64
    node_xyz: FloatArray  # (N, 3) float64 metres, NaN z without height
    lane_ids: list[int]
    refs: list[list[int]]
    tags: list[dict[str, str]]
    predecessors: list[tuple[int, ...]]
    successors: list[tuple[int, ...]]


_NODE = re.compile(rb'<node\s+id="(-?\d+)"\s+x="([^"]*)"\s+y="([^"]*)"(?:\s+height="([^"]*)")?\s*/>')
_WAY = re.compile(rb'<way\s+lane_id="(-?\d+)"\s*>(.*?)</way>', re.S)
_TAG = re.compile(rb'<tag\s+k="([^"]*)"\s+v="([^"]*)"\s*/>')
_ND = re.compile(rb'<nd\s+ref="(-?\d+)"\s*/>')


def _parse_fast(data: bytes) -> _RawMap | None:
    """Parse the regular layout of the Argoverse files (and :func:`write_vector_map`), or return ``None``.

    Regular expressions over the bytes, about an order of magnitude faster than ElementTree. Returns ``None``
    at the first thing outside that layout (other attribute orders, comments, entities, odd closing),
    so the caller parses with ElementTree instead, which also gives the precise error.
    """
    if b"<!--" in data or b"&" in data or b"<![CDATA[" in data or not data.rstrip().endswith(b">"):
        return None
    nodes = _NODE.findall(data)
    if len(nodes) != data.count(b"<node"):
        return None
    ways = _WAY.findall(data)
    if len(ways) != data.count(b"<way") or len(ways) != data.count(b"</way>"):
        return None
    if data.count(b"<tag") + data.count(b"<nd") != sum(
        body.count(b"<tag") + body.count(b"<nd") for _, body in ways
    ):
        return None  # tags or nodes outside a way
    try:
        ids = np.array([n[0] for n in nodes], dtype=np.int64)
        xs = np.array([n[1] for n in nodes]).astype(np.float64) if nodes else np.zeros(0)
        ys = np.array([n[2] for n in nodes]).astype(np.float64) if nodes else np.zeros(0)
        zs = np.array([n[3] or b"nan" for n in nodes]).astype(np.float64) if nodes else np.zeros(0)
    except ValueError:
        return None
    lane_ids, refs, tags, predecessors, successors = [], [], [], [], []
    for lane, body in ways:
        way_tags: dict[str, str] = {}
        pred: list[int] = []
        succ: list[int] = []
        found = _TAG.findall(body)
        if len(found) != body.count(b"<tag"):
            return None
        for key, value in found:
            text = value.decode()
            if key == b"predecessor":
                pred.append(_id_or_raise(text))
            elif key == b"successor":
                succ.append(_id_or_raise(text))
            else:
                way_tags[key.decode()] = text
        nd = _ND.findall(body)
        if len(nd) != body.count(b"<nd"):
            return None
        lane_ids.append(int(lane))
        refs.append([int(r) for r in nd])
        tags.append(way_tags)
        predecessors.append(tuple(pred))
        successors.append(tuple(succ))
    return _RawMap(ids, np.stack([xs, ys, zs], axis=1), lane_ids, refs, tags, predecessors, successors)


def _id_or_raise(text: str) -> int:
    return -1 if text == "None" else int(text)


def _parse_etree(path: Path) -> _RawMap:
    """Parse with ElementTree (any valid XML); errors name the element or the XML line and column."""
    node_ids: list[int] = []
    node_xyz: list[tuple[float, float, float]] = []
    lane_ids: list[int] = []
    refs: list[list[int]] = []
    tags: list[dict[str, str]] = []
    predecessors: list[tuple[int, ...]] = []
    successors: list[tuple[int, ...]] = []
    try:
        for _, element in ET.iterparse(path, events=("end",)):
            if element.tag == "node":
                attrib = element.attrib
                try:
                    height = attrib.get("height")
                    node_xyz.append(
                        (
                            float(attrib["x"]),
                            float(attrib["y"]),
                            float(height) if height is not None else np.nan,
                        )
                    )
                    node_ids.append(int(attrib["id"]))
                except (KeyError, ValueError):
                    raise InputError(
                        f"node {attrib.get('id')!r} needs an integer id and numeric x, y (and height)",
                        file=str(path),
                    ) from None
                element.clear()
            elif element.tag == "way":
                lane = element.attrib.get("lane_id")
                try:
                    lane_ids.append(int(lane))
                except (TypeError, ValueError):
                    raise InputError(
                        f"way with lane_id {lane!r}: expected an integer lane_id", file=str(path)
                    ) from None
                way_tags: dict[str, str] = {}
                pred: list[int] = []
                succ: list[int] = []
                for child in element:
                    if child.tag == "tag":
                        key, value = child.attrib.get("k"), child.attrib.get("v", "")
                        if key == "predecessor":
                            pred.append(_id_tag(value, f"lane {lane} predecessor", path))
                        elif key == "successor":
                            succ.append(_id_tag(value, f"lane {lane} successor", path))
                        elif key is not None:
                            way_tags[key] = value
                try:
                    refs.append([int(child.attrib["ref"]) for child in element if child.tag == "nd"])
                except (KeyError, ValueError):
                    raise InputError(
                        f"lane {lane}: an nd element has no integer ref", file=str(path)
                    ) from None
                if not refs[-1]:
                    raise InputError(f"lane {lane} has no nodes (empty centerline)", file=str(path))
                tags.append(way_tags)
                predecessors.append(tuple(pred))
                successors.append(tuple(succ))
                element.clear()
    except ET.ParseError as exc:
        line, column = exc.position
        raise InputError(f"malformed XML at line {line}, column {column}: {exc}", file=str(path)) from None
    except OSError as exc:
        raise InputError(f"cannot read the vector map: {exc}", file=str(path)) from None

    return _RawMap(
        np.asarray(node_ids, dtype=np.int64),
        np.asarray(node_xyz, dtype=np.float64).reshape(-1, 3),
        lane_ids,
        refs,
        tags,
        predecessors,
        successors,
    )


@lru_cache(maxsize=8)
def _read_vector_map(path_text: str, size: int, mtime_ns: int) -> VectorMap:
    path = Path(path_text)
    city = path.name.split("_")[2] if path.name.startswith("pruned_argoverse_") else path.stem
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read the vector map: {exc}", file=str(path)) from None
    try:
        raw = _parse_fast(data)
    except ValueError:
        raw = None  # a malformed id: let ElementTree find and name it
    if raw is None:
        raw = _parse_etree(path)
    return _build(raw, city, path)


def _build(raw: _RawMap, city: str, path: Path) -> VectorMap:
    """Validate the parsed elements and build the flat arrays."""
    node_ids, lane_ids, refs, tags = raw.node_ids, raw.lane_ids, raw.refs, raw.tags
    predecessors, successors = raw.predecessors, raw.successors
    for lane, r in zip(lane_ids, refs):
        if not r:
            raise InputError(f"lane {lane} has no nodes (empty centerline)", file=str(path))
    lane_array = np.asarray(lane_ids, dtype=np.int64)
    sorted_lanes = np.sort(lane_array)
    repeated = sorted_lanes[1:][sorted_lanes[1:] == sorted_lanes[:-1]]
    if repeated.size:
        # The argoverse-api keys lanes by id, so a second way would silently replace the first.
        raise InputError(f"lane id {repeated[0]} is defined by more than one way", file=str(path))
    ids = node_ids
    xyz = raw.node_xyz
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    if sorted_ids.size > 1 and np.any(sorted_ids[1:] == sorted_ids[:-1]):
        duplicate = sorted_ids[1:][sorted_ids[1:] == sorted_ids[:-1]][0]
        raise InputError(f"node id {duplicate} is defined more than once", file=str(path))
    bad = ~np.isfinite(xyz[:, :2]).all(axis=1)
    if bad.any():
        raise InputError(f"node {ids[np.flatnonzero(bad)[0]]} has a non-finite coordinate", file=str(path))
    counts = np.array([len(r) for r in refs], dtype=np.int64)
    flat_refs = np.fromiter((ref for r in refs for ref in r), dtype=np.int64, count=int(counts.sum()))
    position = np.searchsorted(sorted_ids, flat_refs)
    found = (
        (position < sorted_ids.size)
        & (sorted_ids[np.minimum(position, max(sorted_ids.size - 1, 0))] == flat_refs)
        if sorted_ids.size
        else np.zeros(flat_refs.size, dtype=bool)
    )
    if not found.all():
        missing = int(np.flatnonzero(~found)[0])
        lane = lane_ids[int(np.searchsorted(np.cumsum(counts), missing, side="right"))]
        raise InputError(
            f"lane {lane} references node {flat_refs[missing]}, which is not defined", file=str(path)
        )

    def tag_values(key: str, default: str) -> list[str]:
        return [t.get(key, default) for t in tags]

    turn = tag_values("turn_direction", "NONE")
    for lane, value in zip(lane_ids, turn):
        if value not in TURN_DIRECTIONS:
            raise InputError(
                f"lane {lane}: turn_direction {value!r} is not one of {TURN_DIRECTIONS}", file=str(path)
            )
    return VectorMap(
        city=city,
        lane_ids=np.asarray(lane_ids, dtype=np.int64),
        points=xyz[order][position] if flat_refs.size else np.zeros((0, 3)),
        offsets=offsets_from_counts(counts),
        has_traffic_control=np.array(
            [
                _bool_tag(v, f"lane {lane} has_traffic_control", path)
                for lane, v in zip(lane_ids, tag_values("has_traffic_control", "False"))
            ],
            dtype=bool,
        ),
        is_intersection=np.array(
            [
                _bool_tag(v, f"lane {lane} is_intersection", path)
                for lane, v in zip(lane_ids, tag_values("is_intersection", "False"))
            ],
            dtype=bool,
        ),
        turn_direction=np.asarray(turn, dtype=object),
        left_neighbor=np.array(
            [
                _id_tag(v, f"lane {lane} l_neighbor_id", path)
                for lane, v in zip(lane_ids, tag_values("l_neighbor_id", "None"))
            ],
            dtype=np.int64,
        ),
        right_neighbor=np.array(
            [
                _id_tag(v, f"lane {lane} r_neighbor_id", path)
                for lane, v in zip(lane_ids, tag_values("r_neighbor_id", "None"))
            ],
            dtype=np.int64,
        ),
        predecessors=tuple(predecessors),
        successors=tuple(successors),
    )


def _number(value: float) -> str:
    return repr(float(value))  # shortest text that reads back to the same float


def write_vector_map(vector_map: VectorMap, path: Path | str) -> Path:
    """Write a city vector-map XML in the Argoverse 1 layout (nodes first, then one way per lane).

    Every centerline point becomes its own node (ids 0..M-1); ``height`` is written where z is finite.
    Coordinates are written with full float precision, so :func:`read_vector_map` gives them back exactly.
    """
    path = Path(path)
    points = vector_map.points
    lines = ['<?xml version="1.0" encoding="utf-8"?>', "<ArgoverseVectorMap>"]
    for node, (x, y, z) in enumerate(points.tolist()):
        height = f' height="{_number(z)}"' if np.isfinite(z) else ""
        lines.append(f'  <node id="{node}" x="{_number(x)}" y="{_number(y)}"{height}/>')
    offsets = vector_map.offsets.tolist()
    for lane in range(vector_map.num_lanes):
        left, right = int(vector_map.left_neighbor[lane]), int(vector_map.right_neighbor[lane])
        lines.append(f'  <way lane_id="{int(vector_map.lane_ids[lane])}">')
        lines.append(f'    <tag k="has_traffic_control" v="{bool(vector_map.has_traffic_control[lane])}"/>')
        lines.append(f'    <tag k="turn_direction" v="{vector_map.turn_direction[lane]}"/>')
        lines.append(f'    <tag k="is_intersection" v="{bool(vector_map.is_intersection[lane])}"/>')
        lines.append(f'    <tag k="l_neighbor_id" v="{left if left >= 0 else None}"/>')
        lines.append(f'    <tag k="r_neighbor_id" v="{right if right >= 0 else None}"/>')
        lines.extend(f'    <nd ref="{node}"/>' for node in range(offsets[lane], offsets[lane + 1]))
        lines.extend(f'    <tag k="predecessor" v="{p}"/>' for p in vector_map.predecessors[lane])
        lines.extend(f'    <tag k="successor" v="{s}"/>' for s in vector_map.successors[lane])
        lines.append("  </way>")
    lines.append("</ArgoverseVectorMap>")
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode("utf-8"))  # never a half-written map
    return path


def crop_lanes(vector_map: VectorMap, positions: FloatArray, radius: float, *, chunk: int = 2048) -> IntArray:
    """Indices (ascending, i.e. file order) of the lanes whose centerline passes within ``radius`` of a position.

    The distance is to the centerline polyline (its segments, not only its vertices: a long straight
    lane with vertices far apart still counts where an agent drives along its middle). Euclidean, in
    the ground plane, and cheap: lanes whose bounding box is beyond reach are dropped first; a lane
    whose bounding circle lies entirely within ``radius`` of a position (or entirely out of reach of
    all) is settled from its centre; only the segments of the remaining lanes are compared with every
    position (around a local origin). The nearest position is found in float32, so where two
    positions are within about a millimetre of equally near the decision may use either.

    Args:
        vector_map: the city map.
        positions: (N, 2) float64 agent positions (m, city frame).
        radius: metres.
        chunk: vertices or segments compared per block (bounds memory at ``chunk * N`` floats).

    Returns:
        (K,) int64 lane indices into the map's lanes.
    """
    positions = np.unique(np.asarray(positions, dtype=np.float64).reshape(-1, 2), axis=0)
    if positions.shape[0] == 0 or vector_map.num_lanes == 0:
        return np.zeros(0, dtype=np.int64)
    bbox = vector_map.bboxes
    low = positions.min(axis=0) - radius
    high = positions.max(axis=0) + radius
    candidates = np.flatnonzero(
        (bbox[:, 2] >= low[0]) & (bbox[:, 0] <= high[0]) & (bbox[:, 3] >= low[1]) & (bbox[:, 1] <= high[1])
    )
    if candidates.size == 0:
        return candidates.astype(np.int64)
    origin = positions.mean(axis=0)
    local = positions - origin
    box = bbox[candidates]
    centre = (box[:, :2] + box[:, 2:]) / 2.0 - origin
    reach = (
        np.hypot(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]) / 2.0
    )  # every vertex, so every point of the polyline, is this close to the centre
    nearest = np.sqrt(_min_squared_distance(centre, local, chunk))
    settled_in = nearest + reach <= radius
    unsure = ~settled_in & (nearest - reach <= radius)
    keep = settled_in
    if unsure.any():
        lanes = candidates[unsure]
        vertices, offsets = select_polylines(vector_map.points[:, :2], vector_map.offsets, lanes)
        vertices = vertices - origin
        # Segment k of a lane joins its vertices k and k + 1; a one-vertex lane is one point-like segment.
        segments = np.maximum(np.diff(offsets), 1)
        first = ragged_rows(offsets[:-1], segments)
        second = np.minimum(first + 1, np.repeat(offsets[1:] - 1, segments))
        squared = _segment_min_squared_distance(vertices[first], vertices[second], local, chunk)
        segment_offsets = np.concatenate([[0], np.cumsum(segments)[:-1]])
        keep = keep.copy()
        keep[np.flatnonzero(unsure)] = np.logical_or.reduceat(squared <= radius * radius, segment_offsets)
    return candidates[keep].astype(np.int64)


def _closest_point(start: FloatArray, end: FloatArray, target: FloatArray) -> FloatArray:
    """The point (m) of segment ``start..end`` closest to ``target`` (float64 m, broadcast, last axis x, y)."""
    direction = end - start
    length2 = (direction * direction).sum(axis=-1, keepdims=True)
    along = ((target - start) * direction).sum(axis=-1, keepdims=True)
    fraction = np.clip(along / np.where(length2 > 0, length2, 1), 0, 1)  # 0 for a point-like segment
    return start + fraction * direction


def _segment_min_squared_distance(
    start: FloatArray, end: FloatArray, targets: FloatArray, chunk: int
) -> FloatArray:
    """(S,) squared distance (m^2) from each segment (``start``/``end`` (S, 2)) to its nearest target (T, 2).

    As :func:`_min_squared_distance`: the nearest target in float32 (local frame), its distance in float64.
    """
    start32 = start.astype(np.float32)
    direction32 = (end - start).astype(np.float32)
    length2 = (direction32 * direction32).sum(axis=1)
    inverse = np.where(length2 > 0, 1.0 / np.where(length2 > 0, length2, 1), 0).astype(np.float32)
    tx, ty = targets[:, 0].astype(np.float32)[None, :], targets[:, 1].astype(np.float32)[None, :]
    nearest = np.empty(start.shape[0], dtype=np.int64)
    for s in range(0, start.shape[0], chunk):
        block = slice(s, s + chunk)
        # x and y as separate (block, T) arrays: faster than a trailing axis of 2.
        dx, dy = direction32[block, 0:1], direction32[block, 1:2]
        rx, ry = tx - start32[block, 0:1], ty - start32[block, 1:2]
        along = np.clip((rx * dx + ry * dy) * inverse[block, None], 0, 1)
        rx -= along * dx
        ry -= along * dy
        nearest[block] = np.argmin(rx * rx + ry * ry, axis=1)
    difference = targets[nearest] - _closest_point(start, end, targets[nearest])
    return (difference * difference).sum(axis=1)


def _min_squared_distance(points: FloatArray, targets: FloatArray, chunk: int) -> FloatArray:
    """(P,) squared distance (m^2) from each of ``points`` (P, 2) to its nearest of ``targets`` (T, 2).

    Both are in a local frame (metres from an origin near them), so float32 differences keep
    sub-millimetre precision; the minimum is recomputed in float64 for the nearest target.
    """
    points32 = points.astype(np.float32)
    targets32 = targets.astype(np.float32)
    nearest = np.empty(points.shape[0], dtype=np.int64)
    for start in range(0, points.shape[0], chunk):
        block = points32[start : start + chunk]
        dx = block[:, 0:1] - targets32[None, :, 0]
        dy = block[:, 1:2] - targets32[None, :, 1]
        nearest[start : start + chunk] = np.argmin(dx * dx + dy * dy, axis=1)
    difference = points - targets[nearest]
    return (difference * difference).sum(axis=1)
