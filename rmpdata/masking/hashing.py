"""Counter-based random numbers: every draw is a pure function of (seed, scenario, track, generator, counter).

Masking must give the same split regardless of sharding, worker count, order or machine, and must run
at memory speed. A numpy ``Generator`` per track would be deterministic but costs tens of microseconds
each; instead each track gets a 64-bit *key* (its ids hashed once, vectorised over the batch), and a
draw is ``mix64(key ^ mix64(stream + counter * GOLDEN))`` evaluated on whole ``(num_tracks, num_steps)``
arrays. ``mix64`` is the splitmix64 finaliser, a bijection on uint64 with full avalanche.

Strings are hashed with FNV-1a (64 bit) over their UTF-8 bytes, vectorised over the byte position,
then finalised with ``mix64``: a stable definition, independent of Python's hash randomisation and of
polars/pyarrow versions.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from rmpdata.arrays import FloatArray, UInt64Array

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_FNV_OFFSET = np.uint64(0xCBF29CE484222325)
_FNV_PRIME = np.uint64(0x100000001B3)
_SEED_SALT = np.uint64(0x6A09E667F3BCC908)
_TRACK_SALT = np.uint64(0xBB67AE8584CAA73B)

#: Counter offset of per-track draws (per-step draws use ``step * STEP_STRIDE + draw``).
TRACK_COUNTER_BASE = 1 << 40
STEP_STRIDE = 64


def mix64(z: UInt64Array) -> UInt64Array:
    """splitmix64 finaliser of a uint64 array (any shape); returns a new uint64 array of the same shape."""
    z = np.asarray(z, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = (z ^ (z >> np.uint64(30))) * _MIX_1
        z = (z ^ (z >> np.uint64(27))) * _MIX_2
    return z ^ (z >> np.uint64(31))


def hash_strings(values: pa.Array | pa.ChunkedArray | list[str]) -> UInt64Array:
    """Stable 64-bit hashes of strings (FNV-1a over UTF-8 bytes, finalised by ``mix64``).

    Args:
        values: (M,) strings without nulls.

    Returns:
        (M,) uint64.
    """
    if isinstance(values, list):
        values = pa.array(values, type=pa.string())
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if values.null_count:
        raise ValueError("cannot hash null strings")
    if pa.types.is_string(values.type):
        offset_type = np.int32
    elif pa.types.is_large_string(values.type):
        offset_type = np.int64
    else:
        values = values.cast(pa.string())
        offset_type = np.int32
    count = len(values)
    _, offsets_buf, data_buf = values.buffers()
    offsets = np.frombuffer(offsets_buf, dtype=offset_type)[values.offset : values.offset + count + 1]
    offsets = offsets.astype(np.int64)
    data = np.frombuffer(data_buf, dtype=np.uint8) if data_buf is not None else np.zeros(1, np.uint8)
    if data.size == 0:
        data = np.zeros(1, np.uint8)
    starts = offsets[:-1]
    lengths = offsets[1:] - starts
    h = np.full(count, _FNV_OFFSET, dtype=np.uint64)
    max_len = int(lengths.max()) if count else 0
    last = data.size - 1
    with np.errstate(over="ignore"):
        for j in range(max_len):  # loop over byte position, vectorised over every string
            active = lengths > j
            byte = data[np.minimum(starts + j, last)].astype(np.uint64)
            h = np.where(active, (h ^ byte) * _FNV_PRIME, h)
    return mix64(h ^ lengths.astype(np.uint64))


def seed_key(seed: int) -> np.uint64:
    """The 64-bit root key of a seed (0 <= seed < 2**63)."""
    if not 0 <= int(seed) < 2**63:
        raise ValueError(f"seed must be in [0, 2**63), got {seed}")
    return mix64(np.array([seed], dtype=np.uint64) ^ _SEED_SALT)[0]


def track_keys(seed: int, scenario_hashes: UInt64Array, track_hashes: UInt64Array) -> UInt64Array:
    """Per-track keys from the seed, the track's scenario id hash and its track id hash.

    Args:
        seed: the split's seed.
        scenario_hashes: (N,) uint64 ``hash_strings`` of each track's scenario id.
        track_hashes: (N,) uint64 ``hash_strings`` of each track id.

    Returns:
        (N,) uint64 keys.
    """
    root = seed_key(seed)
    scenario_key = mix64(scenario_hashes ^ root)
    return mix64(scenario_key ^ (track_hashes + _TRACK_SALT))


def stream_id(position: int, name: str) -> np.uint64:
    """The stream of the ``position``-th generator of a pipeline named ``name``.

    Two generators of the same kind in one pipeline draw independent numbers because the position is part
    of the stream.
    """
    return hash_strings([f"{position}:{name}"])[0]


def random_u64(keys: UInt64Array, stream: np.uint64, counters: UInt64Array) -> UInt64Array:
    """Raw 64-bit draws for every (track, counter) pair.

    Args:
        keys: (N,) uint64 track keys.
        stream: the generator's stream id.
        counters: (M,) uint64 counters (e.g. ``step * STEP_STRIDE + draw``).

    Returns:
        (N, M) uint64.
    """
    counters = np.asarray(counters, dtype=np.uint64)
    with np.errstate(over="ignore"):
        salt = mix64(stream + counters * GOLDEN)
    return mix64(keys[:, None] ^ salt[None, :])


def uniform(keys: UInt64Array, stream: np.uint64, counters: UInt64Array) -> FloatArray:
    """(N, M) float64 uniforms in [0, 1) with 53 random bits, from (N,) uint64 keys and (M,) uint64 counters.

    See :func:`random_u64`.
    """
    bits = random_u64(keys, stream, counters) >> np.uint64(11)
    return bits.astype(np.float64) * (1.0 / 9007199254740992.0)


def step_counters(num_steps: int, draw: int) -> UInt64Array:
    """(num_steps,) uint64 counters of per-step draw number ``draw`` (0 <= draw < STEP_STRIDE)."""
    return np.arange(num_steps, dtype=np.uint64) * np.uint64(STEP_STRIDE) + np.uint64(draw)


def track_counters(num_draws: int, first: int = 0) -> UInt64Array:
    """(num_draws,) uint64 counters of per-track draws ``first .. first + num_draws - 1``."""
    return np.arange(first, first + num_draws, dtype=np.uint64) + np.uint64(TRACK_COUNTER_BASE)


def standard_normal_pair(
    keys: UInt64Array, stream: np.uint64, num_steps: int, draw: int
) -> tuple[FloatArray, FloatArray]:
    """Two independent (N, num_steps) float64 standard normal arrays (unit variance) by Box-Muller.

    ``keys`` are the (N,) uint64 track keys.

    Both uniforms come from one 64-bit draw per step (per-step draw number ``draw``): its high and low
    32 bits. 32 bits are plenty here (the largest radius is 6.7 sigma) and it halves the hashing.
    """
    bits = random_u64(keys, stream, step_counters(num_steps, draw))
    scale = 1.0 / 4294967296.0
    high = (bits >> np.uint64(32)).astype(np.float64)
    low = (bits & np.uint64(0xFFFFFFFF)).astype(np.float64)
    radius = np.sqrt(-2.0 * np.log((high + 1.0) * scale))  # (high + 1) / 2**32 is in (0, 1]
    angle = (2.0 * np.pi * scale) * low
    return radius * np.cos(angle), radius * np.sin(angle)


def standard_normal(keys: UInt64Array, stream: np.uint64, num_steps: int, draw: int) -> FloatArray:
    """(N, num_steps) float64 standard normal draws from (N,) uint64 ``keys``, by two uniforms per step."""
    u1 = uniform(keys, stream, step_counters(num_steps, draw))
    u2 = uniform(keys, stream, step_counters(num_steps, draw + 1))
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)
