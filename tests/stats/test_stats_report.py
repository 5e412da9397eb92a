"""make_report / ``rmpdata stats``: tables, plots, report.md and report.html for datasets and splits."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest
from stats_scenes import HandScene, Track, random_patterns, scene_tables, write_hand_dataset

from rmpdata.cli import main
from rmpdata.dataset import DatasetWriter, schema
from rmpdata.errors import RmpdataError
from rmpdata.stats import ReportConfig, make_report
from rmpdata.stats import plots as stats_plots

TABLES = (
    "agent_completeness",
    "scenario_completeness",
    "datasets",
    "summary_by_dataset",
    "summary_by_selection",
    "summary_by_group",
    "summary_by_object_type",
    "summary_by_source_split",
    "observed_fraction_histogram",
    "first_observed_step",
    "gap_lengths",
)


def _scenes(seed: int, count: int, current_step: int, num_steps: int, source: str) -> list[HandScene]:
    rng = np.random.default_rng(seed)
    scenes = []
    for i in range(count):
        tracks = [Track("1" * num_steps, is_target=True, is_scored=True)]
        for j, pattern in enumerate(random_patterns(rng, 12, num_steps, 0.75)):
            tracks.append(Track(pattern, object_type=("vehicle", "pedestrian")[j % 2], is_sdc=j == 0))
        scenes.append(HandScene(f"{source}{seed}-{i}", current_step, tracks, source=source))
    return scenes


def _hand_split(parent: Path, out: Path, scenes: list[HandScene], seed: int) -> Path:
    """A split of ``parent`` made by hand: drops random history observations of every track."""
    tables = scene_tables(scenes)
    agents = tables["agents"]
    rng = np.random.default_rng(seed)
    valid = agents["valid"].to_numpy(zero_copy_only=False)
    steps = agents["step"].to_numpy()
    current = scenes[0].current_step
    observed = valid & ~((steps <= current) & (rng.random(len(valid)) < 0.3))
    split = agents.set_column(agents.schema.get_field_index("valid"), "valid", pa.array(observed))
    split = split.append_column("gt_valid", agents["valid"]).append_column("gt_track_id", agents["track_id"])
    tables["agents"] = schema.conform(split, "agents")
    writer = DatasetWriter(out, source=scenes[0].source, stage="mask", config={"hand": seed}, parent=parent)
    writer.write_part("part-00000", tables)
    writer.finalize()
    return out


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("report_inputs")
    womd_like = _scenes(1, 6, 10, 91, "womd")
    av_like = _scenes(2, 5, 19, 50, "av1")
    womd = write_hand_dataset(root / "womd_like", [womd_like[:3], womd_like[3:]], source="womd")
    av1 = write_hand_dataset(root / "av1_like", [av_like], source="av1")
    split = _hand_split(womd, root / "womd_like_split", womd_like, seed=5)
    return {"womd": womd, "av1": av1, "split": split}


@pytest.fixture(scope="module")
def report(inputs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("report") / "report"
    return make_report(
        [inputs["womd"], inputs["split"], inputs["av1"]], out, config=ReportConfig(progress=False)
    )


def test_report_files(report) -> None:
    out = report.out
    assert report.report_md == out / "report.md" and report.report_md.is_file()
    assert report.report_html.is_file() and (out / "report.json").is_file()
    for name in (*TABLES, "split_comparison"):
        assert (out / "tables" / f"{name}.parquet").is_file(), name
        assert (out / "tables" / f"{name}.csv").is_file(), name
    parquet = pl.read_parquet(out / "tables" / "summary_by_selection.parquet")
    csv = pl.read_csv(out / "tables" / "summary_by_selection.csv")
    assert parquet.height == csv.height == 6
    assert [d.label for d in report.datasets] == ["womd_like", "womd_like_split", "av1_like"]
    assert report.pairs == (("womd_like", "womd_like_split"),)
    assert set(report.plots) == {"observed_fraction", "gap_lengths", "first_observed_step", "split_0"}
    assert not list(out.parent.glob(".*tmp*")), "temporary directory left behind"


def test_headline_figures(report, inputs: dict[str, Path]) -> None:
    figures = {d.label: d for d in report.datasets}
    assert figures["womd_like"].selected_complete_share == 1.0
    assert figures["womd_like"].other_complete_share < 0.2
    assert figures["womd_like"].agents == 6 * 13 and figures["womd_like"].selected_agents == 6
    assert figures["womd_like_split"].selected_complete_share < 1.0  # the split corrupted targets too
    assert figures["womd_like_split"].parent == "womd_like"
    agents = pl.read_parquet(report.tables["agent_completeness"])
    assert agents.height == 6 * 13 * 2 + 5 * 13
    comparison = pl.read_parquet(report.tables["split_comparison"])
    row = comparison.filter(pl.col("metric") == "complete_share").row(0, named=True)
    assert row["split_value"] < row["parent_value"]
    assert (
        "womd_like: 100.0% of the 6 selected agents have a complete history" in report.report_md.read_text()
    )


def test_plots_are_real_images(report) -> None:
    from matplotlib.image import imread

    for name, path in report.plots.items():
        assert path.stat().st_size > 10_000, name
        pixels = imread(path)
        assert pixels.shape[0] >= 300 and pixels.shape[1] >= 400, name
        rgb = (pixels[..., :3] * 255).astype(np.uint32)
        colours = np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2])
        assert colours.size > 50, name  # bars, text and antialiasing, not a blank canvas
        assert pixels[..., :3].std() > 0.05, name


def test_markdown_has_every_table_and_plot(report) -> None:
    text = report.report_md.read_text()
    for name in (
        "datasets",
        "summary_by_selection",
        "summary_by_group",
        "gap_lengths",
        "scenario_completeness",
    ):
        assert f"tables/{name}.csv" in text
    for path in report.plots.values():
        assert f"](plots/{path.name})" in text
    html = report.report_html.read_text()
    assert html.count("data:image/png;base64,") == len(report.plots)
    assert 'src="plots/' not in html  # self-contained


def test_same_inputs_give_identical_files(inputs: dict[str, Path], tmp_path: Path, report) -> None:
    again = make_report(
        [inputs["womd"], inputs["split"], inputs["av1"]],
        tmp_path / "again",
        config=ReportConfig(progress=False),
    )

    def digests(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    assert digests(again.out) == digests(report.out)


def test_one_and_two_workers_give_identical_tables(inputs: dict[str, Path], tmp_path: Path, report) -> None:
    # Two workers through the command line (the executor's process pool); the fixture ran in-process.
    out = tmp_path / "two"
    datasets = [str(inputs["womd"]), str(inputs["split"]), str(inputs["av1"])]
    assert main(["stats", *datasets, "-o", str(out), "--no-plots", "--workers", "2", "--quiet"]) == 0
    for name in TABLES:
        for suffix in (".parquet", ".csv"):
            one, two = report.out / "tables" / f"{name}{suffix}", out / "tables" / f"{name}{suffix}"
            if one.exists() or two.exists():
                assert one.read_bytes() == two.read_bytes(), f"{name}{suffix}"


def test_report_without_matplotlib(inputs: dict[str, Path], tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(stats_plots, "matplotlib_available", lambda: False)
    summary = make_report([inputs["av1"]], tmp_path / "r", config=ReportConfig(progress=False))
    assert summary.plots == {}
    assert not (summary.out / "plots").exists()
    assert "matplotlib is not installed" in summary.report_md.read_text()
    assert (summary.out / "tables" / "summary_by_selection.csv").is_file()


def test_refuses_to_overwrite_something_else(inputs: dict[str, Path], tmp_path: Path) -> None:
    target = tmp_path / "busy"
    target.mkdir()
    (target / "precious.txt").write_text("keep me")
    with pytest.raises(RmpdataError, match="not an rmpdata stats report"):
        make_report([inputs["av1"]], target, config=ReportConfig(progress=False, plots=False))
    assert (target / "precious.txt").read_text() == "keep me"
    # An earlier report is replaced.
    first = make_report([inputs["av1"]], tmp_path / "r", config=ReportConfig(progress=False, plots=False))
    second = make_report([inputs["womd"]], first.out, config=ReportConfig(progress=False, plots=False))
    assert [d.label for d in second.datasets] == ["womd_like"]


def test_cli(inputs: dict[str, Path], tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli_report"
    code = main(["stats", str(inputs["womd"]), str(inputs["av1"]), "-o", str(out), "--no-plots"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "report.html" in printed and "womd_like" in printed and "selected 100.0%" in printed
    assert (out / "report.html").is_file()
    code = main(["stats", str(tmp_path / "missing"), "-o", str(tmp_path / "x"), "--quiet"])
    assert code != 0
    assert "not a dataset directory" in capsys.readouterr().err


def test_bad_max_report_rows_is_a_clear_error(inputs: dict[str, Path], tmp_path: Path, capsys) -> None:
    # A negative value used to end in a polars ValueError traceback after every dataset was measured.
    with pytest.raises(SystemExit) as info:
        main(["stats", str(inputs["womd"]), "-o", str(tmp_path / "r"), "--max-report-rows", "-3"])
    assert info.value.code == 2 and "--max-report-rows" in capsys.readouterr().err
    with pytest.raises(RmpdataError, match="max_report_rows must be at least 1"):
        ReportConfig(max_report_rows=0)
    assert not (tmp_path / "r").exists()


def test_empty_dataset_and_no_selected_agents(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    DatasetWriter(empty, source="synthetic", stage="handmade", config={}).finalize()
    unselected = write_hand_dataset(
        tmp_path / "unselected", [[HandScene("u", 2, [Track("1101"), Track("0000")])]]
    )
    summary = make_report([empty, unselected], tmp_path / "r", config=ReportConfig(progress=False))
    figures = {d.label: d for d in summary.datasets}
    assert (figures["empty"].scenarios, figures["empty"].agents) == (0, 0)
    assert figures["unselected"].selected_complete_share is None
    assert figures["unselected"].other_complete_share == 0.0
    assert set(summary.plots) == {"observed_fraction", "gap_lengths", "first_observed_step"}
    assert "empty: 0 scenarios, 0 agents" in summary.describe()
