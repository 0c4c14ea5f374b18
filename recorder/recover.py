"""``rovlog recover``: a log a killed recorder or a damaged disk left, rewritten as a whole, indexed log.

A recorder killed by a power cut on the boat leaves a file without its summary (the chunks closed on the
timer are all there); a bad sector leaves damaged records in the middle. rovlog's own readers read both
(:func:`~recorder.logformat.iter_log`), but other tools want the summary and its indexes: Foxglove to seek
in a dive, ``mcap info`` to describe it, any reader to find a topic without reading the whole file. This
reads what the file holds, as ``rovlog replay`` would, and writes it again with the recorder's writer:
every message readable (topic, schema, log and publish time, sequence and bytes unchanged, in the order
read), the ``rovlog`` metadata and the other metadata records, the attachments (the run's
``config.json``), then a summary, and ``rovlog.recover`` naming the source, its SHA-256 and what could
not be read. What was lost is not invented; what is recovered is the same bytes.

Every topic is copied with its schema as the source declares it, rovlog's or not; messages of a channel
without a schema (MCAP allows them; rovlog never writes one), or of a second channel of one topic with
another schema, are left out and counted.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from recorder import logformat as lf
from recorder.digest import FileDigest, HashCache
from recorder.errors import RecorderError, UnwritableOutput
from recorder.writer import LogWriter, WriterConfig

log = logging.getLogger(__name__)

RECOVER_METADATA = "rovlog.recover"
"""The recovered log's last metadata record: ``source`` (file name), ``source_sha256``, ``problems`` (a JSON
list of what reading the source said)."""


@dataclass
class Recovered:
    source: Path
    out: Path
    messages: int = 0
    topics: Counter[str] = field(default_factory=Counter)
    left_out: Counter[str] = field(default_factory=Counter)  # messages without a schema to write them with
    attachments: int = 0
    report: lf.ReadReport | None = None

    @property
    def problems(self) -> list[str]:
        said = list(self.report.problems) if self.report is not None else []
        said += [f"{self.source}: {n} message(s) of {topic} without a schema (or of a second one): left out"
                 for topic, n in sorted(self.left_out.items())]  # fmt: skip
        return said


def recover(
    source: Path, out: Path, *, config: WriterConfig | None = None, hash_cache: HashCache | None = None
) -> Recovered:
    """Rewrite what ``source`` holds into ``out`` (a whole, indexed log). ``RecorderError`` (and no output
    left) when ``source`` is not MCAP at all, is of a newer format, or ``out`` cannot be written.
    ``hash_cache``: where the SHA-256s of both files, taken as they are read and written, are kept."""
    source, out = Path(source), Path(out)
    if out.exists() and out.samefile(source):
        raise UnwritableOutput(out, f"is the input {source}: give the recovered log another name")
    res = Recovered(source, out)
    attachments = list(lf.iter_attachments(source))  # (declared before the first message: at the start)
    report = res.report = lf.ReadReport(str(source))
    digest = FileDigest(source, hash_cache)
    writer: LogWriter | None = None
    try:
        for m in lf.iter_log(source, report=report, digest=digest):
            if writer is None:  # the source's rovlog metadata is read by now: it comes first in the file
                writer = _writer(out, report, attachments, config, hash_cache)
            if m.topic not in writer.topics:
                declared = report.declared[m.topic]  # (the schema as the source has it: copied unchanged)
                if not declared.schema_name:
                    res.left_out[m.topic] += 1
                    continue
                writer.set_topic(m.topic, declared)
            elif writer.topics[m.topic].schema_name != m.schema_name:  # (a second channel of the topic, of
                res.left_out[m.topic] += 1  # another schema: not one rovlog writes)
                continue
            writer.write(m.topic, m.log_time, m.publish_time, m.sequence, m.data)
            res.topics[m.topic] += 1
            res.messages += 1
        if writer is None:  # (no message at all: the metadata and attachments are still worth keeping)
            writer = _writer(out, report, attachments, config, hash_cache)
        res.attachments = len(attachments)
        for name, data in sorted(report.metadata.items()):
            if name not in (lf.METADATA_NAME, lf.TOPIC_STATS_METADATA, RECOVER_METADATA):
                writer.metadata_at_end(name, data)
        writer.metadata_at_end(RECOVER_METADATA, {
            "source": source.name,
            "source_sha256": digest.hexdigest(),
            "problems": json.dumps(res.problems),
        })  # fmt: skip
        writer.close()
    except (RecorderError, OSError, KeyboardInterrupt):
        if writer is not None:
            writer.abandon()
        raise
    log.info("%s: %d messages recovered into %s", source, res.messages, out)
    return res


def _writer(
    out: Path, report: lf.ReadReport, attachments: list[tuple[str, str, bytes]], config: WriterConfig | None,
    hash_cache: HashCache | None,
) -> LogWriter:
    meta = dict(report.metadata.get(lf.METADATA_NAME, {}))
    meta.pop("split_index", None)  # (the writer adds its own when it splits)
    # deterministic: chunks close by size, never on a timer (the same source gives the same bytes)
    writer = LogWriter(out, {}, metadata=meta, monotonic_ns=lambda: 0,
                       config=config or WriterConfig(flush_interval_s=float("inf")), hash_cache=hash_cache)  # fmt: skip
    for name, media_type, data in attachments:
        writer.add_attachment_on_open(name, media_type, data)
    return writer
