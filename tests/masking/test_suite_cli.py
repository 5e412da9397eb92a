"""Benchmark suites, the command line, the pipeline format, distributions and the counter-based hash."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest
from masking_helpers import make_tables, write_dataset

from rmpdata.cli import main
from rmpdata.errors import RmpdataError
from rmpdata.masking import Pipeline, hashing, load_preset, make_suite, preset_names
from rmpdata.masking.config import ConfigError
from rmpdata.masking.distributions import IntDistribution
from rmpdata.masking.suite import parse_levels

STEPS, CURRENT = 20, 10


@pytest.fixture(scope="module")
def parent(tmp_path_factory):
    root = tmp_path_factory.mktemp("suite")
    return write_dataset(
        root / "ds", make_tables(40, tracks=6, num_steps=STEPS, current_step=CURRENT), parts=2
    )


def test_parse_levels_expands_progressions():
    assert parse_levels("0,0.1,...,0.9") == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
    assert parse_levels("1,...,5") == [1, 2, 3, 4, 5]
    assert parse_levels("2,4,...,10") == [2, 4, 6, 8, 10]
    assert parse_levels("0.5, 0.25") == [0.5, 0.25]
    for bad in ("", "a,b", "1,...", "3,2,...,1", "1,1"):
        with pytest.raises(ConfigError):
            parse_levels(bad)


def test_make_suite_writes_one_split_per_level_and_a_manifest(parent, tmp_path):
    summary = make_suite(
        parent, tmp_path / "suite", family="random_steps", levels="0,0.3,...,0.9", seed=1, progress=False
    )
    manifest = json.loads((tmp_path / "suite" / "suite.json").read_text())
    assert manifest == summary.manifest
    assert [e["level"] for e in manifest["levels"]] == [0.0, 0.3, 0.6, 0.9]
    fractions = [e["observed_fraction"] for e in manifest["levels"]]
    assert fractions[0] == 1.0 and all(a > b for a, b in zip(fractions, fractions[1:]))
    for entry in manifest["levels"]:
        assert (tmp_path / "suite" / entry["path"] / "manifest.json").is_file()
    truncated = make_suite(parent, tmp_path / "trunc", family="truncate", levels="1,...,11", progress=False)
    fractions = [e["observed_fraction"] for e in truncated.manifest["levels"]]
    assert fractions[-1] == 1.0 and all(a < b for a, b in zip(fractions, fractions[1:]))
    with pytest.raises(ConfigError, match="longer than the history"):
        make_suite(parent, tmp_path / "gaps", family="occlusion", levels="1,...,10", progress=False)
    assert not (tmp_path / "gaps").exists()
    # Levels whose directory names coincide would write two splits into one directory.
    with pytest.raises(ConfigError, match="same split name"):
        make_suite(
            parent, tmp_path / "close", family="random_steps", levels="0.3333333,0.3333334", progress=False
        )
    assert not (tmp_path / "close").exists()


def test_cli_mask_export_apply_and_make(parent, tmp_path, capsys):
    split = tmp_path / "split"
    assert (
        main(["mask", str(parent), "-o", str(split), "--preset", "realistic", "--seed", "3", "--quiet"]) == 0
    )
    assert "observed fraction of history" in capsys.readouterr().out
    mask_file = tmp_path / "split.mask.parquet"
    assert main(["splits", "export", str(split), "-o", str(mask_file)]) == 0
    rebuilt = tmp_path / "rebuilt"
    assert main(["splits", "apply", str(mask_file), str(parent), "-o", str(rebuilt), "--quiet"]) == 0
    assert "verified" in capsys.readouterr().out
    suite = tmp_path / "suite"
    args = [
        "splits",
        "make",
        str(parent),
        "-o",
        str(suite),
        "--family",
        "downsample",
        "--levels",
        "1,2,3",
        "--quiet",
    ]
    assert main(args) == 0
    assert (suite / "suite.json").is_file()
    assert (
        main(
            [
                "mask",
                str(parent),
                "-o",
                str(tmp_path / "bad"),
                "--preset",
                "rmp70",
                "--calibrate-from",
                str(parent),
            ]
        )
        == 1
    )
    assert "calibrate = true" in capsys.readouterr().err
    config = tmp_path / "p.json"
    config.write_text(json.dumps({"generators": [{"name": "random_steps", "ratio": -0.1}]}))
    assert main(["mask", str(parent), "-o", str(tmp_path / "bad"), "--config", str(config)]) == 1
    assert "ratio must be in [0, 1]" in capsys.readouterr().err


def test_every_preset_round_trips_through_json():
    assert set(preset_names()) >= {"rmp70", "late-detection", "occlusion", "noisy", "realistic"}
    for name in preset_names():
        pipeline = load_preset(name)
        assert pipeline.name == name
        assert Pipeline.from_dict(json.loads(json.dumps(pipeline.to_json()))) == pipeline


def test_int_distributions_parse_and_sample():
    u = hashing.uniform(np.arange(20000, dtype=np.uint64), np.uint64(3), hashing.track_counters(1))[:, 0]
    fixed = IntDistribution.parse(4, field="f")
    assert np.all(fixed.sample(u) == 4)
    uniform = IntDistribution.parse({"uniform": [2, 5]}, field="f")
    assert uniform.values == (2, 3, 4, 5) and abs(uniform.sample(u).mean() - 3.5) < 0.03
    poisson = IntDistribution.parse({"poisson": 1.5, "max": 8}, field="f")
    assert abs(poisson.mean - 1.5) < 1e-3 and abs(poisson.sample(u).mean() - 1.5) < 0.05
    categorical = IntDistribution.parse({"values": [0, 2], "weights": [3, 1]}, field="f")
    assert categorical.probabilities == (0.75, 0.25)
    for bad in ({"uniform": [3, 1]}, {"values": [1], "weights": [-1]}, {"normal": 1}, "x", True):
        with pytest.raises(ValueError):
            IntDistribution.parse(bad, field="f")


def test_malformed_distributions_are_config_errors():
    # These used to escape as IndexError / ValueError tracebacks, or (1.5) be silently truncated.
    cases = [
        ({"poisson": 1.0, "max": -1}, "poisson max must be >= 0"),
        ({"poisson": 1.0, "max": 2.5}, "poisson max: expected a whole number"),
        ({"poisson": "x"}, "poisson rate must be a finite number"),
        ({"uniform": [1.5, 3]}, "uniform bounds: expected a whole number"),
        ({"uniform": ["a", 3]}, "uniform bounds: expected a whole number"),
        ({"uniform": [True, 3]}, "uniform bounds: expected a whole number"),
    ]
    for spec, message in cases:
        pipeline = {"generators": [{"name": "occlusion", "gap_length": spec}]}
        with pytest.raises(ConfigError, match=r"generator 1 \(occlusion\): gap_length: " + message):
            Pipeline.from_dict(pipeline)
    assert IntDistribution.parse({"uniform": [1, 3.0]}, field="f").values == (1, 2, 3)


def test_hash_is_stable_and_uniform():
    # Pinned values: a change here changes every split ever made, so it must be deliberate.
    keys = hashing.hash_strings(pa.array(["", "a", "637f20cafde22ff8"]))
    assert [int(k) for k in keys] == [0xF52A15E9A9B5E89B, 0x8097CA68B9CC797B, 0x7D4338E7F3B75640]
    sliced = pa.array(["x", "", "a", "637f20cafde22ff8"]).slice(1)  # offsets into a shared buffer
    assert np.array_equal(hashing.hash_strings(sliced), keys)
    assert hashing.hash_strings(["a"])[0] != hashing.hash_strings(["b"])[0]
    assert int(hashing.mix64(np.array([1], np.uint64))[0]) == 0x5692161D100B05E5
    u = hashing.uniform(
        hashing.hash_strings([str(i) for i in range(5000)]), np.uint64(1), hashing.step_counters(20, 0)
    )
    assert abs(u.mean() - 0.5) < 0.005 and abs(u.var() - 1 / 12) < 0.002
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.05
    z = hashing.standard_normal(hashing.hash_strings([str(i) for i in range(5000)]), np.uint64(2), 20, 0)
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1) < 0.02


def test_make_suite_refuses_a_foreign_non_empty_folder_and_writes_nothing(parent, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("a user's notes")
    with pytest.raises(RmpdataError, match="not an rmpdata suite"):
        make_suite(parent, out, family="random_steps", levels="0,0.5", progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    code = main(
        ["splits", "make", str(parent), "-o", str(out), "--family", "random_steps", "--levels", "0,0.5"]
    )
    assert code != 0 and "not an rmpdata suite" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    # A suite directory itself is resumed, not refused.
    suite = tmp_path / "suite"
    make_suite(parent, suite, family="random_steps", levels="0,0.5", progress=False)
    before = (suite / "suite.json").read_bytes()
    make_suite(parent, suite, family="random_steps", levels="0,0.5", progress=False)
    assert (suite / "suite.json").read_bytes() == before
