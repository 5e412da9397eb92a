"""Argoverse 1 sequence CSVs -> validated polars rows.

The header check, one multi-threaded scan per part, and the first bad row of every file (nulls,
unparsable values, duplicate rows, missing ``AV``/``AGENT`` roles).

Every problem is an :class:`~rmpdata.errors.InputError` naming the file, the 0-based data row and the
reason; :mod:`rmpdata.converters.argoverse.av1` decides whether it raises or records it.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from rmpdata.arrays import BoolArray, IntArray
from rmpdata.errors import InputError

OBSERVED_STEPS = 20  # history steps of a train/val sequence (2 s at 10 Hz); test sequences have only these
#: OBJECT_TYPE -> rmpdata object type (AV and AGENT are vehicles; OTHERS carry no class).
OBJECT_TYPES: dict[str, str] = {"AV": "vehicle", "AGENT": "vehicle", "OTHERS": "unknown"}


CSV_COLUMNS: tuple[str, ...] = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")


CSV_SCHEMA = {
    "TIMESTAMP": pl.Float64,
    "TRACK_ID": pl.String,
    "OBJECT_TYPE": pl.String,
    "X": pl.Float64,
    "Y": pl.Float64,
    "CITY_NAME": pl.String,
}


def _check_header(path: Path) -> None:
    try:
        with open(path, encoding="utf-8", newline="") as handle:
            header = handle.readline().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the sequence file: {exc}", file=str(path)) from None
    if tuple(c.strip() for c in header.split(",")) != CSV_COLUMNS:
        raise InputError(f"header is {header!r}, expected {','.join(CSV_COLUMNS)}", file=str(path), row=None)


def _scan(files: Sequence[Path]) -> pl.DataFrame:
    """All rows of ``files`` with ``_file`` (index into ``files``) and ``_row`` (data row within the file)."""
    # glob=False: a real path may contain glob characters ("data [v1]/1.csv") and must not be expanded.
    frame = pl.scan_csv(
        [str(f) for f in files], schema=CSV_SCHEMA, include_file_paths="_path", has_header=True, glob=False
    ).collect()
    index = {str(f): i for i, f in enumerate(files)}
    return (
        frame.with_columns(
            pl.col("_path").replace_strict(index, return_dtype=pl.Int64).alias("_file"),
        )
        .with_columns(pl.int_range(pl.len(), dtype=pl.Int64).over("_file").alias("_row"))
        .drop("_path")
    )


_NUMBER = re.compile(r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$")


def _diagnose_csv(path: Path, exc: Exception) -> InputError:
    """An InputError naming the first malformed row of a file polars could not parse (slow path)."""
    try:
        with open(path, encoding="utf-8", newline="") as handle:
            reader = csv.reader(handle)
            next(reader, None)
            for row, fields in enumerate(reader):
                line = row + 2
                if len(fields) != len(CSV_COLUMNS):
                    return InputError(
                        f"line {line} has {len(fields)} fields, expected {len(CSV_COLUMNS)}",
                        file=str(path),
                        row=row,
                    )
                for name in ("TIMESTAMP", "X", "Y"):
                    value = fields[CSV_COLUMNS.index(name)]
                    if (
                        value.strip()
                        and not _NUMBER.match(value)
                        and value.strip().lower() not in ("nan", "inf", "-inf")
                    ):
                        return InputError(
                            f"line {line}: {name} {value!r} is not a number",
                            file=str(path),
                            row=row,
                            column=name,
                        )
    except (OSError, UnicodeDecodeError) as read_error:
        return InputError(f"cannot read the sequence file: {read_error}", file=str(path))
    return InputError(f"cannot parse the sequence file: {exc}", file=str(path))


def read_frames(
    files: Sequence[Path], skip_corrupt: bool
) -> tuple[pl.DataFrame, list[Path], list[InputError]]:
    """Rows of every readable file; a file that fails is an error (raised, or collected when skipping)."""
    errors: list[InputError] = []
    good: list[Path] = []
    for path in files:
        try:
            _check_header(path)
            good.append(path)
        except InputError as exc:
            if not skip_corrupt:
                raise
            errors.append(exc)
    try:
        return (_scan(good) if good else _empty_frame()), good, errors
    except (pl.exceptions.PolarsError, OSError) as batch_error:
        # Find the culprit(s) file by file, then read the rest in one batch again.
        readable = []
        for path in good:
            try:
                _scan([path])
                readable.append(path)
            except (pl.exceptions.PolarsError, OSError) as exc:
                error = _diagnose_csv(path, exc)
                if not skip_corrupt:
                    raise error from None
                errors.append(error)
        if len(readable) == len(good):
            raise InputError(f"cannot read the sequence files: {batch_error}", file=str(good[0])) from None
        return (_scan(readable) if readable else _empty_frame()), readable, errors


def _empty_frame() -> pl.DataFrame:
    return pl.DataFrame(schema={**CSV_SCHEMA, "_file": pl.Int64, "_row": pl.Int64})


def _first_error_per_file(
    checks: Sequence[tuple[BoolArray, Any]],
    file_of_row: IntArray,
    row_in_file: IntArray,
    files: Sequence[Path],
) -> dict[int, InputError]:
    """For every file with a bad row: the error of its earliest bad row over all checks.

    ``checks`` pairs a (R,) bool bad-row mask with ``reason(row) -> (text, column)``; ``file_of_row`` and
    ``row_in_file`` are the (R,) int64 file code and row number (in its file) of each row.
    """
    best: dict[int, tuple[int, InputError]] = {}
    for mask, reason in checks:
        rows = np.flatnonzero(mask)
        if rows.size == 0:
            continue
        file_codes, first = np.unique(file_of_row[rows], return_index=True)
        for code, row in zip(file_codes.tolist(), rows[first].tolist()):
            local = int(row_in_file[row])
            if code in best and best[code][0] <= local:
                continue
            text, column = reason(row)
            best[code] = (
                local,
                InputError(f"line {local + 2}: {text}", file=str(files[code]), row=local, column=column),
            )
    return {code: error for code, (_, error) in best.items()}


def sequence_role_problems(
    frame: pl.DataFrame,
    files: Sequence[Path],
    *,
    skip: Iterable[int] = (),
) -> tuple[dict[int, InputError], list[dict[str, Any]]]:
    """Sequences whose target (``AGENT``) or ego vehicle (``AV``) is missing or ambiguous.

    Every Argoverse 1 forecasting sequence has exactly one ``AGENT`` (the track to forecast) and one
    ``AV``. A sequence with no ``AGENT`` has no target and one with several has an ambiguous target: both
    are errors (the sequence is refused, or with ``--skip-corrupt`` skipped and listed). A sequence with
    no ``AV`` is converted without an sdc (``sdc_track_id`` null) and one with several ``AV`` tracks
    takes the first as the sdc: both are recorded as drops so that nothing is silent.

    Args:
        frame: validated rows of ``files`` (``_file`` codes, ``TRACK_ID``, ``OBJECT_TYPE``).
        files: the sequence files, indexed by ``_file``.
        skip: file codes already found bad (not checked again).

    Returns:
        ``(errors by file code, drop records)``.
    """
    errors: dict[int, InputError] = {}
    drops: list[dict[str, Any]] = []
    if frame.height == 0:
        return errors, drops
    roles = (
        frame.filter(pl.col("OBJECT_TYPE").is_in(["AGENT", "AV"]))
        .group_by("_file", "OBJECT_TYPE")
        .agg(pl.col("TRACK_ID").unique().sort().alias("ids"))
    )
    ids: dict[tuple[int, str], list[str]] = {
        (int(code), str(kind)): list(track_ids) for code, kind, track_ids in roles.iter_rows()
    }
    present = sorted(set(np.unique(frame["_file"].to_numpy()).tolist()) - set(skip))
    for code in present:
        path = files[code]
        agents = ids.get((code, "AGENT"), [])
        avs = ids.get((code, "AV"), [])
        if not agents:
            errors[code] = InputError(
                "the sequence has no AGENT track, so it has no target to forecast",
                file=str(path),
                column="OBJECT_TYPE",
            )
        elif len(agents) > 1:
            errors[code] = InputError(
                f"the sequence has {len(agents)} AGENT tracks ({', '.join(agents[:5])}); Argoverse 1 has exactly "
                "one, so the target is ambiguous",
                file=str(path),
                column="OBJECT_TYPE",
            )
        if code in errors:
            continue
        if not avs:
            drops.append(
                {
                    "file": str(path),
                    "scenario_id": path.stem,
                    "table": "agents",
                    "reason": "the sequence has no AV track: converted without an sdc (sdc_track_id is null)",
                }
            )
        elif len(avs) > 1:
            drops.append(
                {
                    "file": str(path),
                    "scenario_id": path.stem,
                    "table": "agents",
                    "reason": f"the sequence has {len(avs)} AV tracks ({', '.join(avs[:5])}): sdc_track_id is "
                    "the first, each is flagged is_sdc",
                }
            )
    return errors, drops


def validated_rows(
    frame: pl.DataFrame, files: list[Path]
) -> tuple[pl.DataFrame, list[Path], dict[int, InputError]]:
    """Add ``_step``/``_track`` and find every file's first bad row (nulls, values, duplicates, too few steps)."""
    frame = frame.with_columns(
        (pl.col("TIMESTAMP").rank("dense").over("_file") - 1).cast(pl.Int64).alias("_step"),
        (pl.col("TRACK_ID").rank("dense").over("_file") - 1).cast(pl.Int64).alias("_track"),
    )
    if frame.height == 0:
        return frame, files, {}
    file_of_row = frame["_file"].to_numpy()
    row_in_file = frame["_row"].to_numpy()
    checks: list[tuple[BoolArray, Any]] = []
    for name in CSV_COLUMNS:
        column = frame[name]
        if column.null_count():
            checks.append((column.is_null().to_numpy(), lambda row, name=name: (f"{name} is empty", name)))
    object_type = frame["OBJECT_TYPE"]
    checks.append(
        (
            (~object_type.is_in(list(OBJECT_TYPES)) & object_type.is_not_null()).to_numpy(),
            lambda row: (f"OBJECT_TYPE {object_type[row]!r} is not one of AV, AGENT, OTHERS", "OBJECT_TYPE"),
        )
    )
    for name in ("TIMESTAMP", "X", "Y"):
        values = frame[name].to_numpy()
        checks.append(
            (
                ~np.isfinite(values) & frame[name].is_not_null().to_numpy(),
                lambda row, name=name, values=values: (f"non-finite {name} ({values[row]})", name),
            )
        )
    # Files are contiguous runs of rows, so per-file values come from each file's first row.
    file_start = np.flatnonzero(np.concatenate([[True], file_of_row[1:] != file_of_row[:-1]]))
    run_of_row = np.cumsum(np.concatenate([[False], file_of_row[1:] != file_of_row[:-1]]))
    city = frame["CITY_NAME"]
    city_codes = city.cast(pl.Categorical).to_physical().fill_null(-1).to_numpy().astype(np.int64)
    first_code = city_codes[file_start][run_of_row]
    checks.append(
        (
            (city_codes != first_code) & (city_codes >= 0),
            lambda row: (
                f"CITY_NAME {city[row]!r} differs from the sequence's first row ({city[int(file_start[run_of_row[row]])]!r})",
                "CITY_NAME",
            ),
        )
    )
    # Second and later rows of a (file, track, step): the same track twice at one timestamp.
    step = frame["_step"].to_numpy().astype(np.int64)
    track = frame["_track"].to_numpy().astype(np.int64)
    key = (file_of_row.astype(np.int64) * (int(track.max()) + 1) + track) * (int(step.max()) + 1) + step
    order = np.argsort(key, kind="stable")
    duplicate = np.zeros(key.size, dtype=bool)
    duplicate[order[1:][key[order[1:]] == key[order[:-1]]]] = True
    track_id, timestamp = frame["TRACK_ID"], frame["TIMESTAMP"]
    checks.append(
        (
            duplicate,
            lambda row: (
                f"duplicate row: track {track_id[row]} already has a row at TIMESTAMP {timestamp[row]!r}",
                "TRACK_ID",
            ),
        )
    )
    # A track's OBJECT_TYPE decides is_target/is_sdc for all its rows, so it must not change along it.
    track_key = file_of_row.astype(np.int64) * (int(track.max()) + 1) + track
    _, first_of_key, key_of_row = np.unique(track_key, return_index=True, return_inverse=True)
    type_code = object_type.replace_strict(
        {name: code for code, name in enumerate(OBJECT_TYPES)}, default=-1, return_dtype=pl.Int64
    ).to_numpy()
    first_type_row = first_of_key[key_of_row.ravel()]
    checks.append(
        (
            (type_code != type_code[first_type_row]) & (type_code >= 0) & (type_code[first_type_row] >= 0),
            lambda row: (
                f"track {track_id[row]} is {object_type[row]} here but "
                f"{object_type[int(first_type_row[row])]} on its first row (line {int(row_in_file[first_type_row[row]]) + 2})",
                "OBJECT_TYPE",
            ),
        )
    )
    num_steps = (np.maximum.reduceat(step, file_start) + 1)[run_of_row]
    short = (num_steps < OBSERVED_STEPS) & (row_in_file == 0)
    checks.append(
        (
            short,
            lambda row: (
                f"the sequence has {num_steps[row]} timestamps; Argoverse 1 sequences have at least {OBSERVED_STEPS}",
                "TIMESTAMP",
            ),
        )
    )
    errors = _first_error_per_file(checks, file_of_row, row_in_file, files)
    for code, error in errors.items():
        if error.reason.endswith("is empty"):
            # polars fills missing trailing fields with nulls; a short row is the better explanation.
            structural = _diagnose_csv(files[code], error)
            if structural.row is not None and structural.row <= (error.row or 0):
                errors[code] = structural
    return frame, files, errors
