"""Tests of the simulated world: determinism, dynamics, the fish's wander, truth conventions, sensors."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hwlink.messages import STOP, ThrusterCommand
from hwlink.sim.world import (
    G_M_S2,
    RHO_FRESH_KG_M3,
    CurrentParams,
    FishParams,
    FishState,
    VehicleState,
    World,
    WorldConfig,
    place_fish,
    relative_truth,
    sensors,
    truth_from_states,
)

STILL = CurrentParams(speed_mps=0.0, speed_std_mps=0.0)


def _commands(seed: int, n: int) -> list[tuple[float, ThrusterCommand]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p, s, v, lights = rng.uniform(-1.2, 1.2, size=4)
        out.append((float(rng.choice([0.05, 0.033, 0.1])), ThrusterCommand(p, s, v, abs(lights))))
    return out


def _run(world: World, commands: list[tuple[float, ThrusterCommand]]) -> list[tuple[VehicleState, FishState]]:
    states = []
    for dt, cmd in commands:
        world.step(dt, cmd)
        states.append((world.vehicle, world.fish))
    return states


# ---- determinism --------------------------------------------------------------------------------


def test_same_seed_same_inputs_identical_states():
    cmds = _commands(7, 200)
    a = _run(World(WorldConfig(seed=11)), cmds)
    b = _run(World(WorldConfig(seed=11)), cmds)
    assert a == b


def test_different_seed_differs():
    cmds = _commands(7, 50)
    a = _run(World(WorldConfig(seed=11)), cmds)
    b = _run(World(WorldConfig(seed=12)), cmds)
    assert a[-1] != b[-1]
    assert World(WorldConfig(seed=11)).fish.length_m != World(WorldConfig(seed=12)).fish.length_m


def test_fish_path_does_not_depend_on_commands():
    cmds = _commands(3, 100)
    a = _run(World(WorldConfig(seed=5)), cmds)
    b = _run(World(WorldConfig(seed=5)), [(dt, STOP) for dt, _ in cmds])
    assert [f for _, f in a] == [f for _, f in b]


def test_one_long_step_equals_many_substeps():
    a, b = World(WorldConfig(seed=2)), World(WorldConfig(seed=2))
    cmd = ThrusterCommand(0.7, 0.2, -0.3)
    a.step(0.1, cmd)
    for _ in range(10):
        b.step(0.01, cmd)
    assert a.vehicle == b.vehicle
    assert a.fish == b.fish
    assert a.time_s == pytest.approx(b.time_s)


def test_dt_validation_and_zero_step():
    w = World(WorldConfig(seed=1))
    before = (w.vehicle, w.fish, w.time_s)
    w.step(0.0, ThrusterCommand(1, 1, 1))
    assert (w.vehicle, w.fish, w.time_s) == before
    for bad in (-0.01, math.nan, math.inf):
        with pytest.raises(ValueError):
            w.step(bad, STOP)
    with pytest.raises(ValueError):
        WorldConfig(seed=-1)


# ---- vehicle dynamics ---------------------------------------------------------------------------


def _still_world(**kw: object) -> World:
    return World(WorldConfig(seed=3, current=STILL, vehicle_start_heading_deg=30.0, **kw))  # type: ignore[arg-type]


def test_full_forward_approaches_max_surge():
    w = _still_world()
    speeds = []
    for _ in range(400):  # 20 s
        w.step(0.05, ThrusterCommand(1.0, 1.0))
        speeds.append(w.vehicle.u_mps)
    assert speeds[-1] == pytest.approx(w.config.vehicle.max_surge_mps, rel=0.01)
    assert all(b >= a - 1e-12 for a, b in zip(speeds, speeds[1:], strict=False))
    assert speeds[20] < 0.9  # it takes a while: mass, added mass and thruster lag
    assert w.vehicle.heading_deg == pytest.approx(30.0, abs=1e-6)
    # it moved along its heading
    d = math.radians(30.0)
    assert w.vehicle.x_m > 10.0 and w.vehicle.y_m / w.vehicle.x_m == pytest.approx(math.tan(d), rel=1e-6)


def test_full_reverse_and_clamping():
    w = _still_world()
    for _ in range(400):
        w.step(0.05, ThrusterCommand(-5.0, -5.0))  # clamped to −1
    assert w.vehicle.u_mps == pytest.approx(-1.0, rel=0.01)
    assert w.vehicle.thrust_port == pytest.approx(-1.0)


def test_port_greater_than_starboard_turns_to_starboard():
    w = _still_world()
    h0 = w.vehicle.heading_deg
    w.step(0.5, ThrusterCommand(0.5, 0.1))
    assert w.vehicle.r_radps > 0.0
    assert (w.vehicle.heading_deg - h0) % 360.0 < 180.0 and w.vehicle.heading_deg != h0
    w2 = _still_world()
    w2.step(0.5, ThrusterCommand(0.1, 0.5))
    assert w2.vehicle.r_radps < 0.0
    assert (w2.vehicle.heading_deg - h0) % 360.0 > 180.0


def test_max_yaw_rate_and_heading_wraps():
    w = _still_world()
    headings = []
    for _ in range(200):  # 10 s of full spin
        w.step(0.05, ThrusterCommand(1.0, -1.0))
        headings.append(w.vehicle.heading_deg)
    assert math.degrees(w.vehicle.r_radps) == pytest.approx(w.config.vehicle.max_yaw_rate_dps, rel=0.01)
    assert all(0.0 <= h < 360.0 for h in headings)


def test_vertical_positive_goes_down():
    w = _still_world()
    d0 = w.vehicle.depth_m
    for _ in range(60):
        w.step(0.05, ThrusterCommand(vertical=1.0))
    assert w.vehicle.depth_m > d0 + 0.5
    assert w.vehicle.w_mps == pytest.approx(w.config.vehicle.max_heave_mps, rel=0.03)
    for _ in range(400):
        w.step(0.05, ThrusterCommand(vertical=1.0))
    assert w.vehicle.depth_m == w.config.bottom_depth_m  # stops on the bottom
    w2 = _still_world()
    w2.step(2.0, ThrusterCommand(vertical=-1.0))
    assert w2.vehicle.depth_m < d0


def test_no_command_rises_slowly_and_stops_at_surface():
    w = _still_world()
    for _ in range(600):  # 30 s
        w.step(0.05, STOP)
    assert w.vehicle.w_mps == pytest.approx(-w.config.vehicle.rise_speed_mps, rel=0.05)
    assert 2.0 - w.vehicle.depth_m == pytest.approx(0.6, abs=0.05)
    w = _still_world(vehicle_start_depth_m=0.2)
    for _ in range(400):
        w.step(0.05, STOP)
    assert w.vehicle.depth_m == 0.0
    assert w.vehicle.w_mps == 0.0


def test_thruster_first_order_lag():
    tau = WorldConfig().vehicle.thruster_tau_s
    w = _still_world()
    w.step(tau, ThrusterCommand(1.0, 1.0, 1.0))
    expected = 1.0 - math.exp(-1.0)
    v = w.vehicle
    assert v.thrust_port == pytest.approx(expected, rel=1e-9)
    assert v.thrust_starboard == pytest.approx(expected, rel=1e-9)
    assert v.thrust_vertical == pytest.approx(expected, rel=1e-9)
    w.step(5 * tau, STOP)
    assert abs(w.vehicle.thrust_port) < 0.01


def test_current_drifts_an_idle_vehicle():
    cfg = WorldConfig(seed=4, current=CurrentParams(speed_mps=0.05, speed_std_mps=0.0, direction_deg=90.0))
    w = World(cfg)
    for _ in range(1200):  # 60 s
        w.step(0.05, STOP)
    assert w.vehicle.y_m > 1.5  # carried east
    assert abs(w.vehicle.x_m) < 1.0


# ---- the fish -----------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 21])
def test_fish_path_stays_in_bounds_for_ten_minutes(seed):
    w = World(WorldConfig(seed=seed))
    cfg = w.config
    hx, hy = w.fish_home_xy
    depths, dists, headings = [], [], []
    prev = w.fish
    for _ in range(12000):  # 600 s at 20 Hz
        w.step(0.05, STOP)
        f = w.fish
        depths.append(f.depth_m)
        dists.append(math.hypot(f.x_m - hx, f.y_m - hy))
        assert 0.0 <= f.speed_mps <= cfg.fish.max_speed_mps
        turn = abs((f.heading_rad - prev.heading_rad + math.pi) % (2 * math.pi) - math.pi)
        headings.append(turn)
        prev = f
    assert min(depths) >= cfg.fish.min_depth_m
    assert max(depths) <= cfg.bottom_depth_m - cfg.fish.min_height_above_bottom_m
    assert max(dists) < 12.0  # soft home tendency
    assert max(dists) > 1.0  # but it does wander
    assert max(depths) - min(depths) > 0.1  # gentle depth changes
    assert max(headings) <= math.radians(cfg.fish.max_yaw_rate_dps) * 0.05 + 1e-9  # smooth heading
    assert w.time_s == pytest.approx(600.0)


def test_tail_phase_advances_faster_when_swimming_faster():
    slow = World(
        WorldConfig(seed=1, fish=FishParams(initial_speed_mps=0.0, speed_mean_mps=0.0, speed_std_mps=0.0))
    )
    fast = World(
        WorldConfig(seed=1, fish=FishParams(initial_speed_mps=0.3, speed_mean_mps=0.3, speed_std_mps=0.0))
    )
    slow.step(0.2, STOP)
    fast.step(0.2, STOP)
    assert 0.0 < slow.fish.tail_phase_rad < fast.fish.tail_phase_rad


def test_fish_size_statistics_match_the_paper():
    tails, bands, lengths = [], [], []
    for seed in range(600):
        f = World(WorldConfig(seed=seed)).fish
        tails.append(f.tail_len_m)
        bands.append(f.body_line_w_m)
        lengths.append(f.length_m)
    tails_cm, bands_cm = np.array(tails) * 100, np.array(bands) * 100
    assert tails_cm.mean() == pytest.approx(9.0, abs=0.1)
    assert tails_cm.var() == pytest.approx(0.5, rel=0.2)
    assert bands_cm.mean() == pytest.approx(0.7, abs=0.03)
    assert bands_cm.var() == pytest.approx(0.05, rel=0.25)
    assert np.mean(lengths) == pytest.approx(0.35, abs=0.01)


def test_size_overrides():
    fp = FishParams(length_override_m=0.3, tail_len_override_m=0.1, body_line_w_override_m=0.008)
    f = World(WorldConfig(seed=9, fish=fp)).fish
    assert (f.length_m, f.tail_len_m, f.body_line_w_m) == (0.3, 0.1, 0.008)


def test_initial_conditions_fish_ahead_broadside_in_view():
    for seed in range(5):
        w = World(WorldConfig(seed=seed))
        t = relative_truth(w)
        assert t.range_m == pytest.approx(1.0)
        assert t.bearing_deg == pytest.approx(0.0, abs=1e-9)
        assert t.z_m == pytest.approx(0.0, abs=1e-9)
        assert t.aspect_deg == pytest.approx(0.0, abs=1e-9)
        assert t.fish_in_view
        assert w.fish.depth_m == pytest.approx(w.vehicle.depth_m)
        assert w.vehicle.depth_m == pytest.approx(2.0)


# ---- truth conventions --------------------------------------------------------------------------


def _fish_at(x: float, y: float, depth: float, heading_deg: float = 90.0) -> FishState:
    return FishState(x, y, depth, math.radians(heading_deg), 0.0, 0.35, 0.09, 0.007)


def test_truth_conventions_in_world_coordinates():
    # vehicle at the origin heading east (90°); camera 0.1 m ahead of it, i.e. at y = 0.1
    veh = VehicleState(0.0, 0.0, 2.0, math.radians(90.0))
    ahead = truth_from_states(veh, _fish_at(0.0, 1.1, 2.0, heading_deg=0.0))
    assert ahead.range_m == pytest.approx(1.0)
    assert ahead.bearing_deg == pytest.approx(0.0, abs=1e-9)
    assert ahead.z_m == pytest.approx(0.0, abs=1e-12)
    assert ahead.image_u == pytest.approx(319.5) and ahead.image_v == pytest.approx(239.5)
    assert ahead.aspect_deg == pytest.approx(0.0, abs=1e-9)  # fish heading north: perpendicular to the axis
    # heading east, starboard is south (negative x)
    right = truth_from_states(veh, _fish_at(-0.3, 1.1, 2.0))
    assert right.bearing_deg == pytest.approx(math.degrees(math.atan2(0.3, 1.0)))
    assert right.range_m == pytest.approx(math.hypot(0.3, 1.0))
    assert right.image_u > 319.5
    below = truth_from_states(veh, _fish_at(0.0, 1.1, 2.25))
    assert below.z_m == pytest.approx(0.25)
    assert below.image_v > 239.5
    assert below.range_m == pytest.approx(1.0)  # range is horizontal
    left_above = truth_from_states(veh, _fish_at(0.2, 1.1, 1.9))
    assert left_above.bearing_deg < 0.0 and left_above.z_m < 0.0
    # fish heading along the camera axis: 90° from broadside
    assert truth_from_states(veh, _fish_at(0.0, 1.1, 2.0, heading_deg=90.0)).aspect_deg == pytest.approx(
        -90.0
    )
    assert truth_from_states(veh, _fish_at(0.0, 1.1, 2.0, heading_deg=10.0)).aspect_deg == pytest.approx(10.0)


def test_fish_in_view_rules():
    veh = VehicleState(0.0, 0.0, 2.0, 0.0)
    assert truth_from_states(veh, place_fish(veh, range_m=1.0)).fish_in_view
    assert not truth_from_states(veh, place_fish(veh, range_m=4.5)).fish_in_view  # beyond visibility
    assert not truth_from_states(veh, place_fish(veh, range_m=0.15)).fish_in_view  # too close
    assert not truth_from_states(veh, place_fish(veh, range_m=1.0, bearing_deg=40.0)).fish_in_view
    assert not truth_from_states(veh, place_fish(veh, range_m=1.0, bearing_deg=180.0)).fish_in_view
    # centre in view but the band's front end out of the frame
    assert not truth_from_states(veh, place_fish(veh, range_m=0.4, bearing_deg=25.0)).fish_in_view
    assert not truth_from_states(veh, place_fish(veh, range_m=1.0, z_m=0.5)).fish_in_view


@settings(max_examples=60, deadline=None)
@given(
    heading=st.floats(0.0, 360.0),
    rng_m=st.floats(0.3, 3.0),
    bearing=st.floats(-60.0, 60.0),
    z=st.floats(-0.5, 0.5),
    aspect=st.floats(-89.0, 89.0),
    right=st.booleans(),
)
def test_place_fish_inverts_truth(heading, rng_m, bearing, z, aspect, right):
    veh = VehicleState(3.0, -2.0, 2.5, math.radians(heading))
    t = truth_from_states(
        veh, place_fish(veh, range_m=rng_m, bearing_deg=bearing, z_m=z, aspect_deg=aspect, swims_right=right)
    )
    assert t.range_m == pytest.approx(rng_m, rel=1e-9)
    assert t.bearing_deg == pytest.approx(bearing, abs=1e-7)
    assert t.z_m == pytest.approx(z, abs=1e-9)
    assert t.aspect_deg == pytest.approx(aspect, abs=1e-7)


def test_truth_json_layout():
    w = World(WorldConfig(seed=3))
    w.step(0.5, STOP)
    d = relative_truth(w).to_json_dict()
    json.dumps(d)
    assert set(d) == {"t_s", "vehicle", "fish", "relative", "aspect_deg", "fish_in_view", "image_uv"}
    assert set(d["vehicle"]) == {"x_m", "y_m", "depth_m", "heading_deg", "pitch_deg", "roll_deg"}
    assert {"x_m", "y_m", "depth_m", "heading_deg", "length_m", "tail_len_m", "body_line_w_m"} <= set(
        d["fish"]
    )
    assert {"range_m", "bearing_deg", "z_m"} <= set(d["relative"])
    assert d["t_s"] == pytest.approx(0.5)
    assert d["vehicle"]["pitch_deg"] == 0.0 and d["vehicle"]["roll_deg"] == 0.0


# ---- sensors ------------------------------------------------------------------------------------


def test_sensors_are_plausible_pure_and_seeded():
    w = World(WorldConfig(seed=8))
    w.step(1.0, ThrusterCommand(0.3, 0.3))
    a, b = sensors(w), sensors(w)
    assert a == b  # a pure function of the state
    veh = w.vehicle
    diff = (a.heading_deg - veh.heading_deg + 180.0) % 360.0 - 180.0
    assert abs(diff) < 3.0 and 0.0 <= a.heading_deg < 360.0
    assert a.depth_m == pytest.approx(veh.depth_m, abs=0.03)
    assert a.pressure_mbar == pytest.approx(a.depth_m * RHO_FRESH_KG_M3 * G_M_S2 / 100.0)
    assert abs(a.pitch_deg) < 2.0 and abs(a.roll_deg) < 2.0
    assert 9.0 < a.water_temp_c < 13.0
    assert 70.0 < a.tether_voltage_v < 76.0
    assert 0.0 < a.humidity_pct < 100.0
    assert a.power_available_pct == 100.0
    assert all(isinstance(getattr(a, k), float) for k in ("heading_deg", "depth_m", "pressure_mbar"))
    w.step(0.05, STOP)
    assert sensors(w) != a
    other = World(replace(w.config, seed=9))
    other.step(1.05, STOP)
    assert sensors(other).heading_deg != sensors(w).heading_deg
