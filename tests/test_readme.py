"""README's Python example runs as written, in a fresh interpreter (imports nothing a test imported first)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from rmpdata.synthetic import write_synthetic_dataset

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_python_example_runs_in_a_fresh_interpreter(tmp_path):
    blocks = python_blocks()
    assert blocks, "README has no python example"
    # The example reads the demo's dataset; a small synthetic one stands in at the same relative path.
    write_synthetic_dataset(tmp_path / "rmpdata-demo" / "dataset", 3, seed=0, progress=False)
    for block in blocks:
        result = subprocess.run(
            [sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True, timeout=300
        )
        assert result.returncode == 0, result.stderr
