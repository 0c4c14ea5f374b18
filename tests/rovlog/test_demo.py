"""``make demo``'s account of a dive, from the log alone."""

from __future__ import annotations

import json
import re
from pathlib import Path

from recorder import logformat as lf
from rovlog.demo import summarise

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "dive-seed21.mcap"


def test_summary_splits_the_track_by_what_measured_it() -> None:
    lines = summarise(GOLDEN)
    states = [json.loads(m.data) for m in lf.iter_log(GOLDEN, topics={lf.TOPIC_TRACK})]
    assert lines[0] == f"frames processed: {len(states)}; fish in view 100 % of them"
    shares = [int(x) for x in re.findall(r"(\d+) %", lines[1])]
    side_on = sum(s["status"] == "tracking" for s in states)
    assert shares[0] == round(100 * side_on / len(states)) and len(shares) == 3
    assert 98 <= sum(shares) <= 102  # (each rounded; "none" and "lost" frames are in none of them)
    assert lines[3].startswith("track error against truth (RMS): range 0.0")
