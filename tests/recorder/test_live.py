"""``rovlog run``: the live closed loop against the simulator as a real process."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from hwlink.clock import MonotonicClock
from processing.config import RovlogConfig, config_hash
from processing.controller import ManualCommand
from recorder import logformat as lf
from recorder.live import LatencyStats, LiveRunner, Operator
from recorder.record import RecordConfig
from rovlog.keys import apply_key
from tests.conftest import SimProcess

ROVLOG = [sys.executable, "-m", "rovlog.cli"]


def by_topic(path: Path) -> dict[str, list[lf.LogMessage]]:
    out: dict[str, list[lf.LogMessage]] = {}
    for m in lf.iter_log(path):
        out.setdefault(m.topic, []).append(m)
    return out


def test_run_follows_the_fish_and_logs_everything(sim: SimProcess, tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    r = subprocess.run(
        [*ROVLOG, "run", "--link", sim.link, "--camera", sim.camera, "--truth", sim.truth, "--out", str(out),
         "--duration", "8", "--no-keys"],
        capture_output=True, text=True, timeout=90,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "frames processed" in r.stdout and "latency" in r.stdout
    t = by_topic(out)
    frames = {m.sequence for m in t[lf.TOPIC_IMAGE]}
    for topic in lf.LIVE_OUTPUT_TOPICS:
        msgs = t[topic]
        seqs = [json.loads(m.data)["frame_seq"] for m in msgs]
        assert seqs == [m.sequence for m in msgs], topic
        assert set(seqs) == frames, topic  # every logged frame has its outputs, the last ones included
    obs = [json.loads(m.data) for m in t[lf.TOPIC_OBSERVATION]]
    found = [o for o in obs if o["found"]]
    assert len(found) >= 0.7 * len(obs)
    assert all(o["range_sd_m"] > 0 and len(o["cov"]) == 9 for o in found)
    truth = [json.loads(m.data) for m in t[lf.TOPIC_TRUTH]]
    assert sum(x["fish_in_view"] for x in truth) >= 0.9 * len(truth)  # the loop keeps the fish in view
    thr = [json.loads(m.data) for m in t[lf.TOPIC_THRUSTERS]]
    ctl = [x for x in thr if x.get("frame_seq") is not None]
    assert len(ctl) >= 0.8 * len(found) and all(x["source"] == "controller" for x in ctl)
    lat = sorted(x["latency_ms"] for x in ctl)
    assert lat[len(lat) // 2] < 50  # p50; the bench reports p99
    cmds = [json.loads(m.data) for m in t[lf.TOPIC_CONTROL]]
    assert all(set(c["inputs"]) >= {"heading_deg", "depth_m", "compass_seq", "manual", "stop"} for c in cmds)
    assert {c["mode"] for c in cmds} <= {"tracking", "coasting", "searching", "stopped"}
    report = lf.ReadReport(str(out))
    list(lf.iter_log(out, report=report))
    meta = report.metadata["rovlog"]
    assert meta["mode"] == "run" and meta["config_sha256"] == config_hash(RovlogConfig())
    with open(out, "rb") as f:
        atts = list(make_reader(f).iter_attachments())
    assert [a.name for a in atts] == ["config.json"]
    assert RovlogConfig.from_dict(json.loads(atts[0].data)) == RovlogConfig()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_link_loss_mid_dive_stops_commands_and_the_loop_resumes(sim_factory: type[SimProcess], tmp_path: Path) -> None:
    link = str(tmp_path / "rov")
    port = str(_free_port())
    first = sim_factory("--seed", "4", "--link-path", link, "--http-port", port)
    out = tmp_path / "loss.mcap"
    proc = subprocess.Popen(
        [*ROVLOG, "run", "--link", link, "--camera", first.camera, "--out", str(out), "--duration", "12", "--no-keys"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(4.0)
    first.stop()
    lost_ns = time.time_ns()
    time.sleep(2.0)
    back_ns = time.time_ns()
    sim_factory("--seed", "4", "--link-path", link, "--http-port", port)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    t = by_topic(out)
    events = [json.loads(m.data) for m in t[lf.TOPIC_LINK_STATUS]]
    assert any(e["component"] == "link" and e["state"] == "disconnected" for e in events)
    assert any(e["component"] == "link" and "reconnected" in e["message"] for e in events)
    sent = [m.log_time for m in t[lf.TOPIC_THRUSTERS] if json.loads(m.data).get("frame_seq") is not None]
    assert not [x for x in sent if lost_ns + 0.5e9 < x < back_ns]  # nothing goes out while the link is down
    assert [x for x in sent if x > back_ns + 1e9]  # and commands resume when it is back


def test_manual_override_and_stop_win(sim: SimProcess, tmp_path: Path) -> None:
    op = Operator(manual=ManualCommand(0.3, 0.3, 0.0))
    cfg = RecordConfig(link=sim.link, camera=sim.camera, out=tmp_path / "m.mcap", duration_s=4.0)
    runner = LiveRunner(cfg, MonotonicClock(), RovlogConfig(), operator=op)

    def operate() -> None:
        time.sleep(2.0)
        op.stop = True  # stop first: no frame in between sees neither
        op.manual = None

    threading.Thread(target=operate, daemon=True).start()
    runner.run()
    t = by_topic(cfg.out)
    cmds = [json.loads(m.data) for m in t[lf.TOPIC_CONTROL]]
    modes = [c["mode"] for c in cmds]
    assert "manual" in modes and modes[-1] == "stopped"
    first_stop = modes.index("stopped")
    assert first_stop > 10 and set(modes[:first_stop]) == {"manual"}
    manual_sent = [json.loads(m.data) for m in t[lf.TOPIC_THRUSTERS] if json.loads(m.data)["source"] == "manual"]
    assert manual_sent and all(x["port"] == 0.3 and x["starboard"] == 0.3 for x in manual_sent)
    stops = [json.loads(m.data) for m in t[lf.TOPIC_THRUSTERS] if json.loads(m.data)["source"] == "stop"]
    assert stops and all(x["port"] == x["starboard"] == x["vertical"] == 0.0 for x in stops)
    assert all(c["inputs"]["stop"] for c in cmds[first_stop:])


def test_operator_keys() -> None:
    op = Operator()
    apply_key(op, " ")
    assert op.stop
    apply_key(op, " ")
    assert not op.stop
    apply_key(op, "m")
    for k in "ww" + "d":
        apply_key(op, k)
    assert op.manual == ManualCommand(0.3, 0.1, 0.0)
    apply_key(op, "f")
    assert op.manual.vertical == 0.1
    apply_key(op, "x")
    assert op.manual == ManualCommand(0.0, 0.0, 0.0)
    apply_key(op, "c")
    assert op.manual is None
    apply_key(op, "q")
    assert op.quit


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 500.0), min_size=1, max_size=3000), st.sampled_from([0.0, 0.5, 0.99, 1.0]))
def test_latency_quantiles_in_bounded_memory_match_the_sorted_list(lat: list[float], q: float) -> None:
    stats = LatencyStats()
    for x in lat:
        stats.add(x)
    exact = sorted(lat)[min(len(lat) - 1, int(q * len(lat)))]
    assert abs(stats.quantile(q) - exact) <= LatencyStats.RESOLUTION_MS / 2 + 1e-9
    assert len(stats._counts) <= 500 / LatencyStats.RESOLUTION_MS + 1  # bounded by the range, not by n


_SIGNATURES_AFTER_WARM_UP = """
import json, sys
from pathlib import Path
from numba.core.registry import CPUDispatcher
from hwlink.camera_model import NOMINAL_PRO_CAMERA
from processing import blob, controller, estimator, features, gabor, jit, pipeline, position, scaling, segment, tracker
from processing.config import RovlogConfig
from recorder.live import warm_up
from replay.engine import replay

def signatures():
    mods = (blob, controller, estimator, features, gabor, jit, pipeline, position, scaling, segment, tracker)
    return {f"{m.__name__}.{k}": len(v.signatures) for m in mods for k, v in vars(m).items()
            if isinstance(v, CPUDispatcher)}

w = warm_up(RovlogConfig(), NOMINAL_PRO_CAMERA)
before = signatures()
replay([Path(sys.argv[1])], Path(sys.argv[2]))
after = signatures()
print(json.dumps({"warm_up": w.__dict__, "built": sum(before.values()),
                  "built_during_the_dive": sorted(k for k in after if after[k] != before[k])}))
"""


def test_warm_up_builds_what_a_dive_runs_before_it_starts(tmp_path: Path) -> None:
    # in a fresh process: after the warm-up's synthetic dive (found, tracked, sheared, end-on), a real
    # following dive replays without one kernel compiled or loaded on its frames
    golden = Path(__file__).resolve().parents[1] / "golden" / "dive-seed21.mcap"
    r = subprocess.run([sys.executable, "-c", _SIGNATURES_AFTER_WARM_UP, str(golden), str(tmp_path / "o.mcap")],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    w = j["warm_up"]
    assert w["frames"] == 30 and w["found"] >= 15 and w["tracked"] >= 25 and w["blob_updates"] >= 5
    assert j["built"] > 20 and j["built_during_the_dive"] == []


def test_warm_up_command_readies_the_pipeline_and_names_a_bad_calibration(tmp_path: Path) -> None:
    r = subprocess.run([*ROVLOG, "warm-up"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("pipeline ready in ") and "640x480" in r.stdout
    bad = tmp_path / "cam.json"
    bad.write_text("{not json")
    r = subprocess.run([*ROVLOG, "warm-up", "--calibration", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and str(bad) in r.stderr and "JSON" in r.stderr
