"""Atomic files: a temporary name, fsync and rename, so a reader never sees half a file.

Also the leftovers of interrupted writes (hidden ``.<name>.tmp-<pid>-<hex>`` files, removed once their
writer is gone) and the clear error for a full disk. Every file rmpdata writes goes through here.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import uuid
from pathlib import Path
from typing import Any, overload

import pyarrow as pa

from rmpdata.errors import DiskFullError
from rmpdata.storage import AnyPath, ObjectPath, as_path, replace


def fsync_directory(directory: AnyPath) -> None:
    """Flush ``directory``'s entries to disk (so a rename survives a crash); a no-op on object stores."""
    if not isinstance(directory, Path):  # an object store has no directories to flush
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


@overload
def temporary_path(final: Path) -> Path: ...
@overload
def temporary_path(final: ObjectPath) -> ObjectPath: ...
def temporary_path(final: AnyPath) -> AnyPath:
    """The hidden temporary name ``.<name>.tmp-<pid>-<hex>`` beside ``final`` that a write goes to first."""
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
    if isinstance(path, ObjectPath):
        key = temporary_path(path)
        try:
            key.write_bytes(data)
            replace(key, path)
        except BaseException:
            key.unlink(missing_ok=True)
            raise
        return
    tmp = temporary_path(path)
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
    fsync_directory(path.parent)


def atomic_write_json(path: AnyPath | str, value: Any) -> None:
    """Write ``value`` as indented, key-sorted JSON atomically."""
    atomic_write_bytes(path, (json.dumps(value, indent=2, sort_keys=True, default=str) + "\n").encode())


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
