"""The command line's progress display: a bar per log, a line per finished log. A clock given by the test,
so every figure is known."""

from __future__ import annotations

import io

from rovlog.progress import JobsProgress, ProgressBar


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _last(out: io.StringIO) -> str:
    return out.getvalue().split("\r")[-1]


def test_the_bar_shows_the_share_done_the_rate_and_the_eta() -> None:
    clock, out = Clock(), io.StringIO()
    bar = ProgressBar("dive.mcap", 400, clock=clock, stream=out)
    clock.now = 10.0
    bar.update(100, 1000)
    assert _last(out) == "dive.mcap: [#######-----------------------]  25.0 % 100/400 frames,   10.0/s, ETA    30 s"
    clock.now = 50.0
    bar.close(400)
    assert _last(out).startswith("dive.mcap: 400 frames in 50.0 s") and out.getvalue().endswith("\n")


def test_without_a_total_the_bar_counts() -> None:
    clock, out = Clock(), io.StringIO()
    bar = ProgressBar("cut.mcap", None, clock=clock, stream=out)
    clock.now = 4.0
    bar.update(20, 300)
    assert _last(out) == "cut.mcap: 20 frames, 300 messages,    5.0 frames/s"


def test_a_wait_for_the_hash_is_said_and_left_out_of_the_rate() -> None:
    clock, out = Clock(), io.StringIO()
    bar = ProgressBar("long.mcap", 200, clock=clock, stream=out)
    clock.now = 1.0
    bar.update(10, 100)  # 10 frames/s
    for t, done in ((2.0, 0), (2.1, 30 << 20), (2.5, 60 << 20), (3.0, 67 << 20)):
        clock.now = t
        bar.hashing(done, 67 << 20)
    said = [s.strip() for s in out.getvalue().split("\r") if "SHA-256" in s]
    assert said == ["long.mcap: taking its SHA-256 (not in the hash cache): 0 of 67 MiB",
                    "long.mcap: taking its SHA-256 (not in the hash cache): 60 of 67 MiB",
                    "long.mcap: taking its SHA-256 (not in the hash cache): 67 of 67 MiB"]  # fmt: skip
    clock.now = 4.0
    bar.update(30, 300)  # 30 frames in 4 s, of which 1 s waiting for the hash (2.0 to 3.0)
    assert "30/200 frames,   10.0/s, ETA    17 s" in _last(out)
    clock.now = 5.0
    bar.close(30)
    assert "30 frames in 5.0 s" in _last(out)  # (the closing line: the whole time, waits and all)


def test_a_short_wait_for_the_hash_is_not_said() -> None:
    clock, out = Clock(), io.StringIO()
    bar = ProgressBar("short.mcap", 10, clock=clock, stream=out)
    for t, done in ((1.0, 0), (1.05, 1 << 20), (1.1, 2 << 20)):  # 2 MiB in 0.1 s: over before it could be read
        clock.now = t
        bar.hashing(done, 2 << 20)
    assert out.getvalue() == ""


def test_a_line_per_finished_log_with_the_runs_eta() -> None:
    clock, out = Clock(), io.StringIO()
    lines = JobsProgress(3, clock=clock, stream=out)
    clock.now = 2.0
    lines.finished({"inputs": ["/d/a.mcap"], "error": None, "frames": 82, "seconds": 1.94})
    clock.now = 3.0
    lines.finished({"inputs": ["/d/b.mcap"], "error": "b.mcap: not an MCAP file", "seconds": 0.01})
    clock.now = 4.5
    lines.finished({"inputs": ["/d/c.mcap"], "error": None, "frames": 10, "seconds": None})
    assert out.getvalue().splitlines() == ["[1/3] a.mcap: 82 frames in 1.9 s; ETA 4 s",
                                           "[2/3] b.mcap: unreadable in 0.0 s; ETA 2 s",
                                           "[3/3] c.mcap: 10 frames; ETA 0 s"]  # fmt: skip
