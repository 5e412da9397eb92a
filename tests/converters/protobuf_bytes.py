"""Hand-built protobuf wire bytes for the decoder tests (independent of the encoder under test)."""

from __future__ import annotations


def varint(value: int) -> bytes:
    """``value`` as a base-128 varint; negative values as their 64-bit two's complement (ten bytes)."""
    out = bytearray()
    value &= (1 << 64) - 1
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def field(number: int, wire: int, payload: bytes) -> bytes:
    """A field: its tag (``number``, wire type ``wire``) followed by ``payload`` as given."""
    return varint((number << 3) | wire) + payload


def len_field(number: int, payload: bytes) -> bytes:
    """A length-delimited field (wire type 2) holding ``payload``."""
    return field(number, 2, varint(len(payload)) + payload)
