"""Stage 7 — the tracker (processing.tracker): Kalman filter over the per-frame relative position."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from processing.observation import Blob, Observation
from processing.tracker import (
    TrackerConfig,
    TrackInput,
    TrackOutput,
    TrackState,
    aspect_bearing_bias_deg,
    cartesian_to_polar,
    initial_state,
    polar_to_cartesian,
    step,
)

FRAME_NS = 50_000_000  # 20 Hz
ESTIMATE_FIELDS = (
    "range_m",
    "bearing_deg",
    "z_m",
    "range_sd_m",
    "bearing_sd_deg",
    "z_sd_m",
    "forward_m",
    "right_m",
    "down_m",
    "v_forward_mps",
    "v_right_mps",
    "v_down_mps",
    "range_rate_mps",
    "bearing_rate_dps",
)


# -- helpers ------------------------------------------------------------------------------------------------


def to_polar(pos: np.ndarray) -> np.ndarray:
    f, r, d = pos
    return np.array([math.hypot(f, r), math.degrees(math.atan2(r, f)), d])


def meas_cov(range_m: float) -> np.ndarray:
    """Measurement covariance of (range, bearing, z): 8 % range, 1.5°, 2 cm — the paper's order of size."""
    return np.diag([(0.08 * range_m) ** 2, 1.5**2, 0.02**2])


def noisy_obs(pos: np.ndarray, rng: np.random.Generator) -> Observation:
    true = to_polar(pos)
    cov = meas_cov(true[0])
    m = true + rng.standard_normal(3) * np.sqrt(np.diag(cov))
    return Observation(found=True, range_m=float(m[0]), bearing_deg=float(m[1]), z_m=float(m[2]), cov=cov)


def exact_obs(range_m: float, bearing_deg: float, z_m: float, cov: np.ndarray | None = None) -> Observation:
    return Observation(
        found=True,
        range_m=range_m,
        bearing_deg=bearing_deg,
        z_m=z_m,
        cov=meas_cov(range_m) if cov is None else cov,
    )


def run(
    inputs: list[TrackInput], state: TrackState | None = None
) -> tuple[list[TrackState], list[TrackOutput]]:
    s = initial_state() if state is None else state
    states, outs = [], []
    for inp in inputs:
        s, out = step(s, inp)
        states.append(s)
        outs.append(out)
    return states, outs


def cv_truth(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant-velocity target: 1.6 m ahead, 0.4 m left, 0.15 m below, swimming at ≈0.13 m/s."""
    p0 = np.array([1.6, -0.4, 0.15])
    v = np.array([-0.1, 0.08, -0.01])
    return p0 + v * t_s, v


def steady_track(n: int = 40, config: TrackerConfig | None = None) -> tuple[TrackState, TrackOutput]:
    """A track on a fish sitting still at (1 m, 5°, 0.1 m), noise-free measurements, n frames."""
    s = initial_state(config)
    out = None
    for k in range(n):
        s, out = step(s, TrackInput(k * FRAME_NS, k, exact_obs(1.0, 5.0, 0.1)))
    assert out is not None and out.status == "tracking"
    return s, out


# -- config -------------------------------------------------------------------------------------------------


def test_config_round_trip_plain_types() -> None:
    cfg = TrackerConfig()
    d = cfg.to_dict()
    assert all(type(v) in (int, float, bool) for v in d.values())
    assert TrackerConfig.from_dict(d) == cfg
    custom = TrackerConfig.from_dict({"gate_chi2": 16, "init_hits": 3})
    assert custom.gate_chi2 == 16.0 and type(custom.gate_chi2) is float and custom.init_hits == 3
    assert TrackerConfig.from_dict(custom.to_dict()) == custom
    assert TrackerConfig.from_dict({}) == cfg


def test_config_rejects_unknown_key_naming_it() -> None:
    with pytest.raises(ValueError, match="gate_chi"):
        TrackerConfig.from_dict({"gate_chi": 9.0})


@pytest.mark.parametrize(
    "bad",
    [
        {"gate_chi2": 0.0},
        {"drop_after_s": -1.0},
        {"accel_psd_m2ps3": -0.1},
        {"init_hits": 0},
        {"init_hits": 2.0},
        {"init_velocity_sd_mps": math.nan},
        {"drop_after_s": True},
        {"min_range_sd_m": "0.01"},
        {"max_range_m": 0.01},
        {"replace_hits": 1},
        {"replace_hits": -2},
    ],
)
def test_config_rejects_invalid_values(bad: dict[str, object]) -> None:
    (key,) = bad
    with pytest.raises(ValueError, match=key):
        TrackerConfig.from_dict(bad)


# -- conversions --------------------------------------------------------------------------------------------


def numerical_jacobian(fn: Callable[[np.ndarray], np.ndarray], p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(len(p)):
        dp = np.zeros(len(p))
        dp[i] = h
        cols.append((fn(p + dp) - fn(p - dp)) / (2 * h))
    return np.stack(cols, axis=1)


def test_polar_to_cartesian_is_the_jacobian_propagation() -> None:
    p = np.array([1.3, -25.0, 0.2])

    def fwd(q: np.ndarray) -> np.ndarray:
        return polar_to_cartesian(q[0], q[1], q[2], np.eye(3))[0]

    mean, cov = polar_to_cartesian(p[0], p[1], p[2], np.diag([0.01, 4.0, 1e-3]))
    psi = math.radians(p[1])
    np.testing.assert_allclose(mean, [1.3 * math.cos(psi), 1.3 * math.sin(psi), 0.2])
    j = numerical_jacobian(fwd, p)
    np.testing.assert_allclose(cov, j @ np.diag([0.01, 4.0, 1e-3]) @ j.T, rtol=1e-6, atol=1e-12)
    # Back to polar: the mean round-trips and the covariance too (G = J⁻¹).
    x = np.concatenate([mean, [0.1, -0.2, 0.0]])
    P = np.zeros((6, 6))
    P[:3, :3] = cov
    pol = cartesian_to_polar(x, P)
    np.testing.assert_allclose([pol.range_m, pol.bearing_deg, pol.z_m], p, rtol=1e-12)
    np.testing.assert_allclose(pol.cov, np.diag([0.01, 4.0, 1e-3]), rtol=1e-9, atol=1e-12)


def test_polar_rates_match_finite_differences() -> None:
    x = np.array([0.9, 0.3, -0.1, -0.15, 0.25, 0.05])
    pol = cartesian_to_polar(x, np.eye(6))
    h = 1e-6
    ahead = to_polar(x[:3] + h * x[3:])
    behind = to_polar(x[:3] - h * x[3:])
    rates = (ahead - behind) / (2 * h)
    assert pol.range_rate_mps == pytest.approx(rates[0], rel=1e-6)
    assert pol.bearing_rate_dps == pytest.approx(rates[1], rel=1e-6)


# -- the filter on a constant-velocity target ---------------------------------------------------------------


def constant_velocity_run(config: TrackerConfig, seed: int, n: int = 240) -> dict[str, np.ndarray]:
    """12 s of a constant-velocity target at 20 Hz with seeded Gaussian polar noise; after a 3 s burn-in:
    raw and filtered polar errors, filtered sds, velocity errors and reported velocity sds, range-rate
    errors."""
    rng = np.random.default_rng(seed)
    rec: dict[str, list[np.ndarray]] = {k: [] for k in ("raw", "filt", "sd", "vel", "vel_sd", "rate")}
    s = initial_state(config)
    for k in range(n):
        t = k * FRAME_NS / 1e9
        pos, v = cv_truth(t)
        obs = noisy_obs(pos, rng)
        s, out = step(s, TrackInput(k * FRAME_NS, k, obs))
        assert out.status in ("tracking", "coasting")
        if t < 3.0:
            continue
        true = to_polar(pos)
        rec["raw"].append(np.array([obs.range_m, obs.bearing_deg, obs.z_m]) - true)
        rec["filt"].append(np.array([out.range_m, out.bearing_deg, out.z_m]) - true)
        rec["sd"].append(np.array([out.range_sd_m, out.bearing_sd_deg, out.z_sd_m]))
        rec["vel"].append(np.array([out.v_forward_mps, out.v_right_mps, out.v_down_mps]) - v)
        rec["vel_sd"].append(np.sqrt(np.diag(s.P)[3:]))
        f, r = pos[:2]
        rec["rate"].append(np.array([out.range_rate_mps - (f * v[0] + r * v[1]) / math.hypot(f, r)]))
    return {k: np.array(v) for k, v in rec.items()}


def rms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(a), axis=0))


def test_constant_velocity_target_filter_beats_raw_measurements() -> None:
    r = constant_velocity_run(TrackerConfig(), seed=20240601)
    # Every polar component is filtered to well under the raw measurement error.
    ratio = rms(r["filt"]) / rms(r["raw"])  # ≈ 0.4 / 0.55 / 0.6 for range / bearing / z across seeds
    assert np.all(ratio < 0.75), ratio
    assert ratio[0] < 0.55, ratio
    # The reported standard deviations are honest (q > 0 on a truly constant velocity makes them a
    # little conservative).
    z = np.abs(r["filt"]) / r["sd"]
    assert 0.6 <= np.mean(z <= 1.0) <= 0.95, np.mean(z <= 1.0)
    assert 0.9 <= np.mean(z <= 2.0) <= 1.0, np.mean(z <= 2.0)


def test_constant_velocity_target_velocity_converges() -> None:
    # Default tuning (manoeuvring fish): unbiased, and the error matches the filter's own velocity σ
    # (≈0.1 m/s with 8 % range noise; far below the initial 1 m/s).
    r = constant_velocity_run(TrackerConfig(), seed=5)
    assert np.all(np.abs(np.mean(r["vel"], axis=0)) < 0.03), np.mean(r["vel"], axis=0)
    assert np.all(rms(r["vel"]) < 1.3 * np.mean(r["vel_sd"], axis=0)), (
        rms(r["vel"]),
        np.mean(r["vel_sd"], axis=0),
    )
    assert np.all(rms(r["vel"]) < 0.12)
    # With little process noise (the target really is constant velocity) the velocity converges tightly.
    r = constant_velocity_run(TrackerConfig(accel_psd_m2ps3=1e-4), seed=5)
    assert np.all(rms(r["vel"][-60:]) < 0.02), rms(r["vel"][-60:])
    assert rms(r["rate"][-60:])[0] < 0.02
    assert np.all(r["vel_sd"][-1] < r["vel_sd"][0])


def test_nees_consistent_on_matched_model() -> None:
    """Truth driven by the filter's own model (white-noise acceleration of the configured spectral
    density): the position NEES averages 3 (3 dof) and the polar normalised errors are ≈ Gaussian."""
    cfg = TrackerConfig()
    rng = np.random.default_rng(7)
    dt = FRAME_NS / 1e9
    q = cfg.accel_psd_m2ps3
    qb = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    chol = np.linalg.cholesky(qb)
    nees_pos, nees_full, norm_err = [], [], []
    for _run in range(20):
        x = np.array([1.2, 0.1, 0.05, -0.1, 0.05, 0.0])
        s = initial_state(cfg)
        for k in range(120):
            if k:
                x[:3] += dt * x[3:]
                for axis in range(3):
                    w = chol @ rng.standard_normal(2)
                    x[axis] += w[0]
                    x[axis + 3] += w[1]
            s, out = step(s, TrackInput(k * FRAME_NS, k, noisy_obs(x[:3], rng)))
            if k < 40:  # burn-in from the deliberately vague initial velocity
                continue
            e = s.x - x
            nees_pos.append(float(e[:3] @ np.linalg.solve(s.P[:3, :3], e[:3])))
            nees_full.append(float(e @ np.linalg.solve(s.P, e)))
            true = to_polar(x[:3])
            est = np.array([out.range_m, out.bearing_deg, out.z_m])
            norm_err.append((est - true) / np.array([out.range_sd_m, out.bearing_sd_deg, out.z_sd_m]))
    assert 2.3 <= np.mean(nees_pos) <= 3.8, np.mean(nees_pos)
    assert 4.6 <= np.mean(nees_full) <= 7.6, np.mean(nees_full)
    a = np.abs(np.array(norm_err))
    assert 0.60 <= np.mean(a <= 1.0) <= 0.76, np.mean(a <= 1.0)
    assert 0.91 <= np.mean(a <= 2.0) <= 0.985, np.mean(a <= 2.0)


def test_first_frame_initialises_with_large_velocity_variance() -> None:
    s, out = step(initial_state(), TrackInput(123, 0, exact_obs(1.0, 0.0, 0.1)))
    assert out.status == "tracking" and s.n_tracks == 1
    assert out.range_m == pytest.approx(1.0) and out.bearing_deg == pytest.approx(0.0)
    assert out.v_forward_mps == 0.0 and out.time_since_update_s == 0.0
    np.testing.assert_allclose(np.diag(s.P)[3:], TrackerConfig().init_velocity_sd_mps ** 2)
    assert out.range_sd_m == pytest.approx(0.08, rel=1e-2)


# -- gating -------------------------------------------------------------------------------------------------


def test_gating_rejects_an_outlier_and_keeps_the_track() -> None:
    s, before = steady_track()
    k = 40
    s, out = step(s, TrackInput(k * FRAME_NS, k, exact_obs(1.9, 5.0, 0.1)))
    assert out.gated and out.status == "coasting" and out.n_gated == 1 and s.n_gated == 1
    assert out.innovation_d2 is not None and out.innovation_d2 > TrackerConfig().gate_chi2
    assert out.range_m == pytest.approx(before.range_m, abs=1e-3)  # not applied
    assert out.time_since_update_s == pytest.approx(0.05)
    s, out = step(s, TrackInput((k + 1) * FRAME_NS, k + 1, exact_obs(1.0, 5.0, 0.1)))
    assert out.status == "tracking" and not out.gated and out.n_gated == 1
    assert s.n_tracks == 1 and s.n_drops == 0
    assert out.innovation_d2 is not None and out.innovation_d2 < 1.0


def test_gate_threshold_is_configurable() -> None:
    s, _ = steady_track(config=TrackerConfig(gate_chi2=1e6))
    _, out = step(s, TrackInput(40 * FRAME_NS, 40, exact_obs(1.9, 5.0, 0.1)))
    assert not out.gated and out.status == "tracking"


def test_persistent_outliers_end_in_a_drop_and_a_new_track_there() -> None:
    cfg = TrackerConfig(drop_after_s=0.5)
    s, _ = steady_track(config=cfg)
    statuses = []
    for k in range(40, 60):
        s, out = step(s, TrackInput(k * FRAME_NS, k, exact_obs(1.9, 5.0, 0.1)))
        statuses.append(out.status)
    # 10 gated frames (0.5 s), then the track is dropped and restarts on the new position.
    assert statuses[:10] == ["coasting"] * 10 and statuses[10:] == ["tracking"] * 10
    assert s.n_gated == 10 and s.n_drops == 1 and s.n_tracks == 2
    assert out.range_m == pytest.approx(1.9, abs=1e-3)


# -- replacement --------------------------------------------------------------------------------------------

REPLACE_CFG = TrackerConfig(replace_hits=3, drop_after_s=2.0)


def test_consistent_gated_measurements_replace_the_track() -> None:
    """The fish is at 1.6 m, the track (drifted) at 1.0 m: three gated measurements that agree with one
    another replace the track well before it would be dropped."""
    s, _ = steady_track(config=REPLACE_CFG)
    outs = []
    for k in range(40, 46):
        s, out = step(s, TrackInput(k * FRAME_NS, k, exact_obs(1.6, 5.0, 0.1)))
        outs.append(out)
    assert [o.gated for o in outs[:3]] == [True, True, True]
    assert [o.replaced for o in outs] == [False, False, True, False, False, False]
    assert [o.status for o in outs] == ["coasting", "coasting"] + ["tracking"] * 4
    assert outs[2].range_m == pytest.approx(1.6, abs=1e-3) and outs[2].time_since_update_s == 0.0
    assert s.n_replaced == 1 and s.n_tracks == 1 and s.n_drops == 0 and s.confirmed
    assert s.candidate is None and not outs[3].gated  # the replacement takes the next one
    assert outs[2].to_json_dict()["replaced"] is True and outs[3].to_json_dict()["replaced"] is False


def test_without_replacement_the_track_coasts_on() -> None:
    """Off: the same measurements are gated until the coasting track's own growing variance lets one in."""
    s, _ = steady_track(config=dataclasses.replace(REPLACE_CFG, replace_hits=0))
    gated = []
    for k in range(40, 60):
        s, out = step(s, TrackInput(k * FRAME_NS, k, exact_obs(1.6, 5.0, 0.1)))
        gated.append(out.gated)
        assert not out.replaced and s.candidate is None
    assert gated[:10] == [True] * 10 and s.n_replaced == 0


def test_an_accepted_measurement_discards_the_candidate() -> None:
    s, _ = steady_track(config=REPLACE_CFG)
    for k in range(40, 60):  # an outlier, then the fish again, in turn: never two outliers in a row
        obs = exact_obs(1.6, 5.0, 0.1) if k % 2 == 0 else exact_obs(1.0, 5.0, 0.1)
        s, out = step(s, TrackInput(k * FRAME_NS, k, obs))
        assert not out.replaced
        assert (s.candidate is not None) == (k % 2 == 0)
    assert s.n_replaced == 0 and s.n_gated == 10


def test_gated_measurements_that_disagree_do_not_replace() -> None:
    s, _ = steady_track(config=REPLACE_CFG)
    for k in range(40, 50):  # weed at 1.6 m and 0.5 m in turn: each restarts the candidate
        r = 1.6 if k % 2 == 0 else 0.5
        s, out = step(s, TrackInput(k * FRAME_NS, k, exact_obs(r, 5.0 if r > 1 else -20.0, 0.1)))
        assert out.gated and not out.replaced
        assert s.candidate is not None and s.candidate.hits == 1
    assert s.n_replaced == 0


def test_a_candidate_older_than_init_max_gap_restarts() -> None:
    s, _ = steady_track(config=REPLACE_CFG)
    k = 40
    for gap in (0, 11, 22):  # 0.55 s apart: more than init_max_gap_s (0.5 s) each time
        s, out = step(s, TrackInput((k + gap) * FRAME_NS, k + gap, exact_obs(3.0, 5.0, 0.1)))
        assert out.gated
        assert not out.replaced and s.candidate is not None and s.candidate.hits == 1


def test_the_candidate_turns_with_the_vehicle() -> None:
    from processing.tracker import ego_rotate

    s, _ = steady_track(config=REPLACE_CFG)
    s, _ = step(s, TrackInput(40 * FRAME_NS, 40, exact_obs(1.6, 0.0, 0.1)))
    assert s.candidate is not None
    turned = ego_rotate(s, 10.0)
    assert turned.candidate is not None
    f, r = turned.candidate.x[0], turned.candidate.x[1]
    assert math.degrees(math.atan2(r, f)) == pytest.approx(-10.0, abs=1e-9)
    assert math.hypot(f, r) == pytest.approx(1.6)
    # the step's own rotation (TrackInput.yaw_change_deg) turns it the same way, bit for bit
    obs = exact_obs(1.6, -10.0, 0.1)
    a, out_a = step(turned, TrackInput(41 * FRAME_NS, 41, obs))
    b, out_b = step(s, TrackInput(41 * FRAME_NS, 41, obs, 10.0))
    assert a.candidate is not None and b.candidate is not None and a.candidate.hits == b.candidate.hits == 2
    assert np.array_equal(a.candidate.x, b.candidate.x) and np.array_equal(a.candidate.P, b.candidate.P)
    assert out_a == out_b


# -- coasting -----------------------------------------------------------------------------------------------


def test_coasting_predicts_forward_with_growing_variance() -> None:
    s = initial_state()
    for k in range(60):
        pos, _ = cv_truth(k * FRAME_NS / 1e9)
        s, out = step(s, TrackInput(k * FRAME_NS, k, exact_obs(*to_polar(pos))))
    last_x = np.array(s.x)
    sds = [out.range_sd_m]
    for j, k in enumerate(range(60, 90)):
        obs = Observation.not_found("gabor", "no texture") if j % 2 else None
        s, out = step(s, TrackInput(k * FRAME_NS, k, obs))
        assert out.status == "coasting" and not out.gated
        assert out.time_since_update_s == pytest.approx((j + 1) * 0.05)
        sds.append(out.range_sd_m)
        # Constant-velocity prediction: position advanced by velocity × elapsed time.
        tau = (j + 1) * 0.05
        np.testing.assert_allclose(s.x[:3], last_x[:3] + tau * last_x[3:], atol=1e-12)
        np.testing.assert_allclose(s.x[3:], last_x[3:], atol=1e-12)
    assert all(b > a for a, b in zip(sds, sds[1:], strict=False))
    assert out.v_forward_mps == pytest.approx(-0.1, abs=0.02)


def test_invalid_found_observations_are_ignored() -> None:
    s, _ = steady_track()
    bad = [
        exact_obs(1.0, 5.0, 0.1, cov=np.full((3, 3), np.nan)),
        Observation(found=True, range_m=math.nan, bearing_deg=5.0, z_m=0.1, cov=meas_cov(1.0)),
        exact_obs(0.0, 5.0, 0.1),
        exact_obs(1e13, 5.0, 0.1, cov=np.eye(3)),
        exact_obs(1.0, 5.0, 1e154, cov=np.eye(3)),
        exact_obs(1.0, 5.0, 0.1, cov=np.zeros((2, 2))),
    ]
    for j, obs in enumerate(bad):
        s, out = step(s, TrackInput((40 + j) * FRAME_NS, 40 + j, obs))
        assert out.status == "coasting" and not out.gated and out.innovation_d2 is None


def test_degenerate_covariance_is_regularised() -> None:
    s, _ = steady_track()
    not_psd = np.array([[0.01, 0.5, 0.0], [0.5, 0.01, 0.0], [0.0, 0.0, 0.0]])
    for k, cov in enumerate([np.zeros((3, 3)), not_psd], start=40):
        s, out = step(s, TrackInput(k * FRAME_NS, k, exact_obs(1.0, 5.0, 0.1, cov=cov)))
        assert out.status == "tracking"
        assert all(math.isfinite(getattr(out, f)) for f in ESTIMATE_FIELDS)
        assert np.all(np.linalg.eigvalsh(s.P) > 0)


# -- drop and re-initialisation -----------------------------------------------------------------------------


def test_track_dropped_after_configured_time_and_reinitialised() -> None:
    cfg = TrackerConfig(drop_after_s=0.5)
    s, _ = steady_track(config=cfg)  # last update at frame 39
    outs = []
    for k in range(40, 52):
        s, out = step(s, TrackInput(k * FRAME_NS, k, None))
        outs.append(out)
    # Exactly 0.5 s without an update is still coasting; more is lost.
    assert [o.status for o in outs[:10]] == ["coasting"] * 10
    assert [o.status for o in outs[10:]] == ["lost"] * 2
    lost = outs[-1]
    assert all(getattr(lost, f) is None for f in ESTIMATE_FIELDS)
    assert lost.time_since_update_s == pytest.approx(0.6)
    assert s.n_drops == 1 and s.hits == 0
    json.dumps(lost.to_json_dict(), allow_nan=False)
    # A new measurement — anywhere — starts a fresh track with a vague velocity.
    s, out = step(s, TrackInput(52 * FRAME_NS, 52, exact_obs(0.6, -30.0, -0.2)))
    assert out.status == "tracking" and not out.gated
    assert out.range_m == pytest.approx(0.6) and out.bearing_deg == pytest.approx(-30.0)
    assert out.v_forward_mps == 0.0 and out.time_since_update_s == 0.0
    assert s.n_tracks == 2 and s.hits == 1
    np.testing.assert_allclose(np.diag(s.P)[3:], cfg.init_velocity_sd_mps**2)


def test_initialisation_from_n_consistent_measurements() -> None:
    cfg = TrackerConfig(init_hits=3, init_max_gap_s=0.2)
    s = initial_state(cfg)
    seq = [
        (exact_obs(1.0, 5.0, 0.1), "none"),
        (exact_obs(1.0, 5.0, 0.1), "none"),
        (exact_obs(2.0, -40.0, 0.5), "none"),  # inconsistent: restarts the tentative filter here
        (exact_obs(2.0, -40.0, 0.5), "none"),
        (exact_obs(2.0, -40.0, 0.5), "tracking"),
    ]
    for k, (obs, want) in enumerate(seq):
        s, out = step(s, TrackInput(k * FRAME_NS, k, obs))
        assert out.status == want, k
        assert not out.gated
        if want == "none":
            assert out.range_m is None
    assert out.range_m == pytest.approx(2.0) and s.n_tracks == 1 and s.n_gated == 0
    # After a drop the status stays "lost" while the new track collects its measurements, and a
    # tentative filter left alone longer than init_max_gap_s is discarded.
    k = 5 + int(cfg.drop_after_s / 0.05) + 1
    s, out = step(s, TrackInput(k * FRAME_NS, k, None))
    assert out.status == "lost"
    s, out = step(s, TrackInput((k + 1) * FRAME_NS, k + 1, exact_obs(1.0, 0.0, 0.0)))
    assert out.status == "lost" and s.hits == 1
    s, out = step(s, TrackInput((k + 6) * FRAME_NS, k + 6, exact_obs(1.0, 0.0, 0.0)))
    assert out.status == "lost" and s.hits == 1  # the first was 0.25 s ago: discarded, restarted
    for j in (7, 8):
        s, out = step(s, TrackInput((k + j) * FRAME_NS, k + j, exact_obs(1.0, 0.0, 0.0)))
    assert out.status == "tracking" and s.n_tracks == 2 and s.n_drops == 1


# -- determinism, purity, time ------------------------------------------------------------------------------


def make_sequence(seed: int, n: int = 120) -> list[TrackInput]:
    rng = np.random.default_rng(seed)
    inputs, t = [], 0
    for k in range(n):
        t += int(rng.integers(20, 120)) * 1_000_000
        pos, _ = cv_truth(t / 1e9)
        u = rng.random()
        if u < 0.15:
            obs = None
        elif u < 0.2:
            obs = exact_obs(3.0, 40.0, 1.0)  # outlier
        else:
            obs = noisy_obs(pos, rng)
        inputs.append(TrackInput(t, k, obs))
    return inputs


def test_deterministic_and_pure() -> None:
    inputs = make_sequence(3)
    covs = [None if i.observation is None else i.observation.cov.copy() for i in inputs]
    states_a, outs_a = run(inputs)
    states_b, outs_b = run(inputs)
    assert outs_a == outs_b
    assert [o.to_json_dict() for o in outs_a] == [o.to_json_dict() for o in outs_b]
    for a, b in zip(states_a, states_b, strict=True):
        assert a.x.tobytes() == b.x.tobytes() and a.P.tobytes() == b.P.tobytes()
        assert (a.t_ns, a.status, a.hits, a.n_gated) == (b.t_ns, b.status, b.hits, b.n_gated)
    assert any(o.gated for o in outs_a) and any(o.status == "coasting" for o in outs_a)
    # Inputs never mutated.
    for inp, cov in zip(inputs, covs, strict=True):
        if cov is not None:
            assert inp.observation is not None and inp.observation.cov.tobytes() == cov.tobytes()
    # Stepping the same state twice gives the same result and leaves the state as it was.
    s = states_a[50]
    x0, p0 = s.x.tobytes(), s.P.tobytes()
    r1 = step(s, inputs[51])
    r2 = step(s, inputs[51])
    assert r1[1] == r2[1] and r1[0].x.tobytes() == r2[0].x.tobytes()
    assert s.x.tobytes() == x0 and s.P.tobytes() == p0
    assert not s.x.flags.writeable and not s.P.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.status = "none"  # type: ignore[misc]


def test_state_copies_caller_arrays() -> None:
    x = np.arange(6.0)
    s = TrackState(x=x, P=np.eye(6))
    x[0] = 99.0
    assert s.x[0] == 0.0


def test_irregular_timestamps_track_the_target() -> None:
    rng = np.random.default_rng(11)
    t = 0
    s = initial_state()
    errs = []
    for k in range(200):
        t += int(rng.integers(10, 200)) * 1_000_000 + int(rng.integers(0, 1000))  # 5–100 Hz, ns jitter
        pos, v = cv_truth(t / 1e9)
        s, out = step(s, TrackInput(t, k, noisy_obs(pos, rng)))
        assert out.status == "tracking"
        if k > 80:
            errs.append(np.array([out.v_forward_mps, out.v_right_mps, out.v_down_mps]) - v)
    assert np.all(np.abs(np.mean(errs, axis=0)) < 0.03), np.mean(errs, axis=0)
    assert np.all(rms(np.array(errs)) < 0.12), rms(np.array(errs))


def test_zero_and_backwards_dt_do_not_predict() -> None:
    s, _ = steady_track()
    t_last = s.t_ns
    assert t_last is not None
    # Same timestamp, no measurement: nothing changes.
    s1, out = step(s, TrackInput(t_last, 40, None))
    assert s1.x.tobytes() == s.x.tobytes() and s1.P.tobytes() == s.P.tobytes()
    assert out.status == "coasting" and out.time_since_update_s == 0.0
    # Backwards: no prediction, filter time does not go back.
    s2, out = step(s, TrackInput(t_last - 10 * FRAME_NS, 41, None))
    assert s2.x.tobytes() == s.x.tobytes() and s2.t_ns == t_last and out.t_ns == t_last
    # Backwards with a measurement: applied at the current time, finite.
    s3, out = step(s, TrackInput(t_last - 3 * FRAME_NS, 42, exact_obs(1.01, 5.0, 0.1)))
    assert out.status == "tracking" and s3.t_ns == t_last
    assert all(math.isfinite(getattr(out, f)) for f in ESTIMATE_FIELDS)
    # Repeated measurements at one instant shrink the variance, never NaN.
    for _ in range(5):
        s3, out = step(s3, TrackInput(t_last, 43, exact_obs(1.0, 5.0, 0.1)))
    assert out.status == "tracking" and np.all(np.isfinite(s3.P))


def test_json_dict_plain_and_nan_free() -> None:
    _, out = step(initial_state(), TrackInput(0, 0, None))
    d = out.to_json_dict()
    assert d["status"] == "none" and d["range_m"] is None and d["time_since_update_s"] is None
    s, out = steady_track()
    d = out.to_json_dict()
    assert set(d) == {f.name for f in dataclasses.fields(TrackOutput)}
    assert all(v is None or type(v) in (str, int, float, bool) for v in d.values())
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    # A NaN sneaking into an output becomes None in JSON.
    assert dataclasses.replace(out, range_m=math.nan).to_json_dict()["range_m"] is None


# -- property: random sequences -----------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
observation_st = st.one_of(
    st.none(),
    st.builds(lambda: Observation.not_found("rows", "none")),
    st.builds(
        lambda r, b, z, sd, rho: Observation(
            found=True,
            range_m=r,
            bearing_deg=b,
            z_m=z,
            cov=np.array(
                [
                    [sd[0] ** 2, rho * sd[0] * sd[1], 0.0],
                    [rho * sd[0] * sd[1], sd[1] ** 2, 0.0],
                    [0.0, 0.0, sd[2] ** 2],
                ]
            ),
        ),
        st.floats(0.05, 20.0),
        st.floats(-179.0, 179.0),
        st.floats(-5.0, 5.0),
        st.tuples(st.floats(0.0, 3.0), st.floats(0.0, 30.0), st.floats(0.0, 1.0)),
        st.floats(-1.0, 1.0),
    ),
    st.builds(
        lambda r, b, z: Observation(found=True, range_m=r, bearing_deg=b, z_m=z, cov=np.eye(3)),
        st.one_of(finite, st.just(math.nan)),
        st.one_of(finite, st.just(math.inf)),
        finite,
    ),
)
frames_st = st.lists(
    st.tuples(st.integers(-200_000_000, 3_000_000_000), observation_st), min_size=1, max_size=40
)
config_st = st.builds(
    TrackerConfig,
    init_hits=st.integers(1, 3),
    drop_after_s=st.floats(0.05, 5.0),
    gate_chi2=st.floats(0.5, 50.0),
    accel_psd_m2ps3=st.floats(0.0, 10.0),
    replace_hits=st.sampled_from([0, 2, 3]),
)


@settings(max_examples=120, deadline=None)
@given(config=config_st, frames=frames_st, t0=st.integers(-(10**12), 10**12))
def test_random_sequences_never_nan_never_raise(
    config: TrackerConfig, frames: list[tuple[int, Observation | None]], t0: int
) -> None:
    s = initial_state(config)
    t = t0
    for k, (dt_ns, obs) in enumerate(frames):
        t += dt_ns
        yaw = 7.0 * math.sin(k)  # the vehicle turning as it follows
        s, out = step(s, TrackInput(t, k, obs, yaw))
        assert out.status in ("tracking", "coasting", "lost", "none")
        assert out.frame_seq == k
        assert s.candidate is None or (s.confirmed and np.all(np.isfinite(s.candidate.x)))
        assert not out.replaced or out.status == "tracking"
        values = [getattr(out, f) for f in ESTIMATE_FIELDS]
        if out.status in ("tracking", "coasting"):
            assert all(isinstance(v, float) and math.isfinite(v) for v in values), out
            assert out.range_sd_m is not None and out.range_sd_m > 0.0
        else:
            assert all(v is None for v in values)
        assert np.all(np.isfinite(s.x)) and np.all(np.isfinite(s.P))
        assert out.time_since_update_s is None or out.time_since_update_s >= 0.0
        json.dumps(out.to_json_dict(), allow_nan=False)


def test_ego_rotation_takes_out_the_vehicles_own_turn() -> None:
    """A fish dead ahead, the vehicle turns right by 10°: the fish is now 10° to the left, same range."""
    from processing.observation import Observation
    from processing.tracker import ego_rotate

    cov = np.diag([0.01, 0.25, 0.0004])
    obs = Observation(found=True, range_m=1.0, bearing_deg=0.0, z_m=0.0, cov=cov)
    state, _ = step(initial_state(), TrackInput(0, 0, obs))
    turned = ego_rotate(state, 10.0)
    f, r = turned.x[0], turned.x[1]
    assert math.hypot(f, r) == pytest.approx(math.hypot(state.x[0], state.x[1]))
    assert math.degrees(math.atan2(r, f)) == pytest.approx(-10.0, abs=1e-9)
    assert np.allclose(turned.P, turned.P.T) and np.trace(turned.P) == pytest.approx(np.trace(state.P))
    assert ego_rotate(initial_state(), 10.0) is not None and ego_rotate(state, 0.0) is state


# -- the Gauss–Markov velocity variant -----------------------------------------------------------------------


def test_gauss_markov_model_tends_to_constant_velocity_for_long_tau() -> None:
    from processing.tracker import _process_noise, _transition

    dt, q = 0.05, 0.05
    np.testing.assert_allclose(_transition(dt, 1e6), _transition(dt), rtol=0, atol=1e-7)
    np.testing.assert_allclose(_process_noise(dt, q, 1e5), _process_noise(dt, q), rtol=1e-4, atol=1e-12)
    # stationary velocity variance q·τ/2 after many steps of the velocity block alone
    tau = 3.0
    F, Q = _transition(dt, tau)[3:, 3:], _process_noise(dt, q, tau)[3:, 3:]
    P = np.zeros((3, 3))
    for _ in range(4000):
        P = F @ P @ F.T + Q
    np.testing.assert_allclose(np.diag(P), q * tau / 2.0, rtol=1e-6)
    # Q is a covariance: symmetric, positive definite
    Qf = _process_noise(dt, q, tau)
    assert np.allclose(Qf, Qf.T) and np.all(np.linalg.eigvalsh(Qf) > 0)


def test_gauss_markov_coasting_prediction_relaxes() -> None:
    """A track moving sideways at 0.3 m/s then lost: the constant-velocity model extrapolates the full
    speed for the whole coast; the Gauss–Markov model's predicted displacement levels off at v·τ."""
    out = {}
    for tau in (0.0, 1.0):
        cfg = TrackerConfig(velocity_tau_s=tau, drop_after_s=10.0)
        s = initial_state(cfg)
        for k in range(100):
            t = k * FRAME_NS / 1e9
            obs = Observation(found=True, range_m=math.hypot(1.0, 0.3 * t), bearing_deg=math.degrees(math.atan2(0.3 * t, 1.0)),
                              z_m=0.0, cov=np.diag([1e-4, 0.01, 1e-6]))  # fmt: skip
            s, o = step(s, TrackInput(k * FRAME_NS, k, obs))
        r0 = o.right_m
        for k in range(100, 160):  # 3 s without measurements
            s, o = step(s, TrackInput(k * FRAME_NS, k, None))
        assert o.status == "coasting"
        out[tau] = o.right_m - r0
    assert out[0.0] == pytest.approx(0.9, abs=0.05)  # 3 s × 0.3 m/s
    assert out[1.0] == pytest.approx(0.3 * 1.0 * (1 - math.exp(-3.0)), abs=0.05)  # v·τ(1 − e^(−3))


# -- the fish-size systematic error ----------------------------------------------------------------------------


def _biased_runs(scale_sd_cfg: float, runs: int = 200, frames: int = 40, seed: int = 11) -> np.ndarray:
    """A still fish whose every range (and Z) measurement carries the same size error (1 + b),
    b ~ N(0, 0.075²), plus 3 % frame-to-frame noise; the observation's covariance says so (as eq. 14
    does). Returns the final |range error| / reported range sd of each run."""
    rng = np.random.default_rng(seed)
    rho0, psi0, z0, s_fish, s_white = 1.5, 5.0, 0.1, 0.075, 0.03
    cfg = TrackerConfig(range_scale_sd=scale_sd_cfg, accel_psd_m2ps3=1e-4)
    out = []
    for _ in range(runs):
        b = rng.normal(0.0, s_fish)
        st = initial_state(cfg)
        for k in range(frames):
            w = rng.normal(0.0, s_white)
            rho, z = rho0 * (1 + b) * (1 + w), z0 * (1 + b) * (1 + w)
            g = np.array([rho, 0.0, z])
            cov = (s_fish**2 + s_white**2) * np.outer(g, g) + np.diag([1e-8, 0.1**2, 1e-8])
            obs = Observation(found=True, range_m=rho, bearing_deg=psi0 + rng.normal(0.0, 0.1), z_m=z, cov=cov)
            st, o = step(st, TrackInput(k * FRAME_NS, k, obs))
        assert o.status == "tracking" and o.range_sd_m is not None and o.range_m is not None
        out.append(abs(o.range_m - rho0) / o.range_sd_m)
    return np.array(out)


def test_fish_size_error_is_not_averaged_away() -> None:
    # without the model, 40 frames of averaging shrink the reported sd far below the size error
    assert np.mean(_biased_runs(0.0) <= 1.0) < 0.45
    # with it, the reported sd levels off at s·ρ and is calibrated
    z = _biased_runs(0.075)
    assert 0.6 <= np.mean(z <= 1.0) <= 0.76, np.mean(z <= 1.0)
    assert 0.92 <= np.mean(z <= 2.0) <= 0.98, np.mean(z <= 2.0)


def test_fish_size_term_leaves_bearing_alone() -> None:
    base, scaled = initial_state(TrackerConfig()), initial_state(TrackerConfig(range_scale_sd=0.075))
    cov = np.diag([0.1**2, 0.2**2, 0.01**2])
    for k in range(20):
        obs = Observation(found=True, range_m=1.2, bearing_deg=-3.0, z_m=0.05, cov=cov)
        base, ob = step(base, TrackInput(k * FRAME_NS, k, obs))
        scaled, os_ = step(scaled, TrackInput(k * FRAME_NS, k, obs))
    assert os_.bearing_sd_deg == pytest.approx(ob.bearing_sd_deg, rel=0.05)
    assert os_.range_sd_m > ob.range_sd_m and os_.range_sd_m >= 0.075 * 1.2 - 1e-9


def test_measurement_sd_floor() -> None:
    """With the floor the track never reports a σ below its latest measurement's; without it, averaging
    many equal measurements shrinks it well below."""
    cov = np.diag([0.05**2, 0.3**2, 0.01**2])
    obs = Observation(found=True, range_m=1.2, bearing_deg=4.0, z_m=0.05, cov=cov)
    outs = {}
    for floor in (False, True):
        s = initial_state(TrackerConfig(measurement_sd_floor=floor, accel_psd_m2ps3=1e-4))
        for k in range(40):
            s, o = step(s, TrackInput(k * FRAME_NS, k, obs))
        s, coast = step(s, TrackInput(40 * FRAME_NS, 40, None))
        outs[floor] = (o, coast)
    o, coast = outs[False]
    assert o.range_sd_m < 0.6 * 0.05 and o.bearing_sd_deg < 0.6 * 0.3
    o, coast = outs[True]
    assert o.range_sd_m == pytest.approx(0.05) and o.bearing_sd_deg == pytest.approx(0.3)
    assert o.z_sd_m < 0.6 * 0.01  # Z is not floored: its frame-to-frame noise does average away
    assert coast.status == "coasting" and coast.bearing_sd_deg >= 0.3
    with pytest.raises(ValueError, match="measurement_sd_floor"):
        TrackerConfig(measurement_sd_floor=1)  # type: ignore[arg-type]


def test_aspect_bearing_bias_is_the_perspective_offset_of_a_turned_line() -> None:
    """The image midpoint of a line L long, turned α off broadside at range ρ, is off the image of its
    3-D midpoint by L²·sin 2α / (8ρ²) rad (pinhole projection of the two ends, to second order)."""
    f, big_l, rho = 554.0, 0.21, 0.8
    for alpha in (10.0, 30.0, 45.0, 60.0):
        a = math.radians(alpha)
        half = big_l / 2.0
        ends = [(s * half * math.cos(a), rho + s * half * math.sin(a)) for s in (-1.0, 1.0)]
        u_mid = sum(f * x / z for x, z in ends) / 2.0  # the 3-D midpoint images at u = 0
        expected = aspect_bearing_bias_deg(big_l, alpha, rho)
        assert math.degrees(abs(u_mid) / f) == pytest.approx(expected, rel=0.02)
    assert aspect_bearing_bias_deg(big_l, 0.0, rho) == 0.0
    assert aspect_bearing_bias_deg(big_l, 45.0, rho) > aspect_bearing_bias_deg(big_l, 30.0, rho)
    assert aspect_bearing_bias_deg(big_l, 45.0, 2 * rho) == pytest.approx(aspect_bearing_bias_deg(big_l, 45.0, rho) / 4)


def test_aspect_bias_is_reported_and_not_averaged_away() -> None:
    cov = np.diag([0.05**2, 0.3**2, 0.01**2])
    obs = Observation(found=True, range_m=0.9, bearing_deg=2.0, z_m=0.0, cov=cov)
    outs = {}
    for alpha in (0.0, 22.0):
        s = initial_state(TrackerConfig(aspect_bias_deg=alpha, accel_psd_m2ps3=1e-4))
        for k in range(60):
            s, o = step(s, TrackInput(k * FRAME_NS, k, obs))
        outs[alpha] = o
    b = aspect_bearing_bias_deg(0.21, 22.0, outs[22.0].range_m)
    assert outs[0.0].bearing_sd_deg < 0.5 * 0.3  # the filter averages the frames' noise
    assert outs[22.0].bearing_sd_deg == pytest.approx(math.hypot(outs[0.0].bearing_sd_deg, b), rel=1e-6)
    assert outs[22.0].range_sd_m == outs[0.0].range_sd_m and outs[22.0].z_sd_m == outs[0.0].z_sd_m
    assert outs[22.0].bearing_deg == outs[0.0].bearing_deg  # reported, not fed back into the filter
    with pytest.raises(ValueError, match="aspect_bias_deg"):
        TrackerConfig(aspect_bias_deg=-1.0)


# -- end-on blobs -------------------------------------------------------------------------------------------

BLOB_CFG = TrackerConfig(blob_updates=True, blob_hold_s=3.0)


def blob_obs(pos: np.ndarray, bearing_sd: float = 1.0, elev_sd: float = 0.01, range_frac: float = 0.3) -> Observation:
    """A not-found frame whose fallback blob sees the fish at ``pos`` (f, r, d) exactly."""
    f, r, d = (float(a) for a in pos)
    rho = math.hypot(f, r)
    blob = Blob(u_px=0.0, v_px=0.0, width_px=10.0, height_px=30.0, area_px=200.0,
                bearing_deg=math.degrees(math.atan2(r, f)), elevation=d / f, bearing_sd_deg=bearing_sd,
                elevation_sd=elev_sd, range_m=rho, range_sd_m=range_frac * rho)  # fmt: skip
    return Observation.not_found("columns", "no body plateau").with_blob(blob)


def test_blobs_keep_a_coasting_track_on_a_fish_crossing_the_view() -> None:
    """Measured for 2 s, then end-on for 2 s while it swims right at 0.3 m/s: with blobs the track follows it
    (still ``coasting``: the range is not measured by the paper's features), without it drifts off."""
    p0, v = np.array([1.2, 0.0, 0.05]), np.array([0.0, 0.3, 0.0])
    results = {}
    for use in (True, False):
        cfg = dataclasses.replace(BLOB_CFG, blob_updates=use)
        s = initial_state(cfg)
        out = None
        for k in range(80):
            t = k * FRAME_NS / 1e9
            pos = p0 + (v * (t - 2.0) if k >= 40 else 0.0)
            obs = exact_obs(*to_polar(pos)) if k < 40 else blob_obs(pos)
            s, out = step(s, TrackInput(k * FRAME_NS, k, obs))
            if k >= 40:
                assert out.status == "coasting"
                assert out.blob_update is use
        assert out is not None and out.bearing_deg is not None
        results[use] = abs(out.bearing_deg - to_polar(p0 + v * 39 * FRAME_NS / 1e9)[1])
        if use:
            assert out.time_since_update_s == pytest.approx(40 * FRAME_NS / 1e9)  # from the last full measurement
            assert s.last_blob_ns == 79 * FRAME_NS
    assert results[True] < 1.0 < results[False]


def test_a_blob_never_starts_a_track() -> None:
    s = initial_state(BLOB_CFG)
    for k in range(10):
        s, out = step(s, TrackInput(k * FRAME_NS, k, blob_obs(np.array([1.0, 0.1, 0.0]))))
        assert out.status == "none" and not out.blob_update and out.range_m is None
    assert s.hits == 0


def test_a_blob_far_from_the_track_is_gated() -> None:
    s, _ = steady_track(config=BLOB_CFG)  # the fish at (1 m, 5°, 0.1 m)
    far = np.array([1.0 * math.cos(math.radians(-25.0)), 1.0 * math.sin(math.radians(-25.0)), 0.1])
    s2, out = step(s, TrackInput(40 * FRAME_NS, 40, blob_obs(far, bearing_sd=0.5)))
    assert out.gated and not out.blob_update and out.innovation_d2 is not None
    assert out.innovation_d2 > BLOB_CFG.blob_gate_chi2
    assert s2.n_gated == s.n_gated + 1
    assert out.bearing_deg == pytest.approx(5.0, abs=0.5)


def test_blobs_hold_a_track_for_blob_hold_s_after_the_last_measurement() -> None:
    s, _ = steady_track(config=BLOB_CFG)  # last full measurement at frame 39
    pos = np.array([1.0 * math.cos(math.radians(5.0)), 1.0 * math.sin(math.radians(5.0)), 0.1])
    statuses = []
    for k in range(40, 40 + 70):
        s, out = step(s, TrackInput(k * FRAME_NS, k, blob_obs(pos)))
        statuses.append(out.status)
    # drop_after_s (2 s) alone would have dropped it at frame 80; blobs hold it to 3 s (frame 99)
    assert statuses[: 99 - 40] == ["coasting"] * (99 - 40)
    assert statuses[100 - 40] == "lost" and s.n_drops == 1
    # and once the blobs stop, drop_after_s counts from the last one
    s, _ = steady_track(config=BLOB_CFG)
    for k in range(40, 60):
        s, out = step(s, TrackInput(k * FRAME_NS, k, blob_obs(pos)))
    for k in range(60, 100):
        s, out = step(s, TrackInput(k * FRAME_NS, k, None))
    assert out.status == "coasting"  # 3 s after the last full measurement, 2 s after the last blob: held
    assert s.last_blob_ns == 59 * FRAME_NS
    s, out = step(s, TrackInput(100 * FRAME_NS, 100, None))
    assert out.status == "lost"


def test_blob_update_is_in_the_json_and_pure() -> None:
    s, _ = steady_track(config=BLOB_CFG)
    pos = np.array([1.0, 0.12, 0.1])
    inp = TrackInput(40 * FRAME_NS, 40, blob_obs(pos))
    s1, out1 = step(s, inp)
    s2, out2 = step(s, inp)
    assert out1 == out2 and np.array_equal(s1.P, s2.P)
    d = out1.to_json_dict()
    assert d["blob_update"] is True
    json.dumps(d, allow_nan=False)


# --------------------------------------------------------------------------------------------------------
# The compiled Kalman equations are filterpy's
# --------------------------------------------------------------------------------------------------------


def _random_spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    # to rounding: the kernels sum in index order, numpy's BLAS in its own blocks
    return bool(np.allclose(a, b, rtol=1e-12, atol=1e-12 * float(np.abs(b).max())))


@pytest.mark.parametrize("seed", range(20))
def test_predict_and_update_are_filterpys(seed: int) -> None:
    """x⁻ = Fx, P⁻ = FPFᵀ + Q and the Joseph-form update with K = PHᵀS⁻¹ are filterpy's ``predict`` and
    ``update`` to rounding (then symmetrised), for the position measurement (H = [I 0]) and for an
    end-on blob's linearised one (a full 3×6 H, the innovation given)."""
    from filterpy.kalman import predict as fp_predict
    from filterpy.kalman import update as fp_update

    from processing import tracker as tr

    rng = np.random.default_rng(seed)
    x, P = rng.normal(size=6), _random_spd(rng, 6)
    dt = float(rng.uniform(0.01, 0.5))
    F, Q = tr._transition(dt, 2.0), tr._process_noise(dt, 0.5, 2.0)
    pred = tr._predict(x, P, F, Q)
    assert pred is not None
    x_ours, P_ours = pred
    x_fp, P_fp = fp_predict(x, P, F, Q)
    assert _close(x_ours, x_fp) and _close(P_ours, 0.5 * (P_fp + P_fp.T))
    assert np.array_equal(P_ours, P_ours.T) and not P_ours.flags.writeable
    z, R = rng.normal(size=3), _random_spd(rng, 3)
    d2, outcome, upd = tr._position_update(x_ours, P_ours, z, R, math.inf)
    assert outcome == tr._UPDATED and upd is not None
    y, S = z - x_ours[:3], P_ours[:3, :3] + R
    assert d2 == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-12)
    x_fp, P_fp = fp_update(x_ours.copy(), P_ours.copy(), z, R, H=tr._H)
    assert _close(upd[0], x_fp) and _close(upd[1], 0.5 * (P_fp + P_fp.T))
    H = rng.normal(size=(3, 6))
    innovation = rng.normal(size=3)
    d2, outcome, upd = tr._update(x_ours, P_ours, H, innovation, R, math.inf)
    assert outcome == tr._UPDATED and upd is not None
    x_fp, P_fp = fp_update(x_ours.copy(), P_ours.copy(), innovation + H @ x_ours, R, H=H)
    assert _close(upd[0], x_fp) and _close(upd[1], 0.5 * (P_fp + P_fp.T))


def test_the_update_gates_and_refuses_a_singular_innovation_covariance() -> None:
    from processing import tracker as tr

    x, P, R = np.zeros(6), np.eye(6), np.eye(3)
    z = np.array([3.0, 0.0, 0.0])  # y = (3, 0, 0), S = 2I: d² = 4.5
    d2, outcome, upd = tr._position_update(x, P, z, R, 4.0)
    assert (d2, outcome, upd) == (4.5, tr._OVER_GATE, None)
    d2, outcome, upd = tr._position_update(x, P, z, R, 4.5)
    assert d2 == 4.5 and outcome == tr._UPDATED and upd is not None
    d2, outcome, upd = tr._position_update(x, np.zeros((6, 6)), z, np.zeros((3, 3)), 10.0)  # S = 0
    assert (d2, outcome, upd) == (math.inf, tr._SINGULAR, None)
    rank2 = np.diag([1.0, 1.0, 0.0])  # S = diag(1, 1, 0): singular however it is pivoted
    assert tr._position_update(x, np.zeros((6, 6)), z, rank2, 10.0)[1] == tr._SINGULAR
    # a covariance near the largest float: the update passes the gate (d² = 0) but ½(P + Pᵀ) overflows,
    # and so does the prediction's: neither is applied
    huge = np.eye(6) * 1.7e308
    d2, outcome, upd = tr._position_update(x, huge, np.zeros(3), R, 10.0)
    assert (d2, outcome, upd) == (0.0, tr._OVERFLOW, None)
    assert tr._predict(x, huge, tr._transition(0.05, 2.0), tr._process_noise(0.05, 0.5, 2.0)) is None


@pytest.mark.parametrize("seed", range(10))
def test_the_inverse_is_numpys(seed: int) -> None:
    from processing import tracker as tr

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3)) * 10.0 ** float(rng.uniform(-6, 6))
    inv, ok = tr._k_inverse(a)
    assert ok and np.allclose(inv, np.linalg.inv(a), rtol=1e-9, atol=0)
    inv, ok = tr._k_inverse(np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]))  # row 2 = 2 · row 1
    assert not ok


@pytest.mark.parametrize("dt", [0.05, 0.1, 0.37])
def test_constant_velocity_process_noise_is_filterpys(dt: float) -> None:
    from filterpy.common import Q_continuous_white_noise

    from processing.tracker import _process_noise

    q = _process_noise(dt, 0.3, 0.0)
    expected = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=0.3, block_size=3, order_by_dim=False)
    assert np.array_equal(q, expected)


def test_importing_the_pipeline_does_not_import_filterpy() -> None:
    # filterpy's package import pulls in scipy.stats (about a second); only the tau = 0 model needs it
    # (numba, for the compiled kernels, imports scipy's top-level package alone: 16 ms)
    import subprocess
    import sys

    code = "import sys, replay.engine; print('filterpy' in sys.modules, 'scipy.stats' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
