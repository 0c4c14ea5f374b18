"""compare's bounded parts: the report's plot lines and the truth read alongside the outputs; the report's
Markdown summary."""

from __future__ import annotations

import bisect
import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from recorder import logformat as lf
from recorder.writer import LogWriter, WriterConfig
from replay.compare import (
    TRUTH_VALID_NS,
    Comparison,
    FieldStats,
    Series,
    TruthCursor,
    ValueStats,
    compare,
    format_markdown,
)

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "dive-seed21.mcap"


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
        rows.append({"frame_seq": k, "render_time_ns": render, "fish_in_view": False, "relative": {}})
        msgs.append((render + delay, k))
    msgs.sort()
    log = [lf.LogMessage(lf.TOPIC_TRUTH, "", "json", t, t, k, lf.canonical_json(rows[k])) for t, k in msgs]
    cursor = TruthCursor(log)
    t = 0
    for g in gaps:  # the outputs' times, never going back
        t += g
        assert cursor.at(t) == _truth_at_reference(rows, t)


def _outputs_log(path: Path, edit: Callable[[int, str, dict[str, Any]], None] | None = None) -> None:
    """The golden dive's live outputs, rewritten to ``path``; ``edit(frame, topic, body)`` may change them."""
    w = LogWriter(path, dict(lf.JSON_OUTPUT_TOPICS), metadata={"log_format_version": "1"}, monotonic_ns=lambda: 0,
                  config=WriterConfig(flush_interval_s=float("inf")))  # fmt: skip
    for m in lf.iter_log(GOLDEN, topics=set(lf.LIVE_OUTPUT_TOPICS)):
        body = copy.deepcopy(json.loads(m.data))
        if edit is not None:
            edit(m.sequence, m.topic, body)
        w.write(m.topic, m.log_time, m.publish_time, m.sequence, lf.JSON_OUTPUT_TOPICS[m.topic].encode(body))
    w.close()


def _found_frame() -> int:
    for m in lf.iter_log(GOLDEN, topics={lf.TOPIC_OBSERVATION}):
        if json.loads(m.data)["found"]:
            return m.sequence
    raise AssertionError("the golden dive has a detection")


def test_every_field_is_compared_nested_numbers_and_text_too(tmp_path: Path) -> None:
    k = _found_frame()
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _outputs_log(a)

    def edit(seq: int, topic: str, body: dict[str, Any]) -> None:
        if seq == k and topic == lf.TOPIC_OBSERVATION:
            body["tail_line"][0] += 0.25  # a nested number
            body["stage"] = "edited"  # text
        if seq == k and topic == lf.TOPIC_CONTROL:
            body["inputs"]["heading_deg"] = (body["inputs"]["heading_deg"] + 359.5) % 360.0  # 0.5° back, wrapped

    _outputs_log(b, edit)
    assert compare(a, a).within_tolerance
    c = compare(a, b)
    assert not c.within_tolerance
    tail = c.fields[lf.TOPIC_OBSERVATION]["tail_line.0"]
    assert tail.first_divergence is not None and tail.first_divergence["frame_seq"] == k
    assert abs(tail.max_abs - 0.25) < 1e-9
    assert abs(c.fields[lf.TOPIC_CONTROL]["inputs.heading_deg"].max_abs - 0.5) < 1e-9  # not 359.5
    stage = c.values[lf.TOPIC_OBSERVATION]["stage"]
    assert stage.count == 1 and stage.first is not None and stage.first["b"] == "edited"
    assert c.to_json()["value_mismatches"][lf.TOPIC_OBSERVATION]["stage"]["count"] == 1
    # tolerances cover a field and all under it; --ignore leaves fields out
    tol = {"tail_line": 0.3, "heading_deg": 0.6}
    assert not compare(a, b, tol).within_tolerance  # the text still differs
    assert compare(a, b, tol, ignore_fields=["stage"]).within_tolerance
    assert compare(a, b, ignore_fields=["/track/observation.tail_line", "stage", "inputs"]).within_tolerance
    assert not compare(a, b, ignore_fields=["/track/state.stage", "tail_line", "inputs"]).within_tolerance


def test_a_tolerance_or_ignore_that_names_no_field_is_said(tmp_path: Path) -> None:
    a = tmp_path / "a.mcap"
    _outputs_log(a)
    tol = {"tail_line": 0.3, "/track/state.range_m": 0.1, "cov": 1.0, "heading_deg": 0.5, "rnage_m": 0.1}
    c = compare(a, a, tol, ignore_fields=["stage", "inputs", "/track/state.stage", "stgae"])
    assert c.within_tolerance  # (a misnamed one changes nothing but is said)
    assert c.problems == [
        "--tolerance rnage_m: no field of the outputs compared has that name (FIELD, TOPIC.FIELD, or a name "
        "fields lie under such as cov)",
        "--ignore /track/state.stage: no field of the outputs compared has that name (FIELD, TOPIC.FIELD, or "
        "a name fields lie under such as cov)",
        "--ignore stgae: no field of the outputs compared has that name (FIELD, TOPIC.FIELD, or a name fields "
        "lie under such as cov)",
    ]
    assert compare(a, a, {"range_m": 0.1}).problems == []


def test_the_markdown_summary_has_a_table_row_per_difference_with_its_cells_escaped() -> None:
    c = Comparison(a="runs/a/dive.mcap", b="runs/b/dive.replay.mcap", within_tolerance=False)
    c.frames_a = c.frames_b = c.frames_common = {t: 4 for t in lf.LIVE_OUTPUT_TOPICS}
    c.fields = {lf.TOPIC_CONTROL: {"port": FieldStats(4, 0.25, 0.125, {"frame_seq": 1, "t_ns": 7, "a": 0.5, "b": 0.75}),
                                   "vertical": FieldStats(4)}}  # fmt: skip
    c.values = {lf.TOPIC_TRACK: {"status": ValueStats(2, {"frame_seq": 2, "t_ns": 9, "a": "tracking", "b": "a|b\nc"})}}
    c.problems = ["b.mcap: a damaged chunk | skipped"]
    md = format_markdown(c, ["range.png"])
    assert md.startswith("# rovlog compare: dive.mcap and dive.replay.mcap\n\n**NOT within tolerance: ")
    assert f"| `{lf.TOPIC_CONTROL}` | 4 | 4 | 4 |" in md
    assert f"| `{lf.TOPIC_CONTROL}.port` | 4 | 0.25 | 0.176777 | frame 1: 0.5 → 0.75 |" in md  # RMS √(0.125/4)
    assert "1 numeric fields identical" in md and ".vertical`" not in md
    assert f"| `{lf.TOPIC_TRACK}.status` | 2 | frame 2: tracking → a\\|b c |" in md  # (one cell: | escaped)
    assert "- b.mcap: a damaged chunk \\| skipped" in md and md.rstrip().endswith("![range](range.png)")
    assert "## Accuracy against /sim/truth" not in md  # (no --truth)
