"""compare's bounded parts: the report's plot lines and the truth read alongside the outputs."""

from __future__ import annotations

import bisect
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from recorder import logformat as lf
from replay.compare import TRUTH_VALID_NS, Series, TruthCursor


def test_a_short_line_keeps_every_point() -> None:
    s = Series(cap=100)
    pts = [(0.05 * i, float((7 * i) % 11)) for i in range(99)]
    for x, y in pts:
        s.add(x, y)
    xs, ys = s.points()
    assert list(zip(xs, ys, strict=True)) == pts


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=5000), st.integers(2, 64))
def test_a_long_line_is_bounded_and_keeps_its_extremes(ys: list[float], cap: int) -> None:
    s = Series(cap=cap)
    for i, y in enumerate(ys):
        s.add(float(i), y)
    xs, out = s.points()
    assert s.n_buckets < max(2, cap // 2 * 2) and len(out) <= 2 * (s.n_buckets + 1)
    assert min(out) == min(ys) and max(out) == max(ys)  # a spike anywhere still shows
    assert xs == sorted(xs)  # in the order they occurred
    assert all(ys[int(x)] == y for x, y in zip(xs, out, strict=True))  # real points, at their own times


def _truth_at_reference(rows: list[dict[str, Any]], t_ns: int) -> dict[str, Any] | None:
    """The definition: all of the truth sorted by render time, the last rendered at or before t_ns."""
    rows = sorted(rows, key=lambda r: r["render_time_ns"])
    times = [r["render_time_ns"] for r in rows]
    i = bisect.bisect_right(times, t_ns) - 1
    return rows[i] if i >= 0 and t_ns - times[i] < TRUTH_VALID_NS else None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 120_000_000), st.integers(0, 400_000_000)), max_size=300),
       st.lists(st.integers(0, 80_000_000), max_size=200))  # fmt: skip
def test_truth_read_alongside_is_the_truth_of_the_whole_log(
    frames: list[tuple[int, int]], gaps: list[int]
) -> None:
    # truth frames rendered every ~50 ms (with jitter), each logged when received (up to 0.4 s later)
    rows, msgs = [], []
    for k, (jitter, delay) in enumerate(frames):
        render = k * 50_000_000 + jitter
        rows.append({"frame_seq": k, "render_time_ns": render})
        msgs.append((render + delay, k))
    msgs.sort()
    log = [lf.LogMessage(lf.TOPIC_TRUTH, "", "json", t, t, k, lf.canonical_json(rows[k])) for t, k in msgs]
    cursor = TruthCursor(log)
    t = 0
    for g in gaps:  # the outputs' times, never going back
        t += g
        assert cursor.at(t) == _truth_at_reference(rows, t)
