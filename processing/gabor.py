"""Stage 2 — texture by one oriented complex Gabor filter (seed 000, §4.2, eqs. 1–6).

The filter (eq. 5), for pixel offsets (x, y) from the kernel centre (x right, y down)::

    g(x, y) = K · exp(−π (a² x_r² + b² y_r²)) · exp(j (2π (u0 x + v0 y) + P))          (eqs. 1–5)
    x_r = x cos θ + y sin θ,   y_r = −x sin θ + y cos θ                                 (eq. 4)

made admissible (zero mean: the envelope times the kernel's mean over the envelope is subtracted, as
for a Morlet wavelet) so that the slowly varying backscatter gives no response. The response of an image
I is the convolution (eq. 6) ``I ⊗ Re g`` (and ``I ⊗ Im g``); stage 3 thresholds the real part only, so
the fast path computes only that.

Design (:func:`design_gabor`, derivation in docs/estimator.md). With the expected stripe widths in
pixels, f·w/D, over the configured range span:

* pyramid level ℓ: the coarsest at which the narrowest stripe (the body line at ``range_max_m``) is still
  ``min_stripe_px`` wide;
* design width w̄ (pixels at level ℓ): the mean of the body-line and tail-band widths at the geometric
  mean range √(D_min·D_max);
* per-axis period Λ = ``period_per_width``·w̄, carrier (u0, v0) = (cos φ, sin φ)·√2/Λ with φ =
  ``carrier_deg``: for φ = 45° (eq. 2 as printed, u0 = v0) a horizontal and a vertical stripe both see a
  cosine of period Λ across them;
* envelope σ = ``sigma_per_period``·Λ, a = 1/(σ√(2π)) (so exp(−π a² x²) = exp(−x²/2σ²)),
  b = a/``envelope_aspect``, θ = ``envelope_deg``; phase P = ``phase_rad``;
* K normalises the real part so a dark stripe of width w̄ and unit contrast gives a response of 1.

The fast path (:func:`response_separable`) filters with a low-rank separable approximation of the real
kernel — its singular value decomposition, each term one ``cv2.sepFilter2D`` — at pyramid level ℓ. For
the default isotropic envelope the 45° kernel is exactly rank 3 (the complex carrier factorises in x
and y; the admissibility term adds one), so the approximation is exact to float rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from processing.config import CameraModel, EstimatorConfig

__all__ = [
    "GaborDesign",
    "design_gabor",
    "gabor_kernel",
    "separable_terms",
    "downsample",
    "level_to_full",
    "response_separable",
    "response_direct",
    "response_complex_direct",
    "stripe_kernel_response",
]


@dataclass(frozen=True, slots=True)
class GaborDesign:
    """The filter's parameters in pixels of pyramid level ``level`` (eqs. 2–5), and how they came about."""

    level: int
    """Pyramid level ℓ: the image is filtered at 1/2^ℓ of full resolution."""
    u0: float
    """Carrier frequency along x (cycles per pixel at level ℓ)."""
    v0: float
    """Carrier frequency along y (cycles per pixel at level ℓ)."""
    phase_rad: float
    """Carrier phase P."""
    a: float
    """Envelope scale along x_r (eq. 3), 1/px: σ_x = 1/(a√(2π))."""
    b: float
    """Envelope scale along y_r (eq. 3), 1/px."""
    theta_rad: float
    """Envelope rotation θ (eq. 4)."""
    half_size: int
    """Kernel half-size: the kernel is (2·half_size + 1)² pixels."""
    design_width_px: float
    """Design stripe width w̄ at level ℓ."""
    period_px: float
    """Per-axis period Λ at level ℓ."""
    sigma_px: float
    """Envelope standard deviation along x_r at level ℓ."""
    narrowest_stripe_px: float
    """Body line width at ``range_max_m``, at level ℓ."""

    @property
    def scale(self) -> int:
        """Full-resolution pixels per level-ℓ pixel, 2^ℓ."""
        return 1 << self.level

    def scaled(self, level: int) -> GaborDesign:
        """The same filter (in physical terms) for pyramid ``level`` (e.g. 0: full resolution)."""
        r = float(1 << self.level) / float(1 << level)
        sig = self.sigma_px * r
        return GaborDesign(
            level=level,
            u0=self.u0 / r,
            v0=self.v0 / r,
            phase_rad=self.phase_rad,
            a=self.a / r,
            b=self.b / r,
            theta_rad=self.theta_rad,
            half_size=max(1, math.ceil(self.half_size * r)),
            design_width_px=self.design_width_px * r,
            period_px=self.period_px * r,
            sigma_px=sig,
            narrowest_stripe_px=self.narrowest_stripe_px * r,
        )


def design_gabor(config: EstimatorConfig, camera: CameraModel) -> GaborDesign:
    """Derive the Gabor filter and its pyramid level from the fish model, the range span and the camera.

    Envelope: standard deviations σ_M along x_r and σ_m = ``envelope_aspect``·σ_M along y_r, rotated by θ
    (eq. 4), so its covariance has Σ_xx = σ_M² cos²θ + σ_m² sin²θ and Σ_xy = (σ_M² − σ_m²) sinθ cosθ.
    Summed along a vertical stripe, the kernel is a 1-D Gabor across it with envelope σ_x = √Σ_xx and
    frequency f_x = u0 + v0·Σ_xy/Σ_xx. The design sets σ_x = ``sigma_per_period``·Λ and f_x = 1/Λ; by the
    symmetry of the 45° default the same holds across a horizontal stripe. Axis-aligned stripes are
    attenuated by exp(−2π² v0² (Σ_yy − Σ_xy²/Σ_xx)) relative to a stripe perpendicular to the carrier.
    """
    fish, gc = config.fish, config.gabor
    f = camera.fy
    narrowest_full = f * fish.body_width_m / fish.range_max_m
    if gc.level >= 0:
        level = gc.level
    else:
        level = 0
        while level < gc.max_level and narrowest_full / float(1 << (level + 1)) >= gc.min_stripe_px:
            level += 1
    scale = float(1 << level)
    d_mid = math.sqrt(fish.range_min_m * fish.range_max_m)
    w_bar = f * 0.5 * (fish.body_width_m + fish.tail_band_width_m) / d_mid / scale
    period = gc.period_per_width * w_bar
    sigma_x = gc.sigma_per_period * period
    r = gc.envelope_aspect
    th = math.radians(gc.envelope_deg)
    ct, st = math.cos(th), math.sin(th)
    sigma_major = sigma_x / math.sqrt(ct * ct + r * r * st * st)
    sigma_minor = r * sigma_major
    sxx = sigma_major**2 * ct * ct + sigma_minor**2 * st * st
    sxy = (sigma_major**2 - sigma_minor**2) * st * ct
    phi = math.radians(gc.carrier_deg)
    denom = math.cos(phi) + math.sin(phi) * sxy / sxx
    if not denom > 1e-6:
        raise ValueError("estimator.gabor: carrier and envelope angles give no response across a vertical stripe")
    f0 = 1.0 / (period * denom)
    a = 1.0 / (sigma_major * math.sqrt(2.0 * math.pi))
    b = 1.0 / (sigma_minor * math.sqrt(2.0 * math.pi))
    return GaborDesign(
        level=level,
        u0=f0 * math.cos(phi),
        v0=f0 * math.sin(phi),
        phase_rad=gc.phase_rad,
        a=a,
        b=b,
        theta_rad=th,
        half_size=max(1, math.ceil(gc.half_size_sigmas * sigma_major)),
        design_width_px=w_bar,
        period_px=period,
        sigma_px=sigma_x,
        narrowest_stripe_px=narrowest_full / scale,
    )


def _raw_kernel(d: GaborDesign) -> tuple[np.ndarray, np.ndarray]:
    """Unnormalised admissible complex kernel and its envelope, (2h+1)² each; index [y + h, x + h]."""
    h = d.half_size
    x = np.arange(-h, h + 1, dtype=np.float64)
    xx, yy = np.meshgrid(x, x)
    ct, st = math.cos(d.theta_rad), math.sin(d.theta_rad)
    xr = xx * ct + yy * st  # eq. 4
    yr = -xx * st + yy * ct
    env = np.exp(-math.pi * (d.a**2 * xr**2 + d.b**2 * yr**2))  # eq. 3 (K applied below)
    carrier = np.exp(1j * (2.0 * math.pi * (d.u0 * xx + d.v0 * yy) + d.phase_rad))  # eq. 2
    g = env * carrier  # eqs. 1, 5
    g = g - env * (g.sum() / env.sum())  # admissibility: zero mean
    return g, env


def stripe_kernel_response(kernel: np.ndarray, width_px: float, angle_deg: float = 90.0) -> float:
    """Centre response of ``kernel`` (real, (2h+1)², correlation form) to an infinitely long dark stripe of
    unit contrast (value −1 on the stripe, 0 elsewhere, exact pixel coverage) of the given width, whose
    direction is ``angle_deg`` from the +u axis (90: vertical, 0: horizontal)."""
    h = kernel.shape[0] // 2
    x = np.arange(-h, h + 1, dtype=np.float64)
    xx, yy = np.meshgrid(x, x)
    t = math.radians(angle_deg)
    dist = -xx * math.sin(t) + yy * math.cos(t)  # signed distance across the stripe
    # coverage of each pixel by the stripe, by 8×8 supersampling
    sub = (np.arange(8) + 0.5) / 8.0 - 0.5
    cov = np.zeros_like(xx)
    for sy in sub:
        for sx in sub:
            dd = dist + (-sx * math.sin(t) + sy * math.cos(t))
            cov += np.abs(dd) <= width_px / 2.0
    cov /= 64.0
    return float(-(cov * kernel).sum())


def gabor_kernel(d: GaborDesign) -> np.ndarray:
    """The complex kernel g (eq. 5) as complex128 (2h+1)², index [y + h, x + h], with K set so that the
    real part's response to a dark vertical stripe of width ``d.design_width_px`` and unit contrast is 1."""
    g, _env = _raw_kernel(d)
    k = stripe_kernel_response(np.real(g), d.design_width_px, 90.0)
    if not abs(k) > 1e-12:
        raise ValueError("Gabor design gives no response to its design stripe; check gabor config")
    return g / k


def separable_terms(
    kernel: np.ndarray, max_rank: int, rel_tol: float
) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Low-rank separable approximation of a real 2-D kernel by its SVD: ``kernel ≈ Σ col_i · row_iᵀ``.

    Returns ``(col_i, row_i)`` float32 vector pairs (read-only), for singular values above ``rel_tol``
    times the largest, at most ``max_rank`` of them.
    """
    k = np.asarray(kernel, dtype=np.float64)
    u, s, vt = np.linalg.svd(k)
    keep = [i for i in range(min(max_rank, s.size)) if s[i] > rel_tol * s[0]]
    centro = bool(np.allclose(k, k[::-1, ::-1], atol=1e-12 * float(np.abs(k).max())))
    terms = []
    for i in keep:
        ci, ri = u[:, i] * math.sqrt(s[i]), vt[i, :] * math.sqrt(s[i])
        if centro:
            # a centrosymmetric kernel has even or odd singular vectors: make them exactly so (OpenCV
            # then takes its faster symmetric/antisymmetric filter path)
            sg = 1.0 if float(np.dot(ci, ci[::-1])) >= 0 else -1.0
            ci = 0.5 * (ci + sg * ci[::-1])
            ri = 0.5 * (ri + sg * ri[::-1])
        col = ci.astype(np.float32)
        row = ri.astype(np.float32)
        col.setflags(write=False)
        row.setflags(write=False)
        terms.append((col, row))
    return tuple(terms)


def downsample(grey: np.ndarray, level: int) -> np.ndarray:
    """H×W(×C) uint8 → (H >> ℓ)×(W >> ℓ)(×C) uint8 by 2^ℓ × 2^ℓ box averaging (``INTER_AREA``).

    Level-ℓ pixel (i, j) covers full-resolution pixels [2^ℓ i, 2^ℓ (i+1)) × [2^ℓ j, 2^ℓ (j+1)): its centre
    is at full-resolution coordinate 2^ℓ (i + ½) − ½ (:func:`level_to_full`).
    """
    if level == 0:
        return grey
    s = 1 << level
    h, w = grey.shape[0] // s, grey.shape[1] // s
    return cv2.resize(grey[: h * s, : w * s], (w, h), interpolation=cv2.INTER_AREA)


def level_to_full(coord: float | np.ndarray, level: int) -> float | np.ndarray:
    """A level-ℓ pixel coordinate (pixel centres at integers) in full-resolution pixels."""
    s = float(1 << level)
    return s * (coord + 0.5) - 0.5


def response_separable(image: np.ndarray, terms: tuple[tuple[np.ndarray, np.ndarray], ...]) -> np.ndarray:
    """Fast path: ``Σ sepFilter2D(image, row_i, col_i)`` — H×W float32 from H×W float32 (reflected borders).

    ``terms`` must come from :func:`separable_terms` of the *flipped* kernel (OpenCV correlates), as the
    estimator's plan does, so the result is the convolution of eq. 6.
    """
    out: np.ndarray | None = None
    for col, row in terms:
        r = cv2.sepFilter2D(image, cv2.CV_32F, row, col, borderType=cv2.BORDER_REFLECT_101)
        out = r if out is None else cv2.add(out, r, dst=out)
    if out is None:
        return np.zeros_like(image, dtype=np.float32)
    return out


def response_direct(image: np.ndarray, kernel_real: np.ndarray) -> np.ndarray:
    """Reference: ``I ⊗ Re g`` (eq. 6) with one non-separable ``cv2.filter2D``; H×W float32."""
    flipped = np.ascontiguousarray(kernel_real[::-1, ::-1], dtype=np.float32)
    return cv2.filter2D(image, cv2.CV_32F, flipped, borderType=cv2.BORDER_REFLECT_101)


def response_complex_direct(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Reference: both parts of eq. 6, ``I ⊗ Re g + j·I ⊗ Im g``, as H×W complex64 (two ``filter2D``)."""
    re = response_direct(image, np.real(kernel))
    im = response_direct(image, np.imag(kernel))
    return (re + 1j * im).astype(np.complex64)
