"""Argoverse 1 and 2 conversion speed against plain reads of the same files, in the same run.

AV2 (goal: converting a scenario is >= 5x faster than loading its scenario + map with the official
``av2`` API): the real sample scenario, and synthetic AV2 scenarios written with the project's writer
(``SceneConfig.av2`` with AV2-like sparse map vertices). Per scenario it times

- ``plain``: ``pyarrow.parquet.read_table`` of the scenario + ``json.load`` of the map (no conversion);
- ``rmpdata``: ``av2.build_part`` (read, validate, dense 110-step grid, computed centerlines, tables);
- ``av2 API``: ``load_argoverse_scenario_parquet`` + ``ArgoverseStaticMap.from_json`` (where installed).

AV1 (goal: all 393 real sequences in < 10 s): ``av1.build_part`` of one part holding all files,
against a plain polars read of the same CSVs (one batched scan, and ``pandas.read_csv`` per file as the
argoverse-api loader does); and the same conversion with a synthetic city vector map (``--map-dir``
path: XML parse + per-scenario crop).

Usage: python bench/bench_argoverse.py [--quick] [--scenarios 200]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
sys.path.insert(0, str(REPO))

from rmpdata.converters.argoverse import av1, av1_map, av2  # noqa: E402
from rmpdata.converters.argoverse.writers import write_av2_scenarios  # noqa: E402
from rmpdata.engine.stage import PartTask  # noqa: E402


def best_of(repeats: int, fn: Callable[[], object]) -> float:
    """The fastest of ``repeats`` runs (seconds): the least disturbed by other processes."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def av2_api() -> tuple[Callable, Callable] | None:
    try:
        from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet
        from av2.map.map_api import ArgoverseStaticMap
    except ImportError:
        return None
    return load_argoverse_scenario_parquet, ArgoverseStaticMap.from_json


def bench_av2_files(label: str, scenario_files: list[Path], repeats: int) -> dict[str, float]:
    """Per-scenario seconds of plain read, rmpdata conversion and the official API on the same files."""
    map_files = [av2.map_path_for(p) for p in scenario_files]
    n = len(scenario_files)

    def plain() -> None:
        for scenario, map_path in zip(scenario_files, map_files):
            pq.read_table(scenario)
            with open(map_path, "rb") as handle:
                json.load(handle)

    task = PartTask(
        part="part-00000",
        inputs=tuple(str(f) for pair in zip(scenario_files, map_files) for f in pair),
        options={"centerline_points": 10},
    )

    def ours() -> None:
        av2.build_part(task, skip_corrupt=False)

    runs: dict[str, Callable[[], object]] = {"plain_ms": plain, "rmpdata_ms": ours}
    api = av2_api()
    if api is not None:
        load_scenario, load_map = api

        def official() -> None:
            for scenario, map_path in zip(scenario_files, map_files):
                load_scenario(scenario)
                load_map(map_path)

        runs["api_ms"] = official
    # Interleaved repeats, best of each: all three see the same machine load.
    best = {name: float("inf") for name in runs}
    for _ in range(repeats):
        for name, fn in runs.items():
            best[name] = min(best[name], best_of(1, fn))
    results: dict[str, float] = {"scenarios": n, **{k: v / n * 1e3 for k, v in best.items()}}
    print(f"AV2 {label}: {n} scenario(s), ms per scenario (best of {repeats})")
    print(f"  plain pyarrow + json read   {results['plain_ms']:8.2f}")
    print(
        f"  rmpdata conversion          {results['rmpdata_ms']:8.2f}   ({results['rmpdata_ms'] / results['plain_ms']:.2f}x plain)"
    )
    if "api_ms" in results:
        ratio = results["api_ms"] / results["rmpdata_ms"]
        results["speedup_vs_api"] = ratio
        verdict = "meets" if ratio >= 5 else "MISSES"
        print(
            f"  official av2 API load       {results['api_ms']:8.2f}   rmpdata is {ratio:.1f}x faster ({verdict} the 5x goal)"
        )
    else:
        print("  official av2 API            not installed (pip install --no-deps av2 ...), not measured")
    return results


def synthetic_av2(folder: Path, num: int) -> list[Path]:
    from rmpdata.synthetic import SceneConfig, generate_scenes

    # AV2 maps are sparse (2-14 vertices per lane boundary), so the synthetic map vertices are 5 m apart.
    config = SceneConfig.av2(map_spacing_m=5.0, drivable_area_spacing_m=2.0)
    written = []
    for start in range(0, num, 50):
        scenes = generate_scenes(min(50, num - start), seed=11, config=config, start_index=start)
        written += write_av2_scenarios(scenes, folder)
    return sorted(next(d.glob("scenario_*.parquet")) for d in written)


def grid_city_map(
    positions: np.ndarray, city: str, lane_length: float = 30.0, spacing: float = 4.0
) -> av1_map.VectorMap:
    """A dense synthetic city map covering ``positions``: parallel 10-vertex lanes every ``spacing`` m."""
    low = positions.min(axis=0) - 150.0
    high = positions.max(axis=0) + 150.0
    xs = np.arange(low[0], high[0], lane_length)
    ys = np.arange(low[1], high[1], spacing)
    starts = np.array(np.meshgrid(xs, ys)).reshape(2, -1).T
    num = starts.shape[0]
    along = np.linspace(0.0, lane_length * 0.95, 10)
    points = np.repeat(starts, 10, axis=0)
    points[:, 0] += np.tile(along, num)
    return av1_map.VectorMap.unconnected_lanes(
        city,
        np.arange(1, num + 1, dtype=np.int64),
        np.column_stack([points, np.full(points.shape[0], np.nan)]),
        np.arange(0, 10 * num + 1, 10, dtype=np.int64),
    )


def bench_av1(
    files: list[Path], repeats: int, tmp: Path, map_spacing: float, map_repeats: int
) -> dict[str, float]:
    import pandas as pd
    import polars as pl

    n = len(files)
    task = PartTask(part="part-00000", inputs=tuple(str(f) for f in files), options={})
    results: dict[str, float] = {"files": n}
    results["polars_scan_s"] = best_of(repeats, lambda: pl.scan_csv([str(f) for f in files]).collect())
    results["pandas_per_file_s"] = best_of(1, lambda: [pd.read_csv(f) for f in files])
    results["rmpdata_s"] = best_of(repeats, lambda: av1.build_part(task, skip_corrupt=False))

    frame = pl.scan_csv([str(f) for f in files]).collect()
    map_dir = tmp / "maps"
    lanes = 0
    for city in sorted(frame["CITY_NAME"].unique().to_list()):
        xy = frame.filter(pl.col("CITY_NAME") == city).select("X", "Y").to_numpy()
        vector_map = grid_city_map(xy, city, spacing=map_spacing)
        lanes += vector_map.num_lanes
        av1_map.write_vector_map(vector_map, map_dir / av1_map.map_file_name(city))
    map_task = PartTask(
        part="part-00000", inputs=task.inputs, options={"map_dir": str(map_dir), "map_radius": 100.0}
    )
    size_mb = sum(p.stat().st_size for p in map_dir.iterdir()) / 1e6
    start = time.perf_counter()
    output = av1.build_part(map_task, skip_corrupt=False)  # first run parses the XMLs (cached afterwards)
    results["rmpdata_with_map_cold_s"] = time.perf_counter() - start
    results["rmpdata_with_map_warm_s"] = best_of(
        map_repeats, lambda: av1.build_part(map_task, skip_corrupt=False)
    )
    polylines = output.tables["scenarios"].column("num_polylines").to_numpy()
    print(f"AV1: {n} real sequences, seconds for all (best of {repeats})")
    print(f"  plain polars scan of the CSVs        {results['polars_scan_s']:7.3f}")
    print(f"  pandas.read_csv per file (argoverse-api style) {results['pandas_per_file_s']:7.3f}")
    verdict = "meets" if results["rmpdata_s"] < 10 else "MISSES"
    print(
        f"  rmpdata conversion, no map           {results['rmpdata_s']:7.3f}   "
        f"({results['rmpdata_s'] / n * 1e3:.2f} ms per sequence, {results['rmpdata_s'] / results['polars_scan_s']:.1f}x plain; "
        f"{verdict} the < 10 s goal)"
    )
    print(
        f"  rmpdata with a synthetic city map ({lanes:,} lanes, {size_mb:.0f} MB XML): cold {results['rmpdata_with_map_cold_s']:.3f} "
        f"(incl. XML parse), warm {results['rmpdata_with_map_warm_s']:.3f}; median {statistics.median(polylines):.0f} lanes per scenario"
    )
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small run (< 30 s)")
    parser.add_argument("--scenarios", type=int, default=200, help="synthetic AV2 scenarios (default 200)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    num_synthetic = 10 if args.quick else args.scenarios
    copies = 10 if args.quick else 20
    figures: dict[str, object] = {"machine": "see docs/argoverse.md"}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        real_av2 = SHARED / "av2" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
        if real_av2.is_dir():
            scenario = next(real_av2.glob("scenario_*.parquet"))
            figures["av2_real"] = bench_av2_files(
                f"real sample (repeated {copies}x)", [scenario] * copies, repeats
            )
        else:
            print(f"AV2 real sample not found at {real_av2}; skipped")
        files = synthetic_av2(tmp / "av2", num_synthetic)
        figures["av2_synthetic"] = bench_av2_files("synthetic (project writer)", files, repeats)
        av1_dir = SHARED / "av1"
        if av1_dir.is_dir():
            figures["av1"] = bench_av1(
                av1.find_sequences([av1_dir]),
                repeats,
                tmp,
                map_spacing=32.0 if args.quick else 4.0,
                map_repeats=1 if args.quick else 3,
            )
        else:
            print(f"AV1 samples not found at {av1_dir}; skipped")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
