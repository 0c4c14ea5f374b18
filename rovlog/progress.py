"""What ``rovlog replay`` shows on a terminal while it works: a progress bar per log, or a line per log as
each finishes (several workers). The command line's own: the replay reports frames, messages and waits
(:class:`replay.jobs.ReplayProgress`); reading the clock and writing to the terminal happen here."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO


class ProgressBar:
    """A one-line progress bar with the replay speed and ETA. While the replay waits for the input's SHA-256
    (the bytes before --start, the rest after --end, when the hash cache does not have it), the line says
    so, with how far it is; that time is not counted in the frame rate."""

    HASHING_SHOWN_FROM = 8 << 20
    """Bytes left to hash from which the wait is shown (a smaller one passes before it could be read)."""
    HASHING_EVERY_S = 0.2

    def __init__(self, name: str, total: int | None, *, clock: Callable[[], float] = time.perf_counter,
                 stream: TextIO | None = None) -> None:  # fmt: skip
        self.name = name
        self.total = total
        self.clock = clock
        self.stream = stream if stream is not None else sys.stderr
        self.started = self.t0 = clock()  # (t0: the frame rate's, which leaves the waits out)
        self._wait_since: float | None = None  # a wait for the hash: when it began, was last said, last seen
        self._wait_said: float | None = None
        self._wait_seen = 0.0

    def _say(self, text: str, end: str = "") -> None:
        print(f"\r{self.name}: {text}", end=end, file=self.stream, flush=True)

    def hashing(self, done: int, upto: int) -> None:
        now = self.clock()
        if self._wait_since is None:
            self._wait_since, self._wait_said = now, None
        self._wait_seen = now
        if self._wait_said is None and upto - done < self.HASHING_SHOWN_FROM and now - self._wait_since < self.HASHING_EVERY_S:
            return  # (a short wait: over before it could be read)
        if self._wait_said is None or done >= upto or now - self._wait_said >= self.HASHING_EVERY_S:
            self._say(f"taking its SHA-256 (not in the hash cache): {done / 2**20:,.0f} of {upto / 2**20:,.0f} MiB" + " " * 20)
            self._wait_said = now

    def update(self, frames: int, messages: int) -> None:
        if self._wait_since is not None:  # (a wait for the hash ended: not counted in the frame rate)
            self.t0 += self._wait_seen - self._wait_since
            self._wait_since = None
        dt = self.clock() - self.t0
        rate = frames / dt if dt > 0 else 0.0
        if self.total and rate > 0:
            done = min(1.0, frames / self.total)
            bar = "#" * int(30 * done) + "-" * (30 - int(30 * done))
            eta = (self.total - frames) / rate
            self._say(f"[{bar}] {100 * done:5.1f} % {frames}/{self.total} frames, {rate:6.1f}/s, ETA {eta:5.0f} s")
        else:
            self._say(f"{frames} frames, {messages} messages, {rate:6.1f} frames/s")

    def close(self, frames: int) -> None:
        self._say(f"{frames} frames in {self.clock() - self.started:.1f} s" + " " * 20, end="\n")


class JobsProgress:
    """``[k/N] log: frames in s; ETA`` as each of N logs finishes (several workers): give :meth:`finished`
    as ``run_jobs(finished=…)``."""

    def __init__(self, total: int, *, clock: Callable[[], float] = time.perf_counter, stream: TextIO | None = None) -> None:
        self.total = total
        self.done = 0
        self.clock = clock
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = clock()

    def finished(self, summary: dict[str, Any]) -> None:
        self.done += 1
        dt = self.clock() - self.t0
        eta = dt / self.done * (self.total - self.done)  # (the workers' pace, as the logs so far finished)
        name = Path(summary["inputs"][0]).name
        what = "unreadable" if summary["error"] else f"{summary['frames']} frames"
        took = "" if summary.get("seconds") is None else f" in {summary['seconds']:.1f} s"
        print(f"[{self.done}/{self.total}] {name}: {what}{took}; ETA {eta:.0f} s", file=self.stream, flush=True)
