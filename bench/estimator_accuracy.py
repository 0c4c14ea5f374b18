"""Accuracy of the single-frame estimator (seed 000, §4–5) on simulator frames, against ground truth.

Prints figures; asserts nothing. ``.venv/bin/python bench/estimator_accuracy.py [--fish-frames 1000]
[--empty-frames 300] [--seed 0]`` (the default run takes about a minute and a half).

1. Frames with a fish in view: range 0.4–2.0 m (forward distance), bearing ±25°, height ±0.3 m, aspect
   within ±20° of broadside, random tail-beat phase and direction of swimming, the lights at a random
   level; fish sizes drawn from the paper's statistics (tail 9 cm, σ² 0.5 cm²; body line 0.7 cm,
   σ² 0.05 cm²; length 35 ± 3 cm), ten frames per fish. A third of the frames have the vehicle within
   0.6–1.4 m of the bottom, so seaweed fills the lower image (the fish stays ≥ 0.5 m above the bottom,
   as the simulator's fish does). Pose draws outside the field of view (truth ``fish_in_view``) are
   redrawn. Marine snow, backscatter, blur and noise are always on.
2. Fish-free frames from the same vehicle poses: any detection is false.
3. Detection rate, false detections, range / bearing / height errors, the calibration of the reported
   covariance (share of errors within 1σ and 2σ), a table by range bin, time per frame.
4. The paper's worked numbers of §6.2 (propagated σ of the range at 0.95 m and of Z at 0.1 m) from
   eq. 14 with the paper's size statistics, beside the paper's.

:func:`evaluate` is the hook for other results: it takes any list of observations (anything with
``found, range_m, bearing_deg, z_m, cov``) and their truths and prints the same figures — e.g. the
tracker's output after the Kalman filter on seeded 60 s swims (:func:`swim`; see ``main``).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwlink.camera_model import NOMINAL_PRO_CAMERA  # noqa: E402
from hwlink.messages import ThrusterCommand  # noqa: E402
from hwlink.sim.render import Renderer  # noqa: E402
from hwlink.sim.world import (  # noqa: E402
    FishState,
    RelativeTruth,
    VehicleState,
    World,
    WorldConfig,
    fish_feature_points,
    place_fish,
    relative_truth,
    truth_from_states,
    world_to_camera,
)
from processing.config import CameraModel, EstimatorConfig  # noqa: E402
from processing.estimator import make_plan  # noqa: E402
from processing.position import jacobian, measurement_covariance, propagate  # noqa: E402

CAMERA = CameraModel.from_intrinsics(NOMINAL_PRO_CAMERA)
BOTTOM_M = 6.0
RANGE_BINS = ((0.4, 0.7), (0.7, 1.0), (1.0, 1.4), (1.4, 2.0))


@dataclass
class Sample:
    image: np.ndarray
    truth: RelativeTruth | None
    near_bottom: bool


def make_frames(n_fish_frames: int, n_empty: int, seed: int, frames_per_fish: int = 10) -> list[Sample]:
    """Rendered frames with their truths (``truth`` None for the fish-free ones)."""
    rng = np.random.default_rng(seed)
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=seed)
    out: list[Sample] = []
    k = 0

    def vehicle() -> tuple[VehicleState, bool]:
        near = bool(rng.random() < 1.0 / 3.0)
        depth = BOTTOM_M - rng.uniform(0.6, 1.4) if near else rng.uniform(1.0, 3.5)
        veh = VehicleState(
            x_m=float(rng.uniform(-40, 40)),
            y_m=float(rng.uniform(-40, 40)),
            depth_m=float(depth),
            yaw_rad=float(rng.uniform(0, 2 * math.pi)),
            lights=float(rng.uniform(0.0, 1.0)),
        )
        return veh, near

    while len(out) < n_fish_frames:
        length = float(np.clip(rng.normal(0.35, 0.03), 0.25, 0.45))
        tail = float(np.clip(rng.normal(0.09, math.sqrt(0.5) / 100), 0.06, 0.12))
        band = float(np.clip(rng.normal(0.007, math.sqrt(0.05) / 100), 0.002, 0.013))
        got = 0
        tries = 0
        while got < frames_per_fish and len(out) < n_fish_frames and tries < 200:
            tries += 1
            veh, near = vehicle()
            forward = rng.uniform(0.4, 2.0)
            bearing = rng.uniform(-25.0, 25.0)
            rng_m = forward / math.cos(math.radians(bearing))
            fish = place_fish(
                veh,
                range_m=rng_m,
                bearing_deg=bearing,
                z_m=float(rng.uniform(-0.3, 0.3)),
                aspect_deg=float(rng.uniform(-20.0, 20.0)),
                swims_right=bool(rng.random() < 0.5),
                length_m=length,
                tail_len_m=tail,
                body_line_w_m=band,
                tail_phase_rad=float(rng.uniform(0.0, 2 * math.pi)),
            )
            if fish.depth_m > BOTTOM_M - 0.5 or fish.depth_m < 0.3:
                continue
            truth = truth_from_states(veh, fish)
            if not truth.fish_in_view:
                continue
            k += 1
            out.append(Sample(renderer.render_scene(veh, fish, 1.0 + 0.05 * k, BOTTOM_M), truth, near))
            got += 1
    for _ in range(n_empty):
        veh, near = vehicle()
        k += 1
        out.append(Sample(renderer.render_scene(veh, None, 1.0 + 0.05 * k, BOTTOM_M), None, near))
    return out


def _near_border(truth: RelativeTruth, margin_px: float) -> bool:
    """Whether a landmark of the fish (band ends, tail band ends, snout, tail tip) lies within ``margin_px``
    of the image border (or outside it)."""
    veh = VehicleState(truth.vehicle_x_m, truth.vehicle_y_m, truth.vehicle_depth_m, math.radians(truth.vehicle_heading_deg))
    fish = FishState(
        truth.fish_x_m, truth.fish_y_m, truth.fish_depth_m, math.radians(truth.fish_heading_deg), 0.0,
        truth.length_m, truth.tail_len_m, truth.body_line_w_m,
    )
    pts = fish_feature_points(fish)
    names = ("band_front", "band_rear", "tail_band_top", "tail_band_bottom", "tail_tip")
    uv = NOMINAL_PRO_CAMERA.project(world_to_camera(np.stack([pts[n] for n in names]), veh))
    w, h = NOMINAL_PRO_CAMERA.width, NOMINAL_PRO_CAMERA.height
    return bool(np.any((uv[:, 0] < margin_px) | (uv[:, 0] > w - 1 - margin_px) | (uv[:, 1] < margin_px) | (uv[:, 1] > h - 1 - margin_px)))


def _pct(x: np.ndarray) -> str:
    return f"{100.0 * float(np.mean(x)):5.1f} %" if x.size else "   –  "


def evaluate(observations: Sequence[Any], truths: Sequence[RelativeTruth | None], label: str = "") -> dict[str, float]:
    """HOOK — the figures for any observations against truths (None = no fish in view).

    ``observations[i]`` needs ``found`` (bool), ``range_m``, ``bearing_deg``, ``z_m`` and ``cov`` (3×3 of
    (range, bearing, z)); a tracker's output can be wrapped to provide them. Prints and returns the
    detection rate, false detections, error RMS and covariance calibration, and a table by range bin.
    """
    found = np.array([bool(o.found) for o in observations])
    has = np.array([t is not None for t in truths])
    res: dict[str, float] = {}
    if label:
        print(f"\n== {label} ==")
    n_fish, n_empty = int(has.sum()), int((~has).sum())
    det = found[has]
    res["detection_rate"] = float(det.mean()) if n_fish else math.nan
    res["false_detection_rate"] = float(found[~has].mean()) if n_empty else math.nan
    print(f"fish-in-view frames: {n_fish}, detected {int(det.sum())} ({_pct(det)})   [target ≥ 95 %]")
    print(f"fish-free frames:    {n_empty}, false detections {int(found[~has].sum())} ({_pct(found[~has])})   [target ≤ 1 %]")
    rows = []
    for o, t in zip(observations, truths, strict=True):
        if t is None or not o.found:
            continue
        cov = np.asarray(o.cov, dtype=float)
        rows.append(
            (
                t.forward_m,
                t.range_m,
                o.range_m - t.range_m,
                o.bearing_deg - t.bearing_deg,
                o.z_m - t.z_m,
                math.sqrt(cov[0, 0]),
                math.sqrt(cov[1, 1]),
                math.sqrt(cov[2, 2]),
            )
        )
    if not rows:
        print("no detections to score")
        return res
    a = np.array(rows)
    fwd, rng_t, er, eb, ez, sr, sb, sz = a.T
    rel = er / rng_t
    res.update(
        range_rms_pct=100.0 * float(np.sqrt(np.mean(rel**2))),
        range_bias_pct=100.0 * float(np.mean(rel)),
        bearing_rms_deg=float(np.sqrt(np.mean(eb**2))),
        z_rms_m=float(np.sqrt(np.mean(ez**2))),
    )
    print(
        f"range error:   RMS {res['range_rms_pct']:.1f} % of range (bias {res['range_bias_pct']:+.1f} %)   [target ≤ 10 %]\n"
        f"bearing error: RMS {res['bearing_rms_deg']:.3f}°   [target ≤ 1°]\n"
        f"height error:  RMS {100 * res['z_rms_m']:.2f} cm"
    )
    print("calibration (share of |error| within 1σ / 2σ; Gaussian: 68.3 / 95.4 %; target 60–76 / 92–98 %):")
    for name, e, sd in (("range", er, sr), ("bearing", eb, sb), ("height", ez, sz)):
        zz = np.abs(e / sd)
        res[f"{name}_within_1sd"] = float(np.mean(zz < 1.0))
        res[f"{name}_within_2sd"] = float(np.mean(zz < 2.0))
        print(f"  {name:8s} {_pct(zz < 1.0)}  {_pct(zz < 2.0)}")
    print("by range (forward distance):")
    print("  bin       n  detected  range RMS  bearing RMS  height RMS  range 1σ/2σ      bearing 1σ/2σ")
    fwd_all = np.array([t.forward_m if t is not None else math.nan for t in truths])
    for lo, hi in RANGE_BINS:
        sel_all = has & (fwd_all >= lo) & (fwd_all < hi + 1e-9)
        sel = (fwd >= lo) & (fwd < hi + 1e-9)
        if not sel_all.any():
            continue
        zr, zb = np.abs(er[sel] / sr[sel]), np.abs(eb[sel] / sb[sel])
        print(
            f"  {lo:.1f}–{hi:.1f}  {int(sel_all.sum()):4d}  {_pct(found[sel_all])}  "
            f"{100 * np.sqrt(np.mean(rel[sel] ** 2)):6.1f} %   {np.sqrt(np.mean(eb[sel] ** 2)):7.3f}°   "
            f"{100 * np.sqrt(np.mean(ez[sel] ** 2)):6.2f} cm   {_pct(zr < 1)} {_pct(zr < 2)}   {_pct(zb < 1)} {_pct(zb < 2)}"
        )
    return res


def paper_worked_numbers(config: EstimatorConfig) -> None:
    """§6.2: propagated σ of ρ at ρ = 0.95 m and of Z at Z = 0.1 m, with the paper's size statistics."""
    print("\n§6.2 worked numbers (eq. 14; tail 9 cm σ² 0.5 cm², body line 0.7 cm σ² 0.05 cm²; our camera f = 554 px):")
    f = CAMERA.fy
    fish = config.fish
    for label, d, z in (("range ρ = 0.95 m (on axis)", 0.95, 0.0), ("height Z = 0.10 m at 0.95 m", 0.95, 0.10)):
        l_t = f * fish.tail_len_m / d
        l_b = f * fish.body_width_m / d
        v = CAMERA.cy + f * z / d
        body_len = f * fish.body_line_len_m / d
        out = []
        for name, cfg_var in (("pixel noise + sizes + aspect", config), ("sizes only", None)):
            c = measurement_covariance(l_t, l_b, body_len, CAMERA, config)
            if cfg_var is None:
                c[:4, :4] = 0.0
                c[6, 6] = 0.0
            var_t = (f / l_t) ** 2 * c[4, 4] + (f * fish.tail_len_m / l_t**2) ** 2 * c[2, 2] + c[6, 6]
            var_b = (f / l_b) ** 2 * c[5, 5] + (f * fish.body_width_m / l_b**2) ** 2 * c[3, 3]
            gain = var_t / (var_t + var_b)
            x = np.array([CAMERA.cx, v, l_t, l_b, fish.tail_len_m, fish.body_width_m, 0.0])
            for g_name, g in (("fused", gain), ("tail only", 0.0), ("body only", 1.0), ("equal weights K = ½", 0.5)):
                cov = propagate(jacobian(x, CAMERA, g), c)
                sd = math.sqrt(cov[0, 0]) if z == 0.0 else math.sqrt(cov[2, 2])
                out.append(f"{name}, {g_name}: {sd:.3f} m")
        paper = "0.2 m" if z == 0.0 else "0.02 m"
        print(f"  {label}: paper {paper}; ours:")
        for item in out:
            print(f"      {item}")


def swim(
    seed: int, duration_s: float = 60.0, rate_hz: float = 20.0
) -> tuple[list[Any], list[RelativeTruth | None], list[int], list[float]]:
    """A seeded swim: the simulator's wandering fish, one frame per 1/rate_hz, seen from a vehicle that
    follows it with the visual-servo controller fed the *true* relative position (so the fish stays in
    view and what is measured is the estimator and the tracker, not the loop). Returns the estimator's
    observations, the truths (None when the fish is out of view) and the frame times in ns."""
    from processing import controller as ctl

    world = World(WorldConfig(seed=seed))
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=seed)
    plan = make_plan(EstimatorConfig(), CAMERA)
    obs: list[Any] = []
    truths: list[RelativeTruth | None] = []
    times: list[int] = []
    headings: list[float] = []
    cstate = ctl.initial_state()
    # the fish at 1 m, and the surge of the swims the figures were first taken on, whatever the controller's
    # tuning: the swims measure the estimator and the tracker, and must not change with the follower
    ccfg = ctl.ControllerConfig(
        desired_range_m=1.0, surge=ctl.PidGains(kp=0.9, ki=0.08, kd=0.0, i_limit=0.2, out_limit=0.8)
    )
    for k in range(int(duration_s * rate_hz)):
        t_ns = k * round(1e9 / rate_hz)
        truth = relative_truth(world)
        obs.append(plan.estimate(renderer.render(world)))
        truths.append(truth if truth.fish_in_view else None)
        times.append(t_ns)
        headings.append(world.vehicle.heading_deg)
        target = ctl.Target("tracking", truth.range_m, truth.bearing_deg, truth.z_m) if truth.fish_in_view else None
        cstate, out = ctl.step(cstate, ctl.ControlInput(t_ns, k, target, world.vehicle.heading_deg,
                                                        world.vehicle.depth_m), ccfg)  # fmt: skip
        world.step(1.0 / rate_hz, ThrusterCommand(out.port, out.starboard, out.vertical, 0.5))
    return obs, truths, times, headings


@dataclass(frozen=True)
class _TrackAsObservation:
    """A tracker output seen through :func:`evaluate`'s eyes: found while it has an estimate."""

    found: bool
    range_m: float
    bearing_deg: float
    z_m: float
    cov: np.ndarray


def track(observations: list[Any], times: list[int], headings: list[float]) -> list[_TrackAsObservation]:
    """Stage 7 over a swim: the Kalman tracker fed each frame's observation at its timestamp, with the
    vehicle's own turn (compass) taken out as the live pipeline does."""
    from processing import tracker
    from processing.config import RovlogConfig
    from processing.controller import wrap_deg

    state = tracker.initial_state(RovlogConfig().tracker)
    out = []
    for k, (o, t_ns) in enumerate(zip(observations, times, strict=True)):
        if k:
            state = tracker.ego_rotate(state, wrap_deg(headings[k] - headings[k - 1]))
        state, r = tracker.step(state, tracker.TrackInput(t_ns, k, o))
        has = r.status in ("tracking", "coasting") and r.range_m is not None
        if has:
            cov = np.diag([r.range_sd_m**2, r.bearing_sd_deg**2, r.z_sd_m**2])
            out.append(_TrackAsObservation(True, r.range_m, r.bearing_deg, r.z_m, cov))
        else:
            out.append(_TrackAsObservation(False, math.nan, math.nan, math.nan, np.full((3, 3), np.nan)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fish-frames", type=int, default=1000)
    ap.add_argument("--empty-frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    # ten fish, not three: the size and aspect errors are common to all frames of one fish, so a
    # calibration figure over three fish swings by ±15 points with the fish drawn
    ap.add_argument("--swims", type=int, default=10, help="seeded 60 s swims: estimator alone and after the tracker")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    config = EstimatorConfig()
    plan = make_plan(config, CAMERA)
    t0 = time.perf_counter()
    samples = make_frames(args.fish_frames, args.empty_frames, args.seed)
    t_render = time.perf_counter() - t0
    obs = []
    times = []
    for smp in samples:
        t1 = time.perf_counter()
        obs.append(plan.estimate(smp.image))
        times.append(time.perf_counter() - t1)
    truths = [s.truth for s in samples]
    print(f"rendered {len(samples)} frames in {t_render:.0f} s; estimator median {1e3 * statistics.median(times):.2f} ms/frame")
    evaluate(obs, truths, "all frames")
    for name, near in (("open water", False), ("vehicle near the bottom (seaweed)", True)):
        sel = [i for i, s in enumerate(samples) if s.near_bottom == near]
        evaluate([obs[i] for i in sel], [truths[i] for i in sel], name)
    # fish whose features come within 4 px of the border: the paper's "touching the border" limit
    near_edge = [i for i, smp in enumerate(samples) if smp.truth is not None and _near_border(smp.truth, 4.0)]
    clear = [i for i, smp in enumerate(samples) if smp.truth is not None and i not in set(near_edge)]
    det_clear = np.mean([obs[i].found for i in clear]) if clear else math.nan
    print(
        f"\nfish-in-view frames with every feature ≥ 4 px from the border: {len(clear)}, detected {100 * det_clear:.1f} %"
        f" ({len(near_edge)} frames have a feature within 4 px of the border)"
    )
    # the floor set by the fish-size prior alone (the estimator assumes the mean sizes)
    sizes = np.array([config.fish.tail_len_m / s.truth.tail_len_m - 1.0 for s in samples if s.truth is not None])
    print(f"\nfloor: range RMS from the tail-size spread alone (perfect measurement) {100 * np.sqrt(np.mean(sizes**2)):.1f} %")
    reasons: dict[str, int] = {}
    for o, t in zip(obs, truths, strict=True):
        if t is not None and not o.found:
            key = f"{o.stage}: {o.reason.split('(')[0].strip()[:60]}"
            reasons[key] = reasons.get(key, 0) + 1
    print("missed fish, by reason:")
    for k, v in sorted(reasons.items(), key=lambda kv: -kv[1]):
        print(f"  {v:4d}  {k}")
    paper_worked_numbers(config)
    # the same after the Kalman filter (stage 7), on seeded 60 s swims
    all_obs: list[Any] = []
    all_trk: list[Any] = []
    all_truths: list[RelativeTruth | None] = []
    for seed in range(args.swims):
        s_obs, s_truths, s_times, s_headings = swim(100 + seed)
        all_obs += s_obs
        all_trk += track(s_obs, s_times, s_headings)
        all_truths += s_truths
    if args.swims:
        evaluate(all_obs, all_truths, f"estimator alone, {args.swims} seeded 60 s swims")
        evaluate(all_trk, all_truths, f"after the Kalman tracker, the same {args.swims} swims")
        sizes = np.array([config.fish.tail_len_m / t.tail_len_m - 1.0 for t in all_truths if t is not None])
        print(f"floor: range RMS from these {args.swims} fish's tail sizes alone {100 * np.sqrt(np.mean(sizes**2)):.1f} %")


if __name__ == "__main__":
    main()
