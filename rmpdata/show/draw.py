"""Drawing one scenario with matplotlib: the map, the tracks, a split's corruption, the predicted modes.

What is drawn is listed in :mod:`rmpdata.show`; :func:`draw_scene` draws a :class:`SceneData` as a
``Figure`` (Agg backend, no display, no pyplot state) and :func:`scene` loads and draws in one call. The
animation reuses the same pieces (:mod:`rmpdata.show.animation`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl

from rmpdata.arrays import FloatArray
from rmpdata.dataset import Dataset
from rmpdata.errors import RmpdataError
from rmpdata.show.scene_data import SceneData, load_scene

if TYPE_CHECKING:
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
    lines: dict[str, list[FloatArray]] = {}
    fills: dict[str, list[FloatArray]] = {}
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


def _box(x: float, y: float, heading: float, length: float, width: float) -> FloatArray:
    """The (4, 2) corners [m] of a box centred at ``(x, y)`` [m] with ``heading`` [rad], length and width [m]."""
    c, s = np.cos(heading), np.sin(heading)
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return corners @ np.array([[c, s], [-s, c]]) + [x, y]


def _limits(data: SceneData) -> tuple[float, float, float, float]:
    xmin, xmax, ymin, ymax = data.extent()
    # Square, with a margin: lanes and tracks keep their shape.
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    half = max(xmax - xmin, ymax - ymin) / 2 + MARGIN_M
    return cx - half, cx + half, cy - half, cy + half


def _segments(points: FloatArray) -> list[FloatArray]:
    """The finite runs, each (n, 2) with n >= 2, of a (T, 2) polyline [m] (a gap in validity breaks the line)."""
    finite = np.isfinite(points).all(axis=1)
    edges = np.flatnonzero(np.diff(np.r_[False, finite, False].astype(np.int8)))
    return [points[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= 2]


def _draw_tracks(ax: Any, data: SceneData, step: int | None = None) -> None:
    """Every track (all steps, or history up to ``step`` in an animation frame), in a few collections."""
    from matplotlib.collections import LineCollection, PolyCollection

    current = data.current_step if step is None else step
    is_split = data.observed_xy is not None
    history: list[tuple[FloatArray, str, float]] = []
    future: list[tuple[FloatArray, str, float]] = []
    dots: list[tuple[FloatArray, str, float]] = []
    dropped: list[FloatArray] = []
    switched: list[FloatArray] = []
    boxes: list[tuple[FloatArray, str]] = []
    points_here: list[tuple[FloatArray, str]] = []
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
        focus: ``all`` (the view covers every track) or ``targets`` (the targets and the SDC only).
    """
    return draw_scene(
        load_scene(
            dataset, scenario_id, split=split, predictions=predictions, max_modes=max_modes, focus=focus
        ),
        size_in=size_in,
    )
