"""Stage 5 — feature extraction (seed 000, §4.3, eq. 9): the tail and body lines and their lengths.

Two steps:

1. On the segmented binary image (pyramid level ℓ), as in the paper: for every row of the tail interval
   the leftmost and rightmost tail pixels (U1, V1), (U2, V2) give a centre point (eq. 9)
   ``U0 = (U1 + U2)/2, V0 = (V1 + V2)/2``, and a least-squares line through the centre points is the
   tail line (fitted as u = α·v + β since it is near vertical). The same per column of the body plateau
   (topmost and bottommost pixels) gives the body's central line (v = α·u + β).
2. On the full-resolution greyscale frame, around those lines, the two lengths the position stage scales
   (eq. 10), to sub-pixel precision — the binary image at level ℓ quantises them to 2^ℓ pixels, which
   at 2 m is 8 % of the tail and 100 % of the body line's width:

   * ``l_tail``: the tail band's height along the tail line, between the steepest intensity steps at its
     top and bottom ends of the profile down the band's darkest column;
   * ``l_body``: the body line's *width* (thickness), from the second moment of its intensity dip across
     the line, corrected for the optics' blur: a bar of width w blurred by a Gaussian of σ has variance
     w²/12 + σ², so w = √(12·(m₂/m₀ − σ²)), with m₀, m₂ the dip's zeroth and central second moments;
   * the body line's two ends, where the dip's area falls to half its median, give the centre point
     (the band's midpoint, the fish's centre point).

All coordinates returned are full-resolution pixels (u right, v down, pixel centres at integers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from processing.config import EstimatorConfig
from processing.gabor import level_to_full
from processing.segment import ColumnSegment, Rejection, RowSegment

__all__ = [
    "LineFit",
    "Features",
    "row_extremes",
    "column_extremes",
    "centre_points",
    "fit_line",
    "tail_centre_points",
    "body_centre_points",
    "tail_length",
    "body_profile",
    "extract_features",
]


@dataclass(frozen=True, slots=True)
class LineFit:
    """A least-squares line ``dep = slope·ind + intercept`` (ind = v for the tail, u for the body)."""

    slope: float
    intercept: float
    n: int
    rms: float

    def at(self, ind: float) -> float:
        return self.slope * ind + self.intercept


@dataclass(frozen=True, slots=True)
class Features:
    """Stage 5's output, full-resolution pixels."""

    tail_fit: LineFit
    """Tail line, u = slope·v + intercept."""
    body_fit: LineFit
    """Body line, v = slope·u + intercept."""
    tail_top: tuple[float, float]
    """(u, v) of the tail band's top end."""
    tail_bottom: tuple[float, float]
    """(u, v) of the tail band's bottom end."""
    body_front: tuple[float, float]
    """(u, v) of the body line's end away from the tail."""
    body_rear: tuple[float, float]
    """(u, v) of the body line's end at the tail."""
    centre: tuple[float, float]
    """(u, v) of the centre point: the body line's midpoint."""
    l_tail_px: float
    """Tail band height along the tail line."""
    l_body_px: float
    """Body line width (thickness) at the centre point."""
    tail_symmetric: bool
    """False when one end of the tail band was cut short or extended by clutter and ``l_tail_px`` was
    taken as twice the shorter half (the band is centred on the body line)."""


# --------------------------------------------------------------------------------------------------
# eq. 9 on the binary image
# --------------------------------------------------------------------------------------------------


def row_extremes(sub: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each row of an h×w 0/1 array: (has pixels, leftmost column, rightmost column), (h,) each."""
    b = sub.astype(bool, copy=False)
    has = b.any(axis=1)
    left = np.argmax(b, axis=1)
    right = b.shape[1] - 1 - np.argmax(b[:, ::-1], axis=1)
    return has, left, right


def column_extremes(sub: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each column of an h×w 0/1 array: (has pixels, topmost row, bottommost row), (w,) each."""
    has, top, bottom = row_extremes(sub.T)
    return has, top, bottom


def centre_points(
    u1: np.ndarray, v1: np.ndarray, u2: np.ndarray, v2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 9: ``U0 = (U1 + U2)/2``, ``V0 = (V1 + V2)/2`` (float64 arrays of equal shape)."""
    return (u1 + u2) / 2.0, (v1 + v2) / 2.0  # eq. 9


def fit_line(ind: np.ndarray, dep: np.ndarray) -> LineFit:
    """Least-squares line ``dep = slope·ind + intercept`` through ≥ 1 points (1 point: slope 0)."""
    x = np.asarray(ind, dtype=np.float64)
    y = np.asarray(dep, dtype=np.float64)
    n = x.size
    if n == 0:
        raise ValueError("fit_line needs at least one point")
    mx, my = float(x.mean()), float(y.mean())
    sxx = float(((x - mx) ** 2).sum())
    slope = float(((x - mx) * (y - my)).sum()) / sxx if sxx > 0 else 0.0
    intercept = my - slope * mx
    rms = float(np.sqrt(np.mean((y - (slope * x + intercept)) ** 2)))
    return LineFit(slope=slope, intercept=intercept, n=n, rms=rms)


def tail_centre_points(mask: np.ndarray, rows: tuple[int, int], cols: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Centre points (U0, V0) (level-ℓ pixels) of the tail: per row of ``rows``, the mid-point of the
    leftmost and rightmost pixels within ``cols`` (eq. 9); rows without pixels are skipped."""
    sub = mask[rows[0] : rows[1] + 1, cols[0] : cols[1] + 1]
    has, left, right = row_extremes(sub)
    v = np.arange(rows[0], rows[1] + 1, dtype=np.float64)[has]
    u0, v0 = centre_points(cols[0] + left[has].astype(np.float64), v, cols[0] + right[has].astype(np.float64), v)
    return u0, v0


def body_centre_points(mask: np.ndarray, rows: tuple[int, int], cols: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Centre points (U0, V0) (level-ℓ pixels) of the body line: per column of ``cols``, the mid-point of
    the topmost and bottommost pixels within ``rows`` (eq. 9); empty columns are skipped."""
    sub = mask[rows[0] : rows[1] + 1, cols[0] : cols[1] + 1]
    has, top, bottom = column_extremes(sub)
    u = np.arange(cols[0], cols[1] + 1, dtype=np.float64)[has]
    u0, v0 = centre_points(u, rows[0] + top[has].astype(np.float64), u, rows[0] + bottom[has].astype(np.float64))
    return u0, v0


# --------------------------------------------------------------------------------------------------
# Sub-pixel measurements on the full-resolution grey frame
# --------------------------------------------------------------------------------------------------


def _subpixel_peak(y: np.ndarray, i: int) -> float:
    """Parabolic interpolation of the extremum of ``y`` at index ``i`` (0 < i < len − 1)."""
    if i <= 0 or i >= y.size - 1:
        return float(i)
    a, b, c = float(y[i - 1]), float(y[i]), float(y[i + 1])
    den = a - 2.0 * b + c
    if den == 0.0:
        return float(i)
    return float(i) + 0.5 * (a - c) / den


def tail_length(
    grey: np.ndarray, u_band: float, slope: float, v_centre: float, l_guess: float, half_width: int
) -> tuple[float, float, float, float] | None:
    """The tail band's top and bottom ends along its line ``u = u_band + slope·(v − v_centre)``.

    Samples the mean of ``2·half_width + 1`` columns around the line for rows v_centre ± 0.85·l_guess and
    takes, in windows around v_centre ± l_guess/2, the steepest dark-inside steps (sub-pixel, parabolic).
    Returns ``(v_top, v_bottom, contrast_top, contrast_bottom)`` (contrasts in grey levels per pixel) or
    None if the window leaves the frame.
    """
    h, w = grey.shape
    reach = math.ceil(0.85 * l_guess) + 3
    v0, v1 = math.floor(v_centre) - reach, math.ceil(v_centre) + reach
    if v0 < 1 or v1 > h - 2:
        return None
    v = np.arange(v0, v1 + 1)
    u = np.rint(u_band + slope * (v - v_centre)).astype(np.int64)
    if u.min() - half_width < 0 or u.max() + half_width > w - 1:
        return None
    prof = np.zeros(v.size, dtype=np.float64)
    for du in range(-half_width, half_width + 1):
        prof += grey[v, u + du]
    prof /= 2 * half_width + 1
    grad = np.zeros_like(prof)
    grad[1:-1] = 0.5 * (prof[2:] - prof[:-2])
    win = max(3, math.ceil(0.2 * l_guess))
    top_c = v_centre - 0.5 * l_guess - v0
    bot_c = v_centre + 0.5 * l_guess - v0
    t_lo, t_hi = max(1, math.floor(top_c - win)), min(v.size - 2, math.ceil(top_c + win))
    b_lo, b_hi = max(1, math.floor(bot_c - win)), min(v.size - 2, math.ceil(bot_c + win))
    if t_hi <= t_lo or b_hi <= b_lo:
        return None
    it = t_lo + int(np.argmin(grad[t_lo : t_hi + 1]))  # bright above, dark below: dp/dv < 0
    ib = b_lo + int(np.argmax(grad[b_lo : b_hi + 1]))
    return v0 + _subpixel_peak(grad, it), v0 + _subpixel_peak(grad, ib), float(-grad[it]), float(grad[ib])


@dataclass(frozen=True, slots=True)
class BodyProfile:
    """The body line's intensity dip, column by column (full-resolution columns ``u``)."""

    u: np.ndarray
    """Columns, float64 (n,)."""
    area: np.ndarray
    """Zeroth moment of the dip per column (grey levels × px), float64 (n,)."""
    var: np.ndarray
    """Second central moment / zeroth per column (px²), float64 (n,); NaN where the area is ≤ 0."""
    centroid: np.ndarray
    """Dip centroid offset from the fitted line per column (px), float64 (n,)."""


def body_profile(grey: np.ndarray, fit: LineFit, u_lo: int, u_hi: int, half: int, base: int) -> BodyProfile | None:
    """Dips across the body line ``v = fit.at(u)`` for columns u_lo…u_hi: per column, ``2·half + 1`` rows
    centred on the line; a straight baseline through the outer ``base`` samples each side; the dip is
    baseline − intensity, its moments over the inner ``2·(half − base) + 1`` rows."""
    h, w = grey.shape
    u_lo, u_hi = max(0, u_lo), min(w - 1, u_hi)
    if u_hi < u_lo:
        return None
    u = np.arange(u_lo, u_hi + 1)
    vl = fit.slope * u + fit.intercept
    r0 = np.rint(vl).astype(np.int64)
    k = np.arange(-half, half + 1)
    rows = r0[:, None] + k[None, :]
    if rows.min() < 0 or rows.max() > h - 1:
        return None
    p = grey[rows, u[:, None]].astype(np.float64)
    y = rows - vl[:, None]
    outer = np.abs(k) > half - base
    yo, po = y[:, outer], p[:, outer]
    my, mp = yo.mean(axis=1, keepdims=True), po.mean(axis=1, keepdims=True)
    syy = ((yo - my) ** 2).sum(axis=1, keepdims=True)
    slope = ((yo - my) * (po - mp)).sum(axis=1, keepdims=True) / np.maximum(syy, 1e-12)
    inner = ~outer
    yi = y[:, inner]
    d = (mp + slope * (yi - my)) - p[:, inner]
    m0 = d.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = (d * yi).sum(axis=1) / m0
        var = (d * (yi - c[:, None]) ** 2).sum(axis=1) / m0
    var = np.where(m0 > 0, var, np.nan)
    return BodyProfile(u=u.astype(np.float64), area=m0, var=var, centroid=np.where(m0 > 0, c, np.nan))


def _half_crossing(area: np.ndarray, level: float, start: int, step: int) -> float:
    """From index ``start`` walking by ``step`` (±1), the fractional index where ``area`` first drops
    below ``level`` (linear interpolation); the last index if it never does."""
    i = start
    n = area.size
    while 0 <= i + step < n:
        j = i + step
        if area[j] < level:
            a0, a1 = area[i], area[j]
            t = (a0 - level) / (a0 - a1) if a0 != a1 else 0.5
            return i + step * float(t)
        i = j
    return float(i)


# --------------------------------------------------------------------------------------------------
# The stage
# --------------------------------------------------------------------------------------------------


def _to_full(fit: LineFit, s: float) -> LineFit:
    """A level-ℓ line ``dep = α·ind + β`` in full-resolution pixels (x_f = s(x + ½) − ½ on both axes):
    ``dep_f = α·ind_f + s·β + (s − 1)(1 − α)/2``."""
    return LineFit(
        slope=fit.slope,
        intercept=s * fit.intercept + 0.5 * (s - 1.0) * (1.0 - fit.slope),
        n=fit.n,
        rms=s * fit.rms,
    )


def extract_features(
    grey: np.ndarray,
    mask: np.ndarray,
    level: int,
    rows: RowSegment,
    cols: ColumnSegment,
    config: EstimatorConfig,
) -> Features | Rejection:
    """Stage 5: the tail and body lines (eq. 9, least squares) on the level-ℓ ``mask`` (H'×W' uint8 0/1)
    and the lengths l_tail, l_body and the centre point on the full-resolution ``grey`` (H×W uint8)."""
    fc = config.features
    fish = config.fish
    s = float(1 << level)
    # ---- tail line (eq. 9 + least squares), level ℓ → full resolution
    tu, tv = tail_centre_points(mask, cols.tail_rows, cols.tail)
    if tu.size < 2:
        return Rejection("features", "too few tail rows for a line fit")
    tail_fit_l = fit_line(tv, tu)
    tilt_t = math.degrees(math.atan(tail_fit_l.slope))
    if abs(tilt_t) > fc.max_tail_tilt_deg:
        return Rejection("features", f"tail line {tilt_t:.1f}° from vertical (max {fc.max_tail_tilt_deg}°)")
    # ---- body line
    a, b = rows.core
    margin = 2
    brows = (max(0, a - margin), min(mask.shape[0] - 1, b + margin))
    bu, bv = body_centre_points(mask, brows, cols.plateau)
    if bu.size < 2:
        return Rejection("features", "too few body-line columns for a line fit")
    body_fit_l = fit_line(bu, bv)
    tilt_b = math.degrees(math.atan(body_fit_l.slope))
    if abs(tilt_b) > fc.max_body_tilt_deg:
        return Rejection("features", f"body line {tilt_b:.1f}° from horizontal (max {fc.max_body_tilt_deg}°)")
    # full-resolution lines: u_f = s(u + ½) − ½ (same for v), so slopes are unchanged
    body_fit = _to_full(body_fit_l, s)
    tail_fit = _to_full(tail_fit_l, s)
    # ---- body line profile: width and ends, full resolution
    p0f = float(level_to_full(float(cols.plateau[0]), level)) - 0.5 * s
    p1f = float(level_to_full(float(cols.plateau[1]), level)) + 0.5 * s
    length_guess = p1f - p0f
    t_guess = length_guess * fish.body_width_m / fish.body_line_len_m
    base = 3
    half = min(40, math.ceil(0.75 * t_guess + 3.0 * fc.psf_sigma_px) + base + 1)
    ext = math.ceil(0.1 * length_guess) + 2 * (1 << level)
    prof = body_profile(grey, body_fit, math.floor(p0f) - ext, math.ceil(p1f) + ext, half, base)
    if prof is None or prof.u.size < fc.min_body_columns:
        return Rejection("features", "body line too close to the image border for its profile")
    inside = (prof.u >= p0f) & (prof.u <= p1f)
    core = prof.area[inside]
    if core.size < fc.min_body_columns:
        return Rejection("features", "body line too short for its profile")
    med = float(np.median(core))
    if not med > 0:
        return Rejection("features", "no intensity dip across the body line")
    mid_i = int(np.flatnonzero(inside)[core.size // 2])
    i_front = _half_crossing(prof.area, 0.5 * med, mid_i, -1)
    i_rear = _half_crossing(prof.area, 0.5 * med, mid_i, +1)
    u_left = float(prof.u[0] + i_front)
    u_right = float(prof.u[0] + i_rear)
    # width from the central 60 % of the band: pooled second moment, blur-corrected
    span = u_right - u_left
    if span < fc.min_body_columns:
        return Rejection("features", "body line too short")
    sel = (prof.u >= u_left + 0.2 * span) & (prof.u <= u_right - 0.2 * span) & (prof.area > 0)
    if int(sel.sum()) < fc.min_body_columns // 2:
        return Rejection("features", "body line profile too noisy")
    m0 = float(prof.area[sel].sum())
    m2 = float((prof.area[sel] * prof.var[sel]).sum())
    var = m2 / m0
    w2 = 12.0 * (var - fc.psf_sigma_px**2)
    l_body = math.sqrt(max(w2, 0.25))
    # centre point: the band's midpoint
    u_c = 0.5 * (u_left + u_right)
    v_c = body_fit.at(u_c)
    # ---- tail length on the full-resolution frame
    tail_cols_f = (
        float(level_to_full(float(cols.tail[0]), level)) - 0.5 * s,
        float(level_to_full(float(cols.tail[1]), level)) + 0.5 * s,
    )
    l_guess = s * (cols.tail_rows[1] - cols.tail_rows[0] + 1)
    # the band's column: the darkest column of the tail region over its central rows (the band is the
    # widest and darkest of the tail's stripes)
    h, w = grey.shape
    c_lo, c_hi = max(0, math.floor(tail_cols_f[0]) - 1), min(w - 1, math.ceil(tail_cols_f[1]) + 1)
    r_lo = max(0, round(v_c - 0.3 * l_guess))
    r_hi = min(h - 1, round(v_c + 0.3 * l_guess))
    if c_hi - c_lo < 1 or r_hi - r_lo < 2:
        return Rejection("features", "tail region too small")
    block = grey[r_lo : r_hi + 1, c_lo : c_hi + 1].astype(np.float64)
    # straighten along the tail line's tilt is unnecessary for |tilt| ≤ 15° over the central rows
    colmean = block.mean(axis=0)
    j = int(np.argmin(colmean))
    u_band_mid = c_lo + _subpixel_peak(colmean, j)
    v_mid = 0.5 * (r_lo + r_hi)
    u_band = u_band_mid + tail_fit.slope * (v_c - v_mid)
    w_t = l_guess * fish.tail_band_width_m / fish.tail_len_m
    hw = max(0, round(w_t / 4.0))
    ends = tail_length(grey, u_band, tail_fit.slope, v_c, l_guess, hw)
    if ends is None:
        return Rejection("features", "tail band too close to the image border")
    v_top, v_bot, c_top, c_bot = ends
    up, down = v_c - v_top, v_bot - v_c
    if up <= 0 or down <= 0:
        return Rejection("features", "tail band does not straddle the body line")
    symmetric = abs(up - down) <= max(2.0, 0.12 * (up + down))
    length_v = up + down if symmetric else 2.0 * min(up, down)
    l_tail = length_v * math.sqrt(1.0 + tail_fit.slope**2)
    if not symmetric:
        v_top, v_bot = v_c - 0.5 * length_v, v_c + 0.5 * length_v
    tail_top = (u_band + tail_fit.slope * (v_top - v_c), v_top)
    tail_bottom = (u_band + tail_fit.slope * (v_bot - v_c), v_bot)
    if cols.tail_on_right:
        front, rear = u_left, u_right
    else:
        front, rear = u_right, u_left
    return Features(
        tail_fit=tail_fit,
        body_fit=body_fit,
        tail_top=tail_top,
        tail_bottom=tail_bottom,
        body_front=(front, body_fit.at(front)),
        body_rear=(rear, body_fit.at(rear)),
        centre=(u_c, v_c),
        l_tail_px=l_tail,
        l_body_px=l_body,
        tail_symmetric=symmetric,
    )
