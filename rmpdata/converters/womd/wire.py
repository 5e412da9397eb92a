"""Vectorised protobuf wire-format primitives: walk many messages at once, decode small messages in bulk.

Protobuf's wire format is a sequence of fields ``tag varint (field_number << 3 | wire_type)`` followed by a
varint (type 0), 8 bytes (type 1), a varint length and that many bytes (type 2) or 4 bytes (type 5).
Walking a message is a sequential chain, but a batch of scenarios holds hundreds of thousands of small
messages, so the chain is walked for *all messages in lock step*: one numpy iteration reads the next field
of every message at once. Two tricks keep the number of iterations small:

- runs: a repeated field whose consecutive elements have the same header (tag and length prefix) has a
  fixed stride, so one iteration consumes the whole run (91 object states of a track, the points of a
  polyline, unpacked timestamps) after checking the header bytes at every stride;
- layout templates (:func:`~rmpdata.converters.womd.fixed_layout.decode_fixed`): for small fixed-layout messages (``ObjectState``, ``MapPoint``)
  all messages of one byte length that share the layout of a first example (checked byte by byte at its
  tag, length and varint positions) are decoded with one gather per field, no walking at all.

Everything else (absent fields, any field order, unknown fields, packed or unpacked repeated scalars,
multi-byte varints) goes through the general lock-step walk, which is exact. A malformed message is
marked bad with a reason code (``REASONS``) instead of raising, so the caller can name the scenario.

The layout templates and the encoder of small fixed-layout messages are in
:mod:`rmpdata.converters.womd.fixed_layout`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from rmpdata.arrays import AnyArray, Int8Array, IntArray, UInt8Array, UInt64Array
from rmpdata.geometry import index_within_groups

#: Bytes of zero padding the walker needs after the last message (varint reads look ahead 10 bytes).
PAD = 16

WIRE_VARINT, WIRE_FIXED64, WIRE_LEN, WIRE_FIXED32 = 0, 1, 2, 5

REASONS: dict[int, str] = {
    1: "malformed varint",
    2: "invalid wire type (groups or 6/7)",
    3: "field number 0",
    4: "field runs past the end of its message",
    5: "known field has the wrong wire type",
    6: "packed field length is not a multiple of its element size",
    7: "packed varints are truncated",
}
_R_VARINT, _R_WIRETYPE, _R_FIELD0, _R_OVERRUN, _R_WRONG_WIRE, _R_PACKED, _R_PACKED_VARINT = range(1, 8)

_SHIFTS = (7 * np.arange(10, dtype=np.uint64)).astype(np.uint64)
_ARANGE10 = np.arange(10, dtype=np.int64)
#: Most elements one run-detection gather may touch (bounds the temporary memory of one iteration).
_MAX_GATHER = 1 << 22


def read_varints(buf: UInt8Array, pos: IntArray) -> tuple[UInt64Array, IntArray]:
    """Varints starting at byte positions ``pos`` in ``buf``.

    Args:
        buf: the batch's bytes, padded by :data:`PAD`.
        pos: (N,) byte position of each varint.

    Returns:
        ``(values (N,) uint64, byte lengths (N,) int64)``; length 0 marks a varint of more than 10 bytes.
    """
    first = buf[pos]
    values = first.astype(np.uint64)
    lengths = np.ones(pos.size, dtype=np.int64)
    going = np.flatnonzero(first >= 0x80)
    if going.size == 0:
        return values, lengths
    values[going] &= np.uint64(0x7F)
    # Byte by byte, only over the varints still going: work is proportional to their total length.
    last = buf.size - 1
    for shift in range(7, 70, 7):
        byte = buf[np.minimum(pos[going] + lengths[going], last)]
        values[going] |= (byte & 0x7F).astype(np.uint64) << np.uint64(shift)
        lengths[going] += 1
        going = going[byte >= 0x80]
        if going.size == 0:
            return values, lengths
    lengths[going] = 0
    return values, lengths


def gather_fixed(buf: UInt8Array, pos: IntArray, dtype: str) -> AnyArray:
    """Little-endian fixed-width values at byte positions ``pos``.

    Args:
        buf: the batch's bytes (at least the value's width after every position).
        pos: (N,) byte position of each value.
        dtype: the values' numpy type (``"<f8"``, ``"<f4"``, ...).

    Returns:
        (N,) values of ``dtype``.
    """
    width = np.dtype(dtype).itemsize
    if pos.size == 0:
        return np.empty(0, dtype=dtype)
    # An unaligned view whose element i starts at byte i: one gather instead of width gathers.
    view = np.ndarray(shape=(buf.size - width + 1,), dtype=dtype, buffer=buf, offset=0, strides=(1,))
    return view[pos]


@dataclass
class Fields:
    """All fields of a batch of messages, ordered by message then by position in the message.

    Entries are *runs*: ``count`` consecutive occurrences of one field with the same header, ``stride``
    bytes apart (count 1 for most fields; 91 for a track's states when they all have the same size).
    Arrays are (F,): ``msg`` (index of the message in the batch), ``num`` (field number), ``wire``
    (wire type), ``start``/``length`` (byte range of the first value in ``buf``; for type 2 the payload),
    ``value`` (uint64 varint value for wire type 0, else 0), ``count``, ``stride``. ``bad`` (M,) holds a
    reason code per message (0 = well formed).
    """

    msg: IntArray
    num: IntArray
    wire: IntArray
    start: IntArray
    length: IntArray
    value: UInt64Array
    count: IntArray
    stride: IntArray
    bad: Int8Array

    def select(self, num: int, wire: int | None = None) -> IntArray:
        """Indices of the entries with number ``num`` (and wire type ``wire``, if given), in message order.

        Args:
            num: the field number.
            wire: the wire type, or None for any.

        Returns:
            (E,) int64 entry indices.
        """
        mask = self.num == num
        if wire is not None:
            mask &= self.wire == wire
        return np.flatnonzero(mask)

    def last(self, num: int, wire: int, num_messages: int) -> IntArray:
        """The entry of the last field ``num`` of each message (proto's "last one wins").

        The value itself starts at :meth:`last_start` of that entry.

        Args:
            num: the field number.
            wire: its wire type (entries of another wire type are not it).
            num_messages: M, the number of messages walked.

        Returns:
            (M,) int64 entry index, -1 where the message has no such field.
        """
        index = self.select(num, wire)
        out = np.full(num_messages, -1, dtype=np.int64)
        if index.size:
            msg = self.msg[index]
            keep = np.r_[msg[1:] != msg[:-1], True]
            out[msg[keep]] = index[keep]
        return out

    def last_start(self, index: IntArray) -> IntArray:
        """(E,) int64 byte position of the last element of each of the runs ``index`` (E,)."""
        return self.start[index] + (self.count[index] - 1) * self.stride[index]

    def elements(self, index: IntArray) -> tuple[IntArray, IntArray, IntArray]:
        """The runs ``index`` (R,) expanded to single fields: ``(msg, start, length)`` each (E,) int64, in order."""
        count = self.count[index]
        if index.size == 0 or (count == 1).all():
            return self.msg[index], self.start[index], self.length[index]
        keep = count > 0
        index, count = index[keep], count[keep]
        # Starts by a cumulative sum: +stride inside a run, a jump to the next run's first start.
        first = np.cumsum(count) - count
        steps = np.repeat(self.stride[index], count)
        run_start = self.start[index]
        jump = run_start.copy()
        jump[1:] -= run_start[:-1] + (count[:-1] - 1) * self.stride[index[:-1]]
        steps[first] = jump
        return np.repeat(self.msg[index], count), np.cumsum(steps), np.repeat(self.length[index], count)

    def check_wire(self, expected: Mapping[int, tuple[int, ...]]) -> None:
        """Mark messages bad where a known field number carries an unexpected wire type.

        Args:
            expected: field number -> the wire types it may have (numbers not in it may have any).
        """
        if self.num.size == 0:
            return
        top = max(expected) + 1
        allowed = np.ones((top + 1, 8), dtype=bool)
        for num, wires in expected.items():
            allowed[num] = False
            allowed[num, list(wires)] = True
        wrong = ~allowed[np.minimum(self.num, top), self.wire]
        if wrong.any():
            self.mark(self.msg[wrong], _R_WRONG_WIRE)

    def mark(self, messages: IntArray, reason: int) -> None:
        """Give ``messages`` (N,) (message indices) the reason code ``reason`` unless they already have one."""
        messages = messages[self.bad[messages] == 0]
        self.bad[messages] = reason


_FIXED_SIZE = np.array([0, 8, 0, 0, 0, 4, 0, 0], dtype=np.int64)
_WIRE_OK = np.array([True, True, True, False, False, True, False, False])


def walk(buf: UInt8Array, starts: IntArray, ends: IntArray) -> Fields:
    """Split every message ``buf[starts[i]:ends[i]]`` into its fields, all messages in lock step.

    Malformed messages get a reason code in ``Fields.bad`` and contribute the fields read before the fault.

    Args:
        buf: the batch's bytes, with :data:`PAD` zero bytes after the data.
        starts: (M,) int64 first byte of each message.
        ends: (M,) int64 end (exclusive) of each message.

    Returns:
        The fields of all messages.
    """
    starts = np.asarray(starts, dtype=np.int64)
    ends = np.asarray(ends, dtype=np.int64)
    num_messages = starts.size
    bad = np.zeros(num_messages, dtype=np.int8)
    emitted = np.zeros(num_messages, dtype=np.int64)
    pos = starts.copy()
    active = np.flatnonzero(pos < ends)
    pieces: list[tuple[AnyArray, ...]] = []
    pairs = np.ndarray(shape=(buf.size - 1,), dtype="<u2", buffer=buf, strides=(1,))
    while active.size:
        p = pos[active]
        e = ends[active]
        # Most tags and lengths are one byte: read both with one gather, fall back to full varints.
        pair = pairs[p].astype(np.int64)
        tag = pair & 0xFF
        if (tag < 0x80).all():
            tag_len = np.ones(p.size, dtype=np.int64)
            wire = tag & 7
            num = tag >> 3
            varint = pair >> 8
            varint_len = tag_len
            needs_varint = (wire == WIRE_VARINT) | (wire == WIRE_LEN)
            if (needs_varint & (varint >= 0x80)).any():
                varint, varint_len = read_varints(buf, p + 1)
                varint = varint.astype(np.int64)
        else:
            tag, tag_len = read_varints(buf, p)
            tag = tag.astype(np.int64)
            wire = tag & 7
            num = tag >> 3
            varint, varint_len = read_varints(buf, p + tag_len)
            varint = varint.astype(np.int64)
        vstart = p + tag_len
        is_var = wire == WIRE_VARINT
        is_len = wire == WIRE_LEN
        vlen = np.where(is_var, varint_len, _FIXED_SIZE[wire])
        vlen = np.where(is_len, np.where(varint < 0, 1 << 40, np.minimum(varint, 1 << 40)), vlen)
        vstart += np.where(is_len, varint_len, 0)
        field_end = vstart + vlen
        broken = ~_WIRE_OK[wire] | (num <= 0) | (tag_len == 0) | (field_end > e)
        broken |= (is_var | is_len) & (varint_len == 0)
        stride = field_end - p
        count = np.ones(p.size, dtype=np.int64)
        # Runs: the next field starts with the same header bytes -> same field, same size.
        cand = np.flatnonzero(~broken & ~is_var & (field_end + stride <= e) & (vstart - p <= 8))
        if cand.size:
            # Cheap pre-filter: the next field's first two header bytes (one if the header is one byte).
            two = np.where(vstart[cand] - p[cand] >= 2, 0xFFFF, 0xFF)
            cand = cand[(pairs[np.minimum(field_end[cand], pairs.size - 1)] & two) == (pairs[p[cand]] & two)]
        if cand.size:
            header = vstart[cand] - p[cand]
            for group in (header == 2, header == 1, (header != 1) & (header != 2)):
                if group.any():
                    c = cand[group]
                    _extend_runs(buf, p[c], stride[c], header[group], e[c], count, c)
        value = np.where(is_var, varint, 0).view(np.uint64)
        seq = emitted[active]
        if broken.any():
            ok = ~broken
            fail = np.flatnonzero(broken)
            bad[active[fail]] = _reason(
                wire[fail], num[fail], tag_len[fail], varint_len[fail], field_end[fail], e[fail]
            )
            piece = (
                active[ok],
                num[ok],
                wire[ok],
                vstart[ok],
                vlen[ok],
                value[ok],
                count[ok],
                stride[ok],
                seq[ok],
            )
            pos[active] = np.where(ok, p + count * stride, e)
            emitted[active[ok]] += 1
        else:
            piece = (active, num, wire, vstart, vlen, value, count, stride, seq)
            pos[active] = p + count * stride
            emitted[active] += 1
        pieces.append(piece)
        active = active[pos[active] < e]
    return _assemble(pieces, bad, emitted)


def _reason(
    wire: IntArray, num: IntArray, tag_len: IntArray, varint_len: IntArray, field_end: IntArray, end: IntArray
) -> Int8Array:
    """(F,) int8 reason codes (see REASONS) of fields ``(F,)`` found broken (lengths in bytes, 0 = unreadable)."""
    reason = np.full(wire.size, _R_OVERRUN, dtype=np.int8)
    reason[field_end > end] = _R_OVERRUN
    reason[num == 0] = _R_FIELD0
    reason[~_WIRE_OK[wire]] = _R_WIRETYPE
    reason[((wire == WIRE_VARINT) | (wire == WIRE_LEN)) & (varint_len == 0)] = _R_VARINT
    reason[tag_len == 0] = _R_VARINT
    return reason


def _extend_runs(
    buf: UInt8Array,
    p: IntArray,
    stride: IntArray,
    header: IntArray,
    end: IntArray,
    count: IntArray,
    where: IntArray,
) -> None:
    """Set ``count[where]`` to the length of the run of identical headers starting at ``p``.

    Checks the header bytes at strides ``k = 1..K`` with K doubling for the runs still going, so the
    work is proportional to the run lengths found. ``buf`` is the batch's bytes; ``p``, ``stride``,
    ``header`` (header size) and ``end`` are ``(R,) int64`` byte positions and sizes of the R runs
    examined; ``count`` is the ``(E,) int64`` run length of every entry, ``where`` the ``(R,) int64``
    entries written.
    """
    max_run = (end - p) // stride
    run = np.ones(p.size, dtype=np.int64)
    # Headers (tag + length prefix, at most 8 bytes here) compared as one masked little-endian word.
    words = np.ndarray(shape=(buf.size - 7,), dtype="<u8", buffer=buf, strides=(1,))
    if (header == 2).all():  # the common case (tag + 1-byte length): compare 16-bit words, no mask
        words = np.ndarray(shape=(buf.size - 1,), dtype="<u2", buffer=buf, strides=(1,))
        header_mask = None
    elif (header == 1).all():  # fixed-size fields: the tag byte alone
        words = buf
        header_mask = None
    else:
        byte_masks = np.array([0] + [(1 << (8 * n)) - 1 for n in range(1, 9)], dtype=np.uint64)
        header_mask = byte_masks[header]
    want = words[p] if header_mask is None else words[p] & header_mask
    going = np.arange(p.size)
    width = 16
    last = words.size - 1
    while going.size:
        # Ragged: each run checks at most `width` more elements, never past its message's end.
        budget = np.minimum(max_run[going] - run[going], width)
        total = int(budget.sum())
        if total == 0:
            break
        first_of_row = np.cumsum(budget) - budget
        # Positions by a cumulative sum of steps: +stride within a row, a jump at each row's start.
        step = np.repeat(stride[going], budget)
        base = p[going] + stride[going] * run[going]
        rows = np.flatnonzero(budget)
        jump = base[rows].copy()
        jump[1:] -= base[rows[:-1]] + stride[going][rows[:-1]] * (budget[rows[:-1]] - 1)
        step[first_of_row[rows]] = jump
        at = np.minimum(np.cumsum(step), last)
        got = words[at] if header_mask is None else words[at] & np.repeat(header_mask[going], budget)
        match = got == np.repeat(want[going], budget)
        extra = budget.copy()
        miss = np.flatnonzero(~match)
        if miss.size:
            row_of_miss = np.searchsorted(first_of_row, miss, side="right") - 1
            first_miss = np.r_[True, row_of_miss[1:] != row_of_miss[:-1]]
            extra[row_of_miss[first_miss]] = miss[first_miss] - first_of_row[row_of_miss[first_miss]]
        run[going] += extra
        going = going[(extra == budget) & (run[going] < max_run[going])]
        width *= 2
    count[where] = run


def _assemble(pieces: list[tuple[AnyArray, ...]], bad: Int8Array, emitted: IntArray) -> Fields:
    """Fields from the per-iteration ``pieces`` of :func:`walk`, placed in message order.

    ``pieces`` hold columns of mixed dtype (message first, sequence number last); ``bad`` is the
    ``(M,) int8`` failure reason and ``emitted`` the ``(M,) int64`` entry count of each of the M messages.
    """
    if not pieces:
        empty = np.empty(0, dtype=np.int64)
        return Fields(empty, empty, empty, empty, empty, empty.astype(np.uint64), empty, empty, bad)
    columns = [np.concatenate(c) for c in zip(*pieces)]
    msg, seq = columns[0], columns[-1]
    # Pieces are iteration-major; place every entry at (its message's offset + its sequence number).
    offsets = np.cumsum(emitted) - emitted
    dest = offsets[msg] + seq
    out = []
    for column in columns[:-1]:
        placed = np.empty_like(column)
        placed[dest] = column
        out.append(placed)
    msg, num, wire, start, length, value, count, stride = out
    return Fields(msg, num, wire, start, length, value, count, stride, bad)


def walk_sequential(data: bytes, starts: IntArray, ends: IntArray) -> Fields:
    """The same result as :func:`walk`, one message after the other in plain Python.

    For the few large messages at the top of a batch (one ``Scenario`` has ~600 fields), where a
    lock-step iteration would cost more than it saves. Runs of identical headers (unpacked timestamps,
    equal-sized dynamic map states) become one entry.

    Args:
        data: the batch's bytes (no padding needed).
        starts: (M,) int64 first byte of each message.
        ends: (M,) int64 end (exclusive) of each message.

    Returns:
        The fields of all messages.
    """
    entries: list[int] = []  # flat: message, number, wire type, start, length, count per field
    values: list[int] = []  # kept apart: varint values may exceed int64
    add = entries.extend
    add_value = values.append
    bad = np.zeros(len(starts), dtype=np.int8)
    for m, (pos, end) in enumerate(zip(starts.tolist(), ends.tolist())):
        try:
            while pos < end:
                field_start = pos
                byte = data[pos]
                if byte < 0x80:
                    tag = byte
                    pos += 1
                else:
                    tag, pos = _varint_py(data, pos, end)
                wire = tag & 7
                value = 0
                if wire == WIRE_LEN:
                    byte = data[pos] if pos < end else 0x80
                    if byte < 0x80:
                        length = byte
                        pos += 1
                    elif pos + 1 < end and data[pos + 1] < 0x80:
                        length = (byte & 0x7F) | (data[pos + 1] << 7)
                        pos += 2
                    else:
                        length, pos = _varint_py(data, pos, end)
                elif wire == WIRE_FIXED64:
                    length = 8
                elif wire == WIRE_VARINT:
                    value, after = _varint_py(data, pos, end)
                    length = after - pos
                elif wire == WIRE_FIXED32:
                    length = 4
                else:
                    raise _Broken(_R_WIRETYPE)
                if tag >> 3 == 0:
                    raise _Broken(_R_FIELD0)
                if pos + length > end:
                    raise _Broken(_R_OVERRUN)
                count = 1
                after = pos + length
                if wire != WIRE_VARINT:
                    # A run: the same header again means the same field with the same size.
                    header = data[field_start:pos]
                    stride = after - field_start
                    size = pos - field_start
                    while after + stride <= end and data[after : after + size] == header:
                        after += stride
                        count += 1
                add((m, tag >> 3, wire, pos, length, count))
                add_value(value)
                pos = after
        except _Broken as broken:
            bad[m] = broken.reason
    table = np.array(entries, dtype=np.int64).reshape(-1, 6)
    e_msg, e_num, e_wire, e_start, e_length, e_count = (np.ascontiguousarray(table[:, j]) for j in range(6))
    # The stride of a run: its header (tag, length prefix) plus its value.
    header_size = _varint_size(e_num << 3) + np.where(e_wire == WIRE_LEN, _varint_size(e_length), 0)
    stride = np.where(e_count > 1, header_size + np.where(e_wire == WIRE_VARINT, 0, e_length), 0)
    return Fields(
        e_msg, e_num, e_wire, e_start, e_length, np.array(values, dtype=np.uint64), e_count, stride, bad
    )


def _varint_size(values: IntArray) -> IntArray:
    """Bytes, ``(N,) int64``, of the (minimal) varint encoding of non-negative ``(N,) int64`` ``values``."""
    size = np.ones(values.shape, dtype=np.int64)
    for shift in range(7, 64, 7):
        size += values >= (1 << shift)
    return size


class _Broken(Exception):
    def __init__(self, reason: int) -> None:
        self.reason = reason


def _varint_py(data: bytes, pos: int, end: int) -> tuple[int, int]:
    """One varint at ``pos`` (must end before ``end``): ``(value mod 2**64, position after it)``."""
    result = 0
    for shift in range(0, 70, 7):
        if pos >= end:
            raise _Broken(_R_OVERRUN)
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result & 0xFFFFFFFFFFFFFFFF, pos
    raise _Broken(_R_VARINT)


def repeated_fixed(buf: UInt8Array, fields: Fields, num: int, dtype: str) -> tuple[IntArray, AnyArray]:
    """A repeated fixed-width scalar field, packed or unpacked, of every walked message.

    Messages whose packed payload is not a multiple of the element size are marked bad.

    Args:
        buf: the batch's bytes (padded).
        fields: the walked messages.
        num: the field number.
        dtype: the element type (``"<f8"`` or ``"<f4"``).

    Returns:
        ``(message index (V,) int64, values (V,) of dtype)``, in message and field order.
    """
    width = np.dtype(dtype).itemsize
    wire_single = WIRE_FIXED64 if width == 8 else WIRE_FIXED32
    index = np.flatnonzero((fields.num == num) & ((fields.wire == wire_single) | (fields.wire == WIRE_LEN)))
    msg, start, length = fields.elements(index)
    packed = np.repeat(fields.wire[index] == WIRE_LEN, fields.count[index])
    per_element = np.where(packed, length // width, 1)
    uneven = packed & (length % width != 0)
    if uneven.any():
        fields.mark(msg[uneven], _R_PACKED)
    owner = np.repeat(np.arange(msg.size), per_element)
    first = np.cumsum(per_element) - per_element
    step = np.arange(owner.size, dtype=np.int64) - first[owner]
    return msg[owner], gather_fixed(buf, start[owner] + step * width, dtype)


def repeated_varint(buf: UInt8Array, fields: Fields, num: int) -> tuple[IntArray, UInt64Array]:
    """A repeated varint field, packed or unpacked, of every walked message.

    Args:
        buf: the batch's bytes (padded).
        fields: the walked messages.
        num: the field number.

    Returns:
        ``(message index (V,) int64, values (V,) uint64)``, in message and field order.
    """
    unpacked = fields.select(num, WIRE_VARINT)
    packed = fields.select(num, WIRE_LEN)
    if packed.size == 0:
        return fields.msg[unpacked], fields.value[unpacked]
    p_msg, p_start, p_length = fields.elements(packed)
    p_entry = np.repeat(packed, fields.count[packed])
    # Packed: every byte < 0x80 ends a varint; group the payload bytes into varints.
    owner = np.repeat(np.arange(p_msg.size), p_length)
    first = np.cumsum(p_length) - p_length
    raw = buf[p_start[owner] + (np.arange(owner.size, dtype=np.int64) - first[owner])]
    terminal = raw < 0x80
    last_byte = np.cumsum(p_length) - 1
    truncated = (p_length > 0) & ~terminal[np.maximum(last_byte, 0)] if raw.size else np.zeros(0, bool)
    if truncated.any():
        fields.mark(p_msg[truncated], _R_PACKED_VARINT)
        keep = ~np.repeat(truncated, p_length)
        raw, terminal, owner = raw[keep], terminal[keep], owner[keep]
    if raw.size:
        group_start = np.flatnonzero(np.r_[True, terminal[:-1]])
        within = index_within_groups(np.diff(np.r_[group_start, raw.size]))
        parts = (raw & 0x7F).astype(np.uint64) << (7 * np.minimum(within, 9)).astype(np.uint64)
        values = np.add.reduceat(parts, group_start)
        value_entry = p_entry[owner[group_start]]
        value_msg = p_msg[owner[group_start]]
    else:
        values = value_entry = value_msg = np.empty(0, dtype=np.int64)
    # Merge unpacked and packed values in field order (by entry index).
    entry = np.concatenate([unpacked, value_entry])
    msgs = np.concatenate([fields.msg[unpacked], value_msg])
    vals = np.concatenate([fields.value[unpacked], values.astype(np.uint64)])
    order = np.argsort(entry, kind="stable")
    return msgs[order], vals[order]
