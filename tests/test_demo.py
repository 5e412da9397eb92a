import numpy as np

from rmpdata.baselines import constant_turn_rate_rollout
from rmpdata.cli import main
from rmpdata.dataset.validate import validate


def test_demo_runs_the_whole_pipeline(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--scenes", "6", "--quiet"]) == 0
    text = capsys.readouterr().out
    for line in (
        "converted with the WOMD converter",
        "validated",
        "rmp70 split",
        "completeness report",
        "Soft mAP",
    ):
        assert line in text
    assert validate(out / "dataset") == [] and validate(out / "split-rmp70") == []
    assert (out / "report" / "report.html").stat().st_size > 10_000
    # A re-run resumes: same command, same files.
    before = (out / "dataset" / "manifest.json").read_bytes()
    assert main(["demo", "-o", str(out), "--scenes", "6", "--quiet"]) == 0
    assert (out / "dataset" / "manifest.json").read_bytes() == before


def test_constant_turn_rate_rollout_is_exact_on_lines_and_circles():
    horizon = np.array([[1.0, 2.0]])
    xy = constant_turn_rate_rollout(np.array([[1.0, 2.0]]), np.array([[3.0, 4.0]]), np.array([0.0]), horizon)
    assert xy.shape == (1, 6, 2, 2)
    np.testing.assert_allclose(xy[0, 0], [[4.0, 6.0], [7.0, 10.0]])
    # Mode 3 turns left at 0.25 rad/s: the agent stays on a circle of radius v / w around its centre.
    v, w = 5.0, 0.25
    centre = np.array([1.0, 2.0]) + v / w * np.array([-0.8, 0.6])
    np.testing.assert_allclose(np.linalg.norm(xy[0, 3] - centre, axis=-1), v / w)
