"""The simulator in this process: its threads, its pty, its camera loop."""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any

import pytest

from hwlink.clock import MonotonicClock
from hwlink.link import LinkConfig, RovLink, TelemetrySample
from hwlink.protocols import get_protocol
from hwlink.sim.server import SimConfig, Simulator
from tests.hwlink.test_link import Collector


def test_the_vehicle_answers_on_the_tether_while_a_frame_is_being_rendered() -> None:
    # a slow frame (a template built, a loaded machine) must not hold up the link: the world is stepped
    # under the lock the link's replies read it with, the frame is rendered outside it
    sim = Simulator(SimConfig(seed=3), MonotonicClock())
    rendering, release = threading.Event(), threading.Event()
    render_scene = sim.renderer.render_scene

    def slow_frame(*args: Any, **kwargs: Any) -> Any:
        rendering.set()
        release.wait(20.0)
        return render_scene(*args, **kwargs)

    sim.renderer.render_scene = slow_frame  # type: ignore[method-assign]
    sim.start()
    world = threading.Thread(target=sim.run, name="sim-world", daemon=True)
    world.start()
    sink = Collector()
    link = RovLink(sim.link_path, get_protocol("pro4"), clock=MonotonicClock(), sink=sink,
                   config=LinkConfig(rate_hz=20))  # fmt: skip
    try:
        assert rendering.wait(10.0)
        link.start()
        assert sink.wait_for(lambda: len(sink.of(TelemetrySample)) >= 5, timeout=10.0)
        assert not release.is_set()  # every one of them answered while the first frame was still rendering
    finally:
        release.set()
        link.stop()
        sim.stop()
        world.join(5.0)
    assert not world.is_alive()


def test_a_simulator_never_started_stops_at_once() -> None:
    sim = Simulator(SimConfig(seed=3), MonotonicClock())
    stopper = threading.Thread(target=sim.stop, daemon=True)
    stopper.start()
    stopper.join(10.0)
    assert not stopper.is_alive()  # (it used to wait for an HTTP server loop that never ran)


def test_link_path_replaces_a_symlink_but_never_a_file(tmp_path: Path) -> None:
    precious = tmp_path / "ttyUSB0"
    precious.write_text("not a link")
    with pytest.raises(ValueError, match="exists and is not a symlink: not replaced"):
        Simulator(SimConfig(seed=3, link_path=str(precious)), MonotonicClock())
    assert precious.read_text() == "not a link"
    stale = tmp_path / "rov"
    stale.symlink_to(tmp_path / "gone")  # an earlier simulator's, dangling
    sim = Simulator(SimConfig(seed=3, link_path=str(stale)), MonotonicClock())
    try:
        assert stale.is_symlink() and os.readlink(stale) == sim.pty_path
    finally:
        sim.stop()
    assert not stale.exists() and not stale.is_symlink()
