"""The compiled WOMD decoder (rmpdata-c) gives exactly the columns and problems of the numpy decoder.

Both paths run on the same records: the real sample, synthetic scenes of every map feature kind, crafted
encodings (packed/unpacked, reordered, unknown and repeated fields, non-minimal varints) and corrupted
bytes (random flips and cuts), and every column of ``ScenarioColumns`` is compared bit for bit, dtype
included. The C-only tests skip when the extension is not built (set ``RMPDATA_REQUIRE_C=1`` to make
that a failure, as where a C compiler is known to be present).
"""

from __future__ import annotations

import dataclasses
import os
import struct
import subprocess
import sys

import numpy as np
import protobuf_bytes as pb
import pytest
from sample_data import extension_missing, sample_path

from rmpdata.converters.womd import compiled, tfrecord
from rmpdata.converters.womd import convert as womd
from rmpdata.converters.womd import decode as wd
from rmpdata.converters.womd import proto as wp
from rmpdata.converters.womd import writer as womd_writer
from rmpdata.synthetic import generate_scenes

SAMPLE = "womd/motion_data_one_scenario.tfrecord"
C, NUMPY = wd.DECODER_C, wd.DECODER_NUMPY

if wd._womd_fast is None:
    extension_missing("rmpdata.converters.womd._fast is not built", module_level=True)
fast = wd._womd_fast


def _same(a, b, where: str) -> None:
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        if a.dtype.kind == "f":  # bit for bit: NaN payloads and -0.0 included
            a, b = a.view(f"u{a.itemsize}"), b.view(f"u{b.itemsize}")
        assert np.array_equal(a, b), where
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _same(a[key], b[key], f"{where}[{key!r}]")
    else:
        assert a == b, where


def assert_same_columns(records: list, *, accepted: bool | None = True) -> wd.ScenarioColumns:
    """Decode ``records`` with both decoders and require identical columns and problems.

    ``accepted``: whether the C path itself must take the batch (True), hand it to numpy (False), or
    either (None).
    """
    if accepted is not None:
        assert (wd._decode_fast(records) is not None) == accepted
    got = wd.decode_scenarios(records, decoder=C)
    want = wd.decode_scenarios(records, decoder=NUMPY)
    for f in dataclasses.fields(wd.ScenarioColumns):
        _same(getattr(got, f.name), getattr(want, f.name), f.name)
    return got


def _tiny(scenario_id: str = "00000000000000ab", num_steps: int = 3):
    """A small scenario with every map feature kind, signals, targets and interest."""
    s = wp.Scenario(scenario_id=scenario_id, current_time_index=1, sdc_track_index=1)
    s.timestamps_seconds.extend([0.1 * i for i in range(num_steps)])
    for track_id, kind in ((5, 1), (-3 & 0x7FFFFFFF, 2), (9, 0)):
        pb.add_test_track(s, track_id, kind, num_steps)
    s.tracks_to_predict.add(track_index=0, difficulty=2)
    s.tracks_to_predict.add(track_index=2)
    s.objects_of_interest.extend([5, 9])
    lane = s.map_features.add(id=100).lane
    lane.speed_limit_mph = 25.0
    lane.type = 2
    lane.interpolating = True
    lane.entry_lanes.extend([1, 2, 300])
    lane.left_neighbors.add(feature_id=7, self_start_index=1).boundaries.add(boundary_feature_id=3)
    lane.right_boundaries.add(lane_start_index=0, boundary_type=2)
    lane.exit_lanes.extend([5, -3])
    right = lane.right_neighbors.add(
        feature_id=8, self_end_index=3, neighbor_start_index=2, neighbor_end_index=-1
    )
    right.boundaries.add(lane_start_index=1, lane_end_index=2, boundary_feature_id=103, boundary_type=7)
    right.boundaries.add(boundary_feature_id=104)
    lane.left_neighbors.add(feature_id=9)  # after a right neighbour: the file order is kept
    lane.left_boundaries.add(lane_start_index=2, lane_end_index=3, boundary_feature_id=2**40, boundary_type=1)
    for i in range(4):
        lane.polyline.add(x=i, y=2 * i, z=0.5)
    s.map_features.add(id=101).stop_sign.lane.extend([100, 7, 2**40])
    s.map_features[-1].stop_sign.position.x = 3.0
    s.map_features[-1].stop_sign.position.y = 4.0
    s.map_features.add(id=102).crosswalk.polygon.add(x=1.0, y=1.0)
    line = s.map_features.add(id=103).road_line
    line.type = 7
    line.polyline.add(x=1.0, y=2.0, z=3.0)
    line.polyline.add(x=2.0, y=2.0)
    edge = s.map_features.add(id=104).road_edge
    edge.type = 2
    edge.polyline.add(x=5.0, y=6.0, z=-1.0)
    s.map_features.add(id=105).speed_bump.polygon.add(x=7.0, y=8.0, z=0.0)
    s.map_features.add(id=106).driveway.polygon.add(y=9.0)
    s.map_features.add(id=107)  # no feature data
    s.map_features.add(id=2**40).stop_sign.lane.append(5)  # a stop sign without a position
    for step in range(num_steps - 2):
        dynamic = s.dynamic_map_states.add()
        dynamic.lane_states.add(lane=100, state=step + 4).stop_point.x = 1.0
        dynamic.lane_states.add(lane=2**35, state=8)
    s.dynamic_map_states.add()  # a step without lane states
    return s


# --- real and synthetic data -------------------------------------------------------------------------


def test_real_sample_both_decoders_identical(shared_data):
    (record,) = tfrecord.read_records(sample_path(shared_data, SAMPLE))
    columns = assert_same_columns([record.data])
    assert not columns.problems and columns.track_id.size == 83  # README: 83 tracks
    assert columns.points["x"].size > 19000
    assert_same_columns([record.data, bytearray(record.data), memoryview(record.data)])


def test_synthetic_scenes_every_feature_kind(tmp_path):
    tables = generate_scenes(4, seed=11)
    path = tmp_path / "s.tfrecord"
    womd_writer.write_womd(tables, path)
    records = [r.data for r in tfrecord.read_records(path)]
    columns = assert_same_columns(records)
    assert not columns.problems
    assert set(np.unique(columns.feature_kind)) >= {3, 4, 5, 7, 8, 9, 10}


def test_converted_tables_identical(tmp_path, monkeypatch):
    """The whole conversion (tables in the common schema) is the same with either decoder."""
    path = tmp_path / "t.tfrecord"
    womd_writer.write_womd(generate_scenes(2, seed=3), path)
    results = {}
    for decoder in (C, NUMPY):
        monkeypatch.setattr(wd, "DECODER", decoder)
        results[decoder] = womd.convert_file(path)
    for name, table in results[C].tables.items():
        assert table.equals(results[NUMPY].tables[name]), name
    assert results[C].drops == results[NUMPY].drops


# --- crafted encodings -------------------------------------------------------------------------------


def test_tiny_scenarios_and_empty_batch():
    assert_same_columns([])
    assert wd.decode_scenarios([]).num_scenarios == 0
    declined = [_tiny().SerializeToString() + b"\x0b"]  # a generator, and a batch the C path declines
    assert list(wd.decode_scenarios(iter(declined)).problems) == [0]
    columns = assert_same_columns([_tiny(f"{i:016x}").SerializeToString() for i in range(3)])
    assert not columns.problems and columns.stop_lane_id.tolist() == [100, 7, 2**40, 5] * 3


def _reencode(scenario) -> list[bytes]:
    """The scenario's top-level fields one by one (each a valid encoding of just that field)."""
    pieces = []
    for descriptor, _ in scenario.ListFields():
        one = wp.Scenario()
        one.CopyFrom(scenario)
        for other, _ in scenario.ListFields():
            if other.name != descriptor.name:
                one.ClearField(other.name)
        pieces.append(one.SerializeToString())
    return pieces


def test_packed_unpacked_reordered_unknown_and_repeated_fields():
    s = _tiny()
    stripped = wp.Scenario()
    stripped.CopyFrom(s)
    stripped.ClearField("timestamps_seconds")
    stripped.ClearField("objects_of_interest")
    unknown = (
        pb.len_field(99, b"")
        + pb.field(98, 0, pb.varint(12345))
        + pb.field(97, 5, b"abcd")
        + pb.field(96, 1, bytes(8))
        + pb.field(3, 0, b"\x01")  # numbers the spec leaves unused
        + pb.len_field(9, b"zz")
        + pb.len_field(12, b"laser")
    )
    packed_ts = pb.len_field(1, struct.pack("<2d", 0.0, 0.1))
    packed_interest = pb.len_field(4, pb.varint(5)) + pb.field(4, 0, pb.varint(9))
    variants = [
        unknown
        + b"".join(reversed(_reencode(stripped)))
        + packed_ts
        + pb.field(1, 1, struct.pack("<d", 0.2)),
        b"".join(_reencode(stripped))
        + pb.field(1, 1, struct.pack("<d", 0.0))
        + pb.len_field(1, struct.pack("<2d", 0.1, 0.2)),
        s.SerializeToString()
        + pb.field(10, 0, pb.varint(2))
        + pb.len_field(5, b"ffffffffffffffff"),  # last wins
        stripped.SerializeToString() + packed_interest + packed_ts + pb.field(1, 1, bytes(8)),
    ]
    columns = assert_same_columns(variants)
    assert not columns.problems


def _state(*fields: bytes) -> bytes:
    return pb.len_field(3, b"".join(fields))


def test_states_points_and_signals_in_unusual_layouts():
    d = lambda n, v: pb.field(n, 1, struct.pack("<d", v))  # noqa: E731
    f = lambda n, v: pb.field(n, 5, struct.pack("<f", v))  # noqa: E731
    states = [
        _state(
            pb.field(11, 0, b"\x01"), d(3, 9.0), pb.len_field(50, b"zz"), d(2, -1.0), f(8, 0.5), d(2, 42.0)
        ),
        _state(),  # an empty state: everything absent
        _state(d(4, 1.0), pb.field(1, 0, b"\x07")),
        # a non-minimal tag (field 11, wire 0 as three bytes) and a multi-byte bool value
        _state(bytes([0xD8, 0x80, 0x00]), b"\x81\x00", f(10, -2.0), f(5, 1.0), f(9, 3.0)),
    ]
    track = pb.field(1, 0, pb.varint(77)) + pb.field(2, 0, pb.varint(3)) + b"".join(states[:3])
    # Map points: reordered, missing, unknown and repeated coordinates; a polyline split in two fields.
    points = [
        pb.len_field(2, d(3, 1.0) + d(1, 2.0) + pb.field(7, 0, b"\x01") + d(2, 3.0)),
        pb.len_field(2, b""),
        pb.len_field(2, d(1, 4.0) + d(1, 5.0)),
    ]
    line_body = (
        pb.field(1, 0, b"\x02")
        + points[0]
        + pb.field(15, 2, b"\x00")
        + points[1]
        + pb.field(1, 0, b"\x03")
        + points[2]
    )
    line = pb.len_field(8, pb.field(1, 0, pb.varint(502)) + pb.len_field(4, line_body))
    two_bodies = pb.len_field(
        8,
        pb.field(1, 0, pb.varint(500))
        + pb.len_field(8, pb.len_field(1, d(1, 1.0)))
        + pb.len_field(4, points[0]),
    )
    stop = pb.len_field(
        8,
        pb.field(1, 0, pb.varint(501))
        + pb.len_field(
            7,
            pb.len_field(2, d(1, 1.0))
            + pb.len_field(1, pb.varint(1) + pb.varint(300))
            + pb.field(1, 0, b"\x05")
            + pb.len_field(2, d(2, 6.0)),
        ),
    )
    signal = pb.len_field(
        7,
        pb.len_field(
            1,
            pb.len_field(3, d(1, 1.0))
            + pb.field(2, 0, b"\x06")
            + pb.len_field(3, d(3, 2.0))
            + pb.field(1, 0, pb.varint(2**62)),
        ),
    )
    base = _tiny(num_steps=3)
    base.ClearField("tracks_to_predict")
    base.ClearField("objects_of_interest")
    base.sdc_track_index = 0
    records = [
        base.SerializeToString() + pb.len_field(2, track) + line + two_bodies + stop + signal,
        base.SerializeToString() + pb.len_field(2, pb.field(1, 0, pb.varint(78)) + states[3] * 3),
    ]
    columns = assert_same_columns(records)
    assert not columns.problems


def test_lengths_and_varints_at_their_limits():
    s = _tiny()
    s.tracks[0].id = -1  # int32 -1: ten-byte varint on the wire
    s.objects_of_interest[0] = -1
    s.tracks[0].object_type = 4
    s.map_features[0].id = -(2**63)
    s.dynamic_map_states[0].lane_states[0].lane = 2**63 - 1
    data = s.SerializeToString()
    big = wp.Scenario()
    big.CopyFrom(s)
    lane = big.map_features.add(id=900).lane
    for i in range(300):  # a polyline longer than 127 bytes per field stays one-byte lengths; 2-byte totals
        lane.polyline.add(x=float(i), y=1.0, z=2.0)
    columns = assert_same_columns([data, big.SerializeToString()])
    assert not columns.problems and columns.track_id[0] == -1


# --- bad input: the C path declines, the numpy path names the problem ----------------------------------


_THREE_STATES = pb.len_field(3, pb.field(11, 0, b"\x01")) * 3
_POINT = pb.len_field(8, pb.field(1, 1, bytes(8)))


@pytest.mark.parametrize(
    "mutate",
    [
        lambda s: s.tracks[0].states.add(valid=True),
        lambda s: setattr(s, "sdc_track_index", 9),
        lambda s: setattr(s, "sdc_track_index", -1),
        lambda s: s.tracks_to_predict.add(track_index=5),
        lambda s: s.tracks_to_predict.add(track_index=-1),
        lambda s: s.objects_of_interest.append(999),
        lambda s: s.ClearField("scenario_id"),
        lambda s: setattr(s, "scenario_id", ""),
        lambda s: setattr(s, "current_time_index", 3),
        lambda s: setattr(s, "current_time_index", -1),
        lambda s: s.ClearField("timestamps_seconds"),
        lambda s: s.tracks.add(id=5, object_type=1).states.extend(s.tracks[0].states),
        lambda s: [s.dynamic_map_states.add() for _ in range(2)],
        # enum values outside the spec (protobuf's classes refuse them: raw bytes)
        lambda s: (
            s.SerializeToString()
            + pb.len_field(2, pb.field(1, 0, b"\x32") + pb.field(2, 0, b"\x07") + _THREE_STATES)
        ),
        lambda s: s.SerializeToString() + pb.len_field(11, pb.field(1, 0, b"\x00") + pb.field(2, 0, b"\x03")),
        lambda s: (
            s.SerializeToString()
            + pb.len_field(8, pb.field(1, 0, b"\x33") + pb.len_field(3, pb.field(2, 0, b"\x09") + _POINT))
        ),
        lambda s: (
            s.SerializeToString()
            + pb.len_field(8, pb.field(1, 0, b"\x34") + pb.len_field(4, pb.field(1, 0, b"\x63")))
        ),
        lambda s: (
            s.SerializeToString()
            + pb.len_field(8, pb.field(1, 0, b"\x35") + pb.len_field(5, pb.field(1, 0, b"\x03")))
        ),
        lambda s: (
            s.SerializeToString()
            + pb.len_field(7, pb.len_field(1, pb.field(1, 0, b"\x01") + pb.field(2, 0, b"\x09")))
        ),
    ],
)
def test_inconsistent_scenarios_same_problems(mutate):
    bad = _tiny("badbadbadbadbad0")
    data = mutate(bad)
    data = data if isinstance(data, bytes) else bad.SerializeToString()
    records = [_tiny().SerializeToString(), data, _tiny("00000000000000cd").SerializeToString()]
    assert fast.count(records) is not None  # well-formed bytes: the consistency checks must catch it
    columns = assert_same_columns(records, accepted=False)
    assert list(columns.problems) == [1]


@pytest.mark.parametrize(
    "tail",
    [
        pb.len_field(2, pb.len_field(3, pb.field(2, 5, b"abcd"))),  # a known field with the wrong wire type
        pb.len_field(
            8, pb.len_field(3, pb.len_field(8, pb.len_field(1, b"\x09\x00")))
        ),  # a point running past its message
        pb.field(1, 2, pb.varint(7) + bytes(7)),  # packed doubles of a wrong size
        pb.len_field(4, b"\x80"),  # truncated packed varint
        b"\x0b\x00",  # a group
        b"\x00\x01",  # field number 0
        pb.field(6, 0, b"\xff" * 11),  # an over-long varint
        pb.field(5, 2, b"\x05ab"),  # a length past the end of the record
        pb.len_field(5, b"\xff\xfe"),  # scenario_id is not UTF-8
    ],
)
def test_malformed_records_same_problems(tail):
    records = [_tiny().SerializeToString(), _tiny("badbadbadbadbad0").SerializeToString() + tail]
    columns = assert_same_columns(records, accepted=False)
    assert list(columns.problems) == [1]


def test_random_corruption_never_crashes_and_matches_numpy():
    """Flipped bytes and cuts anywhere: the C path reads only inside its buffers and agrees with numpy."""
    rng = np.random.default_rng(5)
    clean = _tiny().SerializeToString()
    records = []
    for _ in range(400):
        data = bytearray(clean)
        for _ in range(int(rng.integers(1, 4))):
            data[int(rng.integers(len(data)))] = int(rng.integers(256))
        if rng.random() < 0.2:
            data = data[: int(rng.integers(len(data)))]
        records.append(bytes(data))
    for k in range(0, len(records), 8):
        assert_same_columns(records[k : k + 8], accepted=None)
    accepted = 0
    for record in records:  # one at a time: each accepted or declined alone
        accepted += wd._decode_fast([record]) is not None
        assert_same_columns([record], accepted=None)
    assert 0 < accepted < len(records)  # both paths were exercised


# --- the extension's own contract ----------------------------------------------------------------------


def test_extension_refuses_wrong_counts_and_buffers():
    records = [_tiny().SerializeToString()]
    counts = fast.count(records)
    assert fast.count([b"\x0b"]) is None and fast.count([b""]) == (0,) * 13
    with pytest.raises(ValueError, match="output buffers"):
        fast.fill(records, counts, ())
    with pytest.raises(TypeError):
        fast.count([object()])
    with pytest.raises(ValueError, match="counts out of range"):
        fast.fill(records, (-1,) + counts[1:], compiled.fast_outputs(1, counts))
    with pytest.raises(ValueError, match="bytes, needs"):
        fast.fill(records, counts, tuple(np.empty(1) for _ in range(34)))
    assert fast.fill(records, counts, compiled.fast_outputs(1, counts)) == 0
    # Counts that do not belong to the records: a failure code, never a write past the buffers.
    for k in range(len(counts)):
        for delta in (-1, 1):
            wrong = tuple(max(0, c + delta) if j == k else c for j, c in enumerate(counts))
            if wrong != counts:
                assert fast.fill(records, wrong, compiled.fast_outputs(1, wrong)) != 0


def test_decoder_choice_and_override():
    forced = os.environ.get("RMPDATA_WOMD_DECODER", "").strip().lower() in ("numpy", NUMPY)
    assert wd.DECODER == (NUMPY if forced else C)  # the extension is built here
    with pytest.raises(ValueError, match="unknown WOMD decoder"):
        wd.decode_scenarios([], decoder="tf")
    code = "from rmpdata.converters.womd import decode as wd; print(wd.DECODER)"
    env = {**os.environ, "RMPDATA_WOMD_DECODER": "numpy"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert done.stdout.strip() == NUMPY
