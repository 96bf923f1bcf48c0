"""Sans-I/O codec of YARP's binary Bottle (YARP 3.x, ``BottleImpl``/``Storable`` wire form).

A Bottle is a list. On the wire (all little-endian)::

    int32 (BOTTLE_TAG_LIST | sub)   sub = 0: every element is "int32 tag, raw value"
    int32 count                     sub != 0: every element is a raw value of type sub
    elements...

Raw values: int8/int16/int32/int64, vocab (int32), float32/float64, string and blob (int32
length, bytes; a trailing NUL is stripped from strings, as old peers sent one), nested list (its
``256|sub`` tag in the parent, then count and elements by the same rule). A
``yarp::sig::Vector`` is a *specialised* list (``266`` = LIST|FLOAT64, count, raw doubles), and
readers require that exact header, so :class:`Float64Vector` is always sent specialised.

Python mapping: list <-> list, :class:`Vocab` <-> vocab32, ``int`` <-> int32 (int64 when it does
not fit), ``float`` <-> float64, ``str`` <-> string, ``bytes`` <-> blob,
:class:`Float64Vector`/:class:`Int32Vector` <-> specialised lists (decoded specialised lists
come back as these classes). Dicts (``BOTTLE_TAG_DICT``) are refused.

Why by hand: YARP's only Python binding is the SWIG module built with libYARP; no maintained
pure-Python implementation exists (shared/reference/yarp_controlboard.md section 10).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence

from tpc_hw.errors import ProtocolError

TAG_INT8 = 32
TAG_INT16 = 64
TAG_INT32 = 1
TAG_INT64 = 1 + 16
TAG_VOCAB32 = 1 + 8
TAG_FLOAT32 = 128
TAG_FLOAT64 = 2 + 8
TAG_STRING = 4
TAG_BLOB = 4 + 8
TAG_LIST = 256
TAG_DICT = 512

MAX_DEPTH = 16
MAX_COUNT = 1 << 20

_RAW: dict[int, struct.Struct] = {
    TAG_INT8: struct.Struct("<b"),
    TAG_INT16: struct.Struct("<h"),
    TAG_INT32: struct.Struct("<i"),
    TAG_INT64: struct.Struct("<q"),
    TAG_VOCAB32: struct.Struct("<I"),
    TAG_FLOAT32: struct.Struct("<f"),
    TAG_FLOAT64: struct.Struct("<d"),
}
_I32 = struct.Struct("<i")
_II = struct.Struct("<ii")


class Incomplete(Exception):
    """The buffer ends before the Bottle does (feed more bytes). Not a protocol error.

    ``need``: the buffer length below which decoding cannot get further (a reader waits for
    that many bytes before trying again, so a long string, blob or vector is decoded once).
    """

    def __init__(self, need: int = 0) -> None:
        super().__init__(need)
        self.need = need


class Vocab(int):
    """A YARP vocab: up to four ASCII characters packed little-endian into an int32."""

    def __new__(cls, value: int | str) -> Vocab:
        if isinstance(value, str):
            raw = value.encode("ascii")
            if not 1 <= len(raw) <= 4:
                raise ValueError(f"a vocab has 1..4 characters, got {value!r}")
            value = int.from_bytes(raw.ljust(4, b"\0"), "little")
        return super().__new__(cls, int(value) & 0xFFFFFFFF)

    @property
    def text(self) -> str:
        return int(self).to_bytes(4, "little").rstrip(b"\0").decode("latin-1")

    def __repr__(self) -> str:
        return f"[{self.text}]"

    __str__ = __repr__


class Float64Vector(list):
    """A list of floats sent as a specialised float64 list (``yarp::sig::Vector``)."""


class Int32Vector(list):
    """A list of ints sent as a specialised int32 list (``VectorOf<int>``)."""


def vocab(text: str) -> Vocab:
    return Vocab(text)


# -- encoding -----------------------------------------------------------------------------------
def _tag_of(value: object) -> int:
    if isinstance(value, Vocab):
        return TAG_VOCAB32
    if isinstance(value, bool):
        return TAG_INT32
    if isinstance(value, int):
        return TAG_INT32 if -(1 << 31) <= value < (1 << 31) else TAG_INT64
    if isinstance(value, float):
        return TAG_FLOAT64
    if isinstance(value, str):
        return TAG_STRING
    if isinstance(value, (bytes, bytearray)):
        return TAG_BLOB
    if isinstance(value, Float64Vector):
        return TAG_LIST | TAG_FLOAT64
    if isinstance(value, Int32Vector):
        return TAG_LIST | TAG_INT32
    if isinstance(value, (list, tuple)):
        return TAG_LIST
    raise TypeError(f"cannot put {type(value).__name__} in a Bottle")


def _raw(tag: int, value: object, out: bytearray) -> None:
    if tag in _RAW:
        out += _RAW[tag].pack(value)
    elif tag == TAG_STRING:
        if "\0" in str(value):
            # YARP strings are C strings: a NUL ends them on the other side (and we strip
            # trailing NULs written by older peers), so it cannot be sent inside a string
            raise ValueError(f"a YARP string cannot contain NUL characters: {value!r}; use bytes")
        data = str(value).encode("utf-8")
        out += _I32.pack(len(data)) + data
    elif tag == TAG_BLOB:
        data = bytes(value)  # type: ignore[arg-type]
        out += _I32.pack(len(data)) + data
    elif tag & TAG_LIST:
        _list_body(tag & ~TAG_LIST, value, out)  # type: ignore[arg-type]
    else:
        raise TypeError(f"no raw form for tag {tag}")


def _list_body(sub: int, items: Sequence[object], out: bytearray) -> None:
    out += _I32.pack(len(items))
    if sub:
        if sub in _RAW:  # fast path for vectors
            out += struct.pack(f"<{len(items)}{_RAW[sub].format[1:]}", *items)
        else:
            for item in items:
                _raw(sub, item, out)
        return
    for item in items:
        tag = _tag_of(item)
        out += _I32.pack(tag)
        _raw(tag, item, out)


def encode(items: Iterable[object] | Float64Vector | Int32Vector) -> bytes:
    """A Bottle's wire bytes (generic form; vectors specialised)."""
    out = bytearray()
    tag = _tag_of(items) if isinstance(items, (Float64Vector, Int32Vector)) else TAG_LIST
    seq = items if isinstance(items, (list, tuple)) else list(items)
    out += _I32.pack(tag)
    _list_body(tag & ~TAG_LIST, seq, out)
    return bytes(out)


# -- decoding -----------------------------------------------------------------------------------
def _need(buf: bytes | bytearray | memoryview, pos: int, n: int) -> None:
    if pos + n > len(buf):
        raise Incomplete(pos + n)


def _decode_raw(tag: int, buf: bytes | memoryview, pos: int, depth: int) -> tuple[object, int]:
    st = _RAW.get(tag)
    if st is not None:
        _need(buf, pos, st.size)
        (v,) = st.unpack_from(buf, pos)
        return (Vocab(v) if tag == TAG_VOCAB32 else v), pos + st.size
    if tag in (TAG_STRING, TAG_BLOB):
        _need(buf, pos, 4)
        (n,) = _I32.unpack_from(buf, pos)
        if n < 0 or n > MAX_COUNT * 8:
            raise ProtocolError(f"bottle: bad string/blob length {n}")
        _need(buf, pos + 4, n)
        data = bytes(buf[pos + 4 : pos + 4 + n])
        if tag == TAG_BLOB:
            return data, pos + 4 + n
        return data.rstrip(b"\0").decode("utf-8", errors="replace"), pos + 4 + n
    if tag & TAG_LIST and not tag & TAG_DICT:
        return _decode_list(tag & ~TAG_LIST, buf, pos, depth + 1)
    if tag & TAG_DICT:
        raise ProtocolError("bottle: dictionaries are not supported")
    raise ProtocolError(f"bottle: unknown tag {tag}")


def _decode_list(sub: int, buf: bytes | memoryview, pos: int, depth: int) -> tuple[list, int]:
    if depth > MAX_DEPTH:
        raise ProtocolError(f"bottle: lists nested deeper than {MAX_DEPTH}")
    if sub and sub not in _RAW and sub not in (TAG_STRING, TAG_BLOB):
        raise ProtocolError(f"bottle: cannot specialise a list to tag {sub}")
    _need(buf, pos, 4)
    (count,) = _I32.unpack_from(buf, pos)
    pos += 4
    if count < 0 or count > MAX_COUNT:
        raise ProtocolError(f"bottle: bad element count {count}")
    if sub == TAG_FLOAT64:
        _need(buf, pos, 8 * count)
        return Float64Vector(struct.unpack_from(f"<{count}d", buf, pos)), pos + 8 * count
    if sub == TAG_INT32:
        _need(buf, pos, 4 * count)
        return Int32Vector(struct.unpack_from(f"<{count}i", buf, pos)), pos + 4 * count
    items: list = []
    for _ in range(count):
        if sub:
            tag = sub
        else:
            _need(buf, pos, 4)
            (tag,) = _I32.unpack_from(buf, pos)
            pos += 4
        value, pos = _decode_raw(tag, buf, pos, depth)
        items.append(value)
    return items, pos


def decode_prefix(buf: bytes | bytearray | memoryview, pos: int = 0) -> tuple[list, int]:
    """Decode one Bottle starting at ``pos``; returns (items, end offset).

    Raises :class:`Incomplete` if ``buf`` ends first, ProtocolError if it is not a Bottle.
    """
    _need(buf, pos, 4)
    (tag,) = _I32.unpack_from(buf, pos)
    if not tag & TAG_LIST or tag & TAG_DICT or tag < 0:
        raise ProtocolError(f"bottle: top-level tag {tag} is not a list")
    return _decode_list(tag & ~TAG_LIST, buf, pos + 4, 1)


def decode(data: bytes) -> list:
    """Decode exactly one Bottle; trailing bytes or truncation are ProtocolErrors."""
    try:
        items, end = decode_prefix(data)
    except Incomplete:
        raise ProtocolError(f"bottle: truncated ({len(data)} bytes)") from None
    if end != len(data):
        raise ProtocolError(f"bottle: {len(data) - end} trailing byte(s)")
    return items


def encode_command_message(head: list, body: Sequence[float]) -> bytes:
    """A ``CommandMessage`` = ``PortablePair<Bottle, Vector>`` (``/command:i``): ``int32 256,
    int32 2``, the head Bottle, the body as a specialised float64 Vector."""
    return _II.pack(TAG_LIST, 2) + encode(head) + encode(Float64Vector(body))
