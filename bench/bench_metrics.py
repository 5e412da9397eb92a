"""Benchmark: Waymo metrics on a Waymo-validation-sized synthetic set, against a per-trajectory loop.

Workload: 44,097 synthetic scenarios (the WOMD validation count), 16-96 tracks each (all are overlap
obstacles), 1-8 predicted objects each, 6 modes of 16 points. Generated batch by batch (not timed).

Measured, in one run, on one core (``POLARS_MAX_THREADS=1``, BLAS threads 1):

1. ``vectorised``: :func:`rmpdata.metrics.waymo.score_samples` + accumulation + final metrics for the
   whole set (every metric of every (type, step), both mAP variants) - the goal is < 30 s;
2. ``loop``: :func:`rmpdata.testing.metric_oracle.reference_waymo_metrics`, the same definitions with a
   Python loop per object, mode, step and obstacle, on a subset, scaled to the whole set per scenario;
   the goal is >= 50x. The subset's results of both are compared;
3. ``from files``: the whole ``rmpdata eval`` path, ``evaluate()`` from a predictions Parquet and a dataset
   directory of 300-scenario parts (reading, validation, ground-truth extraction, scoring, the JSON result)
   on 3,000 scenarios, scaled per scenario to the whole set - the goal is < 30 s on one core (writing
   44,097 WOMD-sized scenes, ~225 M agent rows, does not fit this sandbox's disk and time).

Usage: ``python bench/bench_metrics.py [--quick] [--scenarios N] [--loop-scenarios N] [--files-scenarios N]
[--files-only]``.
"""

from __future__ import annotations

import os

# One core: set before numpy/polars start their thread pools.
for _var in ("POLARS_MAX_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from rmpdata.dataset import DatasetWriter  # noqa: E402
from rmpdata.metrics.evaluate import evaluate  # noqa: E402
from rmpdata.metrics.predictions import predictions_table, write_predictions  # noqa: E402
from rmpdata.metrics.waymo import WaymoAccumulator, WaymoMetricsConfig, score_samples  # noqa: E402
from rmpdata.testing.metric_inputs import (  # noqa: E402
    scene_track_keys,
    scenes_to_tables,
    synthetic_predictions,
    synthetic_scenes,
    synthetic_waymo_batch,
)
from rmpdata.testing.metric_oracle import reference_waymo_metrics  # noqa: E402

WOMD_VALIDATION_SCENARIOS = 44_097
BATCH = 1000
#: Scenarios per dataset part in the from-files run (the WOMD validation set: 150 shards, ~294 each).
FILES_PER_PART = 300


def run_vectorised(
    num_scenarios: int, config: WaymoMetricsConfig
) -> tuple[float, float, float, int, int, dict]:
    """Score the whole set batch by batch: (scoring wall s, scoring CPU s, generation s, objects, tracks, result)."""
    accumulator = WaymoAccumulator(config)
    scoring = generation = cpu = 0.0
    objects = tracks = 0
    for b, start in enumerate(range(0, num_scenarios, BATCH)):
        n = min(BATCH, num_scenarios - start)
        t0 = time.perf_counter()
        gt, preds = synthetic_waymo_batch(n, 1000 + b, config)
        t1, c1 = time.perf_counter(), time.process_time()
        accumulator.add(score_samples(gt, preds, config))
        t2, c2 = time.perf_counter(), time.process_time()
        generation += t1 - t0
        scoring += t2 - t1
        cpu += c2 - c1
        objects += preds.num_samples
        tracks += gt.num_tracks
    t0, c0 = time.perf_counter(), time.process_time()
    result = accumulator.result().to_dict()
    scoring += time.perf_counter() - t0
    cpu += time.process_time() - c0
    return scoring, cpu, generation, objects, tracks, result


def run_loop_subset(num_scenarios: int, config: WaymoMetricsConfig) -> tuple[float, float, float, float]:
    """Loop baseline and vectorised on the same subset: (loop wall s, loop CPU s, vectorised s, max difference)."""
    gt, preds = synthetic_waymo_batch(num_scenarios, 7, config)
    t0, c0 = time.perf_counter(), time.process_time()
    expected = reference_waymo_metrics(gt, preds, config)
    loop_s, loop_cpu = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    accumulator = WaymoAccumulator(config)
    accumulator.add(score_samples(gt, preds, config))
    got = accumulator.result().to_dict()["breakdowns"]
    vec_s = time.perf_counter() - t0
    diff = max(abs(got[k][name] - v) for k, row in expected.items() for name, v in row.items())
    return loop_s, loop_cpu, vec_s, diff


def run_from_files(
    num_scenarios: int, per_part: int = FILES_PER_PART, repeats: int = 3
) -> tuple[float, float, int]:
    """The whole ``rmpdata eval`` path from files: (wall s, CPU s, parts) of ``evaluate()`` + the JSON.

    The dataset is written in parts of ``per_part`` scenarios (the WOMD validation shards hold ~294 each),
    the predictions as one Parquet file; reading, validation, ground truth, scoring and the JSON result
    are timed (imports are warm: the command's start-up is measured by bench_startup.py); the best of
    ``repeats`` runs is reported.
    """
    import json

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        writer = DatasetWriter(root / "ds", source="synthetic", stage="bench", config={})
        keys: list[tuple] = []
        parts = 0
        for k, start in enumerate(range(0, num_scenarios, per_part)):
            scenes = synthetic_scenes(min(per_part, num_scenarios - start), 99 + k)
            writer.write_part(f"part-{k:05d}", scenes_to_tables(scenes, prefix=f"p{k}s"))
            xy, conf = synthetic_predictions(scenes, 100 + k)
            sid, tid = scene_track_keys(scenes, prefix=f"p{k}s")
            keys.append((sid, tid, xy, conf))
            parts += 1
        writer.finalize()
        sid = np.concatenate([k[0] for k in keys])
        tid = np.concatenate([k[1] for k in keys])
        xy = np.concatenate([k[2] for k in keys])
        conf = np.concatenate([k[3] for k in keys])
        write_predictions(predictions_table(sid, tid, xy, conf), root / "pred.parquet")
        best_wall = best_cpu = float("inf")
        for _ in range(repeats):  # the best of a few runs: other jobs share this machine
            t0, c0 = time.perf_counter(), time.process_time()
            result = evaluate(root / "pred.parquet", root / "ds", "waymo")
            (root / "result.json").write_text(json.dumps(result, indent=2, allow_nan=True))
            best_wall = min(best_wall, time.perf_counter() - t0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        return best_wall, best_cpu, parts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smaller set (runs in well under 30 s)")
    parser.add_argument("--scenarios", type=int, default=None, help="scenarios of the vectorised run")
    parser.add_argument("--loop-scenarios", type=int, default=None, help="scenarios of the loop subset")
    parser.add_argument(
        "--files-scenarios", type=int, default=None, help="scenarios of the from-files run (default 3000)"
    )
    parser.add_argument("--files-only", action="store_true", help="only the from-files run")
    args = parser.parse_args()
    full = args.scenarios or (3000 if args.quick else WOMD_VALIDATION_SCENARIOS)
    loop_n = args.loop_scenarios or (20 if args.quick else 200)
    files_n = args.files_scenarios or (600 if args.quick else 3000)
    config = WaymoMetricsConfig()
    print(
        f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, one core"
    )
    if args.files_only:
        report_from_files(files_n, None)
        return

    scoring, cpu, generation, objects, tracks, result = run_vectorised(full, config)
    print(
        f"vectorised: {full} scenarios, {objects} predicted objects x 6 modes, {tracks} tracks: "
        f"{scoring:.2f} s wall, {cpu:.2f} s CPU ({full / scoring:,.0f} scenarios/s; generation {generation:.1f} s, "
        "not timed)"
    )
    averages = result["averages"]
    print("  averages: " + ", ".join(f"{k} {v:.4f}" for k, v in averages.items()))

    loop_s, loop_cpu, vec_s, diff = run_loop_subset(loop_n, config)
    per_scenario_loop = loop_s / loop_n
    print(
        f"loop baseline: {loop_n} scenarios in {loop_s:.2f} s wall, {loop_cpu:.2f} s CPU "
        f"({per_scenario_loop * 1e3:.1f} ms/scenario) -> {per_scenario_loop * WOMD_VALIDATION_SCENARIOS / 60:.1f} min "
        f"for {WOMD_VALIDATION_SCENARIOS} scenarios"
    )
    print(f"  same subset vectorised: {vec_s:.3f} s; largest difference of any metric: {diff:.2e}")
    print(
        f"speed-up vs loop (per scenario): {per_scenario_loop / (scoring / full):,.0f}x wall, "
        f"{(loop_cpu / loop_n) / (cpu / full):,.0f}x CPU (goal >= 50x)"
    )
    scaled = "" if full == WOMD_VALIDATION_SCENARIOS else " (scaled)"
    print(
        f"whole validation-sized set: {scoring / full * WOMD_VALIDATION_SCENARIOS:.1f} s wall, "
        f"{cpu / full * WOMD_VALIDATION_SCENARIOS:.1f} s CPU (goal < 30 s){scaled}"
    )

    report_from_files(files_n, cpu / full)


def report_from_files(files_n: int, arrays_cpu_per_scenario: float | None) -> None:
    files_s, files_cpu, parts = run_from_files(files_n)
    whole_wall = files_s / files_n * WOMD_VALIDATION_SCENARIOS
    whole_cpu = files_cpu / files_n * WOMD_VALIDATION_SCENARIOS
    print(
        f"from files (the whole eval: Parquet predictions + dataset directory of {parts} parts, all 91 steps, "
        f"to the JSON result; best of 3): {files_n} scenarios in {files_s:.2f} s wall, {files_cpu:.2f} s CPU "
        f"({files_cpu / files_n * 1e3:.2f} ms/scenario) -> {whole_wall:.1f} s wall, {whole_cpu:.1f} s CPU for "
        f"{WOMD_VALIDATION_SCENARIOS} scenarios (scaled; goal < 30 s)"
    )
    if arrays_cpu_per_scenario:
        print(
            f"  from files / from arrays (CPU per scenario): {files_cpu / files_n / arrays_cpu_per_scenario:.1f}x"
        )


if __name__ == "__main__":
    main()
