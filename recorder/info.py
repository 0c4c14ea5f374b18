"""``rovlog info``: what is in a log — channels, schemas, counts, rates, duration, sequence gaps, metadata.

A file a rovlog writer closed is described from its summary and the per-topic counts the writer ended it
with (``rovlog.topics``): none of its chunks is read, so a dive of hours is described at once, as ``mcap
info`` describes one. Any other file (another writer's, a killed recorder's, one whose counts disagree
with its summary) — or any file with ``verify`` — is read through, one chunk in memory at a time: every
chunk decompressed and its CRC checked, every message counted. A truncated file is reported as truncated,
and a damaged chunk as skipped.

The file's SHA-256 is taken as it is read through (``verify``: always afresh, whatever the hash cache
says), and kept in the hash cache if one is given, for the replays that name the file by it; a file
described from its summary shows the cache's, when the cache has it.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.summary import Summary

from recorder.digest import FileDigest, HashCache
from recorder.errors import RecorderError
from recorder.logformat import (
    TOPIC_STATS_METADATA,
    ReadReport,
    TopicStats,
    indexed_metadata,
    iter_log,
    open_log,
    read_summary,
)

log = logging.getLogger(__name__)


@dataclass
class _TopicStats:
    schema: str
    encoding: str
    stats: TopicStats = field(default_factory=TopicStats)


@dataclass
class LogInfo:
    path: str
    report: ReadReport
    topics: dict[str, _TopicStats] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    size_bytes: int = 0
    from_summary: bool = False
    """Described from the summary and the writer's counts (no chunk read), not by reading the file through."""
    sha256: str | None = None
    """The file's SHA-256: taken as it was read through, or the hash cache's; None when neither."""

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def to_json(self) -> dict[str, Any]:
        topics = {}
        for name, t in sorted(self.topics.items()):
            st = t.stats
            span = ((st.last_ns or 0) - (st.first_ns or 0)) / 1e9
            rate = (st.count - 1) / span if st.count > 1 and span > 0 else 0.0
            topics[name] = {
                "count": st.count,
                "rate_hz": round(rate, 3),
                "schema": t.schema,
                "encoding": t.encoding,
                "gaps": st.gaps,
                "out_of_order": st.out_of_order,
                "bytes": st.bytes,
                "first_ns": st.first_ns,
                "last_ns": st.last_ns,
            }
        return {
            "path": self.path,
            "size_bytes": self.size_bytes,
            "duration_s": round(self.duration_s, 6),
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "message_count": self.report.messages,
            "truncated": self.report.truncated,
            "complete": self.report.complete,
            "skipped_chunks": self.report.skipped_chunks,
            "skipped_regions": self.report.skipped_regions,
            "salvaged_messages": self.report.salvaged_messages,
            "problems": list(self.report.problems),
            "topics": topics,
            "metadata": {k: v for k, v in self.report.metadata.items() if k != TOPIC_STATS_METADATA},
            "from_summary": self.from_summary,
            "sha256": self.sha256,
        }


def log_info(path: str | Path, *, verify: bool = False, hash_cache: HashCache | None = None) -> LogInfo:
    """Summarise a log: from its summary when a rovlog writer closed it (unless ``verify``), else by reading
    it through, with its SHA-256 (module docstring). Raises :class:`recorder.errors.NotAnMcapFile` if it
    is not MCAP at all."""
    path = str(path)
    if not verify:
        with open_log(path) as f:
            info = _from_summary(f, path)
        if info is not None:
            if hash_cache is not None:  # (what the cache knows of the file as it is now; nothing read)
                info.sha256 = FileDigest(path, hash_cache).known
            return info
    report = ReadReport(path)
    info = LogInfo(path=path, report=report, size_bytes=Path(path).stat().st_size)
    digest = FileDigest(path, hash_cache, refresh=verify)
    for m in iter_log(path, report=report, digest=digest):
        t = info.topics.get(m.topic)
        if t is None:
            t = info.topics[m.topic] = _TopicStats(m.schema_name, m.message_encoding)
        t.stats.add(m.log_time, m.sequence, len(m.data))
    info.start_ns, info.end_ns = _span([t.stats for t in info.topics.values()])
    try:
        info.sha256 = digest.hexdigest()  # (read to its end: taken by now, unless the file went away since)
    except OSError as exc:
        report.add_problem(f"{path}: its SHA-256 could not be taken: {exc.strerror or exc}")
    return info


def _from_summary(f: BinaryIO, path: str) -> LogInfo | None:
    """The file described from its summary, its metadata records and the writer's per-topic counts; None
    when it has no summary, no such counts, or counts that disagree with the summary's statistics."""
    summary = read_summary(f, path)
    if summary is None or summary.statistics is None:
        return None
    names = [mi.name for mi in summary.metadata_indexes]
    if names.count(TOPIC_STATS_METADATA) != 1:
        return None
    try:
        metadata = indexed_metadata(f, summary)
        counted = {t: TopicStats.from_text(t, text) for t, text in metadata[TOPIC_STATS_METADATA].items()}
    except (RecorderError, ValueError) as exc:  # an index that does not lead to its records, or counts that
        log.debug("%s: not described from its summary (%s)", path, exc)  # are not: read it through
        return None
    span = _span(list(counted.values()))
    if not _agrees(summary, counted, span):
        log.debug("%s: its writer's counts disagree with its summary: read through", path)
        return None
    report = ReadReport(path, messages=summary.statistics.message_count, complete=True, metadata=metadata)
    info = LogInfo(path=path, report=report, size_bytes=os.fstat(f.fileno()).st_size, from_summary=True)
    channels = {c.topic: c for c in summary.channels.values()}
    for topic, st in counted.items():
        ch = channels[topic]
        schema = summary.schemas.get(ch.schema_id)
        info.topics[topic] = _TopicStats(schema.name if schema is not None else "", ch.message_encoding, st)
    info.start_ns, info.end_ns = span
    return info


def _span(stats: list[TopicStats]) -> tuple[int | None, int | None]:
    """The first and last log time over all the topics' messages; (None, None) without any."""
    firsts = [st.first_ns for st in stats if st.first_ns is not None]
    lasts = [st.last_ns for st in stats if st.last_ns is not None]
    return (min(firsts), max(lasts)) if firsts else (None, None)


def _agrees(summary: Summary, counted: dict[str, TopicStats], span: tuple[int | None, int | None]) -> bool:
    """The writer's counts are the summary's: a channel per topic, the same message count for each (none
    for a topic it did not count), and the same first and last log time over all."""
    st = summary.statistics
    assert st is not None
    by_topic: dict[str, int] = {}
    for ch in summary.channels.values():
        if ch.topic in by_topic:  # (two channels of one topic: not a file rovlog wrote)
            return False
        by_topic[ch.topic] = st.channel_message_counts.get(ch.id, 0)
    if any(t not in by_topic for t in counted):
        return False
    if any(n != (counted[t].count if t in counted else 0) for t, n in by_topic.items()):
        return False
    if sum(s.count for s in counted.values()) != st.message_count:
        return False
    return not st.message_count or span == (st.message_start_time, st.message_end_time)


def format_info(info: LogInfo) -> str:
    """The human-readable report the CLI prints."""
    j = info.to_json()
    lines = [
        f"file:      {j['path']} ({j['size_bytes'] / 1e6:.2f} MB)",
        f"state:     {'TRUNCATED (recorder did not close it); counted what is readable' if j['truncated'] else 'complete'}",
        f"duration:  {j['duration_s']:.3f} s",
        f"messages:  {j['message_count']}",
        "read:      " + ("its summary and its writer's counts (--verify reads every chunk)" if j["from_summary"]
                         else "every chunk"),
    ]
    if j["sha256"]:
        lines.append(f"sha256:    {j['sha256']}" + (" (from the hash cache)" if j["from_summary"] else ""))
    if j["skipped_chunks"] or j["skipped_regions"]:
        lines.append(f"skipped:   {j['skipped_chunks']} damaged chunk(s), {j['skipped_regions']} damaged stretch(es) "
                     "of records")  # fmt: skip
    if j["salvaged_messages"]:
        lines.append(f"salvaged:  {j['salvaged_messages']} message(s) from the chunk the end of the file cuts (not "
                     "CRC-checked)")  # fmt: skip
    lines.append("")
    lines.append(f"{'topic':<22} {'count':>8} {'rate Hz':>9} {'gaps':>6}  {'encoding':<9} schema")
    for name, t in j["topics"].items():
        lines.append(
            f"{name:<22} {t['count']:>8} {t['rate_hz']:>9.2f} {t['gaps']:>6}  {t['encoding']:<9} {t['schema']}"
        )
    for name, md in j["metadata"].items():
        lines.append("")
        lines.append(f"metadata {name}:")
        for k, v in sorted(md.items()):
            if v != "":
                lines.append(f"  {k}: {v}")
    for p in j["problems"]:
        lines.append(f"note: {p}")
    return "\n".join(lines)
