"""Benchmark: the robustness suite evaluation of 3 models x 10 levels x the 393 real AV1 sequences.

Goal (issue "robustness curves"): the evaluation (not the training) of 3 models x 10 levels x 393
sequences in under 2 minutes on 2 cores.

One run builds, from ``../shared/data/av1`` (converted into a scratch folder), a random-steps suite
(0, 0.3, 0.5, 0.7, 0.9) and a truncation suite (20, 10, 5, 2, 1 kept steps), three models, and measures:

- *by hand*: what a user would otherwise run, level by level and model by model, in one process:
  ``rmpdata.baselines.predict_dataset`` / read the external file, write the predictions, ``evaluate``
  (the figure ``rmpdata eval`` prints); with ``--cli`` also the same through one ``rmpdata eval``
  process per (level, model), as a user typing commands would;
- ``rmpdata robustness`` (table, curves, report) with ``--workers 1`` and ``--workers 2``;
- the re-run of the same command (everything is already there: nothing is recomputed).

The three models are the CTRV baseline (predicted at every level) and two external prediction sets
(``--predictions-dir``: other-mode CTRV variants written per level beforehand, untimed), unless trained
runs are given with ``--model LABEL=RUN`` (then they replace the external sets).

    python bench/bench_robustness.py            # ~1-2 minutes
    python bench/bench_robustness.py --cli      # also one 'rmpdata eval' process per job (~1 minute more)
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AV1 = Path(os.environ.get("RMPDATA_SHARED_DATA", ROOT.parent / "shared" / "data")) / "av1"
RANDOM_STEPS = "0,0.3,0.5,0.7,0.9"
TRUNCATE = "20,10,5,2,1"


def _prepare(work: Path) -> tuple[list[Path], dict[str, Path]]:
    from rmpdata.baselines import ConstantTurnRateModes, predict_dataset
    from rmpdata.converters import convert
    from rmpdata.masking import make_suite
    from rmpdata.metrics.predictions import write_predictions

    data = work / "av1"
    convert("av1", [str(AV1)], str(data), progress=False)
    suites = []
    for family, levels in (("random_steps", RANDOM_STEPS), ("truncate", TRUNCATE)):
        suites.append(
            make_suite(data, work / family, family=family, levels=levels, seed=0, progress=False).path
        )
    variants = {
        "ctrv-slow": ConstantTurnRateModes(
            modes=tuple((0.8 * s, w, p) for s, w, p in ConstantTurnRateModes().modes)
        ),
        "ctrv-wide": ConstantTurnRateModes(
            modes=tuple((s, 2.0 * w, p) for s, w, p in ConstantTurnRateModes().modes)
        ),
    }
    external = {}
    for name, modes in variants.items():
        folder = work / "external" / name
        folder.mkdir(parents=True)
        for suite in suites:
            for split in sorted(p for p in suite.iterdir() if (p / "manifest.json").is_file()):
                write_predictions(
                    predict_dataset(split, stride=1, config=modes), folder / f"{split.name}.parquet"
                )
        external[name] = folder
    return suites, external


def _levels(suites: list[Path]) -> list[Path]:
    return [p for s in suites for p in sorted(s.iterdir()) if (p / "manifest.json").is_file()]


def _by_hand(suites: list[Path], external: dict[str, Path], runs: dict[str, Path], work: Path) -> float:
    from rmpdata.baselines import predict_dataset
    from rmpdata.metrics.evaluate import EvaluationOptions, evaluate
    from rmpdata.metrics.predictions import write_predictions

    out = work / "by-hand"
    out.mkdir()
    started = time.perf_counter()
    for split in _levels(suites):
        options = EvaluationOptions(progress=False)
        path = out / f"ctrv-{split.name}.parquet"
        write_predictions(predict_dataset(split, stride=1), path)
        evaluate(path, split, "av1", options=options)
        for label, run in runs.items():
            from rmpdata.train.predict import predict_dataset as predict_run

            path = out / f"{label}-{split.name}.parquet"
            write_predictions(predict_run(run, split), path)
            evaluate(path, split, "av1", options=options)
        for folder in external.values():
            evaluate(folder / f"{split.name}.parquet", split, "av1", options=options)
    return time.perf_counter() - started


def _cli_by_hand(suites: list[Path], external: dict[str, Path], work: Path) -> float:
    """One ``rmpdata eval`` process per (level, model) (ctrv predictions from the by-hand pass)."""
    started = time.perf_counter()
    for split in _levels(suites):
        files = [work / "by-hand" / f"ctrv-{split.name}.parquet"]
        files += [folder / f"{split.name}.parquet" for folder in external.values()]
        for path in files:
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "rmpdata.cli",
                    "eval",
                    "--predictions",
                    str(path),
                    "--dataset",
                    str(split),
                ]
                + ["--metric", "av1", "--quiet"],
                check=True,
                capture_output=True,
            )
    return time.perf_counter() - started


def _robustness(
    suites: list[Path], external: dict[str, Path], runs: dict[str, Path], out: Path, workers: int
) -> float:
    command = [sys.executable, "-m", "rmpdata.cli", "robustness", *map(str, suites), "-o", str(out)]
    command += ["--baseline", "ctrv", "--workers", str(workers), "--quiet"]
    for label, run in runs.items():
        command += ["--model", f"{label}={run}"]
    for label, folder in external.items():
        command += ["--predictions-dir", f"{label}={folder}"]
    started = time.perf_counter()
    cpu = _children_cpu()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - started, _children_cpu() - cpu


def _children_cpu() -> float:
    """CPU seconds of finished child processes (the command and its worker processes, which it waits for)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="LABEL=RUN",
        help="trained runs (replace the external sets)",
    )
    parser.add_argument("--cli", action="store_true", help="also one 'rmpdata eval' process per job")
    parser.add_argument("--keep", type=Path, help="work in this folder and keep it")
    args = parser.parse_args()
    if not AV1.is_dir():
        sys.exit(f"the AV1 sample is not at {AV1}")
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench-robustness-"))
    if work.exists() and any(work.iterdir()):
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    try:
        suites, external = _prepare(work)
        runs = dict(spec.split("=", 1) for spec in args.model)
        runs = {label: Path(path) for label, path in runs.items()}
        if runs:
            external = dict(list(external.items())[: max(0, 2 - len(runs))])
        models = 1 + len(runs) + len(external)
        levels = len(_levels(suites))
        print(
            f"{models} models x {levels} levels x 393 AV1 sequences; {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"
        )
        cpu = time.process_time()
        hand = _by_hand(suites, external, runs, work)
        cpu = time.process_time() - cpu
        print(f"by hand (predict + write + evaluate, one process):  {hand:6.1f} s  (CPU {cpu:.1f} s)")
        if args.cli:
            cli = _cli_by_hand(suites, external, work)
            print(f"by hand, one 'rmpdata eval' process per job:      {cli:6.1f} s")
        one, one_cpu = _robustness(suites, external, runs, work / "out-1", 1)
        print(
            f"rmpdata robustness --workers 1:                    {one:6.1f} s  ({one / hand:.2f}x by hand; CPU {one_cpu:.1f} s)"
        )
        two, two_cpu = _robustness(suites, external, runs, work / "out-2", 2)
        print(
            f"rmpdata robustness --workers 2:                    {two:6.1f} s  ({two / hand:.2f}x by hand; CPU {two_cpu:.1f} s)"
        )
        again, again_cpu = _robustness(suites, external, runs, work / "out-2", 2)
        print(f"re-run (nothing recomputed):                       {again:6.1f} s  (CPU {again_cpu:.1f} s)")
        goal = min(one, two)
        print(
            f"goal: < 120 s for the suite evaluation -> {goal:.1f} s wall ({'met' if goal < 120 else 'NOT met'}); "
            f"CPU {two_cpu:.1f} s = {two_cpu / 2:.1f} s on 2 idle cores"
        )
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
