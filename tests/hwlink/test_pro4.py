"""PRO 4 CSR codec: golden packets from VideoRay's documents, strict decoding, the stream parser."""

from __future__ import annotations

import json
import math
import re
import struct

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hwlink.errors import DecodeError, EncodeError
from hwlink.framing import ParserStats
from hwlink.messages import Telemetry
from hwlink.pro4 import (
    BAUDRATE,
    CSR_CONFIG_DATA,
    CSR_SIZE,
    DEVICE_PRO4_ROV,
    EXAMPLE_CSR_IMAGE,
    FLAG_AUTODETECT,
    FLAG_FULL_CSR,
    FLAG_PRIMARY,
    SYNC_REQUEST,
    SYNC_RESPONSE,
    AttitudeReply,
    CsrSnapshot,
    FullNavHealth,
    PrimaryCommand,
    Pro4Packet,
    Pro4Parser,
    autodetect_request,
    config_read_request,
    full_csr_read_request,
    xor_checksum,
)
from tests.conftest import reference_dir

REFERENCE = reference_dir() / "videoray"
_GOLDEN_JSON = json.loads((REFERENCE / "pro4_golden_packets.json").read_text())
GOLDEN: dict[str, bytes] = {k: bytes.fromhex(v) for k, v in _GOLDEN_JSON["packets"].items()}
HAND_DECODED: dict[str, dict[str, object]] = _GOLDEN_JSON[
    "decoded (read by hand from the CSR map, for checking a decoder)"
]

# The reply to Cockpit's config-data read (PRO4_application_layer.txt, "Init mode"): the one
# extended-length packet of the documents. The document calls it "a 293 byte packet": 293 (0x0125) is
# the payload length; the packet is 7 + 3 + 293 + 1 = 304 bytes, and its payload starts at offset 10
# (the document's "offset 0x7" forgets the three extended-length bytes).
CONFIG_DATA_RESPONSE = bytes.fromhex(
    # -- header
    "FD DF"  # 0-1   sync: response (vehicle → host)
    " 01"  # 2     network id 1, the ROV
    " 80"  # 3     flags 0x80: CSR read
    " F7"  # 4     CSR address 0xF7, the config data register
    " FF"  # 5     length 0xFF: extended length follows
    " AB"  # 6     header checksum, XOR of bytes 0-5: FD^DF^01^80^F7^FF
    " 25 01"  # 7-8   extended length 0x0125 = 293, LSB first
    " 24"  # 9     extended-length checksum: 25^01
    # -- payload (293 bytes = 1 + 32 + 260)
    " 01"  # 10    device type 1, PRO 4 ROV
    # BOOTLOADER_DATA, 32 bytes
    " 01 00"  # bootloader_version 1
    " 01 00"  # device_type 1
    " 4A 31 34 34 36 31 00 00 00 00 00 00 00 00 00 00"  # serial_number[16] "J14461"
    " 00 00 00 00 00 00 00 00"  # RESERVED[8]
    " 60 0D F0 0D"  # valid_application_flag 0x0DF00D60
    # HARDWARE_CONFIG_PRO4, 260 bytes
    " 01 00 00 00"  # DataStructVersionNumber 1
    " 50 72 6F 34 43 50 55 32 30 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    " 50 72 6F 34 50 6F 77 65 72 31 36 43 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    " 50 72 6F 34 50 72 65 73 73 75 72 65 30 34 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    " 50 72 6F 34 43 61 6D 49 4F 30 32 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    " 50 72 6F 34 43 61 6D 30 31 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    " 50 72 6F 34 4C 45 44 4D 61 69 6E 30 33 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    " 54 68 72 75 73 74 42 4C 30 31 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    " 54 68 72 75 73 74 42 4C 47 30 31 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
    # -- total checksum: XOR of bytes 0-302 (= XOR of the payload, the header bytes cancel out)
    " B5"
)
BOARD_REVISIONS = [
    "Pro4CPU20",
    "Pro4Power16C",
    "Pro4Pressure04",
    "Pro4CamIO02",
    "Pro4Cam01",
    "Pro4LEDMain03",
    "ThrustBL01",
    "ThrustBLG01",
]

ALL_GOLDEN: dict[str, bytes] = {**GOLDEN, "config_data_resp": CONFIG_DATA_RESPONSE}


def _stream_parse(
    data: bytes, accept: str = "any", chunk: int | None = None
) -> tuple[list[Pro4Packet], Pro4Parser]:
    parser = Pro4Parser(accept)  # type: ignore[arg-type]
    out: list[Pro4Packet] = []
    step = chunk or max(1, len(data))
    for i in range(0, len(data), step):
        out += parser.data_received(data[i : i + step])
    return out, parser


def _assert_accounting(parser: Pro4Parser, frames: list[Pro4Packet]) -> None:
    s = parser.stats
    assert s.frames_ok == len(frames)
    assert s.bytes_in == sum(len(f.encode()) for f in frames) + s.bytes_discarded + parser.pending


# -- golden packets ----------------------------------------------------------------------------------------
def test_config_data_golden_matches_the_document() -> None:
    text = (REFERENCE / "PRO4_application_layer.txt").read_text()
    dump = text.split("containing the configuration data/")[1].split("This is a standard")[0]
    assert bytes.fromhex(" ".join(re.findall(r"[0-9A-Fa-f]{2}", dump))) == CONFIG_DATA_RESPONSE
    assert len(CONFIG_DATA_RESPONSE) == 304


@pytest.mark.parametrize("name", sorted(ALL_GOLDEN))
def test_golden_decodes_strictly_and_reencodes(name: str) -> None:
    raw = ALL_GOLDEN[name]
    pkt = Pro4Packet.decode(raw)
    assert pkt.encode() == raw
    assert pkt.response == raw.startswith(SYNC_RESPONSE)
    assert raw[:2] in (SYNC_REQUEST, SYNC_RESPONSE)
    if pkt.response:
        assert pkt.device_type == DEVICE_PRO4_ROV
        assert pkt.body == pkt.payload[1:]
    else:
        assert pkt.device_type is None


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 64, None])
def test_golden_through_the_stream_parser(chunk: int | None) -> None:
    stream = b"".join(ALL_GOLDEN.values())
    frames, parser = _stream_parse(stream, "any", chunk)
    assert [f.encode() for f in frames] == list(ALL_GOLDEN.values())
    assert parser.stats == ParserStats(bytes_in=len(stream), frames_ok=len(ALL_GOLDEN))
    assert parser.pending == 0


def test_response_parser_skips_requests_and_request_parser_skips_responses() -> None:
    stream = b"".join(ALL_GOLDEN.values())
    responses, rp = _stream_parse(stream, "response")
    requests, qp = _stream_parse(stream, "request")
    assert [f.encode() for f in responses] == [v for v in ALL_GOLDEN.values() if v.startswith(SYNC_RESPONSE)]
    assert [f.encode() for f in requests] == [v for v in ALL_GOLDEN.values() if v.startswith(SYNC_REQUEST)]
    assert rp.stats.checksum_errors == qp.stats.checksum_errors == 0
    _assert_accounting(rp, responses)
    _assert_accounting(qp, requests)


def test_request_builders_match_cockpit() -> None:
    assert autodetect_request().encode() == GOLDEN["autodetect_req"]
    assert config_read_request().encode() == GOLDEN["config_read_req"]
    assert full_csr_read_request().encode() == GOLDEN["full_csr_read_req"]
    # a zero-length packet still ends with its (zero) total checksum
    assert GOLDEN["autodetect_req"] == bytes.fromhex("FA AF 01 01 00 00 55 00")
    assert autodetect_request() == Pro4Packet(False, 1, FLAG_AUTODETECT, 0x00, b"")
    assert config_read_request().csr_address == CSR_CONFIG_DATA == 0xF7


def test_primary_command_golden() -> None:
    pkt = Pro4Packet.decode(GOLDEN["primary_cmd_req"])
    cmd = PrimaryCommand.from_packet(pkt)
    want = HAND_DECODED["primary_cmd_req"]
    assert (cmd.port_pct, cmd.starboard_pct, cmd.vertical_pct) == (
        want["port_pct"],
        want["starboard_pct"],
        want["vertical_pct"],
    )
    assert cmd.autodepth_mbar is None and cmd.autoheading_deg is None  # 0xFFFF (off)
    assert cmd == PrimaryCommand(vertical_pct=99)
    assert cmd.to_packet() == pkt
    assert PrimaryCommand(vertical_pct=99).encode() == GOLDEN["primary_cmd_req"]


def test_engine_room_write_carries_the_same_command_registers() -> None:
    pkt = Pro4Packet.decode(GOLDEN["engine_room_req"])
    assert (pkt.flags, pkt.csr_address, len(pkt.payload)) == (FLAG_FULL_CSR, 0x00, 0x5A)
    assert PrimaryCommand.from_packet(pkt) == PrimaryCommand(vertical_pct=99)
    # Its 90 bytes are the writable registers of the example full CSR image (the same bench vehicle),
    # except 0x0F-0x10: Cockpit writes FF FF there (REV 1 of the map: AutoAltitude target, "0xFFFF is
    # off, NOT IMPLEMENTED YET"; blank in REV 3) while the vehicle's full CSR read has 00 00.
    assert pkt.payload[0x0F:0x11] == b"\xff\xff" and EXAMPLE_CSR_IMAGE[0x0F:0x11] == b"\x00\x00"
    assert pkt.payload[0x11:] == EXAMPLE_CSR_IMAGE[0x11:0x5A]


def test_full_nav_health_golden() -> None:
    pkt = Pro4Packet.decode(GOLDEN["primary_cmd_resp"])
    nav = FullNavHealth.from_packet(pkt)
    want = HAND_DECODED["primary_cmd_resp"]
    assert nav.device_type == want["device_type"] == 1
    assert nav.heading_deg == want["heading_deg"] == 49.3
    assert nav.pitch_deg == want["pitch_deg"] == 3.7
    assert nav.roll_deg == want["roll_deg"] == -3.0
    assert nav.depth_mbar == want["depth_raw"] == 0
    assert nav.total_power_available == want["total_power_available"] == 100
    assert (nav.accel_yaw, nav.accel_pitch, nav.accel_roll) == (-1, 0, 0)
    assert (nav.accel_surge, nav.accel_sway, nav.accel_heave) == (615, 510, -9035)
    assert (nav.raw_mag_x, nav.raw_mag_y, nav.raw_mag_z) == (374, -699, 1953)
    assert nav.attitude_sensor_status == 0
    # struct slots `temp` = 48 and `rh` = 1110: humidity %RH and water temperature °C×100 (see below)
    assert nav.humidity_pct == 48
    assert nav.water_temp_c == 11.1
    assert nav.to_packet() == pkt
    assert nav.encode() == GOLDEN["primary_cmd_resp"]


def test_full_nav_temp_and_rh_slots_are_swapped() -> None:
    """The struct's `rh` slot equals the CSR's water temperature, its `temp` slot the CSR's humidity."""
    nav_payload = Pro4Packet.decode(GOLDEN["primary_cmd_resp"]).payload
    temp_slot, rh_slot = struct.unpack_from("<hh", nav_payload, 1 + 2 * 14)
    assert (temp_slot, rh_slot) == (48, 1110)
    snap = CsrSnapshot.from_packet(Pro4Packet.decode(GOLDEN["full_csr_resp"]))
    assert snap.read_int(0x7A, 2, True) == rh_slot  # water temp, °C×100
    assert abs(snap.humidity_pct - temp_slot) <= 1  # 49 %RH a moment later
    nav = FullNavHealth.from_packet(Pro4Packet.decode(GOLDEN["primary_cmd_resp"]))
    assert nav.water_temp_c == snap.water_temp_c


def test_full_nav_telemetry() -> None:
    nav = FullNavHealth.from_packet(Pro4Packet.decode(GOLDEN["primary_cmd_resp"]))
    t = nav.to_telemetry()
    assert (t.heading_deg, t.pitch_deg, t.roll_deg) == (49.3, 3.7, -3.0)
    assert t.depth_m == 0.0 and t.pressure_mbar == 0.0
    assert t.water_temp_c == 11.1 and t.humidity_pct == 48.0 and t.power_available_pct == 100.0
    assert t.tether_voltage_v is None
    deep = FullNavHealth(depth_mbar=1013)
    assert deep.to_telemetry().depth_m == pytest.approx(1013 * 100 / (1000 * 9.80665))
    assert deep.to_telemetry(water_density=1025.0).depth_m == pytest.approx(1013 * 100 / (1025 * 9.80665))


def test_full_csr_snapshot_golden() -> None:
    pkt = Pro4Packet.decode(GOLDEN["full_csr_resp"])
    snap = CsrSnapshot.from_packet(pkt)
    want = HAND_DECODED["full_csr_resp"]
    assert snap.device_type == want["device_type"] == 1
    assert len(snap.csr) == CSR_SIZE == 240
    assert snap.heading_deg == want["heading_deg_csr_0x68"] == 49.4
    assert snap.water_temp_c == want["water_temp_c_csr_0x7a"] == 11.1
    assert snap.tether_voltage_v == want["tether_volts_csr_0x7c"] == 75.52
    assert snap.volts_12v == want["volts_12v_csr_0x7e"] == 12.19
    assert bytes(snap.firmware_version) == bytes.fromhex(str(want["firmware_bytes_csr_0xeb"]))
    assert snap.firmware_version == (2, 6, 6)
    assert (snap.pitch_deg, snap.roll_deg, snap.pressure_mbar) == (3.7, -3.0, 0)
    assert (snap.current_12v_ma, snap.humidity_pct, snap.comm_error_count) == (385, 49, 0)
    assert (snap.total_power, snap.power_manager_state) == (100, 100)
    assert (snap.port_pct, snap.starboard_pct, snap.vertical_pct, snap.lights_pct, snap.camera_tilt_deg) == (
        0,
        0,
        0,
        0,
        0,
    )
    assert snap.autodepth_mbar is None and snap.autoheading_deg is None
    assert snap.csr == EXAMPLE_CSR_IMAGE
    assert CsrSnapshot(pkt.payload[1:]).to_packet() == pkt
    assert CsrSnapshot(EXAMPLE_CSR_IMAGE).encode() == GOLDEN["full_csr_resp"]
    t = snap.to_telemetry()
    assert t == Telemetry(
        heading_deg=49.4,
        pitch_deg=3.7,
        roll_deg=-3.0,
        depth_m=0.0,
        pressure_mbar=0.0,
        water_temp_c=11.1,
        tether_voltage_v=75.52,
        humidity_pct=49.0,
        power_available_pct=100.0,
    )


def test_autodetect_reply_golden() -> None:
    pkt = Pro4Packet.decode(GOLDEN["autodetect_resp"])
    att = AttitudeReply.from_packet(pkt)
    assert att == AttitudeReply(1, 49.4, 3.7, -3.0, 0)
    assert att.encode() == GOLDEN["autodetect_resp"]


def test_config_data_extended_length() -> None:
    pkt = Pro4Packet.decode(CONFIG_DATA_RESPONSE)
    assert pkt.response and pkt.extended and pkt.payload_offset == 10
    assert (pkt.network_id, pkt.flags, pkt.csr_address) == (1, FLAG_FULL_CSR, CSR_CONFIG_DATA)
    assert len(pkt.payload) == 293 == 1 + 32 + 260
    assert pkt.device_type == DEVICE_PRO4_ROV
    body = pkt.body
    boot_version, device_type = struct.unpack_from("<HH", body)
    assert (boot_version, device_type) == (1, 1)
    assert body[4:20].rstrip(b"\0") == b"J14461"
    assert struct.unpack_from("<I", body, 28) == (0x0DF00D60,)
    assert struct.unpack_from("<I", body, 32) == (1,)
    revs = [body[36 + 32 * i : 68 + 32 * i].rstrip(b"\0").decode() for i in range(8)]
    assert revs == BOARD_REVISIONS
    assert pkt.encode() == CONFIG_DATA_RESPONSE


def test_manipulator_golden_packets() -> None:
    """The 1-DOF manipulator's packets: a PRO 3-style command embedded at CSR 0xF0 (custom command)."""
    for name, bits in (("manip_open", 0x03), ("manip_close", 0x02), ("manip_stationary", 0x00)):
        pkt = Pro4Packet.decode(GOLDEN[name])
        assert (pkt.response, pkt.network_id, pkt.flags, pkt.csr_address) == (False, 0x42, 0x00, 0xF0)
        assert pkt.payload[6] == bits
        # the embedded header is 0x35 0x49, the PRO 3 header's decimal values 35, 49 written as hex
        assert pkt.payload[:2] == b"\x35\x49"


# -- encoding details --------------------------------------------------------------------------------------
def test_xor_checksum() -> None:
    assert xor_checksum(b"") == 0
    assert xor_checksum(bytes.fromhex("FA AF 01 01 00 00")) == 0x55
    assert xor_checksum(bytes.fromhex("FD DF 01 80 F7 FF")) == 0xAB


def test_extended_length_threshold() -> None:
    std = Pro4Packet(True, 1, 0x80, 0, bytes(254)).encode()
    assert std[5] == 254 and len(std) == 7 + 254 + 1
    ext = Pro4Packet(True, 1, 0x80, 0, bytes(255)).encode()
    assert ext[5] == 0xFF and ext[7:10] == bytes((0xFF, 0x00, 0xFF)) and len(ext) == 10 + 255 + 1
    assert Pro4Packet.decode(ext).payload == bytes(255)


@pytest.mark.parametrize(
    "bad",
    [
        Pro4Packet(False, 256, 0, 0),
        Pro4Packet(False, 1, -1, 0),
        Pro4Packet(False, 1, 0, 0x100),
        Pro4Packet(False, 1, 0, 0, bytes(0x10000)),
    ],
)
def test_packet_encode_errors(bad: Pro4Packet) -> None:
    with pytest.raises(EncodeError):
        bad.encode()


@pytest.mark.parametrize(
    ("cmd", "field"),
    [
        (PrimaryCommand(port_pct=101), "port_pct"),
        (PrimaryCommand(starboard_pct=-101), "starboard_pct"),
        (PrimaryCommand(vertical_pct=1000), "vertical_pct"),
        (PrimaryCommand(lights_pct=-1), "lights_pct"),
        (PrimaryCommand(lights_pct=101), "lights_pct"),
        (PrimaryCommand(camera_tilt_deg=91), "camera_tilt_deg"),
        (PrimaryCommand(camera_focus_pct=-101), "camera_focus_pct"),
        (PrimaryCommand(camera_control=256), "camera_control"),
        (PrimaryCommand(autodepth_mbar=0xFFFF), "autodepth_mbar"),
        (PrimaryCommand(autoheading_deg=360), "autoheading_deg"),
        (PrimaryCommand(port_pct=0.5), "port_pct"),  # type: ignore[arg-type]
    ],
)
def test_primary_command_encode_errors(cmd: PrimaryCommand, field: str) -> None:
    with pytest.raises(EncodeError) as info:
        cmd.encode()
    assert info.value.field == field


def test_primary_command_field_layout() -> None:
    cmd = PrimaryCommand(-100, 100, -1, 100, -90, 50, 0x02, 0x21, 1234, 359)
    assert cmd.to_packet().payload == struct.pack(
        "<hhhBbbBBHH", -100, 100, -1, 100, -90, 50, 2, 0x21, 1234, 359
    )


def test_value_encode_errors() -> None:
    with pytest.raises(EncodeError):
        FullNavHealth(heading_deg=math.nan).encode()
    with pytest.raises(EncodeError):
        FullNavHealth(water_temp_c=400.0).encode()
    with pytest.raises(EncodeError):
        CsrSnapshot(bytes(239))
    with pytest.raises(EncodeError):
        CsrSnapshot(bytes(240)).updated(tether_voltage_v=-1.0)


# -- strict decoding errors --------------------------------------------------------------------------------
def _with(raw: bytes, offset: int, value: int) -> bytes:
    b = bytearray(raw)
    b[offset] = value
    return bytes(b)


@pytest.mark.parametrize(
    ("data", "offset", "reason"),
    [
        (GOLDEN["primary_cmd_resp"][:5], 5, "truncated"),
        (GOLDEN["primary_cmd_resp"][:-1], 41, "truncated"),
        (CONFIG_DATA_RESPONSE[:8], 8, "truncated"),
        (_with(GOLDEN["primary_cmd_resp"], 0, 0x00), 0, "sync"),
        (_with(GOLDEN["primary_cmd_resp"], 6, 0x05), 6, "header checksum"),
        (_with(GOLDEN["primary_cmd_resp"], 41, 0x48), 41, "total checksum"),
        (_with(CONFIG_DATA_RESPONSE, 9, 0x00), 9, "extended-length checksum"),
        (GOLDEN["primary_cmd_resp"] + b"\x00", 42, "after the total checksum"),
        (bytes.fromhex("FD DF 01 80 00 FF 5C FE 00 FE") + bytes(254) + b"\x00", 7, "extended length 254"),
    ],
)
def test_strict_decode_errors(data: bytes, offset: int, reason: str) -> None:
    with pytest.raises(DecodeError) as info:
        Pro4Packet.decode(data)
    assert info.value.offset == offset
    assert reason in str(info.value)


def test_message_decode_errors() -> None:
    nav = Pro4Packet.decode(GOLDEN["primary_cmd_resp"])
    with pytest.raises(DecodeError):
        PrimaryCommand.from_packet(nav)  # a response
    with pytest.raises(DecodeError):
        CsrSnapshot.from_packet(nav)
    with pytest.raises(DecodeError):
        FullNavHealth.from_packet(Pro4Packet.decode(GOLDEN["full_csr_resp"]))
    with pytest.raises(DecodeError):
        FullNavHealth.from_packet(Pro4Packet(True, 1, FLAG_PRIMARY, 0, nav.payload[:-1]))
    with pytest.raises(DecodeError) as info:
        PrimaryCommand.from_packet(
            Pro4Packet(False, 1, FLAG_PRIMARY, 0, struct.pack("<hhhBbbBBHH", 0, 0, 101, 0, 0, 0, 0, 0, 0, 0))
        )
    assert info.value.offset == 7 + 4


# -- stream parser: counters -------------------------------------------------------------------------------
NAV = GOLDEN["primary_cmd_resp"]


def test_parser_counts_garbage_as_one_resync_per_hunt() -> None:
    p = Pro4Parser()
    assert p.data_received(b"\x00\x01\x02" + NAV + b"\x55" + NAV) == [Pro4Packet.decode(NAV)] * 2
    assert p.stats == ParserStats(bytes_in=3 + 1 + 2 * len(NAV), frames_ok=2, resyncs=2, bytes_discarded=4)


def test_parser_header_checksum_error_skips_one_byte() -> None:
    p = Pro4Parser()
    bad = _with(NAV, 6, NAV[6] ^ 0x01)
    assert p.data_received(bad + NAV) == [Pro4Packet.decode(NAV)]
    assert p.stats.checksum_errors == 1
    assert p.stats.resyncs == 1  # the hunt after the bad header belongs to the same resync
    assert p.stats.bytes_discarded == len(bad)


def test_parser_total_checksum_error() -> None:
    p = Pro4Parser()
    bad = _with(NAV, 20, NAV[20] ^ 0x80)
    assert p.data_received(bad) == []
    assert p.stats.checksum_errors == 1 and p.stats.resyncs == 1
    assert p.data_received(NAV) == [Pro4Packet.decode(NAV)]
    _assert_accounting(p, [Pro4Packet.decode(NAV)])


def test_every_single_bit_flip_is_caught() -> None:
    """Exhaustive: each golden packet with any one bit flipped, followed by an intact copy."""
    for raw in ALL_GOLDEN.values():
        for pos in range(len(raw)):
            for bit in range(8):
                frames, p = _stream_parse(_with(raw, pos, raw[pos] ^ (1 << bit)) + raw, "any")
                assert [f.encode() for f in frames] == [raw], (raw[:6].hex(), pos, bit)
                if pos >= 2:  # past the sync bytes: an integrity check rejects it
                    assert p.stats.checksum_errors == 1, (raw[:6].hex(), pos, bit)
                assert p.stats.resyncs >= 1
                _assert_accounting(p, frames)


def test_timeout_drops_the_partial_frame() -> None:
    p = Pro4Parser()
    assert p.data_received(NAV[:20]) == []
    assert p.pending == 20
    p.timeout()
    assert p.pending == 0
    assert p.stats == ParserStats(bytes_in=20, bytes_discarded=20, timeouts=1)
    assert p.data_received(NAV) == [Pro4Packet.decode(NAV)]
    assert p.stats.resyncs == 0


def test_reset_keeps_the_counters() -> None:
    p = Pro4Parser()
    p.data_received(NAV + NAV[:10])
    p.reset()
    assert p.pending == 0
    assert p.stats == ParserStats(bytes_in=len(NAV) + 10, frames_ok=1, bytes_discarded=10)
    assert p.stats.as_dict() == {
        "bytes_in": len(NAV) + 10,
        "frames_ok": 1,
        "checksum_errors": 0,
        "resyncs": 0,
        "bytes_discarded": 10,
        "timeouts": 0,
    }


def test_max_payload_bounds_the_buffer() -> None:
    small = Pro4Parser(max_payload=100)
    assert small.data_received(GOLDEN["full_csr_resp"]) == []
    assert small.stats.checksum_errors == 1
    # a header announcing a 65535-byte payload is rejected at once instead of being waited for
    p = Pro4Parser()
    huge = bytes.fromhex("FD DF 01 80 00 FF") + bytes((xor_checksum(bytes.fromhex("FD DF 01 80 00 FF")),))
    assert p.data_received(huge + b"\xff\xff\x00" + NAV) == [Pro4Packet.decode(NAV)]
    assert p.stats.checksum_errors == 1
    with pytest.raises(ValueError):
        Pro4Parser(max_payload=-1)
    with pytest.raises(ValueError):
        Pro4Parser("both")  # type: ignore[arg-type]


def test_partial_sync_at_the_end_of_a_chunk_is_kept() -> None:
    p = Pro4Parser()
    assert p.data_received(b"\x00\x00\xfd") == []
    assert p.pending == 1
    assert p.data_received(NAV[1:]) == [Pro4Packet.decode(NAV)]
    assert p.stats.bytes_discarded == 2 and p.stats.resyncs == 1


# -- hypothesis: round trips -------------------------------------------------------------------------------
u8 = st.integers(0, 0xFF)
i16 = st.integers(-0x8000, 0x7FFF)

packets = st.builds(
    Pro4Packet,
    response=st.booleans(),
    network_id=u8,
    flags=u8,
    csr_address=u8,
    payload=st.binary(max_size=600),
)


@given(packets)
def test_packet_round_trip(pkt: Pro4Packet) -> None:
    raw = pkt.encode()
    assert Pro4Packet.decode(raw) == pkt
    assert xor_checksum(raw[:-1]) == raw[-1] == xor_checksum(pkt.payload)
    frames, parser = _stream_parse(raw, "any", 5)
    assert frames == [pkt]
    assert parser.stats.checksum_errors == 0


primary_commands = st.builds(
    PrimaryCommand,
    port_pct=st.integers(-100, 100),
    starboard_pct=st.integers(-100, 100),
    vertical_pct=st.integers(-100, 100),
    lights_pct=st.integers(0, 100),
    camera_tilt_deg=st.integers(-90, 90),
    camera_focus_pct=st.integers(-100, 100),
    camera_control=u8,
    camera_buttons=u8,
    autodepth_mbar=st.none() | st.integers(0, 0xFFFE),
    autoheading_deg=st.none() | st.integers(0, 359),
)


@given(primary_commands, u8)
def test_primary_command_round_trip(cmd: PrimaryCommand, nid: int) -> None:
    pkt = Pro4Packet.decode(cmd.encode(nid))
    assert pkt.network_id == nid and pkt.flags == FLAG_PRIMARY and len(pkt.payload) == 15
    assert PrimaryCommand.from_packet(pkt) == cmd


@st.composite
def full_navs(draw: st.DrawFn) -> FullNavHealth:
    v = draw(st.lists(i16, min_size=16, max_size=16))
    return FullNavHealth(
        device_type=draw(u8),
        heading_deg=v[0] / 10,
        pitch_deg=v[1] / 10,
        roll_deg=v[2] / 10,
        depth_mbar=v[3],
        accel_yaw=v[4],
        accel_pitch=v[5],
        accel_roll=v[6],
        accel_surge=v[7],
        accel_sway=v[8],
        accel_heave=v[9],
        raw_mag_x=v[10],
        raw_mag_y=v[11],
        raw_mag_z=v[12],
        attitude_sensor_status=v[13],
        humidity_pct=v[14],
        water_temp_c=v[15] / 100,
        total_power_available=draw(u8),
    )


@given(full_navs())
def test_full_nav_round_trip(nav: FullNavHealth) -> None:
    raw = nav.encode()
    assert len(raw) == 42
    assert FullNavHealth.from_packet(Pro4Packet.decode(raw)) == nav


@given(st.binary(min_size=240, max_size=240), u8)
def test_csr_snapshot_round_trip(csr: bytes, dev: int) -> None:
    snap = CsrSnapshot(csr, dev)
    assert CsrSnapshot.from_packet(Pro4Packet.decode(snap.encode())) == snap


@given(u8, i16, i16, i16, i16)
def test_attitude_round_trip(dev: int, h: int, p: int, r: int, d: int) -> None:
    att = AttitudeReply(dev, h / 10, p / 10, r / 10, d)
    assert AttitudeReply.from_packet(Pro4Packet.decode(att.encode())) == att


@given(
    st.floats(-720, 720),
    st.floats(-90, 90),
    st.floats(-180, 180),
    st.floats(-5, 300),
    st.floats(-2, 40),
    st.floats(0, 100),
    st.floats(0, 100),
    st.floats(0, 400),
)
def test_snapshot_and_nav_from_telemetry(
    heading: float,
    pitch: float,
    roll: float,
    depth: float,
    temp: float,
    rh: float,
    power: float,
    volts: float,
) -> None:
    t = Telemetry(
        heading_deg=heading,
        pitch_deg=pitch,
        roll_deg=roll,
        depth_m=depth,
        water_temp_c=temp,
        humidity_pct=rh,
        power_available_pct=power,
        tether_voltage_v=volts,
    )
    for back in (
        FullNavHealth.from_packet(Pro4Packet.decode(FullNavHealth.from_telemetry(t).encode())).to_telemetry(),
        CsrSnapshot.from_packet(Pro4Packet.decode(CsrSnapshot.from_telemetry(t).encode())).to_telemetry(),
    ):
        assert back.heading_deg is not None and 0 <= back.heading_deg < 360
        assert abs((back.heading_deg - heading + 180) % 360 - 180) <= 0.05 + 1e-9
        assert back.pitch_deg == pytest.approx(pitch, abs=0.05 + 1e-9)
        assert back.roll_deg == pytest.approx(roll, abs=0.05 + 1e-9)
        assert back.depth_m == pytest.approx(depth, abs=0.006)  # ½ mbar ≈ 5 mm
        assert back.water_temp_c == pytest.approx(temp, abs=0.005 + 1e-9)
        assert back.humidity_pct == pytest.approx(rh, abs=0.5)
        assert back.power_available_pct == pytest.approx(power, abs=0.5)
    assert back.tether_voltage_v == pytest.approx(volts, abs=0.005 + 1e-9)


# -- hypothesis: the parser on hostile input ---------------------------------------------------------------
def _chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:], strict=False)]


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(
    st.binary(max_size=3000),
    st.lists(st.integers(0, 10_000), max_size=30),
    st.sampled_from(["response", "request", "any"]),
)
def test_garbage_never_raises_and_counters_add_up(data: bytes, cuts: list[int], accept: str) -> None:
    parser = Pro4Parser(accept)  # type: ignore[arg-type]
    frames: list[Pro4Packet] = []
    for chunk in _chunked(data, cuts):
        frames += parser.data_received(chunk)
        assert parser.pending <= 1024 + 11
    _assert_accounting(parser, frames)
    assert parser.stats.bytes_in == len(data)
    for f in frames:
        assert isinstance(f, Pro4Packet)
    parser.timeout()
    assert parser.pending == 0
    assert parser.stats.bytes_in == sum(len(f.encode()) for f in frames) + parser.stats.bytes_discarded


GOLDEN_LIST = list(ALL_GOLDEN.values())
# garbage that cannot itself contain sync bytes (so it can only corrupt, never forge, a sync)
garbage = st.binary(max_size=40).map(lambda b: bytes(x for x in b if x not in (0xFA, 0xFD)))


@st.composite
def hostile_streams(draw: st.DrawFn) -> tuple[bytes, list[bytes]]:
    """Golden packets, some intact, some truncated, with garbage in between."""
    parts: list[bytes] = []
    intact: list[bytes] = []
    for _ in range(draw(st.integers(1, 8))):
        raw = draw(st.sampled_from(GOLDEN_LIST))
        parts.append(draw(garbage))
        if draw(st.booleans()):
            parts.append(raw[: draw(st.integers(1, len(raw) - 1))])
            parts.append(draw(garbage))
        parts.append(raw)
        intact.append(raw)
    parts.append(draw(garbage))
    return b"".join(parts), intact


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(hostile_streams(), st.lists(st.integers(0, 10_000), max_size=40))
def test_intact_packets_survive_garbage_and_truncation(
    stream_intact: tuple[bytes, list[bytes]], cuts: list[int]
) -> None:
    stream, intact = stream_intact
    # XOR-8 checksums can be forged by the stream itself. A truncated packet whose header survived is
    # completed with the bytes that follow it, and its total checksum then matches by chance 1 time in
    # 256; a forged header can even be exact (a 3-byte truncated manipulator packet followed by the same
    # packet reads FA AF 42 FA AF 42 00: six bytes that XOR to zero, then a zero "checksum"), and then
    # holds back the packets behind it until its announced length has arrived. So the stream ends with
    # filler longer than any frame (which flushes such a header), and the rare examples in which a
    # forged frame was accepted are left out: that is the protocol's limit, not the parser's.
    stream += bytes(1100)
    whole, ref = _stream_parse(stream, "any")
    assume(all(f.encode() in ALL_GOLDEN.values() for f in whole))
    # a forged frame can also be an exact golden packet (a truncated copy completed by the next one):
    # more frames than were sent is forgery; fewer would be a loss, which must never happen
    assume(len(whole) <= len(intact))
    assert [f.encode() for f in whole] == intact
    parser = Pro4Parser("any")
    frames: list[Pro4Packet] = []
    for chunk in _chunked(stream, cuts):
        frames += parser.data_received(chunk)
    assert frames == whole  # chunk boundaries change nothing
    assert parser.stats == ref.stats
    _assert_accounting(parser, frames)


def test_baudrate() -> None:
    assert BAUDRATE == 115200
