"""``LogWriter``: MCAP output with chunks closed on a timer, file splitting, and sticky topics.

- A chunk is closed (compressed, written and flushed to the OS) at least every ``flush_interval_s``,
  so a recorder killed with SIGKILL loses at most that much, even for low-rate telemetry.
- With ``split_size_bytes`` / ``split_duration_s`` the output is a numbered series
  ``<stem>_000.mcap``, ``<stem>_001.mcap`` …, each a complete MCAP with its own schemas, channels,
  metadata and the latest message of every *sticky* topic (the camera calibration).
- With ``sync`` (the recorder's), each file's bytes are put on the disk after every chunk closed on the
  timer and when the file is finished (:class:`~recorder.syncer.Syncer`, in a thread of its own), so that
  a power cut, too, loses about ``flush_interval_s`` and not what the OS still held in memory.
- Not thread-safe: one thread owns it (the recorder's writer loop).
"""

from __future__ import annotations

import logging
import re
import struct
import zlib
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import zstandard
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

from recorder.digest import FileState, HashCache, WrittenDigest
from recorder.errors import UnwritableOutput, WriteFailed
from recorder.logformat import METADATA_NAME, PROFILE, TOPIC_STATS_METADATA, TopicSpec, TopicStats
from recorder.syncer import Syncer

log = logging.getLogger(__name__)

# opcode, record length; then the Message's channel id, sequence, log time and publish time
_MESSAGE_RECORD_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length; channel id, byte length of the entries

COMPRESSIONS: Mapping[str, CompressionType] = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class _LevelledWriter(Writer):
    """mcap's ``Writer`` with a choice of zstd level for chunks.

    mcap-python compresses every chunk with ``zstandard.compress`` at its default level 3, which runs at
    about 130 MB/s on noisy camera frames here: 21 % of a core for 640×480 BGR at 30 Hz. Level 1 runs at
    about 580 MB/s (ratio 1.5 instead of 2.2 on the same frames). The writer has no parameter for it, so
    this subclass replaces its one private chunk-finishing method; the rest of the file layout (indexes,
    statistics, summary) is mcap's own. ``pyproject.toml`` pins the mcap major version this matches, and
    ``tests/recorder/test_writer.py`` reads the output back with mcap's readers.
    """

    def __init__(self, output: BinaryIO, *, zstd_level: int, min_saving: float = 0.0, **kwargs: object) -> None:
        super().__init__(output, **kwargs)  # type: ignore[arg-type]
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self.min_saving = min_saving
        """A chunk whose zstd form is not at least this fraction smaller is written uncompressed."""
        self.lost_messages = 0
        """Messages of chunks a failed write took (a full disk): not in the file, nor in its index."""

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """mcap's ``add_message``, the same bookkeeping and bytes, with the Message record written by one
        ``struct`` call into the open chunk: mcap builds a record object and writes it field by field
        through its data stream (a quarter of the engine's own time per replayed frame)."""
        builder = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if builder is None:  # an unchunked file: mcap's own path
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        # (min and max of integer times written as comparisons: the same values, without two calls each)
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        # ChunkBuilder.add_message
        if builder.num_messages == 0 or log_time < builder.message_start_time:
            builder.message_start_time = log_time
        if log_time > builder.message_end_time:
            builder.message_end_time = log_time
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = builder.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        out = builder.record_writer._buffer  # the chunk's BytesIO, positioned at its end
        index.records.append((log_time, out.tell()))
        builder.num_messages += 1
        out.write(_MESSAGE_RECORD_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time,
                                            publish_time))  # fmt: skip
        out.write(data)
        # mcap's __maybe_finalize_chunk: the chunk builder's count is its buffer's position
        if out.tell() > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()

    def _Writer__finalize_chunk(self) -> None:
        """The open chunk written. When its write fails, its messages are lost (its bytes have left mcap's
        buffer), so they are taken out of the statistics and the chunk builder starts afresh: mcap's own
        code keeps them counted, and keeps their message index entries, which would then point into the
        next chunk's bytes (the next chunk's index had twice its messages' entries)."""
        builder = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if not builder or builder.num_messages == 0:
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        indexes, chunk_count = self._Writer__chunk_indices, stats.chunk_count  # type: ignore[attr-defined]
        n_indexes = len(indexes)
        try:
            self._finalize_chunk(builder)
        except OSError:
            lost = {ch: len(ix.records) for ch, ix in builder.message_indices.items()}
            for ch, n in lost.items():
                stats.channel_message_counts[ch] -= n
            stats.message_count -= sum(lost.values())
            stats.chunk_count = chunk_count
            del indexes[n_indexes:]
            self.lost_messages += sum(lost.values())
            builder.reset()
            raise

    def _finalize_chunk(self, builder: object) -> None:
        if self._Writer__compression != CompressionType.ZSTD:  # type: ignore[attr-defined]
            Writer._Writer__finalize_chunk(self)  # type: ignore[attr-defined]
            return
        self._Writer__statistics.chunk_count += 1  # type: ignore[attr-defined]
        chunk_data = builder.end()
        compressed = self._zstd.compress(chunk_data)
        compression = "zstd"
        if len(compressed) > len(chunk_data) * (1.0 - self.min_saving):
            # (camera frames already compressed: zstd takes them to about 0.93, and reading them back would
            # pay its decompression on every frame of every replay for 7 % of disk)
            compressed, compression = chunk_data, ""
        chunk = Chunk(
            compression=compression,
            data=compressed,
            message_start_time=builder.message_start_time,
            message_end_time=builder.message_end_time,
            uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,  # type: ignore[attr-defined]
            uncompressed_size=len(chunk_data),
        )
        records = self._Writer__record_builder  # type: ignore[attr-defined]
        stream = self._Writer__stream  # type: ignore[attr-defined]
        self._Writer__flush()  # type: ignore[attr-defined]
        chunk_start = stream.tell()
        chunk.write(records)
        index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start,
            chunk_length=records.count,
            message_index_offsets={},
            message_index_length=0,
            compression=chunk.compression,
            compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size,
        )
        self._Writer__flush()  # type: ignore[attr-defined]
        index_start = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            for channel_id, message_index in builder.message_indices.items():
                index.message_index_offsets[channel_id] = index_start + records.count
                records.write(_message_index_record(channel_id, message_index.records))
        index.message_index_length = records.count
        self._Writer__flush()  # type: ignore[attr-defined]
        self._Writer__chunk_indices.append(index)  # type: ignore[attr-defined]
        builder.reset()


def _message_index_record(channel_id: int, entries: list[tuple[int, int]]) -> bytes:
    """A MessageIndex record, byte for byte what mcap's ``MessageIndex.write`` makes (opcode, length,
    channel id, entries' byte length, then (log time, offset) pairs), in three ``struct`` calls instead
    of two per entry."""
    flat = [v for entry in entries for v in entry]
    body = 2 + 4 + 8 * len(flat)
    head = _MESSAGE_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, body, channel_id, 8 * len(flat))
    return head + struct.pack(f"<{len(flat)}Q", *flat)


@dataclass(frozen=True, slots=True)
class WriterConfig:
    compression: str = "zstd"
    zstd_level: int = 1
    min_compression_saving: float = 0.10
    """With zstd, a chunk that compresses by less than this fraction is stored uncompressed (MCAP's
    compression ""): JPEG or PNG frames gain 7 % at most, and every read of them would pay the
    decompression (docs/log-format.md)."""
    chunk_size: int = 1024 * 1024
    flush_interval_s: float = 1.0
    split_size_bytes: int | None = None
    split_duration_s: float | None = None
    sync: bool = False
    """Put each file's bytes on the disk (``fdatasync``, in a thread of its own) after every chunk closed on
    the timer and when the file is finished: what a power cut loses is then what a kill loses. Off for
    files made offline (a replay's, a recovery's: made again from their inputs)."""


SPLIT_PART = re.compile(r"^(?P<stem>.+)_(?P<index>\d{3})\.mcap$")
"""The name of a file of a split series (:func:`split_part`): ``stem_000.mcap``, ``stem_001.mcap`` …"""


def split_part(path: Path, index: int) -> Path:
    """File ``index`` of the split series written to ``path``."""
    return path.with_name(f"{path.stem}_{index:03d}{path.suffix or '.mcap'}")


def check_writable(path: Path) -> None:
    """Fail before anything starts if ``path`` cannot be created."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UnwritableOutput(path, "is a directory")
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UnwritableOutput(path, f"cannot create {parent}: {exc.strerror or exc}") from exc
    probe = parent / f".{path.name}.probe"
    try:
        with open(probe, "wb") as f:
            f.write(b"x")
        probe.unlink()
    except OSError as exc:
        raise UnwritableOutput(path, exc.strerror or str(exc)) from exc


class LogWriter:
    """Writes messages of registered topics to one MCAP file or a split series."""

    def __init__(
        self,
        path: Path,
        topics: Mapping[str, TopicSpec],
        *,
        metadata: Mapping[str, str],
        monotonic_ns: Callable[[], int],
        config: WriterConfig | None = None,
        sticky: Collection[str] = (),
        hash_cache: HashCache | None = None,
    ) -> None:
        """``hash_cache``: where each file's SHA-256, taken as it is written, is kept once the file is closed
        whole (:class:`~recorder.digest.WrittenDigest`), so that a replay names it without reading it all."""
        self.config = config or WriterConfig()
        if self.config.compression not in COMPRESSIONS:
            raise ValueError(f"unknown compression {self.config.compression!r}; known: {', '.join(COMPRESSIONS)}")
        if not 0.0 <= self.config.min_compression_saving < 1.0:
            raise ValueError(f"min_compression_saving {self.config.min_compression_saving!r}: a fraction in [0, 1)")
        self.path = Path(path)
        self.topics = dict(topics)
        self.metadata = dict(metadata)
        self._mono = monotonic_ns
        self._sticky = set(sticky)
        self._attachments: list[tuple[str, str, bytes]] = []
        self._last_sticky: dict[str, tuple[int, int, int, bytes]] = {}
        self.paths: list[Path] = []
        self.messages = 0
        """Messages taken (``lost_messages`` of them then lost with a chunk a failed write took)."""
        self._lost_closed = 0  # lost_messages of the files already finished
        self.bytes_closed = 0  # bytes of files already finished
        self._file: BinaryIO | None = None
        self._writer: _LevelledWriter | None = None
        self._channels: dict[str, int] = {}
        self._chunk_opened_ns: int | None = None
        self._file_started_ns = 0
        self._first_log_time: int | None = None
        self._pending = 0
        self._stats: dict[str, TopicStats] = {}  # the current file's, by topic (TOPIC_STATS_METADATA)
        self._write_failed = False  # in the current file: its contents may not be what was counted
        self._hash_cache = hash_cache
        self._digest: WrittenDigest | None = None  # the current file's, with a hash cache
        self._kept: list[FileState] = []  # the files whose SHA-256 went into the hash cache
        self._syncer: Syncer | None = None  # the current file's, with config.sync
        self.sync_problems: list[str] = []
        """Files whose bytes the OS could not put on the disk when asked (one line each, naming the file)."""
        self.closed = False

    @property
    def splitting(self) -> bool:
        return self.config.split_size_bytes is not None or self.config.split_duration_s is not None

    def _next_path(self) -> Path:
        if not self.splitting:
            return self.path
        return split_part(self.path, len(self.paths))

    def _open(self, starts_at: int | None = None) -> None:
        """Open the next file. ``starts_at``: the log time of the message that begins it (a split), at
        which the sticky topics' latest messages are repeated."""
        path = self._next_path()
        try:
            raw: BinaryIO = open(path, "wb")
        except OSError as exc:
            raise UnwritableOutput(path, exc.strerror or str(exc)) from exc
        self._digest = WrittenDigest(path) if self._hash_cache is not None else None
        self._file = raw if self._digest is None else self._digest.writing(raw)
        self.paths.append(path)
        w = _LevelledWriter(
            self._file,
            zstd_level=self.config.zstd_level,
            min_saving=self.config.min_compression_saving,
            chunk_size=self.config.chunk_size,
            compression=COMPRESSIONS[self.config.compression],
        )
        w.start(profile=PROFILE, library="rovlog")
        self._writer = w
        self._syncer = Syncer(raw.fileno(), path) if self.config.sync else None  # (once the file is begun)
        self._channels = {}
        self._stats = {}
        self._write_failed = False
        meta = dict(self.metadata)
        if self.splitting:
            meta["split_index"] = str(len(self.paths) - 1)
        w.add_metadata(METADATA_NAME, meta)
        for name, media_type, data in self._attachments:
            w.add_attachment(create_time=0, log_time=0, name=name, media_type=media_type, data=data)
        self._file_started_ns = self._mono()
        self._chunk_opened_ns = None
        self._pending = 0
        self._file.flush()
        if self._syncer is not None:  # (the file, its header, metadata and attachments on the disk from the start)
            self._syncer.request()
        for topic, (log_time, publish_time, seq, data) in sorted(self._last_sticky.items()):
            # logged again at the file's start (its publish time, sequence and bytes as they were): at
            # their first log time, every part's timeline in Foxglove would begin at the series' start
            # (part 30 of a dive with hours of nothing before its first frame), and so would its duration
            self._write(topic, log_time if starts_at is None else max(log_time, starts_at), publish_time, seq, data)
        log.info("writing %s", path)

    def _channel(self, topic: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            spec = self.topics[topic]
            assert self._writer is not None
            schema_id = self._writer.register_schema(spec.schema_name, spec.schema_encoding, spec.schema_bytes())
            ch = self._writer.register_channel(topic, spec.message_encoding, schema_id)
            self._channels[topic] = ch
        return ch

    def add_attachment_on_open(self, name: str, media_type: str, data: bytes) -> None:
        """An attachment written at the start of every file (each file of a split series is self-contained)."""
        if self._writer is not None:
            raise RuntimeError("attachments must be declared before the first message")
        self._attachments.append((name, media_type, data))

    def _failed(self, exc: OSError) -> WriteFailed:
        self._write_failed = True
        if isinstance(exc, WriteFailed):
            return exc
        return WriteFailed(self.paths[-1] if self.paths else self.path, exc.strerror or str(exc))

    def metadata_at_end(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record written now, into the current file (facts known only at the end)."""
        if self._writer is None:
            self._open()
        assert self._writer is not None
        self.flush()
        try:
            self._writer.add_metadata(name, dict(data))
        except OSError as exc:
            raise self._failed(exc) from exc

    def set_topic(self, topic: str, spec: TopicSpec) -> None:
        """Declare (or, before its first message, redeclare) a topic's spec."""
        if topic in self._channels:
            raise ValueError(f"{topic} already has messages in {self.paths[-1]}")
        self.topics[topic] = spec

    @property
    def lost_messages(self) -> int:
        """Messages taken but not in the files: their chunk's write failed (a full disk)."""
        return self._lost_closed + (self._writer.lost_messages if self._writer is not None else 0)

    def write(self, topic: str, log_time: int, publish_time: int, sequence: int, data: bytes) -> None:
        if self.closed:
            raise RuntimeError("LogWriter is closed")
        if topic not in self.topics:
            raise KeyError(f"topic {topic} is not registered")
        lost_before = self.lost_messages
        try:
            if self._writer is None:
                self._open()
            elif self._should_split(log_time):
                self._finish_file()
                self._open(starts_at=log_time)
            self._write(topic, log_time, publish_time, sequence, data)
        except OSError as exc:  # (WriteFailed: what was written before stays readable)
            if self.lost_messages > lost_before:  # taken, into the chunk whose write failed
                self.messages += 1
            raise self._failed(exc) from exc
        if topic in self._sticky:
            self._last_sticky[topic] = (log_time, publish_time, sequence, data)
        self.messages += 1
        self.tick()

    def _write(self, topic: str, log_time: int, publish_time: int, sequence: int, data: bytes) -> None:
        assert self._writer is not None
        if self._first_log_time is None:
            self._first_log_time = log_time
        sequence &= 0xFFFFFFFF  # (MCAP's sequence is 32 bits)
        self._writer.add_message(self._channel(topic), log_time, data, publish_time, sequence)
        stats = self._stats.get(topic)
        if stats is None:
            stats = self._stats[topic] = TopicStats()
        stats.add(log_time, sequence, len(data))
        if self._chunk_opened_ns is None:
            self._chunk_opened_ns = self._mono()
        self._pending += len(data) + 31

    def _should_split(self, log_time: int) -> bool:
        c = self.config
        if c.split_size_bytes is not None and self.current_file_bytes() >= c.split_size_bytes:
            return True
        if c.split_duration_s is not None and self._mono() - self._file_started_ns >= c.split_duration_s * 1e9:
            return True
        return False

    def current_file_bytes(self) -> int:
        """Bytes on disk of the current file plus what is still buffered in the open chunk (uncompressed)."""
        if self._file is None:
            return 0
        return self._file.tell() + self._pending

    def wait_synced(self, timeout: float | None = None) -> bool:
        """With ``config.sync``: True once the current file's syncs asked for so far are done (False after
        ``timeout`` seconds); True at once without sync or an open file."""
        return self._syncer.wait_idle(timeout) if self._syncer is not None else True

    @property
    def syncs(self) -> int:
        """The current file's syncs done so far (0 without ``config.sync``)."""
        return self._syncer.syncs if self._syncer is not None else 0

    @property
    def bytes_written(self) -> int:
        return self.bytes_closed + (self._file.tell() if self._file is not None else 0)

    def tick(self) -> None:
        """Close the open chunk if it has been open for ``flush_interval_s``. Call this often."""
        if self._writer is None or self._chunk_opened_ns is None:
            return
        if self._mono() - self._chunk_opened_ns >= self.config.flush_interval_s * 1e9:
            self.flush()

    def flush(self) -> None:
        if self._writer is not None:
            try:
                self._writer.flush()
            except OSError as exc:
                raise self._failed(exc) from exc
            self._chunk_opened_ns = None
            self._pending = 0
            if self._syncer is not None:  # (the chunk is with the OS: onto the disk, without waiting for it)
                self._syncer.request()

    def _finish_file(self) -> None:
        if self._writer is None or self._file is None:
            return
        if not self._write_failed:  # (after a failed write, what the file holds is for a reader to count)
            self._writer.flush()
            self._writer.add_metadata(TOPIC_STATS_METADATA, {t: st.to_text() for t, st in sorted(self._stats.items())})
        self._writer.finish()
        self._file.flush()
        if self._syncer is not None:  # (the whole file on the disk before it is called closed)
            self._syncer.close()
        self.bytes_closed += self._file.tell()
        self._file.close()
        if self._digest is not None and self._hash_cache is not None and not self._write_failed:
            kept = self._digest.keep(self._hash_cache)
            if kept is not None:
                self._kept.append(kept)
        self._drop_writer()

    def _drop_writer(self) -> None:
        # the current file is done with (finished, or given up): what its chunks lost stays counted
        self._lost_closed = self.lost_messages
        if self._syncer is not None:
            self._syncer.abandon()  # (finished: already stopped, its last sync done)
            if self._syncer.error is not None:
                self.sync_problems.append(self._syncer.error)
        self._file, self._writer, self._digest, self._syncer = None, None, None, None

    def abandon(self) -> None:
        """Give the output up (an input that cannot be read, a full disk, an interruption): closed as far as
        it can be, and its files removed, so that none is left half-written (nor kept in the hash cache)."""
        try:
            self.close()
        except WriteFailed as exc:  # (closed all the same; removed next)
            log.debug("%s", exc)
        for path in self.paths:
            path.unlink(missing_ok=True)
        if self._hash_cache is not None:
            for state in self._kept:
                self._hash_cache.forget(state)

    def close(self) -> None:
        """Finish the file (summary, indexes, footer). Safe to call twice. ``WriteFailed`` when that cannot
        be written (the file is then as a killed recorder leaves one: readable up to its last whole chunk);
        the file is closed all the same."""
        if self.closed:
            return
        self.closed = True
        try:
            if self._writer is None:
                self._open()  # an empty but valid file, so the output always exists
            self._finish_file()
        except OSError as exc:
            raise self._failed(exc) from exc
        finally:
            if self._file is not None:  # (finishing failed part way)
                self.bytes_closed += self._file.tell()
                if self._syncer is not None:  # (stopped before its file descriptor is closed under it)
                    self._syncer.abandon()
                try:
                    self._file.close()
                except OSError as exc:  # its buffer could not be written either (WriteFailed says so)
                    log.debug("%s: closed with its buffer unwritten: %s", self.paths[-1], exc)
                self._drop_writer()
