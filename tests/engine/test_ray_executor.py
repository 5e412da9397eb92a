"""The Ray executor on the session's local Ray cluster: both orders, errors, a killed worker, bounds."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import ray_helpers

from rmpdata.engine.ray_executor import RayExecutor, labelled_logs, run_item
from rmpdata.errors import InputError, RmpdataError

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def executor(ray_cluster):
    ray_cluster.cloudpickle.register_pickle_by_value(ray_helpers)  # workers cannot import tests/
    return RayExecutor(max_in_flight=3)


def test_both_orders_give_every_result(executor):
    assert executor.workers == 2
    assert list(executor.map_ordered(ray_helpers.square, range(8))) == [v * v for v in range(8)]
    unordered = dict(executor.map_unordered(ray_helpers.square, range(8)))
    assert unordered == {v: v * v for v in range(8)}


def test_an_exception_is_the_original_one_and_is_not_retried(executor, tmp_path):
    fn = functools.partial(ray_helpers.count_and_fail, str(tmp_path))
    with pytest.raises(InputError, match="bad record") as caught:
        list(executor.map_ordered(fn, [3]))
    assert caught.value.file == "input-3.bin"
    assert len(list(tmp_path.glob("attempt-3-*"))) == 1  # raised once, never retried


def test_a_killed_worker_is_retried(executor, tmp_path):
    fn = functools.partial(ray_helpers.die_once, str(tmp_path))
    marker = tmp_path / "pid-2"

    def kill_when_started() -> None:
        deadline = time.monotonic() + 120
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
        os.kill(int(marker.read_text()), signal.SIGKILL)

    killer = threading.Thread(target=kill_when_started)
    killer.start()
    results = dict(executor.map_unordered(fn, [1, 2, 3]))
    killer.join()
    assert results == {1: 101, 2: 102, 3: 103}


def test_log_lines_carry_the_item_label(caplog):
    import logging

    with caplog.at_level(logging.WARNING):
        run_item(
            lambda value: logging.getLogger("rmpdata.test").warning("odd value %d", value), 5, "part-00005"
        )
    assert "[part-00005] odd value 5" in caplog.text
    with labelled_logs("x"):
        pass
    logging.getLogger("rmpdata.test").warning("after")
    assert caplog.records[-1].getMessage() == "after"


def test_an_unreachable_address_fails_in_seconds(tmp_path):
    """A fresh process (this one is connected already); the timeout guards against a hang."""
    code = (
        "from rmpdata.engine.ray_executor import connect\n"
        "from rmpdata.errors import RmpdataError\n"
        "try:\n    connect('127.0.0.1:9')\nexcept RmpdataError as exc:\n    print('ERROR', exc)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert "ERROR cannot reach the Ray cluster at 127.0.0.1:9" in done.stdout, done.stderr
    with pytest.raises(RmpdataError, match="expected host:port"):
        from rmpdata.engine.ray_executor import _probe

        _probe("host:notaport")
