"""Argoverse 1 (v1.1) motion forecasting -> the common schema.

Input: sequence CSVs (``<seq_id>.csv`` with ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME``), folders
of them (searched recursively) or globs; ordered by folder, then sequence id (numerically).
``scenario_id`` is the file's stem. A part reads all its files in one multi-threaded polars scan.

Agents: steps are the sequence's sorted unique timestamps (50 in train/val, 20 in test; the current
step is 19, the last of the 2 s observed); ``timestamps_s`` keeps the real times from the first, and
``dt`` is the median interval. Tracks are ordered by ``TRACK_ID`` (lexicographic, so the AV's all-zero
id comes first). ``OBJECT_TYPE`` goes to ``source_type``; ``AV`` -> ``is_sdc``; ``AGENT`` ->
``is_target`` and ``is_scored``; ``object_type`` is ``vehicle`` for AV and AGENT (both are cars) and
``unknown`` for OTHERS (the format has no classes). No sizes and no z.

Velocity and heading are *derived* (the format has neither) by :mod:`rmpdata.kinematics`: finite
differences over the real time stamps that never cross the current step. A history step (0..19) uses
only history steps: central ``(p[i+1] - p[i-1]) / (t[i+1] - t[i-1])`` inside a run of consecutive
observed steps, one-sided at its ends, so backward ``(p[19] - p[18]) / (t[19] - t[18])`` at the
current step; a future step uses only future steps (step 20 takes the forward difference to 21). A lone
observation has no velocity (null). Heading = direction of the velocity where the speed is at least
``heading_min_speed``, held from the nearest faster step of the run below it; a run that is never that
fast takes the direction of its net displacement (0 when there is none, e.g. a lone observation),
because the schema requires a finite heading on valid rows. The manifest's config says so
(``derived_columns``, and ``kinematics.rule`` = :data:`rmpdata.kinematics.RULE`).

Map: with ``map_dir`` (the folder of ``pruned_argoverse_<CITY>_<id>_vector_map.xml``) every scenario
gets the ``lane_center`` polylines of its city that pass within ``map_radius`` metres (distance to the
polyline, not only to its vertices) of an agent position observed in the history (steps 0..19; the future is not used, so the crop leaks nothing about
it). Without it the map table is empty and the manifest records ``map: none``. Lanes carry
``is_intersection``, ``turn_direction`` (lower case) and ``has_traffic_control``.

Lane graph: each cropped lane's ``successor`` and ``predecessor`` tags (in file order, ``ordinal``) and
its ``l_neighbor_id``/``r_neighbor_id`` (when not None). A reference to a lane the crop left out is kept
with ``outside_crop`` (and a null ``other_index``), so the crop loses no connectivity.

This module is the converter contract, the dense tables and the map crop; reading and checking the CSV
rows is :mod:`~rmpdata.converters.argoverse.av1_csv`, the city maps are :mod:`~rmpdata.converters.argoverse.av1_map`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata import geometry, kinematics
from rmpdata.arrays import IntArray, ObjectArray
from rmpdata.converters import OptionParser
from rmpdata.converters.argoverse import av1_map
from rmpdata.converters.argoverse.av1_csv import (
    OBJECT_TYPES,
    OBSERVED_STEPS,
    read_frames,
    sequence_role_problems,
    validated_rows,
)
from rmpdata.converters.argoverse.common import (
    agents_table,
    check_unique_ids,
    chunk_tasks,
    concat_columns,
    empty_tables,
    expand_inputs,
    given_options,
    infer_split,
    map_table,
    scenarios_table,
)
from rmpdata.dataset.lane_graph import graph_table
from rmpdata.dataset.schema import empty_table
from rmpdata.engine.stage import PartOutput, PartTask
from rmpdata.errors import InputError
from rmpdata.storage import AnyPath, is_local

SOURCE = "av1"

CURRENT_STEP = OBSERVED_STEPS - 1
TOTAL_STEPS = 50
DEFAULT_MAP_RADIUS_M = 100.0
DEFAULT_HEADING_MIN_SPEED = 0.5


@dataclass(frozen=True)
class Av1Options:
    """Options of ``rmpdata convert av1``.

    Attributes:
        files_per_part: sequence files per output part.
        map_dir: folder with the city vector-map XMLs; ``None`` converts agents only (``map: none``).
        map_radius: metres around the observed agent positions within which lanes are kept.
        heading_min_speed: m/s below which a derived heading is held instead of recomputed.
        split: ``scenarios.split``; ``None`` infers it from a ``train``/``val``/``test_obs``/... folder.
    """

    files_per_part: int = 1000
    map_dir: str | None = None
    map_radius: float = DEFAULT_MAP_RADIUS_M
    heading_min_speed: float = DEFAULT_HEADING_MIN_SPEED
    split: str | None = None

    @classmethod
    def from_options(cls, options: Mapping[str, Any] | None) -> Av1Options:
        """The options from a dict (e.g. ``vars(args)``); unknown keys and ``None`` values are ignored."""
        names = ("files_per_part", "map_dir", "map_radius", "heading_min_speed", "split")
        known = given_options(options, names)
        if "map_dir" in known:
            known["map_dir"] = str(known["map_dir"])
        opts = cls(**known)
        if opts.files_per_part < 1 or not opts.map_radius > 0 or opts.heading_min_speed < 0:
            raise ValueError("files_per_part must be >= 1, map_radius > 0 and heading_min_speed >= 0")
        return opts


def add_arguments(parser: OptionParser) -> None:
    """Options of ``rmpdata convert av1``."""
    parser.add_argument(
        "--files-per-part", type=int, default=1000, help="sequence CSVs per output part (default 1000)"
    )
    parser.add_argument(
        "--map-dir",
        default=None,
        help="folder with pruned_argoverse_<CITY>_<id>_vector_map.xml; without it only agents are converted",
    )
    parser.add_argument(
        "--map-radius",
        type=float,
        default=DEFAULT_MAP_RADIUS_M,
        help="keep lanes passing within this many metres of an observed agent position (default 100)",
    )
    parser.add_argument(
        "--heading-min-speed",
        type=float,
        default=DEFAULT_HEADING_MIN_SPEED,
        help="m/s below which the derived heading is held from the nearest faster step (default 0.5)",
    )
    parser.add_argument(
        "--split", default=None, help="split name for scenarios.split (default: from the folder)"
    )


def config(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """The stage config recorded in the manifest (says which columns are derived and whether a map is)."""
    opts = Av1Options.from_options(options)
    derived = (
        "heading, vx, vy derived by finite differences over the real timestamps, never across the current "
        "step (history steps use steps <= 19, future steps only steps >= 20; central within a run of "
        "consecutive observed steps, one-sided at its ends, so backward at step 19; a lone observation has "
        f"none; heading = velocity direction, held below {opts.heading_min_speed} m/s; a run never that fast "
        "takes its net-displacement direction, or 0)"
    )
    if opts.map_dir is None:
        map_config: Any = "none"
        map_note = "map: none (converted without --map-dir; the map table is empty)"
    else:
        map_config = {
            "dir": opts.map_dir,
            "radius_m": opts.map_radius,
            "crop": "lane centerlines passing within radius_m (distance to the polyline) of an agent position at steps 0..19",
        }
        map_note = f"map: city vector maps from {opts.map_dir}, lanes within {opts.map_radius:g} m of observed agents"
    return {
        **asdict(opts),
        "map": map_config,
        "derived_columns": {"heading": derived, "vx": derived, "vy": derived},
        "kinematics": {
            "rule": kinematics.RULE,
            "text": kinematics.RULE_TEXT,
            "current_step": CURRENT_STEP,
            "heading_min_speed": opts.heading_min_speed,
        },
        "track_order": "TRACK_ID, lexicographic",
        "object_types": dict(OBJECT_TYPES),
        "sizes": "none (the format has no object sizes)",
        "notes": [map_note, derived],
    }


# ----------------------------------------------------------------------------------------- planning


def _sequence_key(path: AnyPath) -> tuple[str, int, str]:
    stem = path.stem
    return (str(path.parent), int(stem) if stem.isdigit() else -1, path.name)


def find_sequences(inputs: Sequence[str | Path]) -> list[AnyPath]:
    """The sequence CSVs named by ``inputs`` (files, folders searched recursively, globs), in order."""
    return sorted(expand_inputs(inputs, "*.csv", "Argoverse 1 sequence CSVs"), key=_sequence_key)


def plan(inputs: Sequence[str | Path], options: Mapping[str, Any] | None) -> list[PartTask]:
    """One task per ``files_per_part`` sequence files (in :func:`find_sequences` order)."""
    opts = Av1Options.from_options(options)
    if opts.map_dir is not None and not Path(opts.map_dir).is_dir():
        raise InputError("the --map-dir folder does not exist", file=opts.map_dir)
    if opts.map_dir is not None and not any(Path(opts.map_dir).glob("*_vector_map.xml")):
        raise InputError(
            "the --map-dir folder holds no Argoverse 1 city vector map (pruned_argoverse_<CITY>_<id>_vector_map.xml)",
            file=opts.map_dir,
        )
    files = find_sequences(inputs)
    remote = [f for f in files if not is_local(f)]
    if remote:  # the CSV reader reads local files; say so before any work rather than fail in a worker
        raise InputError(
            "Argoverse 1 CSVs on object storage are not supported yet: copy them to a local or shared "
            "filesystem first",
            file=str(remote[0]),
        )
    check_unique_ids(files, lambda path: path.stem)
    return chunk_tasks([[p] for p in files], opts.files_per_part, asdict(opts))


def build_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Convert the sequences of one task (runs in a worker process)."""
    opts = Av1Options.from_options(task.options)
    drops: list[dict[str, Any]] = []
    tables, errors = read_sequences(
        [Path(p) for p in task.inputs], opts, skip_corrupt=skip_corrupt, drops=drops
    )
    return PartOutput(tables=tables, errors=errors, drops=drops)


# ------------------------------------------------------------------------------------------ reading


def read_sequences(
    files: Sequence[Path | str],
    options: Av1Options | None = None,
    *,
    skip_corrupt: bool = False,
    drops: list[dict[str, Any]] | None = None,
) -> tuple[dict[str, pa.Table], list[dict[str, Any]]]:
    """Convert sequence CSVs into ``scenarios``, ``agents`` and ``map`` tables (one scenario per file).

    Args:
        files: the CSVs, in output order.
        options: conversion options (map folder, crop radius, heading speed threshold, split).
        skip_corrupt: record bad files in the returned errors instead of raising.
        drops: where to record what a converted sequence lacks (no ``AV`` track: no sdc; several: the
            first is the sdc), see :func:`sequence_role_problems`.

    Returns:
        ``(tables, errors)``; ``errors`` holds ``InputError.as_record()`` of every skipped file.

    Raises:
        InputError naming the file, the row (0-based data row; the message gives the line) and reason.
    """
    opts = options or Av1Options()
    frame, paths, read_errors = read_frames([Path(f) for f in files], skip_corrupt)
    errors = [e.as_record() for e in read_errors]
    if frame.height == 0 and not paths:
        return empty_tables(), errors

    frame, paths, bad = validated_rows(frame, paths)
    # A file with a header and no rows would otherwise vanish from the output without a trace.
    present = set(np.unique(frame["_file"].to_numpy()).tolist()) if frame.height else set()
    for code in range(len(paths)):
        if code not in present:
            bad[code] = InputError("the sequence file has no rows", file=str(paths[code]))
    role_errors, role_drops = sequence_role_problems(frame, paths, skip=set(bad))
    bad.update(role_errors)
    if drops is not None:
        drops.extend(role_drops)
    if bad:
        if not skip_corrupt:
            raise bad[min(bad)]
        errors.extend(bad[code].as_record() for code in sorted(bad))
        frame = frame.filter(~pl.col("_file").is_in(list(bad)))
    if frame.height == 0:
        return empty_tables(), errors
    tables = _convert(frame, paths, opts, skip_corrupt, errors)
    return tables, errors


def _convert(
    frame: pl.DataFrame, files: list[Path], opts: Av1Options, skip_corrupt: bool, errors: list[dict[str, Any]]
) -> dict[str, pa.Table]:
    """Dense agents, scenarios and (optionally) cropped maps of validated rows of several files."""
    codes = np.unique(frame["_file"].to_numpy())  # files present, in output order
    file_of_row = np.searchsorted(codes, frame["_file"].to_numpy())
    step = frame["_step"].to_numpy()
    track = frame["_track"].to_numpy()
    num_files = codes.size
    steps_per_file = np.zeros(num_files, dtype=np.int64)
    np.maximum.at(steps_per_file, file_of_row, step + 1)
    tracks_per_file = np.zeros(num_files, dtype=np.int64)
    np.maximum.at(tracks_per_file, file_of_row, track + 1)

    first_track = np.concatenate([[0], np.cumsum(tracks_per_file)[:-1]])
    global_track = first_track[file_of_row] + track
    num_tracks = int(tracks_per_file.sum())
    file_of_track = np.repeat(np.arange(num_files), tracks_per_file)
    steps_of_track = steps_per_file[file_of_track]
    track_row_start = np.concatenate([[0], np.cumsum(steps_of_track)[:-1]])
    num_rows = int(steps_of_track.sum())
    cell = track_row_start[global_track] + step

    timestamp = frame["TIMESTAMP"].to_numpy()
    step_start = np.concatenate([[0], np.cumsum(steps_per_file)[:-1]])
    times = np.empty(int(steps_per_file.sum()))
    times[step_start[file_of_row] + step] = timestamp  # every (file, step) has a row: steps are ranks
    times -= np.repeat(times[step_start], steps_per_file)  # seconds from each sequence's first timestamp

    valid = np.zeros(num_rows, dtype=bool)
    valid[cell] = True
    x = np.full(num_rows, np.nan)
    y = np.full(num_rows, np.nan)
    x[cell] = frame["X"].to_numpy()
    y[cell] = frame["Y"].to_numpy()
    track_of_row = np.repeat(np.arange(num_tracks), steps_of_track)
    step_of_row = geometry.index_within_groups(steps_of_track)
    t = times[step_start[file_of_track][track_of_row] + step_of_row]
    # History and future are separate segments: no difference crosses the current step.
    segment_start = kinematics.segment_starts(step_of_row, CURRENT_STEP)
    vx, vy, heading = kinematics.derive_kinematics(x, y, t, valid, segment_start, opts.heading_min_speed)

    _, first_row_of_track = np.unique(global_track, return_index=True)
    track_ids = frame["TRACK_ID"].gather(first_row_of_track).to_numpy().astype(object)
    source_type = frame["OBJECT_TYPE"].gather(first_row_of_track).to_numpy().astype(object)
    object_type = np.array([OBJECT_TYPES[s] for s in source_type], dtype=object)
    scenario_ids = np.array([files[c].stem for c in codes], dtype=object)
    first_row_of_file = np.searchsorted(file_of_row, np.arange(num_files))
    cities = frame["CITY_NAME"].gather(first_row_of_file).to_numpy()
    is_sdc = source_type == "AV"
    is_target = source_type == "AGENT"
    agents = agents_table(
        scenario_ids=scenario_ids[file_of_track],
        track_ids=track_ids,
        num_steps=steps_of_track,
        valid=valid,
        x=x,
        y=y,
        heading=heading,
        vx=vx,
        vy=vy,
        object_type=object_type,
        source_type=source_type,
        is_sdc=is_sdc,
        is_target=is_target,
        is_scored=is_target,
    )

    map_all, graph_all, num_polylines = _maps(
        frame, files, codes, file_of_row, step, scenario_ids, cities, opts, skip_corrupt, errors
    )
    failed = {str(e["scenario_id"]) for e in errors if e.get("scenario_id") is not None} & set(
        scenario_ids.tolist()
    )
    sdc_of_file: dict[int, str] = {}
    for index in np.flatnonzero(is_sdc)[::-1]:  # the first AV track of each file wins
        sdc_of_file[int(file_of_track[index])] = str(track_ids[index])
    rows = []
    for f in range(num_files):
        if scenario_ids[f] in failed:
            continue
        ts = times[step_start[f] : step_start[f] + steps_per_file[f]]
        rows.append(
            {
                "scenario_id": scenario_ids[f],
                "source": SOURCE,
                "split": opts.split if opts.split is not None else infer_split(files[codes[f]]),
                "city": str(cities[f]),
                "num_steps": int(steps_per_file[f]),
                "current_step": CURRENT_STEP,
                "dt": float(np.median(np.diff(ts))) if ts.size > 1 else math.nan,
                "timestamps_s": ts.tolist(),
                "sdc_track_id": sdc_of_file.get(f),
                "num_agents": int(tracks_per_file[f]),
                "num_polylines": int(num_polylines[f]),
            }
        )
    if failed:
        agents = agents.filter(pc.invert(pc.is_in(agents.column("scenario_id"), pa.array(sorted(failed)))))
    return {"scenarios": scenarios_table(rows), "agents": agents, "map": map_all, "lane_graph": graph_all}


def _maps(
    frame: pl.DataFrame,
    files: list[Path],
    codes: IntArray,
    file_of_row: IntArray,
    step: IntArray,
    scenario_ids: ObjectArray,
    cities: ObjectArray,
    opts: Av1Options,
    skip_corrupt: bool,
    errors: list[dict[str, Any]],
) -> tuple[pa.Table, pa.Table, IntArray]:
    """Cropped lane centerlines and their lane graph per scenario (none without a map folder).

    ``codes`` are the ``(F,) int64`` file codes (indices into ``files``), ``scenario_ids`` and ``cities``
    ``(F,)`` str per file; ``file_of_row`` and ``step`` are ``(R,) int64`` per CSV row of ``frame``.
    Returns the map and lane_graph tables and the ``(F,) int64`` number of lanes kept per file.
    A missing city map is an error (raised, or recorded in ``errors`` with ``skip_corrupt``).
    """
    num_files = codes.size
    num_polylines = np.zeros(num_files, dtype=np.int64)
    if opts.map_dir is None:
        return empty_table("map"), empty_table("lane_graph"), num_polylines
    observed = step <= CURRENT_STEP
    xy = np.stack([frame["X"].to_numpy(), frame["Y"].to_numpy()], axis=1)[observed]
    observed_file = file_of_row[observed]
    bounds = np.searchsorted(observed_file, np.arange(num_files + 1))
    city_maps: dict[str, av1_map.VectorMap | InputError] = {}
    pieces: list[dict[str, Any]] = []
    for f in range(num_files):
        city = str(cities[f])
        if city not in city_maps:
            try:
                city_maps[city] = av1_map.read_vector_map(av1_map.find_city_map(opts.map_dir, city))
            except InputError as exc:
                city_maps[city] = exc
        vector_map = city_maps[city]
        if isinstance(vector_map, InputError):
            error = InputError(vector_map.reason, file=vector_map.file, scenario_id=str(scenario_ids[f]))
            if not skip_corrupt:
                raise error from None
            errors.append({**error.as_record(), "sequence": str(files[codes[f]])})
            continue
        lanes = av1_map.crop_lanes(vector_map, xy[bounds[f] : bounds[f + 1]], opts.map_radius)
        points, offsets = geometry.select_polylines(vector_map.points, vector_map.offsets, lanes)
        num_polylines[f] = lanes.size
        pieces.append(
            {
                "scenario_ids": [str(scenario_ids[f])] * lanes.size,
                "polyline_ids": vector_map.lane_ids[lanes].astype(str).astype(object),
                "points": points,
                "counts": np.diff(offsets),
                "is_intersection": vector_map.is_intersection[lanes],
                "turn_direction": [str(t).lower() for t in vector_map.turn_direction[lanes]],
                "has_traffic_control": vector_map.has_traffic_control[lanes],
                **{f"graph_{k}": v for k, v in _graph_rows(vector_map, lanes, str(scenario_ids[f])).items()},
            }
        )
    if not pieces:
        return empty_table("map"), empty_table("lane_graph"), num_polylines
    columns = concat_columns(pieces)
    total = len(columns["scenario_ids"])
    table = map_table(
        scenario_ids=columns["scenario_ids"],
        polyline_ids=columns["polyline_ids"],
        points=columns["points"],
        offsets=geometry.offsets_from_counts(columns["counts"]),
        polyline_type=["lane_center"] * total,
        subtype=[None] * total,
        is_intersection=columns["is_intersection"],
        turn_direction=columns["turn_direction"],
        has_traffic_control=columns["has_traffic_control"],
    )
    rows = {k.removeprefix("graph_"): v for k, v in columns.items() if k.startswith("graph_")}
    scenario_order = list(dict.fromkeys(columns["scenario_ids"]))
    return table, graph_table(rows, table, scenario_order), num_polylines


def _graph_rows(vector_map: av1_map.VectorMap, lanes: IntArray, scenario_id: str) -> dict[str, list[Any]]:
    """The lane_graph rows (by id) of the cropped ``lanes`` (``(K,) int64`` indices into the city map)."""
    rows: dict[str, list[Any]] = {
        k: [] for k in ("scenario_id", "lane_id", "relation", "ordinal", "other_id")
    }
    for lane in lanes.tolist():
        lane_id = str(int(vector_map.lane_ids[lane]))
        left, right = int(vector_map.left_neighbor[lane]), int(vector_map.right_neighbor[lane])
        for relation, others in (
            ("successor", vector_map.successors[lane]),
            ("predecessor", vector_map.predecessors[lane]),
            ("left_neighbor", (left,) if left >= 0 else ()),
            ("right_neighbor", (right,) if right >= 0 else ()),
        ):
            for ordinal, other in enumerate(others):
                rows["scenario_id"].append(scenario_id)
                rows["lane_id"].append(lane_id)
                rows["relation"].append(relation)
                rows["ordinal"].append(ordinal)
                rows["other_id"].append(str(int(other)))
    return rows
