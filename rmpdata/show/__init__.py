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

from rmpdata.show.animation import MAX_FRAMES, animate, frame_stride, save_scene
from rmpdata.show.draw import (
    MARGIN_M,
    OTHER_COLOUR,
    SDC_COLOUR,
    SIGNAL_COLOURS,
    TARGET_COLOUR,
    TYPE_COLOURS,
    draw_scene,
    scene,
)
from rmpdata.show.scene_data import SceneData, load_scene

__all__ = [
    "MARGIN_M",
    "MAX_FRAMES",
    "OTHER_COLOUR",
    "SDC_COLOUR",
    "SIGNAL_COLOURS",
    "TARGET_COLOUR",
    "TYPE_COLOURS",
    "SceneData",
    "animate",
    "draw_scene",
    "frame_stride",
    "load_scene",
    "save_scene",
    "scene",
]
