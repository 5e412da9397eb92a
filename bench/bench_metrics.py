"""Benchmark: Waymo metrics on a Waymo-validation-sized synthetic set, against a per-trajectory loop.

Workload: 44,097 synthetic scenarios (the WOMD validation count), 16-96 tracks each (all are overlap
obstacles), 1-8 predicted objects each, 6 modes of 16 points. Generated batch by batch (not timed).

Measured, in one run, on one core (``POLARS_MAX_THREADS=1``, BLAS threads 1):

1. ``vectorised``: :func:`rmpdata.metrics.waymo.score_samples` + accumulation + final metrics for the
   whole set (every metric of every (type, step), both mAP variants) - the goal is < 30 s;
2. ``loop``: :func:`rmpdata.testing.metric_oracle.reference_waymo_metrics`, the same definitions with a
   Python loop per object, mode, step and obstacle, on a subset, scaled to the whole set per scenario;
   the goal is >= 50x. The subset's results of both are compared;
3. ``from files``: ``evaluate()`` from a predictions Parquet and a dataset directory (reading,
   validation, ground-truth extraction, scoring) on a smaller set, scaled per scenario (reported).

Usage: ``python bench/bench_metrics.py [--quick] [--scenarios N] [--loop-scenarios N]``.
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


def run_from_files(num_scenarios: int) -> tuple[float, float]:
    """``evaluate()`` from files on a small set: (wall s, CPU s) of reading + validation + scoring."""
    scenes = synthetic_scenes(num_scenarios, 99)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        writer = DatasetWriter(root / "ds", source="synthetic", stage="bench", config={})
        writer.write_part("part-00000", scenes_to_tables(scenes))
        writer.finalize()
        xy, conf = synthetic_predictions(scenes, 100)
        sid, tid = scene_track_keys(scenes)
        write_predictions(predictions_table(sid, tid, xy, conf), root / "pred.parquet")
        t0, c0 = time.perf_counter(), time.process_time()
        evaluate(root / "pred.parquet", root / "ds", "waymo")
        return time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smaller set (runs in well under 30 s)")
    parser.add_argument("--scenarios", type=int, default=None, help="scenarios of the vectorised run")
    parser.add_argument("--loop-scenarios", type=int, default=None, help="scenarios of the loop subset")
    args = parser.parse_args()
    full = args.scenarios or (3000 if args.quick else WOMD_VALIDATION_SCENARIOS)
    loop_n = args.loop_scenarios or (20 if args.quick else 200)
    files_n = 100 if args.quick else 500
    config = WaymoMetricsConfig()
    print(
        f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, one core"
    )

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

    files_s, files_cpu = run_from_files(files_n)
    print(
        f"from files (evaluate(): Parquet predictions + dataset directory, all 91 steps): {files_n} scenarios in "
        f"{files_s:.2f} s wall, {files_cpu:.2f} s CPU -> {files_s / files_n * WOMD_VALIDATION_SCENARIOS:.0f} s wall, "
        f"{files_cpu / files_n * WOMD_VALIDATION_SCENARIOS:.0f} s CPU for {WOMD_VALIDATION_SCENARIOS} scenarios (scaled)"
    )


if __name__ == "__main__":
    main()
