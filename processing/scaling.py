"""Stage 1 — image scaling (seed 000, §4.1): greyscale in [0, 1], linear intensity stretch, equalisation.

The paper's three steps, each available on its own (reference semantics) and fused into one 256-entry
look-up table (the fast path the estimator uses):

1. ``g = G / 255`` — the 8-bit greyscale frame as intensities in [0, 1] (:func:`to_grey_u8` makes ``G``);
2. linear stretch ``s = clip((g − g_lo) / (g_hi − g_lo), 0, 1)``, with ``g_lo``/``g_hi`` the
   ``stretch_low_pct``/``stretch_high_pct`` percentiles of ``g`` (:func:`stretch`);
3. histogram equalisation of ``s`` quantised to 256 levels: ``e = CDF(q(s))``, with the cumulative
   histogram normalised to [0, 1]; optionally contrast-limited (bins clipped at ``clip_limit`` × the mean
   count, the excess spread evenly, :func:`equalize`).

Equalisation is invariant to a monotonic stretch up to quantisation (it only reads the order of the grey
levels and their counts), so steps 2 and 3 compose into a single table indexed by the original 8-bit
level: :func:`scaling_lut` builds it from the 256-bin histogram of ``G`` and :func:`apply_lut` applies it
with one ``cv2.LUT``. ``apply_lut(G, scaling_lut(hist(G)))`` equals ``equalize(stretch(G))`` exactly.
"""

from __future__ import annotations

import cv2
import numpy as np

from processing.config import ScalingConfig
from processing.jit import add_reduce, jit

__all__ = [
    "to_grey_u8",
    "grey_histogram",
    "stretch_bounds",
    "stretch_table",
    "equalize_table",
    "scaling_lut",
    "apply_lut",
    "stretch",
    "equalize",
    "scale_image",
]

_LEVELS = np.arange(256, dtype=np.float64)


def to_grey_u8(image: np.ndarray) -> np.ndarray:
    """Greyscale ``G``: H×W uint8. Input: H×W×3 uint8 BGR (``cv2.COLOR_BGR2GRAY`` weights) or H×W uint8
    (returned as is). The caller validates dtype and shape (see :func:`processing.estimator.check_image`)."""
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


def grey_histogram(grey: np.ndarray) -> np.ndarray:
    """256-bin histogram of an H×W uint8 image: float64 counts, shape (256,) (``cv2.calcHist``'s counts)."""
    if grey.dtype != np.uint8 or grey.ndim != 2:
        return cv2.calcHist([grey], [0], None, [256], [0, 256]).ravel().astype(np.float64)
    return _k_histogram(grey)


@jit
def _k_histogram(grey: np.ndarray) -> np.ndarray:
    # four interleaved sets of counters, so that runs of one level do not wait on each other's increments
    # (0.6 of calcHist's time); exact integer counts
    counts = np.zeros((4, 256), np.uint32)
    flat = grey.ravel()
    n = flat.size
    m = n - n % 4
    for i in range(0, m, 4):
        counts[0, flat[i]] += 1
        counts[1, flat[i + 1]] += 1
        counts[2, flat[i + 2]] += 1
        counts[3, flat[i + 3]] += 1
    for i in range(m, n):
        counts[0, flat[i]] += 1
    out = np.empty(256)
    for v in range(256):
        out[v] = float(counts[0, v]) + float(counts[1, v]) + float(counts[2, v]) + float(counts[3, v])
    return out


def stretch_bounds(hist: np.ndarray, cfg: ScalingConfig) -> tuple[int, int]:
    """The 8-bit levels ``(lo, hi)``, ``lo < hi``, at the stretch percentiles of a (256,) histogram."""
    lo, hi = _k_stretch_bounds(np.ascontiguousarray(hist, dtype=np.float64), cfg.stretch_low_pct, cfg.stretch_high_pct)
    return int(lo), int(hi)


@jit
def _k_stretch_bounds(hist: np.ndarray, low_pct: float, high_pct: float) -> tuple[int, int]:
    # cum = the cumulative histogram (numpy's cumsum: sequential); lo = searchsorted(cum, n·low/100,
    # "right"), hi = searchsorted(cum, n·high/100, "left")
    m = hist.shape[0]
    cum = np.empty(m)
    acc = 0.0
    for i in range(m):
        acc += hist[i]
        cum[i] = acc
    n = cum[m - 1] if m else 0.0
    if not n > 0.0:
        return 0, 255
    t_lo, t_hi = n * low_pct / 100.0, n * high_pct / 100.0
    lo = hi = m
    for i in range(m):
        if cum[i] > t_lo:
            lo = i
            break
    for i in range(m):
        if cum[i] >= t_hi:
            hi = i
            break
    lo = min(lo, 254)
    return lo, min(max(hi, lo + 1), 255)


def stretch_table(lo: int, hi: int) -> np.ndarray:
    """Step 2 as a table: the stretched level ``q(s)`` (int64, 0…255) of each original level, shape (256,);
    0 ≤ ``lo`` < ``hi`` ≤ 255 (as :func:`stretch_bounds` gives them).

    ``s = clip((G − lo)/(hi − lo), 0, 1)``, quantised as ``round(255·s)``.
    """
    # levels below lo give s < 0 → 0 and levels above hi s > 1 → 255: only lo … hi need the arithmetic
    ramp = _LEVELS[: hi - lo + 1] * (255.0 / float(hi - lo))  # (G − lo)·255/(hi − lo), G = lo … hi
    np.rint(ramp, out=ramp)  # in [0, 255]: (hi − lo)·(255/(hi − lo)) rounds to 255
    q = np.empty(256, dtype=np.int64)
    q[:lo] = 0
    q[lo : hi + 1] = ramp
    q[hi + 1 :] = 255
    return q


def equalize_table(hist: np.ndarray, clip_limit: float) -> np.ndarray:
    """Step 3 as a table: ``CDF`` (float64 in [0, 1], shape (256,)) of a (256,) histogram of levels.

    ``clip_limit`` > 0: bins above ``clip_limit``·mean are clipped and the excess is spread evenly over all
    256 bins (contrast-limited equalisation); 0: plain equalisation. The CDF is shifted so the lowest
    occupied level maps to 0 and scaled so the highest maps to 1.
    """
    h = np.asarray(hist, dtype=np.float64)
    n = float(h.sum())
    if n <= 0:
        return _LEVELS / 255.0
    first = int(h.nonzero()[0][0])
    if clip_limit > 0:
        lim = clip_limit * n / 256.0
        h = np.minimum(h, lim)  # the clipped bins
        h += (n - float(h.sum())) / 256.0  # and the excess spread evenly
    cdf = h.cumsum()
    c0 = float(cdf[first])
    span = float(cdf[-1]) - c0
    if span <= 0:  # a single occupied level: nothing to equalise
        return (_LEVELS >= first) * 0.5
    cdf -= c0
    cdf *= 1.0 / span
    # clipped to [0, 1]: the CDF is nondecreasing, so the levels below ``first`` (< c0) are the negative
    # ones, and any above 1 (rounding of span·(1/span)) end the table
    cdf[:first] = 0.0
    if cdf[-1] > 1.0:
        np.minimum(cdf, 1.0, out=cdf)
    return cdf


def scaling_lut(hist: np.ndarray, cfg: ScalingConfig, bounds: tuple[int, int] | None = None) -> np.ndarray:
    """Steps 1–3 fused: float32 (256,) table from original 8-bit level to the scaled intensity in [0, 1]:
    :func:`stretch_table`, the histogram of the stretched image, :func:`equalize_table` of it, in one
    compiled pass (the same operations in the same order: the same floats; tests compare them).

    ``bounds``: ``stretch_bounds(hist, cfg)`` when the caller has it already."""
    lo, hi = stretch_bounds(hist, cfg) if bounds is None else bounds
    if not 0 <= lo < hi <= 255:
        raise ValueError(f"stretch bounds must satisfy 0 <= lo < hi <= 255, got ({lo}, {hi})")
    h = np.ascontiguousarray(hist, dtype=np.float64)
    return _k_scaling_lut(h, lo, hi, cfg.equalize, cfg.clip_limit)


@jit
def _k_scaling_lut(hist: np.ndarray, lo: int, hi: int, equalize: bool, clip_limit: float) -> np.ndarray:
    # q = stretch_table(lo, hi): round((G − lo)·255/(hi − lo)) on lo … hi, 0 below, 255 above
    q = np.empty(256, np.int64)
    k = 255.0 / float(hi - lo)
    for g in range(256):
        q[g] = 0 if g < lo else 255 if g > hi else int(np.rint(float(g - lo) * k))
    out = np.empty(256, np.float32)
    if not equalize:
        for g in range(256):
            out[g] = q[g] * (1.0 / 255.0)
        return out
    h = np.zeros(256)  # np.bincount(q, weights=hist): the stretched image's histogram
    for g in range(256):
        h[q[g]] += hist[g]
    # equalize_table(h, clip_limit)
    cdf = np.empty(256)
    n = add_reduce(h, 0, 256)  # h.sum()
    if not n > 0.0:
        for g in range(256):
            cdf[g] = g / 255.0
    else:
        first = 0
        while h[first] == 0.0:
            first += 1
        if clip_limit > 0:
            lim = clip_limit * n / 256.0
            for g in range(256):
                h[g] = min(h[g], lim)  # the clipped bins
            spread = (n - add_reduce(h, 0, 256)) / 256.0
            for g in range(256):
                h[g] += spread  # and the excess spread evenly
        acc = 0.0
        for g in range(256):
            acc += h[g]
            cdf[g] = acc
        c0 = cdf[first]
        span = cdf[255] - c0
        if not span > 0.0:  # a single occupied level: nothing to equalise
            for g in range(256):
                cdf[g] = 0.5 if g >= first else 0.0
        else:
            # (cdf − c0)·(1/span), 0 below ``first``, at most 1 (the CDF is nondecreasing, and so is each
            # step of this arithmetic: np.minimum where only the last entry exceeds 1 is the same)
            inv = 1.0 / span
            for g in range(256):
                cdf[g] = 0.0 if g < first else min((cdf[g] - c0) * inv, 1.0)
    for g in range(256):
        out[g] = cdf[q[g]]
    return out


def apply_lut(grey: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """H×W uint8 → H×W float32 through a (256,) float32 table (one ``cv2.LUT``)."""
    return cv2.LUT(grey, lut.reshape(1, 256))


def stretch(grey: np.ndarray, cfg: ScalingConfig) -> np.ndarray:
    """Steps 1–2 (reference): H×W uint8 → H×W float32, the linear stretch ``s`` in [0, 1] quantised to
    1/255 (so that :func:`equalize` sees exactly 256 levels)."""
    lo, hi = stretch_bounds(grey_histogram(grey), cfg)
    return (stretch_table(lo, hi)[grey] / 255.0).astype(np.float32)


def equalize(stretched: np.ndarray, cfg: ScalingConfig) -> np.ndarray:
    """Step 3 (reference): H×W float32 in [0, 1] (multiples of 1/255) → H×W float32 equalised in [0, 1]."""
    q = np.rint(stretched.astype(np.float64) * 255.0).astype(np.int64)
    hist = np.bincount(q.ravel(), minlength=256).astype(np.float64)
    cdf = equalize_table(hist, cfg.clip_limit) if cfg.equalize else _LEVELS / 255.0
    return cdf[q].astype(np.float32)


def scale_image(grey: np.ndarray, cfg: ScalingConfig) -> np.ndarray:
    """Stage 1 (fast path): H×W uint8 grey → H×W float32 scaled intensity in [0, 1]."""
    return apply_lut(grey, scaling_lut(grey_histogram(grey), cfg))
