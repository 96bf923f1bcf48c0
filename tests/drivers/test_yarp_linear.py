"""The YARP message decoder's work grows linearly with its input (a decoder that searched the
whole pending body again on every feed took 2 s for a 1 MiB message in 512-byte chunks).

The bound is relative, measured in the same test: 4x the input must take less than 8x the time
(linear: about 4x; quadratic: about 16x). CPU time of this process, best of three, garbage
collector off, so load from other processes does not decide the verdict.
"""

from __future__ import annotations

import pytest

from tests.drivers.linearity import assert_linear
from tpc_hw.drivers.yarp import bottle, wire


def blob(n_bytes: int) -> bytes:
    return bytes(i * 7 % 251 for i in range(n_bytes))


def message(n_bytes: int) -> bytes:
    """One framed data message whose payload is a Bottle carrying a blob of ``n_bytes``."""
    return wire.data_message(bottle.encode([bottle.vocab("data"), blob(n_bytes)]), reply=False)


def decode(data: bytes, chunk: int) -> tuple[list[wire.Message], wire.MessageDecoder]:
    dec = wire.MessageDecoder()
    out: list[wire.Message] = []
    for i in range(0, len(data), chunk):
        out += dec.feed(data[i : i + chunk])
    return out, dec


@pytest.mark.slow
def test_one_big_message_in_small_chunks_is_linear() -> None:
    n = wire.MAX_MESSAGE - 64  # the largest message the decoder takes
    big, small = message(n), message(n // 4)
    (msg,), dec = decode(big, 512)
    assert dec.n_errors == 0 and bottle.decode(msg.payload) == [bottle.vocab("data"), blob(n)]
    assert_linear(lambda: decode(small, 512), lambda: decode(big, 512))


@pytest.mark.slow
def test_many_messages_with_garbage_in_small_chunks_are_linear() -> None:
    one = message(4000) + b"\x13 not yarp \xff" + wire.ACK
    big, small = one * 256, one * 64
    msgs, dec = decode(big, 100)
    assert len(msgs) == 256 and dec.n_acks == 256 and dec.n_errors >= 256
    assert_linear(lambda: decode(small, 100), lambda: decode(big, 100))
