"""Camera renderer for the simulated world: a largemouth bass in a murky, backscattering lake.

Everything is rendered through the pinhole model of :class:`~hwlink.camera_model.CameraIntrinsics`
(lens distortion is ignored), so feature sizes in the image follow ``l = f·L / D`` exactly, with ``D``
the distance of the fish's plane from the camera along the optical axis.

The fish is two planar textured templates (body and caudal fin) in the vertical plane through its body
axis, warped into the image with the homography given by the fish pose and the camera; the caudal fin is
hinged at the caudal peduncle and swings with the tail-beat phase. See ``docs/simulator.md``.

Frames are a pure function of ``(seed, config, vehicle, fish, t_s, bottom_depth)``: the renderer's
caches (fish templates, seaweed tiles, noise bank) only save work and never change the output.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from hwlink.camera_model import CameraIntrinsics
from hwlink.sim.world import (
    DEFAULT_CAMERA_OFFSET_M,
    FISH_GEOMETRY,
    FishGeometry,
    FishState,
    VehicleState,
    World,
    camera_pose,
)

logger = logging.getLogger(__name__)

_TEMPLATE_BASE_RES_M = 0.0005  # finest template level: 0.5 mm per template pixel
_TEMPLATE_LEVELS = 4  # 0.5, 1, 2, 4 mm
_TEMPLATE_SUPERSAMPLE = 2
_TEMPLATE_CACHE_MAX = 16
_WEED_TILE_M = 4.0
_WEED_TILE_CACHE_MAX = 512
_WEED_POINTS = 8
_BG_LOWRES = (80, 60)  # (width, height) of the low-frequency background grid

# BGR albedos
_DORSAL_DARK = (0.20, 0.30, 0.27)
_DORSAL = (0.28, 0.42, 0.38)
_FLANK = (0.40, 0.54, 0.50)
_BELLY = (0.58, 0.66, 0.64)
_BELLY_EDGE = (0.62, 0.69, 0.67)
_BAND = (0.12, 0.16, 0.15)
_FIN_MEMBRANE = (0.40, 0.50, 0.46)
_TAIL_BAND = (0.10, 0.13, 0.12)
_TAIL_STRIPE = (0.22, 0.28, 0.26)
_EYE_IRIS = (0.06, 0.08, 0.08)
_EYE_RING = (0.20, 0.33, 0.38)
_WEED = (0.10, 0.26, 0.13)


@dataclass(frozen=True)
class RenderConfig:
    """Appearance parameters. Grey levels are on the 0…255 output scale."""

    attenuation_per_m: float = 0.35  # beam attenuation c: object contrast ∝ exp(−c·range)
    max_object_range_m: float = 8.0  # fish farther than this are not drawn at all
    background_level: float = 100.0  # veiling light (backscatter) at 2 m depth, lights off
    water_tint_bgr: tuple[float, float, float] = (0.86, 1.0, 0.80)
    fish_tint_bgr: tuple[float, float, float] = (1.0, 1.02, 0.90)
    exposure: float = 150.0  # grey level of a white (albedo 1) surface at unit irradiance
    ambient_depth_decay_per_m: float = 0.12  # daylight falls off with depth (1.0 at 2 m)
    lights_gain: float = 0.8  # extra irradiance of full lights at 1 m (inverse-square)
    lights_cap: float = 1.2  # the lights' irradiance never exceeds this
    lights_backscatter: float = 10.0  # grey levels the lights add to the centre of the background
    background_variation: float = 0.035  # relative amplitude of the slowly drifting background blotches
    snow_count: int = 6000
    snow_brightness: float = 240.0  # splat energy (grey levels × pixels) of a near, large speck
    snow_box_m: tuple[float, float, float] = (8.0, 8.0, 4.0)
    snow_max_range_m: float = 5.0
    seaweed_clumps_per_m2: float = 0.35
    seaweed_height_m: tuple[float, float] = (0.3, 1.4)
    seaweed_range_m: float = 6.5
    floor_albedo_bgr: tuple[float, float, float] = (0.16, 0.24, 0.25)
    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0  # Gaussian sensor noise, grey levels
    noise_bank_size: int = 4
    noise_pad_px: int = 32
    frame_rate_hz: float = 20.0  # noise frames are chosen by round(t_s·frame_rate_hz)


@dataclass(frozen=True)
class _TemplateLevel:
    res_m: float
    a0_m: float  # axis coordinate of the template's left edge
    h0_m: float  # vertical coordinate (down) of the template's top edge
    image: np.ndarray  # rows × cols × 4 float32: premultiplied B, G, R albedo and alpha

    @property
    def extent(self) -> tuple[float, float, float, float]:
        rows, cols = self.image.shape[:2]
        return self.a0_m, self.a0_m + cols * self.res_m, self.h0_m, self.h0_m + rows * self.res_m


def _coverage_1d(x: np.ndarray, res: float, lo: float, hi: float) -> np.ndarray:
    """Fraction of each cell [x − res/2, x + res/2] inside [lo, hi]."""
    return np.clip((np.minimum(x + res / 2.0, hi) - np.maximum(x - res / 2.0, lo)) / res, 0.0, 1.0)


def _lerp(a: np.ndarray, b: tuple[float, ...] | np.ndarray, t: np.ndarray) -> np.ndarray:
    return a + (np.asarray(b, dtype=np.float64) - a) * t[..., None]


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """A smooth random field: a ``cells`` grid of standard normals upsampled (bicubic) to ``shape``."""
    coarse = rng.standard_normal((max(2, cells[0]), max(2, cells[1]))).astype(np.float32)
    return cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC).astype(np.float64)


def _grid(
    extent_a: tuple[float, float], extent_h: tuple[float, float], res: float
) -> tuple[np.ndarray, np.ndarray]:
    cols = round((extent_a[1] - extent_a[0]) / res)
    rows = round((extent_h[1] - extent_h[0]) / res)
    a = extent_a[0] + (np.arange(cols) + 0.5) * res
    h = extent_h[0] + (np.arange(rows) + 0.5) * res
    return a[None, :], h[:, None]


def _padded_extent(lo: float, hi: float) -> tuple[float, float]:
    """Extend [lo, hi] by one coarsest pixel each side and to a whole number of coarsest pixels."""
    coarse = _TEMPLATE_BASE_RES_M * 2 ** (_TEMPLATE_LEVELS - 1)
    n = math.ceil((hi - lo) / coarse) + 2
    return lo - coarse, lo - coarse + n * coarse


def _downsample(fine: np.ndarray, res: float, a0: float, h0: float) -> _TemplateLevel:
    img = cv2.resize(
        fine.astype(np.float32),
        (fine.shape[1] // _TEMPLATE_SUPERSAMPLE, fine.shape[0] // _TEMPLATE_SUPERSAMPLE),
        interpolation=cv2.INTER_AREA,
    )
    return _TemplateLevel(res, a0, h0, np.ascontiguousarray(img))


def _template_res(level: int) -> float:
    return _TEMPLATE_BASE_RES_M * 2.0**level


def _body_extents(length: float, geom: FishGeometry) -> tuple[tuple[float, float], tuple[float, float]]:
    dmax = geom.body_depth_frac * length
    ext_a = _padded_extent(geom.pivot_s(length) - 0.002, geom.snout_s(length))
    ext_h = _padded_extent(-(0.52 * dmax + 0.09 * length), 0.48 * dmax + 0.06 * length)
    return ext_a, ext_h


def _tail_extents(
    length: float, tail_len: float, geom: FishGeometry
) -> tuple[tuple[float, float], tuple[float, float]]:
    edge = geom.fin_half_height_per_tail_len * tail_len
    return _padded_extent(-0.003, geom.fin_len_frac * length), _padded_extent(-edge, edge)


def _body_template(
    length: float, band_w: float, geom: FishGeometry, rng: np.random.Generator, out_res: float
) -> _TemplateLevel:
    """The body from snout to the caudal-fin hinge (plus 2 mm of overlap), axis coordinate ``s`` forward.

    Rendered analytically at ``out_res / 2`` and area-averaged to ``out_res``; the random texture is
    defined on a fixed physical grid, so every resolution shows the same fish.
    """
    L = length
    snout = geom.snout_s(L)
    dmax = geom.body_depth_frac * L
    hp = geom.peduncle_half_depth_frac * L
    ext_a, ext_h = _body_extents(L, geom)
    res = out_res / _TEMPLATE_SUPERSAMPLE
    s, h = _grid(ext_a, ext_h, res)
    shape = (h.shape[0], s.shape[1])

    x = snout - s  # distance from the snout
    xp = geom.band_end_frac * L
    u = np.clip(x / xp, 0.0, 1.0)
    # fusiform outline: deepest at 35 % of the way to the peduncle, tapering to the peduncle depth
    u_max = 0.35
    head = np.sin(0.5 * np.pi * np.clip(u / u_max, 0.0, 1.0)) ** 0.75
    tail = ((1.0 - np.clip(u, u_max, 1.0)) / (1.0 - u_max)) ** 1.2
    frac = np.where(u <= u_max, head, 1.0)
    d_up = np.where(u <= u_max, 0.52 * dmax * frac, hp + (0.52 * dmax - hp) * tail)
    d_lo = np.where(u <= u_max, 0.48 * dmax * frac, hp + (0.48 * dmax - hp) * tail)
    in_x = (x >= 0.0) & (x <= xp + 0.002)
    body = (in_x & (h >= -d_up) & (h <= d_lo)).astype(np.float64)

    rho = np.where(h < 0.0, h / np.maximum(d_up, 1e-6), h / np.maximum(d_lo, 1e-6))
    knots = np.array([-1.0, -0.4, 0.1, 0.55, 1.0])
    palette = np.array([_DORSAL_DARK, _DORSAL, _FLANK, _BELLY, _BELLY_EDGE])
    rho_c = np.clip(rho, -1.0, 1.0)
    col = np.stack([np.interp(rho_c, knots, palette[:, k]) for k in range(3)], axis=-1)

    # uneven reflectance of the scales: smooth mottling and a few soft highlights
    cells = (round((ext_h[1] - ext_h[0]) / 0.015) + 2, round((ext_a[1] - ext_a[0]) / 0.015) + 2)
    mottle = _smooth_noise(rng, shape, cells)
    shade = 1.0 + 0.07 * mottle
    for _ in range(3):
        cx = snout - rng.uniform(0.2, 0.7) * L
        cz = rng.choice([-1.0, 1.0]) * rng.uniform(0.25, 0.6) * 0.5 * dmax
        rad = rng.uniform(0.02, 0.045) * L / 0.35
        shade = shade + 0.12 * np.exp(-((s - cx) ** 2 + (h - cz) ** 2) / (2.0 * rad**2))
    col = col * shade[..., None]

    # eye, mouth, gill-cover edge
    ex, eh, er = 0.075 * L, -0.035 * L, 0.022 * L
    de = np.sqrt((x - ex) ** 2 + (h - eh) ** 2)
    col = _lerp(col, _EYE_RING, ((de < er) & (de >= 0.55 * er)).astype(np.float64))
    col = _lerp(col, _EYE_IRIS, (de < 0.55 * er).astype(np.float64))
    p0 = np.array([0.0, 0.015 * L])
    p1 = np.array([0.14 * L, 0.005 * L])
    seg = p1 - p0
    tt = np.clip(((x - p0[0]) * seg[0] + (h - p0[1]) * seg[1]) / float(seg @ seg), 0.0, 1.0)
    dm = np.hypot(x - (p0[0] + tt * seg[0]), h - (p0[1] + tt * seg[1]))
    col = col * (1.0 - 0.45 * (dm < 0.003 * L))[..., None]
    xg = 0.235 * L + 0.05 * L * (h / (0.5 * dmax)) ** 2
    gill = (np.abs(x - xg) < 0.003 * L) & (np.abs(h) < 0.85 * np.minimum(d_up, d_lo))
    col = col * (1.0 - 0.3 * gill)[..., None]

    # the lateral band: exactly band_w wide, 60 % of the length, analytic edge coverage
    half_band = (geom.band_end_frac - geom.band_start_frac) * L / 2.0
    cov = _coverage_1d(h, res, -band_w / 2.0, band_w / 2.0) * _coverage_1d(s, res, -half_band, half_band)
    band_col = np.asarray(_BAND) * (1.0 + 0.03 * mottle)[..., None]
    col = col + (band_col - col) * cov[..., None]

    # translucent fins outside the body outline
    fin_a = np.zeros(shape)

    def hump(x0: float, x1: float, height: float) -> np.ndarray:
        t = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
        return np.where((x >= x0) & (x <= x1), height * np.sin(np.pi * t) ** 0.7, 0.0)

    dorsal = np.maximum(hump(0.30 * L, 0.56 * L, 0.085 * L), hump(0.55 * L, 0.80 * L, 0.075 * L))
    fin_a = np.where((h < -d_up) & (h >= -d_up - dorsal), 0.55, fin_a)
    ventral = np.maximum(hump(0.62 * L, 0.80 * L, 0.055 * L), hump(0.30 * L, 0.42 * L, 0.045 * L))
    fin_a = np.where((h > d_lo) & (h <= d_lo + ventral), 0.45, fin_a)
    fin_col = np.where((h < 0.0)[..., None], np.asarray(_DORSAL_DARK) * 1.1, np.asarray(_BELLY) * 0.9)
    fin_a = fin_a * (1.0 - body)

    alpha = body + fin_a
    premult = col * body[..., None] + fin_col * fin_a[..., None]
    fine = np.concatenate([premult, alpha[..., None]], axis=-1)
    return _downsample(fine, out_res, ext_a[0], ext_h[0])


def _tail_template(length: float, tail_len: float, geom: FishGeometry, out_res: float) -> _TemplateLevel:
    """The caudal fin, axis coordinate ``q`` backwards from the hinge at the band's rear end."""
    L = length
    fin_len = geom.fin_len_frac * L
    hp = geom.peduncle_half_depth_frac * L
    edge = geom.fin_half_height_per_tail_len * tail_len
    ext_a, ext_h = _tail_extents(L, tail_len, geom)
    res = out_res / _TEMPLATE_SUPERSAMPLE
    q, h = _grid(ext_a, ext_h, res)

    v = q / fin_len
    grow = 1.0 - (1.0 - np.clip(v / 0.3, 0.0, 1.0)) ** 2
    hf = hp + (edge - hp) * grow
    hf = hf * (1.0 - 0.3 * np.clip((v - 0.6) / 0.4, 0.0, 1.0) ** 2)  # rounded lobe tips
    trail = q <= fin_len * (0.82 + 0.18 * np.clip(np.abs(h) / edge, 0.0, 1.0) ** 1.3)
    inside = ((q >= -0.003) & (np.abs(h) <= hf) & trail).astype(np.float64)

    to_membrane = np.clip((v - 0.05) / 0.15, 0.0, 1.0) * np.ones_like(h)
    col = _lerp(
        np.broadcast_to(np.asarray(_FLANK), (*to_membrane.shape, 3)).copy(), _FIN_MEMBRANE, to_membrane
    )
    alpha = inside * (1.0 - 0.12 * to_membrane)

    for centre, width, height in geom.tail_stripes:
        cov = _coverage_1d(q, res, (centre - width / 2) * fin_len, (centre + width / 2) * fin_len)
        cov = cov * _coverage_1d(h, res, -height * tail_len / 2.0, height * tail_len / 2.0) * inside
        col = col + (np.asarray(_TAIL_STRIPE) - col) * cov[..., None]
        alpha = alpha + (0.95 - alpha) * cov * (alpha < 0.95)

    # the dark base band: exactly tail_len tall (the fin is taller there by construction)
    v0, v1 = geom.tail_band_v
    cov = _coverage_1d(q, res, v0 * fin_len, v1 * fin_len) * _coverage_1d(
        h, res, -tail_len / 2.0, tail_len / 2.0
    )
    col = col + (np.asarray(_TAIL_BAND) - col) * cov[..., None]
    alpha = alpha + (1.0 - alpha) * cov

    fine = np.concatenate([col * alpha[..., None], alpha[..., None]], axis=-1)
    return _downsample(fine, out_res, ext_a[0], ext_h[0])


def _hash32(*values: int) -> int:
    h = 0x811C9DC5
    for v in values:
        h = ((h ^ (v & 0xFFFFFFFF)) * 0x01000193) & 0xFFFFFFFF
        h ^= h >> 15
        h = (h * 0x2C1B3C6D) & 0xFFFFFFFF
        h ^= h >> 12
    return h


class Renderer:
    """Renders 8-bit BGR frames of the simulated scene through a pinhole camera.

    ``seed`` drives every random element of the picture (background blotches, marine snow, seaweed
    layout, the fish's mottling, sensor noise); it is independent of the world's seed.
    """

    def __init__(self, intrinsics: CameraIntrinsics, seed: int, config: RenderConfig | None = None) -> None:
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        self._intr = intrinsics
        self._seed = int(seed)
        self._cfg = config if config is not None else RenderConfig()
        if any(abs(d) > 0.0 for d in intrinsics.distortion):
            logger.warning(
                "Renderer ignores lens distortion %s: rendering an ideal pinhole", intrinsics.distortion
            )
        self._K = intrinsics.matrix()
        self._fish_cache: dict[tuple[int, int, int], dict[tuple[str, int], _TemplateLevel]] = {}
        self._weed_cache: dict[tuple[int, int], np.ndarray] = {}
        bg_ss, snow_ss, noise_ss = np.random.SeedSequence([self._seed, 0x2E4D]).spawn(3)
        self._init_background(np.random.default_rng(bg_ss))
        self._init_snow(np.random.default_rng(snow_ss))
        self._init_noise(np.random.default_rng(noise_ss))

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intr

    @property
    def config(self) -> RenderConfig:
        return self._cfg

    # ---- setup ---------------------------------------------------------------------------------

    def _init_background(self, rng: np.random.Generator) -> None:
        intr = self._intr
        lw, lh = _BG_LOWRES
        uu = (np.arange(lw) + 0.5) * intr.width / lw - 0.5
        vv = (np.arange(lh) + 0.5) * intr.height / lh - 0.5
        xn = ((uu - intr.cx) / intr.fx)[None, :] * np.ones((lh, 1))
        yn = ((vv - intr.cy) / intr.fy)[:, None] * np.ones((1, lw))
        self._bg_yn = yn
        self._bg_ray_norm = np.sqrt(1.0 + xn**2 + yn**2)
        v01 = ((vv + 0.5) / intr.height)[:, None] * np.ones((1, lw))
        r2 = ((uu - intr.cx) / (intr.width / 2.0))[None, :] ** 2 + ((vv - intr.cy) / (intr.height / 2.0))[
            :, None
        ] ** 2
        self._bg_pattern = 1.0 + 0.25 * (1.0 - v01) ** 1.5 + 0.10 * np.exp(-r2 / 0.3) - 0.08 * r2
        self._bg_glow = np.exp(-r2 / 0.6)
        self._bg_fields = np.stack([_smooth_noise(rng, (lh, lw), (5, 7)) for _ in range(3)])
        self._bg_omega = rng.uniform(2.0 * math.pi / 60.0, 2.0 * math.pi / 15.0, size=3)
        self._bg_phase = rng.uniform(0.0, 2.0 * math.pi, size=3)

    def _init_snow(self, rng: np.random.Generator) -> None:
        n = max(0, int(self._cfg.snow_count))
        box = np.asarray(self._cfg.snow_box_m, dtype=np.float64)
        self._snow_box = box
        self._snow_p0 = rng.uniform(-box / 2.0, box / 2.0, size=(n, 3))
        drift_dir = rng.uniform(0.0, 2.0 * math.pi)
        drift = np.array([math.cos(drift_dir), math.sin(drift_dir), 0.0]) * 0.01
        vel = drift + rng.normal(0.0, 0.003, size=(n, 3))
        vel[:, 2] += 0.002  # slow sinking
        self._snow_vel = vel
        self._snow_wamp = rng.uniform(0.002, 0.012, size=(n, 3))
        self._snow_womega = rng.uniform(0.3, 1.2, size=(n, 1))
        self._snow_wphase = rng.uniform(0.0, 2.0 * math.pi, size=(n, 3))
        self._snow_radius = np.exp(rng.uniform(math.log(0.0004), math.log(0.0025), size=n))
        self._snow_bright = rng.uniform(0.4, 1.0, size=n)

    def _init_noise(self, rng: np.random.Generator) -> None:
        cfg = self._cfg
        pad = max(1, int(cfg.noise_pad_px))
        nb = max(1, int(cfg.noise_bank_size))
        shape = (nb, self._intr.height + pad, self._intr.width + pad, 3)
        bank = rng.standard_normal(size=shape, dtype=np.float32)
        bank *= np.float32(cfg.noise_sigma)
        bank += np.float32(0.5)  # rounding offset for the final truncation to uint8
        self._noise_bank = bank
        self._noise_pad = pad

    # ---- caches --------------------------------------------------------------------------------

    def _template(self, fish: FishState, piece: str, level: int) -> _TemplateLevel:
        """The ``piece`` ("body" or "tail") template of this fish at pyramid ``level``, built on demand."""
        key = (round(fish.length_m * 1e6), round(fish.tail_len_m * 1e6), round(fish.body_line_w_m * 1e6))
        levels = self._fish_cache.get(key)
        if levels is None:
            if len(self._fish_cache) >= _TEMPLATE_CACHE_MAX:
                self._fish_cache.clear()
            levels = self._fish_cache[key] = {}
        hit = levels.get((piece, level))
        if hit is not None:
            return hit
        res = _template_res(level)
        if piece == "body":
            rng = np.random.default_rng([self._seed, 0xF15, *key])
            tpl = _body_template(fish.length_m, fish.body_line_w_m, FISH_GEOMETRY, rng, res)
        else:
            tpl = _tail_template(fish.length_m, fish.tail_len_m, FISH_GEOMETRY, res)
        levels[(piece, level)] = tpl
        logger.debug("built %s template level %d for fish %s", piece, level, key)
        return tpl

    def _weed_tile(self, i: int, j: int) -> np.ndarray:
        """Fronds of one 4 m × 4 m tile: columns x, y, height, width, amp, omega, phase, dir_x, dir_y,
        lean_x, lean_y, shade."""
        hit = self._weed_cache.get((i, j))
        if hit is not None:
            return hit
        if len(self._weed_cache) >= _WEED_TILE_CACHE_MAX:
            self._weed_cache.clear()
        cfg = self._cfg
        rng = np.random.default_rng([self._seed, 0x5EA, i + 2**31, j + 2**31])
        n_clumps = int(rng.poisson(cfg.seaweed_clumps_per_m2 * _WEED_TILE_M**2))
        rows = []
        for _ in range(n_clumps):
            cx, cy = rng.uniform(0.0, _WEED_TILE_M, size=2) + np.array([i, j]) * _WEED_TILE_M
            tall = rng.uniform(*cfg.seaweed_height_m)
            for _ in range(int(rng.integers(2, 7))):
                sway_dir = rng.uniform(0.0, 2.0 * math.pi)
                lean = rng.normal(0.0, 0.08, size=2)
                rows.append(
                    [
                        cx + rng.normal(0.0, 0.12),
                        cy + rng.normal(0.0, 0.12),
                        tall * rng.uniform(0.6, 1.0),
                        rng.uniform(0.012, 0.035),
                        rng.uniform(0.03, 0.12),
                        rng.uniform(0.5, 1.3),
                        rng.uniform(0.0, 2.0 * math.pi),
                        math.cos(sway_dir),
                        math.sin(sway_dir),
                        lean[0],
                        lean[1],
                        rng.uniform(0.7, 1.3),
                    ]
                )
        tile = np.asarray(rows, dtype=np.float64).reshape(-1, 12)
        self._weed_cache[(i, j)] = tile
        return tile

    # ---- public API ----------------------------------------------------------------------------

    def prepare(self, fish: FishState) -> None:
        """Build every template of ``fish`` now. They are otherwise built the first time the fish is seen
        at each distance, and the finest (the fish close to the camera) takes most of a second: a live
        simulator would stall its camera stream for that long in the middle of a dive."""
        for level in range(_TEMPLATE_LEVELS):
            for piece in ("body", "tail"):
                self._template(fish, piece, level)

    def render(self, world: World) -> np.ndarray:
        """The camera frame for the world's current state (H×W×3 uint8 BGR, C-contiguous)."""
        return self.render_scene(
            world.vehicle,
            world.fish,
            world.time_s,
            world.config.bottom_depth_m,
            camera_offset_m=world.config.camera_forward_offset_m,
        )

    def render_scene(
        self,
        vehicle: VehicleState,
        fish: FishState | None,
        t_s: float,
        bottom_depth: float,
        *,
        camera_offset_m: float = DEFAULT_CAMERA_OFFSET_M,
    ) -> np.ndarray:
        """Render an arbitrary scene: a vehicle pose, one fish (or ``None``), a time and the lake depth."""
        cfg = self._cfg
        rot, cam = camera_pose(vehicle, camera_offset_m)
        cam_depth = float(cam[2])
        amb = self._ambient(cam_depth)
        img = self._background(cam_depth, vehicle.lights, bottom_depth, t_s, amb)

        fish_dist = self._fish_distance(fish, rot, cam) if fish is not None else None
        split = fish_dist if fish_dist is not None else math.inf

        snow_idx, snow_val, snow_z = self._snow(rot, cam, vehicle.lights, t_s, amb)
        weeds = self._weeds(img, rot, cam, bottom_depth, vehicle.lights, t_s)

        far = snow_z > split
        self._splat(img, snow_idx[far], snow_val[far])
        for dist, poly, colour in weeds:
            if dist > split:
                cv2.fillPoly(img, [poly], colour, lineType=cv2.LINE_8, shift=4)
        if fish is not None and fish_dist is not None:
            self._draw_fish(img, fish, rot, cam, fish_dist, vehicle.lights, amb)
        for dist, poly, colour in weeds:
            if dist <= split:
                cv2.fillPoly(img, [poly], colour, lineType=cv2.LINE_8, shift=4)
        self._splat(img, snow_idx[~far], snow_val[~far])

        if cfg.blur_sigma_px > 0.0:
            k = 2 * max(1, math.ceil(2.5 * cfg.blur_sigma_px)) + 1
            cv2.GaussianBlur(img, (k, k), cfg.blur_sigma_px, dst=img)
        m = round(t_s * cfg.frame_rate_hz)
        key = _hash32(self._seed, m & 0xFFFFFFFF, (m >> 32) & 0xFFFFFFFF)
        bank = self._noise_bank[key % self._noise_bank.shape[0]]
        oy = (key >> 8) % self._noise_pad
        ox = (key >> 16) % self._noise_pad
        img += bank[oy : oy + self._intr.height, ox : ox + self._intr.width]
        np.clip(img, 0.0, 255.0, out=img)
        return img.astype(np.uint8)

    # ---- scene parts ---------------------------------------------------------------------------

    def _ambient(self, depth: float) -> float:
        return float(np.clip(math.exp(-self._cfg.ambient_depth_decay_per_m * (depth - 2.0)), 0.25, 1.6))

    def _irradiance(self, amb: float, lights: float, dist: float | np.ndarray) -> float | np.ndarray:
        cfg = self._cfg
        return amb + np.minimum(cfg.lights_gain * lights / np.maximum(dist, 0.05) ** 2, cfg.lights_cap)

    def _background(
        self, cam_depth: float, lights: float, bottom: float, t_s: float, amb: float
    ) -> np.ndarray:
        cfg = self._cfg
        wobble = np.sin(self._bg_omega * t_s + self._bg_phase)
        field = self._bg_pattern + cfg.background_variation * np.tensordot(wobble, self._bg_fields, axes=1)
        level = cfg.background_level * amb * field + cfg.lights_backscatter * lights * self._bg_glow
        low = level[..., None] * np.asarray(cfg.water_tint_bgr)
        height = bottom - cam_depth
        if height > 0.0:
            yn = self._bg_yn
            hits = yn > 1e-6
            ell = np.where(hits, height / np.maximum(yn, 1e-6) * self._bg_ray_norm, np.inf)
            trans = np.exp(-cfg.attenuation_per_m * ell)
            amb_b = self._ambient(bottom)
            irr = self._irradiance(amb_b, lights, np.where(hits, ell, 1e6))
            floor = np.asarray(cfg.floor_albedo_bgr) * cfg.exposure * np.asarray(irr)[..., None]
            low = low + (floor - low) * trans[..., None]
        return cv2.resize(
            low.astype(np.float32), (self._intr.width, self._intr.height), interpolation=cv2.INTER_LINEAR
        )

    def _snow(
        self, rot: np.ndarray, cam: np.ndarray, lights: float, t_s: float, amb: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat pixel indices, BGR increments and camera distances of the marine-snow splats.

        Particles live in a world-aligned box centred on the camera that wraps around (so the density
        is uniform wherever the vehicle goes); each drifts, sinks and wobbles slowly and smoothly.
        """
        cfg = self._cfg
        intr = self._intr
        empty = (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))
        if self._snow_p0.shape[0] == 0:
            return empty
        box = self._snow_box
        half = box / 2.0
        p = self._snow_p0 + self._snow_vel * t_s
        p += self._snow_wamp * np.sin(self._snow_womega * t_s + self._snow_wphase)
        d = np.mod(p - cam + half, box) - half
        pc = d @ rot.T
        z = pc[:, 2]
        u = intr.fx * pc[:, 0] / np.maximum(z, 1e-6) + intr.cx
        v = intr.fy * pc[:, 1] / np.maximum(z, 1e-6) + intr.cy
        ok = (z > 0.12) & (z < cfg.snow_max_range_m)
        ok &= (u >= 1.0) & (u < intr.width - 2.0) & (v >= 1.0) & (v < intr.height - 2.0)
        if not np.any(ok):
            return empty
        u, v, z, d = u[ok], v[ok], z[ok], d[ok]
        dist = np.linalg.norm(pc[ok], axis=1)
        radius, bright = self._snow_radius[ok], self._snow_bright[ok]
        fade = np.clip(np.min(half - np.abs(d), axis=1) / 0.4, 0.0, 1.0)
        size_px = intr.fx * radius / z
        irr = self._irradiance(amb, lights, z)
        amp = cfg.snow_brightness * bright * np.exp(-cfg.attenuation_per_m * z) * irr * fade
        amp = amp * np.clip(size_px / 0.4, 0.4, 1.0)
        # bilinear splat, plus a ring of neighbours for the large (near) specks
        u0 = np.floor(u).astype(np.int64)
        v0 = np.floor(v).astype(np.int64)
        fu, fv = u - u0, v - v0
        w = intr.width
        idx = [v0 * w + u0, v0 * w + u0 + 1, (v0 + 1) * w + u0, (v0 + 1) * w + u0 + 1]
        vals = [amp * (1 - fu) * (1 - fv), amp * fu * (1 - fv), amp * (1 - fu) * fv, amp * fu * fv]
        depth = [dist, dist, dist, dist]
        big = size_px > 1.2
        if np.any(big):
            ub = np.rint(u[big]).astype(np.int64)
            vb = np.rint(v[big]).astype(np.int64)
            ab, zb = 0.5 * amp[big], dist[big]
            for du, dv in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                idx.append((vb + dv) * w + ub + du)
                vals.append(ab)
                depth.append(zb)
        flat_idx = np.concatenate(idx)
        vals_all = np.concatenate(vals)
        depth_all = np.concatenate(depth)
        colour = np.array([1.0, 1.0, 0.96])
        return flat_idx, vals_all[:, None] * colour, depth_all

    @staticmethod
    def _splat(img: np.ndarray, idx: np.ndarray, val: np.ndarray) -> None:
        if idx.size:
            np.add.at(img.reshape(-1, 3), idx, val.astype(np.float32))

    def _weeds(
        self, img: np.ndarray, rot: np.ndarray, cam: np.ndarray, bottom: float, lights: float, t_s: float
    ) -> list[tuple[float, np.ndarray, tuple[float, float, float]]]:
        """Seaweed fronds as (distance, polygon in 1/16 px, BGR colour), farthest first."""
        cfg = self._cfg
        intr = self._intr
        reach = cfg.seaweed_range_m
        hmax = cfg.seaweed_height_m[1]
        tan_v = (intr.height / 2.0) / intr.fy
        tan_h = (intr.width / 2.0) / intr.fx
        if bottom - cam[2] - hmax > reach * tan_v:
            return []
        i0, i1 = math.floor((cam[0] - reach) / _WEED_TILE_M), math.floor((cam[0] + reach) / _WEED_TILE_M)
        j0, j1 = math.floor((cam[1] - reach) / _WEED_TILE_M), math.floor((cam[1] + reach) / _WEED_TILE_M)
        tiles = [self._weed_tile(i, j) for i in range(i0, i1 + 1) for j in range(j0, j1 + 1)]
        data = np.concatenate(tiles) if tiles else np.zeros((0, 12))
        if data.shape[0] == 0:
            return []
        fwd_vec, right_vec = rot[2, :2], rot[0, :2]
        rel = data[:, :2] - cam[:2]
        fwd = rel @ fwd_vec
        lat = rel @ right_vec
        top_below = bottom - data[:, 2] - cam[2]
        sel = (fwd > 0.3) & (fwd < reach) & (np.abs(lat) < fwd * tan_h + 0.5)
        sel &= top_below < fwd * tan_v + 0.2
        data = data[sel]
        if data.shape[0] == 0:
            return []
        uu = np.linspace(0.0, 1.0, _WEED_POINTS)[None, :]
        sway = data[:, 4:5] * uu**2 * np.sin(data[:, 5:6] * t_s + data[:, 6:7] - 2.0 * uu)
        px = data[:, 0:1] + data[:, 7:8] * sway + data[:, 9:10] * uu
        py = data[:, 1:2] + data[:, 8:9] * sway + data[:, 10:11] * uu
        pz = bottom + 0.05 - (data[:, 2:3] + 0.05) * uu
        pts = np.stack([px, py, np.broadcast_to(pz, px.shape)], axis=-1) - cam
        pc = pts @ rot.T  # n × K × 3
        z = pc[..., 2]
        keep = np.all(z > 0.15, axis=1)
        if not np.any(keep):
            return []
        data, pc, z = data[keep], pc[keep], z[keep]
        u = intr.fx * pc[..., 0] / z + intr.cx
        v = intr.fy * pc[..., 1] / z + intr.cy
        half_w = np.maximum(0.5, 0.5 * intr.fx * data[:, 3:4] * (1.0 - 0.6 * uu) / z)
        tu = np.gradient(u, axis=1)
        tv = np.gradient(v, axis=1)
        norm = np.maximum(np.hypot(tu, tv), 1e-9)
        nu, nv = -tv / norm, tu / norm
        left = np.stack([u + nu * half_w, v + nv * half_w], axis=-1)
        right = np.stack([u - nu * half_w, v - nv * half_w], axis=-1)[:, ::-1]
        polys = np.rint(np.concatenate([left, right], axis=1) * 16.0)
        polys = np.clip(polys, -(2**24), 2**24).astype(np.int32)
        mid = _WEED_POINTS // 2
        dist = np.linalg.norm(pc[:, mid, :], axis=1)
        trans = np.exp(-cfg.attenuation_per_m * dist)
        amb_b = self._ambient(bottom)
        irr = np.asarray(self._irradiance(amb_b, lights, dist))
        albedo = np.asarray(_WEED)[None, :] * data[:, 11:12]
        radiance = albedo * cfg.exposure * irr[:, None] * np.asarray(cfg.fish_tint_bgr)
        us = np.clip(np.rint(u[:, mid]), 0, intr.width - 1).astype(np.int64)
        vs = np.clip(np.rint(v[:, mid]), 0, intr.height - 1).astype(np.int64)
        veil = img[vs, us].astype(np.float64)
        colour = radiance * trans[:, None] + veil * (1.0 - trans[:, None])
        order = np.argsort(-dist, kind="stable")
        return [(float(dist[k]), polys[k], tuple(float(c) for c in colour[k])) for k in order]

    def _fish_distance(self, fish: FishState, rot: np.ndarray, cam: np.ndarray) -> float | None:
        """Distance of the fish's centre from the camera if it is worth drawing, else None."""
        pc = rot @ (fish.position() - cam)
        dist = float(np.linalg.norm(pc))
        if dist > self._cfg.max_object_range_m or pc[2] < -fish.length_m:
            return None
        return dist

    def _draw_fish(
        self,
        img: np.ndarray,
        fish: FishState,
        rot: np.ndarray,
        cam: np.ndarray,
        dist: float,
        lights: float,
        amb: float,
    ) -> None:
        cfg = self._cfg
        geom = FISH_GEOMETRY
        centre = fish.position()
        psi = fish.heading_rad
        axis = np.array([math.cos(psi), math.sin(psi), 0.0])
        beta = geom.tail_sway_rad(fish.tail_phase_rad)
        tail_dir = -np.array([math.cos(psi + beta), math.sin(psi + beta), 0.0])
        down_c = rot[:, 2]  # world down in camera coordinates
        trans = math.exp(-cfg.attenuation_per_m * dist)
        irr = float(self._irradiance(amb, lights, dist))
        gain = (cfg.exposure * irr * np.asarray(cfg.fish_tint_bgr)).astype(np.float32)
        pieces = (
            (
                "tail",
                centre + geom.pivot_s(fish.length_m) * axis,
                tail_dir,
                _tail_extents(fish.length_m, fish.tail_len_m, geom),
            ),
            ("body", centre, axis, _body_extents(fish.length_m, geom)),
        )
        for piece, origin, direction, (ext_a, ext_h) in pieces:
            origin_c = rot @ (origin - cam)
            axis_c = rot @ direction
            corners = np.array([origin_c + a * axis_c + h * down_c for a in ext_a for h in ext_h])
            if np.min(corners[:, 2]) < 0.05:
                continue  # (partly) behind the camera
            normal = np.cross(axis_c, down_c)
            if abs(float(normal @ origin_c)) < 0.02 * float(np.linalg.norm(origin_c)):
                continue  # seen edge-on
            wanted = 0.9 * float(np.min(corners[:, 2])) / self._intr.fx
            level = 0
            while level + 1 < _TEMPLATE_LEVELS and _template_res(level + 1) <= wanted:
                level += 1
            tpl = self._template(fish, piece, level)
            self._warp_piece(img, origin_c, axis_c, down_c, corners, tpl, gain, trans)

    def _warp_piece(
        self,
        img: np.ndarray,
        origin_c: np.ndarray,
        axis_c: np.ndarray,
        down_c: np.ndarray,
        corners: np.ndarray,
        level: _TemplateLevel,
        gain: np.ndarray,
        trans: float,
    ) -> None:
        """Composite one planar template: out += t·(gain·premult − alpha·out) over its bounding box."""
        intr = self._intr
        uv = corners[:, :2] / corners[:, 2:3] * np.array([intr.fx, intr.fy]) + np.array([intr.cx, intr.cy])
        x0 = max(0, math.floor(float(uv[:, 0].min())))
        x1 = min(intr.width, math.ceil(float(uv[:, 0].max())) + 1)
        y0 = max(0, math.floor(float(uv[:, 1].min())))
        y1 = min(intr.height, math.ceil(float(uv[:, 1].max())) + 1)
        if x1 <= x0 or y1 <= y0:
            return
        res = level.res_m
        m = np.column_stack(
            [
                axis_c * res,
                down_c * res,
                origin_c + axis_c * (level.a0_m + 0.5 * res) + down_c * (level.h0_m + 0.5 * res),
            ]
        )
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        hom = shift @ self._K @ m
        warped = cv2.warpPerspective(
            level.image,
            hom,
            (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0.0, 0.0, 0.0, 0.0),
        )
        roi = img[y0:y1, x0:x1]
        t = np.float32(trans)
        roi += t * (warped[..., :3] * gain - warped[..., 3:4] * roi)
