"""The Ray executor: every item is one plain Ray task on an existing cluster (or a local one it starts).

It implements the :class:`~rmpdata.engine.executor.Executor` protocol (``map_ordered``, ``map_unordered``)
with remote tasks and a bounded number in flight (``ray.wait``), so a stage runs unchanged on a laptop, a
process pool or a cluster. What crosses the object store is only ``fn``, the item and ``fn``'s result: a
stage's task writes its part's files straight to the output filesystem and returns the small part record
(see :func:`rmpdata.engine.stage.run_stage`), so no table travels through Ray.

Faults:

- a task whose worker process or node dies is retried by Ray (``max_retries``); if it keeps dying the map
  raises :class:`~rmpdata.errors.RmpdataError` naming the item (finished parts are on disk, so a re-run
  resumes);
- an exception raised by ``fn`` is never retried: it is re-raised on the driver as the original exception
  (a stage turns :class:`~rmpdata.errors.InputError` into a manifest entry inside ``fn``, exactly as locally);
- an unreachable ``address`` is an error within seconds (a TCP probe before ``ray.init``), not a hang;
- closing the iterator early (or an error) cancels the tasks still in flight: nothing waits forever.

Logging: inside a task, every log record's message starts with the item's label (``[part-00003]``), so a
worker's lines that Ray forwards to the driver say which part they belong to.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from rmpdata.errors import RmpdataError

T = TypeVar("T")
R = TypeVar("R")

#: Retries of a task whose worker died (Ray's default for tasks is 3 as well).
DEFAULT_MAX_RETRIES = 3
#: Seconds to wait for a TCP connection to the cluster's address before giving up.
CONNECT_TIMEOUT_S = 5.0
#: Ports Ray listens on when an address gives none: the GCS (``ray start --head``) and the Ray client.
_DEFAULT_GCS_PORT = 6379
_DEFAULT_CLIENT_PORT = 10001

INSTALL_HINT = "the Ray engine needs Ray: pip install 'rmpdata[ray]' (or pip install 'ray>=2.40')"


def import_ray() -> Any:
    """The ``ray`` module, or a :class:`RmpdataError` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise RmpdataError(f"{INSTALL_HINT} ({exc})") from None
    return ray


def _last_started_cluster() -> str | None:
    """The address Ray recorded for the cluster last started on this machine (``ray start``), if any."""
    try:
        from ray._private.utils import read_ray_address

        return read_ray_address() or None
    except Exception:  # a private helper: if it moves, behave as if no cluster were recorded
        return None


def _reachable(address: str) -> bool:
    try:
        _probe(address)
    except RmpdataError:
        return False
    return True


def _probe(address: str) -> None:
    """Fail fast when ``address`` (``host:port`` or ``ray://host:port``) accepts no TCP connection."""
    client = address.startswith("ray://")
    hostport = address[len("ray://") :] if client else address
    host, _, port_text = hostport.rpartition(":")
    if not host:
        host, port_text = hostport, ""
    try:
        port = int(port_text) if port_text else (_DEFAULT_CLIENT_PORT if client else _DEFAULT_GCS_PORT)
    except ValueError:
        raise RmpdataError(f"--address {address!r}: expected host:port, ray://host:port or 'auto'") from None
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise RmpdataError(
            f"cannot reach the Ray cluster at {address} ({exc}); is it running? "
            "(start one with `ray start --head`, then pass the address it prints)"
        ) from None


def connect(address: str | None = None, *, num_cpus: int | None = None) -> Any:
    """Connect this process to a Ray cluster (once per process) and return the ``ray`` module.

    Args:
        address: ``host:port`` of a running cluster's head (as ``ray start --head`` prints it),
            ``ray://host:port`` (Ray client), ``auto`` (the cluster started on this machine), or ``None``:
            ``RAY_ADDRESS`` if set, else the cluster last started on this machine if it answers, else a
            new local one (``local`` forces a new local one).
        num_cpus: CPUs of a new local cluster (``None``: every core); ignored when connecting.

    Raises:
        RmpdataError: Ray is not installed, or the cluster cannot be reached (within seconds).
    """
    ray = import_ray()
    if ray.is_initialized():
        return ray
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None:
        # Ray would connect to the cluster it last recorded, and wait minutes if that one is dead (its
        # record outlives a killed cluster): use it only when it answers, else start a new local one.
        recorded = _last_started_cluster()
        address = recorded if recorded and _reachable(recorded) else "local"
    elif address == "auto":
        recorded = _last_started_cluster()
        if recorded is None:
            raise RmpdataError(
                "--address auto: no Ray cluster was started on this machine (ray start --head)"
            )
        _probe(recorded)
        address = recorded
    elif address != "local":
        _probe(address)
    options: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING}
    if address == "local":
        options["num_cpus"] = num_cpus
    try:
        ray.init(address=address, **options)
    except ConnectionError as exc:
        raise RmpdataError(f"cannot connect to the Ray cluster at {address}: {exc}") from None
    return ray


def _label(item: object) -> str:
    """How log lines and errors name an item: a stage task's part name, else a short repr."""
    part = getattr(item, "part", None)
    if isinstance(part, str):
        return part
    text = repr(item)
    return text if len(text) <= 60 else text[:57] + "..."


@contextlib.contextmanager
def labelled_logs(label: str) -> Iterator[None]:
    """While it is open, every log record created in this process starts with ``[label]``."""
    previous = logging.getLogRecordFactory()

    def factory(*args: Any, **kwargs: Any) -> logging.LogRecord:
        record = previous(*args, **kwargs)
        record.msg = f"[{label}] {record.msg}"
        return record

    logging.setLogRecordFactory(factory)
    root = logging.getLogger()
    handler = None
    if not root.handlers:  # a bare worker process: send warnings to stderr, which Ray forwards
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        root.addHandler(handler)
    try:
        yield
    finally:
        logging.setLogRecordFactory(previous)
        if handler is not None:
            root.removeHandler(handler)


def run_item(fn: Callable[[T], R], item: T, label: str) -> R:
    """The body of every Ray task: ``fn(item)`` with the item's label on its log lines."""
    with labelled_logs(label):
        return fn(item)


class RayExecutor:
    """Runs items as Ray tasks (one per item, 1 CPU each), at most ``max_in_flight`` at a time.

    Args:
        address: the cluster (see :func:`connect`); ignored when this process is already connected.
        max_in_flight: tasks submitted and not yet consumed (default: twice the cluster's CPUs), so the
            driver holds a few results, never all of them.
        max_retries: retries of a task whose worker died (an exception from ``fn`` is never retried).
        num_cpus: CPUs of a local cluster started on demand.
    """

    def __init__(
        self,
        address: str | None = None,
        *,
        max_in_flight: int | None = None,
        max_retries: int = DEFAULT_MAX_RETRIES,
        num_cpus: int | None = None,
    ) -> None:
        self._ray = connect(address, num_cpus=num_cpus)
        #: CPUs of the cluster (Ray schedules one task per CPU).
        self.workers = max(1, int(self._ray.cluster_resources().get("CPU", 1)))
        self.max_in_flight = max_in_flight if max_in_flight is not None else 2 * self.workers
        if self.max_in_flight < 1:
            raise ValueError(f"max_in_flight must be at least 1, got {self.max_in_flight}")
        self.max_retries = max_retries
        self._remote = self._ray.remote(run_item).options(
            num_cpus=1, max_retries=max_retries, retry_exceptions=False
        )

    def _submit(self, fn_ref: Any, item: T) -> Any:
        return self._remote.remote(fn_ref, item, _label(item))

    def _result(self, ref: Any, item: object) -> Any:
        """The result of a finished task, or its error re-raised on the driver (never a wait)."""
        ray = self._ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise RmpdataError(f"{_label(item)}: the Ray task failed: {exc}") from None
        except (
            ray.exceptions.WorkerCrashedError,
            ray.exceptions.NodeDiedError,
            ray.exceptions.OutOfMemoryError,
            ray.exceptions.TaskUnschedulableError,
            ray.exceptions.RaySystemError,
        ) as exc:
            raise RmpdataError(
                f"{_label(item)}: the Ray worker running it died {self.max_retries + 1} times "
                f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                "the parts that finished are kept: re-run the command to resume"
            ) from None

    def _cancel(self, refs: Iterable[Any]) -> None:
        for ref in refs:
            with contextlib.suppress(Exception):
                self._ray.cancel(ref, force=True)

    def map_ordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        """Yield ``fn(item)`` for every item, in the order of ``items``."""
        fn_ref = self._ray.put(fn)
        ahead: deque[tuple[Any, T]] = deque()
        try:
            for item in items:
                ahead.append((self._submit(fn_ref, item), item))
                if len(ahead) >= self.max_in_flight:
                    ref, first = ahead.popleft()
                    yield self._result(ref, first)
            while ahead:
                ref, first = ahead.popleft()
                yield self._result(ref, first)
        finally:
            self._cancel(ref for ref, _ in ahead)

    def map_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        """Yield ``(item, fn(item))`` for every item, in the order the results complete."""
        ray = self._ray
        fn_ref = ray.put(fn)
        pending = iter(items)
        running: dict[Any, T] = {}
        exhausted = False
        try:
            while True:
                while not exhausted and len(running) < self.max_in_flight:
                    try:
                        item = next(pending)
                    except StopIteration:
                        exhausted = True
                        break
                    running[self._submit(fn_ref, item)] = item
                if not running:
                    return
                ready, _ = ray.wait(list(running), num_returns=1)
                for ref in ready:
                    item = running.pop(ref)
                    yield item, self._result(ref, item)
        finally:
            self._cancel(running)
