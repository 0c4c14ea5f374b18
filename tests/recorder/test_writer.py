"""LogWriter: chunks closed on a timer, split series, sticky topics, unwritable outputs."""

from __future__ import annotations

import hashlib
import io
import os
import resource
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, ChunkIndex, MessageIndex
from mcap.stream_reader import StreamReader

from hwlink.camera_model import NOMINAL_PRO_CAMERA
from hwlink.clock import ManualClock
from recorder import logformat as lf
from recorder.digest import FileDigest, HashCache
from recorder.errors import UnwritableOutput
from recorder.info import log_info
from recorder.writer import LogWriter, WriterConfig, check_writable
from tests.conftest import limited_to

TOPICS = {**lf.JSON_TOPICS, lf.TOPIC_CALIBRATION: lf.CALIBRATION}


def _compass(i: int) -> bytes:
    return lf.COMPASS.encode({"heading_deg": float(i % 360)})


def _readable_messages(path: Path) -> int:
    return sum(1 for _ in lf.iter_log(path))


def test_chunks_close_on_timer_so_a_kill_loses_at_most_a_second(tmp_path: Path) -> None:
    clock = ManualClock()
    path = tmp_path / "t.mcap"
    w = LogWriter(path, TOPICS, metadata={"k": "v"}, monotonic_ns=clock.monotonic_ns)
    for i in range(10):  # 10 Hz telemetry: tiny, far below the 1 MiB chunk size
        w.write(lf.TOPIC_COMPASS, i * 100_000_000, i * 100_000_000, i, _compass(i))
        clock.advance(0.1)
    w.tick()
    # the writer was never closed: what is on disk now is what a SIGKILL would leave
    assert _readable_messages(path) == 10
    for i in range(10, 15):
        w.write(lf.TOPIC_COMPASS, i * 100_000_000, i * 100_000_000, i, _compass(i))
        clock.advance(0.1)
    assert _readable_messages(path) == 10  # the open chunk is younger than a second
    w.close()
    assert _readable_messages(path) == 15
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 15


def test_split_by_duration_gives_complete_numbered_files_with_sticky_calibration(tmp_path: Path) -> None:
    clock = ManualClock()
    path = tmp_path / "dive.mcap"
    w = LogWriter(
        path, TOPICS, metadata={"log_format_version": "1"}, monotonic_ns=clock.monotonic_ns,
        config=WriterConfig(split_duration_s=1.0), sticky=(lf.TOPIC_CALIBRATION,),
    )  # fmt: skip
    w.write(lf.TOPIC_CALIBRATION, 0, 0, 1, lf.encode_calibration(NOMINAL_PRO_CAMERA, 0))
    for i in range(35):
        w.write(lf.TOPIC_COMPASS, i * 100_000_000, i * 100_000_000, i, _compass(i))
        clock.advance(0.1)
    w.close()
    assert [p.name for p in w.paths] == ["dive_000.mcap", "dive_001.mcap", "dive_002.mcap", "dive_003.mcap"]
    seqs = []
    for i, p in enumerate(w.paths):
        report = lf.ReadReport(str(p))
        msgs = list(lf.iter_log(p, report=report))
        assert report.complete
        assert report.metadata["rovlog"]["split_index"] == str(i)
        assert msgs[0].topic == lf.TOPIC_CALIBRATION  # each file is self-contained
        first, rest = msgs[0], msgs[1:]
        # repeated at the part's first log time (its own times and bytes as sent), so a part's timeline
        # and duration are its own, not the series' from its start
        assert first.log_time == rest[0].log_time and (first.publish_time, first.sequence) == (0, 1)
        assert first.data == lf.encode_calibration(NOMINAL_PRO_CAMERA, 0)
        with open(p, "rb") as f:
            stats = make_reader(f).get_summary().statistics
        assert stats.message_start_time == rest[0].log_time
        seqs += [m.sequence for m in msgs if m.topic == lf.TOPIC_COMPASS]
        with open(p, "rb") as f:
            assert make_reader(f).get_summary() is not None
    assert seqs == list(range(35))  # sequence numbers continue across the split


def test_split_by_size(tmp_path: Path) -> None:
    clock = ManualClock()
    w = LogWriter(
        tmp_path / "s.mcap", TOPICS, metadata={}, monotonic_ns=clock.monotonic_ns,
        config=WriterConfig(split_size_bytes=20_000, compression="none"),
    )  # fmt: skip
    for i in range(2000):
        w.write(lf.TOPIC_COMPASS, i, i, i, _compass(i))
    w.close()
    assert len(w.paths) >= 3
    total = sum(_readable_messages(p) for p in w.paths)
    assert total == 2000
    for p in w.paths[:-1]:
        assert os.path.getsize(p) < 20_000 * 1.5


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compressions_read_back(tmp_path: Path, compression: str) -> None:
    path = tmp_path / f"{compression}.mcap"
    w = LogWriter(path, TOPICS, metadata={}, monotonic_ns=ManualClock().monotonic_ns,
                  config=WriterConfig(compression=compression))  # fmt: skip
    for i in range(100):
        w.write(lf.TOPIC_COMPASS, i, i, i, _compass(i))
    w.close()
    with open(path, "rb") as f:
        records = list(StreamReader(f).records)
    assert sum(1 for r in records if type(r).__name__ == "Message") == 100


def test_empty_writer_still_leaves_a_valid_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    LogWriter(path, TOPICS, metadata={"a": "b"}, monotonic_ns=ManualClock().monotonic_ns).close()
    report = lf.ReadReport(str(path))
    assert list(lf.iter_log(path, report=report)) == []
    assert report.complete and report.metadata["rovlog"] == {"a": "b"}


def test_unwritable_outputs_fail_before_anything_starts(tmp_path: Path) -> None:
    with pytest.raises(UnwritableOutput, match="is a directory"):
        check_writable(tmp_path)
    afile = tmp_path / "afile"
    afile.write_text("")
    with pytest.raises(UnwritableOutput, match="afile"):
        check_writable(afile / "x.mcap")  # a parent that is a file (permission bits do not stop root)
    with pytest.raises(UnwritableOutput, match="/proc"):
        check_writable(Path("/proc/rovlog-test.mcap"))
    check_writable(tmp_path / "new" / "dir" / "ok.mcap")
    assert (tmp_path / "new" / "dir").is_dir()


@pytest.mark.parametrize("level", [1, 3])
def test_chunks_use_the_configured_zstd_level(tmp_path: Path, level: int) -> None:
    import zstandard
    from mcap.records import Chunk

    path = tmp_path / f"z{level}.mcap"
    w = LogWriter(path, TOPICS, metadata={}, monotonic_ns=ManualClock().monotonic_ns,
                  config=WriterConfig(zstd_level=level))  # fmt: skip
    for i in range(3000):
        w.write(lf.TOPIC_COMPASS, i, i, i, _compass(i))
    w.close()
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.compression == "zstd" for c in chunks)
    for c in chunks:
        raw = zstandard.decompress(c.data, c.uncompressed_size)
        assert c.data == zstandard.ZstdCompressor(level=level).compress(raw)
    with open(path, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 3000  # indexes written by our chunk path


def _jpeg_frames(n: int) -> list[bytes]:
    """Real JPEG frames of noise (about 25 KB each): data that zstd hardly shrinks."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(7)
    frames = []
    for _ in range(n):
        img = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
        assert ok
        frames.append(buf.tobytes())
    return frames


@pytest.mark.parametrize("min_saving", [0.10, 0.0])
def test_a_chunk_that_zstd_hardly_shrinks_is_stored_uncompressed(tmp_path: Path, min_saving: float) -> None:
    import zstandard

    jpeg = lf.get_image_codec("jpeg")
    topics = {**TOPICS, lf.TOPIC_IMAGE: jpeg.spec}
    path = tmp_path / "frames.mcap"
    w = LogWriter(path, topics, metadata={}, monotonic_ns=ManualClock().monotonic_ns,
                  config=WriterConfig(chunk_size=200_000, min_compression_saving=min_saving))  # fmt: skip
    frames = _jpeg_frames(30)
    for i, data in enumerate(frames):  # a JPEG frame, then compass readings: each chunk holds both
        w.write(lf.TOPIC_IMAGE, 10 * i, 10 * i, i, data)
        for k in range(3):
            w.write(lf.TOPIC_COMPASS, 10 * i + k + 1, 10 * i + k + 1, 3 * i + k, _compass(i))
    w.close()
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 2
    for c in chunks:
        raw = c.data if c.compression == "" else zstandard.decompress(c.data, c.uncompressed_size)
        saving = 1 - len(zstandard.ZstdCompressor(level=1).compress(raw)) / len(raw)
        # stored as zstd only where it saves at least min_saving (and is smaller at all)
        assert c.compression == ("zstd" if saving > 0 and saving >= min_saving else ""), (c.compression, saving)
        assert len(c.data) == (c.uncompressed_size if c.compression == "" else len(c.data))
    if min_saving:
        assert all(c.compression == "" for c in chunks)  # JPEG noise: zstd saves about 1 %
    with open(path, "rb") as f:  # mcap's own readers: through the index and straight through
        assert [m.data for _, _, m in make_reader(f).iter_messages(topics=[lf.TOPIC_IMAGE])] == frames
    with open(path, "rb") as f:
        assert sum(1 for r in StreamReader(f).records if type(r).__name__ == "Message") == 120
    assert [m.data for m in lf.iter_log(path, topics={lf.TOPIC_IMAGE})] == frames
    for verify in (False, True):  # from the summary, and with every chunk read and its CRC checked
        info = log_info(path, verify=verify)
        assert info.topics[lf.TOPIC_IMAGE].stats.count == 30 and info.report.complete


def test_each_file_closed_whole_is_in_the_hash_cache_and_none_given_up(tmp_path: Path) -> None:
    # every part of a split series hashed as it is written: a replay names each without reading it; the
    # part still open is not there yet, and a writer given up (abandon) leaves no entry for its files
    cache = HashCache(tmp_path / "cache")
    clock = ManualClock()

    def writer(name: str) -> LogWriter:
        w = LogWriter(tmp_path / name, TOPICS, metadata={"log_format_version": "1"}, monotonic_ns=clock.monotonic_ns,
                      config=WriterConfig(chunk_size=4096, split_size_bytes=20_000), hash_cache=cache)  # fmt: skip
        for i in range(3000):
            w.write(lf.TOPIC_COMPASS, i * 10_000_000, i * 10_000_000, i, lf.COMPASS.encode({"heading_deg": i / 100}))
        return w

    w = writer("s.mcap")
    assert len(w.paths) >= 4 and not FileDigest(w.paths[-1], cache).cached  # (still being written)
    w.close()
    for p in w.paths:
        d = FileDigest(p, cache)
        assert d.cached and d.hexdigest() == hashlib.sha256(p.read_bytes()).hexdigest(), p
    assert len(list(cache.directory.iterdir())) == len(w.paths)
    gone = writer("gone.mcap")
    gone.abandon()
    assert not any(p.exists() for p in gone.paths) and len(list(cache.directory.iterdir())) == len(w.paths)


def test_compression_saving_must_be_a_fraction(tmp_path: Path) -> None:
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="min_compression_saving"):
            LogWriter(tmp_path / "x.mcap", TOPICS, metadata={}, monotonic_ns=ManualClock().monotonic_ns,
                      config=WriterConfig(min_compression_saving=bad))  # fmt: skip


_FULL_DISK_WRITER = """
import sys
from pathlib import Path
from hwlink.clock import ManualClock
from recorder import logformat as lf
from recorder.errors import WriteFailed
from recorder.writer import LogWriter, WriterConfig

clock = ManualClock()
w = LogWriter(Path(sys.argv[1]), dict(lf.JSON_TOPICS), metadata={"log_format_version": "1"},
              monotonic_ns=clock.monotonic_ns, config=WriterConfig(chunk_size=4096, compression="none"))
written, failed = 0, None
for i in range(20000):
    try:
        w.write(lf.TOPIC_COMPASS, i * 10_000_000, i * 10_000_000, i, lf.COMPASS.encode({"heading_deg": i / 100}))
        written += 1
    except WriteFailed as exc:
        failed = str(exc)
        break
try:
    w.close()
    closed = "closed"
except WriteFailed as exc:
    closed = str(exc)
print(written, failed, closed, sep="\\n")
"""


def test_a_write_past_what_the_disk_takes_fails_and_keeps_what_was_written(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    r = subprocess.run([sys.executable, "-c", _FULL_DISK_WRITER, str(path)], capture_output=True, text=True,
                       timeout=120, preexec_fn=limited_to(60_000))  # fmt: skip
    assert r.returncode == 0, r.stderr
    written, failed, closed = r.stdout.strip().split("\n")
    assert int(written) > 500 and failed == f"writing {path} failed: File too large"
    assert closed == failed  # (its summary could not be written either; the file was closed all the same)
    assert path.stat().st_size <= 60_000
    report = lf.ReadReport(str(path))
    got = [m.sequence for m in lf.iter_log(path, report=report)]
    assert report.truncated and got == list(range(len(got))) and 0 < len(got) <= int(written)


_TRANSIENT_FULL_DISK_WRITER = """
import resource, sys
from pathlib import Path
from hwlink.clock import ManualClock
from recorder import logformat as lf
from recorder.digest import HashCache
from recorder.errors import WriteFailed
from recorder.writer import LogWriter, WriterConfig

clock = ManualClock()
w = LogWriter(Path(sys.argv[1]), dict(lf.JSON_TOPICS), metadata={"log_format_version": "1"},
              monotonic_ns=clock.monotonic_ns, config=WriterConfig(chunk_size=4096, compression="none"),
              hash_cache=HashCache(sys.argv[2]))
failed = 0
for i in range(3000):
    try:
        w.write(lf.TOPIC_COMPASS, i * 10_000_000, i * 10_000_000, i, lf.COMPASS.encode({"heading_deg": i / 100}))
    except WriteFailed:
        failed += 1
        resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))  # space freed
w.close()
print(failed, w.messages, w.lost_messages)
"""


def _index_entries(f: BinaryIO, ci: ChunkIndex) -> int:
    n = 0
    for offset in ci.message_index_offsets.values():
        f.seek(offset + 1)
        length = int.from_bytes(f.read(8), "little")
        n += len(MessageIndex.read(ReadDataStream(io.BytesIO(f.read(length)))).records)
    return n


def _chunk_messages(f: BinaryIO, ci: ChunkIndex) -> int:
    f.seek(ci.chunk_start_offset + 9)
    chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(ci.chunk_length - 9))))
    return sum(1 for r in lf._chunk_records(chunk) if type(r) is tuple)


def _soft_file_size_limit(n_bytes: int) -> Callable[[], None]:
    def limit() -> None:  # (the hard limit left unlimited: the child can lift it again, as space is freed)
        resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, resource.RLIM_INFINITY))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    return limit


def test_a_disk_full_for_a_moment_loses_one_chunk_and_leaves_an_index_true_to_the_file(tmp_path: Path) -> None:
    # the disk full for a moment, then space again: the chunk whose write failed is lost (counted), and the
    # file closed with a summary whose statistics and indexes are those of what it holds — before, the
    # statistics still counted the lost messages and the next chunk's message index kept their entries,
    # pointing into its own bytes. It carries no per-topic counts (rovlog.topics): info reads it through
    path = tmp_path / "full.mcap"
    r = subprocess.run([sys.executable, "-c", _TRANSIENT_FULL_DISK_WRITER, str(path), str(tmp_path / "cache")],
                       capture_output=True, text=True, timeout=120, preexec_fn=_soft_file_size_limit(30_000))  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "cache").exists()  # (a write of it failed: its bytes are not known, its hash not kept)
    failed, taken, lost = map(int, r.stdout.split())
    assert failed == 1 and taken == 3000 and 0 < lost < 200
    report = lf.ReadReport(str(path))
    seqs = [m.sequence for m in lf.iter_log(path, report=report)]
    assert len(seqs) == taken - lost and report.complete and not report.problems
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(seqs) == sum(summary.statistics.channel_message_counts.values())
        assert summary.statistics.chunk_count == len(summary.chunk_indexes)
        for ci in summary.chunk_indexes:  # each chunk's message index: an entry per message it holds
            assert _index_entries(f, ci) == _chunk_messages(f, ci), ci.chunk_start_offset
    info = log_info(path)
    assert not info.from_summary and lf.TOPIC_STATS_METADATA not in info.report.metadata
    assert info.to_json()["message_count"] == len(seqs)
