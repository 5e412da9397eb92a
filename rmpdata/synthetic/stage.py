"""Writing a synthetic dataset: the stage worker and :func:`write_synthetic_dataset` (the ``rmpdata synthetic`` command is in :mod:`rmpdata.cli.synthetic`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rmpdata.engine.choice import EngineLike
    from rmpdata.engine.stage import PartOutput, PartTask, StageSummary
from rmpdata.synthetic.config import SceneConfig
from rmpdata.synthetic.scenes import generate_scenes

# --------------------------------------------------------------------------------------------------
# Writing a synthetic dataset (library function and the ``rmpdata synthetic`` command)

PRESETS: dict[str, Callable[..., SceneConfig]] = {
    "womd": SceneConfig.womd,
    "av1": SceneConfig.av1,
    "av2": SceneConfig.av2,
}


def _config_options(config: SceneConfig) -> dict[str, Any]:
    """``config`` as JSON-able options (tuples become lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def _config_from_options(options: dict[str, Any]) -> SceneConfig:
    fields = {f.name: f for f in dataclasses.fields(SceneConfig)}
    values: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v for k, v in options.items() if k in fields
    }
    return SceneConfig(**values)


def build_synthetic_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Stage worker: generate the scenes of one part (options: seed, start, count, config)."""
    from rmpdata.engine.stage import PartOutput

    del skip_corrupt  # generated scenes cannot be corrupt
    options = task.options
    tables = generate_scenes(
        int(options["count"]),
        seed=int(options["seed"]),
        config=_config_from_options(dict(options["config"])),
        start_index=int(options["start"]),
    )
    return PartOutput(tables=tables)


def write_synthetic_dataset(
    out: Path | str,
    num_scenes: int,
    *,
    seed: int = 0,
    config: SceneConfig | None = None,
    scenes_per_part: int = 16,
    workers: int = 1,
    progress: bool | None = None,
    overwrite: bool = False,
    engine: EngineLike = None,
) -> StageSummary:
    """Generate ``num_scenes`` scenes into a dataset directory at ``out`` (``scenes_per_part`` per part).

    Parts are generated in worker processes (``engine="ray"``: Ray tasks) and written atomically; a re-run
    resumes. ``out`` may be an object-store URI. The files depend on neither ``workers`` nor ``engine``.
    """
    from rmpdata.dataset import part_name
    from rmpdata.engine.stage import PartTask, run_stage

    if num_scenes < 1 or scenes_per_part < 1:
        raise ValueError("write_synthetic_dataset: num_scenes and scenes_per_part must be >= 1")
    cfg = config if config is not None else SceneConfig.womd()
    options = _config_options(cfg)
    tasks = [
        PartTask(
            part=part_name(k),
            inputs=(f"synthetic:seed={seed}:scenes={start}..{min(start + scenes_per_part, num_scenes) - 1}",),
            size_bytes=min(scenes_per_part, num_scenes - start),
            options={
                "seed": seed,
                "start": start,
                "count": min(scenes_per_part, num_scenes - start),
                "config": options,
            },
        )
        for k, start in enumerate(range(0, num_scenes, scenes_per_part))
    ]
    return run_stage(
        tasks,
        build_synthetic_part,
        out,
        source=cfg.source,
        stage="synthetic",
        config={"num_scenes": num_scenes, "seed": seed, "scenes_per_part": scenes_per_part, "scene": options},
        workers=workers,
        progress=progress,
        overwrite=overwrite,
        unit="part",
        engine=engine,
    )
