"""Configuration of the single-frame estimator (seed 000, §4–5) and its TOML file.

Every threshold and parameter of :mod:`processing.estimator` is a field of :class:`EstimatorConfig`, a
tree of frozen dataclasses whose defaults suit the simulator's camera (640×480, f = 554 px) and the
paper's fish statistics. Sizes carry their unit in the name (``_m`` metres, ``_px`` pixels of the
full-resolution frame unless said otherwise, ``_cm2`` square centimetres, ``_deg``/``_rad`` angles).

:func:`load_config` reads a TOML file holding an ``[estimator]`` and a ``[tracker]`` table (either may be
omitted: defaults); unknown keys are rejected with an error naming the key. :func:`to_toml_dict`,
:func:`dumps_toml`, :func:`canonical_json` and :func:`config_hash` give a canonical serialisation, so the
configuration a log was processed with can be stored next to it and compared by hash.

:class:`CameraModel` (pinhole intrinsics) lives here too, so ``processing`` needs nothing from ``hwlink``.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from processing.controller import ControllerConfig
from processing.tracker import TrackerConfig

__all__ = [
    "CameraModel",
    "NOMINAL_CAMERA",
    "FishModel",
    "ScalingConfig",
    "GaborConfig",
    "ThresholdConfig",
    "SegmentConfig",
    "FeatureConfig",
    "PositionConfig",
    "BlobConfig",
    "WindowConfig",
    "EstimatorConfig",
    "RovlogConfig",
    "load_config",
    "loads_config",
    "config_from_dict",
    "estimator_config_from_dict",
    "to_toml_dict",
    "dumps_toml",
    "canonical_json",
    "config_hash",
]


# --------------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CameraModel:
    """Pinhole intrinsics in pixels (OpenCV convention: u right, v down; camera x right, y down, z forward).

    Lens distortion is not modelled: undistort first if the calibration has any.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"CameraModel.{name} must be a positive int, got {v!r}")
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"CameraModel.{name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise ValueError(f"CameraModel focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_k(cls, width: int, height: int, k: Sequence[float]) -> CameraModel:
        """From a row-major 3×3 camera matrix ``K`` (e.g. ``foxglove.CameraCalibration.K``)."""
        kk = [float(x) for x in k]
        if len(kk) != 9:
            raise ValueError(f"K must have 9 elements (row-major 3×3), got {len(kk)}")
        return cls(int(width), int(height), kk[0], kk[4], kk[2], kk[5])

    @classmethod
    def from_intrinsics(cls, intr: Any) -> CameraModel:
        """From any object with ``width, height, fx, fy, cx, cy`` attributes (e.g. hwlink's intrinsics)."""
        return cls(int(intr.width), int(intr.height), intr.fx, intr.fy, intr.cx, intr.cy)


# The PRO-class camera's nominal calibration, which the simulator matches exactly.
NOMINAL_CAMERA = CameraModel(width=640, height=480, fx=554.0, fy=554.0, cx=319.5, cy=239.5)


# --------------------------------------------------------------------------------------------------
# The estimator's parameters
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FishModel:
    """What the estimator assumes about the fish (paper §6.2 statistics) and where it expects it.

    The two scaled features (eq. 10) are the caudal fin's dark base band, whose *height* is
    ``tail_len_m``, and the lateral band ("body line"), whose *width* (thickness) is ``body_width_m``.
    ``tail_band_width_m`` (the tail band's horizontal width) and ``body_line_len_m`` only shape the
    filter and the segmentation priors; they are never used to measure range.
    """

    tail_len_m: float = 0.09
    """Mean height of the tail's dark band, m (paper: 9 cm)."""
    tail_len_var_cm2: float = 0.5
    """Variance of that height across fish, cm² (paper: 0.5 cm²)."""
    body_width_m: float = 0.007
    """Mean width (thickness) of the body line, m (paper: 0.7 cm)."""
    body_width_var_cm2: float = 0.05
    """Variance of that width across fish, cm² (paper: 0.05 cm²)."""
    tail_band_width_m: float = 0.0095
    """Horizontal width of the tail's dark band, m (the simulator's: 18 % of a 5.25 cm fin)."""
    body_line_len_m: float = 0.21
    """Length of the body line, m (60 % of a 35 cm bass)."""
    range_min_m: float = 0.4
    """Nearest range the filter is designed for, m."""
    range_max_m: float = 2.0
    """Farthest range the filter is designed for, m."""


@dataclass(frozen=True, slots=True)
class ScalingConfig:
    """Stage 1 (§4.1): greyscale in [0, 1], linear stretch, histogram equalisation."""

    stretch_low_pct: float = 0.1
    """Percentile of the grey histogram mapped to 0 by the linear stretch."""
    stretch_high_pct: float = 99.9
    """Percentile mapped to 1 by the linear stretch."""
    equalize: bool = True
    """Apply histogram equalisation after the stretch (the paper does)."""
    clip_limit: float = 2.0
    """Contrast limit of the equalisation: histogram bins are clipped at ``clip_limit`` × the mean bin count
    and the excess spread evenly over all bins before the cumulative histogram is taken. 0 disables
    clipping (plain equalisation, as in the paper); see docs/estimator.md for why the default clips."""


@dataclass(frozen=True, slots=True)
class GaborConfig:
    """Stage 2 (§4.2, eqs. 1–6): one oriented complex Gabor filter, designed from the fish model.

    See :func:`processing.gabor.design_gabor` for how the pixel parameters are derived.
    """

    carrier_deg: float = 45.0
    """Direction of the carrier's wave vector (u0, v0) from the image +u axis, degrees (v down). 45° is
    eq. 2 as printed (u0 = v0): the one direction equally sensitive to the vertical tail band and the
    horizontal body line."""
    phase_rad: float = math.pi
    """Carrier phase P: π makes the real part's centre lobe negative, a matched detector for dark stripes."""
    period_per_width: float = 2.0
    """Per-axis carrier period Λ (the period seen across a horizontal or vertical stripe) in units of the
    design stripe width: 2 puts one stripe in the negative half-period."""
    sigma_per_period: float = 0.25
    """Envelope standard deviation along its major axis, in units of Λ. Larger σ narrows the frequency
    band but attenuates axis-aligned stripes by exp(−2π²σ²/Λ²) (0.45 at 0.2)."""
    envelope_aspect: float = 0.5
    """Ratio of the envelope's minor to major standard deviation (b/a of eq. 3); 1 = isotropic."""
    envelope_deg: float = 45.0
    """Envelope rotation θ (eq. 4), degrees; irrelevant when ``envelope_aspect`` is 1."""
    min_stripe_px: float = 0.9
    """The pyramid level is the coarsest at which the narrowest expected stripe (the body line at
    ``range_max_m``) is still at least this many pixels wide."""
    max_level: int = 3
    """Coarsest pyramid level allowed."""
    level: int = -1
    """Pyramid level to filter at; −1 derives it (see ``min_stripe_px``)."""
    half_size_sigmas: float = 2.4
    """Kernel half-size in envelope standard deviations."""
    max_rank: int = 3
    """Most separable terms kept from the kernel's singular value decomposition."""
    svd_rel_tol: float = 0.01
    """Singular values below this fraction of the largest are dropped."""


@dataclass(frozen=True, slots=True)
class ThresholdConfig:
    """Stage 3: the Gabor response (real part, phase P) is thresholded to a binary image."""

    tau: float = 0.2
    """Threshold in units of the response to a dark stripe of the design width and unit contrast."""


@dataclass(frozen=True, slots=True)
class SegmentConfig:
    """Stage 4 (§4.2.1): projection curve segmentation. Pixel counts are at the filter's pyramid level
    unless the name says ``_frac`` (a fraction of an expected size at that level)."""

    a_frac: float = 0.35
    """Threshold A of eq. 7 as a fraction of the tail band's expected width at ``range_max_m``: rows whose
    background-subtracted count exceeds A belong to the tail interval."""
    delta_frac: float = 0.5
    """δ of the slope test, as a fraction of the tail's half-height."""
    m_min: float = 1.0
    """m_min of the slope test: over δ rows either side of the body line, the tail's row histogram may
    change by at most m_min × its level + 3 pixels (|least-squares slope| × δ)."""
    spike_min_frac: float = 0.25
    """Smallest body-line spike in H_v (above the local background) as a fraction of the shortest expected
    body line (0.8 × ``body_line_len_m`` at ``range_max_m``)."""
    max_candidates: int = 5
    """Body-line spikes tried, strongest first; the first that yields a tail and a body plateau wins."""
    shear_max_deg: float = 8.0
    """Largest tilt of the projection direction for H_v, degrees: a fish away from the horizon at an
    aspect α appears tilted by about atan((Z/D)·sin α), up to ~8° in the expected poses."""
    shear_steps: int = 2
    """Projection directions each side of horizontal (0 = rows only, as in the paper)."""
    plateau_gap_px: int = 3
    """Largest gap (columns) bridged inside the body plateau."""
    plateau_min_frac: float = 0.4
    """Shortest body plateau, as a fraction of the shortest expected body line."""
    tail_window_frac: float = 0.3
    """How far inside a plateau end the tail spike is searched, as a fraction of the plateau length (the
    tail band crosses the body line's row, so the plateau's run often includes it)."""
    tail_reach_frac: float = 0.5
    """How far beyond a plateau end the tail spike is searched, as a fraction of the plateau length (the
    tail band lies 5–10 % of the body line's length past its end; the rest allows for a fragmented line)."""
    tail_min_height_frac: float = 0.35
    """Smallest tail spike (rows) as a fraction of the tail height expected from the plateau length."""
    tail_max_height_frac: float = 3.2
    """Largest tail spike (rows) as a fraction of the tail height expected from the plateau length
    (the plateau can be fragmented, so it may be much shorter than the body line, and a fish turned by α
    shows a body line shortened by cos α: 3.2 admits about 65° with a whole plateau)."""
    tail_rank_by_tier: bool = True
    """Rank tail candidates first by how well they end above and below the body line, then by strength
    (False: by strength first)."""
    second_tail_ratio: float = 0.7
    """A spike of plausible height at the other plateau end at least this fraction of the tail spike's
    strength (Gabor response summed over its pixels) is a second tail: the frame is rejected."""
    border_margin_px: int = 1
    """A fish whose intervals come within this many pixels of the image border is rejected."""


@dataclass(frozen=True, slots=True)
class FeatureConfig:
    """Stage 5 (§4.3): line fits and the sub-pixel lengths l_tail and l_body (full-resolution pixels)."""

    max_tail_tilt_deg: float = 15.0
    """A tail line farther than this from vertical is rejected."""
    max_body_tilt_deg: float = 20.0
    """A body line farther than this from horizontal is rejected."""
    tail_search_frac: float = 0.15
    """The tail band is looked for within this fraction of the body line's length past its rear end (the
    band is 5–10 % of it past the end on a bass); where that misses the tail spike, the spike's columns."""
    tilt_deadband_deg: float = 3.0
    """The tail band is taken as vertical (a camera without roll) unless both of its slope estimates tilt
    it the same way by more than this, degrees."""
    tail_centre_tol_frac: float = 0.1
    """A tail band whose mid-height is farther than this fraction of its height (+2 px) from the body
    line's extension is rejected (the band is centred on the body line)."""
    tail_ratio_min: float = 0.6
    """Smallest l_tail / (body line length) as a fraction of tail_len_m / body_line_len_m."""
    tail_ratio_max: float = 3.0
    """Largest l_tail / (body line length) as a fraction of tail_len_m / body_line_len_m. The body line
    is foreshortened by cos α at an aspect α, the tail band is not: 3.0 admits a fish turned up to about
    70° from broadside (2.0: 60°); the range then comes from the tail height and the body line's width,
    which do not foreshorten."""
    psf_sigma_px: float = 0.9
    """Standard deviation of the optics' point-spread function (Gaussian), used to correct the measured
    thickness of thin lines (the simulator: 0.8 px blur plus texture resampling)."""
    body_columns: int = 120
    """Columns sampled along the body line at most (every k-th column of a longer line)."""
    min_body_columns: int = 8
    """Fewest full-resolution columns with a valid band profile for a thickness measurement."""


@dataclass(frozen=True, slots=True)
class WindowConfig:
    """Not in the paper: the tracking window. While a confirmed track is being updated by whole
    detections, the next frame's stages 1–3 (scaling table aside) run only in a window around this
    frame's detection: its box (the segmentation's row and column intervals and both fitted lines) grown
    on every side by a margin. The Gabor response inside the window is the whole frame's, outside it
    zero, so the result differs from a whole-frame run only where something textured lay outside the
    window (then it is left out, as a tracking window should). A frame whose end-on blob the track took
    moves the window onto the blob's region (grown by the same margin). After a frame whose detection the
    track did not take (nothing found, gated), the window is kept, growing, for up to ``coast_frames``
    while the track is held; then, or once the track is dropped, the whole frame is searched again."""

    enabled: bool = True
    margin_frac: float = 1.0
    """Margin on each side, as a fraction of the box's larger side (the fish turning broadside)."""
    margin_min_px: float = 64.0
    """Smallest margin on each side, full-resolution pixels: the image motion between two frames at
    20 Hz of a fish darting off and the vehicle turning (64 px ≈ 6.6° at f = 550 px)."""
    coast_frames: int = 10
    """After a frame without a detection the held track takes, the window is kept (and grown) for at
    most this many frames (0.5 s at 20 Hz); then, or once the track is dropped, the whole frame."""
    grow_px: float = 16.0
    """How much the kept window grows on every side per frame without a detection, full-resolution pixels."""


@dataclass(frozen=True, slots=True)
class BlobConfig:
    """Not in the paper: the end-on fallback. A fish turned towards or away from the camera shows neither
    its tail band nor its body line (§4.3 needs a fish near broadside), yet its stripes still pass the
    Gabor threshold as a compact region. When stages 4–6 reject a frame, the estimator reports the
    largest 8-connected region of the thresholded response (:class:`processing.observation.Blob`): where
    the fish is in the image, without a range. The tracker applies it, as a bearing and elevation
    measurement, only to a confirmed track it falls within the gate of — never to start one."""

    enabled: bool = True
    min_area_px: float = 48.0
    """Smallest region kept, full-resolution pixels (12 pixels at pyramid level 1). Snow and weed leave
    specks of 1–6 level-1 pixels; an end-on fish at 2 m, 15–30."""
    sd_floor_px: float = 3.0
    """Standard deviation of the region's centroid, pixels, before the extent term."""
    sd_extent_frac: float = 0.35
    """Further standard deviation per pixel of the region's extent (its width for u, its height for v):
    the region may be the fish's head half or its tail half (simulated end-on fish: centroid within
    ±0.5 of the width of the fish's centre)."""
    lateral_sd_m: float = 0.025
    """Further standard deviation of where the fish's centre lies across the line of sight, m, at the
    region's range: the region of an end-on fish may be its near end alone, and that end lies off the
    centre by up to half the fish's length times the sine of its small angle off end-on. Ten seeded 60 s
    swims (bench/estimator_accuracy.py), 2,655 blobs: lateral error of the centroid median 1.8 cm, 68th
    percentile 2.4 cm, 95th 4.4 cm; with the pixel terms alone, 77 % of the bearing errors were within
    2σ (a heavy tail of narrow regions off the fish's centre), with 0.025 m 97 %."""
    height_m: float = 0.115
    """Height of the region a fish leaves in the mask, m: its range is f_y·height_m/h_px (h_px the
    region's height). The fish's height does not change as it turns about its vertical axis, unlike its
    length and area. Measured: median 0.115 m over 80 in-view end-on frames of a simulated dive, at
    1–1.8 m (shorter beyond: the region then misses the fish's edges)."""
    range_sd_frac: float = 0.3
    """Relative standard deviation of that range (measured: 0.26 in log range on the same frames)."""


@dataclass(frozen=True, slots=True)
class PositionConfig:
    """Stage 6 (§5, eqs. 10–14): feature scaling, fusion, pinhole geometry and error propagation."""

    sigma_u_px: float = 0.45
    """Standard deviation of the centre point's u, px."""
    sigma_u_frac: float = 0.004
    """Further standard deviation of u per pixel of body-line length (end-point errors grow with the
    line's image length); combined in quadrature with ``sigma_u_px`` and the aspect's perspective term
    (see :mod:`processing.position`)."""
    sigma_v_px: float = 0.35
    """Standard deviation of the centre point's v, px."""
    sigma_lt_px: float = 0.5
    """Standard deviation of the measured tail length l_t, px."""
    sigma_lt_frac: float = 0.01
    """Further relative standard deviation of l_t (quadrature)."""
    sigma_lb_px: float = 0.35
    """Standard deviation of the body line's measured edge separation, px; multiplied by the blur
    correction's gain dw/ds (≥ 1, large for lines near the blur's size) for the width l_b."""
    sigma_lb_frac: float = 0.08
    """Further relative standard deviation of l_b (quadrature)."""
    aspect_sd_deg: float = 10.0
    """Spread of the fish's aspect (body axis from broadside) the covariance allows for, degrees
    (uniform within ±20° has an rms of 11.5°)."""
    aspect_from_image: bool = True
    """Take the aspect terms' α from the fish's image proportions when that exceeds ``aspect_sd_deg``
    (:func:`processing.position.effective_aspect_deg`): a fish seen 40° off broadside gets the
    perspective and tail-depth uncertainty of 40°, not of 10°."""
    aspect_ratio_sd: float = 0.12
    """Relative spread of a fish's image proportions (body-line length over tail height) at broadside:
    the fish's length (σ 3 cm on 35 cm) and tail (σ √0.5 cm on 9 cm) vary independently, ≈ 12 %
    (measured: 0.124 on 301 simulated fish within 6° of broadside)."""
    aspect_broadside_sds: float = 1.645
    """How many ``aspect_ratio_sd`` of shortening are still taken for broadside: a fish is taken for a
    turned one only when its proportions are short of the nominal at the one-sided 95 % level (1.645).
    1.0 calls every sixth broadside fish turned, inflating its covariance (1000 fish frames within ±20°:
    height within 1σ 76.5 % at 1.0, 75.5 % at 1.645)."""
    tail_offset_m: float = 0.12
    tail_near_frac: float = 0.64
    """Expected tail-depth offset among the fish found, as a fraction β of ``tail_offset_m``·sin α̂ (α̂ from
    the image proportions): D_t += β·tail_offset_m·sin α̂. A fish turned with its tail away shows a
    smaller, fainter band and is found less often than one turned tail-near, so the found ones read
    closer: on ten seeded 120 s follower dives (17,000 measured frames, each dive's broadside error
    taken out) range was 2.5 % short at α̂ 10–20°, 4.7 % at 30–40°, 6 % at 50–70°; least squares gives
    β = 0.64. 0: the paper's unbiased δ_t."""
    """Distance along the body from the centre point to the tail band, m (0.34 of a 35 cm bass): the
    tail's depth differs from the centre's by this × sin(aspect)."""
    gate_sigmas: float = 3.0
    """Frames with |D_t − D_b| > gate_sigmas·√(σ_t² + σ_b²) are rejected as inconsistent."""


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Every parameter of the single-frame estimator, by stage."""

    fish: FishModel = field(default_factory=FishModel)
    scaling: ScalingConfig = field(default_factory=ScalingConfig)
    gabor: GaborConfig = field(default_factory=GaborConfig)
    threshold: ThresholdConfig = field(default_factory=ThresholdConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    position: PositionConfig = field(default_factory=PositionConfig)
    blob: BlobConfig = field(default_factory=BlobConfig)
    window: WindowConfig = field(default_factory=WindowConfig)

    def __post_init__(self) -> None:
        _validate(self, "estimator")
        f = self.fish
        if not 0.0 < f.range_min_m < f.range_max_m:
            raise ValueError("estimator.fish: need 0 < range_min_m < range_max_m")
        s = self.scaling
        if not 0.0 <= s.stretch_low_pct < s.stretch_high_pct <= 100.0:
            raise ValueError("estimator.scaling: need 0 <= stretch_low_pct < stretch_high_pct <= 100")
        if self.gabor.level < -1:
            raise ValueError("estimator.gabor.level must be -1 (derived) or >= 0")


DEFAULT_TRACKER = TrackerConfig(
    init_hits=2,
    blob_updates=True,
    range_scale_sd=0.075,
    velocity_tau_s=2.0,
    measurement_sd_floor=True,
    aspect_bias_deg=22.0,
    body_line_len_m=FishModel().body_line_len_m,
    replace_hits=3,
)
"""The tracker as rovlog runs it (``TrackerConfig()`` alone is the plain constant-velocity filter):

* ``init_hits = 2`` — a track starts from two consistent measurements, not one: a single bad
  measurement no longer starts a track far from the fish (seeded 60 s swims, bench/estimator_accuracy.py:
  range RMS of the track 26.7 % → 12.2 %, 99th percentile of |error| 164 % → 44 %);
* ``velocity_tau_s = 2`` — the velocity relaxes over 2 s while coasting (a nearly-constant-velocity,
  Gauss–Markov model): a fish that turned away is not extrapolated across the lake. Same swims, with the
  estimator admitting aspects to 70°: bearing RMS of the track 0.76° → 0.41°, range 13.0 % → 11.8 %;
* ``range_scale_sd = 0.075`` — the fish-size part of the range error is common to every frame and is not
  averaged away (:mod:`processing.tracker`, "Fish size"): range errors within 2σ 59 % → 98 %;
* ``measurement_sd_floor`` — no reported range or bearing σ below the latest measurement's own: a turning
  fish's errors persist over many frames and do not average away (within 1σ: range 43 % → 62 %,
  bearing 25 % → 49 %);
* ``aspect_bias_deg = 22`` — the bearing's perspective bias of a fish turned off broadside, whose sign no
  frame tells (:mod:`processing.tracker`, "Aspect"), is reported as a systematic term. Ten seeded 60 s
  swims: bearing within 1σ/2σ 41/89 % → 66/97 % (61/96 at 20°, 71/99 at 24°; a fish turning evenly
  through 0–70° has the RMS bias of 25°). ``body_line_len_m`` is the estimator's fish model's: keep the
  two equal when changing the fish;
* ``replace_hits = 3`` — three measurements in a row that the confirmed track's gate rejects, but that
  agree with one another, replace the track (:mod:`processing.tracker`, "Replacement"). A track pulled
  off its fish by coarse blob ranges (reading long while the fish came at the camera) had gated the fish
  until it was dropped, and the fish was gone. Closed loop (bench/closed_loop.py, with the blob's lateral
  σ): seeds 0–9 held 93.5 → 93.8 %, band 86.0 → 86.3 %, losses 18 → 14; seeds 10–19 held 82.0 → 92.3 %,
  losses 13 → 10.
"""


@dataclass(frozen=True, slots=True)
class RovlogConfig:
    """The processing configuration stored with a log: the estimator's, the tracker's and the controller's."""

    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    tracker: TrackerConfig = field(default_factory=lambda: DEFAULT_TRACKER)
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    def to_dict(self) -> dict[str, Any]:
        return to_toml_dict(self)

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> RovlogConfig:
        return config_from_dict(data)


# Fields that may be zero or negative (everything else numeric must be > 0).
_MAY_BE_ZERO = {
    ("ScalingConfig", "stretch_low_pct"),
    ("ScalingConfig", "clip_limit"),
    ("GaborConfig", "carrier_deg"),
    ("GaborConfig", "phase_rad"),
    ("GaborConfig", "envelope_deg"),
    ("GaborConfig", "level"),
    ("SegmentConfig", "border_margin_px"),
    ("SegmentConfig", "shear_max_deg"),
    ("SegmentConfig", "shear_steps"),
    ("PositionConfig", "sigma_u_frac"),
    ("PositionConfig", "sigma_lt_frac"),
    ("PositionConfig", "sigma_lb_frac"),
    ("PositionConfig", "tail_near_frac"),
    ("WindowConfig", "margin_frac"),
    ("WindowConfig", "margin_min_px"),
    ("WindowConfig", "coast_frames"),
    ("WindowConfig", "grow_px"),
}
_MAY_BE_NEGATIVE = {
    ("GaborConfig", "carrier_deg"),
    ("GaborConfig", "phase_rad"),
    ("GaborConfig", "envelope_deg"),
    ("GaborConfig", "level"),
}


def _validate(obj: Any, path: str) -> None:
    """Type-check and range-check every leaf of a config tree; raise ValueError naming the key."""
    hints = typing.get_type_hints(type(obj))
    for f in fields(obj):
        value = getattr(obj, f.name)
        key = f"{path}.{f.name}"
        typ = hints[f.name]
        if is_dataclass(typ):
            if not isinstance(value, typ):
                raise ValueError(f"{key} must be a {typ.__name__}, got {value!r}")
            _validate(value, key)
            continue
        cls_name = type(obj).__name__
        if typ is bool:
            if not isinstance(value, bool):
                raise ValueError(f"{key} must be true or false, got {value!r}")
            continue
        if typ is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{key} must be an integer, got {value!r}")
        elif typ is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{key} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{key} must be finite, got {value!r}")
            object.__setattr__(obj, f.name, float(value))
            value = float(value)
        else:  # pragma: no cover - every leaf is bool, int or float
            raise TypeError(f"{key}: unsupported config type {typ!r}")
        if (cls_name, f.name) in _MAY_BE_NEGATIVE:
            continue
        if (cls_name, f.name) in _MAY_BE_ZERO:
            if value < 0:
                raise ValueError(f"{key} must be >= 0, got {value!r}")
        elif value <= 0:
            raise ValueError(f"{key} must be > 0, got {value!r}")


# --------------------------------------------------------------------------------------------------
# TOML
# --------------------------------------------------------------------------------------------------


def _from_dict(cls: type, data: Mapping[str, Any], path: str) -> Any:
    if not isinstance(data, Mapping):
        raise ValueError(f"{path} must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ValueError(f"unknown config key {path}.{key} (known: {', '.join(sorted(known))})")
        typ = hints[key]
        kwargs[key] = _from_dict(typ, value, f"{path}.{key}") if is_dataclass(typ) else value
    return cls(**kwargs)


def estimator_config_from_dict(data: Mapping[str, Any]) -> EstimatorConfig:
    """An :class:`EstimatorConfig` from plain nested tables; missing keys take defaults."""
    return typing.cast(EstimatorConfig, _from_dict(EstimatorConfig, data, "estimator"))


def config_from_dict(data: Mapping[str, Any]) -> RovlogConfig:
    """A :class:`RovlogConfig` from ``{"estimator": {...}, "tracker": {...}}``; unknown keys raise."""
    if not isinstance(data, Mapping):
        raise ValueError(f"config must be a table, got {data!r}")
    for key in data:
        if key not in ("estimator", "tracker", "controller"):
            raise ValueError(f"unknown config key {key} (known: estimator, tracker, controller)")
    est = estimator_config_from_dict(data.get("estimator", {}))
    trk_data = data.get("tracker", {})
    if not isinstance(trk_data, Mapping):
        raise ValueError(f"tracker must be a table, got {trk_data!r}")
    try:
        trk = TrackerConfig.from_dict({**DEFAULT_TRACKER.to_dict(), **dict(trk_data)})
    except ValueError as exc:
        raise ValueError(f"tracker: {exc}") from exc
    ctl_data = data.get("controller", {})
    if not isinstance(ctl_data, Mapping):
        raise ValueError(f"controller must be a table, got {ctl_data!r}")
    ctl = ControllerConfig.from_dict(dict(ctl_data))
    return RovlogConfig(estimator=est, tracker=trk, controller=ctl)


def loads_config(text: str) -> RovlogConfig:
    """Parse TOML text into a :class:`RovlogConfig`."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"invalid TOML: {exc}") from exc
    return config_from_dict(data)


def load_config(path: str | Path) -> RovlogConfig:
    """Read a TOML file with optional ``[estimator.*]`` and ``[tracker]`` tables.

    Raises ``ValueError`` naming the offending key for an unknown key, a wrong type or a bad value.
    """
    return loads_config(Path(path).read_text(encoding="utf-8"))


def _to_plain(obj: Any) -> Any:
    if is_dataclass(obj) and not isinstance(obj, type):
        if isinstance(obj, (TrackerConfig, ControllerConfig)):
            return dict(obj.to_dict())
        return {f.name: _to_plain(getattr(obj, f.name)) for f in fields(obj)}
    return obj


def to_toml_dict(config: RovlogConfig | EstimatorConfig) -> dict[str, Any]:
    """Plain nested dicts of ``bool``/``int``/``float`` (the inverse of :func:`config_from_dict` or, for an
    :class:`EstimatorConfig`, of :func:`estimator_config_from_dict`)."""
    return typing.cast(dict[str, Any], _to_plain(config))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    raise TypeError(f"cannot write {v!r} to TOML")


def _dump_table(table: Mapping[str, Any], prefix: str, out: list[str]) -> None:
    scalars = [(k, v) for k, v in sorted(table.items()) if not isinstance(v, Mapping)]
    tables = [(k, v) for k, v in sorted(table.items()) if isinstance(v, Mapping)]
    if prefix and (scalars or not tables):
        out.append(f"[{prefix}]")
    for k, v in scalars:
        out.append(f"{k} = {_toml_value(v)}")
    if prefix and (scalars or not tables):
        out.append("")
    for k, v in tables:
        _dump_table(v, f"{prefix}.{k}" if prefix else k, out)


def dumps_toml(config: RovlogConfig) -> str:
    """Canonical TOML text (keys sorted, every value written): ``loads_config(dumps_toml(c)) == c``."""
    out: list[str] = []
    _dump_table(to_toml_dict(config), "", out)
    return "\n".join(out).rstrip("\n") + "\n"


def canonical_json(config: RovlogConfig | EstimatorConfig) -> str:
    """Compact JSON with sorted keys: a canonical byte string of the configuration."""
    return json.dumps(to_toml_dict(config), sort_keys=True, separators=(",", ":"), allow_nan=True)


def config_hash(config: RovlogConfig | EstimatorConfig) -> str:
    """SHA-256 (hex) of :func:`canonical_json`: equal configurations hash equal."""
    return hashlib.sha256(canonical_json(config).encode("utf-8")).hexdigest()

