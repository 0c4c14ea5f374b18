"""A file's SHA-256 taken from the bytes a reader of it reads, so that naming a log by its hash costs no
second pass over it.

A replay's output names each input log by its SHA-256. Hashing a log first and then reading it reads every
byte twice: for a dive of hours on a disk that is not in the page cache, that is a second full read. A
:class:`FileDigest` is fed by the reader instead (:meth:`FileDigest.reading` wraps the file it reads):
each byte is hashed once, in file order, whatever the reader's seeks. What the reader skips (an index
record seeked over, the chunks before ``--start``) is read for the hash when the reader first reads past
it; what it never reaches (a replay that stops at ``--end``, a split part not begun) is read by
:meth:`FileDigest.hexdigest`. The digest is the file's SHA-256 all the same: the bytes hashed are the
file's bytes ``[0, size)``, in order, exactly once.

A :class:`HashCache` keeps the SHA-256s already taken, each under the file's identity and state as the
file system gives them (device, inode, size, modification and change times, path), so that a log replayed
again — the same dive from ``--start`` near its end, or a CI set of logs replayed on every change — is
not read whole again only to be named. A file written since it was hashed has a new change time, which
no program can set back, so its entry no longer applies.

A log is hashed as it is written, too: a :class:`WrittenDigest` sees every byte the writer writes
(:meth:`WrittenDigest.writing` wraps the file), and a file closed whole goes into the cache under its
state then. The first replay of a dive just recorded — from ``--start`` near its end of a dive of hours
— then reads only what it replays.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

log = logging.getLogger(__name__)

_BLOCK = 1 << 20  # bytes read at a time for the parts the reader skipped
_HEX = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class FileState:
    """What the file system says of a file: who it is and when it last changed."""

    path: str  # resolved
    device: int
    inode: int
    size: int
    mtime_ns: int
    ctime_ns: int

    @classmethod
    def of(cls, path: Path) -> FileState:
        """``OSError`` if the file cannot be stat'ed."""
        st = os.stat(path)
        return cls(str(path.resolve()), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)

    def key(self) -> str:
        text = f"{self.path}\0{self.device}\0{self.inode}\0{self.size}\0{self.mtime_ns}\0{self.ctime_ns}"
        return hashlib.sha256(text.encode("utf-8", "surrogateescape")).hexdigest()


class HashCache:
    """Files' SHA-256s, one small file per hashed file in ``directory`` (made when first written to),
    named by the hash of its :class:`FileState`. Each entry is written whole under a temporary name and
    renamed into place, so worker processes replaying at once share one cache. An entry that is not a
    SHA-256 (a damaged cache) is said and not used; a cache that cannot be written is said once, and the
    hashes are taken all the same."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self._unwritable = False

    def _entry(self, state: FileState) -> Path:
        return self.directory / state.key()

    def get(self, state: FileState) -> str | None:
        """The SHA-256 of the file in ``state``, if this cache has it."""
        entry = self._entry(state)
        try:
            text = entry.read_bytes()[:66].decode("ascii", "replace").rstrip("\n")
        except (FileNotFoundError, NotADirectoryError):  # not hashed yet (or no cache there at all)
            return None
        except OSError as exc:
            log.warning("hash cache %s: not readable (%s): %s hashed again", entry, exc.strerror or exc, state.path)
            return None
        if not _HEX.fullmatch(text):
            log.warning("hash cache %s: not a SHA-256: %s hashed again", entry, state.path)
            return None
        return text

    def forget(self, state: FileState) -> None:
        """Drop the entry of the file in ``state`` (a file removed), if there is one."""
        with contextlib.suppress(OSError):
            self._entry(state).unlink(missing_ok=True)

    def put(self, state: FileState, hexdigest: str) -> None:
        """Keep ``hexdigest`` as the SHA-256 of the file in ``state``."""
        if self._unwritable:
            return
        entry = self._entry(state)
        tmp = entry.with_name(f".{entry.name}.{os.getpid()}.tmp")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            tmp.write_text(hexdigest + "\n", encoding="ascii")
            os.replace(tmp, entry)
        except OSError as exc:
            self._unwritable = True
            # (mkdir of a path that is a file says "File exists": what is wrong is that it is not a directory)
            why = "not a directory" if isinstance(exc, FileExistsError) else exc.strerror or exc
            log.warning("hash cache %s: cannot be written (%s): hashes not kept", self.directory, why)
            with contextlib.suppress(OSError):  # (a half-written entry, if it was made at all: said above)
                tmp.unlink(missing_ok=True)


class FileDigest:
    """The SHA-256 of the file at ``path``, from the reads of :meth:`reading`'s wrappers and its own."""

    def __init__(self, path: str | Path, cache: HashCache | None = None, *, refresh: bool = False) -> None:
        """With a ``cache`` that already has this file's SHA-256 as the file now is, nothing is hashed: the
        reads go by, and :meth:`hexdigest` gives the cached one (unless the file changed meanwhile). One
        taken here is kept in it, if the file did not change while it was read. ``refresh``: the cache's
        entry is not used but put anew (a check of the bytes themselves: the cache cannot see bit rot)."""
        self.path = Path(path)
        self._hash = hashlib.sha256()
        self._hashed = 0  # the bytes [0, _hashed) are in the hash
        self._hex: str | None = None
        self._cache = cache
        self._state: FileState | None = None  # the file when the digest began (with a cache)
        self.cached = False
        """The digest came from the cache."""
        self.on_fill: Callable[[int, int], None] | None = None
        """Called as the digest reads for itself what the reader did not (the bytes before ``--start``, the
        rest after ``--end``), after each block: (bytes of the file hashed so far, up to which byte it
        reads now). A reader waits for these: a progress bar can say why."""
        if cache is not None:
            try:
                self._state = FileState.of(self.path)
            except OSError:  # (the reader says so, when it opens it)
                return
            self._hex = None if refresh else cache.get(self._state)
            self.cached = self._hex is not None

    @property
    def known(self) -> str | None:
        """The cache's SHA-256 of the file as it was when the digest began, with nothing read; else None."""
        return self._hex if self.cached else None

    @property
    def hashed_bytes(self) -> int:
        """How much of the file, from its start, is in the hash so far."""
        return self._hashed

    def reading(self, f: BinaryIO) -> BinaryIO:
        """``f`` (open on this file, positioned anywhere), with every read it gives seen by this digest."""
        return _DigestingFile(f, self)  # type: ignore[return-value]

    def _saw(self, f: BinaryIO, pos: int, data: bytes) -> None:
        """The reader read ``data`` at byte ``pos`` of ``f``: hash what of it (and of the bytes before it,
        if the reader skipped some) is not yet hashed."""
        end = pos + len(data)
        if end <= self._hashed or self._hex is not None:
            return
        if pos > self._hashed:  # the reader seeked over [_hashed, pos): read it for the hash, then go back
            back = f.tell()
            f.seek(self._hashed)
            self._fill(f, pos)
            f.seek(back)
            if self._hashed < pos:  # (the file is shorter than where the read was: it changed under us)
                return
        self._hash.update(memoryview(data)[self._hashed - pos :])
        self._hashed = end

    def _fill(self, f: BinaryIO, upto: int | None) -> None:
        # hash from f's position (== _hashed) up to byte ``upto`` (None: the end of the file)
        report = self.on_fill
        target = upto if upto is not None else os.fstat(f.fileno()).st_size if report is not None else 0
        while upto is None or self._hashed < upto:
            block = f.read(_BLOCK if upto is None else min(_BLOCK, upto - self._hashed))
            if not block:
                return
            self._hash.update(block)
            self._hashed += len(block)
            if report is not None:
                report(self._hashed, max(target, self._hashed))  # (a file grown since: its new end)

    def finish(self, f: BinaryIO) -> None:
        """Hash the rest of the file through ``f`` (open on it; moved to its end): the reader is done."""
        if self._hex is None:
            f.seek(self._hashed)
            self._fill(f, None)
            self._hex = self._hash.hexdigest()
            self._keep()

    def _keep(self) -> None:
        # into the cache, if the file is as it was when the digest began (a log still being recorded is not)
        if self._cache is None or self._state is None or self.cached:
            return
        try:
            same = FileState.of(self.path) == self._state and self._hashed == self._state.size
        except OSError:
            return
        if same:
            assert self._hex is not None
            self._cache.put(self._state, self._hex)

    def hexdigest(self) -> str:
        """The file's SHA-256 as hex. The bytes the reads did not reach (a reader that stopped early, or
        never began) are read now, once; later calls give the same. ``OSError`` if the file cannot be opened.
        A cached digest is given only if the file is still as it was when the digest began; else the file
        is hashed whole now."""
        if self.cached:
            assert self._state is not None
            try:
                changed = FileState.of(self.path) != self._state
            except OSError:
                changed = True
            if changed:
                log.warning("%s changed while it was read: its SHA-256 taken again", self.path)
                self._hash, self._hashed, self._hex, self.cached = hashlib.sha256(), 0, None, False
        if self._hex is None:
            with open(self.path, "rb") as f:
                self.finish(f)
        assert self._hex is not None
        return self._hex


class _DigestingFile:
    """A binary file whose reads a :class:`FileDigest` sees; seeks, ``tell`` and ``fileno`` as the file's."""

    def __init__(self, f: BinaryIO, digest: FileDigest) -> None:
        self._f = f
        self._digest = digest
        self._pos = f.tell()

    def read(self, n: int = -1) -> bytes:
        pos = self._pos
        data = self._f.read(n)
        self._pos = pos + len(data)
        self._digest._saw(self._f, pos, data)
        return data

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        self._pos = self._f.seek(offset, whence)
        return self._pos

    def tell(self) -> int:
        return self._pos

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self._f.fileno()


class WrittenDigest:
    """The SHA-256 of a file as it is written: every byte through :meth:`writing`'s wrapper, which is all
    the writer does to the file (it never seeks back). :meth:`keep` then puts it in a :class:`HashCache`
    under the closed file's state, so that a reader names the file by its hash without reading it whole."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._hash = hashlib.sha256()
        self.written = 0
        """Bytes written through the wrapper so far."""
        self.broken = False
        """A write, flush or close failed (a full disk): what the file holds is not known byte for byte."""

    def writing(self, f: BinaryIO) -> BinaryIO:
        """``f`` (open for writing at its start), with every write seen by this digest."""
        return _DigestedOutput(f, self)  # type: ignore[return-value]

    def keep(self, cache: HashCache) -> FileState | None:
        """Once the file is closed: its SHA-256 into ``cache``, unless a write failed or the file is not
        (now) exactly the bytes written. The state it was kept under, or None."""
        if self.broken:
            return None
        try:
            state = FileState.of(self.path)
        except OSError:
            return None
        if state.size != self.written:  # (written to by something else as well)
            return None
        cache.put(state, self._hash.hexdigest())
        return state


class _DigestedOutput:
    """A binary file open for writing whose writes a :class:`WrittenDigest` sees; ``tell`` as the file's.
    No ``seek``: a writer that seeks back would make the hash of the writes not the file's."""

    def __init__(self, f: BinaryIO, digest: WrittenDigest) -> None:
        self._f = f
        self._digest = digest

    def write(self, data: bytes) -> int:
        d = self._digest
        try:
            n = self._f.write(data)
        except BaseException:  # (part of it may be in the file: re-raised as it was)
            d.broken = True
            raise
        if n != memoryview(data).nbytes:  # (a short write: only a non-blocking file gives one)
            d.broken = True
        else:
            d._hash.update(data)
            d.written += n
        return n

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._guarded(self._f.flush)

    def close(self) -> None:
        self._guarded(self._f.close)

    def _guarded(self, op: Callable[[], object]) -> None:
        # a flush or close that fails may have written part of the buffer: the file is then not known
        try:
            op()
        except BaseException:
            self._digest.broken = True
            raise
