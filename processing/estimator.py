"""The single-frame fish pose estimator (seed 000: Zhou & Clark, §4–5): one frame in, one
:class:`~processing.observation.Observation` out.

Pipeline (each stage a pure function in its own module; arrays are C-contiguous, images H×W, index
[row v, column u], pixel centres at integer coordinates):

====  ===========================  ===============================================================
 1    scaling (§4.1)               :mod:`processing.scaling` — H×W uint8 grey → float32 [0, 1]
 2    Gabor texture (§4.2)         :mod:`processing.gabor` — float32 at pyramid level ℓ → response
 3    threshold                    :func:`processing.segment.threshold` — response → uint8 0/1
 4    projection segmentation      :mod:`processing.segment` — rows (eqs. 7–8), then columns
 5    feature extraction (§4.3)    :mod:`processing.features` — lines (eq. 9), l_tail, l_body
 6    position (§5)                :mod:`processing.position` — eqs. 10–14
====  ===========================  ===============================================================

A frame rejected by stages 4–6 may still carry a :class:`~processing.observation.Blob` (not in the
paper; :mod:`processing.blob`): the largest region of the stage-3 mask, where an end-on fish is.

Stages 1–4 run at pyramid level ℓ (derived from the expected stripe width, :func:`design_gabor`);
stage 5 measures lengths on the full-resolution grey frame around the lines found at level ℓ.

Input contract (:func:`check_image`): an H×W×3 uint8 BGR or H×W uint8 grey frame, or the same in float32
/ float64 with values in [0, 1]; H×W must be the camera model's height × width. Anything else raises
``ValueError`` naming the problem. A frame without a fish (black, white, noise, water) gives
``Observation(found=False, stage=…, reason=…)``.

Everything that depends only on the configuration and the camera — the filter design, its kernel and
separable terms, the segmentation priors — is computed once by :func:`make_plan` into a frozen
:class:`EstimatorPlan` (its arrays read-only). :func:`estimate` memoises the plan per (config, camera)
(:func:`plan_for`); :meth:`EstimatorPlan.estimate` uses a plan directly.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from processing import features as feat
from processing import gabor, scaling, segment
from processing.blob import find_blob
from processing.config import NOMINAL_CAMERA, CameraModel, EstimatorConfig
from processing.observation import Line, Observation
from processing.position import estimate_position

__all__ = [
    "CameraModel",
    "NOMINAL_CAMERA",
    "EstimatorPlan",
    "Trace",
    "make_plan",
    "plan_for",
    "check_image",
    "check_window",
    "Window",
    "estimate",
    "estimate_with_trace",
    "stage_images",
]


@dataclass(frozen=True, slots=True)
class EstimatorPlan:
    """What depends only on (config, camera): build with :func:`make_plan`. Immutable."""

    config: EstimatorConfig
    camera: CameraModel
    design: gabor.GaborDesign
    kernel: np.ndarray
    """The complex Gabor kernel g (eq. 5) at level ℓ, complex128 (2h+1)², read-only."""
    terms: tuple[tuple[np.ndarray, np.ndarray], ...]
    """Separable terms (column, row) of the flipped real kernel: the fast path of eq. 6."""
    prior: segment.SegmentPrior
    width_table: feat.WidthTable
    """Blur correction of the body line's measured width (stage 5)."""

    @property
    def level(self) -> int:
        return self.design.level

    def estimate(self, image: np.ndarray) -> Observation:
        """Stages 1–6 on one frame."""
        return _run(image, self, None)


def make_plan(config: EstimatorConfig, camera: CameraModel) -> EstimatorPlan:
    """Design the filter for this camera and configuration and precompute its separable form."""
    design = gabor.design_gabor(config, camera)
    if camera.width >> design.level < 2 * design.half_size + 1 or camera.height >> design.level < 2 * design.half_size + 1:
        raise ValueError(
            f"camera {camera.width}×{camera.height} too small for the Gabor kernel at pyramid level {design.level}"
        )
    kernel = gabor.gabor_kernel(design)
    kernel.setflags(write=False)
    flipped = np.ascontiguousarray(np.real(kernel)[::-1, ::-1])
    terms = gabor.separable_terms(flipped, config.gabor.max_rank, config.gabor.svd_rel_tol)
    prior = segment.segment_prior(config, camera, design.level)
    table = feat.width_table(config.features.psf_sigma_px)
    table.w.setflags(write=False)
    table.s.setflags(write=False)
    return EstimatorPlan(
        config=config, camera=camera, design=design, kernel=kernel, terms=terms, prior=prior, width_table=table
    )


@functools.lru_cache(maxsize=8)
def plan_for(config: EstimatorConfig, camera: CameraModel) -> EstimatorPlan:
    """:func:`make_plan`, memoised (a pure function of immutable arguments: the cache changes no result):
    the plan :func:`estimate` uses. Raises ``ValueError`` for a camera the filter cannot work on."""
    return make_plan(config, camera)


def check_image(image: object, camera: CameraModel) -> np.ndarray:
    """Validate a frame and return it as H×W×3 or H×W uint8 (C-contiguous).

    Raises ``ValueError`` for: not an ndarray; empty; wrong number of dimensions or channels; a dtype
    other than uint8/float32/float64; NaN or infinite values; float values outside [0, 1]; a size other
    than the camera model's.
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.size == 0:
        raise ValueError(f"image is empty (shape {image.shape})")
    if image.ndim == 3:
        if image.shape[2] == 1:
            image = image[:, :, 0]
        elif image.shape[2] != 3:
            raise ValueError(f"image must be H×W grey or H×W×3 BGR, got {image.shape[2]} channels (shape {image.shape})")
    elif image.ndim != 2:
        raise ValueError(f"image must be H×W grey or H×W×3 BGR, got shape {image.shape}")
    h, w = image.shape[:2]
    if (h, w) != (camera.height, camera.width):
        raise ValueError(f"image is {w}×{h} but the camera model is {camera.width}×{camera.height}")
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if image.dtype not in (np.float32, np.float64):
        raise ValueError(f"image dtype must be uint8, float32 or float64, got {image.dtype}")
    if not np.isfinite(image).all():
        raise ValueError("image contains NaN or infinite values")
    lo, hi = float(image.min()), float(image.max())
    if lo < 0.0 or hi > 1.0:
        raise ValueError(f"float image values must lie in [0, 1], got [{lo:.3g}, {hi:.3g}]")
    return np.ascontiguousarray(np.rint(image * 255.0).astype(np.uint8))


@dataclass(frozen=True)
class Trace:
    """The intermediate arrays of one run, for visualisation and tests (level-ℓ arrays unless said)."""

    level: int
    grey: np.ndarray
    """Full-resolution H×W uint8 greyscale."""
    small: np.ndarray
    """H'×W' uint8 greyscale at level ℓ."""
    scaled: np.ndarray
    """H'×W' float32 stage-1 output in [0, 1]."""
    response: np.ndarray
    """H'×W' float32 Gabor response (real part, phase P)."""
    mask: np.ndarray
    """H'×W' uint8 0/1 thresholded response."""
    h_v: np.ndarray
    """(H',) float64 vertical histogram (row sums) of the mask."""
    rows: segment.RowSegment | None = None
    cols: segment.ColumnSegment | None = None
    h_h: np.ndarray | None = None
    """(W',) float64 horizontal histogram over the tail interval."""
    features: feat.Features | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    """Centre points of eq. 9 (level ℓ): ``tail_u0``, ``tail_v0``, ``body_u0``, ``body_v0``."""


Window = tuple[int, int, int, int]
"""A search window ``(u0, v0, u1, v1)``: full-resolution columns u0 ≤ u < u1 and rows v0 ≤ v < v1."""


def _reject(
    rej: segment.Rejection, plan: EstimatorPlan, mask: np.ndarray | None, window: Window | None
) -> Observation:
    """The rejection as an observation; with the level-ℓ ``mask`` (stages 4–6, end-on fallback asked
    for), with its :class:`~processing.observation.Blob` where the mask holds one."""
    obs = Observation.not_found(rej.stage, rej.reason, window)
    if mask is None:
        return obs
    fish = plan.config.fish
    span = (fish.range_min_m, fish.range_max_m)
    return obs.with_blob(find_blob(mask, plan.design.level, plan.camera, plan.config.blob, span))


def check_window(window: object, camera: CameraModel) -> Window:
    """Validate a search window and return it as four ints; raise ``ValueError`` naming the problem."""
    if not isinstance(window, tuple) or len(window) != 4 or not all(isinstance(x, int) for x in window):
        raise ValueError(f"window must be a tuple of four ints (u0, v0, u1, v1), got {window!r}")
    u0, v0, u1, v1 = window
    if not (0 <= u0 < u1 <= camera.width and 0 <= v0 < v1 <= camera.height):
        raise ValueError(f"window {window} is empty or outside the {camera.width}×{camera.height} image")
    return u0, v0, u1, v1


_SIMD_COLUMNS = 16
"""A multiple of every SIMD width OpenCV's float filters use here (4, 8 or 16 float32 lanes)."""


def _windowed_response(
    small: np.ndarray, lut: np.ndarray, plan: EstimatorPlan, window: Window
) -> tuple[np.ndarray, np.ndarray]:
    """Stages 1–2 inside a search window: the level-ℓ frame's response, zero outside the window, and the
    scaled crop it was filtered from (its level-ℓ origin is where the crop's first pixel lies).

    The window's level-ℓ pixels are scaled and filtered on a crop that reaches the kernel's half size
    beyond them (or the image's edge), so inside the window the response is the full frame's: each of
    those pixels sees only real pixels of the crop, and where the crop meets the image's edge the
    reflected border is the full frame's own."""
    level, h = plan.design.level, plan.design.half_size
    hh, ww = small.shape
    u0, v0, u1, v1 = window
    # level-ℓ pixels whose footprint overlaps the window
    x0, y0 = u0 >> level, v0 >> level
    x1, y1 = min(ww, -(-u1 >> level)), min(hh, -(-v1 >> level))
    cx0, cy0, cx1, cy1 = max(0, x0 - h), max(0, y0 - h), min(ww, x1 + h), min(hh, y1 + h)
    # OpenCV's filters compute a row's last few pixels (past its SIMD width) in scalar code, which rounds
    # differently: a crop as wide as a multiple of that width keeps it bit for bit where the whole frame's
    # level-ℓ width is one too (the nominal camera's 320); elsewhere the last bits may differ
    extra = -(cx1 - cx0) % _SIMD_COLUMNS
    if extra:
        grow = min(extra, ww - cx1)
        cx1 += grow
        cx0 = max(0, cx0 - (extra - grow))
    crop = scaling.apply_lut(small[cy0:cy1, cx0:cx1], lut)
    resp_crop = gabor.response_separable(crop, plan.terms)
    response = np.zeros(small.shape, np.float32)
    response[y0:y1, x0:x1] = resp_crop[y0 - cy0 : y1 - cy0, x0 - cx0 : x1 - cx0]
    return response, crop


def _run(
    image: np.ndarray,
    plan: EstimatorPlan,
    trace: list[Trace] | None,
    blob: bool = True,
    window: Window | None = None,
) -> Observation:
    cfg = plan.config
    img = check_image(image, plan.camera)
    if window is not None:
        window = check_window(window, plan.camera)
        if window == (0, 0, plan.camera.width, plan.camera.height):
            window = None  # the whole frame: the unwindowed path, bit for bit
    level = plan.design.level
    # stage 1 — scaling (histogram from the level-ℓ image; the LUT is the fused stretch + equalisation)
    grey = scaling.to_grey_u8(img)
    small = gabor.downsample(grey, level)
    hist = scaling.grey_histogram(small)
    lo, hi = scaling.stretch_bounds(hist, cfg.scaling)
    if hi - lo < 2:
        if trace is not None:
            z = np.zeros(small.shape, np.float32)
            trace.append(Trace(level, grey, small, z, z, z.astype(np.uint8), np.zeros(small.shape[0])))
        return Observation.not_found("scaling", f"no contrast: grey levels {lo}…{hi}", window)
    lut = scaling.scaling_lut(hist, cfg.scaling, (lo, hi))
    if window is None:
        scaled = scaling.apply_lut(small, lut)
        # stage 2 — Gabor response (real part, separable fast path)
        response = gabor.response_separable(scaled, plan.terms)
    else:
        # stages 1–2 inside the search window only (the LUT is still the whole frame's)
        response, crop = _windowed_response(small, lut, plan, window)
        # (the trace's scaled image: the whole frame, though only the window was filtered)
        scaled = scaling.apply_lut(small, lut) if trace is not None else crop
    # stage 3 — threshold
    mask = segment.threshold(response, cfg.threshold.tau)
    # stage 4 — projection curve segmentation
    tr = Trace(level, grey, small, scaled, response, mask, segment.vertical_histogram(mask)) if trace is not None else None
    if not cv2.hasNonZero(mask):
        if trace is not None and tr is not None:
            trace.append(tr)
        return Observation.not_found("threshold", "no pixel of the Gabor response above the threshold", window)
    blob_mask = mask if blob else None  # where stages 4–6 reject, the end-on fallback looks here
    seg = segment.segment(mask, plan.prior, cfg.segment, response)
    if isinstance(seg, segment.Rejection):
        if trace is not None and tr is not None:
            trace.append(tr)
        return _reject(seg, plan, blob_mask, window)
    rows, cols, smask = seg.rows, seg.cols, seg.mask
    # stage 5 — features
    feats = feat.extract_features(grey, smask, level, rows, cols, cfg, plan.width_table)
    if isinstance(feats, segment.Rejection) and cols.alternative is not None:
        alt = feat.extract_features(grey, smask, level, rows, cols.alternative, cfg, plan.width_table)
        if isinstance(alt, feat.Features):
            feats, cols = alt, cols.alternative
    if trace is not None and tr is not None:
        tu, tv = feat.tail_centre_points(smask, cols.tail_rows, cols.tail)
        a, b = rows.core
        bu, bv = feat.body_centre_points(smask, (max(0, a - 2), min(smask.shape[0] - 1, b + 2)), cols.plateau)
        tv = np.asarray(rows.unshear_row(tv, tu))
        bv = np.asarray(rows.unshear_row(bv, bu))
        trace.append(
            Trace(
                level,
                grey,
                small,
                scaled,
                response,
                mask,
                tr.h_v,
                rows=rows,
                cols=cols,
                h_h=segment.horizontal_histogram(smask, rows.interval),
                features=feats if isinstance(feats, feat.Features) else None,
                extras={"tail_u0": tu, "tail_v0": tv, "body_u0": bu, "body_v0": bv},
            )
        )
    if isinstance(feats, segment.Rejection):
        return _reject(feats, plan, blob_mask, window)
    # stage 6 — position
    body_len = math.hypot(feats.body_rear[0] - feats.body_front[0], feats.body_rear[1] - feats.body_front[1])
    pos = estimate_position(
        feats.centre[0], feats.centre[1], feats.l_tail_px, feats.l_body_px, body_len, plan.camera, cfg,
        feats.l_body_gain,
    )
    if isinstance(pos, segment.Rejection):
        return _reject(pos, plan, blob_mask, window)
    s = 1 << level
    x_mid = 0.5 * (cols.interval[0] + cols.interval[1])  # the kept rows, as image rows at the fish's middle
    return Observation(
        found=True,
        tail_line=Line(feats.tail_top[0], feats.tail_top[1], feats.tail_bottom[0], feats.tail_bottom[1]),
        body_line=Line(feats.body_front[0], feats.body_front[1], feats.body_rear[0], feats.body_rear[1]),
        l_tail_px=feats.l_tail_px,
        l_body_px=feats.l_body_px,
        d_tail_m=pos.d_tail_m,
        d_body_m=pos.d_body_m,
        d_fused_m=pos.d_fused_m,
        range_m=pos.range_m,
        bearing_deg=pos.bearing_deg,
        z_m=pos.z_m,
        cov=pos.cov,
        row_interval=(
            round(s * float(rows.unshear_row(float(rows.interval[0]), x_mid))),
            round(s * (float(rows.unshear_row(float(rows.interval[1]), x_mid)) + 1.0)) - 1,
        ),
        col_interval=(cols.interval[0] * s, (cols.interval[1] + 1) * s - 1),
        centre_uv=feats.centre,
        d_tail_sd_m=math.sqrt(pos.var_tail_m2),
        d_body_sd_m=math.sqrt(pos.var_body_m2),
        fusion_gain=pos.gain,
        window=window,
    )


def estimate(
    image_bgr_or_gray: np.ndarray,
    camera: CameraModel,
    config: EstimatorConfig,
    *,
    blob: bool = True,
    window: Window | None = None,
) -> Observation:
    """Stages 1–6 on one frame: the fish's range, bearing and height with their covariance, or why not.

    ``image_bgr_or_gray``: H×W×3 uint8 BGR or H×W uint8 grey (or float in [0, 1]), H×W = the camera's.
    ``blob`` False: no end-on fallback for a rejected frame (its labelling costs ~0.25 ms on a frame of
    snow; the pipeline asks for it only while the tracker holds a track that could use it).
    ``window`` ``(u0, v0, u1, v1)``: look for the fish only there (not in the paper: the tracking window,
    :class:`processing.config.WindowConfig`). The contrast scaling's table is still the whole frame's and
    the Gabor response inside the window is the whole frame's; outside it the response is taken as zero,
    so the stages after it see the frame as if nothing textured lay outside the window.
    """
    return _run(image_bgr_or_gray, plan_for(config, camera), None, blob, window)


def estimate_with_trace(
    image_bgr_or_gray: np.ndarray, camera: CameraModel, config: EstimatorConfig, *, window: Window | None = None
) -> tuple[Observation, Trace]:
    """:func:`estimate` plus the intermediate arrays of every stage that ran (:class:`Trace`)."""
    out: list[Trace] = []
    obs = _run(image_bgr_or_gray, plan_for(config, camera), out, True, window)
    if not out:  # rejected before stage 1 produced anything (cannot happen after check_image)
        raise RuntimeError("no trace recorded")
    return obs, out[0]


def stage_images(trace: Trace) -> dict[str, np.ndarray]:
    """Uint8 visualisations of a trace's stages at level ℓ: ``scaled``, ``response``, ``mask`` and
    ``segmented`` (the mask with rows and columns outside the intervals removed)."""
    resp = trace.response
    scale = float(np.percentile(np.abs(resp), 99.9)) or 1.0
    out = {
        "scaled": np.clip(trace.scaled * 255.0, 0, 255).astype(np.uint8),
        "response": np.clip(128.0 + 127.0 * resp / scale, 0, 255).astype(np.uint8),
        "mask": (trace.mask * 255).astype(np.uint8),
    }
    seg_img = np.zeros_like(trace.mask)
    if trace.rows is not None and trace.cols is not None:
        y0, y1 = trace.rows.interval
        x0, x1 = trace.cols.interval
        seg_img[y0 : y1 + 1, x0 : x1 + 1] = trace.mask[y0 : y1 + 1, x0 : x1 + 1]
    out["segmented"] = seg_img * 255
    return out
