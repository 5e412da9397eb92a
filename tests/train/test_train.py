"""The trainer: samples on real WOMD/AV1/AV2 data and on a split, collate, on-the-fly masking, losses,
model shapes, training steps, overfitting, checkpoints and resume, predict -> eval, bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch", reason="the trainer needs torch (extra 'train')")

from sample_data import sample_path  # noqa: E402

from rmpdata.cli import main  # noqa: E402
from rmpdata.converters import convert  # noqa: E402
from rmpdata.dataset import open_dataset  # noqa: E402
from rmpdata.errors import RmpdataError  # noqa: E402
from rmpdata.masking import mask_dataset  # noqa: E402
from rmpdata.masking.config import load_preset  # noqa: E402
from rmpdata.metrics.evaluate import evaluate  # noqa: E402
from rmpdata.synthetic import write_synthetic_dataset  # noqa: E402
from rmpdata.train.config import (  # noqa: E402
    NAMED_CONFIGS,
    DataConfig,
    ModelConfig,
    TrainConfigError,
    from_dict,
    load_config,
    named_config,
)
from rmpdata.train.data import (  # noqa: E402
    AgentForecastDataset,
    agent_feature_size,
    build_part_samples,
    collate,
    dataset_shape,
)
from rmpdata.train.loop import train  # noqa: E402
from rmpdata.train.losses import recovery_loss, total_loss  # noqa: E402
from rmpdata.train.model import RecoverThenPredict, count_parameters  # noqa: E402
from rmpdata.train.predict import predict_dataset  # noqa: E402

torch.set_num_threads(1)

#: A config small enough for tests (the layout of ``tiny``, narrower).
MICRO = from_dict(
    {
        "name": "micro",
        "data": {"num_agents": 4, "num_segments": 6},
        "model": {"width": 32, "heads": 2, "local_k": 6, "layers_after_recovery": 1, "lstm_layers": 1},
        "optim": {"lr": 3e-3, "batch_size": 8, "epochs": 2, "log_every": 1, "mask_preset": "none"},
    }
)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    path = tmp_path_factory.mktemp("syn") / "ds"
    write_synthetic_dataset(path, 4, seed=3, scenes_per_part=2, progress=False)
    return path


@pytest.fixture(scope="module")
def split(synthetic, tmp_path_factory):
    out = tmp_path_factory.mktemp("split") / "rmp70"
    mask_dataset(synthetic, out, preset="rmp70", seed=1, progress=False)
    return out


def _check_sample(sample, shape, config: DataConfig):
    n_a, t_p, f1 = sample["agents"].shape
    assert t_p == shape.history_steps and f1 == agent_feature_size(t_p)
    assert 1 <= n_a <= config.num_agents
    assert sample["agent_step_valid"].shape == (n_a, t_p)
    # invalid steps are zero everywhere; the valid flag feature equals the mask
    valid = sample["agent_step_valid"]
    assert torch.equal(sample["agents"][..., 9 + 12 + 2] > 0, valid)
    assert torch.all(sample["agents"][~valid] == 0)
    assert sample["future"].shape == (shape.future_steps, 2)
    assert sample["history"].shape == (n_a, t_p, 4)
    n_l = sample["map"].shape[0]
    assert n_l <= config.num_segments
    assert sample["relative"].shape == (n_l, t_p, 6)
    assert sample["map_point_valid"].shape == sample["map"].shape[:2]
    # the agent frame: the target at its last observed step sits at the origin, heading along +x
    last = int(torch.nonzero(valid[0]).max())
    x, y, sin_h, cos_h = sample["agents"][0, last, :4].tolist()
    assert abs(x) < 1e-4 and abs(y) < 1e-4 and abs(sin_h) < 1e-5 and abs(cos_h - 1) < 1e-5


@pytest.mark.parametrize(
    "source, sample",
    [
        ("womd", "womd/motion_data_one_scenario.tfrecord"),
        ("av2", "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151"),
        ("av1", "av1"),
    ],
)
def test_samples_of_real_data(source, sample, shared_data, tmp_path):
    path = sample_path(shared_data, sample)
    inputs = [str(path)] if source != "av1" else [str(path / f"{n}.csv") for n in (1, 2, 3)]
    assert convert(source, inputs, str(tmp_path / "ds"), progress=False).ok
    config = DataConfig(num_agents=8, num_segments=16, samples="targets")
    data = AgentForecastDataset(tmp_path / "ds", config)
    expected = {"womd": 3, "av2": 1, "av1": 3}[source]  # tracks_to_predict / focal / AGENT
    assert len(data) == expected
    for i in range(len(data)):
        _check_sample(data[i], data.shape, config)
    if source != "av1":  # AV1 has no maps in the sample data
        assert data[0]["map"].shape[0] == 16 and data[0]["relative_valid"].any()
    full = AgentForecastDataset(tmp_path / "ds", DataConfig(samples="full_future"))
    assert len(full) > expected


def test_split_inputs_use_observed_states_only(split):
    dataset = open_dataset(split)
    shape = dataset_shape(dataset)
    tables = dataset.read_part(dataset.parts[0], ["scenarios", "agents", "map"])
    config = DataConfig(num_agents=6, num_segments=8)
    before = build_part_samples(tables, config, shape)
    agents = tables["agents"]
    gt_x = agents.column("gt_x").to_numpy(zero_copy_only=False).copy()
    gt_x[np.isfinite(gt_x)] += 3.0  # every truth value moves: no input may change
    changed = dict(tables, agents=agents.set_column(agents.schema.get_field_index("gt_x"), "gt_x", [gt_x]))
    after = build_part_samples(changed, config, shape)
    targets = {"history", "future", "history_valid", "future_valid"}
    for key, value in before.arrays.items():
        if key not in targets:
            np.testing.assert_array_equal(value, after.arrays[key], err_msg=key)
    assert not np.array_equal(before.arrays["history"], after.arrays["history"])
    # the split dropped history steps the truth has: the recovery targets see more than the inputs
    assert before.arrays["history_valid"].sum() > before.arrays["agent_step_valid"].sum()


def test_collate_pads_agents_and_map(synthetic):
    data = AgentForecastDataset(synthetic, DataConfig(num_agents=5, num_segments=7))
    sample = dict(data[0])
    short = dict(data[1])
    for key in ("agents", "agent_step_valid", "agent_position", "history", "history_valid"):
        short[key] = short[key][:2]
    for key in ("map", "map_point_valid", "map_position", "relative", "relative_valid"):
        short[key] = short[key][:0]
    batch = collate([sample, short])
    assert batch["agents"].shape[:2] == (2, 5) and batch["map"].shape[:2] == (2, 7)
    assert batch["agent_mask"].tolist() == [[True] * 5, [True, True, False, False, False]]
    assert batch["map_mask"][1].sum() == 0 and batch["map_mask"][0].all()
    assert torch.all(batch["agents"][1, 2:] == 0)
    out = RecoverThenPredict(MICRO.model, data.shape.history_steps, data.shape.future_steps)(batch)
    assert torch.isfinite(out["trajectory"]).all() and torch.isfinite(out["logits"]).all()


def _epoch_batches(data, workers):
    from rmpdata.train.data import PartGroupedSampler

    sampler = PartGroupedSampler(data, seed=5)
    sampler.set_epoch(data.epoch)
    loader = torch.utils.data.DataLoader(
        data, batch_size=4, sampler=sampler, collate_fn=collate, num_workers=workers
    )
    return [b["agent_step_valid"] for b in loader], [b["scenario_id"] for b in loader]


def test_on_the_fly_masking_is_deterministic_per_seed_and_epoch(synthetic):
    data = AgentForecastDataset(
        synthetic, DataConfig(num_agents=4, num_segments=0), pipeline=load_preset("rmp70"), seed=7
    )
    data.set_epoch(0)
    valid0, order0 = _epoch_batches(data, 0)
    valid0_w2, order0_w2 = _epoch_batches(data, 2)
    assert order0 == order0_w2
    assert all(torch.equal(a, b) for a, b in zip(valid0, valid0_w2))
    data.set_epoch(1)
    valid1, _ = _epoch_batches(data, 0)
    assert not all(a.shape == b.shape and torch.equal(a, b) for a, b in zip(valid0, valid1))
    observed = torch.cat([v[:, 0].flatten() for v in valid0]).float().mean()
    assert 0.15 < float(observed) < 0.5  # rmp70 drops ~70% of the target's history (current step kept)
    assert all(bool(v[:, 0, -1].all()) for v in valid0)


def test_recovery_loss_counts_valid_truth_steps_only():
    recovered = torch.zeros(1, 2, 3, 4)
    history = torch.ones(1, 2, 3, 4)
    valid = torch.tensor([[[True, False, False], [False, False, True]]])
    assert float(recovery_loss(recovered, history, valid)) == pytest.approx(1.0)
    recovered[0, 0, 1] = 100.0  # an invalid step: no effect
    assert float(recovery_loss(recovered, history, valid)) == pytest.approx(1.0)
    recovered[0, 1, 2] = 3.0  # a valid step: |3 - 1| on 4 values of one of two steps
    assert float(recovery_loss(recovered, history, valid)) == pytest.approx((1.0 + 2.0) / 2)


@pytest.mark.parametrize("name", ["tiny", "small", "paper"])
def test_model_output_shapes_for_every_config_and_switch(name, synthetic):
    data = AgentForecastDataset(synthetic, named_config(name).data)
    batch = collate([data[0], data[1]])
    t_p, t_f = data.shape.history_steps, data.shape.future_steps
    params = {}
    for recovery in (True, False):
        for tokeniser in ("multiscale", "mlp"):
            model_config = ModelConfig(
                **{**named_config(name).model.__dict__, "recovery": recovery, "tokeniser": tokeniser}
            )
            model = RecoverThenPredict(model_config, t_p, t_f)
            params[(recovery, tokeniser)] = count_parameters(model)
            if name == "paper" and (recovery, tokeniser) != (True, "multiscale"):
                continue  # the widest model once is enough
            with torch.no_grad():
                out = model(batch)
            assert out["trajectory"].shape == (2, 6, t_f, 2) and out["scale"].shape == (2, 6, t_f, 2)
            assert out["logits"].shape == (2, 6)
            assert ("recovered" in out) == recovery
            if recovery:
                assert out["recovered"].shape == (2, batch["agents"].shape[1], t_p, 4)
    extra = params[(True, "multiscale")] / params[(False, "multiscale")] - 1
    assert 0 < extra <= 0.05  # the recovery module's share of the parameters (issue goal: at most 5%)


def _fixed_batch(synthetic, n=16):
    data = AgentForecastDataset(synthetic, MICRO.data)
    return collate([data[i] for i in range(min(n, len(data)))]), data.shape


def test_one_step_lowers_the_loss_on_a_fixed_batch(synthetic):
    batch, shape = _fixed_batch(synthetic)
    torch.manual_seed(0)
    model = RecoverThenPredict(MICRO.model, shape.history_steps, shape.future_steps)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    before = total_loss(model(batch), batch)
    optimizer.zero_grad()
    before.total.backward()
    optimizer.step()
    with torch.no_grad():
        after = total_loss(model(batch), batch)
    assert float(after.total) < float(before.total.detach())


def test_overfits_16_samples(synthetic):
    batch, shape = _fixed_batch(synthetic, 16)
    assert batch["agents"].shape[0] == 16
    torch.manual_seed(0)
    # the MLP tokeniser: the multi-scale one overfits too, but needs more CPU steps than a test should take
    model = RecoverThenPredict(
        MICRO.replace("model", tokeniser="mlp").model, shape.history_steps, shape.future_steps
    )
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)

    def min_ade() -> float:
        with torch.no_grad():
            err = torch.linalg.norm(model(batch)["trajectory"] - batch["future"][:, None], dim=-1)
        valid = batch["future_valid"][:, None].float()
        return float(((err * valid).sum(-1) / valid.sum(-1)).min(1).values.mean())

    start = min_ade()
    for _ in range(400):
        terms = total_loss(model(batch), batch, kind="smooth_l1")
        optimizer.zero_grad()
        terms.total.backward()
        optimizer.step()
    end = min_ade()
    assert start > 5.0 and end < 0.5, (start, end)


def _params(run_dir, name="last"):
    from rmpdata.train.checkpoints import load_checkpoint

    return load_checkpoint(run_dir / "checkpoints" / f"{name}.pt")["model"]


def test_checkpoint_round_trip_and_resume_equals_an_uninterrupted_run(synthetic, tmp_path):
    config = MICRO.replace("optim", epochs=2, mask_preset="rmp70")
    straight = train(
        synthetic, tmp_path / "a", config, val_data=synthetic, max_steps_per_epoch=2, progress=False
    )
    assert straight.epochs == 2 and straight.global_step == 4
    lines = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert [x["kind"] for x in lines].count("epoch") == 2 and "soft_map" in lines[-1]["val"]
    # interrupted after one epoch, then resumed with the same config
    train(
        synthetic,
        tmp_path / "b",
        config.replace("optim", epochs=1),
        max_steps_per_epoch=2,
        progress=False,
        val_data=synthetic,
    )
    resumed = train(
        synthetic,
        tmp_path / "b",
        config,
        resume=True,
        max_steps_per_epoch=2,
        progress=False,
        val_data=synthetic,
    )
    assert resumed.epochs == 2
    a, b = _params(tmp_path / "a"), _params(tmp_path / "b")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # round trip: the weights load into a fresh model and predict the same
    from rmpdata.train.predict import load_model

    model, _ = load_model(tmp_path / "a", "last")
    assert all(torch.equal(v, a[k]) for k, v in model.state_dict().items())
    with pytest.raises(RmpdataError, match="already holds a run"):
        train(synthetic, tmp_path / "a", config, progress=False)
    with pytest.raises(RmpdataError, match="another config"):
        train(synthetic, tmp_path / "a", config.replace("model", width=64), resume=True, progress=False)


def test_predict_then_eval_end_to_end_and_the_cli(synthetic, tmp_path, capsys):
    run = tmp_path / "run"
    config_file = tmp_path / "micro.toml"
    config_file.write_text(
        "[data]\nnum_agents = 4\nnum_segments = 6\n[model]\nwidth = 32\nheads = 2\nlocal_k = 6\n"
        'layers_after_recovery = 1\nlstm_layers = 1\n[optim]\nbatch_size = 8\nepochs = 1\nmask_preset = "none"\n'
    )
    assert (
        main(
            [
                "train",
                str(synthetic),
                "-o",
                str(run),
                "--config",
                str(config_file),
                "--quiet",
                "--val",
                str(synthetic),
            ]
        )
        == 0
    )
    assert (run / "checkpoints" / "best.pt").exists() and (run / "run.json").exists()
    table = predict_dataset(run, synthetic)
    assert set(table.column_names) >= {"scenario_id", "track_id", "mode", "probability", "x", "y"}
    probabilities = np.asarray(table.column("probability").to_pylist()).reshape(-1, 6)
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0, rtol=1e-9)
    scores = evaluate(table, synthetic, "waymo")
    assert scores["num_tracks"] == len(table) // 6
    out = tmp_path / "p.parquet"
    assert main(["predict", str(run), str(synthetic), "-o", str(out), "--checkpoint", "last"]) == 0
    assert main(["eval", "--predictions", str(out), "--dataset", str(synthetic), "--metric", "waymo"]) == 0
    base = tmp_path / "ctrv.parquet"
    assert main(["predict", "--baseline", "ctrv", str(synthetic), "-o", str(base)]) == 0
    assert main(["eval", "--predictions", str(base), "--dataset", str(synthetic), "--metric", "waymo"]) == 0
    assert main(["predict", "--baseline", "ctrv", str(run), str(synthetic), "-o", str(base)]) == 1
    assert "one DATA argument" in capsys.readouterr().err


def test_bad_input_is_a_clear_error_before_any_work(synthetic, shared_data, tmp_path):
    with pytest.raises(TrainConfigError, match="unknown field.*model.depth"):
        from_dict({"model": {"depth": 3}})
    with pytest.raises(TrainConfigError, match="multiple of model.heads"):
        from_dict({"base": "tiny", "model": {"width": 30, "heads": 4}})
    with pytest.raises(TrainConfigError, match="positive integer"):
        from_dict({"data": {"num_agents": 0}})
    with pytest.raises(TrainConfigError, match="must be int"):
        from_dict({"data": {"num_agents": "8"}})
    with pytest.raises(TrainConfigError, match="neither a named config"):
        load_config("huge")
    assert {"tiny-a", "tiny-b", "tiny-c", "small-a"} <= set(NAMED_CONFIGS)
    assert not NAMED_CONFIGS["tiny-a"].model.recovery and NAMED_CONFIGS["tiny-a"].optim.mask_preset == "none"
    assert not NAMED_CONFIGS["tiny-b"].model.recovery and NAMED_CONFIGS["tiny-b"].optim.mask_preset == "rmp70"
    assert NAMED_CONFIGS["tiny-c"].model.recovery and NAMED_CONFIGS["tiny-c"].optim.mask_preset == "rmp70"
    # a run on synthetic (WOMD-shaped) data asked for AV1 predictions
    run = tmp_path / "run"
    train(synthetic, run, MICRO.replace("optim", epochs=1), max_steps_per_epoch=1, progress=False)
    av1 = tmp_path / "av1"
    convert("av1", [str(sample_path(shared_data, "av1") / "1.csv")], str(av1), progress=False)
    with pytest.raises(RmpdataError, match="trained on synthetic data; this dataset is av1"):
        predict_dataset(run, av1)
    # a checkpoint of another config
    other = tmp_path / "other"
    shutil.copytree(run, other)
    run_json = json.loads((other / "run.json").read_text())
    run_json["config"]["model"]["width"] = 64
    (other / "run.json").write_text(json.dumps(run_json))
    with pytest.raises(RmpdataError, match="another config"):
        predict_dataset(other, synthetic)
    (other / "checkpoints" / "last.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(RmpdataError, match="not a readable rmpdata checkpoint"):
        predict_dataset(other, synthetic, checkpoint="last")
    # a dataset without targets
    none = tmp_path / "no-targets"
    shutil.copytree(av1, none)
    agents_file = open_dataset(none).files("agents")[0]
    agents = pq.read_table(agents_file)
    index = agents.schema.get_field_index("is_target")
    pq.write_table(
        agents.set_column(index, "is_target", pa.array(np.zeros(agents.num_rows, bool))), agents_file
    )
    with pytest.raises(RmpdataError, match="no samples"):
        AgentForecastDataset(none, DataConfig(samples="targets"))
    assert main(["train", str(none), "-o", str(tmp_path / "r2"), "--config", "tiny"]) == 1
    assert not (tmp_path / "r2").exists()


def test_on_the_fly_masking_equals_the_split_rmpdata_mask_makes(shared_data, tmp_path):
    """Same generators, same seed, same re-derived AV1 kinematics: the inputs of epoch e are those of the
    split ``rmpdata mask --preset rmp70 --seed epoch_seed(seed, e)`` makes."""
    from rmpdata.train.data import epoch_seed

    folder = sample_path(shared_data, "av1")
    convert("av1", [str(folder / f"{n}.csv") for n in (1, 2, 3, 4)], str(tmp_path / "ds"), progress=False)
    config = DataConfig(num_agents=6, num_segments=0, samples="targets")
    data = AgentForecastDataset(tmp_path / "ds", config, pipeline=load_preset("rmp70"), seed=11)
    data.set_epoch(2)
    mask_dataset(tmp_path / "ds", tmp_path / "split", preset="rmp70", seed=epoch_seed(11, 2), progress=False)
    split = AgentForecastDataset(tmp_path / "split", config)
    assert len(data) == len(split) == 4
    for i in range(4):
        a, b = data[i], split[i]
        for key in ("agents", "agent_step_valid", "history", "history_valid", "future"):
            assert torch.equal(a[key], b[key]), key
    # and the history really is corrupted (and velocities re-derived, not the clean ones)
    clean = AgentForecastDataset(tmp_path / "ds", config)
    assert not torch.equal(clean[0]["agents"], data[0]["agents"])
