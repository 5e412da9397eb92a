"""Statistics of a masking split agree with the figures the split's own manifest records."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest
from stats_scenes import write_synthetic

import rmpdata
from rmpdata.stats import ReportConfig, iter_dataset_completeness, make_report


def _agents(path: Path) -> pl.DataFrame:
    return pl.concat([a for _, a, _ in iter_dataset_completeness(rmpdata.open(path))])


@pytest.fixture(scope="module")
def parent_and_split(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from rmpdata.masking.split import mask_dataset

    root = tmp_path_factory.mktemp("split_manifest")
    parent = write_synthetic(root / "synthetic", num_scenes=8, seed=3, scenes_per_part=4)
    mask_dataset(parent, root / "split", preset="realistic", seed=11, progress=False)
    return parent, root / "split"


def test_split_figures_equal_manifest(parent_and_split: tuple[Path, Path]) -> None:
    from rmpdata.masking.batch import FRAGMENT_SEPARATOR

    parent_path, split_path = parent_and_split
    manifest = rmpdata.open(split_path).manifest["masking"]["realised"]
    parent = _agents(parent_path)
    split = _agents(split_path)
    # Id-switch fragments are separate tracks in the split (as a tracker would deliver them); the manifest
    # counts every true agent once, so compare the agents' own tracks.
    is_fragment = pl.col("track_id").str.contains(FRAGMENT_SEPARATOR, literal=True)
    assert split.filter(is_fragment).height == manifest["switches"]
    own = split.filter(~is_fragment).join(
        parent.select(
            "scenario_id", "track_id", parent_observed="history_observed", parent_first="first_observed_step"
        ),
        on=["scenario_id", "track_id"],
        how="left",
    )
    assert own.height == parent.height and own["parent_observed"].null_count() == 0
    groups = {
        "all": pl.lit(True),
        "targets": pl.col("is_target"),
        "scored": pl.col("is_scored"),
        "non_targets": ~pl.col("is_target"),
    }
    checked = 0
    for group, selector in groups.items():
        rows = own.filter(selector)
        figures = manifest["groups"][group]
        assert figures["tracks"] == rows.filter(pl.col("parent_observed") > 0).height
        assert figures["history_steps"] == rows["parent_observed"].sum()
        assert figures["observed_steps"] == rows["history_observed"].sum()
        assert figures["gaps"] == rows["num_gaps"].sum()
        assert figures["gap_steps"] == rows["gap_steps"].sum()
        unobserved = rows.filter((pl.col("parent_observed") > 0) & (pl.col("history_observed") == 0))
        assert figures["unobserved_tracks"] == unobserved.height
        late = rows.filter(
            (pl.col("history_observed") > 0) & (pl.col("first_observed_step") > pl.col("parent_first"))
        )
        assert figures["late_tracks"] == late.height
        assert manifest["observed_fraction"][group] == pytest.approx(
            rows["history_observed"].sum() / rows["parent_observed"].sum()
        )
        checked += figures["gaps"] + figures["late_tracks"]
    assert checked > 0, "the split should have gaps or late detections to compare"


def test_report_pairs_split_with_parent(parent_and_split: tuple[Path, Path], tmp_path: Path) -> None:
    parent_path, split_path = parent_and_split
    summary = make_report([parent_path, split_path], tmp_path / "r", config=ReportConfig(progress=False))
    assert summary.pairs == (("synthetic", "split"),)
    assert "split_0" in summary.plots
    comparison = pl.read_parquet(summary.tables["split_comparison"])
    complete = comparison.filter(pl.col("metric") == "complete_share").row(0, named=True)
    assert complete["split_value"] < complete["parent_value"]


def test_split_pairs_with_a_moved_parent_that_gained_a_derived_table(
    parent_and_split: tuple[Path, Path], tmp_path: Path
) -> None:
    # A copy of the parent elsewhere, with relative_motion added (its manifest changes, its tables
    # do not): still the split's parent, found by its files rather than by path, and without a note
    # claiming that it changed.
    import shutil

    from rmpdata.features.relative import compute_relative_motion

    parent_path, split_path = parent_and_split
    moved = tmp_path / "moved-parent"
    shutil.copytree(parent_path, moved)
    compute_relative_motion(moved, k=4, progress=False)
    summary = make_report(
        [moved, split_path], tmp_path / "r", config=ReportConfig(progress=False, plots=False)
    )
    assert summary.pairs == (("moved-parent", "split"),)
    assert not any("changed" in note for note in summary.notes)
