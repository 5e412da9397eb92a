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


@pytest.fixture(scope="session")
def s3_server():
    """A real S3 API on localhost (moto's server) with one bucket, the AWS environment pointed at it.

    Sets the standard AWS variables for the whole session (so pyarrow, polars and the Ray workers started
    after it all reach it), and restores them at the end.
    """
    try:
        import moto.server  # noqa: F401
    except ImportError as exc:
        _missing(f"moto is not installed ({exc}): pip install 'moto[server]' (in rmpdata[test])")
    import pyarrow.fs as pafs
    from cluster import S3Server, s3_environment, start_s3_server

    process, endpoint = start_s3_server()
    with pytest.MonkeyPatch.context() as patch:
        for name, value in s3_environment(endpoint).items():
            patch.setenv(name, value)
        patch.delenv("AWS_PROFILE", raising=False)
        server = S3Server(endpoint)
        pafs.S3FileSystem(endpoint_override=endpoint, allow_bucket_creation=True).create_dir(server.bucket)
        try:
            yield server
        finally:
            process.terminate()
            process.wait(timeout=10)


@pytest.fixture(scope="session")
def ray_cluster(s3_server):
    """One local Ray cluster for the session (2 CPUs, small object store; ``ray.init`` takes ~10 s).

    Started after the S3 server, so its workers inherit the AWS environment.
    """
    try:
        import ray
    except ImportError as exc:
        _missing(f"Ray is not installed ({exc}): pip install 'rmpdata[ray]'")
    from cluster import RAY_CPUS, RAY_OBJECT_STORE_BYTES

    ray.init(
        address="local",  # always a new cluster of our own, whatever runs (or ran) on this machine
        num_cpus=RAY_CPUS,
        object_store_memory=RAY_OBJECT_STORE_BYTES,
        include_dashboard=False,
        logging_level="WARNING",
    )
    try:
        yield ray
    finally:
        ray.shutdown()
