"""Functions the Ray tests run inside Ray workers (shipped by value: workers cannot import tests/)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from rmpdata.errors import InputError


def square(value: int) -> int:
    time.sleep(0.01 * (value % 3))  # finish out of order
    return value * value


def count_and_fail(log_dir: str, value: int) -> int:
    """Record every attempt in a file; raise an InputError for 3."""
    with open(Path(log_dir) / f"attempt-{value}-{os.getpid()}-{time.monotonic_ns()}", "w"):
        pass
    if value == 3:
        raise InputError("bad record", file=f"input-{value}.bin", record=7)
    return value


def die_once(log_dir: str, value: int) -> int:
    """On the first attempt for 2, write this worker's pid and wait to be killed (by the test)."""
    marker = Path(log_dir) / f"pid-{value}"
    if value == 2 and not marker.exists():
        marker.write_text(str(os.getpid()))
        time.sleep(120)  # the test kills this process long before
    return value + 100


def die_once_then_build(marker_dir: str, task, skip_corrupt: bool):
    """A synthetic part builder whose worker the test kills mid-part, once, on part-00001."""
    from rmpdata.synthetic.stage import build_synthetic_part

    marker = Path(marker_dir) / "pid-part-00001"
    if task.part == "part-00001" and not marker.exists():
        marker.write_text(str(os.getpid()))
        time.sleep(120)  # killed long before
    return build_synthetic_part(task, skip_corrupt)


def kill_when_marked(marker: Path, timeout_s: float = 120.0) -> None:
    """Wait for ``marker`` (a pid), then SIGKILL that process (a Ray worker mid-task)."""
    import signal

    deadline = time.monotonic() + timeout_s
    while not marker.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)
    os.kill(int(marker.read_text()), signal.SIGKILL)
