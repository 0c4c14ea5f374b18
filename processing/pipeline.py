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
from processing.config import CameraModel, RovlogConfig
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


def step(
    state: PipelineState, inputs: FrameInput, config: RovlogConfig, camera: CameraModel
) -> tuple[PipelineState, FrameOutput]:
    # the end-on fallback is only of use to a confirmed track (a blob never starts one): asked for only then
    want_blob = config.tracker.blob_updates and state.track.confirmed
    obs = estimate(inputs.image, camera, config.estimator, blob=want_blob) if inputs.image is not None else None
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
    return PipelineState(track_state, control_state, heading), FrameOutput(obs, track_out, control_out)
