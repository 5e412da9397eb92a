"""Small fixed-layout protobuf messages in bulk: decode them by layout templates, encode them in one pass.

``ObjectState`` and ``MapPoint`` messages (~7.5k and ~20k per scenario) nearly all share a few byte
layouts. :func:`decode_fixed` takes a template from a first example of each common message size (its tag,
length and varint-continuation bytes), checks every message of that size against it byte by byte, and
reads each field of the matching ones with one gather; the rest goes through the exact lock-step
:func:`rmpdata.converters.womd.wire.walk`. :func:`encode_repeated` is the inverse for the native writer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rmpdata.arrays import AnyArray, BoolArray, Int8Array, IntArray, UInt8Array
from rmpdata.converters.womd.wire import (
    WIRE_FIXED32,
    WIRE_FIXED64,
    WIRE_LEN,
    WIRE_VARINT,
    gather_fixed,
    walk,
)
from rmpdata.geometry import offsets_from_counts


@dataclass(frozen=True)
class FixedField:
    """One scalar field of a small fixed-layout message: name, number and type."""

    name: str
    number: int
    kind: str  # "double", "float", "varint" (bool/int/enum) or "message" (a sub-message: its byte range)

    @property
    def wire(self) -> int:
        """The wire type the field has on the wire (``WIRE_FIXED64``, ``WIRE_FIXED32``, ``WIRE_VARINT``, ``WIRE_LEN``)."""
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


def _layout_mask(layout: list[tuple[int, int, int, bytes, int, int]], size: int) -> UInt8Array:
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


def gather_blocks(buf: UInt8Array, starts: IntArray, size: int) -> UInt8Array:
    """The ``size`` bytes at each of ``starts`` as a contiguous matrix.

    One gather of ``size``-byte records (numpy copies each as a unit), several times cheaper than one
    gather per field.

    Args:
        buf: the batch's bytes (at least ``size`` bytes after every start).
        starts: (M,) int64 byte positions.
        size: bytes per row.

    Returns:
        (M, size) uint8.
    """
    records = np.ndarray(
        shape=(buf.size - size + 1,), dtype=np.dtype((np.void, size)), buffer=buf, strides=(1,)
    )
    return records[starts].view(np.uint8).reshape(starts.size, size)


def _column(block: UInt8Array, offset: int, dtype: str) -> AnyArray:
    """The little-endian ``dtype`` values at byte ``offset`` of every row of ``block`` (M, size)."""
    rows, size = block.shape
    return np.ndarray(shape=(rows,), dtype=dtype, buffer=block, offset=offset, strides=(size,))


def decode_fixed(
    buf: UInt8Array,
    starts: IntArray,
    ends: IntArray,
    spec: tuple[FixedField, ...],
    *,
    max_layouts: int = 8,
    min_share: float = 0.02,
    max_size: int = 96,
) -> tuple[dict[str, AnyArray], dict[str, BoolArray], Int8Array]:
    """Decode many small messages of scalar fields into columns.

    The common message sizes (each at least ``min_share`` of the messages) get a layout template from
    their first message. All messages are gathered once as rows of a byte matrix as wide as the largest
    template; a message whose layout bytes (tags, length prefixes, varint continuation bits) equal its
    size's template is decoded by reading columns of that matrix. The rest goes through the exact
    lock-step :func:`~rmpdata.converters.womd.wire.walk`. Unknown fields are skipped; for a field
    repeated inside one message the last value wins, as in protobuf.

    Args:
        buf: the batch's bytes, padded by :data:`~rmpdata.converters.womd.wire.PAD`.
        starts: (M,) int64 first byte of each message.
        ends: (M,) int64 end (exclusive) of each message.
        spec: the fields to read (others are skipped).
        max_layouts: at most this many templates (the most common sizes).
        min_share: a size gets a template when at least this share of the messages has it.
        max_size: messages larger than this many bytes get no template.

    Returns:
        ``(values, present, bad)``: per field name a (M,) array (float64 / float32 / uint64, 0 where
        absent; a sub-message field gives its payload's start, and its length under ``"<name>.length"``),
        per field name a (M,) presence mask, and (M,) int8 reason codes (0 = well formed).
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
                    got: AnyArray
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
        walked = walk(buf, starts[rest], ends[rest])
        walked.check_wire({f.number: (f.wire,) for f in spec})
        bad[rest] = walked.bad
        for field in spec:
            index = walked.last(field.number, field.wire, rest.size)
            has = index >= 0
            if field.kind == "varint":
                got = walked.value[index[has]]
            elif field.kind == "message":
                got = walked.last_start(index[has])
                values[f"{field.name}.length"][rest[has]] = walked.length[index[has]]
            else:
                got = gather_fixed(
                    buf, walked.last_start(index[has]), "<f8" if field.kind == "double" else "<f4"
                )
            values[field.name][rest[has]] = got
            present[field.name][rest[has]] = True
    return values, present, bad


def encode_repeated(
    container_field: int,
    fields: list[tuple[int, str, AnyArray, BoolArray]],
) -> tuple[bytes, IntArray]:
    """Encode M small messages of scalar fields as M entries of repeated field ``container_field``.

    Args:
        container_field: the field number of the repeated field in the parent message.
        fields: ``[(number, kind, values (M,), present (M,) bool)]`` with kind ``"double"``, ``"float"``
            or ``"bool"``; written in the given order, absent ones left out (proto2 presence).

    Returns:
        ``(bytes, offsets (M+1,) int64)``: entry i is ``bytes[offsets[i]:offsets[i+1]]`` (tag, length,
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
