"""Stream framing shared by the VideoRay codecs: parser statistics and the parser protocol.

A frame parser is a pure state machine in the style of ``serial.threaded.Protocol``: the I/O layer
hands it whatever bytes arrived (:meth:`FrameParser.data_received`) and gets back the complete,
verified frames. It owns no thread, no port and no clock; when a reply does not come in time the
I/O layer says so with :meth:`FrameParser.timeout`. Parsers never raise on any input: everything
wrong with the byte stream is counted in :class:`ParserStats` instead.

Counting rules (the same for every parser built on :class:`SyncFrameParser`):

- ``bytes_in``: every byte given to ``data_received``.
- ``frames_ok``: frames returned.
- ``checksum_errors``: candidate frames (sync bytes found, enough bytes buffered) rejected by an
  integrity check. For PRO 4 that is a header, extended-length or total XOR checksum, or a header
  whose checksum is good but whose length is impossible; PRO 3 has no checksum, so there it is a
  frame whose fields are out of range (see :mod:`hwlink.pro3`).
- ``resyncs``: times alignment was lost. Each rejected candidate is one resync (its first byte is
  skipped and the hunt restarts from the next byte); a hunt for sync bytes that had to skip at least
  one byte is one resync, unless it is the hunt that follows a rejected candidate (same resync).
- ``bytes_discarded``: bytes thrown away: skipped while hunting, the first byte of each rejected
  candidate, and partial frames dropped by :meth:`FrameParser.timeout` or :meth:`FrameParser.reset`.
- ``timeouts``: calls of :meth:`FrameParser.timeout`.

So at any moment ``bytes_in == (bytes of the frames returned) + bytes_discarded + pending``.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import Enum
from typing import Generic, Protocol, TypeVar

T = TypeVar("T")


@dataclass
class ParserStats:
    """Counters of one frame parser (cumulative; see the module docstring for what each counts)."""

    bytes_in: int = 0
    frames_ok: int = 0
    checksum_errors: int = 0
    resyncs: int = 0
    bytes_discarded: int = 0
    timeouts: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class FrameParser(Protocol[T]):
    """What the I/O layer needs from a frame parser."""

    stats: ParserStats

    def data_received(self, data: bytes) -> list[T]:
        """Feed received bytes; return the frames completed by them, oldest first. Never raises."""
        ...

    def timeout(self) -> None:
        """A reply did not come in time: count it and drop any partial frame (its bytes are discarded)."""
        ...

    def reset(self) -> None:
        """Start afresh (e.g. after the port was reopened): drop any partial frame, keep the counters."""
        ...


class Verdict(Enum):
    """What :meth:`SyncFrameParser._examine` concluded about the bytes at a sync position."""

    NEED_MORE = "need more"
    BAD = "bad"
    OK = "ok"


@dataclass(frozen=True, slots=True)
class Examined(Generic[T]):
    """Result of examining a candidate frame: the verdict, the frame and its length when OK."""

    verdict: Verdict
    frame: T | None = None
    length: int = 0
    reason: str = ""
    offset: int = 0


class SyncFrameParser(ABC, Generic[T]):
    """Buffering, sync hunting and accounting for frames that start with a fixed sync pattern.

    Subclasses give the sync patterns (all of the same length) and :meth:`_examine`, which looks at a
    buffer starting with one of them and says whether it holds a whole valid frame, an invalid one, or
    not enough bytes yet. The buffer never holds more than one partial frame, so it is bounded by the
    largest frame :meth:`_examine` accepts.
    """

    def __init__(self, syncs: tuple[bytes, ...]) -> None:
        if not syncs or len({len(s) for s in syncs}) != 1 or not syncs[0]:
            raise ValueError("sync patterns must be non-empty and of equal length")
        self._syncs = syncs
        self._sync_len = len(syncs[0])
        self.stats = ParserStats()
        self._buf = bytearray()
        self._resyncing = False  # inside a resync already counted

    @property
    def pending(self) -> int:
        """Bytes buffered towards a frame not yet complete."""
        return len(self._buf)

    @abstractmethod
    def _examine(self, buf: bytearray) -> Examined[T]:
        """Judge the frame at the start of ``buf`` (which starts with a sync pattern)."""

    def data_received(self, data: bytes) -> list[T]:
        self.stats.bytes_in += len(data)
        self._buf += data
        out: list[T] = []
        buf = self._buf
        while buf:
            start = self._find_sync(buf)
            if start < 0:
                self._skip(len(buf) - self._partial_sync_tail(buf))
                break
            self._skip(start)
            self._resyncing = False
            result = self._examine(buf)
            if result.verdict is Verdict.NEED_MORE:
                break
            if result.verdict is Verdict.BAD or result.frame is None:
                self.stats.checksum_errors += 1
                self.stats.resyncs += 1
                self._resyncing = True
                self.stats.bytes_discarded += 1
                del buf[:1]
                continue
            out.append(result.frame)
            self.stats.frames_ok += 1
            del buf[: result.length]
        return out

    def timeout(self) -> None:
        self.stats.timeouts += 1
        self._drop()

    def reset(self) -> None:
        self._drop()

    # -- internals -----------------------------------------------------------------------------------
    def _drop(self) -> None:
        self.stats.bytes_discarded += len(self._buf)
        self._buf.clear()
        self._resyncing = False

    def _skip(self, n: int) -> None:
        """Discard ``n`` bytes skipped while hunting for sync."""
        if n <= 0:
            return
        if not self._resyncing:
            self.stats.resyncs += 1
            self._resyncing = True
        self.stats.bytes_discarded += n
        del self._buf[:n]

    def _find_sync(self, buf: bytearray) -> int:
        best = -1
        for sync in self._syncs:
            i = buf.find(sync)
            if i >= 0 and (best < 0 or i < best):
                best = i
        return best

    def _partial_sync_tail(self, buf: bytearray) -> int:
        """Length of the longest buffer tail that could still grow into a sync pattern."""
        for k in range(min(self._sync_len - 1, len(buf)), 0, -1):
            tail = bytes(buf[-k:])
            if any(s.startswith(tail) for s in self._syncs):
                return k
        return 0


__all__ = ["Examined", "FrameParser", "ParserStats", "SyncFrameParser", "Verdict"]
