"""Where the real samples are, and how a missing one is reported (import this, not conftest).

Tests that need a sample skip with a clear reason when it is absent (a user's clone has no ../shared);
with ``RMPDATA_REQUIRE_SAMPLES=1`` (set by .ci/run) a missing sample or reference package fails instead.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("RMPDATA_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))


def samples_required() -> bool:
    """True when missing samples must fail the run instead of skipping (CI)."""
    return os.environ.get("RMPDATA_REQUIRE_SAMPLES", "") not in ("", "0")


def missing(reason: str) -> None:
    """Skip the calling test with ``reason``, or fail it when samples are required."""
    if samples_required():
        pytest.fail(f"{reason} (RMPDATA_REQUIRE_SAMPLES=1, so this fails instead of skipping)")
    pytest.skip(reason)


def sample_path(shared: Path, relative: str) -> Path:
    """One sample file or folder under ../shared/data, or skip/fail naming it."""
    path = shared / relative
    if not path.exists():
        missing(f"sample {relative} not found under {shared}")
    return path


def extension_missing(what: str, *, module_level: bool = False) -> None:
    """Skip because ``what`` (e.g. ``"rmpdata.features._kernels is not built"``) is true, or fail with
    ``RMPDATA_REQUIRE_C=1`` (CI builds the extensions); ``module_level`` skips the calling test module."""
    if os.environ.get("RMPDATA_REQUIRE_C") == "1":
        pytest.fail(f"RMPDATA_REQUIRE_C=1 but {what}", pytrace=False)
    pytest.skip(f"{what} (pip install the package with a C compiler)", allow_module_level=module_level)
