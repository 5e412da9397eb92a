"""What ``rmpdata robustness`` scores: a predictor turns one level's split into a predictions table.

Three kinds, behind one small contract (:class:`Predictor`):

- :class:`ConstantTurnRate` (``--baseline ctrv``): the physics baseline of :mod:`rmpdata.baselines`;
- :class:`TrainedRun` (``--model RUN``): a run directory of ``rmpdata train``, predicted with
  ``rmpdata.train.predict.predict_dataset`` (imported only when such a model is asked for, so the
  rest works without torch);
- :class:`ExternalPredictions` (``--predictions-dir DIR``): another team's predictions, one file per
  level named ``DIR/<level name>.parquet`` (``random_steps-0.3.parquet``, ``truncate-05.parquet``: the
  split directory names of the suite), scored exactly as ``rmpdata eval`` scores them.

Every predictor has a ``fingerprint``: what its predictions depend on (configuration, checkpoint bytes,
file bytes). A level is recomputed only when the fingerprint or the level's split changed.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import pyarrow as pa

from rmpdata.dataset import config_hash, sha256_file
from rmpdata.errors import RmpdataError

#: Model labels become directory names under ``OUT/levels/``.
_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
BASELINES = ("ctrv",)
#: Files of a run directory that do not change its predictions (logs written while it trains).
_RUN_IGNORED_SUFFIXES = (".jsonl", ".log", ".txt", ".md", ".png")


class Predictor(Protocol):
    """One model of a robustness run."""

    label: str
    kind: str

    @property
    def produces_files(self) -> bool:
        """True when the predictor computes predictions (they are kept under ``OUT/levels``)."""
        ...

    def prepare(self, level_names: list[str]) -> Predictor:
        """The predictor ready to run ``level_names``, its inputs checked and its fingerprint computed once.

        A problem with the inputs raises an :class:`RmpdataError` before any work starts.
        """
        ...

    def fingerprint(self) -> dict[str, Any]:
        """A JSON-able value that changes whenever the predictions could change."""
        ...

    def describe(self) -> str:
        """One line for the report: what the model is and where it came from."""
        ...

    def predict(self, split: Path, level_name: str, *, stride: int) -> pa.Table | Path:
        """Predictions for the targets of ``split`` (a predictions table, or the path of a file)."""
        ...


def check_label(label: str, what: str) -> str:
    """A model label usable as a directory name, or an :class:`RmpdataError` saying why not."""
    if not _LABEL.match(label):
        raise RmpdataError(
            f"{what}: model label {label!r} must be 1-64 letters, digits, '.', '_' or '-' "
            "(it names a directory); give one as LABEL=PATH"
        )
    return label


def split_label(spec: str) -> tuple[str | None, str]:
    """``LABEL=PATH`` -> ``(LABEL, PATH)``; a plain ``PATH`` -> ``(None, PATH)``."""
    if "=" in spec:
        label, _, path = spec.partition("=")
        if label and path and "/" not in label:
            return label, path
    return None, spec


@dataclass(frozen=True)
class ConstantTurnRate:
    """The constant-turn-rate baseline (:func:`rmpdata.baselines.predict_dataset`) on the observed history."""

    label: str = "ctrv"
    kind: str = "baseline"

    @property
    def produces_files(self) -> bool:
        """True: the baseline's predictions are computed and kept."""
        return True

    def prepare(self, level_names: list[str]) -> ConstantTurnRate:
        """The baseline itself (it needs no inputs)."""
        return self

    def fingerprint(self) -> dict[str, Any]:
        """The baseline's kind and its modes (speed scales, turn rates, probabilities)."""
        from rmpdata.baselines import ConstantTurnRateModes

        modes = ConstantTurnRateModes()
        return {
            "kind": self.kind,
            "name": "ctrv",
            "modes": [list(m) for m in modes.modes],
            "min_speed_for_direction": modes.min_speed_for_direction,
        }

    def describe(self) -> str:
        """One line for the report."""
        return "constant speed and turn rate from the last observed state, 6 modes (rmpdata.baselines)"

    def predict(self, split: Path, level_name: str, *, stride: int) -> pa.Table:
        """The baseline's predictions table on ``split`` (points every ``stride`` steps)."""
        from rmpdata.baselines import predict_dataset

        return predict_dataset(str(split), stride=stride)


@dataclass(frozen=True)
class TrainedRun:
    """A run directory of ``rmpdata train``, predicted with its ``checkpoint`` on ``device``."""

    label: str
    run_dir: Path
    checkpoint: str = "best"
    device: str = "cpu"
    batch_size: int = 64
    #: sha256 over the run's files, computed once by :meth:`prepare`.
    run_sha256: str | None = None
    kind: str = "model"

    @property
    def produces_files(self) -> bool:
        """True: the run's predictions are computed and kept."""
        return True

    def prepare(self, level_names: list[str]) -> TrainedRun:
        """The run with its digest (the trainer must be installed; a checkpoint path must exist)."""
        _trainer_predict()  # the trainer is installed, or a clear error now
        digest = _run_digest(self.run_dir)
        if self.checkpoint not in ("best", "last"):  # a checkpoint file, perhaps outside the run
            path = Path(self.checkpoint)
            if not path.is_file():
                raise RmpdataError(f"--checkpoint {self.checkpoint}: no such file (or give best or last)")
            digest = config_hash({"run": digest, "checkpoint": sha256_file(path)})
        return replace(self, run_sha256=digest)

    def fingerprint(self) -> dict[str, Any]:
        """The run's checkpoint and configuration bytes, the checkpoint choice and the device.

        The run's logs are excluded; the device counts because CPU and CUDA kernels may differ in the last
        bits.
        """
        return {
            "kind": self.kind,
            "run_sha256": self.run_sha256 or _run_digest(self.run_dir),
            "checkpoint": self.checkpoint,
            "device": self.device,
        }

    def describe(self) -> str:
        """One line for the report: the run, its checkpoint and device."""
        return f"trained run {self.run_dir} (checkpoint {self.checkpoint}, {self.device})"

    def predict(self, split: Path, level_name: str, *, stride: int) -> pa.Table:
        """The run's predictions table on ``split`` (the model's own point spacing; ``stride`` unused)."""
        predict_dataset = _trainer_predict()
        return predict_dataset(
            self.run_dir, split, checkpoint=self.checkpoint, device=self.device, batch_size=self.batch_size
        )


def _run_digest(run_dir: Path) -> str:
    digest = hashlib.sha256()
    for path in _run_files(run_dir):
        digest.update(str(path.relative_to(run_dir)).encode() + b"\0")
        digest.update(sha256_file(path).encode() + b"\0")
    return digest.hexdigest()


def _run_files(run_dir: Path) -> list[Path]:
    if not run_dir.is_dir():
        raise RmpdataError(f"--model {run_dir}: not a directory (give a run directory of 'rmpdata train')")
    files = sorted(
        p
        for p in run_dir.rglob("*")
        if p.is_file() and not p.name.startswith(".") and not p.name.endswith(_RUN_IGNORED_SUFFIXES)
    )
    if not files:
        raise RmpdataError(f"--model {run_dir}: the run directory holds no checkpoint or config")
    return files


def _trainer_predict() -> Any:
    try:
        from rmpdata.train.predict import predict_dataset
    except ImportError as exc:
        raise RmpdataError(
            f"--model needs the trainer (rmpdata.train, extra 'train': pip install 'rmpdata[train]'): {exc}"
        ) from None
    return predict_dataset


@dataclass(frozen=True)
class ExternalPredictions:
    """Predictions files of another team, ``directory/<level name>.parquet`` for every level."""

    label: str
    directory: Path
    #: sha256 of each level's file, filled by :meth:`prepare` (level name -> digest).
    file_hashes: tuple[tuple[str, str], ...] = ()
    kind: str = "external"

    @property
    def produces_files(self) -> bool:
        """False: the predictions are read from the team's files, nothing is computed."""
        return False

    def file_for(self, level_name: str) -> Path:
        """The predictions file of a level: ``directory/<level name>.parquet``."""
        return self.directory / f"{level_name}.parquet"

    def prepare(self, level_names: list[str]) -> ExternalPredictions:
        """The same predictor with the hash of every level's file; an error naming every missing file."""
        if not self.directory.is_dir():
            raise RmpdataError(f"--predictions-dir {self.directory}: not a directory")
        missing = [name for name in level_names if not self.file_for(name).is_file()]
        if missing:
            shown = ", ".join(f"{name}.parquet" for name in missing[:6]) + (
                " ..." if len(missing) > 6 else ""
            )
            raise RmpdataError(
                f"--predictions-dir {self.directory}: no predictions for {len(missing)} level(s): {shown} "
                "(one file per level, named after the suite's split directories)"
            )
        hashes = tuple((name, sha256_file(self.file_for(name))) for name in level_names)
        return ExternalPredictions(self.label, self.directory, hashes, self.kind)

    def fingerprint(self) -> dict[str, Any]:
        """The kind and a hash over every level's file hash."""
        return {"kind": self.kind, "files": config_hash(dict(self.file_hashes))}

    def level_fingerprint(self, level_name: str) -> dict[str, Any]:
        """Only the file of that level matters to that level's scores."""
        digest = dict(self.file_hashes).get(level_name)
        return {"kind": self.kind, "file_sha256": digest}

    def describe(self) -> str:
        """One line for the report: where the files are."""
        return f"predictions files in {self.directory} (one per level)"

    def predict(self, split: Path, level_name: str, *, stride: int) -> Path:
        """The level's predictions file (read by the scorer; ``split`` and ``stride`` unused)."""
        return self.file_for(level_name)


def unique_labels(predictors: list[Any]) -> None:
    """Refuse two models with one label (their results would share a directory)."""
    seen: dict[str, str] = {}
    for predictor in predictors:
        if predictor.label in seen:
            raise RmpdataError(
                f"two models are labelled {predictor.label!r} ({seen[predictor.label]} and "
                f"{predictor.describe()}); name them with LABEL=PATH"
            )
        seen[predictor.label] = predictor.describe()


def make_predictors(
    *,
    models: Sequence[str] = (),
    baselines: Sequence[str] = (),
    predictions_dirs: Sequence[str] = (),
    checkpoint: str = "best",
    device: str = "cpu",
    batch_size: int = 64,
) -> list[Any]:
    """Predictors from command-line specs (``PATH`` or ``LABEL=PATH``).

    Trained runs, then baselines, then external predictions, each in the order given.
    """
    out: list[Any] = []
    for spec in models:
        label, path = split_label(spec)
        run = Path(path)
        out.append(
            TrainedRun(
                check_label(label or run.resolve().name, f"--model {spec}"),
                run,
                checkpoint=checkpoint,
                device=device,
                batch_size=batch_size,
            )
        )
    for name in baselines:
        if name not in BASELINES:
            raise RmpdataError(f"--baseline {name!r}: unknown; baselines are {', '.join(BASELINES)}")
        out.append(ConstantTurnRate(label=name))
    for spec in predictions_dirs:
        label, path = split_label(spec)
        directory = Path(path)
        out.append(
            ExternalPredictions(
                check_label(label or directory.resolve().name, f"--predictions-dir {spec}"), directory
            )
        )
    if not out:
        raise RmpdataError("nothing to score: give --model RUN, --baseline ctrv or --predictions-dir DIR")
    unique_labels(out)
    return out
