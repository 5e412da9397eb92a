"""The Waymo submission's wire format: the ``MotionChallengeSubmission`` message classes and a vectorised encoder.

The message classes are built at import time from rmpdata's own descriptor table (field names, numbers and
types are the wire facts of ``motion_submission.proto``; no .proto file or generated code is shipped), so
the bytes parse with the official classes. :func:`encode_motion_predictions` writes the bulk of a
motion-prediction submission (every scenario's single predictions) with numpy, byte-identical to what the
message classes serialize; :mod:`rmpdata.metrics.submission` builds and reads whole submissions.
"""

from __future__ import annotations

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message

from rmpdata.arrays import AnyArray, Float32Array, Int32Array, IntArray, UInt8Array
from rmpdata.geometry import index_within_groups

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


def _build_message_classes() -> dict[str, type[Message]]:
    """The message classes of :data:`_MESSAGES`, by message name, in a private descriptor pool."""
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


def _varint_matrix(values: AnyArray) -> tuple[UInt8Array, IntArray]:
    """Protobuf varints of ``values`` (int64; negative int32 as 10-byte two's complement).

    Args:
        values: (N,) integers (any integer dtype).

    Returns:
        (N, 10) uint8 bytes (left-aligned) and (N,) lengths.
    """
    v = np.asarray(values, dtype=np.int64).astype(np.uint64)  # two's complement for negatives
    out = np.zeros((v.size, 10), dtype=np.uint8)
    length = np.ones(v.size, dtype=np.int64)
    rest = v.copy()
    for i in range(10):  # one pass per byte position (10 at most), not per value
        byte = (rest & np.uint64(0x7F)).astype(np.uint8)
        rest = rest >> np.uint64(7)
        more = rest > 0
        out[:, i] = byte | (more.astype(np.uint8) << 7)
        length += more
    return out, length


def _ragged(pieces: list[tuple[UInt8Array, AnyArray]]) -> tuple[UInt8Array, IntArray]:
    """Concatenate, record by record, byte pieces.

    Args:
        pieces: per piece, ``(N, W)`` uint8 bytes (left-aligned) and ``(N,)`` integer lengths (<= W).

    Returns:
        The flat bytes of all records in order and the ``(N,)`` record lengths (bytes).
    """
    matrix = np.concatenate([p[0] for p in pieces], axis=1)
    widths = [p[0].shape[1] for p in pieces]
    mask = np.concatenate([np.arange(w)[None, :] < p[1][:, None] for w, p in zip(widths, pieces)], axis=1)
    return matrix[mask], mask.sum(axis=1)


def _const(byte_values: list[int], n: int) -> tuple[UInt8Array, IntArray]:
    """The same bytes for ``n`` records: ``(n, len(byte_values))`` uint8 and ``(n,)`` lengths."""
    return np.tile(np.array(byte_values, dtype=np.uint8), (n, 1)), np.full(n, len(byte_values))


def encode_motion_predictions(
    scenario_id: AnyArray,
    object_id: Int32Array,
    xs: Float32Array,
    ys: Float32Array,
    confidence: Float32Array,
    num_modes: IntArray,
) -> bytes:
    """The repeated ``scenario_predictions`` field (single predictions) of a submission, encoded at once.

    Byte-identical to what the message classes serialize, without a Python loop per trajectory.

    Args:
        scenario_id: (A,) str (object array), grouped: the tracks of one scenario are consecutive.
        object_id: (A,) int32 WOMD object ids.
        xs: (A, K, P) float32 x of the points [m].
        ys: (A, K, P) float32 y of the points [m].
        confidence: (A, K) float32 mode confidences.
        num_modes: (A,) integer modes written per track (its first ``num_modes[a]``, at most K).

    Returns:
        The encoded bytes of field 1 (``scenario_predictions``) of a ``MotionChallengeSubmission``.
    """
    num_tracks, k, p = xs.shape
    # ScoredTrajectory {1: Trajectory {2: packed x, 3: packed y}, 2: confidence}, fixed size per mode.
    packed_len = 4 * p
    vl_packed, vl_packed_len = _varint_matrix(np.array([packed_len]))
    packed_head = vl_packed[0, : vl_packed_len[0]].tolist()
    trajectory_len = 2 * (1 + len(packed_head) + packed_len)
    vl_traj, vl_traj_len = _varint_matrix(np.array([trajectory_len]))
    scored_len = 1 + int(vl_traj_len[0]) + trajectory_len + 5
    vl_scored, vl_scored_len = _varint_matrix(np.array([scored_len]))
    entry_head = (
        [0x12] + vl_scored[0, : vl_scored_len[0]].tolist() + [0x0A] + vl_traj[0, : vl_traj_len[0]].tolist()
    )
    n = num_tracks * k
    x_bytes = np.ascontiguousarray(xs.astype("<f4")).view(np.uint8).reshape(n, packed_len)
    y_bytes = np.ascontiguousarray(ys.astype("<f4")).view(np.uint8).reshape(n, packed_len)
    c_bytes = np.ascontiguousarray(confidence.astype("<f4")).view(np.uint8).reshape(n, 4)
    mode_block = np.concatenate(
        [
            _const(entry_head + [0x12] + packed_head, n)[0],
            x_bytes,
            _const([0x1A] + packed_head, n)[0],
            y_bytes,
            _const([0x15], n)[0],
            c_bytes,
        ],
        axis=1,
    ).reshape(num_tracks, -1)  # (A, K * E)
    entry_len = mode_block.shape[1] // k
    # SingleObjectPrediction {1: object_id, 2: trajectories...} as a PredictionSet entry (field 1).
    vid, vid_len = _varint_matrix(object_id)
    body_len = 1 + vid_len + num_modes * entry_len
    vbody, vbody_len = _varint_matrix(body_len)
    objects, object_len = _ragged(
        [
            _const([0x0A], num_tracks),
            (vbody, vbody_len),
            _const([0x08], num_tracks),
            (vid, vid_len),
            (mode_block, num_modes * entry_len),
        ]
    )
    # ChallengeScenarioPredictions {1: scenario_id, 2: PredictionSet}, as submission entries (field 1).
    first = np.flatnonzero(np.concatenate(([True], scenario_id[1:] != scenario_id[:-1])))
    num_scen = first.size
    set_len = np.add.reduceat(object_len, first)
    names = [str(s).encode() for s in scenario_id[first]]  # one per scenario
    name_len = np.array([len(b) for b in names], dtype=np.int64)
    name_matrix = np.zeros((num_scen, max(1, int(name_len.max()))), dtype=np.uint8)
    flat_names = np.frombuffer(b"".join(names), dtype=np.uint8)
    name_mask = np.arange(name_matrix.shape[1])[None, :] < name_len[:, None]
    name_matrix[name_mask] = flat_names
    vname, vname_len = _varint_matrix(name_len)
    vset, vset_len = _varint_matrix(set_len)
    scen_body_len = 1 + vname_len + name_len + 1 + vset_len + set_len
    vscen, vscen_len = _varint_matrix(scen_body_len)
    headers, header_len = _ragged(
        [
            _const([0x0A], num_scen),
            (vscen, vscen_len),
            _const([0x0A], num_scen),
            (vname, vname_len),
            (name_matrix, name_len),
            _const([0x12], num_scen),
            (vset, vset_len),
        ]
    )
    # Interleave: scenario header, then its objects' bytes.
    total = int(header_len.sum() + object_len.sum())
    out = np.empty(total, dtype=np.uint8)
    scen_size = header_len + set_len
    scen_start = np.concatenate(([0], np.cumsum(scen_size)[:-1]))
    header_dest = np.repeat(scen_start, header_len) + index_within_groups(header_len)
    out[header_dest] = headers
    object_mask = np.ones(total, dtype=bool)
    object_mask[header_dest] = False
    out[object_mask] = objects
    return out.tobytes()
