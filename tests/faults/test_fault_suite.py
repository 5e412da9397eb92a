"""The fault suite (``bench/fault_suite.py``) at CI size: SIGKILL each stage at a random moment with 1 and
2 workers, re-run, byte-identical files and no leftovers; two concurrent writers, the second refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SUITE = Path(__file__).resolve().parents[2] / "bench" / "fault_suite.py"


def test_the_fault_suite_at_ci_size_passes():
    # CI size (~40 s here); `python bench/fault_suite.py` runs the whole plan with 3 kills each.
    plan = ["convert:1,2", "mask:1", "relative:1", "stats:1"]
    result = subprocess.run(
        [sys.executable, str(SUITE), "--kills", "1", "--scenes", "6", "--seed", "17", "--plan", *plan],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    lines = result.stdout.splitlines()
    assert lines[-1] == "fault suite: OK"
    assert sum(" workers " in line and " kills (" in line for line in lines) == 5  # one per stage and count
    assert any(line.startswith("  two writers: second refused") for line in lines)
    total = next(line for line in lines if line.startswith("total:"))
    assert "5 re-runs exit 0, 5 byte-identical, 0 leftover files" in total
