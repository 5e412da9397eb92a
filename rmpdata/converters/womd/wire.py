"""Vectorised protobuf wire-format primitives: walk many messages at once, decode small messages in bulk.

Protobuf's wire format is a sequence of fields ``tag varint (field_number << 3 | wire_type)`` followed by a
varint (type 0), 8 bytes (type 1), a varint length and that many bytes (type 2) or 4 bytes (type 5).
Walking a message is a sequential chain, but a batch of scenarios holds hundreds of thousands of small
messages, so the chain is walked for *all messages in lock step*: one numpy iteration reads the next field
of every message at once. Two tricks keep the number of iterations small:

- runs: a repeated field whose consecutive elements have the same header (tag and length prefix) has a
  fixed stride, so one iteration consumes the whole run (91 object states of a track, the points of a
  polyline, unpacked timestamps) after checking the header bytes at every stride;
- layout templates (:func:`decode_fixed`): for small fixed-layout messages (``ObjectState``, ``MapPoint``)
  all messages of one byte length that share the layout of a first example (checked byte by byte at its
  tag, length and varint positions) are decoded with one gather per field, no walking at all.

Everything else (absent fields, any field order, unknown fields, packed or unpacked repeated scalars,
multi-byte varints) goes through the general lock-step walk, which is exact. A malformed message is
marked bad with a reason code (``REASONS``) instead of raising, so the caller can name the scenario.

About 750 lines, one concept: the vectorised protobuf wire-format walker (varints, tags, length-delimited
fields, packed arrays) and its encoder, which the decoder and the native writer share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rmpdata.geometry import index_within_groups, offsets_from_counts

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


def read_varints(buf: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Varints starting at ``pos`` (int64, (N,)) in ``buf`` (uint8, padded by :data:`PAD`).

    Returns ``(values uint64 (N,), byte lengths int64 (N,))``; length 0 marks a varint of more than 10 bytes.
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


def gather_fixed(buf: np.ndarray, pos: np.ndarray, dtype: str) -> np.ndarray:
    """Little-endian fixed-width values (``"<f8"``, ``"<f4"``, ...) at byte positions ``pos`` (N,)."""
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

    msg: np.ndarray
    num: np.ndarray
    wire: np.ndarray
    start: np.ndarray
    length: np.ndarray
    value: np.ndarray
    count: np.ndarray
    stride: np.ndarray
    bad: np.ndarray

    def select(self, num: int, wire: int | None = None) -> np.ndarray:
        """Indices of the entries with number ``num`` (and wire type ``wire``), in message order."""
        mask = self.num == num
        if wire is not None:
            mask &= self.wire == wire
        return np.flatnonzero(mask)

    def last(self, num: int, wire: int, num_messages: int) -> np.ndarray:
        """(M,) entry index of the last field ``num`` of each message (proto "last one wins"), -1 where absent.

        The value itself starts at :meth:`last_start` of that entry.
        """
        index = self.select(num, wire)
        out = np.full(num_messages, -1, dtype=np.int64)
        if index.size:
            msg = self.msg[index]
            keep = np.r_[msg[1:] != msg[:-1], True]
            out[msg[keep]] = index[keep]
        return out

    def last_start(self, index: np.ndarray) -> np.ndarray:
        """Start of the last element of the runs ``index``."""
        return self.start[index] + (self.count[index] - 1) * self.stride[index]

    def elements(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The runs ``index`` expanded to single fields: ``(msg, start, length)`` each (E,), in order."""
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

    def check_wire(self, expected: dict[int, tuple[int, ...]]) -> None:
        """Mark messages bad where a known field number carries an unexpected wire type."""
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

    def mark(self, messages: np.ndarray, reason: int) -> None:
        """Give ``messages`` the reason code ``reason`` unless they already have one."""
        messages = messages[self.bad[messages] == 0]
        self.bad[messages] = reason


_FIXED_SIZE = np.array([0, 8, 0, 0, 0, 4, 0, 0], dtype=np.int64)
_WIRE_OK = np.array([True, True, True, False, False, True, False, False])


def walk(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> Fields:
    """Split every message ``buf[starts[i]:ends[i]]`` into its fields, all messages in lock step.

    ``buf`` is uint8 with :data:`PAD` zero bytes after the data; ``starts``/``ends`` are int64 (M,).
    Malformed messages get a reason code in ``Fields.bad`` and contribute the fields read before the fault.
    """
    starts = np.asarray(starts, dtype=np.int64)
    ends = np.asarray(ends, dtype=np.int64)
    num_messages = starts.size
    bad = np.zeros(num_messages, dtype=np.int8)
    emitted = np.zeros(num_messages, dtype=np.int64)
    pos = starts.copy()
    active = np.flatnonzero(pos < ends)
    pieces: list[tuple[np.ndarray, ...]] = []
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


def _reason(wire, num, tag_len, varint_len, field_end, end) -> np.ndarray:
    """Reason codes (see REASONS) for fields found broken."""
    reason = np.full(wire.size, _R_OVERRUN, dtype=np.int8)
    reason[field_end > end] = _R_OVERRUN
    reason[num == 0] = _R_FIELD0
    reason[~_WIRE_OK[wire]] = _R_WIRETYPE
    reason[((wire == WIRE_VARINT) | (wire == WIRE_LEN)) & (varint_len == 0)] = _R_VARINT
    reason[tag_len == 0] = _R_VARINT
    return reason


def _extend_runs(
    buf: np.ndarray,
    p: np.ndarray,
    stride: np.ndarray,
    header: np.ndarray,
    end: np.ndarray,
    count: np.ndarray,
    where: np.ndarray,
) -> None:
    """Set ``count[where]`` to the length of the run of identical headers starting at ``p``.

    Checks the header bytes at strides ``k = 1..K`` with K doubling for the runs still going, so the
    work is proportional to the run lengths found.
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


def _assemble(pieces: list[tuple[np.ndarray, ...]], bad: np.ndarray, emitted: np.ndarray) -> Fields:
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
    return Fields(*out, bad)


def walk_sequential(data: bytes, starts: np.ndarray, ends: np.ndarray) -> Fields:
    """The same result as :func:`walk`, one message after the other in plain Python.

    For the few large messages at the top of a batch (one ``Scenario`` has ~600 fields), where a
    lock-step iteration would cost more than it saves. ``data`` is the batch's bytes (no padding needed).
    Runs of identical headers (unpacked timestamps, equal-sized dynamic map states) become one entry.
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
    msg, num, wire, start, length, count = (np.ascontiguousarray(table[:, j]) for j in range(6))
    # The stride of a run: its header (tag, length prefix) plus its value.
    header_size = _varint_size(num << 3) + np.where(wire == WIRE_LEN, _varint_size(length), 0)
    stride = np.where(count > 1, header_size + np.where(wire == WIRE_VARINT, 0, length), 0)
    return Fields(msg, num, wire, start, length, np.array(values, dtype=np.uint64), count, stride, bad)


def _varint_size(values: np.ndarray) -> np.ndarray:
    """Bytes of the (minimal) varint encoding of non-negative ``values``."""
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


def repeated_fixed(buf: np.ndarray, fields: Fields, num: int, dtype: str) -> tuple[np.ndarray, np.ndarray]:
    """A repeated fixed-width scalar field, packed or unpacked: ``(message index (V,), values (V,))``.

    Messages whose packed payload is not a multiple of the element size are marked bad.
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


def repeated_varint(buf: np.ndarray, fields: Fields, num: int) -> tuple[np.ndarray, np.ndarray]:
    """A repeated varint field, packed or unpacked: ``(message index (V,), values uint64 (V,))``."""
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


@dataclass(frozen=True)
class FixedField:
    """One scalar field of a small fixed-layout message: name, number and type."""

    name: str
    number: int
    kind: str  # "double", "float", "varint" (bool/int/enum) or "message" (a sub-message: its byte range)

    @property
    def wire(self) -> int:
        return {"double": WIRE_FIXED64, "float": WIRE_FIXED32, "varint": WIRE_VARINT, "message": WIRE_LEN}[
            self.kind
        ]


def _layout(message: bytes) -> list[tuple[int, int, int, bytes, int, int]] | None:
    """Field layout of one message: ``(num, wire, header offset, header bytes, value offset, value size)``."""
    out = []
    pos = 0
    size = len(message)

    def varint(at: int) -> tuple[int, int]:
        result = shift = 0
        for i in range(10):
            if at + i >= size:
                return -1, 0
            byte = message[at + i]
            result |= (byte & 0x7F) << shift
            shift += 7
            if byte < 0x80:
                return result, i + 1
        return -1, 0

    while pos < size:
        tag, n = varint(pos)
        if n == 0:
            return None
        num, wire = tag >> 3, tag & 7
        vpos = pos + n
        if wire == WIRE_VARINT:
            _, m = varint(vpos)
            if m == 0:
                return None
            hdr_end, vsize = vpos, m
        elif wire == WIRE_FIXED64:
            hdr_end, vsize = vpos, 8
        elif wire == WIRE_FIXED32:
            hdr_end, vsize = vpos, 4
        elif wire == WIRE_LEN:
            length, m = varint(vpos)
            if m == 0:
                return None
            hdr_end, vsize = vpos + m, length
        else:
            return None
        if num == 0 or hdr_end + vsize > size:
            return None
        out.append((num, wire, pos, bytes(message[pos:hdr_end]), hdr_end, vsize))
        pos = hdr_end + vsize
    return out


def _layout_mask(layout: list[tuple[int, int, int, bytes, int, int]], size: int) -> np.ndarray:
    """Per byte of a message of ``size`` bytes: the bits that define its layout (uint8 (size,)).

    Tag and length-prefix bytes count fully; of a varint value only the continuation bits count; fixed
    values and payloads not at all. Two messages of one size with equal masked bytes parse alike.
    """
    mask = np.zeros(size, dtype=np.uint8)
    for _num, wire, hoff, hbytes, voff, vsize in layout:
        mask[hoff : hoff + len(hbytes)] = 0xFF
        if wire == WIRE_VARINT:
            mask[voff : voff + vsize] = 0x80
    return mask


def gather_blocks(buf: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    """The ``size`` bytes at each of ``starts`` (M,) as a contiguous (M, size) uint8 matrix.

    One gather of ``size``-byte records (numpy copies each as a unit), several times cheaper than one
    gather per field.
    """
    records = np.ndarray(
        shape=(buf.size - size + 1,), dtype=np.dtype((np.void, size)), buffer=buf, strides=(1,)
    )
    return records[starts].view(np.uint8).reshape(starts.size, size)


def _column(block: np.ndarray, offset: int, dtype: str) -> np.ndarray:
    """The little-endian ``dtype`` values at byte ``offset`` of every row of ``block`` (M, size)."""
    rows, size = block.shape
    return np.ndarray(shape=(rows,), dtype=dtype, buffer=block, offset=offset, strides=(size,))


def decode_fixed(
    buf: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    spec: tuple[FixedField, ...],
    *,
    max_layouts: int = 8,
    min_share: float = 0.02,
    max_size: int = 96,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    """Decode many small messages of scalar fields into columns.

    The common message sizes (each at least ``min_share`` of the messages) get a layout template from
    their first message. All messages are gathered once as rows of a byte matrix as wide as the largest
    template; a message whose layout bytes (tags, length prefixes, varint continuation bits) equal its
    size's template is decoded by reading columns of that matrix. The rest goes through the exact
    lock-step :func:`walk`.

    Returns ``(values, present, bad)``: per field name a (M,) array (float64 / float32 / uint64, 0 where
    absent) and a (M,) presence mask; ``bad`` (M,) reason codes. Unknown fields are skipped; for a field
    repeated inside one message the last value wins, as in protobuf.
    """
    starts = np.asarray(starts, dtype=np.int64)
    ends = np.asarray(ends, dtype=np.int64)
    count = starts.size
    dtypes = {"double": np.float64, "float": np.float32, "varint": np.uint64, "message": np.int64}
    values = {f.name: np.zeros(count, dtype=dtypes[f.kind]) for f in spec}
    # A sub-message field's value is its payload's start in ``buf``; its length goes to "<name>.length".
    values.update({f"{f.name}.length": np.zeros(count, dtype=np.int64) for f in spec if f.kind == "message"})
    present = {f.name: np.zeros(count, dtype=bool) for f in spec}
    bad = np.zeros(count, dtype=np.int8)
    by_num = {f.number: f for f in spec}
    sizes = ends - starts
    leftover = np.ones(count, dtype=bool)
    templates = []
    if count:
        # Templates from a sample: the common sizes show in any few thousand messages.
        step = max(1, count // 4096)
        sample = sizes[::step]
        histogram = np.bincount(np.minimum(sample, max_size + 1))
        histogram[max_size + 1 :] = 0
        for size in np.argsort(-histogram, kind="stable")[:max_layouts]:
            size = int(size)
            if histogram[size] < max(1, min_share * sample.size):
                break
            first = int(starts[::step][np.argmax(sample == size)])
            example = buf[first : first + size].copy()
            layout = _layout(example.tobytes())
            if layout is None or any(n in by_num and w != by_num[n].wire for n, w, *_ in layout):
                continue  # malformed or wrong wire types: the exact path marks these bad
            templates.append((size, example, layout))
    if templates:
        width = max(size for size, _, _ in templates)
        checks = []
        for size, example, layout in templates:
            mask = _layout_mask(layout, size)
            offsets = np.flatnonzero(mask)
            fields = [(by_num[num], voff, vsize) for num, _w, _h, _hb, voff, vsize in layout if num in by_num]
            checks.append((size, offsets, mask[offsets], example[offsets] & mask[offsets], fields))
        # Row chunks keep the byte matrix in cache while its columns are read (~1 MB per chunk).
        chunk = max(1024, (1 << 20) // width)
        for a in range(0, count, chunk):
            b = min(count, a + chunk)
            if starts[b - 1] + width <= buf.size:  # starts ascend: only the last chunk can reach the end
                in_range = None
                block = gather_blocks(buf, starts[a:b], width)
            else:
                in_range = starts[a:b] + width <= buf.size
                block = gather_blocks(buf, np.where(in_range, starts[a:b], 0), width)
            for size, offsets, bits, want, fields in checks:
                match = sizes[a:b] == size
                if in_range is not None:
                    match &= in_range
                match &= ((block[:, offsets] & bits) == want).all(axis=1)
                everything = bool(match.all())
                for field, voff, vsize in fields:
                    if field.kind == "varint":
                        got = _column(block, voff, "u1").astype(np.uint64)
                        if vsize > 1:
                            got &= np.uint64(0x7F)
                            for j in range(1, vsize):
                                byte = _column(block, voff + j, "u1").astype(np.uint64) & np.uint64(0x7F)
                                got |= byte << np.uint64(7 * j)
                    elif field.kind == "message":
                        got = starts[a:b] + voff
                        values[f"{field.name}.length"][a:b][match] = vsize
                    else:
                        got = _column(block, voff, "<f8" if field.kind == "double" else "<f4")
                    if everything:
                        values[field.name][a:b] = got
                        present[field.name][a:b] = True
                    else:
                        np.copyto(values[field.name][a:b], got, where=match)
                        present[field.name][a:b] |= match
                leftover[a:b] &= ~match
                if everything:
                    break
    rest = np.flatnonzero(leftover)
    if rest.size:
        fields = walk(buf, starts[rest], ends[rest])
        fields.check_wire({f.number: (f.wire,) for f in spec})
        bad[rest] = fields.bad
        for field in spec:
            index = fields.last(field.number, field.wire, rest.size)
            has = index >= 0
            if field.kind == "varint":
                got = fields.value[index[has]]
            elif field.kind == "message":
                got = fields.last_start(index[has])
                values[f"{field.name}.length"][rest[has]] = fields.length[index[has]]
            else:
                got = gather_fixed(
                    buf, fields.last_start(index[has]), "<f8" if field.kind == "double" else "<f4"
                )
            values[field.name][rest[has]] = got
            present[field.name][rest[has]] = True
    return values, present, bad


def encode_repeated(
    container_field: int,
    fields: list[tuple[int, str, np.ndarray, np.ndarray]],
) -> tuple[bytes, np.ndarray]:
    """Encode M small messages of scalar fields as M entries of repeated field ``container_field``.

    ``fields`` is ``[(number, kind, values (M,), present (M,) bool)]`` with kind ``"double"``, ``"float"``
    or ``"bool"``; fields are written in the given order, absent ones left out (proto2 presence).
    Returns ``(bytes, offsets (M+1,))``: entry i is ``bytes[offsets[i]:offsets[i+1]]`` (tag, length,
    payload), so the entries of consecutive messages can be merged into their parent in one call.
    """
    sizes = {"double": 9, "float": 5, "bool": 2}
    present = (
        np.stack([np.asarray(p, dtype=bool) for _, _, _, p in fields], axis=1)
        if fields
        else np.zeros((0, 0), bool)
    )
    field_size = np.array([sizes[kind] for _, kind, _, _ in fields], dtype=np.int64)
    used = present * field_size[None, :]
    within = np.cumsum(used, axis=1) - used
    payload = used.sum(axis=1)
    if (payload >= 128).any():
        raise ValueError("encode_repeated: messages of 128 bytes or more are not supported")
    entry = payload + 2
    offsets = offsets_from_counts(entry)
    out = np.zeros(int(offsets[-1]), dtype=np.uint8)
    out[offsets[:-1]] = (container_field << 3) | WIRE_LEN
    out[offsets[:-1] + 1] = payload.astype(np.uint8)
    for j, (number, kind, values, _p) in enumerate(fields):
        rows = np.flatnonzero(present[:, j])
        at = offsets[:-1][rows] + 2 + within[rows, j]
        if kind == "double":
            out[at] = (number << 3) | WIRE_FIXED64
            raw = np.ascontiguousarray(np.asarray(values, dtype="<f8")[rows]).view(np.uint8).reshape(-1, 8)
        elif kind == "float":
            out[at] = (number << 3) | WIRE_FIXED32
            raw = np.ascontiguousarray(np.asarray(values, dtype="<f4")[rows]).view(np.uint8).reshape(-1, 4)
        else:
            out[at] = (number << 3) | WIRE_VARINT
            raw = np.asarray(values, dtype=bool)[rows].astype(np.uint8).reshape(-1, 1)
        out[(at + 1)[:, None] + np.arange(raw.shape[1])] = raw
    return out.tobytes(), offsets
