"""Dataset directories: sharded Parquet tables written atomically, a manifest, and readers.

Layout (see DESIGN.md)::

    <dataset>/manifest.json
    <dataset>/<table>/part-00000.parquet     part k of every table covers the same scenarios

A part is written table by table, each to a hidden temporary name, fsynced and renamed; then a small
*part record* (``_parts/part-00000.json``: rows, bytes and sha256 of every file) is written the same way.
The record is the commit marker: a part without one is invisible and is rewritten on resume, a part with
one whose files still hash to the recorded values is kept. ``finalize`` folds the records into
``manifest.json`` (atomically) and removes ``_parts``. Manifests hold no wall-clock times, so the same
inputs, config and seed give byte-identical datasets.

This module writes (atomic files, part records, :class:`DatasetWriter`, :func:`add_table`); reading is
:mod:`rmpdata.dataset.reader`.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import logging
import os
import re
import shutil
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from rmpdata.dataset import schema
from rmpdata.dataset.reader import (
    FORMAT_NAME,
    LOCK_NAME,
    MANIFEST_NAME,
    PARQUET_COMPRESSION,
    PARQUET_COMPRESSION_LEVEL,
    PART_FILE_PATTERN,
    PART_RECORDS_DIR,
    RUN_RECORD_NAME,
    TABLE_NAME_PATTERN,
    Dataset,
    changed_input,
    check_output_directory,
    check_part_name,
    check_table_name,
    config_hash,
    input_fingerprints,
    manifest_path_problems,
    manifest_sha256,
    part_record_problems,
    read_manifest,
    read_parquet,
    read_parquet_schema,
    sha256_file,
    verify_part_record,
)
from rmpdata.errors import DiskFullError, OutputLockedError, RmpdataError
from rmpdata.storage import AnyPath, ObjectPath, as_path, is_local, open_output_stream, replace, rmtree

log = logging.getLogger(__name__)


def _fsync_dir(directory: AnyPath) -> None:
    if not is_local(directory):
        return
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _temporary_path(final: AnyPath) -> AnyPath:
    # Hidden (leading dot), so globs over *.parquet never see it; pid + random tag, so that two writers
    # (two processes, or two nodes of a cluster whose pids may be equal) never collide.
    return final.with_name(f".{final.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` says the disk (or the quota) is full: ``ENOSPC``/``EDQUOT``, also from Arrow's I/O."""
    if not isinstance(exc, OSError):
        return False
    return exc.errno in (errno.ENOSPC, errno.EDQUOT) or "No space left on device" in str(exc)


def disk_full_error(path: AnyPath | str, exc: BaseException) -> DiskFullError:
    """The clear error for a full disk while writing ``path``: the file and the bytes still free."""
    path = as_path(path)
    free = "unknown"
    if isinstance(path, Path):
        try:
            free = f"{shutil.disk_usage(path.parent if path.parent.exists() else Path.cwd()).free:,}"
        except OSError:
            pass
    return DiskFullError(
        f"disk full while writing {path} ({free} bytes free); nothing half-written was kept: free some "
        "space and re-run the same command to resume"
    )


def atomic_write_bytes(path: AnyPath | str, data: bytes | pa.Buffer) -> None:
    """Write ``data`` to ``path`` atomically: temporary name, fsync, rename, fsync of the directory.

    On any error the temporary file is removed (so a full disk is not kept full); a full disk raises
    :class:`rmpdata.errors.DiskFullError` naming ``path``. On an object store: upload under a temporary
    key, then move it to ``path`` (so ``path`` never holds part of a file, even if an upload fails
    half-way); the temporary key is deleted on failure.
    """
    path = as_path(path)
    tmp = _temporary_path(path)
    if isinstance(path, ObjectPath):
        try:
            tmp.write_bytes(data)
            replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if is_disk_full(exc):
            raise disk_full_error(path, exc) from exc
        raise
    _fsync_dir(path.parent)


def atomic_write_json(path: AnyPath | str, value: Any) -> None:
    """Write ``value`` as indented, key-sorted JSON atomically."""
    atomic_write_bytes(path, (json.dumps(value, indent=2, sort_keys=True, default=str) + "\n").encode())


#: Columns whose Parquet min/max statistics are written: the keys queries filter on. Statistics of the
#: coordinate and state columns cost ~15% of the write time and serve no common query.
STATISTICS_COLUMNS: frozenset[str] = frozenset(
    {
        "scenario_id",
        "source",
        "split",
        "track_id",
        "track_index",
        "step",
        "valid",
        "object_type",
        "is_sdc",
        "is_target",
        "is_scored",
        "polyline_id",
        "polyline_index",
        "polyline_type",
        "lane_id",
        "rank",
        "gt_valid",
        "gt_track_id",
    }
)


#: String columns written without a dictionary, per table: ids with hundreds of values per scenario in
#: short rows, where plain encoding under zstd is smaller (21% for lane_graph) and cheaper to write.
PLAIN_STRING_COLUMNS: dict[str, frozenset[str]] = {"lane_graph": frozenset({"lane_id", "other_id"})}


def parquet_write_options(table_schema: pa.Schema) -> dict[str, Any]:
    """The ``pyarrow.parquet.write_table`` options of every rmpdata file.

    Float columns use the standard BYTE_STREAM_SPLIT encoding (about half the bytes of dictionary/plain
    encoding for coordinates under zstd, and faster to read); string columns are dictionary encoded, except
    the id columns of :data:`PLAIN_STRING_COLUMNS` (integer
    and boolean columns are not: hashing them costs more than it saves); min/max statistics are written for
    the key columns (:data:`STATISTICS_COLUMNS`). All of it is plain Parquet that pyarrow, polars, pandas
    and DuckDB read.
    """
    floats = [f.name for f in table_schema if pa.types.is_floating(f.type)]
    table_name = (table_schema.metadata or {}).get(b"rmpdata.table", b"").decode()
    plain = PLAIN_STRING_COLUMNS.get(table_name, frozenset())
    strings = [
        f.name
        for f in table_schema
        if (pa.types.is_string(f.type) or pa.types.is_list(f.type)) and f.name not in plain
    ]
    return {
        "compression": PARQUET_COMPRESSION,
        "compression_level": PARQUET_COMPRESSION_LEVEL,
        "use_dictionary": strings,
        "use_byte_stream_split": floats or False,
        "write_statistics": [f.name for f in table_schema if f.name in STATISTICS_COLUMNS],
        "row_group_size": 1 << 20,
        # A CRC-32 per page, checked by every rmpdata read (read_parquet): bit rot in a part is caught by
        # the Parquet library instead of flowing into derived tables. Readers that ignore it still work.
        "write_page_checksum": True,
    }


def _encode_parquet(table: pa.Table) -> pa.Buffer:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, **parquet_write_options(table.schema))
    return sink.getvalue()


def write_parquet_atomic(table: pa.Table, path: AnyPath | str) -> str:
    """Write one Parquet file (see :func:`parquet_write_options`) atomically; return its sha256.

    The file is encoded in memory (parts are bounded), so it is hashed without being read back.
    """
    data = _encode_parquet(table)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def process_alive(pid: int) -> bool:
    """Whether a process with id ``pid`` runs on this machine (a writer that may still use its files)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, under another user
        return True
    return True


#: ``.<name>.tmp-<pid>-<hex>`` (atomic writes), or ``.<name>.tmp-<pid>`` (the stats report's folder).
_TEMPORARY_NAME = re.compile(r"\..+\.tmp-([0-9]{1,10})(?:-[0-9a-f]{1,32})?")


def temporary_writer_pid(path: AnyPath) -> int | None:
    """The pid a temporary name (``.<name>.tmp-<pid>-<hex>``) was written by, or ``None`` if it is not one."""
    match = _TEMPORARY_NAME.fullmatch(path.name)
    return int(match.group(1)) if match else None


def remove_temporaries(
    root: AnyPath | str, *, pattern: str = ".*.tmp-*", recursive: bool = True
) -> list[AnyPath]:
    """Delete leftovers of interrupted atomic writes under ``root`` (hidden ``.*.tmp-<pid>-<hex>`` files).

    Locally only temporaries whose writer process is gone are removed: a live writer's files are its own.
    On an object store a pid says nothing (the writer may run on another node), so every temporary key
    under ``root`` is removed, as before a run starts. Returns the paths removed.
    """
    root = as_path(root)
    removed: list[AnyPath] = []
    if not root.is_dir():
        return removed
    for tmp in root.rglob(pattern) if recursive else root.glob(pattern):
        pid = temporary_writer_pid(tmp)
        if pid is None or (isinstance(tmp, Path) and process_alive(pid)):
            continue
        if isinstance(tmp, ObjectPath):
            tmp.unlink(missing_ok=True)
        elif tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        removed.append(tmp)
    return removed


class OutputLock:
    """An exclusive ``fcntl.flock`` on ``<directory>/.rmpdata.lock`` for as long as one run writes there.

    The lock file holds the writer's pid (for the message a second writer gets). The kernel drops the
    lock when the process dies, however it dies, so a killed run never blocks the next one.
    """

    def __init__(self, directory: AnyPath | str) -> None:
        self.directory = as_path(directory)
        self.path = self.directory / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> OutputLock:
        """Take the lock, or raise :class:`rmpdata.errors.OutputLockedError` naming the holder's pid.

        On an object store there is no lock to take (no ``flock`` across nodes): nothing is done there.
        """
        if self._fd is not None or not isinstance(self.directory, Path):
            return self
        self.directory.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise OutputLockedError(
                    f"{self.directory}: another rmpdata process (pid {holder}) is writing here; wait for it "
                    "to finish (or stop it) and re-run, or choose another output directory"
                ) from None
            # The holder before us may have removed the file after we opened it: lock the file that is there.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Drop the lock and remove the lock file (idempotent)."""
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _part_record_path(dataset_dir: AnyPath, part: str) -> AnyPath:
    return dataset_dir / PART_RECORDS_DIR / f"{check_part_name(part)}.json"


def _table_path(dataset_dir: AnyPath, name: str, file_stem: str) -> AnyPath:
    """``<dataset>/<name>/<file_stem>.parquet`` after checking that both names are ones rmpdata writes."""
    check_table_name(name)
    if not PART_FILE_PATTERN.fullmatch(f"{file_stem}.parquet"):
        raise RmpdataError(f"{file_stem!r} is not a part file name rmpdata writes")
    return dataset_dir / name / f"{file_stem}.parquet"


def write_table_file(dataset_dir: AnyPath | str, name: str, part: str, table: pa.Table) -> dict[str, Any]:
    """Write table ``name`` of ``part`` atomically (cast to the schema); return its file info.

    The info (``path`` relative to the dataset, ``rows``, ``bytes``, ``sha256``) is what manifests record.
    """
    dataset_dir = as_path(dataset_dir)
    path = _table_path(dataset_dir, name, part)
    table = schema.conform(table, name)
    data = _encode_parquet(table)
    atomic_write_bytes(path, data)
    return {
        "path": f"{name}/{part}.parquet",
        "rows": table.num_rows,
        "bytes": data.size,
        "sha256": hashlib.sha256(data).hexdigest(),
    }


def copy_table_file(
    dataset_dir: AnyPath | str, name: str, part: str, source: AnyPath | str
) -> dict[str, Any]:
    """Copy an rmpdata Parquet file unchanged (a parent's ``map`` into a split) atomically; its file info.

    The source must already be a file of table ``name`` in the common schema (a part of another dataset):
    copying its bytes skips decoding and re-encoding tables that a stage does not change.
    """
    dataset_dir = as_path(dataset_dir)
    path = _table_path(dataset_dir, name, part)
    data = as_path(source).read_bytes()
    atomic_write_bytes(path, data)
    return {
        "path": f"{name}/{part}.parquet",
        "rows": pq.read_metadata(pa.BufferReader(data)).num_rows,
        "bytes": len(data),
        "sha256": hashlib.sha256(data).hexdigest(),
    }


def write_part_files(
    dataset_dir: AnyPath | str,
    part: str,
    tables: Mapping[str, pa.Table],
    *,
    copies: Mapping[str, AnyPath | str] | None = None,
    inputs: Sequence[str] = (),
    drops: Sequence[Mapping[str, Any]] = (),
    errors: Sequence[Mapping[str, Any]] = (),
    stage_hash: str = "",
    extra: Mapping[str, Any] | None = None,
    input_files: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """Write every table of one part atomically, then its part record; return the record.

    ``tables`` maps table name -> table in the common schema (cast with :func:`rmpdata.dataset.schema.conform`);
    ``copies`` maps table name -> an existing file of that table to copy unchanged (see
    :func:`copy_table_file`). Safe to call from worker processes: it touches only this part's files.
    """
    dataset_dir = as_path(dataset_dir)
    copies = dict(copies or {})
    both = sorted(set(copies) & set(tables))
    if both:
        raise ValueError(f"tables given both as a table and as a file to copy: {', '.join(both)}")
    files = {name: write_table_file(dataset_dir, name, part, tables[name]) for name in sorted(tables)}
    files.update({name: copy_table_file(dataset_dir, name, part, copies[name]) for name in sorted(copies)})
    return write_part_record(
        dataset_dir,
        part,
        files,
        inputs=inputs,
        drops=drops,
        errors=errors,
        stage_hash=stage_hash,
        extra=extra,
        input_files=input_files,
    )


class _HashingSink:
    """A file-like writer that hashes and counts what passes through it to an output stream.

    Lets a streamed Parquet file on an object store be hashed as it is uploaded (reading it back would
    cost a second transfer).
    """

    def __init__(self, stream: pa.NativeFile) -> None:
        self._stream = stream
        self.digest = hashlib.sha256()
        self.size = 0
        self.closed = False

    def write(self, data: bytes) -> int:
        self._stream.write(data)
        self.digest.update(data)
        self.size += len(data)
        return len(data)

    def tell(self) -> int:
        return self.size

    def flush(self) -> None:
        self._stream.flush()

    def writable(self) -> bool:
        return True

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._stream.close()


def write_table_stream(
    dataset_dir: AnyPath | str, part: str, batches: Iterable[Mapping[str, pa.Table]]
) -> dict[str, dict[str, Any]]:
    """Write one part from a stream of table batches, one Parquet row group per batch; its file infos.

    Memory holds one batch, not the whole part: each table gets a ``ParquetWriter`` on a hidden
    temporary file, fed batch by batch; only when the stream is exhausted are the files fsynced, hashed
    and renamed. If the stream raises, every temporary file is removed and nothing becomes visible.
    Every batch must hold the same tables (common-schema tables; cast with ``schema.conform``).
    On an object store each file is uploaded under a temporary key, hashed as it goes, and moved to its
    final key only when the stream is exhausted.
    """
    dataset_dir = as_path(dataset_dir)
    remote = not is_local(dataset_dir)
    writers: dict[str, pq.ParquetWriter] = {}
    sinks: dict[str, _HashingSink] = {}
    temporaries: dict[str, AnyPath] = {}
    rows: dict[str, int] = {}
    try:
        for batch in batches:
            if writers and set(batch) != set(writers):
                raise ValueError(
                    f"part {part}: batches hold different tables ({sorted(batch)} vs {sorted(writers)})"
                )
            for name in sorted(batch):
                table = schema.conform(batch[name], name)
                if name not in writers:
                    final = _table_path(dataset_dir, name, part)
                    final.parent.mkdir(parents=True, exist_ok=True)
                    temporaries[name] = _temporary_path(final)
                    options = parquet_write_options(table.schema)
                    options.pop("row_group_size")
                    if remote:
                        sinks[name] = _HashingSink(open_output_stream(temporaries[name]))
                    target = sinks[name] if remote else str(temporaries[name])
                    writers[name] = pq.ParquetWriter(target, table.schema, **options)
                    rows[name] = 0
                writers[name].write_table(table, row_group_size=max(table.num_rows, 1))
                rows[name] += table.num_rows
        for name in list(writers):
            writers.pop(name).close()
        for name in list(sinks):
            sinks[name].close()
        files: dict[str, dict[str, Any]] = {}
        for name, tmp in temporaries.items():
            final = dataset_dir / name / f"{part}.parquet"
            if remote:
                digest, size = sinks[name].digest.hexdigest(), sinks[name].size
            else:
                with open(tmp, "rb+") as handle:
                    os.fsync(handle.fileno())
                digest, size = sha256_file(tmp), tmp.stat().st_size
            replace(tmp, final)
            _fsync_dir(final.parent)
            files[name] = {
                "path": f"{name}/{part}.parquet",
                "rows": rows[name],
                "bytes": size,
                "sha256": digest,
            }
    except BaseException as exc:
        # Close every writer (a close that fails too, e.g. on a full disk, must not skip the cleanup).
        for writer in writers.values():
            try:
                writer.close()
            except Exception:  # noqa: BLE001  (the first error is the one raised)
                pass
        for sink in sinks.values():
            try:
                sink.close()
            except Exception:  # noqa: BLE001
                pass
        for tmp in temporaries.values():
            tmp.unlink(missing_ok=True)
        if is_disk_full(exc):
            name = next(reversed(temporaries), "")
            raise disk_full_error(dataset_dir / name / f"{part}.parquet", exc) from exc
        raise
    return files


def write_part_record(
    dataset_dir: AnyPath | str,
    part: str,
    files: Mapping[str, Mapping[str, Any]],
    *,
    inputs: Sequence[str] = (),
    drops: Sequence[Mapping[str, Any]] = (),
    errors: Sequence[Mapping[str, Any]] = (),
    stage_hash: str = "",
    extra: Mapping[str, Any] | None = None,
    input_files: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """Write the part record (the commit marker of a part whose files are written); return it.

    ``input_files`` (default: :func:`input_fingerprints` of ``inputs``) identifies what the part was made
    from, so a re-run whose inputs changed redoes the part instead of keeping it.
    """
    dataset_dir = as_path(dataset_dir)
    files = {name: dict(files[name]) for name in sorted(files)}
    record = {
        "part": part,
        "inputs": list(inputs),
        "input_files": [dict(f) for f in input_files]
        if input_files is not None
        else input_fingerprints(inputs),
        "num_scenarios": files["scenarios"]["rows"] if "scenarios" in files else 0,
        "files": files,
        "drops": [dict(d) for d in drops],
        "errors": [dict(e) for e in errors],
        "stage_hash": stage_hash,
        **(dict(extra) if extra else {}),
    }
    atomic_write_json(_part_record_path(dataset_dir, part), record)
    return record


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
            elif overwrite:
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
            for record_path in sorted(records_dir.glob("part-*.json")):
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
            atomic_write_json(_part_record_path(self.path, record["part"]), record)
        for record in records:  # the part index: which part holds which scenario (random access)
            if "scenario_ids" not in record and "scenarios" in record["files"]:
                ids = read_parquet(self.path / record["files"]["scenarios"]["path"], columns=["scenario_id"])
                record["scenario_ids"] = ids.column("scenario_id").to_pylist()
        derived = self._carried_derived_tables(records)
        for name in derived:
            previous = {r["part"]: r["files"][name] for r in self._previous_manifest["parts"]}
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
