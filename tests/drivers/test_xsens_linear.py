"""The Xbus stream decoder (frame parser + MTData2 decoding in :meth:`MtiLink.handle`) takes
time linear in its input: 1 MB of frames and garbage fed in 64-byte chunks costs about four
times what 256 KB of the same stream costs, measured in the same test (CPU time, best of 3);
a decoder re-scanning what it holds would take about 16 times as long."""

from __future__ import annotations

import random
import struct

from tests.drivers.linearity import assert_linear
from tpc_hw.clock import SimClock
from tpc_hw.drivers.xsens.device import MtiLink

CHUNK = 64


def frame(mid: int, data: bytes) -> bytes:
    """``FA FF MID LEN DATA CS`` (extended length from 255 bytes), reference §1."""
    n = len(data)
    head = bytes((0xFF, mid, n)) if n < 255 else bytes((0xFF, mid, 0xFF, n >> 8, n & 0xFF))
    body = head + data
    return b"\xfa" + body + bytes(((-sum(body)) & 0xFF,))


def imu(k: int) -> bytes:
    p = (struct.pack(">HBH", 0x1020, 2, k & 0xFFFF) + struct.pack(">HBI", 0x1060, 4, k * 100)
         + struct.pack(">HB4f", 0x2010, 16, 1, 0, 0, 0)
         + struct.pack(">HB3f", 0x4020, 12, 0, 0, 9.81)
         + struct.pack(">HB3f", 0x8020, 12, 0, 0, 0.5) + struct.pack(">HBI", 0xE020, 4, 3))
    return frame(0x36, p)


def stream(n_bytes: int, seed: int = 1) -> tuple[bytes, int]:
    """IMU messages, GNSS-only messages, extended frames, and garbage full of 0xFA and false
    extended lengths; returns the bytes and the number of IMU messages in them."""
    rnd = random.Random(seed)
    out = bytearray()
    n_imu = 0
    k = 0
    while len(out) < n_bytes:
        r = rnd.random()
        if r < 0.7:
            out += imu(k)
            n_imu += 1
        elif r < 0.8:
            out += frame(0x36, struct.pack(">HBI", 0x1060, 4, k * 100)
                         + struct.pack(">HB", 0x7010, 94) + bytes(94))
        elif r < 0.85:
            out += frame(0x36, struct.pack(">HB", 0x7F00, 250) + bytes(250)
                         + struct.pack(">HB", 0x7F00, 50) + bytes(50))
        else:
            junk = bytearray(rnd.randbytes(rnd.randint(1, 40)))
            for i in range(0, len(junk), 5):
                junk[i] = 0xFA  # preambles, some with a false extended length
            if rnd.random() < 0.3:
                junk += b"\xfa\xff\x36\xff\x07\xff"
            out += junk
        k += 1
    return bytes(out[:n_bytes]), n_imu


def decode(data: bytes) -> int:
    """Feed ``data`` in CHUNK-byte pieces; the number of IMU samples made."""
    mti = MtiLink("unused", clock=SimClock(), name="mti")
    for i in range(0, len(data), CHUNK):
        for msg in mti.parser.feed(data[i : i + CHUNK]):
            mti.handle(msg)
    return mti.samples


def test_decoding_time_grows_linearly_with_the_input() -> None:
    small, n_small = stream(256 * 1024)
    big, n_big = stream(1024 * 1024)
    # all IMU messages but the ones a false length swallowed, or cut at the end, are decoded
    assert n_small * 0.9 <= decode(small) <= n_small
    assert n_big * 0.9 <= decode(big) <= n_big
    assert_linear(lambda: decode(small), lambda: decode(big))
