"""The vectorised wire-format primitives against protobuf's own parser on crafted messages."""

from __future__ import annotations

import struct

import numpy as np
import protobuf_bytes as pb
import pytest

from rmpdata.converters.womd import fixed_layout as wf
from rmpdata.converters.womd import proto as wp
from rmpdata.converters.womd import wire as ww


def _batch(messages: list[bytes]):
    data = b"".join(messages) + bytes(ww.PAD)
    sizes = np.array([len(m) for m in messages], dtype=np.int64)
    starts = np.r_[0, np.cumsum(sizes)[:-1]].astype(np.int64)
    return data, np.frombuffer(data, dtype=np.uint8), starts, starts + sizes


def test_read_varints_multi_byte_and_too_long():
    values = [0, 1, 127, 128, 300, 2**31 - 1, 2**35 + 7, 2**64 - 1, (-5) & (2**64 - 1)]
    data = b"".join(pb.varint(v) for v in values) + b"\xff" * 11 + bytes(ww.PAD)
    buf = np.frombuffer(data, dtype=np.uint8)
    pos = np.r_[0, np.cumsum([len(pb.varint(v)) for v in values])].astype(np.int64)
    got, lengths = ww.read_varints(buf, pos)
    assert got[:-1].tolist() == values
    assert lengths[:-1].tolist() == [len(pb.varint(v)) for v in values]
    assert lengths[-1] == 0  # eleven continuation bytes: malformed


@pytest.mark.parametrize("walker", ["lockstep", "sequential"])
def test_walkers_agree_with_layout_and_runs(walker):
    messages = [
        pb.field(1, 1, struct.pack("<d", 1.5)) * 5
        + pb.field(2, 0, pb.varint(300))
        + pb.field(200, 2, pb.varint(3) + b"abc"),
        pb.field(3, 5, b"\x00\x00\x80\x3f") + pb.field(1, 1, bytes(8)),
        b"",
        pb.field(16, 2, pb.varint(2) + b"xy") * 3 + pb.field(2, 0, pb.varint(2**63)),
    ]
    data, buf, starts, ends = _batch(messages)
    if walker == "lockstep":
        fields = ww.walk(buf, starts, ends)
    else:
        fields = ww.walk_sequential(data, starts, ends)
    assert not fields.bad.any()
    msg, start, length = fields.elements(np.arange(fields.msg.size))
    nums = np.repeat(fields.num, fields.count)
    assert msg.tolist() == [0] * 7 + [1, 1] + [3] * 4
    assert nums.tolist() == [1] * 5 + [2, 200, 3, 1, 16, 16, 16, 2]
    assert [data[s : s + n] for s, n in zip(start[-4:-1], length[-4:-1])] == [b"xy"] * 3
    assert fields.value[fields.select(2, 0)].tolist() == [300, 2**63]


@pytest.mark.parametrize(
    ("message", "reason"),
    [
        (pb.field(1, 2, pb.varint(50) + b"short"), "past the end"),
        (b"\x0b\x00", "wire type"),  # group start
        (b"\x00\x01", "field number 0"),
        (b"\x08" + b"\xff" * 12, "varint"),
    ],
)
def test_malformed_messages_are_marked(message, reason):
    data, buf, starts, ends = _batch([pb.field(1, 0, b"\x01"), message])
    for fields in (ww.walk(buf, starts, ends), ww.walk_sequential(data, starts, ends)):
        assert fields.bad[0] == 0
        assert reason in ww.REASONS[int(fields.bad[1])]


def test_repeated_scalars_packed_and_unpacked():
    doubles = [0.0, 0.1, 0.2, 0.3]
    unpacked = b"".join(pb.field(1, 1, struct.pack("<d", d)) for d in doubles)
    packed = pb.field(1, 2, pb.varint(32) + struct.pack("<4d", *doubles))
    ints = [3, 300, 70000]
    ints_unpacked = b"".join(pb.field(4, 0, pb.varint(v)) for v in ints)
    ints_packed = pb.field(
        4, 2, pb.varint(sum(len(pb.varint(v)) for v in ints)) + b"".join(pb.varint(v) for v in ints)
    )
    data, buf, starts, ends = _batch(
        [unpacked + ints_packed, packed + ints_unpacked, ints_unpacked + ints_packed]
    )
    fields = ww.walk(buf, starts, ends)
    msg, values = ww.repeated_fixed(buf, fields, 1, "<f8")
    assert msg.tolist() == [0] * 4 + [1] * 4 and values.tolist() == doubles * 2
    msg, values = ww.repeated_varint(buf, fields, 4)
    assert msg.tolist() == [0] * 3 + [1] * 3 + [2] * 6 and values.tolist() == ints * 4
    bad_packed = pb.field(1, 2, pb.varint(7) + bytes(7))
    data, buf, starts, ends = _batch([bad_packed])
    fields = ww.walk(buf, starts, ends)
    ww.repeated_fixed(buf, fields, 1, "<f8")
    assert "multiple" in ww.REASONS[int(fields.bad[0])]


def test_decode_fixed_bulk_and_exact_paths_agree_with_protobuf():
    rng = np.random.default_rng(3)
    messages, expected = [], []
    for i in range(400):
        state = wp.ObjectState()
        for name in ("center_x", "center_y", "center_z", "length", "width", "height", "heading"):
            if rng.random() < 0.9:
                setattr(state, name, float(rng.normal()))
        if rng.random() < 0.95:
            state.valid = bool(rng.random() < 0.7)
        raw = state.SerializeToString()
        if i % 50 == 0:  # unusual layouts: a field repeated (last wins), an unknown field, reordered
            raw = (
                pb.field(11, 0, b"\x01")
                + raw
                + pb.field(99, 2, pb.varint(1) + b"z")
                + pb.field(2, 1, struct.pack("<d", 7.0))
            )
        messages.append(raw)
        parsed = wp.ObjectState()
        parsed.ParseFromString(raw)
        expected.append(parsed)
    data, buf, starts, ends = _batch(messages)
    spec = (
        wf.FixedField("center_x", 2, "double"),
        wf.FixedField("center_y", 3, "double"),
        wf.FixedField("center_z", 4, "double"),
        wf.FixedField("length", 5, "float"),
        wf.FixedField("heading", 8, "float"),
        wf.FixedField("valid", 11, "varint"),
    )
    values, present, bad = wf.decode_fixed(buf, starts, ends, spec)
    assert not bad.any()
    for field in spec:
        has = [m.HasField(field.name) for m in expected]
        assert present[field.name].tolist() == has, field.name
        want = [float(getattr(m, field.name)) if h else 0.0 for m, h in zip(expected, has)]
        got = values[field.name].astype(np.float64).tolist()
        if field.kind == "float":
            want = [float(np.float32(v)) for v in want]
        assert got == want, field.name


def test_decode_fixed_wrong_wire_type_is_bad():
    good = wp.MapPoint(x=1.0, y=2.0, z=3.0).SerializeToString()
    wrong = pb.field(1, 0, pb.varint(5)) + pb.field(2, 1, bytes(8))
    data, buf, starts, ends = _batch([good] * 20 + [wrong])
    spec = (wf.FixedField("x", 1, "double"), wf.FixedField("y", 2, "double"))
    values, present, bad = wf.decode_fixed(buf, starts, ends, spec)
    assert (bad[:20] == 0).all() and "wrong wire type" in ww.REASONS[int(bad[20])]
    assert values["x"][:20].tolist() == [1.0] * 20


def test_encode_repeated_parses_with_protobuf():
    x = np.array([1.0, -2.5, 3.25])
    present_z = np.array([True, False, True])
    encoded, offsets = wf.encode_repeated(
        8,
        [
            (1, "double", x, np.ones(3, bool)),
            (2, "double", x * 2, np.ones(3, bool)),
            (3, "double", x * 3, present_z),
        ],
    )
    lane = wp.MapFeature().lane
    lane.MergeFromString(encoded)
    assert [p.x for p in lane.polyline] == x.tolist()
    assert [p.HasField("z") for p in lane.polyline] == present_z.tolist()
    assert offsets.tolist() == [0, 29, 49, 78]
