"""``rmpdata demo``: the whole pipeline on synthetic scenes, with no downloads.

Steps (each prints one line): generate synthetic WOMD-sized scenes and write them as WOMD TFRecord files,
convert those with the WOMD converter, validate the dataset, compute relative motion, make an rmp70
split and print its realised observed fraction, write a completeness report of the dataset beside the
split, and score a constant-turn-rate baseline on the split with the official Waymo metrics.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from rmpdata.dataset import open_dataset
from rmpdata.dataset.info import dataset_info, format_info
from rmpdata.dataset.validate import validate
from rmpdata.engine.choice import EngineLike
from rmpdata.errors import RmpdataError

SCENES_PER_FILE = 16
#: What the demo writes under its output folder (``--overwrite`` deletes nothing else).
DEMO_PRODUCTS = frozenset({"womd", "dataset", "split-rmp70", "report", "predictions-baseline.parquet"})


@dataclass
class DemoResult:
    """Where the demo wrote each product, and whether every step succeeded."""

    out: Path
    products: dict[str, Path] = field(default_factory=dict)
    figures: dict[str, float] = field(default_factory=dict)
    ok: bool = True


def _step(message: str) -> None:
    print(f"[demo] {message}", flush=True)


def write_womd_files(
    out: Path, *, num_scenes: int, seed: int, scenes_per_file: int = SCENES_PER_FILE
) -> Path:
    """Generate ``num_scenes`` WOMD-sized synthetic scenes and write them as WOMD TFRecord shards in ``out``."""
    from rmpdata.converters.womd.writer import write_womd_shards
    from rmpdata.synthetic import SceneConfig, generate_scenes

    tables = generate_scenes(num_scenes, seed=seed, config=SceneConfig.womd())
    write_womd_shards(tables, out, num_shards=max(1, -(-num_scenes // scenes_per_file)), split="training")
    return out


def run_demo(
    out: Path | str = "rmpdata-demo",
    *,
    num_scenes: int = 64,
    seed: int = 0,
    workers: int = 1,
    progress: bool | None = None,
    overwrite: bool = False,
    engine: EngineLike = None,
) -> DemoResult:
    """Run every stage on synthetic scenes under ``out``; returns where each product is.

    ``engine`` (``local`` or ``ray``) runs the parts of convert, relative, mask and stats.
    """
    out = Path(out)
    if num_scenes < 1:
        raise RmpdataError(f"the demo needs at least one scene (got {num_scenes})")
    if out.exists():
        if not out.is_dir():
            raise RmpdataError(f"{out}: the output exists and is a file, not a folder; name a new folder")
        foreign = sorted(p.name for p in out.iterdir() if p.name not in DEMO_PRODUCTS)
        if foreign:
            raise RmpdataError(
                f"{out}: refusing to write the demo here, the folder holds things the demo did not write "
                f"({', '.join(foreign[:5])}); choose a new or empty folder"
            )
        if overwrite:
            shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RmpdataError(f"{out}: cannot create the output folder: {exc.strerror}") from exc
    result = DemoResult(out=out)
    started = time.perf_counter()

    native_dir = out / "womd"
    if not any(native_dir.glob("*.tfrecord-*")):
        write_womd_files(native_dir, num_scenes=num_scenes, seed=seed)
    result.products["womd"] = native_dir
    _step(f"wrote {num_scenes} synthetic WOMD-sized scenes as WOMD TFRecord files -> {native_dir}")

    from rmpdata.converters import convert

    dataset_dir = out / "dataset"
    summary = convert(
        "womd", [str(native_dir)], str(dataset_dir), workers=workers, progress=progress, engine=engine
    )
    result.products["dataset"] = dataset_dir
    result.ok &= summary.ok
    _step(f"converted with the WOMD converter -> {dataset_dir} ({summary.seconds:.1f} s)")

    validate(dataset_dir)
    _step(f"validated {dataset_dir}: ok")
    print(format_info(dataset_info(dataset_dir)))

    from rmpdata.features.relative import compute_relative_motion

    compute_relative_motion(
        dataset_dir, k=64, agents="targets", workers=workers, progress=progress, engine=engine
    )
    rows = open_dataset(dataset_dir).manifest["counts"]["rows"]["relative_motion"]
    _step(f"relative motion of every target to its 64 nearest map segments: {rows:,} rows in {dataset_dir}")

    from rmpdata.masking import mask_dataset

    split_dir = out / "split-rmp70"
    split = mask_dataset(
        dataset_dir, split_dir, preset="rmp70", seed=seed, workers=workers, progress=progress, engine=engine
    )
    result.ok &= split.ok
    result.products["split"] = split_dir
    fractions = split.realised["observed_fraction"]
    result.figures["split_observed_fraction"] = fractions.get("all") or 0.0
    _step(
        f"rmp70 split -> {split_dir}: observed fraction of history "
        + ", ".join(f"{group} {value:.3f}" for group, value in fractions.items() if value is not None)
    )

    from rmpdata.stats import make_report

    report = make_report(
        [dataset_dir, split_dir],
        out / "report",
        labels=["dataset", "split-rmp70"],
        workers=workers,
        engine=engine,
    )
    result.products["report"] = report.report_html
    _step(f"completeness report -> {report.report_html} (and {report.report_md.name}, tables, plots)")

    from rmpdata.baselines import predict_dataset
    from rmpdata.metrics.evaluate import evaluate
    from rmpdata.metrics.predictions import write_predictions

    predictions_path = out / "predictions-baseline.parquet"
    write_predictions(predict_dataset(str(split_dir)), predictions_path)
    scores = evaluate(predictions_path, dataset_dir, "waymo")
    averages = scores["averages"]
    result.figures.update({f"waymo_{k}": v for k, v in averages.items() if isinstance(v, float)})
    _step(
        f"constant-turn-rate baseline on the split, official Waymo metrics: minADE {averages['min_ade']:.2f} m, "
        f"minFDE {averages['min_fde']:.2f} m, miss rate {averages['miss_rate']:.3f}, mAP {averages['map']:.3f}, "
        f"Soft mAP {averages['soft_map']:.3f} ({predictions_path})"
    )

    result.figures["seconds"] = time.perf_counter() - started
    _step(f"done in {result.figures['seconds']:.1f} s; everything is under {out.resolve()}")
    return result
