"""The machinery every stage shares: tasks -> parts, resumability, progress, summary.

A stage (a converter, masking, ...) is a list of :class:`PartTask` and a top-level ``build_part``
function that turns one task into tables. :func:`run_stage` skips parts already written and verified,
runs the rest on an executor (:mod:`rmpdata.engine.executor`; each worker writes its own part
atomically, so no table crosses a process boundary), records failures, and writes the manifest. The output does not depend on the
worker count: a part's files depend only on its task.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
from tqdm.auto import tqdm

from rmpdata.dataset import (
    Dataset,
    DatasetWriter,
    input_fingerprints,
    write_part_record,
    write_part_tables,
    write_table_stream,
)
from rmpdata.engine.choice import EngineLike, executor_for_engine
from rmpdata.engine.progress import show_progress
from rmpdata.errors import InputError
from rmpdata.storage import AnyPath

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PartTask:
    """One output part: its name, the inputs it reads (files, or a parent part), and options.

    ``size_bytes`` drives the progress bar (bytes of input); ``options`` must be JSON-able.
    """

    part: str
    inputs: tuple[str, ...]
    size_bytes: int = 0
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class PartOutput:
    """What ``build_part`` returns: the part's tables and the scenarios it dropped or could not read.

    ``copies`` names tables to take unchanged from an existing file (table name -> path of a part file
    of another dataset in the common schema), e.g. a split's map: copied as bytes, never re-encoded.
    """

    tables: dict[str, pa.Table]
    copies: dict[str, str] = field(default_factory=dict)
    #: Instead of ``tables``: an iterator of table batches, written as they come (bounded memory). The
    #: producer may append to ``drops``/``errors``/``extra`` while it runs; they are read after it ends.
    batches: Iterable[Mapping[str, pa.Table]] | None = None
    drops: list[dict[str, Any]] = field(default_factory=list)
    errors: list[dict[str, Any]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


BuildPart = Callable[[PartTask, bool], PartOutput]


@dataclass
class StageSummary:
    """What a stage did: parts written, kept from an earlier run, and failed; scenario/row counts."""

    path: AnyPath
    parts_written: int
    parts_kept: int
    failures: list[dict[str, Any]]
    manifest: dict[str, Any]
    seconds: float

    @property
    def ok(self) -> bool:
        """True when no part failed."""
        return not self.failures

    @property
    def num_scenarios(self) -> int:
        """The number of scenarios in the written dataset (from its manifest)."""
        return int(self.manifest["counts"]["scenarios"])

    def describe(self) -> str:
        """A few human lines for the end of a command."""
        rows = self.manifest["counts"]["rows"]
        counts = ", ".join(f"{rows[t]:,} {t} rows" for t in sorted(rows) if t != "scenarios")
        lines = [
            f"wrote {self.path}: {self.num_scenarios:,} scenarios" + (f", {counts}" if counts else ""),
            f"parts: {self.parts_written} written, {self.parts_kept} kept from an earlier run, "
            f"{len(self.failures)} failed; {self.seconds:.1f} s",
        ]
        skipped = [e for e in self.manifest.get("errors", []) if e not in self.failures]
        if skipped:
            lines.append(f"skipped {len(skipped)} corrupt scenario(s) (listed in manifest.json 'errors')")
        if self.manifest.get("drops"):
            lines.append(f"dropped {len(self.manifest['drops'])} item(s) (listed in manifest.json 'drops')")
        for failure in self.failures[:10]:
            lines.append(f"FAILED {failure.get('part')}: {failure.get('message', failure.get('reason'))}")
        return "\n".join(lines)


def _failure(task: PartTask, exc: InputError) -> dict[str, Any]:
    """The manifest entry of a part that could not be written: where, why, and the whole message."""
    return {"part": task.part, **exc.as_record(), "message": str(exc)}


def _execute(
    build_part: BuildPart, task: PartTask, *, out: str, skip_corrupt: bool, stage_hash: str
) -> tuple[str, dict[str, Any] | None, dict[str, Any] | None]:
    """Build and write one part (in a worker). Returns ``(part, record, failure)``."""
    # Fingerprinted before reading, so a part never records an input that changed while it was built.
    input_files = input_fingerprints(task.inputs)
    try:
        output = build_part(task, skip_corrupt)
    except InputError as exc:
        return task.part, None, _failure(task, exc)
    if output.batches is None:
        files = write_part_tables(out, task.part, output.tables, output.copies)
    else:
        if output.tables or output.copies:
            raise ValueError("a PartOutput gives either tables/copies or batches, not both")
        try:
            files = write_table_stream(out, task.part, output.batches)
        except InputError as exc:
            return task.part, None, _failure(task, exc)
    record = write_part_record(
        out,
        task.part,
        files,
        inputs=task.inputs,
        drops=output.drops,
        errors=output.errors,
        stage_hash=stage_hash,
        extra=output.extra or None,
        input_files=input_files,
    )
    return task.part, record, None


def run_stage(
    tasks: Sequence[PartTask],
    build_part: BuildPart,
    out: AnyPath | str,
    *,
    source: str,
    stage: str,
    config: Mapping[str, Any] | None = None,
    parent: Dataset | Path | str | None = None,
    workers: int = 1,
    progress: bool | None = None,
    skip_corrupt: bool = False,
    overwrite: bool = False,
    finalize_extra: Callable[[list[dict[str, Any]]], Mapping[str, Any]] | None = None,
    unit: str = "B",
    engine: EngineLike = None,
) -> StageSummary:
    """Run a stage: build every part not already written, then write the manifest.

    Args:
        tasks: one per output part, in dataset order (part names must be unique).
        build_part: top-level function ``(task, skip_corrupt) -> PartOutput``; runs in workers.
        out: the output dataset directory.
        source: the source the dataset comes from (``womd``, ``av1``, ``av2``, ``synthetic``).
        stage: the stage's name (``convert``, ``mask``, ...).
        config: the stage's JSON-able configuration; a re-run with another config does not resume.
        parent: the dataset this one derives from (recorded with its manifest hash).
        workers: processes; 1 runs in this process. The output is the same for any count.
        engine: ``local`` (default) or ``ray`` (see :mod:`rmpdata.engine.choice`): where the parts run.
            Each part's task writes its files to ``out`` itself (a path or an object-store URI); only
            its part record comes back. The output is the same on either engine.
        progress: tqdm bar over input bytes (``None``: only on a terminal).
        skip_corrupt: passed to ``build_part``; corrupt scenarios are recorded and skipped.
        overwrite: delete an existing output first instead of resuming.
        finalize_extra: computes extra manifest entries from all part records (e.g. summed figures).
        unit: the progress unit (``B`` for bytes of input, ``part`` to count parts).

    Returns:
        A :class:`StageSummary`; ``summary.ok`` is false when some part failed (its error is in the
        manifest and nothing was written for it; a re-run retries it).
    """
    started = time.perf_counter()
    if len({t.part for t in tasks}) != len(tasks):
        raise ValueError("task part names must be unique")
    writer = DatasetWriter(out, source=source, stage=stage, config=config, parent=parent, overwrite=overwrite)
    try:
        return _run_locked(
            tasks, build_part, writer, workers, progress, skip_corrupt, finalize_extra, unit, started, engine
        )
    finally:
        writer.close()  # the output lock (finalize releases it too; a failure must not keep it)


def _run_locked(
    tasks: Sequence[PartTask],
    build_part: BuildPart,
    writer: DatasetWriter,
    workers: int,
    progress: bool | None,
    skip_corrupt: bool,
    finalize_extra: Callable[[list[dict[str, Any]]], Mapping[str, Any]] | None,
    unit: str,
    started: float,
    engine: EngineLike,
) -> StageSummary:
    stage = writer.stage
    pending = [t for t in tasks if not writer.part_done(t.part, t.inputs)]
    kept = len(tasks) - len(pending)
    failures: list[dict[str, Any]] = []

    def weight(task: PartTask) -> int:
        return task.size_bytes if unit == "B" else 1

    bar = tqdm(
        total=sum(weight(t) for t in pending),
        unit=unit,
        unit_scale=unit == "B",
        desc=stage,
        disable=not show_progress(progress),
    )

    def collect(result: tuple[str, dict[str, Any] | None, dict[str, Any] | None], task: PartTask) -> None:
        _, record, failure = result
        if failure is not None:
            failures.append(failure)
            # Not an error log: the summary prints every failure once (a log line would print it twice).
            log.info("%s", failure["message"])
        elif record is not None:
            writer.add_record(record)
        bar.update(weight(task))

    execute = functools.partial(
        _execute, build_part, out=str(writer.path), skip_corrupt=skip_corrupt, stage_hash=writer.stage_hash
    )
    try:
        if pending:
            executor = executor_for_engine(engine, workers, len(pending))
            for task, result in executor.map_unordered(execute, pending):
                collect(result, task)
    finally:
        bar.close()

    good_parts = [t.part for t in tasks if writer.record(t.part) is not None]
    records = [record for p in good_parts if (record := writer.record(p)) is not None]
    extra = dict(finalize_extra(records)) if finalize_extra is not None else None
    manifest = writer.finalize(parts=good_parts, failures=failures, extra=extra)
    return StageSummary(
        path=writer.path,
        parts_written=len(pending) - len(failures),
        parts_kept=kept,
        failures=failures,
        manifest=manifest,
        seconds=time.perf_counter() - started,
    )
