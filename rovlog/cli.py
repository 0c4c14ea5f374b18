"""The ``rovlog`` command line. Library code logs; only this module prints.

Exit codes: 0 success, 1 the job ran but something failed, 2 bad input (arguments, files).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shlex
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from rovlog.version import git_commit, software_version

if TYPE_CHECKING:
    from recorder.digest import HashCache
    from replay.view import LiveView

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def _install_stop_handlers(stop: threading.Event) -> None:
    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def _err(message: str) -> None:
    print(f"rovlog: {message}", file=sys.stderr)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _positive_int(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: expected 1 or more")
    return n


def _seconds_in(text: str) -> float:
    """``--start`` / ``--end``: seconds into the log, a finite number ≥ 0."""
    try:
        s = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected seconds into the log") from None
    if not (math.isfinite(s) and s >= 0.0):
        raise argparse.ArgumentTypeError(f"{text}: expected seconds into the log, 0 or more")
    return s


def _bad_span(args: argparse.Namespace) -> bool:
    """True, and said, when ``--end`` is not after ``--start`` (nothing would be read)."""
    if args.start is not None and args.end is not None and args.end <= args.start:
        _err(f"--end {args.end:g} is not after --start {args.start:g}")
        return True
    return False


def _why_not_a_log_file(path: str | Path) -> str | None:
    """Why ``path`` is not a file that could be a log, or None when it is one."""
    p = Path(path)
    if p.is_file():
        return None
    return "a directory, not a log file" if p.is_dir() else "no such file"


def _no_log_file(path: str | Path) -> bool:
    """True, and said, when ``path`` is not a file that could be a log."""
    why = _why_not_a_log_file(path)
    if why is not None:
        _err(f"{Path(path)}: {why}")
    return why is not None


# -- rovlog sim ----------------------------------------------------------------------------------------
def cmd_sim(args: argparse.Namespace) -> int:
    from hwlink.clock import MonotonicClock
    from hwlink.sim.server import SimConfig, Simulator

    try:
        sim = Simulator(
            SimConfig(protocol=args.protocol, seed=args.seed, http_port=args.http_port, link_path=args.link_path),
            MonotonicClock(),
        )
    except (ValueError, OSError) as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    stop = threading.Event()
    _install_stop_handlers(stop)
    sim.start()
    print(sim.announce(), flush=True)
    runner = threading.Thread(target=sim.run, kwargs={"duration_s": args.duration}, name="sim-world", daemon=True)
    runner.start()
    while not stop.is_set() and runner.is_alive():
        stop.wait(0.2)
    sim.stop()
    runner.join(2.0)
    return EXIT_OK


def cmd_warm_up(args: argparse.Namespace) -> int:
    from hwlink.camera_model import NOMINAL_PRO_CAMERA
    from processing.config import RovlogConfig
    from recorder.calibration import load_calibration
    from recorder.live import warm_up

    try:
        intrinsics = load_calibration(args.calibration) if args.calibration else NOMINAL_PRO_CAMERA
    except (ValueError, OSError) as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    t0 = time.perf_counter()
    done = warm_up(RovlogConfig(), intrinsics)
    print(f"pipeline ready in {time.perf_counter() - t0:.1f} s ({intrinsics.width}x{intrinsics.height}, "
          f"{done.frames} synthetic frames, the fish found in {done.found})")  # fmt: skip
    return EXIT_OK


def _record_config(args: argparse.Namespace, split: bool, config_source: str | None = None) -> object:
    """The capture configuration ``record`` and ``run`` build from their shared flags."""
    from recorder.record import RecordConfig

    extra = {
        "software_version": software_version(),
        "git_commit": git_commit(),
        "command_line": shlex.join(["rovlog", *args.argv]),
    }
    if config_source is not None:
        extra["config_source"] = config_source
    return RecordConfig(
        link=args.link, camera=args.camera, out=Path(args.out), truth=args.truth, protocol=args.protocol,
        duration_s=args.duration, image_codec=args.image_codec, compression=args.compression,
        split_size_mb=args.split_size if split else None, split_duration_s=args.split_duration if split else None,
        calibration=Path(args.calibration) if args.calibration else None, link_rate_hz=args.link_rate,
        operator=args.operator or "", site=args.site or "", notes=args.notes or "", extra_metadata=extra,
        overwrite=args.overwrite, hash_cache=_hash_cache_dir(args),
    )  # fmt: skip


# -- rovlog record ----------------------------------------------------------------------------------------
def cmd_record(args: argparse.Namespace) -> int:
    from hwlink.clock import MonotonicClock
    from recorder.errors import RecorderError
    from recorder.record import Recorder

    config = _record_config(args, split=True)
    tty = sys.stderr.isatty() and not args.quiet

    def status(line: str) -> None:
        print("\r" + line, end="", file=sys.stderr, flush=True)

    try:
        recorder = Recorder(config, MonotonicClock(), status=status if tty else None)
    except (RecorderError, ValueError, KeyError) as exc:
        _err(str(exc).strip("'\""))
        return EXIT_BAD_INPUT
    stop = threading.Event()
    _install_stop_handlers(stop)
    threading.Thread(target=lambda: (stop.wait(), recorder.stop()), daemon=True).start()
    result = recorder.run()
    if tty:
        print(file=sys.stderr)
    for p in result.problems:
        print(f"rovlog record: {p}", file=sys.stderr)
    files = ", ".join(str(p) for p in result.paths)
    print(
        f"recorded {result.duration_s:.1f} s: {result.frames} frames ({result.frames_dropped} dropped), "
        f"{result.telemetry} telemetry replies, {result.messages} messages, {result.bytes_written / 1e6:.1f} MB -> {files}"
    )
    return EXIT_FAILED if _nothing_came_in("record", result) or result.write_errors else EXIT_OK


def _nothing_came_in(command: str, result: Any) -> bool:
    """True, and said, when a recording holds not one camera frame nor one telemetry reply: a wrong
    device or URL, a vehicle or camera switched off. (The recorder keeps trying both the whole time, as
    it should for a tether that comes up late; a recording of nothing is still a failed one.)"""
    if result.frames or result.telemetry:
        return False
    print(f"rovlog {command}: nothing came in: no camera frame and no telemetry reply in {result.duration_s:.1f} s "
          "(the lines above say why)", file=sys.stderr)  # fmt: skip
    return True


# -- rovlog run ---------------------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace) -> int:
    from hwlink.clock import MonotonicClock
    from processing.config import RovlogConfig, load_config
    from recorder.errors import RecorderError
    from recorder.live import LiveRunner, Operator
    from replay.errors import ReplayError

    try:
        rcfg = load_config(Path(args.config)) if args.config else RovlogConfig()
    except (OSError, ValueError) as exc:
        _err(f"{args.config}: {exc}")
        return EXIT_BAD_INPUT
    config = _record_config(args, split=False, config_source=args.config or "defaults")
    tty = sys.stderr.isatty() and not args.quiet
    operator = Operator()

    def status(line: str) -> None:
        flags = " | STOPPED" if operator.stop else " | MANUAL" if operator.manual else ""
        print("\r" + line + flags + "   ", end="", file=sys.stderr, flush=True)

    if tty:  # (the warm-up: a second from the kernels' cache, about a minute without it; overwritten by the status)
        print("readying the pipeline (after an install, `rovlog warm-up` does this beforehand) ...", end="",
              file=sys.stderr, flush=True)  # fmt: skip
    try:
        runner = LiveRunner(config, MonotonicClock(), rcfg, status=status if tty else None, operator=operator)
    except (RecorderError, ValueError, KeyError) as exc:
        if tty:
            print(file=sys.stderr)  # (off the readying line)
        _err(str(exc).strip("'\""))
        return EXIT_BAD_INPUT
    try:
        live_view = _live_view(args, f"run-{Path(args.out).stem}", has_truth=bool(args.truth))
    except (RecorderError, ReplayError) as exc:  # (--rerun-save somewhere it cannot be written; no viewer)
        _err(str(exc))
        return EXIT_BAD_INPUT
    if live_view is not None:
        runner.taps.append(live_view.feed)
    stop = threading.Event()
    _install_stop_handlers(stop)
    keys = None
    if sys.stdin.isatty() and not args.no_keys:
        from rovlog.keys import HELP, KeyReader

        print(HELP, file=sys.stderr)
        keys = KeyReader(operator, lambda: stop.set() if operator.quit else None)
    threading.Thread(target=lambda: (stop.wait(), runner.stop()), daemon=True).start()
    try:
        result = runner.run()
    finally:
        if keys is not None:
            keys.close()
        if live_view is not None:
            live_view.close()
    if tty:
        print(file=sys.stderr)
    for p in result.problems:
        print(f"rovlog run: {p}", file=sys.stderr)
    p50, p99 = runner.latency.quantile(0.5), runner.latency.quantile(0.99)
    modes = f" ({', '.join(f'{k} {v}' for k, v in sorted(runner.modes.items()))})" if runner.modes else ""
    latency = f"p50 {p50:.1f} ms, p99 {p99:.1f} ms" if math.isfinite(p50) else "none (no command was sent)"
    print(
        f"ran {result.duration_s:.1f} s: {runner.processed} frames processed, {runner.skipped} skipped{modes}; "
        f"frame-to-command latency {latency}; "
        f"{result.bytes_written / 1e6:.1f} MB -> {', '.join(str(p) for p in result.paths)}"
    )
    return EXIT_FAILED if _nothing_came_in("run", result) or result.write_errors else EXIT_OK


def _live_view(args: argparse.Namespace, name: str, has_truth: bool) -> LiveView | None:
    if not (args.rerun or args.rerun_save):
        return None
    from replay.view import LiveView

    if args.rerun_save:
        return LiveView(name, save=Path(args.rerun_save), has_truth=has_truth)
    return LiveView(name, connect=None if args.rerun == "spawn" else args.rerun, spawn=args.rerun == "spawn",
                    has_truth=has_truth)  # fmt: skip


def _add_rerun_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rerun", nargs="?", const="spawn", metavar="URL",
                   help="stream the views to Rerun: a viewer's gRPC URL, or spawn one")  # fmt: skip
    p.add_argument("--rerun-save", metavar="OUT.rrd", help="stream the views into a .rrd file instead")


# -- rovlog view --------------------------------------------------------------------------------------------
def cmd_view(args: argparse.Namespace) -> int:
    from recorder.errors import RecorderError
    from replay.errors import ReplayError
    from replay.view import view

    logs = [Path(p) for p in [args.log, *([args.other] if args.other else [])]]
    if any(_no_log_file(p) for p in logs):
        return EXIT_BAD_INPUT
    if not (args.save or args.spawn or args.connect):
        _err("say where the recording goes: --save OUT.rrd, --spawn or --connect URL")
        return EXIT_BAD_INPUT
    if _bad_span(args):
        return EXIT_BAD_INPUT
    try:
        stats = view(logs, save=Path(args.save) if args.save else None, spawn=args.spawn, connect=args.connect,
                     start_s=args.start, end_s=args.end, image_hz=args.image_hz,
                     jpeg_quality=args.jpeg_quality)  # fmt: skip
    except (RecorderError, ReplayError, ValueError) as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    for problem in stats.problems:
        print(f"rovlog view: {problem}", file=sys.stderr)
    where = args.save or args.connect or "a spawned viewer"
    left_out = f" ({stats.frames_left_out} more left out by --image-hz)" if stats.frames_left_out else ""
    print(f"viewed {stats.messages} messages, {stats.frames} frames{left_out} -> {where}")
    if args.save:
        print(f"open it with: rerun {args.save}")
    return EXIT_OK


# -- rovlog replay ------------------------------------------------------------------------------------------
def _hash_cache_dir(args: argparse.Namespace) -> Path | None:
    """Where the logs' SHA-256s are kept (recorder.digest.HashCache): --hash-cache, else
    $ROVLOG_HASH_CACHE, else the user's cache directory ($XDG_CACHE_HOME or ~/.cache, then rovlog/sha256);
    None with --no-hash-cache."""
    if args.no_hash_cache:
        return None
    if args.hash_cache:
        return Path(args.hash_cache)
    if os.environ.get("ROVLOG_HASH_CACHE"):
        return Path(os.environ["ROVLOG_HASH_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rovlog" / "sha256"


def _hash_cache(args: argparse.Namespace) -> HashCache | None:
    """The hash cache of :func:`_hash_cache_dir`, for the commands that use it in this process."""
    from recorder.digest import HashCache

    directory = _hash_cache_dir(args)
    return None if directory is None else HashCache(directory)


def cmd_replay(args: argparse.Namespace) -> int:
    from processing.config import load_config
    from recorder.errors import RecorderError
    from replay.check import provenance_differences
    from replay.errors import ReplayError
    from replay.jobs import ReplayJob, frame_count, group_inputs, run_jobs
    from rovlog.progress import JobsProgress, ProgressBar

    if any(_no_log_file(p) for p in args.logs) or _bad_span(args):
        return EXIT_BAD_INPUT
    signal.signal(signal.SIGTERM, _interrupt)  # (a CI job's timeout: as Ctrl-C, no output left half-written)
    try:
        config = load_config(Path(args.config)) if args.config else None
    except (OSError, ValueError) as exc:
        _err(f"{args.config}: {exc}")
        return EXIT_BAD_INPUT
    try:
        groups = group_inputs([Path(p) for p in args.logs])
    except ValueError as exc:  # (a split series with a part missing)
        _err(str(exc))
        return EXIT_BAD_INPUT
    out = Path(args.out)
    if len(groups) > 1:
        jobs = [ReplayJob(g, out / g[0].name.replace(".mcap", ".replay.mcap")) for g in groups]
        into: dict[Path, Path] = {}
        for j in jobs:  # (logs of one name from two folders: the second replay would overwrite the first)
            first = into.setdefault(j.out, j.inputs[0])
            if first is not j.inputs[0]:
                _err(f"{first} and {j.inputs[0]} would both be replayed into {j.out}: replay them into "
                     "separate --out directories")  # fmt: skip
                return EXIT_BAD_INPUT
        out.mkdir(parents=True, exist_ok=True)
    else:
        jobs = [ReplayJob(groups[0], out)]
    show = sys.stderr.isatty() and not args.quiet

    def bar(job: ReplayJob) -> ProgressBar:  # (one worker: a bar per log; several: a line as each is done)
        return ProgressBar(job.inputs[0].name, frame_count(job.inputs, args.start, args.end))
    from recorder.logformat import TOPIC_TRUTH, log_topics

    streaming = args.rerun or args.rerun_save
    try:
        has_truth = bool(streaming) and TOPIC_TRUTH in log_topics(groups[0][0])
        live_view = _live_view(args, f"replay-{groups[0][0].stem}", has_truth=has_truth)
    except (RecorderError, ReplayError) as exc:  # (not a log; --rerun-save somewhere it cannot be written; no viewer)
        _err(str(exc))
        return EXIT_BAD_INPUT
    try:
        summaries = run_jobs(
            jobs, config=config, start_s=args.start, end_s=args.end, with_inputs=args.with_inputs,
            check=args.check, workers=args.jobs, engine=args.engine, progress=bar if show else None,
            finished=JobsProgress(len(jobs)).finished if show else None, clock=time.perf_counter,
            tap=live_view.feed if live_view is not None else None, hash_cache=_hash_cache_dir(args),
        )  # fmt: skip
    except (RecorderError, ValueError) as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    finally:
        if live_view is not None:
            live_view.close()
    status = EXIT_OK
    here: dict[str, str] | None = None  # this rovlog's version and commit, for a failed check
    for s in summaries:
        if s["error"]:
            _err(s["error"])
            status = EXIT_BAD_INPUT
            continue
        for problem in s["problems"]:
            print(f"rovlog replay: {problem}", file=sys.stderr)
        s["not_the_live_run"] = []
        if args.check and s["had_live_outputs"] and s["divergence"] is not None:
            status = max(status, EXIT_FAILED)
            # the likely cause: --check expects the code and configuration of the live run
            here = here or {"software_version": software_version(), "git_commit": git_commit()}  # (once)
            s["not_the_live_run"] = provenance_differences(s["logged_by"], {**here, "config_sha256": s["config_sha256"]},
                                                           config_from_log=s["config_from_log"])  # fmt: skip
        if args.json:
            continue
        line = (f"replayed {', '.join(s['inputs'])}: {s['frames']} frames ({s['skipped_frames']} skipped live) "
                f"-> {s['out']}")  # fmt: skip
        if s.get("counterfactual_from_ns") is not None:
            line += f"; replayed commands differ from the logged ones from log time {s['counterfactual_from_ns']} ns on"
        print(line)
        if args.check:
            if not s["had_live_outputs"]:
                print(f"check: {s['inputs'][0]} has no live outputs to check against (recorded, not run)")
            elif s["divergence"] is None:
                print(f"check: identical to the logged live outputs ({s['outputs']} messages)")
            else:
                print(f"check FAILED: {s['divergence']}")
                if s["not_the_live_run"]:
                    print(f"  not the live run's code and configuration: {'; '.join(s['not_the_live_run'])}")
    if args.json:
        print(json.dumps({"logs": summaries, "summary": _batch_summary(summaries, args.check), "exit": status},
                         indent=2, sort_keys=True))  # fmt: skip
    elif len(summaries) > 1:
        print(_batch_summary(summaries, args.check))
    return status


def _batch_summary(summaries: list[dict[str, Any]], check: bool) -> str:
    """One line for a replay of several logs: how many replayed (frames), unreadable, and checked."""
    ok = [s for s in summaries if not s["error"]]
    line = f"{len(summaries)} logs: {len(ok)} replayed ({sum(s['frames'] for s in ok)} frames)"
    if len(ok) < len(summaries):
        line += f", {len(summaries) - len(ok)} unreadable"
    if check:
        live = [s for s in ok if s["had_live_outputs"]]
        failed = sum(1 for s in live if s["divergence"] is not None)
        line += f"; check: {len(live) - failed} identical, {failed} failed, {len(ok) - len(live)} without live outputs"
    return line


# -- rovlog compare -----------------------------------------------------------------------------------------
def cmd_compare(args: argparse.Namespace) -> int:
    from recorder.errors import RecorderError
    from replay.compare import compare, format_comparison, write_report

    tol: dict[str, float] = {}
    for item in args.tolerance or []:
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            tol[key] = float(value)
        except ValueError:
            _err(f"--tolerance {item!r}: expected FIELD=ABS, e.g. range_m=0.01")
            return EXIT_BAD_INPUT
    if args.report:  # (made now: a report that cannot be written is said before the comparison, not after)
        try:
            Path(args.report).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return _report_failed(args, exc)
    a, b = Path(args.a), Path(args.b)
    if a.is_dir() and b.is_dir():
        return _compare_dirs(a, b, args, tol)
    if a.is_dir() != b.is_dir() and a.exists() and b.exists():
        _err(f"{a if a.is_dir() else b}: a directory, and {b if a.is_dir() else a} a log: give two logs or two directories")
        return EXIT_BAD_INPUT
    if any(_no_log_file(p) for p in (a, b)):
        return EXIT_BAD_INPUT
    truth_from = [a, b, *(Path(x) for x in args.truth_from or [])] if args.truth else None
    try:
        c = compare(a, b, tol, truth_from, ignore_fields=args.ignore)
    except RecorderError as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    for problem in c.problems:
        print(f"rovlog compare: {problem}", file=sys.stderr)
    for path, frames in ((a, c.frames_a), (b, c.frames_b)):
        if not any(frames.values()):
            _err(_no_outputs(path, frames))
            return EXIT_BAD_INPUT
    if args.truth and c.truth is None:
        _err("--truth: neither log has /sim/truth (give the recorded log with --truth-from)")
        return EXIT_BAD_INPUT
    if args.report:
        try:
            write_report(c, Path(args.report))
        except OSError as exc:
            return _report_failed(args, exc)
    print(json.dumps(c.to_json(), indent=2, sort_keys=True) if args.json else format_comparison(c))
    return EXIT_OK if c.within_tolerance else EXIT_FAILED


def _report_failed(args: argparse.Namespace, exc: OSError) -> int:
    _err(f"--report {args.report}: {exc.strerror or exc}")
    return EXIT_BAD_INPUT


def _no_outputs(run: str | Path, frames: dict[str, int]) -> str:
    return (f"{run}: no outputs to compare ({', '.join(frames)}); a log made by `rovlog record` has none: replay "
            "it first (rovlog replay)")


def _compare_dirs(a: Path, b: Path, args: argparse.Namespace, tol: dict[str, float]) -> int:
    """``rovlog compare A/ B/``: every run of A with the run of B of the same name (replay.compare.pair_runs),
    a line each and one to sum up; exit 2 if any could not be compared, else 1 if any differ or a run is
    only in one directory, else 0."""
    from recorder.errors import RecorderError
    from replay.compare import (
        TRACK_RMS,
        compare,
        format_index_markdown,
        pair_runs,
        run_name,
        summary_line,
        write_report,
    )

    if args.truth_from:
        _err("--truth-from: comparing two directories, each pair's truth comes from its own runs")
        return EXIT_BAD_INPUT
    try:
        runs = pair_runs(a, b)
    except ValueError as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    rows: list[dict[str, Any]] = []
    for name, ra, rb in runs.pairs:
        row: dict[str, Any] = {"name": name, "a": [str(p) for p in ra], "b": [str(p) for p in rb], "error": None,
                               "comparison": None}  # fmt: skip
        rows.append(row)
        try:
            c = compare(ra, rb, tol, [ra, rb] if args.truth else None, ignore_fields=args.ignore)
        except RecorderError as exc:
            row["error"] = str(exc)
            continue
        for problem in c.problems:
            print(f"rovlog compare: {problem}", file=sys.stderr)
        empty = [(r, frames) for r, frames in ((ra, c.frames_a), (rb, c.frames_b)) if not any(frames.values())]
        if empty:
            row["error"] = _no_outputs(run_name(empty[0][0]), empty[0][1])
            continue
        row["comparison"] = c
        if args.report:
            try:
                write_report(c, Path(args.report) / name)
            except OSError as exc:
                return _report_failed(args, exc)
    failed = [r for r in rows if r["error"]]
    differ = [r for r in rows if r["comparison"] is not None and not r["comparison"].within_tolerance]
    within = not failed and not differ and not runs.only_a and not runs.only_b and not runs.clashes
    lines = [f"A: {a}", f"B: {b}", ""]
    for r in rows:
        c = r["comparison"]
        text = f"could not be compared: {r['error']}" if c is None else summary_line(c)
        if c is not None and c.truth:
            ta, tb = c.truth["a"], c.truth["b"]
            text += "; track RMS against truth, A / B: " + ", ".join(
                f"{what} {ta[k]:.4g} / {tb[k]:.4g} {unit}" for what, k, unit in TRACK_RMS)  # fmt: skip
        lines.append(f"{r['name']}: {text}")
    for label, names in (("only in A", runs.only_a), ("only in B", runs.only_b),
                         ("two runs of one directory by the same name, not compared", runs.clashes)):  # fmt: skip
        if names:
            lines.append(f"{label}: {', '.join(names)}")
    totals = (f"{len(rows)} pair(s) compared: {len(rows) - len(failed) - len(differ)} within tolerance, "
              f"{len(differ)} not, {len(failed)} could not be compared; {len(runs.only_a)} only in A, "
              f"{len(runs.only_b)} only in B")  # fmt: skip
    verdict = "within tolerance" if within else "NOT within tolerance"
    lines += ["", totals, verdict]
    text = "\n".join(lines)
    if args.report:
        index = format_index_markdown(a, b, [(r["name"], r["comparison"], r["error"]) for r in rows], runs,
                                      totals=totals, verdict=verdict)  # fmt: skip
        try:
            (Path(args.report) / "index.md").write_text(index)
        except OSError as exc:
            return _report_failed(args, exc)
    if args.json:
        print(json.dumps({
            "a": str(a), "b": str(b), "within_tolerance": within,
            "pairs": [{**r, "comparison": r["comparison"].to_json() if r["comparison"] is not None else None}
                      for r in rows],
            "only_in_a": runs.only_a, "only_in_b": runs.only_b, "clashes": runs.clashes,
        }, indent=2, sort_keys=True))  # fmt: skip
    else:
        print(text)
    for r in failed:
        _err(f"{r['name']}: {r['error']}")
    if failed or runs.clashes:
        return EXIT_BAD_INPUT
    return EXIT_OK if within else EXIT_FAILED


# -- rovlog info -------------------------------------------------------------------------------------------
def cmd_info(args: argparse.Namespace) -> int:
    from recorder.errors import RecorderError
    from recorder.info import format_info, log_info

    status = EXIT_OK
    cache = _hash_cache(args)
    as_array = args.json and len(args.files) > 1  # (several files: one JSON array, every file in it)
    several: list[dict[str, Any]] = []
    for path in args.files:
        if (why := _why_not_a_log_file(path)) is not None:
            _err(f"{Path(path)}: {why}")
            status = EXIT_BAD_INPUT
            several.append({"path": str(path), "error": why})
            continue
        try:
            info = log_info(path, verify=args.verify, hash_cache=cache)
        except RecorderError as exc:
            _err(str(exc))
            status = EXIT_BAD_INPUT
            several.append({"path": str(path), "error": str(exc)})
            continue
        if as_array:
            several.append(info.to_json())
        elif args.json:
            print(json.dumps(info.to_json(), indent=2, sort_keys=True))
        else:
            print(format_info(info))
    if as_array:
        print(json.dumps(several, indent=2, sort_keys=True))
    return status


# -- rovlog recover ----------------------------------------------------------------------------------------
def cmd_recover(args: argparse.Namespace) -> int:
    from recorder.errors import RecorderError
    from recorder.recover import recover
    from recorder.writer import check_writable

    out = Path(args.out)
    if _no_log_file(args.log):
        return EXIT_BAD_INPUT
    if out.exists() and not args.overwrite and not out.samefile(args.log):
        _err(f"{out} exists: give another --out, or --overwrite to replace it")
        return EXIT_BAD_INPUT
    try:
        check_writable(out)
        res = recover(Path(args.log), out, hash_cache=_hash_cache(args))
    except RecorderError as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    for problem in res.problems:
        print(f"rovlog recover: {problem}", file=sys.stderr)
    print(f"recovered {res.messages} messages of {len(res.topics)} topic(s) and {res.attachments} attachment(s) "
          f"from {args.log} -> {out}")  # fmt: skip
    return EXIT_OK


def _add_hash_cache_flags(p: argparse.ArgumentParser, where: str, without: str) -> None:
    """--hash-cache DIR | --no-hash-cache (:func:`_hash_cache_dir`): one cache for every command that reads
    or writes logs whole, so that a replay names a log by its SHA-256 without reading it all again."""
    cache = p.add_mutually_exclusive_group()
    cache.add_argument("--hash-cache", metavar="DIR", help=f"where {where} (default: $ROVLOG_HASH_CACHE, "
                       "else ~/.cache/rovlog/sha256)")  # fmt: skip
    cache.add_argument("--no-hash-cache", action="store_true", help=without)


def _add_capture_flags(p: argparse.ArgumentParser, image_codec: str) -> None:
    """The flags ``record`` and ``run`` share: link, camera, output and metadata."""
    p.add_argument("--link", required=True, help="serial device or pyserial URL (/dev/ttyUSB0, socket://h:p, a pty)")
    p.add_argument("--camera", required=True, help="what cv2.VideoCapture opens: device index, file or URL")
    p.add_argument("--out", required=True, help="output FILE.mcap")
    p.add_argument("--overwrite", action="store_true", help="replace an existing FILE.mcap (never by default)")
    p.add_argument("--truth", help="URL of the simulator's ground-truth stream")
    p.add_argument("--protocol", choices=("pro4", "pro3"), default="pro4")
    p.add_argument("--duration", type=float, help="seconds (default: until SIGINT/SIGTERM, or q in run)")
    p.add_argument("--image-codec", choices=("raw", "png", "jpeg"), default=image_codec)
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    p.add_argument("--calibration", metavar="FILE", help="camera calibration (JSON or OpenCV YAML/XML)")
    p.add_argument("--link-rate", type=float, default=20.0, metavar="HZ", help="idle request/reply rate (default 20)")
    p.add_argument("--operator", help="operator name, stored in the metadata")
    p.add_argument("--site", help="dive site, stored in the metadata")
    p.add_argument("--notes", help="free-text notes, stored in the metadata")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    _add_hash_cache_flags(p, "the SHA-256 of each file written is kept, for its replays",
                          "keep no SHA-256 of the files written")  # fmt: skip


# -- parser ------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rovlog", description="Record, replay and inspect fish-tracking ROV dives.")
    p.add_argument("--version", action="version", version=f"rovlog {software_version()}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("sim", help="run the simulated vehicle, fish and camera")
    s.add_argument("--protocol", choices=("pro4", "pro3"), default="pro4")
    s.add_argument("--seed", type=int, default=0, help="makes the fish's path and the scene repeatable")
    s.add_argument("--http-port", type=int, default=0, help="port for the camera and truth streams (0: any free)")
    s.add_argument("--link-path", help="also make this symlink to the vehicle's pty (like socat's link=)")
    s.add_argument("--duration", type=float, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    s.set_defaults(func=cmd_sim)

    w = sub.add_parser("warm-up", help="compile the pipeline's kernels into their on-disk cache now (once per "
                       "install: otherwise the first run waits about a minute for them)")  # fmt: skip
    w.add_argument("--calibration", metavar="FILE", help="the camera's calibration (default: the nominal PRO camera)")
    w.set_defaults(func=cmd_warm_up)

    r = sub.add_parser("record", help="record a dive into MCAP")
    _add_capture_flags(r, image_codec="raw")
    r.add_argument("--split-size", type=float, metavar="MB", help="start a new file after this many MB")
    r.add_argument("--split-duration", type=float, metavar="S", help="start a new file after this many seconds")
    r.set_defaults(func=cmd_record)

    u = sub.add_parser("run", help="follow the fish: the live closed loop, recorded")
    _add_capture_flags(u, image_codec="jpeg")
    u.add_argument("--config", metavar="FILE", help="TOML with [estimator], [tracker] and [controller] tables")
    u.add_argument("--no-keys", action="store_true", help="do not read operator keys from the terminal")
    _add_rerun_flags(u)
    u.set_defaults(func=cmd_run)

    p_r = sub.add_parser("replay", help="replay logs through the estimator, tracker and controller")
    p_r.add_argument("logs", nargs="+", metavar="LOG", help="logs, or the files of one split series")
    p_r.add_argument("--out", required=True, help="OUT.mcap (one log) or a directory (several logs)")
    p_r.add_argument("--config", metavar="FILE", help="TOML config (default: the one the log was made with)")
    p_r.add_argument("--check", action="store_true", help="fail unless the live outputs are reproduced exactly")
    p_r.add_argument("--start", type=_seconds_in, metavar="S", help="start this many seconds into the log")
    p_r.add_argument("--end", type=_seconds_in, metavar="S", help="stop this many seconds into the log")
    p_r.add_argument("--jobs", type=_positive_int, default=1, metavar="N", help="worker processes for several logs")
    p_r.add_argument("--engine", choices=("local", "ray"), default="local",
                     help="local worker processes (default), or a Ray cluster: the one running, else a local one")  # fmt: skip
    p_r.add_argument("--with-inputs", action="store_true", help="copy the inputs into the output too")
    p_r.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_hash_cache_flags(p_r, "the inputs' SHA-256s are kept between replays",
                          "hash every input whole, keep nothing")  # fmt: skip
    p_r.add_argument("--json", action="store_true", help="print each log's outcome as JSON (for machines)")
    _add_rerun_flags(p_r)
    p_r.set_defaults(func=cmd_replay)

    p_c = sub.add_parser("compare", help="compare two runs' outputs frame by frame")
    p_c.add_argument("a", metavar="A.mcap", help="a run's log, or a directory of them (paired with B's by name)")
    p_c.add_argument("b", metavar="B.mcap", help="a run's log, or a directory of them")
    p_c.add_argument("--truth", action="store_true", help="accuracy of each run against /sim/truth")
    p_c.add_argument("--truth-from", action="append", metavar="LOG", help="a log holding /sim/truth")
    p_c.add_argument("--tolerance", action="append", metavar="FIELD=ABS", help="allowed |difference| (default exact)")
    p_c.add_argument("--ignore", action="append", metavar="FIELD",
                     help="leave a field out (FIELD or TOPIC.FIELD, and all under it), e.g. reason")  # fmt: skip
    p_c.add_argument("--report", metavar="DIR", help="write report.md and PNG plots here (directories: one "
                     "folder per pair, and index.md)")
    p_c.add_argument("--json", action="store_true", help="print JSON")
    p_c.set_defaults(func=cmd_compare)

    v = sub.add_parser("view", help="a log, or two runs side by side, as a Rerun recording")
    v.add_argument("log", metavar="LOG.mcap")
    v.add_argument("other", nargs="?", metavar="OTHER.mcap", help="a second run to overlay")
    v.add_argument("--save", metavar="OUT.rrd", help="write a .rrd file (no display needed)")
    v.add_argument("--spawn", action="store_true", help="spawn a Rerun viewer")
    v.add_argument("--connect", metavar="URL", help="send to a running viewer (gRPC URL)")
    v.add_argument("--start", type=_seconds_in, metavar="S", help="from this many seconds into the log")
    v.add_argument("--end", type=_seconds_in, metavar="S", help="up to this many seconds into the log")
    v.add_argument("--image-hz", type=float, metavar="HZ",
                   help="draw at most this many camera frames a second of log time (a long dive's .rrd stays small)")
    v.add_argument("--jpeg-quality", type=int, metavar="Q", help="draw raw frames as JPEG of this quality (1..100)")
    v.set_defaults(func=cmd_view)

    rc = sub.add_parser("recover", help="rewrite a killed recorder's or a damaged log as a whole, indexed one")
    rc.add_argument("log", metavar="LOG")
    rc.add_argument("--out", required=True, help="the recovered FILE.mcap")
    rc.add_argument("--overwrite", action="store_true", help="replace an existing FILE.mcap")
    _add_hash_cache_flags(rc, "the SHA-256s of the log and the recovered file are kept, for their replays",
                          "keep no SHA-256")  # fmt: skip
    rc.set_defaults(func=cmd_recover)

    i = sub.add_parser("info", help="summarise a log")
    i.add_argument("files", nargs="+", metavar="FILE")
    i.add_argument("--json", action="store_true", help="the file as a JSON object; several files: a JSON array "
                   "of them (one that could not be read as {path, error})")  # fmt: skip
    i.add_argument("--verify", action="store_true",
                   help="read every chunk (decompressed, CRC checked) and count every message, even of a file "
                        "whose summary describes it, and take its SHA-256 afresh")  # fmt: skip
    _add_hash_cache_flags(i, "the SHA-256s of the files read through are kept, for their replays",
                          "keep no SHA-256, show none but one taken now")  # fmt: skip
    i.set_defaults(func=cmd_info)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:  # Ctrl-C (and, for replay, SIGTERM): what was half-done has been cleared away
        _err("interrupted")
        return 130
    except BrokenPipeError:  # (`rovlog info dive.mcap | head`): the reader has gone; nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # (the exit's flush goes nowhere)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
