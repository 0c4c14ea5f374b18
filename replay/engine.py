"""Deterministic replay: a log's frames and telemetry through estimator → tracker → controller, in lockstep
on log time, never on the wall clock.

Messages are taken in one total, stable order — (log_time, topic, sequence) — from a streaming read with
a bounded reordering window, so memory is bounded by the window, not by the log. For each camera frame the
step's inputs are exactly what the live loop used when the log was made by ``rovlog run`` (the telemetry
and operator state logged in ``/control/command.inputs``, and ``skipped`` frames); for a log made by
``rovlog record`` they are the latest compass and depth readings at or before the frame's log time.
The outputs are written with the frame's log time under the live topic names and schemas, so the same
inputs and configuration give byte-identical output files.

What the log says about each frame's live run (its step inputs, whether the live loop skipped it, its
command and, for ``check``, its three outputs) is held only from the frame's log time until the frame is
replayed: a live output carries its frame's log time, so by the time a frame is stepped every live record
of it has been read, and the records of frames not replayed (before ``start_s``, before any calibration)
are dropped once replay passes their time. Memory does not grow with the log's length.

A message whose contents are not usable (garbage in a readable file) is counted per topic in a
:class:`~recorder.logformat.BadMessages` and said once; what the replay does instead is in
``_BAD_MESSAGE_CONSEQUENCES`` (docs/replay.md). Nothing of the log stops a replay but a file that cannot be
read at all.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from processing import pipeline
from processing.config import CameraModel, RovlogConfig, canonical_json, config_from_dict, config_hash
from processing.controller import ManualCommand
from processing.estimator import plan_for
from recorder import logformat as lf
from recorder.digest import FileDigest, HashCache
from recorder.errors import LogFormatError, RecorderError, UnreadableLog, UnwritableOutput
from recorder.live import output_messages
from recorder.version import software_version
from recorder.writer import LogWriter, WriterConfig
from replay.check import PROVENANCE_FIELDS, Divergence, OutputCheck

log = logging.getLogger(__name__)

TELEMETRY_STALE_NS = 1_000_000_000
_END_OF_LOG = 1 << 64  # later than any log time
INPUT_TOPICS = {
    lf.TOPIC_IMAGE, lf.TOPIC_CALIBRATION, lf.TOPIC_COMPASS, lf.TOPIC_DEPTH,
    lf.TOPIC_OBSERVATION, lf.TOPIC_CONTROL, lf.TOPIC_TRACK,
}  # fmt: skip
"""What a replay reads of a log (all of it with ``with_inputs`` or a ``tap``): the thruster commands sent
live are in ``/control/command`` too, as the replay checks them."""


REPLAY_METADATA = "rovlog.replay"
"""The output's last record, what is known at the end: the inputs (file name and SHA-256) and, when the
replayed commands left the logged ones, the open-loop mark ``counterfactual_from_ns``."""


def _hex(digest: FileDigest) -> str:
    try:
        return digest.hexdigest()
    except OSError as exc:  # the input went away since it was read: its hash cannot be taken
        raise UnreadableLog(digest.path, f"{exc.strerror or exc} (reading the rest of it for its SHA-256)") from exc


@dataclass
class ReplayResult:
    inputs: list[Path]
    out: Path
    frames: int = 0
    skipped_frames: int = 0
    outputs: int = 0
    config_sha256: str = ""
    counterfactual_from_ns: int | None = None  # first frame whose replayed command differs from the logged one
    divergence: Divergence | None = None  # with ``check``: the first output that differs from the live one
    problems: list[str] = field(default_factory=list)
    had_live_outputs: bool = False
    bad_messages: int = 0  # messages skipped as unusable (garbage in a readable log), said in ``problems``
    logged_by: dict[str, str] = field(default_factory=dict)  # the log's code and configuration (check.PROVENANCE_FIELDS)
    config_from_log: bool = False  # replayed with the log's own configuration (its config.json attachment)


@dataclass
class _LiveFrame:
    """What a ``rovlog run`` log says about one frame's live step, held until the frame is replayed."""

    t_ns: int  # the frame's log time (every live output carries it)
    inputs: dict[str, Any] | None = None  # /control/command.inputs: the step's inputs
    command: tuple[float, float, float] | None = None  # the logged port, starboard, vertical
    skipped: bool = False  # the live loop skipped the frame
    outputs: dict[str, bytes] = field(default_factory=dict)  # with ``check``: the live outputs, by topic


_BAD_MESSAGE_CONSEQUENCES = {
    lf.TOPIC_IMAGE: "their frames not replayed",
    lf.TOPIC_CALIBRATION: "not used (the calibration before stays)",
    lf.TOPIC_COMPASS: "skipped (the frames take the reading before)",
    lf.TOPIC_DEPTH: "skipped (the frames take the reading before)",
    lf.TOPIC_CONTROL: "skipped (those frames take the latest compass and depth instead)",
    lf.TOPIC_OBSERVATION: "skipped (those frames are stepped)",
}
"""What the replay does with an unusable message, by topic (docs/replay.md)."""


def log_config(paths: list[Path]) -> RovlogConfig | None:
    """The configuration a ``rovlog run`` log was made with (its ``config.json`` attachment, which the
    recorder writes at the start of every file: a truncated file has it too), if any. ``LogFormatError``
    when the attachment is there but is not a rovlog configuration."""
    if not paths:
        return None
    data = next((d for name, _, d in lf.iter_attachments(paths[0]) if name == "config.json"), None)
    if data is None:
        return None
    try:
        return config_from_dict(json.loads(data))
    except (ValueError, RecursionError) as exc:  # (a JSON error is a ValueError)
        raise LogFormatError(f"{paths[0]}: attachment config.json", f"not a rovlog configuration: {exc}") from None


class _Reading:
    """The latest message of one telemetry topic (``latest``), decoded only when a frame uses it (replay
    speed: most telemetry messages are never used), and the last reading that decoded: a garbage message
    is counted in ``bad`` once, and the frames take the reading before it."""

    def __init__(self, decode: Callable[[bytes], float], bad: lf.BadMessages) -> None:
        self.decode, self.bad = decode, bad
        self.latest: lf.LogMessage | None = None
        self._decoded: tuple[lf.LogMessage | None, int, float | None] = (None, 0, None)  # message, log time, value

    def at(self, t_ns: int) -> float | None:
        """The reading for a frame at ``t_ns``: None when there is none, or it is stale."""
        m = self.latest
        if m is not None and m is not self._decoded[0]:
            try:
                self._decoded = (m, m.log_time, self.decode(m.data))
            except LogFormatError as exc:
                self.bad.add(m, str(exc))
                self._decoded = (m, *self._decoded[1:])
        _, t, v = self._decoded
        return v if v is not None and t_ns - t <= TELEMETRY_STALE_NS else None


def _frame_inputs(
    frame: lf.LogMessage, control_inputs: dict[str, Any] | None, compass: _Reading, depth: _Reading
) -> tuple[float | None, float | None, ManualCommand | None, bool, dict[str, Any]]:
    if control_inputs is not None:  # (checked by lf.decode_control)
        ci = control_inputs
        manual = ManualCommand(*ci["manual"]) if ci.get("manual") else None
        return ci.get("heading_deg"), ci.get("depth_m"), manual, bool(ci.get("stop")), ci
    heading, depth_m = compass.at(frame.log_time), depth.at(frame.log_time)
    inputs = {"heading_deg": heading, "depth_m": depth_m, "compass_seq": None, "depth_seq": None,
              "manual": None, "stop": False}  # fmt: skip
    return heading, depth_m, None, False, inputs


def _calibration(m: lf.LogMessage, cfg: RovlogConfig) -> CameraModel:
    """The camera of a ``/camera/calibration`` message, checked to be one the estimator can work with."""
    camera = CameraModel.from_intrinsics(lf.decode_calibration(m.data))  # (sizes and focal lengths checked there)
    try:
        plan_for(cfg.estimator, camera)  # (a camera too small for the filter is refused here, not per frame)
    except ValueError as exc:
        raise LogFormatError(lf.TOPIC_CALIBRATION, str(exc)) from None
    return camera


def _frame_image(frame: lf.LogMessage, camera: CameraModel) -> np.ndarray:
    """A camera frame decoded to grey, checked to be of the calibration's size."""
    image = lf.decode_grey(frame.schema_name, frame.data)
    if image.shape != (camera.height, camera.width):
        raise LogFormatError(lf.TOPIC_IMAGE, f"a {image.shape[1]}×{image.shape[0]} frame; the calibration is "
                             f"{camera.width}×{camera.height}")  # fmt: skip
    return image


def replay(
    paths: list[Path],
    out: Path,
    *,
    config: RovlogConfig | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    with_inputs: bool = False,
    check: bool = False,
    progress: Callable[[int, int], None] | None = None,
    tap: Callable[[lf.LogMessage], None] | None = None,
    hash_cache: HashCache | None = None,
    hashing: Callable[[int, int], None] | None = None,
) -> ReplayResult:
    """Replay one log (or one split series, in order) into ``out``. ``check``: compare every replayed
    output with the live one as the replay goes (``result.divergence``, :class:`~replay.check.OutputCheck`).
    ``tap`` sees every input message and every replayed output (``--rerun`` streams them to a viewer).
    ``hash_cache``: the inputs' SHA-256s already taken (an input in it is not hashed again, and from
    ``--start`` is not read before it), and where those taken now are kept. ``hashing`` sees the replay
    wait for an input's SHA-256 (:attr:`~recorder.digest.FileDigest.on_fill`: the bytes before
    ``start_s``, the rest after ``end_s``), with the input's bytes hashed so far and the byte it reads to."""
    paths = [Path(p) for p in paths]
    same = next((p for p in paths if Path(out).exists() and Path(out).samefile(p)), None)
    if same is not None:  # (writing it would destroy the log being read)
        raise UnwritableOutput(out, f"is the input {same}: give the replay's output another name")
    problems: list[str] = []
    from_log = False
    if config is None:
        try:
            config = log_config(paths)
            from_log = config is not None
        except LogFormatError as exc:  # replayed all the same, and said so
            problems.append(f"{exc}: replayed with the default configuration")
    cfg = config or RovlogConfig()
    res = ReplayResult(inputs=paths, out=Path(out), config_sha256=config_hash(cfg), problems=problems,
                       config_from_log=from_log)  # fmt: skip
    # --start and --end count from the log's first message; from --start on, the log is read from a second
    # before it (the telemetry a frame may take is no older), and its calibration: through the index, a
    # closed file's chunks before that are not read at all
    t_first = lf.log_start_ns(paths[0]) if start_s is not None or end_s is not None else None
    since_ns = None if start_s is None or t_first is None else t_first + int(start_s * 1e9) - TELEMETRY_STALE_NS - 1
    meta = {
        "log_format_version": str(lf.LOG_FORMAT_VERSION),
        "mode": "replay",
        "software_version": software_version(),
        "config_sha256": res.config_sha256,
    }
    # each input's SHA-256 from the reading itself (no second pass over a dive of hours): known at the end,
    # so the metadata naming the inputs is the output's last record (rovlog.replay)
    digests = [FileDigest(p, hash_cache) for p in paths]
    for d in digests:
        d.on_fill = hashing
    topics: dict[str, lf.TopicSpec] = dict(lf.JSON_OUTPUT_TOPICS)
    # deterministic output: chunks close by size only, never on a timer (there is no wall clock here)
    writer = LogWriter(out, topics, metadata=meta, monotonic_ns=lambda: 0,
                       config=WriterConfig(flush_interval_s=float("inf")))  # fmt: skip
    writer.add_attachment_on_open("config.json", "application/json", canonical_json(cfg).encode())

    reports = [lf.ReadReport(str(p)) for p in paths]

    def all_messages() -> Iterator[lf.LogMessage]:
        for p, rep, digest in zip(paths, reports, digests, strict=True):
            yield from lf.iter_log(p, topics=None if with_inputs or tap else INPUT_TOPICS, report=rep,
                                   since_ns=since_ns, keep=lf.STICKY_TOPICS, digest=digest)  # fmt: skip

    state = pipeline.initial_state(cfg)
    camera = None
    bad = lf.BadMessages(str(paths[0]) if len(paths) == 1 else f"{paths[0]} (+{len(paths) - 1} split parts)")
    compass, depth = _Reading(lf.decode_heading, bad), _Reading(lf.decode_depth, bad)
    pending: lf.LogMessage | None = None
    live: dict[int, _LiveFrame] = {}  # by frame_seq, in log-time order (module docstring)
    checker = OutputCheck() if check else None
    short: int | None = None  # with check, in a cut log: where the check stopped short
    n_uncalibrated, first_uncalibrated = 0, (0, 0)  # frames skipped for want of a calibration; the first's seq, t
    total = 0

    def unreproduced(seq: int, rec: _LiveFrame | None) -> None:
        # (with check) the live outputs of a frame left in its record: the replay did not reproduce them
        if checker is not None and rec is not None:
            checker.not_replayed(seq, rec.t_ns, rec.outputs)

    def forget_before(t_ns: int) -> None:
        # live records of frames earlier than t_ns that were not replayed: nothing will claim them now
        while live:
            seq = next(iter(live))
            if live[seq].t_ns >= t_ns:
                break
            unreproduced(seq, live.pop(seq))

    def process(frame: lf.LogMessage) -> None:
        nonlocal state, camera
        assert camera is not None
        seq = frame.sequence
        forget_before(frame.log_time)
        rec = live.pop(seq, None)
        skipped = rec is not None and rec.skipped
        image = None
        if not skipped:
            try:
                image = _frame_image(frame, camera)
            except LogFormatError as exc:  # not replayed: its live outputs (if any) were not reproduced
                bad.add(frame, str(exc))
                unreproduced(seq, rec)
                return
        heading, depth_m, manual, stop, inputs = _frame_inputs(frame, rec.inputs if rec else None, compass, depth)
        step_in = pipeline.FrameInput(frame.log_time, seq, image, heading, depth_m, manual, stop)
        state, outp = pipeline.step(state, step_in, cfg, camera)
        res.frames += 1
        res.skipped_frames += int(skipped)
        for topic, data in output_messages(seq, outp, inputs):
            writer.write(topic, frame.log_time, frame.log_time, seq, data)
            res.outputs += 1
            if tap is not None:
                schema = lf.JSON_OUTPUT_TOPICS[topic].schema_name
                tap(lf.LogMessage(topic, schema, "json", frame.log_time, frame.log_time, seq, data))
            if checker is not None and res.had_live_outputs:
                checker.replayed(topic, seq, frame.log_time, data, rec.outputs.pop(topic, None) if rec else None)
        unreproduced(seq, rec)  # live outputs of a topic the replay did not write
        c = outp.control
        if res.counterfactual_from_ns is None and rec is not None and rec.command is not None \
                and rec.command != (c.port, c.starboard, c.vertical):  # fmt: skip
            res.counterfactual_from_ns = frame.log_time

    try:
        live_topics = set(lf.LIVE_OUTPUT_TOPICS)
        for m in lf.in_log_order(all_messages()):
            total += 1
            topic = m.topic
            if tap is not None and topic not in live_topics:
                tap(m)
            if t_first is None:
                t_first = m.log_time
            if pending is not None and m.log_time > pending.log_time:
                process(pending)
                pending = None
            if end_s is not None and m.log_time - t_first > end_s * 1e9:
                break
            if topic == lf.TOPIC_COMPASS:
                compass.latest = m
            elif topic == lf.TOPIC_DEPTH:
                depth.latest = m
            elif topic in live_topics:
                res.had_live_outputs = True
                rec = live.get(m.sequence)
                if rec is None:
                    rec = live[m.sequence] = _LiveFrame(m.log_time)
                if checker is not None and (start_s is None or m.log_time - t_first >= start_s * 1e9):
                    rec.outputs[topic] = m.data  # (--check covers the frames replayed: from start_s on)
                    checker.logged(m.log_time)
                try:
                    if topic == lf.TOPIC_CONTROL:  # (unusable: the frame takes the latest telemetry instead)
                        rec.inputs, rec.command = lf.decode_control(m.data)
                    elif topic == lf.TOPIC_OBSERVATION and lf.decode_skipped(m.data):
                        rec.skipped = True
                except LogFormatError as exc:
                    bad.add(m, str(exc))
            elif topic == lf.TOPIC_CALIBRATION:
                try:
                    camera = _calibration(m, cfg)
                except LogFormatError as exc:  # the frames keep the calibration before it (if any)
                    bad.add(m, str(exc))
            elif topic == lf.TOPIC_IMAGE and (start_s is None or m.log_time - t_first >= start_s * 1e9):
                if camera is None:  # (said once, at the end: a log without any calibration would say it per frame)
                    if not n_uncalibrated:
                        first_uncalibrated = (m.sequence, m.log_time)
                    n_uncalibrated += 1
                    continue
                pending = m
            if with_inputs and topic not in live_topics:
                _copy_input(writer, m)
            if progress is not None and total % 200 == 0:
                progress(res.frames, total)
        if pending is not None:
            process(pending)
        if checker is not None:
            forget_before(_END_OF_LOG)  # (at end_s: none was read of a frame after it)
            res.divergence, short = checker.finish(cut=any(r.truncated for r in reports))
        made = reports[0].metadata.get(lf.METADATA_NAME, {})
        res.logged_by = {k: made[k] for k in PROVENANCE_FIELDS if made.get(k)}
        for rep in reports:
            res.problems.extend(rep.problems)
        if short is not None:
            res.problems.append(f"--check: the log is cut; its live outputs from log time {short} ns on are "
                                "incomplete, and the replayed ones there were not checked")  # fmt: skip
        res.problems.extend(bad.problems(_BAD_MESSAGE_CONSEQUENCES))
        res.bad_messages = bad.total
        if start_s is not None and not res.frames and total:
            res.problems.append(f"--start {start_s:g} s: no camera frame from there on (rovlog info: the log's duration)")
        if n_uncalibrated:
            seq, t = first_uncalibrated
            res.problems.append(f"{n_uncalibrated} frame(s) before any /camera/calibration, from frame {seq} at {t}: skipped")
        named = [{"file": d.path.name, "sha256": _hex(d)} for d in digests]
        end_meta = {"inputs": json.dumps(named, sort_keys=True)}
        if res.counterfactual_from_ns is not None:
            end_meta["counterfactual_from_ns"] = str(res.counterfactual_from_ns)
        writer.metadata_at_end(REPLAY_METADATA, end_meta)
        writer.close()
    except (RecorderError, KeyboardInterrupt):  # an input that cannot be read (at all, or no longer), the
        writer.abandon()  # output that cannot be written (a full disk), or stopped: none left half-written
        raise
    return res


def _copy_input(writer: LogWriter, m: lf.LogMessage) -> None:
    if m.topic not in writer.topics:
        spec = lf.spec_for(m.topic, m.schema_name)
        if spec is None:  # not a rovlog topic: nothing to write it with
            return
        writer.set_topic(m.topic, spec)
    writer.write(m.topic, m.log_time, m.publish_time, m.sequence, m.data)
