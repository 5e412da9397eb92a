"""The Waymo upload (sharded files + .tar.gz) and `eval` reading every file export-submission writes."""

from __future__ import annotations

import tarfile

import pytest
from metrics_helpers import cli_eval, cli_export
from sample_data import sample_path

from rmpdata.baselines import predict_dataset
from rmpdata.converters import convert
from rmpdata.errors import RmpdataError
from rmpdata.metrics.evaluate import evaluate
from rmpdata.metrics.predictions import write_predictions
from rmpdata.metrics.submission import MotionChallengeSubmission
from rmpdata.metrics.submission_package import write_waymo_package
from rmpdata.synthetic import write_synthetic_dataset

HEADER = dict(account_name="me@example.com", unique_method_name="ctrv")


@pytest.fixture(scope="module")
def waymo_predictions(tmp_path_factory):
    root = tmp_path_factory.mktemp("pkg")
    write_synthetic_dataset(root / "ds", 5, seed=3, progress=False)
    write_predictions(predict_dataset(root / "ds"), root / "pred.parquet")
    return root


def test_package_shards_archive_and_header(waymo_predictions, tmp_path):
    def write():
        return write_waymo_package(
            waymo_predictions / "pred.parquet",
            tmp_path / "upload.tar.gz",
            scenarios_per_shard=2,
            authors=["A", "B"],
            affiliation="Lab",
            uses_lidar_data=True,
            num_model_parameters="0",
            **HEADER,
        )

    package = write()
    assert package.num_scenarios == 5 and len(package.shards) == 3
    assert [p.name for p in package.shards] == [
        f"motion_submission.binproto-{k:05d}-of-00003" for k in range(3)
    ]
    with tarfile.open(package.archive, "r:gz") as archive:
        names = archive.getnames()
        assert names == [f"upload/{p.name}" for p in package.shards]
        ids = set()
        for name in names:
            message = MotionChallengeSubmission()
            message.ParseFromString(archive.extractfile(name).read())
            assert message.account_name == "me@example.com" and message.unique_method_name == "ctrv"
            assert (
                list(message.authors) == ["A", "B"]
                and message.uses_lidar_data
                and not message.uses_camera_data
            )
            ids |= {s.scenario_id for s in message.scenario_predictions}
    assert len(ids) == 5
    first = package.archive.read_bytes()
    again = write()
    assert again.archive.read_bytes() == first  # deterministic: no times or owners in the archive


def test_package_refused_without_account_or_method(waymo_predictions, tmp_path, capsys):
    with pytest.raises(RmpdataError, match="--account-name"):
        write_waymo_package(
            waymo_predictions / "pred.parquet", tmp_path / "x.tar.gz", account_name="", unique_method_name="m"
        )
    code = cli_export(
        str(waymo_predictions / "pred.parquet"), "waymo", str(tmp_path / "y.tar.gz"), "--account-name", "a@b"
    )
    assert code == 1 and "--method-name" in capsys.readouterr().err
    assert not (tmp_path / "y.tar.gz").exists()


def test_eval_reads_waymo_archive_file_and_av2_parquet(waymo_predictions, tmp_path, shared_data, capsys):
    root = waymo_predictions
    direct = evaluate(root / "pred.parquet", root / "ds")
    assert (
        cli_export(
            str(root / "pred.parquet"),
            "waymo",
            str(tmp_path / "sub.tar.gz"),
            "--account-name",
            "a@b",
            "--method-name",
            "m",
            "--scenarios-per-shard",
            "2",
        )
        == 0
    )
    assert (
        cli_export(
            str(root / "pred.parquet"),
            "waymo",
            str(tmp_path / "one.bin"),
            "--account-name",
            "a@b",
            "--method-name",
            "m",
        )
        == 0
    )
    for submission in (tmp_path / "sub.tar.gz", tmp_path / "one.bin"):
        scored = evaluate(submission, root / "ds")
        assert scored["breakdowns"] == direct["breakdowns"], submission
    # AV2: the real sample, its baseline, the submission Parquet scored like the predictions it came from.
    ds = tmp_path / "av2"
    convert("av2", [str(sample_path(shared_data, "av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151"))], str(ds))
    write_predictions(predict_dataset(ds, stride=1), tmp_path / "av2_pred.parquet")
    assert cli_export(str(tmp_path / "av2_pred.parquet"), "av2", str(tmp_path / "av2_sub.parquet")) == 0
    capsys.readouterr()
    assert (
        evaluate(tmp_path / "av2_sub.parquet", ds)["values"]
        == evaluate(tmp_path / "av2_pred.parquet", ds)["values"]
    )
    assert cli_eval(str(tmp_path / "av2_sub.parquet"), str(ds)) == 0
    assert "brier" in capsys.readouterr().out
