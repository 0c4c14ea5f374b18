"""``rovlog recover``: what a killed recorder or a damaged disk left, rewritten as a whole, indexed log with
the same messages, schemas, metadata and attachments."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.summary import Summary

from hwlink.camera_model import NOMINAL_PRO_CAMERA
from hwlink.clock import ManualClock
from recorder import logformat as lf
from recorder.digest import FileDigest, HashCache
from recorder.errors import NotAnMcapFile, UnwritableOutput
from recorder.info import format_info, log_info
from recorder.recover import RECOVER_METADATA, recover
from recorder.writer import LogWriter, WriterConfig

ROVLOG = [sys.executable, "-m", "rovlog.cli"]
TOPICS = {**lf.JSON_TOPICS, lf.TOPIC_CALIBRATION: lf.CALIBRATION, lf.TOPIC_IMAGE: lf.COMPRESSED_IMAGE}


def _messages(path: Path) -> list[tuple[str, str, str, int, int, int, bytes]]:
    return [(m.topic, m.schema_name, m.message_encoding, m.log_time, m.publish_time, m.sequence, m.data)
            for m in lf.iter_log(path)]  # fmt: skip


def _dive(path: Path) -> None:
    """A closed rovlog log: metadata, an attachment, a calibration, frames and telemetry in small chunks."""
    w = LogWriter(path, TOPICS, metadata={"log_format_version": "1", "site": "test lake"},
                  monotonic_ns=ManualClock().monotonic_ns, config=WriterConfig(chunk_size=4000))  # fmt: skip
    w.add_attachment_on_open("config.json", "application/json", b'{"k":1}')
    w.write(lf.TOPIC_CALIBRATION, 1, 1, 0, lf.encode_calibration(NOMINAL_PRO_CAMERA, 1))
    for i in range(200):
        t = 10 + i * 50_000_000
        w.write(lf.TOPIC_COMPASS, t, t, i, lf.COMPASS.encode({"heading_deg": float(i % 360)}))
        w.write(lf.TOPIC_DEPTH, t + 1, t + 1, i, lf.DEPTH.encode({"depth_m": i / 100}))
        if i % 4 == 0:
            w.write(lf.TOPIC_IMAGE, t + 2, t, i // 4, bytes([i % 256]) * 700)  # (bytes only: copied, not decoded)
    w.metadata_at_end("rovlog.replay", {"k": "v"})
    w.close()


def _summary(path: Path) -> Summary | None:
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def test_a_killed_recorders_file_is_recovered_whole_and_indexed(tmp_path: Path) -> None:
    src = tmp_path / "dive.mcap"
    _dive(src)
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with open(cut, "rb") as f:
        assert lf.read_summary(f) is None  # (a killed recorder's file has no summary)
    out = tmp_path / "recovered.mcap"
    res = recover(cut, out)
    want = _messages(cut)
    assert 0 < len(want) < len(_messages(src)) and _messages(out) == want  # the same messages, in order
    summary = _summary(out)
    assert summary is not None and summary.statistics.message_count == len(want) and summary.chunk_indexes
    assert list(lf.iter_attachments(out)) == [("config.json", "application/json", b'{"k":1}')]
    report = lf.ReadReport(str(out))
    for _ in lf.iter_log(out, report=report):
        pass
    assert report.complete and not report.problems
    assert report.metadata["rovlog"] == {"log_format_version": "1", "site": "test lake"}
    rec = report.metadata[RECOVER_METADATA]
    assert rec["source"] == "cut.mcap" and rec["source_sha256"] == FileDigest(cut).hexdigest()
    assert json.loads(rec["problems"]) == res.problems and "unreadable after byte" in res.problems[0]
    # the schemas as the source declared them; info describes it from its summary, as read through
    assert {c.topic: summary.schemas[c.schema_id].data for c in summary.channels.values()} == {
        t: TOPICS[t].schema_bytes() for t in res.topics
    }
    info = log_info(out)
    assert info.from_summary and info.to_json()["message_count"] == len(want)
    # the same source gives the same bytes
    again = tmp_path / "again.mcap"
    recover(cut, again)
    assert again.read_bytes() == out.read_bytes()


def test_a_file_damaged_in_the_middle_is_recovered_with_its_metadata_at_the_end(tmp_path: Path) -> None:
    src = tmp_path / "dive.mcap"
    _dive(src)
    summary = _summary(src)
    ci = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[4]
    data = bytearray(src.read_bytes())
    data[ci.chunk_start_offset + 1 : ci.chunk_start_offset + 9] = (10**9).to_bytes(8, "little")  # its length
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    out = tmp_path / "recovered.mcap"
    res = recover(damaged, out)
    assert _messages(out) == _messages(damaged) and 0 < len(_messages(out)) < len(_messages(src))
    report = lf.ReadReport(str(out))
    for _ in lf.iter_log(out, report=report):
        pass
    assert report.metadata["rovlog.replay"] == {"k": "v"} and not report.problems
    assert any("read on from the whole chunk there" in p for p in res.problems)


def test_every_conformance_file_is_recovered_with_the_same_messages(reference: Path, tmp_path: Path) -> None:
    # every writer option of the MCAP suite (chunked or not, indexed or not, with or without a summary):
    # the recovered file reads as the source, message for message, but for channels without a schema
    # (MCAP allows them; rovlog writes none), which are left out and said
    n = 0
    for path in sorted((reference / "mcap-conformance").rglob("*.mcap")):
        out = tmp_path / "r.mcap"
        res = recover(path, out)
        report = lf.ReadReport(str(path))
        want = [(m.topic, m.log_time, m.publish_time, m.sequence, m.data) for m in lf.iter_log(path, report=report)
                if report.declared[m.topic].schema_name]  # fmt: skip
        assert [(m.topic, m.log_time, m.publish_time, m.sequence, m.data) for m in lf.iter_log(out)] == want, path.name
        assert sum(res.left_out.values()) == report.messages - len(want), path.name
        assert list(lf.iter_attachments(out)) == list(lf.iter_attachments(path)), path.name
        n += bool(want)
    assert n > 100


def test_recover_cli(tmp_path: Path) -> None:
    src = tmp_path / "dive.mcap"
    _dive(src)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:20_000])
    out = tmp_path / "r.mcap"
    r = subprocess.run([*ROVLOG, "recover", str(cut), "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    n = len(_messages(cut))
    assert r.stdout == f"recovered {n} messages of 4 topic(s) and 1 attachment(s) from {cut} -> {out}\n"
    assert r.stderr.startswith(f"rovlog recover: {cut}: unreadable after byte ")
    cache = HashCache(os.environ["ROVLOG_HASH_CACHE"])  # (tests/conftest.py: the test's own)
    for path in (cut, out):  # both hashed whole, as read and as written: kept for their replays
        d = FileDigest(path, cache)
        assert d.cached and d.hexdigest() == hashlib.sha256(path.read_bytes()).hexdigest(), path
    # an existing output is not written over unless asked; the input never
    r = subprocess.run([*ROVLOG, "recover", str(cut), "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr == f"rovlog: {out} exists: give another --out, or --overwrite to replace it\n"
    r = subprocess.run([*ROVLOG, "recover", str(cut), "--out", str(out), "--overwrite"], capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert r.returncode == 0
    before = cut.read_bytes()
    r = subprocess.run([*ROVLOG, "recover", str(cut), "--out", str(cut)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "is the input" in r.stderr and cut.read_bytes() == before
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log")
    r = subprocess.run([*ROVLOG, "recover", str(bad), "--out", str(tmp_path / "b.mcap")], capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not an MCAP file" in r.stderr
    assert not (tmp_path / "b.mcap").exists()


def test_bad_inputs_leave_no_output(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log")
    with pytest.raises(NotAnMcapFile):
        recover(bad, tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()
    with pytest.raises(UnwritableOutput, match="is the input"):
        recover(bad, bad)


def test_a_recovered_run_replays_and_checks_as_the_file_it_came_from(tmp_path: Path) -> None:
    # the golden `rovlog run` dive cut as a killed run leaves it: recovered, it replays with the run's own
    # configuration (its config.json attachment) to the same outputs, and --check says the same
    from replay.engine import replay

    golden = Path(__file__).resolve().parents[1] / "golden" / "dive-seed21.mcap"
    data = golden.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 5])
    recovered = tmp_path / "recovered.mcap"
    recover(cut, recovered)
    a = replay([cut], tmp_path / "a.mcap", check=True)
    b = replay([recovered], tmp_path / "b.mcap", check=True)
    assert a.frames == b.frames > 20 and a.config_sha256 == b.config_sha256
    assert (a.divergence, a.counterfactual_from_ns) == (b.divergence, b.counterfactual_from_ns)
    outputs = [_messages(tmp_path / n) for n in ("a.mcap", "b.mcap")]
    assert outputs[0] == outputs[1] and outputs[0]


def test_what_was_written_of_the_chunk_a_power_cut_stopped_is_recovered(tmp_path: Path) -> None:
    # frames (incompressible: the chunks are written uncompressed, as rovlog writes JPEG frames) and
    # telemetry in chunks of a MiB, the file cut inside the last one: its whole messages are recovered too
    import random

    rng = random.Random(5)
    src = tmp_path / "dive.mcap"
    w = LogWriter(src, TOPICS, metadata={"log_format_version": "1"}, monotonic_ns=ManualClock().monotonic_ns,
                  config=WriterConfig(chunk_size=1 << 20))  # fmt: skip
    for i in range(120):
        t = 10 + i * 50_000_000
        w.write(lf.TOPIC_COMPASS, t, t, i, lf.COMPASS.encode({"heading_deg": float(i % 360)}))
        w.write(lf.TOPIC_IMAGE, t + 2, t, i, rng.randbytes(20_000))
    w.close()
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.75)])
    info = log_info(cut)
    j = info.to_json()
    assert j["truncated"] and j["salvaged_messages"] > 10
    assert "salvaged:  " in format_info(info)
    out = tmp_path / "recovered.mcap"
    res = recover(cut, out)
    got, whole = _messages(out), _messages(src)
    assert got == whole[: len(got)] and len(got) == j["message_count"]  # every message read, byte for byte
    assert 0.7 * len(whole) < len(got) < 0.8 * len(whole)  # what a cut at 3/4 of the bytes leaves
    assert any("is cut by the end of the file: its first" in p for p in res.problems)
