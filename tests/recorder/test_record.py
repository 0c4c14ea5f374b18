"""``rovlog record`` end to end: the simulator as a real process on a real pty, files read back with mcap."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import NonSeekingReader, SeekingReader

from recorder import logformat as lf
from recorder.digest import FileDigest, HashCache
from tests.conftest import SimProcess, limited_to

ROVLOG = [sys.executable, "-m", "rovlog.cli"]


def record(sim: SimProcess, out: Path, *extra: str, duration: float = 3.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*ROVLOG, "record", "--link", sim.link, "--camera", sim.camera, "--truth", sim.truth,
         "--protocol", sim.protocol, "--out", str(out), "--duration", str(duration), *extra],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


def read_all(path: Path, seeking: bool) -> list[tuple[str, int, int, bytes]]:
    with open(path, "rb") as f:
        reader = SeekingReader(f) if seeking else NonSeekingReader(f)
        return sorted((ch.topic, m.log_time, m.sequence, m.data) for _, ch, m in reader.iter_messages())


def test_record_pro4_from_simulator(sim: SimProcess, tmp_path: Path) -> None:
    out = tmp_path / "dive.mcap"
    r = record(sim, out, "--image-codec", "jpeg", "--site", "test lake", duration=4.0)
    assert r.returncode == 0, r.stderr
    assert "recorded" in r.stdout

    seeking, streaming = read_all(out, True), read_all(out, False)
    assert seeking == streaming  # both readers, message by message
    by_topic: dict[str, list[tuple[int, int, bytes]]] = {}
    for topic, t, seq, data in seeking:
        by_topic.setdefault(topic, []).append((t, seq, data))
    for topic in (lf.TOPIC_IMAGE, lf.TOPIC_CALIBRATION, lf.TOPIC_COMPASS, lf.TOPIC_DEPTH, lf.TOPIC_THRUSTERS,
                  lf.TOPIC_LINK_STATUS, lf.TOPIC_TRUTH):  # fmt: skip
        assert topic in by_topic, topic
    # 20 Hz for 4 s, less start-up (which a loaded machine can stretch past a second)
    assert len(by_topic[lf.TOPIC_IMAGE]) >= 30
    assert len(by_topic[lf.TOPIC_COMPASS]) >= 30  # 20 Hz link
    assert len(by_topic[lf.TOPIC_TRUTH]) >= 30

    msgs = {m.topic: m for m in lf.iter_log(out)}
    img = lf.decode_image(msgs[lf.TOPIC_IMAGE].schema_name, msgs[lf.TOPIC_IMAGE].data)
    assert img.shape == (480, 640, 3)
    cal = lf.decode_calibration(msgs[lf.TOPIC_CALIBRATION].data)
    assert (cal.width, cal.height, cal.fx) == (640, 480, 554.0)
    for _, _, data in by_topic[lf.TOPIC_COMPASS]:
        c = json.loads(data)
        assert 0.0 <= c["heading_deg"] < 360.0 and c["pitch_deg"] is not None
    for _, _, data in by_topic[lf.TOPIC_DEPTH]:
        d = json.loads(data)
        assert 0.0 <= d["depth_m"] < 10.0 and d["water_temp_c"] is not None
    assert any(json.loads(data)["tether_voltage_v"] for _, _, data in by_topic[lf.TOPIC_DEPTH])  # full CSR reads
    thr = [json.loads(d) for _, _, d in by_topic[lf.TOPIC_THRUSTERS]]
    assert all(t["source"] == "idle" and t["port"] == 0.0 for t in thr)
    truth = json.loads(by_topic[lf.TOPIC_TRUTH][0][2])
    assert set(truth["relative"]) >= {"range_m", "bearing_deg", "z_m"} and "fish_in_view" in truth
    # sequences strictly increase per topic
    for topic, rows in by_topic.items():
        seqs = [s for _, s, _ in sorted(rows)]
        assert seqs == sorted(seqs), topic

    report = lf.ReadReport(str(out))
    list(lf.iter_log(out, report=report))
    meta = report.metadata["rovlog"]
    assert meta["protocol"] == "pro4" and meta["vehicle"] == "VideoRay PRO 4"
    assert meta["calibration_nominal"] == "true" and meta["site"] == "test lake"
    assert meta["log_format_version"] == "1" and "rovlog record" in meta["command_line"]

    # Rerun's own importer reads the file: images as encoded images, the calibration as a pinhole
    rerun = Path(sys.executable).with_name("rerun")
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    rrd = tmp_path / "dive.rrd"
    conv = subprocess.run([str(rerun), "mcap", "convert", str(out), "-o", str(rrd)],
                          capture_output=True, text=True, timeout=120, env=env)  # fmt: skip
    assert conv.returncode == 0, conv.stderr
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60, env=env)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([str(rerun), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=60, env=env)
    lines = printed.stdout.splitlines()
    assert any("/camera/image" in ln and "EncodedImage:blob" in ln for ln in lines)
    assert any("/camera/calibration" in ln and "Pinhole:image_from_camera" in ln for ln in lines)

    info = subprocess.run([*ROVLOG, "info", "--json", str(out)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    j = json.loads(info.stdout)
    assert not j["truncated"] and 3.0 < j["duration_s"] < 6.0
    assert 15 < j["topics"][lf.TOPIC_IMAGE]["rate_hz"] < 25
    assert j["topics"][lf.TOPIC_COMPASS]["schema"] == "rovlog.Compass"
    assert j["metadata"]["rovlog"]["protocol"] == "pro4"


def test_a_recording_is_put_on_the_disk_as_it_goes(sim: SimProcess, tmp_path: Path) -> None:
    # a power cut loses what the OS holds in memory: the recorder syncs each chunk closed on the timer (once a
    # second) and the file when it is finished, in a thread of its own (-vv shows each sync)
    out = tmp_path / "dive.mcap"
    r = subprocess.run(
        [*ROVLOG, "-vv", "record", "--link", sim.link, "--camera", sim.camera, "--protocol", sim.protocol,
         "--out", str(out), "--duration", "3"], capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    syncs = [ln for ln in r.stderr.splitlines() if "recorder.syncer" in ln and f"{out}: on the disk (sync " in ln]
    assert len(syncs) >= 3, r.stderr[-2000:]  # (at least two seconds' chunks, and the finished file)
    assert syncs[-1].endswith(f"(sync {len(syncs)})") and "could not put" not in r.stderr


def test_record_pro3(sim_factory: type[SimProcess], tmp_path: Path) -> None:
    sim = sim_factory("--protocol", "pro3", "--seed", "4")
    out = tmp_path / "pro3.mcap"
    r = record(sim, out, "--image-codec", "png", "--no-hash-cache", duration=2.5)
    assert r.returncode == 0, r.stderr
    assert not Path(os.environ["ROVLOG_HASH_CACHE"]).exists() or not any(Path(os.environ["ROVLOG_HASH_CACHE"]).iterdir())
    compass = [json.loads(m.data) for m in lf.iter_log(out, topics={lf.TOPIC_COMPASS})]
    assert len(compass) > 20 and all(c["pitch_deg"] is None for c in compass)
    depth = [json.loads(m.data) for m in lf.iter_log(out, topics={lf.TOPIC_DEPTH})]
    assert all(d["water_temp_c"] is None and d["depth_m"] >= 0 for d in depth)
    img = next(m for m in lf.iter_log(out, topics={lf.TOPIC_IMAGE}))
    assert img.schema_name == "foxglove.CompressedImage"


def test_sigkill_loses_at_most_the_last_second(sim: SimProcess, tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [*ROVLOG, "record", "--link", sim.link, "--camera", sim.camera, "--out", str(out), "--image-codec", "jpeg"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 200_000):
        time.sleep(0.2)
    time.sleep(2.0)
    kill_ns = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    report = lf.ReadReport(str(out))
    msgs = list(lf.iter_log(out, report=report))
    assert report.truncated and not report.complete
    last = {}
    for m in msgs:
        last[m.topic] = max(last.get(m.topic, 0), m.log_time)
    for topic in (lf.TOPIC_COMPASS, lf.TOPIC_IMAGE):
        assert (kill_ns - last[topic]) / 1e9 < 1.6, topic  # chunk timer 1 s + one cycle of slack
    info = subprocess.run([*ROVLOG, "info", str(out)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "TRUNCATED" in info.stdout


def test_record_from_a_video_file(sim: SimProcess, tmp_path: Path) -> None:
    video = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (320, 240))
    assert vw.isOpened()
    for i in range(30):
        img = np.full((240, 320, 3), 40, np.uint8)
        cv2.circle(img, (10 * i, 120), 20, (0, 0, 255), -1)
        vw.write(img)
    vw.release()
    out = tmp_path / "file.mcap"
    r = subprocess.run(
        [*ROVLOG, "record", "--link", sim.link, "--camera", str(video), "--out", str(out), "--duration", "2.5"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    frames = list(lf.iter_log(out, topics={lf.TOPIC_IMAGE}))
    assert len(frames) == 30
    assert [m.sequence for m in frames] == list(range(30))
    pub = [m.publish_time for m in frames]
    assert pub[0] == 0 and abs(pub[1] - 40_000_000) < 2_000_000  # the file's own timeline, 25 fps
    img = lf.decode_image(frames[5].schema_name, frames[5].data)
    assert img.shape == (240, 320, 3)
    cals = [lf.decode_calibration(m.data) for m in lf.iter_log(out, topics={lf.TOPIC_CALIBRATION})]
    assert (cals[-1].width, cals[-1].height) == (320, 240)  # nominal calibration rescaled to the frames
    status = [json.loads(m.data) for m in lf.iter_log(out, topics={lf.TOPIC_LINK_STATUS})]
    assert any(s["component"] == "camera" and s["state"] == "ended" for s in status)
    assert len(list(lf.iter_log(out, topics={lf.TOPIC_COMPASS}))) > 20  # telemetry went on after the file ended


def test_split_duration(sim: SimProcess, tmp_path: Path) -> None:
    out = tmp_path / "split.mcap"
    r = record(sim, out, "--split-duration", "1", "--image-codec", "jpeg", duration=3.5)
    assert r.returncode == 0, r.stderr
    parts = sorted(tmp_path.glob("split_*.mcap"))
    assert len(parts) >= 3
    seqs = []
    for p in parts:
        report = lf.ReadReport(str(p))
        topics = [m.topic for m in lf.iter_log(p, report=report)]
        assert report.complete and lf.TOPIC_CALIBRATION in topics
        seqs += [m.sequence for m in lf.iter_log(p, topics={lf.TOPIC_COMPASS})]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # each part's SHA-256, taken as it was written, is in the hash cache (by default $ROVLOG_HASH_CACHE,
    # which tests/conftest.py sets per test): its first replay names it without reading it whole
    cache = HashCache(os.environ["ROVLOG_HASH_CACHE"])
    for p in parts:
        d = FileDigest(p, cache)
        assert d.cached and d.hexdigest() == hashlib.sha256(p.read_bytes()).hexdigest(), p


def test_bad_arguments_fail_fast_with_one_line(tmp_path: Path) -> None:
    r = subprocess.run(
        [*ROVLOG, "record", "--link", "/dev/null", "--camera", "0", "--out", "/proc/nope/x.mcap"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "/proc/nope" in r.stderr
    cal = tmp_path / "cal.json"
    cal.write_text('{"width": 640}')
    r = subprocess.run(
        [*ROVLOG, "record", "--link", "/dev/null", "--camera", "0", "--out", str(tmp_path / "o.mcap"),
         "--calibration", str(cal)],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert r.returncode == 2 and "cal.json" in r.stderr and "height" in r.stderr
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(os.urandom(100))
    r = subprocess.run([*ROVLOG, "info", str(bad)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("command", ["record", "run"])
def test_a_recording_of_nothing_fails_and_says_why(tmp_path: Path, command: str) -> None:
    # a wrong device and a wrong camera: kept trying for the whole second (a tether may come up late),
    # the file is written, and the exit says the recording holds nothing
    out = tmp_path / "o.mcap"
    r = subprocess.run(
        [*ROVLOG, command, "--link", str(tmp_path / "no-such-port"), "--camera", str(tmp_path / "no-such.mp4"),
         "--out", str(out), "--duration", "1", *(["--no-keys"] if command == "run" else [])],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 1, r.stderr
    ours = [ln for ln in r.stderr.splitlines() if ln.startswith(f"rovlog {command}: ")]
    assert any("no-such-port" in ln for ln in ours) and any("no-such.mp4" in ln for ln in ours)
    assert ours[-1].startswith(f"rovlog {command}: nothing came in: no camera frame and no telemetry reply in ")
    assert "Traceback" not in r.stderr and lf.TOPIC_CALIBRATION in {m.topic for m in lf.iter_log(out)}


@pytest.mark.parametrize("fmt", ["json", "yaml"])
def test_calibration_files(tmp_path: Path, fmt: str) -> None:
    from recorder.calibration import load_calibration

    if fmt == "json":
        p = tmp_path / "c.json"
        p.write_text(json.dumps({"width": 640, "height": 480, "K": [500, 0, 320, 0, 501, 240, 0, 0, 1],
                                 "D": [0.1, 0, 0, 0, 0]}))  # fmt: skip
    else:
        p = tmp_path / "c.yaml"
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", 640)
        fs.write("image_height", 480)
        fs.write("camera_matrix", np.array([[500.0, 0, 320], [0, 501, 240], [0, 0, 1]]))
        fs.write("distortion_coefficients", np.array([[0.1, 0, 0, 0, 0]]))
        fs.release()
    cam = load_calibration(p)
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 500, 501, 320, 240)
    assert cam.distortion[0] == pytest.approx(0.1)


def test_committed_sample_log_reads_complete() -> None:
    sample = Path(__file__).resolve().parents[2] / "logs" / "sample-pro4.mcap"
    from recorder.info import log_info

    j = log_info(sample).to_json()
    assert j["complete"] and not j["truncated"]
    for topic in (lf.TOPIC_IMAGE, lf.TOPIC_COMPASS, lf.TOPIC_DEPTH, lf.TOPIC_THRUSTERS, lf.TOPIC_TRUTH):
        assert j["topics"][topic]["count"] > 50 and j["topics"][topic]["gaps"] == 0


def test_sigint_ends_with_a_complete_file(sim: SimProcess, tmp_path: Path) -> None:
    out = tmp_path / "int.mcap"
    proc = subprocess.Popen(
        [*ROVLOG, "record", "--link", sim.link, "--camera", sim.camera, "--out", str(out), "--image-codec", "jpeg"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=20)
    assert proc.returncode == 0, stderr
    report = lf.ReadReport(str(out))
    n = sum(1 for _ in lf.iter_log(out, report=report))
    assert report.complete and n > 50
    meta = report.metadata["rovlog"]
    assert (meta["camera_width"], meta["camera_height"]) == ("640", "480")


def test_vehicle_lost_mid_dive_is_logged_and_recording_goes_on(sim_factory: type[SimProcess], tmp_path: Path) -> None:
    sim = sim_factory("--seed", "8")
    out = tmp_path / "lost.mcap"
    proc = subprocess.Popen(
        [*ROVLOG, "record", "--link", sim.link, "--camera", sim.camera, "--out", str(out), "--duration", "5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(2.0)
    sim.stop()  # the tether is cut: the pty and the camera stream both go away
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr
    assert "link disconnected" in stderr and "camera" in stderr
    report = lf.ReadReport(str(out))
    msgs = list(lf.iter_log(out, report=report))
    assert report.complete
    events = [json.loads(m.data) for m in msgs if m.topic == lf.TOPIC_LINK_STATUS]
    assert any(e["component"] == "link" and e["state"] == "disconnected" for e in events)
    assert any(e["component"] == "camera" and e["state"] in ("reconnecting", "unavailable") for e in events)
    counters = [e for e in events if e["kind"] == "counters"]
    assert counters[-1]["counters"]["camera_frames"] > 5  # 2 s at 20 Hz before the cut (slow start-ups under load)
    assert max(m.log_time for m in msgs if m.topic == lf.TOPIC_LINK_STATUS) > min(m.log_time for m in msgs) + 4e9


def test_status_stamps_never_go_back_in_sequence_order() -> None:
    """Events are stamped by the thread that saw them, counters by the writer loop: a racing event that
    arrives with an older time than the last status message is stamped no earlier than it."""
    import threading
    from types import SimpleNamespace

    from recorder.record import Recorder

    r = SimpleNamespace(_seq_lock=threading.Lock(), _status_seq=0, _status_last_t=-(2**63))
    stamps = [Recorder._status_stamp(r, t) for t in (100, 250, 200, 300, 300, 120)]  # type: ignore[arg-type]
    assert [s for s, _ in stamps] == [1, 2, 3, 4, 5, 6]
    assert [t for _, t in stamps] == [100, 250, 250, 300, 300, 300]


def test_garbage_truth_lines_are_counted_and_said_not_recorded(sim: SimProcess, tmp_path: Path) -> None:
    """A truth stream (a real HTTP server) with lines that are not JSON objects, and records whose fields
    are not as the schema says: the good ones are recorded, the rest counted and said, the stream kept."""
    import http.server
    import threading

    good = [{"frame_seq": k, "render_time_ns": 1000 * k, "fish_in_view": True,
             "relative": {"range_m": 1.0, "bearing_deg": 2.0, "z_m": 0.1}} for k in range(6)]  # fmt: skip
    lines = [json.dumps(good[0]), "not json", json.dumps(good[1]), "[1, 2]",
             json.dumps({**good[2], "frame_seq": "x"}), json.dumps(good[3]),
             json.dumps({**good[2], "relative": {"range_m": float("nan")}}),
             json.dumps({k: v for k, v in good[4].items() if k != "fish_in_view"}), json.dumps(good[5])]  # fmt: skip
    done = threading.Event()

    class Truth(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.end_headers()
            self.wfile.write("".join(x + "\n" for x in lines).encode())
            self.wfile.flush()
            done.wait(30)  # the stream stays open, as the simulator's does

        def log_message(self, *args: object) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Truth)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}/truth"
    out = tmp_path / "dive.mcap"
    try:
        r = subprocess.run(
            [*ROVLOG, "record", "--link", sim.link, "--camera", sim.camera, "--truth", url,
             "--protocol", sim.protocol, "--out", str(out), "--duration", "2.5"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        done.set()
        server.shutdown()
    assert r.returncode == 0, r.stderr
    assert (f"truth: 2 line(s) from {url} not JSON objects and 3 record(s) not as the schema says, skipped; "
            'the first: /sim/truth.frame_seq: expected an integer, got "x"') in r.stderr  # fmt: skip
    recorded = [json.loads(m.data) for m in lf.iter_log(out, topics={lf.TOPIC_TRUTH})]
    assert recorded == [good[k] for k in (0, 1, 3, 5)]  # (2 and 4 were sent only spoilt)
    counters = [json.loads(m.data)["counters"] for m in lf.iter_log(out, topics={lf.TOPIC_LINK_STATUS})
                if json.loads(m.data)["kind"] == "counters"]  # fmt: skip
    assert counters[-1]["truth_lines"] == 9 - 2 and counters[-1]["truth_bad"] == 5


def test_a_full_disk_is_said_in_one_line_and_what_was_written_stays(sim: SimProcess, tmp_path: Path) -> None:
    out = tmp_path / "full.mcap"
    r = subprocess.run(
        [*ROVLOG, "record", "--link", sim.link, "--camera", sim.camera, "--out", str(out), "--duration", "4"],
        capture_output=True, text=True, timeout=60, preexec_fn=limited_to(1_500_000),
    )  # fmt: skip
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    said = [ln for ln in r.stderr.splitlines() if ln.startswith("rovlog record: ")]
    assert said[0] == (f"rovlog record: writing {out} failed: File too large; the log is readable up to the last "
                       "chunk written before it")  # fmt: skip
    assert said[-1].endswith(" writes failed in all") and r.stderr.count("ERROR") == 1
    report = lf.ReadReport(str(out))
    topics = [m.topic for m in lf.iter_log(out, report=report)]
    assert report.truncated and topics.count(lf.TOPIC_IMAGE) >= 2  # (raw frames, 300 kB each)
    # the count said leaves out the messages of the chunks whose writes failed, said apart; a write the OS
    # took in part left the start of its chunk, whose whole messages the reader takes too (salvaged)
    lost = next(ln for ln in said if " message(s) not in the log's index: lost with the chunks whose writes failed" in ln)
    counted = int(r.stdout.split(" telemetry replies, ")[1].split(" messages")[0])
    n_lost = int(lost.split("rovlog record: ")[1].split(" ")[0])
    assert n_lost > 0 and len(topics) - report.salvaged_messages <= counted
    assert report.salvaged_messages <= n_lost
    info = subprocess.run([*ROVLOG, "info", str(out)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "TRUNCATED" in info.stdout


def test_a_recorded_dive_is_not_overwritten_unless_asked(sim: SimProcess, tmp_path: Path) -> None:
    out = tmp_path / "dive.mcap"
    assert record(sim, out, duration=1.0).returncode == 0
    before = out.read_bytes()
    r = record(sim, out, duration=1.0)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr == f"rovlog: cannot write {out}: exists: a recorded dive is not overwritten (--overwrite replaces it)\n"
    assert out.read_bytes() == before
    r = record(sim, out, "--overwrite", duration=1.0)
    assert r.returncode == 0 and out.read_bytes() != before
    # a split series: by the names of its parts
    (tmp_path / "series_000.mcap").write_bytes(before)
    r = record(sim, tmp_path / "series.mcap", "--split-duration", "5", duration=1.0)
    assert r.returncode == 2 and f"cannot write {tmp_path / 'series_000.mcap'}: exists" in r.stderr


def test_overwrite_replaces_a_split_series_whole(tmp_path: Path) -> None:
    out = tmp_path / "dive.mcap"
    old = [tmp_path / f"dive_{i:03d}.mcap" for i in range(4)]
    for p in old:
        p.write_bytes(b"the old dive")
    other = tmp_path / "dive_notes.txt"
    other.write_text("not a part")
    base = [*ROVLOG, "record", "--link", str(tmp_path / "no-port"), "--camera", str(tmp_path / "no.mp4"),
            "--out", str(out), "--split-duration", "60", "--duration", "0.5"]  # fmt: skip
    r = subprocess.run(base, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "dive_000.mcap: exists" in r.stderr
    assert all(p.read_bytes() == b"the old dive" for p in old)  # refused: nothing touched
    r = subprocess.run([*base, "--overwrite"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1  # (it recorded nothing: no port, no camera)
    # the new series is one part; the old one's later parts did not stay on as if they followed it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dive_000.mcap", "dive_notes.txt"]
    assert old[0].read_bytes() != b"the old dive" and other.read_text() == "not a part"
