"""One frame through estimator → tracker → controller: the fold that live running and replay share.

``step(state, inputs, config) -> (state, outputs)``: pure. ``inputs`` carries everything the step may
depend on — the decoded frame, its timestamp and sequence number, the compass and depth readings the
controller servos against, an operator's override — so that replaying the logged inputs reproduces the
logged outputs exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from processing import controller, tracker
from processing.config import CameraModel, RovlogConfig, WindowConfig
from processing.estimator import estimate
from processing.observation import Observation


@dataclass(frozen=True, slots=True)
class FrameInput:
    t_ns: int  # the frame's receive time (its log_time)
    frame_seq: int
    image: np.ndarray | None  # H×W uint8 grey (or H×W×3 BGR); None: the live loop skipped this frame
    heading_deg: float | None = None
    depth_m: float | None = None
    manual: controller.ManualCommand | None = None
    stop: bool = False


@dataclass(frozen=True, slots=True)
class PipelineState:
    track: tracker.TrackState
    control: controller.ControllerState
    heading_deg: float | None = None  # the compass heading at the previous frame (ego-motion)
    window: tuple[int, int, int, int] | None = None  # where the next frame is searched (None: whole)
    window_age: int = 0  # frames since that window was set around a detection (0: this frame's)


@dataclass(frozen=True, slots=True)
class FrameOutput:
    observation: Observation | None  # None for a skipped frame
    track: tracker.TrackOutput
    control: controller.ControlOutput


def initial_state(config: RovlogConfig) -> PipelineState:
    return PipelineState(tracker.initial_state(config.tracker), controller.initial_state())


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def target_of(track: tracker.TrackOutput) -> controller.Target:
    """The tracker's output as the controller's target (the tracker says None where it has no estimate)."""
    since = track.time_since_update_s if track.time_since_update_s is not None else 0.0
    return controller.Target(
        track.status, _nan(track.range_m), _nan(track.bearing_deg), _nan(track.z_m), since, track.blob_update
    )


def next_window(
    obs: Observation | None,
    track: tracker.TrackState,
    out: tracker.TrackOutput,
    cfg: WindowConfig,
    camera: CameraModel,
    previous: tuple[int, int, int, int] | None = None,
    age: int = 0,
) -> tuple[tuple[int, int, int, int] | None, int]:
    """Where the next frame is searched (:class:`~processing.config.WindowConfig`), and the window's age.

    Around this frame's detection when it updated a confirmed track, or around its end-on blob when the
    track took that (age 0). Otherwise, while the track is still held and the window is younger than
    ``coast_frames``: this frame's window grown by ``grow_px`` on every side (age + 1). Else None, the
    whole frame."""
    if not cfg.enabled:
        return None, 0
    fresh = _detection_window(obs, track, out, cfg, camera)
    if fresh is None and obs is not None and obs.blob is not None and out.blob_update and track.confirmed:
        # the track took this frame's end-on blob: around the region (the centroid ± its whole extent, as
        # the centroid may lie anywhere in it)
        b = obs.blob
        fresh = _box_window(b.u_px - b.width_px, b.u_px + b.width_px, b.v_px - b.height_px, b.v_px + b.height_px,
                            cfg, camera)  # fmt: skip
    if fresh is not None:
        return fresh, 0
    if previous is None or age >= cfg.coast_frames or not track.confirmed or out.status not in ("tracking", "coasting"):
        return None, 0
    grown = _grown(previous[0], previous[2], previous[1], previous[3], cfg.grow_px, camera)
    if grown is None or grown == (0, 0, camera.width, camera.height):
        return None, 0
    return grown, age + 1


def _detection_window(
    obs: Observation | None, track: tracker.TrackState, out: tracker.TrackOutput, cfg: WindowConfig,
    camera: CameraModel,
) -> tuple[int, int, int, int] | None:
    """The window around this frame's detection, if it updated a confirmed track; else None."""
    if obs is None or not obs.found or obs.col_interval is None or obs.row_interval is None:
        return None
    if not track.confirmed or out.status != "tracking" or out.gated or out.time_since_update_s != 0.0:
        return None
    us = [float(obs.col_interval[0]), float(obs.col_interval[1])]
    vs = [float(obs.row_interval[0]), float(obs.row_interval[1])]
    for line in (obs.tail_line, obs.body_line):
        if line is not None:
            us += (line.u0, line.u1)
            vs += (line.v0, line.v1)
    return _box_window(min(us), max(us) + 1.0, min(vs), max(vs) + 1.0, cfg, camera)


def _box_window(
    u_lo: float, u_hi: float, v_lo: float, v_hi: float, cfg: WindowConfig, camera: CameraModel
) -> tuple[int, int, int, int] | None:
    """The box [u_lo, u_hi) × [v_lo, v_hi) grown by the margin on every side, clipped to the image."""
    if not all(math.isfinite(x) for x in (u_lo, u_hi, v_lo, v_hi)):
        return None
    margin = max(cfg.margin_min_px, cfg.margin_frac * max(u_hi - u_lo, v_hi - v_lo))
    return _grown(u_lo, u_hi, v_lo, v_hi, margin, camera)


def _grown(
    u_lo: float, u_hi: float, v_lo: float, v_hi: float, by: float, camera: CameraModel
) -> tuple[int, int, int, int] | None:
    """The box grown by ``by`` pixels on every side, to whole pixels, clipped to the image; None if empty."""
    u0, v0 = max(0, math.floor(u_lo - by)), max(0, math.floor(v_lo - by))
    u1, v1 = min(camera.width, math.ceil(u_hi + by)), min(camera.height, math.ceil(v_hi + by))
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, v0, u1, v1


def step(
    state: PipelineState, inputs: FrameInput, config: RovlogConfig, camera: CameraModel
) -> tuple[PipelineState, FrameOutput]:
    # the end-on fallback is only of use to a confirmed track (a blob never starts one): asked for only then
    want_blob = config.tracker.blob_updates and state.track.confirmed
    obs = (
        estimate(inputs.image, camera, config.estimator, blob=want_blob, window=state.window)
        if inputs.image is not None
        else None
    )
    yaw_change = 0.0
    if state.heading_deg is not None and inputs.heading_deg is not None:
        # the vehicle's own turn since the last frame, from the compass, taken out of the relative track
        yaw_change = controller.wrap_deg(inputs.heading_deg - state.heading_deg)
    track_in = tracker.TrackInput(inputs.t_ns, inputs.frame_seq, obs, yaw_change)
    track_state, track_out = tracker.step(state.track, track_in)
    control_in = controller.ControlInput(
        t_ns=inputs.t_ns,
        frame_seq=inputs.frame_seq,
        target=target_of(track_out),
        heading_deg=inputs.heading_deg,
        depth_m=inputs.depth_m,
        manual=inputs.manual,
        stop=inputs.stop,
    )
    control_state, control_out = controller.step(state.control, control_in, config.controller)
    heading = inputs.heading_deg if inputs.heading_deg is not None else state.heading_deg
    window, age = next_window(
        obs, track_state, track_out, config.estimator.window, camera, state.window, state.window_age
    )
    return PipelineState(track_state, control_state, heading, window, age), FrameOutput(obs, track_out, control_out)
