"""The rovlog log format: topics, schemas and codecs, and a robust streaming reader. One module.

Every topic has one :class:`TopicSpec` (name, schema, encodings) that carries its own codec. Telemetry is
JSON with a JSON Schema (so Foxglove plots it); camera topics use Foxglove's well-known protobuf schemas.
JSON is written canonically (sorted keys, no spaces) so identical content gives identical bytes.

Reading never loads a whole file: :func:`iter_log` walks the records in file order, one chunk in memory
at a time, and reads what it can of a truncated or damaged file, saying what it skipped in a
:class:`ReadReport`. See ``docs/log-format.md`` for every field, unit and frame.
"""

from __future__ import annotations

import bisect
import io
import json
import json.scanner
import logging
import operator
import os
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import cv2
import lz4.frame
import numpy as np
import zstandard
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.data_stream import ReadDataStream
from mcap.exceptions import InvalidMagic
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.summary import Summary
from mcap_protobuf.schema import build_file_descriptor_set

from hwlink.camera_model import CameraIntrinsics
from hwlink.messages import Telemetry, ThrusterCommand
from recorder.digest import FileDigest
from recorder.errors import IncompatibleLogVersion, LogFormatError, NotAnMcapFile, UnreadableLog

log = logging.getLogger(__name__)

LOG_FORMAT_VERSION = 1
"""Bumped when a reader of the previous version could not read the new files correctly."""

METADATA_NAME = "rovlog"
PROFILE = ""

TOPIC_IMAGE = "/camera/image"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_COMPASS = "/rov/compass"
TOPIC_DEPTH = "/rov/depth"
TOPIC_THRUSTERS = "/rov/thrusters"
TOPIC_LINK_STATUS = "/link/status"
TOPIC_TRUTH = "/sim/truth"
TOPIC_OBSERVATION = "/track/observation"
TOPIC_TRACK = "/track/state"
TOPIC_CONTROL = "/control/command"
LIVE_OUTPUT_TOPICS = (TOPIC_OBSERVATION, TOPIC_TRACK, TOPIC_CONTROL)
STICKY_TOPICS = frozenset({TOPIC_CALIBRATION})
"""Sent once and in force until the next: the writer repeats the latest at the start of each file of a split
series, and a reader from a time on (``iter_log(since_ns=…, keep=STICKY_TOPICS)``) keeps it from before."""


# ---------------------------------------------------------------------------------------------------
# JSON topics
# ---------------------------------------------------------------------------------------------------


_CANONICAL_ENCODER = json.JSONEncoder(sort_keys=True, separators=(",", ":"), allow_nan=False)
"""Configured once, never changed: ``json.dumps`` with these options would build an encoder per call
(a tenth of the cost of a replayed frame's three output messages). ``encode`` keeps no state between calls."""
_C_MAKE_ENCODER = getattr(json.encoder, "c_make_encoder", None)
_ENCODE_STR = json.encoder.encode_basestring_ascii


def canonical_json(obj: Mapping[str, Any]) -> bytes:
    """Deterministic JSON bytes: sorted keys, compact separators, no NaN (use null)."""
    if _C_MAKE_ENCODER is None:  # a Python without the C accelerator
        return _CANONICAL_ENCODER.encode(obj).encode()
    # What _CANONICAL_ENCODER.encode(obj) runs — json's C encoder with the same options (ensure_ascii, no
    # indent, ":" and ",", sort_keys, no skipkeys, no NaN) and a fresh dict of markers for the circular
    # reference check — without the Python layers of encode/iterencode around it (they cost a tenth of it).
    c = _CANONICAL_ENCODER
    encoder = _C_MAKE_ENCODER({}, c.default, _ENCODE_STR, None, c.key_separator, c.item_separator, True, False, False)
    return "".join(encoder(obj, 0)).encode()


_JSON_SCAN = json.scanner.make_scanner(json.JSONDecoder())
"""json's scanner with ``json.loads``'s default decoder options; keeps no state between calls."""


def json_loads(data: bytes) -> Any:
    """``json.loads(data)``, for one log message, without most of its Python layers (a third of the cost).

    The common case — UTF-8 text that is one JSON value with no whitespace around it, as
    :func:`canonical_json` writes — goes straight to the scanner ``json.loads`` ends in, with the same
    options, so gives the same value. Anything else (another encoding or a byte-order mark, whose first
    bytes cannot start a JSON value as UTF-8; surrounding whitespace; bad JSON) is left to ``json.loads``
    itself, with its result or error."""
    try:
        text = data.decode()
        value, end = _JSON_SCAN(text, 0)
    except (UnicodeDecodeError, StopIteration, ValueError, RecursionError):
        return json.loads(data)
    return value if end == len(text) else json.loads(data)


def json_object(topic: str, data: bytes) -> dict[str, Any]:
    """A JSON topic's message as a dict (:func:`json_loads`); ``LogFormatError`` naming the topic when it is
    not one: not UTF-8, not JSON, or a JSON value other than an object."""
    try:
        obj = json_loads(data)
    except (ValueError, RecursionError) as exc:  # (JSONDecodeError and UnicodeDecodeError are ValueErrors)
        raise LogFormatError(topic, f"not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise LogFormatError(topic, f"not a JSON object but {_shown(obj)}")
    return obj


def number_field(obj: Mapping[str, Any], key: str, where: str, *, nullable: bool = False) -> float | None:
    """``obj[key]``: a finite number, as written (an int stays an int), or None where ``nullable`` and it is
    null or absent; otherwise ``LogFormatError`` naming ``where.key`` and what is there."""
    v = obj.get(key)
    if v is None:
        if nullable:
            return None
        raise LogFormatError(f"{where}.{key}", "missing" if key not in obj else "null, expected a number")
    if not finite_number(v):
        raise LogFormatError(f"{where}.{key}", f"expected a finite number, got {_shown(v)}")
    return v  # type: ignore[no-any-return]


def required_number(obj: Mapping[str, Any], key: str, where: str) -> float:
    """:func:`number_field` of a field that must be there."""
    v = number_field(obj, key, where)
    assert v is not None  # (number_field raises for a missing or null one)
    return v


def finite_number(v: object) -> bool:
    """An int or float (not a bool) that is a finite float: an int of magnitude below 2¹⁰²³."""
    if type(v) is float:
        return v - v == 0.0  # False for ±inf and NaN
    if type(v) is int:
        return -_INT_LIMIT < v < _INT_LIMIT
    return False


_INT_LIMIT = 2**1023
"""Ints from here up are refused as numbers (2¹⁰²⁴ and above overflow the conversion to float)."""


def _shown(v: object, limit: int = 40) -> str:
    """A JSON value as it would read in the log, cut to ``limit`` characters."""
    try:
        text = json.dumps(v, allow_nan=True)
    except (TypeError, ValueError, RecursionError):
        text = repr(v)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _num(description: str, nullable: bool = True) -> dict[str, Any]:
    return {"type": ["number", "null"] if nullable else "number", "description": description}


@dataclass(frozen=True)
class JsonTopic:
    """A JSON-encoded topic with its JSON Schema; ``required`` keys must be present when encoding."""

    topic: str
    schema_name: str
    title: str
    properties: Mapping[str, Any]
    required: tuple[str, ...]

    message_encoding = "json"
    schema_encoding = "jsonschema"

    def schema_bytes(self) -> bytes:
        schema = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": self.title,
            "type": "object",
            "properties": dict(self.properties),
            "required": list(self.required),
        }
        return canonical_json(schema)

    def encode(self, message: Mapping[str, Any]) -> bytes:
        missing = [k for k in self.required if k not in message]
        if missing:
            raise LogFormatError(self.topic, f"missing field(s) {', '.join(missing)}")
        try:
            return canonical_json(message)
        except (TypeError, ValueError) as exc:
            raise LogFormatError(self.topic, f"not encodable as JSON: {exc}") from exc

    def decode(self, data: bytes) -> dict[str, Any]:
        """The message as a dict (:func:`json_object`)."""
        return json_object(self.topic, data)


COMPASS = JsonTopic(
    TOPIC_COMPASS,
    "rovlog.Compass",
    "Vehicle attitude from the compass/attitude sensor",
    {
        "heading_deg": _num("Magnetic heading, degrees clockwise from north, 0..360", nullable=False),
        "pitch_deg": _num("Pitch, degrees, nose up positive (PRO 4 only; null on PRO 3)"),
        "roll_deg": _num("Roll, degrees, starboard down positive (PRO 4 only; null on PRO 3)"),
    },
    ("heading_deg",),
)

DEPTH = JsonTopic(
    TOPIC_DEPTH,
    "rovlog.Depth",
    "Depth gauge and water temperature",
    {
        "depth_m": _num("Depth below the surface, metres, from gauge pressure (fresh water)", nullable=False),
        "pressure_mbar": _num("Gauge pressure, millibar"),
        "water_temp_c": _num("Water temperature, degrees Celsius (PRO 4 only)"),
        "tether_voltage_v": _num("Tether voltage at the vehicle, volts (PRO 4 full CSR read only)"),
    },
    ("depth_m",),
)

THRUSTERS = JsonTopic(
    TOPIC_THRUSTERS,
    "rovlog.Thrusters",
    "The thruster command actually written to the link",
    {
        "port": _num("Port thruster, -1..1, positive pushes the vehicle forward", nullable=False),
        "starboard": _num("Starboard thruster, -1..1, positive pushes the vehicle forward", nullable=False),
        "vertical": _num("Vertical thruster, -1..1, positive pushes the vehicle down", nullable=False),
        "lights": _num("Main lights, 0..1", nullable=False),
        "camera_tilt_deg": _num("Camera tilt command, degrees"),
        "source": {"type": "string", "description": "Who commanded it: idle, manual, controller, stop"},
        "frame_seq": {"type": ["integer", "null"], "description": "Live loop: the camera frame this answers"},
        "latency_ms": _num("Live loop: from the frame's receipt to this command on the wire, ms"),
    },
    ("port", "starboard", "vertical", "lights", "source"),
)

LINK_STATUS = JsonTopic(
    TOPIC_LINK_STATUS,
    "rovlog.LinkStatus",
    "Link, camera and writer state changes and periodic counters",
    {
        "kind": {"type": "string", "description": "event (a state change) or counters (periodic)"},
        "component": {"type": "string", "description": "link, camera, truth or writer"},
        "state": {"type": "string", "description": "e.g. connected, disconnected, no-reply, streaming, ended"},
        "message": {"type": "string", "description": "Human-readable explanation"},
        "counters": {"type": "object", "description": "Counters at this time (bytes_in, frames_ok, ...)"},
    },
    ("kind", "component", "state"),
)

TRUTH = JsonTopic(
    TOPIC_TRUTH,
    "rovlog.SimTruth",
    "Simulator ground truth for one rendered camera frame",
    {
        "frame_seq": {"type": "integer", "description": "Simulator frame number"},
        "render_time_ns": {"type": "integer", "description": "When the frame was rendered, ns (sim clock)"},
        "fish_in_view": {"type": "boolean", "description": "The fish is visible in this frame"},
        "relative": {
            "type": "object",
            "description": "Fish relative to the camera (x right, y down, z forward)",
            "properties": {
                "range_m": _num("sqrt(forward^2 + right^2), metres"),
                "bearing_deg": _num("atan2(right, forward), degrees, positive right of centre"),
                "z_m": _num("Down offset, metres, positive below the optical axis"),
            },
        },
        "vehicle": {"type": "object", "description": "Vehicle pose in the world (x north, y east, z down)"},
        "fish": {"type": "object", "description": "Fish pose and size"},
    },
    ("frame_seq", "render_time_ns", "fish_in_view", "relative"),
)


def encode_compass(t: Telemetry) -> bytes | None:
    """``/rov/compass`` from a vehicle reply; None when the reply carries no heading."""
    if t.heading_deg is None:
        return None
    return COMPASS.encode({"heading_deg": t.heading_deg, "pitch_deg": t.pitch_deg, "roll_deg": t.roll_deg})


def encode_depth(t: Telemetry) -> bytes | None:
    """``/rov/depth`` from a vehicle reply; None when the reply carries no depth."""
    if t.depth_m is None:
        return None
    return DEPTH.encode(
        {
            "depth_m": t.depth_m,
            "pressure_mbar": t.pressure_mbar,
            "water_temp_c": t.water_temp_c,
            "tether_voltage_v": t.tether_voltage_v,
        }
    )


def decode_heading(data: bytes) -> float:
    """``/rov/compass``: the heading, checked (``LogFormatError`` naming the field)."""
    return required_number(json_object(TOPIC_COMPASS, data), "heading_deg", TOPIC_COMPASS)


def decode_depth(data: bytes) -> float:
    """``/rov/depth``: the depth, checked (``LogFormatError`` naming the field)."""
    return required_number(json_object(TOPIC_DEPTH, data), "depth_m", TOPIC_DEPTH)


def decode_truth(data: bytes) -> dict[str, Any]:
    """``/sim/truth`` as read from a log, checked (:func:`check_truth`)."""
    return check_truth(json_object(TOPIC_TRUTH, data))


def check_truth(obj: dict[str, Any]) -> dict[str, Any]:
    """A ``/sim/truth`` record with the fields its readers use checked (``LogFormatError`` naming the first
    that is not as the schema says): ``frame_seq`` and ``render_time_ns`` integers, ``fish_in_view`` a flag,
    ``relative`` an object whose range, bearing and Z are numbers or null. Returns ``obj``."""
    for key in ("frame_seq", "render_time_ns"):
        if type(obj.get(key)) is not int:
            raise LogFormatError(f"{TOPIC_TRUTH}.{key}", f"expected an integer, got {_shown(obj.get(key))}")
    if type(obj.get("fish_in_view")) is not bool:
        raise LogFormatError(f"{TOPIC_TRUTH}.fish_in_view", f"expected true or false, got {_shown(obj.get('fish_in_view'))}")
    rel = obj.get("relative")
    if not isinstance(rel, dict):
        raise LogFormatError(f"{TOPIC_TRUTH}.relative", f"expected an object, got {_shown(rel)}")
    for key in ("range_m", "bearing_deg", "z_m"):
        number_field(rel, key, f"{TOPIC_TRUTH}.relative", nullable=True)
    return obj


def encode_thrusters(
    c: ThrusterCommand, source: str, frame_seq: int | None = None, latency_ms: float | None = None
) -> bytes:
    """``/rov/thrusters``: the command as written to the link, who asked for it, and (live loop) the
    frame it answers and the latency from that frame's receipt."""
    msg: dict[str, object] = {
        "port": c.port,
        "starboard": c.starboard,
        "vertical": c.vertical,
        "lights": c.lights,
        "camera_tilt_deg": c.camera_tilt_deg,
        "source": source,
    }
    if frame_seq is not None:
        msg["frame_seq"] = frame_seq
        msg["latency_ms"] = latency_ms
    return THRUSTERS.encode(msg)


_FRAME_SEQ = {"type": "integer", "description": "Sequence number of the /camera/image frame this came from"}

OBSERVATION = JsonTopic(
    TOPIC_OBSERVATION,
    "rovlog.TrackObservation",
    "The single-frame estimator's result (seed 000, sections 4-5)",
    {
        "frame_seq": _FRAME_SEQ,
        "found": {"type": "boolean", "description": "A fish was found in this frame"},
        "skipped": {"type": "boolean", "description": "The live loop was late and did not process this frame"},
        "stage": {"type": "string", "description": "When not found: the stage that rejected the frame"},
        "reason": {"type": "string", "description": "When not found: why"},
        "range_m": _num("sqrt(forward^2 + right^2), metres"),
        "bearing_deg": _num("atan2(right, forward), degrees, positive right of centre"),
        "z_m": _num("Down offset from the optical axis, metres, positive below"),
        "range_sd_m": _num("Propagated standard deviation of range_m"),
        "bearing_sd_deg": _num("Propagated standard deviation of bearing_deg"),
        "z_sd_m": _num("Propagated standard deviation of z_m"),
        "cov": {"type": ["array", "null"], "description": "3x3 covariance of (range_m, bearing_deg, z_m), row-major"},
        "l_tail_px": _num("Length of the fitted tail line, pixels"),
        "l_body_px": _num("Width of the body line, pixels"),
        "d_tail_m": _num("Distance from the tail feature (eq. 10), metres"),
        "d_body_m": _num("Distance from the body line (eq. 10), metres"),
        "d_fused_m": _num("Variance-weighted fusion D_k (eqs. 11-12), metres"),
        "tail_line": {"type": ["array", "null"], "description": "[u0, v0, u1, v1] pixels"},
        "body_line": {"type": ["array", "null"], "description": "[u0, v0, u1, v1] pixels"},
        "row_interval": {"type": ["array", "null"], "description": "[first, last] image rows kept by segmentation"},
        "col_interval": {"type": ["array", "null"], "description": "[first, last] image columns kept"},
        "blob": {
            "type": ["object", "null"],
            "description": "When not found: where an unmeasurable (end-on) fish is, the largest region of the "
            "thresholded response: u_px, v_px (centroid), width_px, height_px, area_px, bearing_deg, "
            "elevation (down offset per metre ahead), bearing_sd_deg, elevation_sd, range_m and range_sd_m "
            "(coarse, from the region's height); null if none",
        },
        "window": {
            "type": ["array", "null"],
            "description": "[u0, v0, u1, v1] the search window (tracking window) the frame was searched in: "
            "columns u0 <= u < u1, rows v0 <= v < v1; null: the whole frame",
        },
    },
    ("frame_seq", "found"),
)

TRACK = JsonTopic(
    TOPIC_TRACK,
    "rovlog.TrackState",
    "The Kalman tracker's filtered relative position of the fish",
    {
        "frame_seq": _FRAME_SEQ,
        "status": {"type": "string", "description": "tracking, coasting, lost or none"},
        "range_m": _num("Filtered range, metres"),
        "bearing_deg": _num("Filtered bearing, degrees"),
        "z_m": _num("Filtered down offset, metres"),
        "range_sd_m": _num("Standard deviation of range_m"),
        "bearing_sd_deg": _num("Standard deviation of bearing_deg"),
        "z_sd_m": _num("Standard deviation of z_m"),
        "v_forward_mps": _num("Velocity along the optical axis, m/s"),
        "v_right_mps": _num("Velocity to the right, m/s"),
        "v_down_mps": _num("Velocity downwards, m/s"),
        "range_rate_mps": _num("d(range)/dt, m/s"),
        "bearing_rate_dps": _num("d(bearing)/dt, degrees/s"),
        "blob_update": {"type": "boolean", "description": "An end-on blob (bearing and elevation only) "
                        "was applied this frame; the range is a prediction"},
        "replaced": {"type": "boolean", "description": "Measurements the track's gate rejected, consistent "
                     "with one another, replaced the track this frame (the estimate jumps)"},
    },
    ("frame_seq", "status"),
)

CONTROL = JsonTopic(
    TOPIC_CONTROL,
    "rovlog.ControlCommand",
    "The visual-servo controller's thruster command for one frame",
    {
        "frame_seq": _FRAME_SEQ,
        "port": _num("-1..1, positive pushes forward", nullable=False),
        "starboard": _num("-1..1, positive pushes forward", nullable=False),
        "vertical": _num("-1..1, positive pushes down", nullable=False),
        "mode": {"type": "string", "description": "tracking, coasting, searching, stopped or manual"},
        "yaw_cmd": _num("Yaw PID output before mixing"),
        "surge_cmd": _num("Surge PID output before mixing"),
        "heave_cmd": _num("Heave PID output before mixing"),
        "inputs": {"type": "object", "description": "Telemetry the controller used: heading_deg, depth_m, "
                   "compass_seq, depth_seq, manual, stop"},
    },
    ("frame_seq", "port", "starboard", "vertical", "mode"),
)

JSON_OUTPUT_TOPICS: Mapping[str, JsonTopic] = {t.topic: t for t in (OBSERVATION, TRACK, CONTROL)}


def decode_control(data: bytes) -> tuple[dict[str, Any], tuple[float, float, float]]:
    """``/control/command`` as a replay reads it: the live step's ``inputs`` (heading and depth, each a
    number or null; ``manual`` null or three numbers; ``stop`` a flag or null; absent: ``{}``) and the
    command ``(port, starboard, vertical)``, every field checked (``LogFormatError`` naming it)."""
    obj = json_object(TOPIC_CONTROL, data)
    port, starboard, vertical = (required_number(obj, k, TOPIC_CONTROL) for k in ("port", "starboard", "vertical"))
    inputs = obj.get("inputs") or {}
    where = f"{TOPIC_CONTROL}.inputs"
    if not isinstance(inputs, dict):
        raise LogFormatError(where, f"expected an object, got {_shown(inputs)}")
    number_field(inputs, "heading_deg", where, nullable=True)
    number_field(inputs, "depth_m", where, nullable=True)
    manual = inputs.get("manual")
    if manual and not (isinstance(manual, list) and len(manual) == 3 and all(map(finite_number, manual))):
        raise LogFormatError(f"{where}.manual", f"expected null or [port, starboard, vertical], got {_shown(manual)}")
    if inputs.get("stop") is not None and type(inputs["stop"]) is not bool:
        raise LogFormatError(f"{where}.stop", f"expected true, false or null, got {_shown(inputs['stop'])}")
    return inputs, (port, starboard, vertical)


def decode_skipped(data: bytes) -> bool:
    """``/track/observation``: whether the live loop skipped the frame (``skipped``, a flag; absent: no)."""
    v = json_object(TOPIC_OBSERVATION, data).get("skipped")
    if v is not None and type(v) is not bool:
        raise LogFormatError(f"{TOPIC_OBSERVATION}.skipped", f"expected true, false or null, got {_shown(v)}")
    return bool(v)


# ---------------------------------------------------------------------------------------------------
# Protobuf topics (Foxglove well-known schemas)
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProtobufTopic:
    topic: str
    message_class: Any

    message_encoding = "protobuf"
    schema_encoding = "protobuf"

    @property
    def schema_name(self) -> str:
        return str(self.message_class.DESCRIPTOR.full_name)

    def schema_bytes(self) -> bytes:
        return bytes(build_file_descriptor_set(self.message_class).SerializeToString())

    def decode(self, data: bytes) -> Any:
        msg = self.message_class()
        try:
            msg.ParseFromString(data)
        except Exception as exc:  # protobuf raises its own DecodeError, not a subclass of ValueError
            raise LogFormatError(self.topic, f"bad {self.schema_name} message: {exc}") from exc
        return msg


RAW_IMAGE = ProtobufTopic(TOPIC_IMAGE, RawImage)
COMPRESSED_IMAGE = ProtobufTopic(TOPIC_IMAGE, CompressedImage)
CALIBRATION = ProtobufTopic(TOPIC_CALIBRATION, CameraCalibration)

@dataclass(frozen=True)
class CopiedTopic:
    """A topic as a file declares it — its schema's name, encoding and bytes as they are there — for a
    writer that copies messages unchanged (``rovlog recover``), whatever rovlog's own spec of the topic."""

    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    schema_data: bytes

    def schema_bytes(self) -> bytes:
        return self.schema_data


TopicSpec = JsonTopic | ProtobufTopic | CopiedTopic

JSON_TOPICS: Mapping[str, JsonTopic] = {t.topic: t for t in (COMPASS, DEPTH, THRUSTERS, LINK_STATUS, TRUTH)}


def _set_stamp(msg: Any, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(t_ns, 1_000_000_000)


# ---------------------------------------------------------------------------------------------------
# Image codecs: an explicit table
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImageCodec:
    """How ``/camera/image`` frames are stored. ``encode`` takes an H×W×3 uint8 BGR frame."""

    name: str
    spec: ProtobufTopic
    format: str  # CompressedImage.format, or RawImage.encoding for raw

    def encode(self, frame: np.ndarray, t_ns: int, frame_id: str = "camera") -> bytes:
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise LogFormatError(TOPIC_IMAGE, f"expected H×W×3 uint8 BGR, got {frame.dtype} {frame.shape}")
        if self.name == "raw":
            msg = RawImage(
                frame_id=frame_id,
                width=frame.shape[1],
                height=frame.shape[0],
                encoding="bgr8",
                step=frame.shape[1] * 3,
                data=np.ascontiguousarray(frame).tobytes(),
            )
        else:
            ext = ".png" if self.name == "png" else ".jpg"
            params = [int(cv2.IMWRITE_PNG_COMPRESSION), 1] if self.name == "png" else [int(cv2.IMWRITE_JPEG_QUALITY), 90]
            ok, buf = cv2.imencode(ext, frame, params)
            if not ok:
                raise LogFormatError(TOPIC_IMAGE, f"{self.name} encoding failed")
            msg = CompressedImage(frame_id=frame_id, format=self.format, data=buf.tobytes())
        _set_stamp(msg, t_ns)
        return bytes(msg.SerializeToString())


IMAGE_CODECS: Mapping[str, ImageCodec] = {
    "raw": ImageCodec("raw", RAW_IMAGE, "bgr8"),
    "png": ImageCodec("png", COMPRESSED_IMAGE, "png"),
    "jpeg": ImageCodec("jpeg", COMPRESSED_IMAGE, "jpeg"),
}


def spec_for(topic: str, schema_name: str) -> TopicSpec | None:
    """The spec of a rovlog topic as found in a log (images: by the schema they were written with)."""
    if topic in JSON_TOPICS:
        return JSON_TOPICS[topic]
    if topic in JSON_OUTPUT_TOPICS:
        return JSON_OUTPUT_TOPICS[topic]
    if topic == TOPIC_IMAGE:
        return RAW_IMAGE if schema_name == RAW_IMAGE.schema_name else COMPRESSED_IMAGE
    if topic == TOPIC_CALIBRATION:
        return CALIBRATION
    return None


def get_image_codec(name: str) -> ImageCodec:
    try:
        return IMAGE_CODECS[name]
    except KeyError:
        raise LogFormatError("--image-codec", f"unknown codec {name!r}; known: {', '.join(IMAGE_CODECS)}") from None


_RAW_ENCODINGS = {"bgr8": (3, False), "rgb8": (3, True), "mono8": (1, False)}


def decode_image(schema_name: str, data: bytes) -> np.ndarray:
    """Decode a ``/camera/image`` message to H×W×3 uint8 BGR — exactly what later stages consume."""
    if schema_name == RAW_IMAGE.schema_name:
        msg = RAW_IMAGE.decode(data)
        if msg.encoding not in _RAW_ENCODINGS:
            raise LogFormatError(TOPIC_IMAGE, f"unsupported raw encoding {msg.encoding!r}")
        channels, rgb = _RAW_ENCODINGS[msg.encoding]
        row = msg.width * channels
        if msg.step < row or len(msg.data) < msg.step * msg.height:
            raise LogFormatError(TOPIC_IMAGE, f"raw image data too short for {msg.width}×{msg.height}")
        arr = np.frombuffer(msg.data, np.uint8, count=msg.step * msg.height).reshape(msg.height, msg.step)
        arr = arr[:, :row].reshape(msg.height, msg.width, channels)
        if channels == 1:
            return cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR)
        return np.ascontiguousarray(arr[:, :, ::-1]) if rgb else arr
    if schema_name == COMPRESSED_IMAGE.schema_name:
        return _imdecode(data, cv2.IMREAD_COLOR)
    raise LogFormatError(TOPIC_IMAGE, f"unknown image schema {schema_name!r}")


def _imdecode(data: bytes, flags: int) -> np.ndarray:
    """A ``foxglove.CompressedImage`` message's picture through ``cv2.imdecode`` with ``flags``."""
    msg = COMPRESSED_IMAGE.decode(data)
    if not msg.data:
        raise LogFormatError(TOPIC_IMAGE, f"empty {msg.format or 'compressed'} image")
    try:
        img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), flags)
    except cv2.error as exc:
        raise LogFormatError(TOPIC_IMAGE, f"undecodable {msg.format or 'compressed'} image: {exc.err}") from None
    if img is None:
        raise LogFormatError(TOPIC_IMAGE, f"undecodable {msg.format or 'compressed'} image")
    return img


def decode_grey(schema_name: str, data: bytes) -> np.ndarray:
    """Decode a ``/camera/image`` message straight to H×W uint8 grey: what the estimator consumes, live and
    in replay alike. (JPEG decodes to grey three times faster than to colour: libjpeg skips the chroma.)"""
    if schema_name == COMPRESSED_IMAGE.schema_name:
        return _imdecode(data, cv2.IMREAD_GRAYSCALE)
    return cv2.cvtColor(decode_image(schema_name, data), cv2.COLOR_BGR2GRAY)


# ---------------------------------------------------------------------------------------------------
# Camera calibration
# ---------------------------------------------------------------------------------------------------


def encode_calibration(cam: CameraIntrinsics, t_ns: int) -> bytes:
    """``foxglove.CameraCalibration``: K row-major 3×3, R identity, P = [K | 0], plumb-bob D."""
    k = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
    msg = CameraCalibration(
        frame_id=cam.frame_id,
        width=cam.width,
        height=cam.height,
        distortion_model="plumb_bob",
        D=list(cam.distortion),
        K=k,
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )
    _set_stamp(msg, t_ns)
    return bytes(msg.SerializeToString())


MAX_IMAGE_SIDE = 16384
"""The largest camera width or height a log may declare (a garbage calibration must not size buffers)."""


def decode_calibration(data: bytes) -> CameraIntrinsics:
    msg = CALIBRATION.decode(data)
    if len(msg.K) != 9:
        raise LogFormatError(TOPIC_CALIBRATION, f"K has {len(msg.K)} elements, expected 9")
    if not (0 < msg.width <= MAX_IMAGE_SIDE and 0 < msg.height <= MAX_IMAGE_SIDE):
        raise LogFormatError(TOPIC_CALIBRATION, f"a {msg.width}×{msg.height} camera: each side must be 1…{MAX_IMAGE_SIDE}")
    if not all(map(finite_number, msg.K)):
        raise LogFormatError(f"{TOPIC_CALIBRATION}.K", f"not all finite: {list(msg.K)}")
    if not (msg.K[0] > 0.0 and msg.K[4] > 0.0):
        raise LogFormatError(f"{TOPIC_CALIBRATION}.K", f"focal lengths must be > 0, got fx={msg.K[0]}, fy={msg.K[4]}")
    return CameraIntrinsics(
        width=msg.width,
        height=msg.height,
        fx=msg.K[0],
        fy=msg.K[4],
        cx=msg.K[2],
        cy=msg.K[5],
        distortion=tuple(msg.D),
        frame_id=msg.frame_id or "camera",
    )


# ---------------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------------


class LogMessage(NamedTuple):
    """One message as read from a log (a tuple: cheap to make, which matters at 10⁵ messages/s)."""

    topic: str
    schema_name: str
    message_encoding: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class ReadReport:
    """What :func:`iter_log` could and could not read."""

    path: str
    messages: int = 0
    complete: bool = False  # a footer was reached: the file was closed properly
    truncated: bool = False
    skipped_chunks: int = 0
    skipped_regions: int = 0  # damaged stretches of records read past (to the next whole chunk)
    salvaged_messages: int = 0  # messages read from a chunk cut by the end of the file (not CRC-checked)
    problems: list[str] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    unknown_channel_messages: int = 0
    declared: dict[str, CopiedTopic] = field(default_factory=dict)
    """Each topic read, as the file declared it (its first channel's, for a topic of several)."""

    def add_problem(self, text: str) -> None:
        log.info("%s", text)
        self.problems.append(text)

    def skip_chunk(self, where: str, start_ns: int, end_ns: int, exc: Exception) -> None:
        """A damaged chunk (``where`` in the file) skipped: it alone is lost."""
        self.skipped_chunks += 1
        self.add_problem(f"{self.path}: skipped a damaged chunk {where} ({start_ns}..{end_ns} ns): {exc}")

    def salvage(self, where: str, how: str, cut: CutChunk) -> None:
        """What a crash left of a chunk (``where`` in the file; ``how`` it ends) read: counted and said."""
        n = cut.messages
        self.salvaged_messages += n
        self.add_problem(f"{self.path}: the chunk {where} ({cut.start_ns}..{cut.end_ns} ns) {how}: its first {n} "
                         f"message(s) read, not CRC-checked (the CRC covers the whole chunk); {cut.bytes_lost} bytes "
                         "of its records lost")  # fmt: skip


TOPIC_STATS_METADATA = "rovlog.topics"
"""The metadata record a rovlog writer closes each file with: for each topic (key), its :class:`TopicStats`
as canonical JSON (value). ``rovlog info`` describes a closed file from it and the summary, reading none of
its chunks; a file without it (not written by rovlog, or a writer that hit a write error) is read through."""


@dataclass(slots=True)
class TopicStats:
    """What ``rovlog info`` reports of one topic's messages in a file, counted message by message."""

    count: int = 0
    bytes: int = 0  # of message data
    first_ns: int | None = None
    last_ns: int | None = None
    last_seq: int | None = None  # the highest sequence number
    gaps: int = 0  # sequence numbers missing between the lowest and the highest
    out_of_order: int = 0  # messages whose sequence number is not above every earlier one's

    def add(self, log_time: int, seq: int, size: int) -> None:
        self.count += 1
        self.bytes += size
        if self.first_ns is None or log_time < self.first_ns:
            self.first_ns = log_time
        if self.last_ns is None or log_time > self.last_ns:
            self.last_ns = log_time
        last = self.last_seq
        if last is not None:
            if seq > last + 1:
                self.gaps += seq - last - 1
            elif seq <= last:
                self.out_of_order += 1
        if last is None or seq > last:
            self.last_seq = seq

    def to_text(self) -> str:
        """The value of this topic's key in :data:`TOPIC_STATS_METADATA`."""
        return canonical_json(
            {"bytes": self.bytes, "count": self.count, "first_ns": self.first_ns, "gaps": self.gaps,
             "last_ns": self.last_ns, "last_seq": self.last_seq, "out_of_order": self.out_of_order}
        ).decode()  # fmt: skip

    @classmethod
    def from_text(cls, topic: str, text: str) -> TopicStats:
        """:meth:`to_text`'s value read back; ``LogFormatError`` naming the topic and field if it is not one."""
        obj = json_object(f"{TOPIC_STATS_METADATA}[{topic}]", text.encode())
        values: dict[str, int | None] = {}
        for name in ("count", "bytes", "gaps", "out_of_order", "first_ns", "last_ns", "last_seq"):
            v = obj.get(name)
            optional = name in ("first_ns", "last_ns", "last_seq")
            if not ((v is None and optional) or (type(v) is int and v >= 0)):
                raise LogFormatError(f"{TOPIC_STATS_METADATA}[{topic}].{name}", f"expected a count, got {_shown(v)}")
            values[name] = v
        return cls(**values)  # type: ignore[arg-type]


class BadMessages:
    """Messages a reader skipped because their contents are not usable (garbage in a readable file): a
    count per topic, with the first one's log time, sequence and reason. A reader never stops at garbage."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.counts: dict[str, int] = {}
        self.first: dict[str, tuple[int, int, str]] = {}

    def add(self, m: LogMessage, reason: str) -> None:
        n = self.counts.get(m.topic, 0)
        if not n:
            self.first[m.topic] = (m.log_time, m.sequence, reason)
            log.info("%s: %s message at log time %d unusable: %s", self.source, m.topic, m.log_time, reason)
        self.counts[m.topic] = n + 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def problems(self, consequence: str | Mapping[str, str] = "skipped") -> list[str]:
        """One line per topic: how many, what was done with them (``consequence``, or by topic, "skipped"
        for any other), and the first one."""
        out = []
        for topic in sorted(self.counts):
            t, seq, reason = self.first[topic]
            done = consequence if isinstance(consequence, str) else consequence.get(topic, "skipped")
            out.append(f"{self.source}: {self.counts[topic]} {topic} message(s) not usable, {done}; the first "
                       f"at log time {t} ns (sequence {seq}): {reason}")  # fmt: skip
        return out


def check_version(path: str, metadata: Mapping[str, str]) -> None:
    found = metadata.get("log_format_version")
    if found is None:
        return
    try:
        major = int(str(found).split(".")[0])
    except ValueError:
        raise LogFormatError(f"{path}: metadata log_format_version", f"not a version: {found!r}") from None
    if major > LOG_FORMAT_VERSION:
        raise IncompatibleLogVersion(path, str(found), LOG_FORMAT_VERSION)


MCAP_MAGIC = b"\x89MCAP0\r\n"
# MCAP's opcodes, those the reader needs by name
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_ATTACHMENT, _OP_METADATA, _OP_DATA_END = 0x07, 0x09, 0x0C, 0x0F
_OP_LAST_DEFINED = 0x0F  # (the opcodes MCAP defines: 0x01 … 0x0F)
_TOP_LEVEL: Mapping[int, Any] = {
    _OP_CHUNK: Chunk, _OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_METADATA: Metadata, _OP_FOOTER: Footer,
    _OP_ATTACHMENT: Attachment,  # (attachments read, not skipped by their length: checked)
}  # fmt: skip
_SUMMARY_ONLY = frozenset({0x08, 0x0A, 0x0B, 0x0D, 0x0E})  # chunk, attachment, metadata indexes; statistics; offsets
_MAX_PADDING = 16
"""Bytes after a record's fields taken as padding (MCAP allows any record some, for the fields of later
versions; the conformance suite pads with 3); more is a damaged length, which took the records after it.
(A chunk's own contents are checked, and what its length claims beyond them is read past the same way.)
Taking real padding for damage would lose little: reading goes on from the next whole chunk."""
_ATTACHMENT_RECORDS: Mapping[int, Any] = {_OP_ATTACHMENT: Attachment, _OP_FOOTER: Footer}


def _records(
    f: BinaryIO,
    size: int,
    pos: list[int],
    parse: Mapping[int, Any] = _TOP_LEVEL,
    messages: bool = True,
    resume_at: int | None = None,
) -> Iterator[Any]:
    """Top-level records in file order: the ones a reader of messages needs (chunks, schemas, channels,
    messages, metadata, footer; or the record types ``parse`` names, and messages only if ``messages``) are
    parsed; indexes and statistics are skipped unread (parsing mcap's message indexes costs as much as the
    messages themselves). ``pos[0]`` is the end of the last whole record, ``pos[1]`` its start. Raises on the first damaged or
    missing byte. ``resume_at``: from the record that starts there (a chunk found past damage), not from
    the file's start and its magic."""
    if resume_at is None:
        if f.read(8) != MCAP_MAGIC:
            raise InvalidMagic(0)
        pos[0] = 8
    else:
        f.seek(resume_at)
        pos[0] = resume_at
    chunked = False  # a chunk seen: a message outside one after it means the reader is out of step
    data_ended = False  # the Data End record seen: the summary section follows
    while True:
        pos[1] = pos[0]  # (where the record begins)
        head = f.read(9)
        if len(head) < 9:
            raise LogFormatError("record", "end of file before the footer" if not head else "record header cut")
        op, length = _RECORD_HEAD.unpack(head)
        if op == 0:  # (no record has it: zeros where records should be, as a crash can leave a file's end)
            raise LogFormatError("record", "opcode 0x00, which no record has")
        if op == _OP_HEADER and pos[0] != 8:
            raise LogFormatError("record", f"a header at byte {pos[0]}, not at the start of the file")
        if op in _SUMMARY_ONLY and not data_ended:  # (an opcode byte changed: its length is not one to skip by)
            raise LogFormatError("record", f"opcode 0x{op:02x}, of the summary, at byte {pos[0]} in the data section")
        data_ended = data_ended or op == _OP_DATA_END
        if length > RECORD_SIZE_LIMIT:
            raise LogFormatError("record", f"length {length} of opcode 0x{op:02x} is beyond any real record")
        cls = parse.get(op)
        if cls is None and not (messages and op == _OP_MESSAGE):
            if pos[0] + 9 + length > size:
                raise LogFormatError("record", f"opcode 0x{op:02x} record cut by the end of the file")
            _check_skip(f, size, op, length, pos[0])
            f.seek(pos[0] + 9 + length)
            pos[0] += 9 + length
            continue
        # what damage makes look like records: a footer before the end of the file (an opcode byte changed),
        # a message outside any chunk after chunks (a skipped record's length changed, putting the reader
        # inside an uncompressed chunk)
        if op == _OP_FOOTER and (length != 20 or pos[0] + 9 + 20 + len(MCAP_MAGIC) != size):
            raise LogFormatError("record", f"a footer at byte {pos[0]}, not at the end of the file")
        if op == _OP_MESSAGE and chunked:
            raise LogFormatError("record", "a message outside any chunk, after chunks")
        chunked = chunked or op == _OP_CHUNK
        body = f.read(length)
        if len(body) < length:
            raise LogFormatError("record", f"opcode 0x{op:02x} record cut by the end of the file")
        stream = ReadDataStream(io.BytesIO(body))
        record = Message.read(stream, length) if op == _OP_MESSAGE else cls.read(stream)
        if op == _OP_CHUNK:
            if not _chunk_fits(body):  # (its length field changed: the next record is not where it says)
                raise LogFormatError("record", f"a chunk of {9 + length} bytes shorter than its fields")
        elif length - stream.count >= _MAX_PADDING:  # (its length field changed: it took the records after it)
            raise LogFormatError("record", f"opcode 0x{op:02x} record at byte {pos[0]} longer than its fields")
        pos[0] += 9 + length
        yield record
        if op == _OP_FOOTER:
            return


def _check_skip(f: BinaryIO, size: int, op: int, length: int, at: int) -> None:
    """A record about to be skipped unread by its length, from ``f`` just past its 9-byte head at byte
    ``at``: a skip by a changed length would land anywhere, so what can be checked is. A message index's
    entries' length, 6 bytes in, says how long it is, and a Data End is 4 bytes, give or take a little
    padding; a record of an opcode MCAP does not define is skipped, as MCAP says, unless a whole chunk
    begins inside what it claims (then its length, or its opcode, is damage). Moves ``f``."""
    if op == _OP_MESSAGE_INDEX:
        entries = f.read(6)
        pad = length - 6 - int.from_bytes(entries[2:6], "little") if len(entries) == 6 else -1
        if not 0 <= pad < _MAX_PADDING:
            raise LogFormatError("record", f"a message index at byte {at} whose length is not its entries'")
    elif op == _OP_DATA_END and not 4 <= length < 4 + _MAX_PADDING:
        raise LogFormatError("record", f"a data end record at byte {at} of length {length}, not 4")
    elif op > _OP_LAST_DEFINED:
        inside = _next_chunk(f, size, at)
        if inside is not None and inside < at + 9 + length:
            raise LogFormatError("record", f"opcode 0x{op:02x} record at byte {at} over the whole chunk at byte {inside}")


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time (MCAP Message)


def _chunk_records(chunk: Chunk) -> list[Any]:
    """Records of one chunk: Schema and Channel records, and each Message as a plain tuple
    ``(channel_id, sequence, log_time, publish_time, data)``. mcap's ``breakup_chunk`` builds a record
    object per message through a byte stream (about 60,000 messages/s here); this reads the fixed
    Message header with one ``struct`` call (several times faster). Raises on a damaged chunk."""
    if chunk.compression == "zstd":
        buf = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        buf = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        buf = bytes(chunk.data)
    else:
        raise LogFormatError("chunk", f"unknown compression {chunk.compression!r}")
    if len(buf) != chunk.uncompressed_size:
        raise LogFormatError("chunk", f"decompressed to {len(buf)} bytes, expected {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(buf) != chunk.uncompressed_crc:
        raise LogFormatError("chunk", "CRC mismatch")
    out, _ = _inner_records(buf)
    return out


def _inner_records(buf: bytes, cut: bool = False, times: tuple[int, int] | None = None) -> tuple[list[Any], int]:
    """The records in a chunk's uncompressed bytes (:func:`_chunk_records`) and where the last whole one
    ends. Raises on a damaged one; with ``cut`` (the bytes stop where a file was cut: :func:`_cut_chunk`),
    stops instead at the first record that is not whole and sound, or (``times``: the chunk's message start
    and end time) whose message was not logged in the chunk's span."""
    out: list[Any] = []
    pos, n = 0, len(buf)
    head, msg = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    while pos < n:
        try:
            if pos + 9 > n:
                raise LogFormatError("chunk", f"record header cut at byte {pos} of {n}")
            op, length = head(buf, pos)
            body, end = pos + 9, pos + 9 + length
            if end > n:
                raise LogFormatError("chunk", f"record at byte {pos} overruns the chunk ({length} bytes)")
            if op == _OP_MESSAGE:
                if length < 22:
                    raise LogFormatError("chunk", f"message record at byte {pos} too short ({length} bytes)")
                record: Any = (*msg(buf, body), buf[body + 22 : end])
                if times is not None and not times[0] <= record[2] <= times[1]:
                    raise LogFormatError("chunk", f"message at byte {pos} logged outside the chunk's span")
            elif op == _OP_SCHEMA:
                record = Schema.read(ReadDataStream(io.BytesIO(buf[body:end])))
            elif op == _OP_CHANNEL:
                record = Channel.read(ReadDataStream(io.BytesIO(buf[body:end])))
            elif cut and not 0 < op <= _OP_LAST_DEFINED:  # (zeros, or garbage, where the write stopped)
                raise LogFormatError("chunk", f"opcode 0x{op:02x} at byte {pos}")
            else:
                record = None
        except Exception:  # (mcap's record readers raise many types on damaged bytes)
            if cut:
                return out, pos
            raise
        if record is not None:
            out.append(record)
        pos = end
    return out, pos


@dataclass(frozen=True)
class CutChunk:
    """What could be read of a Chunk record cut by the end of the file (a recorder killed while writing
    it, a power cut): its whole records up to the cut, which its CRC, over the whole chunk, cannot check."""

    records: list[Any]  # as :func:`_chunk_records` gives them
    start_ns: int  # the chunk's message start and end time, from its header
    end_ns: int
    bytes_read: int  # of its uncompressed records: those whole records
    bytes_lost: int  # of its uncompressed records: the rest

    @property
    def messages(self) -> int:
        return sum(1 for r in self.records if type(r) is tuple)


def _cut_chunk(f: BinaryIO, at: int, size: int) -> CutChunk | None:
    """The start of a Chunk record at byte ``at`` that the end of the file (``size`` bytes) cuts, read as
    far as it goes: its records uncompressed ("", or zstd and lz4 as far as their blocks are whole), each
    record whole and sound and its message logged in the chunk's span. None when the bytes there are not
    the head of a cut chunk."""
    f.seek(at)
    buf = f.read(min(size - at, RECORD_SIZE_LIMIT + 9))
    if len(buf) < _CHUNK_HEAD.size:
        return None
    op, length, start, end, usize, _crc, clen = _CHUNK_HEAD.unpack_from(buf)
    if op != _OP_CHUNK or at + 9 + length <= size or not _plausible_chunk_head(length, start, end, usize, clen):
        return None
    name_end = _CHUNK_HEAD.size + clen
    if buf[_CHUNK_HEAD.size : name_end] != _COMPRESSIONS[clen] or len(buf) < name_end + 8:
        return None
    records_len = int.from_bytes(buf[name_end : name_end + 8], "little")
    return _salvage(_COMPRESSIONS[clen], buf[name_end + 8 : name_end + 8 + records_len], usize, start, end)


_SALVAGE_PIECE = 256
"""Compressed bytes given to the decompressor at a time when salvaging: a block of 4 bytes (an RLE block)
can expand to 128 KiB, so a piece gives at most 8 MiB past the size the chunk's header states."""


def _salvage(compression: bytes, data: bytes, usize: int, start: int, end: int) -> CutChunk:
    """The whole records at the start of a chunk's records ``data`` (its compressed bytes, as far as they
    were written): decompressed as far as their blocks are whole, each record whole and sound and its
    message logged in [``start``, ``end``]."""
    if compression == b"":
        inner = data[:usize]
    else:  # fed a little at a time, up to the size the header states: garbage cannot make it expand without end
        d: Any = zstandard.ZstdDecompressor().decompressobj() if compression == b"zstd" else lz4.frame.LZ4FrameDecompressor()
        parts: list[bytes] = []
        got = 0
        try:
            for i in range(0, len(data), _SALVAGE_PIECE):
                parts.append(d.decompress(data[i : i + _SALVAGE_PIECE]))
                got += len(parts[-1])
                if got >= usize:
                    break
        except Exception as exc:  # (damaged where the file stops: what the whole blocks before it gave is kept)
            log.debug("salvaging a chunk: decompression stopped after %d bytes: %s", got, exc)
        inner = b"".join(parts)[:usize]
    records, whole = _inner_records(inner, cut=True, times=(start, end))
    return CutChunk(records, start, end, whole, usize - whole)


def _zero_tailed(chunk: Chunk) -> tuple[CutChunk, int] | None:
    """A chunk that did not decompress or whose CRC failed because its bytes end in zeros where their
    writing stopped (a crash on a file system that had made the file longer than what reached the disk;
    the caller has seen the zeros run on past the chunk, or the file end there): what it holds before the
    zeros, as a cut chunk's, and how many zeros. None unless the records read as far as they go end where
    the zeros begin or in a record the zeros cut (not in garbage: damage)."""
    data = bytes(chunk.data)
    stripped = data.rstrip(b"\0")
    zeros = len(data) - len(stripped)
    compression = chunk.compression.encode()
    if zeros == 0 or compression not in _COMPRESSIONS.values():
        return None
    cut = _salvage(compression, stripped, chunk.uncompressed_size, chunk.message_start_time, chunk.message_end_time)
    if not cut.records:
        return None
    if compression == b"":  # the record after the last whole one must be one the zeros cut
        rest = stripped[cut.bytes_read :]
        if len(rest) >= 9 and 9 + int.from_bytes(rest[1:9], "little") <= len(rest):
            return None  # (a whole record there was refused: garbage, not a cut)
    return cut, zeros


RECORD_SIZE_LIMIT = 512 * 2**20
"""No record rovlog writes is near this; a larger length field is garbage, not a reason to allocate."""


def open_log(path: str | Path) -> BinaryIO:
    """A log opened for reading; :class:`UnreadableLog` (one line, naming it) when it cannot be (gone since
    it was named, not readable by this user)."""
    try:
        return open(path, "rb")
    except OSError as exc:
        raise UnreadableLog(path, exc.strerror or str(exc)) from exc


def read_summary(f: BinaryIO, path: str | Path = "") -> Summary | None:
    """A log's summary section (channels, statistics, chunk and metadata indexes), found from its footer;
    None when the file has none that can be read (a truncated file: a killed recorder)."""
    try:
        f.seek(0)  # (mcap's reader begins where the file is)
        summary = make_reader(f).get_summary()
    except Exception as exc:  # the mcap library raises many types on a missing or damaged summary
        log.debug("%s: no summary (%s)", path, exc)
        return None
    finally:
        f.seek(0)
    return summary


def summary_of(path: str | Path) -> Summary | None:
    """:func:`read_summary` of the log at ``path``."""
    with open_log(path) as f:
        return read_summary(f, path)


def _record_at(f: BinaryIO, size: int, offset: int, op: int, cls: Any) -> Any:
    """The record of opcode ``op`` that an index says starts at byte ``offset``."""
    if not 8 <= offset <= size - 9:
        raise LogFormatError("index", f"offset {offset} outside the file ({size} bytes)")
    f.seek(offset)
    found, length = _RECORD_HEAD.unpack(f.read(9))
    if found != op or offset + 9 + length > size or length > RECORD_SIZE_LIMIT:
        raise LogFormatError("index", f"no opcode 0x{op:02x} record at byte {offset}")
    return cls.read(ReadDataStream(io.BytesIO(f.read(length))))


def _indexed_metadata_records(f: BinaryIO, summary: Summary) -> list[Metadata]:
    """A closed file's metadata records, in file order, found through its summary's metadata index;
    ``LogFormatError`` where the index does not lead to one (of the name it gives)."""
    size = os.fstat(f.fileno()).st_size
    out = []
    for mi in sorted(summary.metadata_indexes, key=lambda mi: mi.offset):
        try:
            rec = _record_at(f, size, mi.offset, _OP_METADATA, Metadata)
        except LogFormatError:
            raise
        except Exception as exc:  # the mcap library raises many types on damaged bytes
            raise LogFormatError("index", f"metadata record at byte {mi.offset} unreadable: {exc}") from exc
        if rec.name != mi.name:
            raise LogFormatError("index", f"metadata record at byte {mi.offset} is {rec.name!r}, not {mi.name!r}")
        out.append(rec)
    return out


def indexed_metadata(f: BinaryIO, summary: Summary) -> dict[str, dict[str, str]]:
    """A closed file's metadata by record name (of two of one name, the later), through its summary's
    metadata index; ``LogFormatError`` where the index does not lead to its records."""
    return {rec.name: dict(rec.metadata) for rec in _indexed_metadata_records(f, summary)}


def iter_attachments(path: str | Path) -> Iterator[tuple[str, str, bytes]]:
    """A log's attachments ``(name, media type, data)`` in file order, as far as the file can be read. A
    closed file's are found through its summary (its statistics count them, its index says where they
    are); a truncated file's (a killed recorder's), whose summary is gone, by walking its records: the
    others are skipped unread (a seek per record), the footer apart."""
    with open_log(path) as f:
        summary = read_summary(f, path)
        st = summary.statistics if summary is not None else None
        if summary is not None and st is not None and len(summary.attachment_indexes) == st.attachment_count:
            size = os.fstat(f.fileno()).st_size
            try:
                found = [_record_at(f, size, ai.offset, _OP_ATTACHMENT, Attachment)
                         for ai in sorted(summary.attachment_indexes, key=lambda ai: ai.offset)]  # fmt: skip
            except Exception as exc:  # an index that does not lead to its records: walk the file instead
                log.debug("%s: attachment index unusable (%s)", path, exc)
            else:
                yield from ((a.name, a.media_type, bytes(a.data)) for a in found)
                return
            f.seek(0)
        records = _records(f, os.fstat(f.fileno()).st_size, [0, 0], parse=_ATTACHMENT_RECORDS, messages=False)
        while True:
            try:
                rec = next(records)
            except StopIteration:
                return
            except Exception as exc:  # damaged, cut, or not MCAP at all: the attachments before are all there are
                log.debug("%s: attachments read up to a damaged record: %s", path, exc)
                return
            if isinstance(rec, Attachment):
                yield rec.name, rec.media_type, bytes(rec.data)


class _Channels:
    """The Schema and Channel records read so far, and each channel's (topic, schema name, encoding)."""

    def __init__(self) -> None:
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.heads: dict[int, tuple[str, str, str]] = {}  # channel id → (topic, schema name, encoding)

    def add(self, rec: Schema | Channel) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
            self.heads.clear()
        else:
            self.channels[rec.id] = rec
            self.heads.pop(rec.id, None)

    def head(self, ch_id: int) -> tuple[str, str, str] | None:
        ch = self.channels.get(ch_id)
        if ch is None:
            return None
        sc = self.schemas.get(ch.schema_id)
        head = self.heads[ch_id] = (ch.topic, sc.name if sc else "", ch.message_encoding)
        return head

    def declared(self, ch_id: int) -> CopiedTopic:
        ch = self.channels[ch_id]
        sc = self.schemas.get(ch.schema_id)
        return CopiedTopic(ch.topic, sc.name if sc else "", sc.encoding if sc else "", ch.message_encoding,
                           bytes(sc.data) if sc else b"")  # fmt: skip


_CHUNK_HEAD = struct.Struct("<BQQQQII")  # opcode, length; message start and end time, uncompressed size
# and CRC, the compression name's length (MCAP Chunk, up to its compression name)
_COMPRESSIONS = {0: b"", 3: b"lz4", 4: b"zstd"}  # by the name's length
_SCAN_BLOCK = 1 << 20


def _plausible_chunk_head(length: int, start: int, end: int, usize: int, clen: int) -> bool:
    """The fields of a Chunk record's head (:data:`_CHUNK_HEAD`) are a chunk's: a known compression's name
    length, a record length that holds the fields and is no larger than any real record, start ≤ end time,
    an uncompressed size no larger either."""
    return clen in _COMPRESSIONS and 40 + clen <= length <= RECORD_SIZE_LIMIT and start <= end and usize <= RECORD_SIZE_LIMIT


def _next_chunk(f: BinaryIO, size: int, after: int) -> int | None:
    """Where the first whole, undamaged Chunk record after byte ``after`` starts, or None: the damaged
    stretch runs to the end. A candidate is an opcode byte 0x06 whose header is a chunk's (a length that
    fits the file, start ≤ end time, a known compression named, the records' length agreeing with the
    record's), and it counts only if it decompresses to its stated size with its stated CRC: a chance
    0x06 in compressed data passes the header alone about once in 2³² tries, and the CRC too, never."""
    base = after + 1
    while base < size:
        f.seek(base)
        buf = f.read(_SCAN_BLOCK + _CHUNK_HEAD.size)
        i = buf.find(b"\x06")
        while 0 <= i < _SCAN_BLOCK and i + _CHUNK_HEAD.size <= len(buf):
            at = base + i
            op, length, start, end, usize, _crc, clen = _CHUNK_HEAD.unpack_from(buf, i)
            if (_plausible_chunk_head(length, start, end, usize, clen) and length <= size - at - 9
                    and _whole_chunk_at(f, at, length)):  # fmt: skip
                return at
            i = buf.find(b"\x06", i + 1)
        if len(buf) < _SCAN_BLOCK + _CHUNK_HEAD.size:
            return None
        base += _SCAN_BLOCK
    return None


def _whole_chunk_at(f: BinaryIO, at: int, length: int) -> bool:
    """The record at byte ``at`` (opcode and length read) is a chunk whose records can be read."""
    f.seek(at + 9)
    body = f.read(length)
    if not _chunk_fits(body):
        return False
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        if chunk.compression.encode() != _COMPRESSIONS.get(len(chunk.compression)):
            return False
        _chunk_records(chunk)
    except Exception:  # (not a chunk after all: the scan goes on)
        return False
    return True


def _chunk_record_length(chunk: Chunk) -> int:
    # opcode and length; start, end, uncompressed size, CRC; the compression name; the records
    return 9 + 8 + 8 + 8 + 4 + 4 + len(chunk.compression) + 8 + len(chunk.data)


def _chunk_fits(body: bytes) -> bool:
    """A Chunk record's body holds its fields: start, end, uncompressed size (8 bytes each), CRC (4), the
    compression name (4 + its length), the records (8 + their declared length). (More is padding, which
    MCAP allows any record, for fields of later versions.)"""
    if len(body) < 40:
        return False
    name = int.from_bytes(body[28:32], "little")
    if len(body) < 40 + name:
        return False
    return 40 + name + int.from_bytes(body[32 + name : 40 + name], "little") <= len(body)


def _indexed_records(
    f: BinaryIO, path: str, summary: Summary, since_ns: int, keep: frozenset[str], report: ReadReport
) -> Iterator[list[Any]] | None:
    """:func:`iter_log`'s records from ``since_ns`` on, found through the summary's indexes, a list at a time:
    the metadata records, the schemas and channels, then the records of each chunk (:func:`_chunk_records`)
    that holds a message logged from ``since_ns`` on, or one of a ``keep`` topic (by its message indexes;
    a chunk without any is read), in file order; no other chunk is read. None (nothing read) when an index
    does not lead to the records it names: the file is then read through instead."""
    size = os.fstat(f.fileno()).st_size
    try:
        metadata = _indexed_metadata_records(f, summary)
    except LogFormatError as exc:
        log.debug("%s: metadata index unusable (%s): read through", path, exc)
        return None
    # every chunk indexed (a chunk index record lost to damage leaves the statistics' count above the
    # indexes'), and no two overlapping
    st = summary.statistics
    ordered = sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)
    if st is None or st.chunk_count != len(ordered) or any(
        a.chunk_start_offset + a.chunk_length > b.chunk_start_offset for a, b in zip(ordered, ordered[1:], strict=False)
    ):
        log.debug("%s: chunk indexes incomplete or overlapping: read through", path)
        return None
    keep_ids = {ch.id for ch in summary.channels.values() if ch.topic in keep}
    chunks = [ci for ci in ordered
              if ci.message_end_time >= since_ns or not ci.message_index_offsets
              or not keep_ids.isdisjoint(ci.message_index_offsets)]  # fmt: skip
    for ci in chunks:  # each where its index says, of the length it says (a 9-byte read each)
        if not 8 <= ci.chunk_start_offset <= size - 9:
            log.debug("%s: chunk index points outside the file (byte %d): read through", path, ci.chunk_start_offset)
            return None
        f.seek(ci.chunk_start_offset)
        head = f.read(9)
        if len(head) < 9 or _RECORD_HEAD.unpack(head) != (_OP_CHUNK, ci.chunk_length - 9):
            log.debug("%s: chunk index does not match the chunk at byte %d: read through", path, ci.chunk_start_offset)
            return None

    def records() -> Iterator[list[Any]]:
        yield [*metadata, *summary.schemas.values(), *summary.channels.values()]
        for ci in chunks:
            try:
                inner = _chunk_records(_record_at(f, size, ci.chunk_start_offset, _OP_CHUNK, Chunk))
            except Exception as exc:  # any damage loses this one chunk only
                report.skip_chunk(f"at byte {ci.chunk_start_offset}", ci.message_start_time, ci.message_end_time, exc)
                continue
            yield inner
        report.complete = True

    return records()


def _file_records(f: BinaryIO, path: str, report: ReadReport) -> Iterator[list[Any]]:
    """:func:`iter_log`'s records of a file read through, a list at a time: a top-level record, or the
    records of one chunk (:func:`_chunk_records`; an unchunked message in the same tuple form). Up to the
    last whole record of a truncated file; a damaged chunk is skipped; where the records themselves are
    damaged (a length field changed, bytes lost or overwritten in the middle), reading goes on from the
    next whole chunk after the damage (:func:`_next_chunk`); all of it said in ``report``."""
    size = os.fstat(f.fileno()).st_size
    pos = [0, 0]
    records = _records(f, size, pos)
    first = True
    good = 0  # the end of the last record read (records skipped unread since, e.g. indexes, not counted)

    def read_on(start: int, resume: int, why: str) -> Iterator[list[Any]]:
        # past the damage from ``start``: the records from the whole chunk at ``resume`` on (and, the first
        # time, a closed file's schemas and channels from its summary, should the stretch lost have held a
        # declaration)
        nonlocal records
        report.skipped_regions += 1
        report.add_problem(f"{path}: unreadable from byte {start} to byte {resume} ({why}): those "
                           f"{resume - start} bytes skipped, read on from the whole chunk there")  # fmt: skip
        if report.skipped_regions == 1:
            summary = read_summary(f, path)
            if summary is not None:
                yield [*summary.schemas.values(), *summary.channels.values()]
        records = _records(f, size, pos, resume_at=resume)

    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception as exc:  # the mcap library raises many types on damaged bytes; all are reported
            if first and (isinstance(exc, InvalidMagic) or size < 8):
                reason = ("empty" if size == 0 else f"{size} bytes, shorter than MCAP's magic" if size < 8
                          else "it does not begin with MCAP's magic bytes")  # fmt: skip
                raise NotAnMcapFile(path, reason) from exc
            # (from the last record read: a damaged length in a record skipped unread since may have
            # carried the reader past the start of the next chunk)
            resume = None if pos[0] == size else _next_chunk(f, size, max(good, 8) - 1)
            if resume is not None:  # the damage is behind us: read on from the chunk after it
                yield from read_on(good, resume, str(exc) or type(exc).__name__)
                continue
            report.truncated = True
            if pos[0] == size:  # every byte read is whole records: the file just stops
                report.add_problem(f"{path}: no footer after its last whole record (byte {size}) — the "
                                   "recorder did not close this file (killed?)")  # fmt: skip
            else:
                report.add_problem(
                    f"{path}: unreadable after byte {pos[0]} of {size} "
                    f"(last whole record ends there): {exc or type(exc).__name__}"
                )
                cut = _cut_chunk(f, pos[0], size)
                if cut is not None and cut.records:  # what was written of the chunk being written: all kept
                    report.salvage("there", "is cut by the end of the file", cut)
                    yield cut.records
            return
        first = False
        good = pos[0]
        if isinstance(record, Chunk):  # (the end of its fields: what its length adds beyond them is padding,
            good = pos[1] + _chunk_record_length(record)  # or a changed length over the records after it)
            try:
                inner = _chunk_records(record)
            except Exception as exc:  # any decompression or CRC failure loses this one chunk only
                f.seek(pos[0])  # (a crash's zeros run on past the chunk: damage to a whole file's chunk does not)
                tailed = _zero_tailed(record) if f.read(1) in (b"", b"\0") else None
                if tailed is not None:  # ... but for what a crash left of it before zeros
                    cut, zeros = tailed
                    report.salvage(f"ending at byte {pos[0]}", f"ends in {zeros} zero bytes where its writing stopped "
                                   "(a crash)", cut)  # fmt: skip
                    yield cut.records
                    f.seek(pos[0])
                    continue
                report.skip_chunk(f"ending at byte {pos[0]}", record.message_start_time, record.message_end_time, exc)
                # ... unless its length is damaged too, and it swallowed whole chunks after it
                start, end = pos[1], pos[0]
                resume = _next_chunk(f, size, start)
                if resume is not None and resume < end:
                    yield from read_on(start + 1, resume, f"a damaged chunk at byte {start} that claims to end at byte {end}")
                else:
                    f.seek(end)
                continue
            yield inner
        elif isinstance(record, Message):  # an unchunked file's message
            yield [(record.channel_id, record.sequence, record.log_time, record.publish_time, bytes(record.data))]
        else:
            yield [record]


def iter_log(
    path: str | Path,
    topics: set[str] | None = None,
    report: ReadReport | None = None,
    *,
    since_ns: int | None = None,
    keep: frozenset[str] = frozenset(),
    use_index: bool = True,
    digest: FileDigest | None = None,
) -> Iterator[LogMessage]:
    """Yield messages in file order, one chunk in memory at a time.

    ``since_ns``: only the messages logged from then on, and every message of the ``keep`` topics (a
    calibration, sent once). A closed file is then read through its index: the chunks before
    ``since_ns`` are not read at all (unless they hold a ``keep`` topic), so a replay from minute 45 of a
    dive starts at once. ``use_index=False`` reads the file through all the same (the same messages).

    Reads truncated files (a killed recorder) up to the last whole record, and skips damaged chunks;
    ``report`` says what happened. Raises :class:`NotAnMcapFile` for a file that is not MCAP at all and
    :class:`IncompatibleLogVersion` for a log from a newer, incompatible format.

    ``digest`` (of this file) sees the bytes read, so that the file's SHA-256 needs no second pass over it.
    """
    path = str(path)
    report = report if report is not None else ReadReport(path)
    with open_log(path) as raw:
        f: BinaryIO = raw if digest is None else digest.reading(raw)
        source = None
        if since_ns is not None and use_index:
            summary = read_summary(raw, path)
            if summary is not None and summary.chunk_indexes:  # (None when the index does not hold)
                source = _indexed_records(f, path, summary, since_ns, keep, report)
        if source is None:
            f.seek(0)
            source = _file_records(f, path, report)
        known = _Channels()
        heads = known.heads  # (cleared, never replaced)
        for inner in source:
            for rec in inner:
                if type(rec) is tuple:  # a message (the common case)
                    ch_id, seq, log_time, publish_time, data = rec
                    head = heads.get(ch_id)
                    if head is None:
                        head = known.head(ch_id)
                        if head is None:
                            report.unknown_channel_messages += 1
                            continue
                        if head[0] not in report.declared:
                            report.declared[head[0]] = known.declared(ch_id)
                    topic = head[0]
                    if topics is not None and topic not in topics:
                        continue
                    if since_ns is not None and log_time < since_ns and topic not in keep:
                        continue
                    report.messages += 1
                    yield LogMessage(topic, head[1], head[2], log_time, publish_time, seq, data)
                elif isinstance(rec, (Schema, Channel)):
                    known.add(rec)
                elif isinstance(rec, Metadata):
                    report.metadata[rec.name] = dict(rec.metadata)
                    if rec.name == METADATA_NAME:
                        check_version(path, rec.metadata)
                elif isinstance(rec, Footer):
                    report.complete = True
        if digest is not None:  # read to the end: the rest of the file (its summary) hashed while it is open
            digest.finish(raw)
    if report.unknown_channel_messages:
        report.add_problem(f"{path}: {report.unknown_channel_messages} message(s) of a channel whose Channel record "
                           "was not read (lost with a damaged stretch): skipped")  # fmt: skip
    if not report.complete and not report.truncated:
        report.truncated = True
        report.add_problem(f"{path}: no footer — the recorder did not close this file (killed?)")


def log_start_ns(path: str | Path) -> int | None:
    """The log time of a log's first message, of any topic (what ``--start`` counts from): from its
    summary's statistics when it has them, else from its first messages read. None: it has none."""
    summary = summary_of(path)
    if summary is not None and summary.chunk_indexes:
        st = summary.statistics
        if st is not None and st.message_count:
            return int(st.message_start_time)
        return min(int(ci.message_start_time) for ci in summary.chunk_indexes)
    first = next(iter(in_log_order(iter_log(path))), None)
    return None if first is None else first.log_time


REORDER_WINDOW_NS = 2_000_000_000
"""How far out of log-time order a recorder may have written messages (its queue, the live loop)."""
REORDER_BATCH_BYTES = 8 * 2**20
"""Message data :func:`in_log_order` sorts at once, at most (unless the window itself holds more)."""


def in_log_order(
    messages: Iterable[LogMessage], window_ns: int = REORDER_WINDOW_NS, batch_bytes: int = REORDER_BATCH_BYTES
) -> Iterator[LogMessage]:
    """Messages in (log_time, topic, sequence) order — a total, stable order — holding about twice
    ``window_ns`` of log time in memory. A message more than ``window_ns`` older than the newest one seen
    before it is not reordered further (``rovlog`` never writes one).

    Messages are sorted in batches (one sort of a nearly sorted list costs far less than a heap operation
    per message): a batch ends once it spans twice the window, or at 4096 messages, or at ``batch_bytes``
    of message data — whichever comes first, and not before twice what the window kept back from the last
    batch — so a log of large frames holds a few MiB, not 4096 frames."""
    key = operator.itemgetter(3, 0, 5)  # log_time, topic, sequence
    buf: list[LogMessage] = []
    newest = -(2**63)
    span_from: int | None = None  # the log time the batch began at
    batch, limit, held = 4096, batch_bytes, 0
    for m in messages:
        buf.append(m)
        held += len(m[6])
        t = m[3]
        if t > newest:
            newest = t
        if span_from is None:
            span_from = t
        if len(buf) >= batch or held >= limit or newest - span_from >= 2 * window_ns:
            buf.sort(key=key)  # nearly sorted already: timsort is close to linear here
            cut = bisect.bisect_left(buf, newest - window_ns, key=lambda x: x.log_time)
            yield from buf[:cut]
            del buf[:cut]
            held = sum(len(x[6]) for x in buf)
            batch, limit = max(4096, 2 * len(buf)), max(batch_bytes, 2 * held)
            span_from = buf[0][3] if buf else None
    buf.sort(key=key)
    yield from buf


def log_topics(path: str | Path) -> set[str]:
    """The topics of a log: from its summary when it has one, else by reading it through."""
    summary = summary_of(path)
    if summary is not None:
        return {c.topic for c in summary.channels.values()}
    return {m.topic for m in iter_log(path)}
