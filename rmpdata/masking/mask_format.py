"""The mask file format: its columns, its metadata and their checks, content digests, packed step bits.

WOMD's and Argoverse's licences forbid republishing the data, so a split travels as a *mask file*: one
Parquet file (zstd; no pickle) with a row for every track the split changed:

=================  =============================================================================
``part``           the part the track is in
``scenario_id``    its scenario
``track_id``       its id in the split (``<id>~<s>`` for an id-switch fragment)
``track_index``    its index in the split
``source_track_id`` the parent's track it comes from (itself, or the track a fragment split off)
``switch_step``    for a fragment: the step its source's identity switched at; null otherwise
``observed``       bitmask (little-endian bit order) of the history steps observed in the split
``noise_<col>``    for x, y, heading, vx, vy: the noise at each observed step, as int64 integers in
                   units of ``NOISE_QUANTUM`` (null when the track has none); heading noise is wrapped
=================  =============================================================================

The file's Parquet metadata key ``rmpdata.mask`` holds JSON: the split's stage config (pipeline, seed,
calibration), the parent's manifest hash, a content sha256 of every parent table per part (what
``apply`` checks the recipient's copy against) and of every split agents part (what the rebuilt split
is verified against). Content digests hash column values and null masks, not Parquet bytes, so they do
not depend on the Parquet writer's version.

Export and apply are :mod:`rmpdata.masking.maskfile`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from tqdm.auto import tqdm

from rmpdata.arrays import BoolArray
from rmpdata.dataset import Dataset, check_part_name, open_dataset
from rmpdata.engine.choice import EngineLike, executor_for_engine
from rmpdata.engine.progress import show_progress
from rmpdata.errors import InputError, RmpdataError
from rmpdata.masking.batch import (
    NOISE_COLUMNS,
)
from rmpdata.masking.split import (
    PARENT_TABLES,
)

MASK_FORMAT = "rmpdata-mask"


MASK_VERSION = 1


METADATA_KEY = b"rmpdata.mask"


#: Parent tables whose content a mask file pins (the split copies or rebuilds them).
PINNED_TABLES: tuple[str, ...] = PARENT_TABLES


MASK_SCHEMA = pa.schema(
    [
        pa.field("part", pa.string(), nullable=False),
        pa.field("scenario_id", pa.string(), nullable=False),
        pa.field("track_id", pa.string(), nullable=False),
        pa.field("track_index", pa.int32(), nullable=False),
        pa.field("source_track_id", pa.string(), nullable=False),
        pa.field("switch_step", pa.int16()),
        pa.field("observed", pa.binary(), nullable=False),
        # int64: a position noise of 2**31 quanta is only 2 km (readers accept int32 lists too).
        *[pa.field(f"noise_{c}", pa.list_(pa.int64())) for c in NOISE_COLUMNS],
    ]
)


def _digest_array(h: Any, array: pa.Array) -> None:
    kind = array.type
    h.update(str(kind).encode())
    h.update(len(array).to_bytes(8, "little"))
    if array.null_count:
        h.update(np.packbits(~array.is_valid().to_numpy(zero_copy_only=False)).tobytes())
    if pa.types.is_boolean(kind):
        h.update(np.packbits(array.fill_null(False).to_numpy(zero_copy_only=False)).tobytes())
    elif pa.types.is_integer(kind) or pa.types.is_floating(kind):
        filled = array.fill_null(0) if array.null_count else array
        h.update(np.ascontiguousarray(filled.to_numpy(zero_copy_only=False)).tobytes())
    elif pa.types.is_string(kind) or pa.types.is_large_string(kind) or pa.types.is_binary(kind):
        filled = array.fill_null("" if not pa.types.is_binary(kind) else b"")
        lengths = pc.binary_length(filled).to_numpy(zero_copy_only=False).astype(np.int64)
        h.update(lengths.tobytes())
        offsets_type = np.int64 if pa.types.is_large_string(kind) else np.int32
        _, offsets_buf, data_buf = filled.buffers()
        offsets = np.frombuffer(offsets_buf, dtype=offsets_type)[
            filled.offset : filled.offset + len(filled) + 1
        ]
        if data_buf is not None and len(filled):
            h.update(memoryview(data_buf)[int(offsets[0]) : int(offsets[-1])])
    elif pa.types.is_list(kind) or pa.types.is_large_list(kind):
        lengths = pc.list_value_length(array).fill_null(0).to_numpy(zero_copy_only=False).astype(np.int64)
        h.update(lengths.tobytes())
        _digest_array(h, array.flatten())
    else:
        raise TypeError(f"no content digest for Arrow type {kind}")


def content_digest(table: pa.Table) -> str:
    """sha256 of a table's content: column names, types, values and null masks (not Parquet bytes)."""
    h = hashlib.sha256()
    for name in table.column_names:
        column = table.column(name).combine_chunks()
        h.update(name.encode() + b"\0")
        _digest_array(h, column)
    return h.hexdigest()


def dataset_part_digests(dataset: Dataset | Path | str, part: str) -> dict[str, str]:
    """Content digests of the pinned tables of one part of ``dataset``."""
    dataset = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    names = [t for t in PINNED_TABLES if dataset.has_table(t)]
    tables = dataset.read_part(part, names)
    return {name: content_digest(tables[name]) for name in names}


def all_part_digests(
    dataset: Dataset, workers: int, progress: bool | None, engine: EngineLike = None
) -> Iterator[tuple[str, dict[str, str]]]:
    """``(part, digests)`` for every part, in part order, over ``workers`` processes (or Ray tasks)."""
    bar = tqdm(
        total=len(dataset.parts), unit="part", desc="check parent", disable=not show_progress(progress)
    )
    digests = functools.partial(dataset_part_digests, str(dataset.path))
    try:
        for part, got in zip(
            dataset.parts,
            executor_for_engine(engine, workers, len(dataset.parts)).map_ordered(digests, dataset.parts),
        ):
            yield part, got
            bar.update(1)
    finally:
        bar.close()


def binary_rows(bits: BoolArray) -> pa.Array:
    """(M, H) bool -> M binary values of ``ceil(H / 8)`` bytes (little-endian bit order)."""
    packed = np.packbits(bits, axis=1, bitorder="little")
    count, width = packed.shape
    offsets = (np.arange(count + 1, dtype=np.int32) * width).astype(np.int32)
    return pa.Array.from_buffers(
        pa.binary(), count, [None, pa.py_buffer(offsets.tobytes()), pa.py_buffer(packed.tobytes())]
    )


def unpack_rows(values: pa.Array, history: int, where: str) -> BoolArray:
    """Inverse of :func:`binary_rows`: (M, history) bool from M values of ``ceil(history / 8)`` bytes."""
    width = (history + 7) // 8
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if values.type != pa.binary():
        values = values.cast(pa.binary())
    lengths = pc.binary_length(values).to_numpy(zero_copy_only=False)
    if np.any(lengths != width):
        raise InputError(f"observed bitmask is not {width} bytes for a {history}-step history", file=where)
    if len(values) == 0:
        return np.zeros((0, history), dtype=bool)
    flat = np.frombuffer(values.buffers()[2], dtype=np.uint8)
    offsets = np.frombuffer(values.buffers()[1], dtype=np.int32)[
        values.offset : values.offset + len(values) + 1
    ]
    packed = flat[int(offsets[0]) : int(offsets[-1])].reshape(len(values), width)
    return np.unpackbits(packed, axis=1, bitorder="little", count=history).astype(bool)


def read_mask_metadata(path: Path | str) -> dict[str, Any]:
    """The JSON metadata of a mask file (``RmpdataError`` naming the file if it is not one)."""
    path = Path(path)
    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise RmpdataError(f"{path}: cannot read the mask file: {exc}") from exc
    raw = (schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise RmpdataError(f"{path}: not an rmpdata mask file (no {METADATA_KEY.decode()} metadata)")
    key = METADATA_KEY.decode()
    try:
        metadata = json.loads(raw)
    except (UnicodeDecodeError, ValueError) as exc:
        raise RmpdataError(f"{path}: metadata {key} is not JSON ({exc})") from None
    if not isinstance(metadata, dict):
        raise RmpdataError(f"{path}: metadata {key} is not a JSON object")
    if metadata.get("format") != MASK_FORMAT or metadata.get("version") != MASK_VERSION:
        raise RmpdataError(
            f"{path}: unsupported mask file format {metadata.get('format')} v{metadata.get('version')}"
        )
    check_mask_metadata(metadata, path)
    return metadata


_SHA256_HEX = re.compile(r"[0-9a-f]{64}")


def check_mask_metadata(metadata: dict[str, Any], path: Path | str) -> None:
    """Raise ``RmpdataError`` naming the file and the field when a mask file's metadata is not usable.

    Checks every field ``apply`` reads (a mask file may come from someone else): ``parts`` (part names
    rmpdata writes), ``config.seed`` (an integer in 0..2**63-1), ``config.pipeline`` (a table),
    ``masking`` (a table), ``parent.content_sha256`` (a sha256 per pinned table of every part) and
    ``split.agents_content_sha256`` (a sha256 per part).
    """
    where = f"{path}: metadata {METADATA_KEY.decode()}"

    def field(container: Any, name: str, kind: type, label: str) -> Any:
        if not isinstance(container, dict) or name not in container:
            raise RmpdataError(f"{where}: field {label} is missing")
        value = container[name]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise RmpdataError(f"{where}: field {label} must be a {kind.__name__}, got {value!r:.80}")
        return value

    def digest(value: Any, label: str) -> None:
        if not isinstance(value, str) or not _SHA256_HEX.fullmatch(value):
            raise RmpdataError(
                f"{where}: field {label} is not a sha256 digest (64 hex digits): {value!r:.80}"
            )

    parts = field(metadata, "parts", list, "parts")
    for i, part in enumerate(parts):
        try:
            check_part_name(part, f"{where}: field parts[{i}]")
        except RmpdataError as exc:
            raise RmpdataError(str(exc)) from None
    if len(set(parts)) != len(parts):
        raise RmpdataError(f"{where}: field parts names a part twice")
    config = field(metadata, "config", dict, "config")
    field(config, "pipeline", dict, "config.pipeline")
    seed = field(config, "seed", int, "config.seed")
    if not 0 <= seed < 2**63:
        raise RmpdataError(f"{where}: field config.seed must be in 0..2**63-1, got {seed}")
    field(metadata, "masking", dict, "masking")
    parent = field(metadata, "parent", dict, "parent")
    recorded = parent.get("manifest_sha256")
    if recorded is not None:
        digest(recorded, "parent.manifest_sha256")
    content = field(parent, "content_sha256", dict, "parent.content_sha256")
    split = field(metadata, "split", dict, "split")
    agents = field(split, "agents_content_sha256", dict, "split.agents_content_sha256")
    for part in parts:
        tables = field(content, part, dict, f"parent.content_sha256.{part}")
        if not tables:
            raise RmpdataError(f"{where}: field parent.content_sha256.{part} pins no table")
        for table, value in tables.items():
            digest(value, f"parent.content_sha256.{part}.{table}")
        digest(
            field(agents, part, str, f"split.agents_content_sha256.{part}"),
            f"split.agents_content_sha256.{part}",
        )


#: Bytes a mask row may hold beyond its per-step noise values (part, scenario and track ids, bitmask).
MASK_ROW_FIXED_BYTES = 1024


#: Bytes a mask row may hold per history step (one int64 per noise column and the bitmask bit).
MASK_ROW_STEP_BYTES = 8 * len(NOISE_COLUMNS) + 1


def check_mask_size(path: Path | str, dataset: Dataset) -> None:
    """Refuse, before reading any row, a mask file larger than the split of ``dataset`` can be.

    A split has one mask row per changed track, and at most one extra track per track (an id-switch
    fragment), so a mask file has at most twice the dataset's tracks as rows; each row's values are
    bounded by the longest scenario. Both are checked from the Parquet footer, so a small file whose
    rows would decompress to gigabytes (one row repeated millions of times) is refused unread.
    """
    try:
        metadata = pq.read_metadata(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise RmpdataError(f"{path}: cannot read the mask file: {exc}") from exc
    tracks = 0
    longest = 0
    for part in dataset.parts:
        scenarios = dataset.read_part(part, ["scenarios"], columns={"scenarios": ["num_agents", "num_steps"]})
        scen = scenarios["scenarios"]
        if scen.num_rows:
            tracks += int(pc.sum(scen.column("num_agents")).as_py() or 0)
            longest = max(longest, int(pc.max(scen.column("num_steps")).as_py() or 0))
    max_rows = 2 * tracks
    if metadata.num_rows > max_rows:
        raise RmpdataError(
            f"{path}: the mask file has {metadata.num_rows:,} rows, but a split of {dataset.path} "
            f"({tracks:,} tracks) has at most {max_rows:,}; refusing to read it"
        )
    uncompressed = sum(metadata.row_group(i).total_byte_size for i in range(metadata.num_row_groups))
    max_bytes = metadata.num_rows * (MASK_ROW_FIXED_BYTES + MASK_ROW_STEP_BYTES * longest) + (1 << 20)
    if uncompressed > max_bytes:
        raise RmpdataError(
            f"{path}: the mask file's rows hold {uncompressed:,} bytes uncompressed, more than "
            f"{max_bytes:,} for {metadata.num_rows:,} rows of {longest}-step scenarios; refusing to read it"
        )
