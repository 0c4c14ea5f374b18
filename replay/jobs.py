"""Running replays: grouping split series, local worker processes or a Ray cluster, progress.

Each job is a pure function of its input files and the configuration, so the results are identical
whichever engine runs it and however many workers there are.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from processing.config import RovlogConfig
from recorder import logformat as lf
from recorder.digest import HashCache
from recorder.errors import RecorderError
from recorder.writer import SPLIT_PART
from replay.engine import replay


@dataclass(frozen=True)
class ReplayJob:
    inputs: list[Path]
    out: Path


def group_inputs(paths: list[Path]) -> list[list[Path]]:
    """Files of one split series (``stem_000.mcap``, ``stem_001.mcap`` …, consecutive) form one group;
    every other file is a group of its own. Order within a series is by index. ``ValueError`` for a file
    given twice, or a series with a part missing."""
    groups: dict[str, list[tuple[int, Path]]] = {}
    order: list[str] = []
    given: dict[Path, Path] = {}
    for p in paths:
        same = given.setdefault(p.resolve(), p)
        if same is not p:
            raise ValueError(f"{p}: given twice" + (f" (as {same} too)" if str(same) != str(p) else ""))
        m = SPLIT_PART.match(p.name)
        key = str(p.parent / m["stem"]) if m else str(p)
        if key not in groups:
            groups[key] = []
            order.append(key)
        groups[key].append((int(m["index"]) if m else 0, p))
    out = []
    for key in order:
        members = sorted(groups[key])
        indexes = [i for i, _ in members]
        if len(members) > 1 and indexes != list(range(indexes[0], indexes[0] + len(members))):
            raise ValueError(f"split series {key}_NNN.mcap is not consecutive: {indexes}")
        out.append([p for _, p in members])
    return out


def submission_order(jobs: list[ReplayJob]) -> list[int]:
    """The order in which to hand the jobs to workers: the largest inputs first (bytes on disk, a stand-in
    for their frames), ties in the given order. With logs of mixed lengths, a long one begun last would
    keep one worker busy after the others are done; begun first, the short ones fill in beside it. (A
    file that cannot be looked at counts 0 bytes: its job says why.)"""

    def size(job: ReplayJob) -> int:
        total = 0
        for p in job.inputs:
            try:
                total += p.stat().st_size
            except OSError:  # (counted 0: the job itself says what is wrong with it)
                continue
        return total

    sizes = [size(j) for j in jobs]
    return sorted(range(len(jobs)), key=lambda i: -sizes[i])


def _run_one(job: ReplayJob, config: RovlogConfig | None, start_s: float | None, end_s: float | None,
             with_inputs: bool, check: bool, hash_cache: Path | None, progress: bool = False,
             tap: Any = None) -> dict[str, Any]:  # fmt: skip
    t0 = time.perf_counter()
    bar = _ProgressBar(job.inputs[0].name, frame_count(job.inputs, start_s, end_s)) if progress else None
    try:
        res = replay(job.inputs, job.out, config=config, start_s=start_s, end_s=end_s, with_inputs=with_inputs,
                     check=check, progress=bar.update if bar else None, hashing=bar.hashing if bar else None, tap=tap,
                     hash_cache=None if hash_cache is None else HashCache(hash_cache))  # fmt: skip
    except RecorderError as exc:  # this log is unreadable: said in its summary, the others still replay
        if bar:
            bar.close(0)
        return {"inputs": [str(p) for p in job.inputs], "out": None, "error": str(exc),
                "seconds": time.perf_counter() - t0}  # fmt: skip
    if bar:
        bar.close(res.frames)
    div = res.divergence if check and res.had_live_outputs else None
    return {
        "inputs": [str(p) for p in job.inputs],
        "out": str(job.out),
        "frames": res.frames,
        "skipped_frames": res.skipped_frames,
        "outputs": res.outputs,
        "config_sha256": res.config_sha256,
        "counterfactual_from_ns": res.counterfactual_from_ns,
        "had_live_outputs": res.had_live_outputs,
        "logged_by": res.logged_by,
        "config_from_log": res.config_from_log,
        "divergence": None if div is None else div.describe(),
        "first_divergence": None if div is None else dataclasses.asdict(div),
        "problems": res.problems,
        "error": None,
        "seconds": time.perf_counter() - t0,
    }


def _run_tuple(args: tuple[Any, ...]) -> dict[str, Any]:
    return _run_one(*args)


def run_jobs(
    jobs: list[ReplayJob],
    *,
    config: RovlogConfig | None,
    start_s: float | None = None,
    end_s: float | None = None,
    with_inputs: bool = False,
    check: bool = False,
    workers: int = 1,
    engine: str = "local",
    progress: bool = False,
    tap: Any = None,
    hash_cache: Path | None = None,
) -> list[dict[str, Any]]:
    """Each job's replay, by the chosen engine; ``hash_cache``: the directory of the inputs' SHA-256s
    (:class:`~recorder.digest.HashCache`), shared by the workers, or None to hash every input."""
    args = [(j, config, start_s, end_s, with_inputs, check, hash_cache) for j in jobs]
    if engine == "ray":
        return _run_ray(args, submission_order(jobs))
    if engine != "local":
        raise ValueError(f"unknown engine {engine!r} (local or ray)")
    if tap is not None and (len(jobs) > 1 or engine != "local"):
        raise ValueError("--rerun streams one replay at a time: give one log (or one split series), local engine")
    if workers <= 1 or len(jobs) == 1:
        return [_run_one(*a, progress=progress, tap=tap) for a in args]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        submitted = {i: pool.submit(_run_tuple, args[i]) for i in submission_order(jobs)}
        futures = [submitted[i] for i in range(len(args))]  # (the results in the jobs' order)
        try:
            if progress:  # one line per log as it finishes, with the whole run's ETA (on a terminal)
                done = _JobsProgress(len(futures))
                for fut in as_completed(futures):
                    done.finished(fut.result())
            return [f.result() for f in futures]
        except KeyboardInterrupt:  # stopped: the logs not yet begun are not begun
            pool.shutdown(wait=True, cancel_futures=True)
            raise


class _JobsProgress:
    """``[k/N] log: frames in s; ETA`` on stderr as each of N logs finishes (several workers)."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.done = 0
        self.t0 = time.perf_counter()

    def finished(self, summary: dict[str, Any]) -> None:
        self.done += 1
        dt = time.perf_counter() - self.t0
        eta = dt / self.done * (self.total - self.done)  # (the workers' pace, as the logs so far finished)
        name = Path(summary["inputs"][0]).name
        what = "unreadable" if summary["error"] else f"{summary['frames']} frames"
        print(f"[{self.done}/{self.total}] {name}: {what} in {summary['seconds']:.1f} s; ETA {eta:.0f} s",
              file=sys.stderr, flush=True)  # fmt: skip


def _run_ray(args: list[tuple[Any, ...]], order: list[int]) -> list[dict[str, Any]]:
    """Each job's replay as a Ray task, handed out in ``order``; the results in the jobs' order."""
    try:
        import ray  # type: ignore[import-not-found]
    except ImportError:
        raise ValueError("--engine ray needs Ray: pip install 'rovlog[ray]'") from None
    if not ray.is_initialized():
        try:
            ray.init(address="auto")  # join an existing cluster
        except ConnectionError:
            ray.init(include_dashboard=False)  # or start a local one
    remote = ray.remote(_run_tuple)
    submitted = {i: remote.remote(args[i]) for i in order}
    return list(ray.get([submitted[i] for i in range(len(args))]))


def frame_count(paths: list[Path], start_s: float | None = None, end_s: float | None = None) -> int | None:
    """Camera frames in the logs, from their summaries (None when a file has none, e.g. truncated); with
    ``start_s`` or ``end_s`` (from the first message, as replay counts), those expected between them at each
    file's mean frame rate."""
    spans: list[tuple[int, int, int]] = []  # first and last log time, frames
    for p in paths:
        summary = lf.summary_of(p)
        if summary is None or summary.statistics is None:
            return None
        st = summary.statistics
        ids = [c.id for c in summary.channels.values() if c.topic == lf.TOPIC_IMAGE]
        spans.append((st.message_start_time, st.message_end_time, sum(st.channel_message_counts.get(i, 0) for i in ids)))
    if not spans or (start_s is None and end_s is None):
        return sum(n for _, _, n in spans)
    t0 = spans[0][0]
    lo = t0 + (start_s or 0.0) * 1e9
    hi = t0 + end_s * 1e9 if end_s is not None else float("inf")
    total = 0.0
    for a, b, n in spans:
        total += n * (max(0.0, min(b, hi) - max(a, lo)) / (b - a) if b > a else float(lo <= a <= hi))
    return round(total)


class _ProgressBar:
    """A one-line progress bar with the replay speed; only on a terminal. While the replay waits for the
    input's SHA-256 (the bytes before --start, the rest after --end, when the hash cache does not have
    it), the line says so, with how far it is; that time is not counted in the frame rate."""

    HASHING_SHOWN_FROM = 8 << 20
    """Bytes left to hash from which the wait is shown (a smaller one passes before it could be read)."""
    HASHING_EVERY_S = 0.2

    def __init__(self, name: str, total: int | None) -> None:
        self.name = name
        self.total = total
        self.started = self.t0 = time.perf_counter()  # (t0: the frame rate's, which leaves the waits out)
        self._wait_since: float | None = None  # a wait for the hash: when it began, was last said, last seen
        self._wait_said: float | None = None
        self._wait_seen = 0.0

    def hashing(self, done: int, upto: int) -> None:
        now = time.perf_counter()
        if self._wait_since is None:
            self._wait_since, self._wait_said = now, None
        self._wait_seen = now
        if self._wait_said is None and upto - done < self.HASHING_SHOWN_FROM and now - self._wait_since < self.HASHING_EVERY_S:
            return  # (a short wait: over before it could be read)
        if self._wait_said is None or done >= upto or now - self._wait_said >= self.HASHING_EVERY_S:
            print(f"\r{self.name}: taking its SHA-256 (not in the hash cache): {done / 2**20:,.0f} of {upto / 2**20:,.0f} "
                  "MiB" + " " * 20, end="", file=sys.stderr, flush=True)  # fmt: skip
            self._wait_said = now

    def update(self, frames: int, messages: int) -> None:
        if self._wait_since is not None:  # (a wait for the hash ended: not counted in the frame rate)
            self.t0 += self._wait_seen - self._wait_since
            self._wait_since = None
        dt = time.perf_counter() - self.t0
        rate = frames / dt if dt > 0 else 0.0
        if self.total and rate > 0:
            done = min(1.0, frames / self.total)
            bar = "#" * int(30 * done) + "-" * (30 - int(30 * done))
            eta = (self.total - frames) / rate
            text = f"[{bar}] {100 * done:5.1f} % {frames}/{self.total} frames, {rate:6.1f}/s, ETA {eta:5.0f} s"
        else:
            text = f"{frames} frames, {messages} messages, {rate:6.1f} frames/s"
        print(f"\r{self.name}: {text}", end="", file=sys.stderr, flush=True)

    def close(self, frames: int) -> None:
        print(f"\r{self.name}: {frames} frames in {time.perf_counter() - self.started:.1f} s" + " " * 20, file=sys.stderr)


