"""Xbus frame codec, MTData2 / legacy MTData decoders and message tables, against the byte
vectors of ``shared/reference/xsens_xbus.md`` §5.5 (Xsens mtidocs examples and manuals)."""

from __future__ import annotations

import struct

import pytest

from tpc_hw.drivers.xsens.codec import XbusParser, build_frame, parse_frame
from tpc_hw.drivers.xsens.legacy import decode_mtdata, mtdata_length
from tpc_hw.drivers.xsens.messages import MID, ack_of, describe_error
from tpc_hw.drivers.xsens.mtdata2 import (
    decode_mtdata2,
    decode_output_config,
    default_output_config,
    encode_output_config,
    encode_packet,
)
from tpc_hw.errors import ProtocolError

MTDATA2_EXAMPLE = bytes.fromhex(
    "FA FF 36 31 10 20 02 DF C5 10 60 04 00 45 9D A0 40 20 0C BE DC 9A FA 3F 54 9F 37 41 1C BB"
    " 70 80 20 0C BB AA 5C 80 3B 8C 55 01 BB 81 33 00 E0 20 04 00 00 00 81 45"
)
SET_OUTPUT_EXAMPLE = bytes.fromhex(
    "FA FF C0 28 10 20 FF FF 10 60 FF FF 20 10 00 64 40 20 01 90 80 20 01 90 C0 20 00 64 E0 20"
    " FF FF 50 42 00 64 50 22 00 64 D0 12 00 64 73"
)


@pytest.mark.parametrize(
    "mid, data, frame",
    [
        (MID.GoToConfig, b"", "FAFF3000D1"),
        (MID.GoToConfigAck, b"", "FAFF3100D0"),
        (MID.GoToMeasurement, b"", "FAFF1000F1"),
        (MID.SetBaudrate, b"\x80", "FAFF180180 68"),
        (MID.SetBaudrateAck, b"", "FAFF1900E8"),
        (MID.SetFilterProfile, b"\x00\x02", "FAFF6402000299"),
        (MID.SetFilterProfileAck, b"", "FAFF65009C"),
        (MID.ReqDID, b"", "FAFF000001"),
        (MID.Reset, b"", "FAFF4000C1"),
        (MID.WakeUp, b"", "FAFF3E00C3"),
        (MID.WakeUpAck, b"", "FAFF3F00C2"),
        (MID.Error, b"\x04", "FAFF420104BA"),
    ],
)
def test_frames_match_the_reference_vectors(mid: int, data: bytes, frame: str) -> None:
    want = bytes.fromhex(frame.replace(" ", ""))
    assert build_frame(mid, data) == want
    msg = parse_frame(want)
    assert (msg.mid, msg.data, msg.bid) == (mid, data, 0xFF)


def test_set_output_configuration_example_and_its_ack() -> None:
    msg = parse_frame(SET_OUTPUT_EXAMPLE)
    entries = decode_output_config(msg.data)
    assert entries[0] == (0x1020, 0xFFFF) and entries[2] == (0x2010, 100) and len(entries) == 10
    rebuilt = build_frame(MID.SetOutputConfiguration, encode_output_config(entries))
    assert rebuilt == SET_OUTPUT_EXAMPLE
    ack = build_frame(ack_of(MID.SetOutputConfiguration), msg.data)
    assert ack[2] == 0xC1 and ack[-1] == 0x72


def test_default_output_configuration_bytes() -> None:
    three = default_output_config(100)[:2] + ((0x2010, 100),)
    want = bytes.fromhex("FAFFC00C1020FFFF1060FFFF2010006405")
    assert build_frame(MID.SetOutputConfiguration, encode_output_config(three)) == want
    assert encode_output_config(()) == b"\x00\x00\x00\x00"  # (XDI_None, 0)


def test_mtdata2_example_decodes_to_the_documented_values() -> None:
    d = decode_mtdata2(parse_frame(MTDATA2_EXAMPLE).data)
    assert d.packet_counter == 57285 and d.sample_time_fine == 4562336
    assert d.acceleration == pytest.approx((-0.431, 0.831, 9.796), abs=1e-3)
    assert d.rate_of_turn == pytest.approx((-0.0052, 0.0043, -0.0039), abs=1e-4)
    assert d.status_word == 0x81 and d.quaternion is None and d.unknown == ()


def test_identity_quaternion_vector() -> None:
    frame = bytes.fromhex(
        "FAFF361F10200200011060040000271020101 03F800000000000000000000000000000CF".replace(" ", "")
    )
    d = decode_mtdata2(parse_frame(frame).data)
    assert (d.packet_counter, d.sample_time_fine, d.quaternion) == (1, 10000, (1.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "did, content, want",
    [
        (0x2011, struct.pack(">4i", 1 << 20, -(1 << 19), 0, 3 << 18), (1.0, -0.5, 0.0, 0.75)),
        (0x2012, bytes.fromhex("800000000001" "80000000FFFE" "000000000000" "000000000001"),
         (1.5, -1.5, 0.0, 1.0)),
        (0x2013, struct.pack(">4d", 0.5, 0.5, 0.5, 0.5), (0.5, 0.5, 0.5, 0.5)),
    ],
)
def test_fixed_point_and_double_precision(did: int, content: bytes, want: tuple) -> None:
    d = decode_mtdata2(encode_packet(did, content))
    assert d.quaternion == pytest.approx(want)


def test_unknown_packets_are_skipped_and_frames_flagged() -> None:
    payload = (encode_packet(0x7F00, b"xyz") + encode_packet(0x2014, struct.pack(">4f", 1, 0, 0, 0))
               + encode_packet(0x1020, b"\x00\x07"))
    d = decode_mtdata2(payload)
    assert d.unknown == (0x7F00,) and d.packet_counter == 7 and d.orientation_frame == 0x4


@pytest.mark.parametrize(
    "payload",
    [b"\x10", b"\x10\x20", b"\x10\x20\x02\x00", b"\x10\x20\x03\x00\x00\x00",
     b"\x20\x10\x0c" + bytes(12)],
)
def test_truncated_or_missized_packets_are_protocol_errors(payload: bytes) -> None:
    with pytest.raises(ProtocolError):
        decode_mtdata2(payload)


@pytest.mark.parametrize("n", [254, 255, 256, 511, 512, 2048])
def test_extended_length_round_trip(n: int) -> None:
    data = bytes(range(256)) * (n // 256) + bytes(n % 256)
    frame = build_frame(MID.MTData2, data)
    assert (frame[3] == 0xFF) == (n >= 255)
    assert sum(frame[1:]) % 256 == 0
    assert parse_frame(frame).data == data
    assert [m.data for m in XbusParser().feed(frame)] == [data]


def test_extended_header_vector() -> None:
    assert build_frame(MID.MTData2, bytes(300))[:6] == bytes.fromhex("FAFF36FF012C")
    with pytest.raises(ProtocolError):
        build_frame(MID.MTData2, bytes(2049))


@pytest.mark.parametrize(
    "frame",
    ["FAFF3000D2", "FAFF3000", "FBFF3000D1", "FAFF3001D1", "FA00000000", "FAFF36FF08010000"],
)
def test_bad_frames_are_protocol_errors(frame: str) -> None:
    with pytest.raises(ProtocolError):
        parse_frame(bytes.fromhex(frame))


def test_parser_resynchronises_after_garbage_and_bad_checksums() -> None:
    good = build_frame(MID.GoToConfigAck)
    bad = bytearray(MTDATA2_EXAMPLE)
    bad[10] ^= 0x01
    stream = b"\x00\xfa\xfa\x13" + bytes(bad) + good + b"\xfa\xff\x36\xff\xff\xff" + MTDATA2_EXAMPLE
    # accepting only BID 0xFF (a standalone MTi), the stray FA bytes are dropped at once
    p = XbusParser(bids=frozenset({0xFF}))
    assert [m.mid for m in p.feed(stream)] == [0x31, 0x36]
    assert p.bad_checksums == 1 and p.bad_lengths == 1 and p.skipped_bytes > 0
    q = XbusParser(bids=frozenset({0xFF}))
    mids = [m.mid for i in range(len(stream)) for m in q.feed(stream[i : i + 1])]
    assert mids == [0x31, 0x36]  # byte by byte: the same messages


def test_any_bid_parser_recovers_once_a_false_length_has_passed() -> None:
    """``FA FA 13 FA`` claims 250 bytes: the frames behind it come out once that many bytes
    arrived and the false frame failed its checksum."""
    good = build_frame(MID.GoToConfigAck)
    p = XbusParser()
    assert p.feed(b"\xfa\xfa\x13" + good + MTDATA2_EXAMPLE) == []
    msgs = p.feed(bytes(300))
    assert [m.mid for m in msgs] == [0x31, 0x36] and p.bad_checksums >= 1


def test_error_messages_carry_their_meaning() -> None:
    assert describe_error(b"\x04") == (4, "XRV_INVALIDMSG: message is invalid or not implemented")
    code, text = describe_error(b"\x29")
    assert code == 41 and "baud rate" in text
    code, text = describe_error(b"\x28\x00\x00\x00\x01")
    assert code == 40 and "XERR_ImcuTimeout" in text
    assert describe_error(b"\xfe")[1].endswith("unknown error code")


def test_legacy_mtdata_vector_and_layout() -> None:
    msg = parse_frame(bytes.fromhex("FAFF3212" + "3F800000" + "00" * 12 + "1234B8"))
    d = decode_mtdata(msg.data, 0x0004, 0x00000001)
    assert d.quaternion == (1.0, 0.0, 0.0, 0.0) and d.sample_counter == 0x1234
    # calibrated acc + gyr (mag off), quaternion, status, counter: 12 + 12 + 16 + 1 + 2
    assert mtdata_length(0x0806, 0x00000041) == 43
    assert mtdata_length(0x0006, 0x00000101) == 36 + 16 + 2  # fixed 12.20: 4 bytes each
    payload = struct.pack(">3f3f4fBH", 0, 0, 9.81, 0.1, 0, 0, 1, 0, 0, 0, 3, 99)
    d = decode_mtdata(payload, 0x0806, 0x00000041)
    assert d.acceleration == pytest.approx((0, 0, 9.81)) and d.rate_of_turn[0] == pytest.approx(0.1)
    assert d.status_byte == 3 and d.sample_counter == 99 and d.magnetic_field is None
    with pytest.raises(ProtocolError, match="expected 43"):
        decode_mtdata(payload[:-1], 0x0806, 0x00000041)
