"""The visual-servo controller: step responses, saturation, loss handling, overrides, closed loop."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from processing import controller as C

CFG = C.ControllerConfig()
DT = 50_000_000  # 20 Hz


def run(targets: list[C.Target | None], cfg: C.ControllerConfig = CFG, heading: float = 90.0, depth: float = 2.0,
        **kw: object) -> list[C.ControlOutput]:  # fmt: skip
    s = C.initial_state()
    outs = []
    for k, t in enumerate(targets):
        s, o = C.step(s, C.ControlInput(t_ns=k * DT, frame_seq=k, target=t, heading_deg=heading, depth_m=depth, **kw), cfg)  # type: ignore[arg-type]
        outs.append(o)
    return outs


def tracking(r: float | None = None, b: float = 0.0, z: float = 0.0) -> C.Target:
    """A tracked fish; at the desired range unless ``r`` is given."""
    return C.Target("tracking", CFG.desired_range_m if r is None else r, b, z)


def test_fish_to_the_right_turns_right_and_far_fish_surges() -> None:
    o = run([tracking(b=10.0)] * 20)[-1]
    assert o.mode == "tracking" and o.port > o.starboard and o.yaw_cmd > 0
    o = run([tracking(r=1.5)] * 20)[-1]
    assert o.port > 0 and o.starboard > 0 and o.port == pytest.approx(o.starboard)
    o = run([tracking(r=0.6)] * 20)[-1]
    assert o.port < 0 and o.starboard < 0  # too close: back off
    o = run([tracking(z=0.2)] * 20)[-1]
    assert o.vertical > 0  # fish below: push down


def test_at_the_set_point_nothing_moves() -> None:
    o = run([tracking()] * 40)[-1]
    assert (o.port, o.starboard, o.vertical) == (0.0, 0.0, 0.0)


def test_mixing_gives_yaw_priority_when_saturating() -> None:
    port, stbd, vert = C.mix(surge=0.9, yaw=0.5, vertical=2.0, max_thrust=1.0)
    assert port - stbd == pytest.approx(1.0)  # the full yaw difference survives
    assert max(abs(port), abs(stbd)) <= 1.0 and vert == 1.0
    assert (port + stbd) / 2 == pytest.approx(0.5)  # surge gave way


def test_slew_rate_is_limited() -> None:
    outs = run([tracking(r=3.0, b=30.0)] * 10)
    max_step = CFG.slew_per_s * DT / 1e9
    for a, b in zip(outs[1:], outs[2:], strict=False):
        assert abs(b.port - a.port) <= max_step + 1e-12 and abs(b.starboard - a.starboard) <= max_step + 1e-12


def test_anti_windup_bounds_the_integral() -> None:
    outs = run([tracking(b=80.0)] * 400)  # 20 s of a large, saturating error
    s = C.initial_state()
    for k in range(400):
        s, _ = C.step(s, C.ControlInput(k * DT, k, tracking(b=80.0), 90.0, 2.0), CFG)
    assert abs(CFG.yaw.ki * s.yaw.integral) <= CFG.yaw.i_limit + 1e-12
    assert outs[-1].yaw_cmd == pytest.approx(CFG.yaw.out_limit)
    # and when the error flips, the command follows quickly instead of unwinding a huge integral
    for k in range(400, 420):
        s, o = C.step(s, C.ControlInput(k * DT, k, tracking(b=-20.0), 90.0, 2.0), CFG)
    assert o.yaw_cmd < 0


def test_derivative_acts_on_measurement_not_on_a_bearing_jump() -> None:
    g = C.PidGains(kp=0.0, ki=0.0, kd=1.0, d_filter_s=0.0, out_limit=100.0)
    s = C.PidState()
    s, u0 = C.pid_step(g, s, error=0.0, measurement=10.0, dt=0.05)
    s, u1 = C.pid_step(g, s, error=30.0, measurement=10.0, dt=0.05)  # set-point jump, vehicle still
    assert u1 == 0.0
    s, u2 = C.pid_step(g, s, error=30.0, measurement=11.0, dt=0.05)  # the vehicle turns: damping
    assert u2 < 0
    # the compass wraps: 359 → 1 is +2°, not −358°
    s = C.PidState(last_measurement=359.0)
    _, u = C.pid_step(g, s, error=0.0, measurement=1.0, dt=0.1, wrap=True)
    assert u == pytest.approx(-20.0)


def test_lost_target_decays_then_searches_then_stops() -> None:
    cfg = C.ControllerConfig(lost_decay_s=1.0, search=True, search_duration_s=2.0)
    outs = run([tracking(r=1.6, b=8.0)] * 40 + [C.Target("lost")] * 100, cfg)
    held = outs[39]
    assert held.port > 0
    decay = outs[40:60]  # the first second after the loss
    assert all(o.mode == "coasting" for o in decay)
    assert all(abs(b.port) <= abs(a.port) + 1e-12 for a, b in zip(decay, decay[1:], strict=False))
    assert outs[60].mode == "searching"  # exactly at lost_decay_s the hold is over
    search = [o for o in outs if o.mode == "searching"]
    assert len(search) == 40
    assert all(abs(o.yaw_cmd) <= cfg.search_yaw + 1e-12 and 0.0 <= o.surge_cmd <= cfg.search_surge + 1e-12 for o in search)
    limit = cfg.search_yaw + cfg.search_surge + 1e-12
    assert all(abs(o.port) <= limit and abs(o.starboard) <= limit for o in search)
    # the fish was last seen 8° to the right, beyond the desired range: turn right and go forward
    assert search[10].yaw_cmd > 0 and search[10].surge_cmd > 0 and search[10].port > search[10].starboard
    assert outs[-1].mode == "stopped" and (outs[-1].port, outs[-1].starboard, outs[-1].vertical) == (0, 0, 0)
    off = C.ControllerConfig(lost_decay_s=0.5, search=False)
    outs = run([tracking(r=1.6)] * 20 + [None] * 20, off)
    assert outs[-1].mode == "stopped" and outs[-1].port == 0.0
    assert all(o.mode != "searching" for o in outs)


def test_search_without_compass_turns_in_place_towards_the_last_side() -> None:
    cfg = C.ControllerConfig(lost_decay_s=0.5, search_duration_s=2.0)
    s = C.initial_state()
    outs = []
    for k in range(60):
        t = C.Target("tracking", 1.5, -6.0, 0.0) if k < 20 else C.Target("lost")
        heading = 40.0 if k < 20 else None
        s, o = C.step(s, C.ControlInput(t_ns=k * DT, frame_seq=k, target=t, heading_deg=heading, depth_m=2.0), cfg)
        outs.append(o)
    search = [o for o in outs if o.mode == "searching"]
    assert search and all(o.port == pytest.approx(-o.starboard) for o in search[5:])
    assert search[-1].port < 0 and search[-1].yaw_cmd == pytest.approx(-cfg.search_yaw)  # last seen on the left


def test_search_sweeps_both_sides_of_the_last_seen_direction() -> None:
    """A vehicle whose heading rate follows the yaw command: the search heading sweeps out to the side the
    fish was last seen on first, then across to the other, about the fish's last compass direction, and
    the surge stops after ``search_surge_s``."""
    cfg = C.ControllerConfig(lost_decay_s=1.0, search_duration_s=16.0, search_sweep_deg=40.0,
                             search_sweep_max_deg=40.0, search_sweep_period_s=8.0)  # fmt: skip
    s = C.initial_state()
    heading, fish_dir = 100.0, 112.0
    offsets, surges = [], []
    for k in range(20 * 20):
        t = C.Target("tracking", 1.5, fish_dir - heading, 0.0) if k < 20 else C.Target("lost")
        s, o = C.step(s, C.ControlInput(t_ns=k * DT, frame_seq=k, target=t, heading_deg=heading, depth_m=2.0), cfg)
        heading = (heading + 200.0 * 0.5 * (o.port - o.starboard) * 0.05) % 360.0  # 200°/s at full yaw
        if o.mode == "searching":
            offsets.append(C.wrap_deg(heading - fish_dir))
            surges.append(o.surge_cmd)
    assert len(offsets) == 16 * 20
    first_quarter = offsets[: 2 * 20]
    assert max(first_quarter) > 25.0 and min(first_quarter) > -5.0  # out to the right first
    assert min(offsets) < -25.0  # then across to the left
    assert max(abs(x) for x in offsets) < cfg.search_sweep_deg + 10.0  # bounded about the fish's direction
    n_surge = round(cfg.search_surge_s * 20)
    assert all(x == 0.0 for x in surges[n_surge + 1 :]) and max(surges[:n_surge]) > 0.0


def test_search_sweep_widens_to_all_round() -> None:
    cfg = C.ControllerConfig(search_duration_s=20.0, search_sweep_deg=30.0, search_sweep_max_deg=180.0, search_sweep_period_s=8.0)
    s = C.ControllerState(last_bearing_deg=5.0, last_fish_heading_deg=0.0, last_range_m=1.5)
    # at a quarter period the set-point is at +A(t): A grows from 30° to 180°; heading held at the set-point
    # gives zero yaw there, a heading short of it turns further out
    for t, amp in ((2.0, 30.0 + 150.0 * 0.1), (18.0, 30.0 + 150.0 * 0.9)):
        assert C.search_command(cfg, s, t, C.wrap_deg(amp))[1] == pytest.approx(0.0, abs=1e-9)
        assert C.search_command(cfg, s, t, C.wrap_deg(amp - 10.0))[1] > 0


def test_coasting_does_not_charge_at_a_predicted_range() -> None:
    coast = [C.Target("coasting", 1.8, 0.0, 0.0, 0.05 * (k + 1)) for k in range(10)]
    far = run([tracking(r=1.8)] * 10 + coast)
    assert far[9].surge_cmd > 0.3  # measured far: surge
    assert far[12].surge_cmd > 0.3  # a missed frame or two changes nothing
    assert all(o.mode == "coasting" and o.surge_cmd <= CFG.coast_surge_limit + 1e-12 for o in far[15:])
    near = run([C.Target("coasting", 0.5, 0.0, 0.0, 1.0)] * 10)
    assert near[-1].surge_cmd < 0  # too close: backing off is still allowed
    slow = C.ControllerConfig(coast_surge_limit=0.2)
    assert run([C.Target("coasting", 1.8, 0.0, 0.0, 1.0)] * 10, slow)[-1].surge_cmd == pytest.approx(0.2)
    # a track an end-on blob measures (coarsely) has its own limit
    blob = C.Target("coasting", 1.8, 0.0, 0.0, 1.0, blob=True)
    assert run([blob] * 10)[-1].surge_cmd <= CFG.blob_surge_limit + 1e-12
    eager = C.ControllerConfig(blob_surge_limit=0.3)
    assert run([blob] * 10, eager)[-1].surge_cmd == pytest.approx(0.3)
    assert run([C.Target("coasting", 1.8, 0.0, 0.0, 1.0)] * 10, eager)[-1].surge_cmd <= CFG.coast_surge_limit + 1e-12


def test_triangle_wave() -> None:
    assert [C.triangle(p) for p in (0.0, 0.125, 0.25, 0.5, 0.75, 1.0, 1.25)] == pytest.approx(
        [0.0, 0.5, 1.0, 0.0, -1.0, 0.0, 1.0]
    )


def test_manual_override_wins_and_stop_stops() -> None:
    outs = run([tracking(b=20.0)] * 5, manual=C.ManualCommand(0.3, 0.3, -0.2))
    assert all(o.mode == "manual" and (o.port, o.starboard, o.vertical) == (0.3, 0.3, -0.2) for o in outs)
    outs = run([tracking(r=2.0, b=20.0)] * 5, stop=True)
    assert all(o.mode == "stopped" and (o.port, o.starboard, o.vertical) == (0.0, 0.0, 0.0) for o in outs)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.none(),
            st.builds(
                C.Target,
                st.sampled_from(["tracking", "coasting", "lost", "none"]),
                st.floats(0.05, 20), st.floats(-179, 179), st.floats(-5, 5),
            ),
        ),
        max_size=60,
    ),
    st.floats(0.1, 1.0),
)
def test_thrust_never_exceeds_the_limit(targets: list[C.Target | None], max_thrust: float) -> None:
    cfg = C.ControllerConfig(max_thrust=max_thrust)
    for o in run(targets, cfg):
        assert max(abs(o.port), abs(o.starboard), abs(o.vertical)) <= max_thrust + 1e-12
        assert all(math.isfinite(v) for v in (o.port, o.starboard, o.vertical))


def test_pure_and_deterministic() -> None:
    targets = [tracking(r=1.0 + 0.01 * k, b=math.sin(k / 5) * 10, z=0.05) for k in range(50)]
    assert run(targets) == run(targets)


def test_config_round_trip_and_unknown_keys() -> None:
    d = CFG.to_dict()
    assert C.ControllerConfig.from_dict(d) == CFG
    with pytest.raises(ValueError, match="'yaw_gain'"):
        C.ControllerConfig.from_dict({"yaw_gain": 1.0})
    with pytest.raises(ValueError, match=r"controller\.yaw: unknown key 'kq'"):
        C.ControllerConfig.from_dict({"yaw": {"kq": 1.0}})


@pytest.mark.parametrize(
    ("d", "says"),
    [
        ({"max_thrust": None}, "controller.max_thrust must be a finite number, got None"),
        ({"max_thrust": "0.5"}, "controller.max_thrust must be a finite number, got '0.5'"),
        ({"max_thrust": True}, "controller.max_thrust must be a finite number, got True"),
        ({"max_thrust": float("nan")}, "controller.max_thrust must be a finite number, got nan"),
        ({"max_thrust": 10**400}, "controller.max_thrust must be a finite number"),
        ({"yaw": {"kp": []}}, r"controller.yaw.kp must be a finite number, got \[\]"),
        ({"yaw": "fast"}, "controller.yaw must be a table, got 'fast'"),
        ({"search": "false"}, "controller.search must be true or false, got 'false'"),  # (bool("false") is True)
    ],
)  # fmt: skip
def test_config_values_of_the_wrong_type_are_refused(d: dict[str, object], says: str) -> None:
    with pytest.raises(ValueError, match=says):
        C.ControllerConfig.from_dict(d)


def test_closed_loop_on_the_simulated_vehicle_with_perfect_tracking() -> None:
    """The gains hold a swimming fish centred on the simulator's dynamics (truth as the tracker)."""
    from hwlink.messages import ThrusterCommand
    from hwlink.sim.world import World, WorldConfig, relative_truth

    w = World(WorldConfig(seed=1))
    s = C.initial_state()
    bearings, ranges = [], []
    for k in range(20 * 40):
        tr = relative_truth(w).to_json_dict()
        rel = tr["relative"]
        target = C.Target("tracking", rel["range_m"], rel["bearing_deg"], rel["z_m"]) if tr["fish_in_view"] else None
        s, o = C.step(s, C.ControlInput(k * DT, k, target, w.vehicle.heading_deg, w.vehicle.depth_m), CFG)
        w.step(0.05, ThrusterCommand(o.port, o.starboard, o.vertical))
        assert tr["fish_in_view"]
        bearings.append(abs(rel["bearing_deg"]))
        ranges.append(abs(rel["range_m"] - CFG.desired_range_m))
    assert sum(b <= 5 for b in bearings) / len(bearings) >= 0.9
    assert sum(r <= 0.15 for r in ranges) / len(ranges) >= 0.8


def test_surge_derivative_meets_a_receding_fish() -> None:
    """With kd on the surge, a fish moving away (range rising) gets more surge than one held at the same
    range, and one approaching gets less: the derivative damps the range, it does not fight it."""
    cfg = dataclasses.replace(CFG, surge=dataclasses.replace(CFG.surge, kd=0.5, ki=0.0),
                              slew_per_s=100.0)  # fmt: skip
    r0 = CFG.desired_range_m + 0.2
    still = run([tracking(r=r0)] * 20, cfg)[-1].surge_cmd
    away = run([tracking(r=r0 - 0.01 * (19 - k)) for k in range(20)], cfg)[-1].surge_cmd
    towards = run([tracking(r=r0 + 0.01 * (19 - k)) for k in range(20)], cfg)[-1].surge_cmd
    assert towards < still < away
    assert away - still == pytest.approx(0.5 * 0.01 * 20, rel=0.1)  # kd × dρ/dt (0.2 m/s at 20 Hz)
