"""Stage 1 (§4.1): greyscale, linear stretch, histogram equalisation — the fused LUT is the paper's steps."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from processing import scaling
from processing.config import ScalingConfig


def _image(seed: int, lo: int, hi: int, shape: tuple[int, int] = (60, 80)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(lo, hi + 1, size=shape, dtype=np.uint8)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    lo=st.integers(0, 200),
    span=st.integers(1, 55),
    clip=st.sampled_from([0.0, 1.0, 2.0, 4.0]),
    eq=st.booleans(),
)
def test_fused_lut_equals_the_papers_steps(seed: int, lo: int, span: int, clip: float, eq: bool) -> None:
    g = _image(seed, lo, lo + span)
    cfg = ScalingConfig(clip_limit=clip, equalize=eq)
    fused = scaling.scale_image(g, cfg)
    reference = scaling.equalize(scaling.stretch(g, cfg), cfg)
    assert fused.dtype == np.float32 and fused.shape == g.shape
    np.testing.assert_array_equal(fused, reference)


@pytest.mark.parametrize("shape", [(240, 320), (1, 1), (7, 13), (480, 640)])
def test_the_histogram_is_opencvs(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(shape[0])
    for g in (
        rng.integers(0, 256, shape, dtype=np.uint8),
        np.full(shape, 200, np.uint8),  # one level: every count in one bin
        rng.integers(0, 256, (shape[0], 2 * shape[1]), dtype=np.uint8)[:, ::2],  # a strided view
    ):
        expect = cv2.calcHist([np.ascontiguousarray(g)], [0], None, [256], [0, 256]).ravel().astype(np.float64)
        h = scaling.grey_histogram(g)
        assert h.dtype == np.float64 and np.array_equal(h, expect) and h.sum() == g.size


def _numpy_bounds(hist: np.ndarray, cfg: ScalingConfig) -> tuple[int, int]:
    # the percentile levels by numpy: the cumulative histogram, searched right and left
    cum = hist.cumsum()
    n = float(cum[-1])
    if n <= 0:
        return 0, 255
    lo = min(int(cum.searchsorted(n * cfg.stretch_low_pct / 100.0, side="right")), 254)
    hi = int(cum.searchsorted(n * cfg.stretch_high_pct / 100.0, side="left"))
    return lo, min(max(hi, lo + 1), 255)


@settings(max_examples=80, deadline=None)
@given(
    counts=st.lists(st.integers(0, 10**6), min_size=256, max_size=256),
    keep=st.integers(0, 256),
    low=st.floats(0.0, 49.0),
    high=st.floats(50.0, 100.0),
    clip=st.sampled_from([0.0, 1.1, 2.0, 40.0]),
    eq=st.booleans(),
)
def test_compiled_lut_and_bounds_are_numpys_bit_for_bit(
    counts: list[int], keep: int, low: float, high: float, clip: float, eq: bool
) -> None:
    """The compiled stretch bounds and fused table are numpy's cumsum/searchsorted and the step tables
    (stretch_table, the stretched histogram by bincount, equalize_table), bit for bit, on any histogram:
    sparse ones (``keep`` levels occupied), a single level, none at all."""
    hist = np.array(counts, dtype=np.float64)
    hist[keep:] = 0.0
    cfg = ScalingConfig(stretch_low_pct=low, stretch_high_pct=high, clip_limit=clip, equalize=eq)
    lo, hi = scaling.stretch_bounds(hist, cfg)
    assert (lo, hi) == _numpy_bounds(hist, cfg)
    q = scaling.stretch_table(lo, hi)
    if eq:
        expect = scaling.equalize_table(np.bincount(q, weights=hist, minlength=256), clip)[q].astype(np.float32)
    else:
        expect = (q * (1.0 / 255.0)).astype(np.float32)
    lut = scaling.scaling_lut(hist, cfg, (lo, hi))
    assert lut.dtype == np.float32 and lut.tobytes() == expect.tobytes()
    with pytest.raises(ValueError, match="stretch bounds"):
        scaling.scaling_lut(hist, cfg, (hi, hi))


def test_output_range_and_monotonic_table() -> None:
    g = _image(1, 60, 110)
    cfg = ScalingConfig()
    lut = scaling.scaling_lut(scaling.grey_histogram(g), cfg)
    assert lut.dtype == np.float32 and lut.shape == (256,)
    assert np.all(np.diff(lut) >= 0)
    out = scaling.apply_lut(g, lut)
    assert out.min() >= 0.0 and out.max() <= 1.0
    assert out.min() == 0.0 and out.max() == 1.0


def test_plain_equalisation_flattens_the_histogram() -> None:
    rng = np.random.default_rng(3)
    g = np.clip(rng.normal(90, 6, size=(240, 320)), 0, 255).astype(np.uint8)  # a narrow, underexposed range
    out = scaling.scale_image(g, ScalingConfig(clip_limit=0.0, stretch_low_pct=0.0, stretch_high_pct=100.0))
    hist, _ = np.histogram(out, bins=4, range=(0.0, 1.0))
    assert hist.min() > 0.15 * out.size  # roughly equal quarters (levels are discrete)


def test_equalisation_is_invariant_to_a_monotonic_stretch() -> None:
    """Plain equalisation of a linearly stretched image equals that of the original (up to quantisation)."""
    g = _image(5, 70, 120)
    cfg = ScalingConfig(clip_limit=0.0, stretch_low_pct=0.0, stretch_high_pct=100.0)
    direct = scaling.equalize(g.astype(np.float32) / 255.0, cfg)
    via_stretch = scaling.equalize(scaling.stretch(g, cfg), cfg)
    np.testing.assert_allclose(direct, via_stretch, atol=1e-6)


def test_contrast_limit_moves_towards_the_linear_stretch() -> None:
    g = _image(7, 80, 110)
    hist = scaling.grey_histogram(g)
    linear = scaling.scaling_lut(hist, ScalingConfig(equalize=False))
    plain = scaling.scaling_lut(hist, ScalingConfig(clip_limit=0.0))
    clipped = scaling.scaling_lut(hist, ScalingConfig(clip_limit=1.0))
    levels = np.arange(80, 111)
    assert np.abs(clipped[levels] - linear[levels]).max() <= np.abs(plain[levels] - linear[levels]).max() + 1e-6


@pytest.mark.parametrize("value", [0, 255, 117])
def test_constant_images_give_finite_tables(value: int) -> None:
    g = np.full((40, 50), value, np.uint8)
    out = scaling.scale_image(g, ScalingConfig())
    assert np.isfinite(out).all()


def test_bgr_to_grey_uses_opencv_weights() -> None:
    rng = np.random.default_rng(11)
    bgr = rng.integers(0, 256, size=(20, 30, 3), dtype=np.uint8)
    np.testing.assert_array_equal(scaling.to_grey_u8(bgr), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    g = bgr[:, :, 0].copy()
    assert scaling.to_grey_u8(g) is g
