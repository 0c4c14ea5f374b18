"""Stages 3–4 (§4.2.1, eqs. 7–8): threshold and projection curve segmentation on synthetic masks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from processing import segment
from processing.config import NOMINAL_CAMERA, EstimatorConfig

CFG = EstimatorConfig()
PRIOR = segment.segment_prior(CFG, NOMINAL_CAMERA, 1)
H, W = 240, 320


def fish_mask(
    x0: int = 100, y: int = 120, length: int = 80, tail_on_right: bool = True, tail_h: int = 35, tilt_deg: float = 0.0
) -> np.ndarray:
    """A level-1 mask of a broadside fish: a 2-row body line, a 3-px tail band of ``tail_h`` rows centred
    on it 4 px past its end, and two thinner, shorter stripes behind the band."""
    m = np.zeros((H, W), np.uint8)
    t = math.tan(math.radians(tilt_deg))
    for x in range(x0, x0 + length):
        yy = y + round((x - x0) * t)
        m[yy : yy + 2, x] = 1
    end = x0 + length + 3 if tail_on_right else x0 - 4
    d = 1 if tail_on_right else -1
    yc = y + round((end - x0) * t) + 1
    for off, frac, width in ((0, 1.0, 3), (6, 0.9, 1), (9, 0.8, 1)):
        xs = end + d * off
        half = round(frac * tail_h / 2)
        lo, hi = sorted((xs, xs + d * (width - 1)))
        m[yc - half : yc + half + 1, lo : hi + 1] = 1
    return m


def test_threshold_gives_a_uint8_mask() -> None:
    r = np.array([[0.1, 0.3], [0.2, 0.25]], np.float32)
    m = segment.threshold(r, 0.2)
    assert m.dtype == np.uint8
    np.testing.assert_array_equal(m, [[0, 1], [0, 1]])


def test_projections() -> None:
    m = fish_mask()
    np.testing.assert_array_equal(segment.vertical_histogram(m), m.sum(axis=1))
    np.testing.assert_array_equal(segment.horizontal_histogram(m, (100, 140)), m[100:141].sum(axis=0))
    sh = segment.sheared_histograms(m, (0.0, 0.1), 159.5)
    np.testing.assert_array_equal(sh[0], m.sum(axis=1))
    assert sh[1].sum() <= m.sum()


def test_synthetic_fish_is_segmented() -> None:
    m = fish_mask()
    res = segment.segment(m, PRIOR, CFG.segment)
    assert isinstance(res, segment.Segmentation), res
    rows, cols = res.rows, res.cols
    assert rows.y_max in (120, 121) and rows.shear == 0.0  # eq. 8: the body line's row
    assert rows.interval[0] <= 121 - 17 and rows.interval[1] >= 121 + 17  # eq. 7: spans the tail
    assert cols.tail_on_right
    assert 183 <= cols.tail[0] and cols.tail[1] <= 193
    assert cols.plateau[0] == 100 and 178 <= cols.plateau[1] < cols.tail[0]
    assert cols.interval == (100, cols.tail[1])
    assert cols.tail_rows[1] - cols.tail_rows[0] + 1 == pytest.approx(35, abs=2)


@settings(max_examples=25, deadline=None)
@given(dx=st.integers(-60, 60), dy=st.integers(-60, 60))
def test_a_translated_fish_gives_translated_intervals(dx: int, dy: int) -> None:
    a = segment.segment(fish_mask(), PRIOR, CFG.segment)
    b = segment.segment(fish_mask(x0=100 + dx, y=120 + dy), PRIOR, CFG.segment)
    assert isinstance(a, segment.Segmentation) and isinstance(b, segment.Segmentation)
    assert b.rows.y_max == a.rows.y_max + dy
    assert b.rows.core == (a.rows.core[0] + dy, a.rows.core[1] + dy)
    assert b.cols.plateau == (a.cols.plateau[0] + dx, a.cols.plateau[1] + dx)
    assert b.cols.tail == (a.cols.tail[0] + dx, a.cols.tail[1] + dx)
    assert b.cols.tail_rows == (a.cols.tail_rows[0] + dy, a.cols.tail_rows[1] + dy)


def test_tail_on_the_left() -> None:
    res = segment.segment(fish_mask(x0=140, tail_on_right=False), PRIOR, CFG.segment)
    assert isinstance(res, segment.Segmentation), res
    assert not res.cols.tail_on_right
    assert res.cols.tail[1] <= 137 and res.cols.plateau[0] > res.cols.tail[1]


def test_two_tails_are_rejected() -> None:
    m = np.maximum(fish_mask(x0=120), fish_mask(x0=120, tail_on_right=False))
    res = segment.segment(m, PRIOR, CFG.segment)
    assert isinstance(res, segment.Rejection)
    assert res.stage == "columns" and "two tail spikes" in res.reason


def test_no_body_plateau_is_rejected() -> None:
    m = np.zeros((H, W), np.uint8)
    m[100:140, 150:153] = 1  # a tail (or a frond) without a body line
    res = segment.segment(m, PRIOR, CFG.segment)
    assert isinstance(res, segment.Rejection)
    assert res.stage in ("rows", "columns")


def test_no_tail_is_rejected() -> None:
    m = np.zeros((H, W), np.uint8)
    m[120:122, 100:180] = 1  # a body line alone
    res = segment.segment(m, PRIOR, CFG.segment)
    assert isinstance(res, segment.Rejection) and res.stage == "columns" and "tail" in res.reason


def test_empty_mask_is_rejected_at_the_rows() -> None:
    res = segment.segment(np.zeros((H, W), np.uint8), PRIOR, CFG.segment)
    assert isinstance(res, segment.Rejection) and res.stage == "rows"


def test_fish_touching_the_border_is_rejected() -> None:
    res = segment.segment(fish_mask(x0=0, tail_on_right=True), PRIOR, CFG.segment)
    assert isinstance(res, segment.Rejection) and "border" in res.reason
    res = segment.segment(fish_mask(y=14, tail_h=30), PRIOR, CFG.segment)  # tail reaching row 0
    assert isinstance(res, segment.Rejection) and "border" in res.reason


@pytest.mark.parametrize("tilt", [-6.0, 5.0])
def test_a_tilted_body_line_is_found_by_a_sheared_projection(tilt: float) -> None:
    m = fish_mask(x0=90, length=110, tail_h=47, tilt_deg=tilt)
    plain = segment.segment(m, PRIOR, segment.SegmentConfig(shear_steps=0))
    res = segment.segment(m, PRIOR, CFG.segment)
    assert isinstance(res, segment.Segmentation), res
    assert math.degrees(math.atan(res.rows.shear)) == pytest.approx(tilt, abs=2.5)
    assert res.cols.plateau[1] - res.cols.plateau[0] > 90
    if isinstance(plain, segment.Segmentation):  # rows only: at best a fragment of the line
        assert plain.cols.plateau[1] - plain.cols.plateau[0] < res.cols.plateau[1] - res.cols.plateau[0]


@pytest.mark.parametrize("seed", range(3))
def test_shifting_columns_is_the_warp_wherever_the_table_says_it_is_exact(seed: int) -> None:
    """segment() makes a sheared mask by moving the set pixels of each column (shift_columns) where the shear
    table says warpAffine is exactly those shifts: the same bytes as shear_image, for patches anywhere in
    the frame (the edges, where rows leave it, included) and for the whole frame full."""
    table = PRIOR.shear_table
    assert table is not None
    exact = [i for i, t in enumerate(table.shears) if t != 0.0 and table.warp_exact[i]]
    assert exact  # (the nominal camera's table: every direction)
    rng = np.random.default_rng(seed)
    x_ref = 0.5 * (W - 1)
    full = np.ones((H, W), np.uint8)
    for i in exact:
        assert np.array_equal(segment.shift_columns(full, table.shift[i]), segment.shear_image(full, table.shears[i], x_ref))
    for _ in range(60):
        h, w = (int(v) for v in rng.integers(1, 80, 2))
        m = np.zeros((H, W), np.uint8)
        y, x = int(rng.integers(0, H - h + 1)), int(rng.integers(0, W - w + 1))
        m[y : y + h, x : x + w] = rng.random((h, w)) < rng.uniform(0.05, 0.8)
        i = int(rng.choice(exact))
        assert np.array_equal(segment.shift_columns(m, table.shift[i]), segment.shear_image(m, table.shears[i], x_ref))
    empty = np.zeros((H, W), np.uint8)
    assert not segment.shift_columns(empty, table.shift[exact[0]]).any()


def test_slope_test_rejects_a_tail_that_is_not_a_plateau() -> None:
    """A bow-tie (row widths growing away from the body line) is no flat tail plateau: rejected by the slope
    test at a strict m_min; the default m_min is lenient (the mask of a real tail is ragged)."""
    m = np.zeros((H, W), np.uint8)
    m[120:122, 100:180] = 1
    for dy in range(1, 16):
        m[121 - dy, 183 : 184 + dy] = 1
        m[121 + dy, 183 : 184 + dy] = 1
    strict = segment.SegmentConfig(m_min=0.2)
    for mask, passes in ((m, False), (fish_mask(), True)):  # the bow-tie, and a flat band
        h_v = segment.vertical_histogram(mask)
        rows = segment.segment_rows(h_v, 120, 80.0, PRIOR, strict)
        assert isinstance(rows, segment.RowSegment)
        cols = segment.segment_columns(mask, rows, PRIOR, strict)
        if passes:
            assert isinstance(cols, segment.ColumnSegment), cols
        else:
            assert isinstance(cols, segment.Rejection) and "slope test" in cols.reason


def test_eq7_eq8_on_a_histogram() -> None:
    h_v = np.full(H, 0.5)
    h_v[95:126] += 3.0  # the tail plateau: about its width in every row it spans
    h_v[110] += 60.0  # the body line: a narrow spike
    rows = segment.segment_rows(h_v, 111, 60.0, PRIOR, CFG.segment)
    assert isinstance(rows, segment.RowSegment)
    assert rows.y_max == 110  # eq. 8: the peak within ±1 row of the candidate
    assert rows.core == (110, 110)
    assert rows.interval == (95, 125)  # eq. 7: rows above the background by more than A


def test_spike_candidates_rank_by_prominence() -> None:
    h_v = np.zeros(H)
    h_v[60] = 30.0
    h_v[150] = 80.0
    h_v[152] = 70.0  # within the suppression radius of the 150 spike
    cands = segment.spike_candidates(h_v, PRIOR, CFG.segment)
    (y1, p1), (y2, p2) = cands[:2]
    assert 150 <= y1 <= 152 and 59 <= y2 <= 61 and p1 > p2  # 3-row sums; the 152 spike is merged


@pytest.mark.parametrize(
    ("occ", "expected"),
    [([1, 1, 0, 1, 0, 0, 0, 1], 4), ([0, 0, 0, 1], 0), ([1, 0, 0, 1, 1], 5), ([], 0), ([0, 1], 2)],
)
def test_extent_bridges_gaps_of_two(occ: list[int], expected: int) -> None:
    a = np.array(occ, dtype=bool)
    assert segment._k_run_end(a, 0, a.size, 1) == expected  # walked forwards from the start
    assert segment._k_run_end(a[::-1].copy(), a.size - 1, a.size, -1) == expected  # and backwards from the end
