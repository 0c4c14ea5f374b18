"""Speed of the single-frame estimator (seed 000, §4–5) on 640×480 simulator frames, one thread.

Prints figures; asserts nothing. ``.venv/bin/python bench/estimator_speed.py [--frames 80] [--repeat 5]``.

* the median time per frame of stages 1–6 (``EstimatorPlan.estimate``), ``cv2.setNumThreads(1)``, on
  grey uint8 frames — as the live loop and replay feed them: grey, decoded from the log's JPEG — and,
  on the next line, on the same frames as BGR (which adds the ``cv2.cvtColor`` to grey);
* each stage's share (the stages timed one by one, as the estimator calls them, on the grey frames);
* the ratio to the paper's 20 Hz frame rate (a 50 ms budget);
* a baseline in the same process: a straightforward OpenCV version of stages 1–3 — full-resolution
  float greyscale, ``cv2.normalize`` stretch, ``cv2.equalizeHist``, the same Gabor design as a 31×31
  complex kernel applied with two ``cv2.filter2D`` (real and imaginary part, eq. 6), threshold of the
  real part — followed by the same stages 4–6.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwlink.camera_model import NOMINAL_PRO_CAMERA  # noqa: E402
from hwlink.sim.render import Renderer  # noqa: E402
from hwlink.sim.world import VehicleState, place_fish, truth_from_states  # noqa: E402
from processing import features, gabor, scaling, segment  # noqa: E402
from processing.config import CameraModel, EstimatorConfig  # noqa: E402
from processing.estimator import EstimatorPlan, check_image, make_plan  # noqa: E402
from processing.position import estimate_position  # noqa: E402

CAMERA = CameraModel.from_intrinsics(NOMINAL_PRO_CAMERA)
STAGE_NAMES = ("1 scaling", "2 gabor", "3 threshold", "4 segmentation", "5 features", "6 position")


def frames(n: int, seed: int = 3) -> list[np.ndarray]:
    """Simulator frames: a fish at 0.4–2 m in most (a third near the weedy bottom), some fish-free."""
    rng = np.random.default_rng(seed)
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=seed)
    out: list[np.ndarray] = []
    k = 0
    while len(out) < n:
        k += 1
        near = k % 3 == 0
        veh = VehicleState(float(k), 0.0, 4.8 if near else 2.0, float(rng.uniform(0, 6.28)), lights=0.5)
        if k % 8 == 0:
            out.append(renderer.render_scene(veh, None, 0.05 * k, 6.0))
            continue
        fish = place_fish(
            veh,
            range_m=float(rng.uniform(0.4, 2.0)),
            bearing_deg=float(rng.uniform(-20, 20)),
            z_m=float(rng.uniform(-0.2, 0.2)),
            aspect_deg=float(rng.uniform(-20, 20)),
            length_m=0.35,
            tail_len_m=0.09,
            body_line_w_m=0.007,
        )
        if truth_from_states(veh, fish).fish_in_view:
            out.append(renderer.render_scene(veh, fish, 0.05 * k, 6.0))
    return out


def staged(plan: EstimatorPlan, image: np.ndarray, times: list[float]) -> None:
    """The estimator's stages one by one (as ``estimator._run`` calls them), adding each one's time."""
    cfg = plan.config
    t0 = time.perf_counter()
    img = check_image(image, plan.camera)
    grey = scaling.to_grey_u8(img)
    small = gabor.downsample(grey, plan.level)
    hist = scaling.grey_histogram(small)
    bounds = scaling.stretch_bounds(hist, cfg.scaling)
    scaled = scaling.apply_lut(small, scaling.scaling_lut(hist, cfg.scaling, bounds))
    t1 = time.perf_counter()
    response = gabor.response_separable(scaled, plan.terms)
    t2 = time.perf_counter()
    mask = segment.threshold(response, cfg.threshold.tau)
    t3 = time.perf_counter()
    seg = segment.segment(mask, plan.prior, cfg.segment, response)
    t4 = time.perf_counter()
    t5 = t6 = t4
    if not isinstance(seg, segment.Rejection):
        f = features.extract_features(grey, seg.mask, plan.level, seg.rows, seg.cols, cfg, plan.width_table)
        t5 = time.perf_counter()
        if not isinstance(f, segment.Rejection):
            length = math.dist(f.body_front, f.body_rear)
            estimate_position(f.centre[0], f.centre[1], f.l_tail_px, f.l_body_px, length, plan.camera, cfg, f.l_body_gain)
        t6 = time.perf_counter()
    for i, dt in enumerate((t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5)):
        times[i] += dt


def baseline(plan: EstimatorPlan, image: np.ndarray) -> float:
    """Stages 1–3 the straightforward way (full resolution, 31×31 complex filter2D), then stages 4–6 on
    the result brought to the plan's pyramid level. Returns the seconds taken."""
    cfg = plan.config
    d31 = replace(plan.design.scaled(0), half_size=15)
    kernel = gabor.gabor_kernel(d31)
    k_re = np.ascontiguousarray(np.real(kernel)[::-1, ::-1], dtype=np.float32)
    k_im = np.ascontiguousarray(np.imag(kernel)[::-1, ::-1], dtype=np.float32)
    t0 = time.perf_counter()
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    stretched = cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX)
    eq = cv2.equalizeHist(stretched).astype(np.float32) * np.float32(1.0 / 255.0)
    re = cv2.filter2D(eq, cv2.CV_32F, k_re)
    _im = cv2.filter2D(eq, cv2.CV_32F, k_im)  # eq. 6's imaginary part, as a direct implementation has it
    mask_full = (re > cfg.threshold.tau).astype(np.uint8)
    mask = cv2.resize(mask_full, (mask_full.shape[1] >> plan.level, mask_full.shape[0] >> plan.level), interpolation=cv2.INTER_NEAREST)
    resp = cv2.resize(re, (mask.shape[1], mask.shape[0]), interpolation=cv2.INTER_AREA)
    seg = segment.segment(mask, plan.prior, cfg.segment, resp)
    if not isinstance(seg, segment.Rejection):
        f = features.extract_features(grey, seg.mask, plan.level, seg.rows, seg.cols, cfg, plan.width_table)
        if not isinstance(f, segment.Rejection):
            estimate_position(f.centre[0], f.centre[1], f.l_tail_px, f.l_body_px, 100.0, plan.camera, cfg, f.l_body_gain)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=80)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    plan = make_plan(EstimatorConfig(), CAMERA)
    imgs = frames(args.frames)
    greys = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in imgs]
    for im, g in zip(imgs, greys, strict=True):  # warm-up
        plan.estimate(im)
        plan.estimate(g)
    per_frame: list[float] = []
    per_frame_bgr: list[float] = []
    base: list[float] = []
    stage_t = [0.0] * 6
    for _ in range(args.repeat):
        for im, g in zip(imgs, greys, strict=True):
            t0 = time.perf_counter()
            plan.estimate(g)
            t1 = time.perf_counter()
            plan.estimate(im)
            per_frame_bgr.append(time.perf_counter() - t1)
            per_frame.append(t1 - t0)
            staged(plan, g, stage_t)
        for im in imgs[: max(1, len(imgs) // 4)]:
            base.append(baseline(plan, im))
    med = statistics.median(per_frame)
    p90 = float(np.percentile(per_frame, 90))
    med_bgr = statistics.median(per_frame_bgr)
    p90_bgr = float(np.percentile(per_frame_bgr, 90))
    print(f"{len(imgs)} frames × {args.repeat}, 640×480, cv2.setNumThreads(1), pyramid level {plan.level}")
    print(
        f"estimator (stages 1–6), grey uint8 input (as the live loop and replay feed them: grey, decoded from "
        f"the log's JPEG): median {1e3 * med:.2f} ms/frame (p90 {1e3 * p90:.2f} ms), {1.0 / med:.0f} frames/s"
    )
    print(
        f"  BGR uint8 input (includes cv2.cvtColor to grey): median {1e3 * med_bgr:.2f} ms/frame "
        f"(p90 {1e3 * p90_bgr:.2f} ms), {1.0 / med_bgr:.0f} frames/s"
    )
    print(f"  target ≤ 2 ms (≥ 500 frames/s); the paper's 20 Hz leaves 50 ms: {0.05 / med:.0f}× real time")
    total = sum(stage_t)
    print("  stage shares (grey input, stages timed one by one):")
    for name, t in zip(STAGE_NAMES, stage_t, strict=True):
        print(f"    {name:16s} {100 * t / total:5.1f} %  ({1e3 * t / (args.repeat * len(imgs)):.3f} ms/frame)")
    bmed = statistics.median(base)
    print(
        f"baseline (full-res stretch + equalizeHist + 31×31 complex filter2D, same stages 4–6): "
        f"median {1e3 * bmed:.2f} ms/frame — {bmed / med:.1f}× the estimator"
    )


if __name__ == "__main__":
    main()
