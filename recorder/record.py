"""``Recorder``: camera frames, compass, depth, thruster commands, link status and sim truth into MCAP.

Threads: the camera, the truth reader and the :class:`hwlink.link.RovLink` each push
``(topic, log_time, publish_time, sequence, bytes)`` onto one bounded queue; the thread that calls
:meth:`Recorder.run` is the only writer. Camera frames that find the queue full are dropped and
counted (their sequence numbers leave a visible gap); telemetry waits for room.
"""

from __future__ import annotations

import glob
import logging
import queue
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hwlink.camera_model import NOMINAL_PRO_CAMERA, CameraIntrinsics
from hwlink.clock import Clock
from hwlink.link import CommandSample, LinkConfig, LinkEvent, LinkMessage, RovLink, TelemetrySample
from hwlink.protocols import get_protocol
from recorder import logformat as lf
from recorder.calibration import load_calibration
from recorder.digest import HashCache
from recorder.errors import LogFormatError, UnwritableOutput, WriteFailed
from recorder.sources import CameraSource, Frame, SourceEvent, TruthLine, TruthSource
from recorder.writer import SPLIT_PART, LogWriter, WriterConfig, check_writable, split_part

log = logging.getLogger(__name__)

QUEUE_ITEMS = 128
STATUS_PERIOD_S = 1.0


@dataclass(frozen=True)
class RecordConfig:
    link: str
    camera: str
    out: Path
    truth: str | None = None
    protocol: str = "pro4"
    duration_s: float | None = None
    image_codec: str = "raw"
    compression: str = "zstd"
    split_size_mb: float | None = None
    split_duration_s: float | None = None
    calibration: Path | None = None
    link_rate_hz: float = 20.0
    operator: str = ""
    site: str = ""
    notes: str = ""
    extra_metadata: Mapping[str, str] = field(default_factory=dict)
    overwrite: bool = False  # replace an existing log at ``out`` (never by default: it is a recorded dive)
    hash_cache: Path | None = None
    """Where each file's SHA-256, taken as it is written, is kept (:class:`~recorder.digest.HashCache`): the
    first replay of the dive then names it without reading it whole. None: not kept."""


@dataclass
class RecordResult:
    paths: list[Path]
    frames: int
    frames_dropped: int
    telemetry: int
    messages: int
    bytes_written: int
    duration_s: float
    write_errors: int
    problems: list[str]


Item = tuple[str, int, int, int, bytes]


def existing_logs(out: Path, split: bool) -> list[Path]:
    """The files a recording to ``out`` would write over: ``out`` itself, or with ``split`` the parts of a
    series by its name (``stem_000.mcap`` …, :class:`~recorder.writer.LogWriter`'s names)."""
    if not split:
        return [out] if out.exists() else []
    return sorted(p for p in out.parent.glob(f"{glob.escape(out.stem)}_*")
                  if (m := SPLIT_PART.match(p.name)) and p == split_part(out, int(m["index"])))  # fmt: skip


class Recorder:
    """Wire the sources to a :class:`LogWriter`; :meth:`run` blocks until the duration or :meth:`stop`."""

    def __init__(
        self,
        config: RecordConfig,
        clock: Clock,
        *,
        status: Callable[[str], None] | None = None,
        open_capture: Callable[[int | str], Any] | None = None,
    ) -> None:
        self.config = config
        self._clock = clock
        self._status = status
        self.protocol = get_protocol(config.protocol)
        self.codec = lf.get_image_codec(config.image_codec)
        check_writable(Path(config.out))
        split = config.split_size_mb is not None or config.split_duration_s is not None
        existing = existing_logs(Path(config.out), split)
        if existing and not config.overwrite:
            raise UnwritableOutput(existing[0], "exists: a recorded dive is not overwritten (--overwrite "
                                   "replaces it)")  # fmt: skip
        if existing and split:
            # the old series replaced whole: a part beyond the new one's last would otherwise stay, numbered
            # as if it followed it, and a replay of dive_*.mcap would take the old dive's end for the new one's
            for old in existing:
                try:
                    old.unlink()
                except OSError as exc:
                    raise UnwritableOutput(old, f"cannot remove the old series' part: {exc.strerror or exc}") from exc
            log.info("--overwrite: removed the old series' %d part(s), %s …", len(existing), existing[0])
        if config.calibration is not None:
            self.calibration: CameraIntrinsics = load_calibration(config.calibration)
            self.calibration_source = str(config.calibration)
        else:
            self.calibration = NOMINAL_PRO_CAMERA
            self.calibration_source = "nominal"
        self._queue: queue.Queue[Item] = queue.Queue(QUEUE_ITEMS)
        self._stop = threading.Event()
        self.frames = 0
        self.frames_dropped = 0
        self.telemetry = 0
        self.write_errors = 0
        self.problems: list[str] = []
        self.truth_bad = 0  # truth records (JSON objects) whose fields are not as the schema says
        self.truth_first_bad = ""
        self.taps: list[Callable[[lf.LogMessage], None]] = []  # see every message written (--rerun)
        self._seq_lock = threading.Lock()
        self._status_seq = 0
        self._status_last_t = -(2**63)
        self._cal_seq = 0
        self._cal_size: tuple[int, int] | None = None
        cam_kwargs = {"open_capture": open_capture} if open_capture is not None else {}
        self.camera = CameraSource(config.camera, clock, self._on_frame, self._on_source_event, **cam_kwargs)
        self.truth = TruthSource(config.truth, clock, self._on_truth, self._on_source_event) if config.truth else None
        self.link = RovLink(
            config.link, self.protocol, clock=clock, sink=self._on_link, config=LinkConfig(rate_hz=config.link_rate_hz)
        )
        topics: dict[str, lf.TopicSpec] = dict(lf.JSON_TOPICS)
        if not config.truth:
            topics.pop(lf.TOPIC_TRUTH)
        topics[lf.TOPIC_IMAGE] = self.codec.spec
        topics[lf.TOPIC_CALIBRATION] = lf.CALIBRATION
        split_bytes = round(config.split_size_mb * 1e6) if config.split_size_mb else None
        self.writer = LogWriter(
            Path(config.out),
            topics,
            metadata=self._metadata(),
            monotonic_ns=clock.monotonic_ns,
            config=WriterConfig(  # (sync: a power cut loses what a kill does, about the last second)
                compression=config.compression, split_size_bytes=split_bytes, split_duration_s=config.split_duration_s,
                sync=True,
            ),
            sticky=lf.STICKY_TOPICS,
            hash_cache=HashCache(config.hash_cache) if config.hash_cache is not None else None,
        )

    def _metadata(self) -> dict[str, str]:
        c = self.config
        meta = {
            "log_format_version": str(lf.LOG_FORMAT_VERSION),
            "vehicle": "VideoRay PRO 4" if self.protocol.name == "pro4" else "VideoRay PRO 3",
            "protocol": self.protocol.name,
            "link": c.link,
            "link_rate_hz": f"{c.link_rate_hz:g}",
            "camera_source": c.camera,
            "image_codec": self.codec.name,
            "compression": c.compression,
            "calibration_source": self.calibration_source,
            "calibration_nominal": "true" if self.calibration_source == "nominal" else "false",
            "truth_source": c.truth or "",
            "operator": c.operator,
            "site": c.site,
            "notes": c.notes,
            "start_time_ns": str(self._clock.now_ns()),
        }
        meta.update(c.extra_metadata)
        return meta

    # -- producers (other threads) ---------------------------------------------------------------------
    def _put(self, item: Item, drop_if_full: bool = False) -> bool:
        """Queue an item for the writer. Frames are dropped when the queue is full; others wait for room
        (during shutdown, briefly: the writer drains the queue after the producers stop)."""
        try:
            self._queue.put_nowait(item)
            return True
        except queue.Full:
            if drop_if_full:
                return False
        while True:
            try:
                self._queue.put(item, timeout=0.2)
                return True
            except queue.Full:
                if self._stop.is_set():
                    log.warning("writer queue full during shutdown: %s message lost", item[0])
                    return False

    def _next_seq(self, which: str) -> int:
        with self._seq_lock:
            value = getattr(self, which) + 1
            setattr(self, which, value)
            return value

    def _calibration_item(self, t_ns: int, width: int, height: int) -> Item:
        """The calibration for frames of this size: the given one, or the nominal one rescaled."""
        cal = self.calibration
        if (width, height) != (cal.width, cal.height) and self.calibration_source == "nominal":
            sx, sy = width / cal.width, height / cal.height
            cal = CameraIntrinsics(
                width=width, height=height, fx=cal.fx * sx, fy=cal.fy * sy,
                cx=(cal.cx + 0.5) * sx - 0.5, cy=(cal.cy + 0.5) * sy - 0.5,
                distortion=cal.distortion, frame_id=cal.frame_id,
            )  # fmt: skip
        self._cal_size = (width, height)
        seq = self._next_seq("_cal_seq")
        return (lf.TOPIC_CALIBRATION, t_ns, t_ns, seq, lf.encode_calibration(cal, t_ns))

    def _on_frame(self, frame: Frame) -> None:
        self._log_frame(frame)

    def _log_frame(self, frame: Frame) -> bytes | None:
        """Encode and queue one camera frame; returns the bytes logged, or None if it was dropped (counted)."""
        h, w = frame.image.shape[:2]
        if (w, h) != self._cal_size:
            self._put(self._calibration_item(frame.t_ns, w, h))
        data = self.codec.encode(frame.image, frame.t_ns, self.calibration.frame_id)
        if self._put((lf.TOPIC_IMAGE, frame.t_ns, frame.publish_ns, frame.seq, data), drop_if_full=True):
            self.frames += 1
            return data
        self.frames_dropped += 1
        return None

    def _thruster_bytes(self, msg: CommandSample) -> bytes:
        return lf.encode_thrusters(msg.command, msg.source)

    def _on_link(self, msg: LinkMessage) -> None:
        if isinstance(msg, TelemetrySample):
            self.telemetry += 1
            for topic, data in ((lf.TOPIC_COMPASS, lf.encode_compass(msg.telemetry)),
                                (lf.TOPIC_DEPTH, lf.encode_depth(msg.telemetry))):  # fmt: skip
                if data is not None:
                    self._put((topic, msg.t_ns, msg.t_ns, msg.cycle, data))
        elif isinstance(msg, CommandSample):
            self._put((lf.TOPIC_THRUSTERS, msg.t_ns, msg.t_ns, msg.seq, self._thruster_bytes(msg)))
        elif isinstance(msg, LinkEvent):
            self._status_event(msg.t_ns, "link", msg.state, msg.message, msg.counters)

    def _on_source_event(self, ev: SourceEvent) -> None:
        self._status_event(ev.t_ns, ev.component, ev.state, ev.message, None)

    def _on_truth(self, line: TruthLine) -> None:
        try:
            rec = lf.check_truth(line.record)
            data = lf.TRUTH.encode(rec)  # (a NaN, say, is not encodable)
        except LogFormatError as exc:  # counted (the counters, and a problem at the end), not recorded
            self.truth_bad += 1
            if self.truth_bad == 1:
                self.truth_first_bad = str(exc)
                log.warning("truth record not usable, skipped: %s", exc)
            return
        self._put((lf.TOPIC_TRUTH, line.t_ns, rec["render_time_ns"], rec["frame_seq"], data))

    def _status_event(self, t_ns: int, component: str, state: str, message: str, counters: dict[str, int] | None) -> None:
        if not self._stop.is_set() and state in ("disconnected", "ended", "unavailable", "reconnecting", "no-reply"):
            self.problems.append(f"{component} {state}: {message}")
        body: dict[str, Any] = {"kind": "event", "component": component, "state": state, "message": message}
        if counters is not None:
            body["counters"] = counters
        self._put_status(t_ns, body)

    def _status_stamp(self, t_ns: int) -> tuple[int, int]:
        """(sequence, log time) of the next ``/link/status`` message. Events are stamped by the thread
        that saw them and counters by the writer loop; taking both under one lock, and never letting the
        time go back, keeps the topic's times non-decreasing in sequence order (a racing event is stamped
        at most the race's length late)."""
        with self._seq_lock:
            self._status_seq += 1
            self._status_last_t = max(t_ns, self._status_last_t)
            return self._status_seq, self._status_last_t

    def _put_status(self, t_ns: int, body: dict[str, Any]) -> None:
        seq, t = self._status_stamp(t_ns)
        self._put((lf.TOPIC_LINK_STATUS, t, t, seq, lf.LINK_STATUS.encode(body)))

    # -- the writer loop (caller's thread) ---------------------------------------------------------------
    def stop(self) -> None:
        self._stop.set()

    def counters(self) -> dict[str, Any]:
        link = self.link.counters()
        return {
            "link_state": self.link.state,
            "link": link,
            "camera": {
                "frames": self.frames,
                "dropped": self.frames_dropped,
                "read_failures": self.camera.read_failures,
            },
            "writer": {"messages": self.writer.messages - self.writer.lost_messages, "bytes": self.writer.bytes_written,
                       "errors": self.write_errors},
            **({"truth": {"lines": self.truth.lines, "bad": self.truth.bad_lines + self.truth_bad}} if self.truth else {}),
        }

    def _write(self, item: Item) -> None:
        topic, log_time, publish_time, seq, data = item
        try:
            self.writer.write(topic, log_time, publish_time, seq, data)
            if self.taps:
                spec = self.writer.topics[topic]
                m = lf.LogMessage(topic, spec.schema_name, spec.message_encoding, log_time, publish_time, seq, data)
                for tap in self.taps:
                    tap(m)
        except OSError as exc:  # (the writer's WriteFailed: a full disk, a vanished drive)
            self._write_failed(exc, log_time)

    def _write_failed(self, exc: OSError, t_ns: int) -> None:
        """A write that failed: counted, said once; what was written before stays readable."""
        self.write_errors += 1
        msg = str(exc) if isinstance(exc, WriteFailed) else \
            f"writing {self.writer.paths[-1] if self.writer.paths else self.config.out} failed: {exc}"  # fmt: skip
        log.log(logging.ERROR if self.write_errors == 1 else logging.DEBUG, "%s", msg)  # (said once: each write fails)
        if self.write_errors == 1:
            self.problems.append(f"{msg}; the log is readable up to the last chunk written before it")
            # goes into the file too, should the disk recover (a full disk that was cleaned up)
            self._put_status(t_ns, {"kind": "event", "component": "writer", "state": "error", "message": msg})

    def run(self) -> RecordResult:
        clock = self._clock
        t0 = clock.monotonic_ns()
        start_ns = clock.now_ns()
        if self.camera.probe():
            self.writer.metadata.update(
                camera_width=str(self.camera.width),
                camera_height=str(self.camera.height),
                camera_fps_reported=f"{self.camera.fps:g}",
            )
        self._write(self._calibration_item(start_ns, self.calibration.width, self.calibration.height))
        self.link.start()
        self.camera.start()
        if self.truth:
            self.truth.start()
        next_status = t0
        deadline = t0 + round(self.config.duration_s * 1e9) if self.config.duration_s else None
        try:
            while True:
                now = clock.monotonic_ns()
                if self._stop.is_set() or (deadline is not None and now >= deadline):
                    break
                try:
                    item = self._queue.get(timeout=0.1)
                    self._write(item)
                except queue.Empty:
                    pass
                try:
                    self.writer.tick()  # (a chunk closed on the timer: a write too)
                except OSError as exc:
                    self._write_failed(exc, clock.now_ns())
                if now >= next_status:
                    next_status = now + round(STATUS_PERIOD_S * 1e9)
                    self._put_counters()
                    if self._status:
                        self._status(self.status_line((now - t0) / 1e9))
        finally:
            self._shutdown()
        if self.writer.lost_messages:
            self.problems.append(f"{self.writer.lost_messages} message(s) not in the log's index: lost with the "
                                 "chunks whose writes failed, but for those of them the part a write left holds "
                                 "(rovlog info counts what the file holds; rovlog recover keeps it)")  # fmt: skip
        if self.write_errors > 1:
            self.problems.append(f"{self.write_errors} writes failed in all")
        self.problems.extend(self.writer.sync_problems)
        if self.truth is not None and (self.truth.bad_lines or self.truth_bad):
            first = f"; the first: {self.truth_first_bad}" if self.truth_bad else ""
            self.problems.append(f"truth: {self.truth.bad_lines} line(s) from {self.truth.url} not JSON objects and "
                                 f"{self.truth_bad} record(s) not as the schema says, skipped{first}")  # fmt: skip
        return RecordResult(
            paths=list(self.writer.paths),
            frames=self.frames,
            frames_dropped=self.frames_dropped,
            telemetry=self.telemetry,
            messages=self.writer.messages - self.writer.lost_messages,  # (those in the log)
            bytes_written=self.writer.bytes_written,
            duration_s=(clock.monotonic_ns() - t0) / 1e9,
            write_errors=self.write_errors,
            problems=list(self.problems),
        )

    def _put_counters(self) -> None:
        t = self._clock.now_ns()
        body = {"kind": "counters", "component": "recorder", "state": self.link.state, "message": "", "counters": {}}
        c = self.counters()
        body["counters"] = {**c["link"], **{f"camera_{k}": v for k, v in c["camera"].items()},
                            **{f"writer_{k}": v for k, v in c["writer"].items()},
                            **{f"truth_{k}": v for k, v in c.get("truth", {}).items()}}  # fmt: skip
        seq, t = self._status_stamp(t)
        item = (lf.TOPIC_LINK_STATUS, t, t, seq, lf.LINK_STATUS.encode(body))
        self._write(item)

    def status_line(self, elapsed_s: float) -> str:
        hz = self.frames / elapsed_s if elapsed_s > 0 else 0.0
        mb = self.writer.bytes_written / 1e6
        return (
            f"{elapsed_s:6.1f} s | frames {self.frames} ({hz:4.1f} Hz) | {mb:7.1f} MB | drops {self.frames_dropped}"
            f" | link {self.link.state} ({self.protocol.name}, {self.link.replies} replies)"
        )

    def _producers_stopped(self) -> None:
        """Called at shutdown once camera, truth and link have stopped, before the queue is drained and
        the writer closed: a subclass finishes what it still owes the log here."""

    def _shutdown(self) -> None:
        self._stop.set()
        self.camera.stop()
        if self.truth:
            self.truth.stop()
        self.link.stop()
        self._producers_stopped()
        # drain what the producers queued before they stopped
        while True:
            try:
                self._write(self._queue.get_nowait())
            except queue.Empty:
                break
        self._put_counters()
        try:
            self.writer.close()
        except OSError as exc:  # its summary and footer could not be written: it reads as a killed recorder's
            self.write_errors += 1
            self.problems.append(f"{exc}: not closed; it is readable up to its last whole chunk, as a killed "
                                 "recorder's file is")  # fmt: skip
