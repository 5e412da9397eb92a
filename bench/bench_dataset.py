"""Write/read throughput of the dataset layer against plain pyarrow on the same tables.

Generates WOMD-sized synthetic scenes (91 steps, tens of agents, thousands of map points), then times, in
the same run and on the same tables:

- write: ``DatasetWriter.write_part`` per part + ``finalize`` (schema cast, zstd Parquet, fsync, atomic
  rename, sha256, manifest) against ``pyarrow.parquet.write_table`` of the same tables with the same
  compression (and with pyarrow's defaults, for reference);
- read: ``Dataset.read_part`` of every part against ``pyarrow.parquet.read_table`` of the same files, and
  a full ``rmpdata.open(path).agents.collect()``;
- page checksums: reading every file of the dataset with ``page_checksum_verification`` on (what
  every rmpdata read does) against off, alternated so that both see the same cache, in CPU seconds of
  single-threaded reads (goal: < 5%).

Prints agent rows per second, bytes on disk per scene and the layer/plain ratios (goal: <= 1.3x).
Usage: python bench/bench_dataset.py [--scenes 256] [--per-part 32] [--quick]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
import zlib
from pathlib import Path

import pyarrow.parquet as pq

import rmpdata
from rmpdata.dataset import DatasetWriter, parquet_write_options, part_name
from rmpdata.synthetic import SceneConfig, generate_scenes


def best_of(repeats: int, fn) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=256)
    parser.add_argument("--per-part", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="64 scenes, 1 repeat")
    args = parser.parse_args()
    if args.quick:
        args.scenes, args.repeats = 64, 1
    parts = [
        generate_scenes(min(args.per_part, args.scenes - s), seed=1, config=SceneConfig.womd(), start_index=s)
        for s in range(0, args.scenes, args.per_part)
    ]
    agent_rows = sum(p["agents"].num_rows for p in parts)
    root = Path(tempfile.mkdtemp(prefix="rmpdata-bench-"))
    try:

        def layer_write() -> None:
            shutil.rmtree(root / "layer", ignore_errors=True)
            writer = DatasetWriter(root / "layer", source="synthetic", stage="bench")
            for k, tables in enumerate(parts):
                writer.write_part(part_name(k), tables)
            writer.finalize()

        def plain_write(**options) -> None:
            shutil.rmtree(root / "plain", ignore_errors=True)
            for k, tables in enumerate(parts):
                for name, table in tables.items():
                    (root / "plain" / name).mkdir(parents=True, exist_ok=True)
                    opts = parquet_write_options(table.schema) if options.get("same") else {}
                    pq.write_table(table, root / "plain" / name / f"{part_name(k)}.parquet", **opts)

        t_plain_default = best_of(args.repeats, plain_write)
        t_plain = best_of(args.repeats, lambda: plain_write(same=True))
        t_layer = best_of(args.repeats, layer_write)

        dataset = rmpdata.open(root / "layer")
        files = [p for p in sorted((root / "plain").rglob("*.parquet"))]
        t_read_plain = best_of(args.repeats, lambda: [pq.read_table(f) for f in files])
        t_read_layer = best_of(args.repeats, lambda: list(dataset.iter_parts()))
        t_read_lazy = best_of(args.repeats, lambda: dataset.agents.collect())
        layer_files = sorted((root / "layer").rglob("*.parquet"))

        def read_all(verify: bool) -> float:
            # Single-threaded and timed in CPU seconds: on a shared machine wall time swings by more
            # than the effect, while the CPU a read costs does not depend on what else runs.
            started = time.process_time()
            for f in layer_files:
                with pq.ParquetFile(f, page_checksum_verification=verify) as parquet_file:
                    parquet_file.read(use_threads=False)
            return time.process_time() - started

        crc_off, crc_on = [], []
        for _ in range(max(5, 3 * args.repeats)):  # alternated: the same cache state for both
            crc_off.append(read_all(False))
            crc_on.append(read_all(True))
        t_crc_off, t_crc_on = min(crc_off), min(crc_on)
        crc_cost = statistics.median(on / off for on, off in zip(crc_on, crc_off)) - 1
        # What the check itself must cost: one CRC-32 (Parquet's page checksum) over every byte read.
        all_bytes = b"".join(f.read_bytes() for f in layer_files)
        crc_started = time.process_time()
        zlib.crc32(all_bytes)
        crc_floor = (time.process_time() - crc_started) / statistics.median(crc_off)
        disk = sum(p.stat().st_size for p in (root / "layer").rglob("*") if p.is_file())
    finally:
        shutil.rmtree(root, ignore_errors=True)

    print(f"dataset layer benchmark: {args.scenes} WOMD-sized synthetic scenes, {agent_rows:,} agent rows")
    print(
        f"  write  rmpdata DatasetWriter      {t_layer:7.3f} s  {agent_rows / t_layer / 1e6:6.2f} M agent rows/s"
    )
    print(
        f"  write  pyarrow write_table (same opts) {t_plain:7.3f} s  {agent_rows / t_plain / 1e6:6.2f} M agent rows/s"
    )
    print(f"  write  pyarrow write_table (default snappy) {t_plain_default:7.3f} s")
    print(
        f"  read   rmpdata read_part          {t_read_layer:7.3f} s  {agent_rows / t_read_layer / 1e6:6.2f} M agent rows/s"
    )
    print(
        f"  read   pyarrow read_table         {t_read_plain:7.3f} s  {agent_rows / t_read_plain / 1e6:6.2f} M agent rows/s"
    )
    print(f"  read   rmpdata .agents.collect()  {t_read_lazy:7.3f} s (polars, agents table only)")
    print(
        f"  read   page checksums verified    {t_crc_on:7.3f} CPU s vs not verified {t_crc_off:7.3f} CPU s "
        f"(1 thread): {100 * crc_cost:+.1f}% of the read (median of {len(crc_on)} paired runs; goal < 5%)"
    )
    print(f"         CRC-32 of every byte read (the check's own work): {100 * crc_floor:.1f}% of the read")
    print(f"  bytes on disk per scene           {disk / args.scenes / 1024:7.1f} KiB (all tables, zstd)")
    print(
        f"  ratio write layer/plain = {t_layer / t_plain:.2f}x, read layer/plain = {t_read_layer / t_read_plain:.2f}x (goal <= 1.3x)"
    )


if __name__ == "__main__":
    main()
