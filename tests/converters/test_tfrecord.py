"""TFRecord framing: CRCs, streaming, inputs expansion, errors naming file/record/offset, resync."""

from __future__ import annotations

import struct

import pytest
from sample_data import sample_path

from rmpdata.converters.womd import tfrecord
from rmpdata.errors import InputError

RECORDS = [b"first record", b"", b"x" * 1000, bytes(range(256))]


def _write(tmp_path, records=RECORDS, name="data.tfrecord"):
    path = tmp_path / name
    tfrecord.write_records(path, records)
    return path


def test_masked_crc_known_value():
    # TFRecord's masked CRC-32C of the 8-byte little-endian length 0 (a fixed point everyone agrees on).
    crc = tfrecord.masked_crc32c(struct.pack("<Q", 0))
    raw = 0x8C28B28A  # crc32c of eight zero bytes
    assert crc == (((raw >> 15) | (raw << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def test_round_trip_and_offsets(tmp_path):
    path = _write(tmp_path)
    got = list(tfrecord.read_records(path))
    assert [r.data for r in got] == RECORDS
    assert [r.index for r in got] == [0, 1, 2, 3]
    offsets = [0]
    for data in RECORDS[:-1]:
        offsets.append(offsets[-1] + 16 + len(data))
    assert [r.offset for r in got] == offsets
    assert path.stat().st_size == sum(16 + len(d) for d in RECORDS)


def test_real_sample_crcs_valid(shared_data):
    path = sample_path(shared_data, "womd/motion_data_one_scenario.tfrecord")
    records = list(tfrecord.read_records(path, verify_crc=True))
    assert len(records) == 1
    assert len(records[0].data) == 952963 - 16


def _corrupt(path, position, xor=0x01):
    data = bytearray(path.read_bytes())
    data[position] ^= xor
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("where", "reason"),
    [
        (0, "length CRC mismatch"),
        (9, "length CRC mismatch"),
        (14, "data CRC mismatch"),
        (-1, "data CRC mismatch"),
    ],
)
def test_corruption_names_file_record_offset(tmp_path, where, reason):
    path = _write(tmp_path, [b"a" * 10, b"b" * 20])
    second = 16 + 10
    _corrupt(path, second + where if where >= 0 else path.stat().st_size - 1)
    with pytest.raises(InputError) as info:
        list(tfrecord.read_records(path))
    err = info.value
    assert reason in err.reason
    assert err.file == str(path) and err.record == 1 and err.offset == second
    assert str(path) in str(err) and "record 1" in str(err) and f"byte offset {second}" in str(err)


def test_truncated_file(tmp_path):
    path = _write(tmp_path, [b"a" * 10, b"b" * 20])
    data = path.read_bytes()
    for cut in (len(data) - 1, 26 + 5, 26 + 12 + 3):
        path.write_bytes(data[:cut])
        with pytest.raises(InputError, match="truncated") as info:
            list(tfrecord.read_records(path))
        assert info.value.record == 1 and info.value.offset == 26


def test_verify_crc_off_accepts_bad_data_crc(tmp_path):
    path = _write(tmp_path, [b"abc"])
    _corrupt(path, path.stat().st_size - 1)
    assert [r.data for r in tfrecord.read_records(path, verify_crc=False)] == [b"abc"]


def test_error_list_skips_only_damaged_records(tmp_path):
    records = [bytes([65 + i]) * (50 + i) for i in range(5)]
    path = _write(tmp_path, records)
    offsets = [r.offset for r in tfrecord.read_records(path)]
    _corrupt(path, offsets[1] + 2)  # length field of record 1 -> resync needed
    _corrupt(path, offsets[3] + 20)  # payload of record 3
    errors: list[InputError] = []
    got = list(tfrecord.read_records(path, errors=errors))
    assert [r.data for r in got] == [records[0], records[2], records[4]]
    assert [(e.record, e.offset) for e in errors] == [(1, offsets[1]), (3, offsets[3])]
    assert "length CRC" in errors[0].reason and "data CRC" in errors[1].reason


def test_error_list_truncated_tail(tmp_path):
    path = _write(tmp_path, [b"a" * 10, b"b" * 20])
    path.write_bytes(path.read_bytes()[:-3])
    errors: list[InputError] = []
    assert [r.data for r in tfrecord.read_records(path, errors=errors)] == [b"a" * 10]
    assert len(errors) == 1 and "truncated" in errors[0].reason


def test_expand_inputs(tmp_path):
    (tmp_path / "d" / "sub").mkdir(parents=True)
    a = _write(tmp_path / "d", name="training.tfrecord-00000-of-00002")
    b = _write(tmp_path / "d" / "sub", name="training.tfrecord-00001-of-00002")
    (tmp_path / "d" / "notes.txt").write_text("not a record file")
    single = _write(tmp_path, name="x.bin")
    assert tfrecord.expand_inputs([tmp_path / "d"]) == sorted([a, b], key=str)
    assert tfrecord.expand_inputs([str(tmp_path / "d" / "*.tfrecord*"), single, a]) == sorted([a, single])
    with pytest.raises(InputError, match="no such file"):
        tfrecord.expand_inputs([tmp_path / "missing.tfrecord"])
    with pytest.raises(InputError, match="glob matches no files"):
        tfrecord.expand_inputs([str(tmp_path / "*.nothing")])
    pairs = list(tfrecord.iter_records([tmp_path / "d"]))
    assert [p for p, _ in pairs] == [b] * 4 + [a] * 4  # "d/sub/..." sorts before "d/training..."


def test_writer_is_atomic(tmp_path):
    path = tmp_path / "out.tfrecord"

    def records():
        yield b"ok"
        raise RuntimeError("producer failed")

    with pytest.raises(RuntimeError):
        tfrecord.write_records(path, records())
    assert not path.exists() and list(tmp_path.iterdir()) == []


def test_unreadable_file_is_an_input_error_naming_it(tmp_path):
    for path in (tmp_path / "missing.tfrecord", tmp_path):  # absent, and a directory
        for errors in (None, []):
            with pytest.raises(InputError, match="cannot open the file") as info:
                list(tfrecord.read_records(path, errors=errors))
            assert info.value.file == str(path) and str(path) in str(info.value)


def test_a_corrupt_length_never_reads_past_the_end_of_the_file(tmp_path):
    import tracemalloc

    path = _write(tmp_path, [b"a" * 10, b"b" * 20])
    data = bytearray(path.read_bytes())
    data[26:34] = struct.pack("<Q", 1 << 30)  # record 1 claims 1 GiB (length CRC not checked below)
    path.write_bytes(bytes(data))
    tracemalloc.start()
    try:
        errors: list[InputError] = []
        got = list(tfrecord.read_records(path, verify_crc=False, errors=errors))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert [r.data for r in got] == [b"a" * 10]
    assert len(errors) == 1 and errors[0].record == 1 and errors[0].offset == 26
    assert "truncated record" in errors[0].reason and f"found {20 + 4}" in errors[0].reason
    assert peak < 16 << 20  # the claimed gigabyte was never allocated (1 MiB is the read buffer)


def test_a_payload_that_lost_bytes_costs_only_its_own_record(tmp_path):
    # The length is intact (its CRC holds) but the payload lost 5 bytes, so the claimed length runs into
    # the next record: jumping by it would land inside record 2 and lose it. Exactly record 1 is lost.
    records = [bytes([65 + i]) * (40 + i) for i in range(4)]
    path = _write(tmp_path, records)
    offsets = [r.offset for r in tfrecord.read_records(path)]
    data = bytearray(path.read_bytes())
    del data[offsets[1] + 12 + 3 : offsets[1] + 12 + 8]
    path.write_bytes(bytes(data))
    errors: list[InputError] = []
    got = list(tfrecord.read_records(path, errors=errors))
    assert [r.data for r in got] == [records[0], records[2], records[3]]
    assert [(e.record, e.offset) for e in errors] == [(1, offsets[1])] and "data CRC" in errors[0].reason


def test_a_valid_length_past_the_end_of_the_file_loses_only_its_record_and_lists_it(tmp_path):
    records = [bytes([65 + i]) * (40 + i) for i in range(4)]
    path = _write(tmp_path, records)
    offsets = [r.offset for r in tfrecord.read_records(path)]
    data = bytearray(path.read_bytes())
    length = struct.pack("<Q", 10_000)  # longer than the whole file, with a valid length CRC
    data[offsets[1] : offsets[1] + 12] = length + struct.pack("<I", tfrecord.masked_crc32c(length))
    path.write_bytes(bytes(data))
    errors: list[InputError] = []
    got = list(tfrecord.read_records(path, errors=errors))
    assert [r.data for r in got] == [records[0], records[2], records[3]]
    assert [(e.record, e.offset) for e in errors] == [(1, offsets[1])]
    assert "runs past the end of the file" in errors[0].reason and str(offsets[2]) in errors[0].reason
    with pytest.raises(InputError, match="truncated record"):  # without an errors list it still fails
        list(tfrecord.read_records(path))
