"""The simulated world: a PRO 3-class ROV, one largemouth bass, a lake with a bottom and a slow current.

Conventions (binding for every stage that consumes the simulator):

* World frame, NED-like: ``x`` north, ``y`` east, ``z`` down, metres; ``z = 0`` is the surface, so a
  world ``z`` is a depth.
* Vehicle body frame: ``x`` forward, ``y`` right (starboard), ``z`` down. Yaw is the heading, clockwise
  from north seen from above; radians internally, degrees 0…360 in every output.
* The camera sits on the body ``x`` axis, ``camera_forward_offset_m`` ahead of the vehicle origin, and
  looks straight forward with no tilt. Camera frame (OpenCV): ``x`` right (= body y), ``y`` down
  (= body z), ``z`` forward (= body x).
* Truth relative to the camera, measured to the fish's *centre point*, defined as the midpoint of the
  lateral band (the "body line"): ``range_m = sqrt(forward² + right²)``,
  ``bearing_deg = atan2(right, forward)`` (positive: fish right of the image centre),
  ``z_m = down`` (positive: fish below the optical axis).
* A fish's ``x_m, y_m, depth_m`` in :class:`FishState` *is* that centre point.

:class:`World` is deterministic given ``WorldConfig.seed`` and the sequence of ``(dt, command)`` passed
to :meth:`World.step`; the fish's path and the current do not depend on the commands at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hwlink.camera_model import NOMINAL_PRO_CAMERA, CameraIntrinsics
from hwlink.messages import Telemetry, ThrusterCommand

RHO_FRESH_KG_M3 = 1000.0
G_M_S2 = 9.80665
MAX_SUBSTEP_S = 0.01
DEFAULT_CAMERA_OFFSET_M = 0.10

_TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleParams:
    """Three-degree-of-freedom (surge, sway, yaw) plus heave model of a PRO 3-class vehicle.

    Drag is ``lin·v + quad·v|v|`` per axis on the velocity through the water. The thrust limits are
    derived so that full thrust reaches exactly ``max_surge_mps``, ``max_yaw_rate_dps`` and
    ``max_heave_mps`` (downwards, against the buoyancy) in still water.
    """

    mass_kg: float = 4.0
    added_mass_surge_kg: float = 1.2
    added_mass_sway_kg: float = 3.0
    added_mass_heave_kg: float = 3.0
    inertia_yaw_kgm2: float = 0.05
    added_inertia_yaw_kgm2: float = 0.03
    max_surge_mps: float = 1.0
    max_yaw_rate_dps: float = 90.0
    max_heave_mps: float = 0.5
    surge_drag_lin: float = 1.5
    surge_drag_quad: float = 6.5
    sway_drag_lin: float = 4.0
    sway_drag_quad: float = 20.0
    heave_drag_lin: float = 4.0
    heave_drag_quad: float = 14.0
    yaw_drag_lin: float = 0.10
    yaw_drag_quad: float = 0.15
    rise_speed_mps: float = 0.02
    thruster_tau_s: float = 0.15

    @property
    def max_surge_force_n(self) -> float:
        v = self.max_surge_mps
        return self.surge_drag_lin * v + self.surge_drag_quad * v * v

    @property
    def max_yaw_torque_nm(self) -> float:
        r = math.radians(self.max_yaw_rate_dps)
        return self.yaw_drag_lin * r + self.yaw_drag_quad * r * r

    @property
    def net_buoyancy_n(self) -> float:
        """Upward force (positive buoyancy) giving a terminal rise speed of ``rise_speed_mps``."""
        v = self.rise_speed_mps
        return self.heave_drag_lin * v + self.heave_drag_quad * v * v

    @property
    def max_heave_force_n(self) -> float:
        v = self.max_heave_mps
        return self.heave_drag_lin * v + self.heave_drag_quad * v * v + self.net_buoyancy_n


@dataclass(frozen=True)
class FishParams:
    """Size statistics (drawn once per fish) and the wander model of the bass.

    Tail feature and body-line statistics are the paper's (section 6.2): tail length mean 9 cm,
    variance 0.5 cm²; body line width mean 0.7 cm, variance 0.05 cm². ``*_override_m`` fix a size.
    """

    length_mean_m: float = 0.35
    length_std_m: float = 0.03
    length_range_m: tuple[float, float] = (0.25, 0.45)
    tail_len_mean_m: float = 0.09
    tail_len_var_cm2: float = 0.5
    tail_len_range_m: tuple[float, float] = (0.06, 0.12)
    body_line_w_mean_m: float = 0.007
    body_line_w_var_cm2: float = 0.05
    body_line_w_range_m: tuple[float, float] = (0.002, 0.013)
    length_override_m: float | None = None
    tail_len_override_m: float | None = None
    body_line_w_override_m: float | None = None
    initial_speed_mps: float = 0.05
    speed_mean_mps: float = 0.12
    speed_std_mps: float = 0.08
    speed_tau_s: float = 8.0
    max_speed_mps: float = 0.4
    yaw_rate_std_dps: float = 8.0
    yaw_rate_tau_s: float = 3.0
    max_yaw_rate_dps: float = 60.0
    depth_wander_std_m: float = 0.5
    depth_wander_tau_s: float = 40.0
    depth_response_s: float = 6.0
    max_vertical_speed_mps: float = 0.08
    min_depth_m: float = 0.3
    min_height_above_bottom_m: float = 0.5
    home_radius_m: float = 3.0
    home_gain_per_s: float = 0.4
    tail_beat_base_hz: float = 0.8
    tail_beat_per_body_length: float = 1.5


@dataclass(frozen=True)
class CurrentParams:
    """A slow horizontal current whose speed and direction wander (Ornstein–Uhlenbeck)."""

    speed_mps: float = 0.03
    speed_std_mps: float = 0.01
    speed_tau_s: float = 60.0
    direction_deg: float | None = None  # None: drawn from the seed
    direction_std_deg: float = 20.0
    direction_tau_s: float = 120.0


@dataclass(frozen=True)
class FishGeometry:
    """Where the features sit on the fish, as fractions of the total length ``L`` (snout to tail tip).

    The lateral band runs from just behind the gill cover (``band_start_frac`` from the snout) to the
    caudal peduncle (``band_end_frac``), 60 % of ``L``; its midpoint is the fish's centre point. The
    caudal fin is hinged at the band's rear end and is ``fin_len_frac·L`` long. Its dark vertical base
    band spans ``tail_band_v`` (fractions of the fin length) and is exactly ``tail_len_m`` tall.
    """

    band_start_frac: float = 0.25
    band_end_frac: float = 0.85
    fin_len_frac: float = 0.15
    body_depth_frac: float = 0.27
    peduncle_half_depth_frac: float = 0.055
    fin_half_height_per_tail_len: float = 0.6
    tail_band_v: tuple[float, float] = (0.20, 0.38)
    # (centre v, width v, height as a fraction of tail_len) of the lighter parallel stripes
    tail_stripes: tuple[tuple[float, float, float], ...] = ((0.52, 0.08, 0.9), (0.68, 0.08, 0.8))
    tail_sway_deg: float = 10.0

    def snout_s(self, length_m: float) -> float:
        """Body-axis coordinate of the snout relative to the centre point (positive: forward)."""
        return length_m * (self.band_end_frac + self.band_start_frac) / 2.0

    def pivot_s(self, length_m: float) -> float:
        """Body-axis coordinate of the caudal-fin hinge (= rear end of the band); negative."""
        return self.snout_s(length_m) - self.band_end_frac * length_m

    def tail_sway_rad(self, tail_phase_rad: float) -> float:
        return math.radians(self.tail_sway_deg) * math.sin(tail_phase_rad)


FISH_GEOMETRY = FishGeometry()


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines a simulated run. Every random draw is seeded from ``seed``."""

    seed: int = 0
    bottom_depth_m: float = 6.0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    fish: FishParams = field(default_factory=FishParams)
    current: CurrentParams = field(default_factory=CurrentParams)
    camera_forward_offset_m: float = DEFAULT_CAMERA_OFFSET_M
    visibility_limit_m: float = 4.0
    min_view_range_m: float = 0.2
    vehicle_start_xy_m: tuple[float, float] = (0.0, 0.0)
    vehicle_start_depth_m: float = 2.0
    vehicle_start_heading_deg: float | None = None  # None: drawn from the seed
    fish_start_range_m: float = 1.0
    fish_start_bearing_deg: float = 0.0
    fish_start_z_m: float = 0.0
    fish_start_aspect_deg: float = 0.0
    fish_swims_right: bool | None = None  # None: drawn from the seed
    water_temp_c: float = 11.0
    tether_voltage_v: float = 75.0

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not self.bottom_depth_m > 1.5:
            raise ValueError(f"bottom_depth_m must be > 1.5 m, got {self.bottom_depth_m}")
        if not 0.0 <= self.vehicle_start_depth_m <= self.bottom_depth_m:
            raise ValueError("vehicle_start_depth_m must lie between the surface and the bottom")
        if self.camera_forward_offset_m < 0.0:
            raise ValueError("camera_forward_offset_m must be >= 0")


# --------------------------------------------------------------------------------------------------
# States
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleState:
    """Vehicle pose (world), velocities (body, over ground), lagged thruster outputs (−1…1), lights."""

    x_m: float
    y_m: float
    depth_m: float
    yaw_rad: float
    u_mps: float = 0.0  # surge
    v_mps: float = 0.0  # sway (positive to starboard)
    w_mps: float = 0.0  # heave (positive down)
    r_radps: float = 0.0  # yaw rate (positive: heading increasing)
    thrust_port: float = 0.0
    thrust_starboard: float = 0.0
    thrust_vertical: float = 0.0
    lights: float = 0.0

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.yaw_rad) % 360.0


@dataclass(frozen=True)
class FishState:
    """The fish's centre point (midpoint of the lateral band) in the world, its motion and its sizes."""

    x_m: float
    y_m: float
    depth_m: float
    heading_rad: float
    speed_mps: float
    length_m: float
    tail_len_m: float
    body_line_w_m: float
    yaw_rate_radps: float = 0.0
    vertical_speed_mps: float = 0.0
    tail_phase_rad: float = 0.0

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.heading_rad) % 360.0

    def position(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m, self.depth_m])


# --------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


def camera_pose(
    vehicle: VehicleState, camera_offset_m: float = DEFAULT_CAMERA_OFFSET_M
) -> tuple[np.ndarray, np.ndarray]:
    """``(R, c)``: a world point ``p`` is ``R @ (p - c)`` in the camera frame (x right, y down, z forward)."""
    cy, sy = math.cos(vehicle.yaw_rad), math.sin(vehicle.yaw_rad)
    forward = np.array([cy, sy, 0.0])
    right = np.array([-sy, cy, 0.0])
    down = np.array([0.0, 0.0, 1.0])
    rot = np.stack([right, down, forward])
    centre = np.array([vehicle.x_m, vehicle.y_m, vehicle.depth_m]) + camera_offset_m * forward
    return rot, centre


def world_to_camera(
    points_world: np.ndarray, vehicle: VehicleState, camera_offset_m: float = DEFAULT_CAMERA_OFFSET_M
) -> np.ndarray:
    """N×3 world points to N×3 camera-frame points."""
    rot, centre = camera_pose(vehicle, camera_offset_m)
    p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    return (p - centre) @ rot.T


def fish_feature_points(fish: FishState, geometry: FishGeometry = FISH_GEOMETRY) -> dict[str, np.ndarray]:
    """World positions (3,) of the fish's landmarks, with the tail unswayed.

    Keys: ``centre`` (band midpoint), ``band_front``, ``band_rear``, ``snout``, ``tail_tip``,
    ``tail_band_top``, ``tail_band_bottom`` (middle of the tail's dark base band, at its top and bottom).
    """
    length = fish.length_m
    c = fish.position()
    axis = np.array([math.cos(fish.heading_rad), math.sin(fish.heading_rad), 0.0])
    down = np.array([0.0, 0.0, 1.0])
    half_band = (geometry.band_end_frac - geometry.band_start_frac) * length / 2.0
    pivot = geometry.pivot_s(length)
    fin_len = geometry.fin_len_frac * length
    q_band = fin_len * (geometry.tail_band_v[0] + geometry.tail_band_v[1]) / 2.0
    tail_band_centre = c + (pivot - q_band) * axis
    return {
        "centre": c,
        "band_front": c + half_band * axis,
        "band_rear": c - half_band * axis,
        "snout": c + geometry.snout_s(length) * axis,
        "tail_tip": c + (pivot - fin_len) * axis,
        "tail_band_top": tail_band_centre - fish.tail_len_m / 2.0 * down,
        "tail_band_bottom": tail_band_centre + fish.tail_len_m / 2.0 * down,
    }


def place_fish(
    vehicle: VehicleState,
    *,
    range_m: float,
    bearing_deg: float = 0.0,
    z_m: float = 0.0,
    aspect_deg: float = 0.0,
    swims_right: bool = True,
    length_m: float = 0.35,
    tail_len_m: float = 0.09,
    body_line_w_m: float = 0.007,
    speed_mps: float = 0.0,
    tail_phase_rad: float = 0.0,
    camera_offset_m: float = DEFAULT_CAMERA_OFFSET_M,
) -> FishState:
    """A fish whose centre is at the given camera-relative ``(range_m, bearing_deg, z_m)`` and whose
    body axis is ``aspect_deg`` from broadside (the inverse of :func:`truth_from_states`)."""
    rot, centre = camera_pose(vehicle, camera_offset_m)
    b = math.radians(bearing_deg)
    p_cam = np.array([range_m * math.sin(b), z_m, range_m * math.cos(b)])
    p = centre + rot.T @ p_cam
    side = math.pi / 2.0 if swims_right else -math.pi / 2.0
    heading = (vehicle.yaw_rad + side + math.radians(aspect_deg)) % _TWO_PI
    return FishState(
        x_m=float(p[0]),
        y_m=float(p[1]),
        depth_m=float(p[2]),
        heading_rad=heading,
        speed_mps=speed_mps,
        length_m=length_m,
        tail_len_m=tail_len_m,
        body_line_w_m=body_line_w_m,
        tail_phase_rad=tail_phase_rad,
    )


# --------------------------------------------------------------------------------------------------
# Truth
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RelativeTruth:
    """Ground truth at one instant. :meth:`to_json_dict` gives the nested layout written to logs."""

    t_s: float
    vehicle_x_m: float
    vehicle_y_m: float
    vehicle_depth_m: float
    vehicle_heading_deg: float
    fish_x_m: float
    fish_y_m: float
    fish_depth_m: float
    fish_heading_deg: float
    fish_speed_mps: float
    length_m: float
    tail_len_m: float
    body_line_w_m: float
    range_m: float
    bearing_deg: float
    z_m: float
    forward_m: float
    right_m: float
    aspect_deg: float
    fish_in_view: bool
    image_u: float | None
    image_v: float | None

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s,
            "vehicle": {
                "x_m": self.vehicle_x_m,
                "y_m": self.vehicle_y_m,
                "depth_m": self.vehicle_depth_m,
                "heading_deg": self.vehicle_heading_deg,
                "pitch_deg": 0.0,
                "roll_deg": 0.0,
            },
            "fish": {
                "x_m": self.fish_x_m,
                "y_m": self.fish_y_m,
                "depth_m": self.fish_depth_m,
                "heading_deg": self.fish_heading_deg,
                "speed_mps": self.fish_speed_mps,
                "length_m": self.length_m,
                "tail_len_m": self.tail_len_m,
                "body_line_w_m": self.body_line_w_m,
            },
            "relative": {
                "range_m": self.range_m,
                "bearing_deg": self.bearing_deg,
                "z_m": self.z_m,
                "forward_m": self.forward_m,
                "right_m": self.right_m,
            },
            "aspect_deg": self.aspect_deg,
            "fish_in_view": self.fish_in_view,
            "image_uv": None if self.image_u is None else [self.image_u, self.image_v],
        }


def _inside_image(uv: np.ndarray, intrinsics: CameraIntrinsics) -> bool:
    u, v = uv[:, 0], uv[:, 1]
    return bool(
        np.all((u >= -0.5) & (u < intrinsics.width - 0.5) & (v >= -0.5) & (v < intrinsics.height - 0.5))
    )


def truth_from_states(
    vehicle: VehicleState,
    fish: FishState,
    *,
    t_s: float = 0.0,
    camera_offset_m: float = DEFAULT_CAMERA_OFFSET_M,
    intrinsics: CameraIntrinsics = NOMINAL_PRO_CAMERA,
    visibility_limit_m: float = 4.0,
    min_view_range_m: float = 0.2,
) -> RelativeTruth:
    """Truth for an arbitrary (vehicle, fish) pair; see the module docstring for the conventions.

    ``fish_in_view``: the centre is between ``min_view_range_m`` and ``visibility_limit_m`` in front of
    the camera (forward distance), it projects inside the image, and so do both ends of the band and
    the top and bottom of the tail's base band (tail unswayed).
    """
    pts = fish_feature_points(fish)
    names = ("centre", "band_front", "band_rear", "tail_band_top", "tail_band_bottom")
    cam = world_to_camera(np.stack([pts[n] for n in names]), vehicle, camera_offset_m)
    right, down, forward = (float(x) for x in cam[0])
    if forward > 1e-6:
        uv = intrinsics.project(cam[:1])[0]
        image_u: float | None = float(uv[0])
        image_v: float | None = float(uv[1])
    else:
        image_u = image_v = None
    in_view = (
        min_view_range_m <= forward <= visibility_limit_m
        and bool(np.all(cam[:, 2] > 1e-3))
        and _inside_image(intrinsics.project(cam), intrinsics)
    )
    rel_heading = math.degrees(fish.heading_rad - vehicle.yaw_rad)
    aspect = rel_heading % 180.0 - 90.0
    return RelativeTruth(
        t_s=t_s,
        vehicle_x_m=vehicle.x_m,
        vehicle_y_m=vehicle.y_m,
        vehicle_depth_m=vehicle.depth_m,
        vehicle_heading_deg=vehicle.heading_deg,
        fish_x_m=fish.x_m,
        fish_y_m=fish.y_m,
        fish_depth_m=fish.depth_m,
        fish_heading_deg=fish.heading_deg,
        fish_speed_mps=fish.speed_mps,
        length_m=fish.length_m,
        tail_len_m=fish.tail_len_m,
        body_line_w_m=fish.body_line_w_m,
        range_m=math.hypot(forward, right),
        bearing_deg=math.degrees(math.atan2(right, forward)),
        z_m=down,
        forward_m=forward,
        right_m=right,
        aspect_deg=aspect,
        fish_in_view=in_view,
        image_u=image_u,
        image_v=image_v,
    )


# --------------------------------------------------------------------------------------------------
# The simulator
# --------------------------------------------------------------------------------------------------


def _finite_or_zero(v: float) -> float:
    return v if math.isfinite(v) else 0.0


def _draw_size(rng: np.random.Generator, mean: float, std: float, lo_hi: tuple[float, float]) -> float:
    return float(np.clip(rng.normal(mean, std), lo_hi[0], lo_hi[1]))


class World:
    """The simulator: vehicle dynamics, the fish's wander, the current. Stateful, deterministic."""

    def __init__(self, config: WorldConfig | None = None) -> None:
        cfg = config if config is not None else WorldConfig()
        self._cfg = cfg
        init_ss, fish_ss, current_ss = np.random.SeedSequence(cfg.seed).spawn(3)
        init = np.random.default_rng(init_ss)
        self._fish_rng = np.random.default_rng(fish_ss)
        self._current_rng = np.random.default_rng(current_ss)
        fp = cfg.fish

        # Per-fish sizes: always draw all three so overrides do not shift the stream.
        length = _draw_size(init, fp.length_mean_m, fp.length_std_m, fp.length_range_m)
        tail = _draw_size(
            init, fp.tail_len_mean_m, math.sqrt(fp.tail_len_var_cm2) / 100.0, fp.tail_len_range_m
        )
        band = _draw_size(
            init, fp.body_line_w_mean_m, math.sqrt(fp.body_line_w_var_cm2) / 100.0, fp.body_line_w_range_m
        )
        self._length = fp.length_override_m if fp.length_override_m is not None else length
        self._tail_len = fp.tail_len_override_m if fp.tail_len_override_m is not None else tail
        self._band_w = fp.body_line_w_override_m if fp.body_line_w_override_m is not None else band

        heading_draw = float(init.uniform(0.0, 360.0))
        side_draw = bool(init.random() < 0.5)
        current_dir_draw = float(init.uniform(0.0, 360.0))
        heading_deg = (
            cfg.vehicle_start_heading_deg if cfg.vehicle_start_heading_deg is not None else heading_draw
        )
        swims_right = cfg.fish_swims_right if cfg.fish_swims_right is not None else side_draw

        self._t = 0.0
        # vehicle state
        self._vx, self._vy = float(cfg.vehicle_start_xy_m[0]), float(cfg.vehicle_start_xy_m[1])
        self._vz = float(cfg.vehicle_start_depth_m)
        self._psi = math.radians(heading_deg) % _TWO_PI
        self._u = self._v = self._w = self._r = 0.0
        self._tp = self._ts = self._tv = 0.0
        self._lights = 0.0

        # fish state
        start = place_fish(
            self.vehicle,
            range_m=cfg.fish_start_range_m,
            bearing_deg=cfg.fish_start_bearing_deg,
            z_m=cfg.fish_start_z_m,
            aspect_deg=cfg.fish_start_aspect_deg,
            swims_right=swims_right,
            length_m=self._length,
            tail_len_m=self._tail_len,
            body_line_w_m=self._band_w,
            camera_offset_m=cfg.camera_forward_offset_m,
        )
        self._fx, self._fy = start.x_m, start.y_m
        self._fz = float(
            np.clip(start.depth_m, fp.min_depth_m, cfg.bottom_depth_m - fp.min_height_above_bottom_m)
        )
        self._fpsi = start.heading_rad
        self._fspeed = float(np.clip(fp.initial_speed_mps, 0.0, fp.max_speed_mps))
        self._fyawrate = 0.0
        self._fyawrate_ou = 0.0
        self._fvz = 0.0
        self._fdepth_dev = 0.0
        self._fphase = 0.0
        self._home = (self._fx, self._fy)
        self._fdepth_home = self._fz

        # current
        cp = cfg.current
        self._cur_dir0 = math.radians(cp.direction_deg if cp.direction_deg is not None else current_dir_draw)
        self._cur_dir_dev = 0.0
        self._cur_speed = cp.speed_mps

    # ---- accessors -----------------------------------------------------------------------------

    @property
    def config(self) -> WorldConfig:
        return self._cfg

    @property
    def time_s(self) -> float:
        return self._t

    @property
    def vehicle(self) -> VehicleState:
        return VehicleState(
            x_m=self._vx,
            y_m=self._vy,
            depth_m=self._vz,
            yaw_rad=self._psi,
            u_mps=self._u,
            v_mps=self._v,
            w_mps=self._w,
            r_radps=self._r,
            thrust_port=self._tp,
            thrust_starboard=self._ts,
            thrust_vertical=self._tv,
            lights=self._lights,
        )

    @property
    def fish(self) -> FishState:
        return FishState(
            x_m=self._fx,
            y_m=self._fy,
            depth_m=self._fz,
            heading_rad=self._fpsi,
            speed_mps=self._fspeed,
            length_m=self._length,
            tail_len_m=self._tail_len,
            body_line_w_m=self._band_w,
            yaw_rate_radps=self._fyawrate,
            vertical_speed_mps=self._fvz,
            tail_phase_rad=self._fphase,
        )

    @property
    def fish_home_xy(self) -> tuple[float, float]:
        """The centre of the region the fish is softly held to (its start position)."""
        return self._home

    def current_velocity(self) -> tuple[float, float]:
        """The current's (north, east) velocity, m/s."""
        d = self._cur_dir0 + self._cur_dir_dev
        return self._cur_speed * math.cos(d), self._cur_speed * math.sin(d)

    # ---- integration ---------------------------------------------------------------------------

    def step(self, dt: float, command: ThrusterCommand) -> None:
        """Advance by ``dt`` seconds holding ``command`` (clamped to its ranges), in substeps ≤ 10 ms."""
        if not math.isfinite(dt) or dt < 0.0:
            raise ValueError(f"dt must be a finite non-negative number of seconds, got {dt!r}")
        if dt == 0.0:
            return
        cmd = command.clamped()
        port = _finite_or_zero(cmd.port)
        stbd = _finite_or_zero(cmd.starboard)
        vert = _finite_or_zero(cmd.vertical)
        self._lights = _finite_or_zero(cmd.lights)
        n = max(1, math.ceil(dt / MAX_SUBSTEP_S - 1e-9))
        h = dt / n
        fish_noise = self._fish_rng.standard_normal((n, 3)).tolist()
        current_noise = self._current_rng.standard_normal((n, 2)).tolist()
        for k in range(n):
            self._step_current(h, current_noise[k])
            self._step_vehicle(h, port, stbd, vert)
            self._step_fish(h, fish_noise[k])
        self._t += dt

    def _step_current(self, h: float, noise: list[float]) -> None:
        cp = self._cfg.current
        e = math.exp(-h / cp.speed_tau_s)
        self._cur_speed = (
            cp.speed_mps
            + (self._cur_speed - cp.speed_mps) * e
            + cp.speed_std_mps * math.sqrt(1.0 - e * e) * noise[0]
        )
        self._cur_speed = max(0.0, self._cur_speed)
        e = math.exp(-h / cp.direction_tau_s)
        self._cur_dir_dev = (
            self._cur_dir_dev * e + math.radians(cp.direction_std_deg) * math.sqrt(1.0 - e * e) * noise[1]
        )

    def _step_vehicle(self, h: float, port: float, stbd: float, vert: float) -> None:
        p = self._cfg.vehicle
        a = 1.0 - math.exp(-h / p.thruster_tau_s)
        self._tp += a * (port - self._tp)
        self._ts += a * (stbd - self._ts)
        self._tv += a * (vert - self._tv)

        f_surge = p.max_surge_force_n * (self._tp + self._ts) / 2.0
        torque = p.max_yaw_torque_nm * (self._tp - self._ts) / 2.0
        f_heave = p.max_heave_force_n * self._tv - p.net_buoyancy_n

        cpsi, spsi = math.cos(self._psi), math.sin(self._psi)
        cn, ce = self.current_velocity()
        uc = cn * cpsi + ce * spsi
        vc = -cn * spsi + ce * cpsi
        ur, vr = self._u - uc, self._v - vc
        u, v, w, r = self._u, self._v, self._w, self._r
        mu = p.mass_kg + p.added_mass_surge_kg
        mv = p.mass_kg + p.added_mass_sway_kg
        mw = p.mass_kg + p.added_mass_heave_kg
        iz = p.inertia_yaw_kgm2 + p.added_inertia_yaw_kgm2
        du = (f_surge + mv * v * r - (p.surge_drag_lin * ur + p.surge_drag_quad * ur * abs(ur))) / mu
        dv = (-mu * u * r - (p.sway_drag_lin * vr + p.sway_drag_quad * vr * abs(vr))) / mv
        dw = (f_heave - (p.heave_drag_lin * w + p.heave_drag_quad * w * abs(w))) / mw
        dr = (torque - (p.yaw_drag_lin * r + p.yaw_drag_quad * r * abs(r))) / iz
        self._u = u + du * h
        self._v = v + dv * h
        self._w = w + dw * h
        self._r = r + dr * h

        self._vx += (self._u * cpsi - self._v * spsi) * h
        self._vy += (self._u * spsi + self._v * cpsi) * h
        self._vz += self._w * h
        self._psi = (self._psi + self._r * h) % _TWO_PI
        bottom = self._cfg.bottom_depth_m
        if self._vz <= 0.0:
            self._vz = 0.0
            self._w = max(self._w, 0.0)
        elif self._vz >= bottom:
            self._vz = bottom
            self._w = min(self._w, 0.0)

    def _step_fish(self, h: float, noise: list[float]) -> None:
        fp = self._cfg.fish
        bottom = self._cfg.bottom_depth_m
        # yaw rate: OU plus a soft pull back towards the home region
        e = math.exp(-h / fp.yaw_rate_tau_s)
        self._fyawrate_ou = (
            self._fyawrate_ou * e + math.radians(fp.yaw_rate_std_dps) * math.sqrt(1.0 - e * e) * noise[0]
        )
        dx, dy = self._fx - self._home[0], self._fy - self._home[1]
        dist = math.hypot(dx, dy)
        bias = 0.0
        if dist > fp.home_radius_m:
            err = _wrap_pi(math.atan2(-dy, -dx) - self._fpsi)
            bias = fp.home_gain_per_s * err * min(1.0, (dist - fp.home_radius_m) / fp.home_radius_m)
        max_rate = math.radians(fp.max_yaw_rate_dps)
        self._fyawrate = min(max_rate, max(-max_rate, self._fyawrate_ou + bias))
        self._fpsi = (self._fpsi + self._fyawrate * h) % _TWO_PI

        # speed: OU clipped to [0, max]
        e = math.exp(-h / fp.speed_tau_s)
        s = (
            fp.speed_mean_mps
            + (self._fspeed - fp.speed_mean_mps) * e
            + fp.speed_std_mps * math.sqrt(1.0 - e * e) * noise[1]
        )
        self._fspeed = min(fp.max_speed_mps, max(0.0, s))

        # depth: follow a slowly wandering target depth
        e = math.exp(-h / fp.depth_wander_tau_s)
        self._fdepth_dev = self._fdepth_dev * e + fp.depth_wander_std_m * math.sqrt(1.0 - e * e) * noise[2]
        zmin = fp.min_depth_m
        zmax = bottom - fp.min_height_above_bottom_m
        target = min(zmax - 0.3, max(zmin + 0.3, self._fdepth_home + self._fdepth_dev))
        vz = (target - self._fz) / fp.depth_response_s
        self._fvz = min(fp.max_vertical_speed_mps, max(-fp.max_vertical_speed_mps, vz))
        self._fz = min(zmax, max(zmin, self._fz + self._fvz * h))

        cn, ce = self.current_velocity()
        self._fx += (self._fspeed * math.cos(self._fpsi) + cn) * h
        self._fy += (self._fspeed * math.sin(self._fpsi) + ce) * h
        beat_hz = fp.tail_beat_base_hz + fp.tail_beat_per_body_length * self._fspeed / self._length
        self._fphase = (self._fphase + _TWO_PI * beat_hz * h) % _TWO_PI


def relative_truth(world: World, intrinsics: CameraIntrinsics = NOMINAL_PRO_CAMERA) -> RelativeTruth:
    """Ground truth of the fish relative to the camera at the world's current time."""
    cfg = world.config
    return truth_from_states(
        world.vehicle,
        world.fish,
        t_s=world.time_s,
        camera_offset_m=cfg.camera_forward_offset_m,
        intrinsics=intrinsics,
        visibility_limit_m=cfg.visibility_limit_m,
        min_view_range_m=cfg.min_view_range_m,
    )


def sensors(world: World) -> Telemetry:
    """What the vehicle would report now: true values plus small seeded noise.

    A pure function of the world's state: the noise comes from a generator keyed by the seed and the
    sim time, so calling it twice at the same instant gives the same reading.
    """
    cfg = world.config
    veh = world.vehicle
    t = world.time_s
    bias = np.random.default_rng([cfg.seed, 0x5E, 0]).normal(size=6).tolist()
    n = np.random.default_rng([cfg.seed, 0x5E, 1, int(round(t * 1e6))]).normal(size=7).tolist()
    heading = (veh.heading_deg + 0.5 * bias[0] + 0.3 * n[0]) % 360.0
    pitch = 0.4 * math.sin(_TWO_PI * 0.13 * t + 3.0 * bias[1]) + 0.1 * n[1]
    roll = 0.3 * math.sin(_TWO_PI * 0.21 * t + 3.0 * bias[2]) + 0.1 * n[2]
    depth_meas = veh.depth_m + 0.005 * n[3]
    pressure = depth_meas * RHO_FRESH_KG_M3 * G_M_S2 / 100.0
    temp = cfg.water_temp_c + 0.3 * bias[3] - 0.1 * veh.depth_m + 0.02 * n[4]
    load = (abs(veh.thrust_port) + abs(veh.thrust_starboard) + abs(veh.thrust_vertical)) / 3.0
    volts = cfg.tether_voltage_v - 2.0 * load - 0.5 * veh.lights + 0.1 * n[5]
    humidity = 20.0 + 2.0 * bias[4] + 0.2 * n[6]
    return Telemetry(
        heading_deg=heading,
        pitch_deg=pitch,
        roll_deg=roll,
        depth_m=pressure * 100.0 / (RHO_FRESH_KG_M3 * G_M_S2),
        pressure_mbar=pressure,
        water_temp_c=temp,
        tether_voltage_v=volts,
        humidity_pct=humidity,
        power_available_pct=100.0,
    )
