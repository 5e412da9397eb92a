"""Relative-motion throughput on WOMD-sized scenes, against the cost of producing the same scenes.

Scenes: synthetic WOMD layout (91 steps, current step 10 -> 11 history steps, ~70 agents, thousands of
segments), with exactly 8 targets per scene (the 8 lowest track indices observed at the current step),
K = 256 nearest segments: 8 x 256 x 11 = 22,528 rows per scene.

Measured, on one core (thread pools of numpy, polars and pyarrow limited to 1), best of the repeats:

- ``relative compute``: :func:`rmpdata.features.relative.relative_motion_tables` on each part's input columns as
  the stage reads them (:func:`rmpdata.features.relative.read_part_inputs`): segmentation + nearest segments +
  features + the Arrow table, i.e. what the trainer pays on the fly; with the compiled kernels
  (``rmpdata.features._kernels``, when built) and with the numpy paths they replace; and the segmentation alone;
- ``relative stage``: :func:`rmpdata.features.relative.compute_relative_motion` on the dataset directory (read the
  parts, compute, write Parquet atomically, update the manifest), and its reading alone;
- the baseline, in the same run: converting the same scenes from native WOMD TFRecords
  (``rmpdata.converters.convert("womd", ...)``) when the WOMD writer and converter are installed,
  otherwise generating the scenes (``rmpdata.synthetic``) and writing the dataset (reported as such).

Goal (issue 5): relative motion under 10% of the baseline. Both ratios are printed: the computation, and
the whole stage with its Parquet reading and writing. Run ``python bench/bench_relative.py [--quick]``.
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

from rmpdata.dataset import (  # noqa: E402
    DatasetWriter,
    open_dataset,
    part_name,
    schema,  # noqa: E402
)
from rmpdata.features import kernels  # noqa: E402
from rmpdata.features.relative import (  # noqa: E402
    RelativeMotionConfig,
    compute_relative_motion,
    read_part_inputs,
    relative_motion_tables,
)
from rmpdata.features.segments import segment_config_for, segment_map  # noqa: E402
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


def womd_writer():
    """``write_womd(tables, path)`` when the WOMD writer and converter are installed, else None."""
    try:
        importlib.import_module("rmpdata.converters.womd")
        return importlib.import_module("rmpdata.converters.womd.writer").write_womd
    except (ImportError, AttributeError):
        return None


class Clock:
    """Wall and CPU seconds of a block; ``best`` keeps the minimum over repeats (the least disturbed run)."""

    def __init__(self) -> None:
        self.wall = float("inf")
        self.cpu = float("inf")

    def __enter__(self) -> Clock:
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = min(self.wall, time.perf_counter() - self._wall)
        self.cpu = min(self.cpu, time.process_time() - self._cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small run (< 30 s)")
    parser.add_argument("--scenes", type=int, default=None, help="scenes (default 64; --quick 16)")
    parser.add_argument("--scenes-per-part", type=int, default=8)
    parser.add_argument("--repeat", type=int, default=None, help="repeats, best kept (default 3; --quick 2)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    num_scenes = args.scenes or (16 if args.quick else 64)
    repeat = args.repeat or (2 if args.quick else 3)
    work = Path(tempfile.mkdtemp(prefix="bench-relative-"))
    try:
        run(work, num_scenes, args.scenes_per_part, repeat, args.seed)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def run(work: Path, num_scenes: int, per_part: int, repeat: int, seed: int) -> None:
    num_parts = -(-num_scenes // per_part)
    config = SceneConfig.womd()
    generate = Clock()
    with generate:
        parts = [
            generate_scenes(
                min(per_part, num_scenes - p * per_part), seed=seed, config=config, start_index=p * per_part
            )
            for p in range(num_parts)
        ]
    parts = [force_targets(t, TARGETS) for t in parts]

    write_native = womd_writer()
    baseline = Clock()
    if write_native is not None:
        # Baseline: convert the same scenes from native WOMD TFRecords (one file per part, one core).
        from rmpdata.converters import convert

        native = work / "native"
        native.mkdir()
        files = [str(native / f"scenes.tfrecord-{p:05d}") for p in range(num_parts)]
        for tables, file in zip(parts, files):
            write_native(tables, file)
        dataset = work / "converted"
        for _ in range(repeat):
            with baseline:
                convert("womd", files, str(dataset), workers=1, progress=False, overwrite=True)
        baseline_name = "WOMD convert (TFRecord -> dataset)"
    else:
        dataset = work / "dataset"
        for _ in range(repeat):
            with baseline:
                writer = DatasetWriter(dataset, source="synthetic", stage="bench", config={}, overwrite=True)
                for p, tables in enumerate(parts):
                    writer.write_part(part_name(p), tables)
                writer.finalize()
        baseline.wall += generate.wall
        baseline.cpu += generate.cpu
        baseline_name = "synthetic generate + dataset write (WOMD writer/converter not installed)"

    opened = open_dataset(dataset)
    read = Clock()
    for _ in range(repeat):
        with read:
            part_tables = [read_part_inputs(opened, p) for p in opened.parts]
    rel_config = RelativeMotionConfig(k=K, agents="targets", segments=segment_config_for(opened.source))
    compute, compute_numpy, segmentation = Clock(), Clock(), Clock()
    for _ in range(repeat):
        with compute:
            rows_mem = sum(relative_motion_tables(t, rel_config)[0].num_rows for t in part_tables)
        with segmentation:
            for t in part_tables:
                segment_map(t["map"], rel_config.segments)
    compiled = kernels.fast
    kernels.fast = None  # the numpy paths, for comparison
    try:
        for _ in range(repeat):
            with compute_numpy:
                rows_numpy = sum(relative_motion_tables(t, rel_config)[0].num_rows for t in part_tables)
    finally:
        kernels.fast = compiled
    stage = Clock()
    for _ in range(repeat):
        with stage:
            summary = compute_relative_motion(
                dataset, k=K, agents="targets", workers=1, progress=False, force=True
            )

    segments = np.concatenate(
        [np.diff(segment_map(t["map"], rel_config.segments).scenario_offsets) for t in part_tables]
    )
    agents = opened.agents.filter(pl.col("step") == 0).select("scenario_id", "is_target").collect()
    targets = int(agents["is_target"].sum())
    print(
        f"machine: {platform.machine()} {os.cpu_count()}-core CPU sandbox, Python {platform.python_version()}, "
        f"1 thread; best of {repeat}; kernels: {kernels.IMPLEMENTATION if compiled else 'numpy (not built)'}"
    )
    print(
        f"scenes: {num_scenes} WOMD-sized synthetic ({num_parts} parts), {agents.height / num_scenes:.0f} agents and "
        f"{targets / num_scenes:.1f} targets/scene, segments/scene {segments.min()}..{segments.max()} "
        f"(mean {segments.mean():.0f}), K={K}, 11 history steps"
    )
    print(f"relative_motion rows: {summary.rows:,} ({summary.rows / num_scenes:,.0f}/scene)")
    assert rows_mem == rows_numpy == summary.rows
    lines = [
        ("relative compute (segment + features + table)", compute),
        ("  of which segmentation", segmentation),
        ("relative compute, numpy paths (no kernels)", compute_numpy),
        ("relative stage (read + compute + write + manifest)", stage),
        ("  of which reading the input columns", read),
        (f"baseline: {baseline_name}", baseline),
    ]
    print(f"{'':52s} {'wall s':>7s} {'CPU s':>7s} {'CPU ms/scene':>13s} {'rows/s/core':>12s}")
    for label, clock in lines:
        rate = (
            f"{summary.rows / clock.cpu:12,.0f}" if clock in (compute, compute_numpy, stage) else f"{'':12s}"
        )
        print(f"{label:52s} {clock.wall:7.2f} {clock.cpu:7.2f} {1e3 * clock.cpu / num_scenes:13.2f} {rate}")
    print(f"scene generation (not in the ratios): {generate.cpu:.2f} s CPU")
    print(
        f"ratio relative compute / baseline: {compute.cpu / baseline.cpu:.1%} CPU (goal < 10%); "
        f"numpy paths {compute_numpy.cpu / baseline.cpu:.1%}"
    )
    print(
        f"ratio relative stage / baseline: {stage.cpu / baseline.cpu:.1%} CPU, {stage.wall / baseline.wall:.1%} wall "
        f"(reading its inputs alone: {read.cpu / baseline.cpu:.1%})"
    )
    check = open_dataset(dataset).relative_motion.select(pl.len()).collect().item()
    assert check == summary.rows


if __name__ == "__main__":
    main()
