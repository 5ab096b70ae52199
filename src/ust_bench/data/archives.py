"""Raw sources inside archives (``.zip``, ``.tar``, ``.tar.gz``/``.tgz``, ``.tar.xz``/``.txz``, ``.tar.bz2``/``.tbz2``),
read as bytes without extracting anything to disk.

A *source* is what a dataset reader reads: a :class:`~pathlib.Path` on disk, or an :class:`ArchiveMember`. A member
prints (and errors name it) as ``archive!member``, e.g. ``forecasting_3k.tar.gz!forecasting_3k/1.csv``, and has the
``name``/``stem``/``suffix`` of a path, so the readers' naming and split rules work on both unchanged. This module
knows archive formats only; which members are raw files is each reader's pattern (:func:`~ust_bench.data.files.
discover_files`), and what is in them is the reader's business.

How members are opened, by archive kind:

- **zip** and **plain tar** have random access: a zip's central directory, a tar's member offsets (one header scan,
  cached per archive). Each process keeps its own handle, keyed by pid: a forked worker must never share a file
  offset with its parent (plain tar reads use ``os.pread`` and so share no offset at all).
- **compressed tar** is one compressed stream with no index: reaching a member means decompressing everything
  before it. Each process keeps a forward-only cursor per archive (a restart only when asked for an earlier
  member), and :func:`prefetch` reads the members a conversion needs in one pass, in the parent, attaching their
  bytes (``ArchiveMember.data``) so that pool workers need not open the archive at all. The listing itself (the
  cache key needs every member's size) is one more decompression pass: about 1.6 s for the 54 MB
  ``forecasting_3k.tar.gz`` (261 MB of CSVs) on this machine's 2.0 GHz Xeon.

Member order is the sorted order of their names (:func:`source_key`), never the archive's physical order: the same
raw files give the same samples whether they are read from a directory or from any archive of it.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import lzma
import os
import tarfile
import zipfile
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path, PurePosixPath
from typing import IO, Any, Final

from ust_bench.errors import InputError

#: Archive name suffixes (lower case) and their kind: "zip", "tar" (random access) or "tar-stream" (compressed tar).
ARCHIVE_SUFFIXES: Final[dict[str, str]] = {
    ".zip": "zip",
    ".tar": "tar",
    ".tar.gz": "tar-stream",
    ".tgz": "tar-stream",
    ".tar.xz": "tar-stream",
    ".txz": "tar-stream",
    ".tar.bz2": "tar-stream",
    ".tbz2": "tar-stream",
}
#: Separator between an archive's path and a member's name in a source's label.
SEP: Final[str] = "!"
#: Bytes of members :func:`prefetch` may hold that a compressed tar stores before the one asked for (an archive whose
#: physical order is not name order); beyond it the stream restarts instead, so memory stays bounded.
PREFETCH_BUDGET: Final[int] = 256 << 20
#: What reading a damaged archive raises (a FileNotFoundError, an OSError, is told apart where it means "no such
#: file"; an InputError, a ValueError, is a reader's own and passes through).
_ARCHIVE_ERRORS: Final[tuple[type[BaseException], ...]] = (
    zipfile.BadZipFile,
    tarfile.TarError,
    zlib.error,
    lzma.LZMAError,
    EOFError,
    ValueError,  # bz2 and truncated-stream errors
    OSError,  # a damaged zip's offsets: seeking before the start of the file
    RuntimeError,  # a damaged zip's flags: "encrypted, password required", or an unknown compression method
    OverflowError,  # a damaged header's sizes or offsets beyond what a seek takes
)


def _reason(exc: BaseException) -> str:
    """What a library's exception says, without Python's decorations (``[Errno 22] ...``)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return " ".join(str(exc).split()) or type(exc).__name__


def _member_error(src: ArchiveMember, exc: BaseException) -> InputError:
    """A damaged member or archive while reading ``src``: the reader's own error passes through unchanged."""
    if isinstance(exc, InputError):
        return exc
    return InputError(src, None, None, f"cannot read the archive member: {_reason(exc)}")


def archive_suffix(path: str | os.PathLike[str]) -> str | None:
    """The archive suffix the name ends with (any case), e.g. ``".tar.gz"``, or None."""
    name = os.fspath(path).lower()
    return next((suffix for suffix in ARCHIVE_SUFFIXES if name.endswith(suffix)), None)


def archive_kind(path: str | os.PathLike[str]) -> str | None:
    """``"zip"``, ``"tar"``, ``"tar-stream"`` (a compressed tar) or None, by the name's suffix (any case)."""
    suffix = archive_suffix(path)
    return ARCHIVE_SUFFIXES[suffix] if suffix else None


@dataclass(frozen=True)
class ArchiveMember:
    """One regular file inside an archive.

    Equality, hashing and order are by (archive, member) only.

    Attributes:
        archive: the archive file, as given.
        member: the member's name inside it (POSIX separators), e.g. ``"forecasting_3k/1.csv"``.
        size: bytes of the member, uncompressed.
        data: the member's bytes when already read (:func:`prefetch`), else None; travels with the member to a
            pool worker.
    """

    archive: Path
    member: str
    size: int = field(default=0, compare=False)
    data: bytes | None = field(default=None, compare=False, repr=False)

    @property
    def name(self) -> str:
        """The member's base name, e.g. ``"1.csv"``."""
        return PurePosixPath(self.member).name

    @property
    def stem(self) -> str:
        return PurePosixPath(self.member).stem

    @property
    def suffix(self) -> str:
        return PurePosixPath(self.member).suffix

    @property
    def folder(self) -> str:
        """The member's folder inside the archive (``""`` at the top level)."""
        parent = str(PurePosixPath(self.member).parent)
        return "" if parent == "." else parent

    def __str__(self) -> str:
        return f"{self.archive}{SEP}{self.member}"


#: What a reader reads: a file on disk or an archive member.
Source = Path | ArchiveMember


def as_source(obj: str | os.PathLike[str] | ArchiveMember) -> Source:
    """``obj`` as a source: a member unchanged, anything else as a Path."""
    return obj if isinstance(obj, ArchiveMember) else Path(obj)


def source_key(src: Source) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The sort key of sources: path parts (as ``Path`` orders them), then the member's name parts.

    A directory's files and the same files in an archive of it sort alike, and files and members can be mixed.
    """
    if isinstance(src, ArchiveMember):
        return Path(src.archive).parts, PurePosixPath(src.member).parts
    return Path(src).parts, ()


def sort_sources(sources: Iterable[Source]) -> list[Source]:
    """Sources in :func:`source_key` order."""
    return sorted(sources, key=source_key)


def identity(src: Source, dirs: dict[Path, Path] | None = None) -> dict[str, Any]:
    """What the cache key and the manifest record of a source: path, size and a digest of its content; for a member
    the archive's resolved path with the member's name, the member's size, and the archive's size and digest.

    The content, not the mtime, so that the same files copied or mounted again (a new mtime) keep their prepared
    data and their results' data identity; the digest is computed once per file version in a process
    (:func:`content_digest`). ``dirs`` caches resolved folders across the calls of one listing (a prepare stats
    thousands of files in a few folders); a file that is itself a link is always resolved whole.
    """
    if isinstance(src, ArchiveMember):
        archive = Path(src.archive).resolve()
        st = archive.stat()
        return {
            "path": f"{archive}{SEP}{src.member}",
            "size": src.size,
            "sha256": content_digest(str(archive), st.st_size, st.st_mtime_ns),
            "archive_size": st.st_size,
        }
    path = Path(src)
    st = path.stat()
    if dirs is None or path.is_symlink() or path.name in ("", ".", ".."):
        resolved = path.resolve()
    else:
        if path.parent not in dirs:
            dirs[path.parent] = path.parent.resolve()
        resolved = dirs[path.parent] / path.name
    return {
        "path": str(resolved),
        "size": st.st_size,
        "sha256": content_digest(str(resolved), st.st_size, st.st_mtime_ns),
    }


@lru_cache(maxsize=65536)
def content_digest(path: str, size: int, mtime_ns: int) -> str:
    """The first 16 hex digits of the SHA-256 of a file's bytes, memoised per (path, size, mtime): an archive of
    thousands of members is read once, and a rewritten file is read again."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------------------------------------------
# Listing


@dataclass(frozen=True)
class _Listing:
    """An archive's regular files in physical order, with where each one is: a plain tar's data offset, a
    compressed tar's entry ordinal (its position among all entries, as ``TarFile.next`` returns them)."""

    members: tuple[ArchiveMember, ...]
    where: dict[str, int]
    by_name: dict[str, ArchiveMember]


def _unreadable(archive: Path, exc: BaseException) -> InputError:
    return InputError(archive, None, None, f"not a readable {archive_suffix(archive) or ''} archive: {_reason(exc)}")


@lru_cache(maxsize=8)
def _list(archive: str, size: int, mtime_ns: int) -> _Listing:
    """The listing of ``archive`` (cached by its identity: a changed archive is listed again)."""
    path = Path(archive)
    kind = archive_kind(path)
    members: list[ArchiveMember] = []
    where: dict[str, int] = {}
    try:
        if kind == "zip":
            with zipfile.ZipFile(path) as zf:
                for i, info in enumerate(zf.infolist()):
                    if not info.is_dir():
                        members.append(ArchiveMember(path, info.filename, info.file_size))
                        where[info.filename] = i
        else:
            with tarfile.open(path, "r:" if kind == "tar" else "r|*") as tf:
                ordinal = 0
                while (ti := tf.next()) is not None:
                    tf.members.clear()  # a stream keeps every header otherwise (~0.5 kB each)
                    if ti.isreg():
                        members.append(ArchiveMember(path, ti.name, ti.size))
                        where[ti.name] = ti.offset_data if kind == "tar" else ordinal
                    ordinal += 1
    except FileNotFoundError:
        raise InputError(path, None, None, "no such file") from None
    except _ARCHIVE_ERRORS as exc:
        raise _unreadable(path, exc) from None
    by_name = {m.member: m for m in members}  # a tar may hold a name twice: the later entry wins, as on extraction
    if len(by_name) < len(members):
        members = [m for m in members if by_name[m.member] is m]
    return _Listing(tuple(members), where, by_name)


def _listing(archive: Path) -> _Listing:
    try:
        st = Path(archive).stat()
    except FileNotFoundError:
        raise InputError(archive, None, None, "no such file") from None
    return _list(str(archive), st.st_size, st.st_mtime_ns)


def list_members(archive: str | os.PathLike[str]) -> list[ArchiveMember]:
    """The regular files of an archive, in :func:`source_key` order.

    Raises:
        InputError: no such file, or not a readable archive of its kind.
    """
    return sort_sources(_listing(Path(archive)).members)


def member(archive: str | os.PathLike[str], name: str) -> ArchiveMember | None:
    """The member ``name`` of ``archive`` (with its size), or None when the archive has no such regular file."""
    return _listing(Path(archive)).by_name.get(name)


def sibling(src: ArchiveMember, name: str) -> ArchiveMember | None:
    """The member called ``name`` in ``src``'s folder of the same archive, or None."""
    head, sep, _ = src.member.rpartition("/")  # by string: a name stored as "./dir/x" keeps its spelling
    return member(src.archive, f"{head}{sep}{name}")


def source_from_label(label: str) -> Source:
    """The source a label names: ``archive!member`` (when the part before a ``!`` is an archive file), else a Path."""
    for i in (i for i, ch in enumerate(label) if ch == SEP):
        head = label[:i]
        if archive_kind(head) and Path(head).is_file():
            found = member(head, label[i + 1 :])
            if found is not None:
                return found
    return Path(label)


# ----------------------------------------------------------------------------------------------------------------
# Opening


class _Slice(io.RawIOBase):
    """A read-only window ``[offset, offset + size)`` of a file descriptor, read with ``os.pread`` (no shared file
    offset, so forked processes cannot disturb each other)."""

    def __init__(self, fd: int, offset: int, size: int) -> None:
        super().__init__()
        self._fd, self._pos, self._end = fd, offset, offset + size

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        n = min(len(buffer), self._end - self._pos)
        if n <= 0:
            return 0
        data = os.pread(self._fd, n, self._pos)
        buffer[: len(data)] = data
        self._pos += len(data)
        return len(data)


class _TarCursor:
    """A forward-only reader of one compressed tar: asking for a later entry decompresses on from the current
    position; asking for an earlier one restarts the stream."""

    def __init__(self, archive: Path) -> None:
        self.archive = archive
        self._tf: tarfile.TarFile | None = None
        self.position = -1  # ordinal of the current entry (-1: before the first)
        self._current: tarfile.TarInfo | None = None

    def close(self) -> None:
        if self._tf is not None:
            self._tf.close()
        self._tf, self.position, self._current = None, -1, None

    def seek(self, ordinal: int) -> tarfile.TarInfo:
        """Move to entry ``ordinal`` (restarting the stream if it is not ahead) and return its header."""
        if self._tf is None or ordinal <= self.position:
            self.close()
            self._tf = tarfile.open(self.archive, "r|*")
        while self.position < ordinal:
            ti = self._tf.next()
            self._tf.members.clear()  # a stream keeps every header otherwise
            if ti is None:
                raise InputError(self.archive, None, None, f"the archive ends before entry {ordinal}")
            self.position += 1
            self._current = ti
        assert self._current is not None
        return self._current

    def current(self) -> IO[bytes]:
        """A file object of the current entry's bytes (valid until the cursor moves)."""
        assert self._tf is not None and self._current is not None
        fh = self._tf.extractfile(self._current)
        if fh is None:
            raise InputError(self.archive, None, None, f"entry {self._current.name} is not a regular file")
        return fh


#: Per-process open archives, keyed by (pid, archive, its size and mtime: a rewritten archive is opened afresh): a
#: ZipFile, a plain tar's fd, or a compressed tar's cursor.
_HANDLES: dict[tuple[int, str, int, int], Any] = {}


def _handle(src: ArchiveMember, kind: str) -> Any:
    st = Path(src.archive).stat()
    key = (os.getpid(), str(src.archive), st.st_size, st.st_mtime_ns)
    h = _HANDLES.get(key)
    if h is None:
        if kind == "zip":
            h = zipfile.ZipFile(src.archive)
        elif kind == "tar":
            h = os.open(src.archive, os.O_RDONLY)
        else:
            h = _TarCursor(Path(src.archive))
        _HANDLES[key] = h
    return h


@contextlib.contextmanager
def open_source(src: Source) -> Iterator[IO[bytes]]:
    """A binary file object of a source's bytes, streamed where the archive allows it.

    Raises:
        InputError: a missing file, a member the archive does not hold, or a damaged archive or member (named
            ``archive!member``).
    """
    if not isinstance(src, ArchiveMember):
        path = Path(src)
        if not path.is_file():
            raise InputError(path, None, None, "no such file" if not path.exists() else "not a file")
        with path.open("rb") as fh:
            yield fh
        return
    if src.data is not None:
        yield io.BytesIO(src.data)
        return
    kind = archive_kind(src.archive)
    if kind is None:
        raise InputError(src.archive, None, None, "not an archive (by its name)")
    where = _listing(Path(src.archive)).where.get(src.member)
    if where is None:
        raise InputError(src, None, None, "no such member in the archive")
    try:
        h = _handle(src, kind)
        if kind == "zip":
            fh: IO[bytes] = h.open(src.member)
        elif kind == "tar":
            size = _listing(Path(src.archive)).by_name[src.member].size
            fh = io.BufferedReader(_Slice(h, where, size), buffer_size=1 << 20)
        else:
            h.seek(where)
            fh = h.current()
        with fh:
            yield fh
    except _ARCHIVE_ERRORS as exc:  # InputError too: a ValueError, passed through as it is
        raise _member_error(src, exc) from None


def read_bytes(src: Source) -> bytes:
    """All bytes of a source (a member's attached ``data`` if it has them)."""
    if isinstance(src, ArchiveMember) and src.data is not None:
        return src.data
    if not isinstance(src, ArchiveMember):
        path = Path(src)
        try:
            return path.read_bytes()
        except FileNotFoundError:
            raise InputError(path, None, None, "no such file") from None
        except IsADirectoryError:
            raise InputError(path, None, None, "not a file") from None
    with open_source(src) as fh:
        try:
            return fh.read()
        except _ARCHIVE_ERRORS as exc:
            raise _member_error(src, exc) from None


def prefetch(sources: Iterable[Source], *, budget: int = PREFETCH_BUDGET) -> Iterator[Source]:
    """The sources in their order, members of compressed tars with their bytes attached (``data``).

    Each compressed tar is read in one forward pass when the sources come in its physical order (a tar written from
    a sorted directory listing, as ``tarfile`` and ``tar --sort=name`` write them). Otherwise members passed over on
    the way to the one asked for are kept if still wanted, up to ``budget`` bytes, and beyond that the stream
    restarts. Other sources pass through unchanged: files, zips and plain tars are opened where they are read.

    Args:
        sources: the sources, in the order they will be read.
        budget: bytes of passed-over members that may be held.

    Yields:
        The sources, in the same order.
    """
    sources = list(sources)
    wanted: dict[str, dict[int, int]] = {}  # archive -> entry ordinal -> times still wanted
    for s in sources:
        if isinstance(s, ArchiveMember) and s.data is None and archive_kind(s.archive) == "tar-stream":
            where = _listing(Path(s.archive)).where.get(s.member)
            if where is not None:
                counts = wanted.setdefault(str(s.archive), {})
                counts[where] = counts.get(where, 0) + 1
    cursors: dict[str, _TarCursor] = {}
    held: dict[tuple[str, int], bytes] = {}
    held_bytes = 0
    try:
        for s in sources:
            arch = str(s.archive) if isinstance(s, ArchiveMember) else ""
            where = _listing(Path(arch)).where.get(s.member) if arch in wanted and s.data is None else None
            if where is None:  # not a compressed tar's member (or not in it: the reader reports that)
                yield s
                continue
            counts = wanted[arch]
            counts[where] -= 1
            key = (arch, where)
            if key in held:
                data = held[key] if counts[where] else held.pop(key)
                held_bytes -= 0 if counts[where] else len(data)
            else:
                cur = cursors.setdefault(arch, _TarCursor(Path(arch)))
                try:
                    if where <= cur.position:
                        cur.close()  # behind the cursor and not held: restart the stream
                    for k in range(cur.position + 1, where):  # entries on the way: keep the wanted ones
                        ti = cur.seek(k)
                        if counts.get(k, 0) > 0 and ti.isreg() and held_bytes + ti.size <= budget:
                            held[(arch, k)] = cur.current().read()
                            held_bytes += ti.size
                    cur.seek(where)
                    data = cur.current().read()
                except _ARCHIVE_ERRORS as exc:
                    raise _member_error(s, exc) from None
                if counts[where]:  # the same member asked for again later
                    held[key] = data
                    held_bytes += len(data)
            yield replace(s, data=data)
    finally:
        for cur in cursors.values():
            cur.close()
