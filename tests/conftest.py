"""Shared fixtures: the real sample data in ../shared/data and optional reference packages.

Tests that need a sample skip with a clear reason when it is absent (a user's clone has no ../shared);
with ``RMPDATA_REQUIRE_SAMPLES=1`` (set by .ci/run) a missing sample or reference package fails instead.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("RMPDATA_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))


def samples_required() -> bool:
    """True when missing samples must fail the run instead of skipping (CI)."""
    return os.environ.get("RMPDATA_REQUIRE_SAMPLES", "") not in ("", "0")


def _missing(reason: str) -> None:
    if samples_required():
        pytest.fail(f"{reason} (RMPDATA_REQUIRE_SAMPLES=1, so this fails instead of skipping)")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ../shared/data (the real WOMD, AV1 and AV2 samples)."""
    if not SHARED_DATA.is_dir():
        _missing(f"real sample data not found at {SHARED_DATA}")
    return SHARED_DATA


def sample_path(shared: Path, relative: str) -> Path:
    """One sample file or folder under ../shared/data, or skip/fail naming it."""
    path = shared / relative
    if not path.exists():
        _missing(f"sample {relative} not found under {shared}")
    return path


@pytest.fixture(scope="session")
def av2_module():
    """The installed ``av2`` package (test-only extra), or skip/fail when it is not installed."""
    try:
        return importlib.import_module("av2")
    except ImportError as exc:
        _missing(f"the av2 reference package is not installed ({exc}); pip install --no-deps av2")
