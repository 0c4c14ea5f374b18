"""Closed-loop quality of the visual-servo controller, against a proportional-yaw-only baseline.

Prints; asserts nothing. ``.venv/bin/python bench/closed_loop.py [--dives 10] [--seconds 120] [--jobs 2]
[--first-seed K] [--config FILE.toml] [--no-baseline] [--live-seconds 30]`` (``--dives 0``: the latency run alone)

1. Ten seeded dives in the simulator, the fish swimming at up to 0.4 m/s and starting in view, closed in
   simulated time (render → estimator → tracker → controller → vehicle dynamics, one frame of delay as on
   the real loop), for the full controller and the baseline in the same run:
   share of time in view and tracked (target ≥ 90 %), |ψ| ≤ 5° for ≥ 90 % of tracked time,
   |ρ − ρ*| ≤ 0.15 m for ≥ 80 %, thrust never beyond its limit, and after each loss of the fish the thrust
   is zero or searching within the configured time.

   "Tracked" is counted two ways and both are printed: *measured* — the tracker accepted this frame's
   measurement (status ``tracking``) — and *held* — a confirmed track (``tracking`` or ``coasting``)
   whose estimate agrees with the truth (bearing within 10°, range within 25 %): a track coasting
   through a few missed frames still follows the fish, a stale one pointing elsewhere does not count.
   The share of in-view time with the fish seen within 60° of broadside is printed beside them: the
   simulator draws the fish's pattern on its side plane, so a fish seen end-on shows nothing that a
   broadside method (seed 000's stated limit) could find. Per dive, "fish size" is the fish's tail
   against the estimator's prior (feature scaling reads the range short by that much, eq. 10), and
   "est. band" the range band measured on the tracker's own range: the loop's part of the band, without
   the fish-size error no monocular range can see.
2. Frame-to-command latency p50/p99 of the real live loop (``rovlog run`` against ``rovlog sim`` over a
   pty, in real time), from ``/rov/thrusters.latency_ms`` (target p99 ≤ 30 ms).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwlink.camera_model import NOMINAL_PRO_CAMERA  # noqa: E402
from hwlink.messages import ThrusterCommand  # noqa: E402
from hwlink.sim.render import Renderer  # noqa: E402
from hwlink.sim.world import FishParams, World, WorldConfig, relative_truth, sensors  # noqa: E402
from processing import pipeline  # noqa: E402
from processing.config import CameraModel, RovlogConfig, load_config  # noqa: E402
from processing.controller import ControllerConfig, PidGains  # noqa: E402
from recorder import logformat as lf  # noqa: E402

FPS = 20
CAMERA = CameraModel.from_intrinsics(NOMINAL_PRO_CAMERA)


def baseline_config(base: RovlogConfig) -> RovlogConfig:
    """Proportional yaw only: no surge, no heave, no integral or derivative."""
    c = base.controller
    ctl = replace(c, yaw=PidGains(kp=c.yaw.kp, out_limit=c.yaw.out_limit), surge=PidGains(kp=0.0),
                  heave=PidGains(kp=0.0), search=False)  # fmt: skip
    return replace(base, controller=ctl)


@dataclass
class DiveResult:
    seed: int
    controller: str
    frames: int
    in_view: int
    tracked: int
    bearing_ok: int
    range_ok: int
    max_thrust: float
    thrust_limit: float
    losses: int
    loss_violations: int
    found: int
    held: int = 0
    broadside: int = 0
    range_ok_est: int = 0  # |ρ̂ − ρ*| ≤ 0.15 m on the tracker's own range: the loop's part of the band
    tail_dev: float = 0.0  # the fish's tail size against the estimator's prior, relative


def dive(seed: int, seconds: float, which: str, config_path: str | None = None) -> DiveResult:
    cv2.setNumThreads(1)
    cfg = RovlogConfig() if config_path is None else load_config(Path(config_path))
    if which == "baseline":
        cfg = baseline_config(cfg)
    ctl: ControllerConfig = cfg.controller
    fish = FishParams(speed_mean_mps=0.2, speed_std_mps=0.12, max_speed_mps=0.4)
    world = World(WorldConfig(seed=seed, fish=fish))
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=seed)
    state = pipeline.initial_state(cfg)
    r = DiveResult(seed, which, 0, 0, 0, 0, 0, 0.0, ctl.max_thrust, 0, 0, 0)
    # the range from feature scaling reads short by the fish's size over the prior's (seed 000, eq. 10)
    r.tail_dev = world.fish.tail_len_m / cfg.estimator.fish.tail_len_m - 1.0
    lost_since: int | None = None
    was_tracked = False
    for k in range(int(seconds * FPS)):
        t_ns = k * 1_000_000_000 // FPS
        image = renderer.render(world)
        truth = relative_truth(world).to_json_dict()
        tel = sensors(world)
        state, out = pipeline.step(
            state, pipeline.FrameInput(t_ns, k, image, tel.heading_deg, tel.depth_m), cfg, CAMERA
        )
        c = out.control
        world.step(1.0 / FPS, ThrusterCommand(c.port, c.starboard, c.vertical))
        r.frames += 1
        r.found += int(out.observation is not None and out.observation.found)
        r.max_thrust = max(r.max_thrust, abs(c.port), abs(c.starboard), abs(c.vertical))
        tracked = out.track.status == "tracking"
        if truth["fish_in_view"]:
            r.in_view += 1
            r.broadside += int(abs(truth["aspect_deg"]) <= 60.0)
            rel = truth["relative"]
            if (
                out.track.status in ("tracking", "coasting")
                and out.track.bearing_deg is not None
                and out.track.range_m is not None
                and abs(out.track.bearing_deg - rel["bearing_deg"]) <= 10.0
                and abs(out.track.range_m - rel["range_m"]) <= 0.25 * rel["range_m"]
            ):
                r.held += 1
            if tracked:
                r.tracked += 1
                r.bearing_ok += int(abs(truth["relative"]["bearing_deg"]) <= 5.0)
                r.range_ok += int(abs(truth["relative"]["range_m"] - ctl.desired_range_m) <= 0.15)
                r.range_ok_est += int(out.track.range_m is not None and abs(out.track.range_m - ctl.desired_range_m) <= 0.15)
        # after a loss, within lost_decay_s the thrust must be zero or searching
        visible = out.track.status in ("tracking", "coasting")
        if was_tracked and not visible:
            r.losses += 1
            lost_since = t_ns
        if visible:
            lost_since = None
        if lost_since is not None and (t_ns - lost_since) / 1e9 > ctl.lost_decay_s + 1.0 / FPS:
            idle = c.port == c.starboard == c.vertical == 0.0
            if not (idle or c.mode == "searching"):
                r.loss_violations += 1
        was_tracked = visible
    return r


def _dive(args: tuple[int, float, str, str | None]) -> DiveResult:
    return dive(*args)


def report(results: list[DiveResult], which: str) -> None:
    rs = [r for r in results if r.controller == which]
    frames = sum(r.frames for r in rs)
    in_view = sum(r.in_view for r in rs)
    tracked = sum(r.tracked for r in rs)
    print(f"\n-- {which} controller, {len(rs)} dives, {frames / FPS:.0f} s --")
    print(f"{'seed':>5} {'in view':>8} {'<=60deg':>8} {'measured':>9} {'held':>7} {'|psi|<=5':>9} "
          f"{'|rho-rho*|<=.15':>16} {'losses':>7} {'fish size':>10} {'est. band':>10}")  # fmt: skip
    for r in rs:
        iv = max(1, r.in_view)
        print(f"{r.seed:>5} {100 * r.in_view / r.frames:7.1f}% {100 * r.broadside / iv:7.1f}% {100 * r.tracked / iv:8.1f}% "
              f"{100 * r.held / iv:6.1f}% {100 * r.bearing_ok / max(1, r.tracked):8.1f}% "
              f"{100 * r.range_ok / max(1, r.tracked):15.1f}% {r.losses:>7} {100 * r.tail_dev:+9.1f}% "
              f"{100 * r.range_ok_est / max(1, r.tracked):9.1f}%")  # fmt: skip
    held = sum(r.held for r in rs)
    broadside = sum(r.broadside for r in rs)
    print(f"in view and tracked (measured this frame): {100 * tracked / frames:.1f} % of the time; "
          f"held (confirmed track on the fish): {100 * held / frames:.1f} % (target >= 90 %)")  # fmt: skip
    print(f"fish in view {100 * in_view / frames:.1f} % of the time, within 60 deg of broadside {100 * broadside / frames:.1f} %; "
          f"of the in-view time: measured {100 * tracked / max(1, in_view):.1f} %, held {100 * held / max(1, in_view):.1f} %")  # fmt: skip
    print(f"|psi| <= 5 deg: {100 * sum(r.bearing_ok for r in rs) / max(1, tracked):.1f} % of tracked time (target >= 90 %)")
    print(f"|rho - rho*| <= 0.15 m: {100 * sum(r.range_ok for r in rs) / max(1, tracked):.1f} % (target >= 80 %); "
          f"on the tracker's own range {100 * sum(r.range_ok_est for r in rs) / max(1, tracked):.1f} % (the loop's part; "
          f"'fish size': the fish's tail against the estimator's prior, which the range reads short by)")  # fmt: skip
    print(f"largest thrust {max(r.max_thrust for r in rs):.3f} (limit {rs[0].thrust_limit:.3f}); "
          f"losses {sum(r.losses for r in rs)}, frames not stopped/searching after the hold: "
          f"{sum(r.loss_violations for r in rs)}")  # fmt: skip


def live_latency(seconds: float) -> None:
    print(f"\n== live loop latency: rovlog run against rovlog sim for {seconds:g} s (real time, pty) ==")
    sim = subprocess.Popen([sys.executable, "-m", "rovlog.cli", "sim", "--seed", "3"], stdout=subprocess.PIPE,
                           text=True, cwd=ROOT)  # fmt: skip
    try:
        assert sim.stdout is not None
        ends = json.loads(sim.stdout.readline())
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / "run.mcap"
            t0 = time.monotonic()
            run = subprocess.run(
                [sys.executable, "-m", "rovlog.cli", "run", "--link", ends["link"], "--camera", ends["camera"],
                 "--truth", ends["truth"], "--out", str(out), "--duration", str(seconds), "--no-keys", "--quiet"],
                capture_output=True, text=True, cwd=ROOT,
            )  # fmt: skip
            print(run.stdout.strip() or run.stderr.strip())
            lat = [json.loads(m.data).get("latency_ms") for m in lf.iter_log(out, topics={lf.TOPIC_THRUSTERS})]
            lat = np.array([x for x in lat if x is not None])
            tracked = [json.loads(m.data)["status"] == "tracking" for m in lf.iter_log(out, topics={lf.TOPIC_TRACK})]
            print(f"frames with a command: {len(lat)} in {time.monotonic() - t0:.1f} s; tracked {100 * np.mean(tracked):.1f} %")
            if len(lat):
                print(f"frame-to-command latency: p50 {np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms, "
                      f"max {lat.max():.1f} ms (target p99 <= 30 ms)")  # fmt: skip
    finally:
        sim.terminate()
        sim.wait(10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--dives", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--live-seconds", type=float, default=30.0, help="0: skip the live-latency run")
    ap.add_argument("--config", help="a rovlog TOML config for the servo controller (and the baseline's base)")
    ap.add_argument("--no-baseline", action="store_true", help="only the servo controller")
    ap.add_argument("--first-seed", type=int, default=0)
    args = ap.parse_args()
    kinds = ("servo",) if args.no_baseline else ("servo", "baseline")
    seeds = range(args.first_seed, args.first_seed + args.dives)
    work = [(seed, args.seconds, which, args.config) for which in kinds for seed in seeds]
    if work:  # --dives 0: the live-latency run alone
        t0 = time.perf_counter()
        print(f"== closed loop in simulated time: {args.dives} dives x {args.seconds:g} s, fish up to 0.4 m/s ==")
        with ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(_dive, work))
        print(f"({time.perf_counter() - t0:.0f} s wall for {len(work) * args.seconds:.0f} s simulated)")
        for which in kinds:
            report(results, which)
    if args.live_seconds > 0:
        live_latency(args.live_seconds)


if __name__ == "__main__":
    main()
