"""The same WOMD conversion on the local engine (1 and 2 worker processes) and on Ray (1 and 2 CPUs).

Input: the real WOMD sample scenario (``../shared/data/womd``) repeated into ``--shards`` TFRecord files of
``--records`` records each (one output part per file, as for the real dataset's 1,000 training shards).

For each engine it runs ``rmpdata.converters.convert("womd", ...)`` into a fresh directory and reports the
wall time of the stage, best of ``--rounds`` interleaved rounds (the machine is shared, so the least
disturbed run is the figure):

- ``local x1`` and ``local x2``: this machine's executor, in this process and with a pool of 2 spawned
  worker processes (the pool's start-up is part of every run, as it is of every command; it is also
  measured apart, as a pool of 2 whose tasks only import the converter, so that the steady-state
  ``local x2`` figure can be compared with Ray's warm workers);
- ``ray x1`` and ``ray x2``: a local Ray cluster of 1 and 2 CPUs, started once per configuration in a child
  process; its fixed start-up cost (``ray.init`` plus the first task on every CPU, which starts and warms
  the worker processes) is measured apart and reported, and the conversions run on warm workers.

Goals (issue "scale out"): Ray at 2 CPUs >= 1.7x its own 1-CPU figure, and within 15% of the local
2-worker run on the same machine. It checks that every run wrote byte-identical parts, and prints the
per-core throughput and what it implies for the full WOMD training set (about 487k scenarios) on a
16-node, 16-core cluster.

Usage: python bench/bench_engine.py [--quick] [--shards 8] [--records 24] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO.parent / "shared" / "data" / "womd" / "motion_data_one_scenario.tfrecord"
sys.path.insert(0, str(REPO))

from rmpdata.converters import convert  # noqa: E402
from rmpdata.converters.womd import tfrecord  # noqa: E402

#: The full WOMD training set (scenario format, v1.2): 1,000 shards, about 487k scenarios.
WOMD_TRAINING_SCENARIOS = 487_000
CLUSTER_NODES, CLUSTER_CORES = 16, 16


def make_shards(out_dir: Path, shards: int, records: int) -> list[Path]:
    """``shards`` TFRecord files, each the real sample scenario ``records`` times."""
    (record,) = tfrecord.read_records(SAMPLE)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for k in range(shards):
        path = out_dir / f"training.tfrecord-{k:05d}-of-{shards:05d}"
        tfrecord.write_records(path, [record.data] * records)
        files.append(path)
    return files


def part_digests(out: Path) -> list[tuple[str, str]]:
    """``(file, sha256)`` of every part file: what must be identical across engines."""
    manifest = json.loads((out / "manifest.json").read_text())
    return sorted((f["path"], f["sha256"]) for r in manifest["parts"] for f in r["files"].values())


def _import_converter(_: int) -> int:
    import rmpdata.converters.womd.convert  # noqa: F401  (what a conversion task imports first)

    time.sleep(0.5)  # hold the worker, so that the second task goes to the second process
    return 0


def local_pool_startup() -> float:
    """Seconds until a fresh pool of 2 spawned processes has run one importing task on each."""
    from rmpdata.engine.executor import ProcessExecutor

    started = time.perf_counter()
    list(ProcessExecutor(2).map_unordered(_import_converter, range(2)))
    return time.perf_counter() - started - 0.5


def run_once(files: list[Path], out: Path, workers: int, engine: str) -> float:
    started = time.perf_counter()
    summary = convert(
        "womd",
        [str(f) for f in files],
        str(out),
        workers=workers,
        engine=engine,
        progress=False,
        overwrite=True,
    )
    seconds = time.perf_counter() - started
    if not summary.ok:
        raise SystemExit(f"bench_engine: the conversion failed: {summary.failures}")
    return seconds


def ray_child(files: list[Path], work: Path, cpus: int, rounds: int) -> dict:
    """In a child process: start a Ray cluster of ``cpus`` CPUs, time its start-up, then the rounds."""
    import ray

    started = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False, logging_level="WARNING")
    init_s = time.perf_counter() - started

    @ray.remote(num_cpus=1)
    def warm() -> int:
        import rmpdata.converters.womd.convert  # noqa: F401  (what a conversion task imports first)

        time.sleep(0.5)  # hold the CPU, so that the next task starts another worker
        return 0

    ray.get([warm.remote() for _ in range(cpus)])
    startup_s = time.perf_counter() - started
    times = [run_once(files, work / f"ray{cpus}-{k}", cpus, "ray") for k in range(rounds)]
    ray.shutdown()
    return {"init_s": init_s, "startup_s": startup_s, "times": times, "out": str(work / f"ray{cpus}-0")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small input, one round (a smoke run)")
    parser.add_argument("--shards", type=int, default=8)
    parser.add_argument("--records", type=int, default=24, help="records per shard (default 24)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--work", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.quick:
        args.shards, args.records, args.rounds = 4, 4, 1

    if args.child:  # one Ray configuration, in its own process (a fresh cluster each)
        work = Path(args.work)
        files = sorted((work / "input").glob("training.tfrecord-*"))
        print("RESULT " + json.dumps(ray_child(files, work, args.child, args.rounds)))
        return

    if not SAMPLE.is_file():
        raise SystemExit(f"bench_engine: the WOMD sample is missing at {SAMPLE}")
    try:
        import ray  # noqa: F401
    except ImportError:
        raise SystemExit("bench_engine: Ray is not installed: pip install 'rmpdata[ray]'") from None

    with tempfile.TemporaryDirectory(prefix="bench_engine_") as tmp:
        work = Path(tmp)
        files = make_shards(work / "input", args.shards, args.records)
        scenes = args.shards * args.records
        input_mb = sum(f.stat().st_size for f in files) / 1e6
        print(f"input: {args.shards} shards x {args.records} records = {scenes} scenes, {input_mb:.0f} MB")

        local: dict[int, list[float]] = {1: [], 2: []}
        pool_startup: list[float] = []
        for k in range(args.rounds):  # interleaved: all see the same load
            for workers in (1, 2):
                local[workers].append(run_once(files, work / f"local{workers}-{k}", workers, "local"))
            pool_startup.append(local_pool_startup())
        ray_runs = {}
        for cpus in (1, 2):
            child = subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--child",
                    str(cpus),
                    "--work",
                    str(work),
                    "--rounds",
                    str(args.rounds),
                ],
                capture_output=True,
                text=True,
                check=False,
            )
            lines = [line for line in child.stdout.splitlines() if line.startswith("RESULT ")]
            if child.returncode != 0 or not lines:
                raise SystemExit(
                    f"bench_engine: the Ray run with {cpus} CPU(s) failed:\n{child.stderr[-3000:]}"
                )
            ray_runs[cpus] = json.loads(lines[-1][len("RESULT ") :])

        reference = part_digests(work / "local1-0")
        outputs = [work / "local2-0", Path(ray_runs[1]["out"]), Path(ray_runs[2]["out"])]
        identical = all(part_digests(out) == reference for out in outputs)

        best = {
            "local x1": min(local[1]),
            "local x2": min(local[2]),
            "ray x1": min(ray_runs[1]["times"]),
            "ray x2": min(ray_runs[2]["times"]),
        }
        print(f"\n{'engine':<10} {'best s':>8} {'scenes/s':>9}   all rounds (s)")
        rounds = {"local x1": local[1], "local x2": local[2], "ray x1": ray_runs[1]["times"]}
        rounds["ray x2"] = ray_runs[2]["times"]
        for name, seconds in best.items():
            all_rounds = " ".join(f"{t:.2f}" for t in rounds[name])
            print(f"{name:<10} {seconds:>8.2f} {scenes / seconds:>9.1f}   {all_rounds}")
        ray_scaling = best["ray x1"] / best["ray x2"]
        local_scaling = best["local x1"] / best["local x2"]
        ray_vs_local = best["ray x2"] / best["local x2"]
        print(f"\nlocal x2 / local x1 speed-up: {local_scaling:.2f}x")
        print(f"ray x2 / ray x1 speed-up:     {ray_scaling:.2f}x  (goal >= 1.7x)")
        print(f"ray x2 time / local x2 time:  {ray_vs_local:.2f}   (goal <= 1.15)")
        steady = best["local x2"] - min(pool_startup)
        print(
            f"local x2 pool start-up (spawn + imports): {min(pool_startup):.1f} s; local x2 without it "
            f"{steady:.2f} s, ray x2 / that: {best['ray x2'] / steady:.2f}"
        )
        for cpus in (1, 2):
            run = ray_runs[cpus]
            print(
                f"ray start-up ({cpus} CPU): ray.init {run['init_s']:.1f} s, "
                f"+ warm workers {run['startup_s'] - run['init_s']:.1f} s = {run['startup_s']:.1f} s (fixed cost)"
            )
        print(f"outputs byte-identical across the four runs: {identical}")

        per_core = scenes / best["ray x1"]
        efficiency = min(1.0, ray_scaling / 2)
        cores = CLUSTER_NODES * CLUSTER_CORES
        hours = WOMD_TRAINING_SCENARIOS / (per_core * cores * efficiency) / 3600
        print(
            f"\nper-core throughput (ray x1): {per_core:.1f} scenes/s; WOMD training "
            f"({WOMD_TRAINING_SCENARIOS:,} scenarios) on {CLUSTER_NODES} nodes x {CLUSTER_CORES} cores at the "
            f"measured 2-CPU efficiency {efficiency:.0%}: about {hours * 60:.0f} min of conversion"
        )
        if not identical:
            raise SystemExit("bench_engine: the engines wrote different parts")


if __name__ == "__main__":
    main()
