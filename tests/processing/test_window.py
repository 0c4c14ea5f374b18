"""The tracking window (processing.config.WindowConfig): the estimator searched in a window around the
last detection, and the pipeline choosing that window."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hwlink.camera_model import NOMINAL_PRO_CAMERA
from hwlink.sim.render import Renderer
from hwlink.sim.world import VehicleState, place_fish, truth_from_states
from processing import pipeline, tracker
from processing.config import NOMINAL_CAMERA, EstimatorConfig, RovlogConfig, WindowConfig
from processing.estimator import check_window, estimate, estimate_with_trace
from processing.observation import Blob, Line, Observation

CFG = EstimatorConfig()
BOTTOM = 6.0


def _fish_frame(bearing_deg: float = 4.0, range_m: float = 1.1, seed: int = 9) -> tuple[np.ndarray, float, float]:
    """A rendered frame with one broadside fish; its true image position (u, v)."""
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=seed)
    veh = VehicleState(0.0, 0.0, 2.0, 0.0, lights=0.5)
    fish = place_fish(veh, range_m=range_m, bearing_deg=bearing_deg, z_m=0.05, aspect_deg=5.0, swims_right=True,
                      length_m=0.34, tail_len_m=0.088, body_line_w_m=0.0068)  # fmt: skip
    truth = truth_from_states(veh, fish)
    return renderer.render_scene(veh, fish, 1.0, BOTTOM), truth.image_u, truth.image_v


def _around(obs: Observation, margin: int) -> tuple[int, int, int, int]:
    assert obs.col_interval is not None and obs.row_interval is not None
    u0, u1 = obs.col_interval
    v0, v1 = obs.row_interval
    return max(0, u0 - margin), max(0, v0 - margin), min(640, u1 + 1 + margin), min(480, v1 + 1 + margin)


def _fields_but_window(obs: Observation) -> dict[str, object]:
    d = {f.name: getattr(obs, f.name) for f in dataclasses.fields(obs) if f.name != "window"}
    d["cov"] = obs.cov.tobytes()
    return d


def test_a_window_around_the_fish_measures_it_exactly_as_the_whole_frame() -> None:
    image, _, _ = _fish_frame()
    whole = estimate(image, NOMINAL_CAMERA, CFG)
    assert whole.found and whole.window is None
    window = _around(whole, 80)
    inside = estimate(image, NOMINAL_CAMERA, CFG, window=window)
    assert inside.found and inside.window == window
    # the scene has nothing textured outside the window: every number is the whole frame's, bit for bit
    assert _fields_but_window(inside) == _fields_but_window(whole)


@pytest.mark.parametrize("window", [(0, 0, 640, 480), None])
def test_the_whole_frame_as_a_window_is_the_unwindowed_run(window: tuple[int, int, int, int] | None) -> None:
    image, _, _ = _fish_frame(bearing_deg=-6.0)
    obs = estimate(image, NOMINAL_CAMERA, CFG, window=window)
    assert obs.found and obs.window is None
    assert _fields_but_window(obs) == _fields_but_window(estimate(image, NOMINAL_CAMERA, CFG))


@pytest.mark.parametrize("window", [(1, 3, 200, 161), (0, 0, 203, 480), (437, 100, 640, 480), (10, 0, 640, 37)])
def test_the_response_inside_a_window_is_the_whole_frames_bit_for_bit(window: tuple[int, int, int, int]) -> None:
    image, _, _ = _fish_frame()
    _, whole = estimate_with_trace(image, NOMINAL_CAMERA, CFG)
    _, win = estimate_with_trace(image, NOMINAL_CAMERA, CFG, window=window)
    u0, v0, u1, v1 = window
    x0, y0, x1, y1 = u0 // 2, v0 // 2, -(-u1 // 2), -(-v1 // 2)  # level-1 pixels the window overlaps
    assert np.array_equal(win.response[y0:y1, x0:x1], whole.response[y0:y1, x0:x1])
    outside = np.ones(win.response.shape, bool)
    outside[y0:y1, x0:x1] = False
    assert not win.response[outside].any() and not win.mask[outside].any()
    # the scaling table is still the whole frame's
    assert np.array_equal(win.scaled, whole.scaled)


@functools.lru_cache(maxsize=1)
def _whole_trace() -> tuple[np.ndarray, np.ndarray]:
    image, _, _ = _fish_frame()
    return image, estimate_with_trace(image, NOMINAL_CAMERA, CFG)[1].response


@settings(max_examples=40, deadline=None)
@given(u0=st.integers(0, 639), v0=st.integers(0, 479), w=st.integers(1, 640), h=st.integers(1, 480))
def test_any_windows_response_is_the_whole_frames_inside_and_zero_outside(u0: int, v0: int, w: int, h: int) -> None:
    image, whole = _whole_trace()
    window = (u0, v0, min(640, u0 + w), min(480, v0 + h))
    _, win = estimate_with_trace(image, NOMINAL_CAMERA, CFG, window=window)
    x0, y0, x1, y1 = window[0] // 2, window[1] // 2, -(-window[2] // 2), -(-window[3] // 2)
    inside = np.zeros(whole.shape, bool)
    inside[y0:y1, x0:x1] = True
    assert np.array_equal(win.response[inside], whole[inside])
    assert not win.response[~inside].any()


def test_a_window_away_from_the_fish_finds_nothing() -> None:
    image, u, _ = _fish_frame(bearing_deg=10.0)
    assert u > 360
    obs = estimate(image, NOMINAL_CAMERA, CFG, window=(0, 0, 200, 480))
    assert not obs.found and obs.window == (0, 0, 200, 480)


def test_a_second_fish_outside_the_window_is_left_out() -> None:
    left, _, _ = _fish_frame(bearing_deg=-14.0, seed=9)
    right, _, _ = _fish_frame(bearing_deg=14.0, seed=9)
    a = estimate(left, NOMINAL_CAMERA, CFG)
    b = estimate(right, NOMINAL_CAMERA, CFG)
    assert a.found and b.found
    # both fish in one frame: the left half from one render, the right half from the other
    both = left.copy()
    both[:, 320:] = right[:, 320:]
    for alone in (a, b):
        win = estimate(both, NOMINAL_CAMERA, CFG, window=_around(alone, 40))
        assert win.found
        assert win.bearing_deg == pytest.approx(alone.bearing_deg, abs=0.05)
        assert win.range_m == pytest.approx(alone.range_m, rel=0.01)


@pytest.mark.parametrize(
    ("window", "message"),
    [
        ((0, 0, 640), "four ints"),
        ([0, 0, 10, 10], "four ints"),
        ((0.0, 0, 10, 10), "four ints"),
        ((10, 0, 10, 10), "empty or outside"),
        ((0, 0, 641, 10), "empty or outside"),
        ((-1, 0, 10, 10), "empty or outside"),
    ],
)
def test_a_bad_window_is_a_clear_value_error(window: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check_window(window, NOMINAL_CAMERA)
    image, _, _ = _fish_frame()
    with pytest.raises(ValueError, match=message):
        estimate(image, NOMINAL_CAMERA, CFG, window=window)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------
# the pipeline's choice of window
# --------------------------------------------------------------------------------------------------


def _found(col: tuple[int, int], row: tuple[int, int]) -> Observation:
    return Observation(found=True, range_m=1.0, bearing_deg=0.0, z_m=0.0, cov=np.eye(3) * 0.01, col_interval=col,
                       row_interval=row, tail_line=Line(col[0], row[0], col[0] + 5, row[1]),
                       body_line=Line(col[0] + 10, 0.5 * (row[0] + row[1]), col[1], 0.5 * (row[0] + row[1])))  # fmt: skip


def _confirmed() -> tracker.TrackState:
    return dataclasses.replace(tracker.initial_state(), hits=3, confirmed=True)


def _tracking(**kw: object) -> tracker.TrackOutput:
    base: dict[str, object] = {"status": "tracking", "frame_seq": 0, "t_ns": 0, "time_since_update_s": 0.0}
    base.update(kw)
    return tracker.TrackOutput(**base)  # type: ignore[arg-type]


def _next(obs: Observation | None, track: tracker.TrackState | None = None, out: tracker.TrackOutput | None = None,
          cfg: WindowConfig | None = None, previous: tuple[int, int, int, int] | None = None,
          age: int = 0) -> tuple[tuple[int, int, int, int] | None, int]:  # fmt: skip
    return pipeline.next_window(obs, _confirmed() if track is None else track, _tracking() if out is None else out,
                                WindowConfig() if cfg is None else cfg, NOMINAL_CAMERA, previous, age)  # fmt: skip


def test_the_next_window_is_the_detection_grown_by_its_margin() -> None:
    obs = _found((300, 399), (200, 259))  # 100 × 60 px
    assert _next(obs) == ((200, 100, 500, 360), 0)  # the margin is the box's larger side (100 px) on every side
    assert _next(_found((300, 319), (200, 209))) == ((236, 136, 384, 274), 0)  # at least margin_min_px
    assert _next(_found((0, 99), (400, 479))) == ((0, 300, 200, 480), 0)  # clipped to the image
    # a fresh detection replaces an older window, whatever its age
    assert _next(obs, previous=(0, 0, 50, 50), age=7) == ((200, 100, 500, 360), 0)


def test_without_a_detection_the_held_tracks_window_is_kept_growing_then_dropped() -> None:
    prev = (200, 100, 500, 360)
    coasting = _tracking(status="coasting", time_since_update_s=0.05)
    miss = Observation.not_found("rows", "x")
    assert _next(miss, out=coasting, previous=prev) == ((184, 84, 516, 376), 1)  # grown by grow_px
    assert _next(None, out=coasting, previous=prev, age=3) == ((184, 84, 516, 376), 4)  # a skipped frame too
    assert _next(miss, out=coasting, previous=prev, age=9) == ((184, 84, 516, 376), 10)
    assert _next(miss, out=coasting, previous=prev, age=10) == (None, 0)  # coast_frames reached: whole frame
    # a found fish the track gated keeps the window (it is the track's fish that is being looked for)
    gated = _tracking(status="coasting", gated=True, time_since_update_s=0.05)
    assert _next(_found((0, 99), (0, 59)), out=gated, previous=prev) == ((184, 84, 516, 376), 1)
    # the track dropped, or none confirmed: the whole frame
    assert _next(miss, out=_tracking(status="lost"), previous=prev) == (None, 0)
    assert _next(miss, track=tracker.initial_state(), out=coasting, previous=prev) == (None, 0)
    assert _next(miss, out=coasting, previous=None) == (None, 0)
    # a window grown to the whole frame is no window
    assert _next(miss, out=coasting, previous=(10, 10, 630, 470)) == (None, 0)


def test_an_end_on_blob_the_track_took_recentres_the_window() -> None:
    prev = (0, 0, 200, 200)
    blob = Blob(u_px=400.0, v_px=300.0, width_px=20.0, height_px=30.0, area_px=400.0, bearing_deg=8.0,
                elevation=0.1, bearing_sd_deg=1.0, elevation_sd=0.02, range_m=1.2, range_sd_m=0.36)  # fmt: skip
    miss = Observation.not_found("features", "end-on").with_blob(blob)
    took = _tracking(status="coasting", blob_update=True, time_since_update_s=0.2)
    # the centroid ± the region's extent (380–420 × 270–330), grown by margin_min_px (64: the box is 60 tall)
    assert _next(miss, out=took, previous=prev, age=6) == ((316, 206, 484, 394), 0)
    # a blob the track did not take (gated, or no confirmed track) moves nothing
    assert _next(miss, out=_tracking(status="coasting", gated=True, time_since_update_s=0.2), previous=prev,
                 age=6) == ((0, 0, 216, 216), 7)  # fmt: skip
    assert _next(miss, track=tracker.initial_state(), out=took, previous=prev) == (None, 0)


def test_no_window_unless_a_confirmed_track_took_this_frames_detection() -> None:
    obs = _found((300, 399), (200, 259))
    assert _next(obs)[0] is not None
    assert _next(None) == (None, 0)
    assert _next(Observation.not_found("rows", "x")) == (None, 0)
    assert _next(obs, track=tracker.initial_state()) == (None, 0)
    assert _next(obs, out=_tracking(status="coasting")) == (None, 0)
    assert _next(obs, out=_tracking(gated=True)) == (None, 0)
    assert _next(obs, out=_tracking(time_since_update_s=0.05)) == (None, 0)
    assert _next(obs, cfg=WindowConfig(enabled=False)) == (None, 0)
    assert _next(obs, cfg=WindowConfig(enabled=False), previous=(0, 0, 10, 10), age=1) == (None, 0)


def test_the_pipeline_searches_a_window_after_a_confirmed_detection_and_the_whole_frame_after_a_loss() -> None:
    cfg = RovlogConfig()
    image, _, _ = _fish_frame()
    blank = np.full_like(image, 40)
    state = pipeline.initial_state(cfg)
    windows = []
    frames = [image] * 4 + [blank, image] + [blank] * 12 + [image]
    for k, frame in enumerate(frames):
        inputs = pipeline.FrameInput(1_000_000_000 + 50_000_000 * k, k, frame, 0.0, 2.0)
        state, out = pipeline.step(state, inputs, cfg, NOMINAL_CAMERA)
        assert out.observation is not None
        windows.append(out.observation.window)
    # frames 0–1 confirm the track (init_hits 2), so frame 2 is the first searched in a window; after the
    # blank frame 4 the window is kept, grown by grow_px, and frame 5 finds the fish in it
    assert windows[:2] == [None, None] and None not in windows[2:6]
    w4, w5 = windows[4], windows[5]
    assert w4 is not None and w5 is not None and w5[0] == w4[0] - 16 and w5[2] == w4[2] + 16
    # twelve blank frames: frame 6 is searched in frame 5's window, the window is kept for coast_frames (10)
    # more, then the whole frame (and the fish's return, frame 18, is found in the whole frame)
    assert None not in windows[6:17] and windows[17:] == [None, None]
    off = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, window=WindowConfig(enabled=False)))
    state = pipeline.initial_state(off)
    for k in range(4):
        state, out = pipeline.step(state, pipeline.FrameInput(50_000_000 * k, k, image, 0.0, 2.0), off, NOMINAL_CAMERA)
        assert out.observation is not None and out.observation.window is None
