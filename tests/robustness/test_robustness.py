"""``rmpdata robustness``: the table against ``rmpdata eval`` by hand, flat and rising curves, external
predictions, resuming, determinism across workers, bad input, and the report in a browser."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from browser_probe import chromium, probe_page, screenshot

from rmpdata.baselines import predict_dataset
from rmpdata.cli import main
from rmpdata.errors import RmpdataError
from rmpdata.masking import make_suite
from rmpdata.metrics.predictions import write_predictions
from rmpdata.robustness import ExternalPredictions, TrainedRun, make_predictors, run_robustness
from rmpdata.robustness.levels import load_suite
from rmpdata.robustness.table import HEADLINE_METRICS
from rmpdata.synthetic import SceneConfig, write_synthetic_dataset

LEVELS = {"random_steps": [0.0, 0.5, 0.9], "noise": [0.0, 0.5, 1.0]}


@pytest.fixture(scope="module")
def suites(tmp_path_factory) -> dict[str, Path]:
    """Two tiny suites (three levels each) of 12 synthetic AV1-shaped scenes."""
    root = tmp_path_factory.mktemp("robustness")
    data = root / "data"
    write_synthetic_dataset(
        data, 12, seed=3, config=SceneConfig.av1(num_agents=(6, 10)), scenes_per_part=6, progress=False
    )
    out = {}
    for family, levels in LEVELS.items():
        make_suite(data, root / family, family=family, levels=levels, seed=1, progress=False)
        out[family] = root / family
    return out


@pytest.fixture(scope="module")
def baseline_run(suites, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "out"
    code = main(
        ["robustness", str(suites["random_steps"]), str(suites["noise"]), "-o", str(out)]
        + ["--baseline", "ctrv", "--quiet"]
    )
    assert code == 0
    return out


def _eval_by_hand(predictions: Path, split: Path, out: Path) -> dict:
    assert (
        main(
            ["eval", "--predictions", str(predictions), "--dataset", str(split), "--metric", "av1"]
            + ["-o", str(out), "--quiet"]
        )
        == 0
    )
    return json.loads(out.read_text())


def test_table_has_one_row_per_family_level_model_metric_equal_to_eval_by_hand(
    suites, baseline_run, tmp_path
):
    table = pl.read_parquet(baseline_run / "tables" / "robustness.parquet")
    assert pl.read_csv(baseline_run / "tables" / "robustness.csv").height == table.height
    keys = table.select("family", "level", "model", "metric")
    assert keys.n_unique() == table.height
    metrics = table["metric"].unique().to_list()
    assert set(HEADLINE_METRICS["av1"]) <= set(metrics)
    assert table.height == sum(len(v) for v in LEVELS.values()) * 1 * len(metrics)
    for family, suite in suites.items():
        for entry in json.loads((suite / "suite.json").read_text())["levels"]:
            split = suite / entry["path"]
            by_hand = tmp_path / f"{entry['name']}.parquet"
            write_predictions(predict_dataset(split, stride=1), by_hand)  # the baseline, run by hand
            stored = baseline_run / "levels" / "ctrv" / entry["name"] / "predictions.parquet"
            assert pq.read_table(stored).equals(pq.read_table(by_hand))
            result = _eval_by_hand(by_hand, split, tmp_path / f"{entry['name']}.json")
            rows = table.filter((pl.col("family") == family) & (pl.col("level_name") == entry["name"]))
            got = dict(zip(rows["metric"].to_list(), rows["value"].to_list()))
            assert got == result["values"]  # exactly, not approximately
            counts = dict(zip(rows["metric"].to_list(), rows["num_agents"].to_list()))
            assert counts == result["counts"]
            assert rows["observed_fraction"].unique().to_list() == [entry["observed_fraction"]]


def test_baseline_rises_under_noise_and_is_flat_when_only_history_is_dropped(baseline_run):
    table = pl.read_parquet(baseline_run / "tables" / "robustness.parquet")
    noise = table.filter((pl.col("family") == "noise") & (pl.col("metric") == "minADE_6")).sort("level_order")
    values = noise["value"].to_list()
    assert values[0] < values[1] < values[2]
    assert noise["relative_degradation"].to_list()[0] == 1.0
    assert noise["first_10pct_loss_level"].unique().to_list() == [0.5]
    # The baseline reads only the last observed state, every level keeps the targets' current step, and
    # synthetic scenes carry measured velocities (not re-derived): dropping history cannot change it.
    dropped = table.filter((pl.col("family") == "random_steps") & (pl.col("model") == "ctrv"))
    assert dropped.group_by("metric").agg(pl.col("value").n_unique())["value"].max() == 1
    assert dropped["first_10pct_loss_level"].is_null().all()
    summary = pl.read_parquet(baseline_run / "tables" / "summary.parquet")
    row = summary.filter((pl.col("family") == "noise") & (pl.col("metric") == "minADE_6")).row(0, named=True)
    assert row["worst_level"] == 1.0 and row["worst_level_value"] == values[2]
    assert row["worst_level_degradation"] == pytest.approx(values[2] / values[0], rel=1e-12)


def test_predictions_dir_is_scored_as_eval_and_a_model_ignoring_its_input_is_flat(
    suites, baseline_run, tmp_path
):
    # A "model" that ignores its input: the same forecasts (the baseline's on the clean level) at every level.
    external = tmp_path / "team"
    external.mkdir()
    clean = predict_dataset(suites["noise"] / "noise-0", stride=1)
    names = [e["name"] for s in suites.values() for e in json.loads((s / "suite.json").read_text())["levels"]]
    for name in names:
        write_predictions(clean, external / f"{name}.parquet")
    out = tmp_path / "out"
    assert (
        main(
            [
                "robustness",
                str(suites["random_steps"]),
                str(suites["noise"]),
                "-o",
                str(out),
                "--quiet",
                "--baseline",
                "ctrv",
                "--predictions-dir",
                str(external),
            ]
        )
        == 0
    )
    table = pl.read_parquet(out / "tables" / "robustness.parquet")
    assert table["model"].unique(maintain_order=True).to_list() == ["ctrv", "team"]
    team = table.filter(pl.col("model") == "team")
    assert team.filter(pl.col("relative_degradation").is_not_null())[
        "relative_degradation"
    ].unique().to_list() == [1.0]
    assert team["first_10pct_loss_level"].is_null().all()
    assert not (out / "levels" / "team" / "noise-05" / "predictions.parquet").exists()  # read in place
    for family, suite in suites.items():
        for entry in json.loads((suite / "suite.json").read_text())["levels"]:
            result = _eval_by_hand(
                external / f"{entry['name']}.parquet", suite / entry["path"], tmp_path / "e.json"
            )
            rows = team.filter((pl.col("family") == family) & (pl.col("level_name") == entry["name"]))
            assert dict(zip(rows["metric"].to_list(), rows["value"].to_list())) == result["values"]
    # The baseline's rows are the same as in a run without the external model.
    alone = pl.read_parquet(baseline_run / "tables" / "robustness.parquet")
    assert table.filter(pl.col("model") == "ctrv").equals(alone)
    # An external file changed: only its level is scored again.
    noisy = clean.set_column(
        clean.schema.get_field_index("x"),
        "x",
        pl.from_arrow(clean)["x"].list.eval(pl.element() + 1.0).to_arrow(),
    )
    write_predictions(noisy, external / "noise-1.parquet")
    again = run_robustness(
        [suites["random_steps"], suites["noise"]],
        out,
        make_predictors(baselines=["ctrv"], predictions_dirs=[str(external)]),
        progress=False,
    )
    assert (again.scored, again.predicted) == (1, 0)
    changed = again.table.filter(
        (pl.col("model") == "team") & (pl.col("level_name") == "noise-1") & (pl.col("metric") == "minADE_6")
    )
    assert changed["relative_degradation"][0] > 1.0


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_rerun_recomputes_nothing_and_workers_give_the_same_files(suites, baseline_run, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(baseline_run, out)
    stamps = {p: p.stat().st_mtime_ns for p in (out / "levels").rglob("*") if p.is_file()}
    before = _files(out)
    summary = run_robustness(
        [suites["random_steps"], suites["noise"]], out, make_predictors(baselines=["ctrv"]), progress=False
    )
    assert (summary.jobs, summary.scored, summary.predicted) == (6, 0, 0)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # no job file rewritten
    assert _files(out) == before  # and the rebuilt table, plots and report are byte-identical
    # Killed after predicting, before scoring: the predictions are kept, only the scores are computed.
    (out / "levels" / "ctrv" / "noise-0.5" / "scores.json").unlink()
    summary = run_robustness(
        [suites["random_steps"], suites["noise"]], out, make_predictors(baselines=["ctrv"]), progress=False
    )
    assert (summary.scored, summary.predicted) == (1, 0)
    assert _files(out) == before
    summary = run_robustness(
        [suites["random_steps"], suites["noise"]],
        out,
        make_predictors(baselines=["ctrv"]),
        progress=False,
        overwrite=True,
    )
    assert (summary.scored, summary.predicted) == (6, 6)
    assert _files(out) == before
    parallel = tmp_path / "parallel"
    run_robustness(
        [suites["random_steps"], suites["noise"]],
        parallel,
        make_predictors(baselines=["ctrv"]),
        workers=2,
        progress=False,
    )
    assert _files(parallel).keys() == before.keys()
    for name, data in _files(parallel).items():
        if name.endswith((".parquet", ".csv", ".png")) or name.startswith("levels"):
            assert data == before[name], name


def test_reference_level_is_the_least_corrupted_one(tmp_path, suites):
    data = json.loads((suites["noise"] / "suite.json").read_text())["parent"]["path"]
    make_suite(data, tmp_path / "trunc", family="truncate", levels=[1, 5, 20], progress=False)
    suite = load_suite(tmp_path / "trunc")
    assert [lv.name for lv in suite.levels] == ["truncate-20", "truncate-05", "truncate-01"]
    assert suite.metric == "av1"
    summary = run_robustness(
        [tmp_path / "trunc"], tmp_path / "out", make_predictors(baselines=["ctrv"]), progress=False
    )
    assert summary.table["reference_level"].unique().to_list() == [20.0]


def test_bad_input_is_refused_before_any_work(suites, tmp_path, capsys):
    out = tmp_path / "out"
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "random_steps-0.parquet").write_bytes(b"")
    with pytest.raises(
        RmpdataError, match=r"no predictions for 2 level\(s\): random_steps-0.5.parquet, random_steps-0.9"
    ):
        run_robustness(
            [suites["random_steps"]], out, make_predictors(predictions_dirs=[str(partial)]), progress=False
        )
    assert not out.exists()
    with pytest.raises(RmpdataError, match="not a benchmark suite"):
        run_robustness([tmp_path], out, make_predictors(baselines=["ctrv"]))
    with pytest.raises(RmpdataError, match="give one suite per family"):
        run_robustness([suites["noise"], suites["noise"]], out, make_predictors(baselines=["ctrv"]))
    with pytest.raises(RmpdataError, match="two models are labelled 'ctrv'"):
        make_predictors(baselines=["ctrv"], predictions_dirs=[f"ctrv={partial}"])
    with pytest.raises(RmpdataError, match="nothing to score"):
        make_predictors()
    with pytest.raises(RmpdataError, match="label 'a b'"):
        make_predictors(predictions_dirs=[f"a b={partial}"])
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(RmpdataError, match="not an rmpdata robustness run"):
        run_robustness([suites["noise"]], foreign, make_predictors(baselines=["ctrv"]))
    # On the command line: a clear message and exit 1, never a traceback.
    assert (
        main(["robustness", str(suites["noise"]), "-o", str(out), "--model", str(tmp_path / "no-run")]) == 1
    )
    err = capsys.readouterr().err
    assert "rmpdata robustness: error:" in err and "Traceback" not in err
    assert not out.exists()


def test_a_broken_external_file_fails_its_job_only(suites, tmp_path):
    external = tmp_path / "broken"
    external.mkdir()
    clean = predict_dataset(suites["noise"] / "noise-0", stride=1)
    for name in ("noise-0", "noise-0.5"):
        write_predictions(clean, external / f"{name}.parquet")
    write_predictions(clean.slice(0, clean.num_rows - 6), external / "noise-1.parquet")  # one track short
    summary = run_robustness(
        [suites["noise"]], tmp_path / "out", make_predictors(predictions_dirs=[str(external)]), progress=False
    )
    assert not summary.ok
    assert [(f["model"], f["level"]) for f in summary.failures] == [("broken", "noise-1")]
    assert "have no predictions" in summary.failures[0]["message"]
    assert sorted(summary.table["level_name"].unique().to_list()) == ["noise-0", "noise-0.5"]
    marker = json.loads((tmp_path / "out" / "robustness.json").read_text())
    assert marker["failures"][0]["level"] == "noise-1"
    assert "Failures" in (tmp_path / "out" / "report.md").read_text()


def test_trained_run_fingerprint_follows_checkpoint_bytes_not_logs(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text("size = 1\n")
    (run / "best.safetensors").write_bytes(b"\x00" * 16)
    predictor = TrainedRun("run", run)
    first = predictor.fingerprint()
    (run / "train.jsonl").write_text('{"step": 1}\n')
    assert predictor.fingerprint() == first
    (run / "best.safetensors").write_bytes(b"\x01" * 16)
    assert predictor.fingerprint() != first
    assert ExternalPredictions("x", tmp_path).level_fingerprint("a") == {
        "kind": "external",
        "file_sha256": None,
    }


def test_report_renders_in_chromium(baseline_run, tmp_path):
    executable = chromium()
    page = (baseline_run / "report.html").read_text()
    assert "<img" in page and 'src="data:image/png;base64,' in page  # self-contained
    seen = probe_page(executable, page, tmp_path)
    marker = json.loads((baseline_run / "robustness.json").read_text())
    assert len(seen["images"]) == len(marker["plots"]) == 2
    for image in seen["images"]:
        assert image["complete"] and image["width"] > 300 and image["height"] > 200, image
    assert len(seen["tables"]) == 2 + 2 * 2
    for table in seen["tables"]:
        assert table["columns"] > 0 and table["rows"] >= max(1, table["expected_rows"]), table
    pixels = screenshot(executable, baseline_run / "report.html", tmp_path / "shot.png", tmp_path)
    assert pixels.std() > 0.05
    markdown = (baseline_run / "report.md").read_text()
    for family in LEVELS:
        assert f"]({family}/curves.png)" in markdown and (baseline_run / family / "curves.png").is_file()
    assert np.isfinite(
        pl.read_parquet(baseline_run / "tables" / "summary.parquet")["reference_value"].to_numpy()
    ).all()


def test_degradation_figures_by_hand():
    """mAP loses when it falls, errors when they rise; a zero reference has no ratio; truncation's
    first loss level is its least corrupted one (the largest k), not the smallest value."""
    from rmpdata.robustness.levels import Level, Suite
    from rmpdata.robustness.table import with_degradation

    levels = tuple(
        Level("truncate", k, f"truncate-{int(k):02d}", Path("."), "", None, order)
        for order, k in enumerate([20.0, 10.0, 5.0, 1.0])
    )
    suite = Suite(Path("."), "truncate", {}, "waymo", levels)
    rows = []
    for level, (soft_map, ade, rate) in zip(
        levels, [(0.5, 1.0, 0.0), (0.46, 1.05, 0.1), (0.44, 1.2, 0.2), (0.2, 3.0, 0.3)]
    ):
        for metric, value in (("soft_map", soft_map), ("min_ade", ade), ("overlap_rate", rate)):
            rows.append(
                {
                    "family": "truncate",
                    "level": level.level,
                    "level_name": level.name,
                    "level_order": level.order,
                    "observed_fraction": None,
                    "model": "m",
                    "metric": metric,
                    "value": value,
                    "num_agents": 3,
                    "higher_is_better": metric == "soft_map",
                }
            )
    table = with_degradation(pl.DataFrame(rows), [suite])

    def column(metric: str, name: str) -> list:
        return table.filter(pl.col("metric") == metric).sort("level_order")[name].to_list()

    assert column("soft_map", "relative_degradation") == pytest.approx([1.0, 0.92, 0.88, 0.4])
    assert column("soft_map", "relative_loss") == pytest.approx([0.0, 0.08, 0.12, 0.6])
    assert column("soft_map", "first_10pct_loss_level") == [5.0] * 4
    assert column("min_ade", "relative_loss") == pytest.approx([0.0, 0.05, 0.2, 2.0])
    assert column("min_ade", "first_10pct_loss_level") == [5.0] * 4
    assert column("overlap_rate", "relative_degradation") == [None] * 4
    assert column("overlap_rate", "first_10pct_loss_level") == [None] * 4
    assert column("min_ade", "reference_level") == [20.0] * 4


@pytest.mark.ray
def test_jobs_on_ray_give_the_files_of_a_local_run(suites, baseline_run, tmp_path, ray_cluster):
    out = tmp_path / "ray"
    summary = run_robustness(
        [suites["random_steps"], suites["noise"]],
        out,
        make_predictors(baselines=["ctrv"]),
        engine="ray",
        progress=False,
    )
    assert summary.ok and summary.scored == 6
    local = _files(baseline_run)
    for name, data in _files(out).items():
        if name.endswith((".parquet", ".csv", ".png")) or name.startswith("levels"):
            assert data == local[name], name
