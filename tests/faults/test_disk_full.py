"""Issue 17, item 5: a full disk is a clear error that leaves no temporary files, and the same command
resumes once space is freed, giving the same files as a run that never hit the limit.

Needs a small ``tmpfs``: the test mounts one when it may (root in a container that allows mounts) and
skips with the reason otherwise.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from rmpdata.cli import main
from rmpdata.demo import write_womd_files


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture()
def small_disk(tmp_path):
    mount_point = tmp_path / "small"
    mount_point.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command: cannot make a small tmpfs to fill")
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mount_point)], capture_output=True, text=True
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root and mount permission): {result.stderr.strip()}")

    def resize(size: str) -> None:
        subprocess.run(["mount", "-o", f"remount,size={size}", str(mount_point)], check=True)

    try:
        yield mount_point, resize
    finally:
        subprocess.run(["umount", str(mount_point)], check=False)


def _leftovers(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if ".tmp-" in p.name)


def test_a_full_disk_is_a_clear_error_leaves_nothing_behind_and_the_rerun_resumes(
    small_disk, tmp_path, capsys
):
    disk, resize = small_disk
    inputs = write_womd_files(tmp_path / "womd", num_scenes=8, seed=5, scenes_per_file=2)
    reference = tmp_path / "reference"
    assert main(["convert", "womd", str(inputs), "-o", str(reference), "--quiet"]) == 0
    capsys.readouterr()

    out = disk / "ds"
    assert main(["convert", "womd", str(inputs), "-o", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "disk full while writing" in err and "bytes free" in err and "Traceback" not in err
    assert str(out) in err
    assert _leftovers(disk) == []  # a full disk is not kept full by hidden temporaries

    resize("64m")
    assert main(["convert", "womd", str(inputs), "-o", str(out), "--quiet"]) == 0
    assert _files(out) == _files(reference)

    # The split writer (atomic_write_bytes) on a disk that fills while it writes.
    used = sum(p.stat().st_size for p in disk.rglob("*") if p.is_file())
    resize(f"{used // 1024 + 256}k")
    split = disk / "split"
    assert main(["mask", str(out), "-o", str(split), "--preset", "rmp70", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "disk full while writing" in err and "Traceback" not in err
    assert _leftovers(disk) == []
    resize("64m")
    assert main(["mask", str(out), "-o", str(split), "--preset", "rmp70", "--quiet"]) == 0
    fresh = tmp_path / "split"
    assert main(["mask", str(reference), "-o", str(fresh), "--preset", "rmp70", "--quiet"]) == 0
    assert _files(split).keys() == _files(fresh).keys()
    assert {k: v for k, v in _files(split).items() if k != "manifest.json"} == {
        k: v for k, v in _files(fresh).items() if k != "manifest.json"
    }
