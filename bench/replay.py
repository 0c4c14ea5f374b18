"""Replay speed. Prints figures; asserts nothing.

``.venv/bin/python bench/replay.py [--seconds 60]``

1. A 640×480, 20 Hz log through the seed-000 pipeline on one core: replay speed as a multiple of real
   time (target ≥ 20×), and the engine's overhead: replay time ÷ the time of the estimator alone on the
   same frames in the same process (target ≤ 1.10). Two dives: the vehicle still while the fish wanders
   off and back (most frames without a fish, the estimator's cheap case), and the vehicle following the
   fish (the fish in view: the estimator's full work on most frames).
2. Telemetry-only replay: messages per second (target ≥ 200,000/s).
3. ``--jobs 2`` speed-up over ``--jobs 1`` on four logs (target ≥ 1.8×; the machine has 2 cores), beside
   what the machine itself gives two processes of a CPU-bound Python loop in the same rounds; and on four
   logs of mixed lengths, the longest given last (the largest are handed out first).
4. Memory: the peak of traced memory (tracemalloc: every Python and numpy allocation) while ``replay
   --check`` and ``compare --truth`` run over the first 15 s and over the whole 60 s of the following
   dive — bounded by chunks and windows, it should not grow with the length.
5. ``--start`` near the end of the dive: through the file's index against the same file read through
   (as one without a summary is): time and bytes read.
6. ``rovlog info`` of the dive from its summary against ``--verify``: time and bytes read; ``rovlog
   recover`` of the dive without its summary: speed.
7. ``rovlog view`` conversion speed as a multiple of real time (target ≥ 5×).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tracemalloc
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwlink.camera_model import NOMINAL_PRO_CAMERA  # noqa: E402
from hwlink.messages import STOP, Telemetry, ThrusterCommand  # noqa: E402
from hwlink.sim.render import Renderer  # noqa: E402
from hwlink.sim.world import World, WorldConfig, relative_truth, sensors  # noqa: E402
from processing import controller as ctl  # noqa: E402
from processing import pipeline  # noqa: E402
from processing.config import CameraModel, RovlogConfig  # noqa: E402
from processing.estimator import estimate  # noqa: E402
from recorder import logformat as lf  # noqa: E402
from recorder.digest import FileDigest, HashCache  # noqa: E402
from recorder.info import log_info  # noqa: E402
from recorder.recover import recover  # noqa: E402
from recorder.writer import LogWriter, WriterConfig  # noqa: E402
from replay.compare import compare  # noqa: E402
from replay.engine import _frame_inputs, _Reading, replay  # noqa: E402
from replay.jobs import ReplayJob, run_jobs  # noqa: E402
from replay.view import view  # noqa: E402

FPS = 20


def make_log(path: Path, seconds: float, seed: int, codec: str = "jpeg", telemetry_hz: float = 20.0,
             frames: bool = True, follow: bool = False) -> int:  # fmt: skip
    """A simulator dive written straight to a log (no real time): frames, compass, depth, truth.

    The vehicle holds still, and the fish wanders off and back; with ``follow`` it follows the fish with
    the visual-servo controller fed the *true* relative position, so the fish stays in view (the
    estimator's work per frame is then that of a dive where it finds the fish)."""
    world = World(WorldConfig(seed=seed))
    cstate, ccfg = ctl.initial_state(), ctl.ControllerConfig()
    command = STOP
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=seed)
    c = lf.get_image_codec(codec)
    topics = {**lf.JSON_TOPICS, lf.TOPIC_IMAGE: c.spec, lf.TOPIC_CALIBRATION: lf.CALIBRATION}
    w = LogWriter(path, topics, metadata={"log_format_version": "1"}, monotonic_ns=lambda: 0,
                  config=WriterConfig(flush_interval_s=float("inf")))  # fmt: skip
    w.write(lf.TOPIC_CALIBRATION, 0, 0, 0, lf.encode_calibration(NOMINAL_PRO_CAMERA, 0))
    n = 0
    steps = int(seconds * telemetry_hz)
    per_frame = max(1, round(telemetry_hz / FPS))
    for k in range(steps):
        t = 1 + k * round(1e9 / telemetry_hz)
        if follow and k % per_frame == 0:
            rel = relative_truth(world)
            target = ctl.Target("tracking", rel.range_m, rel.bearing_deg, rel.z_m) if rel.fish_in_view else None
            cstate, out = ctl.step(cstate, ctl.ControlInput(t, k, target, world.vehicle.heading_deg,
                                                            world.vehicle.depth_m), ccfg)  # fmt: skip
            command = ThrusterCommand(out.port, out.starboard, out.vertical, 0.5)
        world.step(1 / telemetry_hz, command)
        tel: Telemetry = sensors(world)
        for topic, data in ((lf.TOPIC_COMPASS, lf.encode_compass(tel)), (lf.TOPIC_DEPTH, lf.encode_depth(tel))):
            assert data is not None
            w.write(topic, t, t, k, data)
            n += 1
        w.write(lf.TOPIC_THRUSTERS, t, t, k, lf.encode_thrusters(command, "auto" if follow else "idle"))
        n += 1
        if frames and k % per_frame == 0:
            img = renderer.render(world)
            w.write(lf.TOPIC_IMAGE, t + 500, t + 500, k // per_frame, c.encode(img, t + 500))
            truth = relative_truth(world).to_json_dict()
            truth.update(frame_seq=k // per_frame, render_time_ns=t)
            w.write(lf.TOPIC_TRUTH, t, t, k // per_frame, lf.TRUTH.encode(truth))
            n += 2
    w.close()
    return n


def _frame_steps(path: Path) -> list[tuple[lf.LogMessage, float | None, float | None]]:
    """Each camera frame with its compass heading and depth, decoded beforehand: the latest readings at or
    before it, taken by the engine's own rule for a log without live outputs (``_frame_inputs``)."""
    bad = lf.BadMessages(str(path))
    compass, depth = _Reading(lf.decode_heading, bad), _Reading(lf.decode_depth, bad)
    out = []
    topics = {lf.TOPIC_IMAGE, lf.TOPIC_COMPASS, lf.TOPIC_DEPTH}
    for m in lf.in_log_order(lf.iter_log(path, topics=topics)):
        if m.topic == lf.TOPIC_COMPASS:
            compass.latest = m
        elif m.topic == lf.TOPIC_DEPTH:
            depth.latest = m
        else:
            heading, depth_m, _, _, _ = _frame_inputs(m, None, compass, depth)
            out.append((m, heading, depth_m))
    return out


_SPIN_N = 2_000_000


def _spin(n: int) -> int:
    """A CPU-bound loop of pure Python (no I/O, no allocation to speak of): what two cores give two processes."""
    x = 0
    for i in range(n):
        x += i * i
    return x


def _timed_jobs(logs: list[Path], out_dir: Path, workers: int) -> float:
    """Seconds for ``--jobs workers`` to replay ``logs`` into ``out_dir`` (each output named as its input)."""
    out_dir.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    run_jobs([ReplayJob([p], out_dir / p.name) for p in logs], config=None, workers=workers)
    return time.perf_counter() - t0


def _bytes_read() -> int:
    """Bytes this process has read from files so far (the kernel's rchar: page cache or disk alike)."""
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("rchar:"):
            return int(line.split()[1])
    return 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the benchmark dive")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the replay measurements")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as d:
        dd = Path(d)
        log = dd / "dive.mcap"
        make_log(log, args.seconds, seed=1)
        cfg = RovlogConfig()
        cam = CameraModel.from_intrinsics(NOMINAL_PRO_CAMERA)
        print(f"== replay of a {args.seconds:g} s 640x480 20 Hz log (JPEG frames) through the seed-000 pipeline, one core ==")
        for label, path in (("vehicle still, the fish wanders off and back", log),
                            ("vehicle following the fish (fish in view)", dd / "follow.mcap")):  # fmt: skip
            if not path.exists():
                make_log(path, args.seconds, seed=1, follow=True)
            first = next(lf.iter_log(path, topics={lf.TOPIC_IMAGE}))  # (the plan built before any timing)
            estimate(lf.decode_grey(first.schema_name, first.data), cam, cfg.estimator)
            # the whole processing fold alone (decode, estimator with the end-on fallback where the pipeline
            # asks for it, tracker, controller), on each frame's compass and depth taken beforehand as the
            # engine does: what the engine adds beyond it is its own (reading, ordering, encoding and writing
            # the outputs, hashing the input). It also gives each frame's tracking window.
            steps = _frame_steps(path)
            frames = [m for m, _, _ in steps]
            hc = HashCache(dd / f"hashes-{path.stem}")  # (for the replay with the input's SHA-256 cached)
            FileDigest(path, hc).hexdigest()
            # each measurement in turn, round after round, the best of each kept: the machine is shared,
            # and a slow spell of it then spoils one round, not one side of a ratio
            took: dict[str, list[float]] = {k: [] for k in ("fold", "est", "dec", "rep", "rep_cached")}
            windows: list[Any] = []
            for _ in range(args.rounds):
                windows = []
                t0 = time.perf_counter()
                pstate = pipeline.initial_state(cfg)
                for m, heading, depth in steps:
                    img = lf.decode_grey(m.schema_name, m.data)
                    pstate, fout = pipeline.step(pstate, pipeline.FrameInput(m.log_time, m.sequence, img, heading, depth), cfg, cam)
                    windows.append(fout.observation.window if fout.observation is not None else None)
                took["fold"].append(time.perf_counter() - t0)
                # the estimator alone (the paper's stages, without the end-on fallback, which the pipeline
                # runs only for a confirmed track: its cost is counted as the engine's), same frames, same
                # process, each searched in the same tracking window as in the fold (processing.config.WindowConfig)
                t0 = time.perf_counter()
                found = sum(estimate(lf.decode_grey(m.schema_name, m.data), cam, cfg.estimator, blob=False,
                                     window=w).found for m, w in zip(frames, windows, strict=True))  # fmt: skip
                took["est"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                for m in frames:
                    lf.decode_grey(m.schema_name, m.data)
                took["dec"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                res = replay([path], dd / f"out-{path.stem}.mcap")
                took["rep"].append(time.perf_counter() - t0)
                # the same replay, the input's SHA-256 known from rovlog replay's hash cache (a log replayed
                # before: CI's reference logs, a dive looked at again)
                t0 = time.perf_counter()
                replay([path], dd / f"out-{path.stem}-cached.mcap", hash_cache=hc)
                took["rep_cached"].append(time.perf_counter() - t0)
            t_fold, t_est, t_dec, t_rep, t_rep_cached = (min(took[k]) for k in ("fold", "est", "dec", "rep", "rep_cached"))
            spread = max(took["rep"]) / t_rep
            replayed = [json.loads(m.data).get("window") for m in lf.iter_log(dd / f"out-{path.stem}.mcap",
                                                                          topics={lf.TOPIC_OBSERVATION})]  # fmt: skip
            assert replayed == [None if w is None else list(w) for w in windows], "the fold and the replay differ"
            n_win = sum(w is not None for w in windows)
            print(f"-- {label}: fish found in {100 * found / len(frames):.0f} % of the frames; "
                  f"{100 * n_win / len(frames):.0f} % searched in a tracking window --")  # fmt: skip
            print(f"(best of {args.rounds} interleaved rounds; the slowest replay took {spread:.2f}x the best)")
            print(f"frames {res.frames}; decode + estimator alone {t_est:.2f} s "
                  f"({1e3 * t_est / len(frames):.2f} ms/frame, of which the JPEG decode "
                  f"{1e3 * t_dec / len(frames):.2f}); full replay {t_rep:.2f} s")  # fmt: skip
            print(f"replay speed: {args.seconds / t_rep:.1f}x real time (target >= 20x)")
            print(f"engine overhead: replay / (decode + estimator alone) = {t_rep / t_est:.3f} (target <= 1.10); "
                  f"the engine's own {1e3 * (t_rep - t_est) / len(frames):.2f} ms/frame")  # fmt: skip
            print(f"  of which the pipeline's own beyond the estimator (end-on fallback, tracker, controller) "
                  f"{1e3 * (t_fold - t_est) / len(frames):.2f} ms/frame; the engine's I/O alone: replay / (the "
                  f"pipeline's fold alone) = {t_rep / t_fold:.3f}")  # fmt: skip
            print(f"  with the input's SHA-256 in the hash cache (a log replayed again): {args.seconds / t_rep_cached:.1f}x "
                  f"real time; replay / (decode + estimator alone) = {t_rep_cached / t_est:.3f}; replay / (the "
                  f"pipeline's fold alone) = {t_rep_cached / t_fold:.3f}")  # fmt: skip

        tel = dd / "telemetry.mcap"
        n = make_log(tel, args.seconds * 5, seed=2, telemetry_hz=100.0, frames=False)
        t0 = time.perf_counter()
        replay([tel], dd / "tel.out.mcap")
        dt = time.perf_counter() - t0
        print("\n== telemetry-only replay (compass, depth, thrusters at 100 Hz) ==")
        print(f"{n} messages in {dt:.2f} s: {n / dt:,.0f} messages/s (target >= 200,000/s)")

        logs = []
        for i in range(4):
            p = dd / f"four{i}.mcap"
            make_log(p, args.seconds / 3, seed=10 + i)
            logs.append(p)
        times = {1: float("inf"), 2: float("inf")}
        spin = {1: float("inf"), 2: float("inf")}  # the machine's own: a CPU-bound loop, 4 times, in 1 and 2 processes
        for _ in range(args.rounds):  # (interleaved, the best of each: as above)
            for jobs in (1, 2):
                times[jobs] = min(times[jobs], _timed_jobs(logs, dd / f"jobs{jobs}", jobs))
                t0 = time.perf_counter()
                if jobs == 1:
                    for _ in range(4):
                        _spin(_SPIN_N)
                else:
                    with ProcessPoolExecutor(max_workers=2) as pool:
                        list(pool.map(_spin, [_SPIN_N] * 4))
                spin[jobs] = min(spin[jobs], time.perf_counter() - t0)
        same = all((dd / "jobs1" / p.name).read_bytes() == (dd / "jobs2" / p.name).read_bytes() for p in logs)
        print("\n== four logs: --jobs 1 vs --jobs 2 ==")
        print(f"--jobs 1 {times[1]:.2f} s, --jobs 2 {times[2]:.2f} s: speed-up {times[1] / times[2]:.2f}x "
              f"(target >= 1.8x); outputs identical: {same}")  # fmt: skip
        print(f"the machine's own, for scale: a CPU-bound Python loop run 4 times in 1 process and in 2: "
              f"speed-up {spin[1] / spin[2]:.2f}x")  # fmt: skip
        # logs of mixed lengths, the longest given last: --jobs hands the largest out first, so the short ones
        # fill in beside it (given in order, the long one would begin only when two short ones are done)
        mixed = []
        for i, share in enumerate((0.1, 0.1, 0.1, 0.3)):
            p = dd / f"mixed{i}.mcap"
            make_log(p, args.seconds * share, seed=20 + i)
            mixed.append(p)
        took_mixed = {1: float("inf"), 2: float("inf")}
        for _ in range(args.rounds):
            for jobs in (1, 2):
                took_mixed[jobs] = min(took_mixed[jobs], _timed_jobs(mixed, dd / f"mixed-jobs{jobs}", jobs))
        print(f"four logs of mixed lengths (three of {args.seconds * 0.1:g} s, then one of {args.seconds * 0.3:g} s): "
              f"--jobs 1 {took_mixed[1]:.2f} s, --jobs 2 {took_mixed[2]:.2f} s: speed-up "
              f"{took_mixed[1] / took_mixed[2]:.2f}x (at most 2.00: the longest is half the work; in the order "
              f"given, 1.50)")  # fmt: skip

        print("\n== memory: peak traced while replaying with --check and comparing with --truth ==")
        run = dd / "run.mcap"  # the following dive with live outputs, as rovlog run leaves one
        replay([dd / "follow.mcap"], run, with_inputs=True)
        for seconds in (15.0, args.seconds):
            tracemalloc.start()
            res = replay([run], dd / "check.mcap", check=True, end_s=seconds)
            peak_check = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            assert res.divergence is None
            replay([run], dd / "again.mcap", end_s=seconds)
            replay([run], dd / "base.mcap", end_s=seconds)
            tracemalloc.start()
            compare(dd / "base.mcap", dd / "again.mcap", truth_from=[run])
            peak_cmp = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            print(f"{seconds:g} s of the dive ({res.frames} frames): replay --check {peak_check / 2**20:.1f} MiB, "
                  f"compare --truth {peak_cmp / 2**20:.1f} MiB")  # fmt: skip

        print("\n== --start near the end of the dive: through the index against reading the file through ==")
        follow = dd / "follow.mcap"
        data = follow.read_bytes()
        through = dd / "through.mcap"  # the same file without its summary (a killed recorder's): read through
        through.write_bytes(data[: int.from_bytes(data[-28:-20], "little")])  # (the footer's summary_start)
        start = max(0.0, args.seconds - 5.0)
        took, read, frames_late = {}, {}, {}
        hashes = HashCache(dd / "hashes")
        FileDigest(follow, hashes).hexdigest()  # (a replay before this one kept the dive's SHA-256)
        # the dive as rovlog's writer leaves it with a hash cache (record, run and recover share the writer):
        # its SHA-256 taken as it was written, so that even its first replay knows it
        written = dd / "written.mcap"
        recover(follow, written, hash_cache=(written_hashes := HashCache(dd / "hashes-written")))
        ways = (("index", follow, None), ("read through", through, None), ("index, hash cached", follow, hashes),
                ("index, just written", written, written_hashes))  # fmt: skip
        for _ in range(max(3, args.rounds)):  # (interleaved, the best of each)
            for name, path, cache in ways:
                r0, t0 = _bytes_read(), time.perf_counter()
                frames_late[name] = replay([path], dd / "late.mcap", start_s=start, hash_cache=cache).frames
                took[name], read[name] = min(took.get(name, float("inf")), time.perf_counter() - t0), _bytes_read() - r0
        for name, _, _ in ways:
            print(f"{name:>19}: the last {args.seconds - start:g} s ({frames_late[name]} frames) in {took[name]:.3f} s; "
                  f"{read[name] / 2**20:.1f} MiB read in all (the file: {len(data) / 2**20:.1f} MiB)")  # fmt: skip
        print(f"through the index: {took['read through'] / took['index']:.2f}x faster (without the hash cache the "
              "whole file is read once, for the SHA-256 the output names it by; through the index, the chunks "
              "before --start are hashed, not decompressed or parsed); with the dive's SHA-256 already in "
              f"rovlog replay's hash cache, {took['read through'] / took['index, hash cached']:.1f}x faster; "
              f"written by rovlog with the hash cache (its first replay), "
              f"{took['read through'] / took['index, just written']:.1f}x faster")  # fmt: skip

        print("\n== rovlog info of the dive: from its summary and its writer's counts, against --verify ==")
        took = {}
        for verify in (False, True):
            best = float("inf")
            for _ in range(3):
                r0, t0 = _bytes_read(), time.perf_counter()
                info = log_info(follow, verify=verify)
                best, nread = min(best, time.perf_counter() - t0), _bytes_read() - r0
            took[verify] = best
            how = "--verify (every chunk)" if verify else "from its summary"
            print(f"{how:>22}: {best * 1e3:.1f} ms, {nread / 2**20:.2f} MiB read; {info.report.messages} messages "
                  f"(read from the summary: {info.from_summary})")  # fmt: skip
        print(f"from the summary: {took[True] / took[False]:.0f}x faster")

        print("\n== rovlog recover of the dive without its summary (as a killed recorder leaves it) ==")
        t0 = time.perf_counter()
        rec = recover(through, dd / "recovered.mcap")
        dt = time.perf_counter() - t0
        print(f"{rec.messages} messages, {through.stat().st_size / 2**20:.1f} MiB in {dt:.2f} s: "
              f"{through.stat().st_size / 2**20 / dt:.0f} MiB/s, {args.seconds / dt:.0f}x the dive's length")  # fmt: skip

        t0 = time.perf_counter()
        stats = view([log], save=dd / "v.rrd")
        dt = time.perf_counter() - t0
        print("\n== rovlog view: log to .rrd ==")
        print(f"{stats.frames} frames, {stats.messages} messages in {dt:.2f} s: {args.seconds / dt:.1f}x real time (target >= 5x)")


if __name__ == "__main__":
    main()
