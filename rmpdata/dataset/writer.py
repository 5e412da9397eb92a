"""Dataset directories written part by part: :class:`DatasetWriter` (resume, finalize) and :func:`add_table`.

Layout (see DESIGN.md)::

    <dataset>/manifest.json
    <dataset>/<table>/part-00000.parquet     part k of every table covers the same scenarios

A part is written table by table, each to a hidden temporary name, fsynced and renamed; then a small
*part record* (``_parts/part-00000.json``: rows, bytes and sha256 of every file) is written the same way.
The record is the commit marker: a part without one is invisible and is rewritten on resume, a part with
one whose files still hash to the recorded values is kept. ``finalize`` folds the records into
``manifest.json`` (atomically) and removes ``_parts``. Manifests hold no wall-clock times, so the same
inputs, config and seed give byte-identical datasets.

The pieces live beside this module: atomic files and temporaries (:mod:`rmpdata.dataset.atomic`), the
output lock (:mod:`rmpdata.dataset.lock`), one table's file (:mod:`rmpdata.dataset.table_files`), part
records and input fingerprints (:mod:`rmpdata.dataset.part_records`); reading is :mod:`rmpdata.dataset.reader`.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa

from rmpdata.dataset import schema
from rmpdata.dataset.atomic import atomic_write_json, remove_temporaries
from rmpdata.dataset.lock import OutputLock
from rmpdata.dataset.part_records import changed_input, part_record_path, verify_part_record, write_part_files
from rmpdata.dataset.reader import (
    FORMAT_NAME,
    LOCK_NAME,
    MANIFEST_NAME,
    PART_FILE_PATTERN,
    PART_RECORDS_DIR,
    RUN_RECORD_NAME,
    TABLE_NAME_PATTERN,
    Dataset,
    check_output_directory,
    check_table_name,
    config_hash,
    manifest_path_problems,
    manifest_sha256,
    part_record_problems,
    read_manifest,
    read_parquet,
    read_parquet_schema,
)
from rmpdata.dataset.table_files import write_table_file
from rmpdata.errors import RmpdataError
from rmpdata.storage import AnyPath, ObjectPath, as_path, rmtree

log = logging.getLogger(__name__)


class DatasetWriter:
    """Writes a dataset directory part by part, resumably, and finalises its manifest.

    Args:
        path: the output directory (created), or an object-store URI (``s3://bucket/prefix``).
        source: ``womd``, ``av1``, ``av2`` or ``synthetic``.
        stage: the stage that writes it (``convert``, ``synthetic``, ``mask``, ...).
        config: JSON-able stage configuration; recorded in the manifest. A re-run with a different
            source, stage or config refuses to resume into the same directory unless ``overwrite``.
        parent: the dataset this one derives from (a split's parent); recorded with its manifest hash.
        overwrite: delete an existing dataset at ``path`` first.
    """

    def __init__(
        self,
        path: AnyPath | str,
        *,
        source: str,
        stage: str,
        config: Mapping[str, Any] | None = None,
        parent: Dataset | AnyPath | str | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path = as_path(path)
        self.source = source
        self.stage = stage
        self.config = dict(config or {})
        self.parent_info: dict[str, Any] | None = None
        if parent is not None:
            parent_path = parent.path if isinstance(parent, Dataset) else as_path(parent)
            if self.path.resolve() == parent_path.resolve():
                raise RmpdataError(f"{self.path}: refusing to write a derived dataset over its parent")
            self.parent_info = {
                "path": str(parent_path),
                "manifest_sha256": manifest_sha256(parent_path),
            }
        self.stage_hash = config_hash(
            {"source": source, "stage": stage, "config": self.config, "parent": self.parent_info}
        )
        check_output_directory(self.path, overwrite=overwrite)
        if not overwrite and (self.path / MANIFEST_NAME).is_file():
            self._check_stage_hash(read_manifest(self.path))  # the clear refusal comes before the lock
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RmpdataError(f"{self.path}: cannot create the output directory: {exc.strerror}") from exc
        # Everything below deletes or writes: one run at a time (released by finalize or close).
        self._lock = OutputLock(self.path).acquire()
        try:
            if overwrite and isinstance(self.path, ObjectPath):
                rmtree(self.path)
            elif overwrite and isinstance(self.path, Path):
                for child in self.path.iterdir():
                    if child.name == LOCK_NAME:
                        continue
                    if child.is_dir() and not child.is_symlink():
                        shutil.rmtree(child)
                    else:
                        child.unlink()
            remove_temporaries(self.path)
            if not (self.path / MANIFEST_NAME).is_file():
                # Written first, so that a run interrupted before its manifest is recognised as one.
                atomic_write_json(
                    self.path / PART_RECORDS_DIR / RUN_RECORD_NAME, {"stage": stage, "source": source}
                )
            self._records: dict[str, dict[str, Any]] = {}
            self._load_existing_records()
        except BaseException:
            self._lock.release()
            raise

    def close(self) -> None:
        """Release the output lock without finalising (``finalize`` releases it too)."""
        self._lock.release()

    def _check_stage_hash(self, manifest: Mapping[str, Any]) -> None:
        if manifest.get("stage_hash") != self.stage_hash:
            raise RmpdataError(
                f"{self.path} already holds a dataset written with another source, stage, config or "
                "parent; choose another output directory or pass overwrite (--overwrite)"
            )

    def _load_existing_records(self) -> None:
        existing: list[dict[str, Any]] = []
        manifest_path = self.path / MANIFEST_NAME
        self._previous_manifest: dict[str, Any] | None = None
        if manifest_path.is_file():
            manifest = read_manifest(self.path)
            self._previous_manifest = manifest
            self._check_stage_hash(manifest)
            problems = manifest_path_problems(self.path, manifest)
            if problems:
                raise RmpdataError(
                    f"{manifest_path}: {problems[0]}; refusing to resume into it (pass --overwrite to replace it)"
                )
            derived = set(manifest.get("derived", {}))
            for record in manifest.get("parts", []):
                base = {k: v for k, v in record["files"].items() if k not in derived}
                existing.append({**record, "files": base})
        records_dir = self.path / PART_RECORDS_DIR
        if records_dir.is_dir():
            record_paths: Iterable[AnyPath] = records_dir.glob("part-*.json")
            for record_path in sorted(record_paths, key=lambda p: p.name):
                try:
                    loaded = json.loads(record_path.read_text())
                except (OSError, json.JSONDecodeError):
                    loaded = None
                if not isinstance(loaded, dict) or part_record_problems(self.path, loaded, str(record_path)):
                    record_path.unlink(missing_ok=True)  # a torn or foreign record: the part is simply redone
                    continue
                existing.append(loaded)
        for record in existing:
            if record.get("stage_hash") != self.stage_hash:
                raise RmpdataError(
                    f"{self.path}: part {record.get('part')} was written with another config; "
                    "choose another output directory or pass overwrite (--overwrite)"
                )
            self._records[record["part"]] = record

    def part_done(self, part: str, inputs: Sequence[str] | None = None) -> bool:
        """True when ``part`` was written earlier and its files still verify (so a re-run keeps it).

        With ``inputs`` (the inputs this run would make the part from), the part is also redone when they
        are not the ones it was made from, or a local input file's size or sha256 changed since: a warning
        names the changed input.
        """
        record = self._records.get(part)
        if record is None:
            return False
        if inputs is not None:
            reason = changed_input(record, inputs)
            if reason is not None:
                log.warning("%s: rewriting part %s: %s", self.path, part, reason)
                del self._records[part]
                return False
        if verify_part_record(self.path, record):
            return True
        del self._records[part]
        return False

    def record(self, part: str) -> dict[str, Any] | None:
        """The part record of a part already written (or ``None``)."""
        return self._records.get(part)

    def write_part(
        self,
        part: str,
        tables: Mapping[str, pa.Table],
        *,
        inputs: Sequence[str] = (),
        drops: Sequence[Mapping[str, Any]] = (),
        errors: Sequence[Mapping[str, Any]] = (),
        extra: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Write one part in this process (see :func:`write_part_files`)."""
        record = write_part_files(
            self.path,
            part,
            tables,
            inputs=inputs,
            drops=drops,
            errors=errors,
            stage_hash=self.stage_hash,
            extra=extra,
        )
        self._records[part] = record
        return record

    def add_record(self, record: Mapping[str, Any]) -> None:
        """Register a part record written by a worker process."""
        self._records[record["part"]] = dict(record)

    def finalize(
        self,
        *,
        parts: Sequence[str] | None = None,
        failures: Sequence[Mapping[str, Any]] = (),
        extra: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Write manifest.json from the part records and return it.

        Args:
            parts: the parts the dataset consists of, in order (default: every part written, sorted).
            failures: errors of parts that could not be written at all (each names file and reason);
                the manifest then says ``complete: false``.
            extra: stage-specific figures merged into the manifest (e.g. realised masking statistics).
        """
        part_names = sorted(self._records) if parts is None else list(parts)
        records = [self._records[p] for p in part_names if p in self._records]
        tables = sorted({name for r in records for name in r["files"]})
        for record in records:  # every table has every part, even where a part has no rows for it
            for name in tables:
                if name not in record["files"]:
                    record["files"][name] = write_table_file(
                        self.path, name, record["part"], schema.empty_table(name)
                    )
            atomic_write_json(part_record_path(self.path, record["part"]), record)
        for record in records:  # the part index: which part holds which scenario (random access)
            if "scenario_ids" not in record and "scenarios" in record["files"]:
                ids = read_parquet(self.path / record["files"]["scenarios"]["path"], columns=["scenario_id"])
                record["scenario_ids"] = ids.column("scenario_id").to_pylist()
        derived = self._carried_derived_tables(records)
        previous_parts = (self._previous_manifest or {}).get("parts", [])  # derived is empty without one
        for name in derived:
            previous = {r["part"]: r["files"][name] for r in previous_parts}
            for record in records:
                record["files"][name] = previous[record["part"]]
        tables = sorted(set(tables) | set(derived))
        counts = {name: sum(r["files"][name]["rows"] for r in records) for name in tables}
        is_split = False
        if records and "agents" in records[0]["files"]:
            agents_file = self.path / records[0]["files"]["agents"]["path"]
            is_split = "gt_valid" in read_parquet_schema(agents_file).names
        manifest: dict[str, Any] = {
            "format": FORMAT_NAME,
            "schema_version": schema.SCHEMA_VERSION,
            "rmpdata_version": _package_version(),
            "source": self.source,
            "stage": self.stage,
            "config": self.config,
            "stage_hash": self.stage_hash,
            "parent": self.parent_info,
            "is_split": is_split,
            "tables": tables,
            "counts": {"scenarios": counts.get("scenarios", 0), "rows": counts},
            "parts": records,
            "drops": [d for r in records for d in r.get("drops", [])],
            "errors": [e for r in records for e in r.get("errors", [])] + [dict(f) for f in failures],
            "complete": not failures,
        }
        if derived:
            manifest["derived"] = derived
        if extra:
            manifest.update(dict(extra))
        atomic_write_json(self.path / MANIFEST_NAME, manifest)
        rmtree(self.path / PART_RECORDS_DIR)
        self._remove_unreferenced_files(manifest)
        self._lock.release()
        return manifest

    def _remove_unreferenced_files(self, manifest: Mapping[str, Any]) -> None:
        """Delete part files the new manifest does not name (parts of an earlier run with more inputs).

        Only files named like parts, in table folders of this or the previous manifest, are touched.
        """
        referenced = {info["path"] for r in manifest["parts"] for info in r["files"].values()}
        tables = set(manifest["tables"]) | set((self._previous_manifest or {}).get("tables", []))
        for name in sorted(tables):
            if not TABLE_NAME_PATTERN.fullmatch(name) or not (self.path / name).is_dir():
                continue
            for file in (self.path / name).glob("part-*.parquet"):
                if PART_FILE_PATTERN.fullmatch(file.name) and f"{name}/{file.name}" not in referenced:
                    file.unlink(missing_ok=True)

    def _carried_derived_tables(self, records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """Derived tables (``add_table``) of the previous manifest that still describe these parts.

        A re-run that kept every part unchanged keeps them; any other change drops them (they were
        computed from the old parts).
        """
        previous = self._previous_manifest
        if not previous or not previous.get("derived"):
            return {}
        derived = previous["derived"]
        old = {
            r["part"]: {k: v["sha256"] for k, v in r["files"].items() if k not in derived}
            for r in previous["parts"]
        }
        new = {r["part"]: {k: v["sha256"] for k, v in r["files"].items()} for r in records}
        return dict(derived) if old == new else {}


def _package_version() -> str:
    from rmpdata.version import __version__

    return __version__


def derived_file_stem(manifest: Mapping[str, Any], name: str, part: str) -> str:
    """The file stem a new version of derived table ``name`` of ``part`` is written under.

    ``part-00000``, or ``part-00000.1`` when the manifest's current file is ``part-00000.parquet``: a new
    version never overwrites the file the manifest still points at.
    """
    records = {r["part"]: r for r in manifest["parts"]}
    if part not in records:
        raise RmpdataError(f"dataset has no part {part!r}")
    current = records[part]["files"].get(name, {}).get("path")
    return f"{part}.1" if current == f"{name}/{part}.parquet" else part


def add_table(
    dataset: Dataset | AnyPath | str,
    name: str,
    part_tables: Iterable[tuple[str, pa.Table]],
    *,
    config: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Add (or replace) a derived table, e.g. ``relative_motion``, to an existing dataset.

    ``part_tables`` yields ``(part, table)`` for every part of the dataset (it may be a generator, so only
    one part's table is in memory at a time). Each file is written atomically under a name the current
    manifest does not use (``part-00000.parquet``, or ``part-00000.1.parquet`` when that one is current),
    and the manifest is rewritten atomically only after every part is written: an interrupted run leaves
    the dataset exactly as it was, and the next run removes its stray files. ``config`` is recorded under
    ``manifest["derived"][name]``. Returns the new manifest.
    """
    path = dataset.path if isinstance(dataset, Dataset) else as_path(dataset)
    check_table_name(name)
    with OutputLock(path):
        # Temporaries of an add_table that was killed (its writer is gone) are removed first.
        remove_temporaries(path / name)
        manifest = Dataset(path).manifest  # checks every part name and path of the manifest

        def written() -> Iterator[tuple[str, dict[str, Any]]]:
            for part, table in part_tables:
                try:
                    stem = derived_file_stem(manifest, name, part)
                except RmpdataError as exc:
                    raise RmpdataError(f"{path}: {exc}") from None
                yield part, write_table_file(path, name, stem, table)

        return _record_table_files(path, name, written(), config, manifest)


def add_table_files(
    dataset: Dataset | AnyPath | str,
    name: str,
    part_files: Iterable[tuple[str, Mapping[str, Any]]],
    *,
    config: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Record a derived table whose part files are already written (by workers, e.g. Ray tasks).

    ``part_files`` yields ``(part, file info)`` for every part (infos as :func:`write_table_file` returns
    them, written under :func:`derived_file_stem`). The manifest is rewritten atomically once every part
    is there, then unreferenced files of the table are removed (see :func:`add_table`), under the
    output lock. Returns the new manifest.
    """
    path = dataset.path if isinstance(dataset, Dataset) else as_path(dataset)
    check_table_name(name)
    with OutputLock(path):
        remove_temporaries(path / name)
        manifest = Dataset(path).manifest  # checks every part name and path of the manifest
        return _record_table_files(path, name, part_files, config, manifest)


def _record_table_files(
    path: AnyPath,
    name: str,
    part_files: Iterable[tuple[str, Mapping[str, Any]]],
    config: Mapping[str, Any] | None,
    manifest: dict[str, Any],
) -> dict[str, Any]:
    records = {r["part"]: r for r in manifest["parts"]}
    infos: dict[str, dict[str, Any]] = {}
    for part, info in part_files:
        if part not in records:
            raise RmpdataError(f"{path}: dataset has no part {part!r}")
        infos[part] = dict(info)
    missing = [p for p in records if p not in infos]
    if missing:
        raise RmpdataError(f"{path}: table {name!r} was not given parts {', '.join(missing[:5])}")
    for part, record in records.items():
        record["files"][name] = infos[part]
    manifest["tables"] = sorted(set(manifest["tables"]) | {name})
    manifest["counts"]["rows"][name] = sum(info["rows"] for info in infos.values())
    manifest.setdefault("derived", {})[name] = dict(config or {})
    atomic_write_json(path / MANIFEST_NAME, manifest)
    referenced = {path / info["path"] for info in infos.values()}
    for stray in (path / name).glob("*.parquet"):
        if stray not in referenced:
            stray.unlink(missing_ok=True)
    return manifest
