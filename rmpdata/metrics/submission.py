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
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from rmpdata.errors import InputError
from rmpdata.metrics.predictions import PREDICTIONS_SCHEMA, PredictionSet, read_predictions
from rmpdata.metrics.waymo import WaymoMetricsConfig, subsample_10hz

_PACKAGE = "waymo.open_dataset"
_F = descriptor_pb2.FieldDescriptorProto

#: (message, [(field, number, type, repeated, message/enum type name, packed)]) in proto2.
_MESSAGES: tuple[tuple[str, list[tuple[str, int, int, bool, str, bool]]], ...] = (
    (
        "Trajectory",
        [("center_x", 2, _F.TYPE_FLOAT, True, "", True), ("center_y", 3, _F.TYPE_FLOAT, True, "", True)],
    ),
    (
        "ScoredTrajectory",
        [
            ("trajectory", 1, _F.TYPE_MESSAGE, False, "Trajectory", False),
            ("confidence", 2, _F.TYPE_FLOAT, False, "", False),
        ],
    ),
    (
        "SingleObjectPrediction",
        [
            ("object_id", 1, _F.TYPE_INT32, False, "", False),
            ("trajectories", 2, _F.TYPE_MESSAGE, True, "ScoredTrajectory", False),
        ],
    ),
    ("PredictionSet", [("predictions", 1, _F.TYPE_MESSAGE, True, "SingleObjectPrediction", False)]),
    (
        "ObjectTrajectory",
        [
            ("object_id", 1, _F.TYPE_INT32, False, "", False),
            ("trajectory", 2, _F.TYPE_MESSAGE, False, "Trajectory", False),
        ],
    ),
    (
        "ScoredJointTrajectory",
        [
            ("trajectories", 2, _F.TYPE_MESSAGE, True, "ObjectTrajectory", False),
            ("confidence", 3, _F.TYPE_FLOAT, False, "", False),
        ],
    ),
    ("JointPrediction", [("joint_trajectories", 1, _F.TYPE_MESSAGE, True, "ScoredJointTrajectory", False)]),
    (
        "ChallengeScenarioPredictions",
        [
            ("scenario_id", 1, _F.TYPE_STRING, False, "", False),
            ("single_predictions", 2, _F.TYPE_MESSAGE, False, "PredictionSet", False),
            ("joint_prediction", 3, _F.TYPE_MESSAGE, False, "JointPrediction", False),
        ],
    ),
    (
        "MotionChallengeSubmission",
        [
            ("scenario_predictions", 1, _F.TYPE_MESSAGE, True, "ChallengeScenarioPredictions", False),
            ("submission_type", 2, _F.TYPE_ENUM, False, "MotionChallengeSubmission.SubmissionType", False),
            ("account_name", 3, _F.TYPE_STRING, False, "", False),
            ("unique_method_name", 4, _F.TYPE_STRING, False, "", False),
            ("authors", 5, _F.TYPE_STRING, True, "", False),
            ("affiliation", 6, _F.TYPE_STRING, False, "", False),
            ("description", 7, _F.TYPE_STRING, False, "", False),
            ("method_link", 8, _F.TYPE_STRING, False, "", False),
            ("uses_lidar_data", 9, _F.TYPE_BOOL, False, "", False),
            ("uses_camera_data", 10, _F.TYPE_BOOL, False, "", False),
            ("uses_public_model_pretraining", 11, _F.TYPE_BOOL, False, "", False),
            ("num_model_parameters", 12, _F.TYPE_STRING, False, "", False),
            ("public_model_names", 13, _F.TYPE_STRING, True, "", False),
        ],
    ),
)

SUBMISSION_TYPES = {"UNKNOWN": 0, "MOTION_PREDICTION": 1, "INTERACTION_PREDICTION": 2}


def _build_message_classes() -> dict[str, type]:
    proto = descriptor_pb2.FileDescriptorProto(
        name="rmpdata/waymo_motion_submission.proto", package=_PACKAGE, syntax="proto2"
    )
    for name, fields in _MESSAGES:
        message = proto.message_type.add(name=name)
        if name == "MotionChallengeSubmission":
            enum = message.enum_type.add(name="SubmissionType")
            for value_name, number in SUBMISSION_TYPES.items():
                enum.value.add(name=value_name, number=number)
        if name == "ChallengeScenarioPredictions":
            message.oneof_decl.add(name="prediction_set")
        for field_name, number, kind, repeated, type_name, packed in fields:
            field = message.field.add(
                name=field_name,
                number=number,
                type=kind,
                label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL,
            )
            if type_name:
                field.type_name = f".{_PACKAGE}.{type_name}"
            if packed:
                field.options.packed = True
            if name == "ChallengeScenarioPredictions" and number in (2, 3):
                field.oneof_index = 0
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    return {
        name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{_PACKAGE}.{name}"))
        for name, _ in _MESSAGES
    }


MESSAGES = _build_message_classes()
MotionChallengeSubmission = MESSAGES["MotionChallengeSubmission"]


def _load(predictions: PredictionSet | Path | str | pa.Table) -> PredictionSet:
    return predictions if isinstance(predictions, PredictionSet) else read_predictions(predictions)


def _object_ids(preds: PredictionSet) -> np.ndarray:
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
):  # -> MotionChallengeSubmission message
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
    preds = _load(predictions)
    xy = preds.xy
    if xy.shape[2] == config.track_future_samples:
        xy = subsample_10hz(xy, config)
    elif xy.shape[2] != config.num_prediction_points:
        raise InputError(
            f"Waymo submissions need {config.num_prediction_points} points (or {config.track_future_samples} "
            f"at 10 Hz), got {xy.shape[2]}",
            file=preds.source,
        )
    object_ids = _object_ids(preds)
    confidence = (
        np.nan_to_num(preds.probability) if preds.has_probability else np.zeros(preds.mode_valid.shape)
    )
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
    starts = np.flatnonzero(np.concatenate(([True], sid[1:] != sid[:-1]))).tolist() + [preds.num_tracks]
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
    """Serialize :func:`waymo_submission` to ``path`` (atomically); returns the number of bytes."""
    data = waymo_submission(predictions, **fields).SerializeToString()  # type: ignore[arg-type]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return len(data)


def read_waymo_submission(path: Path | str) -> pa.Table:
    """A serialized ``MotionChallengeSubmission`` as a predictions table.

    Joint predictions (interaction challenge) become one row per (track, mode) carrying the joint
    prediction's confidence, which is what ``evaluate(..., "waymo-interactive")`` expects.
    """
    message = MotionChallengeSubmission()
    try:
        message.ParseFromString(Path(path).read_bytes())
    except Exception as exc:  # protobuf raises its own DecodeError
        raise InputError(f"not a MotionChallengeSubmission ({exc})", file=str(path)) from exc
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
    preds = _load(predictions)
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return table.num_rows


__all__ = [
    "MESSAGES",
    "MotionChallengeSubmission",
    "av2_submission_table",
    "read_waymo_submission",
    "waymo_submission",
    "write_av2_submission",
    "write_waymo_submission",
]
