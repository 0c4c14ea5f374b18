"""``rovlog info``: a closed rovlog file described from its summary and its writer's counts, the same as read
through; any other file, and any file with ``verify``, read through."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.writer import Writer

from hwlink.camera_model import NOMINAL_PRO_CAMERA
from hwlink.clock import ManualClock
from recorder import logformat as lf
from recorder.digest import FileState, HashCache
from recorder.info import format_info, log_info
from recorder.writer import LogWriter, WriterConfig

TOPICS = {**lf.JSON_TOPICS, lf.TOPIC_CALIBRATION: lf.CALIBRATION}
REFERENCE_SAMPLE = Path(__file__).resolve().parents[2] / "logs" / "sample-pro4.mcap"


def _same_but_how_read(path: Path) -> dict:
    fast, full = log_info(path).to_json(), log_info(path, verify=True).to_json()
    assert fast.pop("from_summary") and not full.pop("from_summary")
    # (read through, the file's SHA-256 is taken; from the summary, without a hash cache, it is not known)
    assert fast.pop("sha256") is None and full.pop("sha256") == hashlib.sha256(path.read_bytes()).hexdigest()
    assert fast == full
    return fast


def _dive(path: Path, config: WriterConfig | None = None) -> LogWriter:
    # compass at 20 Hz with sequence numbers that skip (3 missing) and go back once; depth; a calibration
    clock = ManualClock()
    w = LogWriter(path, TOPICS, metadata={"log_format_version": "1", "site": "test"},
                  monotonic_ns=clock.monotonic_ns, config=config, sticky=(lf.TOPIC_CALIBRATION,))  # fmt: skip
    w.write(lf.TOPIC_CALIBRATION, 0, 0, 0, lf.encode_calibration(NOMINAL_PRO_CAMERA, 0))
    seqs = [*range(0, 40), *range(43, 60), 50, *range(60, 80)]
    for k, seq in enumerate(seqs):
        t = 1_000_000 + k * 50_000_000
        w.write(lf.TOPIC_COMPASS, t, t, seq, lf.COMPASS.encode({"heading_deg": float(k % 360)}))
        if k % 2 == 0:
            w.write(lf.TOPIC_DEPTH, t + 1, t + 1, k // 2, lf.DEPTH.encode({"depth_m": 1.0 + k / 100}))
        clock.advance(0.05)
    return w


def test_a_closed_rovlog_file_is_described_from_its_summary_as_read_through(tmp_path: Path) -> None:
    path = tmp_path / "dive.mcap"
    w = _dive(path)
    w.metadata_at_end("rovlog.replay", {"k": "at the end"})
    w.close()
    j = _same_but_how_read(path)
    compass = j["topics"][lf.TOPIC_COMPASS]
    assert (compass["count"], compass["gaps"], compass["out_of_order"]) == (78, 3, 1)
    assert j["message_count"] == 1 + 78 + 39 and j["complete"] and not j["problems"]
    assert j["metadata"]["rovlog"]["site"] == "test" and j["metadata"]["rovlog.replay"] == {"k": "at the end"}
    assert lf.TOPIC_STATS_METADATA not in j["metadata"]  # (what the topic table shows)
    assert "read:      its summary and its writer's counts" in format_info(log_info(path))


def test_each_file_of_a_split_series_is_described_from_its_summary(tmp_path: Path) -> None:
    w = _dive(tmp_path / "dive.mcap", WriterConfig(split_duration_s=1.5))
    w.close()
    assert len(w.paths) >= 3
    counts = [_same_but_how_read(p)["topics"][lf.TOPIC_CALIBRATION]["count"] for p in w.paths]
    assert counts == [1] * len(w.paths)  # (the sticky calibration repeated at the start of each file)


def _compass_file(path: Path, n: int, counts_text: str) -> None:
    """A file of another writer (mcap's): ``n`` compass messages, and ``counts_text`` as the topic's counts."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("rovlog.Compass", "jsonschema", lf.COMPASS.schema_bytes())
        ch = w.register_channel(lf.TOPIC_COMPASS, "json", schema)
        for i in range(n):
            w.add_message(ch, i, lf.COMPASS.encode({"heading_deg": 1.0}), i, i)
        w.add_metadata(lf.TOPIC_STATS_METADATA, {lf.TOPIC_COMPASS: counts_text})
        w.finish()


def test_files_without_the_writers_counts_or_with_counts_that_disagree_are_read_through(tmp_path: Path) -> None:
    # rovlog's committed sample (written before the writer counted) and a file of another writer
    info = log_info(REFERENCE_SAMPLE)
    assert not info.from_summary and info.to_json()["topics"][lf.TOPIC_IMAGE]["count"] > 50
    assert "read:      every chunk" in format_info(info)
    # counts that disagree with the summary (a topic's count one off): not believed
    path = tmp_path / "lying.mcap"
    _compass_file(path, 5, lf.TopicStats(count=6, bytes=100, first_ns=0, last_ns=4, last_seq=4).to_text())
    info = log_info(path)
    assert not info.from_summary and info.to_json()["topics"][lf.TOPIC_COMPASS]["count"] == 5


@pytest.mark.parametrize("text", ['{"count": -1}', "[]", "not json", '{"bytes":1,"count":"5","gaps":0}'])
def test_counts_that_are_not_counts_are_read_through(tmp_path: Path, text: str) -> None:
    path = tmp_path / "bad.mcap"
    _compass_file(path, 1, text)
    info = log_info(path)
    assert not info.from_summary and info.to_json()["topics"][lf.TOPIC_COMPASS]["count"] == 1


def test_a_damaged_chunk_is_found_by_verify(tmp_path: Path) -> None:
    # a byte of a closed file's first chunk changed after it was written (a bad disk sector): the summary
    # describes the file as written; --verify reads every chunk, checks its CRC, and finds it
    path = tmp_path / "dive.mcap"
    w = _dive(path, WriterConfig(chunk_size=2048, compression="none"))
    w.close()
    data = bytearray(path.read_bytes())
    at = data.index(b'"heading_deg":5.0')
    data[at + 15] ^= 0x01
    path.write_bytes(bytes(data))
    fast, full = log_info(path).to_json(), log_info(path, verify=True).to_json()
    assert fast["from_summary"] and fast["skipped_chunks"] == 0 and fast["message_count"] == 118
    assert not full["from_summary"] and full["skipped_chunks"] == 1 and full["message_count"] < 118
    assert "CRC mismatch" in full["problems"][0]


def test_json_of_several_files_is_one_array_with_the_unreadable_ones_in_it(tmp_path: Path) -> None:
    golden = Path(__file__).resolve().parents[1] / "golden" / "dive-seed21.mcap"
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"junk")
    cmd = [sys.executable, "-m", "rovlog.cli", "info", "--json"]
    r = subprocess.run([*cmd, str(golden), str(junk), str(tmp_path / "none.mcap")], capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    assert r.returncode == 2
    files = json.loads(r.stdout)  # one document, whatever was unreadable
    assert [f["path"] for f in files] == [str(golden), str(junk), str(tmp_path / "none.mcap")]
    assert files[0]["message_count"] == 679 and "not an MCAP file" in files[1]["error"]
    assert files[2]["error"] == "no such file"
    one = subprocess.run([*cmd, str(golden)], capture_output=True, text=True, timeout=60)
    assert one.returncode == 0 and json.loads(one.stdout) == files[0]  # one file: its object, as before


def test_info_shows_the_sha256_it_takes_or_the_hash_cache_has_and_verify_takes_it_afresh(tmp_path: Path) -> None:
    path = tmp_path / "dive.mcap"
    _dive(path).close()
    want = hashlib.sha256(path.read_bytes()).hexdigest()
    cmd = [sys.executable, "-m", "rovlog.cli", "info", str(path)]

    def info(*flags: str) -> dict:
        r = subprocess.run([*cmd, "--json", *flags], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)

    assert info()["sha256"] is None  # described from its summary: nothing read, nothing known yet
    assert info("--verify")["sha256"] == want  # read through: taken, and kept ($ROVLOG_HASH_CACHE, the test's)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert f"sha256:    {want} (from the hash cache)" in again.stdout.splitlines()  # known, still nothing read
    assert info("--no-hash-cache")["sha256"] is None
    # the cache cannot see bytes that rot in place: --verify does not take its word, and puts it right
    cache = HashCache(os.environ["ROVLOG_HASH_CACHE"])
    cache.put(FileState.of(path), "0" * 64)
    assert info()["sha256"] == "0" * 64 and info("--verify")["sha256"] == want and info()["sha256"] == want
