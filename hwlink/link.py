"""``RovLink``: the topside end of the tether's serial link.

Opens any pyserial URL or device path (``/dev/ttyUSB0``, ``socket://host:port``, a pty), runs the
request/reply loop of the chosen protocol at a fixed rate on its own thread, delivers timestamped
telemetry and the commands actually sent, and survives the port vanishing and coming back.

The framing parser (see :mod:`hwlink.framing`) only receives bytes; this module owns the I/O.
Time comes from an injected :class:`hwlink.clock.Clock`.
"""

from __future__ import annotations

import logging
import termios
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import serial

from hwlink.clock import Clock
from hwlink.messages import STOP, Telemetry, ThrusterCommand
from hwlink.protocols import ProtocolSpec

log = logging.getLogger(__name__)

# What a port that vanished (unplugged adapter, closed pty, dropped socket) raises from pyserial's calls.
PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, termios.error)


@dataclass(frozen=True, slots=True)
class TelemetrySample:
    """One vehicle reply. ``cycle`` numbers request cycles, so missing cycles (timeouts) show as gaps."""

    t_ns: int
    cycle: int
    telemetry: Telemetry
    aux: bool = False


@dataclass(frozen=True, slots=True)
class CommandSample:
    """A thruster command as written to the wire, with who asked for it."""

    t_ns: int
    cycle: int
    command: ThrusterCommand
    source: str
    seq: int = 0  # commands sent so far (cycles that carried a command), so gaps are lost commands only
    tag: int | None = None  # the caller's tag for this command (the live loop: the camera frame it answers)


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """A change of link state: ``connected``, ``disconnected``, ``no-reply``, ``replying``, ``closed``."""

    t_ns: int
    state: str
    message: str
    counters: dict[str, int] = field(default_factory=dict)


LinkMessage = TelemetrySample | CommandSample | LinkEvent
Sink = Callable[[LinkMessage], None]
PortOpener = Callable[[str, int], Any]


def open_serial(url: str, baudrate: int) -> serial.SerialBase:
    """Open a pyserial URL or device path, 8-N-1, non-blocking-ish reads."""
    return serial.serial_for_url(
        url, baudrate=baudrate, bytesize=8, parity="N", stopbits=1, timeout=0.005, write_timeout=1.0
    )


@dataclass(frozen=True, slots=True)
class LinkConfig:
    rate_hz: float = 20.0
    reply_timeout_s: float | None = None  # None: derived from the protocol's wire time
    aux_period_s: float = 1.0  # PRO 4: a full CSR read this often (tether voltage); 0 disables
    reconnect_s: float = 0.5
    no_reply_after: int = 5  # consecutive timeouts before the link is reported as not replying


class RovLink:
    """Request/reply loop over a serial port. Thread-safe ``set_command``; callbacks run on the link thread."""

    def __init__(
        self,
        url: str,
        protocol: ProtocolSpec,
        *,
        clock: Clock,
        sink: Sink,
        config: LinkConfig | None = None,
        opener: PortOpener = open_serial,
    ) -> None:
        self.url = url
        self.protocol = protocol
        self.config = config or LinkConfig()
        self._clock = clock
        self._sink = sink
        self._opener = opener
        self._lock = threading.Lock()
        self._command: ThrusterCommand = STOP
        self._source = "idle"
        self._tag: int | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: Any = None
        self._parser = protocol.make_reply_parser()
        self.state = "closed"
        self.cycles = 0
        self.replies = 0
        self.reconnects = 0
        self.write_errors = 0
        self.commands_sent = 0
        self._consecutive_timeouts = 0
        self._reply_timeout = self.config.reply_timeout_s or self._default_timeout(protocol.cycle_wire_time_s)
        aux_wire = protocol.aux_cycle_wire_time_s
        self._aux_timeout = self.config.reply_timeout_s or self._default_timeout(aux_wire or 0.0)

    def _default_timeout(self, wire_s: float) -> float:
        """Wait for a reply at most until the next cycle is due, but never less than the wire time + 5 ms."""
        period = 1.0 / self.config.rate_hz
        return max(min(0.9 * period, wire_s + 0.04), wire_s + 0.005)

    # -- control -------------------------------------------------------------------------------------
    def set_command(
        self, command: ThrusterCommand, source: str = "manual", *, tag: int | None = None, send_now: bool = False
    ) -> None:
        """The command for the next cycles. ``send_now`` starts a cycle at once instead of at the next tick
        (the live loop: a fresh command goes out within one wire time, not up to a period later)."""
        with self._lock:
            self._command = command.clamped()
            self._source = source
            self._tag = tag
        if send_now:
            self._wake.set()

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("RovLink already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"rovlink:{self.url}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the loop; the last thing sent is a stop command when the port is open."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def counters(self) -> dict[str, int]:
        c = self._parser.stats.as_dict()
        c.update(
            cycles=self.cycles, replies=self.replies, reconnects=self.reconnects, write_errors=self.write_errors
        )
        return c

    # -- loop ------------------------------------------------------------------------------------------
    def _emit_event(self, state: str, message: str) -> None:
        self.state = state
        log.info("link %s: %s", state, message)
        self._sink(LinkEvent(self._clock.now_ns(), state, message, self.counters()))

    def _open(self) -> bool:
        try:
            self._port = self._opener(self.url, self.protocol.baudrate)
        except (*PORT_ERRORS, ValueError) as exc:
            if self.state != "disconnected":
                self._emit_event("disconnected", f"cannot open {self.url}: {exc}")
            return False
        self._parser.reset()
        self._consecutive_timeouts = 0
        if self.state == "disconnected":
            self.reconnects += 1
            self._emit_event("connected", f"reconnected to {self.url} ({self.protocol.name})")
        else:
            self._emit_event("connected", f"opened {self.url} ({self.protocol.name}, {self.protocol.baudrate} baud)")
        return True

    def _close(self, reason: str) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except PORT_ERRORS as exc:
                log.debug("closing %s: %s", self.url, exc)
        self._emit_event("disconnected", reason)

    def _run(self) -> None:
        """The loop. Idle, it cycles on its own timer (one cycle a second is a full CSR read on PRO 4).
        Driven (``send_now`` within the last two periods: the live loop sends a command per camera
        frame), it sends each command the moment it arrives and puts the slow full CSR read right after
        one, so a frame's command never waits behind it; its own timer then only reads, never resends."""
        period_ns = round(1e9 / self.config.rate_hz)
        aux_period_ns = round(self.config.aux_period_s * 1e9) if self.config.aux_period_s > 0 else 0
        next_ns = self._clock.monotonic_ns()
        last_aux_ns = next_ns
        last_wake_ns: int | None = None
        woken = False
        try:
            while not self._stop.is_set():
                if self._port is None and not self._open():
                    self._stop.wait(self.config.reconnect_s)
                    continue
                now = self._clock.monotonic_ns()
                if woken:
                    last_wake_ns = now
                driven = last_wake_ns is not None and now - last_wake_ns < 2 * period_ns
                aux_due = bool(aux_period_ns) and now - last_aux_ns >= aux_period_ns
                idle_aux = aux_due and not driven and not woken  # idle: the read replaces a command cycle
                try:
                    if woken or not driven:
                        self._cycle(idle_aux)
                    # only right after this iteration's command cycle: on a driven link's own timer tick the
                    # slow read would sit where the next frame's command lands, and that command waits for it
                    after_command = woken and aux_due and not idle_aux and not self._wake.is_set()
                    if after_command:
                        self._cycle(True)  # driven: the read goes right after the command
                    if idle_aux or after_command:
                        last_aux_ns = now
                except PORT_ERRORS as exc:
                    self._close(f"port lost: {exc}")
                    continue
                next_ns += period_ns
                now = self._clock.monotonic_ns()
                if next_ns < now:  # late: do not try to catch up in a burst
                    next_ns = now
                woken = self._wake.wait((next_ns - now) / 1e9)
                if woken:  # a fresh command: a command cycle now, and the period restarts from here
                    self._wake.clear()
                    next_ns = self._clock.monotonic_ns()
        finally:
            self._shutdown()

    def _shutdown(self) -> None:
        if self._port is not None:
            try:
                self._port.write(self.protocol.encode_command(STOP))
                self._port.flush()
            except PORT_ERRORS as exc:
                log.debug("final stop command not sent: %s", exc)
            self._close("link stopped")
        self.state = "closed"

    def _cycle(self, aux_due: bool) -> None:
        self.cycles += 1
        cycle = self.cycles
        aux = self.protocol.encode_aux_request() if aux_due else None
        if aux is not None:
            request = aux
        else:
            with self._lock:
                command, source, tag = self._command, self._source, self._tag
                self._tag = None  # a tag marks the first sending of a command only
            request = self.protocol.encode_command(command)
        self._port.reset_input_buffer()
        self._port.write(request)
        if aux is None:
            self.commands_sent += 1
            self._sink(CommandSample(self._clock.now_ns(), cycle, command, source, self.commands_sent, tag))
        telemetry = self._await_reply(self._aux_timeout if aux is not None else self._reply_timeout)
        if telemetry is None:
            self._parser.timeout()
            self._consecutive_timeouts += 1
            if self._consecutive_timeouts == self.config.no_reply_after:
                self._emit_event("no-reply", f"no reply for {self._consecutive_timeouts} cycles")
            return
        if self._consecutive_timeouts >= self.config.no_reply_after:
            self._emit_event("connected", "vehicle replying again")
        self._consecutive_timeouts = 0
        self.replies += 1
        self._sink(TelemetrySample(self._clock.now_ns(), cycle, telemetry, aux=aux is not None))

    def _await_reply(self, timeout_s: float) -> Telemetry | None:
        deadline = self._clock.monotonic_ns() + round(timeout_s * 1e9)
        port = self._port
        while self._clock.monotonic_ns() < deadline:
            data = port.read(max(1, port.in_waiting))
            if not data:
                continue
            for frame in self._parser.data_received(data):
                telemetry = self.protocol.reply_to_telemetry(frame)
                if telemetry is not None:
                    return telemetry
        return None
