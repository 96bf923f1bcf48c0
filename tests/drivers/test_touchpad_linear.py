"""The evdev decoder's work grows linearly with its input, whatever the chunking and however
much garbage is mixed in (a quadratic decoder took 8.6 s on 1 MB).

The bound is relative, measured in the same test: decoding 4x the input must take less than
8x the time (linear: about 4x; quadratic: about 16x). CPU time of this process, best of three,
with the garbage collector off, so load from other processes does not decide the verdict.
"""

from __future__ import annotations

import functools
import random

import pytest

from tests.drivers.linearity import assert_linear
from tpc_hw.drivers.touchpad import evdev

T0 = 1_700_000_000.0



@functools.lru_cache(maxsize=1)
def mixed_stream(n_bytes: int, seed: int = 11) -> bytes:
    """Multi-touch frames, three clean ones then one with 1-8 bytes of garbage after each of
    its events (every run of garbage makes the decoder hunt and realign)."""
    rng = random.Random(seed)
    out = bytearray()
    x = 1000
    while len(out) < n_bytes:
        for i in range(4):
            x += rng.randint(-5, 5)
            for t, c, v in ((evdev.EV_ABS, evdev.ABS_MT_POSITION_X, x),
                            (evdev.EV_ABS, evdev.ABS_X, x),
                            (evdev.EV_MSC, evdev.MSC_TIMESTAMP, 7000),
                            (evdev.EV_SYN, evdev.SYN_REPORT, 0)):
                out += evdev.encode_event(T0, t, c, v)
                if i == 3:
                    out += rng.randbytes(rng.randint(1, 8))
    return bytes(out[:n_bytes])


def decode(data: bytes, chunk: int) -> evdev.EvdevDecoder:
    dec = evdev.EvdevDecoder()
    for i in range(0, len(data), chunk):
        dec.feed(data[i : i + chunk])
    return dec


@pytest.mark.slow
@pytest.mark.parametrize("chunk", [64, 1 << 21])
def test_evdev_decoder_is_linear_in_its_input(chunk: int) -> None:
    """2 MiB against 512 KiB, fed in 64-byte pieces or all at once."""
    big = mixed_stream(1 << 21)
    small = big[: 1 << 19]
    dec = decode(big, chunk)
    assert dec.n_events > 50_000 and dec.n_errors > 10_000  # both kinds of input were there
    assert dec.n_dropped_frames > 10_000
    assert_linear(lambda: decode(small, chunk), lambda: decode(big, chunk))
