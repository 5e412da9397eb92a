"""The output lock: one run at a time writes into a dataset directory (``.rmpdata.lock``)."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from rmpdata.dataset.reader import (
    LOCK_NAME,
)
from rmpdata.errors import OutputLockedError
from rmpdata.storage import AnyPath, as_path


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
        lock_path = self.directory / LOCK_NAME
        while True:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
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
                same = os.stat(lock_path).st_ino == os.fstat(fd).st_ino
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
        """Whether this process holds the lock now."""
        return self._fd is not None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
