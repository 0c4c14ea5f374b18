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
class Observation:
    """One frame's estimate, or why there is none.

    ``found`` False: ``stage`` names the stage that rejected the frame and ``reason`` says why; the
    numeric fields are NaN. ``cov`` is the 3×3 covariance of (range_m, bearing_deg, z_m) from error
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
    def not_found(stage: str, reason: str) -> Observation:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}")
        return Observation(found=False, stage=stage, reason=reason)
