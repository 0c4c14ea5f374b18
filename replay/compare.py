"""``rovlog compare A.mcap B.mcap``: two runs' outputs aligned by the camera frame they came from.

Per output topic and numeric field: how many frames both have, max |Δ|, RMS Δ, the first frame beyond the
tolerance; detection mismatches (found in one run, not in the other); bearings compared modulo 360°.
With ``truth``: each run's errors against ``/sim/truth`` (the truth frame rendered last before the camera
frame was received), side by side.
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from recorder import logformat as lf

ANGLE_FIELDS = {"bearing_deg"}
TRUTH_FIELDS = {"range_m": "range_m", "bearing_deg": "bearing_deg", "z_m": "z_m"}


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


@dataclass
class Comparison:
    a: str
    b: str
    fields: dict[str, dict[str, FieldStats]] = field(default_factory=dict)
    frames_a: dict[str, int] = field(default_factory=dict)
    frames_b: dict[str, int] = field(default_factory=dict)
    frames_common: dict[str, int] = field(default_factory=dict)
    detection_mismatches: int = 0
    mode_mismatches: int = 0
    truth: dict[str, dict[str, float]] | None = None
    within_tolerance: bool = True
    # the two runs' outputs and frame times as loaded, kept for the report (not serialised)
    loaded: tuple[Any, ...] = field(default=(), repr=False)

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
            "truth": self.truth,
        }


def load_outputs(path: Path) -> tuple[dict[str, dict[int, dict[str, Any]]], dict[int, int]]:
    """The output topics of a log, by topic and frame_seq, and each frame's log time."""
    outs: dict[str, dict[int, dict[str, Any]]] = {t: {} for t in lf.LIVE_OUTPUT_TOPICS}
    times: dict[int, int] = {}
    for m in lf.iter_log(path, topics=set(lf.LIVE_OUTPUT_TOPICS)):
        outs[m.topic][m.sequence] = json.loads(m.data)
        times[m.sequence] = m.log_time
    return outs, times


def load_truth(path: Path) -> tuple[list[int], list[dict[str, Any]]]:
    rows = sorted(
        (json.loads(m.data) for m in lf.iter_log(path, topics={lf.TOPIC_TRUTH})), key=lambda r: r["render_time_ns"]
    )
    return [r["render_time_ns"] for r in rows], rows


def truth_at(times: list[int], rows: list[dict[str, Any]], t_ns: int) -> dict[str, Any] | None:
    """The truth of the last frame rendered at or before ``t_ns`` (the camera frame received then)."""
    i = bisect.bisect_right(times, t_ns) - 1
    return rows[i] if i >= 0 and t_ns - times[i] < 200_000_000 else None


def _diff(field_name: str, a: float, b: float) -> float:
    d = b - a
    if field_name in ANGLE_FIELDS:
        d = (d + 180.0) % 360.0 - 180.0
    return d


def compare(
    a: Path, b: Path, tolerances: Mapping[str, float] | None = None, truth_from: list[Path] | None = None
) -> Comparison:
    tol = dict(tolerances or {})
    out_a, times_a = load_outputs(a)
    out_b, times_b = load_outputs(b)
    cmp = Comparison(str(a), str(b), loaded=(out_a, times_a, out_b, times_b))
    for topic in lf.LIVE_OUTPUT_TOPICS:
        ra, rb = out_a[topic], out_b[topic]
        cmp.frames_a[topic], cmp.frames_b[topic] = len(ra), len(rb)
        common = sorted(set(ra) & set(rb))
        cmp.frames_common[topic] = len(common)
        stats = cmp.fields.setdefault(topic, {})
        for seq in common:
            x, y = ra[seq], rb[seq]
            if topic == lf.TOPIC_OBSERVATION and bool(x.get("found")) != bool(y.get("found")):
                cmp.detection_mismatches += 1
            if topic == lf.TOPIC_CONTROL and x.get("mode") != y.get("mode"):
                cmp.mode_mismatches += 1
            for k in sorted(set(x) | set(y)):
                va, vb = x.get(k), y.get(k)
                if isinstance(va, bool) or isinstance(vb, bool):
                    continue
                if not isinstance(va, (int, float)) and not isinstance(vb, (int, float)):
                    continue
                st = stats.setdefault(k, FieldStats())
                if not isinstance(va, (int, float)) or not isinstance(vb, (int, float)):
                    st.only_in_one += 1
                    continue
                d = _diff(k, float(va), float(vb))
                st.count += 1
                st.max_abs = max(st.max_abs, abs(d))
                st.sum_sq += d * d
                limit = tol.get(f"{topic}.{k}", tol.get(k, 0.0))
                if abs(d) > limit and st.first_divergence is None:
                    st.first_divergence = {"frame_seq": seq, "t_ns": times_a.get(seq), "a": va, "b": vb}
        if len(ra) != len(rb) or len(common) != len(ra):
            cmp.within_tolerance = False
    if cmp.detection_mismatches or cmp.mode_mismatches:
        cmp.within_tolerance = False
    for fs in cmp.fields.values():
        for st in fs.values():
            if st.first_divergence is not None or st.only_in_one:
                cmp.within_tolerance = False
    for src in truth_from or []:
        tt, rows = load_truth(src)
        if rows:
            cmp.truth = {"a": _accuracy(out_a, times_a, tt, rows), "b": _accuracy(out_b, times_b, tt, rows)}
            break
    return cmp


def _accuracy(out: dict[str, dict[int, dict[str, Any]]], times: dict[int, int], tt: list[int],
              rows: list[dict[str, Any]]) -> dict[str, float]:  # fmt: skip
    res: dict[str, float] = {}
    for topic, label in ((lf.TOPIC_OBSERVATION, "observation"), (lf.TOPIC_TRACK, "track")):
        errs: dict[str, list[float]] = {k: [] for k in TRUTH_FIELDS}
        n_view = 0
        n_found = 0
        for seq, row in out[topic].items():
            truth = truth_at(tt, rows, times.get(seq, 0))
            if truth is None or not truth.get("fish_in_view"):
                continue
            n_view += 1
            if row.get("range_m") is None:
                continue
            n_found += 1
            for k, tk in TRUTH_FIELDS.items():
                errs[k].append(_diff(k, truth["relative"][tk], row[k]))
        res[f"{label}_frames_in_view"] = n_view
        res[f"{label}_with_estimate"] = n_found
        for k, e in errs.items():
            res[f"{label}_{k}_rms"] = math.sqrt(sum(v * v for v in e) / len(e)) if e else float("nan")
    return res


def format_comparison(c: Comparison) -> str:
    j = c.to_json()
    lines = [f"A: {c.a}", f"B: {c.b}", ""]
    for t, n in j["frames"].items():
        lines.append(f"{t:<20} frames A {n['a']:>6}  B {n['b']:>6}  both {n['both']:>6}")
    lines.append(f"detection mismatches: {c.detection_mismatches}; control mode mismatches: {c.mode_mismatches}")
    lines.append("")
    lines.append(f"{'topic.field':<42} {'count':>6} {'max|d|':>12} {'rms d':>12}  first divergence")
    for t, fs in j["fields"].items():
        for k, s in fs.items():
            fd = s["first_divergence"]
            fds = f"frame {fd['frame_seq']}: {fd['a']} -> {fd['b']}" if fd else "-"
            lines.append(f"{t + '.' + k:<42} {s['count']:>6} {s['max_abs_diff']:>12.6g} {s['rms_diff']:>12.6g}  {fds}")
    if c.truth:
        lines.append("")
        lines.append(f"{'accuracy against /sim/truth':<36} {'A':>10} {'B':>10}")
        for k in c.truth["a"]:
            lines.append(f"{k:<36} {c.truth['a'][k]:>10.4g} {c.truth['b'][k]:>10.4g}")
    lines.append("")
    lines.append("within tolerance" if c.within_tolerance else "NOT within tolerance")
    return "\n".join(lines)


def write_report(c: Comparison, a: Path, b: Path, report_dir: Path) -> list[Path]:
    """Markdown summary plus PNG plots of range, bearing, Z and the three commands over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    report_dir.mkdir(parents=True, exist_ok=True)
    out_a, times_a, out_b, times_b = c.loaded or (*load_outputs(a), *load_outputs(b))
    written = []
    panels = [
        ("range", lf.TOPIC_TRACK, "range_m", "range (m)"),
        ("bearing", lf.TOPIC_TRACK, "bearing_deg", "bearing (deg)"),
        ("z", lf.TOPIC_TRACK, "z_m", "Z (m)"),
        ("port", lf.TOPIC_CONTROL, "port", "port"),
        ("starboard", lf.TOPIC_CONTROL, "starboard", "starboard"),
        ("vertical", lf.TOPIC_CONTROL, "vertical", "vertical"),
    ]
    t0 = min([*times_a.values(), *times_b.values()], default=0)
    for name, topic, key, label in panels:
        fig, ax = plt.subplots(figsize=(9, 3))
        for outs, times, tag in ((out_a, times_a, "A"), (out_b, times_b, "B")):
            rows = sorted(outs[topic].items())
            xs = [(times[s] - t0) / 1e9 for s, r in rows if r.get(key) is not None]
            ys = [r[key] for s, r in rows if r.get(key) is not None]
            ax.plot(xs, ys, label=tag, linewidth=1.0)
        ax.set_xlabel("log time (s)")
        ax.set_ylabel(label)
        ax.legend(loc="upper right")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = report_dir / f"{name}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    md = report_dir / "report.md"
    body = ["# rovlog compare", "", "```", format_comparison(c), "```", ""]
    body += [f"![{p.stem}]({p.name})" for p in written]
    md.write_text("\n".join(body) + "\n")
    written.append(md)
    return written
