"""VideoRay PRO 3 topside serial link: RS-232, 9600 baud, 8-N-1, one command → one reply.

Facts from ``PRO3_serial_notes.md`` (restated from the LABUST open-source driver)::

    command, topside → vehicle, 8 bytes
      0  0x23 (35)        all VideoRay models
      1  0x31 (49)        PRO 3
      2  port thruster current magnitude 0…220
      3  starboard thruster current magnitude 0…220
      4  vertical thruster current magnitude 0…220
      5  lights 0…200
      6  control bits 0…7 (low byte): 0 manipulator, 1 manipulator enable, 6 rear camera
      7  control bits 8…15 (high byte): 8 tilt, 9 tilt enable, 10 focus, 11 focus enable,
         12 port direction, 13 starboard direction, 14 vertical direction

    reply, vehicle → topside, 7 bytes
      0  0x28 (40)        all VideoRay models
      1  0x31 (49)        PRO 3
      2  2                data type (reserved)
      3, 4  orientation, uint16 LE, 0…359
      5, 6  depth: pressure-sensor ADC count, uint16 LE, 0…1023

The direction bits are not symmetric: the port bit is set when the port command is NOT positive, the
starboard and vertical bits when theirs ARE positive (the port motor is mounted mirrored). Here the
thruster commands are signed (positive as in :class:`hwlink.messages.ThrusterCommand`), and the codec
sets the bits. A zero magnitude decodes as 0 whatever its direction bit.

There is no checksum and no addressing. To still recover from line noise, the stream parser treats a
frame whose fields are out of range (reply: type byte not 2, orientation > 359, depth > 1023; command:
magnitudes > 220, lights > 200) as failing its check: it is counted in ``checksum_errors`` and the
parser resyncs one byte further on. Reserved control bits (2…5, 7, 15) are ignored when decoding and
sent as 0.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Literal

from hwlink.errors import DecodeError, EncodeError
from hwlink.framing import Examined, SyncFrameParser, Verdict
from hwlink.messages import Telemetry

BAUDRATE = 9600

COMMAND_HEADER = b"\x23\x31"
REPLY_HEADER = b"\x28\x31"
REPLY_TYPE = 2
COMMAND_LEN = 8
REPLY_LEN = 7

MAX_THRUST = 220
MAX_LIGHTS = 200
MAX_ORIENTATION = 359
MAX_DEPTH_RAW = 1023

# Two-point depth calibration of the driver: the ADC count falls as the pressure rises.
RAW_AT_0_PSI = 1017
RAW_AT_50_PSI = 313
CAL_PSI = 50.0
PSI_TO_PA = 6894.757293168361  # 1 lbf/in² in Pa (0.45359237 kg · 9.80665 m/s² / 0.0254² m²)
GRAVITY = 9.80665

BIT_MANIPULATOR = 1 << 0
BIT_MANIPULATOR_ENABLE = 1 << 1
BIT_REAR_CAMERA = 1 << 6
BIT_TILT = 1 << 8
BIT_TILT_ENABLE = 1 << 9
BIT_FOCUS = 1 << 10
BIT_FOCUS_ENABLE = 1 << 11
BIT_PORT_DIRECTION = 1 << 12
BIT_STARBOARD_DIRECTION = 1 << 13
BIT_VERTICAL_DIRECTION = 1 << 14

_COMMAND = struct.Struct("<2s4BH")
_REPLY = struct.Struct("<2sBHH")


def _int_field(message: str, field: str, value: object, lo: int, hi: int) -> int:
    if not isinstance(value, int) or not lo <= value <= hi:
        raise EncodeError(message, field, value, f"integer {lo}…{hi}")
    return value


# -- command -----------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Pro3Command:
    """A PRO 3 command: signed thruster currents −220…220, lights 0…200 and the control bits.

    ``tilt``/``focus``/``manipulator`` are the direction bits of those motors, which move only while
    their ``*_enable`` bit is set (the PRO 4 manipulator, which embeds this format, is "open" with both
    manipulator bits set, "close" with the enable bit only).
    """

    port: int = 0
    starboard: int = 0
    vertical: int = 0
    lights: int = 0
    manipulator: bool = False
    manipulator_enable: bool = False
    rear_camera: bool = False
    tilt: bool = False
    tilt_enable: bool = False
    focus: bool = False
    focus_enable: bool = False

    @property
    def control_bits(self) -> int:
        """The 16-bit control field (bytes 6 and 7), direction bits included."""
        bits = 0
        for flag, bit in (
            (self.manipulator, BIT_MANIPULATOR),
            (self.manipulator_enable, BIT_MANIPULATOR_ENABLE),
            (self.rear_camera, BIT_REAR_CAMERA),
            (self.tilt, BIT_TILT),
            (self.tilt_enable, BIT_TILT_ENABLE),
            (self.focus, BIT_FOCUS),
            (self.focus_enable, BIT_FOCUS_ENABLE),
            (self.port <= 0, BIT_PORT_DIRECTION),  # mirrored motor: set when NOT positive
            (self.starboard > 0, BIT_STARBOARD_DIRECTION),
            (self.vertical > 0, BIT_VERTICAL_DIRECTION),
        ):
            if flag:
                bits |= bit
        return bits

    def encode(self) -> bytes:
        n = "Pro3Command"
        port = _int_field(n, "port", self.port, -MAX_THRUST, MAX_THRUST)
        stbd = _int_field(n, "starboard", self.starboard, -MAX_THRUST, MAX_THRUST)
        vert = _int_field(n, "vertical", self.vertical, -MAX_THRUST, MAX_THRUST)
        lights = _int_field(n, "lights", self.lights, 0, MAX_LIGHTS)
        return _COMMAND.pack(COMMAND_HEADER, abs(port), abs(stbd), abs(vert), lights, self.control_bits)

    @classmethod
    def decode(cls, data: bytes) -> Pro3Command:
        data = bytes(data)
        problem = _command_problem(data)
        if problem is not None:
            raise DecodeError("Pro3Command", *problem)
        _, port, stbd, vert, lights, bits = _COMMAND.unpack(data)
        return cls(
            port=port if bits & BIT_PORT_DIRECTION == 0 else -port,
            starboard=stbd if bits & BIT_STARBOARD_DIRECTION else -stbd,
            vertical=vert if bits & BIT_VERTICAL_DIRECTION else -vert,
            lights=lights,
            manipulator=bool(bits & BIT_MANIPULATOR),
            manipulator_enable=bool(bits & BIT_MANIPULATOR_ENABLE),
            rear_camera=bool(bits & BIT_REAR_CAMERA),
            tilt=bool(bits & BIT_TILT),
            tilt_enable=bool(bits & BIT_TILT_ENABLE),
            focus=bool(bits & BIT_FOCUS),
            focus_enable=bool(bits & BIT_FOCUS_ENABLE),
        )


def _command_problem(data: bytes | bytearray) -> tuple[int, str] | None:
    """(offset, reason) of the first thing wrong with a whole command frame, or None."""
    if len(data) != COMMAND_LEN:
        return min(len(data), COMMAND_LEN), f"{len(data)} bytes, a command is {COMMAND_LEN}"
    if bytes(data[0:2]) != COMMAND_HEADER:
        return 0, f"header {bytes(data[0:2]).hex(' ')} is not 23 31"
    for i, name in ((2, "port"), (3, "starboard"), (4, "vertical")):
        if data[i] > MAX_THRUST:
            return i, f"{name} magnitude {data[i]} > {MAX_THRUST}"
    if data[5] > MAX_LIGHTS:
        return 5, f"lights {data[5]} > {MAX_LIGHTS}"
    return None


# -- reply -------------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Pro3Reply:
    """A PRO 3 reply: raw orientation 0…359 and raw depth ADC count 0…1023."""

    orientation_raw: int = 0
    depth_raw: int = RAW_AT_0_PSI

    @property
    def heading_deg(self) -> float:
        """Compass heading: h = 360 − o, then h + 270 if h < 90 else h − 90 (so o = 0 is 270°).

        That is (270 − o) mod 360, in 0…359.
        """
        h = 360 - self.orientation_raw
        return float(h + 270 if h < 90 else h - 90)

    @property
    def pressure_psi(self) -> float:
        """Gauge pressure, linear through raw 1017 = 0 psi and raw 313 = 50 psi (negative above 1017)."""
        return (RAW_AT_0_PSI - self.depth_raw) * CAL_PSI / (RAW_AT_0_PSI - RAW_AT_50_PSI)

    @property
    def pressure_mbar(self) -> float:
        return self.pressure_psi * PSI_TO_PA / 100.0

    def depth_m(self, water_density: float = 1000.0) -> float:
        return self.pressure_psi * PSI_TO_PA / (water_density * GRAVITY)

    def to_telemetry(self, water_density: float = 1000.0) -> Telemetry:
        return Telemetry(
            heading_deg=self.heading_deg,
            depth_m=self.depth_m(water_density),
            pressure_mbar=self.pressure_mbar,
        )

    @classmethod
    def from_state(cls, heading_deg: float, depth_m: float, water_density: float = 1000.0) -> Pro3Reply:
        """The reply a vehicle at this heading and depth sends (for the simulator).

        The exact inverse of :attr:`heading_deg` and :meth:`depth_m` on the wire's values: the heading
        is rounded to a whole degree and o = (270 − heading) mod 360; the depth is converted with the
        same calibration and rounded, then clipped to 0…1023.
        """
        n = "Pro3Reply"
        if not math.isfinite(heading_deg):
            raise EncodeError(n, "heading_deg", heading_deg, "finite number")
        if not math.isfinite(depth_m):
            raise EncodeError(n, "depth_m", depth_m, "finite number")
        orientation = (270 - round(heading_deg)) % 360
        psi = depth_m * water_density * GRAVITY / PSI_TO_PA
        raw = round(RAW_AT_0_PSI - psi * (RAW_AT_0_PSI - RAW_AT_50_PSI) / CAL_PSI)
        return cls(orientation, min(max(raw, 0), MAX_DEPTH_RAW))

    def encode(self) -> bytes:
        n = "Pro3Reply"
        o = _int_field(n, "orientation_raw", self.orientation_raw, 0, MAX_ORIENTATION)
        d = _int_field(n, "depth_raw", self.depth_raw, 0, MAX_DEPTH_RAW)
        return _REPLY.pack(REPLY_HEADER, REPLY_TYPE, o, d)

    @classmethod
    def decode(cls, data: bytes) -> Pro3Reply:
        data = bytes(data)
        problem = _reply_problem(data)
        if problem is not None:
            raise DecodeError("Pro3Reply", *problem)
        _, _, orientation, depth = _REPLY.unpack(data)
        return cls(orientation, depth)


def _reply_problem(data: bytes | bytearray) -> tuple[int, str] | None:
    """(offset, reason) of the first thing wrong with a whole reply frame, or None."""
    if len(data) != REPLY_LEN:
        return min(len(data), REPLY_LEN), f"{len(data)} bytes, a reply is {REPLY_LEN}"
    if bytes(data[0:2]) != REPLY_HEADER:
        return 0, f"header {bytes(data[0:2]).hex(' ')} is not 28 31"
    if data[2] != REPLY_TYPE:
        return 2, f"data type {data[2]} is not {REPLY_TYPE}"
    orientation = data[3] | data[4] << 8
    if orientation > MAX_ORIENTATION:
        return 3, f"orientation {orientation} > {MAX_ORIENTATION}"
    depth = data[5] | data[6] << 8
    if depth > MAX_DEPTH_RAW:
        return 5, f"depth {depth} > {MAX_DEPTH_RAW}"
    return None


# -- stream parser -----------------------------------------------------------------------------------------
class Pro3Parser(SyncFrameParser[Pro3Reply | Pro3Command]):
    """Finds fixed-length PRO 3 frames by their two header bytes.

    ``accept="reply"`` (the topside's view) yields :class:`Pro3Reply`, ``accept="command"`` (the
    vehicle's view) :class:`Pro3Command`. Frames with out-of-range fields count as checksum errors.
    """

    def __init__(self, accept: Literal["reply", "command"] = "reply") -> None:
        if accept == "reply":
            super().__init__((REPLY_HEADER,))
            self._len = REPLY_LEN
        elif accept == "command":
            super().__init__((COMMAND_HEADER,))
            self._len = COMMAND_LEN
        else:
            raise ValueError(f"accept must be 'reply' or 'command', not {accept!r}")
        self.accept = accept

    def _examine(self, buf: bytearray) -> Examined[Pro3Reply | Pro3Command]:
        if len(buf) < self._len:
            return Examined(Verdict.NEED_MORE, reason=f"{len(buf)} of {self._len} bytes")
        frame = bytes(buf[: self._len])
        if self.accept == "reply":
            problem = _reply_problem(frame)
            if problem is None:
                return Examined(Verdict.OK, Pro3Reply.decode(frame), self._len)
        else:
            problem = _command_problem(frame)
            if problem is None:
                return Examined(Verdict.OK, Pro3Command.decode(frame), self._len)
        return Examined(Verdict.BAD, offset=problem[0], reason=problem[1])
