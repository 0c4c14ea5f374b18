"""``make demo``: start the simulator, record a dive from it, and show what was recorded.

Runs the real commands a field crew would: ``rovlog sim`` in the background, ``rovlog record`` against
its pty and camera stream, then ``rovlog info`` on the file.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="logs/demo", help="output directory")
    p.add_argument("--duration", type=float, default=15.0)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--protocol", default="pro4", choices=("pro4", "pro3"))
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "demo.mcap"
    rovlog = [sys.executable, "-m", "rovlog.cli"]
    print(f"starting the simulator (seed {args.seed}, {args.protocol}) ...", flush=True)
    sim = subprocess.Popen(
        [*rovlog, "sim", "--seed", str(args.seed), "--protocol", args.protocol],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert sim.stdout is not None
        line = sim.stdout.readline()
        if not line:
            print("demo: the simulator did not start", file=sys.stderr)
            return 1
        ends = json.loads(line)
        print(f"simulator up: link {ends['link']}, camera {ends['camera']}", flush=True)
        print(f"recording {args.duration:g} s into {log_path} ...", flush=True)
        rec = subprocess.run(
            [
                *rovlog, "record", "--link", ends["link"], "--camera", ends["camera"], "--truth", ends["truth"],
                "--protocol", ends["protocol"], "--out", str(log_path), "--duration", str(args.duration),
                "--image-codec", "jpeg", "--site", "simulated lake", "--notes", "make demo",
            ],
            check=False,
        )  # fmt: skip
        if rec.returncode != 0:
            print(f"demo: rovlog record exited {rec.returncode}", file=sys.stderr)
            return rec.returncode
    finally:
        sim.terminate()
        try:
            sim.wait(5)
        except subprocess.TimeoutExpired:
            sim.kill()
    print(flush=True)
    info = subprocess.run([*rovlog, "info", str(log_path)], check=False)
    print(f"\nThe log is {log_path}; open it in Foxglove (File > Open local file) or run: rovlog info {log_path}")
    return info.returncode


if __name__ == "__main__":
    sys.exit(main())
