"""The result of the single-frame estimator (seed 000, sections 4–5): one frozen observation per frame.

Conventions (the same as the simulator's ``/sim/truth``): camera frame x right, y down, z forward.
``range_m`` = √(forward² + right²), ``bearing_deg`` = atan2(right, forward) in degrees (positive: fish
right of the image centre), ``z_m`` = down offset (positive: fish below the optical axis).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Stages that can reject a frame, in pipeline order (``Observation.stage``).
STAGES = ("input", "scaling", "gabor", "threshold", "rows", "columns", "features", "position")


@dataclass(frozen=True, slots=True)
class Line:
    """A fitted image line: points (u, v) in pixels of the full-resolution frame, from ``p0`` to ``p1``."""

    u0: float
    v0: float
    u1: float
    v1: float

    @property
    def length_px(self) -> float:
        return float(np.hypot(self.u1 - self.u0, self.v1 - self.v0))

    @property
    def angle_deg(self) -> float:
        """Angle of p0→p1 from the image +u axis, degrees, in (−180, 180] (v down)."""
        return float(np.degrees(np.arctan2(self.v1 - self.v0, self.u1 - self.u0)))


@dataclass(frozen=True, slots=True)
class Blob:
    """Where a fish the estimator could not measure is in the image (the end-on fallback,
    :class:`processing.config.BlobConfig`): the largest connected region of the thresholded Gabor
    response, in full-resolution pixels, and its direction through the pinhole model.

    ``bearing_deg`` = atan2(u − c_x, f_x) (as eq. 13's ψ), ``elevation`` = (v − c_y)/f_y = Z/forward, the
    down offset per metre ahead; their standard deviations from the region's extent. ``range_m``: a
    coarse range from the region's height (``BlobConfig.height_m``), with ``range_sd_m``.
    """

    u_px: float
    v_px: float
    width_px: float
    height_px: float
    area_px: float
    bearing_deg: float
    elevation: float
    bearing_sd_deg: float
    elevation_sd: float
    range_m: float
    range_sd_m: float


@dataclass(frozen=True, slots=True)
class Observation:
    """One frame's estimate, or why there is none.

    ``found`` False: ``stage`` names the stage that rejected the frame and ``reason`` says why; the
    numeric fields are NaN; ``blob`` may still say where in the image an unmeasurable fish is. ``cov`` is the 3×3 covariance of (range_m, bearing_deg, z_m) from error
    propagation (eq. 14); the standard deviations are the square roots of its diagonal.
    """

    found: bool
    stage: str = ""
    reason: str = ""
    tail_line: Line | None = None
    body_line: Line | None = None
    l_tail_px: float = float("nan")
    l_body_px: float = float("nan")
    d_tail_m: float = float("nan")
    d_body_m: float = float("nan")
    d_fused_m: float = float("nan")
    range_m: float = float("nan")
    bearing_deg: float = float("nan")
    z_m: float = float("nan")
    cov: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    row_interval: tuple[int, int] | None = None
    col_interval: tuple[int, int] | None = None
    # Added by the estimator (seed 000, §4.3/§5): the centre point (band midpoint) in full-resolution
    # pixels, and the standard deviations of the two feature depths and the fusion gain K (eq. 12).
    centre_uv: tuple[float, float] | None = None
    d_tail_sd_m: float = float("nan")
    d_body_sd_m: float = float("nan")
    fusion_gain: float = float("nan")
    blob: Blob | None = None
    window: tuple[int, int, int, int] | None = None
    """The search window stages 2–3 were restricted to, ``(u0, v0, u1, v1)`` full-resolution pixels
    (columns u0 ≤ u < u1, rows v0 ≤ v < v1); None: the whole frame."""

    @property
    def range_sd_m(self) -> float:
        return float(np.sqrt(self.cov[0, 0]))

    @property
    def bearing_sd_deg(self) -> float:
        return float(np.sqrt(self.cov[1, 1]))

    @property
    def z_sd_m(self) -> float:
        return float(np.sqrt(self.cov[2, 2]))

    @staticmethod
    def not_found(stage: str, reason: str, window: tuple[int, int, int, int] | None = None) -> Observation:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}")
        return Observation(found=False, stage=stage, reason=reason, window=window)

    def with_blob(self, blob: Blob | None) -> Observation:
        """This (not-found) observation with ``blob`` set."""
        if blob is None:
            return self
        return Observation(found=False, stage=self.stage, reason=self.reason, blob=blob, window=self.window)
