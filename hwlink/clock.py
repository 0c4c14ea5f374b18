"""Clocks are injected: library code never reads the wall clock itself.

``MonotonicClock`` is the one topside clock of a live process: wall time read once at construction,
advanced by the monotonic clock, so timestamps are Unix-epoch nanoseconds that never jump.
``ManualClock`` is driven by hand (tests, simulations run faster than real time).
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int:
        """Current time, integer nanoseconds since the Unix epoch (monotonic-anchored)."""
        ...

    def monotonic_ns(self) -> int:
        """Monotonic nanoseconds, for measuring intervals and pacing."""
        ...

    def sleep(self, seconds: float) -> None: ...


class MonotonicClock:
    """Unix-epoch nanoseconds anchored once, advanced by ``time.monotonic_ns``."""

    def __init__(self) -> None:
        self._epoch_ns = time.time_ns()
        self._mono0 = time.monotonic_ns()

    def now_ns(self) -> int:
        return self._epoch_ns + (time.monotonic_ns() - self._mono0)

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class ManualClock:
    """A clock that only moves when told to; ``sleep`` advances it instantly."""

    def __init__(self, start_ns: int = 0) -> None:
        self._t = start_ns
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        with self._lock:
            return self._t

    def monotonic_ns(self) -> int:
        return self.now_ns()

    def advance(self, seconds: float) -> None:
        with self._lock:
            self._t += round(seconds * 1e9)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.advance(seconds)
