"""Relative-motion throughput on WOMD-sized scenes, against the cost of producing the same scenes.

Scenes: synthetic WOMD layout (91 steps, current step 10 -> 11 history steps, ~70 agents, thousands of
segments), with exactly 8 targets per scene (the 8 lowest track indices observed at the current step),
K = 256 nearest segments: 8 x 256 x 11 = 22,528 rows per scene.

Measured, on one core (thread pools of numpy, polars and pyarrow limited to 1):

- ``relative (in memory)``: :func:`rmpdata.relative.relative_motion_tables` on the part tables
  (segmentation + features + Arrow table);
- ``relative (stage)``: :func:`rmpdata.relative.compute_relative_motion` on the dataset directory
  (read the parts, compute, write Parquet atomically, update the manifest);
- the baseline, in the same run: converting the same scenes from native WOMD TFRecords
  (``rmpdata.converters.convert("womd", ...)``) when the WOMD writer and converter are installed,
  otherwise generating the scenes (``rmpdata.synthetic``) and writing the dataset (reported as such).

Goal: the stage takes under 10% of the baseline time. Run ``python bench/bench_relative.py [--quick]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "POLARS_MAX_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import polars as pl  # noqa: E402
import pyarrow as pa  # noqa: E402

pa.set_cpu_count(1)
pa.set_io_thread_count(1)

from rmpdata import schema  # noqa: E402
from rmpdata.dataset import DatasetWriter, open_dataset, part_name  # noqa: E402
from rmpdata.relative import RelativeMotionConfig, compute_relative_motion, relative_motion_tables  # noqa: E402
from rmpdata.segments import segment_map  # noqa: E402
from rmpdata.synthetic import SceneConfig, generate_scenes  # noqa: E402

TARGETS = 8
K = 256


def force_targets(tables: dict[str, pa.Table], num_targets: int) -> dict[str, pa.Table]:
    """Make the first ``num_targets`` tracks observed at the current step the targets of every scene."""
    agents = pl.from_arrow(tables["agents"])
    current = pl.from_arrow(tables["scenarios"]).select("scenario_id", "current_step")
    chosen = (
        agents.join(current, on="scenario_id")
        .filter((pl.col("step") == pl.col("current_step")) & pl.col("valid"))
        .group_by("scenario_id", maintain_order=True)
        .head(num_targets)
        .select("scenario_id", "track_index", pl.lit(True).alias("chosen"))
    )
    flagged = agents.join(chosen, on=["scenario_id", "track_index"], how="left", maintain_order="left")
    target = pl.col("chosen").fill_null(False)
    flagged = flagged.with_columns(is_target=target, is_scored=target).drop("chosen")
    return {**tables, "agents": schema.conform(flagged.to_arrow(), "agents")}


def womd_baseline():
    """(write_native, label) when the WOMD writer and converter exist, else None."""
    try:
        womd = importlib.import_module("rmpdata.converters.womd")
    except ImportError:
        return None
    for name in ("write_tfrecord", "write_scenarios", "write_womd", "write"):
        writer = getattr(womd, name, None)
        if callable(writer):
            return writer
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small run (< 30 s)")
    parser.add_argument("--scenes", type=int, default=None, help="scenes (default 96; --quick 16)")
    parser.add_argument("--scenes-per-part", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    num_scenes = args.scenes or (16 if args.quick else 96)
    per_part = args.scenes_per_part
    num_parts = -(-num_scenes // per_part)
    work = Path(tempfile.mkdtemp(prefix="bench-relative-"))
    try:
        run(work, num_scenes, per_part, num_parts, args.seed)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def run(work: Path, num_scenes: int, per_part: int, num_parts: int, seed: int) -> None:
    config = SceneConfig.womd()
    # Baseline A: generate the scenes and write them as a dataset.
    started = time.perf_counter()
    parts = []
    for p in range(num_parts):
        count = min(per_part, num_scenes - p * per_part)
        parts.append(generate_scenes(count, seed=seed, config=config, start_index=p * per_part))
    generate_s = time.perf_counter() - started
    parts = [force_targets(t, TARGETS) for t in parts]
    dataset = work / "dataset"
    started = time.perf_counter()
    writer = DatasetWriter(dataset, source="synthetic", stage="bench", config={"seed": seed})
    for p, tables in enumerate(parts):
        writer.write_part(part_name(p), tables)
    writer.finalize()
    write_s = time.perf_counter() - started

    # Baseline B (preferred): convert the same scenes from native WOMD files.
    convert_s = None
    write_native = womd_baseline()
    if write_native is not None:
        from rmpdata.converters import convert

        native = work / "native"
        native.mkdir()
        files = []
        for p, tables in enumerate(parts):
            files.append(str(native / f"part-{p:05d}.tfrecord"))
            write_native(tables, files[-1])
        started = time.perf_counter()
        convert("womd", files, str(work / "converted"), workers=1, progress=False)
        convert_s = time.perf_counter() - started

    rel_config = RelativeMotionConfig(k=K, agents="targets")
    started = time.perf_counter()
    rows_mem = 0
    for tables in parts:
        table, _ = relative_motion_tables(tables, rel_config)
        rows_mem += table.num_rows
    memory_s = time.perf_counter() - started

    summary = compute_relative_motion(dataset, k=K, agents="targets", workers=1, progress=False)
    stage_s = summary.seconds

    segments = np.concatenate([np.diff(segment_map(t["map"]).scenario_offsets) for t in parts])
    targets = sum(
        int(pl.from_arrow(t["agents"]).filter(pl.col("is_target") & (pl.col("step") == 0)).height)
        for t in parts
    )
    rows_per_scene = summary.rows / num_scenes
    print(
        f"machine: {platform.machine()} {os.cpu_count()}-core CPU, Python {platform.python_version()}, 1 thread"
    )
    print(
        f"scenes: {num_scenes} WOMD-sized synthetic ({num_parts} parts), {targets / num_scenes:.1f} targets/scene, "
        f"segments/scene {segments.min()}..{segments.max()} (mean {segments.mean():.0f}), K={K}, 11 history steps"
    )
    print(
        f"relative_motion rows: {summary.rows:,} ({rows_per_scene:,.0f}/scene); in-memory check {rows_mem:,}"
    )
    print(
        f"relative (in memory): {memory_s:6.2f} s  {1e3 * memory_s / num_scenes:7.1f} ms/scene  "
        f"{rows_mem / memory_s:12,.0f} rows/s/core"
    )
    print(
        f"relative (stage):     {stage_s:6.2f} s  {1e3 * stage_s / num_scenes:7.1f} ms/scene  "
        f"{summary.rows / stage_s:12,.0f} rows/s/core  (read + compute + write + manifest)"
    )
    baseline_s = generate_s + write_s
    print(
        f"baseline synthetic generate + write: {baseline_s:6.2f} s  {1e3 * baseline_s / num_scenes:7.1f} ms/scene  "
        f"(generate {generate_s:.2f} s, write {write_s:.2f} s)"
    )
    print(f"ratio stage / (generate + write): {stage_s / baseline_s:.1%}  (goal < 10%)")
    if convert_s is not None:
        print(f"baseline WOMD convert: {convert_s:6.2f} s  {1e3 * convert_s / num_scenes:7.1f} ms/scene")
        print(f"ratio stage / WOMD convert: {stage_s / convert_s:.1%}  (goal < 10%)")
    else:
        print(
            "WOMD writer/converter not installed: the ratio is against synthetic generation + write instead"
        )
    check = open_dataset(dataset).relative_motion.select(pl.len()).collect().item()
    assert check == summary.rows


if __name__ == "__main__":
    main()
