"""TFRecord files without TensorFlow: streaming reader and writer with both masked CRC-32C checks.

A record on disk is ``uint64 length (LE)``, ``uint32 masked_crc32c(length bytes)``, ``data[length]``,
``uint32 masked_crc32c(data)``. The CRC is CRC-32C (Castagnoli) from the ``crc32c`` package (C code, with
hardware instructions where the CPU has them); the mask is ``((crc >> 15) | (crc << 17)) + 0xA282EAD8``.

Reading streams one record at a time (memory is bounded by the largest record). Every problem raises
:class:`rmpdata.errors.InputError` naming the file, the record index, the byte offset of the record's
start and the reason.
"""

from __future__ import annotations

import glob
import os
import stat
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import crc32c as _crc32c
import numpy as np

from rmpdata.errors import InputError, RmpdataError
from rmpdata.storage import AnyPath, ObjectPath, as_path, glob_uri, has_magic, is_uri, local_copy

_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")
_MASK_DELTA = 0xA282EAD8
#: A length above this is certainly a corrupt header (a WOMD scenario is ~1 MB); refuse to allocate it.
MAX_RECORD_BYTES = 1 << 31


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """TFRecord's masked CRC-32C of ``data`` (uint32)."""
    crc = _crc32c.crc32c(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


@dataclass(frozen=True)
class Record:
    """One TFRecord record: its payload, index in the file and byte offset of its header."""

    data: bytes
    index: int
    offset: int


def _read_exact(stream: BinaryIO, size: int) -> bytes:
    chunks = []
    remaining = size
    while remaining:
        chunk = stream.read(remaining)
        if not chunk:
            break
        chunks.append(chunk)
        remaining -= len(chunk)
    return chunks[0] if len(chunks) == 1 else b"".join(chunks)


def _record_at(stream: BinaryIO, position: int, file_size: int | None) -> bool:
    """Whether a whole valid record (header CRC, length within the file, data CRC) starts at ``position``."""
    stream.seek(position)
    header = _read_exact(stream, _HEADER.size)
    if len(header) < _HEADER.size:
        return False
    length, length_crc = _HEADER.unpack(header)
    if masked_crc32c(header[:8]) != length_crc or length > MAX_RECORD_BYTES:
        return False
    if file_size is not None and position + _HEADER.size + length + _FOOTER.size > file_size:
        return False
    data = _read_exact(stream, length)
    footer = _read_exact(stream, _FOOTER.size)
    if len(data) < length or len(footer) < _FOOTER.size:
        return False
    return masked_crc32c(data) == _FOOTER.unpack(footer)[0]


def _find_next_record(stream: BinaryIO, start: int, file_size: int | None) -> int | None:
    """Byte offset of the next whole valid record at or after ``start`` (``None``: none before the end).

    Used to resynchronise after any damage (a corrupt length, a payload whose CRC fails, a length that
    runs past the end of the file): the claimed length of a damaged record is not trusted, bytes are
    scanned instead. A candidate must have a valid header CRC *and* a valid data CRC, so a false match
    inside a payload needs two 32-bit coincidences.
    """
    block = 1 << 20
    position = start
    while True:
        stream.seek(position)
        buffer = stream.read(block + _HEADER.size)
        if len(buffer) < _HEADER.size:
            return None
        view = np.frombuffer(buffer, dtype=np.uint8)
        count = len(buffer) - _HEADER.size + 1
        # A plausible length < 2**31 has its 4 high bytes zero: a cheap vectorised pre-filter.
        high = view[4 : 4 + count] | view[5 : 5 + count] | view[6 : 6 + count] | view[7 : 7 + count]
        for candidate in np.flatnonzero((high == 0) & (view[3 : 3 + count] < 0x80)):
            header = buffer[candidate : candidate + _HEADER.size]
            _, length_crc = _HEADER.unpack(header)
            if masked_crc32c(header[:8]) == length_crc and _record_at(
                stream, position + int(candidate), file_size
            ):
                return position + int(candidate)
        if len(buffer) < block + _HEADER.size:
            return None
        position += count


def read_records(
    path: str | os.PathLike[str] | AnyPath,
    *,
    verify_crc: bool = True,
    errors: list[InputError] | None = None,
) -> Iterator[Record]:
    """Yield the records of one TFRecord file in order, checking both CRCs unless told not to.

    A truncated header, length or payload, a length CRC mismatch or a data CRC mismatch raises
    ``InputError(file=..., record=i, offset=byte offset of record i)``. With an ``errors`` list the
    error is appended there instead and reading goes on at the next whole valid record found by
    scanning the bytes after the damaged record's header (its claimed length is not trusted): so exactly
    the damaged records are lost, each listed. Record indices after a resync count the records found.
    """
    name = str(path)
    try:
        # An object-store input (s3://, gs://) is streamed to a local temporary file first: the reader
        # seeks (resync after a corrupt length), and ranged requests per record would be slow.
        # The copy is unlinked when the ``with`` ends; the open handle keeps reading it (POSIX).
        with local_copy(path) as local:
            stream = open(local, "rb", buffering=1 << 20)
    except (OSError, RmpdataError) as exc:
        # Not a damaged record but an unreadable file: raised even with an ``errors`` list.
        raise InputError(
            f"cannot open the file: {getattr(exc, 'strerror', None) or exc}", file=name
        ) from None
    with stream:
        try:
            yield from _read_stream(stream, name, verify_crc, errors)
        except OSError as exc:
            raise InputError(f"cannot read the file: {exc.strerror or exc}", file=name) from None


def _read_stream(
    stream: BinaryIO, name: str, verify_crc: bool, errors: list[InputError] | None
) -> Iterator[Record]:
    """The records of an open file (see :func:`read_records`)."""
    info = os.fstat(stream.fileno())
    # A regular file's size bounds every read, so a corrupt length never allocates more than is there.
    file_size = info.st_size if stat.S_ISREG(info.st_mode) else None
    index = 0
    offset = 0
    while True:
        stream.seek(offset)
        header = _read_exact(stream, _HEADER.size)
        if not header:
            return
        problem = None
        truncated = False  # the file ends inside this record (unless a valid record follows after all)
        data = b""
        length = 0
        if len(header) < _HEADER.size:
            problem = f"truncated record header ({len(header)} of {_HEADER.size} bytes; file cut short?)"
            truncated = True
        else:
            length, length_crc = _HEADER.unpack(header)
            computed = masked_crc32c(header[:8])
            if verify_crc and computed != length_crc:
                problem = (
                    f"length CRC mismatch (stored {length_crc:#010x}, computed {computed:#010x}); "
                    "the length field is corrupt"
                )
            elif length > MAX_RECORD_BYTES:
                problem = f"record length {length} is implausible"
        available = None if file_size is None else max(file_size - offset - _HEADER.size, 0)
        if problem is None and available is not None and length + _FOOTER.size > available:
            problem = (
                f"truncated record: expected {length + _FOOTER.size} bytes after the header, "
                f"found {available} (file cut short?)"
            )
            truncated = True
        elif problem is None:
            data = _read_exact(stream, length)
            footer = _read_exact(stream, _FOOTER.size)
            if len(data) < length or len(footer) < _FOOTER.size:
                found = len(data) + len(footer)
                truncated = True
                problem = (
                    f"truncated record: expected {length + _FOOTER.size} bytes after the header, "
                    f"found {found} (file cut short?)"
                )
            elif verify_crc:
                (data_crc,) = _FOOTER.unpack(footer)
                computed = masked_crc32c(data)
                if computed != data_crc:
                    problem = (
                        f"data CRC mismatch (stored {data_crc:#010x}, computed {computed:#010x}); "
                        "the record's payload is corrupt"
                    )
        if problem is None:
            yield Record(data, index, offset)
            index += 1
            offset += _HEADER.size + length + _FOOTER.size
            continue
        if errors is None:
            raise InputError(problem, file=name, record=index, offset=offset)
        # Resynchronise on the next whole valid record after this header: a damaged record's length is
        # not trusted (a payload that lost or gained bytes, or a length that runs past the end).
        next_offset = (
            None if file_size is None and truncated else _find_next_record(stream, offset + 1, file_size)
        )
        if truncated and next_offset is not None:
            problem = (
                f"record length {length} runs past the end of the file, but a valid record follows at byte "
                f"offset {next_offset}: the length field is corrupt"
            )
        errors.append(InputError(problem, file=name, record=index, offset=offset))
        if next_offset is None:
            return
        offset = next_offset
        index += 1


def encode_record(data: bytes) -> bytes:
    """One framed TFRecord record (header, data, footer) for ``data``."""
    length = struct.pack("<Q", len(data))
    return length + struct.pack("<I", masked_crc32c(length)) + data + struct.pack("<I", masked_crc32c(data))


def write_records(path: str | os.PathLike[str], records: Iterable[bytes]) -> int:
    """Write ``records`` to a TFRecord file atomically (temporary name, fsync, rename); returns the count."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    count = 0
    try:
        with open(tmp, "wb") as stream:
            for data in records:
                stream.write(encode_record(bytes(data)))
                count += 1
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return count


def expand_inputs(inputs: Iterable[str | os.PathLike[str]], *, pattern: str = "*.tfrecord*") -> list[AnyPath]:
    """Files named by ``inputs``: files as given, globs expanded, directories searched recursively.

    Directories contribute files whose name matches ``pattern`` (WOMD shards are named like
    ``training.tfrecord-00000-of-01000``). The result is sorted and free of duplicates. An input that
    matches nothing raises ``InputError``. Inputs may be object-store URIs (``gs://bucket/training/``,
    ``s3://bucket/training.tfrecord-*``).
    """
    found: set[AnyPath] = set()
    for item in inputs:
        text = str(item)
        if is_uri(text) and isinstance(as_path(text), ObjectPath):
            found.update(_expand_uri(text, pattern))
            continue
        path = Path(text)
        if path.is_file():
            found.add(path)
        elif path.is_dir():
            matches = [p for p in path.rglob(pattern) if p.is_file() and not p.name.startswith(".")]
            if not matches:
                raise InputError(f"directory has no files matching {pattern!r}", file=text)
            found.update(matches)
        elif glob.has_magic(text):
            matches = [Path(p) for p in glob.glob(text, recursive=True) if Path(p).is_file()]
            if not matches:
                raise InputError("glob matches no files", file=text)
            found.update(matches)
        else:
            raise InputError("no such file or directory", file=text)
    return sorted(found, key=lambda p: str(p))


def _expand_uri(text: str, pattern: str) -> list[ObjectPath]:
    """The files an object-store input names (see :func:`expand_inputs`)."""
    path = ObjectPath(text)
    try:
        if has_magic(path.uri):
            matches = glob_uri(text)
            if not matches:
                raise InputError("glob matches no files", file=text)
            return list(matches)
        if path.is_file():
            return [path]
        if path.is_dir():
            matches = [p for p in path.rglob(pattern) if not p.name.startswith(".")]
            if not matches:
                raise InputError(f"directory has no files matching {pattern!r}", file=text)
            return list(matches)
    except (OSError, RmpdataError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"cannot list the input: {exc}", file=text) from None
    raise InputError("no such file or directory", file=text)


def iter_records(
    paths: Iterable[str | os.PathLike[str]], *, verify_crc: bool = True
) -> Iterator[tuple[AnyPath, Record]]:
    """Records of many files/globs/directories in sorted file order, as ``(file, record)`` pairs."""
    for path in expand_inputs(paths):
        for record in read_records(path, verify_crc=verify_crc):
            yield path, record
