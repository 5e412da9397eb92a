"""Part records: the commit marker of a part (``_parts/part-00000.json``), with its input fingerprints.

A record lists every file of the part (rows, bytes, sha256) and what the part was made from (input names,
and each local input file's size and sha256), so a re-run keeps a part only while its files still verify
and its inputs are unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import pyarrow as pa

from rmpdata.dataset.atomic import atomic_write_json
from rmpdata.dataset.reader import (
    PART_RECORDS_DIR,
    check_part_name,
    part_record_problems,
    sha256_file,
)
from rmpdata.dataset.table_files import write_part_tables
from rmpdata.storage import AnyPath, as_path


def part_record_path(dataset_dir: AnyPath, part: str) -> AnyPath:
    """``<dataset>/_parts/<part>.json``, the record of ``part`` (its name checked first)."""
    return dataset_dir / PART_RECORDS_DIR / f"{check_part_name(part)}.json"


def write_part_files(
    dataset_dir: AnyPath | str,
    part: str,
    tables: Mapping[str, pa.Table],
    *,
    copies: Mapping[str, AnyPath | str] | None = None,
    **record: Any,
) -> dict[str, Any]:
    """Write every table of one part atomically, then its part record; return the record.

    Safe to call from worker processes: it touches only this part's files.

    Args:
        dataset_dir: the dataset directory (or object-store URI).
        part: the part's name (``part-00000``).
        tables: table name -> table in the common schema (see :func:`~rmpdata.dataset.table_files.write_part_tables`).
        copies: table name -> an existing file of that table to copy unchanged.
        **record: what the record says beside the files: the keyword arguments of :func:`write_part_record`
            (``inputs``, ``drops``, ``errors``, ``stage_hash``, ``extra``, ``input_files``).
    """
    files = write_part_tables(dataset_dir, part, tables, copies)
    return write_part_record(dataset_dir, part, files, **record)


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
    atomic_write_json(part_record_path(dataset_dir, part), record)
    return record


def input_fingerprints(inputs: Sequence[str]) -> list[dict[str, Any]]:
    """What identifies each input of a part: ``path``, and for a local file its ``bytes`` and ``sha256``.

    Inputs that are not local files (a parent part ``<dataset>:<part>``, whose identity the stage hash
    already pins through the parent's manifest hash) are recorded by name only.
    """
    out: list[dict[str, Any]] = []
    for item in inputs:
        path = as_path(item)
        if path.is_file():
            out.append({"path": str(item), "bytes": path.stat().st_size, "sha256": sha256_file(path)})
        else:
            out.append({"path": str(item)})
    return out


def changed_input(record: Mapping[str, Any], inputs: Sequence[str]) -> str | None:
    """Why the part ``record`` describes was not made from ``inputs`` as they are now (``None``: it was).

    Compares the input names, then each local file's size and sha256 with the recorded ones.
    """
    recorded = list(record.get("inputs", []))
    if recorded != list(inputs):
        old = ", ".join(recorded[:3]) + (" ..." if len(recorded) > 3 else "")
        new = ", ".join(list(inputs)[:3]) + (" ..." if len(inputs) > 3 else "")
        return f"it was made from {old or 'no inputs'}, this run gives {new or 'no inputs'}"
    for info in record.get("input_files", []):
        if not isinstance(info, dict) or "sha256" not in info:
            continue
        path = as_path(str(info.get("path")))
        if not path.is_file():
            return f"its input {path} is gone"
        size = path.stat().st_size
        if size != info.get("bytes"):
            return f"its input {path} changed ({info.get('bytes')} bytes then, {size} now)"
        if sha256_file(path) != info["sha256"]:
            return f"its input {path} changed (same size, different content)"
    return None


def verify_part_record(dataset_dir: AnyPath | str, record: Mapping[str, Any]) -> bool:
    """True when every file of ``record`` exists with the recorded size and sha256."""
    dataset_dir = as_path(dataset_dir)
    if part_record_problems(dataset_dir, record):
        return False
    for info in record.get("files", {}).values():
        path = dataset_dir / info["path"]
        if not path.is_file() or path.stat().st_size != info["bytes"]:
            return False
        if sha256_file(path) != info["sha256"]:
            return False
    return True
