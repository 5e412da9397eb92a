"""One table's file of a part: the Parquet options of every rmpdata file, and writing one whole, copied or streamed.

Each file is written atomically (:mod:`rmpdata.dataset.atomic`) and described by its file info
(``path`` relative to the dataset, ``rows``, ``bytes``, ``sha256``): what part records and manifests hold.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from rmpdata.dataset import schema
from rmpdata.dataset.atomic import (
    atomic_write_bytes,
    disk_full_error,
    fsync_directory,
    is_disk_full,
    temporary_path,
)
from rmpdata.dataset.reader import (
    PARQUET_COMPRESSION,
    PARQUET_COMPRESSION_LEVEL,
    PART_FILE_PATTERN,
    check_table_name,
    sha256_file,
)
from rmpdata.errors import RmpdataError
from rmpdata.storage import AnyPath, ObjectPath, as_path, is_local, open_output_stream, replace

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


def write_part_tables(
    dataset_dir: AnyPath | str,
    part: str,
    tables: Mapping[str, pa.Table],
    copies: Mapping[str, AnyPath | str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Write every table of one part atomically (no part record yet); their file infos by table name.

    Args:
        dataset_dir: the dataset directory (or object-store URI).
        part: the part's name (``part-00000``).
        tables: table name -> table in the common schema (cast with :func:`rmpdata.dataset.schema.conform`).
        copies: table name -> an existing file of that table to copy unchanged (see :func:`copy_table_file`).
    """
    dataset_dir = as_path(dataset_dir)
    copies = dict(copies or {})
    both = sorted(set(copies) & set(tables))
    if both:
        raise ValueError(f"tables given both as a table and as a file to copy: {', '.join(both)}")
    files = {name: write_table_file(dataset_dir, name, part, tables[name]) for name in sorted(tables)}
    files.update({name: copy_table_file(dataset_dir, name, part, copies[name]) for name in sorted(copies)})
    return files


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
                    temporaries[name] = temporary_path(final)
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
            if isinstance(tmp, ObjectPath):  # uploaded, and hashed on the way
                digest, size = sinks[name].digest.hexdigest(), sinks[name].size
            else:
                with open(tmp, "rb+") as handle:
                    os.fsync(handle.fileno())
                digest, size = sha256_file(tmp), tmp.stat().st_size
            replace(tmp, final)
            fsync_directory(final.parent)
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
