"""``rmpdata demo``: the whole pipeline on synthetic scenes, with no downloads.

Steps (each prints one line): generate synthetic WOMD-like scenes and write them as a dataset, validate
it, and print its summary. Later stages add their step here.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from rmpdata.dataset import DatasetWriter, part_name
from rmpdata.info import dataset_info, format_info
from rmpdata.validate import validate

SCENES_PER_PART = 16


@dataclass
class DemoResult:
    """Where the demo wrote each product, and whether every step succeeded."""

    out: Path
    products: dict[str, Path] = field(default_factory=dict)
    figures: dict[str, float] = field(default_factory=dict)
    ok: bool = True


def _step(message: str) -> None:
    print(f"[demo] {message}", flush=True)


def write_synthetic_dataset(
    out: Path, *, num_scenes: int, seed: int, scenes_per_part: int = SCENES_PER_PART, overwrite: bool = False
) -> Path:
    """Generate ``num_scenes`` WOMD-sized synthetic scenes and write them as a dataset at ``out``."""
    from rmpdata.synthetic import SceneConfig, generate_scenes

    config = SceneConfig.womd()
    writer = DatasetWriter(
        out,
        source="synthetic",
        stage="synthetic",
        config={
            "num_scenes": num_scenes,
            "seed": seed,
            "scenes_per_part": scenes_per_part,
            "scene": repr(config),
        },
        overwrite=overwrite,
    )
    for k, start in enumerate(range(0, num_scenes, scenes_per_part)):
        part = part_name(k)
        if writer.part_done(part):
            continue
        tables = generate_scenes(
            min(scenes_per_part, num_scenes - start), seed=seed, config=config, start_index=start
        )
        writer.write_part(part, tables, inputs=[f"synthetic:seed={seed}:scenes={start}.."])
    writer.finalize()
    return out


def run_demo(
    out: Path | str = "rmpdata-demo",
    *,
    num_scenes: int = 64,
    seed: int = 0,
    workers: int = 1,
    progress: bool | None = None,
    overwrite: bool = False,
) -> DemoResult:
    """Run every stage on synthetic scenes under ``out``; returns where each product is."""
    out = Path(out)
    if overwrite and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    result = DemoResult(out=out)
    started = time.perf_counter()

    dataset_dir = out / "dataset"
    write_synthetic_dataset(dataset_dir, num_scenes=num_scenes, seed=seed, overwrite=overwrite)
    result.products["dataset"] = dataset_dir
    _step(f"generated {num_scenes} synthetic WOMD-sized scenes -> {dataset_dir}")

    validate(dataset_dir)
    _step(f"validated {dataset_dir}: ok")
    print(format_info(dataset_info(dataset_dir)))

    result.figures["seconds"] = time.perf_counter() - started
    _step(f"done in {result.figures['seconds']:.1f} s; everything is under {out.resolve()}")
    return result
