"""Benchmark suites: one split per corruption level, and a suite manifest (the input of robustness curves).

``rmpdata splits make DATASET -o OUT --family random_steps --levels 0,0.1,...,0.9`` writes
``OUT/random_steps-0.1/`` (a split) for every level and ``OUT/suite.json``: the family, the parent and
its manifest hash, the seed, and per level the split's path, pipeline and realised observed fraction.

Families and what a level means:

- ``random_steps``: the drop ratio in [0, 1];
- ``truncate``: the number of history steps kept (1 .. history);
- ``occlusion``: the length of one interior gap (1 .. history - 2; 0: no gap, the uncorrupted baseline);
- ``downsample``: keep every n-th step;
- ``noise``: the position standard deviation in metres (heading and velocity scale along: 0.2 rad/m and
  1 (m/s)/m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rmpdata.dataset import Dataset, atomic_write_json, manifest_sha256, open_dataset
from rmpdata.engine.choice import EngineLike
from rmpdata.errors import RmpdataError
from rmpdata.masking.config import (
    ConfigError,
    Downsample,
    GeneratorConfig,
    Noise,
    Occlusion,
    Pipeline,
    RandomSteps,
    Truncate,
)
from rmpdata.masking.distributions import IntDistribution
from rmpdata.masking.split import (
    MaskSummary,
    check_output_path,
    check_parent,
    check_pipeline_fits,
    run_mask_stage,
)
from rmpdata.storage import AnyPath, as_path

SUITE_FORMAT = "rmpdata-suite"
SUITE_MANIFEST = "suite.json"
FAMILIES: tuple[str, ...] = ("random_steps", "truncate", "occlusion", "downsample", "noise")
_INTEGER_FAMILIES = frozenset({"truncate", "occlusion", "downsample"})
#: A suite writes one split per level, so a level list (which a shared command line may carry) is bounded.
MAX_LEVELS = 256
#: Levels are ratios, step counts or noise scales (metres): nothing meaningful is larger.
MAX_LEVEL_VALUE = 1e6


def parse_levels(text: str) -> list[float]:
    """Parse a level list: ``"0,0.1,...,0.9"`` (a progression) or a plain comma list.

    ``a,b,...,z`` is the progression a, a + (b - a), ... up to z; ``a,...,z`` steps by 1.
    """
    items = [s.strip() for s in text.split(",") if s.strip()]
    if not items:
        raise ConfigError("--levels: no levels given")
    out: list[float] = []
    i = 0
    while i < len(items):
        item = items[i]
        if item == "...":
            if not out or i + 1 >= len(items):
                raise ConfigError(f"--levels {text!r}: '...' needs a level before and after it")
            step = out[-1] - out[-2] if len(out) >= 2 else 1.0
            end = _number(items[i + 1], text)
            if step <= 0 or end < out[-1]:
                raise ConfigError(f"--levels {text!r}: '...' needs an increasing progression")
            count = int(math.floor((end - out[-1]) / step + 1e-9))
            if len(out) + count > MAX_LEVELS:  # before materialising the progression
                raise ConfigError(
                    f"--levels {text!r}: the progression has {len(out) + count:,} levels; a suite has at "
                    f"most {MAX_LEVELS} (each level is a split)"
                )
            start = out[-1]
            out.extend(round(start + k * step, 10) for k in range(1, count + 1))
            if abs(out[-1] - end) > 1e-9:
                out.append(end)
            i += 2
            continue
        out.append(_number(item, text))
        i += 1
    if len(out) > MAX_LEVELS:
        raise ConfigError(f"--levels {text!r}: {len(out)} levels; a suite has at most {MAX_LEVELS}")
    if len(set(out)) != len(out):
        raise ConfigError(f"--levels {text!r}: levels repeat")
    return out


def _number(item: str, text: str) -> float:
    try:
        value = float(item)
    except ValueError as exc:
        raise ConfigError(f"--levels {text!r}: {item!r} is not a number") from exc
    if not math.isfinite(value) or abs(value) > MAX_LEVEL_VALUE:
        raise ConfigError(
            f"--levels {text!r}: {item!r} is not a level (a finite number of magnitude <= {MAX_LEVEL_VALUE:g})"
        )
    return value


#: What a level means, per family (``rmpdata splits make --help`` shows these).
LEVEL_MEANINGS: dict[str, str] = {
    "random_steps": "the share of history steps dropped, 0..1 (0: none)",
    "truncate": "the number of history steps kept, 1..history",
    "occlusion": "the length in steps of one interior gap, 0..history-2 (0: no gap)",
    "downsample": "keep every n-th history step, n >= 1 (1: all)",
    "noise": "the position noise std in metres (heading 0.2 rad and velocity 1 m/s per metre)",
}


def level_pipeline(family: str, level: float, *, agents: str = "all") -> Pipeline:
    """The pipeline of one suite level."""
    return Pipeline(
        generators=(level_generator(family, level, agents=agents),), name=level_name(family, level)
    )


def level_generator(family: str, level: float, *, agents: str = "all") -> GeneratorConfig:
    """The single generator of a suite level."""
    where = f"suite {family} level {level:g}"
    if family not in FAMILIES:
        raise ConfigError(f"unknown suite family {family!r}; families are {', '.join(FAMILIES)}")
    if family in _INTEGER_FAMILIES and float(level) != int(level):
        raise ConfigError(f"{where}: {family} levels are integers")
    if family == "random_steps":
        config: GeneratorConfig = RandomSteps(ratio=float(level), agents=agents)
    elif family == "truncate":
        config = Truncate(length=IntDistribution.fixed(int(level)), agents=agents)
    elif family == "occlusion":
        # Level 0 (no gap, the suite's uncorrupted baseline) is zero gaps: a gap itself is >= 1 step long.
        gaps = 1 if int(level) > 0 else 0
        config = Occlusion(
            gap_count=IntDistribution.fixed(gaps),
            gap_length=IntDistribution.fixed(max(int(level), 1)),
            agents=agents,
        )
    elif family == "downsample":
        config = Downsample(every=int(level), agents=agents)
    else:
        config = Noise(
            position_std=float(level),
            heading_std=0.2 * float(level),
            velocity_std=float(level),
            agents=agents,
        )
    config.check(where)
    return config


def level_name(family: str, level: float) -> str:
    """The directory name of a level: ``random_steps-0.3``, ``truncate-05``."""
    if family in _INTEGER_FAMILIES:
        return f"{family}-{int(level):02d}"
    return f"{family}-{level:g}"


@dataclass(frozen=True)
class SuiteSummary:
    """What ``make_suite`` wrote: the suite manifest and the split of every level."""

    path: AnyPath
    manifest: dict[str, Any]
    splits: list[MaskSummary]

    @property
    def ok(self) -> bool:
        """True when every split of the suite was written without a failed part."""
        return all(s.ok for s in self.splits)

    def describe(self) -> str:
        """A few human lines: the suite, and each level's observed fraction."""
        lines = [f"wrote suite {self.path} ({self.manifest['family']}, {len(self.splits)} levels)"]
        for entry in self.manifest["levels"]:
            fraction = entry["observed_fraction"]
            shown = "n/a" if fraction is None else f"{fraction:.3f}"
            lines.append(f"  {entry['name']}: observed fraction {shown}")
        return "\n".join(lines)


def check_suite_directory(out: AnyPath, level_names: list[str]) -> None:
    """Refuse a suite output that holds anything but this suite's own files (``RmpdataError`` saying why).

    Allowed: a new path, an empty directory, or a suite directory (``suite.json`` and level splits), which a
    re-run resumes. A user's folder (notes, a report, another dataset's parts) is never written into.

    Args:
        out: the suite directory.
        level_names: the directory name of every level's split.
    """
    if not out.exists():
        return
    if not out.is_dir():
        raise RmpdataError(f"{out}: the output exists and is a file, not a directory; name a new directory")
    entries = sorted(entry.name for entry in out.iterdir())
    if SUITE_MANIFEST in entries:
        return
    foreign = [name for name in entries if name not in level_names]
    if foreign:
        raise RmpdataError(
            f"{out}: the output directory is not empty and is not an rmpdata suite (no {SUITE_MANIFEST}; "
            f"holds {', '.join(foreign[:5])}); choose a new or empty directory"
        )


def make_suite(
    dataset: Dataset | Path | str,
    out: Path | str,
    *,
    family: str,
    levels: list[float] | str,
    seed: int = 0,
    agents: str = "all",
    workers: int = 1,
    progress: bool | None = None,
    overwrite: bool = False,
    validate_parent: bool = True,
    engine: EngineLike = None,
) -> SuiteSummary:
    """Write one split per level of ``family`` under ``out`` and ``out/suite.json`` (``rmpdata splits make``).

    Every level's config is checked against the dataset before the first split is written.
    """
    dataset = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    out_path = as_path(out)
    level_values = parse_levels(levels) if isinstance(levels, str) else [float(v) for v in levels]
    pipelines = [level_pipeline(family, v, agents=agents) for v in level_values]
    names = [p.name for p in pipelines]
    if len(set(names)) != len(names):
        clash = sorted({n for n in names if names.count(n) > 1})
        raise ConfigError(f"suite {family}: levels {levels!r} give the same split name(s) {', '.join(clash)}")
    check_output_path(dataset, out_path)
    for pipeline in pipelines:  # every level fits before the parent's validation pass
        check_pipeline_fits(pipeline, dataset, source=f"suite {family}")
    check_parent(dataset, validate_parent, progress)
    if (out_path / "manifest.json").is_file():
        raise RmpdataError(f"{out_path} is a dataset; a suite needs a directory of its own")
    check_suite_directory(out_path, names)
    splits: list[MaskSummary] = []
    entries: list[dict[str, Any]] = []
    for value, pipeline in zip(level_values, pipelines):
        summary = run_mask_stage(
            dataset,
            out_path / pipeline.name,
            pipeline,
            seed,
            workers=workers,
            progress=progress,
            overwrite=overwrite,
            engine=engine,
        )
        splits.append(summary)
        entries.append(
            {
                "level": int(value) if family in _INTEGER_FAMILIES else value,
                "name": pipeline.name,
                "path": pipeline.name,
                "ok": summary.ok,
                "pipeline": pipeline.to_json(),
                "observed_fraction": summary.observed_fraction,
                "observed_fraction_by_group": summary.realised["observed_fraction"],
            }
        )
    manifest = {
        "format": SUITE_FORMAT,
        "family": family,
        "agents": agents,
        "seed": int(seed),
        "parent": {"path": str(dataset.path), "manifest_sha256": manifest_sha256(dataset.path)},
        "levels": entries,
    }
    atomic_write_json(out_path / SUITE_MANIFEST, manifest)
    return SuiteSummary(path=out_path, manifest=manifest, splits=splits)
