"""A real S3 API on localhost (moto's server) and one local Ray cluster, shared by a test session.

Import the fixtures through ``conftest.py``; this module holds the parts that are not fixtures.
Both are optional extras (``rmpdata[ray]``, moto in ``rmpdata[test]``): without them the tests that need
them skip, or fail under ``RMPDATA_REQUIRE_SAMPLES=1`` (CI installs both).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass

#: The bucket every S3 test writes under (each test under its own random prefix).
BUCKET = "rmpdata-test"
#: The shared Ray cluster: 2 CPUs, a small object store (only part records travel through it).
RAY_CPUS = 2
RAY_OBJECT_STORE_BYTES = 100 * 1024 * 1024


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_s3_server(timeout_s: float = 30.0) -> tuple[subprocess.Popen, str]:
    """Start ``moto.server`` on a free local port; return the process and its endpoint URL."""
    port = free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            break
        except OSError:
            if process.poll() is not None or time.monotonic() > deadline:
                process.kill()
                raise RuntimeError(f"the moto S3 server did not start on port {port}") from None
            time.sleep(0.1)
    return process, f"http://127.0.0.1:{port}"


#: The standard AWS environment that points every client (pyarrow, polars, Ray workers) at the server.
def s3_environment(endpoint: str) -> dict[str, str]:
    return {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": endpoint,
        "AWS_EC2_METADATA_DISABLED": "true",
        "AWS_ALLOW_HTTP": "true",
    }


@dataclass(frozen=True)
class S3Server:
    """A running local S3 server with one bucket; :meth:`uri` gives a fresh ``s3://`` prefix."""

    endpoint: str
    bucket: str = BUCKET

    def uri(self, name: str) -> str:
        return f"s3://{self.bucket}/{uuid.uuid4().hex[:12]}/{name}"

    def keys(self, uri: str) -> list[str]:
        """Every key under ``uri`` (relative to it), sorted."""
        import pyarrow.fs as pafs

        filesystem, path = pafs.FileSystem.from_uri(uri)
        infos = filesystem.get_file_info(pafs.FileSelector(path, recursive=True, allow_not_found=True))
        return sorted(i.path[len(path) + 1 :] for i in infos if i.type == pafs.FileType.File)
