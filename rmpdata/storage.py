"""Where files live: a local path, or a URI on an object store (``s3://``, ``gs://``, ...), one small API.

Every stage reads and writes through :func:`as_path`: a local path (or a ``file://`` URI) becomes a plain
:class:`pathlib.Path`, so local behaviour is exactly the standard library's; any other URI that
``pyarrow.fs`` understands becomes an :class:`ObjectPath`, which offers the part of the ``pathlib`` API that
rmpdata uses (join, name, parent, exists, read, glob, unlink) over a ``pyarrow.fs.FileSystem``. The
module functions (:func:`open_output_stream`, :func:`replace`, :func:`rmtree`, ...) take either kind.

Object stores have no rename and no directories: :func:`replace` moves a temporary key to its final key
(a server-side copy, then a delete), so a final key only ever holds a whole file; a "directory" is a key
prefix, and :meth:`ObjectPath.mkdir` does nothing.

Credentials and endpoints come from the standard environment of the store's SDK (``AWS_ACCESS_KEY_ID``,
``AWS_PROFILE``, an instance role, ``AWS_ENDPOINT_URL`` for an S3-compatible server, ``GOOGLE_APPLICATION_
CREDENTIALS``, ...) or from the URI's query (``s3://bucket/key?endpoint_override=host:9000``): never from a
command-line secret.
"""

from __future__ import annotations

import fnmatch
import functools
import os
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qsl, unquote, urlsplit

import pyarrow as pa
import pyarrow.fs as pafs

from rmpdata.errors import RmpdataError

_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+://")


def is_uri(value: object) -> bool:
    """True for a string (not a :class:`Path`) that names a scheme: ``s3://...``, ``file:///...``."""
    return isinstance(value, str) and bool(_URI.match(value))


@functools.lru_cache(maxsize=32)
def _filesystem(root: str) -> pafs.FileSystem:
    """The filesystem of ``scheme://netloc?query`` (cached: S3 clients are costly to make)."""
    try:
        filesystem, _ = pafs.FileSystem.from_uri(root)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, OSError) as exc:
        raise RmpdataError(f"{root}: not a filesystem that pyarrow.fs can open: {exc}") from exc
    return filesystem


@dataclass(frozen=True)
class FileStat:
    """The one field of ``os.stat_result`` rmpdata reads."""

    st_size: int


class ObjectPath:
    """A file or "directory" (key prefix) on a ``pyarrow.fs`` filesystem, named by a URI.

    ``ObjectPath("s3://bucket/data/part.parquet")``: :attr:`filesystem` is the bucket's filesystem and
    :attr:`fs_path` the path on it (``bucket/data/part.parquet``). ``str()`` gives the URI back (with its
    query, so that a child of ``s3://b/x?endpoint_override=...`` reaches the same server).
    """

    __slots__ = ("_scheme", "_netloc", "_key", "_query")

    def __init__(self, uri: str) -> None:
        parts = urlsplit(uri)
        if not parts.scheme or not parts.netloc:
            raise RmpdataError(f"{uri}: not an object-store URI (expected scheme://bucket/key)")
        self._scheme = parts.scheme
        self._netloc = parts.netloc
        self._key = "/".join(p for p in unquote(parts.path).split("/") if p)
        self._query = parts.query

    @classmethod
    def _make(cls, scheme: str, netloc: str, key: str, query: str) -> ObjectPath:
        self = cls.__new__(cls)
        self._scheme, self._netloc, self._key, self._query = scheme, netloc, key, query
        return self

    # -- naming ------------------------------------------------------------------------------------------
    @property
    def filesystem(self) -> pafs.FileSystem:
        """The ``pyarrow.fs`` filesystem holding this path."""
        root = f"{self._scheme}://{self._netloc}" + (f"?{self._query}" if self._query else "")
        return _filesystem(root)

    @property
    def fs_path(self) -> str:
        """The path on :attr:`filesystem` (``bucket/key``)."""
        return f"{self._netloc}/{self._key}" if self._key else self._netloc

    @property
    def uri(self) -> str:
        """The URI without its query (what polars and people read)."""
        return f"{self._scheme}://{self.fs_path}"

    @property
    def query(self) -> dict[str, str]:
        """The URI's query options (e.g. ``endpoint_override``)."""
        return dict(parse_qsl(self._query))

    def __str__(self) -> str:
        return self.uri + (f"?{self._query}" if self._query else "")

    def __repr__(self) -> str:
        return f"ObjectPath({str(self)!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ObjectPath) and str(self) == str(other)

    def __hash__(self) -> int:
        return hash(str(self))

    def __lt__(self, other: ObjectPath) -> bool:
        return str(self) < str(other)

    def __truediv__(self, name: str | os.PathLike[str]) -> ObjectPath:
        extra = "/".join(p for p in str(name).split("/") if p)
        key = f"{self._key}/{extra}" if self._key else extra
        return ObjectPath._make(self._scheme, self._netloc, key.strip("/"), self._query)

    def joinpath(self, *names: str) -> ObjectPath:
        """This path with ``names`` appended, one key segment each."""
        path = self
        for name in names:
            path = path / name
        return path

    @property
    def name(self) -> str:
        """The last key segment (``""`` at a bucket's root)."""
        return self._key.rsplit("/", 1)[-1] if self._key else ""

    @property
    def stem(self) -> str:
        """The name without its last suffix."""
        name = self.name
        return name[: name.rfind(".")] if "." in name.lstrip(".") else name

    @property
    def suffix(self) -> str:
        """The name's last suffix (``.parquet``), or ``""``."""
        name = self.name
        return name[name.rfind(".") :] if "." in name.lstrip(".") else ""

    @property
    def parent(self) -> ObjectPath:
        """The prefix one segment up."""
        key = self._key.rsplit("/", 1)[0] if "/" in self._key else ""
        return ObjectPath._make(self._scheme, self._netloc, key, self._query)

    @property
    def parents(self) -> list[ObjectPath]:
        """Every prefix above this path, nearest first, down to the bucket's root."""
        out, path = [], self
        while path._key:
            path = path.parent
            out.append(path)
        return out

    def with_name(self, name: str) -> ObjectPath:
        """A sibling path: the same prefix, the last segment replaced by ``name``."""
        return self.parent / name

    def resolve(self) -> ObjectPath:
        """The path itself (a URI is already absolute)."""
        return self

    absolute = resolve

    def as_posix(self) -> str:
        """The URI as a string (a URI has only forward slashes)."""
        return str(self)

    # -- queries -----------------------------------------------------------------------------------------
    def _info(self) -> pafs.FileInfo:
        return self.filesystem.get_file_info(self.fs_path)

    def exists(self) -> bool:
        """Whether a file or a prefix exists at this path."""
        return self._info().type != pafs.FileType.NotFound

    def is_file(self) -> bool:
        """Whether a file (an object) exists at this key."""
        return self._info().type == pafs.FileType.File

    def is_dir(self) -> bool:
        """True when some key lies under this prefix (or a directory marker exists)."""
        return self._info().type == pafs.FileType.Directory

    def stat(self) -> FileStat:
        """The object's size (``FileNotFoundError`` when there is no file here)."""
        info = self._info()
        if info.type != pafs.FileType.File:
            raise FileNotFoundError(str(self))
        return FileStat(int(info.size))

    def _walk(self, recursive: bool) -> Iterator[tuple[ObjectPath, pafs.FileInfo]]:
        selector = pafs.FileSelector(self.fs_path, recursive=recursive, allow_not_found=True)
        prefix = self.fs_path.rstrip("/") + "/"
        for info in self.filesystem.get_file_info(selector):
            if info.path.startswith(prefix):
                yield self / info.path[len(prefix) :], info

    def iterdir(self) -> Iterator[ObjectPath]:
        """The files and prefixes directly under this prefix."""
        for path, _ in self._walk(recursive=False):
            yield path

    def glob(self, pattern: str) -> Iterator[ObjectPath]:
        """Files and prefixes directly under this one whose name matches ``pattern`` (no ``**``)."""
        for path, _ in self._walk(recursive=False):
            if fnmatch.fnmatchcase(path.name, pattern):
                yield path

    def rglob(self, pattern: str) -> Iterator[ObjectPath]:
        """Files anywhere under this prefix whose name matches ``pattern``."""
        for path, info in self._walk(recursive=True):
            if info.type == pafs.FileType.File and fnmatch.fnmatchcase(path.name, pattern):
                yield path

    # -- reading and writing ------------------------------------------------------------------------------
    def read_bytes(self) -> bytes:
        """The object's whole content (``FileNotFoundError`` naming the URI when absent)."""
        try:
            with self.filesystem.open_input_stream(self.fs_path) as stream:
                return stream.read()
        except FileNotFoundError:
            raise
        except OSError as exc:
            if not self.is_file():
                raise FileNotFoundError(f"{self}: no such object") from exc
            raise

    def read_text(self, encoding: str = "utf-8") -> str:
        """The object's content decoded as text."""
        return self.read_bytes().decode(encoding)

    def write_bytes(self, data: bytes | pa.Buffer) -> int:
        """Upload ``data`` in one stream (not atomic by itself: see :func:`replace`)."""
        with self.filesystem.open_output_stream(self.fs_path) as stream:
            stream.write(data)
        return len(data)

    def write_text(self, text: str, encoding: str = "utf-8") -> int:
        """Upload ``text`` encoded (not atomic by itself); returns the bytes written."""
        return self.write_bytes(text.encode(encoding))

    def unlink(self, missing_ok: bool = False) -> None:
        """Delete the object (``FileNotFoundError`` when absent, unless ``missing_ok``)."""
        try:
            self.filesystem.delete_file(self.fs_path)
        except FileNotFoundError:
            if not missing_ok:
                raise

    def mkdir(self, parents: bool = False, exist_ok: bool = False) -> None:
        """Nothing to do: an object store has no directories (a key's prefix exists once a key does)."""


#: What every storage function accepts and :func:`as_path` returns.
AnyPath = Path | ObjectPath


def as_path(value: str | os.PathLike[str] | AnyPath) -> AnyPath:
    """A local :class:`Path` for a path or ``file://`` URI, an :class:`ObjectPath` for any other URI."""
    if isinstance(value, (Path, ObjectPath)):
        return value
    text = os.fspath(value)
    if is_uri(text):
        parts = urlsplit(text)
        if parts.scheme == "file":
            return Path(unquote(parts.path))
        return ObjectPath(text)
    return Path(text)


def is_local(path: AnyPath) -> bool:
    """True for a path on this machine's filesystem."""
    return not isinstance(path, ObjectPath)


def open_input_stream(path: AnyPath) -> pa.NativeFile:
    """A sequential reader of a file (a context manager)."""
    if isinstance(path, ObjectPath):
        return path.filesystem.open_input_stream(path.fs_path)
    return pa.OSFile(str(path), "rb")


def open_output_stream(path: AnyPath) -> pa.NativeFile:
    """A writer of a new file (local directories are created); not atomic by itself (see :func:`replace`)."""
    if isinstance(path, ObjectPath):
        return path.filesystem.open_output_stream(path.fs_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return pa.OSFile(str(path), "wb")


def parquet_source(path: AnyPath) -> tuple[str, pafs.FileSystem | None]:
    """``(source, filesystem)`` for ``pyarrow.parquet`` readers (``filesystem`` is ``None`` locally)."""
    if isinstance(path, ObjectPath):
        return path.fs_path, path.filesystem
    return str(path), None


def replace(source: AnyPath, target: AnyPath) -> None:
    """Move ``source`` over ``target`` (both on the same filesystem): a rename locally, copy + delete remotely."""
    if isinstance(source, ObjectPath) and isinstance(target, ObjectPath):
        source.filesystem.move(source.fs_path, target.fs_path)
    elif isinstance(source, Path) and isinstance(target, Path):
        os.replace(source, target)
    else:
        raise ValueError(f"cannot move {source} to {target}: different filesystems")


def rmtree(path: AnyPath) -> None:
    """Delete a directory (or every key under a prefix) and everything below it; nothing if absent."""
    if isinstance(path, ObjectPath):
        try:
            path.filesystem.delete_dir(path.fs_path)
        except FileNotFoundError:
            pass
        return
    shutil.rmtree(path, ignore_errors=True)


def polars_source(path: AnyPath) -> tuple[str, dict[str, str] | None]:
    """``(source, storage_options)`` for ``polars.scan_parquet``: the URI, plus an endpoint from its query.

    polars reads credentials and ``AWS_ENDPOINT_URL`` from the environment itself; only an endpoint given
    in the URI's query (``?endpoint_override=``) must be passed on.
    """
    if not isinstance(path, ObjectPath):
        return str(path), None
    query = path.query
    options: dict[str, str] = {}
    if "endpoint_override" in query:
        endpoint = query["endpoint_override"]
        scheme = query.get("scheme", "https")
        if "://" not in endpoint:
            endpoint = f"{scheme}://{endpoint}"
        options["aws_endpoint_url"] = endpoint
        if endpoint.startswith("http://"):
            options["aws_allow_http"] = "true"
    elif os.environ.get("AWS_ENDPOINT_URL_S3", os.environ.get("AWS_ENDPOINT_URL", "")).startswith("http://"):
        options["aws_allow_http"] = "true"  # a local S3-compatible server (MinIO, moto) over plain HTTP
    return path.uri, options or None


def has_magic(text: str) -> bool:
    """True when ``text`` holds a glob wildcard (``*``, ``?``, ``[``)."""
    return any(char in text for char in "*?[")


def glob_uri(pattern: str) -> list[ObjectPath]:
    """Files on an object store whose URI matches ``pattern``, sorted.

    ``*`` and ``?`` never cross a ``/``; ``**/`` matches any number of folders. The listing starts at the
    longest prefix without a wildcard (the bucket name may not hold one).
    """
    path = ObjectPath(pattern)
    key = path._key
    if not has_magic(key):
        return [path] if path.is_file() else []
    first = min(i for i, char in enumerate(key) if char in "*?[")
    root = ObjectPath._make(path._scheme, path._netloc, key[: max(key.rfind("/", 0, first), 0)], path._query)
    pieces = re.split(r"(\*\*/?|\*|\?|\[[^\]]*\])", key)
    expression = re.compile("^" + "".join(_glob_piece(piece) for piece in pieces) + "$")
    return sorted(
        p
        for p, info in root._walk(recursive=True)
        if info.type == pafs.FileType.File and expression.match(p._key)
    )


def _glob_piece(piece: str) -> str:
    if piece.startswith("**"):
        return "(?:.*/)?" if piece.endswith("/") else ".*"
    if piece == "*":
        return "[^/]*"
    if piece == "?":
        return "[^/]"
    if piece.startswith("[") and piece.endswith("]") and len(piece) > 2:
        return "[" + ("^" + piece[2:-1] if piece[1] == "!" else piece[1:-1]) + "]"
    return re.escape(piece)


class local_copy:  # noqa: N801  (used as a context manager, like open())
    """A local file with the contents of ``path``: the path itself when local, else a temporary download.

    For readers that need a seekable local file (TFRecord framing, CSV): an object is streamed to a
    temporary file in bounded chunks (memory holds one chunk, not the object), removed on exit.
    """

    def __init__(self, path: AnyPath | str | os.PathLike[str], chunk_bytes: int = 8 << 20) -> None:
        self.source = as_path(path)
        self.chunk_bytes = chunk_bytes
        self._tmp: Path | None = None

    def __enter__(self) -> Path:
        if isinstance(self.source, Path):
            return self.source
        import tempfile

        handle, name = tempfile.mkstemp(prefix=".rmpdata-", suffix="-" + self.source.name)
        self._tmp = Path(name)
        try:
            with os.fdopen(handle, "wb") as out, open_input_stream(self.source) as stream:
                while chunk := stream.read(self.chunk_bytes):
                    out.write(chunk)
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise
        return self._tmp

    def __exit__(self, *exc: object) -> None:
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None
