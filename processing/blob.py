"""The end-on fallback (not in the paper): where in the image a fish is that stages 4–6 cannot measure.

Seed 000's features (§4.3) need a fish near broadside: turned end-on, its tail band and body line
vanish and stages 4–6 reject the frame, yet the stripes that passed the Gabor threshold (stage 3) still
form a compact region where the fish is. :func:`find_blob` returns the largest 8-connected region of the
level-ℓ mask as a :class:`~processing.observation.Blob` — centroid, extent, and the direction through
the pinhole model — or None when no region reaches ``BlobConfig.min_area_px``. It gives no range, and
one frame cannot tell a fish from weed: the tracker uses it only to keep an existing track pointed at
its fish (:mod:`processing.tracker`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from processing.config import BlobConfig, CameraModel
from processing.observation import Blob

__all__ = ["find_blob"]


def find_blob(
    mask: np.ndarray, level: int, camera: CameraModel, cfg: BlobConfig, range_span_m: tuple[float, float]
) -> Blob | None:
    """The largest 8-connected region of the H'×W' 0/1 uint8 ``mask`` (pyramid level ``level``) in
    full-resolution pixels, or None (disabled, or no region of ``cfg.min_area_px``). Ties in area go to
    the region met first in raster order (the lowest label): deterministic."""
    if not cfg.enabled:
        return None
    s = 1 << level
    min_area = cfg.min_area_px / float(s * s)  # level-ℓ pixels
    if cv2.countNonZero(mask) < min_area:  # the whole mask is too small: no labelling needed
        return None
    # Labelled inside the set pixels' bounding box only (a few per cent of a frame's mask: a fifth of the
    # time), from an even row and column, so that BBDT's 2×2 blocks lie as on the whole mask: the same
    # regions, labelled in the same order. BBDT: the same labels, stats and centroids as the default
    # (Spaghetti) here, a third of its time on one thread (0.17 against 0.52 ms on a 320×240 frame of snow)
    bx, by, bw, bh = cv2.boundingRect(mask)
    x0, y0 = bx & ~1, by & ~1
    box = mask[y0 : by + bh, x0 : bx + bw]
    n, _labels, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(box, 8, cv2.CV_32S, cv2.CCL_BBDT)
    if n < 2:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    i = int(np.argmax(areas))  # first of the largest
    area = int(areas[i])
    if float(area) < min_area:
        return None
    cx_l, cy_l = (_shifted_mean(float(c), area, o) for c, o in zip(centroids[i + 1], (x0, y0), strict=True))
    u = s * (cx_l + 0.5) - 0.5  # level-ℓ pixel centre → full resolution (gabor.level_to_full)
    v = s * (cy_l + 0.5) - 0.5
    width = float(stats[i + 1, cv2.CC_STAT_WIDTH] * s)
    height = float(stats[i + 1, cv2.CC_STAT_HEIGHT] * s)
    xn = (u - camera.cx) / camera.fx
    forward = camera.fy * cfg.height_m / height  # forward = f_y·H/h
    rng = forward * math.sqrt(1.0 + xn * xn)  # ρ = forward·√(1 + x_n²)
    if not range_span_m[0] <= rng <= range_span_m[1]:  # outside the estimator's working range: not this fish
        return None
    # σ_u² = σ_0² + (k·w)² + (f_x·σ_lat/forward)²: centroid, extent, and the centre's offset across the line
    # of sight (the region may be the fish's near end alone)
    sd_u = math.sqrt(cfg.sd_floor_px**2 + (cfg.sd_extent_frac * width) ** 2 + (camera.fx * cfg.lateral_sd_m / forward) ** 2)
    sd_v = math.hypot(cfg.sd_floor_px, cfg.sd_extent_frac * height)
    return Blob(
        u_px=u,
        v_px=v,
        width_px=width,
        height_px=height,
        area_px=float(area) * s * s,
        bearing_deg=math.degrees(math.atan2(u - camera.cx, camera.fx)),  # ψ = atan(p_u/(kf)), as eq. 13
        elevation=(v - camera.cy) / camera.fy,  # Z / forward = p_v/(kf), as eq. 13
        # dψ/du = f_x / (f_x² + (u − c_x)²) rad per pixel
        bearing_sd_deg=math.degrees(sd_u / (camera.fx * (1.0 + xn * xn))),
        elevation_sd=sd_v / camera.fy,
        range_m=rng,
        range_sd_m=cfg.range_sd_frac * rng,
    )


def _shifted_mean(mean: float, count: int, offset: int) -> float:
    """The whole mask's centroid coordinate from the box's: OpenCV divides the exact integer sum of a region's
    coordinates by its area, so the box's sum is ``round(mean·count)`` (the quotient is within an ulp, far
    under ½), and the whole mask's ``(sum + offset·count) / count`` is the quotient OpenCV would have given."""
    return (round(mean * count) + offset * count) / count
