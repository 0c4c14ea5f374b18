"""Stage 5 (§4.3, eq. 9): centre points, line fits, and the sub-pixel lengths on synthetic images."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from processing import features as feat
from processing.config import EstimatorConfig

PSF = EstimatorConfig().features.psf_sigma_px


def test_eq9_centre_points() -> None:
    u0, v0 = feat.centre_points(np.array([2.0, 5.0]), np.array([7.0, 8.0]), np.array([6.0, 9.0]), np.array([7.0, 8.0]))
    np.testing.assert_array_equal(u0, [4.0, 7.0])
    np.testing.assert_array_equal(v0, [7.0, 8.0])


@settings(max_examples=60, deadline=None)
@given(angle=st.floats(-60.0, 60.0), b=st.floats(-50.0, 50.0), n=st.integers(2, 40))
def test_fit_line_recovers_the_angle(angle: float, b: float, n: int) -> None:
    x = np.linspace(0.0, 100.0, n)
    y = math.tan(math.radians(angle)) * x + b
    fit = feat.fit_line(x, y)
    assert math.degrees(math.atan(fit.slope)) == pytest.approx(angle, abs=1e-7)
    assert fit.intercept == pytest.approx(b, abs=1e-6) and fit.rms < 1e-6 and fit.n == n


def test_fit_line_rejects_no_points_and_handles_one() -> None:
    with pytest.raises(ValueError):
        feat.fit_line(np.array([]), np.array([]))
    one = feat.fit_line(np.array([3.0]), np.array([4.0]))
    assert one.slope == 0.0 and one.at(10.0) == 4.0


@pytest.mark.parametrize("tilt", [-10.0, 0.0, 7.0])
def test_a_line_drawn_at_an_angle_is_fitted_at_that_angle(tilt: float) -> None:
    """The paper's procedure on a binary image: per row, the mid-point of the leftmost and rightmost
    pixels (eq. 9), then least squares — for a thick tail band drawn ``tilt``° from vertical."""
    m = np.zeros((200, 200), np.uint8)
    t = math.radians(tilt)
    p0 = (100 - 60 * math.sin(t), 100 - 60 * math.cos(t))
    p1 = (100 + 60 * math.sin(t), 100 + 60 * math.cos(t))
    cv2.line(m, (round(p0[0] * 16), round(p0[1] * 16)), (round(p1[0] * 16), round(p1[1] * 16)), 1, 4, cv2.LINE_8, 4)
    u0, v0 = feat.tail_centre_points(m, (50, 150), (60, 140))
    fit = feat.fit_line(v0, u0)  # u = slope·v + intercept
    assert math.degrees(math.atan(fit.slope)) == pytest.approx(tilt, abs=0.5)
    # the body's central line: per column, top and bottom pixels
    mb = np.ascontiguousarray(m.T)
    bu, bv = feat.body_centre_points(mb, (60, 140), (50, 150))
    assert math.degrees(math.atan(feat.fit_line(bu, bv).slope)) == pytest.approx(tilt, abs=0.5)


def test_width_table() -> None:
    table = feat.width_table(PSF)
    assert table.width(10.0)[0] == pytest.approx(10.0, abs=0.05)
    assert table.width(30.0)[1] == pytest.approx(1.0, abs=0.02)  # wide lines: no correction
    w, gain = table.width(2.4)
    assert 1.0 < w < 2.4 and gain > 1.5  # thin lines: strongly corrected, noisy
    assert table.width(0.5) == (0.5, 10.0)  # below a vanishing bar's separation: floored, uninformative


def _band_image(width: float, centre: float, shade: float = 1.5, seed: int = 0, size: int = 200) -> np.ndarray:
    """A horizontal dark band (exact area coverage) on a vertically shaded background, blurred, noisy."""
    rng = np.random.default_rng(seed)
    y = np.arange(size, dtype=np.float64)[:, None]
    cover = np.clip(np.minimum(y + 0.5, centre + width / 2) - np.maximum(y - 0.5, centre - width / 2), 0.0, 1.0)
    img = 120.0 + shade * (y - centre) - 50.0 * cover
    img = np.repeat(img, size, axis=1).astype(np.float32)
    # the model's blur is a Gaussian of PSF applied to the continuous band; pixel-area coverage is a
    # 1-px box (variance 1/12), so blur the covered image by the rest
    img = cv2.GaussianBlur(img, (0, 0), math.sqrt(PSF**2 - 1.0 / 12.0))
    img += rng.normal(0.0, 1.0, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("width", [2.5, 4.0, 8.0, 14.0])
def test_body_width_and_centre_are_measured_to_sub_pixel(width: float) -> None:
    centre = 100.3
    grey = _band_image(width, centre)
    fit = feat.LineFit(0.0, 100.0, 2, 0.0)  # the level-ℓ estimate: 0.3 px off
    reach = 1.0 * width + 2 * PSF + 3.0
    strip = feat.LineStrip.sample(grey, fit, 20, 180, int(math.ceil(reach)) + 4)
    assert strip is not None
    every_column = [(0, strip.u.size)]
    yc, d, _filled = strip.pooled_derivative(fit, every_column, reach + 2.0)
    c = feat.dip_centre(yc, d, reach)
    assert c is not None and c[0] == pytest.approx(0.3, abs=0.15)
    fit = feat.LineFit(0.0, 100.0 + float(c[0]), 2, 0.0)
    yc, d, filled = strip.pooled_derivative(fit, every_column, reach)
    sep = feat.edge_separation(yc, d[0], reach, filled[0])  # a single sub-pixel phase: every 4th bin
    assert sep is not None
    w, _gain = feat.width_table(PSF).width(sep[0])
    # a perfectly horizontal line samples its profile at one sub-pixel phase only: thin lines are then
    # measured ~10 % wide (a line with any slope samples all phases)
    assert w == pytest.approx(width, rel=0.15 if width < 3 else 0.06, abs=0.2)


def test_tail_length_finds_the_band_ends_not_the_water_beyond() -> None:
    """A dark vertical band, then a short lighter fin membrane, then brighter water: the ends are the
    band→membrane steps."""
    h, w = 240, 60
    v = np.arange(h, dtype=np.float64)[:, None]
    top, bottom = 80.3, 140.8
    band = np.clip(np.minimum(v + 0.5, bottom) - np.maximum(v - 0.5, top), 0, 1)
    fin = np.clip(np.minimum(v + 0.5, bottom + 6) - np.maximum(v - 0.5, top - 6), 0, 1)
    col = 150.0 - 40.0 * fin - 60.0 * band  # water 150, membrane 110, band 50
    img = np.repeat(col, w, axis=1).astype(np.float32)
    img[:, :26] = 150.0
    img[:, 34:] = 150.0  # the band column is 8 px wide
    img = cv2.GaussianBlur(img, (0, 0), PSF)
    img += np.random.default_rng(1).normal(0, 1.0, img.shape).astype(np.float32)
    grey = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    ends = feat.tail_length(grey, 29.5, 0.0, 110.0, 45.0, 1, 12.0)
    assert ends is not None
    assert ends[0] == pytest.approx(top, abs=0.4)  # pixel v covers [v − ½, v + ½]
    assert ends[1] == pytest.approx(bottom, abs=0.4)


def test_walk_end_steps_over_short_gaps() -> None:
    c = np.array([0.0, 0.0, 1.0, 1.0, 0.2, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    end = feat._k_walk_end(c, 0.5, 6, +1, 3)
    assert end == pytest.approx(8.5)
    start = feat._k_walk_end(c, 0.5, 6, -1, 3)  # the one-sample dip at 4 is walked over
    assert start == pytest.approx(1.5)


def test_dark_run_centre_of_a_wide_flat_run() -> None:
    prof = np.array([100, 100, 100, 60, 50, 50, 50, 50, 50, 50, 60, 100, 100], dtype=np.float64)
    assert feat._dark_run_centre(prof) == pytest.approx(6.5, abs=0.05)
