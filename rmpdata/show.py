"""Pictures of one scenario: the map, every track's history and future, a split's corruption, predictions.

``scene(dataset, scenario_id)`` returns a matplotlib ``Figure`` (drawn with the Agg backend, no display
needed); ``animate(...)`` returns a ``FuncAnimation`` over the steps; ``save_scene(...)`` writes a PNG, a
GIF (Pillow writer) or a self-contained HTML page (every frame embedded), chosen by the file suffix
(``rmpdata show``).

What is drawn:

- map: lane centres (thin, dashed), lane boundaries and road lines (light grey), road edges (dark grey),
  crosswalks and speed bumps (filled), drivable areas (very light fill), stop signs (red octagons), and the
  traffic-signal states at the current step (red / yellow / green discs at the stop points);
- tracks: history (steps up to the current one) solid, future dashed, coloured by object type; targets in
  thick orange, the SDC in black; an oriented box (or a dot where the size is unknown) at the current step;
- a split (its agents carry ``gt_*``): the ground truth as a faint line and the observed states as dots over
  it, so what the corruption removed shows: dropped steps as small grey crosses on the truth, noise as dots
  off the line, id-switch fragments (observed id differs from the true one) as hollow squares;
- predictions: the K modes of each predicted track, line width and opacity by probability, with the
  probability written at each mode's end.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl

from rmpdata.dataset import Dataset, open_dataset
from rmpdata.errors import InputError, RmpdataError

if TYPE_CHECKING:
    from matplotlib.animation import FuncAnimation
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Colour of each object type (tracks that are neither targets nor the SDC).
TYPE_COLOURS: dict[str, str] = {
    "vehicle": "#1f77b4",
    "bus": "#17becf",
    "pedestrian": "#2ca02c",
    "cyclist": "#9467bd",
    "motorcyclist": "#8c564b",
    "riderless_bicycle": "#bcbd22",
}
OTHER_COLOUR = "#7f7f7f"
TARGET_COLOUR = "#ff7f0e"
SDC_COLOUR = "#000000"
SIGNAL_COLOURS = {"stop": "#d62728", "caution": "#ffbf00", "go": "#2ca02c"}
#: Margin around the tracks' extent, in metres.
MARGIN_M = 12.0
#: Frames of an animation at most (the steps are strided to fit).
MAX_FRAMES = 60

_LINE_STYLES: dict[str, dict[str, Any]] = {
    "lane_center": {"color": "#b0b0b0", "linewidth": 0.6, "linestyle": (0, (4, 3)), "zorder": 1},
    "lane_boundary": {"color": "#c8c8c8", "linewidth": 0.7, "zorder": 1},
    "road_line": {"color": "#c8c8c8", "linewidth": 0.8, "zorder": 1},
    "road_edge": {"color": "#505050", "linewidth": 1.2, "zorder": 2},
    "driveway": {"color": "#d8d8d8", "linewidth": 0.8, "zorder": 1},
}
_FILL_STYLES: dict[str, dict[str, Any]] = {
    "drivable_area": {"facecolor": "#f3f3f3", "edgecolor": "none", "zorder": 0},
    "crosswalk": {"facecolor": "#e0d8c0", "edgecolor": "#b0a890", "linewidth": 0.5, "zorder": 1},
    "speed_bump": {"facecolor": "#f5c6a0", "edgecolor": "none", "zorder": 1},
}


def _matplotlib() -> tuple[Any, Any]:
    try:
        import matplotlib
    except ImportError as exc:  # an optional extra
        raise RmpdataError("pictures need matplotlib: pip install 'rmpdata[plot]'") from exc
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return matplotlib, plt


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
    track_ids: np.ndarray
    object_type: np.ndarray
    is_target: np.ndarray
    is_sdc: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    length: np.ndarray
    width: np.ndarray
    observed_xy: np.ndarray | None
    switched: np.ndarray | None
    map_lines: list[tuple[str, np.ndarray]]
    signal_xy: np.ndarray
    signal_state: list[str]
    predictions: list[tuple[str, np.ndarray, np.ndarray]]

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


def _grid(agents: pl.DataFrame, num_steps: int, column: str, valid: str) -> np.ndarray:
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
    map_lines: list[tuple[str, np.ndarray]] = []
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
) -> list[tuple[str, np.ndarray, np.ndarray]]:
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


def _track_colour(data: SceneData, i: int) -> str:
    if data.is_sdc[i]:
        return SDC_COLOUR
    if data.is_target[i]:
        return TARGET_COLOUR
    return TYPE_COLOURS.get(str(data.object_type[i]), OTHER_COLOUR)


def _signal_colour(state: str) -> str:
    for key, colour in SIGNAL_COLOURS.items():
        if key in state:
            return colour
    return "#9e9e9e"


def _draw_map(ax: Any, data: SceneData, limits: tuple[float, float, float, float]) -> None:
    from matplotlib.collections import LineCollection, PolyCollection

    xmin, xmax, ymin, ymax = limits
    lines: dict[str, list[np.ndarray]] = {}
    fills: dict[str, list[np.ndarray]] = {}
    stops = []
    for kind, points in data.map_lines:
        inside = (
            (points[:, 0] >= xmin) & (points[:, 0] <= xmax) & (points[:, 1] >= ymin) & (points[:, 1] <= ymax)
        )
        if not inside.any():
            continue
        if kind == "stop_sign":
            stops.append(points[0])
        elif kind in _FILL_STYLES and len(points) >= 3:
            fills.setdefault(kind, []).append(points)
        else:
            lines.setdefault(kind if kind in _LINE_STYLES else "road_line", []).append(points)
    for kind, polygons in fills.items():
        ax.add_collection(PolyCollection(polygons, **_FILL_STYLES[kind]))
    for kind, segments in lines.items():
        ax.add_collection(LineCollection(segments, **_LINE_STYLES[kind]))
    if stops:
        stops_xy = np.array(stops)
        ax.scatter(
            stops_xy[:, 0], stops_xy[:, 1], marker="8", s=60, c="#d62728", edgecolors="white", zorder=6
        )
    if len(data.signal_xy):
        colours = [_signal_colour(s) for s in data.signal_state]
        ax.scatter(
            data.signal_xy[:, 0],
            data.signal_xy[:, 1],
            s=28,
            c=colours,
            edgecolors="black",
            linewidths=0.4,
            zorder=6,
        )


def _box(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return corners @ np.array([[c, s], [-s, c]]) + [x, y]


def _limits(data: SceneData) -> tuple[float, float, float, float]:
    xmin, xmax, ymin, ymax = data.extent()
    # Square, with a margin: lanes and tracks keep their shape.
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    half = max(xmax - xmin, ymax - ymin) / 2 + MARGIN_M
    return cx - half, cx + half, cy - half, cy + half


def _segments(points: np.ndarray) -> list[np.ndarray]:
    """The finite runs of a (T, 2) polyline (a gap in validity breaks the line)."""
    finite = np.isfinite(points).all(axis=1)
    edges = np.flatnonzero(np.diff(np.r_[False, finite, False].astype(np.int8)))
    return [points[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= 2]


def _draw_tracks(ax: Any, data: SceneData, step: int | None = None) -> None:
    """Every track (all steps, or history up to ``step`` in an animation frame), in a few collections."""
    from matplotlib.collections import LineCollection, PolyCollection

    current = data.current_step if step is None else step
    is_split = data.observed_xy is not None
    history: list[tuple[np.ndarray, str, float]] = []
    future: list[tuple[np.ndarray, str, float]] = []
    dots: list[tuple[np.ndarray, str, float]] = []
    dropped: list[np.ndarray] = []
    switched: list[np.ndarray] = []
    boxes: list[tuple[np.ndarray, str]] = []
    points_here: list[tuple[np.ndarray, str]] = []
    for i in range(len(data.track_ids)):
        colour = _track_colour(data, i)
        important = bool(data.is_target[i] or data.is_sdc[i])
        width = 2.2 if important else 1.0
        truth = data.xy[i]
        history += [(seg, colour, width) for seg in _segments(truth[: current + 1])]
        if step is None:
            future += [(seg, colour, width * 0.8) for seg in _segments(truth[current:])]
        if data.observed_xy is not None:
            observed = data.observed_xy[i, : current + 1]
            seen = np.isfinite(observed).all(axis=1)
            dots.append((observed[seen], colour, 7.0 if important else 4.0))
            lost = ~seen & np.isfinite(truth[: current + 1]).all(axis=1)
            dropped.append(truth[: current + 1][lost])
            if data.switched is not None:
                switched.append(observed[data.switched[i, : current + 1] & seen])
        here = (
            data.observed_xy[i, current] if data.observed_xy is not None and step is None else truth[current]
        )
        if not np.isfinite(here).all():
            continue
        length, w, heading = data.length[i], data.width[i], data.heading[i, current]
        if np.isfinite(length) and np.isfinite(w) and np.isfinite(heading) and length > 0 and w > 0:
            boxes.append((_box(here[0], here[1], heading, length, w), colour))
        else:
            points_here.append((here, colour))
        if important and step is None:
            track = str(data.track_ids[i])
            label = "SDC" if data.is_sdc[i] else f"target {track if len(track) <= 10 else '…' + track[-6:]}"
            ax.annotate(label, here, xytext=(4, 4), textcoords="offset points", fontsize=6.5, zorder=8)
    if history:
        ax.add_collection(
            LineCollection(
                [h[0] for h in history],
                colors=[h[1] for h in history],
                linewidths=[h[2] for h in history],
                alpha=0.3 if is_split else 1.0,
                zorder=3,
            )
        )
    if future:
        ax.add_collection(
            LineCollection(
                [f[0] for f in future],
                colors=[f[1] for f in future],
                linewidths=[f[2] for f in future],
                linestyles="--",
                alpha=0.7,
                zorder=3,
            )
        )
    if dots:
        xy = np.concatenate([d[0] for d in dots])
        colours = [d[1] for d in dots for _ in range(len(d[0]))]
        sizes = np.concatenate([np.full(len(d[0]), d[2]) for d in dots])
        if len(xy):
            ax.scatter(xy[:, 0], xy[:, 1], s=sizes, c=colours, linewidths=0, zorder=5)
    if dropped and sum(len(d) for d in dropped):
        xy = np.concatenate(dropped)
        ax.scatter(xy[:, 0], xy[:, 1], s=9, marker="x", color="#9e9e9e", linewidths=0.6, zorder=4)
    if switched and sum(len(d) for d in switched):
        xy = np.concatenate(switched)
        ax.scatter(
            xy[:, 0],
            xy[:, 1],
            s=22,
            marker="s",
            facecolors="none",
            edgecolors="#e377c2",
            linewidths=0.9,
            zorder=6,
        )
    if boxes:
        ax.add_collection(
            PolyCollection(
                [b[0] for b in boxes],
                facecolors=[b[1] for b in boxes],
                edgecolors="black",
                linewidths=0.4,
                alpha=0.85,
                zorder=7,
            )
        )
    if points_here:
        xy = np.array([p[0] for p in points_here])
        ax.scatter(
            xy[:, 0],
            xy[:, 1],
            s=16,
            c=[p[1] for p in points_here],
            edgecolors="black",
            linewidths=0.4,
            zorder=7,
        )


def _draw_predictions(ax: Any, data: SceneData) -> None:
    for _, modes, probability in data.predictions:
        finite = np.isfinite(probability)
        peak = probability[finite].max() if finite.any() else 1.0
        for k in range(modes.shape[0]):
            p = probability[k]
            weight = (p / peak) if np.isfinite(p) and peak > 0 else 0.6
            ax.plot(
                modes[k, :, 0],
                modes[k, :, 1],
                color="#d62728",
                lw=0.6 + 1.8 * weight,
                alpha=0.25 + 0.7 * weight,
                zorder=6,
            )
            if np.isfinite(p):
                ax.annotate(
                    f"{p:.2f}",
                    modes[k, -1],
                    xytext=(2, 2),
                    textcoords="offset points",
                    fontsize=6,
                    color="#a01010",
                    zorder=8,
                )


def _legend(ax: Any, data: SceneData) -> None:
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color=TARGET_COLOUR, lw=2.2, label="target"),
        Line2D([], [], color=SDC_COLOUR, lw=2.2, label="SDC"),
        Line2D([], [], color=TYPE_COLOURS["vehicle"], lw=1, label="history"),
        Line2D([], [], color=TYPE_COLOURS["vehicle"], lw=1, ls="--", label="future"),
    ]
    if any(kind == "stop_sign" for kind, _ in data.map_lines):
        handles.append(
            Line2D([], [], color="#d62728", marker="8", ls="", ms=6, mec="white", label="stop sign")
        )
    if len(data.signal_xy):
        handles.append(
            Line2D(
                [],
                [],
                color=SIGNAL_COLOURS["stop"],
                marker="o",
                ls="",
                ms=4,
                mec="black",
                label="signal (state)",
            )
        )
    if data.observed_xy is not None:
        handles += [
            Line2D([], [], color=OTHER_COLOUR, marker="o", ls="", ms=3, label="observed"),
            Line2D([], [], color="#9e9e9e", marker="x", ls="", ms=4, label="dropped (truth)"),
        ]
        if data.switched is not None:
            handles.append(
                Line2D([], [], color="#e377c2", marker="s", ls="", ms=4, mfc="none", label="id switch")
            )
    if data.predictions:
        handles.append(Line2D([], [], color="#d62728", lw=1.5, label="predicted modes"))
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.85)


def _new_figure(size_in: float = 8.0) -> tuple[Figure, Axes]:
    _, plt = _matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    del plt  # the Figure is made without pyplot's global state, so nothing leaks between calls
    figure = Figure(figsize=(size_in, size_in), dpi=100)
    FigureCanvasAgg(figure)  # a canvas to render into (pixels, savefig) without pyplot
    figure.subplots_adjust(left=0.1, right=0.97, bottom=0.07, top=0.95)
    return figure, figure.add_subplot()


def _title(data: SceneData, step: int | None = None) -> str:
    where = f"step {step} / {data.num_steps - 1}" if step is not None else f"current step {data.current_step}"
    split = ", split (observed over truth)" if data.observed_xy is not None else ""
    return f"{data.source} scenario {data.scenario_id}: {len(data.track_ids)} tracks, {where}{split}"


def draw_scene(data: SceneData, *, size_in: float = 8.0) -> Figure:
    """The picture of :class:`SceneData` (a matplotlib ``Figure``)."""
    figure, ax = _new_figure(size_in)
    limits = _limits(data)
    _draw_map(ax, data, limits)
    _draw_tracks(ax, data)
    _draw_predictions(ax, data)
    _legend(ax, data)
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(_title(data), fontsize=9)
    return figure


def scene(
    dataset: Dataset | Path | str,
    scenario_id: str,
    *,
    split: Dataset | Path | str | None = None,
    predictions: Path | str | pl.DataFrame | None = None,
    max_modes: int = 6,
    size_in: float = 8.0,
    focus: str = "all",
) -> Figure:
    """One scenario as a matplotlib ``Figure``: map, tracks, (split) corruption, (predictions) modes.

    Args:
        dataset: a dataset or split directory (a split shows its observed states over its truth).
        scenario_id: the scenario to draw.
        split: a split of ``dataset`` whose corruption to show over the truth.
        predictions: a predictions Parquet (or a submission file, or a DataFrame); its modes are drawn.
        max_modes: modes drawn per track at most.
        size_in: figure width and height in inches (100 dpi).
    """
    return draw_scene(
        load_scene(dataset, scenario_id, split=split, predictions=predictions, max_modes=max_modes),
        size_in=size_in,
    )


def frame_stride(num_steps: int, max_frames: int) -> int:
    """Steps per animation frame: at most ``max_frames`` frames (each shown for ``stride`` x 0.1 s)."""
    return max(1, int(np.ceil(num_steps / max_frames)))


def animate(data: SceneData, *, size_in: float = 7.0, max_frames: int = MAX_FRAMES) -> FuncAnimation:
    """A ``FuncAnimation`` over the steps (strided to at most ``max_frames``): tracks grow, boxes move."""
    _matplotlib()
    from matplotlib.animation import FuncAnimation

    figure, ax = _new_figure(size_in)
    figure.set_dpi(80)
    limits = _limits(data)
    stride = frame_stride(data.num_steps, max_frames)
    steps: Sequence[int] = list(range(0, data.num_steps, stride))
    if steps[-1] != data.num_steps - 1:
        steps = [*steps, data.num_steps - 1]
    # The map is drawn once; each frame replaces only the artists the tracks added.
    _draw_map(ax, data, limits)
    _legend(ax, data)
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])
    ax.set_aspect("equal")
    static = set(ax.get_children())

    def frame(step: int) -> list:
        for artist in [a for a in ax.get_children() if a not in static]:
            try:
                artist.remove()
            except (NotImplementedError, ValueError):
                pass
        _draw_tracks(ax, data, step=step)
        if step >= data.current_step:
            _draw_predictions(ax, data)
        ax.set_title(_title(data, step), fontsize=9)
        return []

    return FuncAnimation(figure, frame, frames=steps, interval=100 * stride, blit=False)


#: matplotlib's player buttons use Font Awesome icons from a CDN; plain glyphs keep the page offline.
_BUTTON_GLYPHS = {
    "fa fa-play fa-flip-horizontal": "&#9664;",
    "fa fa-fast-backward": "&#9198;",
    "fa fa-fast-forward": "&#9197;",
    "fa fa-step-backward": "&#9664;&#10073;",
    "fa fa-step-forward": "&#10073;&#9654;",
    "fa fa-minus": "&minus;",
    "fa fa-plus": "+",
    "fa fa-pause": "&#10074;&#10074;",
    "fa fa-play": "&#9654;",
}


def _offline(page: str) -> str:
    """The animation page without its one network reference (the icon font's stylesheet)."""
    import re

    page = re.sub(r"<link[^>]*font-awesome[^>]*>", "", page)
    for css, glyph in _BUTTON_GLYPHS.items():
        page = page.replace(f'<i class="{css}"></i>', glyph)
    return page


def save_scene(
    dataset: Dataset | Path | str,
    scenario_id: str,
    out: Path | str,
    *,
    split: Dataset | Path | str | None = None,
    predictions: Path | str | None = None,
    max_modes: int = 6,
    focus: str = "all",
    max_frames: int = MAX_FRAMES,
) -> Path:
    """Write the scenario's picture to ``out``: ``.png`` (still), ``.gif`` or ``.html`` (animation).

    The HTML page is self-contained (frames embedded as base64 PNG, no network). Written atomically.
    """
    from rmpdata.dataset import atomic_write_bytes

    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".png", ".gif", ".html", ".htm"):
        raise RmpdataError(f"{out}: choose a .png, .gif or .html output")
    data = load_scene(
        dataset, scenario_id, split=split, predictions=predictions, max_modes=max_modes, focus=focus
    )
    if suffix == ".png":
        import io

        buffer = io.BytesIO()
        draw_scene(data).savefig(buffer, format="png")
        atomic_write_bytes(out, buffer.getvalue())
        return out
    animation = animate(data, max_frames=max_frames)
    if suffix == ".gif":
        from matplotlib.animation import PillowWriter

        try:
            import PIL  # noqa: F401  (matplotlib's GIF writer needs Pillow)
        except ImportError as exc:
            raise RmpdataError("a GIF needs Pillow (pip install pillow); .html needs nothing more") from exc
        tmp = out.with_name(f".{out.name}.tmp.gif")
        fps = max(1, round(10 / frame_stride(data.num_steps, max_frames)))  # real time: 10 steps per second
        animation.save(tmp, writer=PillowWriter(fps=fps))
        atomic_write_bytes(out, tmp.read_bytes())
        tmp.unlink()
        return out
    page = _offline(animation.to_jshtml(default_mode="once"))
    html = (
        "<!doctype html><html><head><meta charset='utf-8'>"
        f"<title>{data.source} scenario {data.scenario_id}</title></head><body>{page}</body></html>\n"
    )
    atomic_write_bytes(out, html.encode())
    return out
