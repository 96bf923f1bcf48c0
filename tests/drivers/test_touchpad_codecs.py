"""The touchpad codecs (evdev input_event stream, our serial pad frames): decoding, and fuzzing
with random bytes, truncations, bit flips and garbage interleavings (only ProtocolError is ever
produced, nothing hangs, and decoding resynchronises)."""

from __future__ import annotations

import struct
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.drivers.touchpad import evdev
from tpc_hw.drivers.touchpad import serial as spad
from tpc_hw.errors import ProtocolError

T0 = 1_700_000_000.25
Rep = tuple[int, bool, int, int]


def ev(t: float, type_: int, code: int, value: int) -> bytes:
    return evdev.encode_event(t, type_, code, value)


def abs_frame(t: float, x: int, y: int, touch: int | None = None) -> bytes:
    out = b""
    if touch is not None:
        out += ev(t, evdev.EV_KEY, evdev.BTN_TOUCH, touch)
    out += ev(t, evdev.EV_ABS, evdev.ABS_X, x) + ev(t, evdev.EV_ABS, evdev.ABS_Y, y)
    return out + ev(t, evdev.EV_SYN, evdev.SYN_REPORT, 0)


def rel_frame(t: float, dx: int, dy: int) -> bytes:
    return (ev(t, evdev.EV_REL, evdev.REL_X, dx) + ev(t, evdev.EV_REL, evdev.REL_Y, dy)
            + ev(t, evdev.EV_MSC, evdev.MSC_TIMESTAMP, 1234)
            + ev(t, evdev.EV_SYN, evdev.SYN_REPORT, 0))


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    pieces, last = [], 0
    for p in points:
        pieces.append(data[last:p])
        last = p
    pieces.append(data[last:])
    return pieces


# -- evdev ------------------------------------------------------------------------------------
def test_input_event_is_24_bytes_little_endian() -> None:
    raw = ev(T0, evdev.EV_ABS, evdev.ABS_Y, -5)
    assert len(raw) == 24
    assert raw[16:18] == b"\x03\x00" and raw[18:20] == b"\x01\x00"
    assert struct.unpack("<i", raw[20:24]) == (-5,)
    e = evdev.decode_event(raw)
    assert (e.type, e.code, e.value) == (evdev.EV_ABS, evdev.ABS_Y, -5)
    assert e.t_s == pytest.approx(T0, abs=1e-6)


@pytest.mark.parametrize("bad", [
    ev(T0, 0x1F, 0, 0),                       # unknown type
    ev(T0, evdev.EV_REL, 0x40, 1),            # code out of range
    ev(T0, evdev.EV_KEY, evdev.BTN_TOUCH, 7),  # key value not 0..2
    struct.pack("<qqHHi", 1, 1_000_000, 0, 0, 0),  # usec >= 1e6
    b"\0" * 23,
])
def test_invalid_events_are_protocol_errors(bad: bytes) -> None:
    with pytest.raises(ProtocolError):
        evdev.decode_event(bad)


def test_frames_sum_relative_motion_and_keep_last_absolute() -> None:
    dec = evdev.EvdevDecoder()
    reports = dec.feed(rel_frame(T0, 3, -2) + rel_frame(T0 + 0.01, 1, 1) + abs_frame(T0, 10, 20, 1))
    assert [(r.rel_x, r.rel_y) for r in reports[:2]] == [(3, -2), (1, 1)]
    assert (reports[2].abs_x, reports[2].abs_y, reports[2].contact) == (10, 20, True)
    assert reports[0].resync and not reports[1].resync  # the first frame has no baseline
    assert dec.n_errors == 0


def test_syn_dropped_discards_until_the_next_report_and_flags_resync() -> None:
    dec = evdev.EvdevDecoder()
    dec.feed(rel_frame(T0, 1, 1))
    stream = (ev(T0, evdev.EV_REL, evdev.REL_X, 50) + ev(T0, evdev.EV_SYN, evdev.SYN_DROPPED, 0)
              + ev(T0, evdev.EV_REL, evdev.REL_X, 99) + ev(T0, evdev.EV_SYN, evdev.SYN_REPORT, 0)
              + rel_frame(T0, 2, 0))
    reports = dec.feed(stream)
    assert [(r.rel_x, r.resync) for r in reports] == [(2, True)]
    assert dec.n_dropped_frames == 1


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=600), st.lists(st.integers(0, 600), max_size=8))
def test_evdev_random_bytes_never_raise_and_keep_a_bounded_remainder(data: bytes,
                                                                      cuts: list[int]) -> None:
    dec = evdev.EvdevDecoder()
    for piece in chunked(data, cuts):
        for r in dec.feed(piece):
            assert isinstance(r, evdev.PadReport)
    assert dec.pending_bytes < evdev.EVENT_SIZE * evdev.RESYNC_WINDOW  # a candidate's look-ahead
    assert all(isinstance(e, ProtocolError) for e in dec.errors)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=24, max_size=24))
def test_evdev_decode_event_raises_only_protocol_error(data: bytes) -> None:
    try:
        e = evdev.decode_event(data)
    except ProtocolError:
        return
    assert (e.type, e.code, e.value) == struct.unpack_from("<HHi", data, 16)


motions = st.lists(st.tuples(st.integers(-500, 500), st.integers(-500, 500)), min_size=3,
                   max_size=12)


@settings(max_examples=150, deadline=None)
@given(motions, st.lists(st.integers(0, 2000), max_size=10))
def test_evdev_any_chunking_decodes_the_same(moves: list[tuple[int, int]], cuts: list[int]) -> None:
    stream = b"".join(rel_frame(T0 + i * 0.01, dx, dy) for i, (dx, dy) in enumerate(moves))
    dec = evdev.EvdevDecoder()
    out = [r for piece in chunked(stream, cuts) for r in dec.feed(piece)]
    assert [(r.rel_x, r.rel_y) for r in out] == moves
    assert dec.n_errors == 0


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=200), motions)
def test_evdev_resynchronises_after_garbage(garbage: bytes, moves: list[tuple[int, int]]) -> None:
    dec = evdev.EvdevDecoder()
    dec.feed(garbage)
    tail = ev(T0, evdev.EV_SYN, evdev.SYN_REPORT, 0) + b"".join(
        rel_frame(T0 + i * 0.01, dx, dy) for i, (dx, dy) in enumerate(moves))
    out = dec.feed(tail)
    got = [(r.rel_x, r.rel_y) for r in out]
    # at most the first frame after the garbage may be lost while re-aligning
    assert got[-(len(moves) - 1):] == moves[1:]


@settings(max_examples=150, deadline=None)
@given(motions, st.data())
def test_evdev_bit_flip_costs_at_most_the_frames_around_it(moves: list[tuple[int, int]],
                                                           data: st.DataObject) -> None:
    frames = [rel_frame(T0 + i * 0.01, dx, dy) for i, (dx, dy) in enumerate(moves)]
    stream = bytearray(b"".join(frames))
    bit = data.draw(st.integers(0, len(stream) * 8 - 1))
    stream[bit // 8] ^= 1 << (bit % 8)
    dec = evdev.EvdevDecoder()
    out = dec.feed(bytes(stream))
    hit = bit // 8 // len(frames[0])
    # a flip may change a value (still a valid event) or break the event; either way every
    # frame two or more after the hit one decodes exactly
    later = moves[hit + 2:]
    if later:
        assert [(r.rel_x, r.rel_y) for r in out][-len(later):] == later


# -- serial pad -------------------------------------------------------------------------------
def frames_for(reports: list[Rep]) -> list[bytes]:
    return [spad.encode_report(i, pad, c, du, dv, 10 * i)
            for i, (pad, c, du, dv) in enumerate(reports)]


def test_serial_frame_layout_and_crc() -> None:
    f = spad.encode_report(7, 3, True, -2, 300, 123456)
    assert len(f) == spad.FRAME_SIZE and f[:2] == b"\xa5\x5a"
    assert f[2:6] == bytes([spad.TYPE_REPORT, 7, 3, 1])
    assert struct.unpack("<hhI", f[6:14]) == (-2, 300, 123456)
    # CRC-16/CCITT-FALSE check value: crc("123456789") == 0x29B1
    assert spad.crc16(b"123456789") == 0x29B1
    r = spad.decode_frame(f)
    assert (r.seq, r.pad, r.contact, r.du, r.dv, r.t_device_s) == (7, 3, True, -2, 300, 123.456)


@pytest.mark.parametrize("mutate", [
    lambda f: f[:14] + bytes([f[14] ^ 1, f[15]]),               # bad CRC
    lambda f: f[:4] + b"\x09" + f[5:],                          # pad 9 (CRC wrong too)
    lambda f: f[:15],                                           # truncated
])
def test_serial_bad_frames_are_protocol_errors(mutate: Callable[[bytes], bytes]) -> None:
    with pytest.raises(ProtocolError):
        spad.decode_frame(mutate(spad.encode_report(0, 0, False, 1, 1, 0)))


def test_serial_counts_lost_frames_from_seq_gaps() -> None:
    dec = spad.SerialPadDecoder()
    dec.feed(spad.encode_report(250, 0, False, 0, 0, 0) + spad.encode_report(3, 1, False, 0, 0, 0))
    assert dec.n_frames == 2 and dec.n_lost == 8  # 251..255, 0, 1, 2


pad_reports = st.lists(st.tuples(st.integers(0, 4), st.booleans(), st.integers(-32768, 32767),
                                 st.integers(-32768, 32767)), min_size=1, max_size=15)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=800), st.lists(st.integers(0, 800), max_size=8))
def test_serial_random_bytes_never_raise(data: bytes, cuts: list[int]) -> None:
    dec = spad.SerialPadDecoder()
    for piece in chunked(data, cuts):
        dec.feed(piece)
    assert len(dec._buf) < spad.FRAME_SIZE
    assert all(isinstance(e, ProtocolError) for e in dec.errors)


@settings(max_examples=200, deadline=None)
@given(pad_reports, st.lists(st.binary(max_size=40), min_size=16, max_size=16),
       st.lists(st.integers(0, 4000), max_size=10))
def test_serial_garbage_between_frames_loses_no_frame(
    reports: list[Rep], garbage: list[bytes], cuts: list[int]
) -> None:
    frames = frames_for(reports)
    stream = b"".join(g + f for g, f in zip(garbage, frames, strict=False))
    dec = spad.SerialPadDecoder()
    out = [r for piece in chunked(stream, cuts) for r in dec.feed(piece)]
    assert [(r.pad, r.contact, r.du, r.dv) for r in out] == reports


@settings(max_examples=200, deadline=None)
@given(pad_reports, st.data())
def test_serial_bit_flip_loses_exactly_the_hit_frame(
    reports: list[Rep], data: st.DataObject
) -> None:
    frames = frames_for(reports)
    stream = bytearray(b"".join(frames))
    bit = data.draw(st.integers(0, len(stream) * 8 - 1))
    stream[bit // 8] ^= 1 << (bit % 8)
    out = spad.SerialPadDecoder().feed(bytes(stream))
    hit = bit // 8 // spad.FRAME_SIZE
    assert [(r.pad, r.contact, r.du, r.dv) for r in out] == reports[:hit] + reports[hit + 1:]


@settings(max_examples=150, deadline=None)
@given(pad_reports, st.data())
def test_serial_truncated_frame_then_valid_frames(reports: list[Rep], data: st.DataObject) -> None:
    frames = frames_for(reports)
    cut = data.draw(st.integers(1, spad.FRAME_SIZE - 1))
    dec = spad.SerialPadDecoder()
    out = dec.feed(frames[0][:cut] + b"".join(frames))
    assert [(r.pad, r.du, r.dv) for r in out] == [(p, du, dv) for p, _, du, dv in reports]


@settings(max_examples=150, deadline=None)
@given(motions, st.lists(st.tuples(st.integers(0, 11), st.binary(min_size=1, max_size=50)),
                         max_size=4))
def test_evdev_interleaved_garbage_loses_only_neighbouring_frames(
    moves: list[tuple[int, int]], junk: list[tuple[int, bytes]]
) -> None:
    frames = [rel_frame(T0 + i * 0.01, dx, dy) for i, (dx, dy) in enumerate(moves)]
    before = {i % len(frames): g for i, g in junk}
    stream = b"".join(before.get(i, b"") + f for i, f in enumerate(frames))
    dec = evdev.EvdevDecoder()
    got = [(r.rel_x, r.rel_y) for r in dec.feed(stream)]
    assert dec.n_errors <= len(before) + sum(len(g) for g in before.values())
    clean_from = max(before, default=-2) + 2  # frames two after the last garbage are intact
    tail = moves[clean_from:]
    if tail:
        assert got[-len(tail):] == tail
    assert len(got) >= len(moves) - 2 * len(before)


@settings(max_examples=150, deadline=None)
@given(motions, st.data())
def test_evdev_truncated_frame_then_valid_frames(moves: list[tuple[int, int]],
                                                 data: st.DataObject) -> None:
    frames = [rel_frame(T0 + i * 0.01, dx, dy) for i, (dx, dy) in enumerate(moves)]
    cut = data.draw(st.integers(1, len(frames[0]) - 1))
    dec = evdev.EvdevDecoder()
    got = [(r.rel_x, r.rel_y) for r in dec.feed(frames[0][:cut] + b"".join(frames[1:]))]
    # the torn frame and at most the one after it are lost; the rest decode exactly
    assert got[-(len(moves) - 2):] == moves[2:]
