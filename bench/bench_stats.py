"""Benchmark: completeness statistics over many synthetic WOMD-sized scenes.

Measures, in one run and over the same dataset files:

- *baseline*: a single plain polars group-by over the agents rows (valid steps per track, streaming
  engine), the least any per-agent statistic has to do;
- *completeness*: the per-agent and per-scenario tables (:func:`rmpdata.stats.iter_dataset_completeness`);
- *report tables*: everything ``rmpdata stats`` computes and writes except the plots (per-agent and
  per-scenario Parquet, every summary, histogram and distribution, report.md/html).

Throughput is agent-rows per second (rows of the ``agents`` table); the ratio is against the baseline.
Peak memory (max RSS of a fresh process running the report tables) is measured as the dataset grows:
the goal is flat memory, because work is done one part at a time.

Scenes come from :func:`rmpdata.synthetic.generate_scenes` (91 steps, current step 10, ~70 agents); to
reach tens of millions of rows quickly one generated part is written many times under new scenario ids.

    python bench/bench_stats.py            # ~2-3 minutes: 128 scenes per part, 6..48 parts (up to ~40M rows)
    python bench/bench_stats.py --quick    # < 30 s
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc


def _write_dataset(path: Path, base: dict[str, pa.Table], num_parts: int) -> int:
    """Write ``num_parts`` copies of ``base`` (scenario ids suffixed per part); return the agents rows."""
    from rmpdata.dataset import DatasetWriter, schema

    writer = DatasetWriter(
        path, source="synthetic", stage="bench", config={"parts": num_parts}, overwrite=True
    )
    rows = 0
    for k in range(num_parts):
        suffix = f"-{k:05d}"
        tables = {}
        for name in ("scenarios", "agents"):
            table = base[name]
            ids = pc.binary_join_element_wise(table["scenario_id"], pa.scalar(suffix), "")
            tables[name] = table.set_column(table.schema.get_field_index("scenario_id"), "scenario_id", ids)
        tables["map"] = schema.empty_table("map")
        writer.write_part(f"part-{k:05d}", tables)
        rows += tables["agents"].num_rows
    writer.finalize()
    return rows


def _baseline(path: Path) -> float:
    import polars as pl

    from rmpdata import open_dataset

    start = time.perf_counter()
    out = (
        open_dataset(path)
        .agents.group_by("scenario_id", "track_index")
        .agg(pl.col("valid").sum())
        .collect(engine="streaming")
    )
    elapsed = time.perf_counter() - start
    assert out.height > 0
    return elapsed


def _completeness(path: Path) -> float:
    from rmpdata import open_dataset
    from rmpdata.stats import iter_dataset_completeness

    start = time.perf_counter()
    agents = 0
    for _, per_agent, _ in iter_dataset_completeness(open_dataset(path)):
        agents += per_agent.height
    elapsed = time.perf_counter() - start
    assert agents > 0
    return elapsed


def _report(path: Path, out: Path) -> float:
    from rmpdata.stats import ReportConfig, make_report

    start = time.perf_counter()
    make_report([path], out, config=ReportConfig(plots=False, agent_csv=False, progress=False))
    return time.perf_counter() - start


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _peak_rss_mib() -> float:
    """This process's peak resident memory (MiB). VmHWM, not ru_maxrss: Linux carries ru_maxrss over
    from the parent across fork + exec, so a child would report the parent's peak."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _child(args: argparse.Namespace) -> None:
    """Run one measurement in this (fresh) process and print JSON with its time and peak RSS."""
    path = Path(args.child)
    if args.what == "baseline":
        elapsed = _baseline(path)
    elif args.what == "completeness":
        elapsed = _completeness(path)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            elapsed = _report(path, Path(tmp) / "report")
    peak_mib = _peak_rss_mib()
    print(json.dumps({"seconds": elapsed, "peak_mib": peak_mib}))


def _in_fresh_process(path: Path, what: str) -> dict[str, float]:
    result = subprocess.run(
        [sys.executable, __file__, "--child", str(path), "--what", what],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, < 30 s")
    parser.add_argument("--scenes-per-part", type=int, default=None)
    parser.add_argument("--parts", type=int, nargs="+", default=None, help="dataset sizes in parts")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--what", default="report", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(args)
        return

    from rmpdata.synthetic import generate_scenes

    scenes_per_part = args.scenes_per_part or (24 if args.quick else 128)
    sizes = args.parts or ([2, 4, 8] if args.quick else [6, 12, 24, 48])
    repeats = args.repeats or (1 if args.quick else 3)
    threads = os.environ.get("POLARS_MAX_THREADS", "default")
    print(
        f"bench_stats: {os.cpu_count()} CPUs, POLARS_MAX_THREADS={threads}, Python {sys.version.split()[0]}"
    )
    start = time.perf_counter()
    base = generate_scenes(scenes_per_part, seed=0)
    agents_per_scene = base["agents"].num_rows / scenes_per_part / 91
    print(
        f"generated {scenes_per_part} WOMD-sized scenes ({base['agents'].num_rows:,} agent-rows, "
        f"{agents_per_scene:.0f} agents/scene, 91 steps) in {time.perf_counter() - start:.1f} s"
    )
    root = Path(tempfile.mkdtemp(prefix="bench_stats_"))
    try:
        print()
        print(f"{'parts':>6} {'agent-rows':>12} {'report peak MiB':>16} {'baseline peak MiB':>18}")
        memory = []
        datasets = {}
        for parts in sizes:
            path = root / f"d{parts}"
            rows = _write_dataset(path, base, parts)
            datasets[parts] = (path, rows)
            report = _in_fresh_process(path, "report")
            baseline = _in_fresh_process(path, "baseline")
            memory.append((parts, rows, report["peak_mib"], baseline["peak_mib"]))
            print(f"{parts:>6} {rows:>12,} {report['peak_mib']:>16.0f} {baseline['peak_mib']:>18.0f}")
        growth = memory[-1][2] / memory[0][2]
        print(
            f"report peak memory x{growth:.2f} while the dataset grew x{memory[-1][1] / memory[0][1]:.0f} "
            f"(baseline x{memory[-1][3] / memory[0][3]:.2f})"
        )

        path, rows = datasets[sizes[-1]]
        print()
        load = os.getloadavg()[0]
        print(
            f"throughput on {rows:,} agent-rows ({sizes[-1]} parts), best of {repeats}, load average {load:.1f}:"
        )
        # Wall time is what a user waits; CPU time (all threads) is what the work costs, which on a machine
        # shared with other jobs is the steadier figure (wall time there also counts other processes).
        runs = {
            "baseline": _baseline,
            "completeness": _completeness,
            "report": lambda p: _report(p, root / "report"),
        }
        wall = {name: float("inf") for name in runs}
        cpu = {name: float("inf") for name in runs}
        for _ in range(repeats):  # interleaved, so drifting machine load hits every variant alike
            for name, run in runs.items():
                before = _cpu_seconds()
                wall[name] = min(wall[name], run(path))
                cpu[name] = min(cpu[name], _cpu_seconds() - before)
        cores = os.cpu_count() or 1
        print(
            f"  {'':<40} {'wall':>8} {'M rows/s':>9} {'ratio':>6}   {'CPU':>7} {'M rows/CPU-s':>12} {'ratio':>6}"
        )
        for name, label in (
            ("baseline", "plain polars group-by (baseline)"),
            ("completeness", "per-agent + per-scenario completeness"),
            ("report", "report tables (everything but plots)"),
        ):
            print(
                f"  {label:<40} {wall[name]:7.2f}s {rows / wall[name] / 1e6:9.1f} {wall['baseline'] / wall[name]:6.2f}"
                f"   {cpu[name]:6.2f}s {rows / cpu[name] / 1e6:12.1f} {cpu['baseline'] / cpu[name]:6.2f}"
            )
        if args.quick:
            print("(--quick: too few rows for the goal figure, fixed costs dominate; run without --quick)")
        goal = rows / wall["report"] / 1e6
        bound = rows / (cpu["report"] / cores) / 1e6
        print(
            f"goal >= 20 M agent-rows/s for the full statistics on {cores} cores: wall {goal:.1f} M/s "
            f"({'met' if goal >= 20 else 'not met'}); from CPU time, with all {cores} cores to itself: "
            f"{bound:.1f} M/s ({'met' if bound >= 20 else 'not met'})"
        )
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
