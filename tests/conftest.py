"""Shared fixtures: the real sample data in ../shared/data and optional reference packages.

Tests that need a sample skip with a clear reason when it is absent (a user's clone has no ../shared);
with ``RMPDATA_REQUIRE_SAMPLES=1`` (set by .ci/run) a missing sample or reference package fails instead.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest
from sample_data import SHARED_DATA, missing, sample_path, samples_required  # noqa: F401  (re-exported)

_missing = missing


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ../shared/data (the real WOMD, AV1 and AV2 samples)."""
    if not SHARED_DATA.is_dir():
        _missing(f"real sample data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def av2_module():
    """The installed ``av2`` package (test-only extra), or skip/fail when it is not installed."""
    try:
        return importlib.import_module("av2")
    except ImportError as exc:
        _missing(f"the av2 reference package is not installed ({exc}); pip install --no-deps av2")
