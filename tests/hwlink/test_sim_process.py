"""``rovlog sim`` as a real process: its announcement, its camera stream, its truth stream, its signals."""

from __future__ import annotations

import json
import signal
import time
import urllib.request

import cv2
import pytest

from tests.conftest import SimProcess


def _truth(url: str, n: int) -> list[dict]:
    out = []
    with urllib.request.urlopen(url, timeout=5) as resp:
        for raw in resp:
            out.append(json.loads(raw))
            if len(out) >= n:
                return out
    return out


def test_announces_one_json_line_and_streams_camera_and_truth(sim: SimProcess) -> None:
    assert set(sim.announce) == {"link", "camera", "truth", "protocol"}
    assert sim.protocol == "pro4" and sim.link.startswith("/dev/")
    cap = cv2.VideoCapture(sim.camera)
    assert cap.isOpened()
    t0 = time.monotonic()
    shapes = []
    for _ in range(20):
        ok, frame = cap.read()
        assert ok
        shapes.append(frame.shape)
    rate = 19 / (time.monotonic() - t0)
    cap.release()
    assert set(shapes) == {(480, 640, 3)}
    assert 12 < rate < 30  # 20 Hz, and the first frame arrives at once
    lines = _truth(sim.truth, 5)
    seqs = [t["frame_seq"] for t in lines]
    assert seqs == list(range(seqs[0], seqs[0] + 5))
    t = lines[0]
    assert {"range_m", "bearing_deg", "z_m"} <= set(t["relative"])
    assert isinstance(t["fish_in_view"], bool) and t["render_time_ns"] > 0
    assert {"x_m", "y_m", "depth_m", "heading_deg"} <= set(t["vehicle"])
    assert {"length_m", "tail_len_m", "body_line_w_m"} <= set(t["fish"])
    assert sim.proc.stdout is not None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_stops_cleanly_on_signals(sim_factory: type[SimProcess], sig: signal.Signals) -> None:
    s = sim_factory("--seed", "9")
    _truth(s.truth, 2)
    s.proc.send_signal(sig)
    assert s.proc.wait(10) == 0
    assert s.proc.stdout is not None and s.proc.stdout.read() == ""  # exactly one line was printed


def test_seed_makes_the_world_repeatable(sim_factory: type[SimProcess]) -> None:
    a, b, c = sim_factory("--seed", "21"), sim_factory("--seed", "21"), sim_factory("--seed", "22")
    fa, fb, fc = (_truth(s.truth, 1)[0]["fish"] for s in (a, b, c))
    assert fa["length_m"] == fb["length_m"] and fa["tail_len_m"] == fb["tail_len_m"]
    assert fa["tail_len_m"] != fc["tail_len_m"]
