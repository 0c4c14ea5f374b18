"""Putting a log's bytes on the disk as it is written, without the writer waiting for the disk.

Closing a chunk hands its bytes to the operating system, which keeps them in memory and writes them to
the disk when it sees fit: up to half a minute later on Linux (``vm.dirty_expire_centisecs``). A killed
recorder loses nothing the OS holds, but a power cut (a generator on a boat, a tether reel's supply, a
laptop battery) loses all of it. A :class:`Syncer` asks the OS to write the file out (``fdatasync``) after
each chunk, in a thread of its own: the writer goes on at once, and the disk is at most one sync behind.
The file's directory is synced once too, after the file is made, so that the file itself survives.

The bytes of the file are not touched: a synced log is the same log.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

log = logging.getLogger(__name__)


class Syncer:
    """``fdatasync`` of one open file (``fd``), asked for with :meth:`request`, done in a daemon thread.

    :meth:`close` stops the thread and syncs once more, in the caller's thread (what was written last is on
    the disk when it returns). The first failure is kept in :attr:`error` (one line, naming the file) and
    logged once; later requests still sync (a disk that failed once may answer again)."""

    def __init__(self, fd: int, path: Path) -> None:
        self.fd = fd
        self.path = Path(path)
        self.syncs = 0
        """Syncs done (each one a ``fdatasync`` that returned)."""
        self.error: str | None = None
        self._cond = threading.Condition()
        self._asked = 0  # requests so far
        self._done = 0  # the requests a finished sync covered
        self._stop = False
        self._dir_synced = False
        self._thread = threading.Thread(target=self._run, name=f"sync {self.path.name}", daemon=True)
        self._thread.start()

    def request(self) -> None:
        """Sync the file soon (the writer has just handed the OS a chunk)."""
        with self._cond:
            self._asked += 1
            self._cond.notify_all()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """True once every sync asked for before the call is done (False: ``timeout`` seconds passed)."""
        with self._cond:
            asked = self._asked
            return self._cond.wait_for(lambda: self._done >= asked or self._stop, timeout)

    def close(self) -> None:
        """Stop the thread, then sync what was written last, in the caller's thread. Safe to call twice."""
        if self._halt():
            self._sync()

    def abandon(self) -> None:
        """Stop the thread without a last sync (the file is about to be removed)."""
        self._halt()

    def _halt(self) -> bool:
        with self._cond:
            if self._stop:
                return False
            self._stop = True
            self._cond.notify_all()
        self._thread.join()
        return True

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._asked > self._done or self._stop)
                if self._stop:
                    return
                covering = self._asked  # (every request so far: the bytes they announced are in the OS)
            self._sync()
            with self._cond:
                self._done = covering
                self._cond.notify_all()

    def _sync(self) -> None:
        # (the thread's, or close's last one once the thread has ended: never two at once)
        try:
            # (fdatasync where the OS has it, Linux; fsync elsewhere: macOS and Windows have no fdatasync)
            getattr(os, "fdatasync", os.fsync)(self.fd)
            if not self._dir_synced and os.name == "posix":  # (a new file is on the disk only once its
                self._dir_synced = True  # directory entry is; Windows cannot open a directory to sync it)
                _sync_directory(self.path.parent)
            self.syncs += 1
            log.debug("%s: on the disk (sync %d)", self.path, self.syncs)
        except OSError as exc:
            if self.error is None:
                self.error = (f"{self.path}: the OS could not put the log's bytes on the disk (fdatasync: "
                              f"{exc.strerror or exc}); a power cut may lose what it holds in memory")  # fmt: skip
                log.warning("%s", self.error)


def _sync_directory(directory: Path) -> None:
    fd = os.open(directory if str(directory) else ".", os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
