"""Waymo Open Motion Dataset (scenario format) -> the common schema, without TensorFlow.

Reads WOMD scenario shards (TFRecord files of serialized ``Scenario`` protos, e.g.
``training.tfrecord-00000-of-01000``) with :mod:`rmpdata.converters.womd.tfrecord` (both CRCs verified) and the
columnar decoder :mod:`rmpdata.converters.womd.decode`, and maps them to the ``scenarios``, ``agents``,
``map`` and ``signals`` tables (DESIGN.md). One output part per input file.

Mapping decisions (also in docs/womd.md):

- ``timestamps_s`` = ``timestamps_seconds`` minus the first one (WOMD starts at 0.0, so unchanged);
  ``dt`` = median step; ``current_step`` = ``current_time_index``; ``sdc_track_id`` = id of
  ``tracks[sdc_track_index]``.
- agents: every ``ObjectState`` field; rows with ``valid`` false carry nulls in every state column (the
  files keep a stray ``center_z`` there). A valid state lacking a field has null there. ``object_type``:
  TYPE_VEHICLE/PEDESTRIAN/CYCLIST/OTHER -> vehicle/pedestrian/cyclist/other, TYPE_UNSET -> unknown;
  ``source_type`` keeps the enum name. ``is_target`` and ``is_scored`` = in ``tracks_to_predict`` (with
  its ``difficulty``; null for other tracks); ``is_interest`` = id in ``objects_of_interest``.
- map: one polyline per map feature, ``polyline_id`` = str(feature id), ``subtype`` = the WOMD enum name in
  lower case without ``TYPE_`` (lane type ``surface_street``, road line type ``solid_single_white``, road
  edge type ``road_edge_boundary``; absent -> the enum's 0 value, as protobuf reads it); lanes carry ``speed_limit_mph``; crosswalks, speed bumps and
  driveways are polygons (implicitly closed, :data:`rmpdata.dataset.schema.POLYGON_TYPES`); a stop sign is one
  point with ``related_ids`` = the lanes it controls; lanes carry ``interpolating``. A feature without
  any point (no geometry) is recorded in the part's drops.
- lane_graph: every lane's ``exit_lanes`` (relation ``successor``), ``entry_lanes`` (``predecessor``),
  ``left_neighbors``/``right_neighbors`` (with the self and neighbour start/end indices),
  ``left_boundaries``/``right_boundaries`` (lane start/end index, boundary feature id, its road line type)
  and the boundary segments of each neighbour (``*_neighbor_boundary``), in the source's list order
  (``ordinal``). An id that names no polyline of the scenario's map is kept with ``outside_crop``.
- signals: one row per lane state per step: ``lane_id`` = str(lane), ``state`` from
  :data:`rmpdata.dataset.schema.SIGNAL_STATES`, the stop point.

Bad input raises :class:`rmpdata.errors.InputError` naming file, record index, byte offset and reason
(CRC mismatch, truncated record, malformed protobuf, a track whose states disagree with the timestamps,
indices out of range, enum values outside the spec). With ``skip_corrupt`` the scenario is skipped and
recorded instead; only the damaged record is lost.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa

from rmpdata.converters import OptionParser
from rmpdata.converters.womd import decode as womd_decode
from rmpdata.converters.womd.decode import decode_scenarios
from rmpdata.converters.womd.tables import SOURCE, scenario_tables
from rmpdata.converters.womd.tfrecord import Record, expand_inputs, read_records
from rmpdata.dataset import schema
from rmpdata.errors import InputError
from rmpdata.storage import AnyPath, ObjectPath

if TYPE_CHECKING:
    from rmpdata.engine.stage import PartOutput, PartTask

__all__ = ["SOURCE", "build_part", "config", "convert_file", "plan", "read_womd", "scenario_tables"]

log = logging.getLogger(__name__)

#: WOMD split names as they prefix the shard file names (``<split>.tfrecord-XXXXX-of-NNNNN``).
KNOWN_SPLITS: tuple[str, ...] = (
    "training",
    "validation",
    "testing",
    "validation_interactive",
    "testing_interactive",
    "training_20s",
)
#: Decode this many scenarios (or bytes) at once: large enough to amortise numpy call overhead,
#: small enough to bound memory (~1 MB per scenario).
BATCH_SCENARIOS = 32
BATCH_BYTES = 48 << 20


@dataclass(frozen=True)
class WomdOptions:
    """Options of the WOMD converter (``rmpdata convert womd``)."""

    #: Verify both TFRecord CRCs of every record.
    verify_crc: bool = True
    #: ``scenarios.split``; None infers it from the file name (``training.tfrecord-...`` -> training).
    split: str | None = None

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> WomdOptions:
        """Options from a dict or a CLI namespace (unknown keys are ignored).

        Args:
            options: ``verify_crc`` and ``split`` (either may be absent), or None for the defaults.

        Returns:
            The options.
        """
        if options is None:
            return cls()
        if not isinstance(options, Mapping):  # a CLI namespace
            options = vars(options)
        return cls(
            verify_crc=bool(options.get("verify_crc", True)),
            split=options.get("split") or None,
        )


def add_arguments(parser: OptionParser) -> None:
    """Source-specific options of ``rmpdata convert womd``.

    Args:
        parser: the subcommand's option parser.
    """
    parser.add_argument(
        "--split",
        default=None,
        help="value of scenarios.split (default: inferred from file names like training.tfrecord-00000-of-01000)",
    )
    parser.add_argument(
        "--no-verify-crc",
        dest="verify_crc",
        action="store_false",
        help="skip the TFRecord CRC-32C checks (faster, but corruption goes unnoticed)",
    )


def config(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """The stage config recorded in the manifest.

    Args:
        options: the converter options (see :class:`WomdOptions`).

    Returns:
        The JSON-able config.
    """
    opts = WomdOptions.from_mapping(options)
    return {
        "converter": "womd",
        "verify_crc": opts.verify_crc,
        "split": opts.split,
    }


def plan(inputs: list[str], options: Mapping[str, Any] | None) -> list[PartTask]:
    """One task per input file, sorted by path.

    Args:
        inputs: files, globs and directories (searched for ``*.tfrecord*``).
        options: the converter options (see :class:`WomdOptions`).

    Returns:
        The part tasks, ``part-00000`` first.
    """
    from rmpdata.engine.stage import PartTask

    opts = WomdOptions.from_mapping(options)
    task_options = {"verify_crc": opts.verify_crc, "split": opts.split}
    return [
        PartTask(
            part=f"part-{k:05d}", inputs=(str(path),), size_bytes=path.stat().st_size, options=task_options
        )
        for k, path in enumerate(expand_inputs(inputs))
    ]


def infer_split(path: str | os.PathLike[str] | AnyPath) -> str | None:
    """The WOMD split a shard belongs to, from its name (``validation.tfrecord-00003-of-00150``) or folder.

    Args:
        path: the shard's path.

    Returns:
        One of :data:`KNOWN_SPLITS`, or None.
    """
    path = path if isinstance(path, ObjectPath) else Path(path)
    match = re.match(r"^(.+?)\.tfrecord", path.name)
    if match and match.group(1) in KNOWN_SPLITS:
        return match.group(1)
    if path.parent.name in KNOWN_SPLITS:
        return path.parent.name
    return None


def build_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Convert one WOMD file into the part's tables (runs in a worker process).

    The tables are streamed batch by batch (a Parquet row group per batch of scenarios), so a worker's
    memory holds one batch, whatever the size of the file.

    Args:
        task: the part's task (one input file; options ``verify_crc`` and ``split``).
        skip_corrupt: leave bad scenarios out (recorded as errors) instead of raising.

    Returns:
        The part's output, its table batches still to be consumed.
    """
    from rmpdata.engine.stage import PartOutput

    opts = WomdOptions.from_mapping(task.options)
    path = task.inputs[0]
    split = opts.split if opts.split is not None else infer_split(path)
    # The decoder (compiled or numpy) gives identical files, so it is recorded beside the part, not in the
    # hashed config: a dataset resumes on a machine without the compiled extension.
    output = PartOutput(tables={}, extra={"decoder": womd_decode.DECODER})
    output.batches = iter_file_tables(
        path,
        split=split,
        verify_crc=opts.verify_crc,
        skip_corrupt=skip_corrupt,
        drops=output.drops,
        errors=output.errors,
        extra=output.extra,
    )
    return output


@dataclass
class FileResult:
    """What :func:`convert_file` gives: the tables and the drops/errors/warnings to record."""

    tables: dict[str, pa.Table]
    drops: list[dict[str, Any]]
    errors: list[dict[str, Any]]
    extra: dict[str, Any]


def iter_file_tables(
    path: str | os.PathLike[str] | AnyPath,
    *,
    split: str | None = None,
    verify_crc: bool = True,
    skip_corrupt: bool = False,
    drops: list[dict[str, Any]],
    errors: list[dict[str, Any]],
    extra: dict[str, Any],
) -> Iterator[dict[str, pa.Table]]:
    """Convert one WOMD scenario TFRecord file, yielding the tables of one batch of scenarios at a time.

    Streams records in batches of :data:`BATCH_SCENARIOS` (or :data:`BATCH_BYTES` of records); yields at
    least one (possibly empty) batch. Without ``skip_corrupt`` the first bad record or scenario raises
    ``InputError``; with it, bad scenarios are left out and appended to ``errors`` (sorted by offset when
    the file is done). Dropped map features go to ``drops``; an empty file adds a warning to ``extra``.

    Args:
        path: the file.
        split: ``scenarios.split`` (None: null).
        verify_crc: verify both TFRecord CRCs of every record.
        skip_corrupt: leave bad scenarios out instead of raising.
        drops: receives the dropped map features.
        errors: receives the bad records and scenarios (with ``skip_corrupt``).
        extra: receives ``warnings`` (an empty file).

    Yields:
        Table name -> the table of one batch of scenarios.
    """
    name = str(path)
    frame_errors: list[InputError] | None = [] if skip_corrupt else None
    decode_errors: list[InputError] = []
    batch: list[Record] = []
    batch_bytes = 0
    num_records = 0
    yielded = False
    for record in read_records(path, verify_crc=verify_crc, errors=frame_errors):
        num_records += 1
        batch.append(record)
        batch_bytes += len(record.data)
        if len(batch) >= BATCH_SCENARIOS or batch_bytes >= BATCH_BYTES:
            tables, batch_drops = _convert_batch(batch, name, split, skip_corrupt, decode_errors)
            drops.extend(batch_drops)
            batch, batch_bytes = [], 0
            yielded = True
            yield tables
    if batch or not yielded:
        if batch:
            tables, batch_drops = _convert_batch(batch, name, split, skip_corrupt, decode_errors)
            drops.extend(batch_drops)
        else:
            tables = _concat([])
        yield tables
    all_errors = sorted((frame_errors or []) + decode_errors, key=lambda e: (e.offset or 0, e.record or 0))
    errors.extend(e.as_record() for e in all_errors)
    if num_records == 0 and not all_errors:
        message = f"{name}: file holds no records (0 scenarios)"
        log.warning(message)
        extra["warnings"] = [message]


def convert_file(
    path: str | os.PathLike[str] | AnyPath,
    *,
    split: str | None = None,
    verify_crc: bool = True,
    skip_corrupt: bool = False,
) -> FileResult:
    """Convert one WOMD scenario TFRecord file into tables in the common schema, in memory.

    Args:
        path: the file.
        split: ``scenarios.split`` (None: null).
        verify_crc: verify both TFRecord CRCs of every record.
        skip_corrupt: leave bad scenarios out (in ``errors``) instead of raising ``InputError``.

    Returns:
        The tables, drops, errors and warnings (see :func:`iter_file_tables`, which the converter stage
        uses to stream instead).
    """
    drops: list[dict[str, Any]] = []
    errors: list[dict[str, Any]] = []
    extra: dict[str, Any] = {}
    pieces = list(
        iter_file_tables(
            path,
            split=split,
            verify_crc=verify_crc,
            skip_corrupt=skip_corrupt,
            drops=drops,
            errors=errors,
            extra=extra,
        )
    )
    return FileResult(tables=_concat(pieces), drops=drops, errors=errors, extra=extra)


def read_womd(
    inputs: list[str | os.PathLike[str]] | str | os.PathLike[str],
    *,
    split: str | None = None,
    verify_crc: bool = True,
) -> dict[str, pa.Table]:
    """Convert WOMD files in memory: the tables of all their scenarios.

    Args:
        inputs: files, globs and directories (or one of them).
        split: ``scenarios.split`` for every file; None infers it per file (:func:`infer_split`).
        verify_crc: verify both TFRecord CRCs of every record.

    Returns:
        Table name -> the concatenated table.
    """
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    results = [
        convert_file(p, split=split if split is not None else infer_split(p), verify_crc=verify_crc).tables
        for p in expand_inputs(inputs)
    ]
    return _concat(results)


def _concat(pieces: list[dict[str, pa.Table]]) -> dict[str, pa.Table]:
    names = ("scenarios", "agents", "map", "signals", "lane_graph")
    if not pieces:
        return {n: schema.empty_table(n) for n in names}
    return {n: pa.concat_tables([p[n] for p in pieces]) for n in names}


def _convert_batch(
    batch: list[Record], file: str, split: str | None, skip_corrupt: bool, errors: list[InputError]
) -> tuple[dict[str, pa.Table], list[dict[str, Any]]]:
    columns = decode_scenarios([r.data for r in batch])
    if columns.problems:
        found = [
            InputError(
                reason,
                file=file,
                record=batch[i].index,
                offset=batch[i].offset,
                scenario_id=columns.scenario_id[i] or None,
            )
            for i, reason in columns.problems.items()
        ]
        if not skip_corrupt:
            raise found[0]
        errors.extend(found)
        batch = [r for i, r in enumerate(batch) if i not in columns.problems]
        columns = decode_scenarios([r.data for r in batch])
        if columns.problems:  # cannot happen: problems are per scenario
            i, reason = next(iter(columns.problems.items()))
            raise InputError(reason, file=file, record=batch[i].index, offset=batch[i].offset)
    return scenario_tables(columns, split=split)
