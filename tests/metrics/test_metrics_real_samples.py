"""Metrics on the real WOMD sample (converted with rmpdata's own converter): ground truth as prediction."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from metrics_helpers import convert_sample

import rmpdata
from rmpdata.errors import InputError
from rmpdata.metrics.evaluate import evaluate
from rmpdata.metrics.predictions import predictions_table

SCENARIO = "637f20cafde22ff8"


@pytest.fixture(scope="module")
def womd_dataset(shared_data, tmp_path_factory):
    return convert_sample(
        shared_data, tmp_path_factory.mktemp("womd"), "womd", "womd/motion_data_one_scenario.tfrecord"
    )


def truth_predictions(dataset_path, num_modes=1, offsets=None):
    targets = rmpdata.open(dataset_path).agents.filter(pl.col("is_target")).collect()
    fut = targets.filter(pl.col("step").is_in(list(range(15, 91, 5)))).sort("track_index", "step")
    track_ids = fut["track_id"].unique(maintain_order=True).to_list()
    xy = np.stack([fut["x"].to_numpy(), fut["y"].to_numpy()], axis=-1).reshape(len(track_ids), 1, 16, 2)
    valid = fut["valid"].to_numpy().reshape(len(track_ids), 16)
    xy = np.repeat(np.nan_to_num(xy), num_modes, axis=1)
    if offsets is not None:
        xy = xy + offsets
    conf = np.full((len(track_ids), num_modes), 1.0 / num_modes)
    return predictions_table([SCENARIO] * len(track_ids), track_ids, xy, conf), valid, track_ids


def test_ground_truth_as_prediction_on_real_womd(womd_dataset):
    table, valid, track_ids = truth_predictions(womd_dataset)
    assert sorted(track_ids) == ["1675", "1676", "2320"]  # tracks_to_predict 42, 43, 72
    assert not valid.all()  # one target has invalid future steps (skipped, not scored as errors)
    result = evaluate(table, womd_dataset, "waymo")
    assert result["num_tracks"] == 3
    vehicle, pedestrian = result["breakdowns"]["TYPE_VEHICLE_15"], result["breakdowns"]["TYPE_PEDESTRIAN_15"]
    assert vehicle["num_samples"] == 2 and pedestrian["num_samples"] == 1
    for row in (vehicle, pedestrian):
        assert row["min_ade"] == pytest.approx(0.0, abs=1e-4) and row["min_fde"] == pytest.approx(
            0.0, abs=1e-4
        )
        assert (
            row["miss_rate"] == 0.0
            and row["map"] == pytest.approx(1.0)
            and row["soft_map"] == pytest.approx(1.0)
        )
    assert result["breakdowns"]["TYPE_CYCLIST_5"]["num_samples"] == 0


def test_offset_predictions_on_real_womd_miss(womd_dataset):
    # 10 m lateral and longitudinal offsets miss at every step, whatever the speed scale
    table, _, _ = truth_predictions(womd_dataset, num_modes=2, offsets=np.array([10.0, 10.0]))
    result = evaluate(table, womd_dataset, "waymo")
    for key in ("TYPE_VEHICLE_5", "TYPE_VEHICLE_15", "TYPE_PEDESTRIAN_9"):
        assert result["breakdowns"][key]["miss_rate"] == 1.0
        assert result["breakdowns"][key]["map"] == 0.0
        assert result["breakdowns"][key]["min_fde"] == pytest.approx(np.hypot(10, 10), abs=1e-3)


def test_real_womd_missing_target_is_named(womd_dataset):
    table, _, _ = truth_predictions(womd_dataset)
    with pytest.raises(InputError, match="1 target track") as info:
        evaluate(table.slice(0, 2), womd_dataset, "waymo")
    assert info.value.scenario_id == SCENARIO
