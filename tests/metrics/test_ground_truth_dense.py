"""The dense-grid path of waymo_ground_truth (numpy straight from Arrow) equals the general polars path."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from sample_data import sample_path

from rmpdata.converters import convert
from rmpdata.dataset import open_dataset
from rmpdata.masking import mask_dataset
from rmpdata.metrics import ground_truth as g
from rmpdata.metrics.waymo import WaymoMetricsConfig
from rmpdata.synthetic import write_synthetic_dataset

FIELDS = (
    "scenario_index",
    "valid",
    "xy",
    "heading",
    "length",
    "width",
    "speed",
    "object_type",
    "trajectory_type",
)


def both_paths(path):
    ds = open_dataset(path)
    columns = g.agents_columns(ds.agents.collect_schema().names(), "is_target", waymo=True)
    strings = {"agents": ["scenario_id", "track_id", "object_type"]}
    tables = ds.read_part(
        ds.parts[0], ["scenarios", "agents"], columns={"agents": columns}, read_dictionary=strings
    )
    config = WaymoMetricsConfig()
    dense = g._dense_waymo_ground_truth(
        g._scenario_frame(tables["scenarios"]),
        tables["agents"],
        config,
        np.concatenate(([config.current_step], config.prediction_track_steps())),
        "is_target",
    )
    assert dense is not None  # a converted dataset is a dense grid: the fast path is taken
    general = g.waymo_ground_truth(tables["scenarios"], pl.from_arrow(g._decoded(tables["agents"])), config)
    return dense, general


@pytest.mark.parametrize("kind", ["womd", "womd-split", "synthetic"])
def test_dense_path_equals_general_path(kind, shared_data, tmp_path):
    womd = tmp_path / "womd"
    if kind == "synthetic":
        write_synthetic_dataset(womd, 6, seed=2, progress=False)
    else:
        convert("womd", [str(sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord"))], str(womd))
    path = womd
    if kind == "womd-split":
        path = tmp_path / "split"
        mask_dataset(womd, path, preset="realistic", seed=1)
    (gt, keys), (expected, expected_keys) = both_paths(path)
    for name in FIELDS:
        a, b = getattr(gt, name), getattr(expected, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert keys.frame.equals(expected_keys.frame)
    assert (gt.trajectory_type >= 0).sum() == keys.frame.height  # every target classified
