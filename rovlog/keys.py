"""The operator's keys in ``rovlog run`` (a terminal in cbreak mode; nothing when stdin is not a terminal).

space  stop everything (all thrusters zero) / resume the controller
m      manual: w/s surge, a/d yaw, r/f heave in steps of 0.1; x zeroes the manual command
c      back to the controller
q      end the run (the file is closed properly)
"""

from __future__ import annotations

import os
import select
import sys
import termios
import threading
import tty
from collections.abc import Callable

from processing.controller import ManualCommand
from recorder.live import Operator

HELP = "keys: space stop/resume · m manual (w/s a/d r/f, x zero) · c controller · q quit"
STEP = 0.1


def _clip(x: float) -> float:
    return max(-1.0, min(1.0, round(x, 3)))


def apply_key(op: Operator, key: str) -> None:
    """Change the operator state for one key press (pure logic, tested without a terminal)."""
    if key == " ":
        op.stop = not op.stop
    elif key == "q":
        op.quit = True
    elif key == "c":
        op.manual = None
    elif key == "m":
        op.manual = op.manual or ManualCommand()
    elif op.manual is not None and key in "wsadrfx":
        m = op.manual
        surge = (m.port + m.starboard) / 2
        yaw = (m.port - m.starboard) / 2
        vert = m.vertical
        if key == "x":
            surge = yaw = vert = 0.0
        surge += {"w": STEP, "s": -STEP}.get(key, 0.0)
        yaw += {"d": STEP, "a": -STEP}.get(key, 0.0)
        vert += {"f": STEP, "r": -STEP}.get(key, 0.0)
        op.manual = ManualCommand(_clip(surge + yaw), _clip(surge - yaw), _clip(vert))


class KeyReader:
    """Reads single keys from a terminal on a thread; restores the terminal on :meth:`close`."""

    def __init__(self, op: Operator, on_change: Callable[[], None]) -> None:
        self.op = op
        self._on_change = on_change
        self._fd = sys.stdin.fileno()
        self._saved = termios.tcgetattr(self._fd)
        tty.setcbreak(self._fd)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="keys", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._fd], [], [], 0.2)
            if ready:
                key = os.read(self._fd, 1).decode(errors="ignore")
                apply_key(self.op, key)
                self._on_change()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
