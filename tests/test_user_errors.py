"""What a user can type never ends in a traceback: each common mistake gets one clear line and exit 1/2.

Regression tests of issue 16 (everyday use): output paths, zero counts, wrong converter formats, missing
--map-dir, foreign output folders, interrupted runs, doubled error lines, metric/source mismatches, --verbose.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from sample_data import sample_path

from rmpdata.cli import main
from rmpdata.dataset import DatasetWriter, part_name
from rmpdata.testing.factories import tiny_scenes, write_scenes

WOMD = "womd/motion_data_one_scenario.tfrecord"
AV2 = "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err, captured.err
    return code, captured.out, captured.err


def tiny_dataset(path: Path) -> Path:
    return write_scenes(path, [tiny_scenes(3)])


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("syn") / "ds"
    assert main(["synthetic", "-o", str(out), "--scenes", "4", "--quiet"]) == 0
    return out


def test_output_that_is_a_file(tmp_path, capsys, shared_data, synthetic):
    file = tmp_path / "afile"
    file.write_text("notes")
    code, _, err = run(
        capsys, "convert", "womd", str(sample_path(shared_data, WOMD)), "-o", str(file), "--quiet"
    )
    assert code == 1 and "is a file" in err
    code, _, err = run(capsys, "mask", str(synthetic), "-o", str(file), "--preset", "rmp70", "--quiet")
    assert code == 1 and "is a file" in err
    assert file.read_text() == "notes"


def test_output_that_cannot_be_created(capsys, shared_data):
    code, _, err = run(
        capsys, "convert", "womd", str(sample_path(shared_data, WOMD)), "-o", "/proc/rmpdata-x", "--quiet"
    )
    assert code == 1 and "/proc/rmpdata-x" in err and "cannot create" in err


def test_splits_export_to_a_directory(tmp_path, capsys, synthetic):
    split = tmp_path / "split"
    assert main(["mask", str(synthetic), "-o", str(split), "--preset", "rmp70", "--quiet"]) == 0
    capsys.readouterr()
    (tmp_path / "dir").mkdir()
    code, _, err = run(capsys, "splits", "export", str(split), "-o", str(tmp_path / "dir"), "--quiet")
    assert code == 1 and "is a directory" in err and "mask file" in err


@pytest.mark.parametrize(
    "argv",
    [
        ["synthetic", "-o", "{tmp}/s", "--scenes", "0"],
        ["synthetic", "-o", "{tmp}/s", "--scenes-per-part", "0"],
        ["demo", "--scenes", "0", "-o", "{tmp}/d"],
    ],
)
def test_zero_counts_are_usage_errors(tmp_path, capsys, argv):
    with pytest.raises(SystemExit) as exit_info:
        main([a.format(tmp=tmp_path) for a in argv])
    assert exit_info.value.code == 2
    assert "must be at least 1" in capsys.readouterr().err


def test_wrong_formats_are_named_with_the_right_command(tmp_path, capsys, shared_data, synthetic):
    av2_dir = sample_path(shared_data, AV2)
    map_json = next(av2_dir.glob("log_map_archive_*.json"))
    csv = tmp_path / "some.csv"
    csv.write_text((sample_path(shared_data, "av1/1.csv")).read_text()[:400])
    cases = [
        (["convert", "av2", str(map_json)], "map JSON"),
        (["convert", "womd", str(csv)], "use `rmpdata convert av1`"),
        (["convert", "av1", str(synthetic / "agents" / "part-00000.parquet")], "already converted"),
        (["convert", "womd", str(av2_dir)], "Argoverse 2 scenario folder: use `rmpdata convert av2`"),
        (["convert", "av2", str(sample_path(shared_data, WOMD))], "use `rmpdata convert womd`"),
    ]
    for k, (argv, expected) in enumerate(cases):
        out = tmp_path / f"out{k}"
        code, _, err = run(capsys, *argv, "-o", str(out), "--quiet")
        assert code == 1 and expected in err, (argv, err)
        assert not out.exists()  # nothing written, not an empty dataset


def test_zero_scenarios_from_nonempty_input_is_an_error(tmp_path, capsys):
    from rmpdata.converters import convert
    from rmpdata.errors import RmpdataError

    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "scenario_x.parquet").write_bytes(b"not parquet at all, but not empty" * 10)
    with pytest.raises(RmpdataError):
        summary = convert("av2", [str(folder)], str(tmp_path / "out"), skip_corrupt=True)
        assert summary.num_scenarios == 0


def test_map_dir_checked_before_any_part(tmp_path, capsys, shared_data):
    csv = str(sample_path(shared_data, "av1/1.csv"))
    code, _, err = run(
        capsys, "convert", "av1", csv, "--map-dir", str(tmp_path / "nope"), "-o", str(tmp_path / "o")
    )
    assert code == 1 and "--map-dir folder does not exist" in err
    (tmp_path / "empty").mkdir()
    code, _, err = run(
        capsys, "convert", "av1", csv, "--map-dir", str(tmp_path / "empty"), "-o", str(tmp_path / "o")
    )
    assert code == 1 and "holds no Argoverse 1 city vector map" in err
    assert not (tmp_path / "o").exists()


def test_foreign_output_folder_refused_even_with_overwrite(tmp_path, capsys, shared_data, synthetic):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("mine")
    womd = str(sample_path(shared_data, WOMD))
    for extra in ([], ["--overwrite"]):
        code, _, err = run(capsys, "convert", "womd", womd, "-o", str(notes), "--quiet", *extra)
        assert code == 1 and "not an rmpdata dataset" in err
        code, _, err = run(capsys, "demo", "-o", str(notes), "--scenes", "1", "--quiet", *extra)
        assert code == 1 and "did not write" in err
    assert (notes / "todo.txt").read_text() == "mine"
    code, _, err = run(capsys, "demo", "-o", str(synthetic), "--scenes", "1", "--quiet")  # another dataset
    assert code == 1 and "did not write" in err
    assert (synthetic / "manifest.json").is_file()


def test_interrupted_run_is_named(tmp_path, capsys):
    out = tmp_path / "ds"
    writer = DatasetWriter(out, source="synthetic", stage="convert")
    writer.write_part(part_name(0), tiny_scenes(2))  # ... and then the process dies before finalize
    code, _, err = run(capsys, "info", str(out))
    assert code == 1 and "incomplete run of `convert`" in err and "re-run the same command" in err


def test_failed_run_prints_its_error_once(tmp_path, capsys):
    bad = tmp_path / "bad.tfrecord"
    from rmpdata.converters.womd.tfrecord import masked_crc32c

    length = (64).to_bytes(8, "little")
    # A valid length field, then a payload whose CRC is wrong: the part fails with one CRC message.
    bad.write_bytes(length + masked_crc32c(length).to_bytes(4, "little") + b"\x00" * 64 + b"\x00\x00\x00\x00")
    code, out, err = run(capsys, "convert", "womd", str(bad), "-o", str(tmp_path / "o"), "--quiet")
    assert code == 1
    text = out + err
    assert text.count("CRC") == 1, text
    assert "0 scenarios," not in text and "wrote" in text


def test_eval_metric_must_fit_the_source(tmp_path, capsys, shared_data):
    from rmpdata.baselines import predict_dataset
    from rmpdata.metrics.predictions import write_predictions

    ds = tmp_path / "av2"
    assert main(["convert", "av2", str(sample_path(shared_data, AV2)), "-o", str(ds), "--quiet"]) == 0
    preds = tmp_path / "p.parquet"
    write_predictions(predict_dataset(ds, stride=1), preds)  # every future step: 60 points
    capsys.readouterr()
    code, _, err = run(capsys, "eval", "--predictions", str(preds), "--dataset", str(ds), "--metric", "av1")
    assert code == 1 and "Argoverse 2" in err and "--metric av2" in err
    code, out, _ = run(
        capsys, "eval", "--predictions", str(preds), "--dataset", str(ds), "-o", str(tmp_path / "r.json")
    )
    assert code == 0
    assert json.loads((tmp_path / "r.json").read_text())["metric"] == "av2"  # the default follows the source


def test_verbose_after_the_subcommand_and_bugs_in_one_line(tmp_path, capsys, monkeypatch):
    path = tiny_dataset(tmp_path / "ds")
    assert main(["info", str(path), "--verbose"]) == 0
    import rmpdata.dataset.info

    def broken(_):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(rmpdata.dataset.info, "dataset_info", broken)
    capsys.readouterr()
    assert main(["info", str(path)]) == 1
    err = capsys.readouterr().err
    assert "internal error" in err and "--verbose" in err and "Traceback" not in err
    assert main(["info", str(path), "-v"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_help_texts(capsys):
    for argv, expected in (
        (["eval", "--help"], "Score predictions"),
        (["export-submission", "--help"], "official submission"),
        (["splits", "make", "--help"], "the length in steps of one interior gap"),
    ):
        with pytest.raises(SystemExit):
            main(argv)
        assert expected in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    text = capsys.readouterr().out
    assert "a Waymo submission (.bin or .tar.gz) or an AV2 submission Parquet" in " ".join(text.split())


def test_help_imports_no_heavy_module():
    code = "import sys, rmpdata.cli as c; c.build_parser(None); print(sorted(m for m in ('polars','pyarrow','numpy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_occlusion_suite_level_zero(tmp_path, capsys, synthetic):
    code, out, _ = run(
        capsys,
        "splits",
        "make",
        str(synthetic),
        "-o",
        str(tmp_path / "suite"),
        "--family",
        "occlusion",
        "--levels",
        "0,3",
        "--quiet",
    )
    assert code == 0 and "occlusion-00" in out
    suite = json.loads((tmp_path / "suite" / "suite.json").read_text())
    assert [entry["level"] for entry in suite["levels"]] == [0, 3]


def test_validate_shows_a_progress_bar(tmp_path, capsys):
    from rmpdata.dataset.validate import validate

    path = tiny_dataset(tmp_path / "ds")
    assert validate(path, progress=True) == []
    assert "validate" in capsys.readouterr().err
    assert validate(path, progress=False) == []
    assert "validate" not in capsys.readouterr().err
