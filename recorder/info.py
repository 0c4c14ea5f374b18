"""``rovlog info``: what is in a log — channels, schemas, counts, rates, duration, sequence gaps, metadata.

Streams the file once (one chunk in memory at a time), so it works on any size of log, and on a
truncated file left by a killed recorder, which it reports as truncated.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from recorder.logformat import ReadReport, iter_log


@dataclass
class _TopicStats:
    schema: str
    encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    last_seq: int | None = None
    gaps: int = 0  # missing sequence numbers
    out_of_order: int = 0
    bytes: int = 0

    def add(self, log_time: int, seq: int, size: int) -> None:
        self.count += 1
        self.bytes += size
        if self.first_ns is None or log_time < self.first_ns:
            self.first_ns = log_time
        if self.last_ns is None or log_time > self.last_ns:
            self.last_ns = log_time
        if self.last_seq is not None:
            if seq > self.last_seq + 1:
                self.gaps += seq - self.last_seq - 1
            elif seq <= self.last_seq:
                self.out_of_order += 1
        if self.last_seq is None or seq > self.last_seq:
            self.last_seq = seq


@dataclass
class LogInfo:
    path: str
    report: ReadReport
    topics: dict[str, _TopicStats] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    size_bytes: int = 0

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def to_json(self) -> dict[str, Any]:
        topics = {}
        for name, t in sorted(self.topics.items()):
            span = ((t.last_ns or 0) - (t.first_ns or 0)) / 1e9
            rate = (t.count - 1) / span if t.count > 1 and span > 0 else 0.0
            topics[name] = {
                "count": t.count,
                "rate_hz": round(rate, 3),
                "schema": t.schema,
                "encoding": t.encoding,
                "gaps": t.gaps,
                "out_of_order": t.out_of_order,
                "bytes": t.bytes,
                "first_ns": t.first_ns,
                "last_ns": t.last_ns,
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
            "problems": list(self.report.problems),
            "topics": topics,
            "metadata": dict(self.report.metadata),
        }


def log_info(path: str | Path) -> LogInfo:
    """Summarise a log. Raises :class:`recorder.errors.NotAnMcapFile` if it is not MCAP at all."""
    path = str(path)
    report = ReadReport(path)
    info = LogInfo(path=path, report=report, size_bytes=Path(path).stat().st_size)
    for m in iter_log(path, report=report):
        t = info.topics.get(m.topic)
        if t is None:
            t = info.topics[m.topic] = _TopicStats(m.schema_name, m.message_encoding)
        t.add(m.log_time, m.sequence, len(m.data))
        if info.start_ns is None or m.log_time < info.start_ns:
            info.start_ns = m.log_time
        if info.end_ns is None or m.log_time > info.end_ns:
            info.end_ns = m.log_time
    return info


def format_info(info: LogInfo) -> str:
    """The human-readable report the CLI prints."""
    j = info.to_json()
    lines = [
        f"file:      {j['path']} ({j['size_bytes'] / 1e6:.2f} MB)",
        f"state:     {'TRUNCATED (recorder did not close it); counted what is readable' if j['truncated'] else 'complete'}",
        f"duration:  {j['duration_s']:.3f} s",
        f"messages:  {j['message_count']}",
    ]
    if j["skipped_chunks"]:
        lines.append(f"skipped:   {j['skipped_chunks']} damaged chunk(s)")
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
