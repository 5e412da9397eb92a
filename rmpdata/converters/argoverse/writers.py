"""Writers of the native Argoverse formats, for scenes in the common schema (synthetic or converted).

They let the demo, the tests and the benchmarks make Argoverse data of any size:

- :func:`write_av2_scenarios`: ``<out>/<id>/scenario_<id>.parquet`` + ``log_map_archive_<id>.json``, with
  the columns and types of the real files (the official av2 API loads them);
- :func:`write_av1_sequences`: ``<out>/<id>.csv`` with ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME``;
- :func:`write_av1_city_maps`: one ``pruned_argoverse_<CITY>_<id>_vector_map.xml`` per city with the
  lane centerlines of all scenes of that city.

What a format cannot carry is left out: AV2 keeps lanes (with their two boundaries), pedestrian
crossings and drivable areas, AV1 keeps lane centerlines only; neither keeps sizes, z of agents or
signals. Every file is written atomically (temporary name, fsync, rename), an AV2 scenario's map
before its Parquet file, so an interrupted writer never leaves a half-written file or a scenario
without its map. AV2 marks the sdc by the track id ``AV``, so the sdc's track is written under that id; AV1 has
exactly one ``AGENT``, the focal track (category ``FOCAL_TRACK``) or else the first target. Numbers are
written at full precision, so reading the files back gives the same values.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rmpdata.arrays import FloatArray, IntArray
from rmpdata.converters.argoverse import av1_map, av2
from rmpdata.dataset import atomic_write_bytes, scenario_row_slices
from rmpdata.geometry import select_polylines

#: AV2 ``start_timestamp`` of written scenarios (ns; any value works, this one is in the dataset's range).
DEFAULT_AV2_START_NS = 315_986_559_400_000_000
#: Lane-type names of other sources -> AV2 ``lane_type``.
_AV2_LANE_TYPES = {"VEHICLE": "VEHICLE", "BIKE": "BIKE", "BUS": "BUS", "BIKE_LANE": "BIKE", "BUS_LANE": "BUS"}
#: Half lane width used when a lane has no boundary on one side (m; AV1 assumes 3.8 m lanes).
DEFAULT_HALF_LANE_WIDTH_M = 1.9


def _scenes(tables: Mapping[str, pa.Table]) -> Iterator[tuple[dict[str, Any], pl.DataFrame, pl.DataFrame]]:
    """(scenario row, agents rows, map rows) of each scenario, in table order."""
    scenarios = tables["scenarios"]
    ids = scenarios.column("scenario_id").to_pylist()
    agents = tables["agents"]
    map_rows = tables.get("map")
    agent_slices = scenario_row_slices(agents, ids)
    map_slices = scenario_row_slices(map_rows, ids) if map_rows is not None else None
    for index, info in enumerate(scenarios.to_pylist()):
        a = _frame(agents.slice(agent_slices[index], agent_slices[index + 1] - agent_slices[index]))
        if map_rows is None or map_slices is None:
            m = pl.DataFrame()
        else:
            m = _frame(map_rows.slice(map_slices[index], map_slices[index + 1] - map_slices[index]))
        yield info, a, m


def _frame(table: pa.Table) -> pl.DataFrame:
    """``table`` as a polars DataFrame (``pl.from_arrow`` of a Table always gives one; its stub says Series too)."""
    frame = pl.from_arrow(table)
    if not isinstance(frame, pl.DataFrame):
        raise TypeError(f"expected a DataFrame from an Arrow table, got {type(frame).__name__}")
    return frame


def _focal_track(tracks: pl.DataFrame) -> str | None:
    """The focal track of a scene: category FOCAL_TRACK (any case), else the first target."""
    focal = tracks.filter(pl.col("category").str.to_uppercase() == "FOCAL_TRACK")
    if focal.height:
        return str(focal["track_id"][0])
    targets = tracks.filter(pl.col("is_target"))
    return str(targets["track_id"][0]) if targets.height else None


def _polylines(map_rows: pl.DataFrame) -> pl.DataFrame:
    """One row per polyline: id, type, subtype, is_intersection, related_ids, points (N, 3) as lists."""
    if map_rows.height == 0:
        return pl.DataFrame()
    return (
        map_rows.group_by("polyline_index", maintain_order=True)
        .agg(
            pl.col("polyline_id").first(),
            pl.col("polyline_type").first(),
            pl.col("subtype").first(),
            pl.col("is_intersection").first(),
            pl.col("related_ids").first(),
            pl.col("x"),
            pl.col("y"),
            pl.col("z"),
        )
        .sort("polyline_index")
    )


def _points(row: Mapping[str, Any]) -> FloatArray:
    """(N, 3) float64 x, y, z (m; a null z as 0) of one polyline's row of lists."""
    z = [0.0 if v is None else v for v in row["z"]]
    return np.stack([np.asarray(row["x"], float), np.asarray(row["y"], float), np.asarray(z, float)], axis=1)


def _xyz_list(points: FloatArray) -> list[dict[str, float]]:
    """One ``{x, y, z}`` dict (m) per row of (N, 3) float64 ``points``."""
    return [{"x": x, "y": y, "z": z} for x, y, z in points.tolist()]


def _offset_line(points: FloatArray, distance: float) -> FloatArray:
    """The (N, 3) float64 polyline (m) shifted ``distance`` metres to its left (negative: right), in the ground plane."""
    if points.shape[0] < 2:
        return points.copy()
    tangent = np.gradient(points[:, :2], axis=0)
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    tangent = tangent / np.where(norm > 0, norm, 1.0)
    out = points.copy()
    out[:, 0] -= tangent[:, 1] * distance
    out[:, 1] += tangent[:, 0] * distance
    return out


def _side(center: FloatArray, boundary: FloatArray) -> str:
    """``left`` or ``right``: on which side of the centerline's direction the boundary lies (both (N, 3) m)."""
    direction = center[-1, :2] - center[0, :2]
    offset = boundary[:, :2].mean(axis=0) - center[:, :2].mean(axis=0)
    return "left" if direction[0] * offset[1] - direction[1] * offset[0] > 0 else "right"


def _integer_ids(ids: list[str]) -> list[int]:
    """The ids as integers where they all are distinct integers, else 1..N."""
    try:
        values = [int(i) for i in ids]
    except ValueError:
        values = []
    if len(values) == len(ids) and len(set(values)) == len(values):
        return values
    return list(range(1, len(ids) + 1))


def _graph_by_lane(graph_rows: pa.Table | None) -> dict[str, dict[str, list[str]]]:
    """``{lane_id: {relation: [other ids in ordinal order]}}`` of one scene's lane_graph rows."""
    out: dict[str, dict[str, list[str]]] = {}
    if graph_rows is None:
        return out
    for lane, relation, other in zip(
        graph_rows.column("lane_id").to_pylist(),
        graph_rows.column("relation").to_pylist(),
        graph_rows.column("other_id").to_pylist(),
    ):
        out.setdefault(lane, {}).setdefault(relation, []).append(other)
    return out


def _lane_reference(other: str, id_of_lane: Mapping[str, int], scenario: str) -> int:
    """The AV2 integer id of a lane reference: the written id of a lane of the map, else the id itself."""
    if other in id_of_lane:
        return id_of_lane[other]
    try:
        return int(other)
    except ValueError:
        raise ValueError(
            f"scenario {scenario}: lane reference {other!r} is outside the map and not an integer id, "
            "which an AV2 map cannot hold"
        ) from None


def av2_map_json(
    map_rows: pl.DataFrame, *, include_centerline: bool = True, graph_rows: pa.Table | None = None
) -> dict[str, Any]:
    """The AV2 map JSON object of one scene's map rows (and its ``lane_graph`` rows, if given).

    ``successor``/``predecessor`` rows become ``successors``/``predecessors`` (in ordinal order), the
    first ``left_neighbor``/``right_neighbor`` row the neighbour id (AV2 has one per side); references to
    lanes outside the map keep their id (an integer).

    Lanes get their ``lane_boundary`` polylines (``related_ids`` naming the lane; side from the id
    suffix ``_left``/``_right`` or else from the geometry); a missing side is the centerline offset by
    1.9 m with mark type ``UNKNOWN``. Lane subtype -> ``lane_type`` (VEHICLE unless it names bikes or
    buses), boundary subtype -> mark type (``UNKNOWN`` unless it is an AV2 mark type). ``crosswalk``
    polygons become ``edge1`` (first half of the vertices) and ``edge2`` (second half, reversed).
    """
    polylines = _polylines(map_rows)
    out: dict[str, Any] = {"lane_segments": {}, "pedestrian_crossings": {}, "drivable_areas": {}}
    if polylines.height == 0:
        return out
    rows = polylines.to_dicts()
    lanes = [r for r in rows if r["polyline_type"] == "lane_center"]
    lane_ids = _integer_ids([r["polyline_id"] for r in lanes])
    id_of_lane = {r["polyline_id"]: i for r, i in zip(lanes, lane_ids)}
    graph = _graph_by_lane(graph_rows)
    scenario = str(map_rows["scenario_id"][0])
    boundaries: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        if r["polyline_type"] == "lane_boundary":
            for lane in r["related_ids"] or []:
                boundaries.setdefault(lane, {})[r["polyline_id"]] = r
    marks = set(av2.LANE_MARK_TYPES)
    for lane, lane_id in zip(lanes, lane_ids):
        center = _points(lane)
        sides: dict[str, tuple[FloatArray, str]] = {}
        for polyline_id, b in boundaries.get(lane["polyline_id"], {}).items():
            points = _points(b)
            side = (
                polyline_id.rsplit("_", 1)[-1]
                if polyline_id.endswith(("_left", "_right"))
                else _side(center, points)
            )
            mark = (b["subtype"] or "").upper()
            sides.setdefault(side, (points, mark if mark in marks else "UNKNOWN"))
        for side, sign in (("left", 1.0), ("right", -1.0)):
            if side not in sides:
                sides[side] = (_offset_line(center, sign * DEFAULT_HALF_LANE_WIDTH_M), "UNKNOWN")
        lane_type = _AV2_LANE_TYPES.get((lane["subtype"] or "").upper(), "VEHICLE")
        segment: dict[str, Any] = {
            "id": lane_id,
            "is_intersection": bool(lane["is_intersection"]),
            "lane_type": lane_type,
            "left_lane_boundary": _xyz_list(sides["left"][0]),
            "left_lane_mark_type": sides["left"][1],
            "right_lane_boundary": _xyz_list(sides["right"][0]),
            "right_lane_mark_type": sides["right"][1],
            "successors": [],
            "predecessors": [],
            "right_neighbor_id": None,
            "left_neighbor_id": None,
        }
        relations = graph.get(lane["polyline_id"], {})
        for relation, key in (("successor", "successors"), ("predecessor", "predecessors")):
            segment[key] = [_lane_reference(o, id_of_lane, scenario) for o in relations.get(relation, [])]
        for side in ("left", "right"):
            neighbours = relations.get(f"{side}_neighbor", [])
            if neighbours:
                segment[f"{side}_neighbor_id"] = _lane_reference(neighbours[0], id_of_lane, scenario)
        if include_centerline:
            segment["centerline"] = _xyz_list(center)
        out["lane_segments"][str(lane_id)] = segment
    others = [r for r in rows if r["polyline_type"] in ("crosswalk", "drivable_area")]
    other_ids = _integer_ids([r["polyline_id"] for r in others])
    used = set(id_of_lane.values())
    next_free = max(used | set(other_ids) | {0}) + 1
    for r, element_id in zip(others, other_ids):
        if element_id in used:  # ids are one namespace in AV2 maps
            element_id, next_free = next_free, next_free + 1
        used.add(element_id)
        points = _points(r)
        if r["polyline_type"] == "crosswalk":
            half = max(points.shape[0] // 2, 1)
            out["pedestrian_crossings"][str(element_id)] = {
                "id": element_id,
                "edge1": _xyz_list(points[:half]),
                "edge2": _xyz_list(points[half:][::-1]),
            }
        else:
            out["drivable_areas"][str(element_id)] = {"id": element_id, "area_boundary": _xyz_list(points)}
    return out


def _av2_scenario_table(info: Mapping[str, Any], agents: pl.DataFrame, start_ns: int) -> pa.Table:
    """The scenario Parquet table of one scene (rows for valid states; columns as the real files)."""
    tracks = agents.filter(pl.col("step") == 0)
    focal = _focal_track(tracks)
    if focal is None:
        raise ValueError(f"scenario {info['scenario_id']}: no target track to write as the AV2 focal track")
    rename = {str(t): av2.SDC_TRACK_ID for t in tracks.filter(pl.col("is_sdc"))["track_id"].to_list()[:1]}
    rows = agents.filter(pl.col("valid"))
    missing = rows.filter(pl.any_horizontal(pl.col("x", "y", "heading", "vx", "vy").is_null()))
    if missing.height:
        raise ValueError(
            f"scenario {info['scenario_id']}: track {missing['track_id'][0]} step {missing['step'][0]} lacks a "
            "position, heading or velocity, which AV2 requires for every observed state"
        )
    category_code = {name: code for code, name in enumerate(av2.TRACK_CATEGORIES)}
    timestamps = info["timestamps_s"]
    duration_ns = round(timestamps[-1] * 1e9) if len(timestamps) > 1 else 0
    frame = rows.select(
        (pl.col("step") <= info["current_step"]).alias("observed"),
        pl.col("track_id").replace(rename).alias("track_id"),
        pl.when(pl.col("object_type").is_in(list(av2.AV2_OBJECT_TYPES)))
        .then(pl.col("object_type"))
        .otherwise(pl.lit("unknown"))
        .alias("object_type"),
        pl.when(pl.col("track_id") == focal)
        .then(pl.lit(category_code["FOCAL_TRACK"]))
        .when(pl.col("category").str.to_uppercase().is_in(list(category_code)))
        .then(
            pl.col("category")
            .str.to_uppercase()
            .replace_strict(category_code, default=None, return_dtype=pl.Int64)
        )
        .when(pl.col("is_scored"))
        .then(pl.lit(category_code["SCORED_TRACK"]))
        .otherwise(pl.lit(category_code["UNSCORED_TRACK"]))
        .cast(pl.Int64)
        .alias("object_category"),
        pl.col("step").cast(pl.Int64).alias("timestep"),
        pl.col("x").alias("position_x"),
        pl.col("y").alias("position_y"),
        pl.col("heading").cast(pl.Float64),
        pl.col("vx").cast(pl.Float64).alias("velocity_x"),
        pl.col("vy").cast(pl.Float64).alias("velocity_y"),
        pl.lit(str(info["scenario_id"])).alias("scenario_id"),
        pl.lit(float(start_ns)).alias("start_timestamp"),
        pl.lit(float(start_ns + duration_ns)).alias("end_timestamp"),
        pl.lit(int(info["num_steps"]), dtype=pl.Int64).alias("num_timestamps"),
        pl.lit(rename.get(focal, focal)).alias("focal_track_id"),
        pl.lit(str(info["city"] or "synthetic")).alias("city"),
    )
    return frame.to_arrow()


def write_av2_scenarios(
    tables: Mapping[str, pa.Table],
    out_dir: Path | str,
    *,
    start_timestamp_ns: int = DEFAULT_AV2_START_NS,
    include_centerline: bool = True,
) -> list[Path]:
    """Write every scene as an AV2 scenario folder ``<out_dir>/<id>/`` (scenario Parquet + map JSON).

    Args:
        tables: ``scenarios``, ``agents`` and ``map`` tables in the common schema (e.g. from
            ``rmpdata.synthetic.generate_scenes`` with ``SceneConfig.av2()``), and ``lane_graph`` when
            there is one (successors, predecessors and neighbours are written from it).
        out_dir: the split folder to write into.
        start_timestamp_ns: every scenario's ``start_timestamp``; ``end_timestamp`` adds its duration.
        include_centerline: also write each lane's centerline under the ``centerline`` key, as the
            real forecasting maps do (readers compute centerlines from the boundaries anyway).

    Returns:
        The scenario folders, in table order.

    Raises:
        ValueError for a scene AV2 cannot express (no target track, current step other than 49,
        an observed state without heading or velocity).
    """
    out_dir = Path(out_dir)
    written = []
    graph = tables.get("lane_graph")
    ids = tables["scenarios"].column("scenario_id").to_pylist()
    graph_slices = scenario_row_slices(graph, ids) if graph is not None else None
    for index, (info, agents, map_rows) in enumerate(_scenes(tables)):
        graph_rows = None
        if graph is not None and graph_slices is not None:
            graph_rows = graph.slice(graph_slices[index], graph_slices[index + 1] - graph_slices[index])
        if info["current_step"] != av2.CURRENT_STEP:
            raise ValueError(
                f"scenario {info['scenario_id']}: current step {info['current_step']}, but AV2 has "
                f"{av2.OBSERVED_STEPS} observed steps (use SceneConfig.av2())"
            )
        folder = out_dir / str(info["scenario_id"])
        table = _av2_scenario_table(info, agents, start_timestamp_ns)
        map_json = av2_map_json(map_rows, include_centerline=include_centerline, graph_rows=graph_rows)
        # The map first: a scenario file that exists always has its map beside it.
        atomic_write_bytes(
            folder / f"{av2.MAP_PREFIX}{info['scenario_id']}.json", json.dumps(map_json).encode("utf-8")
        )
        buffer = pa.BufferOutputStream()
        pq.write_table(table, buffer)
        atomic_write_bytes(folder / f"{av2.SCENARIO_PREFIX}{info['scenario_id']}.parquet", buffer.getvalue())
        written.append(folder)
    return written


def write_av1_sequences(
    tables: Mapping[str, pa.Table],
    out_dir: Path | str,
    *,
    start_timestamp_s: float = 0.0,
    city: str | None = None,
) -> list[Path]:
    """Write every scene as an AV1 sequence CSV ``<out_dir>/<scenario_id>.csv``.

    Rows are the valid states, ordered by step then track; ``TIMESTAMP`` is ``start_timestamp_s`` plus
    the scene's ``timestamps_s``. ``OBJECT_TYPE`` is ``AV`` for the sdc, ``AGENT`` for the focal track
    (see module doc) and ``OTHERS`` for the rest. ``CITY_NAME`` is ``city`` or the scene's city.

    Returns:
        The CSV paths, in table order.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for info, agents, _ in _scenes(tables):
        tracks = agents.filter(pl.col("step") == 0)
        focal = _focal_track(tracks)
        sdc = tracks.filter(pl.col("is_sdc"))["track_id"].to_list()[:1]
        times = pl.Series("t", np.asarray(info["timestamps_s"], dtype=np.float64) + start_timestamp_s)
        frame = (
            agents.filter(pl.col("valid"))
            .sort("step", "track_index")
            .select(
                pl.col("step"),
                pl.col("track_id").alias("TRACK_ID"),
                pl.when(pl.col("track_id").is_in(sdc))
                .then(pl.lit("AV"))
                .when(pl.col("track_id") == (focal or ""))
                .then(pl.lit("AGENT"))
                .otherwise(pl.lit("OTHERS"))
                .alias("OBJECT_TYPE"),
                pl.col("x").alias("X"),
                pl.col("y").alias("Y"),
                pl.lit(str(city or info["city"] or "PIT")).alias("CITY_NAME"),
            )
        )
        frame = frame.with_columns(pl.Series("TIMESTAMP", times.to_numpy()[frame["step"].to_numpy()])).select(
            "TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME"
        )
        path = out_dir / f"{info['scenario_id']}.csv"
        atomic_write_bytes(path, frame.write_csv().encode("utf-8"))
        written.append(path)
    return written


def _same_lanes(ids: list[str], starts: IntArray, offsets: IntArray, xyz: FloatArray) -> bool:
    """True when the lane ids are integers and every id that repeats (across scenes) has the same points.

    ``offsets`` are the (L + 1,) int64 lane boundaries into the (M, 3) float64 ``xyz`` (m).
    """
    try:
        [int(i) for i in ids]
    except ValueError:
        return False
    first: dict[str, int] = {}
    for k, lane_id in enumerate(ids):
        if lane_id not in first:
            first[lane_id] = k
            continue
        j = first[lane_id]
        if not np.array_equal(
            xyz[offsets[j] : offsets[j + 1]], xyz[offsets[k] : offsets[k + 1]], equal_nan=True
        ):
            return False
    return True


def vector_map_from_tables(tables: Mapping[str, pa.Table], city: str) -> av1_map.VectorMap:
    """An AV1 city map holding the ``lane_center`` polylines of every scene in ``tables``.

    Scenes cut from one city map share lanes: where the lane ids are integers and a repeated id always
    has the same centerline, each lane is written once under its id (so converting the written map again
    gives the same ids and graph). Otherwise every scene's lane is its own lane, numbered 1..L in order.
    ``turn_direction``, ``has_traffic_control`` and ``is_intersection`` come from the map columns, the
    successors, predecessors and neighbours from ``lane_graph`` when the tables have one (a reference
    outside the scene's map keeps its id, which must then be an integer).
    """
    map_rows = _frame(tables["map"]) if tables["map"].num_rows else pl.DataFrame()
    lanes = map_rows.filter(pl.col("polyline_type") == "lane_center") if map_rows.height else map_rows
    if lanes.height == 0:
        return av1_map.VectorMap.unconnected_lanes(
            city, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(1, np.int64)
        )
    # Rows are grouped by scenario then polyline_index, so a change of either starts a new lane.
    key = lanes.select(pl.struct("scenario_id", "polyline_index").rle_id())["scenario_id"].to_numpy()
    starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    offsets = np.concatenate([starts, [lanes.height]]).astype(np.int64)
    source_ids = lanes["polyline_id"].to_numpy()[starts].astype(str).tolist()
    scenes = lanes["scenario_id"].to_numpy()[starts].astype(str).tolist()
    xyz = np.stack(
        [lanes["x"].to_numpy(), lanes["y"].to_numpy(), lanes["z"].to_numpy().astype(np.float64)], axis=1
    )
    if _same_lanes(source_ids, starts, offsets, xyz):
        keep = sorted({lane_id: k for k, lane_id in reversed(list(enumerate(source_ids)))}.values())
        new_id = {(scene, lane_id): int(lane_id) for scene, lane_id in zip(scenes, source_ids)}
    else:
        keep = list(range(len(source_ids)))
        new_id = {(scene, lane_id): k + 1 for k, (scene, lane_id) in enumerate(zip(scenes, source_ids))}
    keep_array = np.asarray(keep, dtype=np.int64)
    points, lane_offsets = select_polylines(xyz, offsets, keep_array)

    def per_lane(column: str, default: Any) -> list[Any]:
        if column not in lanes.columns:
            return [default] * len(keep)
        values = lanes[column].to_numpy()[starts]
        return [default if values[k] is None else values[k] for k in keep]

    relations: dict[tuple[str, str], dict[str, list[int]]] = {}
    graph = tables.get("lane_graph")
    if graph is not None:
        for scene, lane, relation, other in zip(
            graph.column("scenario_id").to_pylist(),
            graph.column("lane_id").to_pylist(),
            graph.column("relation").to_pylist(),
            graph.column("other_id").to_pylist(),
        ):
            if relation not in ("successor", "predecessor", "left_neighbor", "right_neighbor"):
                continue
            target = new_id.get((scene, other))
            if target is None:
                try:
                    target = int(other)
                except ValueError:
                    raise ValueError(
                        f"scenario {scene}: lane {lane} {relation} {other!r} is outside the map and not an "
                        "integer id, which an AV1 map cannot hold"
                    ) from None
            relations.setdefault((scene, lane), {}).setdefault(relation, []).append(target)
    lane_relations = [relations.get((scenes[k], source_ids[k]), {}) for k in keep]

    def neighbor(side: str) -> IntArray:
        return np.array([r.get(f"{side}_neighbor", [-1])[0] for r in lane_relations], dtype=np.int64)

    return av1_map.VectorMap(
        city=city,
        lane_ids=np.array([new_id[(scenes[k], source_ids[k])] for k in keep], dtype=np.int64),
        points=points,
        offsets=lane_offsets,
        has_traffic_control=np.array(per_lane("has_traffic_control", False), dtype=bool),
        is_intersection=np.array(per_lane("is_intersection", False), dtype=bool),
        turn_direction=np.array([str(t).upper() for t in per_lane("turn_direction", "none")], dtype=object),
        left_neighbor=neighbor("left"),
        right_neighbor=neighbor("right"),
        predecessors=tuple(tuple(r.get("predecessor", [])) for r in lane_relations),
        successors=tuple(tuple(r.get("successor", [])) for r in lane_relations),
    )


def write_av1_city_maps(
    tables: Mapping[str, pa.Table], map_dir: Path | str, *, city: str | None = None
) -> list[Path]:
    """Write one AV1 vector-map XML per city (``city`` overrides the scenes' cities) into ``map_dir``.

    Scenes of one city share its map, so lanes of scenes that overlap in space are all near each of them.
    """
    map_dir = Path(map_dir)
    scenarios = _frame(tables["scenarios"])
    cities = [city] if city else sorted({c or "PIT" for c in scenarios["city"].to_list()})
    written = []
    for name in cities:
        ids = (
            scenarios["scenario_id"]
            if city
            else scenarios.filter(pl.col("city").fill_null("PIT") == name)["scenario_id"]
        )
        selection = pa.array(ids.to_list(), pa.string())
        subset = {
            name: tables[name].filter(pc.is_in(tables[name].column("scenario_id"), selection))
            for name in ("map", "lane_graph")
            if tables.get(name) is not None
        }
        vector_map = vector_map_from_tables(subset, name)
        written.append(av1_map.write_vector_map(vector_map, map_dir / av1_map.map_file_name(name)))
    return written
