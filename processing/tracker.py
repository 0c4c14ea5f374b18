"""Stage 7 — the tracker: a Kalman filter fusing the per-frame relative position over time (seed 000, §5–6).

The per-frame estimator (:mod:`processing.observation`) gives the fish's range ρ, bearing ψ and down
offset Z with a 3×3 covariance from error propagation (eq. 14). The paper fuses the two depth cues of a
single frame with a scalar Kalman filter (eqs. 11–12); this stage fuses the frames over time.

Model
-----
State, Cartesian camera coordinates (forward = camera z, right = camera x, down = camera y) and their
velocities::

    x = [f, r, d, v_f, v_r, v_d]ᵀ   (m, m/s)

Velocity as a first-order Gauss–Markov (Ornstein–Uhlenbeck) process with time constant τ
(``velocity_tau_s``), driven by continuous white-noise acceleration of spectral density q (m²/s³) per
axis, discretised over dt (seconds between consecutive message timestamps, integer nanoseconds), with
a = e^(−dt/τ)::

    F = [[I₃, τ(1 − a)·I₃],     Q = q · [[τ³/2 (2dt/τ − 3 + 4a − a²)·I₃, τ²/2 (1 − a)²·I₃],
         [0₃,       a·I₃]]               [τ²/2 (1 − a)²·I₃,              τ/2 (1 − a²)·I₃]]

A coasting track's predicted velocity relaxes to zero over τ (a fish that was crossing the view is not
extrapolated across the lake), and its velocity uncertainty levels off at √(qτ/2). τ → ∞ (or
``velocity_tau_s`` = 0) is the constant-velocity model, F = [[I, dt·I], [0, I]],
Q = q·[[dt³/3·I, dt²/2·I], [dt²/2·I, dt·I]].

Measurement: the observation converted to Cartesian, z = (ρ cos ψ, ρ sin ψ, Z), H = [I₃ 0₃], with its
covariance propagated through the Jacobian of the conversion (see :func:`polar_to_cartesian`).
Outputs are converted back to polar with the Jacobian of the inverse (see :func:`cartesian_to_polar`).

Track life cycle (``TrackState.status`` / ``TrackOutput.status``)
-----------------------------------------------------------------
``none``      no track has been confirmed yet (initial state, or collecting ``init_hits`` measurements);
``tracking``  this frame's measurement was accepted into a confirmed track;
``coasting``  confirmed track, no accepted measurement this frame (not found, invalid, or gated):
              predict only, the covariance grows;
``lost``      a confirmed track was dropped (no accepted measurement for more than ``drop_after_s``);
              the next measurement (or ``init_hits`` consistent ones) starts a new track.

Fish size: a systematic error
-----------------------------
Range comes from feature scaling, D = k·f·L/l (eq. 10), with the fish's true feature size L unknown
(σ_L² in eq. 14). That part of a measurement's error is the *same* in every frame of one fish: averaging
frames does not shrink it. With ``range_scale_sd`` = s > 0 (the relative standard deviation of range
due to the fish's size) the tracker treats it as what it is — a common scale factor (1 + ε), ε ~ N(0, s²),
on range and Z (bearing is unaffected) — and

* removes it from each measurement's covariance before the update, C_white = C − s²·g gᵀ with
  g = (ρ, 0, Z) (clipped to positive semi-definite, then the floors added): the filter averages only the
  frame-to-frame noise;
* adds it back to what it reports, C_out = C_filter + s²·ĝ ĝᵀ with ĝ = (ρ̂, 0, Ẑ): the range standard
  deviation of a long track levels off at s·ρ̂ instead of shrinking towards zero.

s = 0 (the default) turns this off.

Aspect: a systematic error of bearing
-------------------------------------
The estimator's centre point is the image midpoint of the fish's body line. A fish turned α off
broadside recedes along the line, and by perspective the image midpoint of a line L long at range ρ is
not the image of its 3-D midpoint: the bearing is off by b = l²·tan α / (4f²) = L²·sin 2α / (8ρ²) rad
(l = f·L·cos α/ρ, its image length). Whether the head is turned towards the camera or away — the sign
of α, so of b — one frame cannot tell, and the bias lasts as long as the fish holds its aspect, so the
filter cannot average it away. With ``aspect_bias_deg`` = α_s > 0 the tracker reports the bearing
variance C_out[ψ] = C_filter[ψ] + b(α_s, ρ̂)² (in degrees²), the bias of a fish held at α_s; 0 (the
default) turns this off.

End-on fish
-----------
Turned end-on, a fish shows the estimator neither tail band nor body line, and the frame has no
measurement; the estimator may still report where its stripes are in the image (``Observation.blob``).
With ``blob_updates`` a confirmed track takes that as a measurement of bearing, elevation and a coarse
range (from the region's height, ±30 %), h(x) = (atan2(r, f), d/f, √(f² + r²)), in an extended Kalman
update with H = ∂h/∂x at the prediction (H_ψ = (−r, f, 0, 0, 0, 0)/(f² + r²)·180/π,
H_w = (−d/f², 0, 1/f, 0, 0, 0), H_ρ = (f, r, 0, 0, 0, 0)/ρ), gated at ``blob_gate_chi2`` (χ², 3 dof).
It is not the paper's measurement: the status stays ``coasting``, ``time_since_update_s`` counts from
the last full measurement (the controller does not charge at a coarse range), and the track is dropped
``blob_hold_s`` after that even while blobs keep coming. A blob never starts a track (one frame cannot
tell a fish from weed).

A measurement whose innovation has a squared Mahalanobis distance d² = yᵀS⁻¹y above ``gate_chi2``
(χ², 3 dof) is not applied to a confirmed track: ``gated`` is set and ``n_gated`` counts it.

Replacement
-----------
A gate protects a confirmed track from a stray measurement, but a track that has drifted off its fish
(coasting through a turn, or pulled by coarse blob ranges) then rejects the fish itself, frame after
frame, until it is dropped. With ``replace_hits`` = N ≥ 2 the measurements it gates grow a candidate
filter beside it (started as a new track would be, each further one gated against the candidate and at
most ``init_max_gap_s`` after the last); the N-th consistent one replaces the track by the candidate
(``replaced``; status ``tracking``; ``n_replaced`` counts them). A measurement the track accepts
discards the candidate. The candidate is ego-rotated with the track.

Time: dt ≤ 0 (a repeated or backwards timestamp) is treated as 0 — no prediction; the filter's time never
goes backwards, and such a measurement is applied at the filter's current time.

:func:`step` is pure and deterministic: the state is an immutable value (its arrays are read-only copies);
filterpy's functional Kalman equations (``filterpy.kalman.predict``, and ``update`` in the Joseph form) are
applied to it in each step, compiled (:func:`_predict`, :func:`_update`; :mod:`processing.jit`): each matrix
product summed in index order, so the floats are the same on every CPU whatever BLAS numpy has, and equal to
filterpy's to rounding (tests compare them).
"""

from __future__ import annotations

import functools
import math
import operator
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

from processing.jit import jit
from processing.observation import Blob, Observation

__all__ = (
    "Candidate",
    "TrackStatus",
    "TrackerConfig",
    "TrackState",
    "TrackInput",
    "TrackOutput",
    "initial_state",
    "step",
    "polar_to_cartesian",
    "cartesian_to_polar",
    "PolarEstimate",
    "aspect_bearing_bias_deg",
)

TrackStatus = Literal["tracking", "coasting", "lost", "none"]

_DEG = math.pi / 180.0
_NS_PER_S = 1_000_000_000
# Smallest range used as a denominator when converting back to polar (m): keeps outputs finite if the
# estimate ever passes through the camera centre.
_RHO_EPS_M = 1e-6
# Absolute variance floor added to the measurement covariance, whatever the configured floors.
_VAR_EPS = 1e-12
_H = np.hstack([np.eye(3), np.zeros((3, 3))])
_H.setflags(write=False)
_I3 = np.eye(3)
_I3.setflags(write=False)  # (a constant: only ever multiplied, never written)


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """Parameters of the tracker. Units are in the names; every value is a plain ``float``, ``int`` or ``bool``.

    Defaults are chosen for a fish swimming at up to 0.4 m/s, 0.4–2 m from the camera, observed at 20 Hz.
    """

    accel_psd_m2ps3: float = 0.05
    """Spectral density q of the continuous white-noise acceleration driving the constant-velocity model,
    per Cartesian axis, m²/s³. Over a time t the velocity random-walks by √(q·t): 0.05 gives ≈0.22 m/s
    after 1 s, enough for a fish changing course at up to 0.4 m/s (plus the ROV's own motion)."""

    velocity_tau_s: float = 0.0
    """Time constant τ of the velocity's Gauss–Markov model, s (module docstring); 0 (the default): the
    constant-velocity model. With q = 0.05 and τ = 3 s the velocity's stationary standard deviation is
    √(qτ/2) ≈ 0.27 m/s."""

    gate_chi2: float = 11.345
    """Gate on the squared Mahalanobis distance of the innovation (χ², 3 degrees of freedom). A
    measurement with d² above it is not applied and is counted as gated. 11.345 is the 99 % quantile
    (7.815: 95 %, 16.266: 99.9 %)."""

    drop_after_s: float = 2.0
    """A confirmed track whose last accepted measurement is more than this many seconds old is dropped
    (status ``lost``); the next measurement starts a new one."""

    init_hits: int = 1
    """Consistent measurements needed to (re)initialise a track. 1: the first measurement after a drop
    starts a confirmed track. N > 1: the first starts a tentative filter, each further one must pass the
    gate against it; a failure restarts the tentative filter from the failing measurement."""

    init_max_gap_s: float = 0.5
    """A tentative (not yet confirmed) filter is discarded when it has gone this many seconds without a
    consistent measurement (only used when ``init_hits`` > 1)."""

    init_velocity_sd_mps: float = 1.0
    """Standard deviation of each initial velocity component, m/s: large against the fish's 0.4 m/s so
    the first measurements set the velocity."""

    range_scale_sd: float = 0.0
    """Relative standard deviation s of range (and Z) that is common to every frame of one fish — the
    fish-size term of eq. 14 (module docstring, "Fish size"); 0: off. The paper's tail statistics
    (σ = √0.5 cm on 9 cm) give 0.079; fused with the body line, ≈ 0.075."""

    aspect_bias_deg: float = 0.0
    """Aspect α_s (body axis off broadside, degrees) of a freely turning fish, for the perspective bias of
    its bearing (module docstring, "Aspect"); 0: off. The bias is largest at 45°; a fish turning evenly
    through 0–70° has the RMS bias of α_s ≈ 25°."""

    body_line_len_m: float = 0.21
    """Length L of the fish's body line (the estimator's ``fish.body_line_len_m``), m: sets the size of
    the aspect's bearing bias, L²·sin 2α / (8ρ²) rad."""

    measurement_sd_floor: bool = False
    """Report no range or bearing standard deviation below the latest accepted measurement's own. The
    errors of a turning fish (its aspect, its size) persist over many frames; a filter that averages
    frames as if they were independent would claim to know the fish better than any one frame does. Z
    is not floored: its persistent part is the fish-size scale (``range_scale_sd``); the rest is pixel
    noise, which averaging does shrink (ten seeded swims: Z within 1σ 78 % floored, 72 % not)."""

    blob_updates: bool = False
    """Apply the estimator's end-on fallback (``Observation.blob``: a bearing and an elevation, no range) to
    a confirmed track (module docstring, "End-on fish"); False: ignore it."""

    blob_gate_chi2: float = 11.345
    """Gate on a blob's squared Mahalanobis distance (χ², 3 degrees of freedom; 11.345: 99 %)."""

    blob_hold_s: float = 15.0
    """A track kept by blobs alone is dropped this long after its last full measurement, s: the blob's
    range is coarse (±30 %), and a fish can stay end-on for long. Closed loop, held on seeds 0–9 / 10–19:
    6 s 85.8 / 91.7 %, 10 s 89.8 / 93.9 %, 15 s 92.7 / 93.8 % (docs/control.md)."""

    replace_hits: int = 0
    """Track replacement (module docstring, "Replacement"): a confirmed track whose gate rejects this many
    full measurements in a row that agree with one another is replaced by a filter started from them
    (the first starts a candidate filter, each further one must pass its gate within ``init_max_gap_s``
    of the last). 0: off — a confirmed track then coasts on until it is dropped, whatever it gates."""

    min_range_sd_m: float = 0.005
    """Floor added (in quadrature, to the diagonal) to a measurement's range variance, m: keeps the
    measurement covariance positive definite whatever the estimator reports."""

    min_bearing_sd_deg: float = 0.05
    """Floor added (in quadrature) to a measurement's bearing variance, degrees."""

    min_z_sd_m: float = 0.001
    """Floor added (in quadrature) to a measurement's down-offset variance, m. Small against the
    estimator's own σ_Z (≈ 2 mm at 1 m): a 2 mm floor doubled the filter's Z variance (ten seeded swims:
    Z within 1σ 82 % at 2 mm, 72 % at 1 mm)."""

    min_range_m: float = 0.05
    """A found observation with a range below this (or a non-finite value or covariance) is treated as
    invalid and ignored like a not-found frame (m)."""

    max_range_m: float = 50.0
    """A found observation with a range, or a down offset, larger than this is treated as invalid (m):
    far beyond underwater visibility; keeps the polar ↔ Cartesian conversions well conditioned."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(value, bool):
                    raise ValueError(f"TrackerConfig.{f.name} must be true or false, got {value!r}")
            elif f.type in ("int", int):
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ValueError(f"TrackerConfig.{f.name} must be an int, got {value!r}")
            else:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ValueError(f"TrackerConfig.{f.name} must be a number, got {value!r}")
                if not math.isfinite(value):
                    raise ValueError(f"TrackerConfig.{f.name} must be finite, got {value!r}")
                object.__setattr__(self, f.name, float(value))
        positive = ("gate_chi2", "drop_after_s", "init_max_gap_s", "init_velocity_sd_mps", "blob_gate_chi2", "blob_hold_s")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"TrackerConfig.{name} must be > 0, got {getattr(self, name)!r}")
        non_negative = (
            "accel_psd_m2ps3",
            "velocity_tau_s",
            "range_scale_sd",
            "aspect_bias_deg",
            "body_line_len_m",
            "min_range_sd_m",
            "min_bearing_sd_deg",
            "min_z_sd_m",
            "min_range_m",
        )
        for name in non_negative:
            if getattr(self, name) < 0.0:
                raise ValueError(f"TrackerConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.replace_hits < 0 or self.replace_hits == 1:
            raise ValueError(f"TrackerConfig.replace_hits must be 0 (off) or >= 2, got {self.replace_hits!r}")
        if self.max_range_m <= self.min_range_m:
            raise ValueError(
                f"TrackerConfig.max_range_m ({self.max_range_m!r}) must be > min_range_m ({self.min_range_m!r})"
            )
        if self.init_hits < 1:
            raise ValueError(f"TrackerConfig.init_hits must be >= 1, got {self.init_hits!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrackerConfig:
        """Build from plain types (e.g. a TOML table); missing keys take defaults.

        Raises ``ValueError`` naming the key for an unknown key or an invalid value.
        """
        known = {f.name for f in fields(cls)}
        for key in data:
            if key not in known:
                raise ValueError(f"unknown tracker config key {key!r} (known: {', '.join(sorted(known))})")
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        """Plain ``float``/``int``/``bool`` values, the inverse of :meth:`from_dict`."""
        return asdict(self)


# --------------------------------------------------------------------------------------------------------
# Coordinate conversions
# --------------------------------------------------------------------------------------------------------


def polar_to_cartesian(
    range_m: float, bearing_deg: float, z_m: float, cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(ρ, ψ, Z) with covariance C_p of (ρ m, ψ deg, Z m) → (f, r, d) with covariance C_c.

    With ψ in radians, ψ_rad = ψ_deg·π/180::

        f = ρ cos ψ,   r = ρ sin ψ,   d = Z

        J = ∂(f, r, d)/∂(ρ, ψ_deg, Z) = [[cos ψ, −ρ sin ψ · π/180, 0],
                                          [sin ψ,  ρ cos ψ · π/180, 0],
                                          [0,      0,               1]]

        C_c = J C_p Jᵀ      (first-order error propagation, as eq. 14)
    """
    psi = bearing_deg * _DEG
    c, s = math.cos(psi), math.sin(psi)
    mean = np.array((range_m * c, range_m * s, z_m), dtype=float)
    jac = np.array(
        (
            (c, -range_m * s * _DEG, 0.0),
            (s, range_m * c * _DEG, 0.0),
            (0.0, 0.0, 1.0),
        )
    )
    cart = _k_congruence3(jac, np.asarray(cov, dtype=float))
    return mean, _k_symmetric(cart)


@dataclass(frozen=True, slots=True)
class PolarEstimate:
    """The filter's estimate in the observation's polar coordinates, with first-order uncertainties."""

    range_m: float
    bearing_deg: float
    z_m: float
    cov: np.ndarray
    """3×3 covariance of (range_m, bearing_deg, z_m)."""
    range_rate_mps: float
    bearing_rate_dps: float


def cartesian_to_polar(x: np.ndarray, P: np.ndarray) -> PolarEstimate:
    """The state (f, r, d, v_f, v_r, v_d) with covariance P → polar position, its covariance, and rates.

    With ρ = √(f² + r²)::

        ρ = √(f² + r²),   ψ_deg = atan2(r, f) · 180/π,   Z = d

        G = ∂(ρ, ψ_deg, Z)/∂(f, r, d) = [[ f/ρ,               r/ρ,               0],
                                          [−r/ρ² · 180/π,      f/ρ² · 180/π,      0],
                                          [ 0,                 0,                 1]]

        C_p = G P_pos Gᵀ              (P_pos: the position block of P)

        ρ̇ = (f v_f + r v_r)/ρ,   ψ̇_deg = (f v_r − r v_f)/ρ² · 180/π

    ρ in the denominators is floored at 1 µm so the result stays finite.
    """
    f, r, d, vf, vr, _vd = np.asarray(x, dtype=float).tolist()
    rho = math.hypot(f, r)
    rho_safe = max(rho, _RHO_EPS_M)
    cov = _polar_cov(f, r, rho_safe, np.asarray(P, dtype=float))
    return PolarEstimate(
        range_m=rho,
        bearing_deg=math.degrees(math.atan2(r, f)),
        z_m=d,
        cov=0.5 * (cov + cov.T),
        range_rate_mps=(f * vf + r * vr) / rho_safe,
        bearing_rate_dps=(f * vr - r * vf) / rho_safe**2 / _DEG,
    )


def _polar_cov(f: float, r: float, rho_safe: float, P: np.ndarray) -> np.ndarray:
    """G P_pos Gᵀ of :func:`cartesian_to_polar`, before symmetrising."""
    g = np.array(
        (
            (f / rho_safe, r / rho_safe, 0.0),
            (-r / rho_safe**2 / _DEG, f / rho_safe**2 / _DEG, 0.0),
            (0.0, 0.0, 1.0),
        )
    )
    return _k_congruence3(g, P)


# --------------------------------------------------------------------------------------------------------
# State, inputs, outputs
# --------------------------------------------------------------------------------------------------------


def _frozen_array(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if type(a) is np.ndarray and a.dtype == np.float64 and a.shape == shape and _frozen(a):
        return a  # nothing can write to it: a copy would only cost time (every step makes a state)
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out.reshape(shape)


def _freeze(a: np.ndarray) -> np.ndarray:
    """``a``, made read-only: for an array just made here, that nothing else holds (no copy needed)."""
    a.setflags(write=False)
    return a


def _frozen(a: np.ndarray) -> bool:
    """``a`` and the array owning its memory are read-only (a view's base is the owner)."""
    base = a.base
    return not a.flags.writeable and (base is None or (type(base) is np.ndarray and not base.flags.writeable))


@dataclass(frozen=True, slots=True, eq=False)
class TrackState:
    """The tracker's state between frames: an immutable value (compare fields, not with ``==``).

    ``x`` (6,) and ``P`` (6×6) are the filter's mean and covariance over (f, r, d, v_f, v_r, v_d); they
    are read-only copies and meaningful only while ``hits`` > 0 (a filter exists, confirmed or not).
    """

    config: TrackerConfig = field(default_factory=TrackerConfig)
    x: np.ndarray = field(default_factory=lambda: _frozen_array(np.zeros(6), (6,)))
    P: np.ndarray = field(default_factory=lambda: _frozen_array(np.zeros((6, 6)), (6, 6)))
    t_ns: int | None = None
    """Time of ``x``/``P`` (latest timestamp seen; never decreases). None before the first step."""
    last_update_ns: int | None = None
    """Time of the last measurement accepted by a filter (confirmed or tentative)."""
    status: TrackStatus = "none"
    hits: int = 0
    """Measurements accepted by the current filter; 0: no filter."""
    confirmed: bool = False
    """The current filter has reached ``config.init_hits`` measurements."""
    n_tracks: int = 0
    """Tracks confirmed so far."""
    n_gated: int = 0
    """Measurements rejected by the gate so far."""
    n_drops: int = 0
    """Confirmed tracks dropped so far."""
    meas_var: tuple[float, float, float] | None = None
    """Variances of (range, bearing, Z) of the last accepted measurement (``measurement_sd_floor``)."""
    last_blob_ns: int | None = None
    """Time of the last blob (end-on fallback) applied to the confirmed track."""
    candidate: Candidate | None = None
    """The filter started from measurements a confirmed track's gate rejected (``replace_hits``)."""
    n_replaced: int = 0
    """Confirmed tracks replaced by a candidate so far."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _frozen_array(self.x, (6,)))
        object.__setattr__(self, "P", _frozen_array(self.P, (6, 6)))


@dataclass(frozen=True, slots=True, eq=False)
class Candidate:
    """A filter grown beside a confirmed track from the measurements its gate rejected: mean ``x`` (6,)
    and covariance ``P`` (6×6) at ``t_ns``, the time of its last measurement; ``hits`` measurements."""

    x: np.ndarray
    P: np.ndarray
    t_ns: int
    hits: int


@dataclass(frozen=True, slots=True)
class TrackInput:
    """One frame for the tracker: the message timestamp (integer ns), the frame's sequence number, and the
    estimator's observation (None, or ``found`` False: no measurement this frame)."""

    t_ns: int
    frame_seq: int
    observation: Observation | None = None
    yaw_change_deg: float = 0.0
    """The vehicle's turn since the previous frame (compass heading change, degrees, positive clockwise
    from above): the step first takes it out of the track, as :func:`ego_rotate` does."""


@dataclass(frozen=True, slots=True)
class TrackOutput:
    """The tracker's result for one frame.

    Estimates (position, uncertainties, velocities, rates) are None unless ``status`` is ``tracking`` or
    ``coasting``; then they are finite floats at the frame's time (the filter's time if the timestamp
    went backwards). Standard deviations propagate P to polar to first order.
    """

    status: TrackStatus
    frame_seq: int
    t_ns: int
    range_m: float | None = None
    bearing_deg: float | None = None
    z_m: float | None = None
    range_sd_m: float | None = None
    bearing_sd_deg: float | None = None
    z_sd_m: float | None = None
    forward_m: float | None = None
    right_m: float | None = None
    down_m: float | None = None
    v_forward_mps: float | None = None
    v_right_mps: float | None = None
    v_down_mps: float | None = None
    range_rate_mps: float | None = None
    bearing_rate_dps: float | None = None
    gated: bool = False
    """This frame's measurement was rejected by the gate (not applied)."""
    innovation_d2: float | None = None
    """Squared Mahalanobis distance of this frame's innovation, when a filter existed to test it."""
    n_gated: int = 0
    """Gated measurements so far (all tracks)."""
    time_since_update_s: float | None = None
    """Seconds since the last accepted measurement; None if there has been none."""
    blob_update: bool = False
    """This frame's end-on blob (bearing and elevation only) was applied; ``status`` is then ``coasting``
    (the range is still a prediction)."""
    replaced: bool = False
    """This frame's measurement completed a candidate that replaced the confirmed track (``replace_hits``):
    the estimate jumps to the candidate's."""

    def to_json_dict(self) -> dict[str, Any]:
        """Plain ``str``/``int``/``float``/``bool``/None values; a non-finite float becomes None."""
        isfinite = math.isfinite
        return {
            name: None if isinstance(value, float) and not isfinite(value) else value
            for name, value in zip(_TRACK_OUTPUT_FIELDS, _track_output_values(self), strict=True)
        }


_TRACK_OUTPUT_FIELDS = tuple(f.name for f in fields(TrackOutput))
_track_output_values = operator.attrgetter(*_TRACK_OUTPUT_FIELDS)  # all the fields in one call


def ego_rotate(state: TrackState, yaw_change_deg: float) -> TrackState:
    """The track seen from a vehicle that turned by ``yaw_change_deg`` (compass heading change, positive
    clockwise from above) since the last frame: a fixed point's (forward, right) rotate by −Δψ,

        f' =  f cos Δψ + r sin Δψ,   r' = −f sin Δψ + r cos Δψ,

    and so do the velocities; P' = T P Tᵀ. The constant-velocity model alone cannot know that the
    vehicle turned, and a turning follower would otherwise look like a fish accelerating sideways."""
    if not _turned(state.hits, yaw_change_deg):
        return state
    x, P = _rotate(state.x, state.P, yaw_change_deg)
    return replace(state, x=x, P=P, candidate=_rotate_candidate(state.candidate, yaw_change_deg))


def _turned(hits: int, yaw_change_deg: float) -> bool:
    """A filter exists and the vehicle turned (by a finite, non-zero angle): the track must be rotated."""
    return hits > 0 and yaw_change_deg != 0.0 and math.isfinite(yaw_change_deg)


def _rotate(x: np.ndarray, P: np.ndarray, yaw_change_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """T x and T P Tᵀ of :func:`ego_rotate`, read-only."""
    c, s_ = math.cos(math.radians(yaw_change_deg)), math.sin(math.radians(yaw_change_deg))
    x_rot, P_rot = _k_rotate(x, P, c, s_)
    return _freeze(x_rot), _freeze(P_rot)


def _rotate_candidate(cand: Candidate | None, yaw_change_deg: float) -> Candidate | None:
    """The replacement candidate turned with the track (:func:`ego_rotate`)."""
    if cand is None:
        return None
    x, P = _rotate(cand.x, cand.P, yaw_change_deg)
    return Candidate(x, P, cand.t_ns, cand.hits)


def initial_state(config: TrackerConfig | None = None) -> TrackState:
    """The state before the first frame: no track (status ``none``), carrying ``config``."""
    return TrackState(config=TrackerConfig() if config is None else config)


# --------------------------------------------------------------------------------------------------------
# The filter step
# --------------------------------------------------------------------------------------------------------


def aspect_bearing_bias_deg(line_len_m: float, aspect_deg: float, range_m: float) -> float:
    """Perspective bias of the bearing of a body line ``line_len_m`` long, turned ``aspect_deg`` off
    broadside at ``range_m``, in degrees: b = L²·sin 2α / (8ρ²) rad (module docstring, "Aspect")."""
    rho = max(range_m, _RHO_EPS_M)
    return math.degrees(line_len_m**2 * math.sin(math.radians(2.0 * aspect_deg)) / (8.0 * rho * rho))


@functools.lru_cache(maxsize=64)
def _transition(dt: float, tau: float = 0.0) -> np.ndarray:
    """F over dt seconds (module docstring): Gauss–Markov velocity with time constant ``tau`` s, or
    constant velocity for ``tau`` = 0."""
    # memoised (a pure function of its floats; at a steady frame rate dt repeats): read-only result
    F = np.eye(6)
    if tau > 0.0:
        e = math.expm1(-dt / tau)  # a − 1
        F[:3, 3:] = -tau * e * _I3  # F_pv = τ(1 − a)
        F[3:, 3:] = (1.0 + e) * _I3  # F_vv = a = e^(−dt/τ)
    else:
        F[:3, 3:] = dt * _I3
    F.setflags(write=False)
    return F


@functools.lru_cache(maxsize=64)
def _process_noise(dt: float, q: float, tau: float = 0.0) -> np.ndarray:
    """Q over dt seconds, ordered [f r d v_f v_r v_d] (module docstring). ``tau`` = 0: filterpy's
    continuous white-noise model q·[[dt³/3·I, dt²/2·I], [dt²/2·I, dt·I]]."""
    if tau <= 0.0:
        # imported on first use: importing filterpy imports all of it, scipy.stats included — a second of
        # start-up for every command that replays, while the default model (tau > 0) never needs it
        from filterpy.common import Q_continuous_white_noise

        out = np.array(
            Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q, block_size=3, order_by_dim=False),
            dtype=float,
        )
        out.setflags(write=False)
        return out
    x = dt / tau
    e = math.expm1(-x)  # a − 1, without cancellation for small dt/τ
    if x < 0.1:
        # 2x − 3 + 4a − a² = ⅔x³ − ½x⁴ + 7/30·x⁵ − 1/12·x⁶ + 31/1260·x⁷ − … (cancels to x³ in closed form)
        g = x**3 * (2.0 / 3.0 + x * (-0.5 + x * (7.0 / 30.0 + x * (-1.0 / 12.0 + x * 31.0 / 1260.0))))
    else:
        g = 2.0 * x + 2.0 * e - e * e
    q_pp = 0.5 * q * tau**3 * g  # q·τ³/2·(2dt/τ − 3 + 4a − a²)
    q_pv = 0.5 * q * tau**2 * e * e  # q·τ²/2·(1 − a)²
    q_vv = -0.5 * q * tau * e * (e + 2.0)  # q·τ/2·(1 − a²)
    # [[q_pp·I, q_pv·I], [q_pv·I, q_vv·I]], assembled by slices: np.block's Python machinery cost a third
    # of a tracker step (dt jitters frame to frame on a live log, so the memo rarely hits)
    out = np.empty((6, 6))
    out[:3, :3] = q_pp * _I3
    out[:3, 3:] = q_pv * _I3
    out[3:, :3] = out[:3, 3:]
    out[3:, 3:] = q_vv * _I3
    out.setflags(write=False)
    return out


def _measurement(
    obs: Observation | None, cfg: TrackerConfig
) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float]] | None:
    """The observation as a Cartesian measurement (z (3,), R (3×3) positive definite) with its own polar
    variances (range, bearing, Z — as the estimator reported them, for ``measurement_sd_floor``), or None
    if there is no usable one (not found, non-finite, range outside [min_range_m, max_range_m], |Z| above
    max_range_m, malformed covariance)."""
    if obs is None or not obs.found:
        return None
    try:
        rho, psi, down = float(obs.range_m), float(obs.bearing_deg), float(obs.z_m)
        cov = np.asarray(obs.cov, dtype=float)  # only read below
    except (TypeError, ValueError):
        return None
    if not (math.isfinite(rho) and math.isfinite(psi) and math.isfinite(down)):
        return None
    if rho <= 0.0 or rho < cfg.min_range_m or rho > cfg.max_range_m or abs(down) > cfg.max_range_m:
        return None
    if cov.shape != (3, 3) or not _k_finite(cov):
        return None
    cov, polar_var = _measurement_cov(cov, rho, down, cfg)
    with np.errstate(over="ignore", invalid="ignore"):  # absurd magnitudes: rejected just below
        z, R = polar_to_cartesian(rho, psi, down, cov)
    if not (_k_finite(z) and _k_finite(R)):
        return None
    return z, R, polar_var


def _measurement_cov(
    cov: np.ndarray, rho: float, down: float, cfg: TrackerConfig
) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The measurement's polar covariance for the filter, and its own variances (diagonal, symmetrised).

    Symmetrise, take out the fish-size part common to all frames (module docstring), clip negative
    eigenvalues (that, or rounding in the estimator's propagation), add the floors. Element by element in
    plain floats — the same IEEE operations numpy would do on each element (a frame's 3×3 is too small
    for numpy's per-call cost): C = ½(C + Cᵀ), then C_white = C − s²·g gᵀ with g = (ρ, 0, Z)."""
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = cov.tolist()
    a, b, d = 0.5 * (c00 + c00), 0.5 * (c01 + c10), 0.5 * (c02 + c20)
    e, f, i = 0.5 * (c11 + c11), 0.5 * (c12 + c21), 0.5 * (c22 + c22)
    polar_var = (a, e, i)
    if cfg.range_scale_sd > 0.0:
        s2 = cfg.range_scale_sd**2
        a, b, d = a - s2 * (rho * rho), b - s2 * (rho * 0.0), d - s2 * (rho * down)
        e, f, i = e - s2 * (0.0 * 0.0), f - s2 * (0.0 * down), i - s2 * (down * down)
    rows = [[a, b, d], [b, e, f], [d, f, i]]
    if not _is_psd3(a, b, d, e, f, i):
        w, v = np.linalg.eigh(np.array(rows))
        rows = ((v * np.clip(w, 0.0, None)) @ v.T).tolist()
    rows[0][0] += max(cfg.min_range_sd_m**2, _VAR_EPS)
    rows[1][1] += max(cfg.min_bearing_sd_deg**2, _VAR_EPS)
    rows[2][2] += max(cfg.min_z_sd_m**2, _VAR_EPS)
    return np.array(rows), polar_var


def _is_psd3(a: float, b: float, d: float, e: float, f: float, i: float) -> bool:
    """The symmetric 3×3 matrix [[a, b, d], [b, e, f], [d, f, i]] is positive semi-definite (every
    principal minor ≥ 0), in plain floats: the common case needs no eigen-decomposition."""
    if a < 0.0 or e < 0.0 or i < 0.0:
        return False
    if a * e - b * b < 0.0 or a * i - d * d < 0.0 or e * i - f * f < 0.0:
        return False
    return a * (e * i - f * f) - b * (b * i - f * d) + d * (b * f - e * d) >= 0.0


def _initial_filter(z: np.ndarray, R: np.ndarray, cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """A new filter at the measurement: position z with covariance R, velocity 0 ± init_velocity_sd."""
    x = np.concatenate([z, np.zeros(3)])
    P = np.zeros((6, 6))
    P[:3, :3] = R
    P[3:, 3:] = np.eye(3) * cfg.init_velocity_sd_mps**2
    return x, P


# The filter's linear algebra, compiled (processing.jit): a 6-state filter's matrices are too small for
# numpy, whose fixed cost per call (1–5 µs) was most of the tracker's time. Products are summed in index
# order, in IEEE arithmetic as written (no fused multiply-adds): the floats do not depend on the CPU or on
# which BLAS numpy has. The equations are filterpy's (``filterpy.kalman.predict`` and ``update``, the Joseph
# form); tests check the kernels against filterpy's functions to rounding.

_UPDATED, _OVER_GATE, _SINGULAR, _OVERFLOW = 0, 1, 2, 3
""":func:`_k_update`'s outcomes: applied; d² over the gate; S singular or d² not finite; the result not finite.
(Module constants: the kernels take them as compile-time values.)"""


@jit
def _k_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # a b, each element summed in index order
    n, k = a.shape
    m = b.shape[1]
    out = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for q in range(k):
                acc += a[i, q] * b[q, j]
            out[i, j] = acc
    return out


@jit
def _k_matvec(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    n, k = a.shape
    out = np.empty(n)
    for i in range(n):
        acc = 0.0
        for q in range(k):
            acc += a[i, q] * v[q]
        out[i] = acc
    return out


@jit
def _k_symmetric(a: np.ndarray) -> np.ndarray:
    # ½(A + Aᵀ), element by element
    n = a.shape[0]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (a[i, j] + a[j, i])
    return out


@jit
def _k_finite(a: np.ndarray) -> bool:
    for v in a.ravel():
        if not np.isfinite(v):
            return False
    return True


@jit
def _k_inverse(a: np.ndarray) -> tuple[np.ndarray, bool]:
    # A⁻¹ by Gauss–Jordan elimination with partial pivoting (LAPACK's getrf pivot rule: the largest
    # magnitude in the column); (_, False) when a pivot is exactly zero: singular, as numpy.linalg.inv says
    n = a.shape[0]
    m = a.copy()
    inv = np.eye(n)
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[p, c]):
                p = r
        if m[p, c] == 0.0:
            return inv, False
        if p != c:
            for j in range(n):
                m[c, j], m[p, j] = m[p, j], m[c, j]
                inv[c, j], inv[p, j] = inv[p, j], inv[c, j]
        d = m[c, c]
        for j in range(n):
            m[c, j] /= d
            inv[c, j] /= d
        for r in range(n):
            if r != c:
                f = m[r, c]
                if f != 0.0:
                    for j in range(n):
                        m[r, j] -= f * m[c, j]
                        inv[r, j] -= f * inv[c, j]
    return inv, True


@jit
def _k_predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    x_pred = _k_matvec(F, x)  # x⁻ = F x   (filterpy.kalman.predict with u = 0, B = 1, α = 1)
    P_pred = _k_matmul(_k_matmul(F, P), F.T) + Q  # P⁻ = F P Fᵀ + Q
    P_pred = _k_symmetric(P_pred)  # P⁻ = ½(P⁻ + P⁻ᵀ)
    return x_pred, P_pred, _k_finite(x_pred) and _k_finite(P_pred)


@jit
def _k_update(
    x: np.ndarray, P: np.ndarray, H: np.ndarray, y: np.ndarray, R: np.ndarray, chi2: float
) -> tuple[float, np.ndarray, np.ndarray, int]:
    # the gated (extended) Kalman update by the innovation y of a measurement with Jacobian H and noise R:
    # (d², x⁺, P⁺, outcome); x⁺ and P⁺ are empty unless the outcome is _UPDATED
    none_x, none_P = np.empty(0), np.empty((0, 0))
    PHt = _k_matmul(P, H.T)  # P⁻ Hᵀ
    S = _k_matmul(H, PHt) + R  # S = H P⁻ Hᵀ + R
    S_inv, ok = _k_inverse(S)
    if not ok:
        return np.inf, none_x, none_P, _SINGULAR
    d2 = 0.0  # d² = yᵀ S⁻¹ y
    for i in range(y.shape[0]):
        acc = 0.0
        for j in range(y.shape[0]):
            acc += S_inv[i, j] * y[j]
        d2 += y[i] * acc
    if not np.isfinite(d2):
        return d2, none_x, none_P, _SINGULAR
    if not d2 <= chi2:
        return d2, none_x, none_P, _OVER_GATE
    K = _k_matmul(PHt, S_inv)  # K = P⁻ Hᵀ S⁻¹
    x_upd = x + _k_matvec(K, y)  # x⁺ = x⁻ + K y
    I_KH = np.eye(x.shape[0]) - _k_matmul(K, H)  # I − K H
    # P⁺ = (I − KH) P⁻ (I − KH)ᵀ + K R Kᵀ   (the Joseph form), then ½(P⁺ + P⁺ᵀ)
    P_upd = _k_symmetric(_k_matmul(_k_matmul(I_KH, P), I_KH.T) + _k_matmul(_k_matmul(K, R), K.T))
    if not (_k_finite(x_upd) and _k_finite(P_upd)):
        return d2, none_x, none_P, _OVERFLOW
    return d2, x_upd, P_upd, _UPDATED


@jit
def _k_rotate(x: np.ndarray, P: np.ndarray, c: float, s: float) -> tuple[np.ndarray, np.ndarray]:
    # T x and T P Tᵀ, T = [[rot, 0], [0, rot]], rot = [[c, s], [−s, c]] ⊕ 1
    T = np.zeros((6, 6))
    for b in (0, 3):
        T[b, b], T[b, b + 1] = c, s
        T[b + 1, b], T[b + 1, b + 1] = -s, c
        T[b + 2, b + 2] = 1.0
    return _k_matvec(T, x), _k_matmul(_k_matmul(T, P), T.T)


@jit
def _k_congruence3(g: np.ndarray, c: np.ndarray) -> np.ndarray:
    # G C Gᵀ of two 3×3 matrices (the top-left 3×3 of c)
    return _k_matmul(_k_matmul(g, c[:3, :3]), g.T)


def _predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """x⁻ = F x, P⁻ = ½(P' + P'ᵀ) with P' = F P Fᵀ + Q (filterpy's ``predict``, then symmetrised), read-only;
    None where it overflows."""
    x_pred, P_pred, ok = _k_predict(x, P, F, Q)
    return (_freeze(x_pred), _freeze(P_pred)) if ok else None


def _update(
    x: np.ndarray, P: np.ndarray, H: np.ndarray, y: np.ndarray, R: np.ndarray, chi2: float
) -> tuple[float, int, tuple[np.ndarray, np.ndarray] | None]:
    """The gated update (filterpy's ``update`` in the Joseph form, then P = ½(P + Pᵀ)): d² = yᵀS⁻¹y, the
    outcome (``_UPDATED`` … ``_OVERFLOW``), and the read-only (x⁺, P⁺) when it was applied."""
    d2, x_upd, P_upd, outcome = _k_update(x, P, H, y, R, chi2)
    return d2, outcome, (_freeze(x_upd), _freeze(P_upd)) if outcome == _UPDATED else None


def step(state: TrackState, inputs: TrackInput) -> tuple[TrackState, TrackOutput]:
    """Advance the tracker by one frame. Pure: ``state`` and ``inputs`` are not modified.

    0. Rotate the filter by the vehicle's turn, ``inputs.yaw_change_deg`` (:func:`ego_rotate`).
    1. Drop the filter if its last accepted measurement is older than ``drop_after_s`` (confirmed) or
       ``init_max_gap_s`` (tentative).
    2. Predict over dt = (t − t_prev)/1e9 s; dt ≤ 0 → no prediction.
    3. With a usable measurement: gate it (d² = yᵀS⁻¹y, S = HPHᵀ + R) and update, or — with no filter —
       start one from it. A tentative filter failing the gate restarts from the measurement.
    """
    cfg = state.config
    t_in = operator.index(inputs.t_ns)
    t_now = t_in if state.t_ns is None else max(state.t_ns, t_in)
    dt = 0.0 if state.t_ns is None else (t_now - state.t_ns) / _NS_PER_S

    x, P = state.x, state.P  # read-only: every step below makes new arrays
    hits, confirmed = state.hits, state.confirmed
    candidate = state.candidate
    if _turned(hits, inputs.yaw_change_deg):
        # ego_rotate(state, yaw_change_deg)'s arrays, without building the rotated state in between
        x, P = _rotate(x, P, inputs.yaw_change_deg)
        candidate = _rotate_candidate(candidate, inputs.yaw_change_deg)
    last_update_ns = state.last_update_ns
    n_tracks, n_gated, n_drops = state.n_tracks, state.n_gated, state.n_drops
    meas_var = state.meas_var
    last_blob_ns = state.last_blob_ns if confirmed else None
    n_replaced = state.n_replaced
    replaced = False

    # 1. Drop a stale filter (before predicting: no need to propagate over a long gap). A confirmed
    #    track kept by blobs lives drop_after_s past its last blob, and blob_hold_s past its last full
    #    measurement at most.
    if hits > 0 and last_update_ns is not None:
        limit_s = cfg.drop_after_s if confirmed else cfg.init_max_gap_s
        age_s = (t_now - last_update_ns) / _NS_PER_S
        if last_blob_ns is not None and last_blob_ns > last_update_ns:
            stale = (t_now - last_blob_ns) / _NS_PER_S > limit_s or age_s > max(cfg.blob_hold_s, limit_s)
        else:
            stale = age_s > limit_s
        if stale:
            if confirmed:
                n_drops += 1
            hits, confirmed, last_blob_ns, candidate = 0, False, None, None

    # 2. Predict with filterpy's functional Kalman equations (pure: arrays in, arrays out):
    #    x⁻ = F x,  P⁻ = F P Fᵀ + Q.
    have_filter = hits > 0
    if have_filter and dt > 0.0:
        pred = _predict_over(x, P, dt, cfg)
        if pred is not None:
            x, P = pred
        else:  # only on overflow: never let a non-finite value into the state
            hits, confirmed, have_filter = 0, False, False

    # 3. Measurement.
    meas = _measurement(inputs.observation, cfg)
    accepted = gated = False
    d2: float | None = None
    if meas is not None:
        z, R, polar_var = meas
        start_new = not have_filter
        if have_filter:
            d2, outcome, upd = _position_update(x, P, z, R, cfg.gate_chi2)
            if outcome in (_UPDATED, _OVERFLOW):  # (passed the gate; an overflowing update is not applied)
                if upd is not None:
                    x, P = upd
                    hits += 1
                    accepted = True
            elif confirmed:
                gated = True
                n_gated += 1
                if cfg.replace_hits:
                    candidate = _grow_candidate(candidate, z, R, t_now, cfg)
                    if candidate.hits >= cfg.replace_hits:  # they agree with each other, not with the track
                        x, P, hits = candidate.x, candidate.P, candidate.hits
                        candidate, accepted, replaced = None, True, True
                        n_replaced += 1
            else:
                start_new = True  # the tentative filter was inconsistent: restart it from here
        if start_new:
            x, P = map(_freeze, _initial_filter(z, R, cfg))
            hits, confirmed, accepted = 1, False, True
        if accepted:
            if not replaced:
                candidate = None  # the track took this measurement: what its gate rejected was an outlier
            last_update_ns = t_now
            if cfg.measurement_sd_floor:
                meas_var = polar_var
            if not confirmed and hits >= cfg.init_hits:
                confirmed = True
                n_tracks += 1

    # 4. No measurement: an end-on blob may still correct a confirmed track's bearing and elevation.
    blob_used = False
    blob = inputs.observation.blob if inputs.observation is not None and meas is None else None
    if blob is not None and confirmed and cfg.blob_updates:
        upd = _blob_update(x, P, blob, cfg)
        if upd is not None:
            d2, new = upd
            if new is not None:
                x, P = new
                blob_used = True
                last_blob_ns = t_now
                if cfg.measurement_sd_floor:  # a blob's errors persist too (head or tail half, its height)
                    meas_var = (float(blob.range_sd_m) ** 2, float(blob.bearing_sd_deg) ** 2, 0.0)
            else:
                gated = True
                n_gated += 1

    status: TrackStatus
    if confirmed:
        status = "tracking" if accepted else "coasting"
    else:
        status = "lost" if n_tracks > 0 else "none"

    new_state = TrackState(
        config=cfg,
        x=x,
        P=P,
        t_ns=t_now,
        last_update_ns=last_update_ns,
        status=status,
        hits=hits,
        confirmed=confirmed,
        n_tracks=n_tracks,
        n_gated=n_gated,
        n_drops=n_drops,
        meas_var=meas_var if hits > 0 else None,
        last_blob_ns=last_blob_ns if confirmed else None,
        candidate=candidate if confirmed else None,
        n_replaced=n_replaced,
    )
    since = None if last_update_ns is None else (t_now - last_update_ns) / _NS_PER_S
    out = TrackOutput(
        status=status,
        frame_seq=int(inputs.frame_seq),
        t_ns=t_now,
        gated=gated,
        innovation_d2=d2,
        n_gated=n_gated,
        time_since_update_s=since,
        blob_update=blob_used,
        replaced=replaced,
        **(_estimate(x, P, cfg, meas_var) if confirmed else {}),
    )
    return new_state, out


def _predict_over(
    x: np.ndarray, P: np.ndarray, dt: float, cfg: TrackerConfig
) -> tuple[np.ndarray, np.ndarray] | None:
    """The prediction over dt > 0 s by the model's F and Q (:func:`_predict`), or None where it overflows."""
    F, Q = _transition(dt, cfg.velocity_tau_s), _process_noise(dt, cfg.accel_psd_m2ps3, cfg.velocity_tau_s)
    return _predict(x, P, F, Q)


def _position_update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, chi2: float
) -> tuple[float, int, tuple[np.ndarray, np.ndarray] | None]:
    """The gated update by a position measurement (z, R): H = [I₃ 0₃] selects the position, y = z − Hx,
    d² = yᵀS⁻¹y with S = HPHᵀ + R (∞ when S is singular); :func:`_update`."""
    return _update(x, P, _H, z - x[:3], R, chi2)


def _grow_candidate(cand: Candidate | None, z: np.ndarray, R: np.ndarray, t_ns: int, cfg: TrackerConfig) -> Candidate:
    """The candidate after a measurement (z, R) the confirmed track gated at ``t_ns``: updated when the
    measurement passes its gate within ``init_max_gap_s`` of its last one, else a new candidate from it."""
    dt = math.inf if cand is None else (t_ns - cand.t_ns) / _NS_PER_S
    if cand is not None and dt <= cfg.init_max_gap_s:
        pred = (cand.x, cand.P) if dt <= 0.0 else _predict_over(cand.x, cand.P, dt, cfg)  # to its last measurement
        upd = None if pred is None else _position_update(*pred, z, R, cfg.gate_chi2)[2]
        if upd is not None:
            return Candidate(upd[0], upd[1], t_ns, cand.hits + 1)
    x0, P0 = _initial_filter(z, R, cfg)
    return Candidate(_freeze(x0), _freeze(P0), t_ns, 1)


def _blob_update(
    x: np.ndarray, P: np.ndarray, blob: Blob, cfg: TrackerConfig
) -> tuple[float, tuple[np.ndarray, np.ndarray] | None] | None:
    """An extended Kalman update of (x, P) with an end-on blob's bearing ψ and elevation w (module
    docstring, "End-on fish"): (d², (x⁺, P⁺)), or (d², None) when the gate rejects it, or None when it
    cannot be applied (non-finite, or the track not ahead of the camera)."""
    psi, w, rho = float(blob.bearing_deg), float(blob.elevation), float(blob.range_m)
    sd_psi, sd_w, sd_rho = float(blob.bearing_sd_deg), float(blob.elevation_sd), float(blob.range_sd_m)
    if not all(map(math.isfinite, (psi, w, rho, sd_psi, sd_w, sd_rho))):
        return None
    f, r, d = float(x[0]), float(x[1]), float(x[2])
    if f < cfg.min_range_m:
        return None
    q = f * f + r * r
    h_rho = math.sqrt(q)
    g = 180.0 / math.pi
    # h(x) = (ψ, w, ρ) = (atan2(r, f) in degrees, d / f, √(f² + r²)); H = ∂h/∂x at the prediction
    h_psi, h_w = math.degrees(math.atan2(r, f)), d / f
    H = np.array(
        [
            [-r / q * g, f / q * g, 0.0, 0.0, 0.0, 0.0],
            [-d / (f * f), 0.0, 1.0 / f, 0.0, 0.0, 0.0],
            [f / h_rho, r / h_rho, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    R = np.diag(
        [
            sd_psi * sd_psi + max(cfg.min_bearing_sd_deg**2, _VAR_EPS),
            sd_w * sd_w + _VAR_EPS,
            sd_rho * sd_rho + max(cfg.min_range_sd_m**2, _VAR_EPS),
        ]
    )
    y = np.array([(psi - h_psi + 180.0) % 360.0 - 180.0, w - h_w, rho - h_rho])  # innovation, ψ wrapped
    d2, outcome, upd = _update(x, P, H, y, R, cfg.blob_gate_chi2)  # S = H P⁻ Hᵀ + R; as the full update
    if outcome == _OVER_GATE:
        return d2, None
    return (d2, upd) if upd is not None else None  # (S singular, d² or the result not finite: not applied)


def _estimate(
    x: np.ndarray, P: np.ndarray, cfg: TrackerConfig, meas_var: tuple[float, float, float] | None
) -> dict[str, float]:
    """A confirmed track's estimate fields of :class:`TrackOutput`: polar position, its standard deviations
    (with the fish-size and aspect terms and the measurement floor, module docstring), velocities and rates."""
    # cartesian_to_polar(x, P) and the diagonal of its covariance, element by element in plain floats (the
    # same IEEE operations numpy would do on each element: a 3-vector is too small for numpy's per-call cost)
    forward, right, down, v_forward, v_right, v_down = x.tolist()
    rho = math.hypot(forward, right)
    rho_safe = max(rho, _RHO_EPS_M)
    (c00, _, _), (_, c11, _), (_, _, c22) = _polar_cov(forward, right, rho_safe, P).tolist()
    var_r, var_b, var_z = 0.5 * (c00 + c00), 0.5 * (c11 + c11), 0.5 * (c22 + c22)  # of ½(C + Cᵀ)
    if cfg.range_scale_sd > 0.0:  # C_out = C_filter + s²·ĝ ĝᵀ (diagonal: the reported sds)
        s2 = cfg.range_scale_sd**2
        var_r, var_b, var_z = var_r + s2 * rho**2, var_b + s2 * 0.0, var_z + s2 * down**2
    if cfg.aspect_bias_deg > 0.0:  # C_out[ψ] += b², b = L²·sin 2α_s / (8ρ̂²) (module docstring, "Aspect")
        b = aspect_bearing_bias_deg(cfg.body_line_len_m, cfg.aspect_bias_deg, rho)
        var_r, var_b, var_z = var_r + 0.0, var_b + b * b, var_z + 0.0
    if cfg.measurement_sd_floor and meas_var is not None:  # range and bearing only
        var_r, var_b, var_z = _maximum(var_r, meas_var[0]), _maximum(var_b, meas_var[1]), _maximum(var_z, 0.0)
    return {
        "range_m": rho,
        "bearing_deg": math.degrees(math.atan2(right, forward)),
        "z_m": down,
        "range_sd_m": math.sqrt(_maximum(var_r, 0.0)),  # np.clip(var, 0, None) is this
        "bearing_sd_deg": math.sqrt(_maximum(var_b, 0.0)),
        "z_sd_m": math.sqrt(_maximum(var_z, 0.0)),
        "forward_m": forward,
        "right_m": right,
        "down_m": down,
        "v_forward_mps": v_forward,
        "v_right_mps": v_right,
        "v_down_mps": v_down,
        "range_rate_mps": (forward * v_forward + right * v_right) / rho_safe,
        "bearing_rate_dps": (forward * v_right - right * v_forward) / rho_safe**2 / _DEG,
    }


def _maximum(a: float, b: float) -> float:
    """``np.maximum`` of two floats: NaN if either is NaN, ``b`` when they compare equal (as numpy's
    vectorised loop gives for 0.0 and −0.0)."""
    return a if a > b or a != a else b
