"""Reading dataset directories: names and hashes of part files, manifests, and :class:`Dataset` (tables, parts, scenes, lineage of splits) through :func:`open_dataset`.

A manifest may come from someone else, so every part name and file path it holds is checked
(:func:`dataset_file`) before anything is opened, and every Parquet read verifies page checksums.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rmpdata.arrays import IntArray
from rmpdata.dataset import schema
from rmpdata.errors import InputError, RmpdataError
from rmpdata.storage import (
    AnyPath,
    as_path,
    open_input_stream,
    parquet_source,
    polars_source,
)

MANIFEST_NAME = "manifest.json"


PART_RECORDS_DIR = "_parts"


#: In ``_parts``: which stage is writing the directory (read when a run was interrupted before its manifest).
RUN_RECORD_NAME = "run.json"


#: The lock file a writer holds (``fcntl.flock``) while it writes into a dataset directory.
LOCK_NAME = ".rmpdata.lock"


FORMAT_NAME = "rmpdata-dataset"


PARQUET_COMPRESSION = "zstd"


PARQUET_COMPRESSION_LEVEL = 3


#: The part names rmpdata writes (:func:`part_name`); a manifest naming any other part is refused.
PART_NAME_PATTERN = re.compile(r"part-[0-9]{5,9}")


#: Table names: lower-case identifiers (they are directory names inside the dataset).
TABLE_NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]{0,63}")


#: A part file's name: ``part-00000.parquet``, or ``part-00000.1.parquet`` (``add_table``'s second name).
PART_FILE_PATTERN = re.compile(r"(part-[0-9]{5,9})(?:\.[0-9]{1,3})?\.parquet")


def part_name(index: int) -> str:
    """The name of part ``index``: ``part-00000``, ``part-00001``, ..."""
    return f"part-{index:05d}"


def check_part_name(part: Any, where: str = "part") -> str:
    """``part`` if it is a part name rmpdata writes (``part-00000``), else ``RmpdataError``.

    Part names become file names, so one read from a manifest must never be a path (``../x``).
    """
    if not isinstance(part, str) or not PART_NAME_PATTERN.fullmatch(part):
        raise RmpdataError(
            f"{where}: {part!r} is not a part name rmpdata writes (part-00000, part-00001, ...)"
        )
    return part


def check_table_name(name: Any, where: str = "table") -> str:
    """``name`` if it is a valid table name (a lower-case identifier), else ``RmpdataError``."""
    if not isinstance(name, str) or not TABLE_NAME_PATTERN.fullmatch(name):
        raise RmpdataError(f"{where}: {name!r} is not a table name (lower-case letters, digits, _)")
    return name


def dataset_file(
    root: AnyPath | str, rel: Any, *, table: str, part: str, where: str = MANIFEST_NAME
) -> AnyPath:
    """The file ``rel`` of ``table`` in ``part`` of the dataset at ``root``, checked to stay inside it.

    A manifest may come from someone else, so a recorded path is accepted only in the form rmpdata
    writes (``<table>/<part>[.N].parquet``) and, for a local dataset, only if it resolves (symbolic
    links followed) to a file below ``root``; anything else raises ``RmpdataError`` naming the manifest,
    part and path. On an object store there are no links: the syntax check alone keeps the key below ``root``.
    """
    root = as_path(root)
    check_part_name(part, where)
    check_table_name(table, f"{where}: part {part}")
    if not isinstance(rel, str):
        raise RmpdataError(f"{where}: part {part}, table {table}: file path {rel!r} is not a string")
    head, _, name = rel.partition("/")
    match = PART_FILE_PATTERN.fullmatch(name)
    if head != table or match is None or match.group(1) != part:
        raise RmpdataError(
            f"{where}: part {part}, table {table}: file path {rel!r} is not one rmpdata writes "
            f"({table}/{part}.parquet); refusing to read or write it"
        )
    path = root / rel
    if not isinstance(root, Path):
        return path
    resolved_root = root.resolve()
    resolved = path.resolve()
    if resolved_root not in resolved.parents:
        raise RmpdataError(
            f"{where}: part {part}, table {table}: file path {rel!r} resolves to {resolved}, outside the "
            f"dataset {resolved_root}; refusing to read or write it"
        )
    return path


def manifest_path_problems(root: AnyPath | str, manifest: Mapping[str, Any]) -> list[str]:
    """Every part name and file path of ``manifest`` that rmpdata would not write (see :func:`dataset_file`)."""
    problems: list[str] = []
    parts = manifest.get("parts", [])
    if not isinstance(parts, list):
        return [f"{MANIFEST_NAME}: 'parts' is not a list"]
    for index, record in enumerate(parts):
        if not isinstance(record, dict) or not isinstance(record.get("files", {}), dict):
            problems.append(f"{MANIFEST_NAME}: parts[{index}] is not a part record")
            continue
        problems.extend(part_record_problems(root, record))
    return problems


def part_record_problems(
    root: AnyPath | str, record: Mapping[str, Any], where: str = MANIFEST_NAME
) -> list[str]:
    """The unsafe part name and file paths of one part record (empty when it is safe to use)."""
    try:
        part = check_part_name(record.get("part"), where)
    except RmpdataError as exc:
        return [str(exc)]
    problems = []
    for table, info in record.get("files", {}).items():
        try:
            dataset_file(
                root,
                info.get("path") if isinstance(info, dict) else info,
                table=table,
                part=part,
                where=where,
            )
        except RmpdataError as exc:
            problems.append(str(exc))
    return problems


def sha256_file(path: AnyPath | str, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file (local or on an object store), read in bounded chunks."""
    digest = hashlib.sha256()
    with open_input_stream(as_path(path)) as handle:
        while chunk := handle.read(chunk_bytes):
            digest.update(chunk)
    return digest.hexdigest()


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no whitespace variation: stable bytes for hashing configs."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def config_hash(value: Any) -> str:
    """sha256 of :func:`canonical_json` of ``value``."""
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()


def read_parquet(
    path: AnyPath | str, columns: Sequence[str] | None = None, read_dictionary: Sequence[str] | None = None
) -> pa.Table:
    """One Parquet file (local or on an object store) as an Arrow table, one chunk per row group.

    ``pq.ParquetFile.read`` rather than ``pq.read_table``: for a single file it gives the same table in
    fewer chunks (so columns convert to numpy without a copy) and in about two thirds of the time.
    ``read_dictionary`` names string columns to keep dictionary-encoded. On an object store the column
    chunks are fetched in coalesced ranges (``pre_buffer``), not one request per page.

    Page checksums (written by every rmpdata writer) are verified, locally and on an object store: a
    damaged page raises ``InputError`` naming the file instead of giving wrong values.
    """
    source, filesystem = parquet_source(as_path(path))
    try:
        with pq.ParquetFile(
            source,
            read_dictionary=read_dictionary,
            filesystem=filesystem,
            pre_buffer=filesystem is not None,
            page_checksum_verification=True,
        ) as parquet_file:
            return parquet_file.read(columns=columns)
    except (OSError, pa.ArrowException) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise InputError(f"cannot read the Parquet file (damaged?): {exc}", file=str(path)) from exc


def read_frame(
    path: AnyPath | str, columns: Sequence[str] | None = None, *, categorical: bool = False
) -> pl.DataFrame:
    """One Parquet file as a polars DataFrame, read by :func:`read_parquet` (page checksums verified).

    polars' own reader does not check Parquet page checksums, so every rmpdata stage that computes from
    a part reads it through pyarrow and hands the table to polars (without a copy for most columns).
    ``categorical`` keeps string columns dictionary-encoded (polars ``Categorical``): about 4x faster
    than decoding them, for callers that reduce rows before they need the strings.
    """
    strings = None
    if categorical:
        file_schema = read_parquet_schema(path)
        wanted = file_schema.names if columns is None else [c for c in columns if c in file_schema.names]
        strings = [c for c in wanted if pa.types.is_string(file_schema.field(c).type)]
    frame = pl.from_arrow(read_parquet(path, columns=columns, read_dictionary=strings))
    assert isinstance(frame, pl.DataFrame)
    return frame


def read_parquet_schema(path: AnyPath | str) -> pa.Schema:
    """The Arrow schema of one Parquet file (local or on an object store), from its footer."""
    source, filesystem = parquet_source(as_path(path))
    return pq.read_schema(source, filesystem=filesystem)


def read_scenario_rows(path: AnyPath | str, scenario_id: str) -> pa.Table:
    """The rows of one scenario in a part file, reading only the row groups that may hold it.

    Row groups whose ``scenario_id`` statistics exclude it are skipped (plain ``ParquetFile``:
    ``pq.read_table(filters=...)`` would import pyarrow.dataset and pandas).
    """
    source, filesystem = parquet_source(as_path(path))
    with pq.ParquetFile(source, filesystem=filesystem, page_checksum_verification=True) as parquet_file:
        metadata = parquet_file.metadata
        column = parquet_file.schema_arrow.get_field_index("scenario_id")
        groups = []
        for g in range(metadata.num_row_groups):
            stats = metadata.row_group(g).column(column).statistics
            if stats is None or not stats.has_min_max or stats.min <= scenario_id <= stats.max:
                groups.append(g)
        table = parquet_file.read_row_groups(groups) if groups else parquet_file.schema_arrow.empty_table()
    return table.filter(pc.equal(table.column("scenario_id"), scenario_id))


def incomplete_run(path: AnyPath | str) -> dict[str, Any] | None:
    """What an interrupted stage left in ``path`` (``{"stage", "source"}``) when it has no manifest yet."""
    records_dir = as_path(path) / PART_RECORDS_DIR
    if (as_path(path) / MANIFEST_NAME).is_file() or not records_dir.is_dir():
        return None
    try:
        run = json.loads((records_dir / RUN_RECORD_NAME).read_text())
    except (OSError, json.JSONDecodeError, ValueError):
        run = {}
    return {"stage": run.get("stage", "a stage"), "source": run.get("source", "")}


def check_output_directory(path: AnyPath | str, *, overwrite: bool = False) -> None:
    """Refuse an output ``path`` that a stage must not write into (``RmpdataError`` saying why).

    Allowed: a new path, an empty directory, an rmpdata dataset or an interrupted run of one (resumed, or
    replaced with ``overwrite``). Refused: an existing file, and a non-empty directory that is not rmpdata's
    own (a report, a user's notes): ``overwrite`` never deletes such a directory.
    """
    path = as_path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise RmpdataError(f"{path}: the output exists and is a file, not a directory; name a new directory")
    ours = (path / MANIFEST_NAME).is_file() or (path / PART_RECORDS_DIR).is_dir()
    # A lock file alone is a writer that has just started (or one that was killed before it wrote).
    if not ours and any(p.name != LOCK_NAME for p in path.iterdir()):
        raise RmpdataError(
            f"{path}: the output directory is not empty and is not an rmpdata dataset (no {MANIFEST_NAME}); "
            "choose a new or empty directory"
            + (" (--overwrite only replaces rmpdata's own datasets)" if overwrite else "")
        )


def read_manifest(path: AnyPath | str) -> dict[str, Any]:
    """The parsed manifest.json of a dataset directory (``RmpdataError`` naming the file if unreadable)."""
    manifest_path = as_path(path) / MANIFEST_NAME
    if not manifest_path.is_file():
        run = incomplete_run(path)
        if run is not None:
            raise RmpdataError(
                f"{path}: incomplete run of `{run['stage']}` (interrupted before its manifest was written): "
                "re-run the same command to resume"
            )
        if not as_path(path).exists():
            raise RmpdataError(f"{path}: not a dataset directory (no such directory)")
        raise RmpdataError(f"{path}: not a dataset directory (no {MANIFEST_NAME})")
    try:
        return json.loads(manifest_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RmpdataError(f"{manifest_path}: cannot read the manifest: {exc}") from exc


def manifest_sha256(path: AnyPath | str) -> str:
    """sha256 of a dataset's manifest.json: the identity of a dataset (it hashes every file)."""
    return sha256_file(as_path(path) / MANIFEST_NAME)


@dataclass(frozen=True)
class Scene:
    """One scenario of a dataset: its ``scenarios`` row and its rows of every other table."""

    scenario_id: str
    info: dict[str, Any]
    tables: dict[str, pa.Table] = field(repr=False)


def scenario_row_slices(table: pa.Table, scenario_ids: Sequence[str]) -> IntArray:
    """Row offsets of each scenario in a table grouped by scenario in ``scenario_ids`` order.

    Returns:
        (S + 1,) int64 offsets: scenario ``i`` occupies rows ``offsets[i]:offsets[i + 1]``.

    Raises:
        RmpdataError when the table's rows are not grouped in that order or name another scenario.
    """
    num = len(scenario_ids)
    if table.num_rows == 0:
        return np.zeros(num + 1, dtype=np.int64)
    value_set = pa.array(list(scenario_ids), pa.string())
    column = table.column("scenario_id")
    if pa.types.is_dictionary(column.type):
        # Look up each chunk's (small) dictionary, then gather by the indices: no string is decoded per row.
        codes = pa.chunked_array(
            [
                pc.take(pc.index_in(chunk.dictionary, value_set=value_set), chunk.indices)
                for chunk in column.chunks
            ],
            type=pa.int32(),
        )
    else:
        codes = pc.index_in(column, value_set=value_set)
    if codes.null_count:
        raise RmpdataError("rows name a scenario that is not in this part's scenarios table")
    codes_np = codes.to_numpy(zero_copy_only=False).astype(np.int64)
    if np.any(np.diff(codes_np) < 0):
        raise RmpdataError("rows are not grouped by scenario in the scenarios-table order")
    return np.searchsorted(codes_np, np.arange(num + 1), side="left").astype(np.int64)


class Dataset:
    """A dataset directory opened for reading.

    ``Dataset.agents`` (and ``scenarios``, ``map``, ``signals``, ``relative_motion``) are polars
    LazyFrames over every part, so queries stream; ``iter_scenarios``/``iter_batches`` read one part at
    a time, so memory stays bounded by the largest part.
    """

    def __init__(self, path: AnyPath | str) -> None:
        self.path = as_path(path)
        self.manifest = read_manifest(self.path)
        if self.manifest.get("format") != FORMAT_NAME:
            raise RmpdataError(f"{self.path}: manifest is not an rmpdata dataset manifest")
        problems = manifest_path_problems(self.path, self.manifest)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise RmpdataError(f"{self.path}: {problems[0]}{more}; run rmpdata validate for the full list")
        self._records = {r["part"]: r for r in self.manifest.get("parts", [])}

    def __repr__(self) -> str:
        return f"Dataset({str(self.path)!r}, source={self.source!r}, parts={len(self.parts)})"

    def __len__(self) -> int:
        """The number of scenarios."""
        return self.num_scenarios

    def _part_index(self) -> dict[str, str]:
        """Scenario id -> part, from the manifest's part index.

        For a dataset written before the index existed, from the parts' small scenarios files.
        """
        index = getattr(self, "_scenario_parts", None)
        if index is None:
            index = {}
            for record in self.manifest.get("parts", []):
                ids = record.get("scenario_ids")
                if ids is None:
                    path = self.path / record["files"]["scenarios"]["path"]
                    ids = read_parquet(path, columns=["scenario_id"]).column("scenario_id").to_pylist()
                for scenario_id in ids:
                    index[scenario_id] = record["part"]
            self._scenario_parts = index
        return index

    @property
    def scenario_ids(self) -> list[str]:
        """Every scenario id, in dataset order (part by part, in each part's order)."""
        return list(self._part_index())

    def part_of(self, scenario_id: str) -> str:
        """The part that holds ``scenario_id`` (``KeyError`` naming the dataset when it has none)."""
        try:
            return self._part_index()[scenario_id]
        except KeyError:
            raise KeyError(f"{self.path}: no scenario {scenario_id!r} in this dataset") from None

    def scenario(self, scenario_id: str, tables: Iterable[str] | None = None) -> Scene:
        """One scenario as a :class:`Scene`, read from its part only (row groups of other scenarios skipped).

        Raises:
            KeyError when the dataset has no such scenario.
        """
        part = self.part_of(scenario_id)
        record = self._records[part]
        names = self.tables if tables is None else list(tables)
        if "scenarios" not in names:
            names = ["scenarios", *names]
        out: dict[str, pa.Table] = {}
        for name in names:
            if name not in record["files"]:
                raise KeyError(f"{self.path}: dataset has no {name!r} table")
            out[name] = read_scenario_rows(self.path / record["files"][name]["path"], scenario_id)
        info = out["scenarios"].to_pylist()[0]
        return Scene(scenario_id=scenario_id, info=info, tables=out)

    @property
    def parts(self) -> list[str]:
        """Part names in order (``part-00000``, ...)."""
        return [r["part"] for r in self.manifest.get("parts", [])]

    @property
    def source(self) -> str:
        """The source the dataset came from (``womd``, ``av1``, ``av2``, ``synthetic``), from the manifest."""
        return self.manifest.get("source", "")

    @property
    def is_split(self) -> bool:
        """True for a masking split (agents carry ``gt_*`` ground-truth columns)."""
        return bool(self.manifest.get("is_split", False))

    @property
    def tables(self) -> list[str]:
        """Names of the tables this dataset has."""
        return list(self.manifest.get("tables", []))

    @property
    def num_scenarios(self) -> int:
        """The number of scenarios, from the manifest's counts."""
        return int(self.manifest.get("counts", {}).get("scenarios", 0))

    def has_table(self, table: str) -> bool:
        """Whether the dataset has a table named ``table``."""
        return table in self.tables

    def part_file(self, part: str, table: str) -> AnyPath:
        """The Parquet file of ``table`` in ``part``."""
        record = self._records[part]
        if table not in record["files"]:
            raise KeyError(f"{self.path}: dataset has no {table!r} table (it has {', '.join(self.tables)})")
        return self.path / record["files"][table]["path"]

    def files(self, table: str) -> list[AnyPath]:
        """The Parquet files of ``table``, one per part, in part order."""
        if not self.has_table(table):
            raise KeyError(f"{self.path}: dataset has no {table!r} table (it has {', '.join(self.tables)})")
        return [self.path / r["files"][table]["path"] for r in self.manifest["parts"]]

    def lazy(self, table: str) -> pl.LazyFrame:
        """A polars LazyFrame over every part of ``table``."""
        files = self.files(table)
        if not files:
            empty = pl.from_arrow(schema.empty_table(table))
            assert isinstance(empty, pl.DataFrame)  # a table, not an array, gives a DataFrame
            return pl.LazyFrame(schema=empty.schema)
        sources = [polars_source(f) for f in files]
        return pl.scan_parquet([source for source, _ in sources], storage_options=sources[0][1])

    @property
    def scenarios(self) -> pl.LazyFrame:
        """The ``scenarios`` table over every part (one row per scenario)."""
        return self.lazy("scenarios")

    @property
    def agents(self) -> pl.LazyFrame:
        """The ``agents`` table over every part (the dense grid: one row per track per step)."""
        return self.lazy("agents")

    @property
    def map(self) -> pl.LazyFrame:
        """The ``map`` table over every part (one row per polyline point)."""
        return self.lazy("map")

    @property
    def signals(self) -> pl.LazyFrame:
        """The ``signals`` table over every part (traffic-signal states)."""
        return self.lazy("signals")

    @property
    def relative_motion(self) -> pl.LazyFrame:
        """The ``relative_motion`` table over every part (added by ``rmpdata relative``)."""
        return self.lazy("relative_motion")

    def read_part(
        self,
        part: str,
        tables: Iterable[str] | None = None,
        columns: Mapping[str, Sequence[str]] | None = None,
        read_dictionary: Mapping[str, Sequence[str]] | None = None,
    ) -> dict[str, pa.Table]:
        """Read one part's tables (all, or those named) as Arrow tables; ``columns`` limits columns per table.

        ``read_dictionary`` names, per table, string columns to keep dictionary-encoded (decoding millions of
        repeated ids is most of a read; a consumer that filters first decodes only what it keeps).
        """
        record = self._records[part]
        names = self.tables if tables is None else list(tables)
        out = {}
        for name in names:
            if name not in record["files"]:
                raise KeyError(f"{self.path}: dataset has no {name!r} table")
            cols = None if columns is None else columns.get(name)
            dictionary = None if read_dictionary is None else read_dictionary.get(name)
            out[name] = read_parquet(
                self.path / record["files"][name]["path"], columns=cols, read_dictionary=dictionary
            )
        return out

    def iter_parts(self, tables: Iterable[str] | None = None) -> Iterator[tuple[str, dict[str, pa.Table]]]:
        """Yield ``(part, tables)`` for every part, reading one part at a time."""
        names = None if tables is None else list(tables)
        for part in self.parts:
            yield part, self.read_part(part, names)

    def iter_batches(
        self, num_scenarios: int, tables: Iterable[str] | None = None
    ) -> Iterator[dict[str, pa.Table]]:
        """Yield tables of at most ``num_scenarios`` consecutive scenarios (batches never span parts)."""
        if num_scenarios < 1:
            raise ValueError("num_scenarios must be >= 1")
        names = self.tables if tables is None else list(tables)
        if "scenarios" not in names:
            names = ["scenarios", *names]
        for _, part_tables in self.iter_parts(names):
            scenario_ids = part_tables["scenarios"].column("scenario_id").to_pylist()
            offsets = {
                name: scenario_row_slices(t, scenario_ids)
                for name, t in part_tables.items()
                if name != "scenarios"
            }
            for start in range(0, len(scenario_ids), num_scenarios):
                stop = min(start + num_scenarios, len(scenario_ids))
                batch = {"scenarios": part_tables["scenarios"].slice(start, stop - start)}
                for name, off in offsets.items():
                    batch[name] = part_tables[name].slice(off[start], off[stop] - off[start])
                yield batch

    def iter_scenarios(self, tables: Iterable[str] | None = None) -> Iterator[Scene]:
        """Yield every scenario as a :class:`Scene`, reading one part at a time."""
        for batch in self.iter_batches(1, tables):
            info = batch["scenarios"].to_pylist()[0]
            yield Scene(scenario_id=info["scenario_id"], info=info, tables=batch)


def open_dataset(path: Dataset | AnyPath | str) -> Dataset:
    """Open a dataset for reading (``rmpdata.open``): a directory or an object-store URI (``s3://...``).

    A :class:`Dataset` is returned as it is.
    """
    return path if isinstance(path, Dataset) else Dataset(path)
