"""``rovlog run``: the live closed loop — capture → estimator → tracker → controller → thrusters — recorded.

Everything ``rovlog record`` records, plus ``/track/observation``, ``/track/state`` and ``/control/command``
per camera frame. What the loop logs is enough to replay it exactly:

- the frame bytes it processed are the ``/camera/image`` message (decoded from what was logged);
- the configuration is a metadata record (``rovlog.config``: canonical JSON and its SHA-256) and an
  attachment ``config.json``;
- every output carries the ``frame_seq`` of its frame and has that frame's ``log_time``;
- the telemetry the controller used and the operator's override are logged in ``/control/command``
  (``inputs``), and a frame the loop skipped because it was late is logged as ``skipped`` — a fact, not
  something replay has to guess.

Latency from a frame's receipt to its command on the wire is logged per frame on ``/rov/thrusters``.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

import cv2
import numpy as np

from hwlink.camera_model import CameraIntrinsics
from hwlink.clock import Clock
from hwlink.link import CommandSample, LinkMessage, TelemetrySample
from hwlink.messages import STOP, ThrusterCommand
from hwlink.sim.render import Renderer
from hwlink.sim.world import World, WorldConfig, sensors
from processing import pipeline
from processing.config import CameraModel, RovlogConfig, canonical_json, config_hash
from processing.controller import ManualCommand
from recorder import logformat as lf
from recorder.record import RecordConfig, Recorder
from recorder.sources import Frame

log = logging.getLogger(__name__)

TELEMETRY_STALE_S = 1.0  # older compass/depth readings are not servoed against
FRAME_STALE_S = 0.5  # no camera frame for this long: the loop stops the thrusters


@dataclass
class Operator:
    """What the operator at the topside asks for; the CLI's key handler writes it, the loop reads it."""

    stop: bool = False
    manual: ManualCommand | None = None
    quit: bool = False


def _finite_or_none(x: float) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


def _line_json(ln: Any) -> list[float] | None:
    return None if ln is None else [float(ln.u0), float(ln.v0), float(ln.u1), float(ln.v1)]


def _sqrt_finite_or_none(v: float) -> float | None:
    # np.sqrt and math.sqrt are both the correctly rounded square root; np.sqrt of a negative is NaN
    return _finite_or_none(math.sqrt(v)) if v >= 0.0 else None


def _standard_deviations(obs: Any, cov: list[float]) -> tuple[float | None, float | None, float | None]:
    """``_finite_or_none`` of the observation's ``range_sd_m``, ``bearing_sd_deg`` and ``z_sd_m``; for a
    float64 3×3 covariance from the diagonal of ``cov`` (its elements, raveled) in plain floats."""
    c = obs.cov
    if type(c) is np.ndarray and c.dtype == np.float64 and c.shape == (3, 3):
        return _sqrt_finite_or_none(cov[0]), _sqrt_finite_or_none(cov[4]), _sqrt_finite_or_none(cov[8])
    return _finite_or_none(obs.range_sd_m), _finite_or_none(obs.bearing_sd_deg), _finite_or_none(obs.z_sd_m)


def observation_json(frame_seq: int, obs: Any | None) -> dict[str, Any]:
    """``/track/observation`` body. ``obs`` None: the frame was skipped."""
    if obs is None:
        # (also the frames still queued when the run stopped; the text is kept as logs have it, so that
        # replay --check of older logs still matches)
        return {"frame_seq": frame_seq, "found": False, "skipped": True, "stage": "", "reason": "live loop late"}

    f = _finite_or_none
    line = _line_json
    found = bool(obs.found)
    cov = np.asarray(obs.cov, dtype=float).ravel().tolist() if found else None
    range_sd, bearing_sd, z_sd = _standard_deviations(obs, cov) if cov is not None else (None, None, None)
    return {
        "frame_seq": frame_seq,
        "found": found,
        "skipped": False,
        "stage": obs.stage,
        "reason": obs.reason,
        "range_m": f(obs.range_m),
        "bearing_deg": f(obs.bearing_deg),
        "z_m": f(obs.z_m),
        "range_sd_m": range_sd,
        "bearing_sd_deg": bearing_sd,
        "z_sd_m": z_sd,
        "cov": [f(x) for x in cov] if cov is not None else None,
        "l_tail_px": f(obs.l_tail_px),
        "l_body_px": f(obs.l_body_px),
        "d_tail_m": f(obs.d_tail_m),
        "d_body_m": f(obs.d_body_m),
        "d_fused_m": f(obs.d_fused_m),
        "tail_line": line(obs.tail_line),
        "body_line": line(obs.body_line),
        "row_interval": list(obs.row_interval) if obs.row_interval is not None else None,
        "col_interval": list(obs.col_interval) if obs.col_interval is not None else None,
        "blob": _blob_json(obs.blob),
        "window": list(obs.window) if obs.window is not None else None,
    }


def _blob_json(b: Any | None) -> dict[str, float | None] | None:
    """``Observation.blob`` as JSON: every field of :class:`processing.observation.Blob` (all floats)."""
    if b is None:
        return None
    return {f.name: _finite_or_none(getattr(b, f.name)) for f in fields(b)}


def output_messages(
    frame_seq: int, out: pipeline.FrameOutput, inputs: dict[str, Any]
) -> list[tuple[str, bytes]]:
    """The three output topics of one frame, encoded — the same function for live running and replay."""
    control = out.control.to_json_dict()
    control["inputs"] = inputs
    return [
        (lf.TOPIC_OBSERVATION, lf.OBSERVATION.encode(observation_json(frame_seq, out.observation))),
        (lf.TOPIC_TRACK, lf.TRACK.encode(out.track.to_json_dict())),
        (lf.TOPIC_CONTROL, lf.CONTROL.encode(control)),
    ]


class LatencyStats:
    """Frame-to-command latencies in bounded memory: a count per ``RESOLUTION_MS``, so a dive of hours holds
    a few thousand numbers, not one per frame; quantiles to that resolution."""

    RESOLUTION_MS = 0.01

    def __init__(self) -> None:
        self._counts: Counter[int] = Counter()
        self.n = 0

    def add(self, ms: float) -> None:
        if math.isfinite(ms):
            self._counts[math.floor(ms / self.RESOLUTION_MS)] += 1
            self.n += 1

    def quantile(self, q: float) -> float:
        """The latency of rank ⌊q·n⌋ (the sorted list's element ``min(n − 1, int(q·n))``), as its bin's
        centre, ms; NaN when there is none."""
        if self.n == 0:
            return math.nan
        rank = min(self.n - 1, int(q * self.n))
        seen = 0
        for b in sorted(self._counts):
            seen += self._counts[b]
            if seen > rank:
                return (b + 0.5) * self.RESOLUTION_MS
        raise AssertionError("unreachable: the counts add up to n")


@dataclass(frozen=True)
class WarmUp:
    """What :func:`warm_up`'s synthetic dive went through."""

    frames: int
    found: int  # frames the estimator found the fish in
    tracked: int  # frames with a track
    blob_updates: int  # frames the track took the end-on blob as its measurement


WARM_UP_SEED = 0


def warm_up(cfg: RovlogConfig, intrinsics: CameraIntrinsics) -> WarmUp:
    """Step a throwaway pipeline through a short synthetic dive at the camera's size, so that what a dive
    runs — the kernels compiled with numba (loaded from their cache, or compiled), every argument type
    they meet, the estimator's plans — is built now, before the loop starts, not on its first frames
    (without it they were 170, 85, 46 and 13 ms late): the simulator's fish found and its track confirmed
    (frames 0–9), the same frames turned by 8° as a rolled camera sees them (a sheared body line,
    10–19), and the fish swimming straight at the camera (the end-on fallback and, where ``cfg`` has
    them, its updates of the track; 20–29). Deterministic (a seeded simulator); nothing of it is kept."""
    world = World(WorldConfig(seed=WARM_UP_SEED))
    renderer = Renderer(intrinsics, seed=WARM_UP_SEED)
    camera = CameraModel.from_intrinsics(intrinsics)
    state = pipeline.initial_state(cfg)
    found = tracked = blob_updates = 0
    frames = 30
    for k in range(frames):
        fish = world.fish
        if k >= 20:  # end-on: swimming straight at the camera
            fish = replace(fish, heading_rad=world.vehicle.yaw_rad + math.pi)
        bgr = renderer.render_scene(world.vehicle, fish, world.time_s, world.config.bottom_depth_m,
                                    camera_offset_m=world.config.camera_forward_offset_m)  # fmt: skip
        image = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        if 10 <= k < 20:
            turn = cv2.getRotationMatrix2D(((image.shape[1] - 1) / 2, (image.shape[0] - 1) / 2), 8.0, 1.0)
            image = cv2.warpAffine(image, turn, (image.shape[1], image.shape[0]), borderMode=cv2.BORDER_REPLICATE)
        tel = sensors(world)
        step_in = pipeline.FrameInput(k * 50_000_000, k, image, tel.heading_deg, tel.depth_m)
        state, out = pipeline.step(state, step_in, cfg, camera)
        found += out.observation is not None and out.observation.found
        tracked += out.track.status in ("tracking", "coasting")
        blob_updates += out.track.blob_update
        world.step(0.05, STOP)
    log.debug("warm-up: %d frames, fish found in %d, tracked in %d, %d blob updates", frames, found, tracked,
              blob_updates)  # fmt: skip
    return WarmUp(frames, found, tracked, blob_updates)


class LiveRunner(Recorder):
    """A :class:`Recorder` whose frames also go through the pipeline, whose commands drive the link."""

    def __init__(
        self,
        config: RecordConfig,
        clock: Clock,
        rovlog_config: RovlogConfig,
        *,
        status: Callable[[str], None] | None = None,
        open_capture: Callable[[int | str], Any] | None = None,
        operator: Operator | None = None,
    ) -> None:
        self.rovlog_config = rovlog_config
        self.operator = operator or Operator()
        super().__init__(config, clock, status=status, open_capture=open_capture)
        for spec in lf.JSON_OUTPUT_TOPICS.values():
            self.writer.set_topic(spec.topic, spec)
        cfg_json = canonical_json(rovlog_config).encode()
        self.writer.metadata.update(mode="run", config_sha256=config_hash(rovlog_config))
        self._config_json = cfg_json
        self._camera = CameraModel.from_intrinsics(self.calibration)
        self._state = pipeline.initial_state(rovlog_config)
        warm_up(rovlog_config, self.calibration)  # the kernels and caches built now, not on the dive's first frames
        self._pending: list[tuple[Frame, bytes | None]] = []
        self._mail_cond = threading.Condition()
        self._frame_times: OrderedDict[int, int] = OrderedDict()
        self._telemetry_lock = threading.Lock()
        self._compass: tuple[int, int, float] | None = None  # (t_ns, seq, heading_deg)
        self._depth: tuple[int, int, float] | None = None
        self._worker: threading.Thread | None = None
        self.processed = 0
        self.skipped = 0
        self.latency = LatencyStats()  # written by the link thread only
        self.modes: dict[str, int] = {}

    # -- inputs ------------------------------------------------------------------------------------------
    def _on_frame(self, frame: Frame) -> None:
        data = self._log_frame(frame)  # logged first: the loop processes exactly what was logged
        # (a frame the writer had to drop is not in the log, so the loop must not act on it either)
        with self._mail_cond:
            self._pending.append((frame, data))
            self._mail_cond.notify()

    def _on_link(self, msg: LinkMessage) -> None:
        super()._on_link(msg)
        if isinstance(msg, TelemetrySample):
            t = msg.telemetry
            with self._telemetry_lock:
                if t.heading_deg is not None:
                    self._compass = (msg.t_ns, msg.cycle, t.heading_deg)
                if t.depth_m is not None:
                    self._depth = (msg.t_ns, msg.cycle, t.depth_m)

    def _thruster_bytes(self, msg: CommandSample) -> bytes:
        frame_ns = self._frame_times.get(msg.tag) if msg.tag is not None else None
        if frame_ns is None:
            return lf.encode_thrusters(msg.command, msg.source)
        latency = (msg.t_ns - frame_ns) / 1e6
        self.latency.add(latency)
        return lf.encode_thrusters(msg.command, msg.source, msg.tag, latency)

    # -- the loop ----------------------------------------------------------------------------------------
    def _work(self) -> None:
        """The one thread that steps the pipeline. Frames that queued up while it was busy are stepped
        as skipped (in order), and only the newest is processed: the loop never falls further behind."""
        last_frame = self._clock.monotonic_ns()
        commanding = False
        while not self._stop.is_set():
            with self._mail_cond:
                self._mail_cond.wait_for(lambda: bool(self._pending) or self._stop.is_set(), timeout=0.1)
                batch, self._pending = self._pending, []
            now = self._clock.monotonic_ns()
            if batch:
                last_frame = now
                commanding = True
            elif commanding and now - last_frame > FRAME_STALE_S * 1e9:
                # no camera frames: the controller is blind, so the thrusters stop (the link stays up)
                self.link.set_command(ThrusterCommand(), source="stop", send_now=True)
                commanding = False
                self._status_event(self._clock.now_ns(), "camera", "stale",
                                   f"no frame for {FRAME_STALE_S:g} s: thrusters stopped", None)  # fmt: skip
            for frame, _ in batch[:-1]:
                self._process(frame, None)
            if batch:
                frame, data = batch[-1]
                self._process(frame, data)

    def _inputs_for(self, t_ns: int) -> tuple[dict[str, Any], float | None, float | None, bool, ManualCommand | None]:
        with self._telemetry_lock:
            compass, depth = self._compass, self._depth
        stale = round(TELEMETRY_STALE_S * 1e9)
        heading = compass[2] if compass is not None and t_ns - compass[0] <= stale else None
        depth_m = depth[2] if depth is not None and t_ns - depth[0] <= stale else None
        stop, manual = self.operator.stop, self.operator.manual  # one snapshot for the step and its log
        inputs = {
            "heading_deg": heading,
            "depth_m": depth_m,
            "compass_seq": compass[1] if heading is not None and compass else None,
            "depth_seq": depth[1] if depth_m is not None and depth else None,
            "manual": None if manual is None else [manual.port, manual.starboard, manual.vertical],
            "stop": stop,
        }
        return inputs, heading, depth_m, stop, manual

    def _process(self, frame: Frame, data: bytes | None) -> None:
        """One step of the fold. Skipped frames (``data`` None) step the tracker and controller without an image."""
        skipped = data is None
        inputs, heading, depth_m, stop, manual = self._inputs_for(frame.t_ns)
        image = None if data is None else lf.decode_grey(self.codec.spec.schema_name, data)
        step_in = pipeline.FrameInput(
            t_ns=frame.t_ns, frame_seq=frame.seq, image=image, heading_deg=heading, depth_m=depth_m,
            manual=manual, stop=stop,
        )  # fmt: skip
        self._state, out = pipeline.step(self._state, step_in, self.rovlog_config, self._camera)
        self._frame_times[frame.seq] = frame.t_ns
        while len(self._frame_times) > 256:
            self._frame_times.popitem(last=False)
        if skipped:
            self.skipped += 1
        else:
            self.processed += 1
            c = out.control
            self.modes[c.mode] = self.modes.get(c.mode, 0) + 1
            source = "manual" if c.mode == "manual" else "stop" if stop else "controller"
            self.link.set_command(
                ThrusterCommand(port=c.port, starboard=c.starboard, vertical=c.vertical),
                source=source, tag=frame.seq, send_now=True,
            )  # fmt: skip
        for topic, body in output_messages(frame.seq, out, inputs):
            self._put((topic, frame.t_ns, frame.t_ns, frame.seq, body))

    def _producers_stopped(self) -> None:
        """At shutdown: let the loop finish the frame it is on, then step every frame that was logged but
        not processed as skipped (tracker coasting, no command: the link is down), so that every logged
        frame has its outputs in the log and replay --check has nothing to guess."""
        if self._worker is not None:
            self._worker.join(5.0)
            if self._worker.is_alive():
                log.warning("live loop still busy at shutdown: its last frame may lack outputs")
                return
        with self._mail_cond:
            batch, self._pending = self._pending, []
        for frame, _ in batch:
            self._process(frame, None)

    def run(self) -> Any:
        self.writer.add_attachment_on_open("config.json", "application/json", self._config_json)
        self._worker = threading.Thread(target=self._work, name="live-loop", daemon=True)
        self._worker.start()
        try:
            return super().run()
        finally:
            if self._worker is not None:
                self._worker.join(2.0)

    def status_line(self, elapsed_s: float) -> str:
        tracked = self.modes.get("tracking", 0)
        share = tracked / self.processed if self.processed else 0.0
        return super().status_line(elapsed_s) + f" | tracking {100 * share:3.0f} % | skipped {self.skipped}"
