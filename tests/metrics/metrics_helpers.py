"""Small hand-built Waymo ground truth and predictions for the metric tests, and converted samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sample_data import sample_path

from rmpdata.cli import main
from rmpdata.metrics.waymo import TYPE_VEHICLE, WaymoGroundTruth, WaymoMetricsConfig, WaymoPredictionBatch

P = 16


def straight_track(
    speed: float = 12.0,
    heading: float = 0.0,
    start: tuple[float, float] = (0.0, 0.0),
    length: float = 4.0,
    width: float = 2.0,
) -> dict[str, np.ndarray]:
    """A track at the current step + 16 prediction steps moving straight at ``speed`` m/s."""
    t = np.concatenate(([0.0], (np.arange(P) + 1) * 0.5))
    x = start[0] + speed * t * np.cos(heading)
    y = start[1] + speed * t * np.sin(heading)
    return {
        "valid": np.ones(P + 1, dtype=bool),
        "xy": np.stack([x, y], axis=-1),
        "heading": np.full(P + 1, heading),
        "length": np.full(P + 1, length),
        "width": np.full(P + 1, width),
        "speed": speed,
    }


def make_gt(
    tracks: list[dict],
    scenario_index: list[int] | None = None,
    object_type: int = TYPE_VEHICLE,
    trajectory_type: int = 1,
) -> WaymoGroundTruth:
    n = len(tracks)
    valid = np.stack([t["valid"] for t in tracks])
    return WaymoGroundTruth(
        scenario_index=np.asarray(scenario_index if scenario_index is not None else [0] * n, dtype=np.int64),
        valid=valid,
        xy=np.stack([t["xy"] for t in tracks]),
        heading=np.stack([t["heading"] for t in tracks]),
        length=np.where(valid, np.stack([t["length"] for t in tracks]), 0.0),
        width=np.where(valid, np.stack([t["width"] for t in tracks]), 0.0),
        speed=np.array([t["speed"] for t in tracks], dtype=np.float64),
        object_type=np.full(n, object_type, dtype=np.int8),
        trajectory_type=np.full(n, trajectory_type, dtype=np.int8),
    )


def make_preds(
    rows: list[int], modes: list[list[np.ndarray]], confidence: list[list[float]] | None = None
) -> WaymoPredictionBatch:
    """``modes[a]`` is a list of (16, 2) arrays for sample a (padded to the largest K)."""
    k = max(len(m) for m in modes)
    xy = np.zeros((len(rows), k, P, 2))
    conf = np.zeros((len(rows), k))
    valid = np.zeros((len(rows), k), dtype=bool)
    for a, ms in enumerate(modes):
        for j, m in enumerate(ms):
            xy[a, j] = m
            valid[a, j] = True
            conf[a, j] = confidence[a][j] if confidence else 1.0 / len(ms)
    return WaymoPredictionBatch(np.asarray(rows, dtype=np.int64), xy, conf, valid)


def exact_config(**overrides: object) -> WaymoMetricsConfig:
    """Challenge config without the float32 rounding, for exact arithmetic in boundary tests."""
    return WaymoMetricsConfig(float32_like_official=False, **overrides)  # type: ignore[arg-type]


def convert_sample(shared_data: Path, out: Path, source: str, relative_path: str) -> Path:
    """Convert one file or directory of the shared sample data (``source`` converter) into ``out / "ds"``."""
    from rmpdata.converters import convert

    dataset = out / "ds"
    convert(source, [str(sample_path(shared_data, relative_path))], str(dataset), progress=False)
    return dataset


def cli_eval(predictions: Path | str, dataset: Path | str, *options: str) -> int:
    """Exit code of ``rmpdata eval --predictions PREDICTIONS --dataset DATASET OPTIONS...``."""
    return main(["eval", "--predictions", str(predictions), "--dataset", str(dataset), *options])


def cli_export(predictions: Path | str, fmt: str, out: Path | str, *options: str) -> int:
    """Exit code of ``rmpdata export-submission --predictions PREDICTIONS --format FMT -o OUT OPTIONS...``."""
    return main(
        ["export-submission", "--predictions", str(predictions), "--format", fmt, "-o", str(out), *options]
    )
