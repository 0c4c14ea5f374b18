"""The back-end table: both protocols end to end, topside and vehicle side."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hwlink import pro3, pro4
from hwlink.errors import DecodeError, EncodeError
from hwlink.messages import STOP, Telemetry, ThrusterCommand
from hwlink.protocols import PROTOCOLS, ProtocolSpec, UnknownProtocolError, get_protocol
from tests.conftest import reference_dir

GOLDEN: dict[str, bytes] = {
    k: bytes.fromhex(v)
    for k, v in json.loads((reference_dir() / "videoray" / "pro4_golden_packets.json").read_text())["packets"].items()
}
PRO4 = get_protocol("pro4")
PRO3 = get_protocol("pro3")


def _parse_one(parser_factory: object, data: bytes) -> object:
    parser = parser_factory()  # type: ignore[operator]
    frames = parser.data_received(data)
    assert len(frames) == 1, frames
    return frames[0]


# -- the table ---------------------------------------------------------------------------------------------
def test_table() -> None:
    assert set(PROTOCOLS) == {"pro4", "pro3"}
    for name, spec in PROTOCOLS.items():
        assert isinstance(spec, ProtocolSpec)
        assert spec.name == name
        assert get_protocol(name) is spec
    assert get_protocol(" PRO4 ") is PRO4
    assert (PRO4.baudrate, PRO3.baudrate) == (115200, 9600)
    with pytest.raises(TypeError):
        PROTOCOLS["pro5"] = PRO4  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        PRO4.baudrate = 9600  # type: ignore[misc]


def test_unknown_protocol() -> None:
    with pytest.raises(UnknownProtocolError) as info:
        get_protocol("pro5")
    assert isinstance(info.value, KeyError) and isinstance(info.value, ValueError)
    assert "pro5" in str(info.value) and "pro4" in str(info.value) and "pro3" in str(info.value)


def test_wire_times() -> None:
    assert (PRO4.command_len, PRO4.reply_len_hint) == (
        len(GOLDEN["primary_cmd_req"]),
        len(GOLDEN["primary_cmd_resp"]),
    )
    assert PRO4.cycle_wire_time_s == pytest.approx((23 + 42) * 10 / 115200)
    assert PRO4.aux_cycle_wire_time_s == pytest.approx((8 + 249) * 10 / 115200)
    assert (PRO3.command_len, PRO3.reply_len_hint) == (8, 7)
    assert PRO3.cycle_wire_time_s == pytest.approx(15 * 10 / 9600)  # "about 16 ms"
    assert PRO3.aux_cycle_wire_time_s is None


# -- PRO 4, topside ----------------------------------------------------------------------------------------
def test_pro4_command_is_cockpits_primary_packet() -> None:
    assert PRO4.encode_command(ThrusterCommand(vertical=0.99)) == GOLDEN["primary_cmd_req"]
    assert PRO4.encode_aux_request() == GOLDEN["full_csr_read_req"]


def test_pro4_command_scaling() -> None:
    raw = PRO4.encode_command(
        ThrusterCommand(port=-1.0, starboard=0.504, vertical=0.0, lights=0.25, camera_tilt_deg=-30.4)
    )
    cmd = pro4.PrimaryCommand.from_packet(pro4.Pro4Packet.decode(raw))
    assert cmd == pro4.PrimaryCommand(port_pct=-100, starboard_pct=50, lights_pct=25, camera_tilt_deg=-30)


@pytest.mark.parametrize("spec", [PRO4, PRO3], ids=lambda s: s.name)
@pytest.mark.parametrize(
    "cmd",
    [
        ThrusterCommand(port=1.01),
        ThrusterCommand(vertical=-2.0),
        ThrusterCommand(lights=-0.1),
        ThrusterCommand(starboard=math.nan),
        ThrusterCommand(lights=math.inf),
    ],
)
def test_out_of_range_commands_are_refused(spec: ProtocolSpec, cmd: ThrusterCommand) -> None:
    with pytest.raises(EncodeError):
        spec.encode_command(cmd)
    if all(math.isfinite(v) for v in (cmd.port, cmd.starboard, cmd.vertical, cmd.lights)):
        spec.encode_command(cmd.clamped())


def test_pro4_replies_to_telemetry() -> None:
    nav = PRO4.reply_to_telemetry(_parse_one(PRO4.make_reply_parser, GOLDEN["primary_cmd_resp"]))
    assert nav is not None
    assert (nav.heading_deg, nav.pitch_deg, nav.roll_deg, nav.water_temp_c) == (49.3, 3.7, -3.0, 11.1)
    assert nav.tether_voltage_v is None and nav.depth_m == 0.0 and nav.humidity_pct == 48.0
    full = PRO4.reply_to_telemetry(_parse_one(PRO4.make_reply_parser, GOLDEN["full_csr_resp"]))
    assert full is not None
    assert (full.heading_deg, full.water_temp_c, full.tether_voltage_v, full.humidity_pct) == (
        49.4,
        11.1,
        75.52,
        49.0,
    )
    assert full.power_available_pct == 100.0
    # frames without telemetry
    assert PRO4.reply_to_telemetry(pro4.Pro4Packet.decode(GOLDEN["autodetect_resp"])) is None
    assert PRO4.reply_to_telemetry(pro4.Pro4Packet.decode(GOLDEN["primary_cmd_req"])) is None
    assert PRO4.reply_to_telemetry(pro4.Pro4Packet(True, 1, pro4.FLAG_PRIMARY, 0, b"\x01")) is None
    assert PRO4.reply_to_telemetry(pro3.Pro3Reply()) is None
    assert PRO4.reply_to_telemetry("nonsense") is None


def test_water_density_is_a_spec_setting() -> None:
    sea = dataclasses.replace(PRO4, water_density=1025.0)
    frame = pro4.FullNavHealth(depth_mbar=2000).to_packet()
    fresh_t, sea_t = PRO4.reply_to_telemetry(frame), sea.reply_to_telemetry(frame)
    assert fresh_t is not None and sea_t is not None
    assert fresh_t.depth_m == pytest.approx(2000 * 100 / (1000 * 9.80665))
    assert sea_t.depth_m == pytest.approx(2000 * 100 / (1025 * 9.80665))
    sea3 = dataclasses.replace(PRO3, water_density=1025.0)
    t3 = sea3.reply_to_telemetry(pro3.Pro3Reply(0, 313))
    assert t3 is not None and t3.depth_m == pytest.approx(pro3.Pro3Reply(0, 313).depth_m(1025.0))


# -- PRO 4, vehicle side -----------------------------------------------------------------------------------
BENCH = Telemetry(
    heading_deg=49.3,
    pitch_deg=3.7,
    roll_deg=-3.0,
    depth_m=0.0,
    pressure_mbar=0.0,
    water_temp_c=11.1,
    tether_voltage_v=75.52,
    humidity_pct=48.0,
    power_available_pct=100.0,
)


def test_pro4_vehicle_answers_the_primary_command() -> None:
    frame = _parse_one(PRO4.make_command_parser, GOLDEN["primary_cmd_req"])
    assert PRO4.decode_command(frame) == ThrusterCommand(vertical=0.99)
    command, reply = PRO4.handle_request(frame, BENCH)
    assert command == ThrusterCommand(vertical=0.99)
    nav = pro4.FullNavHealth.from_packet(pro4.Pro4Packet.decode(reply))
    golden = pro4.FullNavHealth.from_packet(pro4.Pro4Packet.decode(GOLDEN["primary_cmd_resp"]))
    # the simulator has no accelerometer or magnetometer: the rest equals the golden reply
    assert nav == dataclasses.replace(
        golden,
        accel_yaw=0,
        accel_surge=0,
        accel_sway=0,
        accel_heave=0,
        raw_mag_x=0,
        raw_mag_y=0,
        raw_mag_z=0,
    )
    assert PRO4.encode_reply(BENCH) == reply


def test_pro4_vehicle_answers_the_full_csr_read() -> None:
    frame = _parse_one(PRO4.make_command_parser, GOLDEN["full_csr_read_req"])
    with pytest.raises(DecodeError):
        PRO4.decode_command(frame)
    last = ThrusterCommand(port=0.5, starboard=-0.25, vertical=0.1, lights=1.0, camera_tilt_deg=10)
    command, reply = PRO4.handle_request(frame, BENCH, last_cmd=last)
    assert command is None
    snap = pro4.CsrSnapshot.from_packet(pro4.Pro4Packet.decode(reply))
    assert (snap.port_pct, snap.starboard_pct, snap.vertical_pct, snap.lights_pct, snap.camera_tilt_deg) == (
        50,
        -25,
        10,
        100,
        10,
    )
    assert (snap.tether_voltage_v, snap.water_temp_c, snap.heading_deg, snap.humidity_pct) == (
        75.52,
        11.1,
        49.3,
        48,
    )
    assert snap.firmware_version == (2, 6, 6)  # configuration registers from the example image
    assert PRO4.encode_aux_reply(BENCH, last) == reply
    t = PRO4.reply_to_telemetry(_parse_one(PRO4.make_reply_parser, reply))
    assert t is not None and t.tether_voltage_v == 75.52


def test_pro4_vehicle_answers_the_engine_room_write() -> None:
    frame = _parse_one(PRO4.make_command_parser, GOLDEN["engine_room_req"])
    command, reply = PRO4.handle_request(frame, BENCH)
    assert command == ThrusterCommand(vertical=0.99)
    assert pro4.CsrSnapshot.from_packet(pro4.Pro4Packet.decode(reply)).vertical_pct == 99


def test_pro4_vehicle_answers_autodetect_as_the_golden() -> None:
    frame = _parse_one(PRO4.make_command_parser, GOLDEN["autodetect_req"])
    t = Telemetry(heading_deg=49.4, pitch_deg=3.7, roll_deg=-3.0, pressure_mbar=0.0)
    assert PRO4.handle_request(frame, t) == (None, GOLDEN["autodetect_resp"])


def test_pro4_vehicle_ignores_what_it_does_not_serve() -> None:
    for name in ("config_read_req", "manip_open"):
        frame = _parse_one(PRO4.make_command_parser, GOLDEN[name])
        assert PRO4.handle_request(frame, BENCH) == (None, b"")
    assert PRO4.handle_request(pro4.Pro4Packet.decode(GOLDEN["primary_cmd_resp"]), BENCH) == (None, b"")
    bad = pro4.Pro4Packet(False, 1, pro4.FLAG_PRIMARY, 0, bytes.fromhex("FF 7F") + bytes(13))  # port 32767 %
    assert PRO4.handle_request(bad, BENCH) == (None, b"")
    assert PRO4.handle_request(pro3.Pro3Command(), BENCH) == (None, b"")
    command, reply = PRO4.handle_request(
        pro4.Pro4Packet.decode(GOLDEN["primary_cmd_req"]), Telemetry(heading_deg=math.nan)
    )
    assert command == ThrusterCommand(vertical=0.99) and reply == b""


# -- PRO 3 -------------------------------------------------------------------------------------------------
def test_pro3_both_sides() -> None:
    cmd = ThrusterCommand(port=-0.5, starboard=0.5, vertical=1.0, lights=0.5)
    raw = PRO3.encode_command(cmd)
    assert raw == pro3.Pro3Command(port=-110, starboard=110, vertical=220, lights=100).encode()
    frame = _parse_one(PRO3.make_command_parser, raw)
    assert PRO3.decode_command(frame) == cmd
    t = Telemetry(heading_deg=270.0, depth_m=pro3.Pro3Reply(0, 313).depth_m())
    command, reply = PRO3.handle_request(frame, t)
    assert command == cmd
    assert reply == pro3.Pro3Reply(0, 313).encode() == PRO3.encode_reply(t) == PRO3.encode_aux_reply(t, None)
    back = PRO3.reply_to_telemetry(_parse_one(PRO3.make_reply_parser, reply))
    assert back is not None and back.heading_deg == 270.0 and back.depth_m == pytest.approx(t.depth_m)
    assert PRO3.encode_aux_request() is None
    assert PRO3.encode_command(STOP) == bytes.fromhex("23 31 00 00 00 00 00 10")  # port 0 is "not positive"
    assert PRO3.reply_to_telemetry(pro3.Pro3Command()) is None
    assert PRO3.handle_request(pro3.Pro3Reply(), t) == (None, b"")
    with pytest.raises(DecodeError):
        PRO3.decode_command(pro3.Pro3Reply())


def test_pro3_reply_from_pressure_when_no_depth() -> None:
    t = Telemetry(heading_deg=0.0, pressure_mbar=pro3.Pro3Reply(0, 500).pressure_mbar)
    assert pro3.Pro3Reply.decode(PRO3.encode_reply(t)).depth_raw == 500


# -- hypothesis: through both ends of each protocol -------------------------------------------------------
def _grid(n: int, lo: int = -1) -> st.SearchStrategy[float]:
    return st.integers(lo * n, n).map(lambda k: k / n)


@given(_grid(100), _grid(100), _grid(100), _grid(100, 0), st.integers(-90, 90))
def test_pro4_command_round_trip(port: float, stbd: float, vert: float, lights: float, tilt: int) -> None:
    cmd = ThrusterCommand(port, stbd, vert, lights, float(tilt))
    frame = _parse_one(PRO4.make_command_parser, PRO4.encode_command(cmd))
    assert PRO4.decode_command(frame) == cmd
    assert PRO4.handle_request(frame, Telemetry())[0] == cmd


@given(_grid(220), _grid(220), _grid(220), _grid(200, 0))
def test_pro3_command_round_trip(port: float, stbd: float, vert: float, lights: float) -> None:
    cmd = ThrusterCommand(port, stbd, vert, lights)
    frame = _parse_one(PRO3.make_command_parser, PRO3.encode_command(cmd))
    assert PRO3.decode_command(frame) == cmd
    assert PRO3.handle_request(frame, Telemetry())[0] == cmd


def _circular(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


telemetry = st.builds(
    Telemetry,
    heading_deg=st.floats(0, 360, exclude_max=True),
    pitch_deg=st.floats(-90, 90),
    roll_deg=st.floats(-180, 180),
    depth_m=st.floats(0, 50),
    water_temp_c=st.floats(-2, 35),
    humidity_pct=st.floats(0, 100),
    power_available_pct=st.floats(0, 100),
    tether_voltage_v=st.floats(0, 100),
)


@given(telemetry)
def test_pro4_telemetry_round_trip(t: Telemetry) -> None:
    for reply, has_tether in ((PRO4.encode_reply(t), False), (PRO4.encode_aux_reply(t, None), True)):
        back = PRO4.reply_to_telemetry(_parse_one(PRO4.make_reply_parser, reply))
        assert back is not None
        assert back.heading_deg is not None and t.heading_deg is not None
        assert _circular(back.heading_deg, t.heading_deg) <= 0.05 + 1e-9
        assert back.pitch_deg == pytest.approx(t.pitch_deg, abs=0.05 + 1e-9)
        assert back.depth_m == pytest.approx(t.depth_m, abs=0.006)
        assert back.water_temp_c == pytest.approx(t.water_temp_c, abs=0.005 + 1e-9)
        assert (back.tether_voltage_v is not None) == has_tether


@given(telemetry)
def test_pro3_telemetry_round_trip(t: Telemetry) -> None:
    back = PRO3.reply_to_telemetry(_parse_one(PRO3.make_reply_parser, PRO3.encode_reply(t)))
    assert back is not None and back.heading_deg is not None and t.heading_deg is not None
    assert _circular(back.heading_deg, t.heading_deg) <= 0.5 + 1e-9
    one_count_m = pro3.Pro3Reply(0, 0).depth_m() / 1017  # ≈ 5 cm
    assert back.depth_m == pytest.approx(t.depth_m, abs=one_count_m / 2 + 1e-9)
    assert back.pitch_deg is None and back.tether_voltage_v is None
