"""``make demo``: the simulator, a 30 s autonomous dive recorded by ``rovlog run``, what happened, and
the dive as a Rerun recording.

Runs the real commands a field crew would: ``rovlog sim`` in the background, ``rovlog run`` against its
pty and camera stream, ``rovlog info``, then ``rovlog view --save``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

from recorder import logformat as lf
from replay.compare import TruthCursor


def summarise(path: Path) -> list[str]:
    """Time tracked and errors against truth, from the log alone."""
    truth_of = TruthCursor.of(path).at
    n = tracked = end_on = coasting = in_view = centred = 0
    errs: dict[str, list[float]] = {"range_m": [], "bearing_deg": [], "z_m": []}
    for m in lf.iter_log(path, topics={lf.TOPIC_TRACK}):
        t = json.loads(m.data)
        n += 1
        tracked += t["status"] == "tracking"
        end_on += t["status"] == "coasting" and bool(t.get("blob_update"))
        coasting += t["status"] == "coasting" and not t.get("blob_update")
        truth = truth_of(m.log_time)
        if truth is None or not truth["fish_in_view"]:
            continue
        in_view += 1
        centred += abs(truth["relative"]["bearing_deg"]) <= 5
        if t["range_m"] is None:
            continue
        for k in errs:
            errs[k].append(t[k] - truth["relative"][k])

    def rms(v: list[float]) -> float:
        return math.sqrt(sum(x * x for x in v) / len(v)) if v else float("nan")

    lat = [json.loads(m.data).get("latency_ms") for m in lf.iter_log(path, topics={lf.TOPIC_THRUSTERS})]
    lat = sorted(x for x in lat if x is not None)
    return [
        f"frames processed: {n}; fish in view {100 * in_view / max(1, n):.0f} % of them",
        f"track: measured side-on {100 * tracked / max(1, n):.0f} % of the time, end-on (its image blob: "
        f"bearing only) {100 * end_on / max(1, n):.0f} %, coasting on no measurement {100 * coasting / max(1, n):.0f} %",
        f"fish within 5 deg of the image centre: {100 * centred / max(1, in_view):.0f} % of in-view frames",
        f"track error against truth (RMS): range {rms(errs['range_m']):.3f} m, bearing "
        f"{rms(errs['bearing_deg']):.2f} deg, height {rms(errs['z_m']):.3f} m",
        f"frame-to-command latency: p50 {lat[len(lat) // 2]:.1f} ms, p99 {lat[int(0.99 * (len(lat) - 1))]:.1f} ms"
        if lat else "no commands were sent",
    ]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="logs/demo", help="output directory")
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--protocol", default="pro4", choices=("pro4", "pro3"))
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path, rrd = out / "demo.mcap", out / "demo.rrd"
    rovlog = [sys.executable, "-m", "rovlog.cli"]
    # the kernels compiled before the simulator's world starts moving: on a fresh install they take about a
    # minute, and the fish would have swum off by the time rovlog run (which warms up too) took the helm
    print("building the pipeline's compiled kernels (about a minute the first time on a machine) ...", flush=True)
    warm = subprocess.run([*rovlog, "warm-up"], check=False)
    if warm.returncode != 0:
        print(f"demo: rovlog warm-up exited {warm.returncode}", file=sys.stderr)
        return warm.returncode
    print(f"starting the simulator (seed {args.seed}, {args.protocol}) ...", flush=True)
    sim = subprocess.Popen([*rovlog, "sim", "--seed", str(args.seed), "--protocol", args.protocol],
                           stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert sim.stdout is not None
        line = sim.stdout.readline()
        if not line:
            print("demo: the simulator did not start", file=sys.stderr)
            return 1
        ends = json.loads(line)
        print(f"simulator up: link {ends['link']}, camera {ends['camera']}", flush=True)
        print(f"following the fish for {args.duration:g} s (rovlog run) into {log_path} ...", flush=True)
        run = subprocess.run(
            [*rovlog, "run", "--link", ends["link"], "--camera", ends["camera"], "--truth", ends["truth"],
             "--protocol", ends["protocol"], "--out", str(log_path), "--overwrite", "--duration", str(args.duration),
             "--site", "simulated lake", "--notes", "make demo", "--no-keys"],
            check=False,
        )  # fmt: skip
        if run.returncode != 0:
            print(f"demo: rovlog run exited {run.returncode}", file=sys.stderr)
            return run.returncode
    finally:
        sim.terminate()
        try:
            sim.wait(5)
        except subprocess.TimeoutExpired:
            sim.kill()
    print(flush=True)
    subprocess.run([*rovlog, "info", str(log_path)], check=False)
    print("\nWhat happened:")
    for s in summarise(log_path):
        print("  " + s)
    view = subprocess.run([*rovlog, "view", str(log_path), "--save", str(rrd)], capture_output=True, text=True)
    if view.returncode != 0:
        print(view.stderr, file=sys.stderr)
        return view.returncode
    print(f"\nThe log is {log_path} (open it in Foxglove: File > Open local file).")
    print(f"The Rerun recording is {rrd}; open it with: .venv/bin/rerun {rrd}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
