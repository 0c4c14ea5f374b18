"""VideoRay PRO 4: the CSR protocol (8-bit XOR variant) and the Cockpit application layer.

Physical layer: RS-485 half duplex, 115200 baud, 8-N-1. Every packet, both directions::

    offset  field
    0, 1    sync: FA AF host → vehicle (request), FD DF vehicle → host (response)
    2       network id (the ROV is 1)
    3       flags: which reply the host wants (< 0x80 device specific, ≥ 0x80 a CSR memory dump)
    4       CSR address the payload is written to / read from
    5       payload length 0…254; 0xFF marks an extended-length packet
    6       header checksum: XOR of bytes 0…5
    [7, 8   extended length, uint16 LE, only when byte 5 is 0xFF (payloads of 255 bytes and more)
     9      extended-length checksum: byte 7 XOR byte 8]
    ...     payload (responses: the first byte is the device type, 1 for a PRO 4 ROV)
    last    total checksum: XOR of every byte from the first sync byte to the last payload byte

The total checksum byte is always there, also after a zero-length payload (where it is 0x00). As the
header bytes XOR to zero with their checksum (and so do the extended-length bytes), the total checksum
equals the XOR of the payload alone.

The Cockpit loop (``PRO4_application_layer``): autodetect (flag 0x01), read the config data (flag
0x80 at CSR 0xF7), read the whole CSR (flag 0x80 at 0x00), then the primary loop: a 15-byte write to
CSR 0x00…0x0E with flag 0x05, answered with the application-specific ``Response_FullNav_Health``.
CSR contents are described in the PRO 4 CSR memory map, sheet "REV 3"; multi-byte values are LE.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import reduce
from operator import xor
from typing import Literal

from hwlink.errors import DecodeError, EncodeError
from hwlink.framing import Examined, SyncFrameParser, Verdict
from hwlink.messages import Telemetry

BAUDRATE = 115200

SYNC_REQUEST = b"\xfa\xaf"
SYNC_RESPONSE = b"\xfd\xdf"

HEADER_LEN = 7
EXTENDED_HEADER_LEN = 10
EXTENDED_LENGTH = 0xFF  # length byte of an extended-length packet
MAX_STANDARD_PAYLOAD = 254  # longer payloads need the extended length
MAX_EXTENDED_PAYLOAD = 0xFFFF

FLAG_AUTODETECT = 0x01
FLAG_PRIMARY = 0x05
FLAG_FULL_CSR = 0x80

CSR_SIZE = 0xF0  # the application-specific region 0x00…0xEF, returned by a full CSR read
CSR_CUSTOM_COMMAND = 0xF0
CSR_CONFIG_DATA_SIZE = 0xF5
CSR_CONFIG_DATA = 0xF7

DEVICE_PRO4_ROV = 1
DEFAULT_NETWORK_ID = 1

PRIMARY_COMMAND_LEN = 15  # CSR 0x00…0x0E
FULL_NAV_HEALTH_LEN = 34  # device type + 16 int16 + uint8
CSR_SNAPSHOT_LEN = 1 + CSR_SIZE
AUTOHEADING_OFF = 0xFFFF
AUTODEPTH_OFF = 0xFFFF

GRAVITY = 9.80665  # m/s², standard

# CSR addresses (sheet "REV 3") of the registers decoded here.
CSR_PORT_TARGET = 0x00
CSR_STARBOARD_TARGET = 0x02
CSR_VERTICAL_TARGET = 0x04
CSR_LIGHTS_TARGET = 0x06
CSR_CAMERA_TILT = 0x07
CSR_CAMERA_FOCUS = 0x08
CSR_AUTODEPTH_TARGET = 0x0B
CSR_AUTOHEADING_TARGET = 0x0D
CSR_POWER_MANAGER_STATE = 0x13
CSR_TOTAL_POWER = 0x5F
CSR_PRESSURE = 0x66
CSR_HEADING = 0x68
CSR_PITCH = 0x6A
CSR_ROLL = 0x6C
CSR_WATER_TEMP = 0x7A
CSR_TETHER_VOLTAGE = 0x7C
CSR_12V_VOLTAGE = 0x7E
CSR_12V_CURRENT = 0x80
CSR_HUMIDITY = 0x84
CSR_COMM_ERRORS = 0x86
CSR_FIRMWARE_VERSION = 0xEB

# The CSR image of the example full CSR read in PRO4_application_layer (a PRO 4 on the bench: heading
# 49.4°, water 11.10 °C, tether 75.52 V, firmware 2.6.6). Used as the template of simulated replies, so
# the configuration registers (dead bands, limits, PID gains) hold plausible values.
EXAMPLE_CSR_IMAGE = bytes.fromhex(
    "00 00 00 00 00 00 00 00 00 00 00 ff ff ff ff 00 00 00 00 64 7c 01 7c 01"
    "90 01 98 03 98 03 84 03 32 00 32 00 32 00 38 ff fc ff 00 00 10 27 58 02"
    "28 00 40 1f e8 03 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 e4 0c"
    "d8 0e 01 00 01 00 01 00 01 00 0a 00 f4 01 0b 00 32 64 00 00 00 00 00 64"
    "ff 5c 00 00 01 00 00 00 ee 01 25 00 e2 ff 00 00 00 00 00 00 63 02 ee 01"
    "ae dc 56 04 80 1d c3 04 81 01 00 00 31 00 00 00 00 00 00 00 f3 c6 07 00"
    "f8 01 f4 03 06 02 dd 01 3a 01 37 01 30 01 2b 01 cc 0a cc 0a cc 0a cc 0a"
    "cc 0a 62 0b cc 0a cc 0a cc 0a 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    "00 00 00 00 76 01 45 fd 91 07 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    "00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 02 06 06 00 00"
)

_I16 = (-0x8000, 0x7FFF)
_U16 = (0, 0xFFFF)
_U8 = (0, 0xFF)


def xor_checksum(data: bytes | bytearray | memoryview) -> int:
    """XOR of all bytes (0 for no bytes): the header, extended-length and total checksum of PRO 4."""
    return reduce(xor, data, 0)


def mbar_to_depth_m(pressure_mbar: float, water_density: float = 1000.0) -> float:
    """Depth below the surface for a gauge pressure: p·100 / (ρ·g)."""
    return pressure_mbar * 100.0 / (water_density * GRAVITY)


def depth_m_to_mbar(depth_m: float, water_density: float = 1000.0) -> float:
    """Gauge pressure at a depth: d·ρ·g / 100."""
    return depth_m * water_density * GRAVITY / 100.0


# -- field checks ----------------------------------------------------------------------------------------
def _int_field(message: str, field: str, value: object, lo: int, hi: int) -> int:
    if not isinstance(value, int) or not lo <= value <= hi:
        raise EncodeError(message, field, value, f"integer {lo}…{hi}")
    return value


def _scaled_field(message: str, field: str, value: float, scale: int, lo: int, hi: int) -> int:
    """``round(value·scale)``, which must be finite and within lo…hi."""
    if not isinstance(value, int | float) or not math.isfinite(value):
        raise EncodeError(message, field, value, f"finite number, {lo / scale}…{hi / scale}")
    raw = round(value * scale)
    if not lo <= raw <= hi:
        raise EncodeError(message, field, value, f"{lo / scale}…{hi / scale}")
    return raw


def _clip_scaled(message: str, field: str, value: float, scale: float, lo: int, hi: int) -> int:
    """``round(value·scale)`` clipped to lo…hi; only non-finite values are refused."""
    if not math.isfinite(value):
        raise EncodeError(message, field, value, "finite number")
    raw = round(value * scale)
    return lo if raw < lo else hi if raw > hi else raw


def _heading_tenths(message: str, value: float) -> int:
    """A heading in degrees as the wire's 0…3599 tenths (wrapped into 0…360)."""
    if not math.isfinite(value):
        raise EncodeError(message, "heading_deg", value, "finite number")
    return round((value % 360.0) * 10) % 3600


# -- the packet ------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Pro4Packet:
    """One PRO 4 CSR packet, request (host → device) or response (device → host)."""

    response: bool
    network_id: int
    flags: int
    csr_address: int
    payload: bytes = b""

    @property
    def sync(self) -> bytes:
        return SYNC_RESPONSE if self.response else SYNC_REQUEST

    @property
    def extended(self) -> bool:
        """Whether the payload needs the extended length (more than 254 bytes)."""
        return len(self.payload) > MAX_STANDARD_PAYLOAD

    @property
    def payload_offset(self) -> int:
        """Offset of the first payload byte in the encoded packet (7, or 10 with an extended length)."""
        return EXTENDED_HEADER_LEN if self.extended else HEADER_LEN

    @property
    def device_type(self) -> int | None:
        """The device type of a response (its first payload byte); None for requests and empty payloads."""
        if not self.response or not self.payload:
            return None
        return self.payload[0]

    @property
    def body(self) -> bytes:
        """A response's payload after the device-type byte; a request's whole payload."""
        return self.payload[1:] if self.response else self.payload

    def encode(self) -> bytes:
        name = "Pro4Packet"
        _int_field(name, "network_id", self.network_id, *_U8)
        _int_field(name, "flags", self.flags, *_U8)
        _int_field(name, "csr_address", self.csr_address, *_U8)
        payload = bytes(self.payload)
        n = len(payload)
        if n > MAX_EXTENDED_PAYLOAD:
            raise EncodeError(name, "payload", f"{n} bytes", f"0…{MAX_EXTENDED_PAYLOAD} bytes")
        length = EXTENDED_LENGTH if n > MAX_STANDARD_PAYLOAD else n
        head = self.sync + bytes((self.network_id, self.flags, self.csr_address, length))
        out = bytearray(head)
        out.append(xor_checksum(head))
        if length == EXTENDED_LENGTH:
            ext = n.to_bytes(2, "little")
            out += ext
            out.append(ext[0] ^ ext[1])
        out += payload
        out.append(xor_checksum(out))
        return bytes(out)

    @classmethod
    def decode(cls, data: bytes) -> Pro4Packet:
        """Decode exactly one whole packet; DecodeError names the offending byte offset and why."""
        data = bytes(data)
        result = _examine(data, MAX_EXTENDED_PAYLOAD)
        if result.verdict is Verdict.NEED_MORE:
            raise DecodeError("Pro4Packet", len(data), f"truncated: {result.reason}")
        if result.verdict is Verdict.BAD or result.frame is None:
            raise DecodeError("Pro4Packet", result.offset, result.reason)
        if result.length != len(data):
            raise DecodeError(
                "Pro4Packet", result.length, f"{len(data) - result.length} bytes after the total checksum"
            )
        return result.frame


def _examine(buf: bytes | bytearray, max_payload: int) -> Examined[Pro4Packet]:
    """Judge the packet at the start of ``buf``; shared by the strict decoder and the stream parser."""
    n = len(buf)
    if n < HEADER_LEN:
        return Examined(Verdict.NEED_MORE, reason=f"{n} of {HEADER_LEN} header bytes")
    sync = bytes(buf[0:2])
    if sync == SYNC_RESPONSE:
        response = True
    elif sync == SYNC_REQUEST:
        response = False
    else:
        return Examined(
            Verdict.BAD, offset=0, reason=f"sync bytes {sync.hex(' ')} are neither FA AF nor FD DF"
        )
    computed = xor_checksum(buf[0:6])
    if computed != buf[6]:
        return Examined(
            Verdict.BAD, offset=6, reason=f"header checksum 0x{buf[6]:02X}, computed 0x{computed:02X}"
        )
    length = buf[5]
    start = HEADER_LEN
    if length == EXTENDED_LENGTH:
        if n < EXTENDED_HEADER_LEN:
            return Examined(Verdict.NEED_MORE, reason=f"{n} of {EXTENDED_HEADER_LEN} extended header bytes")
        computed = buf[7] ^ buf[8]
        if computed != buf[9]:
            return Examined(
                Verdict.BAD,
                offset=9,
                reason=f"extended-length checksum 0x{buf[9]:02X}, computed 0x{computed:02X}",
            )
        length = buf[7] | buf[8] << 8
        if length <= MAX_STANDARD_PAYLOAD:
            return Examined(
                Verdict.BAD, offset=7, reason=f"extended length {length} would fit the length byte (≤ 254)"
            )
        start = EXTENDED_HEADER_LEN
    if length > max_payload:
        return Examined(
            Verdict.BAD,
            offset=7 if start == EXTENDED_HEADER_LEN else 5,
            reason=f"payload length {length} exceeds the limit of {max_payload}",
        )
    end = start + length
    if n < end + 1:
        return Examined(Verdict.NEED_MORE, reason=f"{n} of {end + 1} packet bytes")
    computed = xor_checksum(buf[0:end])
    if computed != buf[end]:
        return Examined(
            Verdict.BAD, offset=end, reason=f"total checksum 0x{buf[end]:02X}, computed 0x{computed:02X}"
        )
    packet = Pro4Packet(response, buf[2], buf[3], buf[4], bytes(buf[start:end]))
    return Examined(Verdict.OK, packet, end + 1)


def _packet_error(what: str, pkt: Pro4Packet, expected: str) -> DecodeError:
    return DecodeError(
        what,
        3,
        f"not a {expected}: {'response' if pkt.response else 'request'} flags 0x{pkt.flags:02X} "
        f"address 0x{pkt.csr_address:02X} with {len(pkt.payload)} payload bytes",
    )


def _payload_value(what: str, pkt: Pro4Packet, index: int, value: int, lo: int, hi: int, field: str) -> int:
    if not lo <= value <= hi:
        raise DecodeError(what, pkt.payload_offset + index, f"{field} {value} outside {lo}…{hi}")
    return value


# -- requests ----------------------------------------------------------------------------------------------
def autodetect_request(network_id: int = DEFAULT_NETWORK_ID) -> Pro4Packet:
    """Cockpit's detection packet: a zero-length request with flag 0x01 (any well-formed reply is an ACK)."""
    return Pro4Packet(False, network_id, FLAG_AUTODETECT, 0x00)


def config_read_request(network_id: int = DEFAULT_NETWORK_ID) -> Pro4Packet:
    """A CSR read of the config data register 0xF7 (bootloader data + hardware config, 293-byte reply)."""
    return Pro4Packet(False, network_id, FLAG_FULL_CSR, CSR_CONFIG_DATA)


def full_csr_read_request(network_id: int = DEFAULT_NETWORK_ID) -> Pro4Packet:
    """A zero-length read of the whole application CSR 0x00…0xEF; the reply is a :class:`CsrSnapshot`."""
    return Pro4Packet(False, network_id, FLAG_FULL_CSR, 0x00)


# -- primary loop: command ---------------------------------------------------------------------------------
_PRIMARY = struct.Struct("<hhhBbbBBHH")  # CSR 0x00…0x0E


@dataclass(frozen=True, slots=True)
class PrimaryCommand:
    """Cockpit's primary-loop write of CSR 0x00…0x0E (flag 0x05).

    Thruster targets are percentages −100…100, lights 0…100 %, camera tilt −90…90°, focus −100…100 %;
    ``camera_control`` (bit 1 camera select) and ``camera_buttons`` (bit 0 menu, 1 up, 2 down, 3 left,
    4 right, 5 menu off) are bitfields. The auto-depth target (mbar) and auto-heading target (0…359°)
    are ``None`` when off (0xFFFF on the wire).
    """

    port_pct: int = 0
    starboard_pct: int = 0
    vertical_pct: int = 0
    lights_pct: int = 0
    camera_tilt_deg: int = 0
    camera_focus_pct: int = 0
    camera_control: int = 0
    camera_buttons: int = 0
    autodepth_mbar: int | None = None
    autoheading_deg: int | None = None

    def payload(self) -> bytes:
        """The 15 CSR bytes; EncodeError if a field is out of range."""
        n = "PrimaryCommand"
        return _PRIMARY.pack(
            _int_field(n, "port_pct", self.port_pct, -100, 100),
            _int_field(n, "starboard_pct", self.starboard_pct, -100, 100),
            _int_field(n, "vertical_pct", self.vertical_pct, -100, 100),
            _int_field(n, "lights_pct", self.lights_pct, 0, 100),
            _int_field(n, "camera_tilt_deg", self.camera_tilt_deg, -90, 90),
            _int_field(n, "camera_focus_pct", self.camera_focus_pct, -100, 100),
            _int_field(n, "camera_control", self.camera_control, *_U8),
            _int_field(n, "camera_buttons", self.camera_buttons, *_U8),
            AUTODEPTH_OFF
            if self.autodepth_mbar is None
            else _int_field(n, "autodepth_mbar", self.autodepth_mbar, 0, AUTODEPTH_OFF - 1),
            AUTOHEADING_OFF
            if self.autoheading_deg is None
            else _int_field(n, "autoheading_deg", self.autoheading_deg, 0, 359),
        )

    def to_packet(self, network_id: int = DEFAULT_NETWORK_ID) -> Pro4Packet:
        return Pro4Packet(False, network_id, FLAG_PRIMARY, 0x00, self.payload())

    def encode(self, network_id: int = DEFAULT_NETWORK_ID) -> bytes:
        return self.to_packet(network_id).encode()

    @classmethod
    def from_packet(cls, pkt: Pro4Packet) -> PrimaryCommand:
        """The command registers written by a request to CSR 0x00 of at least 15 bytes.

        That is the primary-loop packet (flag 0x05, 15 bytes) and also Cockpit's engine-room full CSR
        write (flag 0x80, 90 bytes), whose first 15 bytes are the same registers.
        """
        what = "PrimaryCommand"
        if pkt.response or pkt.csr_address != 0x00 or len(pkt.payload) < PRIMARY_COMMAND_LEN:
            raise _packet_error(what, pkt, "request writing CSR 0x00…0x0E")
        port, stbd, vert, lights, tilt, focus, control, buttons, depth, heading = _PRIMARY.unpack_from(
            pkt.payload
        )
        return cls(
            port_pct=_payload_value(what, pkt, 0, port, -100, 100, "port_pct"),
            starboard_pct=_payload_value(what, pkt, 2, stbd, -100, 100, "starboard_pct"),
            vertical_pct=_payload_value(what, pkt, 4, vert, -100, 100, "vertical_pct"),
            lights_pct=_payload_value(what, pkt, 6, lights, 0, 100, "lights_pct"),
            camera_tilt_deg=_payload_value(what, pkt, 7, tilt, -90, 90, "camera_tilt_deg"),
            camera_focus_pct=_payload_value(what, pkt, 8, focus, -100, 100, "camera_focus_pct"),
            camera_control=control,
            camera_buttons=buttons,
            autodepth_mbar=None if depth == AUTODEPTH_OFF else depth,
            autoheading_deg=None
            if heading == AUTOHEADING_OFF
            else _payload_value(what, pkt, 13, heading, 0, 359, "autoheading_deg"),
        )


# -- primary loop: reply ---------------------------------------------------------------------------------
_FULL_NAV = struct.Struct("<B16hB")


@dataclass(frozen=True, slots=True)
class FullNavHealth:
    """The vehicle's reply to the primary command: ``Response_FullNav_Health`` (flag 0x05, 34 bytes).

    Wire layout after the device-type byte, all int16 LE unless noted: the ``Response_Attitude`` struct
    (heading, pitch, roll in tenths of a degree, then depth — the pressure reading in mbar, as CSR 0x66),
    rotational accelerations yaw/pitch/roll, linear accelerations surge/sway/heave, raw magnetometer
    x/y/z, attitude sensor status, the words the struct calls ``temp`` and ``rh``, and a uint8 total
    power available (0…100 %, as CSR 0x5F).

    The ``temp`` and ``rh`` slots are swapped with respect to their names. In the golden reply they hold
    48 and 1110; the full CSR read of the same vehicle has water temperature 1110 (11.10 °C, CSR 0x7A,
    °C×100) and internal humidity 49 %RH (CSR 0x84), and the CSR's internal temperatures (0x82/0x83) are
    reserved and read 0. A relative humidity of 1110 % is impossible and 48 °C is no water temperature,
    so the slot named ``temp`` carries the humidity in %RH and the slot named ``rh`` the water
    temperature in °C×100; the fields here are named for what they carry.
    """

    device_type: int = DEVICE_PRO4_ROV
    heading_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    depth_mbar: int = 0
    accel_yaw: int = 0
    accel_pitch: int = 0
    accel_roll: int = 0
    accel_surge: int = 0
    accel_sway: int = 0
    accel_heave: int = 0
    raw_mag_x: int = 0
    raw_mag_y: int = 0
    raw_mag_z: int = 0
    attitude_sensor_status: int = 0
    humidity_pct: int = 0  # struct slot `temp`, %RH
    water_temp_c: float = 0.0  # struct slot `rh`, °C×100 on the wire
    total_power_available: int = 0

    def payload(self) -> bytes:
        n = "FullNavHealth"
        return _FULL_NAV.pack(
            _int_field(n, "device_type", self.device_type, *_U8),
            _scaled_field(n, "heading_deg", self.heading_deg, 10, *_I16),
            _scaled_field(n, "pitch_deg", self.pitch_deg, 10, *_I16),
            _scaled_field(n, "roll_deg", self.roll_deg, 10, *_I16),
            _int_field(n, "depth_mbar", self.depth_mbar, *_I16),
            _int_field(n, "accel_yaw", self.accel_yaw, *_I16),
            _int_field(n, "accel_pitch", self.accel_pitch, *_I16),
            _int_field(n, "accel_roll", self.accel_roll, *_I16),
            _int_field(n, "accel_surge", self.accel_surge, *_I16),
            _int_field(n, "accel_sway", self.accel_sway, *_I16),
            _int_field(n, "accel_heave", self.accel_heave, *_I16),
            _int_field(n, "raw_mag_x", self.raw_mag_x, *_I16),
            _int_field(n, "raw_mag_y", self.raw_mag_y, *_I16),
            _int_field(n, "raw_mag_z", self.raw_mag_z, *_I16),
            _int_field(n, "attitude_sensor_status", self.attitude_sensor_status, *_I16),
            _int_field(n, "humidity_pct", self.humidity_pct, *_I16),
            _scaled_field(n, "water_temp_c", self.water_temp_c, 100, *_I16),
            _int_field(n, "total_power_available", self.total_power_available, *_U8),
        )

    def to_packet(self, network_id: int = DEFAULT_NETWORK_ID) -> Pro4Packet:
        return Pro4Packet(True, network_id, FLAG_PRIMARY, 0x00, self.payload())

    def encode(self, network_id: int = DEFAULT_NETWORK_ID) -> bytes:
        return self.to_packet(network_id).encode()

    @classmethod
    def from_packet(cls, pkt: Pro4Packet) -> FullNavHealth:
        if (
            not pkt.response
            or pkt.flags != FLAG_PRIMARY
            or pkt.csr_address != 0x00
            or len(pkt.payload) != FULL_NAV_HEALTH_LEN
        ):
            raise _packet_error("FullNavHealth", pkt, f"flag 0x05 response of {FULL_NAV_HEALTH_LEN} bytes")
        v = _FULL_NAV.unpack(pkt.payload)
        return cls(
            device_type=v[0],
            heading_deg=v[1] / 10,
            pitch_deg=v[2] / 10,
            roll_deg=v[3] / 10,
            depth_mbar=v[4],
            accel_yaw=v[5],
            accel_pitch=v[6],
            accel_roll=v[7],
            accel_surge=v[8],
            accel_sway=v[9],
            accel_heave=v[10],
            raw_mag_x=v[11],
            raw_mag_y=v[12],
            raw_mag_z=v[13],
            attitude_sensor_status=v[14],
            humidity_pct=v[15],
            water_temp_c=v[16] / 100,
            total_power_available=v[17],
        )

    @classmethod
    def from_telemetry(cls, t: Telemetry, water_density: float = 1000.0) -> FullNavHealth:
        """The reply a vehicle in state ``t`` gives (for the simulator): rounded and clipped to the wire.

        Pressure comes from ``t.pressure_mbar``, else from ``t.depth_m``; missing values are sent as 0.
        """
        n = "FullNavHealth"
        pressure = t.pressure_mbar
        if pressure is None and t.depth_m is not None:
            pressure = depth_m_to_mbar(t.depth_m, water_density)
        return cls(
            heading_deg=_heading_tenths(n, t.heading_deg or 0.0) / 10,
            pitch_deg=_clip_scaled(n, "pitch_deg", t.pitch_deg or 0.0, 10, *_I16) / 10,
            roll_deg=_clip_scaled(n, "roll_deg", t.roll_deg or 0.0, 10, *_I16) / 10,
            depth_mbar=_clip_scaled(n, "depth_mbar", pressure or 0.0, 1, *_I16),
            humidity_pct=_clip_scaled(n, "humidity_pct", t.humidity_pct or 0.0, 1, 0, 100),
            water_temp_c=_clip_scaled(n, "water_temp_c", t.water_temp_c or 0.0, 100, *_I16) / 100,
            total_power_available=_clip_scaled(
                n, "total_power_available", t.power_available_pct or 0.0, 1, 0, 100
            ),
        )

    def to_telemetry(self, water_density: float = 1000.0) -> Telemetry:
        return Telemetry(
            heading_deg=self.heading_deg,
            pitch_deg=self.pitch_deg,
            roll_deg=self.roll_deg,
            depth_m=mbar_to_depth_m(self.depth_mbar, water_density),
            pressure_mbar=float(self.depth_mbar),
            water_temp_c=self.water_temp_c,
            humidity_pct=float(self.humidity_pct),
            power_available_pct=float(self.total_power_available),
        )


# -- autodetect reply --------------------------------------------------------------------------------------
_ATTITUDE = struct.Struct("<B4h")


@dataclass(frozen=True, slots=True)
class AttitudeReply:
    """The 9-byte payload the ROV answers the autodetect request with (flag 0x01).

    The application-layer document says it is there "for historical reasons" and can be ignored. Its
    layout matches the ``Response_Attitude`` struct at the start of :class:`FullNavHealth` (heading,
    pitch, roll in tenths of a degree, depth in mbar); the golden reply holds 49.4°, 3.7°, −3.0°, 0,
    the same as CSR 0x68…0x6C of the full CSR read.
    """

    device_type: int = DEVICE_PRO4_ROV
    heading_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    depth_mbar: int = 0

    def to_packet(self, network_id: int = DEFAULT_NETWORK_ID) -> Pro4Packet:
        n = "AttitudeReply"
        payload = _ATTITUDE.pack(
            _int_field(n, "device_type", self.device_type, *_U8),
            _scaled_field(n, "heading_deg", self.heading_deg, 10, *_I16),
            _scaled_field(n, "pitch_deg", self.pitch_deg, 10, *_I16),
            _scaled_field(n, "roll_deg", self.roll_deg, 10, *_I16),
            _int_field(n, "depth_mbar", self.depth_mbar, *_I16),
        )
        return Pro4Packet(True, network_id, FLAG_AUTODETECT, 0x00, payload)

    def encode(self, network_id: int = DEFAULT_NETWORK_ID) -> bytes:
        return self.to_packet(network_id).encode()

    @classmethod
    def from_packet(cls, pkt: Pro4Packet) -> AttitudeReply:
        if not pkt.response or pkt.flags != FLAG_AUTODETECT or len(pkt.payload) != _ATTITUDE.size:
            raise _packet_error("AttitudeReply", pkt, f"flag 0x01 response of {_ATTITUDE.size} bytes")
        dev, heading, pitch, roll, depth = _ATTITUDE.unpack(pkt.payload)
        return cls(dev, heading / 10, pitch / 10, roll / 10, depth)

    @classmethod
    def from_nav(cls, nav: FullNavHealth) -> AttitudeReply:
        return cls(nav.device_type, nav.heading_deg, nav.pitch_deg, nav.roll_deg, nav.depth_mbar)


# -- full CSR read -----------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class CsrSnapshot:
    """The reply to a full CSR read (flag 0x80, address 0): device type + CSR 0x00…0xEF (240 bytes).

    ``csr`` is the raw image, indexed by CSR address; the properties decode the registers of the
    memory map (sheet "REV 3"), scaled to the units their names say.
    """

    csr: bytes
    device_type: int = DEVICE_PRO4_ROV

    def __post_init__(self) -> None:
        if len(self.csr) != CSR_SIZE:
            raise EncodeError("CsrSnapshot", "csr", f"{len(self.csr)} bytes", f"exactly {CSR_SIZE} bytes")

    # -- raw access
    def read_int(self, address: int, size: int = 2, signed: bool = False) -> int:
        """The little-endian integer of ``size`` bytes at CSR ``address``."""
        if not 0 <= address <= CSR_SIZE - size:
            raise IndexError(f"CSR 0x{address:02X}+{size} is outside 0x00…0x{CSR_SIZE - 1:02X}")
        return int.from_bytes(self.csr[address : address + size], "little", signed=signed)

    # -- command registers
    @property
    def port_pct(self) -> int:
        return self.read_int(CSR_PORT_TARGET, 2, True)

    @property
    def starboard_pct(self) -> int:
        return self.read_int(CSR_STARBOARD_TARGET, 2, True)

    @property
    def vertical_pct(self) -> int:
        return self.read_int(CSR_VERTICAL_TARGET, 2, True)

    @property
    def lights_pct(self) -> int:
        return self.read_int(CSR_LIGHTS_TARGET, 1)

    @property
    def camera_tilt_deg(self) -> int:
        return self.read_int(CSR_CAMERA_TILT, 1, True)

    @property
    def autodepth_mbar(self) -> int | None:
        v = self.read_int(CSR_AUTODEPTH_TARGET)
        return None if v == AUTODEPTH_OFF else v

    @property
    def autoheading_deg(self) -> int | None:
        v = self.read_int(CSR_AUTOHEADING_TARGET)
        return None if v == AUTOHEADING_OFF else v

    @property
    def power_manager_state(self) -> int:
        return self.read_int(CSR_POWER_MANAGER_STATE, 1)

    # -- status registers
    @property
    def total_power(self) -> int:
        """0…100 % power currently available (power manager)."""
        return self.read_int(CSR_TOTAL_POWER, 1)

    @property
    def pressure_mbar(self) -> int:
        return self.read_int(CSR_PRESSURE, 2, True)

    @property
    def heading_deg(self) -> float:
        return self.read_int(CSR_HEADING, 2, True) / 10

    @property
    def pitch_deg(self) -> float:
        return self.read_int(CSR_PITCH, 2, True) / 10

    @property
    def roll_deg(self) -> float:
        return self.read_int(CSR_ROLL, 2, True) / 10

    @property
    def water_temp_c(self) -> float:
        return self.read_int(CSR_WATER_TEMP, 2, True) / 100

    @property
    def tether_voltage_v(self) -> float:
        return self.read_int(CSR_TETHER_VOLTAGE) / 100

    @property
    def volts_12v(self) -> float:
        return self.read_int(CSR_12V_VOLTAGE) / 100

    @property
    def current_12v_ma(self) -> int:
        return self.read_int(CSR_12V_CURRENT)

    @property
    def humidity_pct(self) -> int:
        return self.read_int(CSR_HUMIDITY)

    @property
    def comm_error_count(self) -> int:
        return self.read_int(CSR_COMM_ERRORS)

    @property
    def firmware_version(self) -> tuple[int, int, int]:
        a = CSR_FIRMWARE_VERSION
        return self.csr[a], self.csr[a + 1], self.csr[a + 2]

    # -- building
    def updated(
        self,
        *,
        command: PrimaryCommand | None = None,
        total_power: int | None = None,
        pressure_mbar: int | None = None,
        heading_deg: float | None = None,
        pitch_deg: float | None = None,
        roll_deg: float | None = None,
        water_temp_c: float | None = None,
        tether_voltage_v: float | None = None,
        volts_12v: float | None = None,
        current_12v_ma: int | None = None,
        humidity_pct: int | None = None,
        comm_error_count: int | None = None,
        firmware_version: tuple[int, int, int] | None = None,
    ) -> CsrSnapshot:
        """A copy with the given registers replaced (EncodeError if a value does not fit)."""
        n = "CsrSnapshot"
        image = bytearray(self.csr)

        def put(address: int, value: int, size: int, signed: bool = False) -> None:
            image[address : address + size] = value.to_bytes(size, "little", signed=signed)

        if command is not None:
            image[0:PRIMARY_COMMAND_LEN] = command.payload()
        if total_power is not None:
            put(CSR_TOTAL_POWER, _int_field(n, "total_power", total_power, *_U8), 1)
        if pressure_mbar is not None:
            put(CSR_PRESSURE, _int_field(n, "pressure_mbar", pressure_mbar, *_I16), 2, True)
        if heading_deg is not None:
            put(CSR_HEADING, _scaled_field(n, "heading_deg", heading_deg, 10, *_I16), 2, True)
        if pitch_deg is not None:
            put(CSR_PITCH, _scaled_field(n, "pitch_deg", pitch_deg, 10, *_I16), 2, True)
        if roll_deg is not None:
            put(CSR_ROLL, _scaled_field(n, "roll_deg", roll_deg, 10, *_I16), 2, True)
        if water_temp_c is not None:
            put(CSR_WATER_TEMP, _scaled_field(n, "water_temp_c", water_temp_c, 100, *_I16), 2, True)
        if tether_voltage_v is not None:
            put(CSR_TETHER_VOLTAGE, _scaled_field(n, "tether_voltage_v", tether_voltage_v, 100, *_U16), 2)
        if volts_12v is not None:
            put(CSR_12V_VOLTAGE, _scaled_field(n, "volts_12v", volts_12v, 100, *_U16), 2)
        if current_12v_ma is not None:
            put(CSR_12V_CURRENT, _int_field(n, "current_12v_ma", current_12v_ma, *_U16), 2)
        if humidity_pct is not None:
            put(CSR_HUMIDITY, _int_field(n, "humidity_pct", humidity_pct, *_U16), 2)
        if comm_error_count is not None:
            put(CSR_COMM_ERRORS, _int_field(n, "comm_error_count", comm_error_count, *_U16), 2)
        if firmware_version is not None:
            if len(firmware_version) != 3:
                raise EncodeError(n, "firmware_version", firmware_version, "three bytes")
            for i, part in enumerate(firmware_version):
                put(CSR_FIRMWARE_VERSION + i, _int_field(n, "firmware_version", part, *_U8), 1)
        return CsrSnapshot(bytes(image), self.device_type)

    @classmethod
    def from_telemetry(
        cls,
        t: Telemetry,
        command: PrimaryCommand | None = None,
        *,
        base: bytes = EXAMPLE_CSR_IMAGE,
        water_density: float = 1000.0,
    ) -> CsrSnapshot:
        """The full CSR a vehicle in state ``t`` reports (for the simulator), on the template ``base``.

        Values are rounded and clipped to the wire; telemetry fields that are None are sent as 0. The
        command registers hold ``command`` (all off when None).
        """
        n = "CsrSnapshot"
        pressure = t.pressure_mbar
        if pressure is None and t.depth_m is not None:
            pressure = depth_m_to_mbar(t.depth_m, water_density)
        return cls(base).updated(
            command=command or PrimaryCommand(),
            total_power=_clip_scaled(n, "total_power", t.power_available_pct or 0.0, 1, 0, 100),
            pressure_mbar=_clip_scaled(n, "pressure_mbar", pressure or 0.0, 1, *_I16),
            heading_deg=_heading_tenths(n, t.heading_deg or 0.0) / 10,
            pitch_deg=_clip_scaled(n, "pitch_deg", t.pitch_deg or 0.0, 10, *_I16) / 10,
            roll_deg=_clip_scaled(n, "roll_deg", t.roll_deg or 0.0, 10, *_I16) / 10,
            water_temp_c=_clip_scaled(n, "water_temp_c", t.water_temp_c or 0.0, 100, *_I16) / 100,
            tether_voltage_v=_clip_scaled(n, "tether_voltage_v", t.tether_voltage_v or 0.0, 100, *_U16) / 100,
            humidity_pct=_clip_scaled(n, "humidity_pct", t.humidity_pct or 0.0, 1, 0, 100),
        )

    def to_packet(self, network_id: int = DEFAULT_NETWORK_ID) -> Pro4Packet:
        dev = _int_field("CsrSnapshot", "device_type", self.device_type, *_U8)
        return Pro4Packet(True, network_id, FLAG_FULL_CSR, 0x00, bytes((dev,)) + self.csr)

    def encode(self, network_id: int = DEFAULT_NETWORK_ID) -> bytes:
        return self.to_packet(network_id).encode()

    @classmethod
    def from_packet(cls, pkt: Pro4Packet) -> CsrSnapshot:
        if (
            not pkt.response
            or pkt.flags != FLAG_FULL_CSR
            or pkt.csr_address != 0x00
            or len(pkt.payload) != CSR_SNAPSHOT_LEN
        ):
            raise _packet_error(
                "CsrSnapshot", pkt, f"flag 0x80 response from CSR 0x00 of {CSR_SNAPSHOT_LEN} bytes"
            )
        return cls(bytes(pkt.payload[1:]), pkt.payload[0])

    def to_telemetry(self, water_density: float = 1000.0) -> Telemetry:
        return Telemetry(
            heading_deg=self.heading_deg,
            pitch_deg=self.pitch_deg,
            roll_deg=self.roll_deg,
            depth_m=mbar_to_depth_m(self.pressure_mbar, water_density),
            pressure_mbar=float(self.pressure_mbar),
            water_temp_c=self.water_temp_c,
            tether_voltage_v=self.tether_voltage_v,
            humidity_pct=float(self.humidity_pct),
            power_available_pct=float(self.total_power),
        )


# -- stream parser -----------------------------------------------------------------------------------------
class Pro4Parser(SyncFrameParser[Pro4Packet]):
    """Finds PRO 4 packets in a byte stream (see :mod:`hwlink.framing` for what the counters count).

    ``accept`` chooses the sync bytes hunted for: responses (FD DF, the topside's view), requests
    (FA AF, the vehicle's view) or both. Payloads longer than ``max_payload`` are rejected as corrupt
    (which also bounds the buffer to one packet of at most ``max_payload + 11`` bytes).
    """

    def __init__(
        self, accept: Literal["response", "request", "any"] = "response", max_payload: int = 1024
    ) -> None:
        syncs = {
            "response": (SYNC_RESPONSE,),
            "request": (SYNC_REQUEST,),
            "any": (SYNC_RESPONSE, SYNC_REQUEST),
        }
        if accept not in syncs:
            raise ValueError(f"accept must be 'response', 'request' or 'any', not {accept!r}")
        if not 0 <= max_payload <= MAX_EXTENDED_PAYLOAD:
            raise ValueError(f"max_payload must be 0…{MAX_EXTENDED_PAYLOAD}, not {max_payload}")
        super().__init__(syncs[accept])
        self.accept = accept
        self.max_payload = max_payload

    def _examine(self, buf: bytearray) -> Examined[Pro4Packet]:
        return _examine(buf, self.max_payload)
