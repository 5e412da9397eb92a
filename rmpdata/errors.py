"""Errors that name exactly what is wrong with an input: file, record, byte offset, scenario, row, column."""

from __future__ import annotations

from typing import Any


class RmpdataError(Exception):
    """Base class of rmpdata's own errors (the CLI prints these without a traceback)."""


class InputError(RmpdataError):
    """Bad input: a corrupt record, a missing column, a malformed row, a scenario that contradicts itself.

    Every keyword that is known is part of the message, so the user can find the bad bytes or row.
    ``as_record()`` gives the JSON-able form that goes into a manifest's ``errors`` list.
    """

    def __init__(
        self,
        reason: str,
        *,
        file: str | None = None,
        record: int | None = None,
        offset: int | None = None,
        scenario_id: str | None = None,
        row: int | None = None,
        column: str | None = None,
        table: str | None = None,
    ) -> None:
        self.reason = reason
        self.file = None if file is None else str(file)
        self.record = record
        self.offset = offset
        self.scenario_id = scenario_id
        self.row = row
        self.column = column
        self.table = table
        super().__init__(self._message())

    def _message(self) -> str:
        where = []
        for key in ("file", "table", "record", "offset", "scenario_id", "row", "column"):
            value = getattr(self, key)
            if value is not None:
                label = {"offset": "byte offset", "scenario_id": "scenario"}.get(key, key)
                where.append(f"{label} {value}")
        return f"{', '.join(where)}: {self.reason}" if where else self.reason

    def as_record(self) -> dict[str, Any]:
        """The error as a flat dict (keys with ``None`` values left out), for manifests."""
        keys = ("file", "table", "record", "offset", "scenario_id", "row", "column", "reason")
        return {k: getattr(self, k) for k in keys if getattr(self, k) is not None}


class ValidationError(RmpdataError):
    """A dataset directory does not conform to the schema; ``problems`` lists every failure found."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        head = "\n  ".join(problems[:20])
        more = f"\n  ... and {len(problems) - 20} more" if len(problems) > 20 else ""
        super().__init__(f"dataset is invalid ({len(problems)} problem(s)):\n  {head}{more}")


class DiskFullError(RmpdataError):
    """The disk (or quota) filled up while writing; the message names the file and the bytes free."""


class OutputLockedError(RmpdataError):
    """Another rmpdata process is writing into the same output directory (it holds the lock)."""
