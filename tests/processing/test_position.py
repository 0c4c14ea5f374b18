"""Stage 6 (§5, eqs. 10–14) against hand-computed values, and the Jacobian against finite differences."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from processing import position
from processing.config import NOMINAL_CAMERA, EstimatorConfig, PositionConfig
from processing.segment import Rejection

CAM = NOMINAL_CAMERA
CFG = EstimatorConfig()


def test_eq10_by_hand() -> None:
    # a 9 cm tail 52.48 px tall, f = 554 px: D = 554 · 0.09 / 52.48 = 0.95 m
    assert position.depth_from_size(554.0, 0.09, 52.48) == pytest.approx(0.950076, rel=1e-6)
    assert position.depth_from_size(554.0, 0.007, 3.878) == pytest.approx(1.0000, rel=1e-3)


@settings(max_examples=50, deadline=None)
@given(l_px=st.floats(2.0, 500.0), k=st.floats(0.1, 10.0))
def test_depth_scales_as_one_over_l(l_px: float, k: float) -> None:
    d1 = position.depth_from_size(554.0, 0.09, l_px)
    d2 = position.depth_from_size(554.0, 0.09, k * l_px)
    assert d2 == pytest.approx(d1 / k, rel=1e-12)


def test_depth_variance_first_order() -> None:
    # σ_D² = (f/l)² σ_L² + (f L / l²)² σ_l²
    v = position.depth_variance(554.0, 0.09, 0.5e-4, 52.48, 0.25)
    assert v == pytest.approx((554 / 52.48) ** 2 * 0.5e-4 + (554 * 0.09 / 52.48**2) ** 2 * 0.25)


def test_eq11_eq12_by_hand() -> None:
    d_k, var_k, k = position.fuse_depths(1.0, 0.01, 1.3, 0.04)
    assert k == pytest.approx(0.2)  # σ_t²/(σ_t² + σ_b²)
    assert d_k == pytest.approx(1.06)  # D_t + K (D_b − D_t)
    assert var_k == pytest.approx(0.008)  # σ_t² σ_b² / (σ_t² + σ_b²)


def test_eq13_by_hand() -> None:
    # 100 px right and 50 px below the principal point, 2 m ahead
    u, v = CAM.cx + 100.0, CAM.cy + 50.0
    forward, right, down, rho, psi, z = position.pinhole_position(u, v, 2.0, CAM)
    assert forward == 2.0
    assert right == pytest.approx(100.0 / 554.0 * 2.0)
    assert down == pytest.approx(50.0 / 554.0 * 2.0) and z == down
    assert rho == pytest.approx(math.hypot(2.0, 200.0 / 554.0))
    assert psi == pytest.approx(math.degrees(math.atan2(100.0, 554.0)))
    # at the image centre: straight ahead
    assert position.pinhole_position(CAM.cx, CAM.cy, 1.0, CAM)[3:] == (1.0, 0.0, 0.0)


POINTS = [
    np.array([CAM.cx, CAM.cy, 52.48, 3.878, 0.09, 0.007, 0.0]),
    np.array([100.0, 400.0, 30.0, 2.5, 0.085, 0.006, 0.01]),
    np.array([600.0, 20.0, 120.0, 9.0, 0.095, 0.008, -0.02]),
]


@pytest.mark.parametrize("x", POINTS)
@pytest.mark.parametrize("gain", [0.0, 0.06, 0.5, 1.0])
def test_eq14_jacobian_matches_finite_differences(x: np.ndarray, gain: float) -> None:
    jac = position.jacobian(x, CAM, gain)
    assert jac.shape == (3, 7)
    num = np.zeros_like(jac)
    for j in range(x.size):
        h = 1e-6 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        num[:, j] = (position.forward_model(xp, CAM, gain) - position.forward_model(xm, CAM, gain)) / (2 * h)
    np.testing.assert_allclose(jac, num, rtol=1e-6, atol=1e-7)


def test_eq14_propagation() -> None:
    x = POINTS[1]
    jac = position.jacobian(x, CAM, 0.1)
    c = np.diag([1.0, 2.0, 0.3, 0.2, 1e-4, 2e-6, 1e-4])
    cov = position.propagate(jac, c)
    np.testing.assert_allclose(cov, jac @ c @ jac.T)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) >= -1e-15)
    # the bearing depends on u only: its variance is (∂ψ/∂u)² σ_u²
    xn = (x[0] - CAM.cx) / CAM.fx
    assert cov[1, 1] == pytest.approx((math.degrees(1.0) / (1 + xn**2) / CAM.fx) ** 2 * 1.0)


def test_paper_worked_numbers_with_sizes_only() -> None:
    """§6.2's statistics at 0.95 m: σ_t = 0.95·√0.5/9, σ_b = 0.95·√0.05/0.7; fused σ = (σ_t⁻² + σ_b⁻²)^-½."""
    d = 0.95
    l_t, l_b = 554.0 * 0.09 / d, 554.0 * 0.007 / d
    x = np.array([CAM.cx, CAM.cy, l_t, l_b, 0.09, 0.007, 0.0])
    c = np.diag([0.0, 0.0, 0.0, 0.0, 0.5e-4, 0.05e-4, 0.0])
    s_t, s_b = d * math.sqrt(0.5) / 9.0, d * math.sqrt(0.05) / 0.7
    gain = s_t**2 / (s_t**2 + s_b**2)
    cov = position.propagate(position.jacobian(x, CAM, gain), c)
    assert math.sqrt(cov[0, 0]) == pytest.approx(1.0 / math.sqrt(s_t**-2 + s_b**-2), rel=1e-9)
    assert math.sqrt(cov[0, 0]) == pytest.approx(0.0725, abs=5e-4)


def test_estimate_position_on_axis() -> None:
    pe = position.estimate_position(CAM.cx, CAM.cy, 554 * 0.09 / 1.2, 554 * 0.007 / 1.2, 100.0, CAM, CFG)
    assert not isinstance(pe, Rejection)
    assert pe.d_tail_m == pytest.approx(1.2) and pe.d_body_m == pytest.approx(1.2)
    assert pe.d_fused_m == pytest.approx(1.2) and pe.range_m == pytest.approx(1.2)
    assert pe.bearing_deg == pytest.approx(0.0, abs=1e-12) and pe.z_m == pytest.approx(0.0, abs=1e-12)
    assert 0.0 < pe.gain < 0.2  # the body line's 32 % size spread gives it little weight
    sd = np.sqrt(np.diag(pe.cov))
    assert sd[0] == pytest.approx(math.sqrt(pe.var_fused_m2), rel=0.02)  # on axis ρ = D


def test_inconsistent_ranges_are_rejected() -> None:
    l_t, l_b = 554 * 0.09 / 1.0, 554 * 0.007 / 0.3  # the tail says 1 m, the body line 0.3 m
    pe = position.estimate_position(CAM.cx, CAM.cy, l_t, l_b, 100.0, CAM, CFG)
    assert isinstance(pe, Rejection) and pe.stage == "position" and "inconsistent" in pe.reason
    loose = dataclasses.replace(CFG, position=PositionConfig(gate_sigmas=100.0))
    assert not isinstance(position.estimate_position(CAM.cx, CAM.cy, l_t, l_b, 100.0, CAM, loose), Rejection)


@pytest.mark.parametrize(("l_t", "l_b"), [(0.0, 3.0), (50.0, -1.0), (float("nan"), 3.0)])
def test_non_positive_lengths_are_rejected(l_t: float, l_b: float) -> None:
    assert isinstance(position.estimate_position(CAM.cx, CAM.cy, l_t, l_b, 100.0, CAM, CFG), Rejection)


def test_measurement_covariance_terms() -> None:
    c = position.measurement_covariance(50.0, 4.0, 200.0, CAM, CFG, lb_gain=2.0)
    pc = CFG.position
    persp = 200.0**2 * math.tan(math.radians(pc.aspect_sd_deg)) / (4 * CAM.fx)
    assert c[0, 0] == pytest.approx(pc.sigma_u_px**2 + (pc.sigma_u_frac * 200) ** 2 + persp**2)
    assert c[3, 3] == pytest.approx((2.0 * pc.sigma_lb_px) ** 2 + (pc.sigma_lb_frac * 4.0) ** 2)
    assert c[4, 4] == pytest.approx(0.5e-4) and c[5, 5] == pytest.approx(0.05e-4)
    # δ_t's spread about its mean (tail_near_frac β): (tail_offset·sin α)²·(1 − β²)
    assert c[6, 6] == pytest.approx(
        (pc.tail_offset_m * math.sin(math.radians(pc.aspect_sd_deg))) ** 2 * (1 - pc.tail_near_frac**2)
    )


def test_aspect_from_proportions() -> None:
    fish = CFG.fish
    broadside_len = 60.0 * fish.body_line_len_m / fish.tail_len_m  # body line of a broadside fish, l_t = 60 px
    assert position.aspect_from_proportions_deg(60.0, broadside_len, CFG) == 0.0
    # within the proportions' own spread a short line still counts as broadside
    assert position.aspect_from_proportions_deg(60.0, 0.9 * broadside_len, CFG) == 0.0
    # ... up to k·s_p short; beyond, it is turned
    k_sp = CFG.position.aspect_broadside_sds * CFG.position.aspect_ratio_sd
    assert position.aspect_from_proportions_deg(60.0, 0.99 / (1 + k_sp) * broadside_len, CFG) > 0.0
    # a line foreshortened by cos 60°: α̂ = acos(0.5·(1 + k·s_p))
    a = position.aspect_from_proportions_deg(60.0, 0.5 * broadside_len, CFG)
    assert a == pytest.approx(math.degrees(math.acos(0.5 * (1 + k_sp))))
    assert position.aspect_from_proportions_deg(60.0, 0.0, CFG) == 90.0


def test_turned_fish_gets_the_aspect_terms_of_its_aspect() -> None:
    fish, pc = CFG.fish, CFG.position
    line = 60.0 * fish.body_line_len_m / fish.tail_len_m * 0.5  # turned ≈ 56°
    c_turned = position.measurement_covariance(60.0, 4.0, line, CAM, CFG)
    alpha = position.effective_aspect_deg(60.0, line, CFG)
    assert alpha > 50.0
    persp = line**2 * math.tan(math.radians(alpha)) / (4 * CAM.fx)
    assert c_turned[0, 0] == pytest.approx(pc.sigma_u_px**2 + (pc.sigma_u_frac * line) ** 2 + persp**2)
    assert c_turned[6, 6] == pytest.approx(
        (pc.tail_offset_m * math.sin(math.radians(alpha))) ** 2 * (1 - pc.tail_near_frac**2)
    )
    # switched off: the fixed prior spread, whatever the proportions
    off = dataclasses.replace(CFG, position=dataclasses.replace(pc, aspect_from_image=False))
    assert position.effective_aspect_deg(60.0, line, off) == pc.aspect_sd_deg
    assert position.measurement_covariance(60.0, 4.0, line, CAM, off)[6, 6] < c_turned[6, 6]


def test_diagonal_propagation_equals_the_full_product() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        jac, c = rng.normal(size=(3, 7)), rng.random(7)
        np.testing.assert_allclose(position.propagate_diagonal(jac, c), position.propagate(jac, np.diag(c)), rtol=1e-12, atol=1e-15)
    c = position.measurement_variances(50.0, 4.0, 200.0, CAM, CFG, lb_gain=2.0)
    np.testing.assert_array_equal(np.diag(c), position.measurement_covariance(50.0, 4.0, 200.0, CAM, CFG, lb_gain=2.0))


def test_a_turned_fish_tail_depth_carries_the_expected_offset() -> None:
    """D_t = f·L_t/l_t + β·tail_offset·sin α̂ (α̂ from the proportions); β = 0 is eq. 10 alone, and a
    fish of nominal proportions (α̂ = 0) is not shifted."""
    fish, pc = CFG.fish, CFG.position
    l_t = CAM.fy * fish.tail_len_m / 1.2
    nominal_len = CAM.fy * fish.body_line_len_m / 1.2
    for body_len, expect_shift in ((nominal_len, False), (0.5 * nominal_len, True)):
        alpha = position.aspect_from_proportions_deg(l_t, body_len, CFG)
        l_b = CAM.fy * fish.body_width_m / 1.2
        est = position.estimate_position(320.0, 240.0, l_t, l_b, body_len, CAM, CFG)
        plain = position.estimate_position(
            320.0, 240.0, l_t, l_b, body_len, CAM,
            dataclasses.replace(CFG, position=dataclasses.replace(pc, tail_near_frac=0.0)),
        )  # fmt: skip
        assert not isinstance(est, Rejection) and not isinstance(plain, Rejection)
        assert plain.d_tail_m == pytest.approx(1.2)
        shift = pc.tail_near_frac * pc.tail_offset_m * math.sin(math.radians(alpha))
        assert est.d_tail_m == pytest.approx(1.2 + shift)
        assert (shift > 0.01) is expect_shift
