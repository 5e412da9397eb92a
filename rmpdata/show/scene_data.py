"""One scenario's arrays, ready to draw: :class:`SceneData` and :func:`load_scene`.

Reads the scenario's tracks (from a split when given: its observed states over its ground truth, and the
observed rows whose id is not the true one), its map polylines, its traffic signals at the current step
and, when given, the predicted modes of its tracks (a predictions Parquet or any submission file).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from rmpdata.arrays import BoolArray, FloatArray, ObjectArray
from rmpdata.dataset import Dataset, open_dataset
from rmpdata.errors import InputError


@dataclass
class SceneData:
    """One scenario's arrays, ready to draw.

    Attributes:
        scenario_id, source: what it is.
        current_step: the last observed step; ``num_steps`` steps in all.
        track_ids: (N,) observed-track labels (the true id on a split).
        object_type: (N,) object types.
        is_target, is_sdc: (N,) flags.
        xy: (N, T, 2) world positions in metres (the truth on a split), NaN where not valid.
        heading: (N, T) radians; length, width: (N,) metres (NaN where unknown).
        observed_xy: (N, T, 2) what a split observed (NaN where dropped); ``None`` for a plain dataset.
        switched: (N, T) observed rows whose id is not the true one (id-switch fragments); ``None`` if none.
        map_lines: ``(polyline_type, (P, 2) points)`` per polyline.
        signals: (S, 3) ``x, y`` and a state index per signal at the current step; ``signal_states`` names.
        predictions: per predicted track, ``(track_id, (K, P, 2) modes, (K,) probabilities)``.
    """

    scenario_id: str
    source: str
    num_steps: int
    current_step: int
    track_ids: ObjectArray
    object_type: ObjectArray
    is_target: BoolArray
    is_sdc: BoolArray
    xy: FloatArray
    heading: FloatArray
    length: FloatArray
    width: FloatArray
    observed_xy: FloatArray | None
    switched: BoolArray | None
    map_lines: list[tuple[str, FloatArray]]
    signal_xy: FloatArray
    signal_state: list[str]
    predictions: list[tuple[str, FloatArray, FloatArray]]

    #: ``all``: the view covers every track; ``targets``: the targets and the SDC only (a closer look).
    focus: str = "all"

    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of every valid track position (truth, observed, predictions)."""
        keep = (
            (self.is_target | self.is_sdc)
            if self.focus == "targets" and (self.is_target | self.is_sdc).any()
            else slice(None)
        )
        pieces = [self.xy[keep].reshape(-1, 2)]
        if self.observed_xy is not None:
            pieces.append(self.observed_xy[keep].reshape(-1, 2))
        pieces += [modes.reshape(-1, 2) for _, modes, _ in self.predictions]
        points = np.concatenate(pieces)
        points = points[np.isfinite(points).all(axis=1)]
        if points.size == 0:
            raise InputError("scenario has no valid track state to draw", scenario_id=self.scenario_id)
        return (
            float(points[:, 0].min()),
            float(points[:, 0].max()),
            float(points[:, 1].min()),
            float(points[:, 1].max()),
        )


def _polars(table: Any) -> pl.DataFrame:
    """An Arrow table as a polars DataFrame."""
    frame = pl.from_arrow(table)
    assert isinstance(frame, pl.DataFrame)
    return frame


def _grid(agents: pl.DataFrame, num_steps: int, column: str, valid: str) -> FloatArray:
    """``column`` as a (tracks, num_steps) float64 grid, NaN where ``valid`` is not true."""
    values = agents[column].cast(pl.Float64).to_numpy().astype(np.float64)
    values = np.where(agents[valid].fill_null(False).to_numpy(), values, np.nan)
    return values.reshape(-1, num_steps)


def load_scene(
    dataset: Dataset | Path | str,
    scenario_id: str,
    *,
    split: Dataset | Path | str | None = None,
    predictions: Path | str | pl.DataFrame | None = None,
    max_modes: int = 6,
    focus: str = "all",
) -> SceneData:
    """Read one scenario (from ``split`` when given: its observed states over its ground truth)."""
    if focus not in ("all", "targets"):
        raise ValueError(f"focus must be 'all' or 'targets', got {focus!r}")
    ds = open_dataset(dataset)
    try:
        base = ds.scenario(scenario_id)
    except KeyError as exc:
        raise InputError(f"no scenario {scenario_id!r} in this dataset", file=str(ds.path)) from exc
    tracks_from = base
    if split is not None:
        split_ds = open_dataset(split)
        try:
            tracks_from = split_ds.scenario(scenario_id, ["agents"])
        except KeyError as exc:
            raise InputError(f"no scenario {scenario_id!r} in this split", file=str(split_ds.path)) from exc
    info = base.info
    num_steps, current = int(info["num_steps"]), int(info["current_step"])
    agents = _polars(tracks_from.tables["agents"]).sort("track_index", "step")
    is_split = "gt_valid" in agents.columns
    first = agents.filter(pl.col("step") == 0)
    if is_split:
        xy = np.stack(
            [_grid(agents, num_steps, "gt_x", "gt_valid"), _grid(agents, num_steps, "gt_y", "gt_valid")], -1
        )
        heading = _grid(agents, num_steps, "gt_heading", "gt_valid")
        observed = np.stack(
            [_grid(agents, num_steps, "x", "valid"), _grid(agents, num_steps, "y", "valid")], -1
        )
        switched_rows = (
            agents["valid"].fill_null(False) & (agents["track_id"] != agents["gt_track_id"]).fill_null(False)
        ).to_numpy()
        switched = switched_rows.reshape(-1, num_steps)
        track_ids = first["gt_track_id"].fill_null(first["track_id"]).to_numpy()
    else:
        xy = np.stack([_grid(agents, num_steps, "x", "valid"), _grid(agents, num_steps, "y", "valid")], -1)
        heading = _grid(agents, num_steps, "heading", "valid")
        observed, switched = None, None
        track_ids = first["track_id"].to_numpy()
    size = agents.filter(pl.col("step") == current)
    map_lines: list[tuple[str, FloatArray]] = []
    if "map" in base.tables and base.tables["map"].num_rows:
        map_frame = _polars(base.tables["map"]).sort("polyline_index", "point_index")
        xs, ys = map_frame["x"].to_numpy(), map_frame["y"].to_numpy()
        starts = np.flatnonzero(np.r_[True, np.diff(map_frame["polyline_index"].to_numpy()) != 0])
        ends = np.r_[starts[1:], map_frame.height]
        types = map_frame["polyline_type"].to_numpy()
        map_lines = [(str(types[a]), np.column_stack([xs[a:b], ys[a:b]])) for a, b in zip(starts, ends)]
    signal_xy = np.zeros((0, 2))
    signal_state: list[str] = []
    if "signals" in base.tables and base.tables["signals"].num_rows:
        signals = _polars(base.tables["signals"]).filter(pl.col("step") == current)
        signals = signals.filter(pl.col("stop_x").is_not_null() & pl.col("stop_y").is_not_null())
        signal_xy = np.column_stack([signals["stop_x"].to_numpy(), signals["stop_y"].to_numpy()])
        signal_state = [str(s) for s in signals["state"].to_list()]
    return SceneData(
        scenario_id=scenario_id,
        source=str(info.get("source") or ds.source),
        num_steps=num_steps,
        current_step=current,
        track_ids=np.asarray(track_ids, dtype=object),
        object_type=first["object_type"].fill_null("unknown").to_numpy(),
        is_target=first["is_target"].fill_null(False).to_numpy(),
        is_sdc=first["is_sdc"].fill_null(False).to_numpy(),
        xy=xy,
        heading=heading,
        length=size["length"].cast(pl.Float64).fill_null(np.nan).to_numpy()
        if size.height == len(first)
        else np.full(len(first), np.nan),
        width=size["width"].cast(pl.Float64).fill_null(np.nan).to_numpy()
        if size.height == len(first)
        else np.full(len(first), np.nan),
        observed_xy=observed,
        switched=switched if switched is not None and switched.any() else None,
        map_lines=map_lines,
        signal_xy=signal_xy,
        signal_state=signal_state,
        predictions=_load_predictions(predictions, scenario_id, max_modes),
        focus=focus,
    )


def _load_predictions(
    predictions: Path | str | pl.DataFrame | None, scenario_id: str, max_modes: int
) -> list[tuple[str, FloatArray, FloatArray]]:
    if predictions is None:
        return []
    if isinstance(predictions, pl.DataFrame):
        frame = predictions.filter(pl.col("scenario_id") == scenario_id)
    else:
        path = Path(predictions)
        if not path.is_file():
            raise InputError("predictions file not found", file=str(path))
        from rmpdata.metrics.submission import read_any

        loaded = read_any(path)
        lazy = pl.scan_parquet(str(loaded)) if isinstance(loaded, Path) else _polars(loaded).lazy()
        frame = lazy.filter(pl.col("scenario_id") == scenario_id).collect()
    if frame.height == 0:
        raise InputError("the predictions have no rows for this scenario", scenario_id=scenario_id)
    prob_column = (
        "probability"
        if "probability" in frame.columns
        else ("confidence" if "confidence" in frame.columns else None)
    )
    out = []
    for (track_id,), rows in frame.sort("track_id", "mode").group_by(["track_id"], maintain_order=True):
        rows = rows.head(max_modes)
        modes = np.stack(
            [
                np.column_stack([np.asarray(x, float), np.asarray(y, float)])
                for x, y in zip(rows["x"], rows["y"])
            ]
        )
        probability = (
            rows[prob_column].cast(pl.Float64).fill_null(np.nan).to_numpy()
            if prob_column
            else np.full(rows.height, np.nan)
        )
        out.append((str(track_id), modes, probability))
    return out
