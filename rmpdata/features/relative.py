"""Relative-motion features: how the nearby map segments move in an agent's frame over its history.

RMP-YOLO feeds its encoder, beside agents and map polylines, the relative movement between the selected
agent and each road segment over the past steps, a tensor of shape ``(K, T, F)``. For every selected
agent and every history step ``t = 0..current_step``, and for the ``K`` map segments
(:mod:`rmpdata.features.segments`) nearest to the agent's reference position, this module computes:

- ``dx, dy``: the segment centre in the agent's frame at ``t`` (origin at the agent's position at ``t``,
  x axis along its heading at ``t``), metres;
- ``distance``: ``hypot(dx, dy)``, metres;
- ``rel_orientation``: segment direction minus agent heading at ``t``, radians wrapped to [-pi, pi)
  (null/NaN for a segment without a direction: single points such as stop signs);
- ``valid``: the agent was observed at ``t`` (its ``valid`` flag, with finite x, y and heading); the
  values of an invalid step are null/NaN.

The reference position is the agent's *last observed* position at or before ``current_step``; the
segments are ranked by the distance of their centre to it (ties: lower segment index first). Only the
observed columns (``valid``, ``x``, ``y``, ``heading``) are read, never the ``gt_*`` columns of a split,
so under masking the features reflect only what a perception stack would have delivered. An agent never
observed at or before ``current_step`` has no reference: it gets no rows, and the dataset-level function
records it in the manifest.

Entry points: :func:`scene_relative_motion` computes one scenario in memory (the trainer uses it on the
fly); :func:`relative_motion_tables` computes a whole part or batch at once (all its agents together);
:func:`compute_relative_motion` writes the ``relative_motion`` table into a dataset directory (same parts,
atomically, manifest updated), also as ``rmpdata relative DATASET``. The per-element arithmetic runs in
the compiled kernels when they are built (:mod:`rmpdata.features.kernels`), with identical results to the numpy
path.

The per-scene maths and the rows of the table are in :mod:`rmpdata.features.relative_maths` (re-exported
here); this module computes whole parts and the dataset-level stage.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from tqdm.auto import tqdm

from rmpdata.arrays import AnyArray, BoolArray, Int32Array, IntArray, ObjectArray
from rmpdata.dataset import (
    Dataset,
    add_table_files,
    derived_file_stem,
    open_dataset,
    read_parquet,
    read_parquet_schema,
    schema,
    verify_part_record,
    write_table_file,
)
from rmpdata.engine.choice import EngineLike, executor_for_engine
from rmpdata.engine.progress import show_progress
from rmpdata.errors import InputError, RmpdataError
from rmpdata.features.relative_maths import (
    _AGENT_COLUMNS,
    _MAP_COLUMNS,
    _SCENARIO_COLUMNS,
    MAX_CHUNK_ELEMENTS,
    TABLE,
    RelativeMotion,
    RelativeMotionConfig,
    _chosen_tracks,
    _grid,
    _rows_table,
    _table_order,
    _take_track_ids,
    nearest_segments,
    parse_k,
    relative_features,
    scene_relative_motion,
)
from rmpdata.features.segments import (
    SegmentConfig,
    scenario_codes,
    segment_config_for,
    segment_map,
)
from rmpdata.storage import AnyPath


def _drop_records(
    scenario_ids: Sequence[str],
    agent_scenario: IntArray,
    track_ids: ObjectArray,
    has_reference: BoolArray,
    num_segments: IntArray,
    current_steps: IntArray,
) -> list[dict[str, Any]]:
    """One drop record per selected agent that gets no rows.

    Such an agent was never observed at or before the current step (no reference position), or is in a
    scenario without map segments (nothing to relate it to).

    Args:
        scenario_ids: the part's scenario ids, in order.
        agent_scenario: (A,) int64 position of each selected agent's scenario in ``scenario_ids``.
        track_ids: (A,) object (str) track ids.
        has_reference: (A,) bool the agent has a reference position.
        num_segments: (A,) int64 map segments in each agent's scenario.
        current_steps: (C,) int64 current step per scenario.
    """
    dropped = np.flatnonzero(~has_reference | (num_segments == 0))
    records = []
    for a in dropped:
        scenario = int(agent_scenario[a])
        if not has_reference[a]:
            reason = (
                f"agent never observed at or before current_step {int(current_steps[scenario])}: "
                "no reference position"
            )
        else:
            reason = "the scenario has no map segments: no rows"
        records.append(
            {
                "scenario_id": scenario_ids[scenario],
                "track_id": str(track_ids[a]),
                "table": TABLE,
                "reason": reason,
            }
        )
    return records


def relative_motion_tables(
    tables: Mapping[str, pa.Table], config: RelativeMotionConfig | None = None
) -> tuple[pa.Table, list[dict[str, Any]]]:
    """The ``relative_motion`` table of a batch of scenarios (a part, or a batch from ``Dataset.iter_batches``).

    The features of all the batch's agents are computed together (one call per distinct number of
    history steps), so the cost per scenario is a few array operations, not a Python loop over agents.

    Args:
        tables: ``scenarios``, ``agents`` and ``map`` tables covering the same scenarios in the same order.
        config: what to compute.

    Returns:
        ``(table, drops)``: the rows in schema and row order, and one drop record (scenario_id, track_id,
        reason) per selected agent without rows: no reference position, or no map segments in its scenario.
    """
    config = config or RelativeMotionConfig()
    scenarios = tables["scenarios"]
    scenario_ids = scenarios.column("scenario_id").to_pylist()
    current_steps = scenarios.column("current_step").to_numpy(zero_copy_only=False).astype(np.int64)
    num_steps = scenarios.column("num_steps").to_numpy(zero_copy_only=False).astype(np.int64)
    agents = tables["agents"]
    agent_ids, agent_codes = scenario_codes(agents.column("scenario_id"), table="agents")
    position = {sid: i for i, sid in enumerate(scenario_ids)}
    unknown = [sid for sid in agent_ids if sid not in position]
    if unknown:
        raise InputError(
            "agents rows name a scenario that is not in the scenarios table", scenario_id=unknown[0]
        )
    in_order = np.array([position[sid] for sid in agent_ids], dtype=np.int64)
    if np.any(np.diff(in_order) < 0):
        raise InputError("agents rows are not in the order of the scenarios table", table="agents")
    # Row offsets per scenario of the scenarios table (a scenario without agents has an empty range).
    row_offsets = np.searchsorted(in_order[agent_codes], np.arange(len(scenario_ids) + 1), side="left")
    segments = segment_map(tables["map"], config.segments, scenario_ids=scenario_ids)
    uniform = num_steps.size > 0 and np.all(num_steps == num_steps[0])
    # One grid for the whole batch when every scenario has the same number of steps (the usual case).
    grid = _grid(agents, int(num_steps[0]), None, agent_codes) if uniform and agents.num_rows else None

    # Per scenario only the cheap part: check its grid and pick its agents. Then one feature call per
    # number of history steps, over the agents of every scenario that has it.
    # groups[T]: (first agent number, grid columns, chosen tracks) of each scenario with T history steps.
    groups: dict[int, list[tuple[int, Mapping[str, AnyArray], IntArray]]] = {}
    picked_rows: list[IntArray] = []
    picked_scenario: list[IntArray] = []
    picked_index: list[Int32Array] = []
    num_picked = 0
    for index, scenario_id in enumerate(scenario_ids):
        start, stop = int(row_offsets[index]), int(row_offsets[index + 1])
        if stop == start:
            continue
        steps = int(num_steps[index])
        if grid is not None:
            if start % steps or stop % steps:
                raise InputError(
                    f"agents rows are not whole {steps}-step tracks", table="agents", scenario_id=scenario_id
                )
            t0, t1 = start // steps, stop // steps
            columns = {name: values[t0:t1] for name, values in grid.columns.items()}
        else:
            columns = _grid(agents.slice(start, stop - start), steps, scenario_id).columns
        current = int(current_steps[index])
        chosen = _chosen_tracks(columns, steps, scenario_id, current, config)
        groups.setdefault(current + 1, []).append((num_picked, columns, chosen))
        num_picked += chosen.size
        picked_rows.append(start + chosen.astype(np.int64) * steps)
        picked_scenario.append(np.full(chosen.size, index, dtype=np.int64))
        picked_index.append(chosen.astype(np.int32))
    if not picked_rows:
        return schema.empty_table(TABLE), []
    agent_scenario_all = np.concatenate(picked_scenario)
    track_ids_all = _take_track_ids(agents.column("track_id"), np.concatenate(picked_rows))
    track_index_all = np.concatenate(picked_index)
    pieces: list[pa.Table] = []
    has_reference_all = np.zeros(track_ids_all.size, dtype=bool)
    num_segments_all = np.zeros(track_ids_all.size, dtype=np.int64)
    offsets = segments.scenario_offsets
    for num_history, members in groups.items():
        steps_slice = slice(0, num_history)
        # Agents are numbered in scenario order (the loop above) across all groups.
        agent_numbers = np.concatenate([first + np.arange(chosen.size) for first, _, chosen in members])
        x = np.concatenate([columns["x"][chosen, steps_slice] for (_, columns, chosen) in members])
        y = np.concatenate([columns["y"][chosen, steps_slice] for (_, columns, chosen) in members])
        heading = np.concatenate(
            [columns["heading"][chosen, steps_slice] for (_, columns, chosen) in members]
        )
        observed = np.concatenate([columns["valid"][chosen, steps_slice] for (_, columns, chosen) in members])
        agent_scenario = agent_scenario_all[agent_numbers]
        ranges = np.stack([offsets[agent_scenario], offsets[agent_scenario + 1]], axis=1)
        raw = relative_features(
            np.stack([x, y], axis=-1).astype(np.float64),
            heading.astype(np.float64),
            observed.astype(bool),
            segments.centre,
            segments.direction,
            segments.has_direction,
            config.k,
            ranges,
        )
        has_reference_all[agent_numbers] = raw["has_reference"]
        num_segments_all[agent_numbers] = ranges[:, 1] - ranges[:, 0]
        keep = np.flatnonzero(raw["has_reference"] & (ranges[:, 1] > ranges[:, 0]))
        keep = keep[
            _table_order(
                track_ids_all[agent_numbers[keep]], track_index_all[agent_numbers[keep]], agent_scenario[keep]
            )
        ]
        segment = np.maximum(raw["segment"][keep], 0)
        pieces.append(
            _rows_table(
                scenario_ids,
                agent_scenario[keep],
                track_ids_all[agent_numbers[keep]],
                segments.segment_index[segment],
                segments.polyline_index[segment],
                raw["exists"][keep],
                raw["step_valid"][keep],
                [raw[name][keep] for name in ("dx", "dy", "distance", "rel_orientation")],
            )
        )
    table = pieces[0] if len(pieces) == 1 else _in_scenario_order(pieces, scenario_ids)
    drops = _drop_records(
        scenario_ids, agent_scenario_all, track_ids_all, has_reference_all, num_segments_all, current_steps
    )
    return table, drops


def _in_scenario_order(pieces: Sequence[pa.Table], scenario_ids: Sequence[str]) -> pa.Table:
    """Tables of different history lengths merged into scenario order (each keeps its own row order)."""
    table = pa.concat_tables(pieces)
    rank = pc.index_in(table.column("scenario_id"), value_set=pa.array(list(scenario_ids), type=pa.string()))
    order = np.argsort(rank.to_numpy(zero_copy_only=False), kind="stable")
    return table.take(pa.array(order)).combine_chunks()


# ----------------------------------------------------------------------------------------------------
# Dataset level: add the relative_motion table to an existing dataset directory.


@dataclass(frozen=True)
class RelativeMotionSummary:
    """What :func:`compute_relative_motion` did."""

    path: AnyPath
    config: RelativeMotionConfig
    parts_written: int
    rows: int
    dropped_agents: int
    seconds: float
    up_to_date: bool = False

    def describe(self) -> str:
        """A few human lines for the end of the command."""
        k = self.config.as_dict()["k"]
        if self.up_to_date:
            return f"{self.path}: relative_motion (k={k}, agents={self.config.agents}) is up to date, {self.rows:,} rows"
        lines = [
            f"wrote {self.path / TABLE}: {self.rows:,} rows (k={k}, agents={self.config.agents}), "
            f"{self.parts_written} part(s), {self.seconds:.1f} s"
        ]
        if self.dropped_agents:
            lines.append(
                f"{self.dropped_agents} selected agent(s) have no rows: never observed at or before the current "
                "step, or no map segments in their scenario (listed in manifest.json derived.relative_motion.drops)"
            )
        return "\n".join(lines)


def read_part_inputs(dataset: Dataset, part: str) -> dict[str, pa.Table]:
    """The ``scenarios``, ``agents`` and ``map`` columns relative motion reads of one part.

    Only those columns (never the ``gt_*`` columns of a split); strings stay dictionary-encoded, as
    decoding every map point's ids would cost more than the features.
    """
    wanted = {"scenarios": _SCENARIO_COLUMNS, "agents": _AGENT_COLUMNS, "map": _MAP_COLUMNS}
    tables = {}
    for name, columns in wanted.items():
        path = dataset.part_file(part, name)
        file_schema = read_parquet_schema(path)
        present = [c for c in columns if c in file_schema.names]
        strings = [c for c in present if pa.types.is_string(file_schema.field(c).type)]
        tables[name] = read_parquet(
            path, columns=present, read_dictionary=strings if name != "scenarios" else None
        )
    return tables


def compute_part(
    dataset_path: str, part: str, config_dict: Mapping[str, Any]
) -> tuple[pa.Table, list[dict[str, Any]]]:
    """The ``relative_motion`` table and drops of one part of a dataset (top level: runs in worker processes)."""
    dataset = open_dataset(dataset_path)
    tables = read_part_inputs(dataset, part)
    try:
        return relative_motion_tables(tables, RelativeMotionConfig.from_dict(config_dict))
    except InputError as exc:
        where = {k: getattr(exc, k) for k in ("record", "offset", "scenario_id", "row", "column", "table")}
        table = exc.table if exc.table in ("scenarios", "agents", "map") else "agents"
        raise InputError(exc.reason, file=str(dataset.part_file(part, table)), **where) from exc


def _up_to_date(dataset: Dataset, config: RelativeMotionConfig) -> bool:
    derived = dataset.manifest.get("derived", {}).get(TABLE) or {}
    if not dataset.has_table(TABLE) or derived.get("config") != config.as_dict():
        return False
    for record in dataset.manifest["parts"]:
        info = record["files"].get(TABLE)
        if info is None or not verify_part_record(
            dataset.path, {"part": record["part"], "files": {TABLE: info}}
        ):
            return False
    return True


def write_part(
    dataset_path: str, config_dict: Mapping[str, Any], item: tuple[str, str]
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Compute one part's ``relative_motion`` table and write its file (in a worker); its file info and drops.

    ``item`` is ``(part, file stem)`` (the stem from :func:`rmpdata.dataset.derived_file_stem`). The file is
    written straight to the dataset (a path or an object-store URI), so only its info travels back.
    """
    part, stem = item
    table, drops = compute_part(dataset_path, part, config_dict)
    return write_table_file(dataset_path, TABLE, stem, table), drops


def _written_parts(
    dataset: Dataset, config_dict: Mapping[str, Any], workers: int, engine: EngineLike
) -> Iterator[tuple[str, tuple[dict[str, Any], list[dict[str, Any]]]]]:
    """Yield ``(part, (file info, drops))`` in part order, at most ``2 * workers`` parts ahead."""
    parts = dataset.parts
    items = [(part, derived_file_stem(dataset.manifest, TABLE, part)) for part in parts]
    write = functools.partial(write_part, str(dataset.path), dict(config_dict))
    return zip(parts, executor_for_engine(engine, workers, len(parts)).map_ordered(write, items))


def compute_relative_motion(
    dataset_path: Path | str,
    k: int | str | None = 256,
    agents: str = "targets",
    workers: int = 1,
    *,
    segments: SegmentConfig | None = None,
    progress: bool | None = None,
    force: bool = False,
    engine: EngineLike = None,
) -> RelativeMotionSummary:
    """Compute the ``relative_motion`` table of a dataset (or split) and write it into the dataset.

    One ``relative_motion`` part per existing part, written atomically through
    :func:`rmpdata.dataset.add_table`; ``manifest.json`` is rewritten once all parts are written and
    records ``derived.relative_motion`` = ``{"config": ..., "drops": [...]}`` (the selected agents that got
    no rows: never observed at or before the current step, or no map segments in their scenario). Re-running with the same
    config on an unchanged table does nothing; another config replaces the table. The files do not depend
    on ``workers`` or ``engine``.

    Args:
        dataset_path: the dataset directory.
        k: nearest segments per agent, or ``"all"``/``None``.
        agents: ``targets``, ``scored`` or ``all``.
        workers: processes (1: in this process).
        engine: ``local`` (default) or ``ray``: where the parts run; each part's task writes its own file.
        segments: segmentation config (default: :func:`rmpdata.features.segments.segment_config_for` the
            dataset's source: P 20, G 1 m, Argoverse maps densified to 0.5 m).
        progress: tqdm bar over parts (``None``: only on a terminal).
        force: recompute even when the table is up to date.

    Raises:
        InputError naming the part and scenario when a part's tables are inconsistent (the manifest is
        then left as it was).
    """
    started = time.perf_counter()
    dataset = open_dataset(dataset_path)
    segments = segments or segment_config_for(dataset.source)
    config = RelativeMotionConfig(k=parse_k(k), agents=agents, segments=segments)
    for required in ("scenarios", "agents", "map"):
        if not dataset.has_table(required):
            raise RmpdataError(f"{dataset.path}: dataset has no {required!r} table")
    if not force and _up_to_date(dataset, config):
        rows = int(dataset.manifest["counts"]["rows"][TABLE])
        return RelativeMotionSummary(dataset.path, config, 0, rows, 0, time.perf_counter() - started, True)

    drops: list[dict[str, Any]] = []
    rows = 0

    def files() -> Iterator[tuple[str, dict[str, Any]]]:
        nonlocal rows
        bar = tqdm(
            total=len(dataset.parts), unit="part", desc="relative", disable=not show_progress(progress)
        )
        with bar:
            for part, (info, part_drops) in _written_parts(dataset, config.as_dict(), workers, engine):
                drops.extend(part_drops)
                rows += info["rows"]
                bar.update(1)
                yield part, info

    # add_table_files consumes the generator before it writes the manifest, so `drops` is complete by then.
    add_table_files(dataset.path, TABLE, files(), config={"config": config.as_dict(), "drops": drops})
    return RelativeMotionSummary(
        dataset.path, config, len(dataset.parts), rows, len(drops), time.perf_counter() - started
    )


__all__ = [
    "MAX_CHUNK_ELEMENTS",
    "RelativeMotion",
    "RelativeMotionConfig",
    "RelativeMotionSummary",
    "TABLE",
    "compute_part",
    "compute_relative_motion",
    "nearest_segments",
    "parse_k",
    "read_part_inputs",
    "relative_features",
    "relative_motion_tables",
    "scene_relative_motion",
]
