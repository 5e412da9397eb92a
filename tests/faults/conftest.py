"""Make the masking test helpers (``masking_helpers``) and ``limits`` importable from the fault tests."""

from __future__ import annotations

import sys
from pathlib import Path

_TESTS = Path(__file__).resolve().parent.parent
for folder in (_TESTS / "faults", _TESTS / "masking"):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
