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

   * the body line, re-centred on its intensity dip in each half (its slope and offset), its two ends
     (where the line's darkness falls to half its median and stays there) and so the centre point, the
     band's midpoint;
   * ``l_body``, the body line's *width* (thickness): the distance between the extrema of the intensity
     derivative across it, pooled over the central 60 % of the line at every sub-pixel phase the line's
     slope offers, corrected for the optics' blur by :class:`WidthTable` (a thin line's edges merge);
   * ``l_tail``, the tail band's height: the band's column is the centre of the darkest run of columns
     just past the body line's rear end, in the upper and in the lower half of the tail; walking out
     from the body line down that column, each end is the first significant dark→bright step.

All coordinates returned are full-resolution pixels (u right, v down, pixel centres at integers).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import cv2
import numpy as np

from processing.config import EstimatorConfig
from processing.gabor import level_to_full
from processing.jit import add_reduce, jit
from processing.segment import ColumnSegment, Rejection, RowSegment

__all__ = [
    "LineFit",
    "Features",
    "centre_points",
    "fit_line",
    "tail_centre_points",
    "body_centre_points",
    "tail_length",
    "WidthTable",
    "width_table",
    "LineStrip",
    "edge_separation",
    "dip_centre",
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


# --------------------------------------------------------------------------------------------------
# eq. 9 on the binary image
# --------------------------------------------------------------------------------------------------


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
    slope, intercept, rms = _k_fit_line(x.ravel(), y.ravel())  # means, then Σdx², Σdx·dy and Σr² about them
    return LineFit(slope=slope, intercept=intercept, n=n, rms=rms)


def tail_centre_points(mask: np.ndarray, rows: tuple[int, int], cols: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Centre points (U0, V0) (level-ℓ pixels) of the tail: per row of ``rows``, the mid-point of the
    leftmost and rightmost pixels within ``cols`` (eq. 9); rows without pixels are skipped."""
    # eq. 9, U0 = (U1 + U2)/2 with U1 = c0 + left, U2 = c0 + right, V0 = V1 = V2 = the row (exact: integers)
    return _k_row_centres(mask[rows[0] : rows[1] + 1, cols[0] : cols[1] + 1], cols[0], rows[0])


def body_centre_points(mask: np.ndarray, rows: tuple[int, int], cols: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Centre points (U0, V0) (level-ℓ pixels) of the body line: per column of ``cols``, the mid-point of
    the topmost and bottommost pixels within ``rows`` (eq. 9); empty columns are skipped."""
    # eq. 9, V0 = (V1 + V2)/2 with V1 = r0 + top, V2 = r0 + bottom, U0 = U1 = U2 = the column (exact)
    return _k_column_centres(mask[rows[0] : rows[1] + 1, cols[0] : cols[1] + 1], cols[0], rows[0])


# --------------------------------------------------------------------------------------------------
# Sub-pixel measurements on the full-resolution grey frame
# --------------------------------------------------------------------------------------------------


def tail_length(
    grey: np.ndarray, u_band: float, slope: float, v_centre: float, reach: float, half_width: int, core: float
) -> tuple[float, float] | None:
    """The tail band's top and bottom ends along its line ``u = u_band + slope·(v − v_centre)``.

    The profile is the mean of ``2·half_width + 1`` columns around the line, rows v_centre ± ``reach``.
    Walking out from the centre (the band is centred on the body line; ±``core`` rows are surely inside
    it), each end is the first significant dark→bright step: a local maximum of the central-difference
    gradient at least 4 × the gradient noise inside the band and a quarter of the strongest step on that
    side; sub-pixel by a parabola. An outer step (fin membrane to water, a frond beyond the fin) is not
    taken even when it is the steeper. Returns ``(v_top, v_bottom)`` or None.
    """
    top, bottom, ok = _k_tail_length(
        grey, float(u_band), float(slope), float(v_centre), float(reach), int(half_width), float(core)
    )
    return (top, bottom) if ok else None


@dataclass(frozen=True, slots=True)
class WidthTable:
    """Edge separation s(w) of a dark bar of width w blurred by the optics (Gaussian σ) and measured as
    the distance between the extrema of its central-difference derivative: s ≈ w for w ≫ σ, and
    s → about 2.3σ as w → 0. Inverted by interpolation (:meth:`width`)."""

    w: np.ndarray
    s: np.ndarray

    def width(self, sep: float) -> tuple[float, float]:
        """(w, dw/ds) for a measured separation; the gain dw/ds is a central difference over ±0.5 px of
        separation. Below the separation of a vanishing bar the width is not resolved: w is floored at
        half a pixel and the gain made large (the fusion then ignores the body line)."""
        if sep <= float(self.s[0]) + 0.05:
            return 0.5, 10.0
        # one np.interp for the three (left=0 applies only below s[0], where sep and sep + 0.5 are not)
        w, w_lo, w_hi = np.interp((sep, sep - 0.5, sep + 0.5), self.s, self.w, left=0.0).tolist()
        return max(w, 0.5), max(w_hi - w_lo, 1.0)


def width_table(psf_sigma_px: float, w_max: float = 60.0) -> WidthTable:
    """The :class:`WidthTable` for a Gaussian point-spread function of ``psf_sigma_px``.

    Exact to the grid: the blurred bar is P(x) = Φ((x + w/2)/σ) − Φ((x − w/2)/σ) (the running sum of
    its derivative on a 0.02-px grid), the measured derivative is the central difference
    (P(x + 1) − P(x − 1))/2, and s(w) the distance between its extrema. Beyond 12 px (≥ 6σ for the
    defaults) s = w to within the grid, so the table continues linearly up to ``w_max``.
    """
    sig = psf_sigma_px
    dx = 0.02
    half = 6.0 + 8.0 * sig + 2.0
    x = np.arange(-half, half + dx / 2, dx)
    ws = np.arange(0.05, 12.0 + 1e-9, 0.05)
    g = np.exp(-((x[None, :] + ws[:, None] / 2.0) ** 2) / (2 * sig**2)) - np.exp(
        -((x[None, :] - ws[:, None] / 2.0) ** 2) / (2 * sig**2)
    )
    prof = np.cumsum(g, axis=1) * (dx / (sig * math.sqrt(2.0 * math.pi)))
    k = round(1.0 / dx)
    d = np.zeros_like(prof)
    d[:, k:-k] = 0.5 * (prof[:, 2 * k :] - prof[:, : -2 * k])
    centre = x.size // 2
    # P rises into the bar and falls out of it: the derivative's maximum is the leading edge, its
    # minimum the trailing one
    left = np.argmax(d[:, : centre + 1], axis=1)
    right = centre + np.argmin(d[:, centre:], axis=1)
    sep = np.maximum.accumulate((right - left) * dx)
    ws_all = np.concatenate((ws, [w_max]))
    sep_all = np.concatenate((sep, [sep[-1] + (w_max - ws[-1])]))
    keep = np.concatenate(([True], np.diff(sep_all) > 1e-9))
    return WidthTable(w=ws_all[keep], s=sep_all[keep])


@dataclass(frozen=True, slots=True)
class LineStrip:
    """The grey values around a near-horizontal line, one column each: ``values[i, k]`` is the pixel at
    column ``u[i]``, row ``row0[i] + k``; sampled once and re-read as the line is refined."""

    u: np.ndarray
    """Columns, float64 (n,)."""
    row0: np.ndarray
    """First row of each column's window, int64 (n,)."""
    values: np.ndarray
    """float64 (n, m)."""
    deriv: np.ndarray
    """Central differences down each column, (I(k+1) − I(k−1))/2 at rows row0 + 1 … row0 + m − 2: (n, m − 2)."""

    @staticmethod
    def sample(grey: np.ndarray, fit: LineFit, u_lo: int, u_hi: int, half: int, step: int = 1) -> LineStrip | None:
        """Every ``step``-th column of u_lo…u_hi (clipped to the frame), rows round(v_line(u)) ± half; None
        if a window would leave the frame or no column is left."""
        w = grey.shape[1]
        u = np.arange(max(0, u_lo), min(w - 1, u_hi) + 1, step, dtype=np.float64)
        if u.size == 0:
            return None
        # row0 = round(v_line(u)) − half; values[i, k] = grey[row0[i] + k, u[i]]
        r0, vals, deriv, ok = _k_sample(grey, u, float(fit.slope), float(fit.intercept), int(half))
        return LineStrip(u=u, row0=r0, values=vals, deriv=deriv) if ok else None

    def pooled_derivative(
        self, fit: LineFit, ranges: list[tuple[int, int]], reach: float, bin_px: float = 0.25
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The derivative across the line, pooled per group of consecutive columns and binned by the
        sub-pixel offset from ``fit``: ``(y, dI/dy, filled)`` with bin centres y (nb,) in [−reach, reach]
        px, dI/dy (n_groups, nb) in grey levels per px and ``filled`` (n_groups, nb) bool, the bins that
        received samples; ``ranges[g] = (first, last + 1)`` are the groups' columns. None if a group fills
        fewer than 3 bins.

        Each column's central differences at offsets y = r − v_line(u) are averaged per ``bin_px`` bin;
        empty bins are filled by linear interpolation. Differencing removes each column's brightness;
        pooling many sub-pixel phases samples the blurred edge profile finely. Only the groups' columns
        are read, and samples outside [−reach, reach] are left out."""
        starts = np.array([a for a, _ in ranges], dtype=np.int64)
        ends = np.array([e for _, e in ranges], dtype=np.int64)
        yc, d, filled, ok = _k_pooled(
            self.row0, self.u, self.deriv, float(fit.slope), float(fit.intercept), starts, ends, float(reach), float(bin_px)
        )
        return (yc, d, filled) if ok else None


def edge_separation(
    y: np.ndarray, d: np.ndarray, reach: float, filled: np.ndarray | None = None
) -> tuple[float, float, float] | None:
    """Top and bottom edges of a dark line from its derivative profile: the minimum of dI/dy (bright above
    → dark) in [−reach, 1] and the maximum in [−1, reach], each refined by the parabola through it and its
    nearest sampled neighbours (``filled`` bins only, so that a line sampled at a single sub-pixel phase
    is not biased by the interpolation between its samples). Returns ``(separation, y_top, edge
    contrast)`` or None."""
    yy, dd = y, d
    if filled is not None:
        idx = filled.nonzero()[0]
        if idx.size < y.size:
            yy, dd = y[idx], d[idx]
    # (the lobes of a blurred edge's derivative are near-Gaussian: the parabola through log|dI/dy| has its
    # vertex at the peak with far less bias than the parabola through dI/dy when samples are 1 px apart)
    sep, y_top, contrast, ok = _k_edge_separation(
        np.ascontiguousarray(yy, dtype=np.float64), np.ascontiguousarray(dd, dtype=np.float64), float(reach)
    )
    return (sep, y_top, contrast) if ok else None


def dip_centre(y: np.ndarray, d: np.ndarray, inner: float) -> np.ndarray | None:
    """Offsets of the centre of dark lines from their pooled derivative profiles ``d`` (k, nb) on bins
    ``y`` (nb,): each profile is the running sum of its ``d`` (the intensity, up to a constant),
    detrended by the straight line through the mean levels of its parts beyond ±``inner``; the centre is
    the centroid of the dip (detrended darkness) where it is deeper than half its maximum, around the
    maximum within ±``inner`` — the middle of a wide flat-bottomed band as of a thin one. float64 (k,)."""
    out, ok = _k_dip_centre(np.ascontiguousarray(y, dtype=np.float64), np.ascontiguousarray(d, dtype=np.float64), float(inner))
    return out if ok else None


def _dark_run_centre(prof: np.ndarray) -> float:
    """Centre of the darkest run of a 1-D profile: from its minimum, out to where it rises half-way to
    the brighter of its two sides' maxima (linear interpolation); robust for wide, flat-bottomed runs."""
    return _k_dark_run_centre(np.asarray(prof, dtype=np.float64).ravel())


# --------------------------------------------------------------------------------------------------
# Compiled kernels (processing.jit): each does what the array code it replaced did, operation for operation
# (numpy's summation order included), except that dot products are summed in index order rather than in
# the BLAS kernel's blocks
# --------------------------------------------------------------------------------------------------


@jit
def _k_fit_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    n = x.size
    mx = add_reduce(x, 0, n) / n
    my = add_reduce(y, 0, n) / n
    sxx = 0.0
    sxy = 0.0
    for i in range(n):
        dx = x[i] - mx
        sxx += dx * dx
        sxy += dx * (y[i] - my)
    slope = sxy / sxx if sxx > 0 else 0.0
    rr = 0.0
    for i in range(n):
        r = (y[i] - my) - slope * (x[i] - mx)
        rr += r * r
    return slope, my - slope * mx, math.sqrt(rr / n)


@jit
def _k_row_centres(sub: np.ndarray, c0: int, r0: int) -> tuple[np.ndarray, np.ndarray]:
    # eq. 9 per row: the mid-point of the leftmost and rightmost pixels, rows without pixels skipped
    h, w = sub.shape
    u0 = np.empty(h)
    v0 = np.empty(h)
    n = 0
    for r in range(h):
        left = -1
        for c in range(w):
            if sub[r, c]:
                left = c
                break
        if left < 0:
            continue
        right = left
        for c in range(w - 1, left, -1):
            if sub[r, c]:
                right = c
                break
        u0[n] = ((left + right) + 2 * c0) * 0.5
        v0[n] = r + float(r0)
        n += 1
    return u0[:n].copy(), v0[:n].copy()


@jit
def _k_column_centres(sub: np.ndarray, c0: int, r0: int) -> tuple[np.ndarray, np.ndarray]:
    # eq. 9 per column: the mid-point of the topmost and bottommost pixels, empty columns skipped
    h, w = sub.shape
    top = np.full(w, -1, np.int64)
    bottom = np.zeros(w, np.int64)
    for r in range(h):
        for c in range(w):
            if sub[r, c]:
                if top[c] < 0:
                    top[c] = r
                bottom[c] = r
    u0 = np.empty(w)
    v0 = np.empty(w)
    n = 0
    for c in range(w):
        if top[c] >= 0:
            u0[n] = c + float(c0)
            v0[n] = ((top[c] + bottom[c]) + 2 * r0) * 0.5
            n += 1
    return u0[:n].copy(), v0[:n].copy()


@jit
def _k_subpixel_peak(y: np.ndarray, i: int) -> float:
    if i <= 0 or i >= y.size - 1:
        return float(i)
    a, b, c = y[i - 1], y[i], y[i + 1]
    den = a - 2.0 * b + c
    if den == 0.0:
        return float(i)
    return float(i) + 0.5 * (a - c) / den


@jit
def _k_tail_length(
    grey: np.ndarray, u_band: float, slope: float, v_centre: float, reach: float, half_width: int, core: float
) -> tuple[float, float, bool]:
    h, w = grey.shape
    r = math.ceil(reach) + 3
    v0, v1 = max(0, math.floor(v_centre) - r), min(h - 1, math.ceil(v_centre) + r)
    if not v0 < v_centre < v1:
        return 0.0, 0.0, False
    n = v1 - v0 + 1
    width = 2 * half_width + 1
    prof = np.empty(n)
    u = min(max(round(u_band), half_width), w - 1 - half_width)  # slope 0: one column (block)
    for i in range(n):
        v = v0 + i
        if slope != 0.0:
            u = min(max(int(np.rint(u_band + slope * (v - v_centre))), half_width), w - 1 - half_width)
        s = 0  # integer sums: exact in any order
        for j in range(u - half_width, u + half_width + 1):
            s += grey[v, j]
        prof[i] = s / width
    grad = np.zeros(n)  # central differences, 0 at both ends
    for i in range(1, n - 1):
        grad[i] = 0.5 * (prof[i + 1] - prof[i - 1])
    ic = int(round(v_centre)) - v0
    k = max(1, int(core))
    if ic - k < 2 or ic + k > n - 3:
        return 0.0, 0.0, False
    g_in = np.sort(grad[ic - k : ic + k + 1])
    med = g_in[g_in.size // 2]
    noise = 1.4826 * np.sort(np.abs(g_in - med))[g_in.size // 2]
    # local maxima of the rising-outward gradient, walking out from the band's core (see tail_length)
    thr = max(4.0 * noise, -0.25 * grad[1 : ic - k + 1].min())  # up
    j = -1
    for i in range(ic - k, 0, -1):
        if grad[i] <= grad[i - 1] and grad[i] <= grad[i + 1] and -grad[i] >= thr and grad[i] < 0:
            j = i
            break
    if j < 0:
        return 0.0, 0.0, False
    top = v0 + _k_subpixel_peak(grad, j)
    thr = max(4.0 * noise, 0.25 * grad[ic + k : n - 1].max())  # down
    j = -1
    for i in range(ic + k, n - 1):
        if grad[i] >= grad[i - 1] and grad[i] >= grad[i + 1] and grad[i] >= thr and grad[i] > 0:
            j = i
            break
    if j < 0:
        return 0.0, 0.0, False
    return top, v0 + _k_subpixel_peak(grad, j), True


@jit
def _k_sample(
    grey: np.ndarray, u: np.ndarray, slope: float, intercept: float, half: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    h = grey.shape[0]
    n = u.size
    m = 2 * half + 1
    r0 = np.empty(n, np.int64)
    for i in range(n):
        r0[i] = int(np.rint(slope * u[i] + intercept)) - half
    lo_r, hi_r = min(r0[0], r0[n - 1]), max(r0[0], r0[n - 1])  # r0 is monotonic in u
    vals = np.empty((n, m))
    deriv = np.empty((n, m - 2))
    if lo_r < 0 or hi_r + 2 * half > h - 1:
        return r0, vals, deriv, False
    for i in range(n):
        c = int(u[i])
        for k in range(m):
            vals[i, k] = grey[r0[i] + k, c]
        for k in range(m - 2):
            deriv[i, k] = 0.5 * (vals[i, k + 2] - vals[i, k])
    return r0, vals, deriv, True


@jit
def _k_at_offset(values: np.ndarray, k: np.ndarray) -> np.ndarray:
    # k (j, n): linear interpolation down column i at offset k[·, i], clamped
    n, m = values.shape
    rows = k.shape[0]
    out = np.empty((rows, n))
    for q in range(rows):
        for i in range(n):
            kk = k[q, i]
            k0 = int(kk)
            k0 = min(max(k0, 0), m - 2)
            f = min(max(kk - k0, 0.0), 1.0)
            a = values[i, k0]
            out[q, i] = (values[i, k0 + 1] - a) * f + a
    return out


@jit
def _k_pooled(
    row0: np.ndarray, u: np.ndarray, deriv: np.ndarray, slope: float, intercept: float,
    starts: np.ndarray, ends: np.ndarray, reach: float, bin_px: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:  # fmt: skip
    n_groups = starts.size
    m = deriv.shape[1]
    nb = int(round(2.0 * reach / bin_px))
    inv = 1.0 / bin_px
    cnt = np.zeros((n_groups, nb), np.int64)
    tot = np.zeros((n_groups, nb))
    for g in range(n_groups):
        for i in range(starts[g], ends[g]):
            base = row0[i] - (slope * u[i] + intercept)
            for k in range(m):
                b = math.floor(((base + (k + 1.0)) + reach) * inv)  # the bin of y; outside: overflow, dropped
                if 0 <= b < nb:
                    cnt[g, b] += 1
                    tot[g, b] += deriv[i, k]
    yc = np.empty(nb)
    for i in range(nb):
        yc[i] = (i + 0.5) * bin_px - reach  # bin centres −reach + (i + ½)·bin_px
    filled = cnt > 0
    out = np.empty((n_groups, nb))
    for g in range(n_groups):
        nf = 0
        for i in range(nb):
            if filled[g, i]:
                nf += 1
        if nf < 3:
            return yc, out, filled, False
        # empty bins filled by np.interp over the filled ones (its formula; constant beyond the ends)
        xs = np.empty(nf)
        fs = np.empty(nf)
        j = 0
        for i in range(nb):
            if filled[g, i]:
                xs[j] = yc[i]
                fs[j] = tot[g, i] / cnt[g, i]
                j += 1
        j = 0
        for i in range(nb):
            x = yc[i]
            if filled[g, i]:
                out[g, i] = tot[g, i] / cnt[g, i]
                while j < nf - 1 and xs[j + 1] <= x:
                    j += 1
            elif x < xs[0]:
                out[g, i] = fs[0]
            elif x > xs[nf - 1]:
                out[g, i] = fs[nf - 1]
            else:
                while xs[j + 1] <= x:
                    j += 1
                s = (fs[j + 1] - fs[j]) / (xs[j + 1] - xs[j])
                v = s * (x - xs[j]) + fs[j]
                if np.isnan(v):
                    v = s * (x - xs[j + 1]) + fs[j + 1]
                    if np.isnan(v) and fs[j] == fs[j + 1]:
                        v = fs[j]
                out[g, i] = v
    return yc, out, filled, True


@jit
def _k_vertex(x0: float, x1: float, x2: float, y0: float, y1: float, y2: float) -> float:
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
    b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den
    if a == 0.0:
        return x1
    return min(max(-b / (2.0 * a), x0), x2)


@jit
def _k_log_vertex(yy: np.ndarray, lobe: np.ndarray, i: int) -> float:
    # the parabola through log|lobe| at i − 1, i, i + 1 (each floored at 1e-6 of the largest)
    lo = 1e-6 * max(max(lobe[0], max(lobe[1], lobe[2])), 1e-12)
    return _k_vertex(
        yy[i - 1], yy[i], yy[i + 1],
        math.log(max(lobe[0], lo)), math.log(max(lobe[1], lo)), math.log(max(lobe[2], lo)),
    )  # fmt: skip


@jit
def _k_edge_separation(yy: np.ndarray, dd: np.ndarray, reach: float) -> tuple[float, float, float, bool]:
    if yy.size < 5:
        return 0.0, 0.0, 0.0, False
    t0, b0 = np.searchsorted(yy, -reach, side="left"), np.searchsorted(yy, -1.0, side="left")
    t1, b1 = np.searchsorted(yy, 1.0, side="right"), np.searchsorted(yy, reach, side="right")
    if t1 - t0 < 3 or b1 - b0 < 3:
        return 0.0, 0.0, 0.0, False
    it = t0 + np.argmin(dd[t0:t1])
    ib = b0 + np.argmax(dd[b0:b1])
    if it < 1 or ib < 1 or it > yy.size - 2 or ib > yy.size - 2:
        return 0.0, 0.0, 0.0, False
    lt = np.empty(3)
    lb = np.empty(3)
    for q in range(3):
        lt[q] = -dd[it - 1 + q]
        lb[q] = dd[ib - 1 + q]
    yt = _k_log_vertex(yy, lt, it)
    yb = _k_log_vertex(yy, lb, ib)
    if not yb > yt:
        return 0.0, 0.0, 0.0, False
    return yb - yt, yt, 0.5 * (dd[ib] - dd[it]), True


@jit
def _k_dip_centre(y: np.ndarray, d: np.ndarray, inner: float) -> tuple[np.ndarray, bool]:
    step = y[1] - y[0]
    nb = y.size
    lo = np.searchsorted(y, -inner, side="left")
    hi = np.searchsorted(y, inner, side="right")  # inner bins: lo … hi − 1
    k = d.shape[0]
    out = np.empty(k)
    if lo < 2 or nb - hi < 2 or hi - lo < 3:
        return out, False
    yl, yr = add_reduce(y, 0, lo) / lo, add_reduce(y, hi, nb) / (nb - hi)
    prof = np.empty(nb)
    n = hi - lo
    dip = np.empty(n)
    for r in range(k):
        acc = 0.0
        for j in range(nb):
            acc += d[r, j]
            prof[j] = acc * step  # the running sum: the intensity, up to a constant
        pl, pr = add_reduce(prof, 0, lo) / lo, add_reduce(prof, hi, nb) / (nb - hi)
        slope = (pr - pl) / (yr - yl)
        i = 0
        for j in range(n):
            dip[j] = (pl + slope * (y[lo + j] - yl)) - prof[lo + j]
            if dip[j] > dip[i]:
                i = j
        half = 0.5 * dip[i]
        if not half > 0:
            return out, False
        a = i  # walking left from i − 1 to the first bin below half (exclusive)
        while a > 0 and not dip[a - 1] < half:
            a -= 1
        b = i  # and right from i
        while b < n and not dip[b] < half:
            b += 1
        s1 = 0.0
        for j in range(a, b):
            s1 += y[lo + j] * dip[j]
        out[r] = s1 / add_reduce(dip, a, b)
    return out, True


@jit
def _k_dark_run_centre(p: np.ndarray) -> float:
    n = p.size
    j = np.argmin(p)
    lo_v = p[j]
    level = 0.5 * (lo_v + min(p[: j + 1].max(), p[j:].max()))
    if not level > lo_v:
        return float(j)
    i = -1  # the first sample at/above the level, walking left
    for t in range(j, -1, -1):
        if p[t] >= level:
            i = t
            break
    left = 0.0
    if 0 <= i < j:
        a0, a1 = p[i + 1], p[i]  # inside, outside
        left = (i + 1) - (level - a0) / (a1 - a0)
    q = -1
    for t in range(j, n):
        if p[t] >= level:
            q = t
            break
    right = float(n - 1)
    if q > j:
        a0, a1 = p[q - 1], p[q]
        right = (q - 1) + (level - a0) / (a1 - a0)
    return 0.5 * (left + right)


@jit
def _k_walk_end(c: np.ndarray, level: float, start: int, step: int, persist: int) -> float:
    # from index ``start`` walking by ``step`` (±1), the fractional index where ``c`` drops below ``level``
    # and stays below for ``persist`` samples (linear interpolation at the drop); gaps shorter than that (a
    # speck of marine snow on the line) are walked over. The last index if it never drops
    n = c.size - start if step > 0 else start + 1
    if n <= 1:
        return float(start)
    # the first j ≥ 1 that starts ``persist`` below-level samples, or fewer reaching the end of the array
    j = -1
    run = 0
    for q in range(1, n):
        if c[start + step * q] < level:
            run += 1
            if run == persist:
                j = q - persist + 1
                break
        else:
            run = 0
    if j < 0:
        last = 0  # the last sample not below the level
        for q in range(n - 1, -1, -1):
            if not c[start + step * q] < level:
                last = q
                break
        if last < n - 1:
            j = last + 1
        else:
            return float(start + step * (n - 1))
    a0, a1 = c[start + step * (j - 1)], c[start + step * j]
    t = (a0 - level) / (a0 - a1) if a0 != a1 else 0.5
    return float(start + step * ((j - 1) + min(1.0, max(0.0, t))))


_BAND_ENDS_REJECTIONS = {
    1: "body line profile out of its strip",
    2: "body line too short for its profile",
    3: "no intensity dip along the body line",
}
"""What a non-zero status of :func:`_k_band_ends` means."""


@jit
def _k_band_ends(
    values: np.ndarray, row0: np.ndarray, uu: np.ndarray, slope: float, intercept: float, r: float,
    min_columns: int, k_s: int, centre_lo: float, centre_hi: float, persist: int, col_step: float,
) -> tuple[int, float, float]:  # fmt: skip
    # the body line's ends: its darkness ½(I(v − r) + I(v + r)) − I(v) in each column (0 where v ± r leaves
    # the strip), smoothed by a k_s box (np.convolve "same"), walked out from the plateau's centre to where
    # it falls below half its median there (_k_walk_end). (status, u_left, u_right); status: see
    # _BAND_ENDS_REJECTIONS
    n = uu.size
    vq = np.empty((3, n))  # rows v − r, v + r, v of each column, as offsets from its first row
    inside = np.empty(n, np.bool_)
    n_in = 0
    for i in range(n):
        vline = slope * uu[i] + intercept
        vq[0, i] = (vline - r) - row0[i]
        vq[1, i] = (vline + r) - row0[i]
        vq[2, i] = vline - row0[i]
        inside[i] = vq[0, i] >= 0 and vq[1, i] <= values.shape[1] - 1
        n_in += inside[i]
    if n_in < min_columns:
        return 1, 0.0, 0.0
    iq = _k_at_offset(values, vq)
    c = np.empty(n)
    for i in range(n):
        c[i] = 0.5 * (iq[0, i] + iq[1, i]) - iq[2, i] if inside[i] else 0.0
    w = 1.0 / k_s
    h = (k_s - 1) // 2
    cs = np.empty(n)
    for i in range(n):  # np.convolve(c, np.full(k_s, w), "same"): each sum in increasing index order
        acc = 0.0
        for m in range(max(0, i - h), min(n, i + h + 1)):
            acc += c[m] * w
        cs[i] = acc
    c0_i = np.searchsorted(uu, centre_lo, side="left")
    c1_i = np.searchsorted(uu, centre_hi, side="right")
    n_c = max(0, c1_i - c0_i)
    if n_c < 3:
        return 2, 0.0, 0.0
    ref = np.sort(cs[c0_i:c1_i])[n_c // 2]  # the median (upper middle for even sizes)
    if not ref > 0:
        return 3, 0.0, 0.0
    mid_i = c0_i + n_c // 2
    u_left = uu[0] + col_step * _k_walk_end(cs, 0.5 * ref, mid_i, -1, persist)
    u_right = uu[0] + col_step * _k_walk_end(cs, 0.5 * ref, mid_i, 1, persist)
    return 0, u_left, u_right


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
    """Stage 5: the tail and body lines (eq. 9, least squares) on the level-ℓ ``mask`` (H'×W' uint8 0/1, in
    the rows' sheared frame) and the lengths l_tail, l_body and the centre point on the full-resolution
    ``grey`` (H×W uint8; only the fish's neighbourhood is read)."""
    fc = config.features
    fish = config.fish
    s = float(1 << level)
    h, w = grey.shape
    # ---- eq. 9 + least squares on the binary image, level ℓ → full resolution
    tu, tv = tail_centre_points(mask, cols.tail_rows, cols.tail)
    if rows.shear:  # (unshearing by 0 changes no value)
        tv = np.asarray(rows.unshear_row(tv, tu), dtype=np.float64)
    if tu.size < 2:
        return Rejection("features", "too few tail rows for a line fit")
    tail_fit_l = fit_line(tv, tu)
    # a steep eq. 9 line is clutter in the tail's columns, not a tilted tail: it then gives no slope (the
    # band's own line, below, decides, and is rejected if it is far from vertical)
    if abs(math.degrees(math.atan(tail_fit_l.slope))) > fc.max_tail_tilt_deg:
        tail_fit_l = LineFit(0.0, float(tu.sum()) / tu.size, tail_fit_l.n, tail_fit_l.rms)
    a, b = rows.core
    brows = (max(0, a - 2), min(mask.shape[0] - 1, b + 2))
    bu, bv = body_centre_points(mask, brows, cols.plateau)
    if rows.shear:
        bv = np.asarray(rows.unshear_row(bv, bu), dtype=np.float64)
    if bu.size < 2:
        return Rejection("features", "too few body-line columns for a line fit")
    body_fit_l = fit_line(bu, bv)
    tilt_b = math.degrees(math.atan(body_fit_l.slope))
    if abs(tilt_b) > fc.max_body_tilt_deg:
        return Rejection("features", f"body line {tilt_b:.1f}° from horizontal (max {fc.max_body_tilt_deg}°)")
    body_fit = _to_full(body_fit_l, s)  # slopes are unchanged by u_f = s(u + ½) − ½, v likewise
    tail_fit = _to_full(tail_fit_l, s)

    # ---- body line on the full-resolution frame: one strip of grey values around it
    p0f = float(level_to_full(float(cols.plateau[0]), level)) - 0.5 * s
    p1f = float(level_to_full(float(cols.plateau[1]), level)) + 0.5 * s
    length_guess = p1f - p0f
    if length_guess < fc.min_body_columns:
        return Rejection("features", "body line too short")
    t_guess = length_guess * fish.body_width_m / fish.body_line_len_m
    reach = t_guess + 2.0 * fc.psf_sigma_px + 1.5
    half = min(60, math.ceil(reach) + (1 << level) + 2)
    ext = math.ceil(0.15 * length_guess) + 2 * (1 << level)
    col_step = max(1, int(length_guess // fc.body_columns))
    strip = LineStrip.sample(grey, body_fit, math.floor(p0f) - ext, math.ceil(p1f) + ext, half, col_step)
    if strip is None or strip.u.size * col_step < fc.min_body_columns:
        return Rejection("features", "body line too close to the image border")
    uu = strip.u
    # re-centre the line on the band in each half of the plateau (the level-ℓ fit is good to a pixel or
    # two; a small error in its slope would walk it off a thin band)
    # (rel increases along the strip, so each group of columns — rel in [0.08, 0.45], [0.55, 0.92] and
    # [0.2, 0.8] — is an index range)
    rel = (uu - p0f) / length_guess
    rl = rel.tolist()  # (bisect_left/right on the sorted values = np.searchsorted "left"/"right")
    i08, i55, i20 = (bisect.bisect_left(rl, x) for x in (0.08, 0.55, 0.2))
    i45, i92, i80 = (bisect.bisect_right(rl, x) for x in (0.45, 0.92, 0.8))
    g0, g1 = (i08, max(i08, i45)), (i55, max(i55, i92))
    pooled = strip.pooled_derivative(body_fit, [g0, g1], reach + 2.0)
    cs = dip_centre(pooled[0], pooled[1], reach) if pooled is not None else None
    if cs is None:
        return Rejection("features", "no intensity dip across the body line")
    n0, n1 = g0[1] - g0[0], g1[1] - g1[0]
    if n0 == 0 or n1 == 0:
        return Rejection("features", "body line too short")
    ua = float(np.add.reduce(uu[g0[0] : g0[1]])) / n0
    ub = float(np.add.reduce(uu[g1[0] : g1[1]])) / n1
    va, vb = body_fit.at(ua) + float(cs[0]), body_fit.at(ub) + float(cs[1])
    slope = (vb - va) / (ub - ua) if ub > ua else body_fit.slope
    if abs(math.degrees(math.atan(slope))) > fc.max_body_tilt_deg:
        return Rejection("features", f"body line {math.degrees(math.atan(slope)):.1f}° from horizontal")
    body_fit = LineFit(slope, va - slope * ua, body_fit.n, body_fit.rms)
    # width: edge separation of the derivative pooled over the plateau's central 60 %, blur-corrected
    pooled = strip.pooled_derivative(body_fit, [(i20, max(i20, i80))], reach)
    edges = edge_separation(pooled[0], pooled[1][0], reach, pooled[2][0]) if pooled is not None else None
    if edges is None:
        return Rejection("features", "no edges across the body line")
    l_body, dw_ds = table.width(edges[0])
    # ends: where the line's darkness ½(I(v − r) + I(v + r)) − I(v) (linear shading cancels), smoothed
    # along the line, falls below half its median over the plateau's centre and stays below
    r = max(2.0, 0.5 * l_body + 2.0 * fc.psf_sigma_px)
    k_s = max(3, 2 * round(0.015 * length_guess / col_step) + 1)
    persist = max(3, round(0.06 * length_guess / col_step))
    # the plateau's centre, u in [p0f + L/4, p1f − L/4]: an index range of the increasing u
    status, u_left, u_right = _k_band_ends(
        strip.values, strip.row0, uu, body_fit.slope, body_fit.intercept, r, fc.min_body_columns, k_s,
        p0f + 0.25 * length_guess, p1f - 0.25 * length_guess, persist, float(col_step),
    )  # fmt: skip
    if status:
        return Rejection("features", _BAND_ENDS_REJECTIONS[status])
    if u_right - u_left < fc.min_body_columns:
        return Rejection("features", "body line too short")
    u_c = 0.5 * (u_left + u_right)  # the centre point: the band's midpoint
    v_c = body_fit.at(u_c)

    # ---- tail band on the full-resolution frame
    tail_cols_f = (
        float(level_to_full(float(cols.tail[0]), level)) - 0.5 * s,
        float(level_to_full(float(cols.tail[1]), level)) + 0.5 * s,
    )
    l_guess = s * (cols.tail_rows[1] - cols.tail_rows[0] + 1)
    l_expect = length_guess * fish.tail_len_m / fish.body_line_len_m
    l_in = min(l_guess, l_expect)
    # the band's line: in the upper and the lower half of the tail (the band is centred on the body
    # line's extension), the centre of the darkest run of columns — the band is the widest and darkest of
    # the tail's stripes
    # the tail's stripes — searched where the band lies, just past the body line's rear end (within
    # ``tail_search_frac`` of its length), inside the tail spike's columns (weed fronds beside the tail
    # are no band)
    c_lo = math.floor(tail_cols_f[0]) - (1 << level)
    c_hi = math.ceil(tail_cols_f[1]) + (1 << level)
    band_len0 = u_right - u_left
    if cols.tail_on_right:
        g_lo, g_hi = u_right - 0.02 * band_len0 - 2, u_right + fc.tail_search_frac * band_len0 + 2
    else:
        g_lo, g_hi = u_left - fc.tail_search_frac * band_len0 - 2, u_left + 0.02 * band_len0 + 2
    if min(c_hi, g_hi) - max(c_lo, g_lo) >= 3:
        c_lo, c_hi = max(c_lo, math.floor(g_lo)), min(c_hi, math.ceil(g_hi))
    c_lo, c_hi = max(0, c_lo), min(w - 1, c_hi)
    v_t = body_fit.at(0.5 * (c_lo + c_hi))
    pts = []
    for lo_f, hi_f in ((-0.35, -0.08), (0.08, 0.35)):
        r_lo = max(0, round(v_t + lo_f * l_in))
        r_hi = min(h - 1, round(v_t + hi_f * l_in))
        if c_hi - c_lo < 2 or r_hi < r_lo:
            return Rejection("features", "tail region too small")
        colsum = cv2.reduce(grey[r_lo : r_hi + 1, c_lo : c_hi + 1], 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S)
        pts.append((c_lo + _dark_run_centre(colsum), 0.5 * (r_lo + r_hi)))
    (u_up, v_up), (u_dn, v_dn) = pts
    band_slope = (u_dn - u_up) / (v_dn - v_up) if v_dn > v_up else 0.0
    # the band is vertical in the fish's plane, and so in the image of a camera without roll: a tilt is
    # used only when the two-block slope and the eq. 9 line's slope agree on it (same sign, both beyond
    # ``tilt_deadband_deg``; the smaller of the two), else the band is taken as vertical
    dead = math.tan(math.radians(fc.tilt_deadband_deg))
    if band_slope * tail_fit.slope > 0 and min(abs(band_slope), abs(tail_fit.slope)) > dead:
        band_slope = math.copysign(min(abs(band_slope), abs(tail_fit.slope)), band_slope)
    else:
        band_slope = 0.0
    if abs(math.degrees(math.atan(band_slope))) > fc.max_tail_tilt_deg:
        return Rejection("features", f"tail band {math.degrees(math.atan(band_slope)):.1f}° from vertical")
    u_mid, v_mid = 0.5 * (u_up + u_dn), 0.5 * (v_up + v_dn)
    u_band = u_mid
    for _ in range(2):  # where the band's line meets the body line's
        v_t = body_fit.at(u_band)
        u_band = u_mid + band_slope * (v_t - v_mid)
    v_t = body_fit.at(u_band)
    tail_fit = LineFit(band_slope, u_band - band_slope * v_t, 2, abs(u_dn - u_up - band_slope * (v_dn - v_up)))
    w_t = l_in * fish.tail_band_width_m / fish.tail_len_m
    ends = tail_length(
        grey, u_band, band_slope, v_t, 0.5 * max(1.3 * l_guess, 1.8 * l_expect), max(0, round(w_t / 4.0)), 0.25 * l_in
    )
    if ends is None:
        return Rejection("features", "no tail band ends found (or too close to the image border)")
    v_top, v_bot = ends
    length_v = v_bot - v_top
    # the band is centred on the body line: a band whose middle is far from it is not this fish's tail
    # (or is cut by clutter at one end)
    off = 0.5 * (v_top + v_bot) - v_t
    if abs(off) > fc.tail_centre_tol_frac * length_v + 2.0:
        return Rejection("features", f"tail band centre {off:+.1f} px off the body line (band {length_v:.1f} px tall)")
    l_tail = length_v * math.sqrt(1.0 + band_slope**2)
    front, rear = (u_left, u_right) if cols.tail_on_right else (u_right, u_left)
    # the fish's proportions: tail height against body-line length (both foreshortened alike but for the
    # aspect's cosine, ≥ 0.94 broadside ± 20°)
    band_len = (u_right - u_left) * math.sqrt(1.0 + body_fit.slope**2)
    ratio = l_tail / band_len / (fish.tail_len_m / fish.body_line_len_m)
    if not fc.tail_ratio_min <= ratio <= fc.tail_ratio_max:
        return Rejection(
            "features",
            f"tail ({l_tail:.1f} px) and body line ({band_len:.1f} px) out of proportion "
            f"({ratio:.2f} × nominal; allowed {fc.tail_ratio_min}–{fc.tail_ratio_max})",
        )
    return Features(
        tail_fit=tail_fit,
        body_fit=body_fit,
        tail_top=(u_band + band_slope * (v_top - v_t), v_top),
        tail_bottom=(u_band + band_slope * (v_bot - v_t), v_bot),
        body_front=(front, body_fit.at(front)),
        body_rear=(rear, body_fit.at(rear)),
        centre=(u_c, v_c),
        l_tail_px=l_tail,
        l_body_px=l_body,
        l_body_gain=dw_ds,
    )
