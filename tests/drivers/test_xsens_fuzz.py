"""Property-based fuzzing of the Xbus codec and the MTData2 / MTData decoders: random bytes,
truncations, bit flips, garbage interleaved with frames. Only ProtocolError escapes the
decoders; the streaming parser never raises, never holds more than one maximal frame, and
recovers the frames that follow garbage."""

from __future__ import annotations

import contextlib
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.drivers.xsens.codec import XbusParser, build_frame, parse_frame
from tpc_hw.drivers.xsens.legacy import decode_mtdata
from tpc_hw.drivers.xsens.messages import MAX_EXTENDED_LENGTH, MID
from tpc_hw.drivers.xsens.mtdata2 import decode_mtdata2, encode_packet
from tpc_hw.errors import ProtocolError

FUZZ = settings(max_examples=300, deadline=None)
MAX_FRAME = MAX_EXTENDED_LENGTH + 7


def _sample_frame(counter: int) -> bytes:
    payload = (encode_packet(0x1020, struct.pack(">H", counter))
               + encode_packet(0x1060, struct.pack(">I", counter * 100))
               + encode_packet(0x2010, struct.pack(">4f", 1, 0, 0, 0))
               + encode_packet(0x4020, struct.pack(">3f", 0, 0, 9.81))
               + encode_packet(0x8020, struct.pack(">3f", 0, 0, 0.5))
               + encode_packet(0xE020, struct.pack(">I", 3)))
    return build_frame(MID.MTData2, payload)


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:], strict=False)]


@FUZZ
@given(st.binary(max_size=600))
def test_random_payloads_raise_only_protocol_error(payload: bytes) -> None:
    with contextlib.suppress(ProtocolError):
        decode_mtdata2(payload)
    with contextlib.suppress(ProtocolError):
        decode_mtdata(payload, 0x0806, 0x00000041)
    with contextlib.suppress(ProtocolError):
        parse_frame(payload)


@FUZZ
@given(st.binary(max_size=3000), st.lists(st.integers(0, 4000), max_size=20),
       st.booleans())
def test_garbage_then_frames_all_frames_after_the_longest_false_frame_recovered(
    garbage: bytes, cuts: list[int], mti_only: bool
) -> None:
    frames = [_sample_frame(k) for k in range(50)]  # 50 x 55 bytes > a maximal false frame
    stream = garbage + b"".join(frames)
    p = XbusParser(bids=frozenset({0xFF}) if mti_only else None)
    got = []
    for chunk in _chunks(stream, cuts):
        got += p.feed(chunk)
        assert p.buffered <= MAX_FRAME
    counters = [decode_mtdata2(m.data).packet_counter for m in got if m.mid == MID.MTData2
                and len(m.data) == len(frames[0]) - 5]
    # a false frame starting in the garbage can swallow at most MAX_FRAME bytes of real frames
    assert counters[-1] == 49
    lost = MAX_FRAME // len(frames[0]) + 1
    assert set(range(lost, 50)) <= set(counters)


@FUZZ
@given(st.integers(0, 10 * 55 * 8 - 1), st.lists(st.integers(0, 600), max_size=8))
def test_one_bit_flip_loses_at_most_the_frames_it_touches(bit: int, cuts: list[int]) -> None:
    frames = [_sample_frame(k) for k in range(10)]
    stream = bytearray(b"".join(frames) + b"".join(_sample_frame(k) for k in range(10, 60)))
    stream[bit // 8] ^= 1 << (bit % 8)
    p = XbusParser(bids=frozenset({0xFF}))
    got = []
    for chunk in _chunks(bytes(stream), cuts):
        got += p.feed(chunk)
    counters = {decode_mtdata2(m.data).packet_counter for m in got
                if len(m.data) == len(frames[0]) - 5}
    hit = bit // 8 // len(frames[0])
    lost = MAX_FRAME // len(frames[0]) + 1
    assert set(range(hit + lost + 1, 60)) <= counters
    assert set(range(hit)) <= counters  # frames before the flip are untouched


@FUZZ
@given(st.integers(0, 54))
def test_truncated_frames_are_protocol_errors_or_wait(cut: int) -> None:
    frame = _sample_frame(3)
    try:
        parse_frame(frame[:cut])
        raise AssertionError("a truncated frame parsed")
    except ProtocolError:
        pass
    p = XbusParser()
    assert p.feed(frame[:cut]) == []
    assert [m.data for m in p.feed(frame[cut:])] == [frame[4:-1]]


@FUZZ
@given(st.binary(max_size=200), st.integers(0, 0xFFFF))
def test_payload_truncations_and_unknown_ids(content: bytes, did: int) -> None:
    payload = encode_packet(did, content[:255]) + encode_packet(0x1020, b"\x00\x09")
    with contextlib.suppress(ProtocolError):
        d = decode_mtdata2(payload)
        assert d.packet_counter == 9 or did & 0xFFF0 == 0x1020
    for k in range(len(payload)):
        with contextlib.suppress(ProtocolError):
            decode_mtdata2(payload[:k])
