import json
import shutil
import subprocess
import sys

from rmpdata.cli import main
from rmpdata.testing.factories import tiny_scenes, write_scenes


def tiny_dataset(path):
    return write_scenes(path, [tiny_scenes(3)])


def test_help_lists_every_stage():
    out = subprocess.run(
        [sys.executable, "-m", "rmpdata.cli", "--help"], capture_output=True, text=True, check=True
    )
    for command in ("convert", "validate", "info", "demo"):
        assert command in out.stdout
    if shutil.which("rmpdata"):
        assert subprocess.run(["rmpdata", "--help"], capture_output=True, check=False).returncode == 0


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "usage: rmpdata" in capsys.readouterr().out


def test_validate_and_info(tmp_path, capsys):
    path = tiny_dataset(tmp_path / "ds")
    assert main(["validate", str(path)]) == 0
    assert "valid" in capsys.readouterr().out
    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "scenarios  3 in 1 part(s)" in text and "vehicle 9" in text
    assert main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["tables"]["agents"] == 45 and info["num_steps"] == {"5": 3}
    assert abs(info["valid_fraction"] - 42 / 45) < 1e-12


def test_validate_fails_with_the_problem_named(tmp_path, capsys):
    path = tiny_dataset(tmp_path / "ds")
    (path / "map" / "part-00000.parquet").write_bytes(b"PAR1")
    assert main(["validate", str(path)]) == 1
    err = capsys.readouterr().err
    assert "INVALID" in err and "map/part-00000.parquet" in err


def test_errors_are_one_line_without_traceback(tmp_path, capsys):
    assert main(["info", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rmpdata info: error:") and "no manifest.json" in err and "Traceback" not in err
