"""WOMD conversion speed, memory and size against the bare protobuf parse of the same records, in one run.

Two corpora:

- ``synthetic``: WOMD-sized synthetic scenes (``rmpdata.synthetic``, WOMD config: 91 steps, ~70 tracks,
  ~40k map points) written as WOMD shards with the project's writer;
- ``real``: the real sample scenario (``../shared/data/womd``) repeated in one file.

For each it times, best of several runs:

- ``parse`` (the baseline): ``Scenario.ParseFromString`` of every record with protobuf's C parser (upb),
  records already in memory, nothing else;
- ``read``: TFRecord framing + both CRC-32C checks;
- ``convert``: ``womd.build_part`` (the stage's worker function, its table batches consumed): read + CRCs +
  decode + the four tables in the common schema (Arrow);
- the parts of ``convert``, records in memory, batches of ``womd.BATCH_SCENARIOS``: ``decode`` with the
  decoder in use (``womd_decode.DECODER``: the compiled ``rmpdata-c`` when built, else ``rmpdata-numpy``),
  ``decode (numpy)`` with the numpy decoder for comparison, and ``tables`` (``womd.scenario_tables`` on
  decoded columns);
- ``objects`` (reference): parse, then read every state, map point and signal through the Python message
  objects (no tables) -- the usual TensorFlow-free route, on up to 16 of the records;
- ``stage``: ``rmpdata.converters.convert`` with one worker: the above plus the dataset writer (Parquet
  zstd, sha256, fsync, manifest).
- ``lane graph``: what the ``lane_graph`` table (and the lanes' ``interpolating`` column) adds to the
  stage: the decoder's time on the lane topology fields (``decode`` of the records against ``decode`` of
  the same records with those fields cleared: an upper bound, as it includes skipping their bytes, which
  a decoder without the lane graph also does), the extra ``tables`` time (``scenario_tables`` against
  ``scenario_tables(..., lane_graph=False)`` on the same columns), and the Parquet encoding of the
  lane_graph table and of the map's extra column. Its share of the ``stage`` time and of the dataset's
  bytes is the figure of the goal (<= 5%); the ``interpolating`` column's encoding is shown apart.

Times are CPU seconds of the one process, the least of interleaved rounds (baseline and conversion
alternate, so both see the same load). Goal: convert <= 3x parse. It also reports scenes/s and MB/s per core (one process), bytes on disk
against input bytes (goal <= 50%), and peak memory (RSS of a fresh process) as the input grows: more
files of the same size (one part per file: stays flat) and one larger file (holds that part's tables).

Usage: python bench/bench_womd.py [--quick] [--scenes 300] [--repeat 100]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
SAMPLE = SHARED / "womd" / "motion_data_one_scenario.tfrecord"
sys.path.insert(0, str(REPO))

import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from rmpdata.converters import convert  # noqa: E402
from rmpdata.converters.womd import convert as womd  # noqa: E402
from rmpdata.converters.womd import decode as womd_decode  # noqa: E402
from rmpdata.converters.womd import tfrecord  # noqa: E402
from rmpdata.converters.womd import writer as womd_writer  # noqa: E402
from rmpdata.converters.womd.proto import Scenario  # noqa: E402
from rmpdata.dataset import parquet_write_options  # noqa: E402
from rmpdata.engine.stage import PartTask  # noqa: E402
from rmpdata.synthetic import generate_scenes  # noqa: E402


def best_of(repeats: int, fn: Callable[[], object]) -> float:
    """The least CPU time (s) of this process over ``repeats`` runs.

    CPU time of the one process doing the work is what "per core" means, and it is far less disturbed
    than wall time when other processes share the machine.
    """
    times = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return min(times)


def make_synthetic(out_dir: Path, num_scenes: int, num_shards: int) -> list[Path]:
    """Write ``num_scenes`` synthetic WOMD-config scenes as ``num_shards`` WOMD files."""
    files = []
    per_shard = -(-num_scenes // num_shards)
    for k in range(num_shards):
        count = min(per_shard, num_scenes - k * per_shard)
        if count <= 0:
            break
        tables = generate_scenes(count, seed=0, start_index=k * per_shard)
        path = out_dir / f"training.tfrecord-{k:05d}-of-{num_shards:05d}"
        womd_writer.write_womd(tables, path)
        files.append(path)
    return files


def make_real(out_dir: Path, repeat: int) -> list[Path]:
    (record,) = tfrecord.read_records(SAMPLE)
    path = out_dir / "validation.tfrecord-00000-of-00001"
    tfrecord.write_records(path, [record.data] * repeat)
    return [path]


def dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*.parquet"))


def read_through_objects(records: list[bytes]) -> None:
    """The usual TF-free route: parse, then read every state, map point and signal via message objects."""
    for data in records:
        scenario = Scenario()
        scenario.ParseFromString(data)
        states = [
            (
                s.center_x,
                s.center_y,
                s.center_z,
                s.length,
                s.width,
                s.height,
                s.heading,
                s.velocity_x,
                s.velocity_y,
                s.valid,
            )
            for track in scenario.tracks
            for s in track.states
        ]
        points = []
        for feature in scenario.map_features:
            kind = feature.WhichOneof("feature_data")
            if kind is None:
                continue
            body = getattr(feature, kind)
            if kind == "stop_sign":
                points.append((body.position.x, body.position.y, body.position.z))
            else:
                line = body.polygon if kind in ("crosswalk", "speed_bump", "driveway") else body.polyline
                points.extend((p.x, p.y, p.z) for p in line)
        signals = [(ls.lane, ls.state) for dms in scenario.dynamic_map_states for ls in dms.lane_states]
        del states, points, signals


_TOPOLOGY_FIELDS = (
    "entry_lanes",
    "exit_lanes",
    "left_neighbors",
    "right_neighbors",
    "left_boundaries",
    "right_boundaries",
    "interpolating",
)


def without_topology(records: list[bytes]) -> list[bytes]:
    """The records with every lane's topology fields cleared (the baseline of the lane-graph cost)."""
    cache: dict[bytes, bytes] = {}
    out = []
    for data in records:
        if data not in cache:
            scenario = Scenario()
            scenario.ParseFromString(data)
            for feature in scenario.map_features:
                if feature.WhichOneof("feature_data") == "lane":
                    for name in _TOPOLOGY_FIELDS:
                        feature.lane.ClearField(name)
            cache[data] = scenario.SerializeToString()
        out.append(cache[data])
    return out


def measure(name: str, files: list[Path], work: Path, repeats: int) -> dict:
    records = [r.data for f in files for r in tfrecord.read_records(f)]
    num = len(records)
    input_bytes = sum(f.stat().st_size for f in files)

    def parse() -> None:
        for data in records:
            Scenario().ParseFromString(data)

    def read() -> None:
        for f in files:
            for _ in tfrecord.read_records(f):
                pass

    def convert_files() -> None:
        for k, f in enumerate(files):  # the stage's worker function: read, decode, tables
            output = womd.build_part(PartTask(f"part-{k:05d}", (str(f),), options={}), False)
            for _ in output.batches if output.batches is not None else ():
                pass  # the tables of one batch (a streamed part)

    size = womd.BATCH_SCENARIOS
    batches = [records[a : a + size] for a in range(0, num, size)]

    def decode(decoder: str) -> Callable[[], None]:
        def run() -> None:
            for batch in batches:
                womd_decode.decode_scenarios(batch, decoder=decoder)

        return run

    decoded = [womd_decode.decode_scenarios(batch) for batch in batches]
    stripped = [without_topology(batch) for batch in batches]

    def tables() -> None:
        for columns in decoded:
            womd.scenario_tables(columns)

    def decode_stripped() -> None:
        for batch in stripped:
            womd_decode.decode_scenarios(batch)

    def tables_without_graph() -> None:
        for columns in decoded:
            womd.scenario_tables(columns, lane_graph=False)

    out = work / f"out-{name}"

    def stage() -> None:
        summary = convert("womd", [str(f) for f in files], str(out), progress=False, overwrite=True)
        assert summary.ok, summary.describe()

    # Interleaved rounds, the least of each: baseline and conversion see the same machine load.
    steps = (
        parse,
        read,
        convert_files,
        decode(womd_decode.DECODER),
        decode(womd_decode.DECODER_NUMPY),
        tables,
        decode_stripped,
        tables_without_graph,
    )
    rounds = [[best_of(1, step) for step in steps] for _ in range(repeats)]
    t_parse, t_read, t_convert, t_decode, t_decode_numpy, t_tables, t_decode_bare, t_tables_bare = (
        min(r[i] for r in rounds) for i in range(len(steps))
    )
    decoded.clear()  # free the decoded columns before the stage runs
    t_stage = best_of(max(1, repeats - 2), stage)

    # What the storage alone costs: Parquet-encoding the tables the stage wrote, in memory, with the
    # project's options (zstd) and with no compression at all.
    written = [pq.read_table(path) for path in sorted(out.glob("*/*.parquet"))]

    def encode(compressed: bool) -> Callable[[], None]:
        def run() -> None:
            for table in written:
                options = parquet_write_options(table.schema)
                if not compressed:
                    options = {**options, "compression": "none"}
                    options.pop("compression_level")
                pq.write_table(table, pa.BufferOutputStream(), **options)

        return run

    t_encode, t_encode_plain = best_of(repeats, encode(True)), best_of(repeats, encode(False))
    graph_tables = [pq.read_table(path) for path in sorted(out.glob("lane_graph/*.parquet"))]
    map_tables = [pq.read_table(path) for path in sorted(out.glob("map/*.parquet"))]

    def encode_tables(tables_to_encode: list[pa.Table]) -> Callable[[], None]:
        def run() -> None:
            for table in tables_to_encode:
                pq.write_table(table, pa.BufferOutputStream(), **parquet_write_options(table.schema))

        return run

    bare_maps = [t.drop_columns(["interpolating"]) for t in map_tables]
    t_encode_graph = best_of(repeats, encode_tables(graph_tables))
    t_encode_map, t_encode_bare_map = (
        best_of(repeats, encode_tables(map_tables)),
        best_of(repeats, encode_tables(bare_maps)),
    )
    written.clear()
    subset = records[: max(1, min(len(records), 16))]
    t_objects = best_of(1, lambda: read_through_objects(subset)) * len(records) / len(subset)
    on_disk = dir_bytes(out)
    sized = out
    if name == "real":
        # Repeats of one scene compress unrealistically well: measure the size on the single scene.
        single = work / "single"
        summary = convert("womd", [str(SAMPLE)], str(single), progress=False, overwrite=True)
        assert summary.ok
        on_disk, input_bytes_for_size = dir_bytes(single), SAMPLE.stat().st_size
        sized = single
    else:
        input_bytes_for_size = input_bytes
    graph_bytes = sum(p.stat().st_size for p in sized.glob("lane_graph/*.parquet"))
    map_files = sorted(sized.glob("map/*.parquet"))
    column_bytes = 0
    for path in map_files:  # the map's interpolating column: the file against the file without it
        table = pq.read_table(path).drop_columns(["interpolating"])
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, **parquet_write_options(table.schema))
        column_bytes += path.stat().st_size - sink.getvalue().size
    t_column = max(0.0, t_encode_map - t_encode_bare_map)
    t_graph = max(0.0, t_decode - t_decode_bare) + max(0.0, t_tables - t_tables_bare) + t_encode_graph
    mb = input_bytes / 1e6
    result = {
        "corpus": name,
        "scenes": num,
        "input_MB": round(mb, 1),
        "parse_ms_per_scene": round(1e3 * t_parse / num, 3),
        "read_crc_ms_per_scene": round(1e3 * t_read / num, 3),
        "convert_ms_per_scene": round(1e3 * t_convert / num, 3),
        "decoder": womd_decode.DECODER,
        "decode_ms_per_scene": round(1e3 * t_decode / num, 3),
        "decode_numpy_ms_per_scene": round(1e3 * t_decode_numpy / num, 3),
        "tables_ms_per_scene": round(1e3 * t_tables / num, 3),
        "stage_ms_per_scene": round(1e3 * t_stage / num, 3),
        "objects_ms_per_scene": round(1e3 * t_objects / num, 3),
        "objects_over_parse": round(t_objects / t_parse, 2),
        "convert_over_parse": round(t_convert / t_parse, 2),
        "stage_over_parse": round(t_stage / t_parse, 2),
        "parquet_encode_ms_per_scene": round(1e3 * t_encode / num, 3),
        "parquet_encode_over_parse": round(t_encode / t_parse, 2),
        "parquet_encode_uncompressed_over_parse": round(t_encode_plain / t_parse, 2),
        "convert_scenes_per_s": round(num / t_convert, 1),
        "convert_MB_per_s": round(mb / t_convert, 1),
        "stage_scenes_per_s": round(num / t_stage, 1),
        "stage_MB_per_s": round(mb / t_stage, 1),
        "disk_over_input": round(on_disk / input_bytes_for_size, 3),
        "lane_graph_decode_ms_per_scene": round(1e3 * (t_decode - t_decode_bare) / num, 3),
        "lane_graph_tables_ms_per_scene": round(1e3 * (t_tables - t_tables_bare) / num, 3),
        "lane_graph_encode_ms_per_scene": round(1e3 * t_encode_graph / num, 3),
        "lane_graph_time_share_of_stage": round(t_graph / t_stage, 4),
        "interpolating_encode_ms_per_scene": round(1e3 * t_column / num, 3),
        "lane_graph_and_column_time_share_of_stage": round((t_graph + t_column) / t_stage, 4),
        "lane_graph_bytes": graph_bytes,
        "lane_graph_bytes_share": round(graph_bytes / on_disk, 4),
        "interpolating_bytes": column_bytes,
    }
    print(
        f"{name:9s} {num:4d} scenes {mb:7.1f} MB | parse {result['parse_ms_per_scene']:.2f} ms/scene | "
        f"read+CRC {result['read_crc_ms_per_scene']:.2f} | convert {result['convert_ms_per_scene']:.2f} "
        f"({result['convert_over_parse']:.2f}x parse; goal <= 3x; {result['convert_scenes_per_s']:.0f} scenes/s, "
        f"{result['convert_MB_per_s']:.0f} MB/s per core) | of which decode ({womd_decode.DECODER}) "
        f"{result['decode_ms_per_scene']:.2f} [numpy decoder {result['decode_numpy_ms_per_scene']:.2f}], "
        f"tables {result['tables_ms_per_scene']:.2f} | via message objects {result['objects_ms_per_scene']:.2f} "
        f"({result['objects_over_parse']:.1f}x) | stage incl. Parquet write {result['stage_ms_per_scene']:.2f} "
        f"({result['stage_over_parse']:.2f}x; {result['stage_MB_per_s']:.0f} MB/s), of which Parquet encoding "
        f"alone {result['parquet_encode_ms_per_scene']:.2f} ({result['parquet_encode_over_parse']:.2f}x parse; "
        f"uncompressed {result['parquet_encode_uncompressed_over_parse']:.2f}x) | disk/input "
        f"{100 * result['disk_over_input']:.0f}% (goal <= 50%)",
        flush=True,
    )
    print(
        f"{name:9s} lane graph: decode +{result['lane_graph_decode_ms_per_scene']:.3f} ms/scene (upper bound), "
        f"tables +{result['lane_graph_tables_ms_per_scene']:.3f}, Parquet +{result['lane_graph_encode_ms_per_scene']:.3f}"
        f" = {100 * result['lane_graph_time_share_of_stage']:.1f}% of the stage time, "
        f"{result['lane_graph_bytes']:,} bytes = {100 * result['lane_graph_bytes_share']:.1f}% of the dataset "
        f"(goal <= 5% each); the map's interpolating column: +{result['interpolating_encode_ms_per_scene']:.3f} "
        f"ms/scene to encode, {result['interpolating_bytes']:,} bytes (with it "
        f"{100 * result['lane_graph_and_column_time_share_of_stage']:.1f}% of the stage time)",
        flush=True,
    )
    return result


_PEAK_SCRIPT = """
import resource, sys, tempfile
from rmpdata.converters import convert
out = tempfile.mkdtemp()
summary = convert("womd", sys.argv[1:], out, progress=False)
assert summary.ok
try:  # this process's own high-water mark (ru_maxrss would include the parent's, inherited through fork)
    with open("/proc/self/status") as status:
        print(next(int(line.split()[1]) for line in status if line.startswith("VmHWM:")))
except (OSError, StopIteration):
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def peak_rss_mb(files: list[Path]) -> float:
    """Peak RSS (MB) of a fresh process converting ``files`` with one worker (its VmHWM on Linux)."""
    done = subprocess.run(
        [sys.executable, "-c", _PEAK_SCRIPT, *map(str, files)],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    return int(done.stdout.strip().splitlines()[-1]) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="small corpora (< 30 s)")
    parser.add_argument("--scenes", type=int, default=300, help="synthetic scenes (default 300)")
    parser.add_argument("--repeat", type=int, default=100, help="copies of the real sample (default 100)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    scenes, repeat, repeats, shards = (args.scenes, args.repeat, 5, 4)
    if args.quick:
        scenes, repeat, repeats, shards = (16, 16, 2, 2)
    print(f"load average {os.getloadavg()[0]:.2f}; cpus {os.cpu_count()}", flush=True)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / "syn").mkdir()
        (work / "real").mkdir()
        start = time.perf_counter()
        synthetic = make_synthetic(work / "syn", scenes, shards)
        print(f"wrote {scenes} synthetic scenes in {time.perf_counter() - start:.1f} s", flush=True)
        results["synthetic"] = measure("synthetic", synthetic, work, repeats)
        if SAMPLE.exists():
            real = make_real(work / "real", repeat)
            results["real"] = measure("real", real, work, repeats)
            # Memory: more files of one size (flat), then one file k times larger.
            copies = []
            for k in range(4):
                copy = work / "real" / f"copy-{k}.tfrecord"
                copy.write_bytes(real[0].read_bytes())
                copies.append(copy)
            flat = {n: round(peak_rss_mb(copies[:n]), 0) for n in (1, 2, 4)}
            big = work / "real" / "big.tfrecord"
            big.write_bytes(real[0].read_bytes() * 4)
            grown = round(peak_rss_mb([big]), 0)
            results["peak_rss_MB"] = {"files_of_one_size": flat, "one_file_4x": grown}
            print(
                f"peak RSS: {flat[1]:.0f} / {flat[2]:.0f} / {flat[4]:.0f} MB for 1 / 2 / 4 files of "
                f"{repeat} scenes; {grown:.0f} MB for one file of {4 * repeat} scenes",
                flush=True,
            )
        else:
            print(f"real sample not found at {SAMPLE}; skipped")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
