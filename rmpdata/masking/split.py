"""Make a split: run a pipeline over every part of a dataset and write the result beside its truth.

Part k of the split comes from part k of the parent (through ``rmpdata.engine.stage.run_stage``, so it is
resumable and the same for any worker count). The split keeps the parent's tables: ``agents`` in
``SPLIT_AGENTS_SCHEMA`` (observed + ``gt_*``), ``scenarios`` with ``num_agents`` counting id-switch
fragments, ``map`` and ``signals`` copied. ``relative_motion`` is not copied (it would describe the
truth); recompute it on the split with ``rmpdata relative``.

The manifest's ``masking`` entry holds the pipeline, the seed, the parent's manifest hash, the
calibration (if any) and the realised figures (``rmpdata.masking.figures``); its ``config.kinematics``
says which observed columns were re-derived from the observed positions, under which rule
(:func:`split_rederive`), and ``config.derived_columns`` flags them for splits of the split.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from rmpdata import kinematics
from rmpdata.dataset import Dataset, manifest_sha256, open_dataset
from rmpdata.dataset.schema import empty_table
from rmpdata.engine.choice import EngineLike
from rmpdata.engine.stage import BuildPart, PartOutput, PartTask, StageSummary, run_stage
from rmpdata.errors import InputError, RmpdataError
from rmpdata.kinematics import Rederive
from rmpdata.masking.batch import ScenarioRun, TrackBatch, scenario_runs, track_batch
from rmpdata.masking.config import ConfigError, Pipeline, load_pipeline, load_preset
from rmpdata.masking.figures import add_figures, part_figures, summarise
from rmpdata.masking.generators import apply_pipeline
from rmpdata.masking.split_rows import fragment_counts, split_agents
from rmpdata.storage import AnyPath, as_path

MASK_STAGE = "mask"
#: Tables a split copies from its parent unchanged.
COPIED_TABLES: tuple[str, ...] = ("map", "signals", "lane_graph")
#: Parent tables a split is made from (it rebuilds or copies them); derived tables such as
#: ``relative_motion`` are not among them, so adding one to the parent does not orphan its splits.
PARENT_TABLES: tuple[str, ...] = ("scenarios", "agents", *COPIED_TABLES)


def parent_file_hashes(dataset: Dataset) -> dict[str, dict[str, str]]:
    """``{part: {table: sha256}}`` of the dataset's :data:`PARENT_TABLES` files, from its manifest."""
    return {
        record["part"]: {
            table: record["files"][table]["sha256"] for table in PARENT_TABLES if table in record["files"]
        }
        for record in dataset.manifest.get("parts", [])
    }


def made_from(split_manifest: Mapping[str, Any], dataset: Dataset) -> bool:
    """Whether ``dataset`` is the dataset a split (its ``split_manifest``) was made from.

    True when its manifest hash is the one the split recorded, or, when only the manifest changed
    (e.g. ``rmpdata relative`` added a derived table), when every file of :data:`PARENT_TABLES` is
    still the one the split recorded.
    """
    recorded = (split_manifest.get("parent") or {}).get("manifest_sha256")
    if recorded is not None and manifest_sha256(dataset.path) == recorded:
        return True
    files = (split_manifest.get("masking") or {}).get("parent_files_sha256")
    return files is not None and files == parent_file_hashes(dataset)


@dataclass(frozen=True)
class MaskSummary:
    """What ``mask_dataset`` did.

    Attributes:
        path: the split directory.
        pipeline: the pipeline as run (after calibration).
        seed: the seed.
        realised: the realised figures (``figures.summarise``), as in the manifest.
        stage: the stage summary (parts written / kept / failed).
    """

    path: AnyPath
    pipeline: Pipeline
    seed: int
    realised: dict[str, Any]
    stage: StageSummary

    @property
    def ok(self) -> bool:
        """True when no part of the split failed."""
        return self.stage.ok

    @property
    def observed_fraction(self) -> float | None:
        """Observed fraction of the true history over all agents."""
        return self.realised["observed_fraction"].get("all")

    def describe(self) -> str:
        """Human lines: the stage summary, then the realised observed fraction per group."""
        fractions = self.realised["observed_fraction"]
        shown = ", ".join(f"{g} {v:.3f}" for g, v in fractions.items() if v is not None)
        lines = [self.stage.describe(), f"observed fraction of history: {shown}"]
        if self.realised.get("switches"):
            lines.append(f"id switches: {self.realised['switches']}")
        if self.realised.get("noise_rms"):
            lines.append(
                "noise rms: " + ", ".join(f"{c} {v:.4g}" for c, v in self.realised["noise_rms"].items())
            )
        return "\n".join(lines)


def build_split_part(
    tables: Mapping[str, pa.Table],
    seed: int,
    corrupt: Callable[[TrackBatch, ScenarioRun], None],
    *,
    where: str = "",
    rederive: Rederive | None = None,
) -> tuple[dict[str, pa.Table], dict[str, Any]]:
    """Build one split part: read each run of scenarios into a batch, ``corrupt`` it, write it out.

    Args:
        tables: the parent part's tables (``scenarios`` and ``agents`` at least).
        seed: the split's seed (it keys the batch's random streams).
        corrupt: changes a batch in place (a pipeline, or a mask file's recorded observation).
        where: the part's name for errors.
        rederive: observed columns re-derived from the split's observed (noisy) positions
            (:func:`rmpdata.masking.split_rows.split_agents`); noise drawn for them is discarded, since the
            derivation from noisy positions replaces it.

    Returns:
        (the split part's tables, the part's figures (``figures.part_figures`` summed over runs)).
    """
    scenarios = tables["scenarios"]
    agents = tables["agents"]
    num_agents = scenarios.column("num_agents").to_numpy(zero_copy_only=False).astype(np.int64)
    pieces: list[pa.Table] = []
    figures: list[dict[str, Any]] = []
    added = np.zeros(scenarios.num_rows, dtype=np.int64)
    for run in scenario_runs(scenarios, agents, where):
        rows = agents.slice(run.row_start, run.row_stop - run.row_start)
        batch = track_batch(rows, run.scenario_ids, run.num_steps, run.current_step, seed, where=where)
        corrupt(batch, run)
        times = None
        if rederive:
            for name in rederive.columns:
                batch.noise.pop(name, None)
            stamps = scenarios.column("timestamps_s").slice(run.first, run.end - run.first)
            try:
                times = kinematics.history_times(stamps, run.num_steps)
            except ValueError as exc:
                raise InputError(
                    f"cannot re-derive kinematics: {exc}", file=where, table="scenarios"
                ) from None
        table, layout = split_agents(rows, batch, rederive, times)
        pieces.append(table)
        figures.append(part_figures(batch, layout))
        added[run.first : run.end] = fragment_counts(batch, layout)
    out: dict[str, pa.Table] = {}
    if added.any():
        scen_columns = {name: scenarios.column(name) for name in scenarios.column_names}
        scen_columns["num_agents"] = pa.array((num_agents + added).astype(np.int32))
        out["scenarios"] = pa.table(scen_columns, schema=scenarios.schema)
    else:
        out["scenarios"] = scenarios
    if len(pieces) == 1:
        out["agents"] = pieces[0]
    elif pieces:
        out["agents"] = pa.concat_tables(pieces)
    else:
        out["agents"] = empty_table("agents", split=True)
    for name in COPIED_TABLES:
        if name in tables:
            out[name] = tables[name]
    return out, add_figures(figures)


def corrupt_part(
    tables: Mapping[str, pa.Table],
    pipeline: Pipeline,
    seed: int,
    *,
    where: str = "",
    rederive: Rederive | None = None,
) -> tuple[dict[str, pa.Table], dict[str, Any]]:
    """Corrupt one part's tables with ``pipeline`` (see :func:`build_split_part`)."""
    return build_split_part(
        tables, seed, lambda batch, run: apply_pipeline(batch, pipeline), where=where, rederive=rederive
    )


def split_rederive(dataset: Dataset, pipeline: Pipeline) -> Rederive:
    """What a split of ``dataset`` made with ``pipeline`` re-derives (:func:`rmpdata.kinematics.plan_rederive`)."""
    return kinematics.plan_rederive(dataset.manifest.get("config") or {}, pipeline.kinematics)


def _build_mask_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Worker: read part ``task.part`` of the parent, corrupt it, return the split's tables."""
    options = task.options
    parent = open_dataset(options["parent"])
    tables = parent.read_part(task.part, ["scenarios", "agents"])
    pipeline = Pipeline.from_dict(options["pipeline"], source="pipeline")
    out, figures = corrupt_part(
        tables,
        pipeline,
        int(options["seed"]),
        where=f"{parent.path}/{task.part}",
        rederive=Rederive.from_json(options.get("kinematics")),
    )
    return PartOutput(tables=out, copies=copied_files(parent, task.part), extra={"masking": figures})


def copied_files(parent: Dataset, part: str) -> dict[str, str]:
    """The parent's files of the tables a split keeps unchanged (map, signals, lane_graph), to copy as bytes."""
    return {name: str(parent.part_file(part, name)) for name in COPIED_TABLES if parent.has_table(name)}


def resolve_pipeline(
    config: Pipeline | str | Path | Mapping[str, Any] | None = None, preset: str | None = None
) -> Pipeline:
    """A pipeline from exactly one of: a :class:`Pipeline`, a dict, a TOML/JSON file path, a preset name."""
    if preset is not None and config is None:
        return load_preset(preset)
    if config is not None and preset is None:
        if isinstance(config, Pipeline):
            return config
        if isinstance(config, Mapping):
            return Pipeline.from_dict(dict(config))
        return load_pipeline(config)
    raise ConfigError("give exactly one of a pipeline config (--config FILE) or a preset (--preset NAME)")


def _config_source(config: Pipeline | str | Path | Mapping[str, Any] | None) -> str | None:
    """The config's file name for messages (``None`` for an in-memory pipeline)."""
    return str(config) if isinstance(config, (str, Path)) else None


def history_lengths(dataset: Dataset) -> list[int]:
    """The distinct history lengths (current_step + 1) of a dataset's scenarios."""
    frame = dataset.scenarios.select("current_step").unique().collect()
    return sorted(int(c) + 1 for c in frame["current_step"].to_list())


def check_pipeline_fits(
    pipeline: Pipeline, dataset: Dataset, *, source: str | None = None, skip_calibrated: bool = False
) -> None:
    """Raise :class:`ConfigError` when a generator does not fit the dataset's history length(s).

    ``source`` names the config (file or preset) in the message; ``skip_calibrated`` leaves out the
    generators that calibration will replace (their parameters are placeholders until then).
    """
    source = source or pipeline.name or "pipeline"
    for history in history_lengths(dataset):
        for position, generator in enumerate(pipeline.generators):
            if skip_calibrated and getattr(generator, "calibrate", False):
                continue
            generator.check_history(history, f"{source}: generator {position + 1} ({generator.name})")


def check_uncalibrated_defaults(pipeline: Pipeline, dataset: Dataset, *, source: str | None = None) -> None:
    """Raise :class:`ConfigError` for calibrated generators run uncalibrated on a history they do not fit.

    That is: ``pipeline`` runs its ``calibrate = true`` generators on their built-in parameters (no
    ``--calibrate-from``) over a history length they were not fitted to.
    """
    fitted = pipeline.defaults_history_steps
    if fitted is None or not pipeline.needs_calibration:
        return
    other = [h for h in history_lengths(dataset) if h != fitted]
    if other:
        raise ConfigError(
            f"{source or pipeline.name or 'pipeline'}: its calibrated generators' built-in parameters were "
            f"fitted to {fitted}-step histories, but {dataset.path} has {', '.join(map(str, other))}-step "
            "histories; calibrate them from a reference of this source with --calibrate-from REF"
        )


def check_output_path(dataset: Dataset, out: AnyPath) -> None:
    """Raise :class:`RmpdataError` when ``out`` is the parent dataset or inside it."""
    if out.resolve() == dataset.path.resolve():
        raise RmpdataError(f"{out}: refusing to write a split over its parent dataset")
    if dataset.path.resolve() in out.resolve().parents:
        raise RmpdataError(f"{out}: refusing to write a split inside its parent dataset {dataset.path}")


def check_parent(dataset: Dataset, validate_parent: bool, progress: bool | None = None) -> None:
    """Raise when the parent is incomplete or (with ``validate_parent``) fails validation (progress bar)."""
    if not dataset.manifest.get("complete", True):
        raise RmpdataError(f"{dataset.path}: the dataset is incomplete (a part failed); fix it first")
    if validate_parent:
        from rmpdata.dataset.validate import validate

        validate(dataset.path, progress=progress)


def parent_part_tasks(
    dataset: Dataset, parts: Sequence[str], options: Callable[[str], dict[str, Any]]
) -> list[PartTask]:
    """One stage task per part of the parent ``dataset`` (sized by its agents file), with ``options(part)``."""
    records = {r["part"]: r for r in dataset.manifest.get("parts", [])}
    tasks = []
    for part in parts:
        size = int(records[part]["files"].get("agents", {}).get("bytes", 0))
        tasks.append(
            PartTask(part=part, inputs=(f"{dataset.path}:{part}",), size_bytes=size, options=options(part))
        )
    return tasks


def run_mask_stage(
    dataset: Dataset,
    out: AnyPath,
    pipeline: Pipeline,
    seed: int,
    *,
    config_extra: Mapping[str, Any] | None = None,
    workers: int = 1,
    progress: bool | None = None,
    overwrite: bool = False,
    parts: Sequence[str] | None = None,
    engine: EngineLike = None,
) -> MaskSummary:
    """Run the mask stage (checks already done): one task per parent part."""
    pipeline_json = pipeline.to_json()
    rederive = split_rederive(dataset, pipeline)
    config = {
        "pipeline": pipeline_json,
        "seed": int(seed),
        # How the observed kinematics were made; a split of this split re-derives the same columns.
        "kinematics": rederive.to_json(),
        "derived_columns": {name: kinematics.RULE_TEXT for name in rederive.columns},
        **dict(config_extra or {}),
    }
    parent_hash = manifest_sha256(dataset.path)
    parent_files = parent_file_hashes(dataset)
    options = {
        "parent": str(dataset.path),
        "pipeline": pipeline_json,
        "seed": int(seed),
        "kinematics": rederive.to_json(),
    }
    tasks = parent_part_tasks(
        dataset, parts if parts is not None else dataset.parts, lambda part: dict(options)
    )

    def finalize_extra(records: list[dict[str, Any]]) -> dict[str, Any]:
        total = add_figures(r.get("masking", {}) for r in records)
        return {
            "masking": {
                "pipeline": pipeline_json,
                "seed": int(seed),
                "parent_manifest_sha256": parent_hash,
                "parent_files_sha256": parent_files,
                **dict(config_extra or {}),
                "realised": summarise(total),
            }
        }

    return run_split_stage(
        tasks,
        _build_mask_part,
        out,
        parent=dataset,
        source=dataset.source,
        config=config,
        pipeline=pipeline,
        seed=int(seed),
        finalize_extra=finalize_extra,
        workers=workers,
        progress=progress,
        overwrite=overwrite,
        engine=engine,
    )


def run_split_stage(
    tasks: Sequence[PartTask],
    build_part: BuildPart,
    out: AnyPath,
    *,
    parent: Dataset,
    source: str,
    config: Mapping[str, Any],
    pipeline: Pipeline,
    seed: int,
    finalize_extra: Callable[[list[dict[str, Any]]], Mapping[str, Any]],
    workers: int,
    progress: bool | None,
    overwrite: bool,
    engine: EngineLike,
) -> MaskSummary:
    """Write a split of ``parent`` at ``out`` as stage ``mask`` (masking it, or applying a mask file).

    Args:
        tasks: one per parent part (:func:`parent_part_tasks`).
        build_part: the worker that builds a split part from its task.
        out: the split directory.
        parent: the dataset the split is made from.
        source: the source recorded in the manifest.
        config: the stage config recorded in the manifest (pipeline, seed, kinematics, ...).
        pipeline: the pipeline as run, for the summary.
        seed: the seed, for the summary.
        finalize_extra: the manifest's ``masking`` entries from the part records.
        workers: processes (the output is the same for any count).
        progress: show progress bars (``None``: when stderr is a terminal).
        overwrite: replace an existing split at ``out``.
        engine: where the parts run (``local`` or ``ray``).
    """
    summary = run_stage(
        tasks,
        build_part,
        out,
        source=source,
        stage=MASK_STAGE,
        config=config,
        parent=parent,
        workers=workers,
        progress=progress,
        overwrite=overwrite,
        finalize_extra=finalize_extra,
        engine=engine,
    )
    realised = summary.manifest.get("masking", {}).get("realised", summarise({}))
    return MaskSummary(path=out, pipeline=pipeline, seed=seed, realised=realised, stage=summary)


def mask_dataset(
    dataset: Dataset | Path | str,
    out: AnyPath | str,
    *,
    config: Pipeline | str | Path | Mapping[str, Any] | None = None,
    preset: str | None = None,
    seed: int = 0,
    workers: int = 1,
    calibrate_from: Dataset | Path | str | None = None,
    progress: bool | None = None,
    overwrite: bool = False,
    validate_parent: bool = True,
    engine: EngineLike = None,
) -> MaskSummary:
    """Make a split of ``dataset`` at ``out`` (``rmpdata mask``).

    Args:
        dataset: the parent dataset (or split) directory, or an object-store URI.
        out: the split directory or URI (never the parent, never inside it).
        config: a pipeline (object, dict, or TOML/JSON file); give this or ``preset``.
        preset: a shipped preset name (``rmp70``, ``occlusion``, ...); give this or ``config``.
        seed: the seed of every random draw (0 <= seed < 2**63).
        workers: processes; the split is the same for any count.
        engine: ``local`` (default) or ``ray``: where the parts run; the split is the same on either.
        calibrate_from: a reference dataset; generators with ``calibrate = true`` are fitted to it.
        progress: a progress bar (``None``: only on a terminal).
        overwrite: delete an existing split at ``out`` first (otherwise an interrupted run resumes).
        validate_parent: validate the parent before any work (on by default).

    Raises:
        ConfigError / RmpdataError before any work for a bad config, a parent that fails validation,
        or ``out`` equal to (or inside) the parent.
    """
    from rmpdata.masking.hashing import seed_key

    try:
        seed_key(seed)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    dataset = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    out = as_path(out)
    pipeline = resolve_pipeline(config, preset)
    source = f"preset {preset}" if preset is not None else _config_source(config)
    # Cheap checks first: a bad output path or a generator that cannot fit the history must not wait
    # for the parent's validation or a reference's calibration pass.
    check_output_path(dataset, out)
    if calibrate_from is None:
        check_uncalibrated_defaults(pipeline, dataset, source=source)
    check_pipeline_fits(pipeline, dataset, source=source, skip_calibrated=calibrate_from is not None)
    check_parent(dataset, validate_parent, progress)
    calibration: dict[str, Any] | None = None
    if calibrate_from is not None:
        from rmpdata.masking.calibrate import calibrate_pipeline

        reference = calibrate_from if isinstance(calibrate_from, Dataset) else open_dataset(calibrate_from)
        pipeline, calibration = calibrate_pipeline(pipeline, reference)
        histories = history_lengths(dataset)
        if histories != [calibration["history_steps"]]:
            raise ConfigError(
                f"{reference.path} has a history of {calibration['history_steps']} steps but {dataset.path} has "
                f"{', '.join(map(str, histories))}; calibrate from a reference of the same source"
            )
    check_pipeline_fits(pipeline, dataset, source=source)
    return run_mask_stage(
        dataset,
        out,
        pipeline,
        seed,
        config_extra={"calibration": calibration} if calibration else None,
        workers=workers,
        progress=progress,
        overwrite=overwrite,
        engine=engine,
    )


def make_split(
    dataset_path: Path | str, out: Path | str, *, preset: str = "rmp70", seed: int = 0, workers: int = 1
) -> MaskSummary:
    """The demo's entry point: a split of ``dataset_path`` with a preset; ``.observed_fraction`` is realised."""
    return mask_dataset(dataset_path, out, preset=preset, seed=seed, workers=workers, progress=False)
