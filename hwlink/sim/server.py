"""The simulator as a process: the vehicle behind a real pseudo-terminal, the camera as an MJPEG stream.

``Simulator`` ties together the world (:mod:`hwlink.sim.world`), the renderer (:mod:`hwlink.sim.render`),
the vehicle's side of the serial protocol on a pty, and two HTTP endpoints on 127.0.0.1:

- ``/camera.mjpg``: ``multipart/x-mixed-replace`` JPEG stream, 640×480 at 20 Hz (``cv2.VideoCapture`` opens it);
- ``/truth``: ground truth as JSON lines, one per rendered frame (a side channel, not the vehicle protocol).
"""

from __future__ import annotations

import json
import logging
import os
import select
import threading
import tty
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import cv2

from hwlink.camera_model import NOMINAL_PRO_CAMERA
from hwlink.clock import Clock
from hwlink.messages import STOP, ThrusterCommand
from hwlink.protocols import ProtocolSpec, get_protocol
from hwlink.sim.render import Renderer
from hwlink.sim.world import World, WorldConfig, relative_truth, sensors

log = logging.getLogger(__name__)

BOUNDARY = b"rovlogframe"


@dataclass(frozen=True, slots=True)
class SimConfig:
    protocol: str = "pro4"
    seed: int = 0
    fps: float = 20.0
    http_port: int = 0
    link_path: str | None = None  # a symlink to the pty, like socat's link=
    jpeg_quality: int = 90
    watchdog_s: float = 1.0


class _Latest:
    """The newest frame and truth line; readers wait for a newer one (slow readers skip frames)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.seq = -1
        self.jpeg = b""
        self.truth = b""
        self.closed = False

    def publish(self, seq: int, jpeg: bytes, truth: bytes) -> None:
        with self._cond:
            self.seq, self.jpeg, self.truth = seq, jpeg, truth
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def wait_newer(self, seq: int, timeout: float = 1.0) -> tuple[int, bytes, bytes] | None:
        with self._cond:
            self._cond.wait_for(lambda: self.seq > seq or self.closed, timeout)
            if self.closed or self.seq <= seq:
                return None
            return self.seq, self.jpeg, self.truth


def _make_handler(latest: _Latest) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.0"

        def log_message(self, format: str, *args: Any) -> None:
            log.debug("http %s: " + format, self.address_string(), *args)

        def do_GET(self) -> None:
            if self.path.startswith("/camera.mjpg"):
                self._stream(mjpeg=True)
            elif self.path.startswith("/truth"):
                self._stream(mjpeg=False)
            else:
                self.send_error(404, "try /camera.mjpg or /truth")

        def _stream(self, mjpeg: bool) -> None:
            self.send_response(200)
            if mjpeg:
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=" + BOUNDARY.decode())
            else:
                self.send_header("Content-Type", "application/x-ndjson")
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            # a new camera client starts with the newest frame; a truth client with the next one
            seq = max(latest.seq - 1, -1) if mjpeg else latest.seq
            try:
                while True:
                    got = latest.wait_newer(seq)
                    if got is None:
                        if latest.closed:
                            return
                        continue
                    seq, jpeg, truth = got
                    if mjpeg:
                        head = (
                            b"--" + BOUNDARY + b"\r\nContent-Type: image/jpeg\r\n"
                            + b"Content-Length: %d\r\nX-Frame-Seq: %d\r\n\r\n" % (len(jpeg), seq)
                        )
                        self.wfile.write(head + jpeg + b"\r\n")
                    else:
                        self.wfile.write(truth + b"\n")
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError):
                return

    return Handler


class Simulator:
    """Runs the world in real time on the injected clock until :meth:`stop`."""

    def __init__(self, config: SimConfig, clock: Clock) -> None:
        link = Path(config.link_path) if config.link_path else None
        if link is not None and link.exists() and not link.is_symlink():  # (a typo'd device or a file: never deleted)
            raise ValueError(f"--link-path {link}: exists and is not a symlink: not replaced")
        self.config = config
        self.protocol: ProtocolSpec = get_protocol(config.protocol)
        self._clock = clock
        self.world = World(WorldConfig(seed=config.seed))
        self.renderer = Renderer(NOMINAL_PRO_CAMERA, seed=config.seed)
        self.renderer.prepare(self.world.fish)  # its templates built now (the finest takes 0.7 s), not mid-dive
        self._latest = _Latest()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._command: ThrusterCommand = STOP
        self._last_command_ns: int | None = None
        self.watchdog_trips = 0
        self.requests = 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.pty_path = os.ttyname(self._slave)
        self.link_path = self.pty_path
        if link is not None:
            if link.is_symlink():  # (an earlier simulator's, dangling or not)
                link.unlink()
            link.symlink_to(self.pty_path)
            self.link_path = str(link)
        self._http = ThreadingHTTPServer(("127.0.0.1", config.http_port), _make_handler(self._latest))
        self._http.daemon_threads = True
        host, port = self._http.server_address[:2]
        base = f"http://{host}:{port}"
        self.camera_url = f"{base}/camera.mjpg"
        self.truth_url = f"{base}/truth"
        self._threads: list[threading.Thread] = []

    def announce(self) -> str:
        """The one JSON line the CLI prints on start."""
        return json.dumps(
            {"link": self.link_path, "camera": self.camera_url, "truth": self.truth_url, "protocol": self.protocol.name}
        )

    def start(self) -> None:
        for target, name in ((self._http.serve_forever, "sim-http"), (self._serve_link, "sim-link")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        self._latest.close()
        if self._threads:  # (shutdown() waits for serve_forever to end: forever, if it never ran)
            self._http.shutdown()
        self._http.server_close()
        for t in self._threads:
            t.join(2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.config.link_path and Path(self.config.link_path).is_symlink():
            Path(self.config.link_path).unlink()

    # -- the vehicle's side of the tether ------------------------------------------------------------
    def _serve_link(self) -> None:
        parser = self.protocol.make_command_parser()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(self._master, 4096)
            except OSError as exc:
                log.warning("pty read failed: %s", exc)
                self._stop.wait(0.05)
                continue
            for frame in parser.data_received(data):
                with self._lock:
                    telemetry = sensors(self.world)
                with self._lock:
                    last = self._command
                command, reply = self.protocol.handle_request(frame, telemetry, last)
                self.requests += 1
                if command is not None:
                    with self._lock:
                        self._command = command
                        self._last_command_ns = self._clock.monotonic_ns()
                # pace the reply as the real baud rate would: the request and the reply on the wire
                self._stop.wait(self.protocol.wire_time_s(self.protocol.command_len + len(reply)))
                try:
                    os.write(self._master, reply)
                except OSError as exc:
                    log.warning("pty write failed: %s", exc)

    def _current_command(self) -> ThrusterCommand:
        with self._lock:
            last = self._last_command_ns
            if last is None:
                return STOP
            if self._clock.monotonic_ns() - last > self.config.watchdog_s * 1e9:
                if self._command != STOP:
                    self.watchdog_trips += 1
                    log.info("watchdog: no command for %.1f s, thrusters stopped", self.config.watchdog_s)
                self._command = STOP
            return self._command

    # -- world, camera, truth ------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> None:
        """Step, render and publish frames in real time until stopped (or for ``duration_s``)."""
        period = 1.0 / self.config.fps
        period_ns = round(period * 1e9)
        t0 = self._clock.monotonic_ns()
        seq = 0
        params = [int(cv2.IMWRITE_JPEG_QUALITY), self.config.jpeg_quality]
        while not self._stop.is_set():
            if duration_s is not None and seq * period >= duration_s:
                break
            delay = (t0 + seq * period_ns - self._clock.monotonic_ns()) / 1e9
            if delay > 0 and self._stop.wait(delay):
                break
            command = self._current_command()
            with self._lock:  # the link thread reads the world's sensors under this lock: held only to step it
                self.world.step(period, command)
                vehicle, fish, t_s = self.world.vehicle, self.world.fish, self.world.time_s  # frozen: a snapshot
                truth = relative_truth(self.world)
            # rendered outside the lock, so the vehicle keeps answering on the tether however long a frame takes
            frame = self.renderer.render_scene(vehicle, fish, t_s, self.world.config.bottom_depth_m,
                                               camera_offset_m=self.world.config.camera_forward_offset_m)  # fmt: skip
            render_ns = self._clock.now_ns()
            ok, jpeg = cv2.imencode(".jpg", frame, params)
            if not ok:
                log.error("JPEG encoding of frame %d failed", seq)
                continue
            record = dict(truth if isinstance(truth, dict) else truth.to_json_dict())
            record.update(
                frame_seq=seq,
                render_time_ns=render_ns,
                sim_time_s=round(t_s, 6),
                command={"port": command.port, "starboard": command.starboard, "vertical": command.vertical},
            )
            line = json.dumps(record, sort_keys=True, separators=(",", ":")).encode()
            self._latest.publish(seq, jpeg.tobytes(), line)
            seq += 1
