"""Stage 6 — position from the monocular camera (seed 000, §5, eqs. 10–14).

Inputs are image measurements in full-resolution pixels; outputs are metres and degrees in the camera
frame (x right, y down, z forward; the observation's conventions, :mod:`processing.observation`).

* Feature scaling (eq. 10): ``D = k·f·L / l``. With the calibration in pixels ``k·f`` is the focal length
  in pixels; both features are vertical extents (the tail band's height, the body line's width), so it is
  ``f_y``. ``D`` is the distance of the feature's plane along the optical axis ("forward").
* Fusion (eqs. 11–12): ``D_k = D_t + K (D_b − D_t)``, ``K = σ_t² / (σ_t² + σ_b²)``, where σ_t², σ_b² are
  the variances of D_t and D_b from the fish-size variances σ_L² and the length measurement variances
  σ_l² (first order: σ_D² = (f/l)² σ_L² + (D/l)² σ_l²).
* Pinhole geometry (eq. 13, in its consistent form): at the centre point (u, v)::

      forward = D_k,  right = (u − c_x)/f_x · D_k,  down = (v − c_y)/f_y · D_k
      ρ = √(forward² + right²),  ψ = atan2(right, forward),  Z = down

* Error propagation (eq. 14): ``Σ = ∇f C ∇fᵀ`` with f: (u, v, l_t, l_b, L_t, L_b, δ_t) ↦ (ρ, ψ°, Z),
  C = diag(σ_u², σ_v², σ_lt², σ_lb², σ_Lt², σ_Lb², σ_δ²) and the fusion gain K held at its value (it
  is a weight computed from the variances, not a measurement); :func:`jacobian` gives ∇f analytically.

  Two terms model the fish's aspect α (its body axis off broadside), which the paper's broadside
  assumption ignores. The image tells |α| through the fish's proportions — the body line's image length
  l_line is foreshortened by cos α, the tail band's height l_t is not — so
  ``cos α̂ = (1 + k·s_p)·(l_line / l_t)·(L_t / L_line)`` (clipped to [0, 1]; L_line = ``body_line_len_m``,
  s_p = ``aspect_ratio_sd``, the proportions' spread between fish, k = ``aspect_broadside_sds`` of it
  given to broadside), and the
  terms use α_eff = max(``aspect_sd_deg``, α̂) (only ``aspect_sd_deg`` with ``aspect_from_image`` off):

  - δ_t, an additive offset of D_t: the tail band lies ``tail_offset_m`` behind the centre point along
    the body, so its depth differs from the centre's by tail_offset_m·sin α (σ_δ = tail_offset_m ·
    sin(aspect_sd));
  - a perspective term in σ_u: the image midpoint of a receding body line is not the image of its 3-D
    midpoint; the difference is l²·tan α / (4 f) for a line l pixels long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from processing.config import CameraModel, EstimatorConfig
from processing.segment import Rejection

__all__ = [
    "PositionEstimate",
    "depth_from_size",
    "depth_variance",
    "fuse_depths",
    "pinhole_position",
    "forward_model",
    "jacobian",
    "propagate",
    "propagate_diagonal",
    "measurement_covariance",
    "measurement_variances",
    "aspect_from_proportions_deg",
    "effective_aspect_deg",
    "estimate_position",
]

_DEG = 180.0 / math.pi


def depth_from_size(f_px: float, size_m: float, length_px: float) -> float:
    """Eq. 10: ``D = k·f·L / l`` with ``k·f = f_px`` (pixels), L in metres, l in pixels; D in metres."""
    return f_px * size_m / length_px  # eq. 10


def depth_variance(f_px: float, size_m: float, size_var_m2: float, length_px: float, length_var_px2: float) -> float:
    """Variance of eq. 10's D (m²) from the size variance (m²) and the length variance (px²), first order:
    ``(f/l)²·σ_L² + (f·L/l²)²·σ_l²``."""
    return (f_px / length_px) ** 2 * size_var_m2 + (f_px * size_m / length_px**2) ** 2 * length_var_px2


def fuse_depths(d_t: float, var_t: float, d_b: float, var_b: float) -> tuple[float, float, float]:
    """Eqs. 11–12: ``(D_k, var(D_k), K)`` with ``K = σ_t²/(σ_t² + σ_b²)``, ``D_k = D_t + K (D_b − D_t)``."""
    k = var_t / (var_t + var_b)  # eq. 12
    d_k = d_t + k * (d_b - d_t)  # eq. 11
    return d_k, (1.0 - k) ** 2 * var_t + k**2 * var_b, k


def pinhole_position(u: float, v: float, d: float, camera: CameraModel) -> tuple[float, float, float, float, float, float]:
    """Eq. 13 (consistent pinhole form): ``(forward, right, down, ρ, ψ_deg, Z)`` of the image point (u, v)
    at forward distance ``d`` (m)."""
    xn = (u - camera.cx) / camera.fx
    yn = (v - camera.cy) / camera.fy
    forward = d  # eq. 13: P_x = D_k
    right = xn * d  # eq. 13: P_y = p_u/(kf)·D_k
    down = yn * d  # eq. 13: Z = P_z = p_v/(kf)·D_k
    rho = math.hypot(forward, right)  # eq. 13: ρ = √(P_x² + P_y²)
    psi = math.degrees(math.atan2(right, forward))  # eq. 13: ψ = atan(p_u/(kf))
    return forward, right, down, rho, psi, down


def forward_model(x: np.ndarray, camera: CameraModel, gain: float) -> np.ndarray:
    """f(x) of eq. 14: x = (u, v, l_t, l_b, L_t, L_b, δ_t) (px, px, px, px, m, m, m) ↦ (ρ m, ψ deg, Z m),
    with the fusion gain K = ``gain`` held fixed; δ_t is an additive offset of the tail's depth."""
    u, v, l_t, l_b, big_lt, big_lb, delta = (float(a) for a in x)
    d_t = depth_from_size(camera.fy, big_lt, l_t) + delta
    d_b = depth_from_size(camera.fy, big_lb, l_b)
    d = d_t + gain * (d_b - d_t)
    _f, _r, _d, rho, psi, z = pinhole_position(u, v, d, camera)
    return np.array([rho, psi, z])


def jacobian(x: np.ndarray, camera: CameraModel, gain: float) -> np.ndarray:
    """∇f (3×7) of :func:`forward_model` at x, analytically."""
    u, v, l_t, l_b, big_lt, big_lb, delta = (float(a) for a in x)
    return _jacobian(u, v, l_t, l_b, big_lt, big_lb, delta, camera, gain)


def _jacobian(
    u: float, v: float, l_t: float, l_b: float, big_lt: float, big_lb: float, delta: float, camera: CameraModel,
    gain: float,
) -> np.ndarray:
    """:func:`jacobian` at x = (u, v, l_t, l_b, L_t, L_b, δ_t) given as floats. Its entries are computed as
    Python floats and the matrix built by one ``np.array`` (a float64 product is the same in Python and
    in numpy: the same values as filling a zero matrix with array products)."""
    f = camera.fy
    d_t = f * big_lt / l_t + delta
    d_b = f * big_lb / l_b
    d = d_t + gain * (d_b - d_t)
    xn = (u - camera.cx) / camera.fx
    yn = (v - camera.cy) / camera.fy
    sq = math.sqrt(1.0 + xn * xn)
    # ∂D/∂(l_t, l_b, L_t, L_b, δ_t)
    dd = (-(1.0 - gain) * f * big_lt / l_t**2, -gain * d_b / l_b, (1.0 - gain) * f / l_t, gain * f / l_b, 1.0 - gain)
    return np.array(
        [
            [d * xn / sq / camera.fx, 0.0, *(sq * e for e in dd)],  # ∂ρ/∂u; ∂ρ/∂D · ∂D/∂·
            [_DEG / (1.0 + xn * xn) / camera.fx, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # ∂ψ/∂u
            [0.0, d / camera.fy, *(yn * e for e in dd)],  # ∂Z/∂v; ∂Z/∂D · ∂D/∂·
        ]
    )


def propagate(jac: np.ndarray, cov_in: np.ndarray) -> np.ndarray:
    """Eq. 14: ``Σ = ∇f C ∇fᵀ`` (symmetrised)."""
    out = jac @ cov_in @ jac.T  # eq. 14
    return 0.5 * (out + out.T)


def propagate_diagonal(jac: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """Eq. 14 for a diagonal C = diag(``variances``): ``Σ = (∇f · c) ∇fᵀ`` (symmetrised)."""
    out = (jac * variances) @ jac.T  # eq. 14, C diagonal
    return 0.5 * (out + out.T)


def aspect_from_proportions_deg(l_t: float, body_len_px: float, config: EstimatorConfig) -> float:
    """|α̂| in degrees from the fish's image proportions: ``cos α̂ = (1 + k·s_p)·(l_line / l_t)·(L_t / L_line)``,
    the body line's image length against the tail band's height (the body line is foreshortened by
    cos α, the tail band is not), s_p = ``aspect_ratio_sd`` (the proportions' own spread), k =
    ``aspect_broadside_sds`` (how much of it is given to broadside); 0 when the line looks at least as
    long as a broadside one."""
    fish = config.fish
    if not (l_t > 0 and body_len_px > 0):
        return 90.0
    c = (body_len_px / l_t) * (fish.tail_len_m / fish.body_line_len_m)
    # k standard deviations of the proportions' spread are given to broadside: a fish whose line is
    # just short of nominal is not taken for a turned one
    c *= 1.0 + config.position.aspect_broadside_sds * config.position.aspect_ratio_sd
    return math.degrees(math.acos(min(1.0, max(0.0, c))))


def effective_aspect_deg(
    l_t: float, body_len_px: float, config: EstimatorConfig, aspect_hat_deg: float | None = None
) -> float:
    """α_eff = max(``aspect_sd_deg``, α̂) (module docstring); ``aspect_sd_deg`` alone when
    ``aspect_from_image`` is off. ``aspect_hat_deg``: α̂ when the caller has it."""
    pc = config.position
    if not pc.aspect_from_image:
        return pc.aspect_sd_deg
    if aspect_hat_deg is None:
        aspect_hat_deg = aspect_from_proportions_deg(l_t, body_len_px, config)
    return max(pc.aspect_sd_deg, aspect_hat_deg)


def measurement_covariance(
    l_t: float, l_b: float, body_len_px: float, camera: CameraModel, config: EstimatorConfig, lb_gain: float = 1.0
) -> np.ndarray:
    """C of eq. 14: diag(σ_u², σ_v², σ_lt², σ_lb², σ_Lt², σ_Lb², σ_δ²) in px² and m².

    ``lb_gain`` (dw/ds of the blur correction) scales the body width's pixel noise: near the blur's
    size, an error in the measured edge separation is amplified in the width.
    """
    return np.diag(measurement_variances(l_t, l_b, body_len_px, camera, config, lb_gain))


def measurement_variances(
    l_t: float,
    l_b: float,
    body_len_px: float,
    camera: CameraModel,
    config: EstimatorConfig,
    lb_gain: float = 1.0,
    aspect_hat_deg: float | None = None,
) -> tuple[float, float, float, float, float, float, float]:
    """The diagonal of :func:`measurement_covariance` (C is diagonal: the inputs are independent).
    ``aspect_hat_deg``: α̂ (:func:`aspect_from_proportions_deg`) when the caller has it."""
    pc, fish = config.position, config.fish
    aspect = effective_aspect_deg(l_t, body_len_px, config, aspect_hat_deg)
    tan_a = math.tan(math.radians(aspect))
    persp = body_len_px**2 * tan_a / (4.0 * camera.fx)
    var_u = pc.sigma_u_px**2 + (pc.sigma_u_frac * body_len_px) ** 2 + persp**2
    var_v = pc.sigma_v_px**2
    var_lt = pc.sigma_lt_px**2 + (pc.sigma_lt_frac * l_t) ** 2
    var_lb = (pc.sigma_lb_px * max(lb_gain, 1.0)) ** 2 + (pc.sigma_lb_frac * l_b) ** 2
    var_big_lt = fish.tail_len_var_cm2 * 1e-4
    var_big_lb = fish.body_width_var_cm2 * 1e-4
    # δ_t = ±tail_offset·sin α with mean β·tail_offset·sin α̂ among the fish found (tail_near_frac, applied
    # to D_t in estimate_position): what is left of the sign's spread is the variance (1 − β²)
    var_delta = (pc.tail_offset_m * math.sin(math.radians(aspect))) ** 2 * (1.0 - min(pc.tail_near_frac, 1.0) ** 2)
    return (var_u, var_v, var_lt, var_lb, var_big_lt, var_big_lb, var_delta)


@dataclass(frozen=True, slots=True)
class PositionEstimate:
    """Stage 6's output."""

    d_tail_m: float
    d_body_m: float
    var_tail_m2: float
    var_body_m2: float
    gain: float
    d_fused_m: float
    var_fused_m2: float
    forward_m: float
    right_m: float
    down_m: float
    range_m: float
    bearing_deg: float
    z_m: float
    cov: np.ndarray
    """3×3 covariance of (range_m, bearing_deg, z_m), eq. 14."""


def estimate_position(
    u: float,
    v: float,
    l_t: float,
    l_b: float,
    body_len_px: float,
    camera: CameraModel,
    config: EstimatorConfig,
    lb_gain: float = 1.0,
) -> PositionEstimate | Rejection:
    """Stage 6 from the centre point (u, v), the tail length l_t and body-line width l_b (px).

    Rejects (stage ``position``) non-positive lengths and tail/body depths that disagree by more than
    ``gate_sigmas`` combined standard deviations.
    """
    if not (l_t > 0 and l_b > 0 and math.isfinite(l_t) and math.isfinite(l_b)):
        return Rejection("position", f"non-positive feature length (l_t={l_t:.3g}, l_b={l_b:.3g} px)")
    fish = config.fish
    aspect_hat = aspect_from_proportions_deg(l_t, body_len_px, config)  # α̂: the covariance's and the offset's
    c = measurement_variances(l_t, l_b, body_len_px, camera, config, lb_gain, aspect_hat)
    f = camera.fy
    # the turned fish's tail band is nearer than its centre more often than not, among the fish found
    # (PositionConfig.tail_near_frac): E[δ_t] = β·tail_offset_m·sin α̂, α̂ from the image proportions
    shift = config.position.tail_near_frac * config.position.tail_offset_m * math.sin(math.radians(aspect_hat))
    d_t = depth_from_size(f, fish.tail_len_m, l_t) + shift  # eq. 10, plus the expected offset δ_t
    d_b = depth_from_size(f, fish.body_width_m, l_b)
    var_t = depth_variance(f, fish.tail_len_m, c[4], l_t, c[2]) + c[6]
    var_b = depth_variance(f, fish.body_width_m, c[5], l_b, c[3])
    gate = config.position.gate_sigmas * math.sqrt(var_t + var_b)
    if abs(d_t - d_b) > gate:
        return Rejection(
            "position",
            f"tail and body imply inconsistent ranges: D_t = {d_t:.2f} m, D_b = {d_b:.2f} m "
            f"(|ΔD| > {config.position.gate_sigmas:g}σ = {gate:.2f} m)",
        )
    d_k, var_k, gain = fuse_depths(d_t, var_t, d_b, var_b)
    forward, right, down, rho, psi, z = pinhole_position(u, v, d_k, camera)
    jac = _jacobian(u, v, l_t, l_b, fish.tail_len_m, fish.body_width_m, shift, camera, gain)
    cov = propagate_diagonal(jac, np.array(c))
    return PositionEstimate(
        d_tail_m=d_t,
        d_body_m=d_b,
        var_tail_m2=var_t,
        var_body_m2=var_b,
        gain=gain,
        d_fused_m=d_k,
        var_fused_m2=var_k,
        forward_m=forward,
        right_m=right,
        down_m=down,
        range_m=rho,
        bearing_deg=psi,
        z_m=z,
        cov=cov,
    )
