"""``rovlog view``: a log (recorded, run or replayed, or two runs side by side) as a Rerun recording.

Entities (timelines ``log_time`` and ``frame``):

- ``world``: x north, y east, z down. ``world/vehicle`` moves with the vehicle (``/sim/truth`` pose where
  present, else the compass heading and depth gauge at the origin); ``world/vehicle/camera`` is the camera
  (a Pinhole from ``/camera/calibration``, OpenCV axes) with the image, so the image sits in the 3D scene.
- Overlays on the image: the fitted tail and body lines, the row and column intervals kept by the
  projection segmentation, the projected ground-truth fish position and the track estimate with its
  1σ uncertainty.
- ``world/fish/truth`` and ``world/fish/<run>`` trajectories.
- ``plots/…``: heading, depth, range, bearing, Z with ±σ bands and truth, the thruster commands of each
  run, frame-to-command latency, link counters.
"""

from __future__ import annotations

import logging
import math
import sys
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np

from recorder import logformat as lf
from recorder.errors import LogFormatError
from recorder.writer import check_writable
from replay.errors import ViewerUnavailable, ViewerUnreachable

log = logging.getLogger(__name__)

CAM_IN_BODY = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # camera RDF axes in body FRD
FISH_PATH_POINTS = 400  # the fish's recent path in 3D (20 s at 20 Hz): true and estimated
VEHICLE_PATH_POINTS = 1200  # the vehicle's (60 s of truth)


@dataclass
class ViewStats:
    messages: int = 0
    frames: int = 0
    frames_left_out: int = 0  # by image_hz
    entities: set[str] = field(default_factory=set)
    problems: list[str] = field(default_factory=list)  # what could not be read or shown (one line each)


def _num(d: Any, key: str) -> float | None:
    """``d[key]`` as a float where ``d`` is an object and that is a finite number; else None (a field a
    message lacks, or garbage in it, is not drawn)."""
    v = d.get(key) if isinstance(d, dict) else None
    return float(v) if _drawable(v) else None


def _drawable(v: Any) -> bool:
    """A finite number Rerun can draw (its positions are float32: beyond ±1e30 is garbage anyway)."""
    return lf.finite_number(v) and -1e30 < v < 1e30


def _nums(d: Any, keys: Sequence[str]) -> list[float] | None:
    """The fields ``keys`` of ``d`` as floats where ``d`` is an object and all are finite numbers; else None."""
    vals = [_num(d, k) for k in keys]
    return None if None in vals else cast(list[float], vals)


def _vec(v: Any, n: int) -> list[float] | None:
    """``v`` as ``n`` floats where it is a list of ``n`` finite numbers; else None."""
    if isinstance(v, list) and len(v) == n and all(map(_drawable, v)):
        return [float(x) for x in v]
    return None


def blueprint(labels: list[str]) -> Any:
    import rerun.blueprint as rrb

    plots = [
        rrb.TimeSeriesView(origin="plots/range", name="range (m)"),
        rrb.TimeSeriesView(origin="plots/bearing", name="bearing (deg)"),
        rrb.TimeSeriesView(origin="plots/z", name="Z (m)"),
        rrb.TimeSeriesView(origin="plots/commands", name="thrusters"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="world/vehicle/camera", name="camera"),
                rrb.Spatial3DView(origin="world", name="3D"),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                *plots,
                rrb.Horizontal(
                    rrb.TimeSeriesView(origin="plots/vehicle", name="heading and depth"),
                    rrb.TimeSeriesView(origin="plots/latency", name="latency (ms)"),
                    rrb.TimeSeriesView(origin="plots/link", name="link counters"),
                ),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _messages(path: Path, start_s: float | None, end_s: float | None,
              report: lf.ReadReport | None = None) -> Iterator[lf.LogMessage]:  # fmt: skip
    # (as replay's: from the log's first message; the log before --start is not read, a closed file's not
    # at all, but for its calibration, which the frames after it are drawn with)
    t0 = lf.log_start_ns(path) if start_s is not None or end_s is not None else None
    since = None if start_s is None or t0 is None else t0 + int(start_s * 1e9) - 1
    for m in lf.in_log_order(lf.iter_log(path, report=report, since_ns=since, keep=lf.STICKY_TOPICS)):
        t0 = m.log_time if t0 is None else t0
        rel = (m.log_time - t0) / 1e9
        if start_s is not None and rel < start_s and m.topic not in lf.STICKY_TOPICS:
            continue
        if end_s is not None and rel > end_s:
            break
        yield m


def _yaw_matrix(heading_deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Viewer:
    def __init__(self, rec: Any, stats: ViewStats) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.stats = stats
        self.cal: Any = None
        self.vehicle = (0.0, 0.0, 0.0, 0.0)  # x, y, depth, heading
        # the paths drawn in 3D: their last points only (the whole path of a long dive would grow
        # without bound, and each frame re-logs what is drawn)
        self.truth_xyz: deque[list[float]] = deque(maxlen=FISH_PATH_POINTS)
        self.vehicle_xyz: deque[list[float]] = deque(maxlen=VEHICLE_PATH_POINTS)
        self.est_xyz: dict[str, deque[list[float]]] = {}
        self.held: dict[str, bool] = {}  # per run: the tracker held a confirmed track at its last message
        self.bad = lf.BadMessages("the log")  # messages not shown: garbage in a readable log
        # the frames drawn (view's image_hz, jpeg_quality): every one, or the first of each slot of so much
        # log time; as they are, or raw ones as JPEG
        self.image_every_ns: int | None = None
        self.jpeg_quality: int | None = None
        self._first_image_ns: int | None = None
        self._image_slot: int | None = None

    def log(self, path: str, item: Any, static: bool = False) -> None:
        self.rr.log(path, item, recording=self.rec, static=static)
        self.stats.entities.add(path)

    def scalar(self, path: str, value: Any) -> None:
        if _drawable(value):
            self.log(path, self.rr.Scalars(float(value)))

    def time(self, m: lf.LogMessage) -> None:
        self.rr.set_time("log_time", timestamp=np.datetime64(m.log_time, "ns"), recording=self.rec)

    def setup(self, labels: list[str]) -> None:
        rr = self.rr
        self.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        self.log("world/vehicle/camera", rr.Transform3D(mat3x3=CAM_IN_BODY), static=True)
        series = {
            "plots/range/truth": ("truth", [0, 160, 0]), "plots/bearing/truth": ("truth", [0, 160, 0]),
            "plots/z/truth": ("truth", [0, 160, 0]),
            "plots/vehicle/heading": ("heading (deg)", [200, 120, 0]), "plots/vehicle/depth": ("depth (m)", [0, 120, 200]),
        }  # fmt: skip
        palette = [[220, 60, 60], [60, 90, 230]]
        for i, label in enumerate(labels):
            col = palette[i % 2]
            for q in ("range", "bearing", "z"):
                series[f"plots/{q}/{label}/estimate"] = (f"{label} track", col)
                series[f"plots/{q}/{label}/plus_sd"] = (f"{label} +1σ", [*col, 90])
                series[f"plots/{q}/{label}/minus_sd"] = (f"{label} −1σ", [*col, 90])
                series[f"plots/{q}/{label}/observation"] = (f"{label} frame", [*col, 140])
            for j, name in enumerate(("port", "starboard", "vertical")):
                series[f"plots/commands/{label}/{name}"] = (f"{label} {name}", [col[0], (60 + 80 * j) % 255, col[2]])
            series[f"plots/latency/{label}"] = (f"{label} latency", col)
        for path, (name, color) in series.items():
            self.log(path, rr.SeriesLines(names=name, colors=[color]), static=True)

    # -- per topic -----------------------------------------------------------------------------------
    def calibration(self, m: lf.LogMessage) -> None:
        cam = lf.decode_calibration(m.data)  # (checks the sizes and focal lengths)
        self.cal = cam
        self.log("world/vehicle/camera", self.rr.Pinhole(
            image_from_camera=cam.matrix(), resolution=[cam.width, cam.height], image_plane_distance=0.5))  # fmt: skip

    def image(self, m: lf.LogMessage, primary: bool) -> None:
        if not primary:
            return
        every = self.image_every_ns
        if every is not None:  # the first frame of each slot of that much log time from the first frame
            if self._first_image_ns is None:
                self._first_image_ns = m.log_time
            slot = (m.log_time - self._first_image_ns) // every
            if self._image_slot is not None and slot <= self._image_slot:
                self.stats.frames_left_out += 1
                return
            self._image_slot = slot
        self.rr.set_time("frame", sequence=m.sequence, recording=self.rec)
        if m.schema_name == lf.COMPRESSED_IMAGE.schema_name:
            msg = lf.COMPRESSED_IMAGE.decode(m.data)
            media = "image/png" if msg.format == "png" else "image/jpeg"
            self.log("world/vehicle/camera/image", self.rr.EncodedImage(contents=msg.data, media_type=media))
        else:
            img = lf.decode_image(m.schema_name, m.data)
            if self.jpeg_quality is None:
                self.log("world/vehicle/camera/image", self.rr.Image(img, color_model="BGR"))
            else:  # (a tenth of the size in the recording, or less)
                ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
                if not ok:
                    raise LogFormatError(lf.TOPIC_IMAGE, f"a {img.shape} frame OpenCV cannot encode as JPEG")
                self.log("world/vehicle/camera/image", self.rr.EncodedImage(contents=jpeg.tobytes(),
                                                                            media_type="image/jpeg"))  # fmt: skip
        self.stats.frames += 1

    def truth(self, m: lf.LogMessage) -> None:
        t = lf.json_object(m.topic, m.data)
        pose = _nums(t.get("vehicle"), ("x_m", "y_m", "depth_m", "heading_deg"))
        if pose is not None:
            x, y, d, h = pose
            self.vehicle = (x, y, d, h)
            self._vehicle_transform()
            self.vehicle_xyz.append([x, y, d])
            self.log("world/vehicle_path", self.rr.LineStrips3D([list(self.vehicle_xyz)], colors=[[90, 160, 255]]))
        rel = t.get("relative")
        self.scalar("plots/range/truth", _num(rel, "range_m"))
        self.scalar("plots/bearing/truth", _num(rel, "bearing_deg"))
        self.scalar("plots/z/truth", _num(rel, "z_m"))
        where = _nums(t.get("fish"), ("x_m", "y_m", "depth_m"))
        if where is not None:
            self.truth_xyz.append(where)
            self.log("world/fish/truth", self.rr.LineStrips3D([list(self.truth_xyz)], colors=[[0, 200, 0]]))
        fwd = _num(rel, "forward_m")
        if self.cal is not None and t.get("fish_in_view") is True and fwd:
            right, down = _num(rel, "right_m") or 0.0, _num(rel, "z_m") or 0.0
            u = self.cal.fx * right / fwd + self.cal.cx
            vv = self.cal.fy * down / fwd + self.cal.cy
            if not (_drawable(u) and _drawable(vv)):
                return
            self.log("world/vehicle/camera/image/truth", self.rr.Points2D([[u, vv]], radii=6, colors=[[0, 220, 0]],
                                                                         labels=["truth"]))  # fmt: skip

    def _vehicle_transform(self) -> None:
        x, y, d, h = self.vehicle
        self.log("world/vehicle", self.rr.Transform3D(translation=[x, y, d], mat3x3=_yaw_matrix(h)))

    def compass(self, m: lf.LogMessage, has_truth: bool) -> None:
        heading = lf.decode_heading(m.data)
        self.scalar("plots/vehicle/heading", heading)
        if not has_truth:
            self.vehicle = (self.vehicle[0], self.vehicle[1], self.vehicle[2], float(heading))
            self._vehicle_transform()

    def depth(self, m: lf.LogMessage, has_truth: bool) -> None:
        depth = lf.decode_depth(m.data)
        self.scalar("plots/vehicle/depth", depth)
        if not has_truth:
            self.vehicle = (self.vehicle[0], self.vehicle[1], float(depth), self.vehicle[3])

    def observation(self, m: lf.LogMessage, label: str, primary: bool) -> None:
        o = lf.json_object(m.topic, m.data)
        for q in ("range", "bearing", "z"):
            key = f"{q}_m" if q != "bearing" else "bearing_deg"
            self.scalar(f"plots/{q}/{label}/observation", o.get(key))
        if not primary:
            return
        base = "world/vehicle/camera/image"
        lines = [ln for ln in (_vec(o.get(k), 4) for k in ("tail_line", "body_line")) if ln is not None]
        self.log(f"{base}/features", self.rr.LineStrips2D([[[ln[0], ln[1]], [ln[2], ln[3]]] for ln in lines],
                 colors=[[255, 60, 200]], radii=1.5))  # fmt: skip
        boxes = []
        rows = _vec(o.get("row_interval"), 2)
        if self.cal is not None and rows is not None:
            r0, r1 = rows
            c0, c1 = _vec(o.get("col_interval"), 2) or [0.0, self.cal.width - 1.0]
            boxes.append([c0, r0, c1 - c0, r1 - r0])
        reason = o.get("reason")
        self.boxes(f"{base}/segmentation", boxes, [255, 200, 0], reason if isinstance(reason, str) and reason else "kept")
        win = _vec(o.get("window"), 4)  # the tracking window the frame was searched in (none: the whole frame)
        wins = [[win[0], win[1], win[2] - win[0], win[3] - win[1]]] if win else []
        self.boxes(f"{base}/window", wins, [90, 160, 255], "search window")

    def boxes(self, path: str, xywh: Sequence[Sequence[float]], color: Sequence[int], label: str) -> None:
        """Image boxes ``[x, y, width, height]`` (none clears the entity), all in one colour and label."""
        self.log(path, self.rr.Boxes2D(array=np.array(xywh, dtype=float).reshape(-1, 4),
                 array_format=self.rr.Box2DFormat.XYWH, colors=[color], labels=[label] * len(xywh)))  # fmt: skip

    def track(self, m: lf.LogMessage, label: str, primary: bool) -> None:
        t = lf.json_object(m.topic, m.data)
        status, seq = t.get("status"), t.get("frame_seq")
        held = status in ("tracking", "coasting")
        if held != self.held.get(label, False):  # the track's story as events beside the link's
            what = "confirmed" if held else f"dropped ({status})"
            self.log("log/track", self.rr.TextLog(f"{label}: track {what} at frame {seq}"))
        self.held[label] = held
        if t.get("replaced") is True:
            self.log("log/track", self.rr.TextLog(f"{label}: track replaced at frame {seq} by the "
                                                  "measurements its gate had rejected"))  # fmt: skip
        for q, key, sd in (("range", "range_m", "range_sd_m"), ("bearing", "bearing_deg", "bearing_sd_deg"),
                           ("z", "z_m", "z_sd_m")):  # fmt: skip
            v, s = _num(t, key), _num(t, sd)
            self.scalar(f"plots/{q}/{label}/estimate", v)
            if v is not None and s is not None:
                self.scalar(f"plots/{q}/{label}/plus_sd", v + s)
                self.scalar(f"plots/{q}/{label}/minus_sd", v - s)
        range_m, bearing, z_m = _num(t, "range_m"), _num(t, "bearing_deg"), _num(t, "z_m")
        if range_m is None or bearing is None or z_m is None:
            return
        b = math.radians(bearing)
        fwd, right, down = range_m * math.cos(b), range_m * math.sin(b), z_m
        x, y, d, h = self.vehicle
        p = np.array([x, y, d]) + _yaw_matrix(h) @ np.array([fwd, right, down])
        path = self.est_xyz.setdefault(label, deque(maxlen=FISH_PATH_POINTS))
        path.append(p.tolist())
        self.log(f"world/fish/{label}", self.rr.LineStrips3D([list(path)], colors=[[220, 60, 60]]))
        if primary and self.cal is not None and fwd > 0.05:
            u, v = self.cal.fx * right / fwd + self.cal.cx, self.cal.fy * down / fwd + self.cal.cy
            r_px = max(4.0, self.cal.fx * (_num(t, "range_sd_m") or 0.0) / max(fwd, 0.1) * 0.25
                       + self.cal.fx * math.radians(_num(t, "bearing_sd_deg") or 0.0))  # fmt: skip
            if not (_drawable(u) and _drawable(v) and _drawable(r_px)):
                return
            self.log("world/vehicle/camera/image/track", self.rr.Points2D([[u, v]], radii=r_px,
                     colors=[[255, 60, 60, 120]], labels=[f"{label} {status}"]))  # fmt: skip

    def control(self, m: lf.LogMessage, label: str) -> None:
        c = lf.json_object(m.topic, m.data)
        for name in ("port", "starboard", "vertical"):
            self.scalar(f"plots/commands/{label}/{name}", c.get(name))

    def thrusters(self, m: lf.LogMessage, label: str, has_live: bool) -> None:
        t = lf.json_object(m.topic, m.data)
        self.scalar(f"plots/latency/{label}", t.get("latency_ms"))
        if not has_live:  # a recorded log: the commands actually sent
            for name in ("port", "starboard", "vertical"):
                self.scalar(f"plots/commands/{label}/{name}", t.get(name))

    def link_status(self, m: lf.LogMessage) -> None:
        s = lf.json_object(m.topic, m.data)
        if s.get("kind") == "counters":
            counters = s.get("counters")
            for k in ("frames_ok", "checksum_errors", "timeouts", "resyncs", "camera_dropped"):
                self.scalar(f"plots/link/{k}", counters.get(k) if isinstance(counters, dict) else None)
        else:
            self.log("log/events", self.rr.TextLog(f"{s.get('component')} {s.get('state')}: {s.get('message', '')}"))


def dispatch(v: _Viewer, m: lf.LogMessage, label: str, primary: bool, has_truth: bool, has_live: bool) -> None:
    """Log one message of one run into the recording."""
    v.stats.messages += 1
    v.time(m)
    try:
        _show(v, m, label, primary, has_truth, has_live)
    except LogFormatError as exc:  # garbage in a readable log: not shown, counted (ViewStats.problems)
        v.bad.add(m, str(exc))


def _show(v: _Viewer, m: lf.LogMessage, label: str, primary: bool, has_truth: bool, has_live: bool) -> None:
    topic = m.topic
    if topic == lf.TOPIC_CALIBRATION and primary:
        v.calibration(m)
    elif topic == lf.TOPIC_IMAGE:
        v.image(m, primary)
    elif topic == lf.TOPIC_TRUTH and primary:
        v.truth(m)
    elif topic == lf.TOPIC_COMPASS and primary:
        v.compass(m, has_truth)
    elif topic == lf.TOPIC_DEPTH and primary:
        v.depth(m, has_truth)
    elif topic == lf.TOPIC_OBSERVATION:
        v.observation(m, label, primary)
    elif topic == lf.TOPIC_TRACK:
        v.track(m, label, primary)
    elif topic == lf.TOPIC_CONTROL:
        v.control(m, label)
    elif topic == lf.TOPIC_THRUSTERS:
        v.thrusters(m, label, has_live)
    elif topic == lf.TOPIC_LINK_STATUS and primary:
        v.link_status(m)


def _spawn_viewer(rec: Any, bp: Any) -> None:
    """A Rerun viewer spawned and ``rec`` connected to it: the ``rerun`` installed beside this Python
    (a virtual environment's, whose bin/ need not be on PATH), else the one on PATH."""
    import rerun as rr

    beside = Path(sys.executable).with_name("rerun")  # (not resolved: a venv's python is a symlink)
    try:
        rr.spawn(executable_path=str(beside) if beside.is_file() else None, default_blueprint=bp, recording=rec)
    except RuntimeError as exc:  # (rerun_bindings: no viewer executable, or it would not start)
        raise ViewerUnavailable(_first_line(exc)) from None


def _first_line(exc: BaseException) -> str:
    """The first non-empty line of an error's text, without its full stop (rerun's run to a page)."""
    return next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__).rstrip(".")


def _flush(rec: Any) -> None:
    """Everything logged to ``rec`` delivered; :class:`ViewerUnreachable` if its viewer never answered."""
    try:
        rec.flush()
    except RuntimeError as exc:  # (rerun_bindings: a gRPC sink that could not connect)
        raise ViewerUnreachable(_first_line(exc)) from None


def open_recording(name: str, labels: list[str], *, save: Path | None = None, spawn: bool = False,
                   connect: str | None = None) -> tuple[Any, _Viewer]:  # fmt: skip
    """A Rerun recording with the default blueprint, to a file, a spawned viewer or a running one."""
    import rerun as rr

    if save is not None:
        check_writable(save)  # (UnwritableOutput, before anything is read or recorded)
    rec = rr.RecordingStream("rovlog", recording_id=f"rovlog-{name}")
    bp = blueprint(labels)
    if save is not None:
        rec.save(str(save), default_blueprint=bp)
    elif spawn:
        _spawn_viewer(rec, bp)
    elif connect:
        rec.connect_grpc(connect, default_blueprint=bp)
    v = _Viewer(rec, ViewStats())
    v.setup(labels)
    return rec, v


class LiveView:
    """Streams a live or replaying loop's messages into Rerun as they are written (``--rerun``)."""

    def __init__(self, name: str, *, save: Path | None = None, connect: str | None = None, spawn: bool = False,
                 has_truth: bool = False) -> None:  # fmt: skip
        self.rec, self.viewer = open_recording(name, ["run"], save=save, spawn=spawn or (save is None and not connect),
                                               connect=connect)  # fmt: skip
        self.has_truth = has_truth

    def feed(self, m: lf.LogMessage) -> None:
        dispatch(self.viewer, m, "run", True, self.has_truth, True)

    def close(self) -> None:
        try:
            _flush(self.rec)
        except ViewerUnreachable as exc:  # (the dive itself is in the log: said, not raised)
            log.warning("%s", exc)
        self.rec.disconnect()
        for problem in self.viewer.bad.problems("not shown"):
            log.warning("%s", problem)


def view(
    logs: list[Path],
    *,
    save: Path | None = None,
    spawn: bool = False,
    connect: str | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    image_hz: float | None = None,
    jpeg_quality: int | None = None,
) -> ViewStats:
    """One log, or two runs side by side, as a Rerun recording. ``image_hz``: the camera frames drawn, at
    most so many a second of log time (a long dive's recording stays small; every other message is drawn);
    ``jpeg_quality``: raw frames drawn as JPEG of this quality (compressed ones are drawn as they are)."""
    if image_hz is not None and not (math.isfinite(image_hz) and image_hz > 0):
        raise ValueError(f"--image-hz {image_hz}: expected a positive number of frames a second")
    if jpeg_quality is not None and not 1 <= jpeg_quality <= 100:
        raise ValueError(f"--jpeg-quality {jpeg_quality}: expected 1..100")
    labels = ["A", "B"][: len(logs)] if len(logs) > 1 else ["run"]
    rec, v = open_recording(logs[0].stem, labels, save=save, spawn=spawn, connect=connect)
    v.image_every_ns = None if image_hz is None else round(1e9 / image_hz)
    v.jpeg_quality = jpeg_quality
    for i, (path, label) in enumerate(zip(logs, labels, strict=True)):
        topics = lf.log_topics(path)
        has_truth, has_live = lf.TOPIC_TRUTH in topics, lf.TOPIC_CONTROL in topics
        report, v.bad = lf.ReadReport(str(path)), lf.BadMessages(str(path))
        for m in _messages(path, start_s, end_s, report):
            dispatch(v, m, label, i == 0, has_truth, has_live)
        v.stats.problems.extend([*report.problems, *v.bad.problems("not shown")])
    _flush(rec)
    if save is not None:
        rec.disconnect()
    return v.stats
