"""``realistic`` calibrated from a reference makes the selected agents as complete as the reference's others."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from masking_helpers import imperfect_validity, ks_statistic, make_tables, write_dataset

from rmpdata.dataset import open_dataset
from rmpdata.masking import load_preset, mask_dataset
from rmpdata.masking.calibrate import calibrate_pipeline
from rmpdata.masking.config import ConfigError, Truncate

STEPS, CURRENT = 20, 10
H = CURRENT + 1


def completeness(path, *, scored: bool) -> np.ndarray:
    """Observed fraction of the history per agent (non-sdc; the reference's non-scored: seen now)."""
    rows = pl.concat([pl.read_parquet(f) for f in open_dataset(path).files("agents")])
    if "gt_track_id" in rows.columns:
        rows = rows.filter(pl.col("track_id") == pl.col("gt_track_id"))
    hist = rows.filter((pl.col("step") <= CURRENT) & ~pl.col("is_sdc") & (pl.col("is_scored") == scored))
    per_track = hist.group_by("scenario_id", "track_index").agg(
        pl.col("valid").sum().alias("observed"),
        pl.col("valid").filter(pl.col("step") == CURRENT).first().alias("now"),
    )
    if not scored:
        per_track = per_track.filter(pl.col("now"))
    return (per_track["observed"] / H).to_numpy()


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("cal")
    scenes, tracks = 300, 10
    # Reference: non-scored agents start late and flicker (a Markov on/off process, not our generators).
    valid = imperfect_validity(scenes * tracks, STEPS, CURRENT, seed=21, p_late=0.6)
    track_in_scene = np.tile(np.arange(tracks), scenes)
    scored = (track_in_scene >= 1) & (track_in_scene <= 4)
    valid[scored | (track_in_scene == 0)] = True
    ref = write_dataset(
        root / "ref",
        make_tables(
            scenes, tracks=tracks, num_steps=STEPS, current_step=CURRENT, valid=valid, seed=21, targets=4
        ),
        parts=2,
    )
    data = write_dataset(
        root / "data",
        make_tables(scenes, tracks=tracks, num_steps=STEPS, current_step=CURRENT, seed=22, targets=4),
        parts=2,
    )
    return root, ref, data


def test_calibrated_realistic_matches_the_reference_completeness(datasets):
    root, ref, data = datasets
    reference = completeness(ref, scored=False)
    before = completeness(data, scored=True)
    summary = mask_dataset(
        data, root / "realistic", preset="realistic", calibrate_from=ref, seed=3, progress=False
    )
    after = completeness(summary.path, scored=True)
    assert reference.size > 1000 and after.size > 1000
    ks_before = ks_statistic(before, reference)
    ks_after = ks_statistic(after, reference)
    # Uncorrupted scored agents are complete, the reference's others are not; calibrated ones are alike.
    assert ks_before > 0.3
    assert ks_after < 0.06, f"two-sample KS statistic {ks_after:.3f} (before calibration {ks_before:.3f})"
    calibration = open_dataset(summary.path).manifest["masking"]["calibration"]
    assert calibration["history_steps"] == H
    assert calibration["generators"][0]["reference_tracks_per_type"]


def test_calibration_fits_per_type_and_pools_rare_types(datasets):
    _, ref, _ = datasets
    pipeline, record = calibrate_pipeline(load_preset("realistic"), open_dataset(ref))
    truncations = [g for g in pipeline.generators if isinstance(g, Truncate)]
    fitted = {g.types for g in truncations}
    assert ("vehicle",) in fitted and ("pedestrian",) in fitted and ("cyclist",) in fitted
    assert any(len(t) > 1 for t in fitted), "types absent from the reference use the pooled fit"
    assert not any(getattr(g, "calibrate", False) for g in pipeline.generators)
    assert record["reference_manifest_sha256"]


def test_calibration_needs_a_calibrated_generator_and_a_matching_history(datasets, tmp_path):
    root, ref, data = datasets
    with pytest.raises(ConfigError, match="calibrate = true"):
        mask_dataset(data, tmp_path / "x", preset="rmp70", calibrate_from=ref, progress=False)
    other = write_dataset(
        tmp_path / "short", make_tables(20, tracks=6, num_steps=12, current_step=5), parts=1
    )
    with pytest.raises(ConfigError, match="history"):
        mask_dataset(other, tmp_path / "y", preset="realistic", calibrate_from=ref, progress=False)


def test_calibration_measures_gaps_as_the_stats_tables_do():
    """Calibration (numpy grids) and ``rmpdata stats`` (polars bit masks) share one definition of the
    first/last observed history step and of interior gaps; both implementations must agree."""
    from rmpdata.dataset.grid import interior_gaps, observed_span
    from rmpdata.stats import agent_completeness

    rng = np.random.default_rng(11)
    valid = rng.random((40 * 10, STEPS)) < 0.6
    valid[:5, :H] = False  # never observed in the history
    valid[5:10, :H] = True  # complete
    tables = make_tables(40, valid=valid)
    stats = agent_completeness(
        pl.from_arrow(tables["agents"]).lazy(), pl.from_arrow(tables["scenarios"]).lazy(), ordered=True
    ).collect()
    first, last, seen = observed_span(valid[:, :H])
    count, gap_rows, gap_lengths = interior_gaps(valid[:, :H])
    assert stats["first_observed_step"].to_list() == [int(f) if s else None for f, s in zip(first, seen)]
    assert stats["last_observed_step"].to_list() == [int(v) if s else None for v, s in zip(last, seen)]
    assert stats["num_gaps"].to_list() == count.tolist()
    assert stats["gap_lengths"].to_list() == [
        sorted(gap_lengths[gap_rows == row].tolist()) for row in range(valid.shape[0])
    ]
    assert count.sum() > 100 and (count == 0).sum() > 10  # the patterns exercise both cases
