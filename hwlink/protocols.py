"""The back-end table: one :class:`ProtocolSpec` per VideoRay protocol, looked up by name.

Everything protocol-specific that the link (topside) and the simulator (vehicle side) need is reached
through a spec; nothing else in rovlog branches on the protocol. Adding a protocol means adding one row
to :data:`PROTOCOLS`.

Topside: ``encode_command`` (the primary-loop request), ``encode_aux_request`` (PRO 4: the periodic
full CSR read that brings tether voltage; None for PRO 3), ``make_reply_parser`` and
``reply_to_telemetry``. Vehicle side: ``make_command_parser`` and ``handle_request`` (which tells a
primary command from an aux request and builds the reply), or the parts ``decode_command``,
``encode_reply`` and ``encode_aux_reply``.

Scaling between :class:`~hwlink.messages.ThrusterCommand` and the wire: PRO 4 thrusters and lights in
percent (``round(x·100)``), camera tilt in whole degrees; PRO 3 thruster current magnitudes
``round(x·220)`` with the sign in the direction bits, lights ``round(x·200)`` (PRO 3 has no tilt
position, so ``camera_tilt_deg`` is not sent and decodes as 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from hwlink import pro3, pro4
from hwlink.errors import DecodeError, EncodeError, HwlinkError
from hwlink.framing import FrameParser
from hwlink.messages import Telemetry, ThrusterCommand

Handled = tuple[ThrusterCommand | None, bytes]


@dataclass(frozen=True, slots=True)
class Codec:
    """The protocol-specific functions behind a :class:`ProtocolSpec` (stateless; density passed in)."""

    make_reply_parser: Callable[[], FrameParser[Any]]
    make_command_parser: Callable[[], FrameParser[Any]]
    encode_command: Callable[[ThrusterCommand], bytes]
    decode_command: Callable[[object], ThrusterCommand]
    encode_reply: Callable[[Telemetry, float], bytes]
    reply_to_telemetry: Callable[[object, float], Telemetry | None]
    encode_aux_request: Callable[[], bytes | None]
    encode_aux_reply: Callable[[Telemetry, ThrusterCommand | None, float], bytes]
    handle_request: Callable[[object, Telemetry, ThrusterCommand | None, float], Handled]


@dataclass(frozen=True, slots=True)
class ProtocolSpec:
    """One row of the back-end table. Frozen; ``dataclasses.replace(spec, water_density=1025.0)``
    gives the same protocol for sea water (used wherever pressure and depth are converted)."""

    name: str
    description: str
    baudrate: int
    command_len: int  # bytes of the primary-loop request
    reply_len_hint: int  # bytes of its reply
    aux_request_len: int  # 0 when the protocol has no aux request
    aux_reply_len_hint: int
    codec: Codec
    water_density: float = 1000.0  # kg/m³

    # -- timing
    def wire_time_s(self, n_bytes: int) -> float:
        """Time ``n_bytes`` take on the wire at 8-N-1 (10 bit times per byte)."""
        return n_bytes * 10 / self.baudrate

    @property
    def cycle_wire_time_s(self) -> float:
        """Wire time of one primary cycle, request plus reply."""
        return self.wire_time_s(self.command_len + self.reply_len_hint)

    @property
    def aux_cycle_wire_time_s(self) -> float | None:
        """Wire time of one aux cycle (request plus reply); None when there is no aux request."""
        if not self.aux_request_len:
            return None
        return self.wire_time_s(self.aux_request_len + self.aux_reply_len_hint)

    # -- topside
    def make_reply_parser(self) -> FrameParser[Any]:
        return self.codec.make_reply_parser()

    def encode_command(self, cmd: ThrusterCommand) -> bytes:
        """The primary-loop request carrying ``cmd``; EncodeError if it is out of range (see ``clamped``)."""
        return self.codec.encode_command(cmd)

    def encode_aux_request(self) -> bytes | None:
        """The periodic auxiliary request (PRO 4: full CSR read), or None if the protocol has none."""
        return self.codec.encode_aux_request()

    def reply_to_telemetry(self, frame: object) -> Telemetry | None:
        """Telemetry from a frame of the reply parser; None for frames that carry none."""
        return self.codec.reply_to_telemetry(frame, self.water_density)

    # -- vehicle side
    def make_command_parser(self) -> FrameParser[Any]:
        return self.codec.make_command_parser()

    def decode_command(self, frame: object) -> ThrusterCommand:
        """The command in a frame of the command parser; DecodeError if it carries none."""
        return self.codec.decode_command(frame)

    def encode_reply(self, t: Telemetry) -> bytes:
        """The vehicle's reply to a primary command, from its state ``t`` (rounded/clipped to the wire)."""
        return self.codec.encode_reply(t, self.water_density)

    def encode_aux_reply(self, t: Telemetry, last_cmd: ThrusterCommand | None = None) -> bytes:
        """The vehicle's reply to the aux request (PRO 3 has one reply for everything: its usual one)."""
        return self.codec.encode_aux_reply(t, last_cmd, self.water_density)

    def handle_request(
        self, frame: object, telemetry: Telemetry, last_cmd: ThrusterCommand | None = None
    ) -> tuple[ThrusterCommand | None, bytes]:
        """Vehicle side of one request: (the command it carried or None, the reply bytes, b"" for none).

        ``last_cmd`` fills the thruster registers of a PRO 4 full CSR read that carries no command.
        Never raises for a frame the command parser produced.
        """
        return self.codec.handle_request(frame, telemetry, last_cmd, self.water_density)


class UnknownProtocolError(HwlinkError, KeyError, ValueError):
    """No protocol of that name in :data:`PROTOCOLS`."""

    def __init__(self, name: str, known: tuple[str, ...]) -> None:
        self.name = name
        self.known = known
        super().__init__(f"unknown protocol {name!r}; known protocols: {', '.join(known)}")

    def __str__(self) -> str:
        return str(self.args[0])


# -- shared helpers ----------------------------------------------------------------------------------------
def _scaled(field: str, value: float, scale: float, lo: float, hi: float) -> int:
    """``round(value·scale)`` of a ThrusterCommand field that must lie in lo…hi."""
    if not math.isfinite(value) or not lo <= round(value * scale) / scale <= hi:
        raise EncodeError("ThrusterCommand", field, value, f"finite, {lo}…{hi}")
    return round(value * scale)


def _pressure_mbar(t: Telemetry, water_density: float) -> float:
    if t.pressure_mbar is not None:
        return t.pressure_mbar
    if t.depth_m is not None:
        return pro4.depth_m_to_mbar(t.depth_m, water_density)
    return 0.0


# -- PRO 4 -------------------------------------------------------------------------------------------------
def _pro4_primary(cmd: ThrusterCommand) -> pro4.PrimaryCommand:
    return pro4.PrimaryCommand(
        port_pct=_scaled("port", cmd.port, 100, -1.0, 1.0),
        starboard_pct=_scaled("starboard", cmd.starboard, 100, -1.0, 1.0),
        vertical_pct=_scaled("vertical", cmd.vertical, 100, -1.0, 1.0),
        lights_pct=_scaled("lights", cmd.lights, 100, 0.0, 1.0),
        camera_tilt_deg=_scaled("camera_tilt_deg", cmd.camera_tilt_deg, 1, -90.0, 90.0),
    )


def _pro4_thruster(p: pro4.PrimaryCommand) -> ThrusterCommand:
    return ThrusterCommand(
        port=p.port_pct / 100,
        starboard=p.starboard_pct / 100,
        vertical=p.vertical_pct / 100,
        lights=p.lights_pct / 100,
        camera_tilt_deg=float(p.camera_tilt_deg),
    )


def _pro4_encode_command(cmd: ThrusterCommand) -> bytes:
    return _pro4_primary(cmd).encode()


def _pro4_decode_command(frame: object) -> ThrusterCommand:
    if not isinstance(frame, pro4.Pro4Packet):
        raise DecodeError("pro4 command", 0, f"not a Pro4Packet: {type(frame).__name__}")
    return _pro4_thruster(pro4.PrimaryCommand.from_packet(frame))


def _pro4_nav(t: Telemetry, water_density: float) -> pro4.FullNavHealth:
    return pro4.FullNavHealth.from_telemetry(t, water_density)


def _pro4_encode_reply(t: Telemetry, water_density: float) -> bytes:
    return _pro4_nav(t, water_density).encode()


# Replies that carry telemetry, tried in turn (each rejects packets not of its kind).
_PRO4_TELEMETRY_REPLIES: tuple[type[pro4.FullNavHealth] | type[pro4.CsrSnapshot], ...] = (
    pro4.FullNavHealth,
    pro4.CsrSnapshot,
)


def _pro4_reply_to_telemetry(frame: object, water_density: float) -> Telemetry | None:
    if not isinstance(frame, pro4.Pro4Packet) or not frame.response:
        return None
    for kind in _PRO4_TELEMETRY_REPLIES:
        try:
            return kind.from_packet(frame).to_telemetry(water_density)
        except DecodeError:
            continue
    return None


def _pro4_encode_aux_request() -> bytes:
    return pro4.full_csr_read_request().encode()


def _pro4_snapshot(
    t: Telemetry, command: ThrusterCommand | None, water_density: float, network_id: int = 1
) -> bytes:
    primary = _pro4_primary(command.clamped()) if command is not None else None
    return pro4.CsrSnapshot.from_telemetry(t, primary, water_density=water_density).encode(network_id)


def _pro4_encode_aux_reply(t: Telemetry, last_cmd: ThrusterCommand | None, water_density: float) -> bytes:
    return _pro4_snapshot(t, last_cmd, water_density)


def _pro4_handle_request(
    frame: object, t: Telemetry, last_cmd: ThrusterCommand | None, water_density: float
) -> Handled:
    """Answer as a PRO 4 does: flag 0x01 → attitude ACK, 0x05 → FullNav_Health, 0x80 at CSR 0 → full CSR.

    A request writing CSR 0x00…0x0E (primary loop, or the engine-room full write) carries a command.
    A command with out-of-range values, and requests this simulation does not serve (config data,
    other registers, responses), get no reply.
    """
    if not isinstance(frame, pro4.Pro4Packet) or frame.response:
        return None, b""
    nid = frame.network_id
    command: ThrusterCommand | None = None
    if frame.csr_address == 0x00 and len(frame.payload) >= pro4.PRIMARY_COMMAND_LEN:
        try:
            command = _pro4_thruster(pro4.PrimaryCommand.from_packet(frame))
        except DecodeError:
            return None, b""
    try:
        if frame.flags == pro4.FLAG_AUTODETECT:
            return command, pro4.AttitudeReply.from_nav(_pro4_nav(t, water_density)).encode(nid)
        if frame.csr_address != 0x00:
            return command, b""
        if frame.flags == pro4.FLAG_PRIMARY:
            return command, _pro4_nav(t, water_density).encode(nid)
        if frame.flags == pro4.FLAG_FULL_CSR:
            return command, _pro4_snapshot(t, command or last_cmd, water_density, nid)
    except EncodeError:  # non-finite telemetry: stay silent rather than send garbage
        return command, b""
    return command, b""


# -- PRO 3 -------------------------------------------------------------------------------------------------
def _pro3_encode_command(cmd: ThrusterCommand) -> bytes:
    return pro3.Pro3Command(
        port=_scaled("port", cmd.port, pro3.MAX_THRUST, -1.0, 1.0),
        starboard=_scaled("starboard", cmd.starboard, pro3.MAX_THRUST, -1.0, 1.0),
        vertical=_scaled("vertical", cmd.vertical, pro3.MAX_THRUST, -1.0, 1.0),
        lights=_scaled("lights", cmd.lights, pro3.MAX_LIGHTS, 0.0, 1.0),
    ).encode()


def _pro3_decode_command(frame: object) -> ThrusterCommand:
    if not isinstance(frame, pro3.Pro3Command):
        raise DecodeError("pro3 command", 0, f"not a Pro3Command: {type(frame).__name__}")
    return ThrusterCommand(
        port=frame.port / pro3.MAX_THRUST,
        starboard=frame.starboard / pro3.MAX_THRUST,
        vertical=frame.vertical / pro3.MAX_THRUST,
        lights=frame.lights / pro3.MAX_LIGHTS,
    )


def _pro3_encode_reply(t: Telemetry, water_density: float) -> bytes:
    depth = pro4.mbar_to_depth_m(_pressure_mbar(t, water_density), water_density)
    return pro3.Pro3Reply.from_state(t.heading_deg or 0.0, depth, water_density).encode()


def _pro3_reply_to_telemetry(frame: object, water_density: float) -> Telemetry | None:
    return frame.to_telemetry(water_density) if isinstance(frame, pro3.Pro3Reply) else None


def _pro3_encode_aux_reply(t: Telemetry, last_cmd: ThrusterCommand | None, water_density: float) -> bytes:
    return _pro3_encode_reply(t, water_density)


def _pro3_handle_request(
    frame: object, t: Telemetry, last_cmd: ThrusterCommand | None, water_density: float
) -> Handled:
    if not isinstance(frame, pro3.Pro3Command):
        return None, b""
    command = _pro3_decode_command(frame)
    try:
        return command, _pro3_encode_reply(t, water_density)
    except EncodeError:
        return command, b""


# -- the table ---------------------------------------------------------------------------------------------
PROTOCOLS: Mapping[str, ProtocolSpec] = MappingProxyType(
    {
        "pro4": ProtocolSpec(
            name="pro4",
            description="VideoRay PRO 4 CSR protocol, RS-485 115200 8-N-1",
            baudrate=pro4.BAUDRATE,
            command_len=pro4.HEADER_LEN + pro4.PRIMARY_COMMAND_LEN + 1,
            reply_len_hint=pro4.HEADER_LEN + pro4.FULL_NAV_HEALTH_LEN + 1,
            aux_request_len=pro4.HEADER_LEN + 1,
            aux_reply_len_hint=pro4.HEADER_LEN + pro4.CSR_SNAPSHOT_LEN + 1,
            codec=Codec(
                make_reply_parser=lambda: pro4.Pro4Parser("response"),
                make_command_parser=lambda: pro4.Pro4Parser("request"),
                encode_command=_pro4_encode_command,
                decode_command=_pro4_decode_command,
                encode_reply=_pro4_encode_reply,
                reply_to_telemetry=_pro4_reply_to_telemetry,
                encode_aux_request=_pro4_encode_aux_request,
                encode_aux_reply=_pro4_encode_aux_reply,
                handle_request=_pro4_handle_request,
            ),
        ),
        "pro3": ProtocolSpec(
            name="pro3",
            description="VideoRay PRO 3 topside protocol, RS-232 9600 8-N-1",
            baudrate=pro3.BAUDRATE,
            command_len=pro3.COMMAND_LEN,
            reply_len_hint=pro3.REPLY_LEN,
            aux_request_len=0,
            aux_reply_len_hint=0,
            codec=Codec(
                make_reply_parser=lambda: pro3.Pro3Parser("reply"),
                make_command_parser=lambda: pro3.Pro3Parser("command"),
                encode_command=_pro3_encode_command,
                decode_command=_pro3_decode_command,
                encode_reply=_pro3_encode_reply,
                reply_to_telemetry=_pro3_reply_to_telemetry,
                encode_aux_request=lambda: None,
                encode_aux_reply=_pro3_encode_aux_reply,
                handle_request=_pro3_handle_request,
            ),
        ),
    }
)


def get_protocol(name: str) -> ProtocolSpec:
    """The spec named ``name`` (case-insensitive); :class:`UnknownProtocolError` lists the known names."""
    try:
        return PROTOCOLS[name.strip().lower()]
    except (KeyError, AttributeError):
        raise UnknownProtocolError(name, tuple(PROTOCOLS)) from None
