"""The levels a robustness run scores: the splits of one or more benchmark suites (``rmpdata splits make``).

Each suite directory holds ``suite.json`` (family, parent, seed, and per level the split's path and its
realised observed fraction). A level is scored with the official metrics of its source, as ``rmpdata eval``
chooses them (:func:`rmpdata.metrics.evaluate.choose_metric`: ``womd`` -> ``waymo``, ``av1`` -> ``av1``,
``av2`` -> ``av2``, a synthetic dataset by its time layout).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rmpdata.dataset import manifest_sha256, open_dataset
from rmpdata.errors import RmpdataError
from rmpdata.masking.suite import FAMILIES, SUITE_FORMAT, SUITE_MANIFEST
from rmpdata.metrics.evaluate import choose_metric

#: Whether a larger level value means more corruption (truncate keeps the last k steps: fewer is worse).
CORRUPTION_GROWS_WITH_LEVEL: dict[str, bool] = {
    "random_steps": True,
    "truncate": False,
    "occlusion": True,
    "downsample": True,
    "noise": True,
}
#: What a level means, for axis labels and the report.
LEVEL_MEANING: dict[str, str] = {
    "random_steps": "share of history steps dropped",
    "truncate": "history steps kept (last k)",
    "occlusion": "length of one interior gap (steps)",
    "downsample": "every n-th history step kept",
    "noise": "position noise std (m)",
}
#: Steps between predicted points a metric wants (Waymo 2 Hz of a 10 Hz log; Argoverse every step).
PREDICTION_STRIDE = {"waymo": 5, "waymo-interactive": 5, "av1": 1, "av2": 1, "av2-multi": 1}


@dataclass(frozen=True)
class Level:
    """One split of a suite.

    Attributes:
        family: the suite's corruption family; level: its value (ratio, steps, metres).
        name: the split's directory name (``random_steps-0.3``), also the file name of external predictions.
        path: the split directory; manifest_sha256: its manifest's hash (a changed split is re-scored).
        observed_fraction: the realised observed share of history (None when the suite did not record it).
        order: rank from least to most corrupted within the family (0 is the reference level).
    """

    family: str
    level: float
    name: str
    path: Path
    manifest_sha256: str
    observed_fraction: float | None
    order: int


@dataclass(frozen=True)
class Suite:
    """A suite directory: its family, parent, metric, and levels from least to most corrupted."""

    path: Path
    family: str
    parent: dict[str, Any]
    metric: str
    levels: tuple[Level, ...]

    @property
    def reference(self) -> Level:
        """The least corrupted level: relative degradation is measured against it."""
        return self.levels[0]


def load_suite(path: Path | str, *, metric: str | None = None) -> Suite:
    """Read ``path/suite.json`` and check every level's split is there and complete.

    Raises:
        RmpdataError naming the suite and the level when something is missing or failed.
    """
    path = Path(path)
    manifest_path = path / SUITE_MANIFEST
    if not manifest_path.is_file():
        raise RmpdataError(
            f"{path}: not a benchmark suite (no {SUITE_MANIFEST}; make one with 'rmpdata splits make')"
        )
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise RmpdataError(f"{manifest_path}: unreadable suite manifest ({exc})") from None
    if manifest.get("format") != SUITE_FORMAT or manifest.get("family") not in FAMILIES:
        raise RmpdataError(
            f"{manifest_path}: not an rmpdata suite manifest (format {manifest.get('format')!r})"
        )
    family = manifest["family"]
    entries = manifest.get("levels") or []
    if not entries:
        raise RmpdataError(f"{manifest_path}: the suite has no levels")
    grows = CORRUPTION_GROWS_WITH_LEVEL[family]
    ordered = sorted(entries, key=lambda e: float(e["level"]) if grows else -float(e["level"]))
    levels = []
    for rank, entry in enumerate(ordered):
        split = path / entry["path"]
        if not entry.get("ok", True):
            raise RmpdataError(
                f"{path}: level {entry['name']} failed when the suite was made; re-run 'rmpdata splits make'"
            )
        if not (split / "manifest.json").is_file():
            raise RmpdataError(f"{path}: level {entry['name']}: split {split} is missing")
        if not open_dataset(split).manifest.get("complete", True):
            raise RmpdataError(f"{path}: level {entry['name']}: split {split} is incomplete")
        levels.append(
            Level(
                family=family,
                level=float(entry["level"]),
                name=str(entry["name"]),
                path=split,
                manifest_sha256=manifest_sha256(split),
                observed_fraction=entry.get("observed_fraction"),
                order=rank,
            )
        )
    metric = choose_metric(levels[0].path, metric)  # the source's own, or one that fits it
    return Suite(
        path=path,
        family=family,
        parent=dict(manifest.get("parent") or {}),
        metric=metric,
        levels=tuple(levels),
    )


def load_suites(paths: list[Path | str], *, metric: str | None = None) -> list[Suite]:
    """Several suites, one per family (two suites of one family would draw one curve twice)."""
    if not paths:
        raise RmpdataError("give at least one suite directory (from 'rmpdata splits make')")
    suites = [load_suite(p, metric=metric) for p in paths]
    families = [s.family for s in suites]
    for family in sorted(set(families)):
        if families.count(family) > 1:
            clash = [str(s.path) for s in suites if s.family == family]
            raise RmpdataError(f"suites {', '.join(clash)} are all {family}: give one suite per family")
    return suites
