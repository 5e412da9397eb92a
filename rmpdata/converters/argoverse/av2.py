"""Argoverse 2 motion forecasting -> the common schema.

Input: scenario folders ``<id>/scenario_<id>.parquet`` + ``<id>/log_map_archive_<id>.json``, a split
folder of many (searched recursively), single ``scenario_*.parquet`` files, or globs of any of these.

Agents: the Parquet file has one row per *observed* state; they are placed on the dense
``num_timestamps``-step grid (110), ``valid`` false elsewhere. Tracks are ordered by ``track_id``
(lexicographic, as the av2 API's ``groupby`` returns them); a track's type and category come from its
first row (as in the API). ``object_type`` values are already rmpdata names (a value outside the AV2
enum becomes ``other``, the original kept in ``source_type``); ``category`` is the ``TrackCategory``
name; focal -> ``is_target``; scored or focal -> ``is_scored``; the ``AV`` track -> ``is_sdc``. The
format has no sizes and no z: those stay null. Timestamps are the API's
``linspace(start, end, num_timestamps)``, stored as seconds from the first (computed from the
difference ``end - start``, so no precision is lost on 1e17 ns values); ``dt`` is 0.1 s and the current
step is 49 (50 observed steps).

Map (:mod:`~rmpdata.converters.argoverse.av2_map`): for every lane segment a ``lane_center`` polyline
computed from the two lane boundaries as the av2 API does (both resampled to 10 points by chord length and
averaged; the JSON's own ``centerline`` key, which only some maps have, is not used), then its two
``lane_boundary`` polylines (``<lane>_left``/``<lane>_right``, subtype = mark type, ``related_ids = [lane]``),
the pedestrian crossings as ``crosswalk`` polygons (``edge1`` then ``edge2`` reversed) and the
``drivable_area`` polygons. Lane subtype = ``lane_type`` (VEHICLE/BIKE/BUS), ``is_intersection`` kept.

Lane graph: each lane's ``successors`` and ``predecessors`` (list order = ``ordinal``), its
``left_neighbor_id``/``right_neighbor_id`` (when not null), and its two boundaries as ``left_boundary`` /
``right_boundary`` rows naming the ``<lane>_left``/``<lane>_right`` polyline with the mark type (as in
its subtype). A log map is a crop of the city map (100 m around the ego path), so ids it does not hold
are kept with ``outside_crop``.

This module reads the scenario Parquet and assembles the part's tables (the converter contract);
shared Argoverse table building is in ``common``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rmpdata import geometry
from rmpdata.arrays import AnyArray, IntArray
from rmpdata.converters import OptionParser
from rmpdata.converters.argoverse.av2_map import _assemble_map, _map_columns, read_map
from rmpdata.converters.argoverse.common import (
    agents_table,
    check_unique_ids,
    chunk_tasks,
    concat_columns,
    convert_each,
    empty_tables,
    expand_inputs,
    first_bad_row,
    given_options,
    infer_split,
    scenarios_table,
)
from rmpdata.dataset.lane_graph import graph_table
from rmpdata.engine.stage import PartOutput, PartTask
from rmpdata.errors import InputError
from rmpdata.storage import AnyPath, as_path

SOURCE = "av2"

STEP_HZ = 10
OBSERVED_STEPS = 50
TOTAL_STEPS = 110
CURRENT_STEP = OBSERVED_STEPS - 1
DT_S = 1.0 / STEP_HZ
SDC_TRACK_ID = "AV"

#: ``TrackCategory`` names by value.
TRACK_CATEGORIES: tuple[str, ...] = ("TRACK_FRAGMENT", "UNSCORED_TRACK", "SCORED_TRACK", "FOCAL_TRACK")
SCORED_CATEGORIES: frozenset[str] = frozenset({"SCORED_TRACK", "FOCAL_TRACK"})
_FIRST_SCORED_CATEGORY = TRACK_CATEGORIES.index("SCORED_TRACK")  # SCORED_TRACK = 2, FOCAL_TRACK = 3
#: ``ObjectType`` values (all of them are rmpdata object types too).
AV2_OBJECT_TYPES: tuple[str, ...] = (
    "vehicle",
    "pedestrian",
    "motorcyclist",
    "cyclist",
    "bus",
    "static",
    "background",
    "construction",
    "riderless_bicycle",
    "unknown",
)
LANE_MARK_TYPES: tuple[str, ...] = (
    "DASH_SOLID_YELLOW",
    "DASH_SOLID_WHITE",
    "DASHED_WHITE",
    "DASHED_YELLOW",
    "DOUBLE_SOLID_YELLOW",
    "DOUBLE_SOLID_WHITE",
    "DOUBLE_DASH_YELLOW",
    "DOUBLE_DASH_WHITE",
    "SOLID_YELLOW",
    "SOLID_WHITE",
    "SOLID_DASH_WHITE",
    "SOLID_DASH_YELLOW",
    "SOLID_BLUE",
    "NONE",
    "UNKNOWN",
)

_AV2_TYPE_SET = frozenset(AV2_OBJECT_TYPES)

SCENARIO_PREFIX = "scenario_"
MAP_PREFIX = "log_map_archive_"

_IS_STRING: Callable[[pa.DataType], bool] = lambda t: pa.types.is_string(t) or pa.types.is_large_string(t)  # noqa: E731
_IS_NUMBER: Callable[[pa.DataType], bool] = lambda t: pa.types.is_integer(t) or pa.types.is_floating(t)  # noqa: E731

#: Columns of a scenario file, with a test of their Arrow type and its description.
REQUIRED_COLUMNS: dict[str, tuple[Callable[[pa.DataType], bool], str]] = {
    "observed": (pa.types.is_boolean, "bool"),
    "track_id": (_IS_STRING, "string"),
    "object_type": (_IS_STRING, "string"),
    "object_category": (pa.types.is_integer, "integer"),
    "timestep": (pa.types.is_integer, "integer"),
    "position_x": (pa.types.is_floating, "floating point"),
    "position_y": (pa.types.is_floating, "floating point"),
    "heading": (pa.types.is_floating, "floating point"),
    "velocity_x": (pa.types.is_floating, "floating point"),
    "velocity_y": (pa.types.is_floating, "floating point"),
    "scenario_id": (_IS_STRING, "string"),
    "start_timestamp": (_IS_NUMBER, "number"),
    "end_timestamp": (_IS_NUMBER, "number"),
    "num_timestamps": (pa.types.is_integer, "integer"),
    "focal_track_id": (_IS_STRING, "string"),
    "city": (_IS_STRING, "string"),
}
_CONSTANT_COLUMNS = (
    "scenario_id",
    "start_timestamp",
    "end_timestamp",
    "num_timestamps",
    "focal_track_id",
    "city",
)
_STATE_COLUMNS = ("position_x", "position_y", "heading", "velocity_x", "velocity_y")


@dataclass(frozen=True)
class Av2Options:
    """Options of ``rmpdata convert av2``.

    Attributes:
        scenarios_per_part: scenarios per output part.
        centerline_points: points per computed lane centerline (the av2 API uses 10).
        split: the split name written into ``scenarios.split``; ``None`` infers it from a folder named
            ``train``/``val``/``test`` above the scenario (else null).
    """

    scenarios_per_part: int = 1000
    centerline_points: int = geometry.DEFAULT_CENTERLINE_POINTS
    split: str | None = None

    @classmethod
    def from_options(cls, options: Mapping[str, Any] | None) -> Av2Options:
        """The options from a dict (e.g. ``vars(args)``); unknown keys and ``None`` values are ignored."""
        known = given_options(options, ("scenarios_per_part", "centerline_points", "split"))
        opts = cls(**known)
        if opts.scenarios_per_part < 1 or opts.centerline_points < 2:
            raise ValueError("scenarios_per_part must be >= 1 and centerline_points >= 2")
        return opts


def add_arguments(parser: OptionParser) -> None:
    """Options of ``rmpdata convert av2``."""
    parser.add_argument(
        "--scenarios-per-part", type=int, default=1000, help="scenarios per output part (default 1000)"
    )
    parser.add_argument(
        "--centerline-points",
        type=int,
        default=geometry.DEFAULT_CENTERLINE_POINTS,
        help="points per lane centerline computed from the lane boundaries (default 10, as the av2 API)",
    )
    parser.add_argument(
        "--split", default=None, help="split name for scenarios.split (default: from a train/val/test folder)"
    )


def config(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """The stage config recorded in the manifest."""
    opts = Av2Options.from_options(options)
    return {
        **asdict(opts),
        "track_order": "track_id, lexicographic (as the av2 API's groupby)",
        "centerlines": f"computed from lane boundaries: both resampled to {opts.centerline_points} points "
        "by chord length and averaged (av2 API); the map JSON's own 'centerline' key is not used",
        "timestamps": "linspace(start_timestamp, end_timestamp, num_timestamps) as seconds from the first",
        "sizes": "none (the format has no object sizes)",
        "notes": [],
    }


# ----------------------------------------------------------------------------------------- planning


def find_scenarios(inputs: Sequence[str | Path]) -> list[AnyPath]:
    """The scenario Parquet files named by ``inputs`` (files, folders searched recursively, globs), sorted."""
    return sorted(expand_inputs(inputs, f"{SCENARIO_PREFIX}*.parquet", "AV2 scenario files"), key=str)


def scenario_id_from_name(path: AnyPath) -> str:
    """The scenario id in a ``scenario_<id>.parquet`` file name (the stem otherwise)."""
    stem = path.stem
    return stem[len(SCENARIO_PREFIX) :] if stem.startswith(SCENARIO_PREFIX) else stem


def map_path_for(scenario_path: AnyPath) -> AnyPath | None:
    """The map JSON of a scenario: ``log_map_archive_<id>.json`` beside it, else the folder's only map.

    The fallback (a map under another name, as ``from_map_dir`` of the av2 API accepts) applies only
    where the scenario is the folder's only scenario file: in a folder of several scenarios the one
    map there belongs to another scenario, and using it would silently give this one a wrong map.
    """
    exact = scenario_path.parent / f"{MAP_PREFIX}{scenario_id_from_name(scenario_path)}.json"
    if exact.is_file():
        return exact
    scenarios = list(scenario_path.parent.glob(f"{SCENARIO_PREFIX}*.parquet"))
    if len(scenarios) > 1:
        return None
    candidates: list[AnyPath] = [*scenario_path.parent.glob(f"{MAP_PREFIX}*.json")]
    return candidates[0] if len(candidates) == 1 else None  # only one: no order to decide


def plan(inputs: Sequence[str | Path], options: Mapping[str, Any] | None) -> list[PartTask]:
    """One task per ``scenarios_per_part`` scenarios, in sorted path order (each lists parquet + map)."""
    opts = Av2Options.from_options(options)
    groups = []
    files = find_scenarios(inputs)
    check_unique_ids(files, scenario_id_from_name)
    for path in files:
        map_path = map_path_for(path)
        groups.append([path] if map_path is None else [path, map_path])
    return chunk_tasks(groups, opts.scenarios_per_part, asdict(opts))


def build_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Convert the scenarios of one task (runs in a worker process); each table is built once per part."""
    opts = Av2Options.from_options(task.options)
    scenario_files = [as_path(p) for p in task.inputs if p.endswith(".parquet")]
    convert = partial(scenario_columns, split=opts.split)
    pieces, errors = convert_each(scenario_files, convert, skip_corrupt)
    return PartOutput(tables=_tables(pieces, opts.centerline_points), errors=errors)


# ------------------------------------------------------------------------------------------ scenario

#: One converted scenario before table assembly: (scenarios row, agents columns, map columns).
ScenarioColumns = tuple[dict[str, Any], dict[str, Any], dict[str, Any]]


def _tables(pieces: Sequence[ScenarioColumns], centerline_points: int) -> dict[str, pa.Table]:
    """The part's ``scenarios``, ``agents`` and ``map`` tables from converted scenarios, in order."""
    if not pieces:
        return empty_tables()
    agents = concat_columns([p[1] for p in pieces])
    map_columns = concat_columns([p[2] for p in pieces])
    map_part = _assemble_map(map_columns, centerline_points)
    rows = {k.removeprefix("graph_"): v for k, v in map_columns.items() if k.startswith("graph_")}
    scenario_ids = [p[0]["scenario_id"] for p in pieces]
    return {
        "scenarios": scenarios_table([p[0] for p in pieces]),
        "agents": agents_table(**agents),
        "map": map_part,
        "lane_graph": graph_table(rows, map_part, scenario_ids),
    }


def read_scenario(
    path: Path | str,
    map_path: Path | str | None = None,
    *,
    split: str | None = None,
    centerline_points: int = geometry.DEFAULT_CENTERLINE_POINTS,
) -> dict[str, pa.Table]:
    """Convert one AV2 scenario (Parquet + map JSON) into ``scenarios``, ``agents``, ``map``, ``lane_graph``.

    Args:
        path: the ``scenario_<id>.parquet`` file.
        map_path: its map JSON; ``None`` looks beside it (:func:`map_path_for`).
        split: ``scenarios.split``; ``None`` infers it from the folder names.
        centerline_points: points per computed lane centerline.

    Raises:
        InputError naming the file, row/column or map element, and the reason.
    """
    return _tables([scenario_columns(path, map_path, split=split)], centerline_points)


def scenario_columns(
    path: Path | str,
    map_path: Path | str | None = None,
    *,
    split: str | None = None,
) -> ScenarioColumns:
    """One scenario converted to columns (see :func:`read_scenario`), before table assembly.

    Lane centerlines are computed at assembly, for all scenarios of a part in one batch.
    """
    scenario = as_path(path)
    found = map_path_for(scenario) if map_path is None else as_path(map_path)
    if found is None:
        raise InputError(
            f"the scenario's map file {MAP_PREFIX}{scenario_id_from_name(scenario)}.json is missing from {scenario.parent}",
            file=str(scenario),
        )
    info, agents = _agent_columns(scenario)
    map_columns = _map_columns(found, info["scenario_id"])
    info["split"] = split if split is not None else infer_split(scenario)
    info["num_polylines"] = len(map_columns["polyline_ids"])
    return info, agents, map_columns


def _read_parquet(path: AnyPath) -> pa.Table:
    """The required columns of a scenario file; errors name a missing column, wrong type or null."""
    try:
        # One read of the whole (small) file, then decode from memory: faster than file-backed reads.
        parquet = pq.ParquetFile(pa.BufferReader(as_path(path).read_bytes()))
        file_schema = parquet.schema_arrow
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"cannot read the scenario Parquet file: {exc}", file=str(path)) from None
    for name, (is_kind, kind) in REQUIRED_COLUMNS.items():
        index = file_schema.get_field_index(name)
        if index < 0:
            raise InputError(
                f"column {name!r} is missing from the scenario file", file=str(path), column=name
            )
        if not is_kind(file_schema.field(index).type):
            raise InputError(
                f"column {name!r} has type {file_schema.field(index).type}, expected {kind}",
                file=str(path),
                column=name,
            )
    try:
        table = parquet.read(columns=list(REQUIRED_COLUMNS), use_threads=False)
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"cannot read the scenario Parquet file: {exc}", file=str(path)) from None
    for name in REQUIRED_COLUMNS:
        column = table.column(name)
        if column.null_count:
            row = first_bad_row(column.is_null().to_numpy(zero_copy_only=False))
            raise InputError(f"null {name}", file=str(path), row=row, column=name)
    return table


def _numpy(table: pa.Table, name: str) -> AnyArray:
    """Column ``name`` as a (R,) array of the column's own dtype."""
    return table.column(name).to_numpy()


def _codes_below(table: pa.Table, name: str, upper: int, reason: str, path: AnyPath) -> IntArray:
    """Column ``name`` as int64 ``(R,)``, checked to lie in ``0..upper - 1``.

    Args:
        table: the scenario's rows.
        name: an integer column (``timestep``, ``object_category``).
        upper: one past the largest valid value.
        reason: what a value outside the range is, after ``"<name> <value> "`` in the error.
        path: the scenario file, for the error.

    Raises:
        InputError naming the file, the first bad row and the column.
    """
    values = _numpy(table, name).astype(np.int64)
    bad = (values < 0) | (values >= upper)
    if bad.any():
        row = first_bad_row(bad)
        raise InputError(f"{name} {values[row]} {reason}", file=str(path), row=row, column=name)
    return values


def read_scenario_agents(path: Path | str) -> tuple[dict[str, Any], pa.Table]:
    """The scenarios row (as a dict, without ``split``/``num_polylines``) and the agents table of one file.

    Tracks come in ``track_id`` order; rows are the dense ``(num_tracks, num_timestamps)`` grid.
    """
    info, columns = _agent_columns(Path(path))
    return info, agents_table(**columns)


def _agent_columns(path: AnyPath) -> tuple[dict[str, Any], dict[str, Any]]:
    """Validate one scenario file and lay its rows out on the dense grid (``agents_table`` keywords)."""
    table = _read_parquet(path)
    if table.num_rows == 0:
        raise InputError("the scenario file has no rows", file=str(path))
    first = {name: table.column(name)[0].as_py() for name in _CONSTANT_COLUMNS}
    for name in _CONSTANT_COLUMNS:
        differs = pc.not_equal(table.column(name), first[name]).to_numpy(zero_copy_only=False)
        if differs.any():
            raise InputError(
                f"{name} differs from the first row's ({first[name]!r})",
                file=str(path),
                row=first_bad_row(differs),
                column=name,
            )
    scenario_id = str(first["scenario_id"])
    if path.stem.startswith(SCENARIO_PREFIX) and scenario_id_from_name(path) != scenario_id:
        raise InputError(
            f"scenario_id {scenario_id!r} does not match the file name", file=str(path), column="scenario_id"
        )
    num_steps = int(first["num_timestamps"])
    if num_steps <= CURRENT_STEP:
        raise InputError(
            f"num_timestamps is {num_steps}; AV2 scenarios have {TOTAL_STEPS}",
            file=str(path),
            column="num_timestamps",
        )
    duration_ns = first["end_timestamp"] - first["start_timestamp"]
    if not (math.isfinite(duration_ns) and duration_ns > 0):
        raise InputError("end_timestamp is not after start_timestamp", file=str(path), column="end_timestamp")

    timestep = _codes_below(table, "timestep", num_steps, f"is outside 0..{num_steps - 1}", path)
    states = {name: _numpy(table, name).astype(np.float64) for name in _STATE_COLUMNS}
    for name, values in states.items():
        bad = ~np.isfinite(values)
        if bad.any():
            row = first_bad_row(bad)
            raise InputError(f"non-finite {name} ({values[row]})", file=str(path), row=row, column=name)
    states["heading"] = geometry.wrap_angle(states["heading"])
    category_value = _codes_below(
        table, "object_category", len(TRACK_CATEGORIES), "is not a TrackCategory (0..3)", path
    )

    encoded = pc.dictionary_encode(table.column("track_id").combine_chunks())
    track_names = np.asarray(encoded.dictionary.to_pylist(), dtype=object)
    codes = encoded.indices.to_numpy().astype(np.int64)
    order = np.argsort(track_names, kind="stable")  # lexicographic, like the API's groupby
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    num_tracks = track_names.size
    flat = rank[codes] * num_steps + timestep
    seen = np.zeros(num_tracks * num_steps, dtype=np.int64)
    np.add.at(seen, flat, 1)
    if (seen > 1).any():
        by_cell = np.argsort(flat, kind="stable")
        repeat = by_cell[1:][flat[by_cell[1:]] == flat[by_cell[:-1]]]
        row = int(repeat.min())
        raise InputError(
            f"duplicate state: track {str(track_names[codes[row]])!r} has more than one row at timestep {timestep[row]}",
            file=str(path),
            row=row,
        )
    _, first_row = np.unique(codes, return_index=True)  # first row of each track, by dictionary code
    first_row_sorted = first_row[order]

    valid = np.zeros(num_tracks * num_steps, dtype=bool)
    valid[flat] = True
    dense = {}
    for name, values in states.items():
        grid = np.full(num_tracks * num_steps, np.nan)
        grid[flat] = values
        dense[name] = grid

    source_type = np.asarray(
        table.column("object_type").take(pa.array(first_row_sorted)).to_pylist(), dtype=object
    )
    object_type = np.array([t if t in _AV2_TYPE_SET else "other" for t in source_type], dtype=object)
    category = np.asarray(TRACK_CATEGORIES, dtype=object)[category_value[first_row_sorted]]
    track_ids = track_names[order]
    focal_id = str(first["focal_track_id"])
    is_target = track_ids == focal_id
    if not is_target.any():
        raise InputError(f"the focal track {focal_id!r} has no rows", file=str(path), column="focal_track_id")
    is_sdc = track_ids == SDC_TRACK_ID
    agents = dict(
        scenario_ids=np.full(num_tracks, scenario_id, dtype=object),
        track_ids=track_ids,
        num_steps=np.full(num_tracks, num_steps),
        valid=valid,
        x=dense["position_x"],
        y=dense["position_y"],
        heading=dense["heading"],
        vx=dense["velocity_x"],
        vy=dense["velocity_y"],
        object_type=object_type,
        source_type=source_type,
        is_sdc=is_sdc,
        is_target=is_target,
        is_scored=(category_value[first_row_sorted] >= _FIRST_SCORED_CATEGORY) | is_target,
        category=category,
    )
    info = {
        "scenario_id": scenario_id,
        "source": SOURCE,
        "city": str(first["city"]),
        "num_steps": num_steps,
        "current_step": CURRENT_STEP,
        "dt": DT_S,
        "timestamps_s": (np.linspace(0.0, float(duration_ns), num_steps) / 1e9).tolist(),
        "sdc_track_id": SDC_TRACK_ID if is_sdc.any() else None,
        "num_agents": num_tracks,
    }
    return info, agents


__all__ = [
    "SOURCE",
    "Av2Options",
    "add_arguments",
    "build_part",
    "config",
    "find_scenarios",
    "map_path_for",
    "plan",
    "read_map",
    "read_scenario",
    "read_scenario_agents",
    "scenario_columns",
]
