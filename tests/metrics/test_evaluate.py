"""Predictions table, validation errors, evaluate() on dataset directories, the CLI and submissions."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from metrics_helpers import cli_eval, cli_export

from rmpdata.cli import main
from rmpdata.errors import InputError
from rmpdata.metrics.argoverse import ArgoverseAccumulator, av1_config, av2_config, single_agent_scores
from rmpdata.metrics.evaluate import EvaluationOptions, evaluate
from rmpdata.metrics.predictions import predictions_table, read_predictions, write_predictions
from rmpdata.metrics.submission import (
    MotionChallengeSubmission,
    av2_submission_table,
    read_waymo_submission,
    write_av2_submission,
    write_waymo_submission,
)
from rmpdata.metrics.waymo import WaymoAccumulator, WaymoMetricsConfig, WaymoPredictionBatch, score_samples
from rmpdata.testing.factories import scene_parts, write_scenes
from rmpdata.testing.metric_inputs import (
    scene_track_keys,
    scenes_to_tables,
    synthetic_predictions,
    synthetic_scenes,
    waymo_ground_truth_from_scenes,
)


def write_dataset(path, scenes, parts=1, source="womd"):
    tables = scenes_to_tables(scenes, source=source)
    return write_scenes(path, scene_parts(tables, parts), config={"parts": parts})


@pytest.fixture(scope="module")
def waymo_case(tmp_path_factory):
    root = tmp_path_factory.mktemp("waymo")
    scenes = synthetic_scenes(30, 3, tracks_per_scenario=(6, 24))
    write_dataset(root / "ds", scenes, parts=2)
    xy, conf = synthetic_predictions(scenes, 5)
    sid, tid = scene_track_keys(scenes)
    write_predictions(predictions_table(sid, tid, xy, conf), root / "pred.parquet")
    return root, scenes, xy, conf, sid, tid


def test_evaluate_waymo_equals_array_level_metrics(waymo_case):
    root, scenes, xy, conf, _, _ = waymo_case
    result = evaluate(
        root / "pred.parquet", root / "ds", "waymo", options=EvaluationOptions(batch_scenarios=7)
    )
    config = WaymoMetricsConfig()
    acc = WaymoAccumulator(config)
    gt = waymo_ground_truth_from_scenes(scenes, config)
    acc.add(
        score_samples(
            gt, WaymoPredictionBatch(scenes.target_rows, xy, conf, np.ones(conf.shape, bool)), config
        )
    )
    expected = acc.result().to_dict()
    assert result["num_tracks"] == scenes.target_rows.size and result["num_scenarios"] == 30
    for key, row in expected["breakdowns"].items():
        for name, value in row.items():
            assert result["breakdowns"][key][name] == pytest.approx(value, abs=1e-6), (key, name)
    assert set(result["averages"]) >= {"soft_map", "map", "miss_rate", "min_ade"}


def test_evaluate_waymo_10hz_predictions_are_subsampled(waymo_case):
    root, scenes, xy, conf, sid, tid = waymo_case
    dense = np.repeat(xy, 5, axis=2)  # 80 points; points 4, 9, ... equal the 2 Hz ones
    r10 = evaluate(predictions_table(sid, tid, dense, conf), root / "ds", "waymo")
    r2 = evaluate(root / "pred.parquet", root / "ds", "waymo")
    assert r10["averages"] == pytest.approx(r2["averages"])


def test_cli_eval_prints_table_and_writes_json(waymo_case, capsys):
    root = waymo_case[0]
    out = root / "result.json"
    code = cli_eval(str(root / "pred.parquet"), str(root / "ds"), "--metric", "waymo", "-o", str(out))
    assert code == 0
    printed = capsys.readouterr().out
    assert "TYPE_VEHICLE_5" in printed and "Soft mAP" in printed
    data = json.loads(out.read_text())
    assert data["metric"] == "waymo" and "TYPE_CYCLIST_15" in data["breakdowns"]
    legacy = root / "legacy.json"
    assert (
        cli_eval(
            str(root / "pred.parquet"),
            str(root / "ds"),
            "--metric",
            "waymo",
            "--trajectory-types",
            "legacy",
            "-o",
            str(legacy),
        )
        == 0
    )
    assert json.loads(legacy.read_text())["config"]["trajectory_types"] == "legacy"


def test_cli_reports_bad_input_without_traceback(waymo_case, capsys):
    root, _, xy, conf, sid, tid = waymo_case
    bad = root / "bad.parquet"
    write_predictions(predictions_table(sid[1:], tid[1:], xy[1:], conf[1:]), bad)
    code = cli_eval(str(bad), str(root / "ds"), "--metric", "waymo")
    assert code == 1
    err = capsys.readouterr().err
    assert f"scenario {sid[0]}" in err and "no predictions" in err


def test_batch_size_must_be_positive(waymo_case, capsys):
    root = waymo_case[0]
    with pytest.raises(ValueError, match="batch_scenarios must be at least 1"):
        EvaluationOptions(batch_scenarios=0)
    args = ["eval", "--predictions", str(root / "pred.parquet"), "--dataset", str(root / "ds")]
    with pytest.raises(SystemExit) as info:
        main([*args, "--metric", "waymo", "--batch-scenarios", "0"])
    assert info.value.code == 2 and "must be at least 1" in capsys.readouterr().err


def test_waymo_submission_round_trip(waymo_case):
    root = waymo_case[0]
    size = write_waymo_submission(
        root / "pred.parquet",
        root / "sub.bin",
        account_name="me@example.com",
        unique_method_name="rmpdata-test",
        authors=["A", "B"],
        num_model_parameters="1K",
    )
    message = MotionChallengeSubmission()
    message.ParseFromString((root / "sub.bin").read_bytes())
    assert size > 0 and message.account_name == "me@example.com" and message.submission_type == 1
    assert message.authors == ["A", "B"] and len(message.scenario_predictions) == 30
    first = message.scenario_predictions[0]
    assert first.WhichOneof("prediction_set") == "single_predictions"
    traj = first.single_predictions.predictions[0].trajectories[0]
    assert len(traj.trajectory.center_x) == 16
    back = evaluate(read_waymo_submission(root / "sub.bin"), root / "ds", "waymo")
    direct = evaluate(root / "pred.parquet", root / "ds", "waymo")
    assert back["averages"] == pytest.approx(direct["averages"], abs=1e-9)  # float32 in both paths


def test_waymo_submission_wire_format_is_packed_proto2():
    msg = MotionChallengeSubmission()
    scen = msg.scenario_predictions.add(scenario_id="abc")
    obj = scen.single_predictions.predictions.add(object_id=7)
    st = obj.trajectories.add(confidence=0.5)
    st.trajectory.center_x.extend([1.0, 2.0])
    data = msg.SerializeToString()
    # field 1 (scenario_predictions, LEN) > field 2 (single_predictions) > field 1 (predictions) > ...
    assert data[0] == 0x0A
    # the packed center_x: tag 0x12 (field 2, LEN), length 8, two little-endian floats
    assert bytes([0x12, 0x08]) + np.array([1.0, 2.0], "<f4").tobytes() in data


def test_waymo_submission_needs_integer_object_ids(tmp_path):
    table = predictions_table(["s"], ["car-1"], np.zeros((1, 1, 16, 2)), np.ones((1, 1)))
    with pytest.raises(InputError, match="object ids are integers"):
        write_waymo_submission(table, tmp_path / "x.bin", account_name="a", unique_method_name="b")


# --- predictions validation ---------------------------------------------------------------------------


def base_table(num_tracks=2, modes=3, points=16):
    xy = np.random.default_rng(0).normal(size=(num_tracks, modes, points, 2))
    prob = np.full((num_tracks, modes), 1.0 / modes)
    return predictions_table([f"s{i}" for i in range(num_tracks)], ["1"] * num_tracks, xy, prob)


def test_read_predictions_orders_modes_and_round_trips(tmp_path):
    table = base_table()
    shuffled = table.take(pa.array([5, 0, 3, 1, 4, 2]))
    path = tmp_path / "p.parquet"
    pq.write_table(shuffled, path)
    preds = read_predictions(path)
    assert preds.xy.shape == (2, 3, 16, 2) and preds.mode_valid.all()
    original = read_predictions(table)
    np.testing.assert_array_equal(preds.xy, original.xy)
    assert read_predictions(preds.to_table()).xy.tolist() == preds.xy.tolist()


def test_interleaved_trajectory_column():
    table = base_table()
    preds = read_predictions(table)
    x = np.asarray(table.column("x").to_pylist())
    y = np.asarray(table.column("y").to_pylist())
    inter = np.stack([x, y], axis=-1).reshape(len(x), -1)
    alt = table.drop_columns(["x", "y"]).append_column(
        "trajectory", pa.array(inter.tolist(), pa.list_(pa.float64()))
    )
    np.testing.assert_array_equal(read_predictions(alt).xy, preds.xy)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (
            lambda t: t.set_column(4, "x", pa.array([[1.0] * 15] + t.column("x").to_pylist()[1:])),
            "different lengths",
        ),
        (
            lambda t: t.set_column(2, "mode", pa.array([0, 0, 2, 0, 1, 2], pa.int32())),
            "same mode appears twice",
        ),
        (
            lambda t: t.set_column(4, "x", pa.array([[float("nan")] * 16] + t.column("x").to_pylist()[1:])),
            "NaN or infinite coordinates",
        ),
        (lambda t: t.set_column(3, "probability", pa.array([float("nan")] + [0.3] * 5)), "NaN"),
        (lambda t: t.drop_columns(["mode"]), "no 'mode' column"),
    ],
)
def test_structural_errors_name_scenario_and_track(mutate, message):
    with pytest.raises(InputError, match=message) as info:
        read_predictions(mutate(base_table()))
    if "column" not in message:
        assert info.value.scenario_id == "s0" and "track '1'" in str(info.value)


def test_tracks_with_different_point_counts_are_an_error():
    a = base_table(1, points=16)
    b = predictions_table(["s9"], ["1"], np.zeros((1, 3, 15, 2)), np.full((1, 3), 1 / 3))
    with pytest.raises(InputError, match="15 points while others have 16") as info:
        read_predictions(pa.concat_tables([a, b]))
    assert info.value.scenario_id == "s9"


def test_waymo_coverage_errors(waymo_case):
    root, _, xy, conf, sid, tid = waymo_case
    ds = root / "ds"
    # wrong number of points
    with pytest.raises(InputError, match="16 points at 2 Hz or 80"):
        evaluate(predictions_table(sid, tid, xy[:, :, :15], conf), ds, "waymo")
    # a track that is not a target
    extra_tid = tid.copy()
    extra_tid[0] = "999999"
    with pytest.raises(InputError, match="not is_target targets") as info:
        evaluate(predictions_table(sid, extra_tid, xy, conf), ds, "waymo")
    assert info.value.scenario_id == sid[0]
    # an unknown scenario
    bad_sid = sid.copy()
    bad_sid[0] = "nope"
    with pytest.raises(InputError, match="does not have"):
        evaluate(predictions_table(bad_sid, tid, xy, conf), ds, "waymo")
    # missing scenario: an error unless scoring a subset
    keep = sid != sid[0]
    subset = predictions_table(sid[keep], tid[keep], xy[keep], conf[keep])
    with pytest.raises(InputError, match="no predictions"):
        evaluate(subset, ds, "waymo")
    result = evaluate(subset, ds, "waymo", options=EvaluationOptions(allow_missing_scenarios=True))
    assert result["num_scenarios"] == 29
    # more than 6 modes: the first 6 in submission order count (as the official op), silently
    xy7 = np.concatenate([xy, xy[:, :1] + 100.0], axis=1)
    conf7 = np.concatenate([conf, np.ones((len(conf), 1))], axis=1)
    r7 = evaluate(predictions_table(sid, tid, xy7, conf7), ds, "waymo")
    r6 = evaluate(predictions_table(sid, tid, xy, conf), ds, "waymo")
    assert r7["averages"] == pytest.approx(r6["averages"])


# --- Argoverse on datasets ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def av2_case(tmp_path_factory):
    root = tmp_path_factory.mktemp("av2")
    scenes = synthetic_scenes(
        20, 8, max_targets=3, tracks_per_scenario=(4, 10), num_steps=110, current_step=49
    )
    write_dataset(root / "ds", scenes, source="av2")
    steps = np.arange(50, 110)
    xy, prob = synthetic_predictions(scenes, 9, steps=steps)
    sid, tid = scene_track_keys(scenes)
    return root, scenes, xy, prob, sid, tid, steps


def test_evaluate_av2_single_equals_array_level(av2_case):
    root, scenes, xy, prob, sid, tid, steps = av2_case
    result = evaluate(predictions_table(sid, tid, xy, prob), root / "ds", "av2")
    truth = scenes.states(steps, scenes.target_rows)
    final_ok = truth["valid"][:, -1]
    acc = ArgoverseAccumulator(av2_config())
    gt = np.stack([truth["x"], truth["y"]], axis=-1)
    for k in (6, 1):
        acc.add_single(
            single_agent_scores(
                xy[final_ok],
                gt[final_ok],
                np.ones((final_ok.sum(), 6), bool),
                prob[final_ok],
                k,
                gt_valid=truth["valid"][final_ok],
            )
        )
    expected = acc.result()["values"]
    assert result["num_excluded_no_final_ground_truth"] == int((~final_ok).sum())
    for name, value in expected.items():
        assert result["values"][name] == pytest.approx(value, rel=1e-9), name
    assert "brier-minFDE_6" in result["values"] and "p-minFDE_6" not in result["values"]


def test_evaluate_av2_probability_rules(av2_case):
    root, _, xy, prob, sid, tid, _ = av2_case
    ds = root / "ds"
    with pytest.raises(InputError, match="sum to"):
        evaluate(predictions_table(sid, tid, xy, prob * 0.5), ds, "av2")
    bad = prob.copy()
    bad[0, 0] = -0.1
    bad[0, 1] += 0.1
    with pytest.raises(InputError, match=r"\[0, 1\]") as info:
        evaluate(predictions_table(sid, tid, xy, bad), ds, "av2")
    assert info.value.scenario_id == sid[0]
    with pytest.raises(InputError, match="need 60 points"):
        evaluate(predictions_table(sid, tid, xy[:, :, :59], prob), ds, "av2")
    with pytest.raises(InputError, match="at most 6"):
        xy7 = np.concatenate([xy, xy[:, :1]], axis=1)
        evaluate(predictions_table(sid, tid, xy7, np.full((len(sid), 7), 1 / 7)), ds, "av2")
    with pytest.raises(InputError, match="probability"):
        evaluate(predictions_table(sid, tid, xy), ds, "av2")


def test_evaluate_av2_multi_agent_worlds(av2_case):
    root, scenes, xy, prob, sid, tid, _ = av2_case
    # world probabilities: the same for every scored track of a scenario
    first = np.flatnonzero(np.concatenate(([True], sid[1:] != sid[:-1])))
    owner = np.repeat(first, np.diff(np.concatenate((first, [len(sid)]))))
    world_prob = prob[owner]
    result = evaluate(predictions_table(sid, tid, xy, world_prob), root / "ds", "av2-multi")
    assert {"avgMinFDE_6", "actorMR_6", "actorCR_6", "avgBrierMinFDE_6", "avgMinFDE_1"} <= set(
        result["values"]
    )
    assert result["values"]["avgMinFDE_6"] <= result["values"]["avgMinFDE_1"]
    with pytest.raises(InputError, match="same world probabilities"):
        evaluate(predictions_table(sid, tid, xy, prob), root / "ds", "av2-multi")


@pytest.mark.filterwarnings("ignore:The inplace keyword")  # inside av2's from_parquet, not ours
def test_av2_submission_parquet_reads_with_av2(av2_case, av2_module, tmp_path):
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission

    _, _, xy, prob, sid, tid, _ = av2_case
    path = tmp_path / "av2_submission.parquet"
    rows = write_av2_submission(predictions_table(sid, tid, xy, prob), path)
    assert rows == len(sid) * 6
    submission = ChallengeSubmission.from_parquet(path)
    probs, trajectories = submission.predictions[sid[0]]
    order = np.argsort(-prob[0], kind="stable")
    np.testing.assert_allclose(trajectories[tid[0]], xy[0][order])
    assert np.isclose(probs.sum(), 1.0)


def test_av2_submission_rejects_bad_probabilities(av2_case):
    _, _, xy, prob, sid, tid, _ = av2_case
    with pytest.raises(InputError, match="sum to 1"):
        av2_submission_table(predictions_table(sid, tid, xy, prob * 2))


def test_evaluate_av1_with_and_without_probabilities(tmp_path):
    scenes = synthetic_scenes(15, 2, max_targets=1, tracks_per_scenario=(3, 6), num_steps=50, current_step=19)
    write_dataset(tmp_path / "ds", scenes, source="av1")
    steps = np.arange(20, 50)
    xy, prob = synthetic_predictions(scenes, 4, num_modes=8, steps=steps)
    sid, tid = scene_track_keys(scenes)
    with_p = evaluate(predictions_table(sid, tid, xy, prob), tmp_path / "ds", "av1")
    assert {"p-minFDE_6", "p-MR_6", "brier-minFDE_6", "minADE_1"} <= set(with_p["values"])
    without = evaluate(predictions_table(sid, tid, xy), tmp_path / "ds", "av1")
    assert "brier-minFDE_6" not in without["values"] and "p-MR_6" not in without["values"]
    assert without["values"]["minFDE_6"] >= 0
    neg = prob.copy()
    neg[0, 0] = -1.0
    with pytest.raises(InputError, match="negative probability"):
        evaluate(predictions_table(sid, tid, xy, neg), tmp_path / "ds", "av1")
    # longer predictions are cut to the 30-step horizon, as eval_forecasting.py does
    longer = np.concatenate([xy, xy[:, :, -5:]], axis=2)
    cut = evaluate(predictions_table(sid, tid, longer, prob), tmp_path / "ds", "av1")
    assert cut["values"] == pytest.approx(with_p["values"])
    assert av1_config().horizon == 30


def test_waymo_interactive_joint_samples_and_submission(tmp_path):
    scenes = synthetic_scenes(12, 21, max_targets=2, tracks_per_scenario=(4, 12))
    write_dataset(tmp_path / "ds", scenes)
    xy, conf = synthetic_predictions(scenes, 22)
    sid, tid = scene_track_keys(scenes)
    first = np.flatnonzero(np.concatenate(([True], sid[1:] != sid[:-1])))
    owner = np.repeat(first, np.diff(np.concatenate((first, [len(sid)]))))
    joint_conf = conf[owner]
    table = predictions_table(sid, tid, xy, joint_conf)
    result = evaluate(table, tmp_path / "ds", "waymo-interactive")
    assert result["metric"] == "waymo-interactive"
    # the same joint samples built by hand
    config = WaymoMetricsConfig()
    gt = waymo_ground_truth_from_scenes(scenes, config)
    rows = scenes.target_rows
    scen = scenes.scenario_index[rows]
    uniq, sample = np.unique(scen, return_inverse=True)
    slot = np.arange(rows.size) - np.searchsorted(sample, sample)
    track = np.full((uniq.size, 2), -1)
    track[sample, slot] = rows
    jxy = np.zeros((uniq.size, 6, 2, 16, 2))
    jxy[sample, :, slot] = xy
    acc = WaymoAccumulator(config)
    acc.add(
        score_samples(
            gt, WaymoPredictionBatch(track, jxy, conf[first], np.ones((uniq.size, 6), bool)), config
        )
    )
    expected = acc.result().to_dict()["breakdowns"]
    for key, row in expected.items():
        for name, value in row.items():
            assert result["breakdowns"][key][name] == pytest.approx(value, abs=1e-6), (key, name)
    # joint samples differ from single-object ones
    assert result["breakdowns"] != evaluate(table, tmp_path / "ds", "waymo")["breakdowns"]
    # interaction submission round trip
    write_waymo_submission(
        table, tmp_path / "joint.bin", account_name="a", unique_method_name="b", interactive=True
    )
    message = MotionChallengeSubmission()
    message.ParseFromString((tmp_path / "joint.bin").read_bytes())
    assert message.submission_type == 2
    assert message.scenario_predictions[0].WhichOneof("prediction_set") == "joint_prediction"
    back = evaluate(read_waymo_submission(tmp_path / "joint.bin"), tmp_path / "ds", "waymo-interactive")
    assert back["averages"] == pytest.approx(result["averages"], abs=1e-9)
    # different confidences within a scenario are an error
    with pytest.raises(InputError, match="same confidence"):
        evaluate(predictions_table(sid, tid, xy, conf), tmp_path / "ds", "waymo-interactive")


def test_split_datasets_are_scored_on_the_source_truth(tmp_path):
    from rmpdata.dataset import schema

    scenes = synthetic_scenes(8, 31, tracks_per_scenario=(4, 10))
    tables = scenes_to_tables(scenes)
    agents = tables["agents"]
    truth = {f"gt_{c}": agents.column(c) for c in ("valid", "x", "y", "heading", "vx", "vy")}
    rng = np.random.default_rng(0)
    # corrupt the observation: drop a third of the states, add 5 m of noise to x
    valid = np.asarray(agents.column("valid").to_pylist()) & (rng.random(agents.num_rows) > 0.33)
    x = np.asarray(agents.column("x").to_pylist(), dtype=float) + rng.normal(0, 5.0, agents.num_rows)
    observed = agents.set_column(agents.schema.get_field_index("valid"), "valid", pa.array(valid))
    observed = observed.set_column(observed.schema.get_field_index("x"), "x", pa.array(x))
    for name, column in truth.items():
        observed = observed.append_column(name, column)
    observed = observed.append_column("gt_track_id", agents.column("track_id"))
    split_tables = dict(tables, agents=schema.conform(observed, "agents", split=True))
    write_scenes(tmp_path / "split", [split_tables], stage="test")
    write_dataset(tmp_path / "plain", scenes)
    xy, conf = synthetic_predictions(scenes, 32)
    sid, tid = scene_track_keys(scenes)
    table = predictions_table(sid, tid, xy, conf)
    on_split = evaluate(table, tmp_path / "split", "waymo")
    on_plain = evaluate(table, tmp_path / "plain", "waymo")
    assert on_split["breakdowns"] == on_plain["breakdowns"]


def test_cli_export_submission(waymo_case, av2_case, tmp_path, capsys):
    root = waymo_case[0]
    out = tmp_path / "waymo.bin"
    code = cli_export(
        str(root / "pred.parquet"),
        "waymo",
        str(out),
        "--account-name",
        "me@example.com",
        "--method-name",
        "m",
        "--author",
        "A",
        "--num-model-parameters",
        "3M",
    )
    assert code == 0 and "MotionChallengeSubmission" in capsys.readouterr().out
    message = MotionChallengeSubmission()
    message.ParseFromString(out.read_bytes())
    assert message.unique_method_name == "m" and message.num_model_parameters == "3M"
    _, _, xy, prob, sid, tid, _ = av2_case
    write_predictions(predictions_table(sid, tid, xy, prob), tmp_path / "av2_pred.parquet")
    out2 = tmp_path / "av2.parquet"
    assert cli_export(str(tmp_path / "av2_pred.parquet"), "av2", str(out2)) == 0
    assert pq.read_schema(out2).names == [
        "scenario_id",
        "track_id",
        "probability",
        "predicted_trajectory_x",
        "predicted_trajectory_y",
    ]


def test_errors_name_the_row_of_the_input_table():
    table = base_table(3)  # rows: s0 modes 0-2, s1 modes 0-2, s2 modes 0-2
    modes = table.column("mode").to_pylist()
    modes[7] = modes[6]  # s2: mode 0 twice (rows 6 and 7)
    reordered = table.set_column(2, "mode", pa.array(modes, pa.int32())).take(
        pa.array([8, 7, 6, 0, 1, 2, 3, 4, 5])
    )
    with pytest.raises(InputError, match="same mode appears twice") as info:
        read_predictions(reordered)
    assert info.value.scenario_id == "s2" and info.value.row in (1, 2)


def test_bulk_encoded_submission_is_byte_identical_to_the_message_classes(waymo_case, tmp_path):
    root = waymo_case[0]
    fields = dict(
        account_name="me@example.com",
        unique_method_name="m",
        authors=["A"],
        affiliation="X",
        num_model_parameters="1M",
        uses_lidar_data=False,
    )
    write_waymo_submission(root / "pred.parquet", tmp_path / "fast.bin", **fields)
    from rmpdata.metrics.submission import waymo_submission

    assert (tmp_path / "fast.bin").read_bytes() == waymo_submission(
        root / "pred.parquet", **fields
    ).SerializeToString()
    # negative and large object ids, fewer modes for some tracks, 10 Hz input
    xy = np.random.default_rng(0).normal(size=(4, 7, 80, 2))
    table = predictions_table(
        ["a", "a", "bb", "c"], ["-5", "2147483647", "300", "0"], xy, np.ones((4, 7)) / 7
    )
    keep = np.ones(28, dtype=bool)
    keep[7 * 2 + 3 :] = False  # track 2 keeps 3 modes, track 3 one
    keep[7 * 3] = True
    table = table.filter(pa.array(keep))
    write_waymo_submission(table, tmp_path / "fast2.bin", account_name="a", unique_method_name="b")
    expected = waymo_submission(table, account_name="a", unique_method_name="b").SerializeToString()
    assert (tmp_path / "fast2.bin").read_bytes() == expected


@pytest.mark.parametrize("metric, steps", [("waymo", [30, 31]), ("waymo", [10]), ("av2", [70])])
def test_target_flag_set_on_only_some_steps_names_scenario_and_track(metric, steps):
    from rmpdata.metrics.ground_truth import future_ground_truth, waymo_ground_truth

    timing = {} if metric == "waymo" else {"num_steps": 110, "current_step": 49}
    scenes = synthetic_scenes(3, 11, tracks_per_scenario=(4, 6), **timing)
    tables = scenes_to_tables(scenes, source="womd" if metric == "waymo" else "av2")
    agents = tables["agents"]
    is_target = np.asarray(agents.column("is_target").to_pylist())
    sid = np.asarray(agents.column("scenario_id").to_pylist())
    tid = np.asarray(agents.column("track_id").to_pylist())
    step = np.asarray(agents.column("step").to_pylist())
    # one target of the last scenario loses its flag on some scored steps (Waymo: 10 is the current step)
    victim = np.flatnonzero(is_target & (sid == sid[is_target][-1]))[0]
    rows = (sid == sid[victim]) & (tid == tid[victim]) & np.isin(step, steps)
    flags = is_target & ~rows
    agents = agents.set_column(agents.schema.get_field_index("is_target"), "is_target", pa.array(flags))
    with pytest.raises(InputError, match="is_target is set on only some of") as info:
        if metric == "waymo":
            waymo_ground_truth(tables["scenarios"], agents, WaymoMetricsConfig())
        else:
            future_ground_truth(tables["scenarios"], agents, 60)
    assert info.value.scenario_id == sid[victim] and repr(str(tid[victim])) in str(info.value)


@pytest.mark.parametrize("position", ["last", "first"])
def test_agents_of_a_scenario_missing_from_the_scenarios_table_are_named(position):
    from rmpdata.metrics.ground_truth import waymo_ground_truth

    tables = scenes_to_tables(synthetic_scenes(3, 12, tracks_per_scenario=(4, 6)), source="womd")
    scenarios = tables["scenarios"]
    ids = scenarios.column("scenario_id").to_pylist()
    missing = ids[-1] if position == "last" else ids[0]
    # before: a track of the missing last scenario got a NaN row that passed the grouping check
    kept = scenarios.filter(pa.array([s != missing for s in ids]))
    with pytest.raises(InputError, match="not in this part's scenarios table") as info:
        waymo_ground_truth(kept, tables["agents"], WaymoMetricsConfig())
    assert repr(missing) in str(info.value)
