"""One job per (level, model): predict on the level's observed history, score against its ground truth.

A job's products live under ``OUT/levels/<model>/<level name>/``:

- ``predictions.parquet`` + ``predictions.json`` (the key it was made with), for predictors that compute
  predictions (external files are read where they are);
- ``scores.json``: the key and the full :func:`rmpdata.metrics.evaluate` result.

Each file is written atomically. A job whose ``scores.json`` holds the same key is not run again; one whose
predictions are there but not its scores (a run killed in between) only scores them. Jobs are independent,
so they run in any order on any number of worker processes and give the same files.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rmpdata.dataset import atomic_write_bytes, atomic_write_json
from rmpdata.engine.choice import EngineLike, executor_for_engine
from rmpdata.errors import InputError, RmpdataError
from rmpdata.metrics.evaluate import EvaluationOptions, evaluate
from rmpdata.metrics.predictions import write_predictions
from rmpdata.robustness.levels import PREDICTION_STRIDE, Level
from rmpdata.version import __version__

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Job:
    """Score one model on one level (sent to a worker process as it is)."""

    level: Level
    predictor: Any  # a robustness.predictors predictor (frozen dataclass)
    metric: str
    directory: Path  # OUT/levels/<model>/<level name>

    @property
    def stride(self) -> int:
        """Steps between predicted points for the job's metric (5 on WOMD: 2 Hz; 1 on Argoverse)."""
        return PREDICTION_STRIDE[self.metric]

    def prediction_key(self) -> dict[str, Any]:
        """What the predictions depend on: the split and the predictor (and the point spacing)."""
        fingerprint = (
            self.predictor.level_fingerprint(self.level.name)
            if hasattr(self.predictor, "level_fingerprint")
            else self.predictor.fingerprint()
        )
        return {
            "split_manifest_sha256": self.level.manifest_sha256,
            "predictor": fingerprint,
            "stride": self.stride,
            "rmpdata_version": __version__,
        }

    def score_key(self) -> dict[str, Any]:
        """What the scores depend on: the predictions and the metric."""
        return {**self.prediction_key(), "metric": self.metric}


@dataclass(frozen=True)
class JobResult:
    """What a job gave: its scores (``None`` if it failed), whether it ran, and a failure record."""

    family: str
    level_name: str
    model: str
    scores: dict[str, Any] | None
    predicted: bool  # predictions were computed in this run
    scored: bool  # scores were computed in this run
    failure: dict[str, Any] | None = None


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None  # absent or half-written by an older tool: recompute


def cached_scores(job: Job) -> dict[str, Any] | None:
    """The scores of an earlier run of this very job, or ``None``."""
    record = _read_json(job.directory / "scores.json")
    if record is not None and record.get("key") == job.score_key():
        return record["result"]
    return None


def run_job(job: Job) -> JobResult:
    """Predict (unless already there), score, write; an input problem becomes a failure record."""
    family, name, model = job.level.family, job.level.name, job.predictor.label
    scores = cached_scores(job)
    if scores is not None:
        return JobResult(family, name, model, scores, predicted=False, scored=False)
    predicted = False
    try:
        if job.predictor.produces_files:
            predictions = job.directory / "predictions.parquet"
            made = _read_json(job.directory / "predictions.json")
            if made is None or made.get("key") != job.prediction_key() or not predictions.is_file():
                table = job.predictor.predict(job.level.path, name, stride=job.stride)
                job.directory.mkdir(parents=True, exist_ok=True)
                write_predictions(table, predictions)
                atomic_write_json(job.directory / "predictions.json", {"key": job.prediction_key()})
                predicted = True
        else:
            predictions = job.predictor.predict(job.level.path, name, stride=job.stride)
        result = evaluate(predictions, job.level.path, job.metric, options=EvaluationOptions(progress=False))
    except (InputError, RmpdataError) as exc:
        record = exc.as_record() if isinstance(exc, InputError) else {}
        failure = {"family": family, "level": name, "model": model, **record, "message": str(exc)}
        return JobResult(family, name, model, None, predicted=predicted, scored=False, failure=failure)
    result = {k: v for k, v in result.items() if k not in ("predictions", "dataset")}  # paths vary by machine
    job.directory.mkdir(parents=True, exist_ok=True)
    # Keys in the metric's own order (not sorted), so that a cached result reads back exactly as it was.
    text = json.dumps({"key": job.score_key(), "result": result}, indent=1, allow_nan=True) + "\n"
    atomic_write_bytes(job.directory / "scores.json", text.encode())
    return JobResult(family, name, model, result, predicted=predicted, scored=True)


@contextmanager
def _thread_share(workers: int) -> Iterator[None]:
    """Give worker processes started inside their share of the cores for torch/BLAS.

    The variables are read when torch is first imported there; the caller's environment is restored
    afterwards.
    """
    if workers <= 1:  # this process: leave its threads alone
        yield
        return
    share = str(max(1, (os.cpu_count() or 1) // workers))
    saved = {v: os.environ.get(v) for v in _THREAD_VARIABLES}
    for variable in _THREAD_VARIABLES:
        os.environ.setdefault(variable, share)
    try:
        yield
    finally:
        for variable, value in saved.items():
            if value is None:
                os.environ.pop(variable, None)
            else:
                os.environ[variable] = value


_THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run_indexed(item: tuple[int, Job]) -> JobResult:
    return run_job(item[1])


def run_jobs(
    jobs: Sequence[Job],
    *,
    workers: int = 1,
    engine: EngineLike = None,
    on_done: Callable[[JobResult], None] | None = None,
) -> list[JobResult]:
    """Run every job (cached ones answer at once); results in ``jobs`` order.

    The jobs run on ``engine`` (local: ``workers`` processes; ray: a cluster).
    """
    results: dict[int, JobResult] = {}
    pending = []
    for i, job in enumerate(jobs):
        scores = cached_scores(job)
        if scores is None:
            pending.append(i)
            continue
        results[i] = JobResult(job.level.family, job.level.name, job.predictor.label, scores, False, False)
        if on_done:
            on_done(results[i])
    executor = executor_for_engine(engine, workers, len(pending))
    # Each worker process gets its share of the cores (set before it starts, read when torch loads).
    with _thread_share(executor.workers):
        for (i, _), result in executor.map_unordered(_run_indexed, [(i, jobs[i]) for i in pending]):
            results[i] = result
            if on_done:
                on_done(result)
    for result in results.values():
        if result.failure:
            log.error("%s", result.failure["message"])
    return [results[i] for i in range(len(jobs))]
