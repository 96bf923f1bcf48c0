"""The versioned binary codec: exact round trips, and every malformed payload rejected."""

from __future__ import annotations

import contextlib
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.samples import ImuFrame, JointState, SkinFrame, Stamp, Status, TouchFrame
from tpc_hw.transport import codec
from tpc_hw.transport.codec import ArmCommand, CodecError, Fault, decode, encode


def _samples(rng: np.random.Generator) -> list[object]:
    n = 360
    return [
        TouchFrame(Stamp(1, 10, 0.5), rng.normal(size=5), rng.normal(size=5), rng.random(5) > 0.5),
        SkinFrame(Stamp(2, 20, None, Status.TIMEOUT), rng.integers(0, 256, n, dtype=np.uint8),
                  rng.random(n) * 255, rng.integers(0, 12, (n, 3)).astype(np.int32),
                  rng.random(n) > 0.1),
        ImuFrame(Stamp(3, 30, 1.25), rng.normal(size=(3, 4)), rng.normal(size=(3, 3)),
                 rng.normal(size=(3, 3)), np.arange(3, dtype=np.int64)),
        JointState(Stamp(4, 40), rng.normal(size=7), rng.normal(size=7),
                   tuple(f"j{i}" for i in range(7))),
        ArmCommand(Stamp(5, 50), "velocity", rng.normal(size=7)),
        Fault(Stamp(6, 60), "DeviceIOError", "bus off ünïcode"),
    ]


def _equal(a: object, b: object) -> bool:
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:  # type: ignore[attr-defined]
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y)
        else:
            assert x == y, name
    return True


@pytest.mark.parametrize("i", range(6))
def test_round_trip_is_exact(i: int) -> None:
    sample = _samples(np.random.default_rng(i))[i]
    assert _equal(decode(encode(sample)), sample)


def test_every_truncation_is_rejected() -> None:
    for sample in _samples(np.random.default_rng(0)):
        payload = encode(sample)
        for cut in range(len(payload)):
            with pytest.raises(CodecError):
                decode(payload[:cut])


def test_wrong_magic_version_type_and_trailing_bytes_are_rejected() -> None:
    payload = bytearray(encode(_samples(np.random.default_rng(0))[3]))
    with pytest.raises(CodecError, match="magic"):
        decode(b"XXXX" + payload[4:])
    bad = bytearray(payload)
    bad[4] = codec.VERSION + 1
    with pytest.raises(CodecError, match="version"):
        decode(bytes(bad))
    bad = bytearray(payload)
    bad[5] = 99
    with pytest.raises(CodecError, match="type"):
        decode(bytes(bad))
    with pytest.raises(CodecError, match="trailing"):
        decode(bytes(payload) + b"\x00")


def test_hostile_dimensions_are_rejected_before_allocation() -> None:
    # a JointState header followed by a q array claiming 2**31 elements
    head = codec.HEADER.pack(codec.MAGIC, codec.VERSION, codec.T_JOINTS, 3, 0, 0, 0.0, 0)
    hostile = head + struct.pack("<BBI", 1, 1, 2**31)
    with pytest.raises(CodecError, match="cap"):
        decode(hostile)
    fits = head + struct.pack("<BBI", 1, 1, 1000) + b"\x00" * 16
    with pytest.raises(CodecError, match="truncated"):
        decode(fits)


def test_inconsistent_sizes_and_wrong_dtype_are_rejected() -> None:
    s = _samples(np.random.default_rng(0))[1]
    short = SkinFrame(s.stamp, s.raw[:10], s.pressure, s.taxel_ids, s.valid)
    with pytest.raises(CodecError, match="inconsistent"):
        decode(encode(short))
    payload = bytearray(encode(s))
    payload[codec.HEADER.size] = 1  # raw declared float64
    with pytest.raises(CodecError, match="dtype"):
        decode(bytes(payload))


def test_unknown_command_kind_and_unknown_objects_are_rejected() -> None:
    with pytest.raises(CodecError, match="kind"):
        decode(encode(ArmCommand(Stamp(0, 0), "dance", np.zeros(7))))
    with pytest.raises(CodecError, match="no codec"):
        encode(object())


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_garbage_raises_only_codec_error(data: bytes) -> None:
    with contextlib.suppress(CodecError):
        decode(data)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 5), st.data())
def test_bit_flips_never_escape_as_other_errors(i: int, data: st.DataObject) -> None:
    payload = bytearray(encode(_samples(np.random.default_rng(1))[i]))
    pos = data.draw(st.integers(0, len(payload) - 1))
    payload[pos] ^= data.draw(st.integers(1, 255))
    with contextlib.suppress(CodecError):
        decode(bytes(payload))


@pytest.mark.parametrize("code", [0, 6, 99, 255])
def test_unknown_dtype_codes_are_rejected_even_for_float_fields(code: int) -> None:
    payload = bytearray(encode(_samples(np.random.default_rng(0))[2]))  # ImuFrame: quat f8 first
    payload[codec.HEADER.size] = code
    with pytest.raises(CodecError, match="dtype"):
        decode(bytes(payload))


def test_a_hostile_payload_cannot_change_how_the_next_valid_one_decodes() -> None:
    """Issue 12 finding 1: a payload claiming 0 strings over the bytes ``velocity`` must not
    teach the decoder that ``velocity`` means "no strings" (every later velocity command was
    rejected after one such burst)."""
    good = encode(ArmCommand(Stamp(1, 10), "velocity", np.zeros(7)))
    pos = codec.HEADER.size
    count, size = struct.unpack_from("<HH", good, pos)
    assert (count, size) == (1, len("velocity"))
    poisoned = bytearray(good)
    struct.pack_into("<HH", poisoned, pos, 0, size)  # "0 strings" over the same blob
    for _ in range(600):
        with contextlib.suppress(CodecError):
            decode(bytes(poisoned))
    cmd = decode(good)
    assert isinstance(cmd, ArmCommand) and cmd.kind == "velocity"
    # and the other way round: a valid payload seen first does not make a bad count pass
    with pytest.raises(CodecError):
        decode(bytes(poisoned))


def test_accepted_command_round_trips_with_its_sender() -> None:
    msg = codec.AcceptedCommand(Stamp(7, 70), "position", np.arange(7.0), "cabc", "s0123")
    back = decode(encode(msg))
    assert isinstance(back, codec.AcceptedCommand)
    assert (back.kind, back.client, back.session) == ("position", "cabc", "s0123")
    assert np.array_equal(back.values, msg.values)
