"""Run an ``rmpdata`` command in a child process whose address space is capped (``RLIMIT_AS``)."""

from __future__ import annotations

import resource
import subprocess
import sys
from collections.abc import Sequence

#: The cap the hostile-input tests set: a refused input must be refused well within it (the bombs they
#: feed want 3.7 GB to 80 GB). Importing rmpdata with numpy, pyarrow and polars takes about 1 GiB of
#: address space and applying an intact small mask file under 3 GiB (thread pools reserve address space).
MEMORY_LIMIT_BYTES = 3 << 30


def run_limited(
    args: Sequence[str], *, limit_bytes: int = MEMORY_LIMIT_BYTES, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    """``rmpdata ARGS`` in a child under ``RLIMIT_AS = limit_bytes``; its exit code, stdout and stderr."""

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))

    return subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from rmpdata.cli import main; sys.exit(main(sys.argv[1:]))",
            *args,
        ],
        preexec_fn=cap,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def assert_refused(result: subprocess.CompletedProcess[str], *needles: str) -> None:
    """The command failed with exit code 1 and a one-line error containing each needle, no traceback."""
    assert result.returncode == 1, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr and "MemoryError" not in result.stderr, result.stderr[-2000:]
    for needle in needles:
        assert needle in result.stderr, result.stderr[-2000:]
