"""The visual-servo controller seed 000 proposes (§3, §7) and never builds.

From the tracked range ρ, bearing ψ and height Z of the fish, and the vehicle's compass and depth gauge,
compute port, starboard and vertical thruster commands (u_l, u_r, u_z in the paper) that hold the fish
centred in the image at a desired range.

- Yaw from bearing: the heading set-point is the compass heading plus the bearing, so the compass is the
  inner reference and the derivative acts on the measured heading (no derivative kick when ψ jumps).
- Surge from the range error ρ − ρ*; once the track has coasted (no fresh measurement) for more than
  ``coast_surge_after_s``, forward surge is limited to ``coast_surge_limit`` — a fish turned end-on
  towards the vehicle is predicted to go on the way it went, and charging at that prediction runs into it.
- Heave from Z: the depth set-point is the gauge depth plus Z; the derivative acts on the measured depth.
- One PID per axis with anti-windup (conditional integration plus an integral clamp) and derivative on
  measurement, low-pass filtered.
- Differential-drive mixing, port = surge + yaw, starboard = surge − yaw (port forward and starboard back
  turns the vehicle to starboard, heading increasing), giving yaw priority when the sum saturates.
- Slew-rate limits on every thruster; never more than ``max_thrust``.
- Target lost: the last command decays to zero within ``lost_decay_s``; then an optional bounded search
  for at most ``search_duration_s`` (:func:`search_command`): the compass heading on which the fish was
  last seen, swept either side by a growing triangle wave (first towards the side it was last seen on),
  with a slow surge along it for the first ``search_surge_s`` — a fish that swam out of the broadside view
  is usually ahead, further away —, the sweep widening to all round by the end; then stop. Without a
  compass the search is a slow turn in place.
- Manual override always wins; ``stop`` stops everything.

Same shape as the estimator and tracker: ``step(state, inputs) -> (state, outputs)``, pure.
Units: commands −1…1 (positive port/starboard push forward, positive vertical pushes *down*).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

Mode = Literal["tracking", "coasting", "searching", "stopped", "manual"]


@dataclass(frozen=True, slots=True)
class PidGains:
    """One axis. ``kp`` per unit of error, ``ki`` per unit·s, ``kd`` per unit/s; ``i_limit`` bounds the
    integral's contribution (anti-windup); ``d_filter_s`` is the derivative's low-pass time constant."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    i_limit: float = 0.3
    d_filter_s: float = 0.1
    out_limit: float = 1.0


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Every gain and limit of the controller. Errors: degrees (yaw), metres (surge, heave)."""

    desired_range_m: float = 1.1  # ρ*: 1.1 m with track replacement (docs/control.md)
    yaw: PidGains = field(default_factory=lambda: PidGains(kp=0.025, ki=0.004, kd=0.004, i_limit=0.15, out_limit=0.8))
    # surge kp 1.3, kd 0.8 (on the tracker's filtered range, +kd·dρ/dt): |ρ − ρ*| ≤ 0.15 m 64.6 → 78.7 % (docs/control.md)
    surge: PidGains = field(default_factory=lambda: PidGains(kp=1.3, ki=0.08, kd=0.8, i_limit=0.2, out_limit=0.8))
    heave: PidGains = field(default_factory=lambda: PidGains(kp=1.5, ki=0.2, kd=0.4, i_limit=0.3, out_limit=0.8))
    max_thrust: float = 1.0  # no thruster command ever exceeds this magnitude
    slew_per_s: float = 3.0  # largest change of any thruster command per second
    range_deadband_m: float = 0.03
    coast_surge_limit: float = 0.0  # forward surge while coasting is at most this (backing off is not limited)
    coast_surge_after_s: float = 0.25  # ... once the track has gone this long without a measurement
    blob_surge_limit: float = 0.0  # ... but this while an end-on blob measures the range (coarsely)
    lost_decay_s: float = 1.0  # after the target is lost, the last command reaches zero within this time
    search: bool = True
    search_yaw: float = 0.25  # largest yaw command while searching
    search_duration_s: float = 20.0
    search_surge: float = 0.3  # forward command while searching along the fish's last direction (0: turn only)
    search_surge_s: float = 8.0  # the surge lasts at most this long into the search
    search_sweep_deg: float = 45.0  # the sweep's amplitude about the fish's last compass direction, at first
    search_sweep_max_deg: float = 180.0  # ... growing linearly to this by the end of the search (180: all round)
    search_sweep_period_s: float = 8.0  # one full sweep: out to one side, across to the other, back
    max_dt_s: float = 0.5  # longer gaps between steps do not integrate (a stalled loop is not error)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> ControllerConfig:
        known = {f.name for f in fields(ControllerConfig)}
        for key in d:
            if key not in known:
                raise ValueError(f"controller: unknown key {key!r} (known: {', '.join(sorted(known))})")
        kwargs: dict[str, Any] = {}
        for key, value in d.items():
            if key in ("yaw", "surge", "heave"):
                if not isinstance(value, dict):
                    raise ValueError(f"controller.{key} must be a table, got {value!r}")
                gk = {f.name for f in fields(PidGains)}
                for k in value:
                    if k not in gk:
                        raise ValueError(f"controller.{key}: unknown key {k!r} (known: {', '.join(sorted(gk))})")
                kwargs[key] = PidGains(**{k: _number(f"controller.{key}.{k}", v) for k, v in value.items()})
            elif key == "search":
                if not isinstance(value, bool):
                    raise ValueError(f"controller.search must be true or false, got {value!r}")
                kwargs[key] = value
            else:
                kwargs[key] = _number(f"controller.{key}", value)
        return ControllerConfig(**kwargs)


def _number(name: str, value: Any) -> float:
    """A configuration value that must be a finite number (not a flag, not text)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    try:
        f = float(value)
    except OverflowError:  # an int too large for a float
        f = math.inf
    if not math.isfinite(f):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return f


@dataclass(frozen=True, slots=True)
class Target:
    """What the tracker says about the fish this step (camera-frame conventions of ``/sim/truth``)."""

    status: str  # "tracking", "coasting", "lost" or "none"
    range_m: float = math.nan
    bearing_deg: float = math.nan
    z_m: float = math.nan
    since_update_s: float = 0.0  # seconds since the tracker last accepted a measurement
    blob: bool = False  # this step's estimate was corrected by an end-on blob (bearing, elevation, coarse range)


@dataclass(frozen=True, slots=True)
class ManualCommand:
    port: float = 0.0
    starboard: float = 0.0
    vertical: float = 0.0


@dataclass(frozen=True, slots=True)
class ControlInput:
    t_ns: int
    frame_seq: int
    target: Target | None
    heading_deg: float | None = None  # latest compass heading
    depth_m: float | None = None  # latest depth gauge reading
    manual: ManualCommand | None = None  # an operator's command: always wins
    stop: bool = False  # the operator's stop key: all thrusters to zero


@dataclass(frozen=True, slots=True)
class PidState:
    integral: float = 0.0
    last_measurement: float | None = None
    d_filtered: float = 0.0


@dataclass(frozen=True, slots=True)
class ControllerState:
    t_ns: int | None = None
    yaw: PidState = PidState()
    surge: PidState = PidState()
    heave: PidState = PidState()
    port: float = 0.0
    starboard: float = 0.0
    vertical: float = 0.0
    mode: Mode = "stopped"
    lost_since_ns: int | None = None
    lost_port: float = 0.0  # the command held when the target was lost, decaying
    lost_starboard: float = 0.0
    lost_vertical: float = 0.0
    last_bearing_deg: float = 0.0
    last_fish_heading_deg: float | None = None  # compass direction of the fish when last visible
    last_range_m: float = math.nan


@dataclass(frozen=True, slots=True)
class ControlOutput:
    frame_seq: int
    port: float
    starboard: float
    vertical: float
    mode: Mode
    yaw_cmd: float = 0.0
    surge_cmd: float = 0.0
    heave_cmd: float = 0.0

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "frame_seq": self.frame_seq,
            "port": self.port,
            "starboard": self.starboard,
            "vertical": self.vertical,
            "mode": self.mode,
            "yaw_cmd": self.yaw_cmd,
            "surge_cmd": self.surge_cmd,
            "heave_cmd": self.heave_cmd,
        }


def initial_state() -> ControllerState:
    return ControllerState()


def _clip(x: float, limit: float) -> float:
    return -limit if x < -limit else limit if x > limit else x


def wrap_deg(a: float) -> float:
    """Angle to (−180, 180]."""
    a = math.fmod(a + 180.0, 360.0)
    if a <= 0.0:
        a += 360.0
    return a - 180.0


def pid_step(
    g: PidGains, s: PidState, error: float, measurement: float, dt: float, wrap: bool = False
) -> tuple[PidState, float]:
    """u = kp·e + ki·∫e dt − kd·dm/dt (derivative on measurement, first-order filtered), anti-windup."""
    d_raw = 0.0
    if s.last_measurement is not None and dt > 0:
        dm = measurement - s.last_measurement
        d_raw = (wrap_deg(dm) if wrap else dm) / dt
    alpha = dt / (g.d_filter_s + dt) if dt > 0 else 0.0
    d_f = s.d_filtered + alpha * (d_raw - s.d_filtered)
    p_term = g.kp * error
    d_term = -g.kd * d_f
    integral = s.integral
    i_term = g.ki * integral
    u_unsat = p_term + i_term + d_term
    # conditional integration: do not integrate further into saturation
    if dt > 0 and g.ki > 0 and not (abs(u_unsat) >= g.out_limit and u_unsat * error > 0):
        integral = integral + error * dt
        integral = _clip(integral, g.i_limit / g.ki)
    u = _clip(p_term + g.ki * integral + d_term, g.out_limit)
    return PidState(integral, measurement, d_f), u


def mix(surge: float, yaw: float, vertical: float, max_thrust: float) -> tuple[float, float, float]:
    """port = surge + yaw, starboard = surge − yaw; when saturating, surge gives way to yaw."""
    yaw = _clip(yaw, max_thrust)
    room = max_thrust - abs(yaw)
    surge = _clip(surge, room)
    return surge + yaw, surge - yaw, _clip(vertical, max_thrust)


def _slew(prev: float, target: float, max_step: float) -> float:
    return prev + _clip(target - prev, max_step)


def triangle(phase: float) -> float:
    """A unit triangle wave of period 1: 0 at phase 0, +1 at ¼, 0 at ½, −1 at ¾."""
    p = phase - math.floor(phase)
    return 4.0 * p if p < 0.25 else 2.0 - 4.0 * p if p < 0.75 else 4.0 * p - 4.0


def search_command(
    c: ControllerConfig, s: ControllerState, search_s: float, heading_deg: float | None
) -> tuple[float, float]:
    """(surge, yaw) commands ``search_s`` seconds into the search.

    With a compass and a last-seen direction: heading set-point
    ``h* = h_fish + side·A(t)·tri(t / T)`` (t = ``search_s``, T = ``search_sweep_period_s``, side = the
    sign of the last bearing; the amplitude A grows linearly from ``search_sweep_deg`` at the start to
    ``search_sweep_max_deg`` at ``search_duration_s``: near the last direction first, all round later),
    yaw = kp_yaw·wrap(h* − h) clipped to ``search_yaw``; surge = ``search_surge``·max(0, cos(h_fish − h))
    for the first ``search_surge_s`` when the fish was last seen beyond the desired range (heading
    towards it), else 0. Without them: a constant turn of
    ``search_yaw`` towards the side the fish was last seen.
    """
    side = 1.0 if s.last_bearing_deg >= 0.0 else -1.0
    turn = min(c.search_yaw, c.max_thrust)
    if heading_deg is None or s.last_fish_heading_deg is None:
        return 0.0, side * turn
    period = max(c.search_sweep_period_s, 1e-3)
    grow = min(1.0, search_s / c.search_duration_s) if c.search_duration_s > 0 else 1.0
    amplitude = c.search_sweep_deg + (max(c.search_sweep_max_deg, c.search_sweep_deg) - c.search_sweep_deg) * grow
    target = s.last_fish_heading_deg + side * amplitude * triangle(search_s / period)
    yaw = _clip(c.yaw.kp * wrap_deg(target - heading_deg), turn)
    surge = 0.0
    going = not math.isfinite(s.last_range_m) or s.last_range_m > c.desired_range_m - c.range_deadband_m
    if search_s < c.search_surge_s and going:
        off = math.radians(wrap_deg(s.last_fish_heading_deg - heading_deg))
        surge = c.search_surge * max(0.0, math.cos(off))
    return surge, yaw


def _next_state(
    s: ControllerState,
    t_ns: int,
    port: float,
    starboard: float,
    vertical: float,
    mode: Mode,
    pids: tuple[PidState, PidState, PidState] | None = None,
    seen: tuple[float, float | None, float] | None = None,
) -> ControllerState:
    """``replace(s, t_ns=…, port=…, starboard=…, vertical=…, mode=…)``; with ``pids`` also the three axes'
    PID states, and with ``seen`` (bearing, the fish's compass direction, range) the target seen this step
    (``lost_since_ns`` then None). Built directly: ``dataclasses.replace`` costs twice as much, every step."""
    yaw, surge, heave = (s.yaw, s.surge, s.heave) if pids is None else pids
    lost_since_ns = s.lost_since_ns
    bearing, fish_heading, range_m = s.last_bearing_deg, s.last_fish_heading_deg, s.last_range_m
    if seen is not None:
        lost_since_ns = None
        bearing, fish_heading, range_m = seen
    return ControllerState(
        t_ns=t_ns,
        yaw=yaw,
        surge=surge,
        heave=heave,
        port=port,
        starboard=starboard,
        vertical=vertical,
        mode=mode,
        lost_since_ns=lost_since_ns,
        lost_port=s.lost_port,
        lost_starboard=s.lost_starboard,
        lost_vertical=s.lost_vertical,
        last_bearing_deg=bearing,
        last_fish_heading_deg=fish_heading,
        last_range_m=range_m,
    )


def step(state: ControllerState, inputs: ControlInput, config: ControllerConfig) -> tuple[ControllerState, ControlOutput]:
    """One control step. Pure: the same state, inputs and config always give the same result."""
    c = config
    dt = 0.0 if state.t_ns is None else max(0.0, (inputs.t_ns - state.t_ns) / 1e9)
    integrate_dt = dt if dt <= c.max_dt_s else 0.0
    max_step = c.slew_per_s * dt if state.t_ns is not None else c.max_thrust

    def finish(s: ControllerState, port: float, stbd: float, vert: float, mode: Mode, yaw: float = 0.0,
               surge: float = 0.0, heave: float = 0.0, slew: bool = True,
               pids: tuple[PidState, PidState, PidState] | None = None,
               seen: tuple[float, float | None, float] | None = None) -> tuple[ControllerState, ControlOutput]:  # fmt: skip
        # ``pids``, ``seen``: further fields of the new state (see _next_state)
        if slew:
            port, stbd, vert = (_slew(s.port, port, max_step), _slew(s.starboard, stbd, max_step),
                                _slew(s.vertical, vert, max_step))  # fmt: skip
        port, stbd, vert = _clip(port, c.max_thrust), _clip(stbd, c.max_thrust), _clip(vert, c.max_thrust)
        ns = _next_state(s, inputs.t_ns, port, stbd, vert, mode, pids, seen)
        return ns, ControlOutput(inputs.frame_seq, port, stbd, vert, mode, yaw, surge, heave)

    if inputs.stop:  # the operator's stop: immediate, no slew, controller reset
        return finish(initial_state(), 0.0, 0.0, 0.0, "stopped", slew=False)
    if inputs.manual is not None:
        m = inputs.manual
        fresh = replace(state, yaw=PidState(), surge=PidState(), heave=PidState(), lost_since_ns=None)
        return finish(fresh, m.port, m.starboard, m.vertical, "manual", slew=False)

    t = inputs.target
    visible = t is not None and t.status in ("tracking", "coasting") and math.isfinite(t.bearing_deg)
    if visible and inputs.heading_deg is not None and inputs.depth_m is not None:
        assert t is not None
        # yaw: heading set-point = heading + ψ, error = ψ; derivative on the compass heading
        ys, yaw = pid_step(c.yaw, state.yaw, t.bearing_deg, inputs.heading_deg, integrate_dt, wrap=True)
        # surge: range error, with a small dead band; the derivative on the tracker's filtered range
        err_r = t.range_m - c.desired_range_m
        err_r = 0.0 if abs(err_r) < c.range_deadband_m else err_r
        # derivative on measurement: the error grows with the range, so the "measurement" handed to the PID
        # (whose D term is −kd·dm/dt, for errors that fall as m rises) is −ρ: D = +kd·dρ/dt, the fish's
        # recession met by surge
        ss, surge = pid_step(c.surge, state.surge, err_r, -t.range_m, integrate_dt)
        if t.status == "coasting" and t.since_update_s > c.coast_surge_after_s:
            # no fresh measurement: the predicted range may be running the wrong way (a fish turned end-on
            # towards the vehicle looks like one swimming away): do not charge at a prediction
            surge = min(surge, c.blob_surge_limit if t.blob else c.coast_surge_limit)
        # heave: depth set-point = depth + Z, error = Z; derivative on the depth gauge
        hs, heave = pid_step(c.heave, state.heave, t.z_m, inputs.depth_m, integrate_dt)
        port, stbd, vert = mix(surge, yaw, heave, c.max_thrust)
        mode: Mode = "tracking" if t.status == "tracking" else "coasting"
        seen = (t.bearing_deg, (inputs.heading_deg + t.bearing_deg) % 360.0, t.range_m)
        return finish(state, port, stbd, vert, mode, yaw, surge, heave, pids=(ys, ss, hs), seen=seen)

    # target lost (or no telemetry to servo against): decay, then search, then stop
    s = state
    if s.lost_since_ns is None:
        s = replace(s, lost_since_ns=inputs.t_ns, lost_port=s.port, lost_starboard=s.starboard,
                    lost_vertical=s.vertical, yaw=PidState(), surge=PidState(), heave=PidState())  # fmt: skip
    assert s.lost_since_ns is not None
    lost_s = (inputs.t_ns - s.lost_since_ns) / 1e9
    if lost_s < c.lost_decay_s:
        k = 1.0 - lost_s / c.lost_decay_s  # linear decay: zero at lost_decay_s exactly
        return finish(s, k * s.lost_port, k * s.lost_starboard, k * s.lost_vertical, "coasting", slew=False)
    if c.search and lost_s < c.lost_decay_s + c.search_duration_s:
        surge, yaw = search_command(c, s, lost_s - c.lost_decay_s, inputs.heading_deg)
        port, stbd, _ = mix(surge, yaw, 0.0, c.max_thrust)
        return finish(s, port, stbd, 0.0, "searching", yaw, surge)
    return finish(s, 0.0, 0.0, 0.0, "stopped", slew=False)
