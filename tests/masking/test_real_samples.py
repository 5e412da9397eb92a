"""Masking the real samples: WOMD targets keep their current step, mask files round-trip, and the
calibrated ``realistic`` preset makes Argoverse 1's AGENT tracks as complete as its OTHERS."""

from __future__ import annotations

import polars as pl
import pytest
from masking_helpers import ks_statistic
from sample_data import sample_path

from rmpdata.converters import convert
from rmpdata.dataset import open_dataset
from rmpdata.dataset.validate import validate
from rmpdata.masking import apply_mask, export_mask, mask_dataset


def rows(path) -> pl.DataFrame:
    return pl.concat([pl.read_parquet(f) for f in open_dataset(path).files("agents")])


@pytest.fixture(scope="module")
def womd(shared_data, tmp_path_factory):
    record = sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord")
    out = tmp_path_factory.mktemp("womd") / "womd"
    assert convert("womd", [str(record)], str(out), progress=False).ok
    return out


def test_womd_rmp70_keeps_targets_at_the_current_step_and_round_trips(womd, tmp_path):
    summary = mask_dataset(womd, tmp_path / "rmp70", preset="rmp70", seed=0, progress=False)
    validate(summary.path)
    split = rows(summary.path)
    now = split.filter(pl.col("is_target") & (pl.col("step") == 10))
    assert sorted(now["track_index"].to_list()) == [42, 43, 72]
    assert now["valid"].all()
    parent = rows(womd)
    future = split.filter(pl.col("step") > 10).select(parent.columns)
    assert future.equals(parent.filter(pl.col("step") > 10))
    assert 0.25 < summary.observed_fraction < 0.4
    mask_file = tmp_path / "rmp70.mask.parquet"
    export_mask(summary.path, mask_file)
    rebuilt = apply_mask(mask_file, womd, tmp_path / "rebuilt", progress=False)
    assert rows(rebuilt.path).equals(split)


def test_av1_realistic_calibrated_matches_the_others_completeness(shared_data, tmp_path):
    folder = sample_path(shared_data, "av1")
    parent = tmp_path / "av1"
    assert convert("av1", [str(folder)], str(parent), progress=False).ok
    summary = mask_dataset(
        parent, tmp_path / "real", preset="realistic", calibrate_from=parent, seed=0, progress=False
    )

    def completeness(frame: pl.DataFrame, scored: bool):
        if "gt_track_id" in frame.columns:
            frame = frame.filter(pl.col("track_id") == pl.col("gt_track_id"))
        hist = frame.filter((pl.col("step") <= 19) & ~pl.col("is_sdc") & (pl.col("is_scored") == scored))
        per_track = hist.group_by("scenario_id", "track_index").agg(
            pl.col("valid").sum().alias("observed"),
            pl.col("valid").filter(pl.col("step") == 19).first().alias("now"),
        )
        if not scored:
            per_track = per_track.filter(pl.col("now"))
        return (per_track["observed"] / 20).to_numpy()

    others = completeness(rows(parent), scored=False)
    before = completeness(rows(parent), scored=True)
    after = completeness(rows(summary.path), scored=True)
    assert before.size == after.size == 393
    ks_before, ks_after = ks_statistic(before, others), ks_statistic(after, others)
    assert ks_before > 0.25, "AV1's AGENT tracks are complete, its OTHERS are not"
    assert ks_after < 0.08, f"two-sample KS statistic {ks_after:.3f} (before: {ks_before:.3f})"


@pytest.mark.parametrize(
    ("source", "mode"), [("av1", "keep"), ("womd", "rederive")], ids=["av1-derived", "womd-rederive"]
)
def test_rederived_splits_round_trip_through_mask_files(shared_data, womd, tmp_path, source, mode):
    """A split whose kinematics are re-derived (AV1 always, WOMD on request) exports and rebuilds exactly,
    its noise on the re-derived columns discarded, and says so in its manifest."""
    if source == "av1":
        parent = tmp_path / "av1"
        files = [str(p) for p in sorted(sample_path(shared_data, "av1").glob("*.csv"))[:50]]
        assert convert("av1", files, str(parent), progress=False).ok
    else:
        parent = womd
    pipeline = {
        "name": "noisy-switch",
        "kinematics": mode,
        "generators": [
            {"name": "random_steps", "ratio": 0.4},
            {"name": "id_switch", "probability": 0.3},
            {"name": "noise", "kind": "gaussian", "position_std": 0.2, "velocity_std": 0.3},
        ],
    }
    summary = mask_dataset(parent, tmp_path / "split", config=pipeline, seed=4, progress=False)
    validate(summary.path)
    manifest = open_dataset(summary.path).manifest
    assert manifest["config"]["kinematics"]["rederived_columns"] == ["heading", "vx", "vy"]
    assert manifest["config"]["kinematics"]["rule"] == "no-crossing-current-step"
    assert set(summary.realised["noise_rms"]) == {"x", "y"}  # heading/velocity follow the positions
    split = rows(summary.path)
    mask_file = tmp_path / "split.mask.parquet"
    export_mask(summary.path, mask_file)
    rebuilt = apply_mask(mask_file, parent, tmp_path / "rebuilt", progress=False)
    assert rows(rebuilt.path).equals(split)
    # A split of the split re-derives the same columns.
    again = mask_dataset(summary.path, tmp_path / "again", preset="rmp70", seed=1, progress=False)
    assert open_dataset(again.path).manifest["config"]["kinematics"]["rederived_columns"] == [
        "heading",
        "vx",
        "vy",
    ]


def test_womd_keeps_source_kinematics_by_default(womd, tmp_path):
    summary = mask_dataset(womd, tmp_path / "split", preset="rmp70", seed=0, progress=False)
    assert open_dataset(summary.path).manifest["config"]["kinematics"] == {
        "mode": "keep",
        "rederived_columns": [],
    }
    split = rows(summary.path).filter(pl.col("valid") & (pl.col("step") <= 10))
    parent = rows(womd).select("scenario_id", "track_id", "step", pl.col("vx").alias("parent_vx"))
    joined = split.join(parent, on=["scenario_id", "track_id", "step"])
    assert joined.height == split.height and (joined["vx"] == joined["parent_vx"]).all()
