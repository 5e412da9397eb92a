"""Animations and files of a scenario: an animation over the steps, and the file a user asked for.

:func:`animate` returns a ``FuncAnimation`` (tracks grow, boxes move, predictions appear from the current
step); :func:`save_scene` writes a PNG still, a GIF, or a self-contained HTML page, by the file suffix.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rmpdata.dataset import Dataset
from rmpdata.errors import RmpdataError
from rmpdata.show.draw import (
    _draw_map,
    _draw_predictions,
    _draw_tracks,
    _legend,
    _limits,
    _matplotlib,
    _new_figure,
    _title,
    draw_scene,
)
from rmpdata.show.scene_data import SceneData, load_scene

if TYPE_CHECKING:
    from matplotlib.animation import FuncAnimation

#: Frames of an animation at most (the steps are strided to fit).
MAX_FRAMES = 60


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
