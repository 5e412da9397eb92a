"""How parts run: one :class:`Executor` protocol, in this process or in a pool of worker processes.

Every stage that runs per-part work goes through an executor, so "how many workers" is decided in one
place and the output never depends on it:

- :meth:`Executor.map_ordered` yields results in the order of the items (a stage that writes one output
  in part order, e.g. relative motion, or a check that must fail at the first bad part);
- :meth:`Executor.map_unordered` yields ``(item, result)`` as results complete (a stage whose parts write
  their own files, e.g. :func:`rmpdata.engine.stage.run_stage`).

Both keep at most ``max_in_flight`` items submitted and not yet consumed (``2 * workers`` by default), so
memory holds a few parts' results, never all of them. ``fn`` and the items must be picklable for the pool
(a top-level function, or a :func:`functools.partial` of one, and plain values).
"""

from __future__ import annotations

import itertools
import multiprocessing
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    """Runs ``fn(item)`` for every item; see the module docstring for the two orders."""

    #: Processes the work runs in (1: this process).
    workers: int

    def map_ordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        """Yield ``fn(item)`` for every item, in the order of ``items``."""
        ...

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        """Yield ``(item, fn(item))`` for every item, in the order the results complete."""
        ...


class SerialExecutor:
    """Runs every item in this process, one after the other (both orders are the items' order)."""

    workers = 1

    def map_ordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        """Yield ``fn(item)`` for every item, in the order of ``items``."""
        for item in items:
            yield fn(item)

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        """Yield ``(item, fn(item))`` for every item (in the order of ``items``)."""
        for item in items:
            yield item, fn(item)


class ProcessExecutor:
    """Runs items in ``workers`` spawned processes, at most ``max_in_flight`` at a time.

    Spawn, not fork: polars and pyarrow run thread pools that a forked child can inherit deadlocked. The
    pool lives for one map call (a stage is one call); closing the iterator early waits for the items in
    flight and then shuts the pool down.
    """

    def __init__(self, workers: int, max_in_flight: int | None = None) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.workers = workers
        self.max_in_flight = max_in_flight if max_in_flight is not None else 2 * workers

    def _pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))

    def map_ordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        """Yield ``fn(item)`` for every item, in the order of ``items``."""
        pending = iter(items)
        with self._pool() as pool:
            ahead: deque[Future[R]] = deque()
            for item in pending:
                ahead.append(pool.submit(fn, item))
                if len(ahead) >= self.max_in_flight:
                    yield ahead.popleft().result()
            while ahead:
                yield ahead.popleft().result()

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        """Yield ``(item, fn(item))`` for every item, in the order the results complete."""
        pending = iter(items)
        with self._pool() as pool:
            running: dict[Future[R], T] = {}
            for item in itertools.islice(pending, self.max_in_flight):
                running[pool.submit(fn, item)] = item
            while running:
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    for item in itertools.islice(pending, 1):  # keep max_in_flight submitted
                        running[pool.submit(fn, item)] = item
                    yield running.pop(future), future.result()


def executor_for(workers: int, num_items: int | None = None) -> Executor:
    """The executor for ``workers`` processes: serial for 1 (or for a single item), else a process pool."""
    if workers <= 1 or (num_items is not None and num_items <= 1):
        return SerialExecutor()
    return ProcessExecutor(workers)
