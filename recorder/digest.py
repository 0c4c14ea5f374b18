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
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import BinaryIO

_BLOCK = 1 << 20  # bytes read at a time for the parts the reader skipped


class FileDigest:
    """The SHA-256 of the file at ``path``, from the reads of :meth:`reading`'s wrappers and its own."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._hash = hashlib.sha256()
        self._hashed = 0  # the bytes [0, _hashed) are in the hash
        self._hex: str | None = None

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
        while upto is None or self._hashed < upto:
            block = f.read(_BLOCK if upto is None else min(_BLOCK, upto - self._hashed))
            if not block:
                return
            self._hash.update(block)
            self._hashed += len(block)

    def finish(self, f: BinaryIO) -> None:
        """Hash the rest of the file through ``f`` (open on it; moved to its end): the reader is done."""
        if self._hex is None:
            f.seek(self._hashed)
            self._fill(f, None)
            self._hex = self._hash.hexdigest()

    def hexdigest(self) -> str:
        """The file's SHA-256 as hex. The bytes the reads did not reach (a reader that stopped early, or
        never began) are read now, once; later calls give the same. ``OSError`` if the file cannot be opened."""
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
