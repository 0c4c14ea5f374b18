"""Tests of the camera renderer: determinism, output format, and that the fish's features land where the
pinhole projection says, with the sizes the paper's feature-based scaling assumes (l = f·L / D)."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from hwlink.camera_model import NOMINAL_PRO_CAMERA as CAM
from hwlink.messages import ThrusterCommand
from hwlink.sim.render import RenderConfig, Renderer
from hwlink.sim.world import (
    FishState,
    VehicleState,
    World,
    WorldConfig,
    fish_feature_points,
    place_fish,
    relative_truth,
    truth_from_states,
    world_to_camera,
)

DEEP = 30.0  # a bottom far below: no seaweed, no floor
VEH = VehicleState(0.0, 0.0, 2.0, math.radians(40.0))


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(CAM, seed=5)


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64)


def line_response(img: np.ndarray) -> np.ndarray:
    """Dark, thin (< 15 px tall), horizontally elongated (averaged over 41 px) features."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    bh = cv2.morphologyEx(g, cv2.MORPH_BLACKHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (1, 15)))
    return cv2.blur(bh, (41, 1))


def _project(fish: FishState, vehicle: VehicleState = VEH) -> dict[str, np.ndarray]:
    pts = fish_feature_points(fish)
    names = list(pts)
    uv = CAM.project(world_to_camera(np.stack([pts[n] for n in names]), vehicle))
    return dict(zip(names, uv, strict=True))


def _band_thickness(g: np.ndarray, u: float, v: float, expected: float) -> float:
    """Area of the intensity dip across the band divided by its depth, averaged over 21 columns."""
    half = round(1.5 * expected) + 3
    rows = np.arange(round(v) - half, round(v) + half + 1)
    prof = g[rows][:, round(u) - 10 : round(u) + 11].mean(axis=1)
    y = rows - v
    edge = np.abs(y) >= half - 1.5
    base = np.polyval(np.polyfit(y[edge], prof[edge], 1), y)
    dip = base - prof
    return float(dip.sum() / dip.max())


def _tail_extent(g: np.ndarray, top: np.ndarray, bottom: np.ndarray) -> float:
    """Rows darker than half-way between the tail band and its surroundings, in its 3 central columns."""
    u = round((top[0] + bottom[0]) / 2.0)
    ext = bottom[1] - top[1]
    r0, r1 = round(top[1] - 0.5 * ext), round(bottom[1] + 0.5 * ext)
    prof = g[r0:r1, u - 1 : u + 2].mean(axis=1)
    k = max(2, round(0.25 * ext))
    dark = np.percentile(prof, 10)
    light = np.median(np.concatenate([prof[:k], prof[-k:]]))
    return float(np.sum(prof < (dark + light) / 2.0))


# ---- format and determinism ---------------------------------------------------------------------


def test_output_format(renderer):
    img = renderer.render_scene(VEH, place_fish(VEH, range_m=1.0), 0.0, 6.0)
    assert img.dtype == np.uint8
    assert img.shape == (CAM.height, CAM.width, 3)
    assert img.flags["C_CONTIGUOUS"]
    empty = renderer.render_scene(VEH, None, 0.0, 6.0)
    assert empty.shape == img.shape and empty.dtype == np.uint8


def test_same_seed_same_frames_byte_identical():
    def run(world_seed: int, render_seed: int) -> list[bytes]:
        w = World(WorldConfig(seed=world_seed))
        r = Renderer(CAM, seed=render_seed)
        frames = []
        for k in range(6):
            w.step(0.05, ThrusterCommand(0.3, 0.1 * k, 0.2, lights=0.5))
            frames.append(r.render(w).tobytes())
        return frames

    a, b = run(1, 2), run(1, 2)
    assert a == b
    assert run(1, 3) != a  # other render seed
    assert run(4, 2) != a  # other world seed


def test_render_world_equals_render_scene(renderer):
    w = World(WorldConfig(seed=6, camera_forward_offset_m=0.12))
    w.step(0.3, ThrusterCommand(0.2, 0.2))
    a = renderer.render(w)
    b = renderer.render_scene(w.vehicle, w.fish, w.time_s, w.config.bottom_depth_m, camera_offset_m=0.12)
    assert np.array_equal(a, b)
    c = Renderer(CAM, seed=5).render_scene(
        w.vehicle, w.fish, w.time_s, w.config.bottom_depth_m, camera_offset_m=0.12
    )
    assert np.array_equal(a, c)  # caches never change the output


def test_noise_changes_from_frame_to_frame(renderer):
    a = renderer.render_scene(VEH, None, 1.00, DEEP).astype(int)
    b = renderer.render_scene(VEH, None, 1.05, DEEP).astype(int)
    assert 0.5 < np.std(a - b) < 6.0


# ---- the fish's features ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("range_m", "bearing", "z", "band_w"),
    [(0.6, 0.0, 0.0, 0.007), (0.8, 12.0, 0.1, 0.008), (1.0, -15.0, -0.12, 0.007), (0.7, 5.0, 0.05, 0.005)],
)
def test_band_is_darkest_horizontal_feature_with_projected_thickness(renderer, range_m, bearing, z, band_w):
    fish = place_fish(
        VEH, range_m=range_m, bearing_deg=bearing, z_m=z, body_line_w_m=band_w, tail_phase_rad=1.0
    )
    truth = truth_from_states(VEH, fish)
    img = renderer.render_scene(VEH, fish, 3.0, DEEP)
    resp = line_response(img)
    v, u = np.unravel_index(int(np.argmax(resp)), resp.shape)
    uv = _project(fish)
    assert abs(v - uv["centre"][1]) <= 1.5
    lo, hi = sorted((uv["band_front"][0], uv["band_rear"][0]))
    assert lo <= u <= hi
    expected = CAM.fx * band_w / truth.forward_m
    measured = _band_thickness(_grey(img), uv["centre"][0], uv["centre"][1], expected)
    assert measured == pytest.approx(expected, rel=0.2)


@pytest.mark.parametrize(
    ("range_m", "bearing", "z", "tail"),
    [(0.5, 0.0, 0.0, 0.09), (1.0, 10.0, 0.1, 0.08), (1.5, -8.0, -0.1, 0.1), (2.0, 20.0, 0.2, 0.09)],
)
def test_tail_band_height_is_projected_tail_length(renderer, range_m, bearing, z, tail):
    fish = place_fish(VEH, range_m=range_m, bearing_deg=bearing, z_m=z, tail_len_m=tail)
    truth = truth_from_states(VEH, fish)
    img = renderer.render_scene(VEH, fish, 4.0, DEEP)
    uv = _project(fish)
    expected = CAM.fy * tail / truth.forward_m
    assert uv["tail_band_bottom"][1] - uv["tail_band_top"][1] == pytest.approx(expected, rel=1e-6)
    measured = _tail_extent(_grey(img), uv["tail_band_top"], uv["tail_band_bottom"])
    assert measured == pytest.approx(expected, rel=0.15)


def test_band_is_found_for_oblique_fish(renderer):
    fish = place_fish(VEH, range_m=1.2, bearing_deg=-10.0, z_m=0.05, aspect_deg=18.0, swims_right=False)
    img = renderer.render_scene(VEH, fish, 5.0, DEEP)
    resp = line_response(img)
    v, u = np.unravel_index(int(np.argmax(resp)), resp.shape)
    uv = _project(fish)
    lo, hi = sorted((uv["band_front"][0], uv["band_rear"][0]))
    assert lo <= u <= hi
    # the band is a straight line between its projected ends
    frac = (u - uv["band_rear"][0]) / (uv["band_front"][0] - uv["band_rear"][0])
    v_line = uv["band_rear"][1] + frac * (uv["band_front"][1] - uv["band_rear"][1])
    assert abs(v - v_line) <= 2.0


def test_contrast_falls_with_range(renderer):
    def band_contrast(range_m: float) -> float:
        img = renderer.render_scene(VEH, place_fish(VEH, range_m=range_m), 0.0, DEEP)
        return float(line_response(img).max())

    c = [band_contrast(r) for r in (0.5, 1.0, 2.0, 3.0)]
    assert c[0] > c[1] > c[2] > c[3] > 10.0


def test_lights_brighten_a_near_fish(renderer):
    fish = place_fish(VEH, range_m=0.6)
    dark = renderer.render_scene(VEH, fish, 0.0, DEEP)
    lit = renderer.render_scene(replace(VEH, lights=1.0), fish, 0.0, DEEP)
    c = _project(fish)["centre"]
    patch = (slice(round(c[1]) + 8, round(c[1]) + 20), slice(round(c[0]) - 20, round(c[0]) + 20))
    assert _grey(lit)[patch].mean() > _grey(dark)[patch].mean() + 10.0


# ---- fish-free frames and the scene -------------------------------------------------------------


@pytest.mark.parametrize(("depth", "bottom"), [(2.0, DEEP), (2.0, 6.0), (4.5, 6.0), (5.2, 6.0), (0.3, 6.0)])
def test_fish_free_frames_have_no_band_like_feature(renderer, depth, bottom):
    veh = VehicleState(1.0, 2.0, depth, math.radians(200.0), lights=0.6)
    for t in (0.0, 7.0):
        assert line_response(renderer.render_scene(veh, None, t, bottom)).max() < 10.0
    far = place_fish(VEH, range_m=2.0)
    assert line_response(renderer.render_scene(VEH, far, 0.0, DEEP)).max() > 18.0


def test_fish_out_of_view_gives_fish_free_frame(renderer):
    w = World(WorldConfig(seed=2, fish_start_bearing_deg=180.0, fish_start_range_m=1.5))
    assert not relative_truth(w).fish_in_view
    assert line_response(renderer.render(w)).max() < 10.0


def test_underexposed_low_contrast(renderer):
    g = _grey(renderer.render_scene(VEH, place_fish(VEH, range_m=1.0), 0.0, 6.0))
    p2, p50, p98 = np.percentile(g, [2, 50, 98])
    assert p98 - p2 < 90.0
    assert 60.0 < p50 < 160.0


def test_background_brighter_at_top_and_varies_slowly(renderer):
    quiet = Renderer(CAM, seed=5, config=RenderConfig(noise_sigma=0.0, snow_count=0))
    a = _grey(quiet.render_scene(VEH, None, 10.0, DEEP))
    assert a[:60].mean() > a[-60:].mean() + 5.0
    b = _grey(quiet.render_scene(VEH, None, 10.05, DEEP))
    c = _grey(quiet.render_scene(VEH, None, 20.0, DEEP))
    assert np.abs(a - b).max() < 1.5  # smooth in time
    assert np.abs(a - c).mean() > 0.5  # but it does change


def test_marine_snow_is_there_and_drifts_smoothly():
    cfg = RenderConfig(noise_sigma=0.0)
    with_snow = Renderer(CAM, seed=5, config=cfg)
    without = Renderer(CAM, seed=5, config=RenderConfig(noise_sigma=0.0, snow_count=0))
    d = _grey(with_snow.render_scene(VEH, None, 3.0, DEEP)) - _grey(
        without.render_scene(VEH, None, 3.0, DEEP)
    )
    n, _ = cv2.connectedComponents((d > 3.0).astype(np.uint8))
    assert n - 1 > 100  # hundreds of specks
    assert d.min() > -1.0  # bright, never dark
    # a small time step moves the specks a little: frames stay highly correlated
    e = _grey(with_snow.render_scene(VEH, None, 3.05, DEEP)) - _grey(
        without.render_scene(VEH, None, 3.05, DEEP)
    )
    assert np.corrcoef(d.ravel(), e.ravel())[0, 1] > 0.3


def test_seaweed_visible_near_the_bottom_only(renderer):
    def vertical_dark_features(img: np.ndarray) -> float:
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        bh = cv2.morphologyEx(g, cv2.MORPH_BLACKHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (15, 1)))
        return float(cv2.blur(bh, (1, 31))[CAM.height // 2 :].max())

    near = VehicleState(0.0, 0.0, 4.8, 0.0)  # 1.2 m above a 6 m bottom
    high = VehicleState(0.0, 0.0, 2.0, 0.0)
    assert max(vertical_dark_features(renderer.render_scene(near, None, t, 6.0)) for t in (0.0, 3.0)) > 8.0
    assert vertical_dark_features(renderer.render_scene(high, None, 0.0, DEEP)) < 5.0


def test_prepared_fish_is_rendered_at_any_range_without_building_a_template(monkeypatch):
    # the finest template takes most of a second to build: a live simulator builds them all up front
    r = Renderer(CAM, seed=5)
    fish = place_fish(VEH, range_m=1.0, bearing_deg=0.0, z_m=0.0)
    r.prepare(fish)
    import hwlink.sim.render as render_module

    def built(*_: object, **__: object) -> None:
        raise AssertionError("a template was built after prepare()")

    monkeypatch.setattr(render_module, "_body_template", built)
    monkeypatch.setattr(render_module, "_tail_template", built)
    for range_m in (0.25, 0.5, 1.0, 2.0, 4.0, 8.0):
        moved = place_fish(VEH, range_m=range_m, bearing_deg=5.0, z_m=0.0)
        assert (moved.length_m, moved.tail_len_m, moved.body_line_w_m) == (
            fish.length_m, fish.tail_len_m, fish.body_line_w_m)  # fmt: skip
        assert r.render_scene(VEH, moved, 1.0, DEEP).shape == (CAM.height, CAM.width, 3)
