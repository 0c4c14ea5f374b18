"""The log format: codecs, calibration, and the robust reader against the MCAP conformance suite."""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.writer import CompressionType, Writer

from hwlink.camera_model import NOMINAL_PRO_CAMERA
from recorder import logformat as lf
from recorder.errors import IncompatibleLogVersion, LogFormatError, NotAnMcapFile


def _frame(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((48, 64, 3), np.uint8)
    cv2.rectangle(img, (5, 5), (40, 30), (10, 200, 90), -1)
    return np.clip(img.astype(int) + rng.integers(0, 30, img.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("codec", ["raw", "png", "jpeg"])
def test_image_codecs_round_trip(codec: str) -> None:
    frame = _frame()
    c = lf.get_image_codec(codec)
    data = c.encode(frame, 1_234_567_890_123, "camera")
    back = lf.decode_image(c.spec.schema_name, data)
    assert back.shape == frame.shape and back.dtype == np.uint8
    if codec == "jpeg":
        assert np.abs(back.astype(int) - frame.astype(int)).mean() < 12  # noisy 64×48 test frame, quality 90
    else:
        assert np.array_equal(back, frame)
    msg = c.spec.decode(data)
    assert (msg.timestamp.seconds, msg.timestamp.nanos) == (1234, 567_890_123)


def test_image_codec_rejects_bad_frames() -> None:
    with pytest.raises(LogFormatError, match="uint8"):
        lf.get_image_codec("raw").encode(np.zeros((4, 4), np.float32), 0)
    with pytest.raises(LogFormatError, match="unknown codec"):
        lf.get_image_codec("webp")
    with pytest.raises(LogFormatError, match="undecodable"):
        lf.decode_image("foxglove.CompressedImage", lf.COMPRESSED_IMAGE.message_class(data=b"xx").SerializeToString())


def test_calibration_round_trip() -> None:
    cam = NOMINAL_PRO_CAMERA
    back = lf.decode_calibration(lf.encode_calibration(cam, 5))
    assert back == cam


def test_json_topics_are_canonical_and_checked() -> None:
    a = lf.COMPASS.encode({"roll_deg": 1.0, "heading_deg": 2.5, "pitch_deg": None})
    b = lf.COMPASS.encode({"heading_deg": 2.5, "pitch_deg": None, "roll_deg": 1.0})
    assert a == b == b'{"heading_deg":2.5,"pitch_deg":null,"roll_deg":1.0}'
    with pytest.raises(LogFormatError, match="heading_deg"):
        lf.COMPASS.encode({"pitch_deg": 1.0})
    with pytest.raises(LogFormatError, match="JSON"):
        lf.DEPTH.encode({"depth_m": float("nan")})
    for topic in lf.JSON_TOPICS.values():
        schema = json.loads(topic.schema_bytes())
        assert schema["type"] == "object" and set(topic.required) <= set(schema["properties"])


def _conformance_files(reference: Path) -> list[Path]:
    return sorted((reference / "mcap-conformance").rglob("*.mcap"))


def _loads_outcome(f: object, data: bytes) -> tuple[str, object]:
    try:
        return "value", f(data)  # type: ignore[operator]
    except Exception as exc:
        return "error", (type(exc), str(exc))


_JSON_CASES = [
    b'{"heading_deg":114.05466509338879,"pitch_deg":null,"roll_deg":null}',
    b'{"a":[1,2.5,-0.0,1e400,NaN,Infinity,true,false,null],"b":{"c":"\\u00e9\\ud83d\\ude00"}}',
    b'  {"a":1}',
    b'{"a":1}  ',
    b'{"a":1}x',
    b'{"a":1,}',
    b"",
    b"1",
    b'"\xc3\xa9"',
    b'"\xed\xa0\x80"',  # an encoded surrogate: json.loads decodes it with surrogatepass
    b"\xef\xbb\xbf{}",  # UTF-8 byte-order mark
    '{"a":"b"}'.encode("utf-16"),
    '{"a":"b"}'.encode("utf-16-le"),
    '{"a":"b"}'.encode("utf-32-be"),
    b'{"a":"\x00"}',
    b"[" * 100_000 + b"]" * 100_000,
]


@pytest.mark.parametrize("data", _JSON_CASES)
def test_json_loads_is_json_loads(data: bytes) -> None:
    assert repr(_loads_outcome(lf.json_loads, data)) == repr(_loads_outcome(json.loads, data))


@settings(max_examples=200, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(),
                    lambda c: st.lists(c) | st.dictionaries(st.text(), c), max_leaves=20))  # fmt: skip
def test_json_loads_round_trips_like_json_loads(value: object) -> None:
    for data in (json.dumps(value).encode(), json.dumps(value, ensure_ascii=False).encode()):
        assert repr(lf.json_loads(data)) == repr(json.loads(data))


def test_iter_log_matches_conformance_suite(reference: Path) -> None:
    files = _conformance_files(reference)
    assert len(files) > 400
    for path in files:
        expected = json.loads(path.with_suffix(".json").read_text())["records"]
        channels = {}
        want = []
        for rec in expected:
            f = dict(rec["fields"])
            if rec["type"] == "Channel":
                channels[f["id"]] = f["topic"]
            elif rec["type"] == "Message":
                want.append(
                    (channels[f["channel_id"]], bytes(int(x) for x in f["data"]), int(f["log_time"]),
                     int(f["publish_time"]), int(f["sequence"]))
                )  # fmt: skip
        report = lf.ReadReport(str(path))
        got = [(m.topic, m.data, m.log_time, m.publish_time, m.sequence) for m in lf.iter_log(path, report=report)]
        assert got == want, path.name
        assert report.complete and not report.truncated, path.name


def test_reading_from_a_time_and_the_attachments_match_the_conformance_suite(reference: Path) -> None:
    """Every file of the suite (every writer option: chunked or not, indexed or not, with or without
    statistics): the messages from a time on are those of the file read through (through the index where
    it has one and statistics that count its chunks), and the attachments are the expected ones (through the summary where it counts them)."""
    through_index = 0
    for path in _conformance_files(reference):
        records = json.loads(path.with_suffix(".json").read_text())["records"]
        want = [(f["name"], f["media_type"], bytes(int(x) for x in f["data"]))
                for f in (dict(r["fields"]) for r in records if r["type"] == "Attachment")]  # fmt: skip
        assert list(lf.iter_attachments(path)) == want, path.name
        everything = list(lf.iter_log(path))
        for since in (0, 2, 3, 10**18):
            report = lf.ReadReport(str(path))
            got = list(lf.iter_log(path, report=report, since_ns=since))
            assert got == [m for m in everything if m.log_time >= since] and not report.problems, (path.name, since)
        with open(path, "rb") as f:
            summary = lf.read_summary(f)
        st = summary.statistics if summary is not None else None
        through_index += st is not None and bool(summary.chunk_indexes) and st.chunk_count == len(summary.chunk_indexes)
    assert through_index >= 80


def test_iter_log_reads_truncated_files(reference: Path, tmp_path: Path) -> None:
    """Every prefix of a conformance file reads without raising, yielding a prefix of its messages."""
    for path in _conformance_files(reference):
        if "TenMessages" not in path.name:
            continue
        data = path.read_bytes()
        full = [(m.topic, m.log_time) for m in lf.iter_log(path)]
        for cut in range(8, len(data), max(1, len(data) // 40)):
            p = tmp_path / "cut.mcap"
            p.write_bytes(data[:cut])
            report = lf.ReadReport(str(p))
            got = [(m.topic, m.log_time) for m in lf.iter_log(p, report=report)]
            assert got == full[: len(got)]
            assert report.truncated or report.complete


def _compass_log(path: Path, n: int, compression: CompressionType = CompressionType.ZSTD) -> None:
    """``n`` compass messages (log time, sequence = 0 … n − 1) in chunks of a few."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=200, compression=compression)
        w.start()
        sid = w.register_schema(lf.COMPASS.schema_name, "jsonschema", lf.COMPASS.schema_bytes())
        cid = w.register_channel(lf.TOPIC_COMPASS, "json", sid)
        for i in range(n):
            w.add_message(cid, i, lf.COMPASS.encode({"heading_deg": float(i)}), i, i)
        w.finish()


def test_a_file_that_stops_after_a_whole_record_is_reported_as_not_closed(tmp_path: Path) -> None:
    # a killed recorder whose last chunk was whole: the file just stops, before the footer
    path = tmp_path / "d.mcap"
    _compass_log(path, 20)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 8 - 29])  # the footer record (opcode, length, 20 bytes) and the magic
    report = lf.ReadReport(str(cut))
    assert [m.log_time for m in lf.iter_log(cut, report=report)] == list(range(20))
    size = len(data) - 37
    assert report.truncated and report.problems == [
        f"{cut}: no footer after its last whole record (byte {size}) — the recorder did not close this file (killed?)"
    ]
    # cut inside a record: where the last whole one ends (here: the magic and the header record)
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")
    cut.write_bytes(data[: header_end + 5])
    report = lf.ReadReport(str(cut))
    assert list(lf.iter_log(cut, report=report)) == []
    assert report.problems[0].startswith(
        f"{cut}: unreadable after byte {header_end} of {header_end + 5} (last whole record ends there)"
    )


def test_iter_log_garbage_and_versions(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(NotAnMcapFile, match="bad.mcap"):
        list(lf.iter_log(bad))
    for data, reason in ((b"", "empty"), (lf.MCAP_MAGIC[:5], "5 bytes, shorter than MCAP's magic"),
                         (b"this is not an mcap file at all", "it does not begin with MCAP's magic bytes")):  # fmt: skip
        bad.write_bytes(data)
        with pytest.raises(NotAnMcapFile) as caught:
            list(lf.iter_log(bad))
        assert str(caught.value) == f"{bad}: not an MCAP file ({reason})"

    newer = tmp_path / "newer.mcap"
    with open(newer, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata(lf.METADATA_NAME, {"log_format_version": "99"})
        w.finish()
    with pytest.raises(IncompatibleLogVersion, match=r"version 99 .* \(version 1\)"):
        list(lf.iter_log(newer))


def test_iter_log_skips_a_damaged_chunk(tmp_path: Path) -> None:
    path = tmp_path / "d.mcap"
    _compass_log(path, 100)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    ci = summary.chunk_indexes[3]
    data = bytearray(path.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length - 20
    data[mid : mid + 8] = b"\xff" * 8  # inside the compressed payload of chunk 3
    path.write_bytes(bytes(data))
    report = lf.ReadReport(str(path))
    got = [m.log_time for m in lf.iter_log(path, report=report)]
    assert report.skipped_chunks == 1
    assert 0 < len(got) < 100 and got == sorted(got)
    assert "damaged chunk" in report.problems[0]


def _chunks_and_their_messages(path: Path) -> list[tuple[int, int, list[int]]]:
    """Each chunk record's (start, end) byte and its messages' sequence numbers, through the summary."""
    with open(path, "rb") as f:
        summary = lf.read_summary(f)
        assert summary is not None
        out = []
        for ci in sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(ci.chunk_length - 9))))
            seqs = [r[1] for r in lf._chunk_records(chunk) if type(r) is tuple]
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, seqs))
    return out


def _damaged_copy(src: Path, dst: Path, mutate: Callable[[bytearray], None]) -> lf.ReadReport:
    data = bytearray(src.read_bytes())
    mutate(data)
    dst.write_bytes(bytes(data))
    return lf.ReadReport(str(dst))


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.NONE])
def test_iter_log_reads_on_past_damaged_records_from_the_next_whole_chunk(tmp_path: Path, compression) -> None:
    # the records' framing itself damaged (a length field changed, bytes lost or put in): before, reading
    # stopped there and the rest of the dive was lost; now only the chunks the damage touches are
    path = tmp_path / "d.mcap"
    _compass_log(path, 200, compression)
    chunks = _chunks_and_their_messages(path)
    assert len(chunks) > 20
    start5, end5, seqs5 = chunks[5]
    start8 = chunks[8][0]
    cases: dict[str, tuple[Callable[[bytearray], None], set[int]]] = {
        # chunk 5's length field: the reader jumps into the middle of the file (chunk 5 itself is whole:
        # what its length claims beyond its fields could be padding, which MCAP allows)
        "a length": (lambda d: d.__setitem__(slice(start5 + 1, start5 + 9), (end5 - start5 + 999).to_bytes(8, "little")),
                     set()),
        # ... and made shorter than its fields
        "a shorter length": (lambda d: d.__setitem__(slice(start5 + 1, start5 + 9), (30).to_bytes(8, "little")),
                             set(seqs5)),
        # bytes lost from the middle of chunk 5 on: it is gone, and the records after it are shifted
        "bytes lost": (lambda d: d.__delitem__(slice(start5 + 30, start5 + 70)), set(seqs5)),
        # garbage put in before chunk 8: nothing lost
        "bytes put in": (lambda d: d.__setitem__(slice(start8, start8), b"\x06garbage" * 50), set()),
        # a message index's length (after chunk 5) changed: skipped unread, it carries the reader past chunk 6
        "an index's length": (lambda d: d.__setitem__(slice(end5 + 1, end5 + 9), (chunks[6][0] - end5 + 40).to_bytes(8, "little")),
                              set()),
    }  # fmt: skip
    for name, (mutate, lost) in cases.items():
        damaged = tmp_path / "damaged.mcap"
        report = _damaged_copy(path, damaged, mutate)
        got = [m.sequence for m in lf.iter_log(damaged, report=report)]
        assert got == [i for i in range(200) if i not in lost], name
        assert report.complete and not report.truncated, name
        assert report.skipped_regions == 1 and any(" read on from the whole chunk there" in p for p in report.problems), (
            name, report.problems)


# derandomized: the same examples on every run (CI must not meet a new one by chance); tens of thousands
# of random ones were run while the reader was written (--hypothesis-seed), and found every case it handles
@settings(max_examples=120, deadline=None, derandomize=True)
@given(at=st.floats(0.0, 1.0), garbage=st.binary(min_size=1, max_size=1500), shift=st.sampled_from([0, -1, 1]),
       compression=st.sampled_from([CompressionType.ZSTD, CompressionType.NONE]))  # fmt: skip
def test_iter_log_past_any_damage_reads_every_chunk_it_does_not_touch(
    at: float, garbage: bytes, shift: int, compression: CompressionType
) -> None:
    # bytes overwritten (shift 0), or put in or lost (±1: the rest of the file shifted) anywhere after the
    # first chunk (which declares the channel): every message read is one written, in order, and every
    # chunk the damage does not touch is read whole — read through, and from a time on through the index
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "d.mcap"
        _compass_log(path, 150, compression)
        chunks = _chunks_and_their_messages(path)
        size = path.stat().st_size
        a = chunks[0][1] + int(at * (size - chunks[0][1] - 1))
        b = a + len(garbage)

        def mutate(data: bytearray) -> None:
            if shift == 0:
                data[a:b] = garbage[: max(0, len(data) - a)]
            elif shift > 0:
                data[a:a] = garbage
            else:
                del data[a:b]

        damaged = Path(d) / "damaged.mcap"
        _damaged_copy(path, damaged, mutate)
        touched_end = b if shift <= 0 else a + 1
        whole = {s for start, end, seqs in chunks if end <= a or start >= touched_end for s in seqs}
        for since in (None, 0):
            report = lf.ReadReport(str(damaged))
            got = [m.sequence for m in lf.iter_log(damaged, report=report, since_ns=since)]
            assert got == sorted(set(got)) and set(got) <= set(range(150)), since
            assert whole <= set(got), (since, sorted(whole - set(got)), report.problems)


def _chunked_log(path: Path, n: int = 300) -> None:
    """A calibration first, then compass and depth messages 1 ms apart, in chunks of a few messages; its
    metadata at the end (where a replay's own goes)."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=400)
        w.start()
        ids = {}
        for spec in (lf.CALIBRATION, lf.COMPASS, lf.DEPTH):
            sid = w.register_schema(spec.schema_name, spec.schema_encoding, spec.schema_bytes())
            ids[spec.topic] = w.register_channel(spec.topic, spec.message_encoding, sid)
        w.add_message(ids[lf.TOPIC_CALIBRATION], 1_000_000, lf.encode_calibration(NOMINAL_PRO_CAMERA, 1_000_000),
                      1_000_000, 0)  # fmt: skip
        for i in range(n):
            t = 2_000_000 + i * 1_000_000
            w.add_message(ids[lf.TOPIC_COMPASS], t, lf.COMPASS.encode({"heading_deg": float(i)}), t, i)
            w.add_message(ids[lf.TOPIC_DEPTH], t, lf.DEPTH.encode({"depth_m": i / 100}), t, i)
        w.add_metadata(lf.METADATA_NAME, {"log_format_version": "1"})
        w.finish()


@pytest.fixture(scope="module")
def chunked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("chunked") / "d.mcap"
    _chunked_log(path)
    return path


def _strip_summary(src: Path, dst: Path) -> None:
    """``src`` without its summary and footer: a file left by a killed recorder, read through."""
    data = src.read_bytes()
    summary_start = int.from_bytes(data[-28:-20], "little")  # the footer's summary_start field
    dst.write_bytes(data[:summary_start])


def test_iter_log_from_a_time_reads_the_same_messages_through_the_index(tmp_path: Path) -> None:
    path, through = tmp_path / "d.mcap", tmp_path / "through.mcap"
    _chunked_log(path)
    _strip_summary(path, through)
    with open(path, "rb") as f:
        summary = lf.read_summary(f)
    assert summary is not None and len(summary.chunk_indexes) > 20
    everything = list(lf.iter_log(path))
    keep = frozenset({lf.TOPIC_CALIBRATION})
    for since in (0, 1_000_001, 150_500_000, 300_000_000, 301_000_001, 10**12):
        for topics in (None, {lf.TOPIC_COMPASS}):
            want = [m for m in everything if (topics is None or m.topic in topics)
                    and (m.log_time >= since or m.topic in keep)]  # fmt: skip
            reports = [lf.ReadReport(str(path)) for _ in range(3)]
            got = [list(lf.iter_log(path, topics, reports[0], since_ns=since, keep=keep)),
                   list(lf.iter_log(path, topics, reports[1], since_ns=since, keep=keep, use_index=False)),
                   list(lf.iter_log(through, topics, reports[2], since_ns=since, keep=keep))]  # fmt: skip
            assert got == [want, want, want], since
            assert reports[0].complete and reports[0].metadata == reports[1].metadata
            assert reports[0].messages == len(want) and not reports[0].problems
            assert reports[2].truncated
    assert lf.log_start_ns(path) == lf.log_start_ns(through) == 1_000_000


@settings(max_examples=40, deadline=None)
@given(since=st.integers(-5, 305_000_000), topics=st.sampled_from([None, {lf.TOPIC_DEPTH}, {lf.TOPIC_CALIBRATION}]),
       keep=st.sampled_from([frozenset(), frozenset({lf.TOPIC_CALIBRATION}), frozenset({lf.TOPIC_DEPTH})]))  # fmt: skip
def test_iter_log_from_any_time_is_the_messages_from_then_on(
    chunked: Path, since: int, topics: set[str] | None, keep: frozenset[str]
) -> None:
    want = [m for m in lf.iter_log(chunked, topics) if m.log_time >= since or m.topic in keep]
    assert list(lf.iter_log(chunked, topics, since_ns=since, keep=keep)) == want


def test_iter_log_through_the_index_reads_no_chunk_before_the_time(tmp_path: Path) -> None:
    # an early chunk damaged: read through, it is skipped and said; through the index it is never read
    path = tmp_path / "d.mcap"
    _chunked_log(path)
    with open(path, "rb") as f:
        summary = lf.read_summary(f)
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)
    ci = chunks[3]
    data = bytearray(path.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length - 20
    data[mid : mid + 8] = b"\xff" * 8
    path.write_bytes(bytes(data))
    since = chunks[10].message_start_time
    keep = frozenset({lf.TOPIC_CALIBRATION})
    indexed, through = lf.ReadReport(str(path)), lf.ReadReport(str(path))
    a = list(lf.iter_log(path, report=indexed, since_ns=since, keep=keep))
    b = list(lf.iter_log(path, report=through, since_ns=since, keep=keep, use_index=False))
    assert a == b and a[0].topic == lf.TOPIC_CALIBRATION and a[1].log_time == since
    assert indexed.skipped_chunks == 0 and not indexed.problems
    assert through.skipped_chunks == 1 and "damaged chunk" in through.problems[0]
    # from before it, through the index too: the damaged chunk is skipped and said, the rest read
    report = lf.ReadReport(str(path))
    c = list(lf.iter_log(path, report=report, since_ns=0))
    assert report.skipped_chunks == 1 and f"damaged chunk at byte {ci.chunk_start_offset}" in report.problems[0]
    assert [m.log_time for m in c] == [m.log_time for m in lf.iter_log(path, use_index=False)]
    # an index that does not lead to its chunk (here: one moved by a byte): the file is read through instead
    good = tmp_path / "good.mcap"
    _chunked_log(good)
    data = bytearray(good.read_bytes())
    moved = chunks[12].chunk_start_offset  # (a chunk after `since`: one the index would lead to)
    off = data.index(moved.to_bytes(8, "little"), int.from_bytes(data[-28:-20], "little"))
    data[off : off + 8] = (moved + 1).to_bytes(8, "little")  # (that chunk index's chunk_start_offset)
    good.write_bytes(bytes(data))
    report = lf.ReadReport(str(good))
    assert list(lf.iter_log(good, report=report, since_ns=since, keep=keep)) == a
    assert report.complete and not report.problems


def test_attachments_are_found_through_the_summary_or_by_walking_the_file(tmp_path: Path) -> None:
    path, through = tmp_path / "a.mcap", tmp_path / "through.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=400)
        w.start()
        w.add_attachment(create_time=0, log_time=0, name="config.json", media_type="application/json", data=b"{}")
        sid = w.register_schema(lf.COMPASS.schema_name, "jsonschema", lf.COMPASS.schema_bytes())
        cid = w.register_channel(lf.TOPIC_COMPASS, "json", sid)
        for i in range(100):
            w.add_message(cid, i, lf.COMPASS.encode({"heading_deg": float(i)}), i, i)
        w.add_attachment(create_time=1, log_time=1, name="notes.txt", media_type="text/plain", data=b"late")
        w.finish()
    _strip_summary(path, through)
    want = [("config.json", "application/json", b"{}"), ("notes.txt", "text/plain", b"late")]
    assert list(lf.iter_attachments(path)) == list(lf.iter_attachments(through)) == want
    # an index that leads elsewhere: the file is walked instead
    with open(path, "rb") as f:
        summary = lf.read_summary(f)
    assert summary is not None and summary.statistics is not None and summary.statistics.attachment_count == 2
    data = bytearray(path.read_bytes())
    first = min(ai.offset for ai in summary.attachment_indexes)
    data[first] = 0x7F  # (its opcode)
    path.write_bytes(bytes(data))
    assert list(lf.iter_attachments(path)) == want[1:]  # (the walk skips a record it does not know)
    none = tmp_path / "none.mcap"
    _chunked_log(none)
    assert list(lf.iter_attachments(none)) == []


def test_iter_log_through_the_index_checks_the_version(tmp_path: Path) -> None:
    newer = tmp_path / "newer.mcap"
    with open(newer, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(lf.COMPASS.schema_name, "jsonschema", lf.COMPASS.schema_bytes())
        cid = w.register_channel(lf.TOPIC_COMPASS, "json", sid)
        w.add_message(cid, 5, lf.COMPASS.encode({"heading_deg": 1.0}), 5, 0)
        w.add_metadata(lf.METADATA_NAME, {"log_format_version": "99"})
        w.finish()
    with pytest.raises(IncompatibleLogVersion, match=r"version 99"):
        list(lf.iter_log(newer, since_ns=10))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(-990_000_000, 990_000_000)), max_size=12000))
def test_in_log_order_is_a_total_stable_order_within_the_window(jitter: list[tuple[int, int]]) -> None:
    msgs = [lf.LogMessage(f"/t{c}", "", "json", i * 1_000_000 + j, 0, i, b"") for i, (c, j) in enumerate(jitter)]
    out = list(lf.in_log_order(msgs))
    assert out == sorted(msgs, key=lambda m: (m.log_time, m.topic, m.sequence))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(-990_000_000, 990_000_000), st.integers(0, 3000)),
                max_size=3000), st.integers(1, 20_000))  # fmt: skip
def test_in_log_order_with_byte_batches_is_the_same_order(jitter: list[tuple[int, int, int]], batch: int) -> None:
    msgs = [lf.LogMessage(f"/t{c}", "", "json", i * 50_000_000 + j, 0, i, b"x" * n)
            for i, (c, j, n) in enumerate(jitter)]  # fmt: skip
    out = list(lf.in_log_order(msgs, batch_bytes=batch))
    assert out == sorted(msgs, key=lambda m: (m.log_time, m.topic, m.sequence))


def test_in_log_order_holds_a_few_mib_of_large_frames_not_4096_of_them() -> None:
    frame = b"\0" * 300_000  # a raw 640×480 grey frame: 4096 of them would be 1.2 GB
    consumed = yielded = peak = 0

    def source() -> Iterator[lf.LogMessage]:
        nonlocal consumed
        for i in range(2000):  # 100 s at 20 Hz
            consumed += len(frame)
            yield lf.LogMessage("/camera/image", "", "", i * 50_000_000, 0, i, frame)

    for m in lf.in_log_order(source()):
        yielded += len(m.data)
        peak = max(peak, consumed - yielded)
    assert yielded == 2000 * len(frame)
    # the 8 MiB batch plus the 2 s window the sort keeps back (40 frames, 12 MB), doubled at most
    assert peak <= lf.REORDER_BATCH_BYTES + 2 * 41 * len(frame)


# -- message contents: checked field by field, a LogFormatError naming the field -------------------------
_CONTROL_OK = {"frame_seq": 3, "port": 0.25, "starboard": -0.5, "vertical": 0, "mode": "tracking",
               "inputs": {"heading_deg": 12.5, "depth_m": 1.0, "manual": None, "stop": False}}  # fmt: skip


@pytest.mark.parametrize(
    ("data", "says"),
    [
        (b"", "/control/command: not JSON"),
        (b"\xff\xfe{}", "/control/command: not JSON"),
        (b"[" * 100_000, "/control/command: not JSON"),
        (b"[0.1, 0.2, 0.3]", "/control/command: not a JSON object but [0.1, 0.2, 0.3]"),
        (b'{"starboard": 0, "vertical": 0}', "/control/command.port: missing"),
        (b'{"port": null, "starboard": 0, "vertical": 0}', "/control/command.port: null, expected a number"),
        (b'{"port": true, "starboard": 0, "vertical": 0}', "/control/command.port: expected a finite number, got true"),
        (b'{"port": NaN, "starboard": 0, "vertical": 0}', "/control/command.port: expected a finite number, got NaN"),
        (b'{"port": 1e999, "starboard": 0, "vertical": 0}', "got Infinity"),
        (b'{"port": 0, "starboard": 1' + b"0" * 400 + b', "vertical": 0}', "/control/command.starboard: expected a finite"),
        (b'{"port": 0, "starboard": 0, "vertical": "up"}', '/control/command.vertical: expected a finite number, got "up"'),
        (b'{"port": 0, "starboard": 0, "vertical": 0, "inputs": [1]}', "/control/command.inputs: expected an object"),
        (b'{"port": 0, "starboard": 0, "vertical": 0, "inputs": {"heading_deg": "n"}}', "/control/command.inputs.heading_deg"),
        (b'{"port": 0, "starboard": 0, "vertical": 0, "inputs": {"manual": [1, 2]}}', "/control/command.inputs.manual"),
        (b'{"port": 0, "starboard": 0, "vertical": 0, "inputs": {"stop": "yes"}}', "/control/command.inputs.stop"),
    ],
)  # fmt: skip
def test_decode_control_names_the_field(data: bytes, says: str) -> None:
    with pytest.raises(LogFormatError, match=None) as exc:
        lf.decode_control(data)
    assert says in str(exc.value)
    assert len(str(exc.value)) < 200 and "\n" not in str(exc.value)  # one line, however long the garbage


def test_decoders_take_what_the_writers_write() -> None:
    inputs, command = lf.decode_control(lf.CONTROL.encode(_CONTROL_OK))
    assert inputs == _CONTROL_OK["inputs"] and command == (0.25, -0.5, 0)
    assert type(command[2]) is int  # as written: an int stays an int (replayed outputs keep their bytes)
    assert lf.decode_control(b'{"port":0,"starboard":0,"vertical":0}')[0] == {}  # no inputs: {}
    assert lf.decode_heading(b'{"heading_deg":359.5}') == 359.5
    assert lf.decode_depth(b'{"depth_m":2}') == 2
    assert lf.decode_skipped(b'{"found":false,"skipped":true}') and not lf.decode_skipped(b'{"found":true}')
    with pytest.raises(LogFormatError, match=r"/track/observation\.skipped: expected true, false or null"):
        lf.decode_skipped(b'{"skipped":1}')
    row = {"frame_seq": 2, "render_time_ns": 5, "fish_in_view": True, "relative": {"range_m": 1.5, "bearing_deg": None}}
    assert lf.decode_truth(lf.canonical_json(row)) == row
    for bad, field in ((dict(row, frame_seq=2.0), "frame_seq"), (dict(row, render_time_ns=True), "render_time_ns"),
                       (dict(row, fish_in_view=None), "fish_in_view"),
                       (dict(row, relative=[]), "relative"), (dict(row, relative={"z_m": "deep"}), "relative.z_m")):  # fmt: skip
        with pytest.raises(LogFormatError, match=rf"/sim/truth\.{field}"):
            lf.decode_truth(json.dumps(bad).encode())


@given(st.binary(max_size=200))
def test_no_bytes_make_a_decoder_raise_anything_but_a_log_format_error(data: bytes) -> None:
    for decode in (lf.decode_control, lf.decode_heading, lf.decode_depth, lf.decode_truth, lf.decode_skipped,
                   lf.decode_calibration, lambda d: lf.decode_grey(lf.COMPRESSED_IMAGE.schema_name, d),
                   lambda d: lf.decode_grey(lf.RAW_IMAGE.schema_name, d)):  # fmt: skip
        try:
            decode(data)
        except LogFormatError:
            pass


def test_a_calibration_must_be_of_a_camera_that_can_be() -> None:
    def cal(**kw: object) -> bytes:
        fields = {"width": 640, "height": 480, "K": [554, 0, 319.5, 0, 554, 239.5, 0, 0, 1], **kw}
        return bytes(lf.CALIBRATION.message_class(**fields).SerializeToString())

    assert lf.decode_calibration(cal()).width == 640
    with pytest.raises(LogFormatError, match=r"a 0×480 camera: each side must be 1…16384"):
        lf.decode_calibration(cal(width=0))
    with pytest.raises(LogFormatError, match=r"a 640×100000 camera"):  # would size a 6.4 GB frame buffer
        lf.decode_calibration(cal(height=100_000))
    with pytest.raises(LogFormatError, match=r"/camera/calibration\.K: not all finite"):
        lf.decode_calibration(cal(K=[float("nan"), 0, 319.5, 0, 554, 239.5, 0, 0, 1]))
    with pytest.raises(LogFormatError, match="empty jpeg image"):
        lf.decode_grey(lf.COMPRESSED_IMAGE.schema_name, lf.COMPRESSED_IMAGE.message_class(format="jpeg").SerializeToString())


def test_messages_of_a_channel_declared_in_a_lost_stretch_are_read_by_the_summarys_or_said(tmp_path: Path) -> None:
    # the first chunk (which declares the channel) damaged in its framing: the chunks after it are read,
    # their messages' channel known from the summary; without a summary (a killed recorder's), unknown:
    # skipped, and said in one line, not dropped in silence
    path = tmp_path / "d.mcap"
    _compass_log(path, 100)
    chunks = _chunks_and_their_messages(path)
    start0 = chunks[0][0]
    damaged = tmp_path / "damaged.mcap"
    report = _damaged_copy(path, damaged, lambda d: d.__setitem__(slice(start0 + 1, start0 + 9), (10**6).to_bytes(8, "little")))
    assert [m.sequence for m in lf.iter_log(damaged, report=report)] == list(range(len(chunks[0][2]), 100))
    assert report.skipped_regions == 1 and report.unknown_channel_messages == 0 and report.complete
    _strip_summary(damaged, damaged)
    report = lf.ReadReport(str(damaged))
    assert list(lf.iter_log(damaged, report=report)) == []
    assert report.skipped_regions == 1 and report.unknown_channel_messages > 90
    assert report.problems[-1] == (f"{damaged}: {report.unknown_channel_messages} message(s) of a channel whose "
                                   "Channel record was not read (lost with a damaged stretch): skipped")  # fmt: skip


def test_a_tail_of_zeros_a_crash_left_is_where_the_file_ends(tmp_path: Path) -> None:
    # a file system can leave a crashed writer's file longer than what it wrote, the rest zeros: the
    # messages are those before them, and the zeros are not walked as records nine bytes at a time
    path = tmp_path / "d.mcap"
    _compass_log(path, 100)
    data = path.read_bytes()
    end = _chunks_and_their_messages(path)[10][1]  # (after a whole chunk)
    crashed = tmp_path / "crashed.mcap"
    crashed.write_bytes(data[:end] + bytes(2_000_000))
    report = lf.ReadReport(str(crashed))
    got = [m.sequence for m in lf.iter_log(crashed, report=report)]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:end])
    assert got == [m.sequence for m in lf.iter_log(cut)] and len(got) > 10
    assert report.truncated and report.problems == [
        f"{crashed}: unreadable after byte {end} of {end + 2_000_000} (last whole record ends there): "
        "record: opcode 0x00, which no record has"
    ]


def _one_chunk_log(path: Path, n: int, compression: CompressionType) -> tuple[int, int]:
    """``n`` compass messages (sequence 0 … n − 1) in a first chunk of a few then one big chunk; the big
    chunk's (start, end) byte."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4 << 20, compression=compression)
        w.start()
        sid = w.register_schema(lf.COMPASS.schema_name, "jsonschema", lf.COMPASS.schema_bytes())
        cid = w.register_channel(lf.TOPIC_COMPASS, "json", sid)
        for i in range(n):
            w.add_message(cid, i, lf.COMPASS.encode({"heading_deg": (i * 7.31) % 360.0}), i, i)
            if i == 9:  # (the first chunk closed: the schema and channel are in it)
                w.flush()
        w.finish()
    chunks = _chunks_and_their_messages(path)
    assert len(chunks) == 2 and chunks[0][2] == list(range(10))
    return chunks[1][0], chunks[1][1]


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4])
def test_what_was_written_of_a_chunk_the_end_of_the_file_cuts_is_read(tmp_path: Path, compression: CompressionType) -> None:
    # a recorder killed (or the power cut) while it wrote a chunk: before, the whole chunk was lost; now the
    # messages written of it are read, said, and counted
    path = tmp_path / "d.mcap"
    n = 20_000
    start, end = _one_chunk_log(path, n, compression)
    data = path.read_bytes()
    original = {m.sequence: bytes(m.data) for m in lf.iter_log(path)}
    cut = tmp_path / "cut.mcap"
    seen = []
    for share in (0.25, 0.5, 0.9):
        at = start + int(share * (end - start))
        cut.write_bytes(data[:at])
        report = lf.ReadReport(str(cut))
        got = [(m.sequence, bytes(m.data)) for m in lf.iter_log(cut, report=report)]
        k = len(got) - 10
        assert [s for s, _ in got] == list(range(len(got))) and all(original[s] == d for s, d in got)  # a prefix, intact
        assert 0 < k < n - 10 and report.truncated and report.salvaged_messages == k, share
        assert report.problems == [
            f"{cut}: unreadable after byte {start} of {at} (last whole record ends there): record: opcode 0x06 "
            "record cut by the end of the file",
            f"{cut}: the chunk there (10..{n - 1} ns) is cut by the end of the file: its first {k} message(s) read, "
            f"not CRC-checked (the CRC covers the whole chunk); {report.problems[1].split('; ')[-1]}",
        ]
        assert report.problems[1].endswith("bytes of its records lost")
        seen.append(k)
    assert seen == sorted(seen)  # the later the cut, the more read
    if compression == CompressionType.NONE:  # uncompressed: everything before the cut but the last record's part
        assert abs(seen[1] - (n - 10) / 2) < 0.01 * n


def test_a_cut_chunk_gives_no_more_than_its_whole_records(tmp_path: Path) -> None:
    # every cut inside the chunk, its head included: never a raise, never a message that was not written
    path = tmp_path / "d.mcap"
    start, end = _one_chunk_log(path, 400, CompressionType.NONE)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    last = 0
    for at in [*range(start, start + 80), *range(start + 80, end, 97)]:
        cut.write_bytes(data[:at])
        report = lf.ReadReport(str(cut))
        got = [m.sequence for m in lf.iter_log(cut, report=report)]
        assert got == list(range(len(got))) and len(got) >= max(10, last), at
        last = len(got)
        assert report.truncated and report.salvaged_messages == len(got) - 10
    # the chunk's head and its records' bytes past what was written: zeros where the write stopped
    cut.write_bytes(data[: start + (end - start) // 2] + bytes(64))
    report = lf.ReadReport(str(cut))
    got = [m.sequence for m in lf.iter_log(cut, report=report)]
    assert got == list(range(len(got))) and 10 < len(got) < 400 and report.salvaged_messages == len(got) - 10


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD])
def test_a_chunk_a_crash_left_ending_in_zeros_gives_what_it_holds_before_them(tmp_path: Path,
                                                                             compression: CompressionType) -> None:  # fmt: skip
    # a file system that made the file longer than what reached the disk (exFAT, XFS after a power cut): the
    # chunk being written is whole by its length, but from where its writing stopped it is zeros, and so is
    # the rest of the file. Its CRC fails; what it holds before the zeros is read all the same
    path = tmp_path / "d.mcap"
    n = 20_000
    start, end = _one_chunk_log(path, n, compression)
    data = path.read_bytes()
    crashed = tmp_path / "crashed.mcap"
    stop = start + (end - start) // 2
    crashed.write_bytes(data[:stop] + bytes(len(data) - stop))
    report = lf.ReadReport(str(crashed))
    got = [m.sequence for m in lf.iter_log(crashed, report=report)]
    k = len(got) - 10
    assert got == list(range(len(got))) and 0 < k < n - 10 and report.salvaged_messages == k
    assert report.skipped_chunks == 0 and report.truncated
    assert report.problems[0] == (
        f"{crashed}: the chunk ending at byte {end} (10..{n - 1} ns) ends in {end - stop} zero bytes where its "
        f"writing stopped (a crash): its first {k} message(s) read, not CRC-checked (the CRC covers the whole "
        f"chunk); {report.problems[0].split('; ')[-1]}"
    )
    assert report.problems[1].startswith(f"{crashed}: unreadable after byte {end} of {len(data)}")


def test_a_damaged_chunk_of_a_whole_file_is_skipped_whole_even_if_it_ends_in_zeros(tmp_path: Path) -> None:
    # a chunk whose last message ends in zeros (the black bottom rows of a raw frame), a byte of it flipped
    # in the middle: damage, not a crash (the file goes on after it), so none of it is taken on trust
    path = tmp_path / "d.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1 << 20, compression=CompressionType.NONE)
        w.start()
        sid = w.register_schema(lf.COMPASS.schema_name, "jsonschema", lf.COMPASS.schema_bytes())
        cid = w.register_channel(lf.TOPIC_COMPASS, "json", sid)
        for i in range(30):
            w.add_message(cid, i, bytes([1 + i]) * 500 + bytes(2000 if i in (19, 29) else 0), i, i)
            if i in (9, 19):
                w.flush()
        w.finish()
    chunks = _chunks_and_their_messages(path)
    assert [c[2] for c in chunks] == [list(range(10)), list(range(10, 20)), list(range(20, 30))]
    s1, e1, _ = chunks[1]
    data = bytearray(path.read_bytes())
    data[(s1 + e1) // 2] ^= 0x40
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    report = lf.ReadReport(str(damaged))
    got = [m.sequence for m in lf.iter_log(damaged, report=report)]
    assert got == [*range(10), *range(20, 30)] and report.salvaged_messages == 0 and report.skipped_chunks == 1
    assert report.complete and "CRC mismatch" in report.problems[0]


def test_salvaging_a_chunk_decompresses_no_more_than_its_header_says() -> None:
    # a cut chunk whose compressed bytes would expand to far more than its stated size (garbage, or a
    # decompression bomb): fed to the decompressor a little at a time, it stops near the stated size
    import tracemalloc

    import zstandard

    bomb = zstandard.ZstdCompressor().compress(bytes(64 << 20))  # 64 MiB of zeros in a few KiB
    assert len(bomb) < 20_000
    tracemalloc.start()
    cut = lf._salvage(b"zstd", bomb, 1000, 0, 1)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert cut.records == [] and cut.bytes_read == 0 and peak < 20 << 20
