"""Check a dataset directory against the schema, the row-order contract and its own manifest.

Every problem names the table, the file, and where it can, the scenario and the column, e.g.
``agents/part-00000.parquet: scenario 1a2b..., column step: track 4 has 90 rows, expected 91``.
Work is per part (vectorised with numpy), so memory stays bounded by the largest part.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.arrays import IntArray
from rmpdata.dataset import MANIFEST_NAME, read_manifest, read_parquet, schema, sha256_file
from rmpdata.dataset.grid import misplaced_steps, track_blocks
from rmpdata.dataset.lane_graph import check_lane_graph
from rmpdata.dataset.reader import part_record_problems
from rmpdata.errors import RmpdataError, ValidationError
from rmpdata.geometry import index_within_groups
from rmpdata.storage import AnyPath, as_path

MAX_PROBLEMS = 200


def validate(
    path: AnyPath | str,
    *,
    check_hashes: bool = True,
    raise_on_error: bool = True,
    progress: bool | None = None,
    report: dict[str, int] | None = None,
) -> list[str]:
    """Validate the dataset at ``path``.

    Checks: manifest (schema version, parts, row counts and sha256 of every file), each file's Arrow
    schema (names, types, no missing required columns), the dense agent grid (``num_steps`` rows per
    track, steps ``0..num_steps-1`` in order, unique (scenario, track, step), ``track_index`` 0..N-1),
    keys that join across tables (every row's scenario is in the part's scenarios table, the same
    scenarios in part k of every table), ``current_step < num_steps``, timestamps length, unique
    scenario ids, and finite coordinates on valid rows. ``lane_graph``: every reference resolves to the
    named polyline of the same scenario (a lane, for lane-lane relations) or is flagged ``outside_crop``
    (and then is not in the map), rows in the documented order (:func:`rmpdata.dataset.lane_graph.check_lane_graph`).

    Args:
        path: the dataset directory, or an object-store URI.
        check_hashes: also check every file's sha256 against the manifest (reads every byte; sizes are
            always checked).
        raise_on_error: raise :class:`ValidationError` when problems are found (else only return them).
        progress: a tqdm bar over parts (``None``: only on a terminal).
        report: when given, filled with lane-graph figures that are reported, not failed: ``rows``,
            ``edges``, ``outside_crop`` and ``non_mutual`` (successor/predecessor edges inside the map
            whose other end does not list the reverse relation, which the sources promise).

    Returns:
        The list of problems (empty when valid).

    Raises:
        ValidationError listing the problems when any are found and ``raise_on_error``.
    """
    path = as_path(path)
    problems: list[str] = []
    try:
        manifest = read_manifest(path)
    except RmpdataError as exc:
        problems.append(str(exc))
        if raise_on_error:
            raise ValidationError(problems) from exc
        return problems
    _check_manifest_header(manifest, problems)
    import sys

    from tqdm.auto import tqdm

    # The engine's show_progress rule (on for a terminal unless turned off), without importing a higher layer.
    shown = sys.stderr.isatty() if progress is None else progress
    seen_scenarios: dict[str, str] = {}
    figures: dict[str, int] = report if report is not None else {}
    parts = manifest.get("parts", [])
    if not isinstance(parts, list):
        problems.append(f"{MANIFEST_NAME}: 'parts' is not a list")
        parts = []
    with tqdm(total=len(parts), unit="part", desc="validate", disable=not shown) as bar:
        for index, record in enumerate(parts):
            if len(problems) >= MAX_PROBLEMS:
                break
            bar.update(1)
            if not isinstance(record, dict) or not isinstance(record.get("files", {}), dict):
                problems.append(f"{MANIFEST_NAME}: parts[{index}] is not a part record")
                continue
            # A part name or file path rmpdata would not write (../x, /abs) is reported and never opened.
            unsafe = part_record_problems(path, record)
            if unsafe:
                problems.extend(unsafe)
                continue
            _check_part(path, manifest, record, problems, seen_scenarios, check_hashes, figures)
    if problems and raise_on_error:
        raise ValidationError(problems)
    return problems


def _check_manifest_header(manifest: dict[str, Any], problems: list[str]) -> None:
    if manifest.get("schema_version") not in schema.READABLE_SCHEMA_VERSIONS:
        problems.append(
            f"{MANIFEST_NAME}: schema_version {manifest.get('schema_version')!r}, expected one of "
            f"{', '.join(map(repr, schema.READABLE_SCHEMA_VERSIONS))}"
        )
    tables = manifest.get("tables", [])
    for required in schema.REQUIRED_TABLES:
        if required not in tables:
            problems.append(f"{MANIFEST_NAME}: required table {required!r} is missing")
    for name in tables:
        if name not in schema.SCHEMAS:
            problems.append(f"{MANIFEST_NAME}: unknown table {name!r}")
    rows = manifest.get("counts", {}).get("rows", {})
    for name in tables:
        total = sum(r.get("files", {}).get(name, {}).get("rows", 0) for r in manifest.get("parts", []))
        if rows.get(name) != total:
            problems.append(f"{MANIFEST_NAME}: counts.rows.{name} is {rows.get(name)}, parts sum to {total}")
    if not manifest.get("complete", True):
        problems.append(f"{MANIFEST_NAME}: the dataset is incomplete (a part failed; see 'errors')")


def _read_file(
    path: AnyPath, name: str, info: dict[str, Any], problems: list[str], split: bool, check_hashes: bool
) -> pa.Table | None:
    rel = info.get("path", f"{name}/?")
    file = path / rel
    if not file.is_file():
        problems.append(f"{rel}: table {name}: file is missing")
        return None
    if file.stat().st_size != info.get("bytes"):
        problems.append(
            f"{rel}: table {name}: file has {file.stat().st_size} bytes, manifest says {info.get('bytes')} "
            "(truncated or rewritten)"
        )
    elif check_hashes and sha256_file(file) != info.get("sha256"):
        problems.append(f"{rel}: table {name}: sha256 does not match the manifest")
    try:
        table = read_parquet(file)
    except (pa.ArrowException, OSError, RmpdataError) as exc:
        problems.append(f"{rel}: table {name}: not a readable Parquet file ({exc})")
        return None
    if table.num_rows != info.get("rows"):
        problems.append(f"{rel}: table {name}: {table.num_rows} rows, manifest says {info.get('rows')}")
    expected = schema.schema_for(name, split=split and name == "agents")
    for fld in expected:
        idx = table.schema.get_field_index(fld.name)
        if idx < 0:
            if not fld.nullable:
                problems.append(f"{rel}: table {name}, column {fld.name}: required column is missing")
            continue
        actual = table.schema.field(idx).type
        if actual != fld.type:
            problems.append(f"{rel}: table {name}, column {fld.name}: type {actual}, expected {fld.type}")
        elif not fld.nullable and table.column(idx).null_count:
            problems.append(f"{rel}: table {name}, column {fld.name}: {table.column(idx).null_count} null(s)")
    for extra in table.schema.names:
        if expected.get_field_index(extra) < 0:
            problems.append(f"{rel}: table {name}, column {extra}: not in the schema")
    return table


@dataclass(frozen=True)
class _TableCheck:
    """One table of a part under check, with what its checks need and where they report."""

    #: The table's rows.
    table: pa.Table
    #: (R,) int64 index into ``ids`` of each row's scenario.
    codes: IntArray
    #: The part's scenario ids, in its scenarios-table order.
    ids: list[str]
    #: (S,) int64 steps of each scenario.
    num_steps: IntArray
    #: The table's file, relative to the dataset (problems start with it).
    rel: str
    #: Problems found so far; checks append to it.
    problems: list[str]
    #: The part's scenarios table.
    scenarios: pa.Table


def _check_part(
    path: AnyPath,
    manifest: dict[str, Any],
    record: dict[str, Any],
    problems: list[str],
    seen_scenarios: dict[str, str],
    check_hashes: bool,
    figures: dict[str, int],
) -> None:
    split = bool(manifest.get("is_split"))
    files = record.get("files", {})
    for name in manifest.get("tables", []):
        if name not in files:
            problems.append(f"{MANIFEST_NAME}: part {record.get('part')} has no {name} file")
    tables = {
        name: _read_file(path, name, info, problems, split, check_hashes)
        for name, info in sorted(files.items())
    }
    scenarios = tables.get("scenarios")
    if scenarios is None or "scenario_id" not in scenarios.column_names:
        return
    rel = files["scenarios"]["path"]
    ids = scenarios.column("scenario_id").to_pylist()
    for sid in ids:
        if sid in seen_scenarios:
            problems.append(
                f"{rel}: scenario {sid}, column scenario_id: duplicate (also in {seen_scenarios[sid]})"
            )
        seen_scenarios[sid] = rel
    try:
        num_steps = scenarios.column("num_steps").to_numpy(zero_copy_only=False).astype(np.int64)
        current = scenarios.column("current_step").to_numpy(zero_copy_only=False).astype(np.int64)
        stamps_len = pc.list_value_length(scenarios.column("timestamps_s")).to_numpy(zero_copy_only=False)
    except (KeyError, pa.ArrowInvalid):
        return
    for i in np.flatnonzero((current < 0) | (current >= num_steps)):
        problems.append(
            f"{rel}: scenario {ids[i]}, column current_step: {current[i]} not in 0..{num_steps[i] - 1}"
        )
    for i in np.flatnonzero(stamps_len != num_steps):
        problems.append(
            f"{rel}: scenario {ids[i]}, column timestamps_s: {stamps_len[i]} values, expected {num_steps[i]}"
        )
    checks: dict[str, Callable[[_TableCheck], None]] = {
        "agents": _check_agents,
        "map": _check_map,
    }
    for name, table in tables.items():
        if name == "scenarios" or table is None:
            continue
        codes = _scenario_codes(table, ids, files[name]["path"], name, problems)
        if codes is None:
            continue
        if name in checks:
            checks[name](_TableCheck(table, codes, ids, num_steps, files[name]["path"], problems, scenarios))
    graph, map_table = tables.get("lane_graph"), tables.get("map")
    if graph is not None and map_table is not None and _has_columns(graph, schema.LANE_GRAPH_SCHEMA):
        if _has_columns(map_table, schema.MAP_SCHEMA, ("polyline_id", "polyline_index", "polyline_type")):
            found, part_figures = check_lane_graph(graph, map_table, files["lane_graph"]["path"])
            problems.extend(found)
            for key, value in part_figures.items():
                figures[key] = figures.get(key, 0) + value


def _has_columns(table: pa.Table, target: pa.Schema, names: tuple[str, ...] | None = None) -> bool:
    """True when ``table`` has the columns (all of ``target``'s required ones, or ``names``) with their types."""
    wanted = names if names is not None else [f.name for f in target if not f.nullable] + ["other_index"]
    return all(n in table.column_names and table.schema.field(n).type == target.field(n).type for n in wanted)


def _scenario_codes(
    table: pa.Table, ids: list[str], rel: str, name: str, problems: list[str]
) -> IntArray | None:
    """(R,) int64 scenario code (position in ``ids``) of each row of ``table``.

    None, with a problem appended, when a row names a scenario not in ``ids`` or the rows are not grouped in
    ``ids`` order.
    """
    if table.num_rows == 0:
        return np.zeros(0, dtype=np.int64)
    codes = pc.index_in(table.column("scenario_id"), value_set=pa.array(ids, pa.string()))
    if codes.null_count:
        bad = pc.filter(table.column("scenario_id"), pc.is_null(codes)).to_pylist()
        problems.append(
            f"{rel}: table {name}, scenario {bad[0]}, column scenario_id: not in this part's scenarios table"
        )
        return None
    codes_np = codes.to_numpy(zero_copy_only=False).astype(np.int64)
    if np.any(np.diff(codes_np) < 0):
        row = int(np.flatnonzero(np.diff(codes_np) < 0)[0]) + 1
        problems.append(
            f"{rel}: table {name}, scenario {ids[codes_np[row]]}, column scenario_id: rows are not grouped by "
            f"scenario in scenarios-table order (row {row})"
        )
        return None
    return codes_np


def _check_agents(checked: _TableCheck) -> None:
    """Dense-grid keys, finite coordinates of valid rows and ``num_agents`` of an agents table."""
    table, codes, ids, num_steps, rel, problems = (
        checked.table,
        checked.codes,
        checked.ids,
        checked.num_steps,
        checked.rel,
        checked.problems,
    )
    if table.num_rows == 0:
        return
    needed = ("track_index", "step", "valid", "x", "y")
    if any(c not in table.column_names for c in needed):
        return
    track_index = table.column("track_index").to_numpy(zero_copy_only=False).astype(np.int64)
    step = table.column("step").to_numpy(zero_copy_only=False).astype(np.int64)
    # Blocks of rows with the same (scenario, track_index): each must be one whole track.
    starts, lengths = track_blocks(codes, track_index)
    block_scenario = codes[starts]
    expected_len = num_steps[block_scenario]
    for b in np.flatnonzero(lengths != expected_len)[:10]:
        problems.append(
            f"{rel}: table agents, scenario {ids[block_scenario[b]]}, column step: track_index "
            f"{track_index[starts[b]]} has {lengths[b]} rows, expected {expected_len[b]} (missing or duplicate step)"
        )
    bad_step = np.flatnonzero(misplaced_steps(step, lengths))
    if bad_step.size:
        r = bad_step[0]
        position = r - starts[np.searchsorted(starts, r, side="right") - 1]
        problems.append(
            f"{rel}: table agents, scenario {ids[codes[r]]}, column step: track_index {track_index[r]} has step "
            f"{step[r]} at position {position} (steps must be 0..num_steps-1 in order, unique)"
        )
    # track_index runs 0..N-1 within each scenario, so (scenario, track, step) keys are unique.
    _, tracks_in_run = track_blocks(block_scenario, np.zeros_like(block_scenario))
    expected_index = index_within_groups(tracks_in_run)
    bad_index = np.flatnonzero(track_index[starts] != expected_index)
    if bad_index.size:
        b = bad_index[0]
        problems.append(
            f"{rel}: table agents, scenario {ids[block_scenario[b]]}, column track_index: "
            f"{track_index[starts[b]]} where {expected_index[b]} was expected (duplicate or missing track)"
        )
    track_ids = table.column("track_id")
    per_block_ids = pc.take(track_ids, pa.array(starts))
    key = pc.binary_join_element_wise(
        pc.take(table.column("scenario_id"), pa.array(starts)), per_block_ids, "\x1f"
    )
    if pc.count_distinct(key).as_py() != len(starts):
        problems.append(f"{rel}: table agents, column track_id: a track id appears twice in one scenario")
    valid = table.column("valid").to_numpy(zero_copy_only=False)
    for column in ("x", "y", "heading"):
        if column not in table.column_names:
            continue
        values = table.column(column).to_numpy(zero_copy_only=False).astype(np.float64)
        bad = np.flatnonzero(valid & ~np.isfinite(values))
        if bad.size:
            r = bad[0]
            problems.append(
                f"{rel}: table agents, scenario {ids[codes[r]]}, column {column}: {bad.size} valid row(s) with a "
                f"non-finite value (first: track_index {track_index[r]}, step {step[r]})"
            )
    num_agents = checked.scenarios.column("num_agents").to_numpy(zero_copy_only=False).astype(np.int64)
    tracks_per_scenario = np.bincount(block_scenario, minlength=len(ids))
    for s in np.flatnonzero(tracks_per_scenario != num_agents)[:10]:
        problems.append(
            f"{rel}: table scenarios, scenario {ids[s]}, column num_agents: {num_agents[s]}, but agents has "
            f"{tracks_per_scenario[s]} tracks"
        )


def _check_map(checked: _TableCheck) -> None:
    """Finite coordinates of a map table."""
    table, codes, ids, rel, problems = (
        checked.table,
        checked.codes,
        checked.ids,
        checked.rel,
        checked.problems,
    )
    if table.num_rows == 0 or "x" not in table.column_names or "y" not in table.column_names:
        return
    for column in ("x", "y"):
        values = table.column(column).to_numpy(zero_copy_only=False).astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            problems.append(
                f"{rel}: table map, scenario {ids[codes[bad[0]]]}, column {column}: {bad.size} non-finite value(s)"
            )
