"""The estimator end to end: its configuration, input checks, fish-free frames, and seeded simulator frames
against ground truth."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from hwlink.camera_model import NOMINAL_PRO_CAMERA
from hwlink.sim.render import Renderer
from hwlink.sim.world import RelativeTruth, VehicleState, place_fish, truth_from_states
from processing import config as C
from processing.config import NOMINAL_CAMERA, CameraModel, EstimatorConfig
from processing.estimator import check_image, estimate, estimate_with_trace, make_plan, stage_images
from processing.observation import STAGES

CFG = EstimatorConfig()


# --------------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------------


def test_toml_round_trip_and_hash(tmp_path: Path) -> None:
    cfg = C.RovlogConfig()
    text = C.dumps_toml(cfg)
    assert C.loads_config(text) == cfg
    path = tmp_path / "rovlog.toml"
    path.write_text(text)
    assert C.load_config(path) == cfg
    assert C.config_hash(cfg) == C.config_hash(C.load_config(path))
    other = dataclasses.replace(cfg, estimator=dataclasses.replace(CFG, threshold=C.ThresholdConfig(tau=0.3)))
    assert C.config_hash(other) != C.config_hash(cfg)
    assert C.canonical_json(cfg) == C.canonical_json(C.loads_config(text))


def test_partial_toml_takes_defaults() -> None:
    cfg = C.loads_config("[estimator.gabor]\nmin_stripe_px = 0.8\n[estimator.fish]\nrange_max_m = 3.0\n")
    assert cfg.estimator.gabor.min_stripe_px == 0.8 and cfg.estimator.fish.range_max_m == 3.0
    assert cfg.estimator.threshold == CFG.threshold and cfg.tracker == C.RovlogConfig().tracker
    assert C.loads_config("") == C.RovlogConfig()


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[estimator.gabor]\nsigma = 1.0\n", "estimator.gabor.sigma"),
        ("[estimator]\nthreshold_tau = 0.2\n", "estimator.threshold_tau"),
        ("[estimatr]\n", "estimatr"),
        ("[tracker]\nbogus = 1\n", "bogus"),
    ],
)
def test_unknown_keys_are_rejected_by_name(text: str, key: str) -> None:
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        C.loads_config(text)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('[estimator.threshold]\ntau = "high"\n', "estimator.threshold.tau"),
        ("[estimator.threshold]\ntau = -0.1\n", "estimator.threshold.tau"),
        ("[estimator.scaling]\nequalize = 1\n", "estimator.scaling.equalize"),
        ("[estimator.gabor]\nmax_rank = 2.5\n", "estimator.gabor.max_rank"),
        ("[estimator.fish]\nrange_min_m = 3.0\n", "range_min_m"),
        ("[estimator]\nfish = 3\n", "estimator.fish"),
    ],
)
def test_bad_values_are_rejected_by_name(text: str, key: str) -> None:
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        C.loads_config(text)


def test_invalid_toml_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="invalid TOML"):
        C.loads_config("[estimator\n")


def test_camera_model() -> None:
    cam = CameraModel.from_k(640, 480, [554.0, 0, 319.5, 0, 554.0, 239.5, 0, 0, 1])
    assert cam == NOMINAL_CAMERA == CameraModel.from_intrinsics(NOMINAL_PRO_CAMERA)
    with pytest.raises(ValueError):
        CameraModel(640, 480, -1.0, 554.0, 319.5, 239.5)
    with pytest.raises(ValueError):
        CameraModel(0, 480, 554.0, 554.0, 319.5, 239.5)
    with pytest.raises(ValueError):
        CameraModel.from_k(640, 480, [1.0, 2.0])


# --------------------------------------------------------------------------------------------------
# input checks and fish-free frames
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("image", "message"),
    [
        ([[0, 1]], "numpy array"),
        (np.zeros((0, 640), np.uint8), "empty"),
        (np.zeros(640, np.uint8), "shape"),
        (np.zeros((480, 640, 4), np.uint8), "channels"),
        (np.zeros((480, 640, 3, 1), np.uint8), "shape"),
        (np.zeros((480, 640), np.int16), "dtype"),
        (np.zeros((240, 320), np.uint8), "camera model"),
        (np.full((480, 640), np.nan, np.float32), "NaN"),
        (np.full((480, 640), 2.0, np.float64), r"\[0, 1\]"),
    ],
)
def test_bad_input_raises_a_clear_value_error(image: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        estimate(image, NOMINAL_CAMERA, CFG)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((480, 640, 3), np.uint8),
        np.full((480, 640, 3), 255, np.uint8),
        np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8),
        np.random.default_rng(1).normal(0.5, 0.1, (480, 640)).clip(0, 1),
    ],
    ids=["black", "white", "noise", "grey-float-noise"],
)
def test_black_white_and_noise_frames_are_not_found(image: np.ndarray) -> None:
    obs = estimate(image, NOMINAL_CAMERA, CFG)
    assert not obs.found and obs.stage in STAGES and obs.reason
    assert math.isnan(obs.range_m) and obs.tail_line is None


def test_check_image_converts_floats_and_passes_uint8() -> None:
    f = np.full((480, 640), 0.5)
    assert check_image(f, NOMINAL_CAMERA).dtype == np.uint8
    u = np.zeros((480, 640, 3), np.uint8)
    assert check_image(u, NOMINAL_CAMERA) is u


def test_plan_is_immutable_and_deterministic() -> None:
    plan = make_plan(CFG, NOMINAL_CAMERA)
    assert not plan.kernel.flags.writeable
    assert all(not c.flags.writeable and not r.flags.writeable for c, r in plan.terms)
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.config = CFG  # type: ignore[misc]
    other = make_plan(CFG, NOMINAL_CAMERA)
    np.testing.assert_array_equal(plan.kernel, other.kernel)


# --------------------------------------------------------------------------------------------------
# simulator frames
# --------------------------------------------------------------------------------------------------

BOTTOM = 6.0


def _scenes() -> list[tuple[np.ndarray, RelativeTruth | None]]:
    """30 frames with a fish (two fish; 0.6–1.9 m, bearings and heights across the view, aspects within
    ±15°, a third near the weedy bottom) and 4 fish-free frames, all seeded."""
    rng = np.random.default_rng(2024)
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=9)
    out: list[tuple[np.ndarray, RelativeTruth | None]] = []
    sizes = ((0.34, 0.088, 0.0068), (0.37, 0.093, 0.0074))
    k = 0
    while len(out) < 30:
        k += 1
        near = k % 3 == 0
        veh = VehicleState(float(k), 0.0, BOTTOM - 1.2 if near else 2.0, 0.4 * k, lights=0.5)
        length, tail, band = sizes[k % 2]
        fish = place_fish(
            veh,
            range_m=float(rng.uniform(0.6, 1.9)),
            bearing_deg=float(rng.uniform(-18, 18)),
            z_m=float(rng.uniform(-0.2, 0.2)),
            aspect_deg=float(rng.uniform(-15, 15)),
            swims_right=bool(k % 2),
            length_m=length,
            tail_len_m=tail,
            body_line_w_m=band,
            tail_phase_rad=float(rng.uniform(0, 6.28)),
        )
        truth = truth_from_states(veh, fish)
        if not truth.fish_in_view or fish.depth_m > BOTTOM - 0.5:
            continue
        out.append((renderer.render_scene(veh, fish, 1.0 + 0.05 * k, BOTTOM), truth))
    for j in range(4):
        veh = VehicleState(50.0 + j, 3.0, BOTTOM - 1.0 if j % 2 else 2.5, 1.3 * j, lights=0.6)
        out.append((renderer.render_scene(veh, None, 9.0 + 0.05 * j, BOTTOM), None))
    return out


@pytest.fixture(scope="module")
def scenes() -> list[tuple[np.ndarray, RelativeTruth | None]]:
    return _scenes()


def test_simulator_frames_within_ground_truth_tolerances(scenes: list[tuple[np.ndarray, RelativeTruth | None]]) -> None:
    plan = make_plan(CFG, NOMINAL_CAMERA)
    found = 0
    n_fish = 0
    for image, truth in scenes:
        obs = plan.estimate(image)
        if truth is None:
            assert not obs.found, obs
            continue
        n_fish += 1
        if not obs.found:
            assert obs.stage in STAGES and obs.reason
            continue
        found += 1
        assert abs(obs.bearing_deg - truth.bearing_deg) < 1.0
        assert abs(obs.range_m / truth.range_m - 1.0) < 0.25  # the fish-size prior alone spreads ±8 % (1σ)
        assert abs(obs.z_m - truth.z_m) < 0.06
        sd = np.sqrt(np.diag(obs.cov))
        assert np.all(np.isfinite(sd)) and np.all(sd > 0)
        assert abs(obs.range_m - truth.range_m) < 4.0 * sd[0]
        assert np.allclose(obs.cov, obs.cov.T)
        assert obs.centre_uv is not None and abs(obs.centre_uv[0] - truth.image_u) < 10.0
        assert obs.tail_line is not None and obs.body_line is not None
        assert obs.l_tail_px == pytest.approx(obs.tail_line.length_px, rel=1e-6)
    assert found >= 27, f"detected {found} of {n_fish}"


def test_grey_and_float_inputs_match_bgr(scenes: list[tuple[np.ndarray, RelativeTruth | None]]) -> None:
    image = scenes[0][0]
    a = estimate(image, NOMINAL_CAMERA, CFG)
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    b = estimate(grey, NOMINAL_CAMERA, CFG)
    c = estimate(grey.astype(np.float32) / 255.0, NOMINAL_CAMERA, CFG)
    assert a.found and b.found and c.found
    assert a.range_m == b.range_m == c.range_m and a.bearing_deg == b.bearing_deg
    assert estimate(image, NOMINAL_CAMERA, CFG).range_m == a.range_m  # deterministic


def test_trace_arrays_follow_their_contracts(scenes: list[tuple[np.ndarray, RelativeTruth | None]]) -> None:
    obs, tr = estimate_with_trace(scenes[1][0], NOMINAL_CAMERA, CFG)
    assert obs.range_m == estimate(scenes[1][0], NOMINAL_CAMERA, CFG).range_m
    assert tr.level == 1
    assert tr.grey.shape == (480, 640) and tr.grey.dtype == np.uint8
    assert tr.small.shape == tr.scaled.shape == tr.response.shape == tr.mask.shape == (240, 320)
    assert tr.scaled.dtype == tr.response.dtype == np.float32 and tr.mask.dtype == np.uint8
    assert 0.0 <= float(tr.scaled.min()) and float(tr.scaled.max()) <= 1.0
    assert set(np.unique(tr.mask)) <= {0, 1}
    assert tr.h_v.shape == (240,) and tr.h_h is not None and tr.h_h.shape == (320,)
    assert obs.found and tr.rows is not None and tr.cols is not None and tr.features is not None
    assert obs.row_interval is not None and obs.col_interval is not None
    assert obs.col_interval[0] <= obs.centre_uv[0] <= obs.col_interval[1]  # type: ignore[index]
    imgs = stage_images(tr)
    assert {"scaled", "response", "mask", "segmented"} <= set(imgs)
    assert all(v.dtype == np.uint8 and v.shape == (240, 320) for v in imgs.values())


def test_a_fish_touching_the_border_is_not_found() -> None:
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=9)
    veh = VehicleState(0.0, 0.0, 2.0, 0.0)
    # bearing such that the snout and the front of the body line leave the image on the right
    fish = place_fish(veh, range_m=0.8, bearing_deg=24.0, aspect_deg=0.0, swims_right=True, length_m=0.34, tail_len_m=0.088, body_line_w_m=0.0068)
    obs = estimate(renderer.render_scene(veh, fish, 1.0, BOTTOM), NOMINAL_CAMERA, CFG)
    assert not obs.found


def test_a_turned_fish_is_found_with_honest_uncertainty() -> None:
    """A fish turned 50–65° from broadside (its body line foreshortened to about half) is still measured:
    range from the tail height and the body line's width, which do not foreshorten; the covariance takes
    the aspect from the proportions, so the bearing's σ is larger than a broadside fish's."""
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=4)
    rng = np.random.default_rng(8)
    found, errs, sd_turned, sd_broad = 0, [], [], []
    for k in range(8):
        veh = VehicleState(float(k), 0.0, 2.0, 0.7 * k, lights=0.5)
        sign = 1.0 if k % 2 else -1.0
        kw = dict(range_m=float(rng.uniform(0.7, 1.3)), bearing_deg=float(rng.uniform(-8, 8)), z_m=0.0,
                  swims_right=bool(k % 3), tail_phase_rad=float(rng.uniform(0, 6.28)))  # fmt: skip
        turned = place_fish(veh, aspect_deg=sign * float(rng.uniform(50, 65)), **kw)  # type: ignore[arg-type]
        broad = place_fish(veh, aspect_deg=0.0, **kw)  # type: ignore[arg-type]
        truth = truth_from_states(veh, turned)
        obs = estimate(renderer.render_scene(veh, turned, 1.0, BOTTOM), NOMINAL_CAMERA, CFG)
        ref = estimate(renderer.render_scene(veh, broad, 1.0, BOTTOM), NOMINAL_CAMERA, CFG)
        if obs.found and ref.found:
            found += 1
            errs.append(abs(obs.range_m - truth.range_m) / truth.range_m)
            sd_turned.append(math.sqrt(obs.cov[1][1]))
            sd_broad.append(math.sqrt(ref.cov[1][1]))
    assert found >= 6
    assert max(errs) < 0.25
    assert np.median(sd_turned) > 1.5 * np.median(sd_broad)


def test_an_end_on_fish_is_located_by_the_fallback_blob() -> None:
    """Turned 75–85° from broadside, the fish shows no tail band or body line (not found), but the
    fallback still says where it is: bearing within 2.5°, elevation within 0.02, range within 45 %."""
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=5)
    rng = np.random.default_rng(11)
    located = 0
    n = 8
    for k in range(n):
        veh = VehicleState(float(k), 0.0, 2.0, 0.5 * k, lights=0.5)
        sign = 1.0 if k % 2 else -1.0
        fish = place_fish(veh, range_m=float(rng.uniform(0.9, 1.6)), bearing_deg=float(rng.uniform(-10, 10)),
                          z_m=float(rng.uniform(-0.1, 0.1)), aspect_deg=sign * float(rng.uniform(75, 85)),
                          swims_right=bool(k % 3), tail_phase_rad=float(rng.uniform(0, 6.28)))  # fmt: skip
        truth = truth_from_states(veh, fish)
        obs = estimate(renderer.render_scene(veh, fish, 1.0, BOTTOM), NOMINAL_CAMERA, CFG)
        if obs.found or obs.blob is None:
            continue
        b = obs.blob
        forward = truth.range_m * math.cos(math.radians(truth.bearing_deg))
        assert abs(b.bearing_deg - truth.bearing_deg) < 2.5
        assert abs(b.elevation - truth.z_m / forward) < 0.02
        assert abs(b.range_m - truth.range_m) < 0.45 * truth.range_m
        located += 1
    assert located >= n // 2


def test_fish_free_frames_have_no_blob_or_a_small_one() -> None:
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=6)
    veh = VehicleState(0.0, 0.0, 2.0, 0.0, lights=0.5)
    far = place_fish(veh, range_m=30.0, bearing_deg=0.0, aspect_deg=0.0, swims_right=True)  # beyond visibility
    blobs = 0
    for k in range(6):
        veh = VehicleState(float(k), 0.0, 2.0, 10.0 * k, lights=0.5)
        obs = estimate(renderer.render_scene(veh, far, 1.0, BOTTOM), NOMINAL_CAMERA, CFG)
        assert not obs.found
        blobs += obs.blob is not None
    assert blobs <= 1
