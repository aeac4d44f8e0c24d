"""Controller protocol: frame layout, CRC, stuffing, the resynchronizing parser, payloads.

The wire layout is pinned by an independent encoder written here (bitwise CRC,
explicit stuffing) and by literal frames that also appear in
``docs/controller-protocol.md``.
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.capture import protocol as p
from pipeline.capture.protocol import (
    ALL_LEDS,
    CRC_LEN,
    HEADER_LEN,
    MAX_PAYLOAD,
    SOF,
    Command,
    DeviceInfo,
    DeviceStatus,
    ErrorCode,
    FaultFlag,
    FaultKind,
    FaultReport,
    Frame,
    FrameErrorKind,
    FrameParser,
    Nak,
    PayloadError,
    ReplyCode,
    TriggerInfo,
)

FUZZ = settings(
    max_examples=200,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE, written out bit by bit (independent of the module)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def reference_frame(seq: int, code: int, payload: bytes, version: int = 1) -> bytes:
    body = bytes([version, seq, code]) + struct.pack("<H", len(payload)) + payload
    body += struct.pack("<H", crc_bitwise(body))
    out = bytearray([0x7E])
    for b in body:
        if b in (0x7E, 0x7D):
            out += bytes([0x7D, b ^ 0x20])
        else:
            out.append(b)
    return bytes(out)


# ------------------------------------------------------------------------------------------
# CRC and encoding


def test_crc_check_value():
    assert p.crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc_bitwise(b"123456789") == 0x29B1


@given(st.binary(max_size=300))
@settings(max_examples=100, deadline=None, database=None)
def test_crc_matches_bitwise_reference(data):
    assert p.crc16_ccitt_false(data) == crc_bitwise(data)


@pytest.mark.parametrize(
    ("seq", "code", "payload", "wire"),
    [
        (0x00, Command.IDENTIFY, b"", "7e 01 00 01 00 00 6d 8c"),
        (0x12, Command.LIGHT_ON, bytes([17, 0]), "7e 01 12 02 02 00 11 00 c2 41"),
        (
            0x7E,
            Command.SET_EXPOSURE,
            struct.pack("<II", 0xFFFF, 82000),
            "7e 01 7d 5e 04 08 00 ff ff 00 00 50 40 01 00 dc 88",
        ),
    ],
)
def test_golden_frames(seq, code, payload, wire):
    expected = bytes.fromhex(wire)
    assert p.encode_frame(seq, code, payload) == expected
    assert reference_frame(seq, code, payload) == expected
    assert FrameParser().feed(expected) == [Frame(seq, code, payload)]


def test_golden_replies():
    assert p.encode_ack(0x12, Command.LIGHT_ON) == bytes.fromhex("7e 01 12 80 01 00 02 23 c1")
    nak = p.encode_nak(0x12, Command.LIGHT_ON, ErrorCode.LAMP_FAILED, 17)
    assert nak == bytes.fromhex("7e 01 12 81 04 00 02 05 11 00 a0 62")
    (frame,) = FrameParser().feed(nak)
    assert frame.code == ReplyCode.NAK
    assert p.decode_nak(frame.payload) == Nak(Command.LIGHT_ON, ErrorCode.LAMP_FAILED, 17)


def test_stuffing_keeps_sof_out_of_the_frame():
    payload = bytes([0x7E, 0x7D, 0x7E, 0x5E, 0x5D, 0x00]) * 10
    wire = p.encode_frame(0x7D, 0x7E, payload)
    assert wire[0] == SOF
    assert SOF not in wire[1:]
    assert FrameParser().feed(wire) == [Frame(0x7D, 0x7E, payload)]
    assert Frame(0x7D, 0x7E, payload).encode() == wire


@pytest.mark.parametrize(
    "kwargs",
    [
        {"seq": 256, "code": 1},
        {"seq": -1, "code": 1},
        {"seq": 0, "code": 300},
        {"seq": 0, "code": 1, "payload": bytes(MAX_PAYLOAD + 1)},
        {"seq": 0, "code": 1, "version": 256},
    ],
)
def test_encode_frame_rejects_out_of_range(kwargs):
    with pytest.raises(ValueError):
        p.encode_frame(**kwargs)


# ------------------------------------------------------------------------------------------
# Parser


def test_parser_byte_by_byte():
    frames = [Frame(i, Command.STATUS, bytes(range(i))) for i in range(20)]
    wire = b"".join(f.encode() for f in frames)
    parser = FrameParser()
    out = []
    for i in range(len(wire)):
        out += parser.feed(wire[i : i + 1])
    assert out == frames
    assert parser.frames_ok == 20
    assert parser.garbage_bytes == 0
    assert not parser.error_counts


def test_parser_skips_garbage_and_counts_it():
    frame = Frame(5, Command.TRIGGER, b"\x01\x00\x00\x00")
    parser = FrameParser()
    assert parser.feed(b"\x00\x01hello" + frame.encode() + b"trailing") == [frame]
    assert parser.garbage_bytes == 7 + 8


def test_parser_truncated_frame_then_good_frame():
    good = Frame(9, Command.LIGHT_ON, b"\x03\x00")
    wire = good.encode()
    parser = FrameParser()
    assert parser.feed(wire[:6] + wire) == [good]
    (err,) = parser.take_errors()
    assert err.kind is FrameErrorKind.TRUNCATED
    assert err.seq == 9
    assert parser.take_errors() == []


def test_parser_bad_crc_reports_header_then_recovers():
    good = Frame(0x33, Command.STATUS)
    bad = bytearray(good.encode())
    bad[-1] ^= 0x01
    parser = FrameParser()
    assert parser.feed(bytes(bad) + good.encode()) == [good]
    (err,) = parser.take_errors()
    assert (err.kind, err.seq, err.code, err.length) == (
        FrameErrorKind.BAD_CRC,
        0x33,
        Command.STATUS,
        0,
    )


def test_parser_drops_oversize_at_once_and_stays_bounded():
    parser = FrameParser(max_payload=16)
    header = bytes([SOF, 1, 7, Command.STATUS]) + struct.pack("<H", 17)
    assert parser.feed(header) == []
    assert parser.buffered == 0  # dropped on the header, no waiting for 17 bytes
    (err,) = parser.take_errors()
    assert err.kind is FrameErrorKind.OVERSIZE
    good = Frame(8, Command.STATUS, bytes(16))
    assert parser.feed(bytes(100) + good.encode()) == [good]


def test_parser_rejects_other_versions():
    parser = FrameParser()
    other = p.encode_frame(1, Command.IDENTIFY, version=2)
    good = Frame(2, Command.IDENTIFY)
    assert parser.feed(other + good.encode()) == [good]
    assert parser.take_errors()[0].kind is FrameErrorKind.BAD_VERSION


def test_parser_rejects_bad_escape():
    parser = FrameParser()
    good = Frame(3, Command.FAULTS)
    assert parser.feed(bytes([SOF, 1, 0x7D, 0x00]) + good.encode()) == [good]
    assert parser.take_errors()[0].kind is FrameErrorKind.BAD_ESCAPE


def test_repeated_sof_is_idle_fill():
    parser = FrameParser()
    good = Frame(4, Command.FAULTS)
    assert parser.feed(bytes([SOF] * 5) + good.encode() + bytes([SOF] * 3)) == [good]
    assert parser.take_errors() == []


def test_error_records_are_bounded():
    parser = FrameParser(max_errors=4)
    parser.feed(bytes([SOF, 2, 0, 0, 0, 0]) * 50)
    assert len(parser.take_errors()) == 4
    assert parser.error_counts[FrameErrorKind.BAD_VERSION] == 50


def test_reset_forgets_partial_frame():
    parser = FrameParser()
    wire = Frame(1, Command.STATUS).encode()
    parser.feed(wire[:4])
    assert parser.buffered == 3
    parser.reset()
    assert parser.feed(wire[4:]) == []
    assert parser.feed(wire) == [Frame(1, Command.STATUS)]


# ------------------------------------------------------------------------------------------
# Fuzz

frames_st = st.builds(
    Frame,
    seq=st.integers(0, 255),
    code=st.integers(0, 255),
    payload=st.binary(max_size=64)
    | st.lists(st.sampled_from([0x7E, 0x7D, 0x5E, 0x5D, 0x00]), max_size=32).map(bytes),
)
garbage_st = st.binary(max_size=64) | st.lists(
    st.sampled_from([0x7E, 0x7D, 0x01, 0xFF, 0x00]), max_size=16
).map(bytes)


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    out, start = [], 0
    for point in [*points, len(data)]:
        out.append(data[start:point])
        start = point
    return out


def _is_subsequence(needle: list, haystack: list) -> bool:
    it = iter(haystack)
    return all(any(x == y for y in it) for x in needle)


@FUZZ
@given(st.binary(max_size=4096), st.lists(st.integers(0, 4096), max_size=20))
def test_fuzz_random_bytes_never_raise(data, cuts):
    parser = FrameParser(max_payload=256)
    limit = HEADER_LEN + 256 + CRC_LEN
    for chunk in _chunks(data, cuts):
        for frame in parser.feed(chunk):
            assert len(frame.payload) <= 256
            assert frame.version == p.VERSION
        assert parser.buffered <= limit
    parser.take_errors()


@FUZZ
@given(
    st.lists(st.tuples(garbage_st, frames_st), max_size=12),
    garbage_st,
    st.lists(st.integers(0, 10_000), max_size=30),
)
def test_fuzz_frames_after_garbage_are_all_recovered(pairs, tail, cuts):
    wire = b"".join(g + f.encode() for g, f in pairs) + tail
    expected = [f for _, f in pairs]
    parser = FrameParser()
    got = []
    for chunk in _chunks(wire, cuts):
        got += parser.feed(chunk)
    # Every real frame comes out, in order; garbage may (rarely) pass as a frame too.
    assert _is_subsequence(expected, got)
    assert len(got) - len(expected) <= len(pairs) + 1
    # Chunking does not matter.
    assert FrameParser().feed(wire) == got


@FUZZ
@given(st.lists(frames_st, min_size=1, max_size=8), st.data())
def test_fuzz_damaged_frames_do_not_hide_the_next(frames, data):
    """Flip, drop or insert one byte in each frame but the last: the last still parses."""
    wire = b""
    for frame in frames[:-1]:
        raw = bytearray(frame.encode())
        pos = data.draw(st.integers(0, len(raw) - 1))
        action = data.draw(st.sampled_from(["flip", "drop", "insert"]))
        if action == "flip":
            raw[pos] ^= 1 << data.draw(st.integers(0, 7))
        elif action == "drop":
            del raw[pos]
        else:
            raw.insert(pos, data.draw(st.integers(0, 255)))
        wire += bytes(raw)
    wire += frames[-1].encode()
    got = FrameParser().feed(wire)
    assert got and got[-1] == frames[-1]


@FUZZ
@given(frames_st, st.integers(1, 300))
def test_fuzz_oversize_frames_are_dropped(frame, max_payload):
    parser = FrameParser(max_payload=max_payload)
    got = parser.feed(frame.encode() + Frame(1, 2).encode())
    if len(frame.payload) > max_payload:
        assert got == [Frame(1, 2)]
        assert parser.error_counts[FrameErrorKind.OVERSIZE] == 1
    else:
        assert got == [frame, Frame(1, 2)]


# ------------------------------------------------------------------------------------------
# Payloads


@pytest.mark.parametrize(
    ("command", "values", "size"),
    [
        (Command.IDENTIFY, (), 0),
        (Command.LIGHT_ON, (149,), 2),
        (Command.LIGHT_OFF, (ALL_LEDS,), 2),
        (Command.SET_EXPOSURE, (0xFFFF, 82_000), 8),
        (Command.TRIGGER, (0b101,), 4),
        (Command.STATUS, (), 0),
        (Command.FAULTS, (), 0),
    ],
)
def test_request_round_trip(command, values, size):
    payload = p.pack_request(command, *values)
    assert len(payload) == size
    assert p.unpack_request(command, payload) == values


def test_request_errors():
    with pytest.raises(PayloadError) as info:
        p.unpack_request(Command.LIGHT_ON, b"\x01")
    assert info.value.error is ErrorCode.BAD_LENGTH
    with pytest.raises(ValueError):
        p.pack_request(Command.LIGHT_ON, 70_000)
    with pytest.raises(ValueError):
        p.pack_request(Command.TRIGGER)


def test_reply_codecs_round_trip():
    info = DeviceInfo("DOME-7", (2, 1, 9), 150, 16)
    assert DeviceInfo.from_bytes(info.to_bytes()) == info
    assert info.firmware_version == "2.1.9"
    trig = TriggerInfo(2**32 - 1, 2**63 + 5)
    assert TriggerInfo.from_bytes(trig.to_bytes()) == trig
    status = DeviceStatus(123456789, FaultFlag.LAMP_FAILED | FaultFlag.BUSY, 70_000, (3, 1, 2))
    back = DeviceStatus.from_bytes(status.to_bytes())
    assert back == DeviceStatus(123456789, status.fault_flags, 0xFFFF, (1, 2, 3))
    reports = (FaultReport(FaultKind.LAMP_FAILED, 17, 5), FaultReport(FaultKind.CAMERA_FAILED, 3))
    assert p.decode_faults(p.encode_faults(reports)) == reports
    assert p.decode_faults(p.encode_faults(())) == ()
    assert reports[0].text == "lamp failed: LED 17"
    assert reports[1].text == "camera failed: camera 3"
    assert FaultReport(9, 1).text == "fault 0x09: unit 1"


@pytest.mark.parametrize(
    ("decode", "data"),
    [
        (DeviceInfo.from_bytes, b"\x01\x00"),
        (DeviceInfo.from_bytes, DeviceInfo("ABC", (1, 0, 0), 1, 1).to_bytes() + b"x"),
        (DeviceInfo.from_bytes, DeviceInfo("ABC", (1, 0, 0), 1, 1).to_bytes()[:-1] + b"\xff"),
        (TriggerInfo.from_bytes, bytes(11)),
        (DeviceStatus.from_bytes, bytes(13)),
        (DeviceStatus.from_bytes, DeviceStatus(1, FaultFlag.NONE, 0, (1,)).to_bytes()[:-1]),
        (p.decode_faults, b"\x01"),
        (p.decode_faults, b"\x01\x00" + bytes(6)),
        (p.decode_ack, b""),
        (p.decode_nak, b"\x01\x02\x03"),
    ],
)
def test_malformed_replies_raise_payload_error(decode, data):
    with pytest.raises(PayloadError):
        decode(data)


def test_ack_and_nak_payloads():
    (frame,) = FrameParser().feed(p.encode_ack(3, Command.TRIGGER, b"\x09"))
    assert p.decode_ack(frame.payload) == (Command.TRIGGER, b"\x09")
    nak = Nak(Command.TRIGGER, ErrorCode.BUSY, 12)
    assert nak.text == "busy"
    assert Nak(1, 0x99).text == "error 0x99"


def test_error_texts():
    assert ErrorCode.BAD_CRC.text == "bad CRC"
    assert ErrorCode.LAMP_FAILED.text == "lamp failed"
    assert ErrorCode.BUSY.retryable and ErrorCode.BAD_CRC.retryable
    assert not ErrorCode.LAMP_FAILED.retryable


def test_camera_masks_and_descriptions():
    assert p.cameras_to_mask([0, 3, 3, 31]) == 0x80000009
    assert p.mask_to_cameras(0x80000009) == (0, 3, 31)
    assert p.describe_cameras(0xFFFF) == "0-15"
    assert p.describe_cameras(0b11100101) == "0,2,5-7"
    assert p.describe_cameras(0) == "none"
    for bad in ([], [32], [-1], [1.0], [True]):
        with pytest.raises(ValueError):
            p.cameras_to_mask(bad)


@pytest.mark.parametrize(
    ("command", "values", "text"),
    [
        (Command.IDENTIFY, (), "IDENTIFY"),
        (Command.LIGHT_ON, (17,), "LIGHT_ON 17"),
        (Command.LIGHT_OFF, (ALL_LEDS,), "LIGHT_OFF all"),
        (Command.LIGHT_OFF, (4,), "LIGHT_OFF 4"),
        (Command.SET_EXPOSURE, (0xFFFF, 82000), "SET_EXPOSURE cameras 0-15 82000 us"),
        (Command.TRIGGER, (0b1001,), "TRIGGER cameras 0,3"),
        (Command.STATUS, (), "STATUS"),
    ],
)
def test_describe_request(command, values, text):
    assert p.describe_request(command, values) == text


def test_largest_replies_fit_one_frame():
    faults = [FaultReport(FaultKind.LAMP_FAILED, i) for i in range(p.MAX_FAULTS_PER_REPLY)]
    frame = p.encode_ack(0, Command.FAULTS, p.encode_faults(faults))
    (back,) = FrameParser().feed(frame)
    assert p.decode_faults(p.decode_ack(back.payload)[1]) == tuple(faults)
    with pytest.raises(ValueError):
        p.encode_faults([*faults, faults[0]])
    status = DeviceStatus(0, FaultFlag.NONE, 0, tuple(range(p.MAX_LIGHTS_IN_STATUS)))
    p.encode_ack(0, Command.STATUS, status.to_bytes())
    info = DeviceInfo("X" * 64, (1, 0, 0), 150, 16)
    assert DeviceInfo.from_bytes(info.to_bytes()) == info
    with pytest.raises(ValueError):
        DeviceInfo("X" * 65, (1, 0, 0), 150, 16).to_bytes()
