"""``rovlog compare A.mcap B.mcap``: two runs' outputs aligned by the camera frame they came from.

Every field of every output message, nested ones by their dotted names: for numbers, how many frames both
have, max |Δ|, RMS Δ and the first frame beyond the tolerance (bearings and headings modulo 360°); for text
and flags, in how many frames they differ; detection mismatches (found in one run, not in the other).
With ``truth``: each run's errors against ``/sim/truth`` (the truth frame rendered last before the camera
frame was received), side by side. A replay's open-loop mark (its ``rovlog.replay`` metadata: from when its
commands differ from the ones the logged vehicle followed) is shown, and drawn on the report's plots.

Both runs are read once, together, in log-time order: an output carries its camera frame's log time, so a
frame's outputs in A and in B meet within moments of each other. Only outputs still waiting for their
counterpart (at most ``JOIN_WINDOW_NS`` of log time), the truth near the current time and the report's
plot lines (at most ``REPORT_POINTS`` points each) are held — not the runs: a long dive compares in the
memory of a short one. A run is one file or a split series; :func:`pair_runs` pairs two directories' runs
by name (``rovlog compare A/ B/``).
"""

from __future__ import annotations

import bisect
import heapq
import json
import math
from array import array
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from recorder import logformat as lf
from recorder.errors import LogFormatError

ANGLE_FIELDS = {"bearing_deg", "heading_deg"}
"""Fields (by their last name: ``bearing_deg``, ``inputs.heading_deg``, ``blob.bearing_deg``) compared
modulo 360°."""
TRUTH_FIELDS = {"range_m": "range_m", "bearing_deg": "bearing_deg", "z_m": "z_m"}
JOIN_WINDOW_NS = lf.REORDER_WINDOW_NS
"""An output with no counterpart in the other run within this much log time has none."""
TRUTH_VALID_NS = 200_000_000
"""A truth frame describes camera frames received up to this long after it was rendered."""
REPORT_POINTS = 4000
"""Plot lines of the report keep every point while there are fewer than this; beyond, between half as
many and as many buckets of consecutive points, each drawn by its lowest and highest point (:class:`Series`)."""
PANELS = (
    ("range", lf.TOPIC_TRACK, "range_m", "range (m)"),
    ("bearing", lf.TOPIC_TRACK, "bearing_deg", "bearing (deg)"),
    ("z", lf.TOPIC_TRACK, "z_m", "Z (m)"),
    ("port", lf.TOPIC_CONTROL, "port", "port thruster (−1…1)"),
    ("starboard", lf.TOPIC_CONTROL, "starboard", "starboard thruster (−1…1)"),
    ("vertical", lf.TOPIC_CONTROL, "vertical", "vertical thruster (−1…1)"),
)
"""The report's plots: file name, topic, field, axis label."""


@dataclass
class FieldStats:
    count: int = 0
    max_abs: float = 0.0
    sum_sq: float = 0.0
    first_divergence: dict[str, Any] | None = None
    only_in_one: int = 0  # a value in one run, null in the other

    @property
    def rms(self) -> float:
        return math.sqrt(self.sum_sq / self.count) if self.count else 0.0

    def to_json(self) -> dict[str, Any]:
        return {"count": self.count, "max_abs_diff": self.max_abs, "rms_diff": self.rms,
                "first_divergence": self.first_divergence, "null_mismatch": self.only_in_one}  # fmt: skip


class Series:
    """One plot line in bounded memory: every point while there are fewer than ``cap``; beyond, consecutive
    points are taken in equal buckets (their size doubling as needed) and each bucket keeps its lowest
    and highest point, so spikes still show. Buckets are stored flat, four doubles each."""

    def __init__(self, cap: int = REPORT_POINTS) -> None:
        self.cap = max(2, cap // 2 * 2)
        self.size = 1  # points per bucket
        self._done = array("d")  # per bucket: x of its minimum, the minimum, x of its maximum, the maximum
        self._cur: list[float] | None = None  # the bucket being filled
        self._n = 0

    @property
    def n_buckets(self) -> int:
        return len(self._done) // 4

    def add(self, x: float, y: float) -> None:
        cur = self._cur
        if cur is None:
            self._cur = cur = [x, y, x, y]
        else:
            if y < cur[1]:
                cur[0], cur[1] = x, y
            if y > cur[3]:
                cur[2], cur[3] = x, y
        self._n += 1
        if self._n < self.size:
            return
        self._done.extend(cur)
        self._cur, self._n = None, 0
        if self.n_buckets >= self.cap:  # merge neighbours: half as many buckets, twice the size
            b, merged = self._done, array("d")
            for i in range(0, len(b), 8):
                # the lower minimum and the higher maximum of the two (the earlier on ties)
                merged.extend(b[i : i + 2] if b[i + 1] <= b[i + 5] else b[i + 4 : i + 6])
                merged.extend(b[i + 2 : i + 4] if b[i + 3] >= b[i + 7] else b[i + 6 : i + 8])
            self._done = merged
            self.size *= 2

    def points(self) -> tuple[list[float], list[float]]:
        """The line's points in order: a bucket's minimum and maximum in the order they occurred."""
        xs: list[float] = []
        ys: list[float] = []
        flat = self._done.tolist() + (self._cur or [])
        for i in range(0, len(flat), 4):
            x_lo, lo, x_hi, hi = flat[i : i + 4]
            pts = [(x_lo, lo)] if (x_lo, lo) == (x_hi, hi) else sorted(((x_lo, lo), (x_hi, hi)))
            for x, y in pts:
                xs.append(x)
                ys.append(y)
        return xs, ys


@dataclass
class ValueStats:
    """A field that is not a number (text, a flag): in how many frames it differs, and the first."""

    count: int = 0
    first: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {"count": self.count, "first_divergence": self.first}


@dataclass
class Comparison:
    a: str
    b: str
    fields: dict[str, dict[str, FieldStats]] = field(default_factory=dict)
    values: dict[str, dict[str, ValueStats]] = field(default_factory=dict)  # the fields that are not numbers
    frames_a: dict[str, int] = field(default_factory=dict)
    frames_b: dict[str, int] = field(default_factory=dict)
    frames_common: dict[str, int] = field(default_factory=dict)
    detection_mismatches: int = 0
    mode_mismatches: int = 0
    truth: dict[str, dict[str, float]] | None = None
    within_tolerance: bool = True
    problems: list[str] = field(default_factory=list)  # what was not readable in either log
    # the open-loop mark of a replay (its metadata rovlog.replay.counterfactual_from_ns), by run "a"/"b":
    # from that log time on, the vehicle in the replayed log did not follow the run's commands
    counterfactual_from_ns: dict[str, int | None] = field(default_factory=lambda: {"a": None, "b": None})
    t0_ns: int | None = None  # the first output's log time (the plots' and the text's time origin)
    # the report's plot lines, by panel name and run ("A", "B"): log time from the first output (s), value
    series: dict[tuple[str, str], Series] = field(default_factory=dict, repr=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "a": self.a,
            "b": self.b,
            "within_tolerance": self.within_tolerance,
            "frames": {t: {"a": self.frames_a.get(t, 0), "b": self.frames_b.get(t, 0),
                           "both": self.frames_common.get(t, 0)} for t in lf.LIVE_OUTPUT_TOPICS},  # fmt: skip
            "detection_mismatches": self.detection_mismatches,
            "mode_mismatches": self.mode_mismatches,
            "fields": {t: {k: v.to_json() for k, v in sorted(fs.items())} for t, fs in sorted(self.fields.items())},
            "value_mismatches": {t: {k: v.to_json() for k, v in sorted(vs.items())}
                                 for t, vs in sorted(self.values.items())},  # fmt: skip
            "truth": self.truth,
            "problems": self.problems,
            "counterfactual_from_ns": self.counterfactual_from_ns,
        }

    def out_of_tolerance(self) -> list[str]:
        """What is not within tolerance, a phrase each (none: it is): frames one run has and the other not,
        the fields that differ beyond tolerance (how many, and the first by log time), a text or flag
        that differs, detection and control-mode mismatches."""
        why = []
        for topic in lf.LIVE_OUTPUT_TOPICS:
            n_a, n_b, both = self.frames_a.get(topic, 0), self.frames_b.get(topic, 0), self.frames_common.get(topic, 0)
            if not n_a == n_b == both:
                why.append(f"{topic} frames A {n_a} B {n_b} both {both}")
        differing = [(st.first_divergence["t_ns"] if st.first_divergence else 1 << 64, f"{topic}.{k}")
                     for topic, fs in self.fields.items() for k, st in fs.items()
                     if st.first_divergence is not None or st.only_in_one]  # fmt: skip
        differing += [(vs.first["t_ns"] if vs.first else 1 << 64, f"{topic}.{k}")
                      for topic, v in self.values.items() for k, vs in v.items()]  # fmt: skip
        if differing:
            why.append(f"{len(differing)} field(s) differ, the first {min(differing)[1]}")
        if self.detection_mismatches:
            why.append(f"{self.detection_mismatches} detection mismatch(es)")
        if self.mode_mismatches:
            why.append(f"{self.mode_mismatches} control mode mismatch(es)")
        return why

    def open_loop_lines(self) -> list[str]:
        """What the open-loop marks mean, one line per run that has one."""
        out = []
        for tag, t_ns in self.counterfactual_from_ns.items():
            if t_ns is None:
                continue
            rel = f" (t = {(t_ns - self.t0_ns) / 1e9:.2f} s)" if self.t0_ns is not None else ""
            out.append(f"open loop: from log time {t_ns} ns{rel} on, {tag.upper()}'s commands differ from the ones "
                       "the vehicle in its log followed: later differences are not a faithful counterfactual")  # fmt: skip
        return out


class TruthCursor:
    """``/sim/truth`` of a log, read as it is needed: :meth:`at` gives the truth of the last frame rendered
    at or before ``t_ns`` (received within ``TRUTH_VALID_NS`` of it), for times that do not go back by more
    than ``window_ns``. Holds the truth logged within about ``window_ns`` of the current time."""

    def __init__(self, messages: Iterable[lf.LogMessage], window_ns: int = lf.REORDER_WINDOW_NS,
                 bad: lf.BadMessages | None = None) -> None:  # fmt: skip
        self._it: Iterator[lf.LogMessage] = iter(messages)
        self.bad = bad if bad is not None else lf.BadMessages("truth")  # unusable truth messages: skipped
        self._next = next(self._it, None)
        self._window = window_ns
        self._times: list[int] = []  # render times, sorted (equal ones in file order)
        self._rows: list[dict[str, Any]] = []
        self.seen = 0

    @classmethod
    def of(cls, path: Path, report: lf.ReadReport | None = None) -> TruthCursor:
        return cls(lf.iter_log(path, topics={lf.TOPIC_TRUTH}, report=report), bad=lf.BadMessages(str(path)))

    def at(self, t_ns: int) -> dict[str, Any] | None:
        # a frame's truth is logged when received, soon after it was rendered: read what was logged up to a
        # window past t_ns, and forget what was rendered a window before it
        while self._next is not None and self._next.log_time <= t_ns + self._window:
            try:
                row = lf.decode_truth(self._next.data)
            except LogFormatError as exc:
                self.bad.add(self._next, str(exc))
            else:
                i = bisect.bisect_right(self._times, row["render_time_ns"])
                self._times.insert(i, row["render_time_ns"])
                self._rows.insert(i, row)
                self.seen += 1
            self._next = next(self._it, None)
        old = bisect.bisect_left(self._times, t_ns - self._window)
        if old:
            del self._times[:old], self._rows[:old]
        i = bisect.bisect_right(self._times, t_ns) - 1
        return self._rows[i] if i >= 0 and t_ns - self._times[i] < TRUTH_VALID_NS else None


class _Accuracy:
    """One run's errors against truth, accumulated output by output."""

    def __init__(self) -> None:
        self.n_view = {lf.TOPIC_OBSERVATION: 0, lf.TOPIC_TRACK: 0}
        self.n_found = dict(self.n_view)
        self.sum_sq = {t: dict.fromkeys(TRUTH_FIELDS, 0.0) for t in self.n_view}

    def add(self, topic: str, row: Mapping[str, Any], truth: Mapping[str, Any] | None) -> None:
        if truth is None or not truth["fish_in_view"]:
            return
        rel = truth["relative"]  # (lf.decode_truth: an object of numbers or nulls)
        if not all(_is_number(rel.get(tk)) for tk in TRUTH_FIELDS.values()):
            return
        self.n_view[topic] += 1
        if not all(_is_number(row.get(k)) for k in TRUTH_FIELDS):  # no estimate (or not a usable one)
            return
        self.n_found[topic] += 1
        sq = self.sum_sq[topic]
        for k, tk in TRUTH_FIELDS.items():
            e = _diff(k, rel[tk], row[k])
            sq[k] += e * e

    def result(self) -> dict[str, float]:
        res: dict[str, float] = {}
        for topic, label in ((lf.TOPIC_OBSERVATION, "observation"), (lf.TOPIC_TRACK, "track")):
            n = self.n_found[topic]
            res[f"{label}_frames_in_view"] = self.n_view[topic]
            res[f"{label}_with_estimate"] = n
            for k in TRUTH_FIELDS:
                res[f"{label}_{k}_rms"] = math.sqrt(self.sum_sq[topic][k] / n) if n else float("nan")
        return res


def _diff(field_name: str, a: float, b: float) -> float:
    d = b - a
    if field_name.rsplit(".", 1)[-1] in ANGLE_FIELDS:
        d = (d + 180.0) % 360.0 - 180.0
    return d


def _leaves(value: dict[str, Any] | list[Any], out: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Every leaf of a decoded message into ``out``: ``cov.4``, ``blob.u_px``, ``inputs.heading_deg`` …"""
    for k, v in value.items() if type(value) is dict else enumerate(value):
        if type(v) is dict or type(v) is list:
            if v:
                _leaves(v, out, f"{prefix}{k}.")
                continue
        out[f"{prefix}{k}" if prefix else k] = v
    return out


_is_number = lf.finite_number
"""A finite number (not a flag): NaN or infinity, which no rovlog output holds, compare as values. (The
format's own test, bound here: it runs per field per frame.)"""


def _names(key: str) -> list[str]:
    """The names a field answers to, most specific first: ``blob.bearing_deg``, ``blob``, ``bearing_deg``."""
    parts = key.split(".")
    names = [".".join(parts[:i]) for i in range(len(parts), 0, -1)]
    return names if len(parts) == 1 else [*names, parts[-1]]


def _ignored(topic: str, key: str, ignore: frozenset[str]) -> bool:
    """``--ignore FIELD``: by its dotted name, what it lies under or its last name; or as ``TOPIC.FIELD``."""
    return any(n in ignore or f"{topic}.{n}" in ignore for n in _names(key))


def _tolerance(tol: Mapping[str, float], topic: str, key: str) -> float:
    """``--tolerance``: for ``TOPIC.FIELD`` or ``FIELD``, the field itself first, then what it lies under
    (``cov=…`` covers ``cov.0`` … ``cov.8``), then its last name (``heading_deg`` covers
    ``inputs.heading_deg``)."""
    for name in _names(key):
        for k in (f"{topic}.{name}", name):
            if k in tol:
                return tol[k]
    return 0.0


def _unmatched(named: Mapping[str, str], seen: Mapping[str, set[str]]) -> list[str]:
    """A line for each ``--tolerance`` or ``--ignore`` name (``named``: name → its flag) that no field of
    the frames compared answers to (by :func:`_names`, or as ``TOPIC.FIELD``): a misspelt name would
    otherwise be ignored without a word."""
    if not named:
        return []
    answered: set[str] = set()
    for topic, keys in seen.items():
        for key in keys:
            for n in _names(key):
                answered.update((n, f"{topic}.{n}"))
    return [f"{flag} {name}: no field of the outputs compared has that name (FIELD, TOPIC.FIELD, or a name "
            "fields lie under such as cov)" for name, flag in named.items() if name not in answered]  # fmt: skip


Run = Path | Sequence[Path]
"""One run's log: a file, or the files of a split series in order."""


def _parts(run: Run) -> list[Path]:
    return [Path(run)] if isinstance(run, (str, Path)) else [Path(p) for p in run]


def run_name(run: Run) -> str:
    parts = _parts(run)
    return str(parts[0]) if len(parts) == 1 else f"{parts[0]} (+{len(parts) - 1} split parts)"


def _messages(parts: list[Path], topics: set[str], reports: list[lf.ReadReport]) -> Iterator[lf.LogMessage]:
    """A run's messages of ``topics``, its parts read one after the other, each with a report in ``reports``."""
    for p in parts:
        reports.append(lf.ReadReport(str(p)))
        yield from lf.iter_log(p, topics=topics, report=reports[-1])


def _outputs(parts: list[Path], side: int, reports: list[lf.ReadReport]) -> Iterator[tuple[int, str, int, int, lf.LogMessage]]:
    for m in lf.in_log_order(_messages(parts, set(lf.LIVE_OUTPUT_TOPICS), reports)):
        yield m.log_time, m.topic, m.sequence, side, m


def _truth_source(runs: list[Run], reports: list[lf.ReadReport]) -> TruthCursor | None:
    """The truth of the first of ``runs`` that has any; the reports of its reading join ``reports``."""
    for run in runs:
        parts = _parts(run)
        if any(lf.TOPIC_TRUTH in lf.log_topics(p) for p in parts):
            return TruthCursor(_messages(parts, {lf.TOPIC_TRUTH}, reports), bad=lf.BadMessages(run_name(run)))
    return None


def compare(
    a: Run,
    b: Run,
    tolerances: Mapping[str, float] | None = None,
    truth_from: list[Run] | None = None,
    report_points: int = REPORT_POINTS,
    ignore_fields: Iterable[str] | None = None,
) -> Comparison:
    """The two runs' outputs compared frame by frame (module docstring), every field of every message:
    numbers (nested ones by their dotted names, ``cov.4``) against ``tolerances`` (default exact), text and
    flags for equality. ``ignore_fields``: fields left out (``FIELD`` or ``TOPIC.FIELD``, and all under it).
    ``truth_from``: logs to take ``/sim/truth`` from (the first that has it); ``report_points``: the most
    points kept per plot line. A run (``a``, ``b``, each of ``truth_from``) is one file or the files of a
    split series, in order."""
    tol = dict(tolerances or {})
    ignore_given = list(dict.fromkeys(ignore_fields or ()))  # (in the order given, each once)
    ignore = frozenset(ignore_given)
    cmp = Comparison(run_name(a), run_name(b))
    for topic in lf.LIVE_OUTPUT_TOPICS:
        cmp.frames_a[topic] = cmp.frames_b[topic] = cmp.frames_common[topic] = 0
        cmp.fields[topic] = {}
        cmp.values[topic] = {}
    counts = (cmp.frames_a, cmp.frames_b)
    waiting: tuple[dict[tuple[str, int], tuple[int, dict[str, Any], bytes]], ...] = ({}, {})  # (t, body, data)
    side_reports: tuple[list[lf.ReadReport], list[lf.ReadReport]] = ([], [])  # (filled as the parts are read)
    bad = (lf.BadMessages(cmp.a), lf.BadMessages(cmp.b))
    truth_reports: list[lf.ReadReport] = []
    truth = _truth_source(truth_from or [], truth_reports)
    accuracy = (_Accuracy(), _Accuracy())
    panels: dict[str, list[tuple[str, str]]] = {}  # topic → (field, panel name)
    for name, topic, key, _ in PANELS:
        panels.setdefault(topic, []).append((key, name))
    t0: int | None = None
    # (in the order given: ``ignore`` is a set, whose order changes with the interpreter's string hashing)
    named = {**{n: "--tolerance" for n in tol}, **{n: "--ignore" for n in ignore_given}}
    seen: dict[str, set[str]] = {t: set() for t in lf.LIVE_OUTPUT_TOPICS}

    def pair(topic: str, seq: int, t_ns: int, x: dict[str, Any], y: dict[str, Any]) -> None:
        cmp.frames_common[topic] += 1
        if topic == lf.TOPIC_OBSERVATION and bool(x.get("found")) != bool(y.get("found")):
            cmp.detection_mismatches += 1
        if topic == lf.TOPIC_CONTROL and x.get("mode") != y.get("mode"):
            cmp.mode_mismatches += 1
        stats, others = cmp.fields[topic], cmp.values[topic]
        xa = _leaves(x, {})
        if named:  # (the fields there are, for the names --tolerance and --ignore gave: checked at the end)
            seen[topic].update(xa)
        if y is x:  # the same bytes in both runs (the usual case in a regression gate): count, nothing differs
            for k, v in xa.items():
                if _is_number(v) and not (ignore and _ignored(topic, k, ignore)):
                    (stats.get(k) or stats.setdefault(k, FieldStats())).count += 1
            return
        ya = _leaves(y, {})
        if named:
            seen[topic].update(ya)
        for k in sorted(xa.keys() | ya.keys()):
            va, vb = xa.get(k), ya.get(k)
            if (ignore and _ignored(topic, k, ignore)) or (va is None and vb is None):
                continue
            if _is_number(va) and _is_number(vb):
                st = stats.get(k) or stats.setdefault(k, FieldStats())
                d = _diff(k, float(va), float(vb))
                st.count += 1
                if d:
                    st.max_abs = max(st.max_abs, abs(d))
                    st.sum_sq += d * d
                    if st.first_divergence is None and abs(d) > _tolerance(tol, topic, k):
                        st.first_divergence = {"frame_seq": seq, "t_ns": t_ns, "a": va, "b": vb}
            elif (va is None or vb is None) and (_is_number(va) or _is_number(vb)):
                stats.setdefault(k, FieldStats()).only_in_one += 1  # a number in one run, null in the other
            elif va != vb or type(va) is not type(vb):  # text, flags, a number against text …
                vs = others.setdefault(k, ValueStats())
                vs.count += 1
                if vs.first is None:
                    vs.first = {"frame_seq": seq, "t_ns": t_ns, "a": va, "b": vb}

    # by (log time, topic, sequence), A first on ties
    merged = heapq.merge(_outputs(_parts(a), 0, side_reports[0]), _outputs(_parts(b), 1, side_reports[1]))
    for t_ns, topic, seq, side, m in merged:
        try:
            body = lf.json_object(topic, m.data)
        except LogFormatError as exc:  # not compared: as if the run had no output there (and said so)
            bad[side].add(m, str(exc))
            continue
        if t0 is None:
            t0 = t_ns
        counts[side][topic] += 1
        if truth is not None and topic != lf.TOPIC_CONTROL:
            accuracy[side].add(topic, body, truth.at(t_ns))
        for key, name in panels.get(topic, ()):
            v = body.get(key)
            if _is_number(v):
                cmp.series.setdefault((name, "AB"[side]), Series(report_points)).add((t_ns - t0) / 1e9, float(v))
        match = waiting[1 - side].pop((topic, seq), None)
        if match is None:
            waiting[side][(topic, seq)] = (t_ns, body, m.data)
        else:
            t_a = match[0] if side == 1 else t_ns
            x, y = (match[1], body) if side == 1 else (body, match[1])
            pair(topic, seq, t_a, x, x if match[2] == m.data else y)  # identical bytes: one body for both
        for w in waiting:  # no counterpart within the window: none (counted in its run's frames only)
            while w:
                k = next(iter(w))
                if w[k][0] >= t_ns - JOIN_WINDOW_NS:
                    break
                del w[k]
    cmp.within_tolerance = not cmp.out_of_tolerance()
    unmatched = _unmatched(named, seen)
    if truth is not None and truth.seen:
        cmp.truth = {"a": accuracy[0].result(), "b": accuracy[1].result()}
    # what could not be read (a truncated or damaged log): compared as far as it goes, and said so
    every = (*side_reports[0], *side_reports[1], *truth_reports)
    cmp.problems = list(dict.fromkeys(p for r in every for p in r.problems))
    for bm in (*bad, *((truth.bad,) if truth is not None else ())):
        cmp.problems.extend(bm.problems())
    cmp.problems.extend(unmatched)
    cmp.t0_ns = t0
    for tag, reps in (("a", side_reports[0]), ("b", side_reports[1])):
        marks = [m for rep in reps if (m := rep.metadata.get("rovlog.replay", {}).get("counterfactual_from_ns"))]
        cmp.counterfactual_from_ns[tag] = int(marks[0]) if marks and str(marks[0]).isdigit() else None
    return cmp


@dataclass
class RunPairs:
    """Two directories' runs paired by name (:func:`pair_runs`)."""

    pairs: list[tuple[str, list[Path], list[Path]]]  # name, A's run, B's run
    only_a: list[str]
    only_b: list[str]
    clashes: list[str]  # names two runs of one directory both answer to: not compared


def run_key(run: list[Path]) -> str:
    """The name a run pairs by: its (first) file's, without ``.mcap`` and a ``.replay`` that replay adds."""
    stem = run[0].name.removesuffix(".mcap")
    return stem.removesuffix(".replay")


def pair_runs(a_dir: Path, b_dir: Path) -> RunPairs:
    """The runs (``*.mcap``; a split series ``stem_000.mcap`` … is one run) of two directories paired by
    name (:func:`run_key`): ``dive.mcap`` with ``dive.mcap`` or ``dive.replay.mcap`` (what ``rovlog replay
    dives/*.mcap --out replayed/`` writes), so a directory of logs compares with its replays, or the
    replays of one version of the code with another's. ``ValueError`` for a split series with a gap."""
    from replay.jobs import group_inputs  # (the split series' naming, which replay reads too)

    keyed: list[dict[str, list[list[Path]]]] = [{}, {}]
    for side, d in enumerate((a_dir, b_dir)):
        for run in group_inputs(sorted(Path(d).glob("*.mcap"))):
            keyed[side].setdefault(run_key(run), []).append(run)
    ka, kb = keyed
    clashes = sorted(k for k in ka.keys() | kb.keys() if len(ka.get(k, ())) > 1 or len(kb.get(k, ())) > 1)
    pairs = [(k, ka[k][0], kb[k][0]) for k in sorted(ka.keys() & kb.keys()) if k not in clashes]
    return RunPairs(pairs, sorted(ka.keys() - kb.keys() - set(clashes)), sorted(kb.keys() - ka.keys() - set(clashes)),
                    clashes)  # fmt: skip


def summary_line(c: Comparison) -> str:
    """One line for a comparison: within tolerance, or what is not."""
    if c.within_tolerance:
        return f"within tolerance ({c.frames_common.get(lf.TOPIC_TRACK, 0)} frames)"
    return "NOT within tolerance: " + "; ".join(c.out_of_tolerance())


def _differences(
    j: dict[str, Any],
) -> tuple[list[tuple[str, dict[str, Any]]], int, list[tuple[str, dict[str, Any]]]]:
    """Of a comparison's JSON (:meth:`Comparison.to_json`): the numeric fields that differ anywhere, as
    (``topic.field``, their statistics) in topic and field order; how many numeric fields are identical
    throughout; and the fields that are not numbers and differ, the same way."""
    differ = [(f"{t}.{k}", st) for t, fs in j["fields"].items() for k, st in fs.items()
              if st["max_abs_diff"] != 0.0 or st["null_mismatch"]]  # fmt: skip
    values = [(f"{t}.{k}", v) for t, vs in j["value_mismatches"].items() for k, v in vs.items()]
    return differ, sum(len(fs) for fs in j["fields"].values()) - len(differ), values


TRACK_RMS = (("range", "track_range_m_rms", "m"), ("bearing", "track_bearing_deg_rms", "deg"), ("Z", "track_z_m_rms", "m"))
"""The track's RMS errors against truth that a line per pair of runs shows: name, key of ``truth``, unit."""


def _first_divergence_text(st: dict[str, Any], show: Callable[[Any], str], arrow: str, none: str) -> str:
    """A numeric field's first divergence (``frame N: A's value → B's``, each value by ``show``; ``none``
    when there is none) and the frames where one run has a value and the other null."""
    fd = st["first_divergence"]
    text = f"frame {fd['frame_seq']}: {show(fd['a'])} {arrow} {show(fd['b'])}" if fd else none
    if st["null_mismatch"]:
        text += f" ({st['null_mismatch']} frames null in one run)"
    return text


def format_comparison(c: Comparison) -> str:
    j = c.to_json()
    lines = [f"A: {c.a}", f"B: {c.b}", ""]
    for t, n in j["frames"].items():
        lines.append(f"{t:<20} frames A {n['a']:>6}  B {n['b']:>6}  both {n['both']:>6}")
    lines.append(f"detection mismatches: {c.detection_mismatches}; control mode mismatches: {c.mode_mismatches}")
    lines += c.open_loop_lines()
    lines.append("")
    # the numeric fields that differ anywhere (--json lists them all)
    differ, same, differing = _differences(j)
    lines.append(f"{'topic.field':<42} {'count':>6} {'max|d|':>12} {'rms d':>12}  first divergence")
    for name, s in differ:
        fds = _first_divergence_text(s, str, "->", "-")
        lines.append(f"{name:<42} {s['count']:>6} {s['max_abs_diff']:>12.6g} {s['rms_diff']:>12.6g}  {fds}")
    lines.append(f"({same} numeric fields identical in every frame both runs have)")
    if differing:
        lines.append("")
        lines.append(f"{'fields that are not numbers':<42} {'differ':>6}  first divergence")
        for name, v in differing:
            fd = v["first_divergence"]
            lines.append(f"{name:<42} {v['count']:>6}  frame {fd['frame_seq']}: {fd['a']!r} -> {fd['b']!r}")
    if c.truth:
        lines.append("")
        lines.append(f"{'accuracy against /sim/truth':<36} {'A':>10} {'B':>10}")
        for k in c.truth["a"]:
            lines.append(f"{k:<36} {c.truth['a'][k]:>10.4g} {c.truth['b'][k]:>10.4g}")
    lines.append("")
    lines.append("within tolerance" if c.within_tolerance else "NOT within tolerance")
    return "\n".join(lines)


def write_report(c: Comparison, report_dir: Path) -> list[Path]:
    """Markdown summary plus PNG plots of range, bearing, Z and the three commands over time (the lines
    :func:`compare` kept: :class:`Series`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    report_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, topic, key, label in PANELS:
        fig, ax = plt.subplots(figsize=(10, 3))
        colours = {}
        for tag, path in (("A", c.a), ("B", c.b)):
            s = c.series.get((name, tag))
            xs, ys = s.points() if s is not None else ([], [])
            (line,) = ax.plot(xs, ys, label=f"{tag}: {Path(path).name}", linewidth=1.0)
            colours[tag] = line.get_color()
        for tag, t_ns in c.counterfactual_from_ns.items():
            if t_ns is not None and c.t0_ns is not None:  # where the run's replay stops being a counterfactual
                ax.axvline((t_ns - c.t0_ns) / 1e9, color=colours[tag.upper()], linestyle="--", linewidth=1.0,
                           alpha=0.7, label=f"{tag.upper()} open loop from here")  # fmt: skip
        ax.set_title(f"{topic} {key}", fontsize=9, loc="left")
        ax.set_xlabel("log time from the first output (s)")
        ax.set_ylabel(label)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)  # (beside, not over, the lines)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = report_dir / f"{name}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    md = report_dir / "report.md"
    md.write_text(format_markdown(c, [p.name for p in written]))
    written.append(md)
    return written


def _md_cell(v: Any) -> str:
    """A value as a Markdown table cell: its text, a ``|`` escaped, a line break as a space."""
    text = v if isinstance(v, str) else repr(v) if isinstance(v, float) else json.dumps(v)
    return text.replace("|", "\\|").replace("\n", " ")


def format_markdown(c: Comparison, plots: list[str]) -> str:
    """``--report``'s ``report.md``: the verdict, the runs, then :func:`format_comparison`'s sections as
    Markdown tables (frames, the numeric fields that differ, those that are not numbers, accuracy against
    truth), what could not be read, and the ``plots`` (file names beside it)."""
    j = c.to_json()
    out = [f"# rovlog compare: {Path(c.a).name} and {Path(c.b).name}", ""]
    out += [f"**{summary_line(c)}**", "", f"- A: `{c.a}`", f"- B: `{c.b}`", ""]
    out += ["## Frames", "", "| topic | A | B | both |", "|---|---:|---:|---:|"]
    out += [f"| `{t}` | {n['a']} | {n['b']} | {n['both']} |" for t, n in j["frames"].items()]
    out += ["", f"Detection mismatches: {c.detection_mismatches}; control mode mismatches: {c.mode_mismatches}.", ""]
    out += [f"- {line}" for line in c.open_loop_lines()] + ([""] if c.open_loop_lines() else [])
    differ, same, differing = _differences(j)
    rows = []
    for name, st in differ:
        first = _first_divergence_text(st, _md_cell, "→", "–")
        rows.append(f"| `{name}` | {st['count']} | {st['max_abs_diff']:.6g} | {st['rms_diff']:.6g} | {first} |")
    out += ["## Numeric fields that differ", ""]
    if rows:
        out += ["| field | frames | max abs diff | RMS diff | first divergence |", "|---|---:|---:|---:|---|", *rows, ""]
    out += [f"{same} numeric fields identical in every frame both runs have.", ""]
    if differing:
        out += ["## Fields that are not numbers", "", "| field | frames that differ | first divergence |", "|---|---:|---|"]
        for name, v in differing:
            fd = v["first_divergence"]
            out.append(f"| `{name}` | {v['count']} | frame {fd['frame_seq']}: {_md_cell(fd['a'])} → {_md_cell(fd['b'])} |")
        out.append("")
    if c.truth:
        out += ["## Accuracy against /sim/truth", "", "| | A | B |", "|---|---:|---:|"]
        out += [f"| {k} | {c.truth['a'][k]:.4g} | {c.truth['b'][k]:.4g} |" for k in c.truth["a"]]
        out.append("")
    if c.problems:
        out += ["## Not read", "", *(f"- {_md_cell(p)}" for p in c.problems), ""]
    if plots:
        out += ["## Over time", "", *(f"![{Path(name).stem}]({name})" for name in plots), ""]
    return "\n".join(out)


def format_index_markdown(
    a: Path, b: Path, rows: list[tuple[str, Comparison | None, str | None]], runs: RunPairs, totals: str, verdict: str
) -> str:
    """``--report``'s ``index.md`` for two directories: the verdict, then a table row per pair of runs
    (``rows``: name, its comparison or the error that kept it from one), each linked to its own
    ``report.md``, with the track's RMS errors against truth where there are any; the runs only in one
    directory or not compared; and ``totals``, the text output's count line."""
    out = [f"# rovlog compare: {a} and {b}", "", f"**{verdict}**", "", f"- A: `{a}`", f"- B: `{b}`", ""]
    with_truth = any(c is not None and c.truth for _, c, _ in rows)
    truth_head = "".join(f" track {what} RMS A / B ({unit}) |" for what, _, unit in TRACK_RMS)
    out += ["| run | result |" + (truth_head if with_truth else ""), "|---|---|" + ("---:|" * len(TRACK_RMS) if with_truth else "")]
    for name, c, error in rows:
        if c is None:
            out.append(f"| {_md_cell(name)} | could not be compared: {_md_cell(error or '')} |" + (" |" * len(TRACK_RMS) if with_truth else ""))
            continue
        row = f"| [{_md_cell(name)}]({name}/report.md) | {_md_cell(summary_line(c))} |"
        if with_truth:
            ta, tb = (c.truth or {}).get("a", {}), (c.truth or {}).get("b", {})
            row += "".join(f" {ta[k]:.4g} / {tb[k]:.4g} |" if k in ta and k in tb else " |" for _, k, _ in TRACK_RMS)
        out.append(row)
    out.append("")
    for label, names in (("Only in A", runs.only_a), ("Only in B", runs.only_b),
                         ("Two runs of one directory by the same name, not compared", runs.clashes)):  # fmt: skip
        if names:
            out += [f"{label}: " + ", ".join(f"`{n}`" for n in names), ""]
    out += [totals, ""]
    return "\n".join(out)
