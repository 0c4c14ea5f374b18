"""``rovlog replay --check``: the replay must reproduce the log's live outputs byte for byte (checked as the
replay goes, :class:`OutputCheck`: nothing of the log is held but the first divergence)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from recorder import logformat as lf
from recorder.errors import LogFormatError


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


PROVENANCE_FIELDS = ("software_version", "git_commit", "config_sha256")
"""What a log's ``rovlog`` metadata says made its live outputs, and a replay knows of itself."""


def provenance_differences(
    logged: dict[str, str], replaying: dict[str, str], *, config_from_log: bool = False
) -> list[str]:
    """How the code and configuration of a replay differ from those that made the log's live outputs
    (each a dict of :data:`PROVENANCE_FIELDS`; a field missing or empty on either side is unknown, and
    not a difference), one phrase each: ``--check`` reproduces a log only with the same code and
    configuration, and a failed check says which of them changed. A commit with uncommitted changes
    (``-dirty``) differs even from itself: what the changes were is not known. ``config_from_log``: the
    replay took the log's own configuration (its ``config.json``), so a different hash means this
    version reads it with parameters added or changed since."""
    out = []
    for key in PROVENANCE_FIELDS:
        a, b = logged.get(key) or "", replaying.get(key) or ""
        if not a or not b:
            continue
        if a != b:
            why = " (the log's own, read by this version: its parameters changed since)" if key == "config_sha256" and config_from_log else ""
            out.append(f"{_PROVENANCE_NAMES[key]} {_short(key, a)} live, {_short(key, b)} replayed{why}")
        elif key == "git_commit" and a.endswith("-dirty"):
            out.append(f"commit {_short(key, a)} live and replayed, with uncommitted changes")
    return out


_PROVENANCE_NAMES = {"software_version": "rovlog", "git_commit": "commit", "config_sha256": "configuration"}


def _short(key: str, value: str) -> str:
    """A provenance value as said: a version whole, a commit or hash by its first 12 digits (and ``-dirty``)."""
    if key == "software_version":
        return value
    return value[:12] + ("-dirty" if value.endswith("-dirty") else "")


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


class OutputCheck:
    """``--check`` as the replay goes: each replayed output against the live one of the same frame and
    topic, holding nothing but the first divergence — the earliest by (frame log time, topic), as
    :meth:`Divergence.describe` reports it. A live output the replay did not reproduce, and a replayed one
    the log has no live counterpart for, are divergences of the whole ``<message>``."""

    def __init__(self) -> None:
        self.first: Divergence | None = None
        self._unmatched: Divergence | None = None  # the first replayed output with no live one (finish())
        self._last_logged_ns: int | None = None

    def logged(self, t_ns: int) -> None:
        """A live output of log time ``t_ns`` was read."""
        if self._last_logged_ns is None or t_ns > self._last_logged_ns:
            self._last_logged_ns = t_ns

    def replayed(self, topic: str, seq: int, t_ns: int, data: bytes, logged: bytes | None) -> None:
        """A replayed output (``data``) and the live one of its frame and topic (None: the log has none)."""
        if logged == data or not self._earlier(t_ns, topic):
            return
        if logged is None:
            u = self._unmatched
            if u is None or (t_ns, topic) < (u.t_ns, u.topic):
                self._unmatched = Divergence(t_ns, topic, seq, "<message>", None, "present")
            return
        try:
            d = _first_field_difference(lf.json_object(topic, logged), lf.json_object(topic, data))
        except LogFormatError:  # the logged output is garbage (the replayed one is canonical JSON): all differs
            d = None
        field, x, y = d if d is not None else ("<bytes>", logged.decode(errors="replace"), data.decode(errors="replace"))
        self.first = Divergence(t_ns, topic, seq, field, x, y)

    def not_replayed(self, seq: int, t_ns: int, logged: dict[str, bytes]) -> None:
        """Live outputs of a frame (by topic) that the replay did not reproduce."""
        for topic in sorted(logged):
            if self._earlier(t_ns, topic):
                self.first = Divergence(t_ns, topic, seq, "<message>", "present", None)

    def finish(self, cut: bool) -> tuple[Divergence | None, int | None]:
        """The first divergence, and where the check stopped short (None: it did not). In a ``cut`` log (a
        killed recorder's) the live outputs of the last frames were lost with the cut: a replayed output
        with no live one from the last live output's log time on is not a divergence, and the check
        stops short there (every live output a frame's step wrote precedes those of the frames after it,
        so a live output read later means this one was never written)."""
        u, last = self._unmatched, self._last_logged_ns
        if u is not None and cut and last is not None and u.t_ns >= last:
            return self.first, last
        if u is not None and self._earlier(u.t_ns, u.topic):
            return u, None
        return self.first, None

    def _earlier(self, t_ns: int, topic: str) -> bool:
        return self.first is None or (t_ns, topic) < (self.first.t_ns, self.first.topic)
