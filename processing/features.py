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
    "WidthTable",
    "width_table",
    "band_contrast",
    "pooled_derivative",
    "edge_separation",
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
    l_body_gain: float
    """dw/ds of the blur correction at the measured width: how much an edge-separation error is amplified
    in ``l_body_px`` (≈ 1 for wide lines, larger for lines near the blur's size)."""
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


def _crossing(prof: np.ndarray, start: int, step: int, stop: int, level: float) -> int | None:
    """First index walking from ``start`` by ``step`` (up to, excluding, ``stop``) where ``prof`` rises
    to ``level`` or above."""
    i = start
    while i != stop:
        if prof[i] >= level:
            return i
        i += step
    return None


def tail_length(
    grey: np.ndarray, u_band: float, slope: float, v_centre: float, reach: float, half_width: int, core: float
) -> tuple[float, float] | None:
    """The tail band's top and bottom ends along its line ``u = u_band + slope·(v − v_centre)``.

    The profile is the mean of ``2·half_width + 1`` columns around the line, rows v_centre ± ``reach``.
    The band's level is the median over v_centre ± ``core`` (certainly inside the band: it is centred on
    the body line); walking out from the centre, each end is first located where the profile rises
    half-way to the brightest level on that side, then refined to the steepest step within two pixels
    of it (central differences, parabolic sub-pixel peak), which is where a blurred step edge lies.
    Nearer clutter beyond the fin cannot pull the end outwards. Returns ``(v_top, v_bottom)`` or None.
    """
    h, w = grey.shape
    r = math.ceil(reach) + 3
    v0, v1 = max(0, math.floor(v_centre) - r), min(h - 1, math.ceil(v_centre) + r)
    if not v0 < v_centre < v1:
        return None
    v = np.arange(v0, v1 + 1)
    u = np.clip(np.rint(u_band + slope * (v - v_centre)).astype(np.int64), half_width, w - 1 - half_width)
    prof = np.zeros(v.size, dtype=np.float64)
    for du in range(-half_width, half_width + 1):
        prof += grey[v, u + du]
    prof /= 2 * half_width + 1
    grad = np.zeros_like(prof)
    grad[1:-1] = 0.5 * (prof[2:] - prof[:-2])
    ic = int(round(v_centre)) - v0
    k = max(1, int(core))
    if ic - k < 2 or ic + k > v.size - 3:
        return None
    inside = float(np.median(prof[ic - k : ic + k + 1]))
    ends = []
    for step, g in ((-1, -grad), (+1, grad)):
        stop = 0 if step < 0 else v.size - 1
        side = prof[: ic + 1] if step < 0 else prof[ic:]
        level = 0.5 * (inside + float(side.max()))
        i = _crossing(prof, ic, step, stop, level)
        if i is None or not level > inside or i in (0, v.size - 1):
            return None
        lo, hi = max(1, min(i, i - step) - 2), min(v.size - 2, max(i, i - step) + 2)
        j = lo + int(np.argmax(g[lo : hi + 1]))
        ends.append(v0 + _subpixel_peak(g, j))
    return ends[0], ends[1]


@dataclass(frozen=True, slots=True)
class WidthTable:
    """Edge separation s(w) of a dark bar of width w blurred by the optics (Gaussian σ) and measured as
    the distance between the extrema of its central-difference derivative: s ≈ w for w ≫ σ, and
    s → 2·√(σ² + 1/3) as w → 0. Inverted by interpolation (:meth:`width`)."""

    w: np.ndarray
    s: np.ndarray

    def width(self, sep: float) -> tuple[float, float]:
        """(w, dw/ds) for a measured separation (w = 0 below the separation of a vanishing bar)."""
        if sep <= self.s[0]:
            i = 1
            return 0.0, float((self.w[i] - self.w[0]) / max(self.s[i] - self.s[0], 1e-9))
        w = float(np.interp(sep, self.s, self.w))
        i = int(np.clip(np.searchsorted(self.s, sep), 1, self.s.size - 1))
        return w, float((self.w[i] - self.w[i - 1]) / max(self.s[i] - self.s[i - 1], 1e-9))


def width_table(psf_sigma_px: float, w_max: float = 60.0) -> WidthTable:
    """The :class:`WidthTable` for a Gaussian point-spread function of ``psf_sigma_px``."""
    sig = math.sqrt(psf_sigma_px**2 + 1.0 / 3.0)  # + the central difference over ±1 px (a 2-px box)
    ws = np.linspace(0.0, w_max, 601)
    x = np.linspace(0.0, w_max / 2.0 + 6.0 * sig, 4001)
    d = np.exp(-((x[None, :] - ws[:, None] / 2.0) ** 2) / (2 * sig**2)) - np.exp(
        -((x[None, :] + ws[:, None] / 2.0) ** 2) / (2 * sig**2)
    )
    sep = 2.0 * x[np.argmax(d, axis=1)]
    sep = np.maximum.accumulate(sep)  # monotonic for the inversion
    keep = np.concatenate(([True], np.diff(sep) > 1e-9))
    return WidthTable(w=ws[keep], s=sep[keep])


def _sample_rows(grey: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``grey`` down each column ``u`` (int) at float rows ``v`` (same shape)."""
    v0 = np.floor(v).astype(np.int64)
    f = v - v0
    return (1.0 - f) * grey[v0, u] + f * grey[v0 + 1, u]


def band_contrast(grey: np.ndarray, fit: LineFit, u: np.ndarray, r: float) -> np.ndarray:
    """Darkness of the body line per column ``u`` (int array): ½(I(v − r) + I(v + r)) − I(v) at the line's
    row v (linear shading cancels). float64, same shape as ``u``."""
    v = fit.slope * u + fit.intercept
    mid = _sample_rows(grey, u, v)
    above = _sample_rows(grey, u, v - r)
    below = _sample_rows(grey, u, v + r)
    return 0.5 * (above + below) - mid


def pooled_derivative(
    grey: np.ndarray, fit: LineFit, u_lo: int, u_hi: int, half: int, bin_px: float = 0.25
) -> tuple[np.ndarray, np.ndarray] | None:
    """The derivative across the body line, pooled over columns u_lo…u_hi and binned by the sub-pixel
    offset from the line: ``(y, dI/dy)`` float64 arrays (bin centres, px; grey levels per px).

    Each column's central differences (I(r+1) − I(r−1))/2 at offsets y = r − v_line(u) are averaged per
    ``bin_px`` bin; empty bins are filled by linear interpolation. Differencing removes each column's
    brightness; pooling many sub-pixel phases samples the blurred edge profile finely.
    """
    h, w = grey.shape
    u = np.arange(max(0, u_lo), min(w - 1, u_hi) + 1)
    if u.size == 0:
        return None
    vl = fit.slope * u + fit.intercept
    k = np.arange(-half - 1, half + 2)
    rows = np.rint(vl).astype(np.int64)[:, None] + k[None, :]
    if rows.min() < 0 or rows.max() > h - 1:
        return None
    p = grey[rows, u[:, None]].astype(np.float64)
    d = 0.5 * (p[:, 2:] - p[:, :-2])
    y = rows[:, 1:-1] - vl[:, None]
    nb = int(round(2 * (half + 0.5) / bin_px))
    idx = np.clip(np.floor((y + half + 0.5) / bin_px).astype(np.int64), 0, nb - 1).ravel()
    cnt = np.bincount(idx, minlength=nb)
    tot = np.bincount(idx, weights=d.ravel(), minlength=nb)
    yc = -half - 0.5 + (np.arange(nb) + 0.5) * bin_px
    ok = cnt > 0
    if ok.sum() < 3:
        return None
    dd = np.interp(yc, yc[ok], tot[ok] / cnt[ok])
    return yc, dd


def edge_separation(y: np.ndarray, d: np.ndarray, reach: float) -> tuple[float, float, float] | None:
    """Top and bottom edges of a dark line from its derivative profile: the minimum of dI/dy (bright above
    → dark) in [−reach, 1] and the maximum in [−1, reach] (sub-pixel, parabolic). Returns
    ``(separation, y_top, slope_contrast)`` or None."""
    top = np.flatnonzero((y >= -reach) & (y <= 1.0))
    bot = np.flatnonzero((y >= -1.0) & (y <= reach))
    if top.size < 3 or bot.size < 3:
        return None
    it = int(top[np.argmin(d[top])])
    ib = int(bot[np.argmax(d[bot])])
    step = float(y[1] - y[0])
    yt = float(y[0]) + step * _subpixel_peak(d, it)
    yb = float(y[0]) + step * _subpixel_peak(d, ib)
    if not yb > yt:
        return None
    return yb - yt, yt, 0.5 * (float(d[ib]) - float(d[it]))


def _walk_end(c: np.ndarray, level: float, start: int, step: int) -> float:
    """From index ``start`` walking by ``step`` (±1), the fractional index where ``c`` drops below
    ``level`` for two consecutive samples (linear interpolation at the first); the last index if never."""
    i = start
    n = c.size
    while 0 <= i + step < n:
        j = i + step
        if c[j] < level and (not 0 <= j + step < n or c[j + step] < level):
            a0, a1 = c[i], c[j]
            t = (a0 - level) / (a0 - a1) if a0 != a1 else 0.5
            return i + step * float(np.clip(t, 0.0, 1.0))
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
    table: WidthTable,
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
    # ---- body line: width (edge separation, pooled over the plateau's central 60 %) and ends
    p0f = float(level_to_full(float(cols.plateau[0]), level)) - 0.5 * s
    p1f = float(level_to_full(float(cols.plateau[1]), level)) + 0.5 * s
    length_guess = p1f - p0f
    if length_guess < fc.min_body_columns:
        return Rejection("features", "body line too short")
    t_guess = length_guess * fish.body_width_m / fish.body_line_len_m
    reach = 1.0 * t_guess + 2.0 * fc.psf_sigma_px + 1.5
    half = min(60, math.ceil(reach) + 2)
    pooled = pooled_derivative(
        grey, body_fit, math.ceil(p0f + 0.2 * length_guess), math.floor(p1f - 0.2 * length_guess), half
    )
    if pooled is None:
        return Rejection("features", "body line too close to the image border for its profile")
    edges = edge_separation(pooled[0], pooled[1], reach)
    if edges is None:
        return Rejection("features", "no edges across the body line")
    sep, y_top, _contrast = edges
    l_body, dw_ds = table.width(sep)
    # re-centre the line on the band (the level-ℓ fit is good to about a pixel)
    body_fit = LineFit(body_fit.slope, body_fit.intercept + y_top + 0.5 * sep, body_fit.n, body_fit.rms)
    # ends: where the line's darkness falls below half its median over the plateau's centre
    r = max(2.0, 0.5 * max(l_body, sep) + 2.0 * fc.psf_sigma_px)
    h, w = grey.shape
    ext = math.ceil(0.15 * length_guess) + 2 * (1 << level)
    u_all = np.arange(max(0, math.floor(p0f) - ext), min(w - 1, math.ceil(p1f) + ext) + 1)
    v_all = body_fit.slope * u_all + body_fit.intercept
    ok = (v_all - r >= 0) & (v_all + r + 1 <= h - 1)
    if int(ok.sum()) < fc.min_body_columns:
        return Rejection("features", "body line too close to the image border")
    u_all = u_all[ok]
    c = band_contrast(grey, body_fit, u_all, r)
    centre_sel = (u_all >= p0f + 0.25 * length_guess) & (u_all <= p1f - 0.25 * length_guess)
    if int(centre_sel.sum()) < 3:
        return Rejection("features", "body line too short for its profile")
    ref = float(np.median(c[centre_sel]))
    if not ref > 0:
        return Rejection("features", "no intensity dip along the body line")
    mid_i = int(np.flatnonzero(centre_sel)[int(centre_sel.sum()) // 2])
    u_left = float(u_all[0]) + _walk_end(c, 0.5 * ref, mid_i, -1)
    u_right = float(u_all[0]) + _walk_end(c, 0.5 * ref, mid_i, +1)
    if u_right - u_left < fc.min_body_columns:
        return Rejection("features", "body line too short")
    # centre point: the band's midpoint
    u_c = 0.5 * (u_left + u_right)
    v_c = body_fit.at(u_c)
    # ---- tail length on the full-resolution frame
    tail_cols_f = (
        float(level_to_full(float(cols.tail[0]), level)) - 0.5 * s,
        float(level_to_full(float(cols.tail[1]), level)) + 0.5 * s,
    )
    l_guess = s * (cols.tail_rows[1] - cols.tail_rows[0] + 1)
    # the band's line: in the upper and the lower half of the tail (the band is centred on the body
    # line's extension), the darkest column of the tail region — the band is the widest and darkest of
    # the tail's stripes; the line through the two is the band's centre line
    c_lo = max(0, math.floor(tail_cols_f[0]) - (1 << level))
    c_hi = min(w - 1, math.ceil(tail_cols_f[1]) + (1 << level))
    v_t = body_fit.at(0.5 * (tail_cols_f[0] + tail_cols_f[1]))
    l_expect = length_guess * fish.tail_len_m / fish.body_line_len_m
    l_in = min(l_guess, l_expect)
    pts = []
    for lo_f, hi_f in ((-0.35, -0.08), (0.08, 0.35)):
        r_lo = max(0, round(v_t + lo_f * l_in))
        r_hi = min(h - 1, round(v_t + hi_f * l_in))
        if c_hi - c_lo < 2 or r_hi < r_lo:
            return Rejection("features", "tail region too small")
        colmean = grey[r_lo : r_hi + 1, c_lo : c_hi + 1].mean(axis=0, dtype=np.float64)
        j = int(np.argmin(colmean))
        pts.append((c_lo + _subpixel_peak(colmean, j), 0.5 * (r_lo + r_hi)))
    (u_up, v_up), (u_dn, v_dn) = pts
    band_slope = (u_dn - u_up) / (v_dn - v_up) if v_dn > v_up else 0.0
    if abs(math.degrees(math.atan(band_slope))) > fc.max_tail_tilt_deg:
        return Rejection("features", f"tail band {math.degrees(math.atan(band_slope)):.1f}° from vertical")
    u_band = 0.5 * (u_up + u_dn)
    v_band = 0.5 * (v_up + v_dn)
    # where the band line meets the body line (the band's centre)
    for _ in range(2):
        v_t = body_fit.at(u_band)
        u_band = 0.5 * (u_up + u_dn) + band_slope * (v_t - v_band)
    v_t = body_fit.at(u_band)
    tail_fit = LineFit(band_slope, u_band - band_slope * v_t, 2, abs(u_dn - u_up - band_slope * (v_dn - v_up)))
    w_t = l_guess * fish.tail_band_width_m / fish.tail_len_m
    hw = max(0, round(w_t / 4.0))
    reach = 0.5 * max(1.3 * l_guess, 1.8 * l_expect)
    ends = tail_length(grey, u_band, tail_fit.slope, v_t, reach, hw, 0.25 * l_in)
    if ends is None:
        return Rejection("features", "no tail band ends found (or too close to the image border)")
    v_top, v_bot = ends
    up, down = v_t - v_top, v_bot - v_t
    if up <= 0 or down <= 0:
        return Rejection("features", "tail band does not straddle the body line")
    symmetric = abs(up - down) <= max(2.5, 0.15 * (up + down))
    length_v = up + down if symmetric else 2.0 * min(up, down)
    l_tail = length_v * math.sqrt(1.0 + tail_fit.slope**2)
    if not symmetric:
        v_top, v_bot = v_t - 0.5 * length_v, v_t + 0.5 * length_v
    tail_top = (u_band + tail_fit.slope * (v_top - v_t), v_top)
    tail_bottom = (u_band + tail_fit.slope * (v_bot - v_t), v_bot)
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
        l_body_gain=dw_ds,
        tail_symmetric=symmetric,
    )
