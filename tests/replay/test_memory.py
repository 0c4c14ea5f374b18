"""Memory is bounded by a chunk, not by the log: replay, ``--check`` and compare of a long log hold what a
short one does. Measured with tracemalloc (every Python and numpy allocation, deterministically), on
real MCAP files of two lengths, both long enough to fill the output's chunks and the reading's sort
batches (which come and go with the log, whatever its length). The camera is small so that frames cost
little: memory per frame is the outputs' and the bookkeeping's, as for the nominal camera."""

from __future__ import annotations

import gc
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from hwlink.camera_model import CameraIntrinsics
from hwlink.messages import STOP, Telemetry
from recorder import logformat as lf
from recorder.writer import LogWriter, WriterConfig
from replay.compare import compare
from replay.engine import replay

FRAME_NS = 50_000_000
SHORT, LONG = 1200, 3600  # frames: 1 and 3 minutes at 20 Hz
CAMERA = CameraIntrinsics(width=64, height=48, fx=55.4, fy=55.4, cx=31.5, cy=23.5)
# whole-log bookkeeping would hold, for the 2400 frames between them, about 2 KB a frame (--check's logged
# and replayed bytes) or many times that (compare's decoded outputs of both runs)
GROWTH_LIMIT = 3 * 2**19  # 1.5 MiB: a chunk read or written at a different point of the log
KEPT_LIMIT = 64 * 1024


def dive(path: Path, frames: int) -> None:
    """A fishless dive written straight to a log: frames (JPEG), compass, depth, thrusters and truth."""
    codec = lf.get_image_codec("jpeg")
    topics = {**lf.JSON_TOPICS, lf.TOPIC_IMAGE: codec.spec, lf.TOPIC_CALIBRATION: lf.CALIBRATION}
    w = LogWriter(path, topics, metadata={"log_format_version": "1"}, monotonic_ns=lambda: 0,
                  config=WriterConfig(flush_interval_s=float("inf")))  # fmt: skip
    w.write(lf.TOPIC_CALIBRATION, 0, 0, 0, lf.encode_calibration(CAMERA, 0))
    image = np.full((CAMERA.height, CAMERA.width, 3), 64, np.uint8)  # no contrast: the estimator's first stage
    jpeg = codec.encode(image, 0)
    for k in range(frames):
        t = 1 + k * FRAME_NS
        tel = Telemetry(heading_deg=float(k % 360), depth_m=2.0 + 0.001 * k)
        for topic, data in ((lf.TOPIC_COMPASS, lf.encode_compass(tel)), (lf.TOPIC_DEPTH, lf.encode_depth(tel))):
            assert data is not None
            w.write(topic, t, t, k, data)
        w.write(lf.TOPIC_THRUSTERS, t, t, k, lf.encode_thrusters(STOP, "idle"))
        w.write(lf.TOPIC_IMAGE, t + 500, t + 500, k, jpeg)
        truth = {"frame_seq": k, "render_time_ns": t, "fish_in_view": True,
                 "relative": {"range_m": 1.0, "bearing_deg": 0.5 * (k % 20), "z_m": 0.1}}  # fmt: skip
        w.write(lf.TOPIC_TRUTH, t, t, k, lf.TRUTH.encode(truth))
    w.close()


def traced(fn: Callable[[], object]) -> tuple[int, int]:
    """The peak of traced memory while ``fn`` ran, and what it still held after (its result kept alive)."""
    tracemalloc.start()
    try:
        fn()
        gc.collect()  # (garbage of cycles is not held: it merely waits for the collector)
        current, peak = tracemalloc.get_traced_memory()
        return peak, current
    finally:
        tracemalloc.stop()


def assert_bounded(measured: dict[int, tuple[int, int]]) -> None:
    (peak_s, kept_s), (peak_l, kept_l) = measured[SHORT], measured[LONG]
    assert peak_l - peak_s < GROWTH_LIMIT, measured
    assert kept_l - kept_s < KEPT_LIMIT, measured  # nothing of the log is kept once it is done


@pytest.fixture(scope="module")
def run_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """For each length: a log with live outputs, as ``rovlog run`` leaves one (a replay with its inputs)."""
    d = tmp_path_factory.mktemp("memory")
    out = {}
    for n in (SHORT, LONG):
        dive(d / f"dive{n}.mcap", n)
        replay([d / f"dive{n}.mcap"], d / f"run{n}.mcap", with_inputs=True)
        out[n] = d / f"run{n}.mcap"
    return out


def test_replay_with_check_holds_no_more_for_a_longer_log(run_logs: dict[int, Path], tmp_path: Path) -> None:
    peaks: dict[int, tuple[int, int]] = {}
    for n, log in run_logs.items():
        res = None

        def go(log: Path = log, n: int = n) -> None:
            nonlocal res
            res = replay([log], tmp_path / f"check{n}.mcap", check=True)

        peaks[n] = traced(go)
        assert res is not None and res.frames == n and res.had_live_outputs and res.divergence is None
    assert_bounded(peaks)


def test_compare_holds_no_more_for_a_longer_log(run_logs: dict[int, Path], tmp_path: Path) -> None:
    peaks: dict[int, tuple[int, int]] = {}
    for n, log in run_logs.items():
        other = tmp_path / f"again{n}.mcap"
        replay([log], other)
        cmp = None

        def go(log: Path = log, other: Path = other) -> None:
            nonlocal cmp
            cmp = compare(log, other, truth_from=[log], report_points=100)

        peaks[n] = traced(go)
        assert cmp is not None and cmp.within_tolerance
        assert cmp.frames_common[lf.TOPIC_TRACK] == n and cmp.truth is not None
        assert cmp.truth["a"]["observation_frames_in_view"] == n
    assert_bounded(peaks)
