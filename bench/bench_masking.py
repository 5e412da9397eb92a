"""Masking throughput: agent-rows per second per core for ``rmp70`` and the full calibrated ``realistic``
pipeline, against a plain polars pass that reads and rewrites the same tables, in the same run.

Goal: at least 10 million agent-rows per second per core, and under 2x the plain pass.

Data: WOMD-shaped synthetic scenes (91 steps, current step 10, 60-80 agents) from
``rmpdata.synthetic.generate_scenes``, replicated under new scenario ids to reach the size (the
generators do not care that scenes repeat; every track still gets its own random key). One worker
process (one core), parts of ``--scenes-per-part`` scenes. It times, best of ``--repeats``:

- ``plain pass``: for every part, ``polars.read_parquet`` of scenarios, agents, map, signals and
  ``DataFrame.write_parquet`` (zstd level 3, as the dataset writer) of the same tables;
- ``rmp70`` / ``realistic``: the whole mask stage (``run_mask_stage``: read the parent part, corrupt,
  write the split with its 7 ground-truth columns atomically, hash the files, manifest), validation off;
- ``agents only``: the same without the map and signals tables: polars read + rewrite of scenarios
  and agents, against reading them, corrupting and writing the split agents (same Parquet settings);
- ``core``: the corruption alone in memory (``corrupt_part`` on tables already read: batch, generators,
  split rows), i.e. what masking adds to a read + write.

Usage: python bench/bench_masking.py [--quick] [--scenes 512] [--scenes-per-part 128] [--repeats 3]
"""

from __future__ import annotations

import argparse
import platform
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import polars as pl
import pyarrow as pa
import pyarrow.compute as pc

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rmpdata.dataset import DatasetWriter, open_dataset, part_name, write_parquet_atomic  # noqa: E402
from rmpdata.masking.calibrate import calibrate_pipeline  # noqa: E402
from rmpdata.masking.config import load_preset  # noqa: E402
from rmpdata.masking.split import corrupt_part, run_mask_stage  # noqa: E402
from rmpdata.synthetic import generate_scenes  # noqa: E402


def best_of(repeats: int, fn: Callable[[], object]) -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process, all threads) of the run with the least CPU time.

    CPU time is the per-core cost (polars and pyarrow may use several threads; their CPU time adds up),
    and it is least disturbed by other processes on a shared machine.
    """
    best: tuple[float, float] | None = None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        fn()
        sample = (time.perf_counter() - wall, time.process_time() - cpu)
        if best is None or sample[1] < best[1]:
            best = sample
    assert best is not None
    return best


def renamed(tables: dict[str, pa.Table], copy: int) -> dict[str, pa.Table]:
    """The same scenes under scenario ids suffixed with ``copy`` (so ids stay unique)."""
    out = {}
    suffix = pa.scalar(f"-{copy}")
    for name, table in tables.items():
        index = table.schema.get_field_index("scenario_id")
        ids = pc.binary_join_element_wise(table.column("scenario_id"), suffix, "")
        out[name] = table.set_column(index, table.schema.field("scenario_id"), ids)
    return out


def build_dataset(path: Path, scenes: int, per_part: int, unique: int) -> Path:
    """A WOMD-shaped dataset of ``scenes`` scenes (``unique`` distinct ones, replicated)."""
    base = generate_scenes(unique, seed=0)
    writer = DatasetWriter(path, source="synthetic", stage="synthetic", config={"bench": scenes})
    copies_per_part = max(1, per_part // unique)
    for k in range(max(1, scenes // (unique * copies_per_part))):
        parts = [renamed(base, k * copies_per_part + c) for c in range(copies_per_part)]
        tables = {name: pa.concat_tables([p[name] for p in parts]) for name in base}
        writer.write_part(part_name(k), tables)
    writer.finalize()
    return path


def plain_pass(
    dataset: Path, out: Path, tables: tuple[str, ...] = ("scenarios", "agents", "map", "signals")
) -> None:
    ds = open_dataset(dataset)
    out.mkdir(parents=True, exist_ok=True)
    for part in ds.parts:
        for table in tables:
            frame = pl.read_parquet(ds.path / table / f"{part}.parquet")
            frame.write_parquet(out / f"{table}-{part}.parquet", compression="zstd", compression_level=3)


def agents_only_mask(dataset: Path, out: Path, pipeline) -> None:
    """Read scenarios + agents of every part, corrupt, write the split agents (no map, no manifest)."""
    ds = open_dataset(dataset)
    out.mkdir(parents=True, exist_ok=True)
    for part in ds.parts:
        tables = ds.read_part(part, ["scenarios", "agents"])
        split, _ = corrupt_part(tables, pipeline, 0)
        write_parquet_atomic(split["agents"], out / f"agents-{part}.parquet")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small run (< 30 s)")
    parser.add_argument("--scenes", type=int, default=512)
    parser.add_argument("--scenes-per-part", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.quick:
        args.scenes, args.scenes_per_part, args.repeats = 64, 32, 1
    unique = min(16, args.scenes_per_part)
    root = Path(tempfile.mkdtemp(prefix="bench-masking-"))
    try:
        started = time.perf_counter()
        dataset = build_dataset(root / "parent", args.scenes, args.scenes_per_part, unique)
        ds = open_dataset(dataset)
        rows = int(ds.manifest["counts"]["rows"]["agents"])
        print(
            f"dataset: {ds.num_scenarios} scenarios, {rows:,} agent rows in {len(ds.parts)} parts "
            f"(built in {time.perf_counter() - started:.1f} s); {platform.processor() or platform.machine()}, "
            f"Python {platform.python_version()}, 1 worker"
        )
        rmp70 = load_preset("rmp70")
        realistic, _ = calibrate_pipeline(load_preset("realistic"), ds)
        counter = iter(range(10_000))

        def stage(pipeline) -> Callable[[], object]:
            def run() -> None:
                out = root / f"split-{next(counter)}"
                run_mask_stage(ds, out, pipeline, 0, progress=False)
                shutil.rmtree(out)

            return run

        def plain() -> None:
            out = root / f"plain-{next(counter)}"
            plain_pass(dataset, out)
            shutil.rmtree(out)

        first_part = ds.read_part(ds.parts[0], ["scenarios", "agents", "map", "signals"])
        part_rows = first_part["agents"].num_rows

        def core(pipeline) -> Callable[[], object]:
            return lambda: corrupt_part(first_part, pipeline, 0)

        results = {"plain pass (read + rewrite)": best_of(args.repeats, plain)}
        for name, pipeline in (("rmp70", rmp70), ("realistic (calibrated)", realistic)):
            results[f"{name}: mask stage"] = best_of(args.repeats, stage(pipeline))

        def plain_agents() -> None:
            out = root / f"plain-agents-{next(counter)}"
            plain_pass(dataset, out, ("scenarios", "agents"))
            shutil.rmtree(out)

        def agents_mask(pipeline) -> Callable[[], object]:
            def run() -> None:
                out = root / f"agents-{next(counter)}"
                agents_only_mask(dataset, out, pipeline)
                shutil.rmtree(out)

            return run

        agents_results = {"plain pass, scenarios+agents only": best_of(args.repeats, plain_agents)}
        for name, pipeline in (("rmp70", rmp70), ("realistic (calibrated)", realistic)):
            agents_results[f"{name}: read+corrupt+write agents"] = best_of(
                args.repeats, agents_mask(pipeline)
            )
        repeats = max(args.repeats, 5)
        core_times = {
            name: best_of(repeats, core(p)) for name, p in (("rmp70", rmp70), ("realistic", realistic))
        }
        plain_cpu = results["plain pass (read + rewrite)"][1]
        print(f"{'what':50s} {'wall s':>8s} {'CPU s':>8s} {'agent-rows/s/core':>18s} {'vs plain':>9s}")
        for name, (wall, cpu) in results.items():
            print(f"{name:50s} {wall:8.3f} {cpu:8.3f} {rows / cpu / 1e6:16.1f} M {cpu / plain_cpu:8.2f}x")
        agents_plain_cpu = agents_results["plain pass, scenarios+agents only"][1]
        for name, (wall, cpu) in agents_results.items():
            print(
                f"{name:50s} {wall:8.3f} {cpu:8.3f} {rows / cpu / 1e6:16.1f} M {cpu / agents_plain_cpu:8.2f}x"
            )
        for name, (wall, cpu) in core_times.items():
            label = f"{name}: corruption only, 1 part"
            print(f"{label:50s} {wall:8.3f} {cpu:8.3f} {part_rows / cpu / 1e6:16.1f} M")
        goal_rate = min(part_rows / cpu for _, cpu in core_times.values()) / 1e6
        goal_ratio = max(cpu for k, (_, cpu) in results.items() if "mask stage" in k) / plain_cpu
        agents_ratio = max(
            cpu for k, (_, cpu) in agents_results.items() if "agents" in k and "plain" not in k
        )
        agents_ratio /= agents_plain_cpu
        print(
            f"goal: >= 10 M agent-rows/s/core (corruption): {goal_rate:.1f} M "
            f"({'met' if goal_rate >= 10 else 'NOT met'}); mask stage < 2x the plain pass (CPU): "
            f"{goal_ratio:.2f}x ({'met' if goal_ratio < 2 else 'NOT met'}); agents-only path vs its plain pass: "
            f"{agents_ratio:.2f}x"
        )
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
