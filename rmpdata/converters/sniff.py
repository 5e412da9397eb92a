"""Recognise what an input is from its first bytes, so that a converter given the wrong format says so.

A user who runs ``convert womd`` on an Argoverse 2 folder, or ``convert av2`` on a map JSON, should hear
"this looks like an Argoverse 2 scenario folder: use ``rmpdata convert av2``", not a corrupt length field or
an empty dataset. :func:`sniff` reads at most a few KiB of a file (or looks for one telltale file in a
folder) and names the kind; :func:`check_inputs` turns a mismatch with the converter's source into an
:class:`~rmpdata.errors.InputError`.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator, Sequence
from itertools import islice
from pathlib import Path

from rmpdata.errors import InputError

#: Kinds :func:`sniff` can name -> (what to call it, the source whose converter reads it, or None).
KINDS: dict[str, tuple[str, str | None]] = {
    "womd-tfrecord": ("a WOMD scenario TFRecord file", "womd"),
    "womd-folder": ("a folder of WOMD scenario TFRecord files", "womd"),
    "av2-scenario": ("an Argoverse 2 scenario Parquet file", "av2"),
    "av2-map": ("an Argoverse 2 map JSON (log_map_archive_*.json)", None),
    "av2-folder": ("an Argoverse 2 scenario folder", "av2"),
    "av1-csv": ("an Argoverse 1 sequence CSV", "av1"),
    "av1-folder": ("a folder of Argoverse 1 sequence CSVs", "av1"),
    "rmpdata-dataset": ("an rmpdata dataset (already converted)", None),
    "rmpdata-part": ("a Parquet file of an rmpdata dataset (already converted)", None),
    "parquet": ("a Parquet file that is not an Argoverse 2 scenario", None),
    "csv": ("a CSV file that is not an Argoverse 1 sequence (its header differs)", None),
    "json": ("a JSON file that is not an Argoverse 2 map", None),
}

AV1_HEADER = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")
AV2_SCENARIO_COLUMNS = frozenset(
    {"observed", "track_id", "timestep", "position_x", "position_y", "focal_track_id"}
)
AV2_MAP_KEYS = frozenset({"lane_segments", "pedestrian_crossings", "drivable_areas"})
#: Folders are searched for at most this many entries: a hint must not cost a walk over a whole dataset.
FOLDER_SCAN_LIMIT = 10_000


def _looks_like_tfrecord(head: bytes) -> bool:
    """A TFRecord starts with an 8-byte length whose masked CRC-32C follows it."""
    if len(head) < 12:
        return False
    from rmpdata.converters.womd.tfrecord import masked_crc32c

    (stored,) = struct.unpack("<I", head[8:12])
    return masked_crc32c(head[:8]) == stored


def _sniff_file(path: Path) -> str | None:
    try:
        with open(path, "rb") as handle:
            head = handle.read(4096)
    except OSError:
        return None
    if head[:4] == b"PAR1":
        import pyarrow.parquet as pq

        try:
            names = set(pq.read_schema(path).names)
        except Exception:  # noqa: BLE001  (a truncated Parquet file: the converter reports it precisely)
            return "parquet"
        if AV2_SCENARIO_COLUMNS <= names:
            return "av2-scenario"
        if {"scenario_id", "track_index", "step", "valid"} <= names or {"scenario_id", "num_steps"} <= names:
            return "rmpdata-part"
        return "parquet"
    if _looks_like_tfrecord(head):
        return "womd-tfrecord"
    try:  # text formats only: binary input is left to the converter, whose error is then the precise one
        text = head.decode("utf-8").lstrip("\ufeff")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:
            return None
        text = head[: exc.start].decode("utf-8")
    if "\x00" in text:
        return None
    first_line = text.splitlines()[0].strip() if text.strip() else ""
    if first_line.startswith("{"):
        try:
            with open(path, encoding="utf-8") as handle:
                keys = set(json.load(handle)) if path.stat().st_size < (256 << 20) else set()
        except (OSError, ValueError, TypeError):
            return "json"
        return "av2-map" if keys & AV2_MAP_KEYS else "json"
    if "," in first_line:
        header = tuple(c.strip().upper() for c in first_line.split(","))
        return "av1-csv" if header[: len(AV1_HEADER)] == AV1_HEADER else "csv"
    return None


def _some_files(folder: Path) -> Iterator[Path]:
    return (
        p for p in islice(folder.rglob("*"), FOLDER_SCAN_LIMIT) if p.is_file() and not p.name.startswith(".")
    )


def _sniff_folder(folder: Path) -> str | None:
    if (folder / "manifest.json").is_file():
        return "rmpdata-dataset"
    for path in _some_files(folder):
        name = path.name
        if name.startswith("scenario_") and name.endswith(".parquet"):
            return "av2-folder"
        if ".tfrecord" in name:
            return "womd-folder"
        if name.endswith(".csv") and _sniff_file(path) == "av1-csv":
            return "av1-folder"
    return None


def sniff(path: str | Path) -> str | None:
    """The kind of input ``path`` is (a key of :data:`KINDS`), or ``None`` when it is not recognised."""
    path = Path(path)
    if path.is_dir():
        return _sniff_folder(path)
    if path.is_file():
        return _sniff_file(path)
    return None


def suggestion(kind: str, source: str) -> str:
    """What to tell a user who gave ``rmpdata convert <source>`` an input of ``kind``."""
    what, reader = KINDS[kind]
    if kind == "av2-map":
        return (
            f"this is {what}, not a scenario: give the scenario folder (scenario_<id>.parquet beside its map) "
            "or the scenario Parquet file"
        )
    if kind in ("rmpdata-dataset", "rmpdata-part"):
        return f"this is {what}: open it with rmpdata.open or `rmpdata info`, no conversion needed"
    if reader is not None and reader != source:
        return f"this looks like {what}: use `rmpdata convert {reader}`"
    return f"this looks like {what}, not an input of `rmpdata convert {source}`"


def check_inputs(source: str, inputs: Sequence[str | Path]) -> None:
    """Raise an InputError naming the first input that is recognisably not what ``source`` reads.

    Each argument the user gave (a file or a folder; globs are left to the converter) is sniffed; an
    unrecognised input is left to the converter, whose error is then the precise one.
    """
    for item in inputs:
        path = Path(item)
        if not path.exists():
            continue
        kind = sniff(path)
        if kind is None:
            continue
        if KINDS[kind][1] != source:
            raise InputError(suggestion(kind, source), file=str(item))
