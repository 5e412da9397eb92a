"""Procedural driving scenes in the common schema, for the demo, the tests and the benchmarks.

See :mod:`rmpdata.synthetic.scenes` for the scene model; ``rmpdata synthetic`` is in :mod:`rmpdata.cli.synthetic`.
"""

from rmpdata.synthetic.scenes import (
    PRESETS,
    SceneConfig,
    build_synthetic_part,
    generate_scene,
    generate_scenes,
    iter_scene_batches,
    scenario_id_for,
    write_synthetic_dataset,
)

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
