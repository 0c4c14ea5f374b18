"""Stage 2 (§4.2, eqs. 1–6): the oriented complex Gabor filter, its design, and its fast separable path."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hwlink.camera_model import NOMINAL_PRO_CAMERA
from hwlink.sim.render import Renderer
from hwlink.sim.world import VehicleState, place_fish
from processing import gabor, scaling, segment
from processing.config import NOMINAL_CAMERA, EstimatorConfig, GaborConfig


def _design(**kw: float) -> gabor.GaborDesign:
    return gabor.design_gabor(EstimatorConfig(gabor=GaborConfig(**kw)), NOMINAL_CAMERA)


def test_default_design_follows_from_the_fish_model_and_camera() -> None:
    d = _design()
    cfg = EstimatorConfig()
    f = NOMINAL_CAMERA.fy
    # level: the body line at 2 m is 1.94 px; halving once keeps it ≥ 0.9 px, twice would not
    assert d.level == 1
    assert d.narrowest_stripe_px == pytest.approx(f * 0.007 / 2.0 / 2.0)
    d_mid = math.sqrt(cfg.fish.range_min_m * cfg.fish.range_max_m)
    assert d.design_width_px == pytest.approx(f * 0.5 * (0.007 + 0.0095) / d_mid / 2.0)
    assert d.period_px == pytest.approx(2.0 * d.design_width_px)
    assert d.u0 == pytest.approx(d.v0)  # eq. 2 as printed: a 45° carrier
    assert d.a < d.b  # elongated along the carrier (x_r), narrow across it


def test_kernel_is_admissible_and_normalised() -> None:
    d = _design()
    k = gabor.gabor_kernel(d)
    assert k.dtype == np.complex128 and k.shape == (2 * d.half_size + 1,) * 2
    assert abs(k.sum()) < 1e-9  # zero mean: no response to the smooth backscatter
    # a dark stripe of the design width and unit contrast gives 1, vertical (tail) and horizontal (body)
    assert gabor.stripe_kernel_response(np.real(k), d.design_width_px, 90.0) == pytest.approx(1.0)
    assert gabor.stripe_kernel_response(np.real(k), d.design_width_px, 0.0) == pytest.approx(1.0, rel=1e-6)


def test_kernel_is_eq_5() -> None:
    """Spot values against eqs. 2–5 written out by hand (before normalisation and the zero-mean term)."""
    d = _design()
    g, env = gabor._raw_kernel(d)
    h = d.half_size
    x, y = 2.0, -1.0
    xr = x * math.cos(d.theta_rad) + y * math.sin(d.theta_rad)
    yr = -x * math.sin(d.theta_rad) + y * math.cos(d.theta_rad)
    w = math.exp(-math.pi * (d.a**2 * xr**2 + d.b**2 * yr**2))
    assert env[int(y) + h, int(x) + h] == pytest.approx(w)
    carrier = complex(math.cos(2 * math.pi * (d.u0 * x + d.v0 * y) + d.phase_rad), math.sin(2 * math.pi * (d.u0 * x + d.v0 * y) + d.phase_rad))
    mean = (env * np.exp(1j * (2 * np.pi * (d.u0 * np.arange(-h, h + 1)[None, :] + d.v0 * np.arange(-h, h + 1)[:, None]) + d.phase_rad))).sum() / env.sum()
    assert g[int(y) + h, int(x) + h] == pytest.approx(w * carrier - w * mean)


def test_per_axis_period_is_the_design_period() -> None:
    """Summed along y (what a long vertical stripe sees), the Gabor (eq. 5, before the zero-mean term)
    is a 1-D Gabor across x with envelope σ_x = sigma_per_period·Λ and period Λ: the design equations."""
    d = _design()
    d = dataclasses.replace(d.scaled(0), half_size=60)
    h = d.half_size
    x = np.arange(-h, h + 1, dtype=np.float64)
    xx, yy = np.meshgrid(x, x)
    ct, st = math.cos(d.theta_rad), math.sin(d.theta_rad)
    xr, yr = xx * ct + yy * st, -xx * st + yy * ct
    g = np.exp(-math.pi * (d.a**2 * xr**2 + d.b**2 * yr**2)) * np.cos(2 * math.pi * (d.u0 * xx + d.v0 * yy) + d.phase_rad)
    prof = g.sum(axis=0)
    model = np.exp(-(x**2) / (2 * d.sigma_px**2)) * np.cos(2 * math.pi * x / d.period_px + d.phase_rad)
    scale = float(np.dot(prof, model) / np.dot(model, model))
    np.testing.assert_allclose(prof, scale * model, atol=1e-6 * abs(scale) * h)
    # and across a horizontal stripe (summed along x), by the 45° symmetry
    np.testing.assert_allclose(g.sum(axis=1), prof, atol=1e-9 * h)


def _grating(theta_deg: float, period: float, size: int = 96) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    t = math.radians(theta_deg)
    return (0.5 + 0.5 * np.cos(2 * math.pi * (x * math.cos(t) + y * math.sin(t)) / period)).astype(np.float32)


@pytest.mark.parametrize("theta", [0.0, 30.0, 45.0, 90.0, 135.0])
def test_a_stripe_pattern_at_theta_responds_most_to_the_gabor_at_theta(theta: float) -> None:
    """θ is the direction of the pattern's wave vector and of the filter's carrier (and envelope axis)."""
    base = _design()
    period = 1.0 / math.hypot(base.u0, base.v0)  # the carrier's own wavelength
    img = _grating(theta, period)
    energies = {}
    for orient in range(0, 180, 15):
        o = math.radians(orient)
        f0 = math.hypot(base.u0, base.v0)
        d = dataclasses.replace(base, u0=f0 * math.cos(o), v0=f0 * math.sin(o), theta_rad=o)
        k, _env = gabor._raw_kernel(d)  # same envelope for all: compare unnormalised energies
        resp = gabor.response_complex_direct(img, k)[20:-20, 20:-20]
        energies[orient] = float(np.mean(np.abs(resp) ** 2))
    best = max(energies, key=lambda o: energies[o])
    assert best == int(theta) % 180


def test_separable_terms_reconstruct_the_kernel() -> None:
    d = _design()
    k = np.real(gabor.gabor_kernel(d))
    full = gabor.separable_terms(k, max_rank=k.shape[0], rel_tol=0.0)
    np.testing.assert_allclose(sum(np.outer(c, r) for c, r in full), k, atol=1e-6)
    cfg = EstimatorConfig().gabor
    terms = gabor.separable_terms(k, cfg.max_rank, cfg.svd_rel_tol)
    assert len(terms) == 3
    approx = sum(np.outer(c, r) for c, r in terms)
    assert np.abs(approx - k).max() < 0.05 * np.abs(k).max()
    for c, _r in terms:  # exactly even or odd (OpenCV's symmetric fast path)
        assert np.allclose(c, c[::-1]) or np.allclose(c, -c[::-1])
        assert not c.flags.writeable


def test_separable_path_is_exact_for_an_exactly_separable_kernel() -> None:
    """An isotropic envelope makes the 45° kernel exactly rank 3; the fast path then equals filter2D."""
    d = _design(envelope_aspect=1.0)
    k = np.real(gabor.gabor_kernel(d))
    terms = gabor.separable_terms(k[::-1, ::-1], 8, 1e-9)
    assert len(terms) == 3
    rng = np.random.default_rng(2)
    img = rng.random((60, 70)).astype(np.float32)
    np.testing.assert_allclose(gabor.response_separable(img, terms), gabor.response_direct(img, k), atol=1e-4)


def test_downsample_and_coordinates() -> None:
    g = np.zeros((8, 8), np.uint8)
    g[2:4, 4:6] = 200
    s = gabor.downsample(g, 1)
    assert s.shape == (4, 4) and s[1, 2] == 200 and s.sum() == 200
    assert gabor.level_to_full(2.0, 1) == pytest.approx(4.5)  # covers full-res pixels 4 and 5
    assert gabor.downsample(g, 0) is g


@pytest.fixture(scope="module")
def sim_frames() -> list[np.ndarray]:
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=4)
    out = []
    for k, (rng_m, b, depth) in enumerate(((0.8, 5.0, 2.0), (1.3, -12.0, 2.5), (1.8, 18.0, 5.0), (1.1, 0.0, 4.8))):
        veh = VehicleState(0.0, 0.0, depth, 0.7 * k, lights=0.5)
        fish = place_fish(veh, range_m=rng_m, bearing_deg=b, z_m=0.05, aspect_deg=8.0, tail_len_m=0.09, body_line_w_m=0.007)
        out.append(renderer.render_scene(veh, fish, 2.0 + 0.05 * k, 6.0))
    out.append(renderer.render_scene(VehicleState(1.0, 2.0, 5.2, 1.0), None, 3.0, 6.0))
    return out


def test_fast_path_mask_agrees_with_direct_filter2d(sim_frames: list[np.ndarray]) -> None:
    """The thresholded masks of the low-rank separable path and of the exact 2-D kernel (filter2D)."""
    cfg = EstimatorConfig()
    d = gabor.design_gabor(cfg, NOMINAL_CAMERA)
    k = gabor.gabor_kernel(d)
    terms = gabor.separable_terms(np.real(k)[::-1, ::-1], cfg.gabor.max_rank, cfg.gabor.svd_rel_tol)
    for frame in sim_frames:
        small = gabor.downsample(scaling.to_grey_u8(frame), d.level)
        img = scaling.scale_image(small, cfg.scaling)
        fast = segment.threshold(gabor.response_separable(img, terms), cfg.threshold.tau).astype(bool)
        direct = segment.threshold(gabor.response_direct(img, np.real(k)), cfg.threshold.tau).astype(bool)
        iou = np.logical_and(fast, direct).sum() / max(1, np.logical_or(fast, direct).sum())
        assert iou >= 0.9, iou


def test_real_part_of_the_complex_response_is_the_fast_response(sim_frames: list[np.ndarray]) -> None:
    cfg = EstimatorConfig()
    d = gabor.design_gabor(cfg, NOMINAL_CAMERA)
    k = gabor.gabor_kernel(d)
    img = scaling.scale_image(gabor.downsample(scaling.to_grey_u8(sim_frames[0]), d.level), cfg.scaling)
    np.testing.assert_allclose(np.real(gabor.response_complex_direct(img, k)), gabor.response_direct(img, np.real(k)), atol=1e-5)
