"""What the Argoverse 1 and Argoverse 2 converters share.

Part planning, per-scenario error handling, split names, option parsing, and assembling dense agents
and map tables from flat numpy arrays.

The stage machinery itself (workers, resumability, progress, manifest) is :mod:`rmpdata.engine.stage`, shared
with every other converter; this module only holds the Argoverse-specific glue around it.
"""

from __future__ import annotations

import fnmatch
import glob
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata import kinematics
from rmpdata.arrays import BoolArray, FloatArray, IntArray, ObjectArray
from rmpdata.dataset import part_name, schema
from rmpdata.engine.stage import PartTask
from rmpdata.errors import InputError, RmpdataError
from rmpdata.geometry import index_within_groups
from rmpdata.storage import AnyPath, ObjectPath, as_path, glob_uri, has_magic

#: Folder names that say which split a file belongs to (AV2 ``train/val/test``, AV1 ``.../<split>/data``).
KNOWN_SPLITS: tuple[str, ...] = ("train", "val", "test", "test_obs", "forecasting_sample")

T = TypeVar("T")
R = TypeVar("R")


def infer_split(path: AnyPath) -> str | None:
    """The split a native file belongs to, from the nearest known folder name above it (or ``None``)."""
    parents: list[AnyPath] = [*path.parents]
    for parent in parents[:3]:
        if parent.name in KNOWN_SPLITS:
            return parent.name
    return None


def expand_inputs(inputs: Sequence[str | AnyPath], pattern: str, what: str) -> list[AnyPath]:
    """The files named by ``inputs``: files as given, folders searched recursively for ``pattern``, globs.

    A folder search skips hidden files (names starting with ``.``); a file named explicitly is kept.
    Inputs may be object-store URIs (``s3://bucket/val/``, ``s3://bucket/val/*/scenario_*.parquet``).

    A folder matched by a glob may hold no such files (it is skipped), but every input must give at
    least one file, else an InputError names it.
    """
    found: set[AnyPath] = set()
    for item in inputs:
        text = str(item)
        if isinstance(item, ObjectPath) or isinstance(as_path(text), ObjectPath):
            found.update(_expand_uri(text, pattern, what))
            continue
        # A path that exists is taken literally, even when its name has glob characters ("data [v1]").
        is_glob = glob.has_magic(text) and not Path(text).exists()
        matches = [Path(p) for p in sorted(glob.glob(text))] if is_glob else [Path(text)]
        if not matches:
            raise InputError("no file or folder matches this pattern", file=text)
        files: set[Path] = set()
        for path in matches:
            if path.is_dir():
                # Hidden files (macOS "._1.csv" forks, editors' and writers' temporaries) are never data.
                files.update(p for p in path.rglob(pattern) if not p.name.startswith(".") and p.is_file())
            elif path.is_file():
                files.add(path)
            elif not is_glob:
                raise InputError("no such file or folder", file=text)
        if not files:
            raise InputError(f"no {what} ({pattern}) in this {'pattern' if is_glob else 'folder'}", file=text)
        found.update(files)
    return sorted(found, key=str)


def _expand_uri(text: str, pattern: str, what: str) -> list[AnyPath]:
    """The files an object-store input names (see :func:`expand_inputs`)."""
    path = ObjectPath(text)
    try:
        if has_magic(path.uri):
            files: list[AnyPath] = [p for p in glob_uri(text) if fnmatch.fnmatchcase(p.name, pattern)]
        elif path.is_file():
            files = [path]
        elif path.is_dir():
            files = [p for p in path.rglob(pattern) if not p.name.startswith(".")]
        else:
            raise InputError("no such file or folder", file=text)
    except RmpdataError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"cannot list the input: {exc}", file=text) from None
    except OSError as exc:
        raise InputError(f"cannot list the input: {exc}", file=text) from None
    if not files:
        raise InputError(f"no {what} ({pattern}) under this URI", file=text)
    return files


def given_options(options: Mapping[str, Any] | None, names: Sequence[str]) -> dict[str, Any]:
    """The entries of ``options`` named in ``names`` whose value is not ``None`` (unknown keys dropped).

    Args:
        options: a converter's options (e.g. ``vars(args)``), or ``None`` for none.
        names: the option names the converter knows.
    """
    options = options or {}
    return {k: options[k] for k in names if options.get(k) is not None}


def check_unique_ids(paths: Sequence[AnyPath], scenario_id: Callable[[AnyPath], str]) -> None:
    """Raise an InputError when two input files would give the same scenario id (e.g. two splits)."""
    seen: dict[str, AnyPath] = {}
    for path in paths:
        key = scenario_id(path)
        if key in seen:
            raise InputError(
                f"scenario id {key!r} also comes from {seen[key]}; convert each split into its own dataset",
                file=str(path),
                scenario_id=key,
            )
        seen[key] = path


def chunk_tasks(
    groups: Sequence[Sequence[AnyPath]], per_part: int, options: Mapping[str, Any]
) -> list[PartTask]:
    """One :class:`PartTask` per ``per_part`` consecutive input groups (a group: the files of one scenario).

    ``inputs`` lists every file of the part (so the manifest records them); ``size_bytes`` sums their sizes.
    """
    if per_part < 1:
        raise ValueError(f"per-part count must be >= 1, got {per_part}")
    tasks = []
    for index, start in enumerate(range(0, len(groups), per_part)):
        files = [str(f) for group in groups[start : start + per_part] for f in group]
        size = sum(
            group_file.stat().st_size for group in groups[start : start + per_part] for group_file in group
        )
        tasks.append(
            PartTask(part=part_name(index), inputs=tuple(files), size_bytes=size, options=dict(options))
        )
    return tasks


def convert_each(
    items: Sequence[T], convert: Callable[[T], R], skip_corrupt: bool
) -> tuple[list[R], list[dict[str, Any]]]:
    """Convert every item; an :class:`InputError` fails the call, or with ``skip_corrupt`` is recorded.

    Returns the converted items and the error records (``InputError.as_record()``).
    """
    converted: list[R] = []
    errors: list[dict[str, Any]] = []
    for item in items:
        try:
            converted.append(convert(item))
        except InputError as exc:
            if not skip_corrupt:
                raise
            errors.append(exc.as_record())
    return converted, errors


def _nullable(values: FloatArray, mask: BoolArray, kind: pa.DataType) -> pa.Array:
    """A float column from ``(R,) float64`` values with nulls where the ``(R,) bool`` ``mask`` is False or NaN."""
    out, valid = kinematics.float_values(values, mask, kind)
    return pa.array(out, type=kind, mask=~valid)


def _heading_column(heading: FloatArray, mask: BoolArray) -> pa.Array:
    """float32 heading (``(R,)`` radians) with nulls like :func:`_nullable`, kept in ``[-pi, pi)`` after the cast.

    An angle just below pi rounds to float32(pi), so the cast alone could leave the half-open range.
    """
    out, valid = kinematics.heading_values(heading, mask)
    return pa.array(out, type=pa.float32(), mask=~valid)


def agents_table(
    *,
    scenario_ids: ObjectArray,
    track_ids: ObjectArray,
    num_steps: IntArray,
    valid: BoolArray,
    x: FloatArray,
    y: FloatArray,
    heading: FloatArray,
    vx: FloatArray,
    vy: FloatArray,
    object_type: ObjectArray,
    source_type: ObjectArray,
    is_sdc: BoolArray,
    is_target: BoolArray,
    is_scored: BoolArray,
    category: ObjectArray | None = None,
) -> pa.Table:
    """An agents table (dense grid, contract order) from per-track and flat per-row arrays.

    Args:
        scenario_ids: (N,) object (str) scenario of each track; tracks are in ``track_index`` order
            within each scenario and scenarios in part order (so are all per-track arrays).
        track_ids: (N,) object (str) track ids.
        num_steps: (N,) int steps of each track (its scenario's ``num_steps``).
        valid: (R,) bool with R = ``num_steps.sum()``, rows track-major then step.
        x: (R,) float64 metres; invalid rows and NaN values become nulls (so for every state column).
        y: (R,) float64 metres.
        heading: (R,) float64 radians.
        vx: (R,) float64 m/s.
        vy: (R,) float64 m/s.
        object_type: (N,) object (str) rmpdata object type names.
        source_type: (N,) object (str) the source's own type names.
        is_sdc: (N,) bool the track is the self-driving car.
        is_target: (N,) bool the track is a prediction target.
        is_scored: (N,) bool the track is scored.
        category: (N,) object array of category names (or ``None``: all null).

    Returns:
        A table in :data:`rmpdata.dataset.schema.AGENTS_SCHEMA` (z, sizes, difficulty null; is_interest false).
    """
    num_steps = np.asarray(num_steps, dtype=np.int64)
    rows = int(num_steps.sum())
    num_tracks = num_steps.shape[0]
    track_of_row = np.repeat(np.arange(num_tracks), num_steps)
    scenario_start = np.ones(num_tracks, dtype=bool)
    if num_tracks > 1:
        scenario_start[1:] = scenario_ids[1:] != scenario_ids[:-1]
    first_track = np.flatnonzero(scenario_start)
    track_index = index_within_groups(np.diff(np.append(first_track, num_tracks)))
    step = index_within_groups(num_steps)
    valid = np.asarray(valid, dtype=bool)

    track_rows = pa.array(track_of_row.astype(np.int32))

    def per_row(values: ObjectArray, kind: pa.DataType) -> pa.Array:
        return pa.array(list(values), kind).take(track_rows)

    def per_row_bool(values: BoolArray) -> pa.Array:
        return pa.array(np.asarray(values, dtype=bool)[track_of_row])

    columns = {
        "scenario_id": per_row(scenario_ids, pa.string()),
        "track_id": per_row(track_ids, pa.string()),
        "track_index": pa.array(track_index[track_of_row].astype(np.int32)),
        "step": pa.array(step.astype(np.int32)),
        "valid": pa.array(valid),
        "x": _nullable(x, valid, pa.float64()),
        "y": _nullable(y, valid, pa.float64()),
        "heading": _heading_column(heading, valid),
        "vx": _nullable(vx, valid, pa.float32()),
        "vy": _nullable(vy, valid, pa.float32()),
        "object_type": per_row(object_type, pa.string()),
        "source_type": per_row(source_type, pa.string()),
        "is_sdc": per_row_bool(is_sdc),
        "is_target": per_row_bool(is_target),
        "is_scored": per_row_bool(is_scored),
        "is_interest": pa.array(np.zeros(rows, dtype=bool)),
    }
    if category is not None:
        columns["category"] = per_row(category, pa.string())
    return _table(columns, schema.AGENTS_SCHEMA, rows)


def map_table(
    *,
    scenario_ids: Sequence[str],
    polyline_ids: Sequence[str],
    points: FloatArray,
    offsets: IntArray,
    polyline_type: Sequence[str],
    subtype: Sequence[str | None],
    is_intersection: Sequence[bool | None] | None = None,
    related_ids: Sequence[list[str] | None] | None = None,
    turn_direction: Sequence[str | None] | None = None,
    has_traffic_control: Sequence[bool | None] | None = None,
) -> pa.Table:
    """A map table (one or more scenarios) from flat polyline points.

    Args:
        scenario_ids: the scenario of each polyline (one entry per polyline, as every per-polyline
            argument); polylines are grouped by scenario and ``polyline_index`` restarts at 0 in each.
        polyline_ids: the polyline ids.
        polyline_type: schema polyline type names.
        subtype: subtypes (``None`` where there is none).
        is_intersection: lane flags (``None``: all null).
        related_ids: ids of related polylines (``None``: all null).
        turn_direction: AV1 turn directions (``None``: all null).
        has_traffic_control: AV1 traffic control flags (``None``: all null).
        points: (M, 3) float64 x, y, z (NaN z becomes null).
        offsets: (P + 1,) int64 polyline boundaries into ``points``.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    counts = np.diff(offsets)
    num_polylines = counts.shape[0]
    polyline_of_point = np.repeat(np.arange(num_polylines), counts)
    point_index = index_within_groups(counts)
    indices = pa.array(polyline_of_point, pa.int32())
    scenario_array = pa.array(list(scenario_ids), pa.string())
    scenario_start = np.ones(num_polylines, dtype=bool)
    if num_polylines > 1:
        scenario_start[1:] = pc.not_equal(scenario_array[1:], scenario_array[:-1]).to_numpy(
            zero_copy_only=False
        )
    first_polyline = np.flatnonzero(scenario_start)
    polyline_index = index_within_groups(np.diff(np.append(first_polyline, num_polylines)))

    def per_point(values: Sequence[Any], kind: pa.DataType) -> pa.Array:
        return pa.array(list(values), kind).take(indices)

    z = points[:, 2] if points.shape[0] else np.zeros(0)
    columns = {
        "scenario_id": scenario_array.take(indices),
        "polyline_id": per_point(polyline_ids, pa.string()),
        "polyline_index": pa.array(polyline_index[polyline_of_point].astype(np.int32)),
        "point_index": pa.array(point_index.astype(np.int32)),
        "x": pa.array(points[:, 0]),
        "y": pa.array(points[:, 1]),
        "z": pa.array(np.where(np.isfinite(z), z, 0.0), mask=~np.isfinite(z)),
        "polyline_type": per_point(polyline_type, pa.string()),
        "subtype": per_point(subtype, pa.string()),
    }
    if is_intersection is not None:
        columns["is_intersection"] = per_point(is_intersection, pa.bool_())
    if turn_direction is not None:
        columns["turn_direction"] = per_point(turn_direction, pa.string())
    if has_traffic_control is not None:
        columns["has_traffic_control"] = per_point(has_traffic_control, pa.bool_())
    if related_ids is not None:
        # take() on a list array repeats each polyline's list for its points.
        columns["related_ids"] = pa.array(list(related_ids), pa.list_(pa.string())).take(indices)
    return _table(columns, schema.MAP_SCHEMA, points.shape[0])


def concat_columns(parts: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Concatenate per-scenario column pieces (numpy arrays or lists, the same keys in every piece).

    Lets a part build each table once from all its scenarios instead of one small table per scenario.
    """
    out: dict[str, Any] = {}
    for key in parts[0]:
        values = [part[key] for part in parts]
        if isinstance(values[0], np.ndarray):
            out[key] = np.concatenate(values)
        else:
            out[key] = [item for value in values for item in value]
    return out


def _table(columns: Mapping[str, pa.Array], target: pa.Schema, rows: int) -> pa.Table:
    """A table in ``target`` from arrays of exactly its types; absent columns become nulls."""
    arrays = [columns[f.name] if f.name in columns else pa.nulls(rows, f.type) for f in target]
    return pa.Table.from_arrays(arrays, schema=target)


def scenarios_table(rows: Sequence[Mapping[str, Any]]) -> pa.Table:
    """A scenarios table from one dict per scenario (keys: the scenarios schema's columns)."""
    columns = {field.name: [row.get(field.name) for row in rows] for field in schema.SCENARIOS_SCHEMA}
    return pa.table(columns, schema=schema.SCENARIOS_SCHEMA)


def empty_tables() -> dict[str, pa.Table]:
    """The tables of a part with no converted scenario (0 rows each)."""
    return {name: schema.empty_table(name) for name in ("scenarios", "agents", "map", "lane_graph")}


def first_bad_row(bad: npt.ArrayLike) -> int:
    """Index of the first True in a boolean mask (the caller knows there is one)."""
    return int(np.flatnonzero(bad)[0])
