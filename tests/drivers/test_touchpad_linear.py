"""The evdev decoder's work grows linearly with its input, whatever the chunking and however
much garbage is mixed in (a quadratic decoder took 8.6 s on 1 MB).

The bound is relative, measured in the same test: decoding 4x the input must take less than
8x the time (linear: about 4x; quadratic: about 16x). CPU time of this process, best of three,
with the garbage collector off, so load from other processes does not decide the verdict.
"""

from __future__ import annotations

import functools

import pytest

from tests.drivers.linearity import assert_linear
from tpc_hw.drivers.touchpad import evdev
from tpc_hw.sim_backends.emulators.touchpad_evdev import noisy_mt_stream

mixed_stream = functools.lru_cache(maxsize=1)(noisy_mt_stream)
"""Multi-touch frames, every fourth one with garbage after each event (the decoder hunts and
realigns at every run of garbage); cached, the tests share one 2 MiB stream."""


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
