"""``rmpdata robustness --model RUN``: a tiny trained run scored on every level like ``rmpdata eval``."""

from __future__ import annotations

import json

import polars as pl
import pyarrow.parquet as pq
import pytest

pytest.importorskip("torch", reason="trained runs need torch (extra 'train')")
train_loop = pytest.importorskip("rmpdata.train.loop", reason="the trainer (rmpdata.train) is not installed")

from rmpdata.cli import main  # noqa: E402
from rmpdata.masking import make_suite  # noqa: E402
from rmpdata.metrics.predictions import write_predictions  # noqa: E402
from rmpdata.robustness import make_predictors, run_robustness  # noqa: E402
from rmpdata.synthetic import SceneConfig, write_synthetic_dataset  # noqa: E402
from rmpdata.train.config import from_dict  # noqa: E402
from rmpdata.train.predict import predict_dataset  # noqa: E402

#: The smallest model the trainer builds (the robustness machinery is under test, not the model).
MICRO = {
    "name": "micro",
    "data": {"num_agents": 4, "num_segments": 6},
    "model": {"width": 32, "heads": 2, "local_k": 6, "layers_after_recovery": 1, "lstm_layers": 1},
    "optim": {"lr": 3e-3, "batch_size": 8, "epochs": 1, "log_every": 1, "mask_preset": "rmp70"},
}


def test_a_trained_run_is_scored_per_level_as_eval_scores_its_predictions(tmp_path):
    data = tmp_path / "data"
    write_synthetic_dataset(data, 6, seed=5, config=SceneConfig.av1(num_agents=(5, 8)), progress=False)
    run = tmp_path / "run"
    train_loop.train(data, run, from_dict(MICRO), max_steps_per_epoch=2, progress=False)
    suite = make_suite(
        data, tmp_path / "suite", family="random_steps", levels=[0.0, 0.5, 0.9], progress=False
    ).path
    out = tmp_path / "out"
    assert (
        main(
            ["robustness", str(suite), "-o", str(out), "--model", f"micro={run}", "--baseline", "ctrv"]
            + ["--checkpoint", "last", "--quiet"]
        )
        == 0
    )
    table = pl.read_parquet(out / "tables" / "robustness.parquet")
    assert table["model"].unique(maintain_order=True).to_list() == ["micro", "ctrv"]
    for entry in json.loads((suite / "suite.json").read_text())["levels"]:
        split = suite / entry["path"]
        by_hand = tmp_path / f"{entry['name']}.parquet"
        write_predictions(predict_dataset(run, split, checkpoint="last"), by_hand)
        stored = out / "levels" / "micro" / entry["name"] / "predictions.parquet"
        assert pq.read_table(stored).equals(pq.read_table(by_hand))
        scored = tmp_path / "eval.json"
        assert (
            main(
                ["eval", "--predictions", str(by_hand), "--dataset", str(split), "--metric", "av1"]
                + ["-o", str(scored), "--quiet"]
            )
            == 0
        )
        rows = table.filter((pl.col("model") == "micro") & (pl.col("level_name") == entry["name"]))
        assert (
            dict(zip(rows["metric"].to_list(), rows["value"].to_list()))
            == json.loads(scored.read_text())["values"]
        )
    predictors = make_predictors(models=[f"micro={run}"], baselines=["ctrv"], checkpoint="last")
    again = run_robustness([suite], out, predictors, progress=False)
    assert (again.scored, again.predicted) == (0, 0)
    # Training on (new checkpoint bytes) makes the run's levels stale, and only the run's.
    train_loop.train(
        data,
        run,
        from_dict({**MICRO, "optim": {**MICRO["optim"], "epochs": 2}}),
        resume=True,
        max_steps_per_epoch=2,
        progress=False,
    )
    third = run_robustness([suite], out, predictors, progress=False)
    assert (third.scored, third.predicted) == (3, 3)
