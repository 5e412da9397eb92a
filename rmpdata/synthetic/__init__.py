"""Procedural driving scenes in the common schema, for the demo, the tests and the benchmarks.

A scene is a small road network and the agents that use it:

- a signalised main junction (four arms, or three for a T) whose arms run straight and then curve, with
  one to three lanes per direction, optional medians, bike lanes and dedicated left-turn lanes, crosswalks
  on every arm and split-phase traffic lights (green / arrow, yellow, all-red per arm in turn);
- a stop-controlled side street joining one arm at a T junction (stop sign, speed bump);
- sometimes an elevated freeway passing over the scene;
- every map kind of :data:`rmpdata.dataset.schema.POLYLINE_TYPES`: lane centres (WOMD lane types, speed limits,
  intersection flags), AV2-style lane boundaries with mark types, WOMD road lines and road edges, stop
  signs, crosswalks, speed bumps, driveways and drivable areas, densely sampled (0.5 m by default);
- vehicles, buses, motorcyclists and cyclists driving lane routes with an intelligent-driver model
  (accelerate, follow, brake for red lights and curves, stop at stop signs, turn through the junction),
  pedestrians walking sidewalks and crosswalks, parked cars and static objects; realistic sizes;
- one self-driving car (fully observed), up to eight fully observed moving targets, and the imperfections
  of real tracks on the others (late starts, early ends, gaps; agents leaving the map become invalid).

Every scene depends only on ``(seed, index)``: generating scenes 0..99 in one call or in chunks gives
identical tables, so workers can generate in parallel. Scenario ids are 16 hex characters of a SHA-256 of
``(seed, index)``. The geometry is built in a local frame and then rotated and translated to a random
world pose, as real datasets use city coordinates.

Modules, in dependency order: :mod:`~rmpdata.synthetic.config` (SceneConfig, presets, seeding),
:mod:`~rmpdata.synthetic.shapes` (local-frame geometry), :mod:`~rmpdata.synthetic.network` (the network's
types), :mod:`~rmpdata.synthetic.junctions` (connectors, crosswalks), :mod:`~rmpdata.synthetic.roads` (the
network and map), :mod:`~rmpdata.synthetic.lane_graph` (its connectivity as lane_graph rows),
:mod:`~rmpdata.synthetic.signals`, :mod:`~rmpdata.synthetic.driving` (routes and the driving model),
:mod:`~rmpdata.synthetic.agents` (placement), :mod:`~rmpdata.synthetic.scenes` (one scene, tables) and
:mod:`~rmpdata.synthetic.stage` (a dataset on disk).
"""

from rmpdata.synthetic.config import SceneConfig, scenario_id_for
from rmpdata.synthetic.scenes import generate_scene, generate_scenes, iter_scene_batches
from rmpdata.synthetic.stage import PRESETS, build_synthetic_part, write_synthetic_dataset

__all__ = [
    "PRESETS",
    "SceneConfig",
    "build_synthetic_part",
    "generate_scene",
    "generate_scenes",
    "iter_scene_batches",
    "scenario_id_for",
    "write_synthetic_dataset",
]
