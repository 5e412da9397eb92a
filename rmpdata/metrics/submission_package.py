"""The Waymo leaderboard upload: sharded ``MotionChallengeSubmission`` files and the ``.tar.gz`` of them.

The Waymo Open Dataset motion and interaction challenges take a ``.tar.gz`` of a folder of serialized
``MotionChallengeSubmission`` files, each holding some scenarios and the same header (account, method,
authors, affiliation, description, the lidar / camera / public-model fields, model size).
:func:`write_waymo_package` writes the shards into a folder beside the archive and the archive itself, both
atomically, and byte-identically on every run (sorted members, zero times and owners in the tar and gzip
headers). The account name and the method name are required: the server rejects a submission without them.
"""

from __future__ import annotations

import gzip
import io
import os
import shutil
import tarfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from rmpdata.dataset import atomic_write_bytes
from rmpdata.errors import InputError, RmpdataError
from rmpdata.metrics.predictions import PredictionSet, as_prediction_set

SHARD_STEM = "motion_submission.binproto"
#: Scenarios per shard by default: the validation and test sets (44,097 / 44,920) give 9 shards of ~5,000.
DEFAULT_SCENARIOS_PER_SHARD = 5000


@dataclass(frozen=True)
class WaymoPackage:
    """What :func:`write_waymo_package` wrote: the archive, its shard files, and how many scenarios."""

    archive: Path
    shards: list[Path]
    num_scenarios: int
    archive_bytes: int


def package_paths(out: Path | str) -> tuple[Path, Path]:
    """``(archive, shard folder)`` for ``-o out``: ``name.tar.gz`` and the folder ``name`` beside it."""
    out = Path(out)
    if not out.name.endswith(".tar.gz") or out.name == ".tar.gz":
        raise RmpdataError(f"{out}: the Waymo upload is a .tar.gz; name it like {out.name}.tar.gz")
    return out, out.with_name(out.name[: -len(".tar.gz")])


def check_header(account_name: str, unique_method_name: str) -> None:
    """Refuse a submission without the fields the leaderboard requires."""
    missing = [
        flag
        for flag, value in (("--account-name", account_name), ("--method-name", unique_method_name))
        if not value.strip()
    ]
    if missing:
        raise RmpdataError(
            f"a Waymo submission needs {' and '.join(missing)} (the registered account e-mail and a unique method "
            "name); the leaderboard rejects it without them"
        )


def _scenario_chunks(table: pa.Table, scenarios_per_shard: int) -> list[pa.Table]:
    ids = sorted(set(table.column("scenario_id").to_pylist()))
    chunks = []
    for start in range(0, len(ids), scenarios_per_shard):
        keep = pa.array(ids[start : start + scenarios_per_shard], pa.string())
        chunks.append(table.filter(pc.is_in(table.column("scenario_id"), value_set=keep)))
    return chunks


def _deterministic_tar_gz(folder: Path, files: Sequence[Path]) -> bytes:
    raw = io.BytesIO()
    with gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as zipped:
        with tarfile.open(fileobj=zipped, mode="w", format=tarfile.PAX_FORMAT) as archive:
            for path in sorted(files):
                info = tarfile.TarInfo(f"{folder.name}/{path.name}")
                info.size = path.stat().st_size
                info.mtime, info.mode, info.uid, info.gid, info.uname, info.gname = 0, 0o644, 0, 0, "", ""
                with open(path, "rb") as handle:
                    archive.addfile(info, handle)
    return raw.getvalue()


def write_waymo_package(
    predictions: PredictionSet | Path | str | pa.Table,
    out: Path | str,
    *,
    account_name: str,
    unique_method_name: str,
    scenarios_per_shard: int = DEFAULT_SCENARIOS_PER_SHARD,
    **fields: object,
) -> WaymoPackage:
    """Write the shards of a Waymo submission and the ``.tar.gz`` the leaderboard takes.

    Args:
        predictions: a predictions table or Parquet path (16 points at 2 Hz or 80 at 10 Hz per mode).
        out: the archive, ``NAME.tar.gz``; the shards go into the folder ``NAME`` beside it, named
            ``motion_submission.binproto-00000-of-00009`` and so on.
        account_name: the e-mail registered with waymo.com/open (required, see :func:`check_header`).
        unique_method_name: the method's name on the leaderboard (required).
        scenarios_per_shard: scenarios in each shard file.
        fields: the other header fields of :func:`rmpdata.metrics.submission.waymo_submission` (authors,
            affiliation, description, method_link, uses_lidar_data, uses_camera_data,
            uses_public_model_pretraining, public_model_names, num_model_parameters, interactive).

    Raises:
        RmpdataError without the account or method name, or for an output that is not a ``.tar.gz``.
    """
    from rmpdata.metrics.submission import write_waymo_submission

    check_header(account_name, unique_method_name)
    if scenarios_per_shard < 1:
        raise ValueError("scenarios_per_shard must be at least 1")
    archive, folder = package_paths(out)
    if folder.exists() and not folder.is_dir():
        raise RmpdataError(f"{folder}: exists and is not a folder (the shards are written there)")
    if folder.is_dir() and any(not p.name.startswith(SHARD_STEM) for p in folder.iterdir()):
        raise RmpdataError(f"{folder}: holds files that are not submission shards; choose another -o")
    table = as_prediction_set(predictions).to_table()
    if table.num_rows == 0:
        raise InputError(
            "no predictions to submit",
            file=str(predictions) if isinstance(predictions, (str, Path)) else None,
        )
    chunks = _scenario_chunks(table, scenarios_per_shard)
    staging = folder.with_name(f".{folder.name}.tmp-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        for k, chunk in enumerate(chunks):
            name = f"{SHARD_STEM}-{k:05d}-of-{len(chunks):05d}"
            write_waymo_submission(
                chunk,
                staging / name,
                account_name=account_name,
                unique_method_name=unique_method_name,
                **fields,
            )
        shards = sorted(staging.iterdir())
        atomic_write_bytes(archive, _deterministic_tar_gz(folder, shards))
        if folder.is_dir():
            shutil.rmtree(folder)
        os.replace(staging, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return WaymoPackage(
        archive=archive,
        shards=sorted(folder.iterdir()),
        num_scenarios=sum(len(set(c.column("scenario_id").to_pylist())) for c in chunks),
        archive_bytes=archive.stat().st_size,
    )
