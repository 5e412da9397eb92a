"""Cut and combine datasets: ``subset`` (select scenarios), ``merge`` (put together), ``shard`` (re-partition).

Each writes a normal dataset directory through the stage machinery (atomic parts, resumable, the same files
for any worker count) whose manifest records its lineage: the parents with their manifest hashes, the
operation and the selection, and (through the part index) every scenario id it holds. A subset is therefore
reproducible from its manifest, and a split's subset keeps its ``gt_*`` columns.

Part layout: a subset keeps the parent's parts (part k holds the selected scenarios of parent part k;
parts left empty are dropped); a merge lays the parents' parts end to end; a shard splits the scenarios, in
dataset order, into N contiguous parts of near-equal scenario counts. Where a part is unchanged its files
are copied as bytes, never re-encoded.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.dataset import Dataset, manifest_sha256, open_dataset, part_name, scenario_row_slices, schema
from rmpdata.engine.choice import EngineLike
from rmpdata.engine.stage import BuildPart, PartOutput, PartTask, StageSummary, run_stage
from rmpdata.errors import InputError, RmpdataError
from rmpdata.storage import AnyPath

#: Tables every dataset has; other (derived) tables are carried where every parent has them.
BASE_TABLES = ("scenarios", "agents", "map")


@dataclass(frozen=True)
class Selection:
    """Which scenarios a subset keeps (all criteria must hold; ``None`` means "any").

    Attributes:
        scenario_ids: exactly these scenarios (every one must exist).
        where: a SQL expression over the ``scenarios`` table (polars SQL), e.g. ``"num_agents > 40"``.
        min_targets: at least this many target tracks (``is_target``).
        object_types: at least one target of one of these object types (e.g. ``pedestrian``).
        sample: then keep this many, chosen by a seeded hash of the scenario id (the same N whatever the
            order or partition of the parent; fewer when fewer match).
        seed: the seed of ``sample``.
    """

    scenario_ids: tuple[str, ...] | None = None
    where: str | None = None
    min_targets: int | None = None
    object_types: tuple[str, ...] | None = None
    sample: int | None = None
    seed: int = 0

    def to_json(self) -> dict[str, Any]:
        """The selection as JSON (recorded in the subset's manifest and config)."""
        ids = self.scenario_ids
        return {
            "scenario_ids": None if ids is None else list(ids),
            "where": self.where,
            "min_targets": self.min_targets,
            "object_types": None if self.object_types is None else list(self.object_types),
            "sample": self.sample,
            "seed": self.seed,
        }


def read_scenario_list(items: Sequence[str]) -> tuple[str, ...]:
    """Scenario ids from arguments: each an id, or a file of ids (one per line; ``#`` starts a comment)."""
    ids: list[str] = []
    for item in items:
        path = Path(item)
        if path.is_file():
            for line in path.read_text().splitlines():
                text = line.split("#", 1)[0].strip()
                if text:
                    ids.append(text)
        else:
            ids.append(item)
    return tuple(dict.fromkeys(ids))


def _sample_key(seed: int, scenario_id: str) -> bytes:
    return hashlib.sha256(f"rmpdata-subset:{seed}:{scenario_id}".encode()).digest()


def select_scenarios(dataset: Dataset | Path | str, selection: Selection) -> list[str]:
    """The scenario ids ``selection`` keeps, in dataset order.

    Raises:
        InputError naming unknown scenario ids, an unreadable ``where`` expression, or an empty result.
    """
    ds = open_dataset(dataset)
    scenarios = ds.scenarios.collect()
    order = scenarios["scenario_id"].to_list()
    keep = pl.Series(np.ones(len(order), dtype=bool))
    if selection.scenario_ids is not None:
        wanted = set(selection.scenario_ids)
        unknown = sorted(wanted - set(order))
        if unknown:
            raise InputError(
                f"{len(unknown)} scenario id(s) not in the dataset: {', '.join(unknown[:5])}"
                + (" ..." if len(unknown) > 5 else ""),
                file=str(ds.path),
            )
        keep &= scenarios["scenario_id"].is_in(list(wanted))
    if selection.where:
        try:
            matched = scenarios.select(pl.sql_expr(selection.where).alias("keep"))["keep"]
        except Exception as exc:  # noqa: BLE001  (polars raises several kinds for a bad expression)
            columns = ", ".join(scenarios.columns)
            raise InputError(
                f"--where {selection.where!r}: not a usable expression over the scenarios table ({exc}); "
                f"its columns are {columns}"
            ) from None
        if matched.dtype != pl.Boolean:
            raise InputError(f"--where {selection.where!r} is not a condition (it gives {matched.dtype})")
        keep &= matched.fill_null(False)
    if selection.min_targets is not None or selection.object_types is not None:
        targets = ds.agents.filter((pl.col("step") == 0) & pl.col("is_target").fill_null(False))
        if selection.object_types is not None:
            targets = targets.filter(pl.col("object_type").is_in(list(selection.object_types)))
        counts = targets.group_by("scenario_id").agg(pl.len().alias("targets")).collect()
        minimum = selection.min_targets if selection.min_targets is not None else 1
        if minimum > 0:
            passing = counts.filter(pl.col("targets") >= minimum)["scenario_id"]
            keep &= scenarios["scenario_id"].is_in(passing.implode())
    chosen = [sid for sid, k in zip(order, keep.to_list()) if k]
    if selection.sample is not None and selection.sample < len(chosen):
        ranked = sorted(chosen, key=lambda sid: _sample_key(selection.seed, sid))[: selection.sample]
        kept = set(ranked)
        chosen = [sid for sid in chosen if sid in kept]
    if not chosen:
        raise InputError("the selection keeps no scenario", file=str(ds.path))
    return chosen


def _parent_info(ds: Dataset) -> dict[str, Any]:
    return {"path": str(ds.path), "manifest_sha256": manifest_sha256(ds.path)}


def _filter_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Subset worker: the selected scenarios of one parent part (files copied when all are selected)."""
    del skip_corrupt  # a parent dataset is already validated data
    ds = open_dataset(task.options["dataset"])
    part = task.options["part"]
    tables = task.options["tables"]
    keep = task.options["scenario_ids"]
    if task.options["whole"]:
        return PartOutput(tables={}, copies={name: str(ds.part_file(part, name)) for name in tables})
    value_set = pa.array(keep, pa.string())
    out = {}
    for name, table in ds.read_part(part, tables).items():
        out[name] = table.filter(pc.is_in(table.column("scenario_id"), value_set=value_set))
    return PartOutput(tables=out)


def _copy_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Merge worker: one parent part, copied as bytes."""
    del skip_corrupt
    ds = open_dataset(task.options["dataset"])
    return PartOutput(
        tables={},
        copies={name: str(ds.part_file(task.options["part"], name)) for name in task.options["tables"]},
    )


def _gather_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Shard worker: scenarios ``[start, stop)`` of each listed parent part, in order."""
    del skip_corrupt
    ds = open_dataset(task.options["dataset"])
    names = task.options["tables"]
    pieces: dict[str, list[pa.Table]] = {name: [] for name in names}
    for part, start, stop in task.options["ranges"]:
        tables = ds.read_part(part, names)
        ids = tables["scenarios"].column("scenario_id").to_pylist()
        for name, table in tables.items():
            if name == "scenarios":
                pieces[name].append(table.slice(start, stop - start))
                continue
            offsets = scenario_row_slices(table, ids)
            pieces[name].append(table.slice(offsets[start], offsets[stop] - offsets[start]))
    return PartOutput(tables={name: pa.concat_tables(chunks) for name, chunks in pieces.items()})


def _tables_of(ds: Dataset) -> list[str]:
    """The tables carried: those the schema knows (a table of a later rmpdata is refused, not lost)."""
    unknown = [t for t in ds.tables if t not in schema.TABLES]
    if unknown:
        raise RmpdataError(f"{ds.path}: tables this rmpdata does not know: {', '.join(unknown)}")
    return list(ds.tables)


def _whole_part_task(index: int, ds: Dataset, record: Mapping[str, Any], options: dict[str, Any]) -> PartTask:
    """Output part ``index`` made from one part of ``ds`` (``record``: its manifest row)."""
    return PartTask(
        part=part_name(index),
        inputs=(f"{ds.path}:{record['part']}",),
        size_bytes=int(record["files"]["agents"]["bytes"]),
        options=options,
    )


def _run_operation(
    operation: str,
    tasks: Sequence[PartTask],
    build_part: BuildPart,
    out: Path | str,
    *,
    source: str,
    config: Mapping[str, Any],
    parent: Dataset | None,
    lineage: Mapping[str, Any],
    workers: int,
    engine: EngineLike,
    progress: bool | None,
    overwrite: bool,
) -> StageSummary:
    """Run ``tasks`` as stage ``operation`` and record ``{"operation": operation, **lineage}`` in the manifest.

    Args:
        operation: ``subset``, ``merge`` or ``shard`` (the stage name too).
        tasks: one per output part, in dataset order.
        build_part: the worker that builds a part from its task.
        out: the output dataset directory.
        source: the datasets' source.
        config: the stage config recorded in the manifest.
        parent: the one parent dataset (``None`` for a merge of several).
        lineage: where the new dataset came from (``parents`` and what the operation did).
        workers: processes (the output is the same for any count).
        engine: where the parts run (``local`` or ``ray``).
        progress: show a progress bar (``None``: when the output is a terminal).
        overwrite: replace an existing dataset at ``out``.
    """
    recorded = {"operation": operation, **lineage}
    return run_stage(
        tasks,
        build_part,
        out,
        source=source,
        stage=operation,
        config=config,
        parent=parent,
        workers=workers,
        engine=engine,
        progress=progress,
        overwrite=overwrite,
        finalize_extra=lambda _records: {"lineage": recorded},
    )


def subset(
    dataset: Dataset | Path | str,
    out: Path | str,
    selection: Selection,
    *,
    workers: int = 1,
    engine: EngineLike = None,
    progress: bool | None = None,
    overwrite: bool = False,
) -> StageSummary:
    """Write the scenarios ``selection`` keeps as a new dataset at ``out`` (``rmpdata subset``)."""
    ds = open_dataset(dataset)
    chosen = select_scenarios(ds, selection)
    chosen_set = set(chosen)
    tables = _tables_of(ds)
    ids_of_part: dict[str, list[str]] = {}
    for sid in ds.scenario_ids:
        ids_of_part.setdefault(ds.part_of(sid), []).append(sid)
    tasks: list[PartTask] = []
    for record in ds.manifest["parts"]:
        part = record["part"]
        part_ids = ids_of_part.get(part, [])
        keep = [sid for sid in part_ids if sid in chosen_set]
        if not keep:
            continue
        options = {
            "dataset": str(ds.path),
            "part": part,
            "tables": tables,
            "scenario_ids": keep,
            "whole": len(keep) == len(part_ids),
        }
        tasks.append(_whole_part_task(len(tasks), ds, record, options))
    return _run_operation(
        "subset",
        tasks,
        _filter_part,
        out,
        source=ds.source,
        config={"selection": selection.to_json(), "selected": len(chosen)},
        parent=ds,
        lineage={"parents": [_parent_info(ds)], "selection": selection.to_json()},
        workers=workers,
        engine=engine,
        progress=progress,
        overwrite=overwrite,
    )


def merge(
    datasets: Sequence[Dataset | Path | str],
    out: Path | str,
    *,
    workers: int = 1,
    engine: EngineLike = None,
    progress: bool | None = None,
    overwrite: bool = False,
) -> StageSummary:
    """Put datasets of one source and schema version together (``rmpdata merge``); parts copied as bytes.

    Raises:
        RmpdataError for fewer than two datasets, different sources, schema versions, or dataset and split
        mixed; InputError naming a scenario id that two of them hold.
    """
    opened = [open_dataset(d) for d in datasets]
    if len(opened) < 2:
        raise RmpdataError("merge needs at least two datasets")
    first = opened[0]
    for ds in opened[1:]:
        for what, mine, theirs in (
            ("source", first.source, ds.source),
            ("schema version", first.manifest.get("schema_version"), ds.manifest.get("schema_version")),
            ("kind (dataset or split)", first.is_split, ds.is_split),
        ):
            if mine != theirs:
                raise RmpdataError(
                    f"cannot merge {first.path} and {ds.path}: their {what} differs ({mine} vs {theirs})"
                )
    seen: dict[str, AnyPath] = {}
    for ds in opened:
        for sid in ds.scenario_ids:
            if sid in seen:
                raise InputError(
                    f"in both {seen[sid]} and {ds.path}; merge refuses duplicate scenario ids",
                    scenario_id=sid,
                )
            seen[sid] = ds.path
    common = [t for t in _tables_of(first) if all(ds.has_table(t) for ds in opened)]
    dropped = sorted({t for ds in opened for t in ds.tables} - set(common))
    missing_base = [t for t in BASE_TABLES if t not in common]
    if missing_base:
        raise RmpdataError(f"cannot merge: not every dataset has the {', '.join(missing_base)} table")
    tasks: list[PartTask] = []
    for ds in opened:
        for record in ds.manifest["parts"]:
            options = {"dataset": str(ds.path), "part": record["part"], "tables": common}
            tasks.append(_whole_part_task(len(tasks), ds, record, options))
    parents = [_parent_info(ds) for ds in opened]
    return _run_operation(
        "merge",
        tasks,
        _copy_part,
        out,
        source=first.source,
        config={"parents": parents},
        parent=None,
        lineage={"parents": parents, "tables_not_carried": dropped},
        workers=workers,
        engine=engine,
        progress=progress,
        overwrite=overwrite,
    )


def shard(
    dataset: Dataset | Path | str,
    out: Path | str,
    *,
    parts: int,
    workers: int = 1,
    engine: EngineLike = None,
    progress: bool | None = None,
    overwrite: bool = False,
) -> StageSummary:
    """Re-partition ``dataset`` into ``parts`` parts of near-equal scenario counts (``rmpdata shard``).

    Scenario order is kept; ``parts`` larger than the number of scenarios gives one scenario per part.
    """
    ds = open_dataset(dataset)
    if parts < 1:
        raise RmpdataError(f"--parts must be at least 1, got {parts}")
    tables = _tables_of(ds)
    # (part, index within it) of every scenario, in dataset order.
    located: list[tuple[str, int]] = []
    for record in ds.manifest["parts"]:
        ids = record.get("scenario_ids")
        count = len(ids) if ids is not None else int(record["files"]["scenarios"]["rows"])
        located += [(record["part"], i) for i in range(count)]
    total = len(located)
    if total == 0:
        raise RmpdataError(f"{ds.path}: the dataset has no scenarios to shard")
    num = min(parts, total)
    bounds = np.linspace(0, total, num + 1).round().astype(int)
    sizes = {r["part"]: int(r["files"]["agents"]["bytes"]) for r in ds.manifest["parts"]}
    counts = {r["part"]: max(1, int(r["files"]["scenarios"]["rows"])) for r in ds.manifest["parts"]}
    tasks: list[PartTask] = []
    for k in range(num):
        chunk = located[bounds[k] : bounds[k + 1]]
        ranges: list[list[Any]] = []
        for part, index in chunk:
            if ranges and ranges[-1][0] == part and ranges[-1][2] == index:
                ranges[-1][2] = index + 1
            else:
                ranges.append([part, index, index + 1])
        size = sum(sizes[p] * (b - a) // counts[p] for p, a, b in ranges)
        options = {"dataset": str(ds.path), "tables": tables, "ranges": ranges}
        tasks.append(
            PartTask(
                part=part_name(k),
                inputs=tuple(f"{ds.path}:{r[0]}" for r in ranges),
                size_bytes=size,
                options=options,
            )
        )
    return _run_operation(
        "shard",
        tasks,
        _gather_part,
        out,
        source=ds.source,
        config={"parts": num},
        parent=ds,
        lineage={"parents": [_parent_info(ds)], "parts": num},
        workers=workers,
        engine=engine,
        progress=progress,
        overwrite=overwrite,
    )


def describe_lineage(manifest: Mapping[str, Any]) -> str:
    """One line saying where a subset / merge / shard came from (for ``info`` and the commands)."""
    lineage = manifest.get("lineage") or {}
    if not lineage:
        return ""
    parents = ", ".join(p["path"] for p in lineage.get("parents", []))
    return f"{lineage.get('operation')} of {parents}"
