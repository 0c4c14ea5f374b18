"""Stages 3–4 — threshold and projection curve segmentation (seed 000, §4.2.1, eqs. 7–8).

All arrays here are at the Gabor stage's pyramid level ℓ (pixel (x, y) = column x, row y); intervals
are inclusive ``(first, last)`` index pairs at that level.

Stage 3, :func:`threshold`: ``B = [R > τ]`` — H×W uint8 0/1 from the H×W float32 response R.

Stage 4, rows (:func:`segment_rows`). The vertical histogram ``H_v(y) = Σ_x B(x, y)`` (row sums) of a
broadside fish is a narrow spike — the horizontal body line — standing on a low plateau — the vertical
tail band, which is centred on the body line and adds about its width to every row it spans —, itself on
the smooth background curve (snow, weeds, the fish's own outline). As implemented:

* the peak (eq. 8): ``y_max`` = a row where H_v, summed over 3 rows, stands out from the higher of the
  mean counts of its two flanks by at least ``spike_min_frac`` of the shortest expected body line; the
  strongest few such spikes are candidates, tried in turn. H_v is taken along five directions (rows, and
  rows tilted by ±4°, ±8°, :func:`sheared_histograms`): a body line seen away from the horizon at an
  aspect is tilted by perspective and would not project to a spike along the rows;
* the tail interval (eq. 7): the rows around the spike whose count above the background (the median of
  H_v) exceeds A = ``a_frac`` × the tail band's width at ``range_max_m`` (gaps of two rows bridged) — at
  least as tall as the shortest expected tail, at most as tall as the tallest; rows outside are removed;
* the slope test (the paper's "tail found" test, on the tail's own rows, :func:`segment_columns`): over
  δ rows either side of the body line, the least-squares slope of the tail columns' row counts is below
  a limit set by ``m_min`` — the tail is a flat plateau, not a ramp of clutter.

Stage 4, columns (:func:`segment_columns`). The horizontal histogram ``H_h(x) = Σ_{y ∈ interval} B(x, y)``
(column sums over the tail interval) shows the tail as a spike (its height is the tail's in rows) and the
body line as a plateau of constant small amplitude (its thickness) beside it. The body plateau is the
longest run of columns occupied in the spike's core rows; the tail spike is searched at both of its ends
(a fish swims left or right): column groups whose count exceeds the plateau's by a third of the
expected tail height, ranked by how well they end above and below the body line at equal distances
(a tail band is centred on the body line and ends; a weed frond runs on) and then by their summed Gabor
response. Columns outside plateau ∪ spike are removed. Rejections: no plateau, no spike, a comparable
spike at both ends (two tails), a tail height inconsistent with the plateau's length, the slope test, a
fish touching the image border (then no other interpretation of the same columns is accepted).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from processing.config import CameraModel, EstimatorConfig, SegmentConfig
from processing.jit import add_reduce, jit

__all__ = [
    "SegmentPrior",
    "RowSegment",
    "ColumnSegment",
    "Rejection",
    "segment_prior",
    "threshold",
    "vertical_histogram",
    "horizontal_histogram",
    "spike_candidates",
    "spike_prominence",
    "sheared_histograms",
    "segment_rows",
    "segment_columns",
    "body_plateau",
    "Segmentation",
    "shear_image",
    "shift_columns",
    "shear_angles",
    "segment",
]


@dataclass(frozen=True, slots=True)
class SegmentPrior:
    """Expected feature sizes in pixels at pyramid level ℓ, from the fish model and the range span."""

    tail_width_min_px: float
    """Tail band width (horizontal) at ``range_max_m``."""
    tail_half_min_px: float
    """Half the shortest expected tail height (smallest tail at ``range_max_m``)."""
    tail_half_max_px: float
    """Half the tallest expected tail height (largest tail at ``range_min_m``)."""
    body_len_min_px: float
    """Shortest expected body line (0.8 × ``body_line_len_m`` at ``range_max_m``)."""
    body_thick_max_px: float
    """Thickest expected body line (1.6 × ``body_width_m`` at ``range_min_m``)."""
    tail_per_body: float
    """Nominal tail height over body line length."""
    flank_index: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)
    """Precomputed flank weights of :func:`spike_prominence` for the level's row count (read-only):
    (1/n_left, 1/n_right), (H,) each (:func:`_flank_weights`)."""
    shear_table: ShearTable | None = field(default=None, repr=False, compare=False)
    """Precomputed column shifts of the projection directions (:func:`shear_angles` of the configuration)
    for the level's image size."""
    shear_source: tuple[float, int] | None = field(default=None, repr=False, compare=False)
    """(``shear_max_deg``, ``shear_steps``) that ``shear_table``'s directions were derived from."""


@dataclass(frozen=True, slots=True)
class ShearTable:
    """The row shift ``round((x − x_ref)·tan φ)`` of every column x for each projection direction φ, for
    an H×W image; read-only arrays."""

    shears: tuple[float, ...]
    """tan φ of the directions (:func:`shear_angles`)."""
    height: int
    pad: int
    """Largest |shift|: the sheared row bins are padded by this many rows at each end."""
    shift: np.ndarray
    """int64 (len(shears), W): the shift of each column."""
    flat_base: np.ndarray
    """int64 (len(shears), W): ``shift[i, x]·W + x``, the flat index in the unsheared frame of row 0 of
    column x in the sheared frame of direction i (row y adds y·W)."""
    warp_exact: tuple[bool, ...]
    """Per direction: whether :func:`shear_image` (``warpAffine``, about the table's x_ref) moves every
    column by exactly ``shift[i]`` (checked on index images when the table is built). Then the sheared
    image's row sums are the table's counts, and its pixels can be read from the unsheared mask."""


def shear_table(shears: tuple[float, ...], height: int, width: int, x_ref: float | None = None) -> ShearTable:
    """The :class:`ShearTable` of ``shears`` for an H×W image (x_ref: the middle column by default)."""
    if x_ref is None:
        x_ref = 0.5 * (width - 1)
    xs = np.arange(width).astype(np.float64) - x_ref
    shift = np.rint(np.outer(np.asarray(shears, dtype=np.float64), xs)).astype(np.int64)
    pad = int(np.abs(shift).max()) if shift.size else 0
    shift.setflags(write=False)
    flat_base = shift * width + np.arange(width, dtype=np.int64)
    flat_base.setflags(write=False)
    exact = tuple(_warp_is_shift(float(t), shift[i], height, width, x_ref) for i, t in enumerate(shears))
    return ShearTable(
        shears=tuple(shears), height=height, pad=pad, shift=shift, flat_base=flat_base, warp_exact=exact,
    )


def _warp_is_shift(shear: float, shift: np.ndarray, height: int, width: int, x_ref: float) -> bool:
    """Whether ``shear_image(·, shear, x_ref)`` of an H×W uint8 image is ``out[y, x] = image[y + shift[x], x]``
    (0 where that row leaves the frame): warped images of the row and column indices (mod 255, + 1, so
    that 0 marks outside; |shift| < 255) against the expected ones. Nearest-neighbour warping copies
    pixels, so what holds for these holds for any image."""
    ys = np.arange(height)[:, None] + shift[None, :]  # (H, W) source rows
    inside = (ys >= 0) & (ys < height)
    xs = np.broadcast_to(np.arange(width), (height, width))
    for src, want in ((np.arange(height)[:, None], ys), (np.arange(width)[None, :], xs)):
        image = np.ascontiguousarray(np.broadcast_to(src % 255 + 1, (height, width)).astype(np.uint8))
        expect = np.where(inside, want % 255 + 1, 0).astype(np.uint8)
        if not np.array_equal(shear_image(image, shear, x_ref), expect):
            return False
    return True


def segment_prior(config: EstimatorConfig, camera: CameraModel, level: int) -> SegmentPrior:
    """The :class:`SegmentPrior` for a camera and pyramid level."""
    fish = config.fish
    px = camera.fy / float(1 << level)
    sd_t = math.sqrt(fish.tail_len_var_cm2) / 100.0
    rc = max(1, math.ceil(1.6 * px * fish.body_width_m / fish.range_min_m / 2.0)) + 1  # = _core_half
    n = camera.height >> level
    shears = shear_angles(config.segment)
    idx = _flank_weights(n, rc)
    for a in idx:
        a.setflags(write=False)
    return SegmentPrior(
        flank_index=idx,
        shear_table=shear_table(shears, n, camera.width >> level),
        shear_source=(config.segment.shear_max_deg, config.segment.shear_steps),
        tail_width_min_px=px * fish.tail_band_width_m / fish.range_max_m,
        tail_half_min_px=0.5 * px * max(fish.tail_len_m - 3.0 * sd_t, 0.5 * fish.tail_len_m) / fish.range_max_m,
        tail_half_max_px=0.5 * px * (fish.tail_len_m + 3.0 * sd_t) / fish.range_min_m + 2.0,
        body_len_min_px=0.8 * px * fish.body_line_len_m / fish.range_max_m,
        body_thick_max_px=1.6 * px * fish.body_width_m / fish.range_min_m,
        tail_per_body=fish.tail_len_m / fish.body_line_len_m,
    )


@dataclass(frozen=True, slots=True)
class Rejection:
    """Why a frame has no fish: the stage (one of ``processing.observation.STAGES``) and a reason.

    ``region`` (columns at level ℓ) is set when the rejection is about a fish that was found whole (it
    touches the image border): any other interpretation of the same columns is rejected too.
    """

    stage: str
    reason: str
    region: tuple[int, int] | None = None


@dataclass(frozen=True, slots=True)
class RowSegment:
    """The result of the row projection, at level ℓ."""

    y_max: int
    """The body-line spike's peak row (eq. 8)."""
    core: tuple[int, int]
    """Rows of the spike itself (the body line)."""
    interval: tuple[int, int]
    """The tail interval (eq. 7); rows outside it are removed."""
    prominence: float
    """Spike height above its flanks (3-row sum), pixels."""
    shear: float = 0.0
    """tan φ of the projection direction: rows are counted along y − (x − x_ref)·tan φ = const, so a body
    line tilted by φ (perspective, away from the horizon) projects to a spike. All rows of this segment
    are in that sheared frame; ``unshear_row`` maps them back."""
    x_ref: float = 0.0
    """Column about which the shear is applied."""

    def unshear_row(self, y: float | np.ndarray, x: float | np.ndarray) -> float | np.ndarray:
        """Image row of the sheared-frame row ``y`` at column ``x``."""
        return y + (x - self.x_ref) * self.shear


@dataclass(frozen=True, slots=True)
class ColumnSegment:
    """The result of the column projection, at level ℓ."""

    plateau: tuple[int, int]
    """Columns of the body plateau (tail spike excluded)."""
    tail: tuple[int, int]
    """Columns of the tail spike."""
    tail_rows: tuple[int, int]
    """Rows occupied in the tail columns (the tail's extent)."""
    tail_on_right: bool
    """True when the tail spike is at the plateau's right end (the fish faces left)."""
    interval: tuple[int, int]
    """Columns kept: plateau ∪ tail spike; columns outside are removed."""
    tail_mass: float
    """The tail spike's strength (Gabor response summed over its pixels)."""
    other_mass: float
    """The same at the plateau's other end (0 if there is no spike there)."""
    alternative: ColumnSegment | None = None
    """The same plateau with the tail at its other end, when a weaker spike there also passes: stage 5
    tries it if this one fails."""


# --------------------------------------------------------------------------------------------------
# Stage 3 and the projections
# --------------------------------------------------------------------------------------------------


def threshold(response: np.ndarray, tau: float) -> np.ndarray:
    """Stage 3: H×W uint8 0/1 mask ``response > tau`` from an H×W float32 response."""
    return np.greater(response, np.float32(tau)).view(np.uint8)


def vertical_histogram(mask: np.ndarray) -> np.ndarray:
    """``H_v(y)``: row sums of an H×W 0/1 uint8 mask, float64 (H,)."""
    return _row_sums(mask, 0, mask.shape[1] - 1).astype(np.float64)


def horizontal_histogram(mask: np.ndarray, rows: tuple[int, int]) -> np.ndarray:
    """``H_h(x)``: column sums of an H×W 0/1 uint8 mask over rows ``rows`` (inclusive), float64 (W,)."""
    if mask[rows[0] : rows[1] + 1].shape[0] == 0:
        return np.zeros(mask.shape[1])
    return _column_sums(mask, rows[0], rows[1]).astype(np.float64)


def sheared_histograms(mask: np.ndarray, shears: tuple[float, ...], x_ref: float) -> np.ndarray:
    """H_v along each direction ``y − round((x − x_ref)·shear) = const``: float64 (len(shears), H).

    Counts the mask's set pixels into sheared row bins (:func:`_sheared_counts`); shear 0 gives the plain
    row sums.
    """
    h, w = mask.shape
    return _sheared_counts(mask, shear_table(tuple(shears), h, w, x_ref)).T.astype(np.float64)


def _sheared_counts(mask: np.ndarray, table: ShearTable) -> np.ndarray:
    """:func:`sheared_histograms` with a precomputed table, transposed: int64 (H, len(shears)), column i
    the histogram along direction i. Each set pixel goes to its padded bin; the padding bins (rows that
    leave the frame) are dropped."""
    h, pad = table.height, table.pad
    n = len(table.shears)
    counts = _k_bin_pixels(mask, table.shift, pad)
    return counts.reshape(h + 2 * pad, n)[pad : pad + h]


@jit
def _k_bin_pixels(mask: np.ndarray, shift: np.ndarray, pad: int) -> np.ndarray:
    # each set pixel (y, x) counted in its padded bin (pad + y − shift[j, x])·n + j along each direction j
    # (integer counts: exact in any order)
    h, w = mask.shape
    n = shift.shape[0]
    counts = np.zeros((h + 2 * pad) * n, np.int64)
    for y in range(h):
        for x in range(w):
            if mask[y, x]:
                for j in range(n):
                    counts[(pad + y - shift[j, x]) * n + j] += 1
    return counts


def _core_half(prior: SegmentPrior) -> int:
    return max(1, math.ceil(prior.body_thick_max_px / 2.0)) + 1


def _flank_weights(n: int, rc: int, wf: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """1/(rows in the left flank), 1/(rows in the right flank) of each of n rows (flanks: rows rc+1 …
    rc+wf away, clipped to the histogram): float64 (n,) each."""
    y = np.arange(n)
    n_l = np.maximum(y - rc, 0) - np.maximum(y - rc - wf, 0)
    n_r = np.minimum(y + rc + 1 + wf, n) - np.minimum(y + rc + 1, n)
    return 1.0 / np.maximum(n_l, 1), 1.0 / np.maximum(n_r, 1)


def spike_prominence(h_v: np.ndarray, prior: SegmentPrior) -> np.ndarray:
    """Spike prominence of each row of H_v ((H,) or (n, H) rows of histograms), float64, same shape:
    the 3-row sum minus 3 × the higher of the mean counts of its two flanks (rows r_c+1 … r_c+6 away,
    r_c = the thickest body line's half-height + 1)."""
    return _prominence(np.atleast_2d(h_v).T, prior).T.reshape(np.shape(h_v))


def _prominence(counts: np.ndarray, prior: SegmentPrior) -> np.ndarray:
    """:func:`spike_prominence` of each column of ``counts`` (H, k) (integer or float64 counts): (H, k).

    All window sums are differences of one cumulative sum, padded so that every window lies inside it
    (exact: the counts are integers)."""
    h = counts.shape[0]
    rc, wf = _core_half(prior), 6
    fi = prior.flank_index
    if fi is None or fi[0].shape[0] != h:
        fi = _flank_weights(h, rc, wf)
    return _k_prominence(counts, rc, wf, fi[0], fi[1])


@jit
def _k_prominence(counts: np.ndarray, rc: int, wf: int, inv_l: np.ndarray, inv_r: np.ndarray) -> np.ndarray:
    # every window sum a difference of one cumulative sum (in the counts' own dtype: exact for integers),
    # padded so that every window lies inside it: ext[p + j] = Σ counts[0 : clip(j, 0, h)]
    h, k = counts.shape
    p = rc + wf + 1
    out = np.empty((h, k))
    ext = np.zeros(h + 1 + 2 * p)
    for c in range(k):
        acc = counts[0, c] - counts[0, c]
        for j in range(h):
            acc += counts[j, c]
            ext[p + 1 + j] = acc
        for j in range(p + h + 1, h + 1 + 2 * p):
            ext[j] = ext[p + h]
        for y in range(h):
            s3 = ext[p + 2 + y] - ext[p - 1 + y]  # rows y − 1 … y + 1
            left = (ext[p - rc + y] - ext[p - rc - wf + y]) * inv_l[y]  # rows y − rc − wf … y − rc − 1
            right = (ext[p + rc + 1 + wf + y] - ext[p + rc + 1 + y]) * inv_r[y]  # rows y + rc + 1 … y + rc + wf
            out[y, c] = s3 - max(left, right) * 3.0
    return out


def spike_candidates(h_v: np.ndarray, prior: SegmentPrior, cfg: SegmentConfig) -> list[tuple[int, float]]:
    """Body-line spikes (eq. 8 candidates) of one H_v: ``(row, prominence)``, strongest first, at most
    ``max_candidates``, at least ``spike_min_frac`` × the shortest body line, 2·r_c rows apart."""
    return [(y, p) for p, _i, y in _candidates(np.atleast_2d(h_v).T, prior, cfg)]


def _candidates(counts: np.ndarray, prior: SegmentPrior, cfg: SegmentConfig) -> list[tuple[float, int, int]]:
    """``(prominence, direction index, row)`` over all directions' histograms (the columns of ``counts``,
    (H, n)), strongest first (equal prominences: the lower direction index, then the lower row)."""
    if counts.shape[0] < 3:
        return []
    prom = _prominence(counts, prior)
    need = cfg.spike_min_frac * prior.body_len_min_px
    qs, dirs, ys = _k_candidates(prom, float(need), _core_half(prior), cfg.max_candidates)
    return list(zip(qs.tolist(), dirs.tolist(), ys.tolist(), strict=True))


@jit
def _k_candidates(prom: np.ndarray, need: float, rc: int, max_candidates: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # (direction, row) pairs ranked by prominence, ties by direction then row; of the first 8·max + 8,
    # those at least ``need`` and not within 2·r_c rows of a stronger pick along the same direction
    h, n_dir = prom.shape
    size = h * n_dir
    top = min(size, 8 * max_candidates + 8)
    keys = np.empty(size, np.int64)
    vals = np.empty(size)
    m = 0
    for i in range(n_dir):
        for y in range(h):
            if prom[y, i] >= need:
                keys[m] = i * h + y
                vals[m] = -prom[y, i]
                m += 1
    order = np.argsort(vals[:m], kind="mergesort")
    blocked = np.zeros(size, np.bool_)
    qs = np.empty(max_candidates)
    dirs = np.empty(max_candidates, np.int64)
    ys = np.empty(max_candidates, np.int64)
    n = 0
    for t in range(min(m, top)):
        if n >= max_candidates:
            break
        k = keys[order[t]]
        if blocked[k]:
            continue
        i, y = k // h, k % h
        qs[n], dirs[n], ys[n] = -vals[order[t]], i, y
        n += 1
        for j in range(i * h + max(0, y - 2 * rc), i * h + min(h, y + 2 * rc + 1)):
            blocked[j] = True
    return qs[:n], dirs[:n], ys[:n]


def _ls_slope(values: list[int] | np.ndarray) -> float:
    """Least-squares slope of integer counts over their index: Σ (k − c)·v / Σ (k − c)², c = (m − 1)/2,
    as (Σ k·v − c·Σ v) / (m(m² − 1)/12) — exact (integers and multiples of ½), so equal to any order of
    summation."""
    m = len(values)
    if m < 2:
        return 0.0
    vals = values.tolist() if isinstance(values, np.ndarray) else values
    c = (m - 1) / 2.0
    num = sum(map(operator.mul, range(m), vals)) - c * sum(vals)
    den = m * (m * m - 1) / 12.0
    return float(num / den)


# --------------------------------------------------------------------------------------------------
# Rows
# --------------------------------------------------------------------------------------------------


def segment_rows(
    h_v: np.ndarray,
    y_peak: int,
    prominence: float,
    prior: SegmentPrior,
    cfg: SegmentConfig,
    shear: float = 0.0,
    x_ref: float = 0.0,
) -> RowSegment | Rejection:
    """Peak (eq. 8), its core rows, and the tail interval (eq. 7) around the candidate spike ``y_peak``."""
    big_a = cfg.a_frac * prior.tail_width_min_px
    half_min = math.ceil(prior.tail_half_min_px)
    half_max = math.ceil(prior.tail_half_max_px)
    y_max, a, b, y0, y1 = _k_rows(h_v, int(y_peak), _core_half(prior), float(big_a), half_min, half_max)
    return RowSegment(
        y_max=y_max, core=(a, b), interval=(y0, y1), prominence=prominence, shear=shear, x_ref=x_ref
    )


@jit
def _k_run_end(occ: np.ndarray, first: int, count: int, step: int) -> int:
    # how far a run of True continues along occ[first + step·t], t = 0 … count − 1, gaps of up to two
    # False bridged: the t of its last True before a gap of three, + 1 (0 if none)
    last, miss = -1, 0
    for t in range(count):
        if occ[first + step * t]:
            last, miss = t, 0
        else:
            miss += 1
            if miss > 2:
                break
    return last + 1


@jit
def _k_rows(h_v: np.ndarray, y_peak: int, rc: int, big_a: float, half_min: int, half_max: int) -> tuple[int, int, int, int, int]:
    n = h_v.size
    lo, hi = max(0, y_peak - 1), min(n, y_peak + 2)
    y_max = lo  # eq. 8: the highest of the spike's three rows (the first of equals)
    for j in range(lo + 1, hi):
        if h_v[j] > h_v[y_max]:
            y_max = j
    half_peak = 0.5 * h_v[y_max]
    # the core: rows next to the peak, within r_c, at least half its count
    a = y_max
    while a - 1 >= max(0, y_max - rc) and h_v[a - 1] >= half_peak:
        a -= 1
    b = y_max
    while b + 1 < min(n, y_max + 1 + rc) and h_v[b + 1] >= half_peak:
        b += 1
    # eq. 7: rows around the spike whose count above the background (the median row) exceeds A
    median = float(np.sort(h_v)[n // 2])
    above = np.empty(n, np.bool_)
    for j in range(n):
        above[j] = (h_v[j] - median) > big_a
    y0 = a - _k_run_end(above, a - 1, a - max(0, y_max - half_max), -1)
    y1 = b + _k_run_end(above, b + 1, min(n, y_max + half_max + 1) - (b + 1), 1)
    y0 = max(0, min(y0, y_max - half_min))
    y1 = min(n - 1, max(y1, y_max + half_min))
    return y_max, a, b, y0, y1


# --------------------------------------------------------------------------------------------------
# Columns
# --------------------------------------------------------------------------------------------------


def _column_sums(mask: np.ndarray, r0: int, r1: int) -> np.ndarray:
    """Column sums of rows r0…r1 (inclusive, non-empty) of an H×W 0/1 uint8 mask: int32 (W,)."""
    return cv2.reduce(mask[r0 : r1 + 1], 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel()


def _row_sums(mask: np.ndarray, c0: int, c1: int) -> np.ndarray:
    """Row sums of columns c0…c1 (inclusive) of an H×W 0/1 uint8 mask, all H rows: int32 (H,)."""
    return cv2.reduce(mask[:, c0 : c1 + 1], 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel()


def _column_shifts(rows: RowSegment, width: int) -> np.ndarray | None:
    """The row shift round((x − x_ref)·shear) of every column for the rows' shear; None for shear 0."""
    if not rows.shear:
        return None
    return np.rint((np.arange(width) - rows.x_ref) * rows.shear).astype(np.int64)


@jit
def _k_best_spike(
    mask: np.ndarray, weight: np.ndarray, shift: np.ndarray, h_h: np.ndarray, h_body: np.ndarray,
    lo: int, hi: int, need: float, max_gap: int, core_a: int, core_b: int, y_max: int, half_max: int,
    expect_lp: float, h_lo: float, h_hi: float, by_tier: bool,
) -> tuple[int, int, int, float, int]:  # fmt: skip
    # segment_columns' best_spike: (c0, c1, half, strength, tier) of the best tail group among columns
    # lo…hi, c0 = −1 if none. The groups: runs (gaps ≤ max_gap bridged) of columns whose count over the
    # tail interval exceeds the body line's own by ``need``
    height = mask.shape[0]
    lo, hi = max(0, lo), min(h_h.size - 1, hi)
    on = np.empty(max(0, hi - lo + 1), np.bool_)
    for x in range(lo, hi + 1):
        on[x - lo] = (h_h[x] - h_body[x]) >= need
    gs, ge, ng = _k_runs(on, max_gap)
    gs += lo
    ge += lo
    best = (-1, -1, 0, 0.0, 0)
    bk = (-1.0, 0.0, 0.0)  # (tier, centred, strength), or (strength, tier, centred): compared in order
    y_lo, y_hi = max(0, y_max - half_max), min(height - 1, y_max + half_max)
    occ = np.zeros(y_hi - y_lo + 1, np.bool_)
    n_occ = occ.size
    for g in range(ng):
        g0, g1 = gs[g], ge[g]
        # the group's rows occupied within half_max of the spike, walked out from its core (gaps of 2 bridged)
        for r in range(n_occ):
            row_sum = 0
            for c in range(g0, g1 + 1):
                row_sum += mask[y_lo + r, c]
            occ[r] = row_sum > 0
        a = min(max(core_a - y_lo, 0), n_occ - 1)
        b = min(max(core_b - y_lo, 0), n_occ - 1)
        top = a - _k_run_end(occ, a - 1, a, -1)
        bottom = b + _k_run_end(occ, b + 1, n_occ - (b + 1), 1)
        up, down = (y_max - y_lo) - top, bottom - (y_max - y_lo)
        ends_up, ends_down = up < half_max - 1, down < half_max - 1
        centred = False
        if ends_up and ends_down:
            half, tier = min(up, down), 2
            centred = abs(up - down) <= max(3.0, 0.35 * max(up, down))
        elif ends_up or ends_down:
            half, tier = (up if ends_up else down), 1
        else:
            half, tier = int(np.rint(0.5 * expect_lp)), 0
        if not h_lo <= 2 * half + 1 <= h_hi:
            continue
        y0, y1 = max(0, y_max - half), min(height - 1, y_max + half)
        if weight.size:  # Σ weight over the group's pixels, read at each column's shift (float32, numpy's order)
            prod = np.empty((y1 - y0 + 1) * (g1 - g0 + 1), np.float32)
            q = 0
            for y in range(y0, y1 + 1):
                for c in range(g0, g1 + 1):
                    src = y
                    if shift.size:
                        src = min(max(y + shift[c], 0), weight.shape[0] - 1)
                    prod[q] = np.float32(mask[y, c]) * weight[src, c]
                    q += 1
            strength = add_reduce(prod, 0, prod.size)
        else:
            total = 0
            for y in range(y0, y1 + 1):
                for c in range(g0, g1 + 1):
                    total += mask[y, c]
            strength = float(total)
        if strength <= 0.0:
            continue
        cen = 1.0 if centred else 0.0
        key = (float(tier), cen, strength) if by_tier else (strength, float(tier), cen)
        if key[0] > bk[0] or (key[0] == bk[0] and (key[1] > bk[1] or (key[1] == bk[1] and key[2] > bk[2]))):
            best, bk = (g0, g1, half, strength, tier), key
    return best


@jit
def _k_runs(on: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray, int]:
    # the runs of True in ``on``, gaps of up to max_gap bridged: (first, last, count), first[:count] …
    starts = np.empty(on.size, np.int64)
    ends = np.empty(on.size, np.int64)
    n, start, last = 0, -1, -1
    for x in range(on.size):
        if on[x]:
            if start < 0:
                start = x
            elif x - (last + 1) > max_gap:
                starts[n], ends[n] = start, last
                n += 1
                start = x
            last = x
    if start >= 0:
        starts[n], ends[n] = start, last
        n += 1
    return starts, ends, n


@jit
def _k_longest_run(counts: np.ndarray, max_gap: int) -> tuple[int, int]:
    # the first longest run of columns with a count ≥ 1, gaps of up to max_gap bridged; (−1, −1) if none
    starts, ends, n = _k_runs(counts >= 1, max_gap)
    best0, best1 = -1, -1
    for r in range(n):
        if best0 < 0 or ends[r] - starts[r] > best1 - best0:
            best0, best1 = starts[r], ends[r]
    return best0, best1


def body_plateau(
    h_body: np.ndarray, rows: RowSegment, prior: SegmentPrior, cfg: SegmentConfig
) -> tuple[int, int] | Rejection:
    """The body plateau: the longest run of columns occupied in the spike's core rows (``h_body``, their
    column sums, (W,)), gaps of ``plateau_gap_px`` bridged; rejected if shorter than ``plateau_min_frac``
    of the shortest expected body line."""
    p0, p1 = _k_longest_run(h_body, cfg.plateau_gap_px)
    min_len = cfg.plateau_min_frac * prior.body_len_min_px
    if p0 < 0:
        return Rejection("columns", f"no body plateau in row {rows.y_max}")
    lp = p1 - p0 + 1
    if lp < min_len:
        return Rejection("columns", f"no body plateau: longest run {lp} px < {min_len:.1f} px")
    return p0, p1


def _sheared_column_sums(mask: np.ndarray, table: ShearTable, i: int, r0: int, r1: int) -> np.ndarray:
    """:func:`_column_sums` of rows r0…r1 of the mask sheared along direction i of ``table``, ``out[y, x] =
    mask[y + shift[i, x], x]`` (0 outside the frame), read from the unsheared ``mask``: int32 (W,)."""
    h, w = mask.shape
    src = np.arange(r0 * w, (r1 + 1) * w, w)[:, None] + table.flat_base[i]  # (rows, W): flat index of each pixel's source
    if r0 - table.pad >= 0 and r1 + table.pad < h:  # all inside the frame (|shift| ≤ pad)
        return mask.ravel().take(src).sum(axis=0, dtype=np.int32)
    inside = (src >= 0) & (src < h * w)  # (a row outside [0, H) is a flat index outside [0, H·W))
    vals = mask.ravel().take(src, mode="clip")
    vals &= inside.view(np.uint8)
    return vals.sum(axis=0, dtype=np.int32)


def segment_columns(
    mask: np.ndarray,
    rows: RowSegment,
    prior: SegmentPrior,
    cfg: SegmentConfig,
    weight: np.ndarray | None = None,
    shift: np.ndarray | None = None,
    body: tuple[np.ndarray, tuple[int, int]] | None = None,
) -> ColumnSegment | Rejection:
    """Body plateau and tail spike in H_h over the tail interval; the fish's column interval.

    ``weight`` (H×W float32, e.g. the Gabor response) ranks competing tail spikes by the summed weight of
    their pixels instead of their pixel count. ``shift``: the rows' column shifts when the caller has them
    (:class:`ShearTable`), else derived from ``rows``. ``body``: the column sums of the core rows and
    :func:`body_plateau` of them, when the caller has them."""
    height, width = mask.shape
    if body is None:
        h_body = _column_sums(mask, rows.core[0], rows.core[1])
        run = body_plateau(h_body, rows, prior, cfg)
        if isinstance(run, Rejection):
            return run
    else:
        h_body, run = body
    p0, p1 = run
    lp = p1 - p0 + 1
    h_h = _column_sums(mask, rows.interval[0], rows.interval[1])
    need = cfg.tail_min_height_frac * prior.tail_per_body * lp
    win = max(2, round(cfg.tail_window_frac * lp))
    gap = max(1, round(0.06 * lp))
    half_max = math.ceil(prior.tail_half_max_px)
    if weight is not None and shift is None:  # (without a weight the tail kernel reads no shift)
        shift = _column_shifts(rows, width)

    expect_lp = prior.tail_per_body * lp
    h_lo, h_hi = cfg.tail_min_height_frac * expect_lp, cfg.tail_max_height_frac * expect_lp

    no_shift = np.zeros(0, np.int64)
    w_arr = weight if weight is not None else np.zeros((0, 0), np.float32)

    def best_spike(lo: int, hi: int) -> tuple[int, int, int, float, int] | None:
        # the tail band is centred on the body line, and it ends (the fin is bounded): a group whose
        # occupied rows end both above and below the spike, at similar distances, is a tail of height
        # 2·min(up, down) + 1 (tier 2); a weed frond behind the fin runs on past one end or both — then the
        # bounded end gives the height (tier 1), or, if neither ends, the plateau's expectation (tier 0).
        # Within a tier the strongest group (Gabor response summed over its pixels) wins.
        c0, c1, half, strength, tier = _k_best_spike(
            mask, w_arr, shift if shift is not None else no_shift, h_h, h_body, lo, hi, need, gap,
            rows.core[0], rows.core[1], rows.y_max, half_max, expect_lp, h_lo, h_hi, cfg.tail_rank_by_tier,
        )  # fmt: skip
        return None if c0 < 0 else (c0, c1, half, strength, tier)

    out = max(3, round(cfg.tail_reach_frac * lp))
    right = best_spike(p1 - win, p1 + out)
    left = best_spike(p0 - out, p0 + win)
    if right is None and left is None:
        return Rejection("columns", f"no tail spike at either end of the body plateau ({p0}…{p1})")

    def rank(t: tuple[int, int, int, float, int] | None) -> tuple[float, float]:
        if t is None:
            return (-1.0, -1.0)
        return (float(t[4]), t[3]) if cfg.tail_rank_by_tier else (t[3], float(t[4]))

    on_right = rank(right) >= rank(left)
    tail = right if on_right else left
    other = left if on_right else right
    if tail is None:
        return Rejection("columns", "no tail spike of plausible height at either end of the body plateau")
    other_mass = other[3] if other is not None else 0.0
    if other is not None and other[4] == tail[4] and other_mass >= cfg.second_tail_ratio * tail[3]:
        return Rejection(
            "columns",
            f"two tail spikes (strengths {tail[3]:.0f} and {other_mass:.0f}) at both ends of the body",
        )
    first = _finish(mask, rows, prior, cfg, (p0, p1), h_body, tail, on_right, other_mass, _row_sums(mask, tail[0], tail[1]))
    if isinstance(first, Rejection) or other is None or other[4] < 1:
        return first
    # the other end, bounded at least on one side, as an alternative for stage 5 (weeds beside the tail
    # can make the wrong end look the better one)
    alt = _finish(mask, rows, prior, cfg, (p0, p1), h_body, other, not on_right, tail[3], _row_sums(mask, other[0], other[1]))
    if isinstance(alt, Rejection):
        return first
    return replace(first, alternative=alt)


def _finish(
    mask: np.ndarray,
    rows: RowSegment,
    prior: SegmentPrior,
    cfg: SegmentConfig,
    run: tuple[int, int],
    h_body: np.ndarray,
    tail: tuple[int, int, int, float, int],
    on_right: bool,
    other_mass: float,
    h_tail: np.ndarray,
) -> ColumnSegment | Rejection:
    """The column segment for the tail spike ``tail`` at one end of the plateau run: the plateau beside
    it, the slope test, the tail height check, the border check. ``h_tail``: the row sums of the tail's
    columns (all rows)."""
    height, width = mask.shape
    a, b = rows.core
    p0, p1 = run
    min_len = cfg.plateau_min_frac * prior.body_len_min_px
    c0, c1, half = tail[0], tail[1], tail[2]
    plateau = (p0, min(p1, c0 - 1)) if on_right else (max(p0, c1 + 1), p1)
    body_len = plateau[1] - plateau[0] + 1
    if body_len < min_len:
        return Rejection("columns", f"no body plateau beside the tail: {body_len} px < {min_len:.1f} px")
    cover = float(np.count_nonzero(h_body[plateau[0] : plateau[1] + 1])) / body_len
    if cover < 0.5:
        return Rejection("columns", f"body plateau only {100 * cover:.0f} % occupied")
    t0, t1 = rows.y_max - half, rows.y_max + half
    # the slope test: within δ rows either side of the body line, the tail's own histogram (rows of the
    # tail columns) is a flat plateau
    delta = max(2, round(cfg.delta_frac * half))
    up_side = h_tail[max(t0, a - 1 - delta) : max(t0, a - 1)].tolist()
    down_side = h_tail[min(t1, b + 2) : min(t1, b + 1 + delta) + 1].tolist()
    both = up_side + down_side
    level = float(sorted(both)[len(both) // 2]) if both else 0.0
    s_up, s_down = _ls_slope(up_side), _ls_slope(down_side)
    limit = (cfg.m_min * level + 3.0) / delta
    if abs(s_up) >= limit or abs(s_down) >= limit:
        return Rejection(
            "rows",
            f"slope test: the tail plateau is not flat within δ = {delta} rows of the body line "
            f"(slopes {s_up:.2f}, {s_down:.2f} px/row; limit {limit:.2f})",
        )
    expect = prior.tail_per_body * body_len
    t_h = t1 - t0 + 1
    if not cfg.tail_min_height_frac * expect <= t_h <= cfg.tail_max_height_frac * expect:
        return Rejection(
            "columns",
            f"tail height {t_h} px inconsistent with the body plateau ({body_len} px: expect ≈{expect:.0f} px)",
        )
    x0, x1 = min(plateau[0], c0), max(plateau[1], c1)
    m = cfg.border_margin_px
    # the frame's rows, seen in the sheared frame at the tail's columns (the shear moves them)
    d = [round((x - rows.x_ref) * rows.shear) for x in (c0, c1)]
    top, bottom = max(0, -min(d)), min(height, height - max(d)) - 1
    if x0 < m or x1 > width - 1 - m or t0 < top + m or t1 > bottom - m:
        return Rejection("columns", "fish touching the image border", (x0, x1))
    return ColumnSegment(
        plateau=plateau,
        tail=(c0, c1),
        tail_rows=(t0, t1),
        tail_on_right=on_right,
        interval=(x0, x1),
        tail_mass=tail[3],
        other_mass=other_mass,
    )


def shear_angles(cfg: SegmentConfig) -> tuple[float, ...]:
    """tan φ of the projection directions tried, 0 first: φ = k·``shear_max_deg``/``shear_steps``."""
    n = cfg.shear_steps
    if n <= 0 or cfg.shear_max_deg <= 0:
        return (0.0,)
    out = [0.0]
    for k in range(1, n + 1):
        t = math.tan(math.radians(cfg.shear_max_deg * k / n))
        out += [t, -t]
    return tuple(out)


def shear_image(image: np.ndarray, shear: float, x_ref: float) -> np.ndarray:
    """``out[y, x] = image[y + (x − x_ref)·shear, x]`` (nearest row, zero outside): H×W, same dtype.
    (Rounding at exact half-rows may differ from :func:`sheared_histograms` by one row.)"""
    if shear == 0.0:
        return image
    h, w = image.shape
    m = np.array([[1.0, 0.0, 0.0], [shear, 1.0, -x_ref * shear]], dtype=np.float64)
    return cv2.warpAffine(
        image, m, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )


def shift_columns(mask: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``out[y, x] = mask[y + shift[x], x]`` (0 where that row leaves the frame): an H×W uint8 0/1 mask's
    columns shifted by whole rows — :func:`shear_image` where the shear table says the warp is exactly these
    shifts (``ShearTable.warp_exact``), the same bytes, made by moving only the set pixels inside their
    bounding box (a few per cent of a frame's mask: a quarter of ``warpAffine``'s time)."""
    bx, by, bw, bh = cv2.boundingRect(mask)
    return _k_shift_columns(mask, shift, bx, by, bx + bw, by + bh)


@jit
def _k_shift_columns(mask: np.ndarray, shift: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    # each set pixel (y, x) of the box [x0, x1) × [y0, y1) moves to row y − shift[x] of its column (for
    # each column a one-to-one map of rows: the same as gathering out[y, x] = mask[y + shift[x], x])
    h, w = mask.shape
    out = np.zeros((h, w), np.uint8)
    for y in range(y0, y1):
        for x in range(x0, x1):
            v = mask[y, x]
            if v:
                yy = y - shift[x]
                if 0 <= yy < h:
                    out[yy, x] = v
    return out


@dataclass(frozen=True)
class Segmentation:
    """Stage 4's result: rows and columns, and the (sheared) mask they refer to."""

    rows: RowSegment
    cols: ColumnSegment
    mask: np.ndarray
    """The H×W 0/1 mask in the rows' sheared frame (the input mask when the shear is 0)."""


def segment(
    mask: np.ndarray, prior: SegmentPrior, cfg: SegmentConfig, weight: np.ndarray | None = None
) -> Segmentation | Rejection:
    """Stage 4 on an H×W 0/1 mask: try the strongest body-line spikes until one yields a fish.

    H_v is taken along each direction of :func:`shear_angles` (rows, and slightly tilted rows, so that a
    body line seen away from the horizon still projects to a spike); candidates of all directions are
    tried strongest first. Returns the first that passes both projections, or the rejection of the
    strongest candidate. ``weight`` (H×W float32, unsheared; the Gabor response) ranks tail spikes.
    """
    height, width = mask.shape
    x_ref = 0.5 * (width - 1)
    table = prior.shear_table
    if table is not None and prior.shear_source == (cfg.shear_max_deg, cfg.shear_steps):
        shears = table.shears  # = shear_angles(cfg)
    else:
        shears = shear_angles(cfg)
    if table is None or table.shears != shears or table.height != height or table.shift.shape[1] != width:
        table = shear_table(shears, height, width)
    h_all = _sheared_counts(mask, table)  # (H, directions): H_v along each direction, integer counts
    cands = _candidates(h_all, prior, cfg)
    if not cands:
        return Rejection("rows", "no body-line spike in the vertical histogram H_v")
    first: Rejection | None = None
    vetoes: list[Rejection] = []
    sheared: dict[int, np.ndarray] = {}
    for prom, i, y in cands:
        t = shears[i]
        # where the warp is exactly the table's column shifts (table.warp_exact), the sheared image's row
        # sums are h_all's column i and its core rows' column sums can be read from the unsheared mask:
        # the sheared mask (shift_columns: the warp's pixels) is made only for a candidate with a plateau
        fast = t != 0.0 and table.warp_exact[i]
        if t == 0.0:
            sheared[i] = mask
        elif not fast and i not in sheared:
            sheared[i] = shear_image(mask, t, x_ref)
        h_v = h_all[:, i] if t == 0.0 or fast else vertical_histogram(sheared[i])
        rows = segment_rows(h_v, y, prom, prior, cfg, t, x_ref)
        if isinstance(rows, Rejection):
            first = first or rows
            continue
        body = None
        if fast:
            h_body = _sheared_column_sums(mask, table, i, rows.core[0], rows.core[1])
            run = body_plateau(h_body, rows, prior, cfg)
            if isinstance(run, Rejection):  # = segment_columns' rejection (no region: no veto)
                first = first or run
                continue
            body = (h_body, run)
            if i not in sheared:
                sheared[i] = shift_columns(mask, table.shift[i])
        m = sheared[i]
        cols = segment_columns(m, rows, prior, cfg, weight, table.shift[i] if t != 0.0 else None, body)
        if isinstance(cols, Rejection):
            first = first or cols
            if cols.region is not None:
                vetoes.append(cols)
            continue
        veto = next((v for v in vetoes if v.region and v.region[0] <= cols.interval[1] and cols.interval[0] <= v.region[1]), None)
        if veto is not None:  # the same fish, seen along another direction: still rejected
            continue
        return Segmentation(rows=rows, cols=cols, mask=m)
    assert first is not None
    return first
