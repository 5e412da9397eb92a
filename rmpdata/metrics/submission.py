"""Export predictions to the official submission formats (and read a Waymo submission back).

- Waymo: a serialized ``waymo.open_dataset.MotionChallengeSubmission`` (proto2). The message classes
  are built at import time from rmpdata's own descriptor (field names, numbers and types are the wire
  facts of ``motion_submission.proto``; no .proto file or generated code is shipped), so the bytes
  parse with the official classes. One file holds all scenarios; the challenge's upload is a tar.gz
  of such files.
- Argoverse 2: the parquet that ``av2``'s ``ChallengeSubmission.from_parquet`` reads: one row per
  (scenario, track, mode) with ``scenario_id``, ``track_id``, ``probability``,
  ``predicted_trajectory_x``, ``predicted_trajectory_y`` (60 float64 each).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from google.protobuf.message import Message

from rmpdata.arrays import FloatArray, Int32Array
from rmpdata.dataset import atomic_write_bytes, read_parquet
from rmpdata.errors import InputError
from rmpdata.metrics.predictions import PREDICTIONS_SCHEMA, PredictionSet, as_prediction_set
from rmpdata.metrics.submission_wire import (
    MESSAGES,
    SUBMISSION_TYPES,
    MotionChallengeSubmission,
    encode_motion_predictions,
)
from rmpdata.metrics.waymo import WaymoMetricsConfig, subsample_10hz


def _object_ids(preds: PredictionSet) -> Int32Array:
    """WOMD object ids (int32) from the string track ids; InputError for one that is not an int32."""
    try:
        ids = np.array([int(t) for t in preds.track_id], dtype=np.int64)
    except ValueError:
        bad = next(i for i, t in enumerate(preds.track_id) if not str(t).lstrip("-").isdigit())
        raise InputError(
            f"track {preds.track_id[bad]!r}: Waymo object ids are integers",
            file=preds.source,
            scenario_id=str(preds.scenario_id[bad]),
        ) from None
    out_of_range = (ids < -(2**31)) | (ids >= 2**31)
    if out_of_range.any():
        bad = int(np.flatnonzero(out_of_range)[0])
        raise InputError(
            f"track {preds.track_id[bad]!r}: object id does not fit int32",
            file=preds.source,
            scenario_id=str(preds.scenario_id[bad]),
        )
    return ids.astype(np.int32)


def _submission_points(preds: PredictionSet, config: WaymoMetricsConfig) -> FloatArray:
    """(A, M, P, 2) points at the challenge's rate: 16 as given, 80 (10 Hz) subsampled; else InputError."""
    xy = preds.xy
    if xy.shape[2] == config.track_future_samples:
        return subsample_10hz(xy, config)
    if xy.shape[2] != config.num_prediction_points:
        raise InputError(
            f"Waymo submissions need {config.num_prediction_points} points (or {config.track_future_samples} "
            f"at 10 Hz), got {xy.shape[2]}",
            file=preds.source,
        )
    return xy


def _submission_confidence(preds: PredictionSet) -> FloatArray:
    """(A, M) confidences as written: padding and a missing confidence are 0."""
    if preds.has_probability:
        return np.nan_to_num(preds.probability)
    return np.zeros(preds.mode_valid.shape)


def waymo_submission(
    predictions: PredictionSet | Path | str | pa.Table,
    *,
    account_name: str,
    unique_method_name: str,
    authors: Sequence[str] = (),
    affiliation: str = "",
    description: str = "",
    method_link: str = "",
    uses_lidar_data: bool = False,
    uses_camera_data: bool = False,
    uses_public_model_pretraining: bool = False,
    public_model_names: Sequence[str] = (),
    num_model_parameters: str = "",
    interactive: bool = False,
    config: WaymoMetricsConfig | None = None,
) -> Message:
    """A ``MotionChallengeSubmission`` holding every predicted object.

    Motion prediction (default): one ``SingleObjectPrediction`` per track. ``interactive=True``: an
    interaction-prediction submission, one ``JointPrediction`` per scenario whose joint trajectory m
    holds mode m of every predicted track of the scenario, with the first track's confidence (the
    tracks of a scenario must have the same modes and confidences).
    Points must be 16 (2 Hz) or 80 (10 Hz, subsampled to the 16 challenge points); only the first K
    (6) modes in submission order are written (the server discards the rest anyway); a missing
    confidence is written as 0.
    """
    config = config or WaymoMetricsConfig()
    preds = as_prediction_set(predictions)
    xy = _submission_points(preds, config)
    object_ids = _object_ids(preds)
    confidence = _submission_confidence(preds)
    message = MotionChallengeSubmission(
        submission_type=SUBMISSION_TYPES["INTERACTION_PREDICTION" if interactive else "MOTION_PREDICTION"],
        account_name=account_name,
        unique_method_name=unique_method_name,
        authors=list(authors),
        affiliation=affiliation,
        description=description,
        method_link=method_link,
        uses_lidar_data=uses_lidar_data,
        uses_camera_data=uses_camera_data,
        uses_public_model_pretraining=uses_public_model_pretraining,
        public_model_names=list(public_model_names),
        num_model_parameters=num_model_parameters,
    )
    xs = xy[..., 0].astype(np.float32).tolist()
    ys = xy[..., 1].astype(np.float32).tolist()
    conf = confidence.astype(np.float32).tolist()
    num_modes = np.minimum(preds.num_modes, config.max_predictions).tolist()
    sid = preds.scenario_id
    starts = preds.scenario_starts().tolist() + [preds.num_tracks]
    for s0, s1 in zip(starts[:-1], starts[1:]):
        scenario = message.scenario_predictions.add(scenario_id=str(sid[s0]))
        if interactive:
            same = all(
                num_modes[a] == num_modes[s0] and conf[a][: num_modes[a]] == conf[s0][: num_modes[a]]
                for a in range(s0, s1)
            )
            if not same:
                raise InputError(
                    "interactive submissions need the same modes and confidences for every track of a scenario",
                    file=preds.source,
                    scenario_id=str(sid[s0]),
                )
            joint_prediction = scenario.joint_prediction
            for k in range(num_modes[s0]):
                scored_joint = joint_prediction.joint_trajectories.add(confidence=conf[s0][k])
                for a in range(s0, s1):
                    obj = scored_joint.trajectories.add(object_id=int(object_ids[a]))
                    obj.trajectory.center_x.extend(xs[a][k])
                    obj.trajectory.center_y.extend(ys[a][k])
            continue
        prediction_set = scenario.single_predictions
        for a in range(s0, s1):
            obj = prediction_set.predictions.add(object_id=int(object_ids[a]))
            for k in range(num_modes[a]):
                scored = obj.trajectories.add(confidence=conf[a][k])
                scored.trajectory.center_x.extend(xs[a][k])
                scored.trajectory.center_y.extend(ys[a][k])
    return message


def write_waymo_submission(
    predictions: PredictionSet | Path | str | pa.Table, path: Path | str, **fields: object
) -> int:
    """Serialize :func:`waymo_submission` to ``path`` (atomically); returns the number of bytes.

    Motion-prediction submissions are encoded with :func:`encode_motion_predictions` (vectorised,
    byte-identical to the message classes' serialization); interaction ones via the message classes.
    """
    if fields.get("interactive"):
        data = waymo_submission(predictions, **fields).SerializeToString()  # type: ignore[arg-type]
    else:
        data = _fast_motion_submission(as_prediction_set(predictions), fields)
    atomic_write_bytes(Path(path), data)
    return len(data)


def _fast_motion_submission(preds: PredictionSet, fields: dict[str, object]) -> bytes:
    fields = dict(fields)
    config = fields.pop("config", None) or WaymoMetricsConfig()
    assert isinstance(config, WaymoMetricsConfig)
    fields.pop("interactive", None)
    # The header fields (2..13) through the message class; scenarios (field 1) encoded in bulk.
    for name in ("authors", "public_model_names"):
        if name in fields:
            fields[name] = list(fields[name])  # type: ignore[call-overload]
    # waymo_submission sets every header field explicitly (proto2 presence), so the same defaults here.
    values: dict[str, object] = {
        "affiliation": "",
        "description": "",
        "method_link": "",
        "uses_lidar_data": False,
        "uses_camera_data": False,
        "uses_public_model_pretraining": False,
        "num_model_parameters": "",
        **fields,
    }
    header = MotionChallengeSubmission(
        submission_type=SUBMISSION_TYPES["MOTION_PREDICTION"], **values
    ).SerializeToString()
    xy = _submission_points(preds, config)
    k = min(config.max_predictions, xy.shape[1])
    confidence = _submission_confidence(preds)
    body = encode_motion_predictions(
        preds.scenario_id,
        _object_ids(preds),
        np.nan_to_num(xy[:, :k, :, 0]).astype(np.float32),
        np.nan_to_num(xy[:, :k, :, 1]).astype(np.float32),
        confidence[:, :k].astype(np.float32),
        np.minimum(preds.num_modes, k),
    )
    return body + header


def read_waymo_submission(path: Path | str) -> pa.Table:
    """A serialized ``MotionChallengeSubmission`` as a predictions table.

    Joint predictions (interaction challenge) become one row per (track, mode) carrying the joint
    prediction's confidence, which is what ``evaluate(..., "waymo-interactive")`` expects.
    """
    return _submission_table(Path(path).read_bytes(), str(path))


def _submission_table(data: bytes, name: str) -> pa.Table:
    path = name
    message = MotionChallengeSubmission()
    try:
        message.ParseFromString(data)
    except Exception as exc:  # protobuf raises its own DecodeError
        raise InputError(
            f"neither a predictions Parquet nor a Waymo MotionChallengeSubmission ({exc})", file=name
        ) from exc
    sids, tids, modes, conf, xs, ys = [], [], [], [], [], []
    for scenario in message.scenario_predictions:
        kind = scenario.WhichOneof("prediction_set")
        if kind == "joint_prediction":
            for k, scored_joint in enumerate(scenario.joint_prediction.joint_trajectories):
                for obj in scored_joint.trajectories:
                    sids.append(scenario.scenario_id)
                    tids.append(str(obj.object_id))
                    modes.append(k)
                    conf.append(scored_joint.confidence)
                    xs.append(list(obj.trajectory.center_x))
                    ys.append(list(obj.trajectory.center_y))
            continue
        if kind != "single_predictions":
            raise InputError("scenario has no predictions", file=str(path), scenario_id=scenario.scenario_id)
        for obj in scenario.single_predictions.predictions:
            for k, scored in enumerate(obj.trajectories):
                sids.append(scenario.scenario_id)
                tids.append(str(obj.object_id))
                modes.append(k)
                conf.append(scored.confidence)
                xs.append(list(scored.trajectory.center_x))
                ys.append(list(scored.trajectory.center_y))
    return pa.Table.from_pydict(
        {"scenario_id": sids, "track_id": tids, "mode": modes, "probability": conf, "x": xs, "y": ys},
        schema=PREDICTIONS_SCHEMA,
    )


def read_waymo_submission_archive(path: Path | str) -> pa.Table:
    """Every ``MotionChallengeSubmission`` in a ``.tar.gz`` (the leaderboard upload) as one predictions table."""
    import tarfile

    tables = []
    try:
        with tarfile.open(path, "r:gz") as archive:
            for member in sorted(archive.getmembers(), key=lambda m: m.name):
                if not member.isfile():
                    continue
                handle = archive.extractfile(member)
                assert handle is not None
                tables.append(_submission_table(handle.read(), f"{path}:{member.name}"))
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise InputError(f"not a readable .tar.gz archive ({exc})", file=str(path)) from exc
    if not tables:
        raise InputError("the archive holds no submission file", file=str(path))
    return pa.concat_tables(tables)


def read_av2_submission(path: Path | str) -> pa.Table:
    """An AV2 submission Parquet (one row per scenario, track, mode) as a predictions table.

    Modes are numbered in file order within each (scenario, track), as ``ChallengeSubmission`` keeps them.
    """
    import polars as pl

    table = pl.from_arrow(read_parquet(path))
    assert isinstance(table, pl.DataFrame)  # a Table gives a DataFrame (a Series comes from an Array)
    frame = table.with_row_index("_row")
    missing = [f.name for f in AV2_SUBMISSION_SCHEMA if f.name not in frame.columns]
    if missing:
        raise InputError(f"AV2 submission has no {missing[0]!r} column", file=str(path), column=missing[0])
    frame = frame.with_columns(pl.int_range(pl.len()).over("scenario_id", "track_id").alias("mode")).sort(
        "_row"
    )
    return pa.Table.from_pydict(
        {
            "scenario_id": frame["scenario_id"].to_arrow(),
            "track_id": frame["track_id"].cast(pl.String).to_arrow(),
            "mode": frame["mode"].cast(pl.Int32).to_arrow(),
            "probability": frame["probability"].cast(pl.Float64).to_arrow(),
            "x": frame["predicted_trajectory_x"].cast(pl.List(pl.Float64)).to_arrow(),
            "y": frame["predicted_trajectory_y"].cast(pl.List(pl.Float64)).to_arrow(),
        }
    ).cast(PREDICTIONS_SCHEMA)


def read_any(path: Path | str) -> Path | pa.Table:
    """What ``rmpdata eval --predictions`` reads: a predictions Parquet, or any submission file.

    A submission is any file ``export-submission`` writes: a Waymo ``MotionChallengeSubmission`` file or
    ``.tar.gz``, or an AV2 submission Parquet. Returns the path itself for a predictions Parquet (read later, with its own checks), else the
    submission as a predictions table.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("predictions file not found", file=str(path))
    with open(path, "rb") as handle:
        head = handle.read(4)
    if head == b"PAR1":
        names = pq.read_schema(path).names
        return read_av2_submission(path) if "predicted_trajectory_x" in names else path
    if head[:2] == b"\x1f\x8b":
        return read_waymo_submission_archive(path)
    return read_waymo_submission(path)


AV2_SUBMISSION_SCHEMA = pa.schema(
    [
        pa.field("scenario_id", pa.string()),
        pa.field("track_id", pa.string()),
        pa.field("probability", pa.float64()),
        pa.field("predicted_trajectory_x", pa.list_(pa.float64())),
        pa.field("predicted_trajectory_y", pa.list_(pa.float64())),
    ]
)


def av2_submission_table(
    predictions: PredictionSet | Path | str | pa.Table, *, num_points: int = 60
) -> pa.Table:
    """The AV2 challenge parquet table: one row per (scenario, track, mode).

    Raises:
        InputError unless every track has ``num_points`` points and probabilities in [0, 1] that sum
        to 1 (what ``ChallengeSubmission`` checks).
    """
    preds = as_prediction_set(predictions)
    if preds.num_points != num_points:
        raise InputError(
            f"AV2 submissions need {num_points} points, got {preds.num_points}", file=preds.source
        )
    if not preds.has_probability:
        raise InputError("AV2 submissions need probabilities", file=preds.source)
    p = np.where(preds.mode_valid, preds.probability, 0.0)
    bad = ((p < 0) | (p > 1)).any(axis=1) | ~np.isclose(1.0, p.sum(axis=1))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"track {preds.track_id[row]!r}: probabilities must lie in [0, 1] and sum to 1",
            file=preds.source,
            scenario_id=str(preds.scenario_id[row]),
        )
    canonical = preds.to_table()
    return pa.Table.from_arrays(
        [
            canonical.column("scenario_id"),
            canonical.column("track_id"),
            canonical.column("probability"),
            canonical.column("x"),
            canonical.column("y"),
        ],
        schema=AV2_SUBMISSION_SCHEMA,
    )


def write_av2_submission(predictions: PredictionSet | Path | str | pa.Table, path: Path | str) -> int:
    """Write :func:`av2_submission_table` to ``path`` (atomically); returns the number of rows."""
    table = av2_submission_table(predictions)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(Path(path), sink.getvalue())
    return table.num_rows


__all__ = [
    "MESSAGES",
    "MotionChallengeSubmission",
    "av2_submission_table",
    "read_any",
    "read_av2_submission",
    "read_waymo_submission",
    "read_waymo_submission_archive",
    "waymo_submission",
    "write_av2_submission",
    "write_waymo_submission",
]
