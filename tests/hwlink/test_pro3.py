"""PRO 3 codec: the 8-byte command, the 7-byte reply, the heading correction and depth calibration."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hwlink.errors import DecodeError, EncodeError
from hwlink.framing import ParserStats
from hwlink.pro3 import (
    BAUDRATE,
    BIT_PORT_DIRECTION,
    BIT_STARBOARD_DIRECTION,
    BIT_VERTICAL_DIRECTION,
    PSI_TO_PA,
    Pro3Command,
    Pro3Parser,
    Pro3Reply,
)


def test_constants() -> None:
    assert BAUDRATE == 9600
    assert (BIT_PORT_DIRECTION, BIT_STARBOARD_DIRECTION, BIT_VERTICAL_DIRECTION) == (
        1 << 12,
        1 << 13,
        1 << 14,
    )


# -- heading ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("orientation", "heading"),
    [
        (0, 270.0),  # h = 360 → 360 − 90
        (1, 269.0),
        (90, 180.0),
        (180, 90.0),
        (269, 1.0),  # h = 91, the last h ≥ 90
        (270, 0.0),  # h = 90 → 0
        (271, 359.0),  # h = 89 < 90 → 89 + 270
        (359, 271.0),  # h = 1
    ],
)
def test_heading_correction_table(orientation: int, heading: float) -> None:
    assert Pro3Reply(orientation, 1017).heading_deg == heading


def test_heading_over_all_raw_values() -> None:
    headings = set()
    for o in range(360):
        r = Pro3Reply(o, 500)
        h = 360 - o
        assert r.heading_deg == (h + 270 if h < 90 else h - 90) == (270 - o) % 360
        headings.add(r.heading_deg)
        # the inverse, exactly
        assert Pro3Reply.from_state(r.heading_deg, r.depth_m()) == r
        assert Pro3Reply.from_state(r.heading_deg + 0.4, r.depth_m()).orientation_raw == o
        assert Pro3Reply.from_state(r.heading_deg - 360.0, r.depth_m()).orientation_raw == o
    assert headings == {float(h) for h in range(360)}


def test_from_state_heading_wraps() -> None:
    assert Pro3Reply.from_state(270.0, 0.0).orientation_raw == 0
    assert Pro3Reply.from_state(359.7, 0.0).heading_deg == 0.0  # rounds to 360 ≡ 0
    assert Pro3Reply.from_state(-90.0, 0.0).heading_deg == 270.0
    assert Pro3Reply.from_state(725.0, 0.0).heading_deg == 5.0


# -- depth ------------------------------------------------------------------------------------------------
def test_calibration_points() -> None:
    assert Pro3Reply(0, 1017).pressure_psi == 0.0
    assert Pro3Reply(0, 313).pressure_psi == 50.0
    assert Pro3Reply(0, 665).pressure_psi == 25.0  # linear: the midpoint
    assert Pro3Reply(0, 1023).pressure_psi < 0  # above the zero point
    assert Pro3Reply(0, 0).pressure_psi == pytest.approx(1017 * 50 / 704)
    r = Pro3Reply(0, 313)
    assert r.pressure_mbar == pytest.approx(50 * 68.94757293168361)
    assert r.depth_m() == pytest.approx(50 * PSI_TO_PA / (1000 * 9.80665))  # ≈ 35.15 m
    assert r.depth_m(1025.0) == pytest.approx(50 * PSI_TO_PA / (1025 * 9.80665))
    assert r.depth_m() == pytest.approx(35.153, abs=1e-3)


def test_depth_over_all_raw_values() -> None:
    for d in range(1024):
        r = Pro3Reply(123, d)
        assert Pro3Reply.from_state(r.heading_deg, r.depth_m()) == r
        assert Pro3Reply.from_state(r.heading_deg, r.depth_m(1025.0), 1025.0) == r


def test_from_state_clips_depth() -> None:
    assert Pro3Reply.from_state(0.0, -10.0).depth_raw == 1023
    assert Pro3Reply.from_state(0.0, 1000.0).depth_raw == 0
    with pytest.raises(EncodeError):
        Pro3Reply.from_state(math.nan, 0.0)
    with pytest.raises(EncodeError):
        Pro3Reply.from_state(0.0, math.inf)


def test_to_telemetry() -> None:
    t = Pro3Reply(0, 313).to_telemetry()
    assert t.heading_deg == 270.0
    assert t.depth_m == pytest.approx(35.153, abs=1e-3)
    assert t.pressure_mbar == pytest.approx(3447.4, abs=0.1)
    assert t.pitch_deg is None and t.water_temp_c is None and t.tether_voltage_v is None


# -- wire format -------------------------------------------------------------------------------------------
def test_reply_bytes() -> None:
    assert Pro3Reply(0, 1017).encode() == bytes.fromhex("28 31 02 00 00 F9 03")
    assert Pro3Reply(359, 313).encode() == bytes.fromhex("28 31 02 67 01 39 01")
    assert Pro3Reply.decode(bytes.fromhex("28 31 02 67 01 39 01")) == Pro3Reply(359, 313)


def test_command_bytes() -> None:
    cmd = Pro3Command(port=100, starboard=-50, vertical=220, lights=200, tilt=True, tilt_enable=True)
    # port positive → port bit clear; starboard negative → clear; vertical positive → bit 14 set
    assert cmd.encode() == bytes.fromhex("23 31 64 32 DC C8 00 43")
    assert Pro3Command.decode(cmd.encode()) == cmd


@pytest.mark.parametrize(
    ("port", "starboard", "vertical", "high_byte"),
    [
        (10, 0, 0, 0x00),  # port positive: its bit is clear …
        (-10, 0, 0, 0x10),  # … and set when negative
        (0, 0, 0, 0x10),  # … or zero (NOT positive)
        (1, 1, 0, 0x20),  # starboard positive: its bit set
        (1, -1, 0, 0x00),
        (1, 0, 1, 0x40),  # vertical positive: its bit set
        (1, 0, -1, 0x00),
        (-220, 220, 220, 0x70),
    ],
)
def test_direction_bits(port: int, starboard: int, vertical: int, high_byte: int) -> None:
    raw = Pro3Command(port=port, starboard=starboard, vertical=vertical).encode()
    assert raw[7] == high_byte
    assert raw[2:5] == bytes((abs(port), abs(starboard), abs(vertical)))
    back = Pro3Command.decode(raw)
    assert (back.port, back.starboard, back.vertical) == (port, starboard, vertical)


def test_zero_magnitude_decodes_as_zero_whatever_the_bit() -> None:
    for high in (0x00, 0x70):
        c = Pro3Command.decode(bytes((0x23, 0x31, 0, 0, 0, 0, 0, high)))
        assert (c.port, c.starboard, c.vertical) == (0, 0, 0)


def test_control_bits() -> None:
    assert (
        Pro3Command(manipulator=True, manipulator_enable=True).encode()[6] == 0x03
    )  # as the PRO 4 manip "open"
    assert Pro3Command(manipulator_enable=True).encode()[6] == 0x02  # "close"
    assert Pro3Command(rear_camera=True).encode()[6] == 0x40
    assert Pro3Command(port=1, focus=True, focus_enable=True).encode()[7] == 0x0C
    assert Pro3Command(port=1, tilt_enable=True).encode()[7] == 0x02
    # reserved bits are ignored
    assert Pro3Command.decode(bytes.fromhex("23 31 00 00 00 00 BC 80")) == Pro3Command()


@pytest.mark.parametrize(
    ("cmd", "field"),
    [
        (Pro3Command(port=221), "port"),
        (Pro3Command(starboard=-221), "starboard"),
        (Pro3Command(vertical=300), "vertical"),
        (Pro3Command(lights=201), "lights"),
        (Pro3Command(lights=-1), "lights"),
        (Pro3Command(port=1.5), "port"),  # type: ignore[arg-type]
    ],
)
def test_command_encode_errors(cmd: Pro3Command, field: str) -> None:
    with pytest.raises(EncodeError) as info:
        cmd.encode()
    assert info.value.field == field


def test_reply_encode_errors() -> None:
    for bad in (Pro3Reply(360, 0), Pro3Reply(-1, 0), Pro3Reply(0, 1024)):
        with pytest.raises(EncodeError):
            bad.encode()


@pytest.mark.parametrize(
    ("data", "offset"),
    [
        ("28 31 02 00 00 00", 6),
        ("28 31 02 00 00 00 00 00", 7),
        ("28 32 02 00 00 00 00", 0),
        ("28 31 03 00 00 00 00", 2),
        ("28 31 02 68 01 00 00", 3),  # 360
        ("28 31 02 00 00 00 04", 5),  # 1024
    ],
)
def test_reply_decode_errors(data: str, offset: int) -> None:
    with pytest.raises(DecodeError) as info:
        Pro3Reply.decode(bytes.fromhex(data))
    assert info.value.offset == offset


@pytest.mark.parametrize(
    ("data", "offset"),
    [
        ("23 31 00 00 00 00 00", 7),
        ("23 30 00 00 00 00 00 00", 0),
        ("23 31 DD 00 00 00 00 00", 2),
        ("23 31 00 DD 00 00 00 00", 3),
        ("23 31 00 00 FF 00 00 00", 4),
        ("23 31 00 00 00 C9 00 00", 5),
    ],
)
def test_command_decode_errors(data: str, offset: int) -> None:
    with pytest.raises(DecodeError) as info:
        Pro3Command.decode(bytes.fromhex(data))
    assert info.value.offset == offset


# -- hypothesis: round trips -------------------------------------------------------------------------------
thrust = st.integers(-220, 220)
commands = st.builds(
    Pro3Command,
    port=thrust,
    starboard=thrust,
    vertical=thrust,
    lights=st.integers(0, 200),
    manipulator=st.booleans(),
    manipulator_enable=st.booleans(),
    rear_camera=st.booleans(),
    tilt=st.booleans(),
    tilt_enable=st.booleans(),
    focus=st.booleans(),
    focus_enable=st.booleans(),
)
replies = st.builds(Pro3Reply, st.integers(0, 359), st.integers(0, 1023))


@given(commands)
def test_command_round_trip(cmd: Pro3Command) -> None:
    raw = cmd.encode()
    assert len(raw) == 8
    assert Pro3Command.decode(raw) == cmd
    assert Pro3Command.decode(raw).encode() == raw


@given(replies)
def test_reply_round_trip(r: Pro3Reply) -> None:
    raw = r.encode()
    assert len(raw) == 7
    assert Pro3Reply.decode(raw) == r
    assert Pro3Reply.from_state(r.heading_deg, r.depth_m()) == r


# -- the parser --------------------------------------------------------------------------------------------
def _chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:], strict=False)]


def _consumed(frames: list[Pro3Reply | Pro3Command]) -> int:
    return sum(len(f.encode()) for f in frames)


def test_parser_basics() -> None:
    p = Pro3Parser("reply")
    r = Pro3Reply(12, 900)
    assert p.data_received(b"\x00" + r.encode()[:3]) == []
    assert p.data_received(r.encode()[3:] + r.encode()) == [r, r]
    assert p.stats == ParserStats(bytes_in=15, frames_ok=2, resyncs=1, bytes_discarded=1)


def test_out_of_range_frame_is_a_checksum_error() -> None:
    p = Pro3Parser("reply")
    good = Pro3Reply(1, 2).encode()
    for bad in ("28 31 02 68 01 00 00", "28 31 02 00 00 00 04", "28 31 07 00 00 00 00"):
        assert p.data_received(bytes.fromhex(bad) + good) == [Pro3Reply(1, 2)]
    assert p.stats.checksum_errors == 3
    assert p.stats.resyncs == 3
    assert p.stats.bytes_discarded == 3 * 7
    q = Pro3Parser("command")
    assert q.data_received(bytes.fromhex("23 31 DD 00 00 00 00 00") + Pro3Command().encode()) == [
        Pro3Command()
    ]
    assert q.stats.checksum_errors == 1


def test_parser_views() -> None:
    cmd = Pro3Command(port=5, lights=3)
    reply = Pro3Reply(5, 6)
    both = cmd.encode() + reply.encode()
    assert Pro3Parser("command").data_received(both) == [cmd]
    assert Pro3Parser("reply").data_received(both) == [reply]
    with pytest.raises(ValueError):
        Pro3Parser("any")  # type: ignore[arg-type]


def test_parser_timeout_and_reset() -> None:
    p = Pro3Parser()
    p.data_received(Pro3Reply().encode()[:4])
    p.timeout()
    assert p.stats == ParserStats(bytes_in=4, bytes_discarded=4, timeouts=1)
    p.data_received(Pro3Reply().encode()[:2])
    p.reset()
    assert p.pending == 0 and p.stats.bytes_discarded == 6 and p.stats.timeouts == 1
    assert p.data_received(Pro3Reply().encode()) == [Pro3Reply()]


@given(
    st.binary(max_size=2000),
    st.lists(st.integers(0, 5000), max_size=20),
    st.sampled_from(["reply", "command"]),
)
def test_garbage_never_raises_and_counters_add_up(data: bytes, cuts: list[int], accept: str) -> None:
    p = Pro3Parser(accept)  # type: ignore[arg-type]
    frames: list[Pro3Reply | Pro3Command] = []
    for chunk in _chunked(data, cuts):
        frames += p.data_received(chunk)
        assert p.pending < 8
    assert p.stats.frames_ok == len(frames)
    assert p.stats.bytes_in == len(data) == _consumed(frames) + p.stats.bytes_discarded + p.pending


# Garbage that can neither forge a header nor complete a truncated frame into an in-range one: every
# byte is above 220 (so it is out of range in any reply high byte, type byte, command magnitude or
# lights slot) and no header byte.
garbage = st.lists(st.integers(221, 255), max_size=20).map(bytes)
some_garbage = st.lists(st.integers(221, 255), min_size=1, max_size=20).map(bytes)


@st.composite
def reply_streams(draw: st.DrawFn) -> tuple[bytes, list[Pro3Reply]]:
    parts: list[bytes] = []
    intact: list[Pro3Reply] = []
    for _ in range(draw(st.integers(1, 10))):
        r = draw(replies)
        parts.append(draw(garbage))
        if draw(st.booleans()):  # a truncated reply: any prefix of it is caught by the range checks
            parts.append(draw(replies).encode()[: draw(st.integers(1, 6))])
            parts.append(draw(garbage))
        parts.append(r.encode())
        intact.append(r)
    return b"".join(parts), intact


@st.composite
def command_streams(draw: st.DrawFn) -> tuple[bytes, list[Pro3Command]]:
    parts: list[bytes] = []
    intact: list[Pro3Command] = []
    for _ in range(draw(st.integers(1, 10))):
        c = draw(commands)
        parts.append(draw(garbage))
        if draw(st.booleans()):
            # Truncated to at most 5 bytes and followed by at least one garbage byte. Without a checksum
            # nothing else can be caught: the header bytes 0x23, 0x31 (35, 49) are valid magnitudes, so
            # a truncated command directly followed by the next one reads as an in-range command, and
            # one cut after its lights byte is completed by anything, as the control bits have no
            # invalid values.
            parts.append(draw(commands).encode()[: draw(st.integers(1, 5))])
            parts.append(draw(some_garbage))
        parts.append(c.encode())
        intact.append(c)
    return b"".join(parts), intact


@settings(max_examples=200)
@given(reply_streams(), st.lists(st.integers(0, 5000), max_size=30))
def test_intact_replies_survive(stream_intact: tuple[bytes, list[Pro3Reply]], cuts: list[int]) -> None:
    stream, intact = stream_intact
    p = Pro3Parser("reply")
    frames: list[Pro3Reply | Pro3Command] = []
    for chunk in _chunked(stream, cuts):
        frames += p.data_received(chunk)
    assert frames == intact
    assert p.stats.frames_ok == len(intact)
    assert p.stats.bytes_in == _consumed(frames) + p.stats.bytes_discarded + p.pending


@settings(max_examples=200)
@given(command_streams(), st.lists(st.integers(0, 5000), max_size=30))
def test_intact_commands_survive(stream_intact: tuple[bytes, list[Pro3Command]], cuts: list[int]) -> None:
    stream, intact = stream_intact
    p = Pro3Parser("command")
    frames: list[Pro3Reply | Pro3Command] = []
    for chunk in _chunked(stream, cuts):
        frames += p.data_received(chunk)
    assert frames == intact
    assert p.stats.bytes_in == _consumed(frames) + p.stats.bytes_discarded + p.pending
