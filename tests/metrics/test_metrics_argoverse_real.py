"""Argoverse metrics on the real AV1 and AV2 samples (converted with rmpdata's converters)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import polars as pl
import pytest
from metrics_helpers import convert_sample
from sample_data import sample_path

import rmpdata
from rmpdata.metrics.evaluate import evaluate
from rmpdata.metrics.predictions import predictions_table
from rmpdata.testing.metric_oracle import reference_argoverse_single

AV2_SCENARIO = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


@pytest.fixture(scope="module")
def av2_dataset(shared_data, tmp_path_factory):
    return convert_sample(shared_data, tmp_path_factory.mktemp("av2"), "av2", f"av2/{AV2_SCENARIO}")


def av2_truth(dataset_path, column):
    rows = (
        rmpdata.open(dataset_path)
        .agents.filter(pl.col(column) & (pl.col("step") >= 50))
        .sort("track_index", "step")
        .collect()
    )
    track_ids = rows["track_id"].unique(maintain_order=True).to_list()
    xy = np.stack([rows["x"].to_numpy(), rows["y"].to_numpy()], axis=-1).reshape(len(track_ids), 60, 2)
    return track_ids, xy


def test_av2_focal_track_against_the_av2_package(av2_dataset, av2_module):
    from av2.datasets.motion_forecasting.eval import metrics as av2_metrics

    track_ids, gt = av2_truth(av2_dataset, "is_target")
    assert track_ids == ["138951"]
    rng = np.random.default_rng(0)
    pred = gt[:, None] + np.cumsum(rng.normal(0, 0.2, (1, 6, 60, 2)), axis=2)
    prob = rng.dirichlet(np.ones(6), 1)
    result = evaluate(predictions_table([AV2_SCENARIO], track_ids, pred, prob), av2_dataset, "av2")
    fde = av2_metrics.compute_fde(pred[0], gt[0])
    best = int(np.argmin(fde))
    values = result["values"]
    assert values["minFDE_6"] == pytest.approx(fde[best])
    assert values["minADE_6"] == pytest.approx(av2_metrics.compute_ade(pred[0], gt[0])[best])
    assert values["brier-minFDE_6"] == pytest.approx(
        av2_metrics.compute_brier_fde(pred[0], gt[0], prob[0])[best]
    )
    assert values["MR_6"] == float(fde[best] > 2.0)
    top = int(np.argmax(prob[0]))  # K = 1 keeps the most probable mode, renormalised to 1
    assert values["minFDE_1"] == pytest.approx(fde[top]) and values["brier-minFDE_1"] == pytest.approx(
        fde[top]
    )


def test_av2_ground_truth_as_prediction_single_and_multi(av2_dataset):
    track_ids, gt = av2_truth(av2_dataset, "is_scored")
    assert sorted(track_ids) == ["138951", "139344"]  # focal + scored
    offsets = np.arange(6)[None, :, None, None] * np.array([0.0, 3.0])  # mode k: k * 3 m to the side
    pred = gt[:, None] + offsets
    prob = np.tile([0.5, 0.1, 0.1, 0.1, 0.1, 0.1], (len(track_ids), 1))
    multi = evaluate(predictions_table([AV2_SCENARIO] * 2, track_ids, pred, prob), av2_dataset, "av2-multi")
    assert multi["values"]["avgMinFDE_6"] == pytest.approx(0.0, abs=1e-9)
    assert multi["values"]["actorMR_6"] == 0.0
    assert multi["values"]["avgBrierMinFDE_6"] == pytest.approx(0.25)
    focal = [i for i, t in enumerate(track_ids) if t == "138951"]
    single = evaluate(
        predictions_table([AV2_SCENARIO], ["138951"], pred[focal], prob[focal]), av2_dataset, "av2"
    )
    assert single["values"]["minADE_6"] == pytest.approx(0.0, abs=1e-9)
    assert single["values"]["brier-minFDE_6"] == pytest.approx(0.25)


def av1_agent_future(csv_path):
    """The AGENT's 30 future positions read straight from the CSV (independent of the converter)."""
    frame = pd.read_csv(csv_path, dtype={"TIMESTAMP": str})
    times = sorted(frame["TIMESTAMP"].unique(), key=float)
    agent = frame[frame["OBJECT_TYPE"] == "AGENT"].set_index("TIMESTAMP").loc[times[20:50]]
    return agent[["X", "Y"]].to_numpy(dtype=float)


def test_av1_real_sequences_against_the_reference_loop(shared_data, tmp_path):
    from rmpdata.converters import convert

    folder = sample_path(shared_data, "av1")
    files = sorted(folder.glob("*.csv"), key=lambda p: int(p.stem))[:60]
    convert("av1", [str(f) for f in files], str(tmp_path / "ds"), progress=False)
    agents = (
        rmpdata.open(tmp_path / "ds").agents.filter(pl.col("is_target") & (pl.col("step") == 0)).collect()
    )
    track_of = dict(zip(agents["scenario_id"].to_list(), agents["track_id"].to_list()))
    ids = [f.stem for f in files]
    gt = np.stack([av1_agent_future(f) for f in files])
    rng = np.random.default_rng(1)
    pred = gt[:, None] + np.cumsum(rng.normal(0, 0.25, (len(files), 7, 30, 2)), axis=2)
    prob = rng.dirichlet(np.ones(7), len(files))
    table = predictions_table(ids, [track_of[i] for i in ids], pred, prob)
    result = evaluate(table, tmp_path / "ds", "av1")
    for k in (6, 1):
        expected = reference_argoverse_single(pred, gt, prob, k, version="av1")
        for name, value in expected.items():
            assert result["values"][name] == pytest.approx(value, rel=1e-9), name
    assert result["num_tracks"] == len(files)
