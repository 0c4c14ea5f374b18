"""Running replays: grouping split series, local worker processes or a Ray cluster.

Each job is a pure function of its input files and the configuration, so the results are identical
whichever engine runs it and however many workers there are. What it takes of the world beyond its files
is given to it: the clock that times each job (``clock``, seconds; none: no timing) and whoever shows the
progress (``progress``, ``finished``: the command line's bar and lines, :mod:`rovlog.progress`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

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


class ReplayProgress(Protocol):
    """What one replay tells whoever shows its progress, as it goes (one worker: in the same process)."""

    def update(self, frames: int, messages: int) -> None:
        """Frames replayed and messages read so far (every 200 messages)."""

    def hashing(self, done: int, upto: int) -> None:
        """The replay waits for an input's SHA-256: bytes hashed so far, and the byte it reads to."""

    def close(self, frames: int) -> None:
        """The replay is over (``frames`` replayed; 0 for a log that could not be read)."""


Clock = Callable[[], float]
"""A monotonic clock in seconds (``time.perf_counter``), given by the caller; each job's ``seconds``."""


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
             with_inputs: bool, check: bool, hash_cache: Path | None, clock: Clock | None,
             progress: Callable[[ReplayJob], ReplayProgress] | None = None, tap: Any = None) -> dict[str, Any]:  # fmt: skip
    t0 = clock() if clock is not None else 0.0

    def seconds() -> float | None:
        return clock() - t0 if clock is not None else None

    bar = progress(job) if progress is not None else None
    try:
        res = replay(job.inputs, job.out, config=config, start_s=start_s, end_s=end_s, with_inputs=with_inputs,
                     check=check, progress=bar.update if bar else None, hashing=bar.hashing if bar else None, tap=tap,
                     hash_cache=None if hash_cache is None else HashCache(hash_cache))  # fmt: skip
    except RecorderError as exc:  # this log is unreadable: said in its summary, the others still replay
        if bar:
            bar.close(0)
        return {"inputs": [str(p) for p in job.inputs], "out": None, "error": str(exc), "seconds": seconds()}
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
        "seconds": seconds(),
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
    progress: Callable[[ReplayJob], ReplayProgress] | None = None,
    finished: Callable[[dict[str, Any]], None] | None = None,
    clock: Clock | None = None,
    tap: Any = None,
    hash_cache: Path | None = None,
) -> list[dict[str, Any]]:
    """Each job's replay, by the chosen engine; the summaries in the jobs' order. ``hash_cache``: the
    directory of the inputs' SHA-256s (:class:`~recorder.digest.HashCache`), shared by the workers, or None
    to hash every input. ``clock``: what times each job (its summary's ``seconds``; None without one).
    Progress, with one worker (or one job): ``progress`` makes each job's :class:`ReplayProgress`; with
    several local workers: ``finished`` sees each job's summary as it is done."""
    args = [(j, config, start_s, end_s, with_inputs, check, hash_cache, clock) for j in jobs]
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
            if finished is not None:  # each log as it is done (the command line: a line with the run's ETA)
                for fut in as_completed(futures):
                    finished(fut.result())
            return [f.result() for f in futures]
        except KeyboardInterrupt:  # stopped: the logs not yet begun are not begun
            pool.shutdown(wait=True, cancel_futures=True)
            raise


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
