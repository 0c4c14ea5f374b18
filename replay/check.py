"""``rovlog replay --check``: the replay must reproduce the log's live outputs byte for byte."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from recorder import logformat as lf
from replay.engine import ReplayResult


@dataclass(frozen=True, slots=True)
class Divergence:
    t_ns: int
    topic: str
    frame_seq: int
    field: str
    logged: Any
    replayed: Any

    def describe(self) -> str:
        return (
            f"first divergence at log time {self.t_ns} ns, {self.topic} frame {self.frame_seq}, "
            f"field {self.field}: logged {json.dumps(self.logged)}, replayed {json.dumps(self.replayed)}"
        )


def _first_field_difference(a: Any, b: Any, path: str = "") -> tuple[str, Any, Any] | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return (f"{path}{k}", a.get(k, "<missing>"), b.get(k, "<missing>"))
            d = _first_field_difference(a[k], b[k], f"{path}{k}.")
            if d is not None:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            d = _first_field_difference(x, y, f"{path}{i}.")
            if d is not None:
                return d
        if len(a) != len(b):
            return (f"{path}len", len(a), len(b))
        return None
    return None if a == b else (path.rstrip(".") or "<message>", a, b)


def first_divergence(result: ReplayResult) -> Divergence | None:
    """The earliest (by frame time, then topic) output that differs; None when all are identical."""
    keys = sorted(set(result.logged) | set(result.replayed), key=lambda k: (result.frame_times.get(k[1], 0), k[0]))
    for topic, seq in keys:
        a, b = result.logged.get((topic, seq)), result.replayed.get((topic, seq))
        if a == b:
            continue
        t = result.frame_times.get(seq, 0)
        if a is None or b is None:
            return Divergence(t, topic, seq, "<message>", None if a is None else "present",
                              None if b is None else "present")  # fmt: skip
        da, db = lf.JSON_OUTPUT_TOPICS[topic].decode(a), lf.JSON_OUTPUT_TOPICS[topic].decode(b)
        d = _first_field_difference(da, db)
        field, x, y = d if d is not None else ("<bytes>", a.decode(errors="replace"), b.decode(errors="replace"))
        return Divergence(t, topic, seq, field, x, y)
    return None
