"""RovLink against the simulator on a real pty (pyserial), and against a misbehaving peer."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import threading
import time
import tty
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from hwlink.clock import MonotonicClock
from hwlink.link import CommandSample, LinkConfig, LinkEvent, LinkMessage, RovLink, TelemetrySample
from hwlink.messages import Telemetry, ThrusterCommand
from hwlink.protocols import get_protocol
from tests.conftest import SimProcess


class Collector:
    def __init__(self) -> None:
        self.items: list[LinkMessage] = []
        self.lock = threading.Lock()

    def __call__(self, msg: LinkMessage) -> None:
        with self.lock:
            self.items.append(msg)

    def of(self, kind: type) -> list:
        with self.lock:
            return [m for m in self.items if isinstance(m, kind)]

    def wait_for(self, pred, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(0.02)
        return False


@contextlib.contextmanager
def pty_vehicle(proto: Any, respond: Callable[[Any], bytes]) -> Iterator[str]:
    """A 'vehicle' on a pty: each request frame the protocol's command parser finds is answered with
    ``respond(frame)`` at once. Yields the port's path; stops and closes everything on exit."""
    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()

    def peer() -> None:
        parser = proto.make_command_parser()
        while not stop.is_set():
            try:
                data = os.read(master, 4096)
            except OSError:
                return
            for frame in parser.data_received(data):
                try:
                    os.write(master, respond(frame))
                except OSError:
                    return

    t = threading.Thread(target=peer, daemon=True)
    t.start()
    try:
        yield os.ttyname(slave)
    finally:
        stop.set()
        os.write(slave, b"\x00")  # wake the peer's blocking read so it sees stop
        t.join(2)
        os.close(slave)
        os.close(master)


def _truth_lines(url: str, n: int) -> list[dict]:
    out = []
    with urllib.request.urlopen(url, timeout=5) as resp:
        for raw in resp:
            out.append(json.loads(raw))
            if len(out) >= n:
                break
    return out


@pytest.mark.parametrize("protocol", ["pro4", "pro3"])
def test_link_polls_and_commands_the_simulator(sim_factory: type[SimProcess], protocol: str) -> None:
    sim = sim_factory("--protocol", protocol, "--seed", "1")
    sink = Collector()
    link = RovLink(sim.link, get_protocol(protocol), clock=MonotonicClock(), sink=sink, config=LinkConfig(rate_hz=25))
    link.start()
    try:
        assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= 25)
        link.set_command(ThrusterCommand(port=0.5, starboard=0.5, vertical=0.2), source="manual")
        # the simulated vehicle obeys: its truth stream reports the command it is executing
        deadline = time.monotonic() + 10
        seen = None
        while time.monotonic() < deadline:
            seen = _truth_lines(sim.truth, 2)[-1]["command"]
            if seen["port"] > 0.45:
                break
        assert seen is not None and seen["port"] == pytest.approx(0.5, abs=0.01)
        assert seen["vertical"] == pytest.approx(0.2, abs=0.01)
    finally:
        link.stop()
    tel = sink.of(TelemetrySample)
    assert all(0 <= s.telemetry.heading_deg < 360 for s in tel)
    cmds = sink.of(CommandSample)
    assert cmds[0].source == "idle" and cmds[-1].source == "manual"
    c = link.counters()
    assert c["frames_ok"] >= 25 and c["checksum_errors"] == 0
    times = [s.t_ns for s in tel]
    assert times == sorted(times)
    rate = (len(times) - 1) / ((times[-1] - times[0]) / 1e9)
    assert 15 < rate < 30
    states = [e.state for e in sink.of(LinkEvent)]
    assert states[0] == "connected" and states[-1] == "disconnected"


def test_watchdog_stops_thrusters_when_commands_stop(sim_factory: type[SimProcess]) -> None:
    sim = sim_factory("--seed", "2")
    sink = Collector()
    link = RovLink(sim.link, get_protocol("pro4"), clock=MonotonicClock(), sink=sink)
    link.start()
    link.set_command(ThrusterCommand(port=0.6, starboard=0.6))
    try:
        assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= 10)
        assert _truth_lines(sim.truth, 1)[0]["command"]["port"] == pytest.approx(0.6, abs=0.01)
    finally:
        link._stop.set()  # stop the loop without the courtesy stop command: a cut tether
        link._thread.join(3)  # type: ignore[union-attr]
    time.sleep(1.5)
    assert _truth_lines(sim.truth, 1)[0]["command"]["port"] == 0.0


def test_link_survives_the_port_vanishing_and_coming_back(sim_factory: type[SimProcess], tmp_path: Path) -> None:
    path = str(tmp_path / "rov")
    first = sim_factory("--seed", "5", "--link-path", path)
    sink = Collector()
    link = RovLink(path, get_protocol("pro4"), clock=MonotonicClock(), sink=sink,
                   config=LinkConfig(reconnect_s=0.2))  # fmt: skip
    link.start()
    try:
        assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= 10)
        first.stop()
        assert sink.wait_for(lambda: any(e.state == "disconnected" for e in sink.of(LinkEvent)))
        before = len(sink.of(TelemetrySample))
        sim_factory("--seed", "6", "--link-path", path)
        assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= before + 10, timeout=15)
    finally:
        link.stop()
    events = [(e.state, e.message) for e in sink.of(LinkEvent)]
    assert any(s == "connected" and "reconnected" in m for s, m in events), events
    assert link.reconnects >= 1


def test_garbage_from_the_peer_is_counted_not_fatal() -> None:
    """A 'vehicle' that answers noise, then a valid reply: the link counts and keeps going."""
    proto = get_protocol("pro4")
    good = proto.encode_reply(Telemetry(heading_deg=12.3))
    n = itertools.count(1)

    def respond(_frame: Any) -> bytes:
        return (b"\xfd\xdf\x01\x05\x00\x22\x99" + os.urandom(30)) if next(n) % 2 else (b"\x00\xfd" + good)

    sink = Collector()
    with pty_vehicle(proto, respond) as path:
        link = RovLink(path, proto, clock=MonotonicClock(), sink=sink, config=LinkConfig(aux_period_s=0))
        link.start()
        try:
            assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= 5)
        finally:
            link.stop()
    c = link.counters()
    assert c["checksum_errors"] >= 3 and c["resyncs"] >= 3 and c["timeouts"] >= 3
    assert all(s.telemetry.heading_deg == pytest.approx(12.3) for s in sink.of(TelemetrySample))


def test_link_over_a_socket_url() -> None:
    """pyserial's socket:// transport: a vehicle (the protocol's own vehicle side) behind a TCP port."""
    import socket

    proto = get_protocol("pro3")
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    stop = threading.Event()

    def vehicle() -> None:
        conn, _ = server.accept()
        conn.settimeout(0.2)
        parser = proto.make_command_parser()
        with conn:
            while not stop.is_set():
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                if not data:
                    return
                for frame in parser.data_received(data):
                    _, reply = proto.handle_request(frame, Telemetry(heading_deg=90.0, depth_m=1.5))
                    conn.sendall(reply)

    t = threading.Thread(target=vehicle, daemon=True)
    t.start()
    sink = Collector()
    link = RovLink(f"socket://127.0.0.1:{port}", proto, clock=MonotonicClock(), sink=sink)
    link.start()
    try:
        assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= 10)
    finally:
        link.stop()
        stop.set()
        t.join(2)
        server.close()
    tel = sink.of(TelemetrySample)[-1].telemetry
    assert tel.heading_deg == pytest.approx(90.0, abs=1.0) and tel.depth_m == pytest.approx(1.5, abs=0.1)


def test_send_now_writes_a_fresh_command_within_a_wire_time(sim: SimProcess) -> None:
    sink = Collector()
    clock = MonotonicClock()
    link = RovLink(sim.link, get_protocol("pro4"), clock=clock, sink=sink, config=LinkConfig(rate_hz=4))
    link.start()
    try:
        assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= 2)
        delays = []
        for tag in range(5):
            time.sleep(0.07)  # somewhere inside the 250 ms period
            t0 = clock.now_ns()
            link.set_command(ThrusterCommand(port=0.1 * tag), source="controller", tag=tag, send_now=True)
            assert sink.wait_for(lambda tag=tag: any(c.tag == tag for c in sink.of(CommandSample)), timeout=2)
            sent = next(c for c in sink.of(CommandSample) if c.tag == tag)
            delays.append((sent.t_ns - t0) / 1e6)
    finally:
        link.stop()
    assert max(delays) < 60, delays  # not up to a 250 ms period later
    tagged = [c for c in sink.of(CommandSample) if c.tag is not None]
    assert [c.tag for c in tagged] == list(range(5))  # each tag marks only the first sending


def test_a_driven_links_slow_read_goes_right_after_a_command() -> None:
    """The live loop sends one command per frame (``send_now``). The PRO 4 full CSR read (22 ms of wire at
    115200 baud) must follow one of those commands at once — never start on the link's own timer tick
    between frames, where the next frame's command would wait behind it. A pty has no baud rate and the
    peer answers at once, so the read follows its command by a scheduling delay, against the 100 ms a
    timer-tick read would lag here."""
    proto = get_protocol("pro4")
    tel = Telemetry(heading_deg=45.0, depth_m=2.0)
    sink = Collector()
    with pty_vehicle(proto, lambda frame: proto.handle_request(frame, tel)[1]) as path:
        # the link's period 100 ms, a frame's command every 150 ms: the link stays driven (a command within
        # two periods), and its own tick falls between two commands, 50 ms before the next
        cfg = LinkConfig(rate_hz=10, aux_period_s=0.45)
        link = RovLink(path, proto, clock=MonotonicClock(), sink=sink, config=cfg)
        link.start()
        try:
            assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= 2)
            for tag in range(28):  # 4.2 s of frames, each command sent at once
                link.set_command(ThrusterCommand(port=0.01 * tag), source="controller", tag=tag, send_now=True)
                time.sleep(0.15)
        finally:
            link.stop()
    items = list(sink.items)
    driven = [i for i, m in enumerate(items) if isinstance(m, CommandSample) and m.tag is not None]
    aux = [i for i in range(driven[1], driven[-1]) if isinstance(items[i], TelemetrySample) and items[i].aux]
    assert len(aux) >= 4  # about one per 0.45 s of driving
    for i in aux:
        cmd = next(items[j] for j in range(i - 1, -1, -1) if isinstance(items[j], CommandSample))
        assert (items[i].t_ns - cmd.t_ns) / 1e6 < 60.0, "full CSR read started on a timer tick, not after a command"
