"""The end-on fallback (processing.blob): the largest region of the stage-3 mask, where the fish is."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from processing.blob import find_blob
from processing.config import NOMINAL_CAMERA, BlobConfig

CFG = BlobConfig()
SPAN = (0.4, 2.0)
CAM = NOMINAL_CAMERA


def _mask(level: int = 1) -> np.ndarray:
    return np.zeros((CAM.height >> level, CAM.width >> level), np.uint8)


def test_largest_region_centroid_extent_and_direction() -> None:
    m = _mask()
    m[100:130, 200:210] = 1  # 30 rows × 10 columns at level 1: the fish
    m[20:22, 20:22] = 1  # snow
    m[200:204, 40:48] = 1  # weed, smaller
    b = find_blob(m, 1, CAM, CFG, SPAN)
    assert b is not None
    # level-1 centroid (204.5, 114.5) → full resolution 2(c + ½) − ½
    assert b.u_px == pytest.approx(2 * 205.0 - 0.5) and b.v_px == pytest.approx(2 * 115.0 - 0.5)
    assert (b.width_px, b.height_px, b.area_px) == (20.0, 60.0, 1200.0)
    xn = (b.u_px - CAM.cx) / CAM.fx
    assert b.bearing_deg == pytest.approx(math.degrees(math.atan(xn)))
    assert b.elevation == pytest.approx((b.v_px - CAM.cy) / CAM.fy)
    # range from the region's height: forward = f_y·H/h, ρ = forward·√(1 + x_n²)
    assert b.range_m == pytest.approx(CAM.fy * CFG.height_m / 60.0 * math.sqrt(1 + xn * xn))
    assert b.range_sd_m == pytest.approx(CFG.range_sd_frac * b.range_m)
    # the centroid's σ grows with the extent: wider regions give a vaguer bearing
    assert b.elevation_sd > b.bearing_sd_deg * math.pi / 180.0 * 0.5  # taller than wide: v vaguer than u
    wide = _mask()
    wide[100:130, 180:230] = 1
    bw = find_blob(wide, 1, CAM, CFG, SPAN)
    assert bw is not None and bw.bearing_sd_deg > b.bearing_sd_deg


def test_specks_and_empty_masks_give_none() -> None:
    m = _mask()
    assert find_blob(m, 1, CAM, CFG, SPAN) is None
    rng = np.random.default_rng(3)
    for _ in range(40):  # isolated specks: each below the minimum area, however many
        y, x = rng.integers(0, m.shape[0] - 2), rng.integers(0, m.shape[1] - 2)
        m[y : y + 2, x : x + 2] = 1
    assert find_blob(m, 1, CAM, CFG, SPAN) is None


def test_disabled_and_out_of_range_regions_give_none() -> None:
    m = _mask()
    m[100:130, 200:210] = 1
    assert find_blob(m, 1, CAM, dataclasses.replace(CFG, enabled=False), SPAN) is None
    assert find_blob(m, 1, CAM, CFG, (0.4, 0.5)) is None  # the region's range (≈1.1 m) is outside the span
    tall = _mask()
    tall[0:230, 200:210] = 1  # as tall as the view: a fish closer than the estimator's range
    assert find_blob(tall, 1, CAM, CFG, SPAN) is None


def test_ties_go_to_the_first_region_in_raster_order() -> None:
    m = _mask()
    m[150:170, 50:60] = 1
    m[100:120, 250:260] = 1  # same area, earlier row: labelled first
    b = find_blob(m, 1, CAM, CFG, SPAN)
    assert b is not None and b.u_px == pytest.approx(2 * 255.0 - 0.5)
    assert find_blob(m.copy(), 1, CAM, CFG, SPAN) == b


def test_level_zero_mask_is_full_resolution() -> None:
    m = _mask(0)
    m[200:260, 300:320] = 1
    b = find_blob(m, 0, CAM, CFG, SPAN)
    assert b is not None
    assert (b.u_px, b.v_px, b.width_px, b.height_px) == (309.5, 229.5, 20.0, 60.0)


def test_the_largest_region_is_the_default_labelling_s() -> None:
    """find_blob labels with BBDT (faster on one thread); on random masks its largest region is the one
    OpenCV's default labelling finds."""
    rng = np.random.default_rng(5)
    for _ in range(30):
        m = (rng.random((CAM.height >> 1, CAM.width >> 1)) < rng.uniform(0.002, 0.2)).astype(np.uint8)
        m[100:130, 200:200 + int(rng.integers(3, 12))] = 1
        b = find_blob(m, 1, CAM, CFG, (0.0, 1e9))
        n, _, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8, ltype=cv2.CV_32S)
        i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        assert b is not None
        assert b.u_px == 2 * (float(cents[i][0]) + 0.5) - 0.5 and b.area_px == 4.0 * float(stats[i, cv2.CC_STAT_AREA])


@pytest.mark.parametrize("seed", range(4))
def test_labelling_the_bounding_box_gives_the_whole_masks_region_exactly(seed: int) -> None:
    """find_blob labels only the set pixels' bounding box (from an even row and column); wherever a patch
    of regions lies — odd offsets, the edges — its region, centroid (to the bit) and extent are the whole
    mask's, as BBDT labels it, ties in area included."""
    rng = np.random.default_rng(seed)
    cfg = dataclasses.replace(CFG, min_area_px=4.0)
    for _ in range(150):
        h, w = (int(v) for v in rng.integers(1, 50, 2))
        patch = (rng.random((h, w)) < rng.uniform(0.05, 0.6)).astype(np.uint8)
        m = _mask()
        y, x = int(rng.integers(0, m.shape[0] - h + 1)), int(rng.integers(0, m.shape[1] - w + 1))
        m[y : y + h, x : x + w] = patch
        b = find_blob(m, 1, CAM, cfg, (0.0, 1e9))
        n, _, stats, cents = cv2.connectedComponentsWithStatsWithAlgorithm(m, 8, cv2.CV_32S, cv2.CCL_BBDT)
        areas = stats[1:, cv2.CC_STAT_AREA]
        if n < 2 or areas.max() < 1:
            assert b is None
            continue
        i = 1 + int(np.argmax(areas))
        assert b is not None
        assert (
            b.u_px == 2 * (float(cents[i][0]) + 0.5) - 0.5 and b.v_px == 2 * (float(cents[i][1]) + 0.5) - 0.5
        )
        assert (b.width_px, b.height_px, b.area_px) == (
            2.0 * float(stats[i, cv2.CC_STAT_WIDTH]),
            2.0 * float(stats[i, cv2.CC_STAT_HEIGHT]),
            4.0 * float(stats[i, cv2.CC_STAT_AREA]),
        )


def test_bearing_sd_carries_the_centres_lateral_offset_at_the_regions_range() -> None:
    m = _mask()
    m[100:130, 200:210] = 1
    b = find_blob(m, 1, CAM, CFG, SPAN)
    b0 = find_blob(m, 1, CAM, dataclasses.replace(CFG, lateral_sd_m=0.0), SPAN)
    assert b is not None and b0 is not None
    xn = (b.u_px - CAM.cx) / CAM.fx
    forward = b.range_m / math.sqrt(1 + xn * xn)
    # σ_u² = σ_0² + (k·w)² + (f_x·σ_lat/forward)², through dψ/du = f_x/(f_x² + (u − c_x)²)
    sd_u = math.sqrt(CFG.sd_floor_px**2 + (CFG.sd_extent_frac * b.width_px) ** 2 + (CAM.fx * CFG.lateral_sd_m / forward) ** 2)
    assert b.bearing_sd_deg == pytest.approx(math.degrees(sd_u / (CAM.fx * (1 + xn * xn))))
    assert b.bearing_sd_deg > b0.bearing_sd_deg
    # the same region further away (shorter): the same lateral offset subtends less
    far = _mask()
    far[100:120, 200:207] = 1
    bf = find_blob(far, 1, CAM, CFG, SPAN)
    bf0 = find_blob(far, 1, CAM, dataclasses.replace(CFG, lateral_sd_m=0.0), SPAN)
    assert bf is not None and bf0 is not None
    assert bf.bearing_sd_deg**2 - bf0.bearing_sd_deg**2 < b.bearing_sd_deg**2 - b0.bearing_sd_deg**2
