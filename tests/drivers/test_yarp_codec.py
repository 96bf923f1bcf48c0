"""The YARP Bottle codec, handshake/framing and name-server reply parsing, checked against the
byte sequences of shared/reference/yarp_controlboard.md and fuzzed (random bytes, truncations,
bit flips, garbage between messages): only ProtocolError, never a hang, resynchronisation."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tpc_hw.drivers.yarp import bottle, nameserver, wire
from tpc_hw.drivers.yarp.bottle import Float64Vector, Int32Vector, Vocab, vocab
from tpc_hw.errors import ProtocolError


# -- Bottle -----------------------------------------------------------------------------------
@pytest.mark.parametrize("text, value", [
    ("set", 7628147), ("get", 7628135), ("is", 29545), ("ok", 27503), ("fail", 1818845542),
    ("axes", 1936029793), ("encs", 1935896165), ("vmos", 1936682358), ("vmog", 1735355766),
    ("llim", 1835625580), ("vlim", 1835625590), ("icmd", 1684890473), ("cmog", 1735355747),
    ("posd", 1685286768), ("vel", 7103862), ("pos", 7565168),
])
def test_vocabs_have_the_reference_values(text: str, value: int) -> None:
    assert vocab(text) == value and Vocab(value).text == text


def test_set_vmos_matches_the_reference_bytes() -> None:
    # reference section 4: generic top level, nested generic list of tagged doubles
    data = bottle.encode([vocab("set"), vocab("vmos"), [1.0] * 16])
    expected = (struct.pack("<ii", 256, 3) + struct.pack("<i", 9) + b"set\0"
                + struct.pack("<i", 9) + b"vmos" + struct.pack("<ii", 256, 16)
                + (struct.pack("<i", 10) + struct.pack("<d", 1.0)) * 16)
    assert data == expected
    assert bottle.decode(data) == [vocab("set"), vocab("vmos"), [1.0] * 16]


def test_vector_is_specialised_266() -> None:
    data = bottle.encode(Float64Vector([0.5, -2.0]))
    assert data == struct.pack("<iidd", 266, 2, 0.5, -2.0)
    decoded = bottle.decode(data)
    assert isinstance(decoded, Float64Vector) and decoded == [0.5, -2.0]


def test_command_message_is_a_portable_pair() -> None:
    data = bottle.encode_command_message([vocab("vmog"), 2, [0, 1]], [1.0, 2.0])
    assert data[:8] == struct.pack("<ii", 256, 2)
    head, end = bottle.decode_prefix(data, 8)
    assert head == [vocab("vmog"), 2, [0, 1]]
    assert bottle.decode(data[end:]) == [1.0, 2.0]


def test_strings_drop_a_trailing_nul_from_old_peers() -> None:
    old = struct.pack("<iii", 256, 1, 4) + struct.pack("<i", 4) + b"abc\0"
    assert bottle.decode(old) == ["abc"]


def test_specialised_int_list_and_wide_ints() -> None:
    data = bottle.encode([Int32Vector([1, 2, 3]), 1 << 40, b"\x00\x01", "é"])
    assert bottle.decode(data) == [[1, 2, 3], 1 << 40, b"\x00\x01", "é"]


leaf = st.one_of(
    st.integers(-(1 << 31), (1 << 31) - 1), st.integers(1 << 31, 1 << 62),
    st.floats(allow_nan=False),
    st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=8),
    st.binary(max_size=8),
    st.sampled_from(["set", "get", "vmos", "ok"]).map(vocab),
)
values = st.recursive(leaf, lambda inner: st.lists(inner, max_size=5), max_leaves=20)


def test_strings_with_nul_are_refused_not_truncated() -> None:
    with pytest.raises(ValueError, match="NUL"):
        bottle.encode(["ab\x00c"])
    assert bottle.decode(bottle.encode([b"ab\x00c"])) == [b"ab\x00c"]  # bytes carry NUL


@settings(max_examples=300, deadline=None)
@given(st.lists(values, max_size=6))
def test_bottle_round_trip(items: list) -> None:
    assert bottle.decode(bottle.encode(items)) == items


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_bottle_random_bytes_only_protocol_error(data: bytes) -> None:
    try:
        out = bottle.decode(data)
    except ProtocolError:
        return
    assert isinstance(out, list)


@settings(max_examples=200, deadline=None)
@given(st.lists(values, min_size=1, max_size=6), st.data())
def test_bottle_truncation_is_a_protocol_error(items: list, data: st.DataObject) -> None:
    raw = bottle.encode(items)
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(ProtocolError):
        bottle.decode(raw[:cut])
    with pytest.raises(bottle.Incomplete):
        bottle.decode_prefix(raw[:cut])


@settings(max_examples=300, deadline=None)
@given(st.lists(values, min_size=1, max_size=6), st.data())
def test_bottle_bit_flip_never_raises_anything_else(items: list, data: st.DataObject) -> None:
    raw = bytearray(bottle.encode(items))
    bit = data.draw(st.integers(0, len(raw) * 8 - 1))
    raw[bit // 8] ^= 1 << (bit % 8)
    try:
        out = bottle.decode(bytes(raw))
    except ProtocolError:
        return
    again = bottle.encode(out)  # whatever decodes is a valid Bottle
    assert bottle.encode(bottle.decode(again)) == again


def test_absurd_counts_and_depth_are_refused() -> None:
    with pytest.raises(ProtocolError, match="count"):
        bottle.decode(struct.pack("<ii", 256, -1))
    deep = b"".join(struct.pack("<ii", 256, 1) for _ in range(40)) + struct.pack("<i", 0)
    with pytest.raises(ProtocolError, match="nested"):
        bottle.decode(deep)
    with pytest.raises(ProtocolError, match="dictionaries"):
        bottle.decode(struct.pack("<iii", 256, 1, 512))


# -- handshake and framing --------------------------------------------------------------------
def test_handshake_bytes_are_the_reference_ones() -> None:
    assert wire.handshake("tcp", "min")[:8] == bytes.fromhex("5941E41E00005250")
    assert wire.handshake("fast_tcp", "min") == (bytes.fromhex("5941641E00005250")
                                                 + struct.pack("<i", 4) + b"min\0")
    assert wire.parse_header(b"YA\x12\x27\x00\x00RP") == 10002
    with pytest.raises(ProtocolError):
        wire.parse_header(b"GET / HT")


def test_reverse_message_is_yarpmin_command_reverse() -> None:
    m = wire.REVERSE_MESSAGE
    assert m[:8] == b"YA\x0a\x00\x00\x00RP" and m[8:18] == bytes([1, 1]) + b"\xff" * 8
    assert struct.unpack_from("<ii", m, 18) == (8, 0)
    assert m[26:] == b"\0\0\0\0~r\0\x01"


def state_message(count: int, q: list[float]) -> bytes:
    """A /state:o message as observed in the reference: blocks [17, 8, 8n]."""
    env = f"D {count} 0".encode() + b"\0"
    block1 = struct.pack("<i", len(env)) + b"~\0\0\x01" + env
    vec = struct.pack("<ii", 266, len(q)) + struct.pack(f"<{len(q)}d", *q)
    return wire.encode_message([block1, vec[:8], vec[8:]])


def test_state_message_decodes_with_envelope() -> None:
    raw = state_message(2035, [0.0] * 16)
    assert struct.unpack_from("<3i", raw, 18) == (17, 8, 128)
    (msg,) = wire.MessageDecoder().feed(raw)
    assert (msg.command, msg.envelope) == ("D", "2035 0")
    assert bottle.decode(msg.payload) == [0.0] * 16


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=30), min_size=6, max_size=6),
       st.lists(st.integers(0, 3000), max_size=10))
def test_garbage_between_messages_loses_none_of_them(garbage: list[bytes], cuts: list[int]) -> None:
    # garbage that itself looks like the start of a header is a different test
    garbage = [g.replace(b"Y", b"y") for g in garbage]
    msgs = [state_message(i, [float(i)] * 3) for i in range(6)]
    stream = b"".join(g + m for g, m in zip(garbage, msgs, strict=True)) + wire.ACK
    dec = wire.MessageDecoder()
    points = sorted({c % (len(stream) + 1) for c in cuts})
    out, last = [], 0
    for p in [*points, len(stream)]:
        out += dec.feed(stream[last:p])
        last = p
    assert [m.envelope for m in out] == [f"{i} 0" for i in range(6)]
    assert dec.n_acks == 1
    assert (dec.n_errors > 0) == any(garbage)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_message_decoder_random_bytes_never_raise(data: bytes) -> None:
    dec = wire.MessageDecoder()
    for m in dec.feed(data):
        assert isinstance(m, wire.Message)
    assert all(isinstance(e, ProtocolError) for e in dec.errors)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_message_after_a_corrupted_one_is_decoded(data: st.DataObject) -> None:
    first = bytearray(state_message(1, [1.0, 2.0]))
    bit = data.draw(st.integers(0, 26 * 8 - 1))  # header, index, lengths: the framing itself
    first[bit // 8] ^= 1 << (bit % 8)
    dec = wire.MessageDecoder()
    out = dec.feed(bytes(first) + state_message(2, [3.0]) + state_message(3, [4.0]))
    out += dec.feed(b"".join(state_message(4 + i, [5.0]) for i in range(8)))
    assert out and out[-1].envelope == "11 0"


# -- name server ------------------------------------------------------------------------------
def test_name_server_reply_parsing() -> None:
    text = ("registration name /icubSim/right_arm/rpc:i ip 127.0.0.1 port 10002 type tcp\n"
            "*** end of message\n")
    c = nameserver.parse_query_reply(text, "/icubSim/right_arm/rpc:i")
    assert (c.host, c.port, c.carrier) == ("127.0.0.1", 10002, "tcp")
    assert nameserver.parse_query_reply("*** end of message\n", "/x") is None
    with pytest.raises(ProtocolError):
        nameserver.parse_query_reply("registration name /x ip", "/x")
    assert nameserver.query_request("/root") == b"NAME_SERVER query /root\n"
    with pytest.raises(ValueError):
        nameserver.query_request("no slash")


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_truncated_message_then_valid_messages(data: st.DataObject) -> None:
    torn = state_message(0, [9.0] * 4)
    cut = data.draw(st.integers(1, len(torn) - 1))
    dec = wire.MessageDecoder()
    out = dec.feed(torn[:cut] + b"".join(state_message(i, [float(i)]) for i in range(1, 6)))
    # the torn message is lost, and at most the one it ran into
    assert [m.envelope for m in out][-4:] == [f"{i} 0" for i in range(2, 6)]


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=300))
def test_name_server_reply_fuzz_only_protocol_error(text: str) -> None:
    try:
        c = nameserver.parse_query_reply(text, "/p")
    except ProtocolError:
        return
    assert c is None or c.name == "/p"


def test_incomplete_bottle_says_how_many_bytes_it_needs_at_least() -> None:
    """A reader waits for ``need`` bytes before decoding again: never more than the whole
    Bottle (it would wait forever), always more than it has (it would spin)."""
    data = bottle.encode([vocab("is"), vocab("encs"), Float64Vector([1.5] * 40), "text",
                          b"\x00blob", [1, [2, "x"]], Int32Vector([3, 4])])
    for cut in range(len(data)):
        with pytest.raises(bottle.Incomplete) as info:
            bottle.decode_prefix(data[:cut])
        assert cut < info.value.need <= len(data)
