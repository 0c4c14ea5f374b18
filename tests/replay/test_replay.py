"""Deterministic replay, --check, compare, split series and damaged logs — on real ``rovlog run`` logs."""

from __future__ import annotations

import hashlib
import io
import json
import os
import random
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import pytest

from hwlink.clock import ManualClock
from processing.config import RovlogConfig, dumps_toml, load_config
from recorder import logformat as lf
from recorder.digest import FileDigest, HashCache
from recorder.errors import UnreadableLog
from recorder.recover import recover
from recorder.writer import LogWriter, WriterConfig
from replay.engine import replay
from replay.jobs import ReplayJob, frame_count, group_inputs, run_jobs, submission_order
from rovlog.progress import JobsProgress, ProgressBar
from rovlog.version import git_commit, software_version
from tests.conftest import SimProcess, limited_to

ROVLOG = [sys.executable, "-m", "rovlog.cli"]
GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "dive-seed21.mcap"


@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short real closed-loop dive: rovlog run against rovlog sim."""
    d = tmp_path_factory.mktemp("runlog")
    sim = SimProcess("--seed", "12")
    try:
        out = d / "run.mcap"
        r = subprocess.run(
            [*ROVLOG, "run", "--link", sim.link, "--camera", sim.camera, "--truth", sim.truth,
             "--out", str(out), "--duration", "5", "--no-keys"],
            capture_output=True, text=True, timeout=90,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
    finally:
        sim.stop()
    # its SHA-256, taken as it was written, in the hash cache (tests/conftest.py: the session's) at its close
    cached = FileDigest(out, HashCache(os.environ["ROVLOG_HASH_CACHE"]))
    assert cached.cached and cached.hexdigest() == hashlib.sha256(out.read_bytes()).hexdigest()
    return out


def rovlog(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ROVLOG, *args], capture_output=True, text=True, timeout=180)


def test_check_reproduces_the_live_outputs_exactly(run_log: Path, tmp_path: Path) -> None:
    r = rovlog("replay", str(run_log), "--out", str(tmp_path / "r.mcap"), "--check", "--quiet")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical to the logged live outputs" in r.stdout
    # the live loop searched tracking windows (processing.config.WindowConfig), and the replay the same ones
    # (a frame the live loop skipped has no window key)
    windows = [json.loads(m.data).get("window") for m in lf.iter_log(run_log, topics={lf.TOPIC_OBSERVATION})]
    assert any(w is not None for w in windows) and windows[0] is None
    # the code and configuration the live outputs came from, as the log says: its configuration is the
    # one the replay takes from it, hashed alike
    res = replay([run_log], tmp_path / "again.mcap")
    assert res.config_from_log and res.logged_by["config_sha256"] == res.config_sha256
    assert res.logged_by.get("software_version") == software_version()
    assert res.logged_by.get("git_commit", "") == git_commit()  # ("" outside a git checkout: then not logged)


def test_check_fails_naming_the_first_divergence_when_a_gain_changes(run_log: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "cfg.toml"
    base = RovlogConfig()
    from dataclasses import replace

    ctl = replace(base.controller, yaw=replace(base.controller.yaw, kp=base.controller.yaw.kp * 2))
    cfg.write_text(dumps_toml(replace(base, controller=ctl)))
    r = rovlog("replay", str(run_log), "--out", str(tmp_path / "r.mcap"), "--check", "--config", str(cfg), "--quiet")
    assert r.returncode == 1
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("check FAILED"))
    assert "/control/command" in line and "field" in line and "logged" in line and "replayed" in line
    # and the likely cause: not the live run's configuration (the code is the same)
    why = next(ln for ln in r.stdout.splitlines() if ln.startswith("  not the live run's code and configuration: "))
    report = lf.ReadReport(str(run_log))
    for _ in lf.iter_log(run_log, topics=set(), report=report):
        pass
    logged = report.metadata[lf.METADATA_NAME]["config_sha256"]
    assert f"configuration {logged[:12]} live" in why and "(the log's own" not in why
    rj = rovlog("replay", str(run_log), "--out", str(tmp_path / "r.mcap"), "--check", "--config", str(cfg), "--json")
    (s,) = json.loads(rj.stdout)["logs"]  # (the same, for machines)
    assert rj.returncode == 1 and "; ".join(s["not_the_live_run"]) == why.split(": ", 1)[1]
    assert "rovlog " not in why
    assert "differ from the logged ones from log time" in r.stdout  # the open-loop caveat


def test_replay_is_byte_identical_twice_and_across_workers(run_log: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    replay([run_log], a)
    replay([run_log], b)
    assert a.read_bytes() == b.read_bytes()
    logs = []
    for i in range(2):
        p = tmp_path / f"copy{i}.mcap"
        shutil.copy(run_log, p)
        logs.append(p)
    (tmp_path / "w1").mkdir()
    (tmp_path / "w2").mkdir()
    one = run_jobs([ReplayJob([p], tmp_path / "w1" / p.name) for p in logs], config=None, workers=1)
    two = run_jobs([ReplayJob([p], tmp_path / "w2" / p.name) for p in logs], config=None, workers=2)
    assert len(one) == len(two) == 2
    # two workers sharing one hash cache: each keeps its log's SHA-256, and the outputs are the same bytes
    (tmp_path / "w3").mkdir()
    cached = run_jobs([ReplayJob([p], tmp_path / "w3" / p.name) for p in logs], config=None, workers=2,
                      hash_cache=tmp_path / "hashes")  # fmt: skip
    assert all(r["error"] is None for r in cached) and len(list((tmp_path / "hashes").iterdir())) == 2
    for p in logs:
        assert (tmp_path / "w3" / p.name).read_bytes() == (tmp_path / "w2" / p.name).read_bytes()
    from replay.golden import digests

    ref = {k: v for k, v in digests(a).items() if k != "file"}  # the metadata names the input file
    for p in logs:
        assert (tmp_path / "w1" / p.name).read_bytes() == (tmp_path / "w2" / p.name).read_bytes()
        assert {k: v for k, v in digests(tmp_path / "w1" / p.name).items() if k != "file"} == ref


def test_outputs_use_the_live_topics_and_name_their_inputs(run_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "o.mcap"
    res = replay([run_log], out)
    report = lf.ReadReport(str(out))
    topics = {m.topic for m in lf.iter_log(out, report=report)}
    assert topics == set(lf.LIVE_OUTPUT_TOPICS)  # inputs not copied unless asked
    meta = report.metadata["rovlog"]
    inputs = json.loads(report.metadata["rovlog.replay"]["inputs"])  # (the last record: hashed as read)
    assert inputs == [{"file": "run.mcap", "sha256": hashlib.sha256(run_log.read_bytes()).hexdigest()}]
    assert meta["config_sha256"] == res.config_sha256 and meta["software_version"]
    with_inputs = tmp_path / "wi.mcap"
    replay([run_log], with_inputs, with_inputs=True)
    assert lf.TOPIC_IMAGE in {m.topic for m in lf.iter_log(with_inputs)}


def test_compare_exit_codes(run_log: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    replay([run_log], a)
    replay([run_log], b)
    r = rovlog("compare", str(a), str(b), "--json")
    assert r.returncode == 0, r.stdout
    assert json.loads(r.stdout)["within_tolerance"]
    r = rovlog("compare", str(run_log), str(a), "--truth", "--report", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stdout  # the replay of a run log equals its live outputs
    assert "accuracy against /sim/truth" in r.stdout
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.startswith(f"# rovlog compare: {run_log.name} and a.mcap\n\n**within tolerance") and "## Accuracy against /sim/truth" in md
    for name in ("range", "bearing", "z", "port", "starboard", "vertical"):  # each a real picture, in the summary
        png = cv2.imread(str(tmp_path / "rep" / f"{name}.png"))
        assert png is not None and png.shape[1] > 2 * png.shape[0] and f"]({name}.png)" in md
    cfg = tmp_path / "cfg.toml"
    base = RovlogConfig()
    from dataclasses import replace

    cfg.write_text(dumps_toml(replace(base, controller=replace(base.controller, desired_range_m=1.3))))
    c = tmp_path / "c.mcap"
    r0 = rovlog("replay", str(run_log), "--out", str(c), "--config", str(cfg), "--quiet")
    assert r0.returncode == 0, r0.stderr
    r = rovlog("compare", str(a), str(c))
    assert r.returncode == 1 and "NOT within tolerance" in r.stdout
    r = rovlog("compare", str(a), str(c), "--tolerance", "port=2", "--tolerance", "starboard=2",
               "--tolerance", "vertical=2", "--tolerance", "surge_cmd=2", "--tolerance", "yaw_cmd=2",
               "--tolerance", "heave_cmd=2")  # fmt: skip
    assert r.returncode in (0, 1)
    r = rovlog("compare", str(a), str(tmp_path / "missing.mcap"))
    assert r.returncode == 2
    r = rovlog("compare", str(a), str(c), "--tolerance", "nonsense")
    assert r.returncode == 2
    # a reader that has gone before the output comes (`| head`, here `| true`): no traceback
    piped = subprocess.run(f"{shlex.join([*ROVLOG, 'compare', str(a), str(c), '--json'])} | true", shell=True,
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    assert piped.stderr == ""


def test_compare_of_two_directories_pairs_their_runs_by_name(run_log: Path, tmp_path: Path) -> None:
    # A: two dives (one of them split in two parts, as the recorder splits) and one more; B: their replays,
    # as `rovlog replay A/*.mcap --out B/` names them
    a, b, rep = tmp_path / "A", tmp_path / "B", tmp_path / "rep"
    a.mkdir()
    shutil.copy(run_log, a / "dive.mcap")
    times = sorted(m.log_time for m in lf.iter_log(run_log))
    mid = times[len(times) // 2]
    _copy_without(run_log, a / "split_000.mcap", lambda topic, seq: False, when=lambda t: t < mid)
    _copy_without(run_log, a / "split_001.mcap", lambda topic, seq: False, when=lambda t: t >= mid)
    r = rovlog("replay", *(str(a / n) for n in ("dive.mcap", "split_000.mcap", "split_001.mcap")), "--out", str(b),
               "--quiet")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in b.iterdir()) == ["dive.replay.mcap", "split_000.replay.mcap"]
    shutil.copy(run_log, a / "only.mcap")
    r = rovlog("compare", str(a), str(b), "--json", "--truth", "--report", str(rep))
    assert r.returncode == 1, r.stdout + r.stderr  # (a run only in A)
    j = json.loads(r.stdout)
    assert not j["within_tolerance"] and j["only_in_a"] == ["only"] and j["only_in_b"] == [] == j["clashes"]
    pairs = {p["name"]: p for p in j["pairs"]}
    assert sorted(pairs) == ["dive", "split_000"] and all(p["error"] is None for p in pairs.values())
    assert pairs["split_000"]["a"] == [str(a / "split_000.mcap"), str(a / "split_001.mcap")]
    assert all(p["comparison"]["within_tolerance"] and p["comparison"]["truth"] for p in pairs.values())
    # (the split series is one run, named after its first part as replay names it: the whole dive's frames)
    assert pairs["split_000"]["comparison"]["frames"] == pairs["dive"]["comparison"]["frames"]
    assert (rep / "dive" / "report.md").exists() and (rep / "split_000" / "z.png").exists()
    index = (rep / "index.md").read_text()  # a row per pair, linked to its report, the truth errors beside
    assert index.startswith(f"# rovlog compare: {a} and {b}\n\n**NOT within tolerance**")
    assert re.search(r"^\| \[dive\]\(dive/report\.md\) \| within tolerance \(\d+ frames\) \| [\d.e-]+ / [\d.e-]+ \|", index, re.M)
    assert "| [split_000](split_000/report.md) |" in index and "Only in A: `only`" in index
    (a / "only.mcap").unlink()
    r = rovlog("compare", str(a), str(b))
    assert r.returncode == 0 and r.stdout.splitlines()[-1] == "within tolerance", r.stdout + r.stderr
    assert "dive: within tolerance (" in r.stdout and "2 pair(s) compared: 2 within tolerance" in r.stdout
    # a replay with another gain: that pair differs, and its line says where first
    cfg = tmp_path / "cfg.toml"
    base = RovlogConfig()
    from dataclasses import replace

    cfg.write_text(dumps_toml(replace(base, controller=replace(base.controller, desired_range_m=1.3))))
    replay([run_log], b / "dive.replay.mcap", config=load_config(cfg))
    r = rovlog("compare", str(a), str(b))
    assert r.returncode == 1 and "dive: NOT within tolerance: " in r.stdout and "field(s) differ, the first " in r.stdout
    assert "split_000: within tolerance" in r.stdout
    # two runs of B answer to one name: not compared, and said
    shutil.copy(run_log, b / "dive.mcap")
    r = rovlog("compare", str(a), str(b), "--json")
    assert r.returncode == 2 and json.loads(r.stdout)["clashes"] == ["dive"]


def test_compare_of_a_truncated_run_compares_what_is_readable_and_says_so(run_log: Path, tmp_path: Path) -> None:
    a = run_log  # its live outputs (the recorder closes a chunk at least once a second)
    data = a.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    r = rovlog("compare", str(a), str(cut), "--json")
    assert r.returncode == 1, r.stdout + r.stderr  # fewer frames in B: not within tolerance
    assert "Traceback" not in r.stderr and f"rovlog compare: {cut}" in r.stderr
    j = json.loads(r.stdout)
    assert j["problems"] and all(str(cut) in p for p in j["problems"])
    frames = j["frames"]["/track/state"]
    assert 0 < frames["both"] == frames["b"] < frames["a"]  # what B has matches A frame for frame
    assert all(s["max_abs_diff"] == 0.0 for s in j["fields"]["/track/state"].values())


def test_truncated_log_replays_what_is_readable(run_log: Path, tmp_path: Path) -> None:
    data = run_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = rovlog("replay", str(cut), "--out", str(tmp_path / "cut.replay.mcap"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "unreadable after byte" in r.stderr
    frames = int(r.stdout.split(": ")[1].split(" frames")[0])
    assert frames > 10


def test_a_killed_run_replays_with_its_own_configuration_and_checks_up_to_the_cut(
    sim: SimProcess, tmp_path: Path
) -> None:
    # a run with a configuration of its own; a killed recorder leaves a prefix of the file (chunks are
    # closed at least once a second), without the index an attachment is found by
    from dataclasses import replace

    base = RovlogConfig()
    cfg = replace(base, controller=replace(base.controller, max_thrust=0.7))
    toml = tmp_path / "cfg.toml"
    toml.write_text(dumps_toml(cfg))
    run = tmp_path / "run.mcap"
    r = subprocess.run(
        [*ROVLOG, "run", "--link", sim.link, "--camera", sim.camera, "--out", str(run), "--duration", "4",
         "--no-keys", "--config", str(toml)], capture_output=True, text=True, timeout=90,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    data = run.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    res = replay([cut], tmp_path / "o.mcap", check=True)
    from processing.config import config_hash

    assert res.config_sha256 == config_hash(cfg)  # (before: the defaults, and --check failed at frame 0)
    assert res.frames > 20 and res.divergence is None
    assert any("unreadable after byte" in p for p in res.problems)
    # (what was written of a chunk the cut runs through is read too, and said; where the cut left a frame's
    # image without its live outputs, the check says it stopped short there)
    said = [p for p in res.problems[1:] if "is cut by the end of the file: its first" not in p]
    assert all(p.startswith("--check: the log is cut") for p in said)
    # a replay that does differ is still caught before the cut
    other = tmp_path / "other.toml"
    # (commands capped at 0.05: tracking or searching, the controller commands more within a second)
    other.write_text(dumps_toml(replace(cfg, controller=replace(cfg.controller, max_thrust=0.05))))
    r = rovlog("replay", str(cut), "--out", str(tmp_path / "o2.mcap"), "--check", "--config", str(other), "--quiet")
    assert r.returncode == 1 and "check FAILED" in r.stdout


def test_a_recorded_log_replays_too(sim: SimProcess, tmp_path: Path) -> None:
    rec = tmp_path / "rec.mcap"
    r = subprocess.run(
        [*ROVLOG, "record", "--link", sim.link, "--camera", sim.camera, "--out", str(rec), "--duration", "2.5",
         "--image-codec", "jpeg"], capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    r = rovlog("replay", str(rec), "--out", str(tmp_path / "o.mcap"), "--check", "--quiet")
    assert r.returncode == 0 and "no live outputs to check against" in r.stdout
    obs = [json.loads(m.data) for m in lf.iter_log(tmp_path / "o.mcap", topics={lf.TOPIC_OBSERVATION})]
    assert len(obs) > 30


def test_split_series_is_one_replay(tmp_path: Path) -> None:
    names = [tmp_path / f"d_{i:03d}.mcap" for i in range(3)] + [tmp_path / "other.mcap"]
    assert group_inputs(names) == [names[:3], [names[3]]]
    with pytest.raises(ValueError, match="not consecutive"):
        group_inputs([tmp_path / "d_000.mcap", tmp_path / "d_002.mcap"])


def test_bad_inputs_are_one_line_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"no mcap here")
    r = rovlog("replay", str(bad), "--out", str(tmp_path / "o.mcap"), "--quiet")
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and "Traceback" not in r.stderr
    r = rovlog("replay", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "o.mcap"))
    assert r.returncode == 2 and "no such file" in r.stderr
    # outputs that cannot be written: said in one line before anything is read
    for n in ("d_000.mcap", "d_002.mcap"):
        (tmp_path / n).write_bytes(b"")
    nowhere = "/proc/rovlog-nowhere"
    for args, said in ((("compare", str(bad), str(bad), "--report", nowhere), f"rovlog: --report {nowhere}: "),
                       (("view", str(bad), "--save", f"{nowhere}/v.rrd"), f"rovlog: cannot write {nowhere}/v.rrd: "),
                       (("replay", str(GOLDEN), "--out", str(tmp_path / "r.mcap"), "--rerun-save", f"{nowhere}/v.rrd"),
                        f"rovlog: cannot write {nowhere}/v.rrd: "),
                       (("replay", str(bad), "--out", str(tmp_path / "r.mcap"), "--rerun-save", str(tmp_path / "v.rrd")),
                        f"rovlog: {bad}: not an MCAP file"),
                       (("replay", str(tmp_path / "d_000.mcap"), str(tmp_path / "d_002.mcap"), "--out", str(tmp_path)),
                        "rovlog: split series ")):  # fmt: skip
        r = rovlog(*args)
        assert r.returncode == 2 and r.stderr.startswith(said) and r.stderr.count("\n") == 1, (args, r.stderr)
    r = rovlog("replay", str(bad), "--out", str(tmp_path / "r.mcap"), "--jobs", "0")
    assert r.returncode == 2 and "argument --jobs: 0: expected 1 or more" in r.stderr
    # a span that holds nothing, or seconds that are not: refused, not replayed into an empty output
    for cmd, out in (("replay", ("--out", str(tmp_path / "r.mcap"))), ("view", ("--save", str(tmp_path / "v.rrd")))):
        r = rovlog(cmd, str(GOLDEN), *out, "--start", "5", "--end", "2")
        assert r.returncode == 2 and r.stderr == "rovlog: --end 2 is not after --start 5\n", r.stderr
        for flag, value in (("--start", "-3"), ("--end", "nan"), ("--start", "soon")):
            r = rovlog(cmd, str(GOLDEN), *out, flag, value)
            assert r.returncode == 2 and f"argument {flag}: " in r.stderr and "expected seconds into the log" in r.stderr
    assert not (tmp_path / "r.mcap").exists() and not (tmp_path / "v.rrd").exists()
    # a log given twice; two logs of one name that would be replayed into one output
    twin = tmp_path / "elsewhere" / GOLDEN.name
    twin.parent.mkdir()
    twin.write_bytes(GOLDEN.read_bytes())
    outd = tmp_path / "outd"
    r = rovlog("replay", str(GOLDEN), str(GOLDEN.parent / "." / GOLDEN.name), "--out", str(outd))
    assert r.returncode == 2 and r.stderr == f"rovlog: {GOLDEN}: given twice\n", r.stderr
    r = rovlog("replay", str(GOLDEN), str(twin), "--out", str(outd))
    assert r.returncode == 2 and r.stderr == (f"rovlog: {GOLDEN} and {twin} would both be replayed into "
                                              f"{outd / 'dive-seed21.replay.mcap'}: replay them into separate "
                                              "--out directories\n")  # fmt: skip
    assert not outd.exists()
    # an output that is the input: refused, and the log is left as it is
    r = rovlog("replay", str(bad), "--out", str(tmp_path / "." / "bad.mcap"))
    assert r.returncode == 2 and r.stderr == (f"rovlog: cannot write {bad}: is the input {bad}: give the replay's "
                                              "output another name\n") and bad.read_bytes() == b"no mcap here"  # fmt: skip
    for args in (("replay", str(tmp_path), "--out", str(tmp_path / "o.mcap")), ("info", str(tmp_path)),
                 ("view", str(tmp_path), "--save", str(tmp_path / "v.rrd"))):  # fmt: skip
        r = rovlog(*args)
        assert r.returncode == 2 and r.stderr == f"rovlog: {tmp_path}: a directory, not a log file\n", args
    r = rovlog("compare", str(bad), str(tmp_path))
    assert r.returncode == 2 and r.stderr == (f"rovlog: {tmp_path}: a directory, and {bad} a log: give two logs "
                                              "or two directories\n")  # fmt: skip


def test_compare_of_a_log_without_outputs_is_bad_input(run_log: Path, tmp_path: Path) -> None:
    # a log as `rovlog record` leaves it: the inputs, none of the outputs compare works on
    recorded = tmp_path / "recorded.mcap"
    _copy_without(run_log, recorded, lambda topic, seq: topic in lf.LIVE_OUTPUT_TOPICS)
    for a, b in ((run_log, recorded), (recorded, run_log)):
        r = rovlog("compare", str(a), str(b), "--truth")
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert f"rovlog: {recorded}: no outputs to compare (/track/observation, /track/state, " in r.stderr
        assert "replay it first" in r.stderr


def test_ray_engine_on_a_local_cluster_gives_the_same_outputs(run_log: Path, tmp_path: Path) -> None:
    logs = []
    for i in range(2):
        p = tmp_path / f"dive{i}.mcap"
        shutil.copy(run_log, p)
        logs.append(p)
    r = rovlog("replay", *map(str, logs), "--out", str(tmp_path / "ray"), "--engine", "ray", "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    r = rovlog("replay", *map(str, logs), "--out", str(tmp_path / "local"), "--jobs", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    for p in logs:
        name = p.name.replace(".mcap", ".replay.mcap")
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()


def test_view_of_a_run_and_its_replay_side_by_side(run_log: Path, tmp_path: Path) -> None:
    from tests.replay.test_view import rrd_entities

    rep = tmp_path / "rep.mcap"
    replay([run_log], rep)
    rrd = tmp_path / "two.rrd"
    r = rovlog("view", str(run_log), str(rep), "--save", str(rrd))
    assert r.returncode == 0, r.stderr
    ents = rrd_entities(rrd)
    for path in ("/world/vehicle/camera/image/features", "/world/vehicle/camera/image/segmentation",
                 "/world/vehicle/camera/image/track", "/plots/range/A/estimate", "/plots/range/B/estimate",
                 "/plots/range/A/plus_sd", "/plots/commands/A/port", "/plots/commands/B/port",
                 "/plots/latency/A", "/world/fish/A"):  # fmt: skip
        assert path in ents, path
    assert "LineStrips2D" in ents["/world/vehicle/camera/image/features"]


def test_run_streams_the_views_live(sim: SimProcess, tmp_path: Path) -> None:
    from tests.replay.test_view import rrd_entities

    rrd = tmp_path / "live.rrd"
    r = subprocess.run(
        [*ROVLOG, "run", "--link", sim.link, "--camera", sim.camera, "--truth", sim.truth, "--out",
         str(tmp_path / "l.mcap"), "--duration", "3", "--no-keys", "--rerun-save", str(rrd)],
        capture_output=True, text=True, timeout=90,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    ents = rrd_entities(rrd)
    assert "/world/vehicle/camera/image" in ents and "/plots/range/run/estimate" in ents


def test_replay_streams_the_views(run_log: Path, tmp_path: Path) -> None:
    from tests.replay.test_view import rrd_entities

    rrd = tmp_path / "replay.rrd"
    r = rovlog("replay", str(run_log), "--out", str(tmp_path / "o.mcap"), "--rerun-save", str(rrd), "--quiet")
    assert r.returncode == 0, r.stderr
    ents = rrd_entities(rrd)
    assert "/world/vehicle/camera/image" in ents and "/plots/range/run/estimate" in ents
    assert "/world/vehicle/camera/image/features" in ents


def _copy_without(src: Path, dst: Path, drop: Callable[[str, int], bool],
                  when: Callable[[int], bool] = lambda t: True) -> None:  # fmt: skip
    """``src`` rewritten with the mcap library, leaving out the messages ``drop(topic, sequence)`` names and
    those logged at times ``when(log_time)`` does not hold for."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = Writer(g)
        w.start()
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for att in reader.iter_attachments():
            w.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
        for schema, channel, m in reader.iter_messages(log_time_order=True):
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                sid = schema_ids[schema.id] if schema is not None else 0
                channel_ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid, channel.metadata)
            if not drop(channel.topic, m.sequence) and when(m.log_time):
                w.add_message(channel_ids[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


def _outputs(path: Path) -> list[tuple[str, int, int, bytes]]:
    return [(m.topic, m.log_time, m.sequence, m.data) for m in lf.iter_log(path, topics=set(lf.LIVE_OUTPUT_TOPICS))]


def test_a_replay_from_start_reads_the_log_through_its_index_with_the_same_outputs(
    run_log: Path, tmp_path: Path
) -> None:
    # the same log without its summary (as a killed recorder leaves it) is read through from its first
    # byte: the outputs from --start on are the same, and so is the check of them
    data = run_log.read_bytes()
    through = tmp_path / "through.mcap"
    through.write_bytes(data[: int.from_bytes(data[-28:-20], "little")])  # up to the footer's summary_start
    first = lf.log_start_ns(run_log)
    assert first == lf.log_start_ns(through) == min(m.log_time for m in lf.iter_log(run_log))
    n_all = sum(1 for _ in lf.iter_log(run_log, topics={lf.TOPIC_IMAGE}))
    # (the progress bar's total: the frames from --start to --end, at the log's mean frame rate)
    assert frame_count([run_log]) == n_all and frame_count([through]) is None
    assert frame_count([run_log], 1.0, 3.0) == pytest.approx(n_all * 2 / 5, abs=3)
    for start in (0.0, 1.5, 3.0):
        a = replay([run_log], tmp_path / "a.mcap", start_s=start, end_s=4.0, check=True)
        b = replay([through], tmp_path / "b.mcap", start_s=start, end_s=4.0, check=True)
        assert (a.frames, a.divergence) == (b.frames, b.divergence) and 0 < a.frames < n_all
        assert not a.problems and b.problems  # (b: the file has no footer)
        out = _outputs(tmp_path / "a.mcap")
        assert out == _outputs(tmp_path / "b.mcap")
        assert out[0][1] - first >= start * 1e9 and out[-1][1] - first <= 4.0e9
    far = replay([run_log], tmp_path / "far.mcap", start_s=1000.0)  # (past the end: nothing, and said)
    assert far.frames == 0 and far.problems == ["--start 1000 s: no camera frame from there on (rovlog info: the "
                                                "log's duration)"]  # fmt: skip
    # from --start on, the frames have their calibration, and their telemetry from just before it (a log as
    # `rovlog record` leaves it: the frames take the latest compass and depth)
    recorded = tmp_path / "recorded.mcap"
    _copy_without(run_log, recorded, lambda topic, seq: topic in lf.LIVE_OUTPUT_TOPICS)
    late = replay([recorded], tmp_path / "late.mcap", start_s=3.0)
    obs = [json.loads(d) for t, _, _, d in _outputs(tmp_path / "late.mcap") if t == lf.TOPIC_OBSERVATION]
    ctl = [json.loads(d) for t, _, _, d in _outputs(tmp_path / "late.mcap") if t == lf.TOPIC_CONTROL]
    assert late.frames > 20 and any(o["found"] for o in obs[:5])
    assert ctl[0]["inputs"]["heading_deg"] is not None and ctl[0]["inputs"]["depth_m"] is not None


def test_check_covers_the_frames_replayed(run_log: Path, tmp_path: Path) -> None:
    # up to --end: the frames replayed reproduce the live ones, and the live outputs after it are not asked for
    n_all = sum(1 for _ in lf.iter_log(run_log, topics={lf.TOPIC_IMAGE}))
    res = replay([run_log], tmp_path / "early.mcap", end_s=3.0, check=True)
    assert res.had_live_outputs and 20 < res.frames < n_all - 20 and res.divergence is None
    # from --start on: the frames before it are not asked for either; those replayed start from a fresh
    # state, so they may differ — but only from the start on
    first = next(lf.iter_log(run_log)).log_time
    res = replay([run_log], tmp_path / "late.mcap", start_s=2.0, check=True)
    assert 20 < res.frames < n_all - 20
    assert res.divergence is None or res.divergence.t_ns - first >= 2.0e9
    # a frame whose image is gone: its live outputs were not reproduced
    seqs = [m.sequence for m in lf.iter_log(run_log, topics={lf.TOPIC_IMAGE})]
    gone = seqs[len(seqs) // 2]
    holed = tmp_path / "holed.mcap"
    _copy_without(run_log, holed, lambda topic, seq: topic == lf.TOPIC_IMAGE and seq == gone)
    div = replay([holed], tmp_path / "h.mcap", check=True).divergence
    assert div is not None and div.frame_seq == gone and div.field == "<message>"
    assert (div.logged, div.replayed) == ("present", None) and div.topic == lf.TOPIC_CONTROL  # first by topic
    # a live output missing from the log: the replayed one has no counterpart
    cut = tmp_path / "cut.mcap"
    _copy_without(run_log, cut, lambda topic, seq: topic == lf.TOPIC_TRACK and seq == gone)
    div = replay([cut], tmp_path / "c.mcap", check=True).divergence
    assert div is not None and (div.topic, div.frame_seq, div.logged, div.replayed) == (lf.TOPIC_TRACK, gone, None, "present")


def test_a_batch_replays_past_an_unreadable_log_and_sums_up(run_log: Path, tmp_path: Path) -> None:
    logs = [tmp_path / "a.mcap", tmp_path / "bad.mcap", tmp_path / "b.mcap"]
    shutil.copy(run_log, logs[0])
    logs[1].write_bytes(b"no mcap here")
    shutil.copy(run_log, logs[2])
    out = tmp_path / "out"
    r = rovlog("replay", *map(str, logs), "--out", str(out), "--check", "--jobs", "2", "--quiet")
    assert r.returncode == 2, r.stdout + r.stderr  # bad input, though the others replayed and checked
    assert "Traceback" not in r.stderr and f"{logs[1]}" in r.stderr and "not an MCAP file" in r.stderr
    assert r.stdout.count("check: identical to the logged live outputs") == 2
    assert r.stdout.splitlines()[-1].startswith("3 logs: 2 replayed (")
    assert "1 unreadable; check: 2 identical, 0 failed, 0 without live outputs" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["a.replay.mcap", "b.replay.mcap"]  # none half-written
    # the same for machines: each log's outcome, the first divergence field by field
    cfg = tmp_path / "cfg.toml"
    base = RovlogConfig()
    from dataclasses import replace

    cfg.write_text(dumps_toml(replace(base, controller=replace(base.controller, desired_range_m=1.3))))
    r = rovlog("replay", *map(str, logs), "--out", str(out), "--check", "--quiet", "--json", "--config", str(cfg))
    assert r.returncode == 2, r.stdout + r.stderr
    j = json.loads(r.stdout)
    assert j["exit"] == 2 and j["summary"].startswith("3 logs: 2 replayed (") and "2 failed" in j["summary"]
    a, bad, b = j["logs"]
    assert bad["error"] and "not an MCAP file" in bad["error"] and bad["out"] is None
    div = a["first_divergence"]
    assert a["had_live_outputs"] and div["topic"] == lf.TOPIC_CONTROL and div["logged"] != div["replayed"]
    # (an output differs at the latest where the commands do: a command field before the mixed thrusts may)
    assert div["t_ns"] <= a["counterfactual_from_ns"] and b["first_divergence"] == div


def test_several_workers_say_each_log_as_it_finishes(run_log: Path, tmp_path: Path) -> None:
    logs = []
    for i in range(3):
        logs.append(tmp_path / f"d{i}.mcap")
        shutil.copy(run_log, logs[-1])
    jobs = [ReplayJob([p], tmp_path / f"o{i}.mcap") for i, p in enumerate(logs)]
    seen: list[dict[str, Any]] = []
    out = io.StringIO()
    lines = JobsProgress(len(jobs), stream=out)
    res = run_jobs(jobs, config=None, workers=2, clock=time.perf_counter,
                   finished=lambda s: (seen.append(s), lines.finished(s)))  # fmt: skip
    assert [r["inputs"] for r in res] == [[str(p)] for p in logs]  # in the order given
    assert sorted(s["out"] for s in seen) == sorted(r["out"] for r in res)  # each once, as it was done
    assert all(isinstance(r["seconds"], float) and r["seconds"] > 0 for r in res)
    said = out.getvalue().splitlines()
    assert sorted(ln.split("]")[0] for ln in said) == ["[1/3", "[2/3", "[3/3"]
    assert all("frames in" in ln and "ETA" in ln for ln in said)
    # without a clock nothing is timed (library code reads no clock of its own)
    assert all(r["seconds"] is None for r in run_jobs(jobs[:1], config=None))


def test_several_workers_begin_with_the_largest_logs_and_answer_in_the_order_given(run_log: Path, tmp_path: Path) -> None:
    times = sorted(m.log_time for m in lf.iter_log(run_log))
    short, missing = tmp_path / "short.mcap", tmp_path / "missing.mcap"
    _copy_without(run_log, short, lambda topic, seq: False, when=lambda t: t < times[len(times) // 3])
    whole = tmp_path / "whole.mcap"
    shutil.copy(run_log, whole)
    jobs = [ReplayJob([p], tmp_path / f"o-{p.name}") for p in (short, missing, whole)]
    assert submission_order(jobs) == [2, 0, 1]  # the whole dive, its first third, then the file not there (0 bytes)
    res = run_jobs(jobs, config=None, workers=2)
    assert [r["inputs"] for r in res] == [[str(short)], [str(missing)], [str(whole)]]
    assert res[1]["error"] and res[0]["frames"] < res[2]["frames"]
    alone = run_jobs([ReplayJob([short], tmp_path / "alone.mcap")], config=None, workers=1)
    assert alone[0]["frames"] == res[0]["frames"] and (tmp_path / "alone.mcap").read_bytes() != b""
    from replay.golden import digests

    assert {k: v for k, v in digests(tmp_path / "alone.mcap").items() if k != "file"} == {
        k: v for k, v in digests(tmp_path / "o-short.mcap").items() if k != "file"}  # fmt: skip


def test_compare_shows_where_a_replay_stops_being_a_counterfactual(run_log: Path, tmp_path: Path) -> None:
    from dataclasses import replace as dc_replace

    base = RovlogConfig()
    cfg = dc_replace(base, controller=dc_replace(base.controller, desired_range_m=1.3))
    c = tmp_path / "c.mcap"
    res = replay([run_log], c, config=cfg)
    assert res.counterfactual_from_ns is not None
    r = rovlog("compare", str(run_log), str(c), "--json", "--report", str(tmp_path / "rep"))
    assert r.returncode == 1
    j = json.loads(r.stdout)
    assert j["counterfactual_from_ns"] == {"a": None, "b": res.counterfactual_from_ns}
    r = rovlog("compare", str(run_log), str(c))
    assert f"open loop: from log time {res.counterfactual_from_ns} ns" in r.stdout and "B's commands" in r.stdout
    assert "open loop: from log time" in (tmp_path / "rep" / "report.md").read_text()
    same = tmp_path / "same.mcap"
    replay([run_log], same)
    j = json.loads(rovlog("compare", str(run_log), str(same), "--json").stdout)
    assert j["counterfactual_from_ns"] == {"a": None, "b": None}


def test_a_log_without_calibration_says_so_once(run_log: Path, tmp_path: Path) -> None:
    nocal = tmp_path / "nocal.mcap"
    _copy_without(run_log, nocal, lambda topic, seq: topic == lf.TOPIC_CALIBRATION)
    n = sum(1 for _ in lf.iter_log(nocal, topics={lf.TOPIC_IMAGE}))
    r = rovlog("replay", str(nocal), "--out", str(tmp_path / "o.mcap"), "--quiet")
    assert r.returncode == 0 and "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "calibration" in ln]
    assert lines == [f"rovlog replay: {n} frame(s) before any /camera/calibration, from frame 0 at "
                     f"{next(lf.iter_log(nocal, topics={lf.TOPIC_IMAGE})).log_time}: skipped"]  # fmt: skip
    assert "0 frames" in r.stdout


def test_a_replay_whose_output_cannot_be_written_leaves_none(run_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "o.mcap"
    r = subprocess.run([*ROVLOG, "replay", str(run_log), "--out", str(out), "--with-inputs", "--quiet"],
                       capture_output=True, text=True, timeout=120, preexec_fn=limited_to(500_000))  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.splitlines()[-1] == f"rovlog: writing {out} failed: File too large" and not out.exists()


def test_a_replay_stopped_part_way_leaves_no_output(run_log: Path, tmp_path: Path) -> None:
    # Ctrl-C (and, for rovlog replay, SIGTERM: a CI job's timeout) arrives as KeyboardInterrupt: here from
    # the progress callback, after the first 200 messages
    out = tmp_path / "o.mcap"

    def stop(frames: int, messages: int) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        replay([run_log], out, progress=stop)
    assert not out.exists()


def _named_inputs(out: Path) -> list[dict[str, str]]:
    report = lf.ReadReport(str(out))
    for _ in lf.iter_log(out, report=report):
        pass
    return json.loads(report.metadata["rovlog.replay"]["inputs"])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_inputs_are_named_by_the_sha256_of_the_bytes_read_as_the_replay_reads_them(
    run_log: Path, tmp_path: Path
) -> None:
    # the hash is taken from the reading (no second pass over the log): read through, through the index
    # from --start, stopped at --end, a file without its summary, a split series stopped in its first part
    data = run_log.read_bytes()
    through = tmp_path / "through.mcap"
    through.write_bytes(data[: int.from_bytes(data[-28:-20], "little")])
    first = lf.log_start_ns(run_log)
    assert first is not None
    mid = first + 2_000_000_000
    parts = [tmp_path / "s_000.mcap", tmp_path / "s_001.mcap"]
    _copy_without(run_log, parts[0], lambda topic, seq: False, when=lambda t: t < mid)
    _copy_without(run_log, parts[1], lambda topic, seq: False, when=lambda t: t >= mid)
    cases: list[tuple[list[Path], dict[str, float]]] = [
        ([run_log], {}), ([run_log], {"start_s": 2.5}), ([run_log], {"end_s": 1.0}),
        ([run_log], {"start_s": 1.0, "end_s": 2.0}), ([through], {}), ([through], {"start_s": 2.5}),
        (parts, {}), (parts, {"end_s": 1.0}), (parts, {"start_s": 3.0}),
    ]  # fmt: skip
    for i, (paths, window) in enumerate(cases):
        out = tmp_path / f"o{i}.mcap"
        res = replay(paths, out, with_inputs=i % 2 == 1, **window)
        assert res.frames > 0, (paths, window)
        assert _named_inputs(out) == [{"file": p.name, "sha256": _sha256(p)} for p in paths], (paths, window)


def _bytes_read() -> int:
    """Bytes this process has read from files so far (the kernel's rchar)."""
    line = next(x for x in Path("/proc/self/io").read_text().splitlines() if x.startswith("rchar:"))
    return int(line.split()[1])


def test_a_hash_cache_gives_the_same_outputs_and_spares_reading_the_log_before_start(
    run_log: Path, tmp_path: Path
) -> None:
    cache = HashCache(tmp_path / "cache")
    size = run_log.stat().st_size
    plain = replay([run_log], tmp_path / "plain.mcap", start_s=4.0)
    before = _bytes_read()
    first = replay([run_log], tmp_path / "first.mcap", start_s=4.0, hash_cache=cache)  # hashed, and kept
    read_first = _bytes_read() - before
    before = _bytes_read()
    again = replay([run_log], tmp_path / "again.mcap", start_s=4.0, hash_cache=cache)  # from the cache
    read_again = _bytes_read() - before
    assert plain.frames == first.frames == again.frames > 0
    out = (tmp_path / "plain.mcap").read_bytes()
    assert (tmp_path / "first.mcap").read_bytes() == out == (tmp_path / "again.mcap").read_bytes()  # byte for byte
    assert _named_inputs(tmp_path / "again.mcap") == [{"file": run_log.name, "sha256": _sha256(run_log)}]
    # (the log's 1 MiB chunks from the one --start is in: 80 % of this 5 s log; of a dive of hours, seconds)
    assert read_first - read_again >= 0.95 * size and read_again < 0.9 * size, (read_first, read_again, size)
    # the log rewritten (here: the same bytes again): a new change time, so hashed again, not taken as known
    run_copy = tmp_path / "copy" / run_log.name
    run_copy.parent.mkdir()
    shutil.copy(run_log, run_copy)
    replay([run_copy], tmp_path / "c1.mcap", hash_cache=cache)
    data = run_copy.read_bytes()
    run_copy.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))  # (the magic's last byte: read, and hashed)
    res = replay([run_copy], tmp_path / "c2.mcap", hash_cache=cache)
    assert res.frames > 0
    assert _named_inputs(tmp_path / "c2.mcap") == [{"file": run_log.name, "sha256": _sha256(run_copy)}]
    assert _sha256(run_copy) != _sha256(run_log)


def test_the_first_replay_of_a_log_just_written_from_start_reads_only_its_end(run_log: Path, tmp_path: Path) -> None:
    # a log written with a hash cache (rovlog record, run and recover keep each file's SHA-256, taken as it
    # is written): its first replay from --start near its end reads the chunks it replays, not the file
    cache = HashCache(tmp_path / "cache")
    fresh = tmp_path / "fresh.mcap"
    recover(run_log, fresh, config=WriterConfig(chunk_size=256 * 1024, flush_interval_s=float("inf")), hash_cache=cache)
    size = fresh.stat().st_size
    replay([run_log], tmp_path / "warm.mcap", end_s=0.5)  # (what a first replay in a process loads besides
    before = _bytes_read()  # the log, the kernels' cache among it, loaded before the reads are counted)
    replay([fresh], tmp_path / "plain.mcap", start_s=4.0)  # without the cache: hashed whole as it is read
    read_plain = _bytes_read() - before
    before = _bytes_read()
    res = replay([fresh], tmp_path / "late.mcap", start_s=4.0, hash_cache=cache)
    read = _bytes_read() - before
    # (from a second before --start, and the calibration's chunk: 55 % of this 5 s log; of a dive of hours, seconds)
    assert res.frames > 0 and read_plain > size and read < 0.7 * size, (read_plain, read, size)
    assert _named_inputs(tmp_path / "late.mcap") == [{"file": fresh.name, "sha256": _sha256(fresh)}]
    assert (tmp_path / "late.mcap").read_bytes() == (tmp_path / "plain.mcap").read_bytes()


def _long_telemetry_log(path: Path, seconds: int = 40) -> None:
    """A telemetry-only log of some 12 MB (depth at 1 kHz, padded with random hex that zstd cannot shrink
    much): long enough that the bytes before a late --start take a while to hash."""
    clock = ManualClock()
    w = LogWriter(path, dict(lf.JSON_TOPICS), metadata={"log_format_version": "1"}, monotonic_ns=clock.monotonic_ns,
                  config=WriterConfig(flush_interval_s=float("inf")))  # fmt: skip
    rng = random.Random(5)
    for k in range(seconds * 1000):
        t = k * 1_000_000
        w.write(lf.TOPIC_DEPTH, t, t, k, lf.DEPTH.encode({"depth_m": 1.0, "pad": rng.randbytes(300).hex()}))
    w.close()


def test_a_replay_waiting_for_its_inputs_sha256_says_so(tmp_path: Path) -> None:
    # the bytes before --start (or after --end) are read for the SHA-256 only, while the replay waits: the
    # hashing callback sees it, and the progress bar says it (a dive of hours: a minute of it, not a hang)
    log = tmp_path / "long.mcap"
    _long_telemetry_log(log)
    size = log.stat().st_size
    assert size > 10 << 20
    seen: list[tuple[int, int]] = []
    replay([log], tmp_path / "late.mcap", start_s=39.0, hashing=lambda done, upto: seen.append((done, upto)))
    assert seen and [d for d, _ in seen] == sorted(d for d, _ in seen)
    gap = [upto for _, upto in seen if upto < size]  # up to the chunks from a second before --start; then,
    assert gap and 0.8 * size < gap[-1] and (gap[-1], gap[-1]) in seen and seen[-1] == (size, size)  # its summary
    seen.clear()
    replay([log], tmp_path / "early.mcap", end_s=1.0, hashing=lambda done, upto: seen.append((done, upto)))
    assert seen and seen[-1] == (size, size)  # the rest, after --end, at the end
    cache = HashCache(tmp_path / "cache")
    FileDigest(log, cache).hexdigest()
    seen.clear()
    replay([log], tmp_path / "known.mcap", start_s=39.0, hash_cache=cache, hashing=lambda d, u: seen.append((d, u)))
    assert not seen  # known: no wait
    bar = io.StringIO()
    run_jobs([ReplayJob([log], tmp_path / "bar.mcap")], config=None, start_s=39.0,
             progress=lambda job: ProgressBar(job.inputs[0].name, None, stream=bar))  # fmt: skip
    err = bar.getvalue()
    # (said as it begins, and when it is done: "N of N MiB")
    assert re.search(r"long\.mcap: taking its SHA-256 \(not in the hash cache\): ([\d,]+) of \1 MiB", err), err


def test_rovlog_replay_keeps_its_hashes_where_it_is_told(run_log: Path, tmp_path: Path) -> None:
    cache = tmp_path / "hashes"
    for i, flags in enumerate((["--hash-cache", str(cache)], ["--hash-cache", str(cache)], ["--no-hash-cache"])):
        r = rovlog("replay", str(run_log), "--out", str(tmp_path / f"o{i}.mcap"), "--quiet", *flags)
        assert r.returncode == 0, r.stderr
        assert len(list(cache.iterdir())) == 1
    assert (tmp_path / "o0.mcap").read_bytes() == (tmp_path / "o1.mcap").read_bytes() == (tmp_path / "o2.mcap").read_bytes()
    # by default, $ROVLOG_HASH_CACHE (tests/conftest.py sets it per test)
    r = rovlog("replay", str(run_log), "--out", str(tmp_path / "o3.mcap"), "--quiet")
    assert r.returncode == 0 and len(list(Path(os.environ["ROVLOG_HASH_CACHE"]).iterdir())) == 1


def test_an_input_gone_before_its_hash_is_taken_is_said_and_leaves_no_output(run_log: Path, tmp_path: Path) -> None:
    # a split series' second part removed while the replay reads the first, which stops before it (--end):
    # its SHA-256 cannot be taken, so the output (which would name it) is not left
    mid = (lf.log_start_ns(run_log) or 0) + 2_000_000_000
    parts = [tmp_path / "s_000.mcap", tmp_path / "s_001.mcap"]
    _copy_without(run_log, parts[0], lambda topic, seq: False, when=lambda t: t < mid)
    _copy_without(run_log, parts[1], lambda topic, seq: False, when=lambda t: t >= mid)
    out = tmp_path / "o.mcap"

    def remove_second_part(m: lf.LogMessage) -> None:
        parts[1].unlink(missing_ok=True)

    with pytest.raises(UnreadableLog, match=f"^cannot read {parts[1]}: No such file or directory"):
        replay(parts, out, end_s=1.0, tap=remove_second_part)
    assert not out.exists()


def test_a_split_part_gone_before_it_is_read_is_said_and_leaves_no_output(tmp_path: Path) -> None:
    # (the first part long enough that the second is opened only after the first messages are replayed)
    parts = [tmp_path / "s_000.mcap", tmp_path / "s_001.mcap"]
    shutil.copy(GOLDEN, parts[0])
    shutil.copy(GOLDEN, parts[1])
    out = tmp_path / "o.mcap"

    def remove_second_part(m: lf.LogMessage) -> None:
        parts[1].unlink(missing_ok=True)

    with pytest.raises(UnreadableLog, match=f"^cannot read {parts[1]}: No such file or directory$"):
        replay(parts, out, tap=remove_second_part)
    assert not out.exists()
