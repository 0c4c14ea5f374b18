"""Garbage inside a readable log — a message whose contents are not what its topic says — on real MCAP files
made from the golden dive: replay, ``--check``, compare and view go on past it, count it and name the first
one (topic, log time, sequence, field); none of them stops or raises."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer

from recorder import logformat as lf
from recorder.info import log_info
from replay.compare import compare
from replay.engine import replay
from replay.view import view

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "dive-seed21.mcap"
ROVLOG = [sys.executable, "-m", "rovlog.cli"]

Edit = Callable[[str, int, bytes], bytes | None]
"""(topic, sequence, data) → the message's new data, or None to keep it."""


def rewrite(dst: Path, edit: Edit, *, src: Path = GOLDEN, topics: set[str] | None = None, end_s: float | None = None,
            config: bytes | None = None, schemas: dict[str, tuple[str, str]] | None = None) -> Path:  # fmt: skip
    """``src`` copied to ``dst`` record for record (schemas, channels, metadata, attachments, messages in log-time order),
    each message's data through ``edit``; only ``topics`` (None: all), only the first ``end_s`` seconds;
    ``config``: the ``config.json`` attachment's new contents; ``schemas``: schema name → (new name, new
    encoding)."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(g)
        w.start(profile=reader.get_header().profile, library="tests")
        renamed = {sid: (schemas or {}).get(s.name, (s.name, s.encoding)) for sid, s in summary.schemas.items()}
        ids = {sid: w.register_schema(*renamed[sid], s.data) for sid, s in summary.schemas.items()}
        channels = {cid: w.register_channel(c.topic, c.message_encoding, ids.get(c.schema_id, 0), c.metadata)
                    for cid, c in summary.channels.items() if topics is None or c.topic in topics}  # fmt: skip
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        for a in reader.iter_attachments():  # (the config the live run used)
            data = config if config is not None and a.name == "config.json" else a.data
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, data)
        t0 = None
        for _, channel, msg in reader.iter_messages(log_time_order=True):
            t0 = msg.log_time if t0 is None else t0
            if channel.id not in channels or (end_s is not None and msg.log_time - t0 > end_s * 1e9):
                continue
            new = edit(channel.topic, msg.sequence, msg.data)
            w.add_message(channels[channel.id], msg.log_time, msg.data if new is None else new, msg.publish_time,
                          msg.sequence)  # fmt: skip
        w.finish()
    return dst


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The golden dive with live outputs that this code reproduces (its replay, with its inputs): what
    ``rovlog run`` leaves, so ``--check`` passes on it as it is."""
    out = tmp_path_factory.mktemp("live") / "live.mcap"
    replay([GOLDEN], out, with_inputs=True)
    assert replay([out], out.with_name("again.mcap"), check=True).divergence is None
    return out


def at(topic: str, seq: int, data: bytes) -> Edit:
    """Replace the message of ``topic`` with sequence ``seq``."""
    return lambda t, s, _d: data if (t, s) == (topic, seq) else None


def rovlog(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    return subprocess.run([*ROVLOG, *args], capture_output=True, text=True, timeout=180, env=env)


def test_garbage_control_command_is_counted_and_check_names_its_frame(live: Path, tmp_path: Path) -> None:
    log = rewrite(tmp_path / "g.mcap", at(lf.TOPIC_CONTROL, 20, b'{"frame_seq":20,"port":"full ahead"}'), src=live)
    r = rovlog("replay", str(log), "--out", str(tmp_path / "o.mcap"), "--check", "--quiet")
    assert r.returncode == 1 and "Traceback" not in r.stderr  # 1: a divergence, not 2 (bad input)
    assert "1 /control/command message(s) not usable" in r.stderr
    assert "(sequence 20): /control/command.port: expected a finite number, got \"full ahead\"" in r.stderr
    assert "/control/command frame 20" in r.stdout  # the first divergence: the logged command is garbage
    # every other frame replays (its inputs from the telemetry instead of the garbage record)
    out = list(lf.iter_log(tmp_path / "o.mcap", topics={lf.TOPIC_CONTROL}))
    assert len(out) == sum(1 for _ in lf.iter_log(GOLDEN, topics={lf.TOPIC_CONTROL}))


def test_an_undecodable_frame_is_not_replayed_and_the_rest_are(live: Path, tmp_path: Path) -> None:
    broken = lf.COMPRESSED_IMAGE.message_class(format="jpeg", data=b"\xff\xd8 not a jpeg").SerializeToString()
    log = rewrite(tmp_path / "g.mcap", at(lf.TOPIC_IMAGE, 30, broken), src=live)
    res = replay([log], tmp_path / "o.mcap", check=True)
    frames = sum(1 for _ in lf.iter_log(GOLDEN, topics={lf.TOPIC_IMAGE}))
    assert res.frames == frames - 1 and res.bad_messages == 1
    (line,) = [p for p in res.problems if lf.TOPIC_IMAGE in p]
    assert "their frames not replayed" in line and "(sequence 30)" in line and "undecodable jpeg image" in line
    assert res.divergence is not None
    assert (res.divergence.frame_seq, res.divergence.field) == (30, "<message>")
    seqs = [m.sequence for m in lf.iter_log(tmp_path / "o.mcap", topics={lf.TOPIC_OBSERVATION})]
    assert 30 not in seqs and len(seqs) == frames - 1


def test_a_frame_of_another_size_than_the_calibration_is_not_replayed(tmp_path: Path) -> None:
    small = lf.get_image_codec("jpeg").encode(np.zeros((48, 64, 3), np.uint8), 0)
    res = replay([rewrite(tmp_path / "g.mcap", at(lf.TOPIC_IMAGE, 5, small))], tmp_path / "o.mcap")
    assert res.bad_messages == 1
    assert any("a 64×48 frame; the calibration is 640×480" in p for p in res.problems)


def test_frames_of_an_unknown_schema_are_said_not_replayed(tmp_path: Path) -> None:
    log = rewrite(tmp_path / "g.mcap", lambda *_: None, schemas={"foxglove.CompressedImage": ("sensor_msgs/msg/Image", "ros2msg")})
    r = rovlog("replay", str(log), "--out", str(tmp_path / "o.mcap"), "--quiet")
    assert r.returncode == 0 and "Traceback" not in r.stderr
    frames = sum(1 for _ in lf.iter_log(GOLDEN, topics={lf.TOPIC_IMAGE}))
    skipped = sum(lf.decode_skipped(m.data) for m in lf.iter_log(GOLDEN, topics={lf.TOPIC_OBSERVATION}))
    assert skipped  # (the frames the live loop skipped are stepped without their image, as live)
    assert f"{frames - skipped} /camera/image message(s) not usable, their frames not replayed" in r.stderr
    assert "unknown image schema 'sensor_msgs/msg/Image'" in r.stderr
    assert f": {skipped} frames ({skipped} skipped live)" in r.stdout


def test_garbage_telemetry_takes_the_reading_before_it(tmp_path: Path) -> None:
    # a recorded log (no live outputs): each frame takes the latest compass and depth readings
    inputs = {lf.TOPIC_IMAGE, lf.TOPIC_CALIBRATION, lf.TOPIC_COMPASS, lf.TOPIC_DEPTH}
    clean = rewrite(tmp_path / "clean.mcap", lambda *_: None, topics=inputs)
    seqs = [m.sequence for m in lf.iter_log(clean, topics={lf.TOPIC_COMPASS})]

    def edit(topic: str, seq: int, _data: bytes) -> bytes | None:
        if topic == lf.TOPIC_COMPASS and seq in seqs[10:25]:  # 0.7 s of them
            return b'{"heading_deg":NaN}' if seq % 2 else b"\x00garbage"
        return b'{"depth_m":true}' if topic == lf.TOPIC_DEPTH and seq == seqs[50] else None

    res = replay([rewrite(tmp_path / "g.mcap", edit, topics=inputs)], tmp_path / "o.mcap")
    ref = replay([clean], tmp_path / "ref.mcap")
    assert res.frames == ref.frames and res.problems and not res.divergence
    compass = [p for p in res.problems if lf.TOPIC_COMPASS in p]
    assert len(compass) == 1 and "message(s) not usable" in compass[0]
    assert any("/rov/depth.depth_m: expected a finite number, got true" in p for p in res.problems)
    # every frame that has a heading and a depth in the clean replay still has them (the last good
    # readings are at most 1 s old), and a garbage heading was never used
    def inputs(path: Path) -> list[dict[str, object]]:
        return [json.loads(m.data)["inputs"] for m in lf.iter_log(path, topics={lf.TOPIC_CONTROL})]

    for got, want in zip(inputs(tmp_path / "o.mcap"), inputs(tmp_path / "ref.mcap"), strict=True):
        for key in ("heading_deg", "depth_m"):
            assert (got[key] is None) == (want[key] is None)
            assert got[key] is None or isinstance(got[key], float) and got[key] == got[key]


@pytest.mark.parametrize(
    ("data", "says"),
    [
        (b"\x08\xff\xff", "bad foxglove.CameraCalibration message"),
        (lf.CALIBRATION.message_class(width=10**6, height=480, K=[554, 0, 320, 0, 554, 240, 0, 0, 1])
         .SerializeToString(), "a 1000000×480 camera: each side must be 1…16384"),
        (lf.CALIBRATION.message_class(width=8, height=8, K=[554, 0, 4, 0, 554, 4, 0, 0, 1]).SerializeToString(),
         "too small for the Gabor kernel"),
    ],
)  # fmt: skip
def test_an_unusable_calibration_is_refused_not_used(tmp_path: Path, data: bytes, says: str) -> None:
    log = rewrite(tmp_path / "g.mcap", lambda t, s, d: data if t == lf.TOPIC_CALIBRATION else None)
    res = replay([log], tmp_path / "o.mcap")
    assert res.frames == 0 and res.bad_messages == 1
    assert any(says in p for p in res.problems), res.problems
    assert any("before any /camera/calibration" in p for p in res.problems)


@pytest.mark.parametrize(
    ("config", "says"),
    [
        (b"{oops", "not a rovlog configuration: Expecting property name"),
        (b'{"tracker": {"gate_chi2": "wide"}}', "TrackerConfig.gate_chi2 must be a number, got 'wide'"),
        (b'{"controller": {"max_thrust": null}}', "controller.max_thrust must be a finite number, got None"),
    ],
)  # fmt: skip
def test_a_garbage_config_attachment_is_said_and_the_defaults_used(tmp_path: Path, config: bytes, says: str) -> None:
    log = rewrite(tmp_path / "g.mcap", lambda *_: None, config=config)
    r = rovlog("replay", str(log), "--out", str(tmp_path / "o.mcap"), "--quiet")
    assert r.returncode == 0 and "Traceback" not in r.stderr
    (line,) = [x for x in r.stderr.splitlines() if "config.json" in x]
    assert says in line and line.endswith("replayed with the default configuration")


def test_compare_skips_garbage_outputs_and_truth_and_says_so(tmp_path: Path) -> None:
    def edit(topic: str, seq: int, _data: bytes) -> bytes | None:
        if topic == lf.TOPIC_TRACK and seq in (3, 4):
            return b"[1,2,3]"
        if topic == lf.TOPIC_TRUTH and seq == 66:  # (the simulator's frame numbers)
            return b'{"frame_seq":66,"render_time_ns":"soon","fish_in_view":true,"relative":{}}'
        return None

    log = rewrite(tmp_path / "g.mcap", edit)
    r = rovlog("compare", str(log), str(GOLDEN), "--truth", "--json")  # (truth: from A, the first that has it)
    assert r.returncode == 1 and "Traceback" not in r.stderr  # the two frames' track outputs are missing in A
    assert "2 /track/state message(s) not usable, skipped; the first at log time" in r.stderr
    assert "(sequence 3): /track/state: not a JSON object but [1, 2, 3]" in r.stderr
    assert "/sim/truth.render_time_ns: expected an integer, got \"soon\"" in r.stderr
    j = json.loads(r.stdout)
    frames = j["frames"]["/track/state"]
    assert frames["a"] == frames["b"] - 2 == frames["both"]
    assert any("/sim/truth" in p for p in j["problems"])
    assert j["truth"]["b"]["track_frames_in_view"] > 0


def test_view_shows_what_it_can_and_names_the_rest(tmp_path: Path) -> None:
    def edit(topic: str, seq: int, data: bytes) -> bytes | None:
        if topic == lf.TOPIC_OBSERVATION and seq == 7:
            body = json.loads(data)
            body.update(tail_line=["a", 1, 2], window=[1e300, 0, 5, 5], row_interval="rows", range_m=1e308)
            return json.dumps(body).encode()
        if topic == lf.TOPIC_TRACK and seq == 8:
            return b'{"status":"tracking","range_m":1.0,"bearing_deg":"left","z_m":null}'
        return b"{not json" if topic == lf.TOPIC_COMPASS and seq == 9 else None

    log = rewrite(tmp_path / "g.mcap", edit)
    r = rovlog("view", str(log), "--save", str(tmp_path / "v.rrd"))
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "1 /rov/compass message(s) not usable, not shown" in r.stderr and "(sequence 9)" in r.stderr
    assert (tmp_path / "v.rrd").stat().st_size > 10_000


_JSON_GARBAGE = [b"", b"{", b"null", b"[]", b"7", b'"x"', b"{}", b"\xff\xfe{}", b"NaN", b"[" * 5000,
                 b'{"heading_deg":"x"}', b'{"depth_m":[1]}', b'{"port":1e999,"starboard":0,"vertical":0}',
                 b'{"inputs":5,"port":0,"starboard":0,"vertical":0,"mode":"x"}',
                 b'{"inputs":{"manual":[1,"a",3]},"port":0,"starboard":0,"vertical":0}', b'{"skipped":"yes"}',
                 b'{"render_time_ns":true,"fish_in_view":true,"relative":{}}', b'{"range_m":1e400}']  # fmt: skip


@st.composite
def _garbage(draw: st.DrawFn, data: bytes, json_topic: bool) -> bytes:
    kind = draw(st.sampled_from(["json", "cut", "flip", "random"] if json_topic else ["cut", "flip", "random"]))
    if kind == "json":
        return draw(st.sampled_from(_JSON_GARBAGE))
    if kind == "cut":
        return data[: draw(st.integers(0, max(0, len(data) - 1)))]
    if kind == "flip":
        b = bytearray(data)
        for i, v in draw(st.lists(st.tuples(st.integers(0, max(0, len(b) - 1)), st.integers(0, 255)), min_size=1, max_size=8)):
            if b:
                b[i] = v
        return bytes(b)
    return draw(st.binary(max_size=64))


@pytest.fixture(scope="module")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, int, bytes]]]:
    """The golden dive's first 1.5 s, and its messages (topic, sequence, data)."""
    path = rewrite(tmp_path_factory.mktemp("short") / "short.mcap", lambda *_: None, end_s=1.5)
    return path, [(m.topic, m.sequence, m.data) for m in lf.iter_log(path)]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.data_too_large])  # fmt: skip
@given(st.data())
def test_no_garbage_stops_a_reader(short_log: tuple[Path, list[tuple[str, int, bytes]]], tmp_path: Path,
                                   data: st.DataObject) -> None:  # fmt: skip
    src, messages = short_log
    picks = data.draw(st.lists(st.integers(0, len(messages) - 1), min_size=1, max_size=12, unique=True))
    new = {}
    for i in picks:
        topic, seq, body = messages[i]
        json_topic = topic not in (lf.TOPIC_IMAGE, lf.TOPIC_CALIBRATION)
        new[topic, seq] = data.draw(_garbage(body, json_topic))
    log = rewrite(tmp_path / "fuzz.mcap", lambda t, s, _d: new.get((t, s)), src=src)
    res = replay([log], tmp_path / "out.mcap", check=True)  # never raises
    assert res.frames > 0 or any("calibration" in p for p in res.problems)
    with open(tmp_path / "out.mcap", "rb") as f:  # a whole, readable output
        assert sum(1 for _ in make_reader(f).iter_messages()) == res.outputs
    compare(src, log, truth_from=[log])
    compare(log, tmp_path / "out.mcap", truth_from=[log])
    view([log, tmp_path / "out.mcap"], save=tmp_path / "v.rrd")
    log_info(log)
