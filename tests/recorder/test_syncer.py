"""A log's bytes put on the disk as it is written (recorder.syncer, LogWriter's ``sync``): real files, real
``fdatasync`` calls, and a real error (``/dev/null`` cannot be synced: EINVAL)."""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

import pytest

from hwlink.clock import ManualClock
from recorder import logformat as lf
from recorder.syncer import Syncer
from recorder.writer import LogWriter, WriterConfig


def test_a_requested_sync_is_done_in_its_own_thread_and_close_syncs_once_more(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    with open(path, "wb") as f:
        s = Syncer(f.fileno(), path)
        assert s.wait_idle(0) and s.syncs == 0  # (nothing asked: nothing done)
        f.write(b"x" * 100_000)
        f.flush()
        s.request()
        assert s.wait_idle(30) and s.syncs == 1 and s.error is None
        for _ in range(5):
            s.request()
        assert s.wait_idle(30) and 2 <= s.syncs <= 6  # (requests while one runs are covered by the next)
        thread = s._thread
        s.close()
        assert not thread.is_alive() and s.error is None
        done = s.syncs
        s.close()  # (twice: nothing more)
        assert s.syncs == done


def test_a_file_the_os_cannot_sync_is_said_once_naming_it(caplog: pytest.LogCaptureFixture) -> None:
    fd = os.open("/dev/null", os.O_WRONLY)
    try:
        with caplog.at_level(logging.WARNING, logger="recorder.syncer"):
            s = Syncer(fd, Path("/dev/null"))
            for _ in range(3):
                s.request()
                assert s.wait_idle(30)
            s.close()
    finally:
        os.close(fd)
    assert s.syncs == 0 and s.error is not None
    assert s.error.startswith("/dev/null: the OS could not put the log's bytes on the disk (fdatasync: Invalid argument)")
    assert [r.getMessage() for r in caplog.records] == [s.error]  # (once, however often it failed)


def _write_dive(path: Path, sync: bool) -> LogWriter:
    w = LogWriter(path, lf.JSON_TOPICS, metadata={"log_format_version": "1"},
                  monotonic_ns=ManualClock().monotonic_ns, config=WriterConfig(sync=sync))  # fmt: skip
    seen = [0]
    for i in range(50):
        w.write(lf.TOPIC_COMPASS, i, i, i, lf.COMPASS.encode({"heading_deg": float(i)}))
        if i % 10 == 9:
            w.flush()  # (a chunk closed, as the timer closes them)
            assert w.wait_synced(30)
            seen.append(w.syncs)
    # (the file's start is synced too, perhaps together with the first chunk's: one sync covers every
    # request made before it began)
    assert all(a < b for a, b in zip(seen, seen[1:], strict=False)) if sync else set(seen) == {0}
    w.close()
    return w


def test_a_synced_log_is_the_same_log_and_leaves_no_thread(tmp_path: Path) -> None:
    before = threading.active_count()
    synced = _write_dive(tmp_path / "synced.mcap", sync=True)
    plain = _write_dive(tmp_path / "plain.mcap", sync=False)
    assert (tmp_path / "synced.mcap").read_bytes() == (tmp_path / "plain.mcap").read_bytes()
    assert synced.sync_problems == [] and plain.sync_problems == []
    assert threading.active_count() == before


def test_a_writer_whose_file_cannot_be_synced_says_so_and_writes_all_the_same(tmp_path: Path) -> None:
    w = LogWriter(Path("/dev/null"), lf.JSON_TOPICS, metadata={}, monotonic_ns=ManualClock().monotonic_ns,
                  config=WriterConfig(sync=True))  # fmt: skip
    w.write(lf.TOPIC_COMPASS, 1, 1, 0, lf.COMPASS.encode({"heading_deg": 1.0}))
    w.flush()
    assert w.wait_synced(30)
    w.close()
    assert w.messages == 1 and len(w.sync_problems) == 1 and "/dev/null: the OS could not put" in w.sync_problems[0]
