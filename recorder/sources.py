"""Input threads of the recorder: the camera (anything ``cv2.VideoCapture`` opens) and the sim's truth stream.

Each source runs on its own thread and hands what it reads to a callback, stamped with the injected
clock at receipt. State changes (opened, ended, reconnecting) are reported as :class:`SourceEvent`.
"""

from __future__ import annotations

import json
import logging
import threading
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from hwlink.clock import Clock

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class SourceEvent:
    t_ns: int
    component: str  # "camera" or "truth"
    state: str  # "streaming", "ended", "unavailable", "reconnecting"
    message: str


@dataclass(frozen=True, slots=True)
class Frame:
    t_ns: int  # topside receive time
    publish_ns: int  # the source's own time where it has one (video files: position), else t_ns
    seq: int  # capture sequence number: frames read from the source, so drops show as gaps
    image: np.ndarray  # H×W×3 uint8 BGR


def parse_camera_source(source: str) -> int | str:
    """A device index (``"0"``), or a path / URL passed to ``cv2.VideoCapture`` as it is."""
    return int(source) if source.isdigit() else source


def is_live_source(source: str) -> bool:
    s = source.lower()
    return source.isdigit() or s.startswith(("http://", "https://", "rtsp://", "udp://", "tcp://", "/dev/video"))


class CameraSource:
    """Reads frames on a thread. Files are played at their own frame rate, like a camera would deliver them."""

    def __init__(
        self,
        source: str,
        clock: Clock,
        on_frame: Callable[[Frame], None],
        on_event: Callable[[SourceEvent], None],
        *,
        reopen_s: float = 1.0,
        open_capture: Callable[[int | str], Any] = cv2.VideoCapture,
    ) -> None:
        self.source = source
        self._clock = clock
        self._on_frame = on_frame
        self._on_event = on_event
        self._reopen_s = reopen_s
        self._open_capture = open_capture
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = 0
        self.read_failures = 0
        self.width = 0
        self.height = 0
        self.fps = 0.0
        self.live = is_live_source(source)
        self.ended = threading.Event()

    def probe(self, timeout_s: float = 10.0) -> bool:
        """Open the source once, synchronously, to learn its size before recording starts."""
        cap = self._open_capture(parse_camera_source(self.source))
        try:
            if not cap.isOpened():
                return False
            self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            return True
        finally:
            cap.release()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3.0)

    def _event(self, state: str, message: str) -> None:
        log.info("camera %s: %s", state, message)
        self._on_event(SourceEvent(self._clock.now_ns(), "camera", state, message))

    def _run(self) -> None:
        seq = 0
        while not self._stop.is_set():
            cap = self._open_capture(parse_camera_source(self.source))
            if not cap.isOpened():
                cap.release()
                self._event("unavailable", f"cannot open {self.source}")
                if not self.live:
                    break
                self._stop.wait(self._reopen_s)
                continue
            fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            self._event("streaming", f"{self.source} opened ({fps:.1f} fps reported)")
            period_ns = round(1e9 / fps) if (not self.live and fps > 0) else 0
            next_ns = self._clock.monotonic_ns()
            while not self._stop.is_set():
                ok, image = cap.read()
                t_ns = self._clock.now_ns()
                if not ok or image is None:
                    self.read_failures += 1
                    break
                publish_ns = t_ns
                if not self.live:
                    publish_ns = round(cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6)
                if image.ndim == 2:
                    image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
                self.height, self.width = image.shape[:2]
                self.frames += 1
                self._on_frame(Frame(t_ns, publish_ns, seq, image))
                seq += 1
                if period_ns:
                    next_ns += period_ns
                    self._stop.wait(max(0.0, (next_ns - self._clock.monotonic_ns()) / 1e9))
            cap.release()
            if self._stop.is_set():
                break
            if not self.live:
                self._event("ended", f"{self.source}: end of file after {self.frames} frames")
                break
            self._event("reconnecting", f"{self.source}: stream ended, reopening")
            self._stop.wait(self._reopen_s)
        self.ended.set()


@dataclass(frozen=True, slots=True)
class TruthLine:
    t_ns: int
    record: dict[str, Any]


class TruthSource:
    """Reads the simulator's ground truth (JSON lines over HTTP); bad lines are counted, not fatal."""

    def __init__(
        self,
        url: str,
        clock: Clock,
        on_truth: Callable[[TruthLine], None],
        on_event: Callable[[SourceEvent], None],
        *,
        reopen_s: float = 1.0,
    ) -> None:
        self.url = url
        self._clock = clock
        self._on_truth = on_truth
        self._on_event = on_event
        self._reopen_s = reopen_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._response: Any = None
        self.lines = 0
        self.bad_lines = 0

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="truth", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        resp = self._response
        if resp is not None:
            try:
                resp.close()
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(3.0)

    def _event(self, state: str, message: str) -> None:
        log.info("truth %s: %s", state, message)
        self._on_event(SourceEvent(self._clock.now_ns(), "truth", state, message))

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._response = urllib.request.urlopen(self.url, timeout=5.0)
                self._event("streaming", f"{self.url} opened")
                for raw in self._response:
                    if self._stop.is_set():
                        break
                    t_ns = self._clock.now_ns()
                    try:
                        record = json.loads(raw)
                        if not isinstance(record, dict):
                            raise ValueError("not a JSON object")
                    except ValueError:
                        self.bad_lines += 1
                        continue
                    self.lines += 1
                    self._on_truth(TruthLine(t_ns, record))
            except (urllib.error.URLError, OSError, ValueError) as exc:
                if self._stop.is_set():
                    break
                self._event("reconnecting", f"{self.url}: {exc}")
            finally:
                self._response = None
            self._stop.wait(self._reopen_s)
