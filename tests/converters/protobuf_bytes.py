"""Hand-built protobuf inputs for the WOMD decoder tests: wire bytes (independent of the encoder under test)
and the tracks of the small hand-made scenarios."""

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


def add_test_track(scenario, track_id: int, kind: int, num_steps: int) -> None:
    """Append a track whose states are simple functions of the step (a pedestrian misses step 1).

    Valid states: x = step + 0.5, y = -step, z = 2, size 4 x 2 x 1.5, heading 0.25 step, velocity (1, -1).
    """
    track = scenario.tracks.add(id=track_id, object_type=kind)
    for i in range(num_steps):
        if i == 1 and kind == 2:
            track.states.add(center_z=1.5, valid=False)
        else:
            track.states.add(
                center_x=i + 0.5,
                center_y=-i,
                center_z=2.0,
                length=4.0,
                width=2.0,
                height=1.5,
                heading=0.25 * i,
                velocity_x=1.0,
                velocity_y=-1.0,
                valid=True,
            )
